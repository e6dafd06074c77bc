"""All n substeps of a step(n), every phase, in one serialized Taichi kernel: for small scenes.

A parallel top-level loop costs about 15-20 us of thread wake-up and a kernel call about 15-26 us from Python
(DESIGN.md "Performance facts"); an explicit step of kick + drift + strain limit + plasticity + walls is then
4 launches and 5 parallel loops, which drowns a scene of a few thousand springs. Here the phases run in the
solver's order, with the same ti.func bodies as their own kernels, inside one serial loop over the substeps:
one launch per step(n), no wake-ups, and the serial loop's adds need no atomics, so the spring forces are
scattered (each spring evaluated once, added to both ends) rather than gathered per particle (each twice). The
solver uses this below :data:`SERIAL_SPRINGS`.

CPU backends only (``crushfx.runtime.serial_ok()``): on a GPU backend the whole kernel is one GPU thread, and on
Vulkan (lavapipe measured) a long-running single invocation is cut short without an error, so only the first few
substeps take effect (issue #13: 1.08 mm of the 8.96 mm a free ball travels in a frame).
"""


import taichi as ti

from crushfx.physics import diagnostics
from crushfx.physics.forces import pair_force

# Fewer springs than this: the serialized frame. Its scatter evaluates each spring once where the parallel gather
# evaluates it twice (1.5x less time than a one-thread gather, BENCHMARKS.md "Throughput"), so the parallel step
# pays only where its threads speed the gather up by more than that: on the 2-core machine measured, nowhere up to
# 2.4M springs (400k vertices), hence a bound above that; more cores were not measured. By scene size only: a
# choice by thread count would change the round-off with it (tests/test_reliability.py).
SERIAL_SPRINGS = 4_000_000
GATHER_SERIAL_SPRINGS = 30_000  # the same for fracture's serialized frame (measured when it still gathered)


