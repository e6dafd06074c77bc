"""Extended position-based dynamics (XPBD, Macklin, Mueller, Chentanez 2016) run as small steps (Macklin et al.
2019, "Small Steps in Physics Simulation": many substeps, one constraint iteration each): the fast end of the
speed/accuracy trade, unconditionally stable.

One substep of h:
  predict      x_prev = x,  v += h a (gravity + push),  x += h v      (pins: v = their velocity)
  constraints  once the pick attachment (first, so that the springs and the strain limit answer its pull in the same
               substep: projected last, its jump stretched the picked particle's springs past the strain limit and
               self-contact's bounds then clamped the jump and its speed), then ``iterations`` Gauss-Seidel passes
               over every spring:
               spring s, C = L - Lr, compliance alpha = 1 / k (so ``springs.stiffness`` is the same material as
               under the force-based integrators), alpha~ = alpha / h^2, damping gamma = alpha~ beta~ / h with
               beta~ = h^2 c, i.e. gamma = c / (k h) (XPBD eq. 26: the spring's dashpot c, velocity-level):
                   dlambda = (-C - alpha~ lambda - gamma grad C . (x - x_prev)) / ((1 + gamma) (w_i + w_j) + alpha~)
                   x_i += w_i dlambda grad_i C
               (computed multiplied through by k h^2, which leaves one division per spring:
                   dlambda = -(k h^2 C + lambda + c h grad C . (x - x_prev)) / ((k h^2 + c h) (w_i + w_j) + 1))
               the strain limit as an inequality constraint of zero compliance (L kept in Lr (1 +- max_strain)).
               with ``springs.dihedral_stiffness`` > 0, the dihedral hinges after the springs (bending.py).
  plasticity   the same bilinear rule as the explicit step (physics/constraints.py Plasticity.yield_spring), and
               the hinges' plastic rest angle.
  velocities   v = (x - x_prev) / h, then every wall raycasts x_prev -> x (physics/contact/walls.py collide:
               projection, restitution and Coulomb friction on v): no speed lets a particle through.

A hanging mass m on one spring of stiffness k settles at m g / k exactly (the compliant projection with one
iteration solves (C + h^2 g ...) / (1 + alpha~ m) = h^2 g at rest; tests/test_xpbd.py).

Two loop forms, the same arithmetic in the same order: constraints are visited in a fixed colour order (a greedy
colouring: no two springs, or hinges, of one colour share a particle), so both give the same result (bit-identical
for springs; the hinge arithmetic may be contracted differently by LLVM in the two kernels, 1e-16 m measured).
  serial   (CPU, small scenes): all n substeps of a step(n) in one serialized kernel, Gauss-Seidel in colour
           order (one launch per call; DESIGN.md "Performance facts").
  parallel (large scenes, and every non-CPU arch): per substep a predict kernel, one parallel kernel per colour
           (race-free: a colour's springs touch distinct particles), a finish kernel.
``advance(1, ...)`` runs exactly one substep, so a contact phase can run between substeps with x_prev (the
substep's start) and x (its end) in the state.
"""


import numpy as np
import taichi as ti

from crushfx.physics.fields import FieldGroup, write_fields

SERIAL_SPRINGS = 30_000  # fewer springs than this (on the CPU): the serialized frame


def color_springs(springs: np.ndarray, n_particles: int) -> tuple[np.ndarray, np.ndarray]:
    """Greedy colouring of constraints (S, k) particle indices (springs: k = 2, hinges: k = 4): (order (S,)
    constraint indices grouped by colour, starts (C+1,) of each colour's range). Constraints of one colour share no
    particle. Build-time only (a Python loop over constraints)."""
    used = [0] * n_particles  # bitmask of the colours at each particle
    colors = np.empty(len(springs), np.int64)
    for s, row in enumerate(np.asarray(springs).tolist()):
        taken = 0
        for i in row:
            taken |= used[i]
        c = (~taken & (taken + 1)).bit_length() - 1  # lowest free colour
        colors[s] = c
        for i in row:
            used[i] |= 1 << c
    order = np.argsort(colors, kind="stable")
    counts = np.bincount(colors, minlength=1) if len(springs) else np.zeros(1, np.int64)
    return order.astype(np.int32), np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)


