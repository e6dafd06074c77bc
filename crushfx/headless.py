"""Headless runs: step a simulation frame by frame, render each frame offscreen to a video, and optionally
export the surface and a JSON trace. Every output is written to a temporary name and renamed when complete."""

import json
import os
from pathlib import Path

import numpy as np
from tqdm import tqdm

from crushfx.errors import UnstableError
from crushfx.geometry import save_mesh


class TraceWriter:
    """One JSON object per line: frame, time, com, accel, kinetic_energy, plastic_springs, fractures."""

    def __init__(self, path: str | Path):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.tmp = self.path.with_name(f".{self.path.name}.partial")
        self.file = open(self.tmp, "w", encoding="utf-8")  # noqa: SIM115 - closed in finish()

    def write(self, frame: int, sim, extra: dict | None = None) -> None:
        s = sim.stats()
        row = {
            "frame": frame, "time": s["time"], "com": sim.center_of_mass().tolist(),
            "accel": sim.solver.push.tolist(), "kinetic_energy": s["kinetic_energy"],
            "plastic_springs": s["plastic_springs"], "fractures": s["fractures"],
        }
        row.update(extra or {})
        self.file.write(json.dumps(row) + "\n")
        self.file.flush()

    def finish(self) -> None:
        self.file.close()
        os.replace(self.tmp, self.path)


def export_frame(sim, directory: Path, frame: int, fmt: str) -> None:
    vertices, triangles = sim.mesh()
    save_mesh(directory / f"frame_{frame:05d}.{fmt}", vertices, triangles)


def render_headless(sim, out: Path, frames: int, export_dir=None, export_format: str = "ply", trace=None,
                    progress: bool = True) -> Path | None:
    """Render ``frames`` frames of ``sim`` to ``out``; returns the written path. On a non-finite state the
    frames rendered so far are kept (a valid, shorter video) and UnstableError propagates."""
    from crushfx.render.recorder import Offscreen, VideoWriter

    cfg = sim.cfg
    export = Path(export_dir) if export_dir else None
    if export is not None:
        export.mkdir(parents=True, exist_ok=True)
    offscreen = Offscreen(sim, cfg.render)
    writer = VideoWriter(out, cfg.render.fps)
    tracer = TraceWriter(trace) if trace else None
    bar = tqdm(total=frames, desc=f"render {out.name}", unit="frame", disable=not progress)
    try:
        for frame in range(frames):
            writer.append(offscreen.frame())
            if export is not None:
                export_frame(sim, export, frame, export_format)
            if tracer is not None:
                tracer.write(frame, sim)
            bar.update(1)
            if frame + 1 < frames:
                sim.step_frame()
    except (UnstableError, KeyboardInterrupt):
        writer.finish()
        if tracer is not None:
            tracer.finish()
        raise
    except BaseException:
        writer.abort()
        raise
    finally:
        bar.close()
        offscreen.close()
    path = writer.finish()
    if tracer is not None:
        tracer.finish()
    return path


def frame_is_blank(frame: np.ndarray) -> bool:
    """True when a frame holds (almost) a single colour."""
    return float(frame.reshape(-1, 3).std(axis=0).max()) < 1.0
