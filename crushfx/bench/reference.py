"""Hand-written Taichi references for the throughput bench (issue #12.2): the cloth grid stepped by the two
fastest plain forms measured (DESIGN.md "Performance facts"), with nothing of CrushFX's solver, so the bench can
say how close the product's step is to the best of them:

- :class:`OneLoopGather`: one parallel loop per substep; each particle gathers its spring forces over a CSR
  adjacency, integrates (symplectic Euler), applies the floor and writes into the other of two double-buffered
  position/velocity fields.
- :class:`SerialScatter`: every substep of a call in one serialized kernel; each spring is evaluated once and
  scattered to its two ends with plain adds (a serial loop needs no atomics).

Physics (both, f32): spring force on i from (i, j), unit n = (x_j - x_i) / L: f = (k (L - Lr) + c (v_j - v_i) . n) n;
gravity (0, -9.81, 0) m/s^2; uniform particle mass; a frictionless, inelastic floor at y = ``floor``: below it a
particle is put on it and loses its downward velocity. That is CrushFX's step with a plane wall of friction 0 and
restitution 0 (tests/test_reference_forms.py checks the three agree).
"""

import time

import numpy as np
import taichi as ti

from crushfx.bench.scenes import cloth_grid
from crushfx.physics.fields import FieldGroup
from crushfx.physics.model import csr_from_springs

GRAVITY = -9.81  # m/s^2, along y


class _Cloth:
    """Shared set-up: an n x n grid of ``spacing`` m (scenes.cloth_grid), k N/m, ``mass`` kg per particle, damping
    c N s/m, floor height m; ``velocity`` (n*n, 3) m/s, optional initial velocities."""

    def __init__(self, n: int, spacing: float, k: float, mass: float, damping: float, floor: float):
        self.vertices, _, self.edges = cloth_grid(n, spacing)
        self.n, self.n_springs = len(self.vertices), len(self.edges)
        self.rest = np.linalg.norm(self.vertices[self.edges[:, 1]] - self.vertices[self.edges[:, 0]], axis=1)
        self.k, self.inv_m, self.c, self.floor = k, 1.0 / mass, damping, floor
        self.fields = FieldGroup()

    def close(self) -> None:
        self.fields.destroy()

    def time(self, substeps: int, seconds: float) -> float:
        """Wall seconds per substep, measured over at least ``seconds`` in calls of ``substeps`` substeps (dt of
        ``self.dt``); one call first, untimed (compiles)."""
        self.advance(substeps)
        ti.sync()
        steps, t0 = 0, time.perf_counter()
        while time.perf_counter() - t0 < seconds:
            self.advance(substeps)
            ti.sync()
            steps += substeps
        return (time.perf_counter() - t0) / steps


