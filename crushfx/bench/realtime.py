"""``python -m crushfx.bench realtime``: the real-time factor (simulated seconds per wall second) of every spring
scene in configs/ under every integrator, simulation only, and in the interactive window under Xvfb.

Simulation only: the scene as its file says, with ``solver.integrator`` set; after 2 warm-up frames, frames are
timed one by one until ``--seconds`` of wall time (at least 3, at most ``--frames``); the factor is frame_dt /
the median wall time per frame (fracture scenes too: xpbd runs them with membrane constraints), and
``realtime_mean`` frame_dt / the mean (the costly frames of a crush count there); ``cpu_ms`` (median) and
``cpu_ms_mean``: the process's CPU time per frame, which other work on a shared machine does not inflate as much
(for a serialized scene, one busy thread, it is the wall time an idle machine would give). Window: ``python main.py
SCENE --trace`` on a private Xvfb screen at the scene's render size (960x540 by default) for ``--window-frames``
frames; the factor is the simulated time over the wall time of the frames after the first 20 (compile, warm-up),
with the medians of the frame's parts (SPLIT) from the trace.
Writes recordings/bench/realtime.json and realtime.png (a bar per scene and integrator, 1x marked).
``--bending``: instead, the can crushed under n-ring springs against dihedral hinges (realtime_bending.json).
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from crushfx.bench.common import OUT, integrators_list, pyplot, save, save_figure, scene_files, table
from crushfx.errors import OneLineParser, at_least, first_paragraph

INTEGRATORS = ("symplectic_euler", "verlet", "implicit_euler", "xpbd")
WINDOW_SCENES = ("metal_ball", "can_crush")
# the window's frame in parts (trace "split", ms): input, step (with the worker: waiting for its frame and writing
# it into the mirror; without: the simulation), view update, scene set-up, panel, show (rasterize + present), stats
SPLIT = ("input_ms", "step_ms", "view_ms", "scene_ms", "panel_ms", "show_ms", "stats_ms")
ROOT = Path(__file__).resolve().parents[2]


def spring_scenes() -> list[str]:
    import crushfx

    out = []
    for path in sorted((ROOT / "configs").glob("*.toml")):
        if crushfx.load_config(path).model.value == "springs":
            out.append(path.stem)
    return out


def sim_only(scene: str, integrator: str, seconds: float, max_frames: int) -> dict:
    """Median wall time per frame and the real-time factor of one scene under one integrator."""
    import crushfx

    path = ROOT / "configs" / f"{scene}.toml"
    row = {"scene": scene, "integrator": integrator}
    cfg = crushfx.load_config(path, [f'solver.integrator="{integrator}"'])
    with crushfx.Simulation(cfg) as sim:
        for _ in range(2):
            sim.step_frame()
        walls, cpus = [], []
        start = time.perf_counter()
        while len(walls) < max_frames and (len(walls) < 3 or time.perf_counter() - start < seconds):
            t, c = time.perf_counter(), time.process_time()
            sim.step_frame()
            walls.append(time.perf_counter() - t)
            cpus.append(time.process_time() - c)
        wall, mean, cpu = float(np.median(walls)), float(np.mean(walls)), float(np.median(cpus))
        return {**row, "particles": sim.n_particles, "springs": sim.arrays.n_springs, "dt": sim.dt,
                "substeps": sim.cfg.solver.substeps, "frame_dt": sim.frame_dt, "ms_per_frame": 1e3 * wall,
                "ms_mean": 1e3 * mean, "frames": len(walls), "realtime": sim.frame_dt / wall,
                "realtime_mean": sim.frame_dt / mean, "cpu_ms": 1e3 * cpu, "cpu_ms_mean": 1e3 * float(np.mean(cpus))}


def _xvfb():
    """A private Xvfb server: (process, DISPLAY)."""
    read, write = os.pipe()
    proc = subprocess.Popen(["Xvfb", "-displayfd", str(write), "-screen", "0", "1280x800x24", "-nolisten", "tcp"],
                            pass_fds=(write,), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    os.close(write)
    with os.fdopen(read) as f:
        number = f.readline().strip()
    return proc, f":{number}"


def window(scene: str, frames: int, in_process: bool = False) -> dict:
    """The scene in the real window under Xvfb: real-time factor over the frames after the first 20.
    ``in_process``: with CRUSHFX_WINDOW_PIPELINE=0 (simulation and drawing one after the other in one process)."""
    row = {"scene": scene, "mode": "window, in-process" if in_process else "window"}
    env = {**os.environ, **({"CRUSHFX_WINDOW_PIPELINE": "0"} if in_process else {})}
    if shutil.which("Xvfb") is None:
        return {**row, "note": "no Xvfb"}
    proc, display = _xvfb()
    try:
        with tempfile.TemporaryDirectory() as tmp:
            trace = Path(tmp) / "T.jsonl"
            res = subprocess.run([sys.executable, "main.py", f"configs/{scene}.toml", "--trace", str(trace),
                                  "--benchmark-frames", str(frames)], cwd=ROOT, capture_output=True, text=True,
                                 env={**env, "DISPLAY": display}, timeout=600)
            if res.returncode != 0 or not trace.exists():
                return {**row, "note": f"window exited {res.returncode}: {res.stderr.strip()[-200:]}"}
            rows = [json.loads(line) for line in trace.read_text().splitlines()]
    finally:
        proc.terminate()
        proc.wait()
    skip = min(20, len(rows) // 2)
    a, b = rows[skip], rows[-1]
    sim_ms = float(np.median([r["sim_ms"] for r in rows[skip:]]))
    draw_ms = float(np.median([r["draw_ms"] for r in rows[skip:]]))
    wall = b["wall"] - a["wall"]
    split = {f"{k}": float(np.median([r["split"][k] for r in rows[skip:] if k in r.get("split", {})]))
             for k in SPLIT if any(k in r.get("split", {}) for r in rows[skip:])}
    worker = {k: float(np.median([r[k] for r in rows[skip:]])) for k in ("wait_ms", "worker_idle_ms")
              if k in rows[skip]}
    return {**row, "frames": len(rows) - skip, "sim_ms": sim_ms, "draw_ms": draw_ms,
            "frame_ms": 1e3 * wall / (len(rows) - 1 - skip), **split, **worker,
            "fps": (len(rows) - 1 - skip) / wall, "realtime": (b["time"] - a["time"]) / wall}


BENDING = {  # name: overrides of configs/can_crush.toml (xpbd)
    "rings 2 (scene)": [],
    "rings 1 + hinges 5e-4": ["springs.bending_rings=1", "springs.dihedral_stiffness=5e-4"],
    "rings 1 + hinges 2e-3": ["springs.bending_rings=1", "springs.dihedral_stiffness=2e-3"],
    "rings 2 + hinges 5e-4": ["springs.dihedral_stiffness=5e-4"],
    "explicit reference": ['solver.integrator="symplectic_euler"'],
}


def bending(seconds: float = 0.6) -> list[dict]:
    """The can crushed and released under each bending model: the top's lowest point, where it ends at
    ``seconds`` (the press is back up at 0.13 s), springback = (end - lowest) / (start - lowest), yielded springs,
    and the cost (ms per 1/30 s of simulated time)."""
    import crushfx

    rows = []
    for name, overrides in BENDING.items():
        cfg = crushfx.load_config(ROOT / "configs" / "can_crush.toml", overrides)
        with crushfx.Simulation(cfg) as sim:
            top0 = low = sim.positions()[:, 1].max()
            wall, timed = 0.0, 0
            while sim.time < seconds:
                t = time.perf_counter()
                sim.step_frame()
                if sim.solver.n_steps > sim.cfg.solver.substeps:  # the first frame compiles: not timed
                    wall, timed = wall + time.perf_counter() - t, timed + 1
                low = min(low, sim.positions()[:, 1].max())
            top = sim.positions()[:, 1].max()
            s = sim.stats()
            rows.append({"bending": name, "top_start": top0, "top_lowest": low, "top_end": top,
                         "springback": (top - low) / (top0 - low), "yielded": s["plastic_springs"] / s["springs"],
                         "ms_per_30th_s": 1e3 * wall / (timed * sim.frame_dt * 30)})
    return rows


def plot(rows: list[dict], path: Path) -> None:
    plt = pyplot()
    scenes = sorted({r["scene"] for r in rows if "realtime" in r})
    fig, ax = plt.subplots(figsize=(10, 4.5))
    width = 0.8 / len(INTEGRATORS)
    for k, integ in enumerate(INTEGRATORS):
        vals = [next((r["realtime"] for r in rows if r["scene"] == s and r.get("integrator") == integ
                      and "realtime" in r), np.nan) for s in scenes]
        ax.bar(np.arange(len(scenes)) + (k - 1.5) * width, vals, width, label=integ)
    ax.axhline(1.0, color="k", lw=1, ls="--")
    ax.set_yscale("log")
    ax.set_xticks(np.arange(len(scenes)), scenes, rotation=20)
    ax.set_ylabel("real-time factor (simulation only)")
    ax.legend(fontsize=8)
    fig.tight_layout()
    save_figure(fig, path)
    plt.close(fig)


def main(argv=None) -> int:
    p = OneLineParser(prog="python -m crushfx.bench realtime", description=first_paragraph(__doc__))
    p.add_argument("--scenes", default="", help="comma list of configs/ stems (default: every spring scene)")
    p.add_argument("--integrators", type=integrators_list, default=",".join(INTEGRATORS),
                   help="comma list (default: all four)")
    p.add_argument("--seconds", type=at_least(0.01, float), default=2.0, help="wall time per case, s")
    p.add_argument("--frames", type=at_least(1), default=60, help="most frames per case")
    p.add_argument("--window", default=",".join(WINDOW_SCENES), help="scenes run in the window (empty: none)")
    p.add_argument("--window-frames", type=at_least(1), default=150, help="frames each window run plays")
    p.add_argument("--in-process", action="store_true",
                   help="also run each window scene with the simulation in the window's process, just before")
    p.add_argument("--bending", action="store_true", help="only: the can under n-ring springs vs dihedral hinges")
    args = p.parse_args(argv)
    import crushfx

    crushfx.init("cpu")
    if args.bending:
        rows = bending()
        print(table(rows, ["bending", "top_start", "top_lowest", "top_end", "springback", "yielded",
                           "ms_per_30th_s"]))
        print(f"wrote {save('realtime_bending', rows)}")
        return 0
    known = spring_scenes()
    scenes = [path.stem for path in scene_files(p, args.scenes, configs_only=True, empty_ok=True)] or known
    windows = [path.stem for path in scene_files(p, args.window, configs_only=True, option="--window",
                                                 empty_ok=True)]
    integrators = [s for s in args.integrators.split(",") if s]
    for name, values, valid in (("--scenes", scenes, known), ("--window", windows, known)):
        bad = [v for v in values if v not in valid]
        if bad:
            print(f"{name}: unknown {', '.join(bad)} (valid: {', '.join(valid)})", file=sys.stderr)
            return 2
    rows = [sim_only(s, i, args.seconds, args.frames) for s in scenes for i in integrators]
    print(table(rows, ["scene", "integrator", "particles", "springs", "dt", "substeps", "frames", "ms_per_frame",
                       "realtime", "ms_mean", "realtime_mean", "cpu_ms", "cpu_ms_mean", "note"]))
    modes = (True, False) if args.in_process else (False,)
    wrows = [window(s, args.window_frames, m) for s in windows for m in modes]
    if wrows:
        print(table(wrows, ["scene", "mode", "frames", "sim_ms", "draw_ms", "frame_ms", *SPLIT, "wait_ms",
                            "worker_idle_ms", "fps", "realtime", "note"]))
    path = save("realtime", {"simulation": rows, "window": wrows, "cpu_count": os.cpu_count()})
    plot(rows, OUT / "realtime.png")
    print(f"wrote {path} and {OUT / 'realtime.png'}")
    return 0
