"""O'Brien & Hodgins (1999) triangle elements: strain, stress, nodal forces and the separation tensor.

Every equation number below is that of seed 001 (``/work/shared/seeds/001_*.txt``), the triangle form of the
tetrahedral paper. Choices made for triangles in 3D:

- Material coordinates (eq. 3): each triangle's rest shape in its own orthonormal 2D frame (u, v), with
  homogeneous coordinates, beta = [[u1 u2 u3], [v1 v2 v3], [1 1 1]]^-1 (3x3; the triangle version of the 4x4
  tetrahedral beta). Only its first two columns enter eqs. (7)-(8) and (15)-(16) (delta_i for i = 1, 2): they are
  stored as ``tri_beta`` (T, 3x2). With P = [p1 p2 p3] and V = [v1 v2 v3] (eqs. 1-2, 3x3, world m and m/s),
  dx/du_i = P beta delta_i (eq. 7) and dx'/du_i = V beta delta_i (eq. 8) are the two tangent columns of
  F = P beta[:, :2] (3x2) and F' = V beta[:, :2].
- Green strain (eq. 4) eps = F^T F - I and strain rate (eq. 5) nu = F^T F' + F'^T F are 2x2, in material space.
  (eps is twice the usual Green-Lagrange strain E, as in the paper.)
- Stress (eqs. 10-11): sigma = lambda tr(eps) I + 2 mu eps + phi tr(nu) I + 2 psi nu, 2x2, N/m (a membrane:
  lambda, mu, phi, psi are per unit thickness: ``fracture.lambda``, ``.mu`` in N/m, ``.phi``, ``.psi`` in N s/m).
- Eigen-split (eqs. 12-14) of the symmetric 2x2 sigma in closed form: eigenvalues mean +- sqrt(((a-d)/2)^2 + b^2),
  eigenvectors at angle theta = atan2(2b, a - d) / 2; sigma+ = sum max(0, v_i) m(n_i), sigma- = sum min(0, v_i) m(n_i)
  with m(a) = a a^T / |a| (eq. 14; for unit eigenvectors n n^T).
- Nodal forces (eqs. 15-16): f+_i = -(area / 2) sum_j p_j sum_kl beta_jl beta_ik sigma+_kl, i.e. the columns of the
  3x3 matrix -(area / 2) F sigma+ beta2^T (beta2 = beta[:, :2]); the same with sigma- for f-. Their sum is the
  element's force on node i in world coordinates (N); it is the exact gradient of the St Venant-Kirchhoff energy
  area (mu E:E + lambda/2 tr(E)^2) with E = eps / 2, so a rigid motion gives zero elastic force (patch test).
- Separation tensor (eq. 17) per node from the sets {f+}, {f-} of its triangles' forces on it:
  zeta = 1/2 (-m(sum f+) + sum m(f+) + m(sum f-) - sum m(f-)), 3x3 symmetric, N. Its eigen-decomposition uses
  cyclic Jacobi rotations (robust for repeated eigenvalues, float32-safe). A node cracks when the largest
  eigenvalue exceeds ``fracture.toughness``, on the plane normal to its eigenvector; when the second eigenvalue
  also exceeds it, a second plane is recorded and the remesher cracks along both (seed's open item: "more than
  one plane"). Pinned (kinematic) particles never crack: their forces are a clamp's reactions, not the material's.
- With ``plasticity.enabled`` the elements also yield (the ductile extension of O'Brien, Bargteil & Hodgins 2002):
  a plastic strain eps_p (2x2 per triangle) is subtracted from eps; when the deviatoric part of E_e = (eps - eps_p)/2
  exceeds ``yield_strain + hardening * p`` in Frobenius norm, eps_p takes the excess (p accumulates it).

In the per-substep kernels (GPU backends, large meshes) the forces are computed per triangle into a per-corner
buffer, then gathered per particle over a particle -> (triangle, corner) CSR: no atomics, deterministic. The CPU's
serialized frame (frame.py) scatters them instead and splits only where a node's bound nears the toughness.
Candidate cracks go to a bounded buffer through an atomic counter; the host reads the 0-D counter once per step and
remeshes only when it is non-zero (physics/fracture/phase.py).
"""

