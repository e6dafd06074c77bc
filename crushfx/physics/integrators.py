"""Time integrators. Each is one kernel per solver step; the solver picks one by :class:`Integrator`.

Symplectic (semi-implicit) Euler:  v' = v + dt (f(x, v) / m),  x' = x + dt v'.
Pinned particles are kinematic: v' = the pin velocity, whatever the forces.
"""


import taichi as ti

from crushfx.physics.forces import ExternalForces, spring_force


@ti.data_oriented
class SymplecticEuler:
    """Forces + velocity update in one gather loop, then positions in a second loop (the second loop must not
    start before every particle has read its neighbours' old state)."""

    def __init__(self, model, state, external: ExternalForces):
        self.model, self.state, self.external = model, state, external

    def step(self, dt: float, damping: float) -> None:
        self._step(self.model, self.state, self.external, dt, damping)

    @ti.kernel
    def _step(self, model: ti.template(), state: ti.template(), ext: ti.template(), dt: ti.f64, damping: ti.f64):
        h = ti.cast(dt, model.real)
        c = ti.cast(damping, model.real)
        for i in range(model.n_particles):
            if state.particle_pinned[i]:
                state.particle_v_next[i] = state.particle_pin_velocity[i]
            else:
                x, v, m = state.particle_x[i], state.particle_v[i], model.particle_mass[i]
                f = spring_force(model, state, c, i) + ext.force(i, x, v, m)
                state.particle_v_next[i] = v + h * f * model.particle_inv_mass[i]
        for i in range(model.n_particles):
            v = state.particle_v_next[i]
            state.particle_x_prev[i] = state.particle_x[i]
            state.particle_v[i] = v
            state.particle_x[i] += h * v
