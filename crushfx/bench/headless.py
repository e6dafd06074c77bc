"""``python -m crushfx.bench headless``: ms per headless frame split into simulate / update / draw / wait / convert /
encode for each scene, and the ratio of the whole frame to the simulation. ``render`` (GGUI rendering and reading the
image back, on a worker thread while the next frame simulates) overlaps the others; ``wait`` is the part of it the
frame waits for.

Each run renders ``--warmup`` + ``--frames`` frames with :func:`crushfx.headless.render_headless` and a
:class:`crushfx.render.recorder.StageTimer`; figures are medians over the frames after the warm-up, then medians over
``--repeats`` runs. ``x_sim`` = (median frame wall time) / (median simulate time) of the same run;
``x_sim_alone`` divides by a simulation-only run of the same frames right after (no rendering thread competing).
``other``: the frame's wall time outside the timed main-thread stages; ``redrawn``: frames the coverage guard drew
again (of the timed ones).
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path

import numpy as np

from crushfx.bench.common import save, scene_files, table
from crushfx.config import RenderConfig, odd_size_problem
from crushfx.errors import OneLineParser, at_least, first_paragraph

STAGES = ("simulate", "update", "draw", "wait", "convert", "encode", "render")


def _sim_alone(cfg, frames: int, warmup: int) -> float:
    """Median ms per frame of the same scene stepped without rendering."""
    import taichi as ti

    import crushfx

    sim = crushfx.Simulation(cfg)
    try:
        ms = []
        for f in range(warmup + frames):
            t0 = time.perf_counter()
            sim.step_frame()
            ti.sync()
            if f >= warmup:
                ms.append(1e3 * (time.perf_counter() - t0))
    finally:
        sim.close()
    return float(np.median(ms))


def run_scene(path: str, frames: int, warmup: int, width: int, height: int) -> dict:
    """One timed run of a scene: medians per stage (ms), frame wall time, redraws, encoder-thread ms."""
    import crushfx
    from crushfx.headless import render_headless
    from crushfx.render.recorder import StageTimer

    cfg = crushfx.load_config(path, [f"render.width={width}", f"render.height={height}"])
    sim = crushfx.Simulation(cfg)
    timer = StageTimer()
    try:
        with tempfile.TemporaryDirectory() as tmp:
            render_headless(sim, Path(tmp) / "bench.mp4", frames=warmup + frames + 1, progress=False, timer=timer)
    finally:
        sim.close()
    rows = timer.frames[warmup:warmup + frames]
    out = {"scene": Path(path).stem, "size": f"{width}x{height}", "frames": len(rows)}
    for stage in (*STAGES, "frame"):
        out[stage] = float(np.median([r.get(stage, 0.0) for r in rows]))
    main = [s for s in STAGES if s != "render"]
    out["other"] = float(np.median([r["frame"] - sum(r.get(s, 0.0) for s in main) for r in rows]))
    out["redrawn"] = sum(1 for r in rows if r.get("redraw", 0.0) > 0)
    out["x_sim"] = out["frame"] / out["simulate"]
    out["sim_alone"] = _sim_alone(cfg, frames, warmup)
    out["x_sim_alone"] = out["frame"] / out["sim_alone"]
    return out


def main(argv=None) -> int:
    p = OneLineParser(prog="python -m crushfx.bench headless", description=first_paragraph(__doc__))
    p.add_argument("--scenes", default="can_crush,metal_ball",
                   help="comma list of scenes: configs/ names or .toml files")
    p.add_argument("--frames", type=at_least(1), default=60, help="timed frames per run (after the warm-up)")
    p.add_argument("--warmup", type=at_least(0), default=10, help="frames left out (kernel compilation)")
    p.add_argument("--width", type=at_least(16), default=960, help="image width, pixels")
    p.add_argument("--height", type=at_least(16), default=540, help="image height, pixels")
    p.add_argument("--repeats", type=at_least(1), default=3, help="runs to take medians over")
    args = p.parse_args(argv)
    scenes = scene_files(p, args.scenes)
    if problem := odd_size_problem("bench.mp4", RenderConfig(width=args.width, height=args.height)):
        p.error(f"--width / --height: {problem}")  # the benchmark writes an .mp4
    import crushfx

    crushfx.init("cpu")
    rows = []
    for path in scenes:
        runs = [run_scene(path, args.frames, args.warmup, args.width, args.height) for _ in range(args.repeats)]
        row = dict(runs[0])
        for key in (*STAGES, "other", "redrawn", "frame", "x_sim", "sim_alone", "x_sim_alone"):
            row[key] = float(np.median([r[key] for r in runs]))
        row["x_sim_runs"] = [round(r["x_sim"], 2) for r in runs]
        rows.append(row)
    print(table(rows, ["scene", "size", *STAGES, "other", "redrawn", "frame", "x_sim", "sim_alone", "x_sim_alone",
                       "x_sim_runs"]))
    print(f"ms per frame, medians over {args.frames} frames after {args.warmup} warm-up frames, then over "
          f"{args.repeats} run(s); x_sim = frame / simulate of the same run")
    save("headless", rows)
    return 0
