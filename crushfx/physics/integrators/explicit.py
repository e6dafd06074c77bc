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
One step is one kernel of one parallel loop: each particle gathers, kicks, drifts (and, when the solver has no
position phase between steps, no strain limit, no plasticity, runs the wall raycast) reading one pair of
double-buffered position/velocity fields and writing the other (advance). Small scenes run all n substeps, every
phase included, in one serialized kernel instead, springs scattered (physics/integrators/frame.py, which reuses
the per-phase _kick and _drift below for fracture's frame).
"""


import taichi as ti

from crushfx.physics.forces import ExternalForces, gather_force, spring_force


@ti.data_oriented
class SymplecticEuler:
    """Kick (forces + velocity, gathered per particle), drift (positions; + walls when fused), in one loop that
    reads one buffer and writes the other (every particle must read its neighbours' old state).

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
        """n steps of dt (s) from time t0; ``restart``: the first is a (re)start. Returns the kernel launches (n).

        Double-buffered: the steps alternate (particle_x, particle_v) -> (particle_x_prev, particle_v_next) and
        back, so after an even number of steps the state is in place and particle_x_prev holds the positions
        before the last step, as every other phase expects; an odd run's last kernel swaps the two back."""
        kick0 = self.START_KICK if restart else 1.0
        st = self.state
        a, b = (st.particle_x, st.particle_v), (st.particle_x_prev, st.particle_v_next)
        for s in range(n):
            src, dst = (a, b) if s % 2 == 0 else (b, a)
            self._step(self.model, st, self.external, *src, *dst, dt, damping, t0 + (s + 1) * dt,
                       kick0 if s == 0 else 1.0, s == n - 1 and n % 2 == 1)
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
            self.walls.collide(state, i, t, h)

    @ti.func
    def _advance(self, model: ti.template(), state: ti.template(), ext: ti.template(), xs: ti.template(),
                 vs: ti.template(), xd: ti.template(), vd: ti.template(), i, h, c, kick, t):
        """Particle i's whole step from buffers (xs, vs) into (xd, vd): kick, drift, walls when fused."""
        x0, v0 = xs[i], vs[i]
        f = gather_force(model, state, xs, vs, c, i, self._external(model, ext, i, x0, v0))
        xd[i], vd[i] = self._move(model, state, i, x0, v0, f, h, kick, t)

    @ti.func
    def _external(self, model: ti.template(), ext: ti.template(), i, x, v):
        """External (+ extra) force (N) on particle i at (x, v)."""
        f = ext.force(i, x, v, model.particle_mass[i])
        if ti.static(self.has_extra):
            f += self.extra_force[i]
        return f

    @ti.func
    def _move(self, model: ti.template(), state: ti.template(), i, x0, v0, f, h, kick, t):
        """Particle i from (x0, v0) under the total force f (N): kick, drift, walls when fused; returns (x, v).
        A pinned particle moves at its pin velocity, whatever f."""
        pinned = state.particle_pinned[i]
        v = v0 + kick * h * f * model.particle_inv_mass[i]
        if pinned:
            v = state.particle_pin_velocity[i]
        x = x0 + h * v
        if ti.static(self.has_walls):
            if not pinned:
                x, v = self.walls.raycast(x, v, x0, t, h)
        return x, v

    @ti.kernel
    def _step(self, model: ti.template(), state: ti.template(), ext: ti.template(), xs: ti.template(),
              vs: ti.template(), xd: ti.template(), vd: ti.template(), dt: ti.f64, damping: ti.f64, t: ti.f64,
              kick: ti.f64, swap: ti.template()):
        """One step in one parallel loop, (xs, vs) -> (xd, vd) (DESIGN.md: fusing kick and drift into one loop is
        worth 1.7x at 100k vertices); ``swap``: then exchange the two buffers (an odd run's last step)."""
        h, c = ti.cast(dt, model.real), ti.cast(damping, model.real)
        for i in range(model.n_particles):
            self._advance(model, state, ext, xs, vs, xd, vd, i, h, c, ti.cast(kick, model.real),
                          ti.cast(t, model.real))
        if ti.static(swap):  # the new state is in (x_prev, v_next), the old positions in x
            for i in range(model.n_particles):
                x_new = state.particle_x_prev[i]
                state.particle_x_prev[i] = state.particle_x[i]
                state.particle_x[i] = x_new
                state.particle_v[i] = state.particle_v_next[i]


@ti.data_oriented
class Verlet(SymplecticEuler):
    """Position (Stoermer) Verlet, see the module docstring: a half kick at a (re)start, then full kicks."""

    START_KICK = 0.5
