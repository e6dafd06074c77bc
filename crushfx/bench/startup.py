"""``python -m crushfx.bench startup``: what a scene costs before it plays, in CPU seconds, with Taichi's kernel
cache empty (a user's first run of a scene, and every CI run) and then filled by that run (every later run).

Per scene, in a fresh process each: ``build`` (Simulation(cfg): mesh, fields, their uploads), ``first_frame`` (the
first rendered frame's steps: mostly compiling the step kernels), ``stats`` (sim.stats()), ``view`` (the render
buffers and their first update, without a window) and, for scenes that can be checkpointed, ``save`` and ``load``
(the first checkpoint of the run, and resuming it into a new simulation). Compiling dominates all of them: Taichi
compiles a kernel per set of fields it touches, 50-90 ms of CPU each even for a tiny one, so every phase here is
a count of kernels as much as a size. Medians over ``--repeats`` processes.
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

from crushfx.bench.common import OUT, pyplot, save, save_figure, table

SCENES = ("can_crush", "bouncy", "metal_ball", "sheet_tear", "glass_pane", "direct_barrel")
PHASES = ("build", "first_frame", "stats", "view", "save", "load")


def _child(scene: str) -> dict:
    """One process: the CPU seconds of each phase of ``scene`` (configs/<scene>.toml)."""
    import crushfx
    from crushfx import checkpoint
    from crushfx.errors import ConfigError
    from crushfx.render.view import SceneView

    crushfx.init("cpu")
    cfg = crushfx.load_config(f"configs/{scene}.toml")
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
    except ConfigError:
        return out
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "s.npz"
        timed("save", lambda: checkpoint.save_state(sim, path, 1))
        other = crushfx.Simulation(cfg)
        timed("load", lambda: checkpoint.load_state(other, path))
    return out


def run(scene: str, cache: str) -> dict:
    env = {**os.environ, "TI_OFFLINE_CACHE_FILE_PATH": cache}
    done = subprocess.run([sys.executable, "-m", "crushfx.bench", "startup", "--child", scene], env=env,
                          capture_output=True, text=True, timeout=600)
    if done.returncode != 0:
        raise RuntimeError(f"startup {scene}: {done.stderr[-2000:]}")
    return json.loads(done.stdout.strip().splitlines()[-1])


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m crushfx.bench startup", description=__doc__.splitlines()[0])
    p.add_argument("--scenes", default=",".join(SCENES), help="comma list of configs/<name>.toml")
    p.add_argument("--repeats", type=int, default=3, help="processes per scene and cache state (medians)")
    p.add_argument("--child", help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if args.child:
        print(json.dumps(_child(args.child)))
        return 0
    scenes = args.scenes.split(",")
    missing = [s for s in scenes if not Path(f"configs/{s}.toml").is_file()]
    if missing or args.repeats < 1:
        print(f"bench startup: --scenes: no configs/{missing[0]}.toml" if missing else
              f"bench startup: --repeats must be at least 1, got {args.repeats}", file=sys.stderr)
        return 2
    rows = []
    for scene in scenes:
        runs = {"cold": [], "warm": []}
        for _ in range(args.repeats):
            with tempfile.TemporaryDirectory() as cache:  # empty, then filled by the cold run
                runs["cold"].append(run(scene, cache))
                runs["warm"].append(run(scene, cache))
        for state, got in runs.items():
            row = {"scene": scene, "cache": state}
            for phase in PHASES:
                values = [g[phase] for g in got if phase in g]
                if values:
                    row[phase] = float(np.median(values))
            row["total"] = sum(row.get(phase, 0.0) for phase in PHASES)
            rows.append(row)
            print(table([row], ["scene", "cache", *PHASES, "total"]), flush=True)
    print(table(rows, ["scene", "cache", *PHASES, "total"]))
    save("startup", {"unit": "CPU s", "repeats": args.repeats, "rows": rows})
    plot(rows)
    return 0


def plot(rows: list[dict]) -> Path:
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(8, 4))
    labels = [f"{r['scene']}\n{r['cache']}" for r in rows]
    bottom = np.zeros(len(rows))
    for phase in PHASES:
        values = np.array([r.get(phase, 0.0) for r in rows])
        ax.bar(labels, values, bottom=bottom, label=phase)
        bottom += values
    ax.set_ylabel("CPU s")
    ax.set_title("CPU seconds before a scene plays: kernel cache empty (cold), filled (warm)", fontsize=10)
    ax.legend(fontsize=7)
    ax.tick_params(axis="x", labelsize=6)
    fig.tight_layout()
    path = save_figure(fig, OUT / "startup.png")
    plt.close(fig)
    return path
