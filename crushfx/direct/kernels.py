"""Kernels of the direct model: centroid, push (into the deformed buffer), clamp (into the display buffer).

One update (seed 000, Approach 2), d the unit force direction, C the centroid of the deformed buffer D:

  q = D_i - C,  h = -q . d (how far the vertex sits on the side the force comes from: the inner-product filter),
  lateral part l = q + h d, rho = |l|;
  push weight   w = exp(-(rho / R)^2) * clamp(h / R, 0, 1)      R = radius of impact: vertices near the force
                                                                 axis through C, on the impact side, move most;
  D_i += strength * dt * w * (d + bulge * l / rho + noise * n_i)  n_i the seeded noise vector of particle i.

The display buffer is derived, never fed back (the feedback loop the seed diagnosed):
  r = mask * (D_i - X0_i)   (optionally only (r . d) d),   x = |r| / max_deviation,
  display_i = X0_i + max_deviation * f(x) * r / |r|,   f(x) = x / sqrt(c + x^2) | tanh(x / sqrt(c)) | sin(c x),
so |display_i - X0_i| = max_deviation * |f(x)| <= max_deviation for every f.
"""

import taichi as ti

from crushfx import runtime
from crushfx.config import Clamp


def wide(real):
    """The type (``model.wide``) the weights and clamp factors are evaluated in: f64 where the backend has 64-bit
    floats with transcendentals (CPU, CUDA), else the model's own (Taichi's SPIR-V code has no f64 exp, sin, tanh)."""
    return ti.f64 if runtime.f64_ok() else real


@ti.func
def clamp_factor(x, c, kind: ti.template()):
    """f(x) for x = |r| / max_deviation >= 0; |f| <= 1 for every kind."""
    f = x / ti.sqrt(c + x * x)  # seed 000: x / sqrt(c + x^2) -> 1 as x -> inf
    if ti.static(kind == Clamp.TANH):
        f = ti.tanh(x / ti.sqrt(c))
    elif ti.static(kind == Clamp.SIN):
        f = ti.sin(c * x)  # the seed's "bobbing cube"
    return f


@ti.kernel
def centroid(model: ti.template(), state: ti.template()):
    """state.centroid = mean of the deformed buffer. Serial, so the sum (and every frame) is bit-reproducible."""
    s = ti.Vector.zero(model.real, 3)
    ti.loop_config(serialize=True)
    for i in range(model.n_particles):
        s += state.particle_deformed[i]
    state.centroid[None] = s / ti.max(model.n_particles, 1)


CENTROID_BLOCK = 256  # particles per block of :func:`centroid_blocked`


@ti.kernel
def centroid_blocked(model: ti.template(), state: ti.template(), blocks: ti.template()):
    """GPU backends (runtime.serial_ok() false): the same mean summed in fixed blocks of CENTROID_BLOCK particles
    by a parallel loop into ``blocks`` (B, 3), then the blocks in order: reproducible, no single-thread pass."""
    for b in range(blocks.shape[0]):
        s = ti.Vector.zero(model.real, 3)
        for i in range(b * CENTROID_BLOCK, ti.min((b + 1) * CENTROID_BLOCK, model.n_particles)):
            s += state.particle_deformed[i]
        blocks[b] = s
    total = ti.Vector.zero(model.real, 3)
    ti.loop_config(serialize=True)
    for b in range(blocks.shape[0]):
        total += blocks[b]
    state.centroid[None] = total / ti.max(model.n_particles, 1)


@ti.kernel
def push(model: ti.template(), state: ti.template(), d: ti.types.vector(3, ti.f64), step: ti.f64, radius: ti.f64,
         bulge: ti.f64, noise: ti.f64):
    """Move the deformed buffer one update: ``step`` = strength * dt (m), ``d`` unit direction, see module doc."""
    dr = ti.cast(d, model.real)
    c = state.centroid[None]
    rw = ti.cast(radius, model.wide)
    for i in range(model.n_particles):
        q = state.particle_deformed[i] - c
        h = -q.dot(dr)  # > 0 on the side the force comes from
        lat = q + h * dr
        rho = lat.norm()
        w = ti.exp(-(rho / rw) ** 2) * ti.math.clamp(h / rw, 0.0, 1.0)
        side = ti.Vector.zero(model.real, 3)
        if rho > 1e-12:
            side = lat / rho  # squashed material spreads away from the force axis
        delta = dr + ti.cast(bulge, model.real) * side + ti.cast(noise, model.real) * model.particle_noise[i]
        state.particle_deformed[i] += ti.cast(step * w, model.real) * delta


@ti.kernel
def display(model: ti.template(), state: ti.template(), kind: ti.template(), c: ti.f64, max_dev: ti.f64,
            mask: ti.types.vector(3, ti.f64), d: ti.types.vector(3, ti.f64), along: ti.i32, color_scale: ti.f64):
    """Fill the display buffer and the per-particle deviation from the deformed buffer (read only)."""
    m = ti.cast(mask, model.real)
    dr = ti.cast(d, model.real)
    cw, md = ti.cast(c, model.wide), ti.cast(max_dev, model.wide)
    for i in range(model.n_particles):
        x0 = model.particle_x0[i]
        r = m * (state.particle_deformed[i] - x0)
        if along:
            r = r.dot(dr) * dr
        n = r.norm()
        out = x0
        if n > 0:
            out = x0 + ti.cast(md * clamp_factor(n / md, cw, kind), model.real) * (r / n)
        state.particle_x[i] = out
        state.particle_deviation[i] = ti.cast((out - x0).norm() / md * color_scale, model.real)


@ti.kernel
def reset(model: ti.template(), state: ti.template()):
    for i in range(model.n_particles):
        state.particle_deformed[i] = model.particle_x0[i]
        state.particle_x[i] = model.particle_x0[i]
        state.particle_deviation[i] = 0.0


@ti.kernel
def max_deviation(model: ti.template(), state: ti.template()) -> ti.f64:
    """max_i |display_i - X0_i| (m)."""
    out = ti.cast(0.0, ti.f64)
    for i in range(model.n_particles):
        ti.atomic_max(out, ti.cast((state.particle_x[i] - model.particle_x0[i]).norm(), ti.f64))
    return out


@ti.kernel
def all_finite(model: ti.template(), state: ti.template()) -> ti.i32:
    ok = 1
    for i in range(model.n_particles):
        for k in ti.static(range(3)):
            v = state.particle_deformed[i][k]
            # NaN, Inf (or far outside any scene); not "v != v", which fast math folds to False
            if not ti.abs(v) < 1e30:
                ti.atomic_min(ok, 0)
    return ok