@ti.data_oriented
class OneLoopGather(_Cloth):
    """One parallel loop per substep over a CSR adjacency, double-buffered (x0, v0) <-> (x1, v1)."""

    def __init__(self, n: int, spacing: float = 0.01, k: float = 1000.0, mass: float = 1e-3, damping: float = 0.05,
                 floor: float = -1.0, dt: float = 2e-4, velocity=None):
        super().__init__(n, spacing, k, mass, damping, floor)
        self.dt = dt
        start, spring, other = csr_from_springs(self.n, self.edges)
        g = self.fields
        self.x0, self.v0, self.x1, self.v1 = (g.vector(3, ti.f32, self.n) for _ in range(4))
        self.start = g.scalar(ti.i32, self.n + 1)
        self.other = g.scalar(ti.i32, 2 * self.n_springs)
        self.adj_rest = g.scalar(ti.f32, 2 * self.n_springs)
        g.finalize()
        self.x0.from_numpy(self.vertices.astype(np.float32))
        if velocity is not None:
            self.v0.from_numpy(np.asarray(velocity, np.float32))
        self.start.from_numpy(start)
        self.other.from_numpy(other)
        self.adj_rest.from_numpy(self.rest[spring].astype(np.float32))
        self.flip = False  # True: the current state is in (x1, v1)

    @ti.kernel
    def _substep(self, xs: ti.template(), vs: ti.template(), xd: ti.template(), vd: ti.template(), dt: ti.f32,
                 k: ti.f32, inv_m: ti.f32, c: ti.f32, floor: ti.f32):
        for i in range(self.n):
            xi, vi = xs[i], vs[i]
            f = ti.Vector([0.0, GRAVITY / inv_m, 0.0])
            for a in range(self.start[i], self.start[i + 1]):
                j = self.other[a]
                d = xs[j] - xi
                length = d.norm()
                if length > 1e-12:
                    u = d / length
                    f += (k * (length - self.adj_rest[a]) + c * (vs[j] - vi).dot(u)) * u
            v = vi + dt * f * inv_m
            x = xi + dt * v
            if x[1] < floor:
                x[1] = floor
                v[1] = ti.max(v[1], 0.0)
            xd[i], vd[i] = x, v

    def advance(self, substeps: int) -> None:
        for _ in range(substeps):
            if self.flip:
                self._substep(self.x1, self.v1, self.x0, self.v0, self.dt, self.k, self.inv_m, self.c, self.floor)
            else:
                self._substep(self.x0, self.v0, self.x1, self.v1, self.dt, self.k, self.inv_m, self.c, self.floor)
            self.flip = not self.flip

    def positions(self) -> np.ndarray:
        return (self.x1 if self.flip else self.x0).to_numpy().astype(np.float64)


@ti.data_oriented
class SerialScatter(_Cloth):
    """All substeps of a call in one serialized kernel; springs scattered once each into a force field."""

    def __init__(self, n: int, spacing: float = 0.01, k: float = 1000.0, mass: float = 1e-3, damping: float = 0.05,
                 floor: float = -1.0, dt: float = 2e-4, velocity=None):
        super().__init__(n, spacing, k, mass, damping, floor)
        self.dt = dt
        g = self.fields
        self.x, self.v, self.f = (g.vector(3, ti.f32, self.n) for _ in range(3))
        self.ends = g.vector(2, ti.i32, self.n_springs)
        self.spring_rest = g.scalar(ti.f32, self.n_springs)
        g.finalize()
        self.x.from_numpy(self.vertices.astype(np.float32))
        if velocity is not None:
            self.v.from_numpy(np.asarray(velocity, np.float32))
        self.ends.from_numpy(self.edges.astype(np.int32))
        self.spring_rest.from_numpy(self.rest.astype(np.float32))

    @ti.kernel
    def _frame(self, substeps: ti.i32, dt: ti.f32, k: ti.f32, inv_m: ti.f32, c: ti.f32, floor: ti.f32):
        ti.loop_config(serialize=True)
        for _step in range(substeps):
            for i in range(self.n):
                self.f[i] = ti.Vector([0.0, GRAVITY / inv_m, 0.0])
            for s in range(self.n_springs):
                i, j = self.ends[s][0], self.ends[s][1]
                d = self.x[j] - self.x[i]
                length = d.norm()
                if length > 1e-12:
                    u = d / length
                    fs = (k * (length - self.spring_rest[s]) + c * (self.v[j] - self.v[i]).dot(u)) * u
                    self.f[i] += fs
                    self.f[j] -= fs
            for i in range(self.n):
                v = self.v[i] + dt * self.f[i] * inv_m
                x = self.x[i] + dt * v
                if x[1] < floor:
                    x[1] = floor
                    v[1] = ti.max(v[1], 0.0)
                self.x[i], self.v[i] = x, v

    def advance(self, substeps: int) -> None:
        self._frame(substeps, self.dt, self.k, self.inv_m, self.c, self.floor)

    def positions(self) -> np.ndarray:
        return self.x.to_numpy().astype(np.float64)


REFERENCES = {"ref_one_loop_gather": OneLoopGather, "ref_serial_scatter": SerialScatter}
