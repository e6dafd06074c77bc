"""Up to n substeps of a fracturing scene in one serialized kernel, stopping after the first with a crack candidate.

The per-substep path (physics/solver.py) launches the element kernel, the integrator's kernel (two parallel loops)
and the phases after it, then reads the 0-D event counter on the host: about 4 launches, 2-4 thread wake-ups and a
device-to-host read per substep, which cost 10-25x the physics of a small sheet. Here the phases run in the
solver's order (element forces, crack test, kick, drift, strain limit, plasticity, walls) inside one serial loop
over the substeps; the loop ends early after a substep that produced a crack candidate, and the host remeshes then
(physics/fracture/phase.py ``remesh``) and calls again for the rest. Steps without a candidate never leave the
device. With self-contact, its phase (SelfContact.substep) runs last in each substep, as in
physics/integrators/frame.py ``advance_contact``, and the loop also ends after a substep that asks for a new
detection (the host detects then).

A serial loop needs no atomics, so forces are scattered, as the spring frame does: each triangle's f+ + f- once
(one product, no tensile/compressive split) and each spring once, added to their corners. The split (eqs. 12-14)
only matters for the crack test, and most nodes are far from cracking: each triangle also adds a bound on
|f+| + |f-| per corner (fem.py ``_element_bounded``) to its nodes, and only the triangles around a node whose
bound reaches the toughness are split and the node tested (fem.py ``_bounded_test``: the per-substep kernel's
values). sheet_tear: 12 of 654 nodes per substep over its 89 frames, 1-2 outside the tear. The sums run in another
order than the per-substep kernels' gathers: the two forms agree to round-off (1e-12 m in float64 through a tear,
the same cracks; tests/test_fracture_frame.py).

Serial loops are a CPU form (one thread, no atomics): the solver picks this only on a CPU arch and for small
meshes (fem.SERIAL_TRIANGLES, frame.GATHER_SERIAL_SPRINGS); elsewhere the per-substep kernels stay in use.
"""

import taichi as ti

from crushfx.physics import diagnostics
from crushfx.physics.forces import pair_force
from crushfx.physics.fracture.fem import BOUND_MARGIN