def launch_width(starts) -> int:
    """Threads for one colour's launch: the largest colour's size, rounded up to a power of two (few kernel
    instances after a recolouring). A compile-time loop bound gives a GPU launch of exactly that many threads; a
    bound read at run time gets Taichi's grid-stride maximum (131072 threads on Vulkan) for every colour."""
    largest = max((int(b) - int(a) for a, b in zip(starts[:-1], starts[1:], strict=True)), default=1)
    return 1 << max(largest - 1, 0).bit_length()


@ti.data_oriented
class XPBD:
    """XPBD small steps on the body's springs, with the strain limit, plasticity, the pick and the walls.

    ``strain_limit`` / ``plasticity``: the solver's phase objects (their attributes, tuned live by the window, are
    read on every call) or None. ``iterations``: constraint passes per substep (1: small steps). ``serial``: the
    serialized whole-frame kernel (CPU only) instead of the coloured parallel kernels."""

    explicit = False

    def __init__(self, model, state, external, walls=None, strain_limit=None, plasticity=None, iterations: int = 1,
                 serial: bool = True, springs: np.ndarray | None = None, bending=None, uploads=None):
        self.model, self.state, self.external = model, state, external
        self.walls, self.strain_limit, self.plasticity = walls, strain_limit, plasticity
        self.has_walls, self.has_strain, self.has_plastic = walls is not None, strain_limit is not None, \
            plasticity is not None
        self.iterations, self.serial = int(iterations), bool(serial)
        self.bending = bending  # physics/integrators/bending.py Bending, or None
        self.has_bend = bending is not None and bending.n > 0
        self.has_lambda = self.iterations > 1  # one pass: lambda starts and stays at 0, no field needed
        order, starts = color_springs(springs if springs is not None else np.zeros((0, 2), np.int64),
                                      model.n_particles)
        self.color_starts = [int(s) for s in starts]
        self.color_width = launch_width(self.color_starts)
        g = self.fields = FieldGroup()
        self.order = g.scalar(ti.i32, max(len(order), 1))
        bend_order, bend_starts = color_springs(bending.hinges, model.n_particles) if self.has_bend else ([], [0])
        self.bend_starts = [int(s) for s in bend_starts]
        self.bend_width = launch_width(self.bend_starts)
        self.bend_order = g.scalar(ti.i32, max(len(bend_order), 1))
        if self.has_lambda:
            self.spring_lambda = g.scalar(model.real, model.n_springs)
        g.finalize()
        write_fields([self.order, self.bend_order], [order, np.asarray(bend_order)], uploads)  # queued at a build
        self.n_order = len(order)
        self.last_launches = 0

    def _params(self):
        sl, pl = self.strain_limit, self.plasticity
        return (sl.max_strain if self.has_strain else 0.0, pl.yield_strain if self.has_plastic else 0.0,
                pl.hardening if self.has_plastic else 0.0)

    def reset(self) -> None:
        """Back to the undeformed hinges (the state's own reset restores positions and rest lengths)."""
        if self.bending is not None:
            self.bending.reset()

    def advance(self, n: int, dt: float, damping: float, t0: float, restart: bool) -> int:
        """n substeps of dt (s) from time t0; returns the kernel launches."""
        ms, y, hard = self._params()
        kb, cb = (self.bending.stiffness, self.bending.damping) if self.has_bend else (0.0, 0.0)
        m, s, e = self.model, self.state, self.external
        if self.serial:
            self._frame(m, s, e, dt, damping, t0, n, ms, y, hard, kb, cb)
            return 1
        launches = 0
        for step in range(n):
            self._predict_k(m, s, e, dt)
            for _ in range(self.iterations):
                for c in range(len(self.color_starts) - 1):
                    self._springs_k(m, s, self.color_starts[c], self.color_starts[c + 1], self.color_width, dt,
                                    damping, ms)
                for c in range(len(self.bend_starts) - 1):
                    self._bends_k(m, s, self.bend_starts[c], self.bend_starts[c + 1], self.bend_width, dt, kb, cb)
                launches += len(self.color_starts) + len(self.bend_starts) - 2
            self._finish_k(m, s, dt, t0 + (step + 1) * dt, y, hard)
            launches += 2
        return launches

    # -- the phases, as functions both loop forms inline ---------------------------------------------------------
    @ti.func
    def _w(self, model: ti.template(), state: ti.template(), i):
        """Inverse mass of particle i, 0 when pinned (kinematic)."""
        return model.particle_inv_mass[i] * (1 - state.particle_pinned[i])

    @ti.func
    def _predict(self, model: ti.template(), state: ti.template(), ext: ti.template(), i, h):
        x = state.particle_x[i]
        state.particle_x_prev[i] = x
        v = state.particle_pin_velocity[i]
        if not state.particle_pinned[i]:
            v = state.particle_v[i] + h * ext.accel[None]
        state.particle_v[i] = v
        state.particle_x[i] = x + h * v

    @ti.func
    def _spring(self, model: ti.template(), state: ti.template(), s, h, c, ms):
        """Compliant distance constraint of spring s with its dashpot, then its strain limit (a hard inequality on
        the same direction: the compliant move leaves the length at L + w dlambda, which the limit then clamps), the
        two moves applied together."""
        ij = model.spring_ends[s]
        i, j = ij[0], ij[1]
        wi, wj = self._w(model, state, i), self._w(model, state, j)
        w = wi + wj
        xi, xj = state.particle_x[i], state.particle_x[j]
        d = xi - xj
        length = d.norm()
        if w > 0 and length > 1e-12:
            n = d * (1.0 / length)
            k = model.spring_stiffness[s]
            lr = state.spring_rest_length[s]
            dl = ti.cast(0.0, model.real)
            if k > 0:
                # XPBD eqs. 18 and 26 (alpha~ = 1 / (k h^2), gamma = alpha~ beta~ / h = c / (k h)) multiplied through
                # by k h^2, so that one division is left: dl = -(k h^2 C + lambda + c h motion) / ((k h^2 + c h) w + 1)
                kh2, ch = k * h * h, c * h
                motion = n.dot(d - state.particle_x_prev[i] + state.particle_x_prev[j])
                lam = ti.cast(0.0, model.real)
                if ti.static(self.has_lambda):
                    lam = self.spring_lambda[s]
                dl = (-kh2 * (length - lr) - lam - ch * motion) / ((kh2 + ch) * w + 1.0)
                if ti.static(self.has_lambda):
                    self.spring_lambda[s] = lam + dl
            if ti.static(self.has_strain):
                moved = length + w * dl
                lo, hi = lr * (1 - ms), lr * (1 + ms)
                if moved < lo or moved > hi:  # most springs are inside: no division for them
                    dl += (ti.math.clamp(moved, lo, hi) - moved) / w
            state.particle_x[i] = xi + wi * dl * n
            state.particle_x[j] = xj - wj * dl * n

    @ti.func
    def _pick(self, model: ti.template(), state: ti.template(), ext: ti.template(), h):
        """The mouse drag as a compliant attachment of the picked particle to its target (alpha = 1 / k_pick),
        damped like a spring (gamma = c_pick / (k_pick h))."""
        i = ext.pick_index[None]
        k = ext.pick_stiffness[None]
        if i >= 0 and k > 0:
            w = self._w(model, state, i)
            if w > 0:
                alpha = 1.0 / (k * h * h)
                gamma = ext.pick_damping[None] / (k * h)
                x = state.particle_x[i]
                cvec = x - ext.pick_target[None]
                state.particle_x[i] = x - w * (cvec + gamma * (x - state.particle_x_prev[i])) / ((1 + gamma) * w
                                                                                                   + alpha)

    @ti.func
    def _yield(self, model: ti.template(), state: ti.template(), y, hard):
        """Plasticity of every spring, then of every hinge (their rest angles), when the scene has it."""
        if ti.static(self.has_plastic):
            for s in range(model.n_springs):
                self.plasticity.yield_spring(model, state, s, y, hard)
            if ti.static(self.has_bend):
                for b in range(self.bending.n):
                    self.bending.yield_hinge(state, b, y, hard)

    @ti.func
    def _velocity(self, state: ti.template(), i, h, inv_h, t):
        """v = (x - x_prev) / h (pins keep their velocity), then the wall raycast x_prev -> x."""
        if not state.particle_pinned[i]:
            state.particle_v[i] = (state.particle_x[i] - state.particle_x_prev[i]) * inv_h
        if ti.static(self.has_walls):
            self.walls.collide(state, i, t, h)

    # -- serial: a whole step(n) in one kernel ------------------------------------------------------------------
    @ti.func
    def _serial_substep(self, model: ti.template(), state: ti.template(), ext: ti.template(), h, c, ms, y, hard, kb,
                        cb, inv_h, t):
        """One whole substep ending at time t, every loop serial (inside the serialized frame kernels)."""
        for i in range(model.n_particles):
            self._predict(model, state, ext, i, h)
        if ti.static(self.has_lambda):
            for s in range(model.n_springs):
                self.spring_lambda[s] = 0.0
        self._pick(model, state, ext, h)
        for _it in range(self.iterations):
            for q in range(self.n_order):
                self._spring(model, state, self.order[q], h, c, ms)
            if ti.static(self.has_bend):
                for q in range(self.bending.n):
                    self.bending.solve(model, state, self.bend_order[q], h, kb, cb)
        self._yield(model, state, y, hard)
        for i in range(model.n_particles):
            self._velocity(state, i, h, inv_h, t)

    @ti.kernel
    def _frame(self, model: ti.template(), state: ti.template(), ext: ti.template(), dt: ti.f64, damping: ti.f64,
               t0: ti.f64, n: ti.i32, max_strain: ti.f64, yield_strain: ti.f64, hardening: ti.f64, kb_: ti.f64,
               cb_: ti.f64):
        h, c, kb = ti.cast(dt, model.real), ti.cast(damping, model.real), ti.cast(kb_, model.real)
        cb = ti.cast(cb_, model.real)
        inv_h = ti.cast(1.0 / dt, model.real)
        ms = ti.cast(max_strain, model.real)
        y, hard = ti.cast(yield_strain, model.real), ti.cast(hardening, model.real)
        ti.loop_config(serialize=True)
        for step in range(n):
            self._serial_substep(model, state, ext, h, c, ms, y, hard, kb, cb, inv_h,
                                 ti.cast(t0 + (step + 1) * dt, model.real))

    def advance_contact(self, contact, n: int, dt: float, damping: float, t0: float, restart: bool = False) -> int:
        """Up to n substeps of dt (s) from time t0, each followed by ``contact``'s phase (SelfContact.substep), in one
        serialized kernel: it stops after the first substep whose contact phase asks for a detection. Returns the
        substeps done (the caller detects, then goes on). The same arithmetic in the same order as n times
        advance(1) then contact.apply (tests/test_contact.py), the time summed as the solver sums it."""
        ms, y, hard = self._params()
        kb, cb = (self.bending.stiffness, self.bending.damping) if self.has_bend else (0.0, 0.0)
        self._frame_contact(self.model, self.state, self.external, contact, dt, damping, t0, n, ms, y, hard, kb, cb,
                            contact.thickness, contact.friction, contact.far)
        return contact.done[None]

    @ti.kernel
    def _frame_contact(self, model: ti.template(), state: ti.template(), ext: ti.template(), contact: ti.template(),
                       dt: ti.f64, damping: ti.f64, t0: ti.f64, n: ti.i32, max_strain: ti.f64, yield_strain: ti.f64,
                       hardening: ti.f64, kb_: ti.f64, cb_: ti.f64, d_: ti.f64, mu_: ti.f64, far_: ti.f64):
        h, c, kb = ti.cast(dt, model.real), ti.cast(damping, model.real), ti.cast(kb_, model.real)
        cb = ti.cast(cb_, model.real)
        inv_h = ti.cast(1.0 / dt, model.real)
        ms = ti.cast(max_strain, model.real)
        y, hard = ti.cast(yield_strain, model.real), ti.cast(hardening, model.real)
        d, mu, far = ti.cast(d_, model.real), ti.cast(mu_, model.real), ti.cast(far_, model.real)
        contact.fused_steps(model, state, self, (ext, h, c, ms, y, hard, kb, cb, inv_h), n, dt, t0, d, mu, inv_h, far)

    @ti.func
    def _fused_step(self, model: ti.template(), state: ti.template(), step, t, p: ti.template()):
        """One substep of advance_contact (SelfContact.fused_steps)."""
        ext, h, c, ms, y, hard, kb, cb, inv_h = p
        self._serial_substep(model, state, ext, h, c, ms, y, hard, kb, cb, inv_h, t)

    # -- parallel: per substep, predict, one kernel per colour, finish ------------------------------------------
    @ti.kernel
    def _predict_k(self, model: ti.template(), state: ti.template(), ext: ti.template(), dt: ti.f64):
        h = ti.cast(dt, model.real)
        for i in range(model.n_particles):
            self._predict(model, state, ext, i, h)
        if ti.static(self.has_lambda):
            for s in range(model.n_springs):
                self.spring_lambda[s] = 0.0
        for _ in range(1):  # a serial top-level loop: the single pick attachment, before the constraints
            self._pick(model, state, ext, h)

    @ti.kernel
    def _springs_k(self, model: ti.template(), state: ti.template(), lo: ti.i32, hi: ti.i32, width: ti.template(),
                   dt: ti.f64, damping: ti.f64, max_strain: ti.f64):
        h, c, ms = ti.cast(dt, model.real), ti.cast(damping, model.real), ti.cast(max_strain, model.real)
        for k in range(width):  # one colour, springs lo..hi (<= width, see launch_width): none share a particle
            if lo + k < hi:
                self._spring(model, state, self.order[lo + k], h, c, ms)

    @ti.kernel
    def _bends_k(self, model: ti.template(), state: ti.template(), lo: ti.i32, hi: ti.i32, width: ti.template(),
                 dt: ti.f64, kb: ti.f64, cb: ti.f64):
        h, k, c = ti.cast(dt, model.real), ti.cast(kb, model.real), ti.cast(cb, model.real)
        for q in range(width):  # one colour, hinges lo..hi (<= width): none share a particle
            if lo + q < hi:
                self.bending.solve(model, state, self.bend_order[lo + q], h, k, c)

    @ti.kernel
    def _finish_k(self, model: ti.template(), state: ti.template(), dt: ti.f64, t: ti.f64, yield_strain: ti.f64,
                  hardening: ti.f64):
        h = ti.cast(dt, model.real)
        inv_h = ti.cast(1.0 / dt, model.real)
        y, hard = ti.cast(yield_strain, model.real), ti.cast(hardening, model.real)
        self._yield(model, state, y, hard)  # top-level loops here: parallel
        for i in range(model.n_particles):
            self._velocity(state, i, h, inv_h, ti.cast(t, model.real))