@ti.data_oriented
class SerialFrame:
    """Runs ``integrator`` (an explicit one, its walls fused or not) then the optional phases, n times."""

    def __init__(self, integrator, strain_limit=None, plasticity=None, walls=None):
        self.integrator, self.strain_limit, self.plasticity, self.walls = integrator, strain_limit, plasticity, walls
        # compile-time switches; walls here only when the integrator's drift does not already raycast
        self.has_strain = strain_limit is not None
        self.has_plastic = plasticity is not None
        self.has_walls = walls is not None and not integrator.has_walls
        self.sweeps = strain_limit.iterations if self.has_strain else 0
        self.moves_after = self.has_strain or self.has_walls  # a phase after the integrator moves particles
        self.serial = True  # for the solver: advance_contact runs self-contact inside the frame
        self.health = None  # (first non-finite particle or N, largest speed m/s) after advance, for the solver
        # what advance needs, in one attribute: each attribute read of a data-oriented object costs about 0.5 us
        self._call = (self._frame, integrator.START_KICK, strain_limit, plasticity)

    def advance(self, n: int, dt: float, damping: float, t0: float, restart: bool) -> int:
        """n steps of dt (s) from time t0; returns the kernel launches (1). The same kernel checks the state it
        leaves: :attr:`health` is then diagnostics.health's (first non-finite particle or N, largest speed m/s)."""
        # read from the phases on every call: the window tunes max_strain, yield_strain and hardening live
        frame, start_kick, sl, pl = self._call
        self.health = frame(dt, damping, t0, n, start_kick if restart else 1.0,
                            sl.max_strain if sl is not None else 0.0, pl.yield_strain if pl is not None else 0.0,
                            pl.hardening if pl is not None else 0.0)
        return 1

    def advance_contact(self, contact, n: int, dt: float, damping: float, t0: float, restart: bool) -> int:
        """Up to n steps, each followed by ``contact``'s phase (SelfContact.substep), in one kernel that stops after
        the first step whose contact phase asks for a detection; returns the steps done (physics/integrators/xpbd.py
        XPBD.advance_contact, the same contract). ``restart``: the first step is a run's first (its restart kick)."""
        sl, pl = self.strain_limit, self.plasticity
        kick0 = self.integrator.START_KICK if restart else 1.0
        self._frame_contact(self.integrator.model, self.integrator.state, self.integrator.external, contact, dt,
                            damping, t0, n, kick0, sl.max_strain if self.has_strain else 0.0,
                            pl.yield_strain if self.has_plastic else 0.0, pl.hardening if self.has_plastic else 0.0,
                            contact.thickness, contact.friction, contact.far)
        return contact.done[None]

    @ti.kernel
    def _frame(self, dt: ti.f64, damping: ti.f64, t0: ti.f64, n: ti.i32, kick0: ti.f64, max_strain: ti.f64,
               yield_strain: ti.f64, hardening: ti.f64) -> (ti.i32, ti.f64):
        # parameters come in as f64 arguments: a Python float baked into a kernel would be an f32 literal. The fields'
        # owners are reached through self (one template argument: each one costs microseconds of Python per call).
        model, state, ext = self.integrator.model, self.integrator.state, self.integrator.external
        h, c = ti.cast(dt, model.real), ti.cast(damping, model.real)
        inv_h = ti.cast(1.0 / dt, model.real)
        ms = ti.cast(max_strain, model.real)
        y, hard = ti.cast(yield_strain, model.real), ti.cast(hardening, model.real)
        ti.loop_config(serialize=True)
        for step in range(n):
            kick = ti.cast(kick0 if step == 0 else 1.0, model.real)
            self._step(model, state, ext, h, c, inv_h, ms, y, hard, kick, step == 0 or ti.static(self.moves_after),
                       ti.cast(t0 + (step + 1) * dt, model.real), step == n - 1)
        worst, top = diagnostics.health(model, state, True)  # Solver.check_finite's test, in this launch
        return worst, top

    @ti.kernel
    def _frame_contact(self, model: ti.template(), state: ti.template(), ext: ti.template(), contact: ti.template(),
                       dt: ti.f64, damping: ti.f64, t0: ti.f64, n: ti.i32, kick0: ti.f64, max_strain: ti.f64,
                       yield_strain: ti.f64, hardening: ti.f64, d_: ti.f64, mu_: ti.f64, far_: ti.f64):
        h, c = ti.cast(dt, model.real), ti.cast(damping, model.real)
        inv_h = ti.cast(1.0 / dt, model.real)
        ms = ti.cast(max_strain, model.real)
        y, hard = ti.cast(yield_strain, model.real), ti.cast(hardening, model.real)
        d, mu, far = ti.cast(d_, model.real), ti.cast(mu_, model.real), ti.cast(far_, model.real)
        contact.fused_steps(model, state, self, (ext, h, c, inv_h, ms, y, hard, kick0), n, dt, t0, d, mu, inv_h, far)

    @ti.func
    def _fused_step(self, model: ti.template(), state: ti.template(), step, t, p: ti.template()):
        """One step of advance_contact (SelfContact.fused_steps). The contact phase moves particles: every step
        recomputes the external force (as advance(1) does)."""
        ext, h, c, inv_h, ms, y, hard, kick0 = p
        kick = ti.cast(kick0 if step == 0 else 1.0, model.real)
        self._step(model, state, ext, h, c, inv_h, ms, y, hard, kick, True, t, True)

    @ti.func
    def _step(self, model: ti.template(), state: ti.template(), ext: ti.template(), h, c, inv_h, ms, y, hard, kick,
              forces, t, last):
        """One step ending at time t, every phase; ``forces``: recompute the external force first; ``last``: the last
        step of the kernel (when no later phase reads particle_x_prev, only that step stores it)."""
        it = self.integrator
        if forces:  # particle_v_next accumulates each particle's force (N)
            for i in range(model.n_particles):
                state.particle_v_next[i] = it._external(model, ext, i, state.particle_x[i], state.particle_v[i])
        for s in range(model.n_springs):  # scattered: each spring once, plain adds in this serial loop
            ij = model.spring_ends[s]
            magnitude, u = pair_force(model, state, c, s)
            state.particle_v_next[ij[0]] += magnitude * u
            state.particle_v_next[ij[1]] += magnitude * -u
        for i in range(model.n_particles):
            x0, v0 = state.particle_x[i], state.particle_v[i]
            x, v = it._move(model, state, i, x0, v0, state.particle_v_next[i], h, kick, t)
            state.particle_x[i], state.particle_v[i] = x, v
            if ti.static(self.moves_after) or last:  # the raycast got x0 itself; a later phase reads x_prev
                state.particle_x_prev[i] = x0
            # the next step's external force, while (x, v) are at hand; a later phase may move them: then the
            # loop above recomputes it
            state.particle_v_next[i] = it._external(model, ext, i, x, v)
        if ti.static(self.has_strain):
            for _sweep in range(self.sweeps):
                for s in range(model.n_springs):
                    self.strain_limit.project(model, state, s, inv_h, ms)
        if ti.static(self.has_plastic):
            for s in range(model.n_springs):
                self.plasticity.yield_spring(model, state, s, y, hard)
        if ti.static(self.has_walls):
            for i in range(model.n_particles):
                self.walls.collide(state, i, t, h)
