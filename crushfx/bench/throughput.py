"""``python -m crushfx.bench throughput``: steps per second and ns per spring per step against size, per
integrator and thread count, beside the hand-written references (crushfx/bench/reference.py) of the same run."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time

import numpy as np

from crushfx.bench.common import INTEGRATORS, OUT, pyplot, save, sim_from_mesh, table


def _grid_body(n: int, integrator: str, substeps: int, dt: float, damping: float, k: float, mass_per: float):
    from crushfx.bench.scenes import cloth_grid

    v, t, e = cloth_grid(n, 0.1)
    cfg = {"body": {"mass": mass_per * len(v)},
           "springs": {"stiffness": k, "damping": damping, "strain_iterations": 0},
           "solver": {"integrator": integrator, "dt": dt, "substeps": substeps},
           "walls": [{"type": "plane", "point": [0, -1.0, 0]}]}
    return sim_from_mesh(cfg, v, edges=e, triangles=t)


def _time_steps(sim, steps_per_call: int, min_seconds: float) -> tuple[float, int]:
    sim.step(steps_per_call)  # compile
    calls, t0 = 0, time.perf_counter()
    while True:
        sim.step(steps_per_call)
        calls += 1
        el = time.perf_counter() - t0
        if el > min_seconds:
            return el / (calls * steps_per_call), calls * steps_per_call


def _throughput_child(args) -> list[dict]:
    """Runs in a subprocess whose Taichi has ``--threads`` CPU threads; prints JSON rows."""
    import crushfx
    from crushfx.bench import reference

    crushfx.init("cpu", threads=args.threads)
    rows = []
    for n in [int(s) for s in args.sizes.split(",")]:
        for integrator in INTEGRATORS:
            # Warp cloth set-up: k = 1000, 0.1 kg per particle, damping 10, 16 substeps of a 1/60 s frame
            sim = _grid_body(n, integrator, 16, 1.0 / 960, 10.0, 1000.0, 0.1)
            launches0 = sim.solver.launches
            per_step, steps = _time_steps(sim, 16, args.seconds)
            launches = (sim.solver.launches - launches0) / (steps + 16)
            st = sim.stats()
            rows.append({"body": f"grid {n}x{n}", "threads": args.threads, "integrator": integrator,
                         "vertices": sim.n_particles, "springs": st["springs"], "steps_per_s": 1 / per_step,
                         "ns_per_spring_step": per_step / st["springs"] * 1e9, "ms_per_frame": 16 * per_step * 1e3,
                         "launches_per_step": launches, "finite": st["finite"]})
            sim.close()
        ref = reference.GatherCloth(n)
        per_step = ref.time(16, args.seconds)
        rows.append({"body": f"grid {n}x{n}", "threads": args.threads, "integrator": "reference_gather",
                     "vertices": n * n, "springs": ref.n_springs, "steps_per_s": 1 / per_step,
                     "ns_per_spring_step": per_step / ref.n_springs * 1e9, "ms_per_frame": 16 * per_step * 1e3,
                     "launches_per_step": 1.0, "finite": True})
        ref.close()
    if args.can:
        for integrator in INTEGRATORS:
            cfg = crushfx.load_config("configs/can_crush.toml", overrides=[f"solver.integrator=\"{integrator}\""])
            sim = crushfx.Simulation(cfg)
            launches0 = sim.solver.launches
            per_step, steps = _time_steps(sim, cfg.solver.substeps, args.seconds)
            st = sim.stats()
            rows.append({"body": "can_crush.toml", "threads": args.threads, "integrator": integrator,
                         "vertices": sim.n_particles, "springs": st["springs"], "steps_per_s": 1 / per_step,
                         "ns_per_spring_step": per_step / st["springs"] * 1e9,
                         "ms_per_frame": cfg.solver.substeps * per_step * 1e3,
                         "launches_per_step": (sim.solver.launches - launches0) / (steps + cfg.solver.substeps),
                         "finite": st["finite"]})
            sim.close()
    print(json.dumps(rows))
    return rows


def _median_rows(runs: list[list[dict]]) -> list[dict]:
    """Per (body, threads, integrator): the median of every timing over the runs, and the median per-run ratio of
    ns per spring per step to the hand-written reference of the same run and thread count."""
    key = lambda r: (r["body"], r["threads"], r["integrator"])  # noqa: E731
    out = []
    for proto in runs[0]:
        same = [next(r for r in run if key(r) == key(proto)) for run in runs]
        row = dict(proto)
        for field in ("steps_per_s", "ns_per_spring_step", "ms_per_frame", "launches_per_step"):
            row[field] = float(np.median([r[field] for r in same]))
        row["finite"] = all(r["finite"] for r in same)
        refs = [next((r for r in run if (r["body"], r["threads"]) == key(proto)[:2]
                      and r["integrator"] == "reference_gather"), None) for run in runs]
        if all(refs):
            row["x_reference"] = float(np.median([r["ns_per_spring_step"] / ref["ns_per_spring_step"]
                                                  for r, ref in zip(same, refs, strict=True)]))
        out.append(row)
    return out


def bench_throughput(args) -> list[dict]:
    """Steps per second and ns per spring per step against size, per integrator, with 1 and 2 CPU threads."""
    sizes = str(args.grid) if args.grid else args.sizes
    runs = []  # one list of rows per repeat: every ratio below compares rows of the same run
    for _ in range(args.repeats):
        run = []
        for threads in (1, 2):
            cmd = [sys.executable, "-m", "crushfx.bench", "_child", "--threads", str(threads), "--sizes", sizes,
                   "--seconds", str(args.seconds)] + (["--can"] if not args.grid else [])
            out = subprocess.run(cmd, capture_output=True, text=True, env=dict(os.environ), check=True).stdout
            run += json.loads(out.strip().splitlines()[-1])
        runs.append(run)
    rows = _median_rows(runs)
    print(table(rows, ["body", "threads", "integrator", "vertices", "springs", "steps_per_s",
                        "ns_per_spring_step", "x_reference", "ms_per_frame", "launches_per_step", "finite"]))
    print(f"medians of {args.repeats} run(s); x_reference = median over runs of (this / reference_gather) in the "
          "same run and thread count")
    print("grid: Warp cloth set-up (stretch+shear+bend springs, k = 1000, 0.1 kg per particle, spacing 0.1, "
          "damping 10, 16 substeps per 1/60 s frame, floor); reference_gather: hand-written Taichi gather")
    name = f"throughput_grid{args.grid}" if args.grid else "throughput"
    save(name, rows)
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(7, 4.5))
    for integrator in (*INTEGRATORS, "reference_gather"):
        for threads, style in ((1, "--"), (2, "-")):
            pts = sorted((r["vertices"], r["ns_per_spring_step"]) for r in rows if r["integrator"] == integrator
                         and r["threads"] == threads and r["body"].startswith("grid"))
            if pts:
                x, y = zip(*pts, strict=True)
                ax.loglog(x, y, style, marker="o", ms=3, label=f"{integrator}, {threads} thread(s)")
    ax.set(xlabel="vertices", ylabel="ns per spring per step", title="cloth grid throughput")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(OUT / f"{name}.png", dpi=110)
    return rows

