"""The exporter interface, and what every exporter reads from a simulation once per rendered frame."""

import contextlib
import os
import re
from pathlib import Path

import numpy as np


class ExportError(ValueError):
    """An export that cannot be made (format and scene do not fit): one line, exit code 2 at the CLI."""


def scene_name(cfg) -> str:
    """The scene file's stem (``configs/can_crush.toml`` -> ``can_crush``); ``scene`` for a config built in code."""
    source = str(cfg.source)
    return Path(source).stem if source and not source.startswith("<") else "scene"


def partial_path(path: Path) -> Path:
    """Where ``path`` is written until it is complete: ``.<stem>.partial<suffix>`` beside it (the suffix is kept,
    USD picks its file format from it)."""
    return path.with_name(f".{path.stem}.partial{path.suffix}")


@contextlib.contextmanager
def into_place(path: Path):
    """``with into_place(path) as tmp:`` write the whole file at ``tmp`` (:func:`partial_path`); it is renamed to
    ``path`` when the block ends, and removed if the block raises, so ``path`` is either complete or untouched."""
    tmp = partial_path(path)
    try:
        yield tmp
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


class Exporter:
    """One export of a headless run. ``add_frame`` once per rendered frame (frame numbers ascending);
    ``finish`` puts the frames so far in place and returns the files written; ``abort`` removes what is partial."""

    def add_frame(self, frame: int, sim) -> None:
        raise NotImplementedError

    def finish(self) -> list[Path]:
        return []

    def abort(self) -> None:
        """Nothing partial is left behind (files already renamed into place stay)."""


def _ramp(base: np.ndarray, s: np.ndarray) -> np.ndarray:
    """(V, 3) colours for normalised values s (V,): ``base`` at 0, amber at 0.5, red from 1 (the renderer's ramp,
    crushfx.render.colors.strain_color)."""
    amber, red = np.array([0.95, 0.65, 0.15]), np.array([0.85, 0.12, 0.10])
    t = np.clip(s, 0.0, 1.0)[:, None]
    low = base + (amber - base) * (2.0 * t)
    high = amber + (red - amber) * (2.0 * t - 1.0)
    return np.where(t < 0.5, low, high)


def vertex_damage(sim, vertices: np.ndarray) -> tuple[str, np.ndarray, np.ndarray]:
    """A per-vertex scalar to colour the body by: (primvar name, values (V,) float64, display colours (V, 3)).

    Spring model: ``plasticStrain``, the largest accumulated plastic strain of the springs at each particle (what
    the renderer colours). Direct model (no springs): ``deviation``, |display - original| in m."""
    render = sim.cfg.render
    base = np.asarray(render.color, float)
    if hasattr(sim, "plastic_strain"):
        springs, strain = sim.springs(), sim.plastic_strain()
        value = np.zeros(len(vertices))
        if len(springs):
            np.maximum.at(value, springs[:, 0], strain)
            np.maximum.at(value, springs[:, 1], strain)
        return "plasticStrain", value, _ramp(base, value / render.plastic_color_scale)
    value = np.linalg.norm(vertices - sim.original(), axis=1)
    return "deviation", value, _ramp(base, value / sim.max_deviation)


def safe_prim_name(name: str) -> str:
    """A valid USD prim name from any string: other characters become ``_``, a leading digit gets a ``_``."""
    out = re.sub(r"[^A-Za-z0-9_]", "_", name) or "scene"
    return f"_{out}" if out[0].isdigit() else out
