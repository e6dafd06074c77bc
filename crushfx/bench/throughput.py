"""``python -m crushfx.bench throughput``: steps per second and ns per spring per step against size, per
integrator and thread count, beside the hand-written references (crushfx/bench/reference.py: a one-loop
double-buffered gather and a serialized-frame scatter) of the same run.

Grid set-up (issue #12.2): stretch+shear+bend springs (about 6 per vertex), k = 1000 N/m, damping 0.05 N s/m,
1 g per vertex, spacing 1 cm, dt = 2e-4 s, gravity, a frictionless floor 1 m below; STEPS_PER_CALL substeps per
``step(n)`` call (and per reference call)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time

import numpy as np

from crushfx.bench import reference
from crushfx.bench.common import CONFIGS, OUT, pyplot, save, save_figure, sim_from_mesh, table

STEPS_PER_CALL = 20
ROUNDS = 7  # interleaved timing rounds per size (_throughput_child)
GRID = {"spacing": 0.01, "k": 1000.0, "mass": 1e-3, "damping": 0.05, "dt": 2e-4, "floor": -1.0}


def _grid_body(n: int, integrator: str):
    from crushfx.bench.scenes import cloth_grid

    g = GRID
    v, t, e = cloth_grid(n, g["spacing"])
    cfg = {"body": {"mass": g["mass"] * len(v)},
           "springs": {"stiffness": g["k"], "damping": g["damping"], "strain_iterations": 0},
           "solver": {"integrator": integrator, "dt": g["dt"], "substeps": STEPS_PER_CALL},
           "walls": [{"type": "plane", "point": [0, g["floor"], 0], "friction": 0.0}]}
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


def _timed(call, steps_per_call: int, min_seconds: float) -> float:
    """Wall seconds per step of ``call()`` (``steps_per_call`` steps, synchronous), over at least ``min_seconds``."""
    calls, t0 = 0, time.perf_counter()
    while True:
        call()
        calls += 1
        el = time.perf_counter() - t0
        if el > min_seconds:
            return el / (calls * steps_per_call)


def _grid_cases(n: int, integrators: list[str]) -> list[dict]:
    """Every form timed at grid side n, each compiled by one untimed call: CrushFX per integrator (through
    ``sim.step``, its finiteness check included) and the hand-written references."""
    import taichi as ti

    cases = []
    for integrator in integrators:
        sim = _grid_body(n, integrator)
        sim.step(STEPS_PER_CALL)
        cases.append({"name": integrator, "obj": sim, "call": lambda sim=sim: sim.step(STEPS_PER_CALL),
                      "vertices": sim.n_particles, "springs": sim.arrays.n_springs, "launches0": sim.solver.launches})
    for name, form in reference.REFERENCES.items():
        ref = form(n, **GRID)
        call = lambda ref=ref: (ref.advance(STEPS_PER_CALL), ti.sync())  # noqa: E731
        call()
        cases.append({"name": name, "obj": ref, "call": call, "vertices": ref.n, "springs": ref.n_springs,
                      "launches": 1.0 / STEPS_PER_CALL if form is reference.SerialScatter else 1.0})
    return cases


def _throughput_child(args) -> list[dict]:
    """Runs in a subprocess whose Taichi has ``--threads`` CPU threads; prints JSON rows. At each size every form
    is timed in ROUNDS interleaved rounds of ``--seconds`` / ROUNDS each (the order reversed every other round), so a
    load change on the shared machine falls on all of them; a row's time is the median of its rounds."""
    import crushfx

    crushfx.init("cpu", threads=args.threads)
    rows = []
    for n in [int(s) for s in args.sizes.split(",")]:
        cases = _grid_cases(n, args.integrators.split(","))
        times = {c["name"]: [] for c in cases}
        for r in range(ROUNDS):
            for c in cases if r % 2 == 0 else cases[::-1]:
                times[c["name"]].append(_timed(c["call"], STEPS_PER_CALL, args.seconds / ROUNDS))
        for c in cases:
            per_step = float(np.median(times[c["name"]]))
            obj = c["obj"]
            if "launches0" in c:  # CrushFX: launches counted over every step it took, compile call included
                launches = (obj.solver.launches - c["launches0"]) / (obj.solver.n_steps - STEPS_PER_CALL)
                finite = obj.stats()["finite"]
            else:
                launches, finite = c["launches"], bool(np.isfinite(obj.positions()).all())
            rows.append({"body": f"grid {n}x{n}", "threads": args.threads, "integrator": c["name"],
                         "vertices": c["vertices"], "springs": c["springs"], "steps_per_s": 1 / per_step,
                         "ns_per_spring_step": per_step / c["springs"] * 1e9,
                         "ms_per_call": STEPS_PER_CALL * per_step * 1e3, "launches_per_step": launches,
                         "finite": finite, "rounds_ns": [t / c["springs"] * 1e9 for t in times[c["name"]]]})
            obj.close()
    if args.can:
        for integrator in args.integrators.split(","):
            cfg = crushfx.load_config(CONFIGS / "can_crush.toml", overrides=[f"solver.integrator=\"{integrator}\""])
            sim = crushfx.Simulation(cfg)
            launches0 = sim.solver.launches
            per_step, steps = _time_steps(sim, cfg.solver.substeps, args.seconds)
            st = sim.stats()
            rows.append({"body": "can_crush.toml", "threads": args.threads, "integrator": integrator,
                         "vertices": sim.n_particles, "springs": st["springs"], "steps_per_s": 1 / per_step,
                         "ns_per_spring_step": per_step / st["springs"] * 1e9,
                         "ms_per_call": cfg.solver.substeps * per_step * 1e3,
                         "launches_per_step": (sim.solver.launches - launches0) / (steps + cfg.solver.substeps),
                         "finite": st["finite"]})
            sim.close()
    print(json.dumps(rows))
    return rows