import numpy as np
import taichi as ti

from crushfx import runtime
from crushfx.physics.fields import FieldGroup
from crushfx.physics.fracture import transfer
from crushfx.physics.loops import past, span, wide_block

JACOBI_SWEEPS = 6  # cyclic sweeps of 3 rotations: converged to float32 round-off for any 3x3 symmetric matrix
TINY = 1e-30
# Below this many triangle slots both loops run serialized: a parallel loop's thread wake-up (~15-20 us, more on
# a busy machine) costs more than the work (DESIGN.md performance facts); the event counter stays an atomic.
SERIAL_TRIANGLES = 20_000
# node_bound >= the exact bound in exact arithmetic; a node is tested exactly from 0.1 % below the toughness, so the
# float rounding of either side never skips a node the per-substep kernels would test
BOUND_MARGIN = 0.999


@ti.func
def m_of(a):
    """eq. 14: m(a) = a a^T / |a|, and 0 for a = 0 (the outer product is 0 there, so no branch)."""
    return a.outer_product(a) / ti.max(a.norm(), TINY)


@ti.func
def principal(s):
    """The eigenvalues (l1, l2), l1 >= l2, of a symmetric 2x2 matrix s."""
    a, b, d = s[0, 0], s[0, 1], s[1, 1]
    mean = 0.5 * (a + d)
    r = ti.sqrt(0.25 * (a - d) * (a - d) + b * b)
    return mean + r, mean - r


@ti.func
def tensile_part(s, l1, l2):
    """l1 n1 n1^T for a symmetric 2x2 s with eigenvalues l1 > 0 > l2: the spectral projector n1 n1^T is
    (s - l2 I) / (l1 - l2) (no trigonometry)."""
    return l1 / (l1 - l2) * ti.Matrix([[s[0, 0] - l2, s[0, 1]], [s[0, 1], s[1, 1] - l2]])


@ti.func
def split_stress(s):
    """eqs. 12-13 for a symmetric 2x2 stress s: (sigma+, sigma-), each sum_i max/min(0, v_i) n_i n_i^T.

    With eigenvalues l1 >= l2, sigma+ = sigma when l2 >= 0, 0 when l1 <= 0, and otherwise tensile_part;
    sigma- = sigma - sigma+."""
    l1, l2 = principal(s)
    plus = 0.0 * s
    if l2 >= 0.0:
        plus = s
    elif l1 > 0.0:
        plus = tensile_part(s, l1, l2)
    return plus, s - plus


@ti.func
def split_forces(g, s, bt, real: ti.template()):
    """eqs. 15-16: (g sigma+ bt, g sigma- bt) for the 3x2 g = -(area / 2) F, the 2x2 stress s and bt = beta2^T
    (2x3), sigma+- as in split_stress, in ``real`` precision. Where s is one-signed (most triangles: 1,000 of
    sheet_tear's 1,200 mid-tear) one half is zero and only the other is multiplied out, once: the element loop
    takes about 1.35x less time. The same values as the two products of split_stress's halves."""
    l1, l2 = principal(s)
    fp = ti.Matrix.zero(real, 3, 3)
    fm = ti.Matrix.zero(real, 3, 3)
    if l1 > 0.0 and l2 < 0.0:
        plus = tensile_part(s, l1, l2)
        fp = g @ plus @ bt
        fm = g @ (s - plus) @ bt
    else:  # one-signed: sigma+ = s (l2 >= 0) or sigma- = s (l1 <= 0), one product
        one = g @ s @ bt
        if l2 >= 0.0:
            fp = one
        else:
            fm = one
    return fp, fm


