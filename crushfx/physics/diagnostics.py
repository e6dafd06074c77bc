"""Reductions over the body for stats and safety checks (called once per frame, never per particle in Python)."""


import taichi as ti

from crushfx.physics import forces

LARGE = 1e30  # a coordinate or speed beyond this is treated as non-finite (float32 overflows near 3e38)


@ti.func
def _finite3(a) -> ti.i32:
    return ti.abs(a[0]) < LARGE and ti.abs(a[1]) < LARGE and ti.abs(a[2]) < LARGE  # False for NaN too


@ti.func
def _first_nonfinite(model: ti.template(), state: ti.template()) -> ti.i32:
    worst = model.n_particles
    for i in range(model.n_particles):
        if not (_finite3(state.particle_x[i]) and _finite3(state.particle_v[i])):
            ti.atomic_min(worst, i)
    return -1 if worst == model.n_particles else worst


@ti.kernel
def first_nonfinite(model: ti.template(), state: ti.template()) -> ti.i32:
    """Lowest particle index whose position or velocity is not finite, or -1."""
    return _first_nonfinite(model, state)


@ti.func
def health(model: ti.template(), state: ti.template(), serial: ti.template()):
    """(lowest particle index whose position or velocity is not finite, or model.n_particles when none; largest
    finite particle speed, m/s, as f64): :func:`first_nonfinite` and :func:`max_speed` in one pass. ``serial``: the
    loop is serialized (inside the serialized frame kernel, which returns these with its step, no extra launch)."""
    worst = model.n_particles
    top = ti.cast(0.0, ti.f64)
    if ti.static(serial):
        ti.loop_config(serialize=True)
    for i in range(model.n_particles):
        v = state.particle_v[i]
        if not (_finite3(state.particle_x[i]) and _finite3(v)):
            ti.atomic_min(worst, i)
        s = ti.cast(v.norm(), ti.f64)
        if s < LARGE:
            ti.atomic_max(top, s)
    return worst, top


@ti.kernel
def health_check(model: ti.template(), state: ti.template()) -> (ti.i32, ti.f64):
    """:func:`health` as one kernel (one parallel pass), for steps that do not return it themselves."""
    worst, top = health(model, state, False)
    return worst, top


@ti.kernel
def spring_strain_stats(model: ti.template(), state: ti.template()) -> ti.types.vector(3, ti.f64):
    """(max |L - Lr| / Lr, max |L - L0| / L0, number of springs that have yielded)."""
    return _spring_strain(model, state)


@ti.kernel
def summary(model: ti.template(), state: ti.template()) -> ti.types.vector(6, ti.f64):
    """``sim.stats()``'s reductions in one launch: (max |L - Lr| / Lr, max |L - L0| / L0, springs yielded, first
    non-finite particle or -1, kinetic energy J, elastic energy J). One kernel compiles once per body where four
    did (about 50-90 ms of CPU each, most of it a fixed cost per kernel); each loop is the one its own kernel runs
    (spring_strain_stats, first_nonfinite, forces.kinetic_energy; the elastic energy's was elastic_energy's),
    so are the values."""
    strain = _spring_strain(model, state)
    bad = _first_nonfinite(model, state)
    kinetic = forces.kinetic(model, state)
    elastic = forces.elastic(model, state)
    return ti.Vector([strain[0], strain[1], strain[2], ti.cast(bad, ti.f64), kinetic, elastic])


@ti.func
def _spring_strain(model: ti.template(), state: ti.template()):
    elastic = ti.cast(0.0, ti.f64)
    total = ti.cast(0.0, ti.f64)
    yielded = ti.cast(0.0, ti.f64)
    for s in range(model.n_springs):
        ij = model.spring_ends[s]
        length = ti.cast((state.particle_x[ij[1]] - state.particle_x[ij[0]]).norm(), ti.f64)
        lr = ti.cast(state.spring_rest_length[s], ti.f64)
        l0 = ti.cast(model.spring_rest_length0[s], ti.f64)
        if lr > 1e-12:
            ti.atomic_max(elastic, ti.abs(length - lr) / lr)
        if l0 > 1e-12:
            ti.atomic_max(total, ti.abs(length - l0) / l0)
        if state.spring_plastic_strain[s] > 0:
            yielded += 1.0
    return ti.Vector([elastic, total, yielded])


@ti.kernel
def max_speed(model: ti.template(), state: ti.template()) -> ti.f64:
    """Largest particle speed, m/s (non-finite speeds are left to first_nonfinite)."""
    top = ti.cast(0.0, ti.f64)
    for i in range(model.n_particles):
        s = ti.cast(state.particle_v[i].norm(), ti.f64)
        if s < LARGE:
            ti.atomic_max(top, s)
    return top
