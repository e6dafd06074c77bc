"""A hand-written Taichi reference for the throughput bench: the cloth grid of Warp's cloth benchmark stepped by
the plainest fast form (DESIGN.md "Performance facts"): per-particle gather of spring forces over a CSR adjacency,
symplectic Euler, a floor; one kernel of two parallel loops per substep. Nothing of CrushFX's solver is used, so
the bench can say how close the product's step is to it."""

import time

import numpy as np
import taichi as ti

from crushfx.bench.scenes import cloth_grid
from crushfx.physics.fields import FieldGroup
from crushfx.physics.model import csr_from_springs


@ti.data_oriented
class GatherCloth:
    """n x n grid, k = 1000 N/m, 0.1 kg per particle, damping 10 N s/m, gravity, floor at y = -1 m (f32)."""

    def __init__(self, n: int, k: float = 1000.0, mass: float = 0.1, damping: float = 10.0):
        v, _, e = cloth_grid(n, 0.1)
        self.n, self.n_springs = len(v), len(e)
        start, spring, other = csr_from_springs(self.n, e)
        g = self.fields = FieldGroup()
        self.x, self.v, self.v_next = (g.vector(3, ti.f32, self.n) for _ in range(3))
        self.start = g.scalar(ti.i32, self.n + 1)
        self.other = g.scalar(ti.i32, 2 * self.n_springs)
        self.rest = g.scalar(ti.f32, 2 * self.n_springs)
        g.finalize()
        self.x.from_numpy(v.astype(np.float32))
        self.start.from_numpy(start)
        self.other.from_numpy(other)
        rest = np.linalg.norm(v[e[:, 1]] - v[e[:, 0]], axis=1)
        self.rest.from_numpy(rest[spring].astype(np.float32))
        self.k, self.inv_m, self.c = k, 1.0 / mass, damping

    def close(self) -> None:
        self.fields.destroy()

    @ti.kernel
    def substep(self, dt: ti.f32, k: ti.f32, inv_m: ti.f32, c: ti.f32):
        for i in range(self.n):  # f_i = sum_j k (L - L0) d + c ((v_j - v_i) . d) d
            xi, vi = self.x[i], self.v[i]
            f = ti.Vector([0.0, -9.81 / inv_m, 0.0])
            for a in range(self.start[i], self.start[i + 1]):
                j = self.other[a]
                d = self.x[j] - xi
                length = d.norm()
                if length > 1e-12:
                    n = d / length
                    f += (k * (length - self.rest[a]) + c * (self.v[j] - vi).dot(n)) * n
            self.v_next[i] = vi + dt * f * inv_m
        for i in range(self.n):
            v = self.v_next[i]
            x = self.x[i] + dt * v
            if x[1] < -1.0:
                x[1] = -1.0
                v[1] = ti.max(v[1], 0.0)
            self.x[i], self.v[i] = x, v

    def time(self, substeps: int, seconds: float) -> float:
        """Wall seconds per substep, measured over at least ``seconds``."""
        dt = 1.0 / (60 * substeps)
        self.substep(dt, self.k, self.inv_m, self.c)
        ti.sync()
        steps, t0 = 0, time.perf_counter()
        while time.perf_counter() - t0 < seconds:
            for _ in range(substeps):
                self.substep(dt, self.k, self.inv_m, self.c)
            ti.sync()
            steps += substeps
        return (time.perf_counter() - t0) / steps
