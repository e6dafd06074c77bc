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
        self.last = -1  # the last frame written

    def add_frame(self, frame: int, sim) -> None:
        path = self.directory / f"frame_{frame:05d}.{self.fmt}"
        save_mesh(path, *sim.mesh())  # save_mesh writes to a temporary name and renames
        self.written.append(path)
        self.last = frame

    def finish(self) -> list[Path]:
        """The files written; an earlier, longer run's frames past this run's last are removed, so that a reader of
        ``frame_$F5.ply`` does not play the end of another run after this one."""
        if self.written:
            for old in self.directory.glob(f"frame_*.{self.fmt}"):
                number = old.stem.split("_", 1)[1]
                if number.isdigit() and len(number) >= 5 and int(number) > self.last:
                    old.unlink(missing_ok=True)
        return list(self.written)
