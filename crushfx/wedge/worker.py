"""One variant in its own process: ``python -m crushfx.wedge.worker FOLDER --frames N [--threads T] ...``.

FOLDER holds the variant's ``scene.toml``. The worker initialises Taichi (its own CPU thread count), renders the
scene headless to ``FOLDER/video.mp4`` (meshes to ``FOLDER/meshes/`` with ``--export-format``), measures the
body every frame and writes ``FOLDER/metrics.json`` last. Exit codes as the CLI's: 0 done, 2 bad input, 3 the
simulation went non-finite (metrics.json then holds the message); 130 / 143 interrupted (no metrics.json).

Metrics: ``axis`` (the press normal, unit), ``initial_height``, ``crushed_height`` (the smallest extent of the
body along the axis over all frames, m), ``final_height``, ``springback`` ((final - crushed) / crushed),
``max_strain`` (the largest spring strain seen), ``yielded_springs`` and ``fractures`` (last frame),
``self_intersections`` (intersecting pairs of non-adjacent triangles, last frame), ``finite``, ``steps``,
``frames``, ``exit_code``, ``message``; the runner adds ``wall_seconds`` (the whole process, as timed by it).
Also ``FOLDER/last_frame.png``, the video's last frame (the contact sheet's tile).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np

from crushfx.errors import OneLineParser
from crushfx.export.base import into_place


def press_axis(cfg) -> np.ndarray:
    """The unit direction the body is crushed along: the first press's normal, else the first plane's, else
    against gravity, else +y."""
    from crushfx.config import WallType

    for kind in (WallType.PRESS, WallType.PLANE):
        for w in cfg.walls:
            if w.type is kind:
                return np.asarray(w.normal, float) / np.linalg.norm(w.normal)
    g = np.asarray(cfg.gravity, float)
    return -g / np.linalg.norm(g) if np.linalg.norm(g) > 0 else np.array([0.0, 1.0, 0.0])


class Probe:
    """Measures the body after every rendered frame: its extent along ``axis`` and the largest spring strain."""

    def __init__(self, sim, axis: np.ndarray):
        self.sim, self.axis = sim, axis
        self.heights: list[float] = []
        self.max_strain = 0.0
        self.frames = 0

    def measure(self) -> None:
        d = self.sim.positions() @ self.axis  # (N,) m along the axis
        self.heights.append(float(d.max() - d.min()))
        self.max_strain = max(self.max_strain, float(self.sim.stats()["max_strain"]))
        self.frames += 1

    def hook(self) -> None:
        """Measure after each ``sim.step_frame()`` that the headless renderer makes (frame 0 measured here)."""
        step_frame = self.sim.step_frame

        def measured_step():
            step_frame()
            self.measure()

        self.measure()
        self.sim.step_frame = measured_step

    def summary(self) -> dict:
        h = self.heights
        crushed = min(h) if h else None
        out = {"axis": self.axis.tolist(), "initial_height": h[0] if h else None, "crushed_height": crushed,
               "final_height": h[-1] if h else None, "max_strain": self.max_strain, "frames": self.frames}
        out["springback"] = (h[-1] - crushed) / crushed if h and crushed > 0 else None
        return out


def self_intersections(sim) -> int:
    """Intersecting pairs of non-adjacent triangles of the current surface (crushfx.geometry.audit, exact)."""
    from crushfx.geometry.audit import count_intersecting_pairs

    vertices, triangles = sim.mesh()
    return int(count_intersecting_pairs(vertices, triangles))


def run(folder: Path, frames: int, export_format: str | None, threads: int | None, arch: str) -> tuple[int, dict]:
    """Render and measure the variant in ``folder``; returns (exit code, metrics). Interruptions propagate."""
    from crushfx import runtime
    from crushfx.config import load_config
    from crushfx.errors import ConfigError, MeshError, UnstableError
    from crushfx.headless import render_headless
    from crushfx.simulation import Simulation

    metrics: dict = {"exit_code": 0, "message": ""}
    try:
        cfg = load_config(folder / "scene.toml")
        runtime.init(arch, threads=threads)
        with Simulation(cfg) as sim:
            probe = Probe(sim, press_axis(cfg))
            probe.hook()
            try:
                render_headless(sim, folder / "video.mp4", frames=frames,
                                export_dir=folder / "meshes" if export_format else None,
                                export_format=export_format or "ply", progress=False)
            except UnstableError as exc:
                metrics.update(probe.summary(), exit_code=3, message=f"unstable: {exc}", finite=False,
                               steps=sim.solver.n_steps)
                return 3, metrics
            stats = sim.stats()
            metrics.update(probe.summary(), yielded_springs=stats["plastic_springs"], fractures=stats["fractures"],
                           self_intersections=self_intersections(sim), finite=stats["finite"], steps=stats["steps"])
    except (ConfigError, MeshError) as exc:
        metrics.update(exit_code=2, message=f"error: {exc}")
    return metrics["exit_code"], metrics


def save_last_frame(video: Path, png: Path) -> None:
    """The video's last frame as a PNG (temporary name, renamed)."""
    import imageio.v3 as iio

    last = None
    for last in iio.imiter(video):  # noqa: B007 - keep the last frame
        pass
    if last is not None:
        with into_place(png) as tmp:
            iio.imwrite(tmp, last, extension=".png")


def write_metrics(folder: Path, metrics: dict) -> None:
    """metrics.json, written under a temporary name and renamed (the last file of a variant)."""
    with into_place(folder / "metrics.json") as tmp:
        tmp.write_text(json.dumps(metrics, indent=1) + "\n", encoding="utf-8")


def main(argv: list[str] | None = None) -> int:
    p = OneLineParser(prog="crushfx.wedge.worker", description="render and measure one wedge variant")
    p.add_argument("folder", type=Path, help="the variant's folder, holding scene.toml")
    p.add_argument("--frames", type=int, required=True)
    p.add_argument("--export-format", default=None)
    p.add_argument("--threads", type=int, default=None)
    p.add_argument("--arch", default="cpu")
    args = p.parse_args(argv)
    try:
        code, metrics = run(args.folder, args.frames, args.export_format, args.threads, args.arch)
    except KeyboardInterrupt as exc:  # crushfx.checkpoint.Interrupted (SIGINT / SIGTERM): no metrics, not complete
        print(getattr(exc, "message", "interrupted"), file=sys.stderr)
        return getattr(exc, "exit_code", 130)
    video = args.folder / "video.mp4"
    if video.is_file():
        save_last_frame(video, args.folder / "last_frame.png")
    if metrics["message"]:
        print(metrics["message"], file=sys.stderr)
    write_metrics(args.folder, metrics)
    return code


if __name__ == "__main__":
    sys.exit(main())