@ti.func
def crack_bound(f, sigma):
    """b with |f+_k| + |f-_k| <= b (area / 2) |beta_k| for each corner k of a triangle with deformation gradient f
    (3x2) and stress sigma (2x2): f+_k = g sigma+ beta_k with g = -(area / 2) f and beta_k row k of beta, so
    |f+_k| <= ||f||_2 l1+ (area / 2) |beta_k| (l1+ = max(l1, 0), the norm of sigma+), and |f-_k| the same with
    l2- = max(-l2, 0). One square root (principal's, for sigma): ||f||_2 = sqrt(c1) <= (c1 + 1) / 2 (AM-GM) with c1,
    the largest eigenvalue of f^T f, at most its Gershgorin bound max(C11, C22) + |C12| (the bound is then looser by
    under 1 % at sheet_tear's 9 % crack strain, and by 25 % at 100 % stretch: only more nodes are tested exactly)."""
    l1, l2 = principal(sigma)
    c = f.transpose() @ f
    c1 = ti.max(c[0, 0], c[1, 1]) + ti.abs(c[0, 1])
    return 0.5 * (c1 + 1.0) * (ti.max(l1, 0.0) + ti.max(-l2, 0.0))


@ti.func
def canonical(n):
    """The unit normal n or -n, whichever has its largest-magnitude component positive. An eigenvector's sign is
    arbitrary (a Jacobi rotation by +-90 degrees turns on the sign of a zero off-diagonal), and the remesher gives
    the new node to the plane's negative side: without this, float rounding would decide which side that is."""
    a = ti.abs(n)
    big = n[0] if a[0] >= a[1] and a[0] >= a[2] else (n[1] if a[1] >= a[2] else n[2])
    return n if big >= 0.0 else -n


@ti.func
def sym_eig3(a):
    """Eigen-decomposition of a symmetric 3x3 matrix by cyclic Jacobi rotations: (eigenvalues (3,), eigenvectors
    as the columns of a 3x3 orthonormal matrix), unsorted."""
    v = ti.Matrix.identity(ti.f32, 3)
    for _sweep in range(JACOBI_SWEEPS):
        for pq in ti.static([(0, 1), (0, 2), (1, 2)]):
            p, q = ti.static(pq[0], pq[1])
            theta = 0.5 * ti.atan2(2.0 * a[p, q], a[q, q] - a[p, p])  # zeroes a[p, q]
            c, s = ti.cos(theta), ti.sin(theta)
            j = ti.Matrix.identity(ti.f32, 3)
            j[p, p], j[q, q], j[p, q], j[q, p] = c, c, s, -s
            a = j.transpose() @ a @ j
            v = v @ j
    return ti.Vector([a[0, 0], a[1, 1], a[2, 2]]), v


