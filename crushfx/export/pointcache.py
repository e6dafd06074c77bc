"""Point caches for Blender's Mesh Cache modifier (and Houdini's MDD import): ``DIR/<scene>.pc2`` or ``.mdd``,
plus the rest mesh ``DIR/<scene>.obj`` whose vertices are the body's particles in the same order.

PC2 (little-endian): ``b"POINTCACHE2\\0"``, int32 version 1, int32 points, float32 start frame, float32 sample rate
(1: one sample per frame), int32 samples; then float32 x y z per point per sample. Streamed to a temporary file;
the sample count is patched into the header when it is finished.

MDD (big-endian): int32 frames, int32 points, float32 time of every frame (s of playback: frame / render.fps,
counted from the run's first frame like PC2's start frame); then float32 x y z per point per frame. The frame count
comes first, so the points stream to a temporary data file and the cache is assembled when it is finished.

Both need a fixed vertex count and order: a scene whose topology can change (fracture) is refused.
"""

import os
import shutil
import struct
from pathlib import Path

import numpy as np

from crushfx.config import Model
from crushfx.export.base import Exporter, ExportError, partial_path
from crushfx.geometry import save_mesh

PC2_MAGIC = b"POINTCACHE2\0"
PC2_HEADER = struct.Struct("<12siiffi")  # 32 bytes
MDD_HEADER = struct.Struct(">ii")


def point_cache_problem(fmt: str, cfg) -> str | None:
    """Why a point cache cannot hold the scene of ``cfg`` (fracture changes its vertex count), or None."""
    if cfg.fracture.enabled and cfg.model is Model.SPRINGS:
        return (f"--export-format {fmt}: a point cache needs a fixed vertex count and fracture changes it in "
                f"{cfg.source}; use --export-format usd (its topology is time-sampled)")
    return None


def open_point_cache(path: Path, sim, start_frame: int = 0) -> "PointCache":
    fmt = path.suffix.lstrip(".")
    if (problem := point_cache_problem(fmt, sim.cfg)) is not None:
        raise ExportError(problem)
    return (Pc2Cache if fmt == "pc2" else MddCache)(path, sim, start_frame)


class PointCache(Exporter):
    """Common part: the rest mesh, the temporary file, one float32 (V, 3) block per frame."""

    def __init__(self, path: Path, sim, start_frame: int):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.rest = self.path.with_suffix(".obj")
        arrays = sim.arrays
        self.n_points = arrays.n_particles
        save_mesh(self.rest, arrays.positions, arrays.triangles)  # the particles in the cache's order
        self.tmp = partial_path(self.path)
        self.start, self.samples, self.times = start_frame, 0, []
        self.fps = float(sim.cfg.render.fps)
        self.file = open(self.data_path, "wb")  # noqa: SIM115 - closed in finish() / abort()
        self._begin()

    @property
    def data_path(self) -> Path:
        return self.tmp

    def _begin(self) -> None:
        pass

    def _block(self, vertices: np.ndarray) -> bytes:
        """(V, 3) positions as this format's float32 bytes."""
        raise NotImplementedError

    def add_frame(self, frame: int, sim) -> None:
        vertices, _ = sim.mesh()
        if len(vertices) != self.n_points:
            raise ExportError(f"{self.path}: the body now has {len(vertices)} vertices, the cache {self.n_points}")
        self.file.write(self._block(vertices))
        # playback seconds, as USD and PC2 time frames, not the simulated time (often slow motion)
        self.times.append((self.start + self.samples) / self.fps)
        self.samples += 1

    def abort(self) -> None:
        self.file.close()
        self.data_path.unlink(missing_ok=True)
        self.tmp.unlink(missing_ok=True)


class Pc2Cache(PointCache):
    def _begin(self) -> None:
        self.file.write(PC2_HEADER.pack(PC2_MAGIC, 1, self.n_points, float(self.start), 1.0, 0))

    def _block(self, vertices: np.ndarray) -> bytes:
        return np.ascontiguousarray(vertices, dtype="<f4").tobytes()

    def finish(self) -> list[Path]:
        self.file.seek(PC2_HEADER.size - 4)  # the sample count, last field of the header
        self.file.write(struct.pack("<i", self.samples))
        self.file.close()
        os.replace(self.tmp, self.path)
        return [self.path, self.rest]


class MddCache(PointCache):
    @property
    def data_path(self) -> Path:
        return self.tmp.with_name(self.tmp.name + ".points")

    def _block(self, vertices: np.ndarray) -> bytes:
        return np.ascontiguousarray(vertices, dtype=">f4").tobytes()

    def finish(self) -> list[Path]:
        self.file.close()
        try:
            with open(self.tmp, "wb") as out, open(self.data_path, "rb") as points:
                out.write(MDD_HEADER.pack(self.samples, self.n_points))
                out.write(np.asarray(self.times, dtype=">f4").tobytes())
                shutil.copyfileobj(points, out)
            os.replace(self.tmp, self.path)
        finally:
            self.data_path.unlink(missing_ok=True)
            self.tmp.unlink(missing_ok=True)
        return [self.path, self.rest]
