"""Explicit time integrators; the solver picks one by :class:`Integrator` (implicit Euler: implicit.py).

Symplectic (semi-implicit) Euler, step h:   v' = v + h f(x, v) / m,   x' = x + h v'.
Position (Stoermer) Verlet:                 x' = 2 x - x_prev + h^2 f(x, v) / m,
    with x - x_prev held as h v, v = (x_n - x_{n-1}) / h the half-step velocity (walls, the strain limit and pins
    edit v, which edits x_prev consistently; damping sees that v). Written as v' = v + h a, x' = x + h v' it is the
    arithmetic of symplectic Euler; it differs at a (re)start, where it kicks by h / 2 (x_1 = x_0 + h v_0 +
    h^2 a_0 / 2, the Taylor start), which makes it second order where symplectic Euler, taking v_0 as v_{1/2}, is
    first order (tests/test_integrators.py measures both).
Pinned particles are kinematic: v' = the pin velocity, whatever the forces.

Speed (DESIGN.md "Performance facts"): forces are a per-particle gather over the CSR adjacency (no atomics).
One step is one kernel of two parallel loops (kick, then drift); when the solver has no position phase between
steps (no strain limit, no plasticity) the wall raycast is fused into the drift loop. Small scenes run all n
substeps, every phase included, in one serialized kernel instead (physics/integrators/frame.py).
"""


import taichi as ti

from crushfx.physics.forces import ExternalForces, spring_force


@ti.data_oriented
class SymplecticEuler:
    """Kick (forces + velocity, gathered per particle into v_next), then drift (positions; + walls when fused).
    The drift loop must not start before every particle has read its neighbours' old state, hence two loops.

    ``walls``: a WallSet whose raycast runs inside the drift (the solver passes it only when nothing runs between
    integrate and walls). ``extra_force``: an optional (N,) vector field of forces (N) added to every particle,
    e.g. fracture's element forces; it must be set before the first step (kernels compile it in)."""

    START_KICK = 1.0  # fraction of a kick at a (re)start: symplectic Euler takes v_0 as v_{1/2}
    explicit = True

    def __init__(self, model, state, external: ExternalForces, walls=None, extra_force=None, **_options):
        self.model, self.state, self.external = model, state, external
        self.walls, self.extra_force = walls, extra_force
        self.has_walls, self.has_extra = walls is not None, extra_force is not None  # compile-time switches

    def advance(self, n: int, dt: float, damping: float, t0: float, restart: bool) -> int:
        """n steps of dt (s) from time t0; ``restart``: the first is a (re)start. Returns the kernel launches."""
        kick0 = self.START_KICK if restart else 1.0
        for s in range(n):
            self._step(self.model, self.state, self.external, dt, damping, t0 + (s + 1) * dt, kick0 if s == 0 else 1.0)
        return n

    @ti.func
    def _kick(self, model: ti.template(), state: ti.template(), ext: ti.template(), i, h, c, kick):
        if state.particle_pinned[i]:
            state.particle_v_next[i] = state.particle_pin_velocity[i]
        else:
            x, v, m = state.particle_x[i], state.particle_v[i], model.particle_mass[i]
            f = spring_force(model, state, c, i) + ext.force(i, x, v, m)
            if ti.static(self.has_extra):
                f += self.extra_force[i]
            state.particle_v_next[i] = v + kick * h * f * model.particle_inv_mass[i]

    @ti.func
    def _drift(self, state: ti.template(), i, h, t):
        v = state.particle_v_next[i]
        state.particle_x_prev[i] = state.particle_x[i]
        state.particle_v[i] = v
        state.particle_x[i] += h * v
        if ti.static(self.has_walls):
            self.walls.collide(state, i, t)

    @ti.kernel
    def _step(self, model: ti.template(), state: ti.template(), ext: ti.template(), dt: ti.f64, damping: ti.f64,
              t: ti.f64, kick: ti.f64):
        h, c = ti.cast(dt, model.real), ti.cast(damping, model.real)
        for i in range(model.n_particles):
            self._kick(model, state, ext, i, h, c, ti.cast(kick, model.real))
        for i in range(model.n_particles):
            self._drift(state, i, h, ti.cast(t, model.real))


@ti.data_oriented
class Verlet(SymplecticEuler):
    """Position (Stoermer) Verlet, see the module docstring: a half kick at a (re)start, then full kicks."""

    START_KICK = 0.5