@ti.data_oriented
class ElementForces:
    """Per-triangle O'Brien-Hodgins forces and per-node separation tensors for a body with fracture.

    Fields (capacities: T triangles, N particles, E events): tri_beta (T, 3x2) 1/m, tri_area (T,) m^2 (0: an empty
    slot), tri_fplus / tri_fminus (3T, 3) N per (triangle, corner), inc_start (N+1,) / inc_entry (3T,) the particle
    -> 3 t + corner CSR, particle_force (N, 3) N (the integrator's ``extra_force``), particle_crack (N,) 1 on a
    crack (render colour), live_triangles / live_particles 0-D loop bounds,
    event_count 0-D, event_node / event_value / event_normal / event_value2 / event_normal2
    (E,) the candidate cracks of the last step. With ``plastic``: tri_plastic (T, 2x2) and tri_plastic_acc (T,).
    Without ``cracks`` (fracture.toughness = inf) tri_fplus holds f+ + f-, and tri_fminus and the node_* fields of
    the crack test have one slot."""

    def __init__(self, real, n_cap: int, t_cap: int, max_events: int, plastic: bool, deterministic: bool = True,
                 cracks: bool = True):
        self.real, self.n_cap, self.t_cap, self.max_events, self.plastic = real, n_cap, t_cap, max_events, plastic
        # compile-time: False (fracture.toughness = inf) compiles the crack test out of every kernel; the forces
        # are then each triangle's f+ + f- in one product (no split), and no event is ever recorded
        self.cracks = bool(cracks)
        # compile-time: small meshes run serially (no thread wake-ups), on a CPU backend only (runtime.serial_ok())
        self.serial = t_cap < SERIAL_TRIANGLES and runtime.serial_ok()
        # solver.deterministic: when more nodes crack than the event buffer holds, which ones get a slot depends on
        # the thread order of the atomic counter; a serial node loop fills the slots in index order
        # (on a GPU backend the node loop stays parallel: the slot order is then only deterministic without overflow)
        self.serial_nodes = self.serial or (deterministic and runtime.serial_ok())
        g = self.fields = FieldGroup()
        self.tri_beta = g.matrix(3, 2, real, t_cap)
        self.tri_area = g.scalar(real, t_cap)
        self.tri_corner_scale = g.vector(3, real, t_cap)  # (area / 2) |beta_k| per corner k (crack_bound)
        # the serialized frames' crack test (_bounded_test), per node: the sum of its triangles' bounds (N), whether
        # it reaches the toughness, and then the sums of its f+, f- and |f+|
        crack_n, crack_t = (n_cap, 3 * t_cap) if self.cracks else (1, 1)  # fields only the crack test uses
        self.node_bound = g.scalar(real, crack_n)
        self.bound_peak = g.scalar(real)  # N: the largest Weyl bound of eq. 17 at a free node (_candidate), or
        # with _bounded_test of those whose bound reaches its ``warm_at`` (xpbd's crack refinement)
        self.node_hot = g.scalar(ti.i32, crack_n)
        self.node_plus = g.vector(3, real, crack_n)
        self.node_minus = g.vector(3, real, crack_n)
        self.node_plus_norm = g.scalar(real, crack_n)
        self.tri_fplus = g.vector(3, real, 3 * t_cap)  # without the crack test: f+ + f-
        self.tri_fminus = g.vector(3, real, crack_t)
        self.inc_start = g.scalar(ti.i32, n_cap + 1)
        self.inc_entry = g.scalar(ti.i32, 3 * t_cap)
        self.particle_force = g.vector(3, real, n_cap)
        self.particle_crack = g.scalar(ti.i32, n_cap)
        self.event_count = g.scalar(ti.i32)
        self.live_triangles = g.scalar(ti.i32)  # loop bounds: the live counts, <= the capacities
        self.live_particles = g.scalar(ti.i32)
        self.live_springs = g.scalar(ti.i32)  # the body's springs (the fused frame's scatter loops over them)
        self.event_node = g.scalar(ti.i32, max_events)
        self.event_value = g.scalar(real, max_events)
        self.event_normal = g.vector(3, real, max_events)
        self.event_value2 = g.scalar(real, max_events)
        self.event_normal2 = g.vector(3, real, max_events)
        if plastic:
            self.tri_plastic = g.matrix(2, 2, real, t_cap)
            self.tri_plastic_acc = g.scalar(real, t_cap)
        g.finalize()

    def compute(self, model, state, lam, mu, phi, psi, toughness, yield_strain=0.0, hardening=0.0) -> None:
        """Element forces into ``particle_force`` and crack candidates into the event buffer (one kernel)."""
        self._compute(model, state, lam, mu, phi, psi, toughness, yield_strain, hardening)

    def events(self, count: int | None = None) -> tuple[int, dict]:
        """(candidates found in the last compute, host copies of the first min(count, E) event rows). ``count``: the
        candidates when the caller has them (the fused frames return them), else read from the device."""
        count = int(self.event_count[None]) if count is None else int(count)
        k = min(count, self.max_events)
        node, value, normal, value2, normal2 = transfer.download([
            (self.event_node, k), (self.event_value, k), (self.event_normal, k), (self.event_value2, k),
            (self.event_normal2, k)])
        return count, {"node": node.astype(np.int32), "value": value, "normal": normal, "value2": value2,
                       "normal2": normal2}

    @ti.func
    def _element(self, model: ti.template(), state: ti.template(), t, lam, mu, phi, psi, ys, hard):
        """eqs. 1-16 for triangle t: writes its tensile and compressive forces on its three corners (without the
        crack test: their sum, into tri_fplus)."""
        if ti.static(self.cracks):
            fp, fm = self._element_forces(model, state, t, lam, mu, phi, psi, ys, hard, True)
            self._store_split(t, fp, fm)
        else:
            total = self._element_force(model, state, t, lam, mu, phi, psi, ys, hard)
            for k in ti.static(range(3)):
                self.tri_fplus[3 * t + k] = ti.Vector([total[0, k], total[1, k], total[2, k]])

    @ti.func
    def _element_forces(self, model: ti.template(), state: ti.template(), t, lam, mu, phi, psi, ys, hard,
                        flow: ti.template()):
        """eqs. 1-16 for triangle t: (f+, f-), 3x3, column k the force on corner k (N); ``flow`` as in _stress."""
        f, sigma = self._stress(model, state, t, lam, mu, phi, psi, ys, hard, flow)
        return self._split(t, f, sigma)

    @ti.func
    def _split(self, t, f, sigma):
        """eqs. 12-16 for triangle t from its F and sigma: (f+, f-), 3x3, column k the force on corner k (N)."""
        return split_forces(-0.5 * self.tri_area[t] * f, sigma, self.tri_beta[t].transpose(), self.real)

    @ti.func
    def _total(self, t, f, sigma):
        """eqs. 15-16 summed for triangle t: f+ + f- = -(area / 2) F sigma beta2^T (3x3, column k on corner k, N)
        in one product, without the split."""
        return (-0.5 * self.tri_area[t] * f) @ sigma @ self.tri_beta[t].transpose()

    @ti.func
    def _element_bounded(self, model: ti.template(), state: ti.template(), t, lam, mu, phi, psi, ys, hard):
        """Triangle t's force f+ + f- (_total) and the crack bound b of its corners (crack_bound):
        |f+_k| + |f-_k| <= b * tri_corner_scale[t][k]. The split itself (eqs. 12-16) is left to _bounded_test, for
        the few triangles around a node whose bound reaches the toughness: splitting them here too, for the next
        substep's test to reuse, cost every triangle a look at its corners' flags, 9 % of a sheet_tear frame."""
        f, sigma = self._stress(model, state, t, lam, mu, phi, psi, ys, hard, True)
        return self._total(t, f, sigma), crack_bound(f, sigma)

    @ti.func
    def _store_split(self, t, fp, fm):
        """Triangle t's f+ and f- (3x3, column k on corner k) into its corner rows of tri_fplus / tri_fminus."""
        for k in ti.static(range(3)):
            self.tri_fplus[3 * t + k] = ti.Vector([fp[0, k], fp[1, k], fp[2, k]])
            self.tri_fminus[3 * t + k] = ti.Vector([fm[0, k], fm[1, k], fm[2, k]])

    @ti.func
    def _element_force(self, model: ti.template(), state: ti.template(), t, lam, mu, phi, psi, ys, hard):
        """Triangle t's force f+ + f- (_total) without the crack bound (no crack test)."""
        f, sigma = self._stress(model, state, t, lam, mu, phi, psi, ys, hard, True)
        return self._total(t, f, sigma)

    @ti.func
    def _flow(self, model: ti.template(), state: ti.template(), t, ys, hard):
        """The elements' plastic flow rule alone for triangle t (_stress with ``flow``; its stress is not used): what
        xpbd's crack test would apply, when there is none (toughness = inf)."""
        self._stress(model, state, t, 0.0, 0.0, 0.0, 0.0, ys, hard, True)

    @ti.kernel
    def flow(self, model: ti.template(), state: ti.template(), yield_strain: ti.f64, hardening: ti.f64):
        """_flow for every live triangle (xpbd's parallel form without a crack test)."""
        if ti.static(self.plastic):
            ti.loop_config(block_dim=ti.static(wide_block()))
            for t in range(span(self.live_triangles[None], self.t_cap)):  # physics/loops.py
                if not past(t, self.live_triangles[None]) and self.tri_area[t] > 0:
                    self._flow(model, state, t, ti.cast(yield_strain, self.real), ti.cast(hardening, self.real))

    @ti.func
    def _element_bound(self, model: ti.template(), state: ti.template(), t, lam, mu, phi, psi, ys, hard):
        """Triangle t's crack bound (crack_bound) alone, the plastic flow applied (xpbd's crack test: the membrane
        constraints carry the forces)."""
        f, sigma = self._stress(model, state, t, lam, mu, phi, psi, ys, hard, True)
        return crack_bound(f, sigma)

    @ti.func
    def _add_bound(self, model: ti.template(), t, bound):
        """Triangle t's crack bound (crack_bound) onto its corners' node_bound (area / 2 |beta_k| each)."""
        idx, scale = model.tri_indices[t], self.tri_corner_scale[t]
        for k in ti.static(range(3)):
            self.node_bound[idx[k]] += bound * scale[k]

    @ti.func
    def _bounded_test(self, model: ti.template(), state: ti.template(), mat: ti.template(), warm_at):
        """The crack test (eq. 17) of the serialized frames, on the state the bounds were taken from: node_bound
        (zeroed, then every live triangle's _add_bound) flags the nodes that may crack (or whose Weyl bound may reach
        ``warm_at`` x the toughness, when that is lower: bound_peak); the triangles around them
        are split (eqs. 12-16, each once however many of its corners are flagged) into the per-corner f+, f- and
        the node sums that the per-substep kernel's _node gathers, and each flagged node is tested as there (Weyl
        bound, separation tensor, candidate). ``mat``: (lambda, mu, phi, psi, plastic yield, hardening,
        toughness). Few nodes are flagged (sheet_tear: 12 of 654 per substep over its 89 frames, 1-2 outside the
        tear), so their triangles are evaluated a second time here rather than split in every element loop."""
        la, mu_, ph, ps, ey, eh, tough = mat
        hot = 0
        for i in range(self.live_particles[None]):
            flag = 0
            # eq. 17's largest eigenvalue <= 1/2 (sum |f+| + |sum f-|) (_candidate) <= 1/2 node_bound
            if 0.5 * self.node_bound[i] > ti.min(BOUND_MARGIN, warm_at) * tough and not state.particle_pinned[i]:
                flag = 1
                hot += 1
                self.node_plus[i] = ti.Vector.zero(self.real, 3)
                self.node_minus[i] = ti.Vector.zero(self.real, 3)
                self.node_plus_norm[i] = 0.0
            self.node_hot[i] = flag
        self.bound_peak[None] = 0.0
        if hot > 0:
            for e in range(self.live_triangles[None]):
                idx = model.tri_indices[e]
                if self.tri_area[e] > 0 and self.node_hot[idx[0]] + self.node_hot[idx[1]] + self.node_hot[idx[2]] > 0:
                    # into tri_fplus / tri_fminus: _separation reads them again
                    self._store_split(e, *self._element_forces(model, state, e, la, mu_, ph, ps, ey, eh, False))
                    for k in ti.static(range(3)):
                        a, b = self.tri_fplus[3 * e + k], self.tri_fminus[3 * e + k]
                        self.node_plus[idx[k]] += a
                        self.node_minus[idx[k]] += b
                        self.node_plus_norm[idx[k]] += a.norm()
            for i in range(self.live_particles[None]):
                if self.node_hot[i]:
                    self._candidate(state, i, self.node_plus[i], self.node_minus[i], self.node_plus_norm[i], tough)

    @ti.func
    def _stress(self, model: ti.template(), state: ti.template(), t, lam, mu, phi, psi, ys, hard, flow: ti.template()):
        """eqs. 1-11 for triangle t: (F = [dx/du_1 dx/du_2] (3x2), sigma (2x2, N/m)). ``flow``: apply the plastic
        flow rule (once per step; evaluating the triangle again in the same step only subtracts eps_p)."""
        idx = model.tri_indices[t]
        beta = self.tri_beta[t]  # eq. 3, first two columns; its rows sum to 0 (shape functions sum to 1)
        b = ti.Matrix([[beta[1, 0], beta[1, 1]], [beta[2, 0], beta[2, 1]]])
        x0, v0 = state.particle_x[idx[0]], state.particle_v[idx[0]]
        # eqs. 1, 2, 7, 8 on edge vectors: p beta = [x1 - x0, x2 - x0] (rows 1, 2 of beta)
        f = ti.Matrix.cols([state.particle_x[idx[1]] - x0, state.particle_x[idx[2]] - x0]) @ b
        fd = ti.Matrix.cols([state.particle_v[idx[1]] - v0, state.particle_v[idx[2]] - v0]) @ b
        eye = ti.Matrix.identity(self.real, 2)
        eps = f.transpose() @ f - eye  # eq. 4
        ffd = f.transpose() @ fd
        nu = ffd + ffd.transpose()  # eq. 5
        if ti.static(self.plastic):
            if ti.static(flow):
                ee = eps - self.tri_plastic[t]
                dev = ee - 0.5 * ee.trace() * eye
                limit = 2.0 * (ys + hard * self.tri_plastic_acc[t])  # eps = 2 E
                norm = dev.norm()
                if norm > limit:
                    step = (norm - limit) / norm * dev
                    self.tri_plastic[t] += step
                    self.tri_plastic_acc[t] += 0.5 * step.norm()
            eps = eps - self.tri_plastic[t]
        sigma = lam * eps.trace() * eye + 2.0 * mu * eps + phi * nu.trace() * eye + 2.0 * psi * nu  # eqs. 10-11
        return f, sigma

    @ti.func
    def _node(self, state: ti.template(), i, toughness):
        """Gather particle i's element forces, build its separation tensor (eq. 17), record a crack candidate."""
        sp = ti.Vector.zero(self.real, 3)
        sm = ti.Vector.zero(self.real, 3)
        plus_norms = ti.cast(0.0, self.real)
        for a in range(self.inc_start[i], self.inc_start[i + 1]):
            e = self.inc_entry[a]
            sp += self.tri_fplus[e]
            if ti.static(self.cracks):
                sm += self.tri_fminus[e]
                plus_norms += self.tri_fplus[e].norm()
        self.particle_force[i] = sp + sm
        if ti.static(self.cracks):
            self._candidate(state, i, sp, sm, plus_norms, toughness)

    @ti.func
    def _candidate(self, state: ti.template(), i, sp, sm, plus_norms, toughness):
        """Node i's crack test from the sums of its f+ (sp), f- (sm) and |f+| (plus_norms)."""
        # Weyl: eq. 17's largest eigenvalue <= 1/2 (sum |f+| + |sum f-|) (m(a) has the one eigenvalue |a|, and the
        # other two terms are negative semi-definite); most nodes stop here, before the 3x3 tensor is built
        weyl = 0.5 * (plus_norms + sm.norm())
        if not state.particle_pinned[i]:
            ti.atomic_max(self.bound_peak[None], weyl)
        if weyl > toughness and not state.particle_pinned[i]:
            self._separation(i, sp, sm, toughness)

    @ti.func
    def _separation(self, i, sp, sm, toughness):
        """eq. 17 for node i (sp, sm: the sums of its f+ and f-), and its crack candidate if over ``toughness``."""
        mp = ti.Matrix.zero(self.real, 3, 3)
        mm = ti.Matrix.zero(self.real, 3, 3)
        for a in range(self.inc_start[i], self.inc_start[i + 1]):
            e = self.inc_entry[a]
            mp += m_of(self.tri_fplus[e])
            mm += m_of(self.tri_fminus[e])
        self._record(i, 0.5 * (-m_of(sp) + mp + m_of(sm) - mm), toughness)  # eq. 17

    @ti.func
    def _record(self, i, zeta, toughness):
        """Node i's separation tensor zeta (3x3): a crack candidate when its largest eigenvalue exceeds toughness."""
        bound = ti.max(zeta[0, 0] + ti.abs(zeta[0, 1]) + ti.abs(zeta[0, 2]),
                       zeta[1, 1] + ti.abs(zeta[0, 1]) + ti.abs(zeta[1, 2]),
                       zeta[2, 2] + ti.abs(zeta[0, 2]) + ti.abs(zeta[1, 2]))  # Gershgorin: >= every eigenvalue
        if bound > toughness:
            w, vec = sym_eig3(ti.cast(zeta, ti.f32))
            k1 = 0 if w[0] >= w[1] and w[0] >= w[2] else (1 if w[1] >= w[2] else 2)
            k2 = (k1 + 1) % 3 if w[(k1 + 1) % 3] >= w[(k1 + 2) % 3] else (k1 + 2) % 3
            if w[k1] > toughness:
                slot = ti.atomic_add(self.event_count[None], 1)
                if slot < self.max_events:
                    self.event_node[slot] = i
                    self.event_value[slot] = w[k1]
                    self.event_normal[slot] = canonical(ti.Vector([vec[0, k1], vec[1, k1], vec[2, k1]]))
                    self.event_value2[slot] = w[k2]
                    self.event_normal2[slot] = canonical(ti.Vector([vec[0, k2], vec[1, k2], vec[2, k2]]))

    @ti.kernel
    def _compute(self, model: ti.template(), state: ti.template(), lam: ti.f64, mu: ti.f64, phi: ti.f64,
                 psi: ti.f64, toughness: ti.f64, yield_strain: ti.f64, hardening: ti.f64):
        self.event_count[None] = 0
        self.bound_peak[None] = 0.0
        r = self.real
        # on GPU backends over the capacity, the headroom skipped (physics/loops.py); the element loop makes no
        # atomic operation (each thread writes its own triangle's rows), so it takes wide blocks; the node loop's
        # candidates take slots after divergent CSR loops (not what runtime's wide-block check covers): narrow ones
        ti.loop_config(serialize=self.serial, block_dim=ti.static(wide_block()))
        for t in range(span(self.live_triangles[None], self.t_cap)):
            if past(t, self.live_triangles[None]):
                continue
            if self.tri_area[t] > 0:
                self._element(model, state, t, ti.cast(lam, r), ti.cast(mu, r), ti.cast(phi, r), ti.cast(psi, r),
                              ti.cast(yield_strain, r), ti.cast(hardening, r))
        ti.loop_config(serialize=self.serial_nodes)
        for i in range(span(self.live_particles[None], self.n_cap)):
            if past(i, self.live_particles[None]):
                continue
            self._node(state, i, ti.cast(toughness, r))

    @ti.kernel
    def paint(self, view: ti.template(), color: ti.types.vector(3, ti.f32)):
        """Render: display vertices of particles on a crack take ``color`` (reads fracture fields, writes the view)."""
        for vtx in range(view.n_vertices):
            if self.particle_crack[view.vertex_particle[vtx]]:
                view.vertex_color[vtx] = color


