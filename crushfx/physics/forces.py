"""Internal and external forces, as Taichi functions the integrator inlines.

Spring force (DESIGN.md contract), on particle i from spring (i, j) with unit d = (x_i - x_j) / L:
    f_i = -k (L - Lr) d - c ((v_i - v_j) . d) d
gathered per particle over the CSR adjacency (each spring is evaluated at both ends, no atomics), or, in a serial
loop, scattered from each spring once to its two ends (pair_force).
"""


import numpy as np
import taichi as ti

from crushfx.physics.fields import FieldGroup, write_fields


@ti.data_oriented
class ExternalForces:
    """Uniform acceleration (gravity + the user's push, m/s^2) and one picked particle pulled by a spring toward
    a target point (the mouse drag: a force, not a teleport)."""

    def __init__(self, real, gravity=(0.0, 0.0, 0.0), uploads=None):
        """``gravity`` (3,) m/s^2: the first ``accel``; nothing picked. ``uploads``: queued there (physics/fields.py
        Uploads; a Python-scope ``field[None] = ...`` compiles an accessor per field)."""
        g = self.fields = FieldGroup()
        self.accel = g.vector(3, real)  # gravity + push, m/s^2
        self.pick_index = g.scalar(ti.i32)  # -1: nothing picked
        self.pick_target = g.vector(3, real)  # m
        self.pick_stiffness = g.scalar(real)  # N/m
        self.pick_damping = g.scalar(real)  # N s/m
        g.finalize()
        write_fields([self.accel, self.pick_index], [np.asarray(gravity, float), -1], uploads)

    @ti.func
    def force(self, i, x, v, mass):
        """External force (N) on particle i at position x with velocity v."""
        f = mass * self.accel[None]
        if i == self.pick_index[None]:
            f += self.pick_stiffness[None] * (self.pick_target[None] - x) - self.pick_damping[None] * v
        return f


@ti.func
def spring_force(model: ti.template(), state: ti.template(), damping, i):
    """Sum of spring forces (N) on particle i, gathered over its adjacency list."""
    return gather_force(model, state, state.particle_x, state.particle_v, damping, i,
                        ti.Vector.zero(model.real, 3))


@ti.func
def gather_force(model: ti.template(), state: ti.template(), xs: ti.template(), vs: ti.template(), damping, i, f0):
    """f0 (N) plus the spring forces on particle i at positions ``xs`` and velocities ``vs`` ((N,) vector fields:
    the state's own, or the other buffer of a double-buffered step), gathered over its adjacency list."""
    xi = xs[i]
    vi = vs[i]
    f = f0
    for a in range(model.adj_start[i], model.adj_start[i + 1]):
        j = model.adj_other[a]
        rest, k = ti.cast(0.0, model.real), ti.cast(0.0, model.real)
        if ti.static(model.static_rest):  # copies in adjacency order: no lookup through the spring index
            rest, k = model.adj_rest[a], model.adj_stiffness[a]
        else:
            s = model.adj_spring[a]
            rest, k = state.spring_rest_length[s], model.spring_stiffness[s]
        d = xs[j] - xi  # points from i to j
        length = d.norm()
        if length > 1e-12:
            n = d / length
            f += (k * (length - rest) + damping * (vs[j] - vi).dot(n)) * n
    return f


@ti.func
def pair_force(model: ti.template(), state: ti.template(), damping, s):
    """Spring s = (i, j) as (magnitude (N), unit n from i to j): its force is magnitude * n on i and
    magnitude * (-n) on j. The scatter form, each spring evaluated once (the serialized frame adds both with
    plain adds). It sums in another order than the gather: the two forms agree to round-off, not bit for bit
    (tests/test_reference_forms.py), so the solver picks one by scene size only, never by thread count."""
    ij = model.spring_ends[s]
    d = state.particle_x[ij[1]] - state.particle_x[ij[0]]  # points from i to j
    length = d.norm()
    n = ti.Vector.zero(model.real, 3)
    magnitude = ti.cast(0.0, model.real)
    if length > 1e-12:
        n = d / length
        dv = state.particle_v[ij[1]] - state.particle_v[ij[0]]
        magnitude = model.spring_stiffness[s] * (length - state.spring_rest_length[s]) + damping * dv.dot(n)
    return magnitude, n


@ti.kernel
def kinetic_energy(model: ti.template(), state: ti.template()) -> ti.f64:
    """Sum over particles of 1/2 m |v|^2, J."""
    return kinetic(model, state)


@ti.func
def elastic(model: ti.template(), state: ti.template()):
    """Sum over springs of 1/2 k (L - Lr)^2, J (f64): stats()' elastic energy (diagnostics.summary)."""
    e = ti.cast(0.0, ti.f64)
    for s in range(model.n_springs):
        ij = model.spring_ends[s]
        length = (state.particle_x[ij[1]] - state.particle_x[ij[0]]).norm()
        stretch = ti.cast(length - state.spring_rest_length[s], ti.f64)
        e += 0.5 * ti.cast(model.spring_stiffness[s], ti.f64) * stretch * stretch
    return e


@ti.func
def kinetic(model: ti.template(), state: ti.template()):
    """:func:`kinetic_energy`'s sum, J (f64)."""
    e = ti.cast(0.0, ti.f64)
    for i in range(model.n_particles):
        e += 0.5 * ti.cast(model.particle_mass[i] * state.particle_v[i].norm_sqr(), ti.f64)
    return e

