"""Fields of the direct model (seed 000, Approach 2), grouped by lifetime like the spring model's Model / State.

:class:`DirectModel` holds what never changes: the original positions, the seeded noise vectors, the triangles.
:class:`DirectState` holds the two vertex buffers the seed found necessary, the *deformed* buffer the force
accumulates into and the *display* buffer clamped from it, plus the centroid. Vertices here are welded
particles; every display vertex of a particle reads that particle, so welded groups move together.

Both objects also carry the few names :class:`crushfx.render.view.SceneView` reads from a spring body
(``particle_x``, ``spring_plastic_strain`` through ``adj_start`` / ``adj_spring``, ``tri_indices``): the display
buffer is ``particle_x``, and an identity adjacency (particle i's only "spring" is i) makes the view's damage
colour the per-particle deviation |display - original| / max_deviation.
"""

import numpy as np
import taichi as ti

from crushfx.builder import BodyArrays
from crushfx.physics.fields import FieldGroup, FieldWriter


def noise_vectors(n: int, triangles: np.ndarray, seed: int, smoothing: int) -> np.ndarray:
    """Seeded random deviation directions (n, 3) float64, one per particle, with unit RMS length.

    Gaussian vectors from ``numpy.random.default_rng(seed)``, averaged ``smoothing`` times over each particle's
    1-ring (itself and its edge neighbours in ``triangles`` (T, 3) particle indices), so neighbouring vertices
    crumple together instead of spiking one by one."""
    rng = np.random.default_rng(seed)
    v = rng.normal(size=(n, 3))
    if smoothing and len(triangles):
        e = np.sort(triangles[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2), axis=1)
        e = np.unique(e, axis=0)
        deg = np.bincount(e.ravel(), minlength=n).astype(np.float64) + 1.0
        for _ in range(smoothing):
            acc = v.copy()
            for k in range(3):
                acc[:, k] += np.bincount(e[:, 0], v[e[:, 1], k], n) + np.bincount(e[:, 1], v[e[:, 0], k], n)
            v = acc / deg[:, None]
    rms = float(np.sqrt(np.mean(np.sum(v * v, axis=1)))) or 1.0
    return v / rms


@ti.data_oriented
class DirectModel:
    """Static data. N particles, T triangles; ``real`` is ti.f32 or ti.f64."""

    def __init__(self, arrays: BodyArrays, noise: np.ndarray, real):
        self.real = real
        self.np_real = np.float64 if real == ti.f64 else np.float32
        self.n_particles = n = arrays.n_particles
        self.n_triangles = len(arrays.triangles)
        g = self.fields = FieldGroup()
        self.particle_x0 = g.vector(3, real, n)  # m, the original (rest) positions
        self.particle_noise = g.vector(3, real, n)  # dimensionless, unit RMS
        self.tri_indices = g.vector(3, ti.i32, self.n_triangles)
        self.adj_start = g.scalar(ti.i32, n + 1)  # view adaptor: identity CSR, particle i -> entry i
        self.adj_spring = g.scalar(ti.i32, n)
        g.finalize()
        # one launch (one kernel to compile) for all five, not a from_numpy kernel per field
        FieldWriter([self.particle_x0, self.particle_noise, self.tri_indices, self.adj_start, self.adj_spring]).write(
            [arrays.positions, noise, arrays.triangles, np.arange(n + 1), np.arange(n)])

    def destroy(self) -> None:
        self.fields.destroy()


@ti.data_oriented
class DirectState:
    """The two vertex buffers (N, 3) m, the per-particle deviation (N,) and the centroid (3,) m."""

    def __init__(self, n: int, real):
        g = self.fields = FieldGroup()
        self.particle_deformed = g.vector(3, real, n)  # m: the force accumulates here, never clamped
        self.particle_x = g.vector(3, real, n)  # m: the display buffer, original + clamped residual
        self.particle_deviation = g.scalar(real, n)  # |display - original| / max_deviation * colour scale
        self.centroid = g.vector(3, real)  # m: mean of the deformed buffer, recomputed every update
        g.finalize()
        # View adaptor: SceneView colours by spring_plastic_strain[adj_spring[a]] / render.plastic_color_scale.
        self.spring_plastic_strain = self.particle_deviation

    def destroy(self) -> None:
        self.fields.destroy()