@ti.data_oriented
class FractureFrame:
    """Runs ``integrator`` (explicit, walls not fused) with ``elements``' forces and the optional phases."""

    def __init__(self, integrator, elements, strain_limit=None, plasticity=None, walls=None, contact=None):
        self.integrator, self.elements = integrator, elements
        self.strain_limit, self.plasticity, self.walls, self.contact = strain_limit, plasticity, walls, contact
        self.has_contact = contact is not None  # compile-time; the solver then runs no separate contact phase
        self.has_strain = strain_limit is not None  # compile-time switches
        self.has_plastic = plasticity is not None
        self.has_walls = walls is not None and not integrator.has_walls
        self.sweeps = strain_limit.iterations if self.has_strain else 0
        # a phase after the integrator moves particles: the external force (which reads x, v) is then taken at the
        # start of each step, else at the end of the move loop, while (x, v) are at hand (as physics/integrators/
        # frame.py does); the same values either way
        self.moves_after = self.has_strain or self.has_walls or self.has_contact
        self.health = None  # (first non-finite particle or N, largest speed m/s) of the state the last call left
        self.candidates = 0  # the crack candidates of the last call's last step (elements.event_count)

    def advance(self, n: int, dt: float, damping: float, t0: float, restart: bool, fc, pc) -> int:
        """Up to n steps of dt (s) from time t0 (``restart``: the first is a (re)start); stops after the first step
        with a crack candidate (``elements.event_count`` > 0). ``fc``, ``pc``: the fracture and plasticity configs.
        Returns the steps run (>= 1 when n >= 1); :attr:`candidates` and :attr:`health` (diagnostics.health, in the
        same launch: the solver's check_finite needs none while no remesh follows) come back with them."""
        kick0 = self.integrator.START_KICK if restart else 1.0
        it, sl, pl, ct = self.integrator, self.strain_limit, self.plasticity, self.contact
        steps, self.candidates, worst, top = self._frame(it.model, it.state, it.external, dt, damping, t0, n, kick0,
                    sl.max_strain if self.has_strain else 0.0, pl.yield_strain if self.has_plastic else 0.0,
                    pl.hardening if self.has_plastic else 0.0,
                    fc.lam, fc.mu, fc.phi, fc.psi, fc.toughness, pc.yield_strain, pc.hardening,
                    ct.thickness if self.has_contact else 0.0, ct.friction if self.has_contact else 0.0,
                    ct.far if self.has_contact else 0.0)
        self.health = (worst, top)
        return steps

    @ti.kernel
    def _frame(self, model: ti.template(), state: ti.template(), ext: ti.template(), dt: ti.f64, damping: ti.f64,
               t0: ti.f64, n: ti.i32, kick0: ti.f64, max_strain: ti.f64, yield_strain: ti.f64, hardening: ti.f64,
               lam: ti.f64, mu: ti.f64, phi: ti.f64, psi: ti.f64, toughness: ti.f64, e_yield: ti.f64, e_hard: ti.f64,
               c_d: ti.f64, c_mu: ti.f64, c_far: ti.f64) -> (ti.i32, ti.i32, ti.i32, ti.f64):
        r = model.real
        h, c, inv_h = ti.cast(dt, r), ti.cast(damping, r), ti.cast(1.0 / dt, r)
        ms, y, hard = ti.cast(max_strain, r), ti.cast(yield_strain, r), ti.cast(hardening, r)
        el = self.elements
        la, mu_, ph, ps = ti.cast(lam, r), ti.cast(mu, r), ti.cast(phi, r), ti.cast(psi, r)
        tough, ey, eh = ti.cast(toughness, r), ti.cast(e_yield, r), ti.cast(e_hard, r)
        step = 0
        clock = t0  # f64, summed per step like the solver's time (the contact phase's clock)
        el.event_count[None] = 0
        go = n > 0
        while go:  # top-level while: serial
            kick = ti.cast(kick0 if step == 0 else 1.0, r)
            self._step(model, state, ext, h, c, kick, ti.cast(t0 + (step + 1) * dt, r),
                       (la, mu_, ph, ps, ey, eh, tough), inv_h, ms, y, hard, step == 0, step == n - 1)
            step += 1
            go = step < n and el.event_count[None] == 0
            if ti.static(self.has_contact):
                clock += dt
                self.contact.substep(model, state, ti.cast(c_d, r), ti.cast(c_mu, r), inv_h, ti.cast(c_far, r),
                                     ti.cast(clock, r))
                go = go and not self.contact.redetect[None]
        worst, top = diagnostics.health(model, state, True)  # Solver.check_finite's test, in this launch
        return step, el.event_count[None], worst, top

    @ti.func
    def _start(self, model: ti.template(), state: ti.template(), ext: ti.template(), i, x, v):
        """A step's start for particle i at (x, v): its external force into particle_v_next, its bound to 0."""
        state.particle_v_next[i] = ext.force(i, x, v, model.particle_mass[i])
        if ti.static(self.elements.cracks):
            self.elements.node_bound[i] = 0.0

    @ti.func
    def _scatter(self, model: ti.template(), state: ti.template(), e, total):
        """Triangle e's force (3x3, column k on corner k) onto its corners' particle_v_next."""
        idx = model.tri_indices[e]
        for k in ti.static(range(3)):
            state.particle_v_next[idx[k]] += ti.Vector([total[0, k], total[1, k], total[2, k]])

    @ti.func
    def _step(self, model: ti.template(), state: ti.template(), ext: ti.template(), h, c, kick, t, mat: ti.template(),
              inv_h, ms, y, hard, first, last):
        """One substep ending at time t (``mat``: lambda, mu, phi, psi, the elements' plastic yield and hardening,
        toughness). Forces are scattered into particle_v_next (serial loop, plain adds): each triangle's f+ + f-
        once, without the split (fem.py _element_bounded), and its corners' crack bounds into node_bound; each spring
        once, to both ends. Then the crack test (fem.py _bounded_test), the kick and drift, and the position phases.
        With toughness = inf (``elements.cracks`` False) no bound is taken and there is no crack test. ``first``: the
        call's first step (the external force and the bounds start here); ``last``: its n-th (the call ends after it;
        it also ends after a step with a candidate)."""
        el, it = self.elements, self.integrator
        la, mu_, ph, ps, ey, eh, tough = mat
        if first or ti.static(self.moves_after):
            for i in range(el.live_particles[None]):  # the headroom past it is inert (pinned at rest)
                self._start(model, state, ext, i, state.particle_x[i], state.particle_v[i])
        for e in range(el.live_triangles[None]):  # physics/fracture/fem.py: eqs. 1-16
            if el.tri_area[e] > 0:
                if ti.static(el.cracks):
                    total, bound = el._element_bounded(model, state, e, la, mu_, ph, ps, ey, eh)
                    self._scatter(model, state, e, total)
                    el._add_bound(model, e, bound)
                else:  # fracture.toughness = inf: no crack test
                    self._scatter(model, state, e, el._element_force(model, state, e, la, mu_, ph, ps, ey, eh))
        for s in range(el.live_springs[None]):
            ij = model.spring_ends[s]
            magnitude, u = pair_force(model, state, c, s)
            state.particle_v_next[ij[0]] += magnitude * u
            state.particle_v_next[ij[1]] += magnitude * -u
        if ti.static(el.cracks):
            el._bounded_test(model, state, mat, BOUND_MARGIN)
        ends = last or el.event_count[None] > 0  # the call's last step: the remesher reads particle_x_prev
        for i in range(el.live_particles[None]):
            x0 = state.particle_x[i]
            x, v = it._move(model, state, i, x0, state.particle_v[i], state.particle_v_next[i], h, kick, t)
            state.particle_x[i], state.particle_v[i] = x, v
            if ti.static(self.moves_after) or ends:
                state.particle_x_prev[i] = x0
            if ti.static(not self.moves_after):  # the next step's start, while (x, v) are at hand
                self._start(model, state, ext, i, x, v)
        if ti.static(self.has_strain):
            for _sweep in range(self.sweeps):
                for s in range(el.live_springs[None]):
                    self.strain_limit.project(model, state, s, inv_h, ms)
        if ti.static(self.has_plastic):
            for s in range(el.live_springs[None]):
                self.plasticity.yield_spring(model, state, s, y, hard)
        if ti.static(self.has_walls):
            for i in range(el.live_particles[None]):
                self.walls.collide(state, i, t, h)