def _median_rows(runs: list[list[dict]]) -> list[dict]:
    """Per (body, threads, integrator): the median of every timing over the runs, and x_best_ref: the median, over
    every round of every run, of its ns per spring per step over the fastest hand-written reference's in the same
    round (same run, body and thread count)."""
    key = lambda r: (r["body"], r["threads"], r["integrator"])  # noqa: E731
    out = []
    for proto in runs[0]:
        same = [next(r for r in run if key(r) == key(proto)) for run in runs]
        row = dict(proto)
        for field in ("steps_per_s", "ns_per_spring_step", "ms_per_call", "launches_per_step"):
            row[field] = float(np.median([r[field] for r in same]))
        row["finite"] = all(r["finite"] for r in same)
        ratios = []  # per round: this form / the fastest reference of that round (the same seconds, interleaved)
        for r, run in zip(same, runs, strict=True):
            refs = [q["rounds_ns"] for q in run if (q["body"], q["threads"]) == key(proto)[:2]
                    and q["integrator"].startswith("ref_")]
            if refs and "rounds_ns" in r:
                per_round = zip(*refs, strict=True)  # each round's reference times
                ratios += [mine / min(best) for mine, best in zip(r["rounds_ns"], per_round, strict=True)]
        if ratios:
            row["x_best_ref"] = float(np.median(ratios))
        row.pop("rounds_ns", None)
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
                   "--seconds", str(args.seconds), "--integrators", args.integrators]
            cmd += ["--can"] if not args.grid else []
            out = subprocess.run(cmd, capture_output=True, text=True, env=dict(os.environ), check=True).stdout
            run += json.loads(out.strip().splitlines()[-1])
        runs.append(run)
    rows = _median_rows(runs)
    print(table(rows, ["body", "threads", "integrator", "vertices", "springs", "steps_per_s",
                        "ns_per_spring_step", "x_best_ref", "ms_per_call", "launches_per_step", "finite"]))
    print(f"medians of {args.repeats} run(s) of {ROUNDS} interleaved rounds; x_best_ref = median over every round of "
          "(this / the faster of ref_one_loop_gather and ref_serial_scatter in that round)")
    print(f"grid: stretch+shear+bend springs, k = 1000 N/m, damping 0.05 N s/m, 1 g per vertex, spacing 1 cm, "
          f"dt = 2e-4 s, floor; {STEPS_PER_CALL} substeps per call")
    name = f"throughput_grid{args.grid}" if args.grid else "throughput"
    save(name, rows)
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(7, 4.5))
    for integrator in (*args.integrators.split(","), *reference.REFERENCES):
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
    save_figure(fig, OUT / f"{name}.png")
    return rows

