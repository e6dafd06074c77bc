"""One mesh file per rendered frame: ``DIR/frame_00000.ply`` (or .obj, .vtu), each written whole and renamed."""

from pathlib import Path

from crushfx.export.base import Exporter
from crushfx.geometry import save_mesh


class SequenceExporter(Exporter):
    """The deformed surface of every frame, ``sim.mesh()`` as it is (fracture's new vertices included)."""

    def __init__(self, directory: Path, fmt: str):
        self.directory, self.fmt = Path(directory), fmt
        self.directory.mkdir(parents=True, exist_ok=True)
        self.written: list[Path] = []

    def add_frame(self, frame: int, sim) -> None:
        path = self.directory / f"frame_{frame:05d}.{self.fmt}"
        save_mesh(path, *sim.mesh())  # save_mesh writes to a temporary name and renames
        self.written.append(path)

    def finish(self) -> list[Path]:
        return list(self.written)
