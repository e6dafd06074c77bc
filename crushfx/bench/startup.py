"""``python -m crushfx.bench startup``: what a scene costs before it plays, in CPU seconds, with Taichi's kernel
cache empty (a user's first run of a scene, and every CI run) and then filled by that run (every later run).

Per scene, in a fresh process each: ``build`` (Simulation(cfg): mesh, fields, their uploads), ``first_frame`` (the
first rendered frame's steps: mostly compiling the step kernels), ``stats`` (sim.stats()), ``view`` (the render
buffers and their first update, without a window) and, for scenes that can be checkpointed, ``save`` and ``load``
(the first checkpoint of the run, and resuming it into a new simulation). Compiling dominates all of them: Taichi
compiles a kernel per set of fields it touches, 50-90 ms of CPU each even for a tiny one, so every phase here is
a count of kernels as much as a size. ``play_ms`` (not a phase) is the median wall time of the PLAY_FRAMES frames
stepped after the phases, for comparing how fast the compiled code runs. Medians over ``--repeats`` processes.

``--cfg-passes both`` runs every scene with Taichi's control-flow-graph passes off (as CrushFX ships on the CPU,
runtime.CPU_CFG_OPTIMIZATION) and on (TI_CFG_OPTIMIZATION=1), alternating which goes first, and prints the on / off
ratios of the first frame's compile and of play_ms.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from crushfx.bench.common import OUT, pyplot, save, save_figure, scene_files, table
from crushfx.errors import OneLineParser, at_least, first_paragraph

SCENES = ("can_crush", "bouncy", "metal_ball", "sheet_tear", "glass_pane", "direct_barrel")
PHASES = ("build", "first_frame", "stats", "view", "save", "load")
PLAY_FRAMES = 20
CFG_VALUES = {"off": "0", "on": "1"}  # runtime.CFG_ENV in the scenes' processes; "off" is as CrushFX ships on the CPU


def _child(scene: str) -> dict:
    """One process: the CPU seconds of each phase of the scene file ``scene``."""
    import crushfx
    from crushfx import checkpoint
    from crushfx.errors import ConfigError
    from crushfx.render.view import SceneView

    crushfx.init("cpu")
    cfg = crushfx.load_config(scene)
    out, clock = {}, time.process_time

    def timed(name, fn):
        t = clock()
        result = fn()
        out[name] = clock() - t
        return result

    sim = timed("build", lambda: crushfx.Simulation(cfg))
    timed("first_frame", sim.step_frame)
    timed("stats", sim.stats)
    timed("view", lambda: SceneView(sim, cfg.render).update())  # its buffers and their first fill
    try:
        checkpoint.check_resumable(sim)
        resumable = True
    except ConfigError:
        resumable = False
    if resumable:
        with tempfile.TemporaryDirectory() as tmp:
            path = Path(tmp) / "s.npz"
            timed("save", lambda: checkpoint.save_state(sim, path, 1))
            other = crushfx.Simulation(cfg)
            timed("load", lambda: checkpoint.load_state(other, path))
    frames = []  # after the phases, which then time the state after the first frame, as before play_ms was added
    for _ in range(PLAY_FRAMES):
        t = time.perf_counter()
        sim.step_frame()
        frames.append(time.perf_counter() - t)
    out["play_ms"] = 1e3 * float(np.median(frames))
    return out


def run(scene: str, cache: str, cfg_passes: str = "off") -> dict:
    from crushfx.runtime import CFG_ENV

    env = {**os.environ, "TI_OFFLINE_CACHE_FILE_PATH": cache, CFG_ENV: CFG_VALUES[cfg_passes]}
    done = subprocess.run([sys.executable, "-m", "crushfx.bench", "startup", "--child", scene], env=env,
                          capture_output=True, text=True, timeout=600)
    if done.returncode != 0:
        raise RuntimeError(f"startup {scene}: {done.stderr[-2000:]}")
    return json.loads(done.stdout.strip().splitlines()[-1])


def main(argv=None) -> int:
    p = OneLineParser(prog="python -m crushfx.bench startup", description=first_paragraph(__doc__))
    p.add_argument("--scenes", default=",".join(SCENES), help="comma list of scenes: configs/ names or .toml files")
    p.add_argument("--repeats", type=at_least(1), default=3, help="processes per scene and cache state (medians)")
    p.add_argument("--cfg-passes", choices=("off", "on", "both"), default="off",
                   help="Taichi's control-flow-graph passes in the scenes' processes: off (as CrushFX ships on the "
                   "CPU), on, or both side by side; this sets TI_CFG_OPTIMIZATION for them, whatever yours is")
    p.add_argument("--child", help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if args.child:
        print(json.dumps(_child(args.child)))
        return 0
    scenes = [str(path) for path in scene_files(p, args.scenes)]
    settings = ("off", "on") if args.cfg_passes == "both" else (args.cfg_passes,)
    columns = ["scene", "cache", *(["cfg"] if len(settings) > 1 else []), *PHASES, "total", "play_ms"]
    rows = []
    for scene in scenes:
        runs = {(cfg, state): [] for cfg in settings for state in ("cold", "warm")}
        for k in range(args.repeats):
            for cfg in settings if k % 2 == 0 else settings[::-1]:
                with tempfile.TemporaryDirectory() as cache:  # empty, then filled by the cold run
                    runs[cfg, "cold"].append(run(scene, cache, cfg))
                    runs[cfg, "warm"].append(run(scene, cache, cfg))
        for (cfg, state), got in runs.items():
            row = {"scene": Path(scene).stem, "cache": state, "cfg": cfg}
            for phase in (*PHASES, "play_ms"):
                values = [g[phase] for g in got if phase in g]
                if values:
                    row[phase] = float(np.median(values))
            row["total"] = sum(row.get(phase, 0.0) for phase in PHASES)
            rows.append(row)
            print(table([row], columns), flush=True)
    print(table(rows, columns))
    if len(settings) > 1:
        for scene in (Path(s).stem for s in scenes):
            got = {(r["cfg"], r["cache"]): r for r in rows if r["scene"] == scene}
            on, off = got["on", "cold"], got["off", "cold"]
            warm = got["on", "warm"]["play_ms"] / got["off", "warm"]["play_ms"]
            print(f"{scene}: cfg passes on / off: cold first frame {on['first_frame']:.2f} / {off['first_frame']:.2f} s"
                  f" = x{on['first_frame'] / off['first_frame']:.2f}; play {on['play_ms']:.2f} / {off['play_ms']:.2f}"
                  f" ms per frame = x{on['play_ms'] / off['play_ms']:.2f} in the cold processes, x{warm:.2f} warm")
    save("startup", {"unit": "CPU s (play_ms: wall ms per frame)", "repeats": args.repeats,
                     "cfg_passes": args.cfg_passes, "rows": rows})
    plot(rows)
    return 0


def plot(rows: list[dict]) -> Path:
    plt = pyplot()
    both = len({r["cfg"] for r in rows}) > 1
    fig, ax = plt.subplots(figsize=(max(8.0, 0.6 * len(rows)), 4.5))
    labels = [f"{r['scene']}\n{r['cache']}" + (f"\ncfg {r['cfg']}" if both else "") for r in rows]
    bottom = np.zeros(len(rows))
    for phase in PHASES:
        values = np.array([r.get(phase, 0.0) for r in rows])
        ax.bar(labels, values, bottom=bottom, label=phase)
        bottom += values
    ax.set_ylabel("CPU s")
    ax.set_title("CPU seconds before a scene plays: kernel cache empty (cold), filled (warm)"
                 + ("; Taichi's control-flow-graph passes off (as shipped) and on" if both else ""), fontsize=10)
    ax.legend(fontsize=7)
    ax.tick_params(axis="x", labelsize=6)
    fig.tight_layout()
    path = save_figure(fig, OUT / "startup.png")
    plt.close(fig)
    return path
