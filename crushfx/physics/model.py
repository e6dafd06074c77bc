"""Body fields, grouped by lifetime (Warp's Model / State split).

:class:`Model` holds what a step never changes: masses, spring topology, the CSR adjacency that the force
gather walks, stiffness and rest data. :class:`State` holds what a step moves: positions, velocities,
previous positions (for raycasts) and per-spring plastic rest lengths. Both are built from a
:class:`crushfx.builder.BodyArrays` once; nothing is copied back to numpy while stepping.
"""


import numpy as np
import taichi as ti

from crushfx.builder import BodyArrays
from crushfx.physics.fields import FieldGroup, write_fields


def csr_from_springs(n: int, springs: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per-particle adjacency of a spring list: (start (n+1,), spring index (2S,), other particle (2S,)), int32.

    Particle i's springs are ``spring[start[i]:start[i+1]]``; each spring appears once at each of its ends, so
    the force gather evaluates it twice and needs no atomics (deterministic, DESIGN.md performance facts)."""
    s = len(springs)
    ends = np.concatenate([springs[:, 0], springs[:, 1]]) if s else np.zeros(0, np.int64)
    others = np.concatenate([springs[:, 1], springs[:, 0]]) if s else np.zeros(0, np.int64)
    ids = np.concatenate([np.arange(s), np.arange(s)])
    order = np.lexsort((others, ends))
    start = np.zeros(n + 1, np.int64)
    np.cumsum(np.bincount(ends, minlength=n), out=start[1:])
    return start.astype(np.int32), ids[order].astype(np.int32), others[order].astype(np.int32)


def fill_rows(field, array: np.ndarray, dtype, fill=0) -> None:
    """Write ``array`` into the first rows of ``field`` and ``fill`` into the rest (always a full upload; fields
    are sized to the body, or to fracture's capacity, so the rest is headroom)."""
    if isinstance(field, ti.MatrixField):
        shape = (field.shape[0], field.n) if field.m == 1 else (field.shape[0], field.n, field.m)
    else:
        shape = (field.shape[0],)
    out = np.full(shape, fill, dtype)
    out[: len(array)] = np.asarray(array).reshape((len(array),) + shape[1:])
    field.from_numpy(out)


@ti.data_oriented
class Model:
    """Static body data. Shapes: N particles, S springs, T triangles; ``real`` is ti.f32 or ti.f64."""

    def __init__(self, arrays: BodyArrays, real, capacity: tuple[int, int, int] | None = None,
                 static_rest: bool = False, bending_yield_scale: float | None = None, uploads=None):
        """``capacity`` (particles, springs, triangles): fracture's headroom; the slots past the live counts hold
        zero mass / inverse mass, springs (0, 0) of zero rest length and stiffness, triangles (0, 0, 0), so every
        loop over them is a no-op there (physics/fracture/phase.py). None: sized exactly to ``arrays``.

        ``static_rest``: no phase will change rest lengths or springs (no plasticity, no fracture), so the force
        gather reads each spring's rest length and stiffness from copies in adjacency order (``adj_rest``,
        ``adj_stiffness``, 16 B more per spring) instead of through the spring index: sequential reads.

        ``bending_yield_scale`` (with plasticity): ``spring_yield_scale`` holds it for the bending springs (ring 2
        and up) and 1 for the others; a spring yields at yield_strain times its scale (constraints.py).

        ``uploads`` (a physics/fields.py Uploads): the first upload is queued there, sent with the body's others."""
        self.static_rest = static_rest
        self.bending_yield_scale = bending_yield_scale
        self.real = real
        self.np_real = np.float64 if real == ti.f64 else np.float32
        self.n_particles, self.n_springs, self.n_triangles = capacity or (
            arrays.n_particles, arrays.n_springs, len(arrays.triangles))
        n, s = self.n_particles, self.n_springs
        g = self.fields = FieldGroup()
        self.particle_mass = g.scalar(real, n)  # kg
        self.particle_inv_mass = g.scalar(real, n)  # 1/kg
        self.spring_ends = g.vector(2, ti.i32, s)
        self.spring_rest_length0 = g.scalar(real, s)  # m, the rest length of the undeformed mesh
        self.spring_stiffness = g.scalar(real, s)  # N/m
        self.adj_start = g.scalar(ti.i32, n + 1)
        self.adj_spring = g.scalar(ti.i32, 2 * s)
        self.adj_other = g.scalar(ti.i32, 2 * s)
        self.tri_indices = g.vector(3, ti.i32, self.n_triangles)
        if bending_yield_scale is not None:
            self.spring_yield_scale = g.scalar(real, s)
        if static_rest:
            self.adj_rest = g.scalar(real, 2 * s)  # m, rest length of the spring of adjacency entry a
            self.adj_stiffness = g.scalar(real, 2 * s)  # N/m
        g.finalize()
        self._writer = None  # made at the first upload
        self._mass_writer = self._stiffness_writer = None  # made at the first live change
        self.upload(arrays, uploads)

    def upload(self, arrays: BodyArrays, uploads=None) -> None:
        """Write the static data of ``arrays`` into the fields: at build time (queued on ``uploads`` when given),
        and after fracture changed the topology (the slots past the live counts get inert values: zero mass, empty
        adjacency). One kernel for all of them (fields.FieldWriter), made at the first write that is not queued."""
        rows = self.upload_rows(arrays)
        self._writer = write_fields([field for field, *_ in rows], [(array, fill) for _, array, _, fill in rows],
                                     uploads, self._writer)

    def upload_rows(self, arrays: BodyArrays) -> list:
        """What ``upload`` writes: (field, array, numpy dtype, fill past the array) per field (fracture sends the
        same rows in a few batched launches, physics/fracture/transfer.py)."""
        r = self.np_real
        start, spring, other = csr_from_springs(arrays.n_particles, arrays.springs)
        rows = [(self.particle_mass, arrays.masses, r, 0), (self.particle_inv_mass, 1.0 / arrays.masses, r, 0),
                (self.spring_ends, arrays.springs, np.int32, 0), (self.spring_rest_length0, arrays.rest_lengths, r, 0),
                (self.spring_stiffness, arrays.stiffness, r, 0), (self.adj_start, start, np.int32, start[-1]),
                (self.adj_spring, spring, np.int32, 0), (self.adj_other, other, np.int32, 0),
                (self.tri_indices, arrays.triangles, np.int32, 0)]
        if self.bending_yield_scale is not None:
            scale = np.where(arrays.spring_ring >= 2, self.bending_yield_scale, 1.0)
            rows.append((self.spring_yield_scale, scale, r, 1))
        self._adj_spring = spring.astype(np.int64)
        if self.static_rest:
            rows += [(self.adj_rest, arrays.rest_lengths[self._adj_spring], r, 0),
                     (self.adj_stiffness, arrays.stiffness[self._adj_spring], r, 0)]
        return rows

    def set_masses(self, masses: np.ndarray) -> None:
        """Replace every particle's mass (N,) kg, > 0 (a live parameter change)."""
        self._mass_writer = write_fields([self.particle_mass, self.particle_inv_mass],
                                          [np.asarray(masses), 1.0 / np.asarray(masses)], None, self._mass_writer)

    def set_stiffness(self, stiffness: np.ndarray) -> None:
        """Replace every spring's stiffness (S,) N/m (a live parameter change, not a per-step copy)."""
        k = np.asarray(stiffness)
        self._stiffness_writer = write_fields(
            [self.spring_stiffness] + ([self.adj_stiffness] if self.static_rest else []),
            [k] + ([k[self._adj_spring]] if self.static_rest else []), None, self._stiffness_writer)


@ti.data_oriented
class State:
    """Dynamic body data: positions x (N, 3) m, velocities v (N, 3) m/s, previous positions, the velocity
    buffer the force gather writes, pins, and the plastic rest length and accumulated plastic strain per spring."""

    def __init__(self, arrays: BodyArrays, real, capacity: tuple[int, int, int] | None = None, motion=None,
                 uploads=None):
        """``motion``: the initial (pinned (N,), pin velocity (N, 3), velocity (N, 3)) that ``reset`` restores
        (:func:`crushfx.builder.initial_motion`: the config's pins and body velocity); None: all free, at rest.
        Slots past the live particles (fracture's headroom) are pinned at rest. ``uploads``: the first write is
        queued there (physics/fields.py Uploads)."""
        n, s = (capacity[0], capacity[1]) if capacity else (arrays.n_particles, arrays.n_springs)
        g = self.fields = FieldGroup()
        self.particle_x = g.vector(3, real, n)
        self.particle_x_prev = g.vector(3, real, n)
        self.particle_v = g.vector(3, real, n)
        self.particle_v_next = g.vector(3, real, n)
        self.particle_pinned = g.scalar(ti.i32, n)  # 1: kinematic, moves at particle_pin_velocity
        self.particle_pin_velocity = g.vector(3, real, n)
        self.spring_rest_length = g.scalar(real, s)  # m, Lr: moves when the spring yields
        self.spring_plastic_strain = g.scalar(real, s)  # accumulated |plastic strain|
        g.finalize()
        self.np_real = np.float64 if real == ti.f64 else np.float32
        self.motion = motion
        self._writer = None  # made at the first write that is not queued
        self.reset(arrays, uploads)

    def reset(self, arrays: BodyArrays, uploads=None) -> None:
        """Positions at rest, rest lengths from ``arrays``, no plastic strain, and the initial ``motion``."""
        n = arrays.n_particles
        pinned, pin_v, v = self.motion if self.motion is not None else (np.zeros(n, np.int64), 0, 0)
        self._writer = write_fields(
            [self.particle_x, self.particle_x_prev, self.particle_v, self.particle_v_next, self.particle_pinned,
             self.particle_pin_velocity, self.spring_rest_length, self.spring_plastic_strain],
            [arrays.positions, arrays.positions, v, 0, (pinned, 1), pin_v, arrays.rest_lengths, 0],
            uploads, self._writer)

    def set_pins(self, indices: np.ndarray, pinned: bool, velocity=(0.0, 0.0, 0.0)) -> None:
        """Pin particles ``indices`` (int) at ``velocity`` (3,) m/s, their velocity set to it, or (``pinned``
        False) free them. One launch (the API's pin / unpin; never per step)."""
        idx = np.ascontiguousarray(indices, dtype=np.int32).reshape(-1)
        if idx.size:  # the velocity in the fields' own precision (no 64-bit argument where the device has none)
            self._set_pins(idx, int(pinned), np.asarray(velocity, self.np_real).reshape(3))

    @ti.kernel
    def _set_pins(self, idx: ti.types.ndarray(dtype=ti.i32, ndim=1), on: ti.i32, vel: ti.types.ndarray(ndim=1)):
        for k in range(idx.shape[0]):
            i = idx[k]
            self.particle_pinned[i] = on
            if on:
                for c in ti.static(range(3)):
                    self.particle_pin_velocity[i][c] = vel[c]
                    self.particle_v[i][c] = vel[c]