@ti.kernel
def _split_kernel(sig: ti.template(), plus: ti.template(), minus: ti.template(), n: ti.i32):
    for i in range(n):
        plus[i], minus[i] = split_stress(sig[i])


@ti.kernel
def _eig_kernel(a: ti.template(), w: ti.template(), v: ti.template(), n: ti.i32):
    for i in range(n):
        w[i], v[i] = sym_eig3(a[i])


def _run_matrix_kernel(kernel, inputs: np.ndarray, out_shapes: list[tuple]) -> list[np.ndarray]:
    """Run ``kernel`` over a batch of f32 matrices (tests and diagnostics), freeing its fields after."""
    n = len(inputs)
    g = FieldGroup()
    src = g.matrix(inputs.shape[1], inputs.shape[2], ti.f32, n)
    outs = [g.matrix(*shape, ti.f32, n) if len(shape) == 2 else g.vector(shape[0], ti.f32, n) for shape in out_shapes]
    g.finalize()
    try:
        src.from_numpy(inputs.astype(np.float32))
        kernel(src, *outs, n)
        return [o.to_numpy().astype(np.float64)[:n] for o in outs]
    finally:
        g.destroy()


def eigen_split(sigmas: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """eqs. 12-13 on a batch of symmetric 2x2 stresses (K, 2, 2) through the kernel code: (sigma+, sigma-)."""
    return tuple(_run_matrix_kernel(_split_kernel, np.asarray(sigmas), [(2, 2), (2, 2)]))


def jacobi_eig3(matrices: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The kernel's 3x3 symmetric eigen-decomposition on a batch (K, 3, 3): (eigenvalues (K, 3), vectors (K, 3, 3))."""
    return tuple(_run_matrix_kernel(_eig_kernel, np.asarray(matrices), [(3,), (3, 3)]))
