"""``python -m crushfx.bench {accuracy,stability,throughput,all}``: the speed/accuracy trade, measured.

Each subcommand prints its table, writes ``recordings/bench/<name>.json`` and a PNG plot next to it. Defaults run in
a few minutes on 2 cores; flags make bigger sweeps (``--sizes``, ``--scenes``). Bodies are built with
:meth:`crushfx.Simulation.from_mesh` or from configs, never by hand.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

INTEGRATORS = ("symplectic_euler", "verlet", "implicit_euler")
OUT = Path("recordings/bench")


def _sim(cfg: dict, vertices, edges=None, triangles=None):
    import crushfx

    return crushfx.Simulation.from_mesh(vertices, triangles=triangles, edges=edges, config=cfg)


def _save(name: str, data) -> Path:
    OUT.mkdir(parents=True, exist_ok=True)
    path = OUT / f"{name}.json"
    path.write_text(json.dumps(data, indent=1))
    return path


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _table(rows: list[dict], cols: list[str]) -> str:
    def fmt(v):
        return f"{v:.4g}" if isinstance(v, float) else str(v)

    widths = [max(len(c), *(len(fmt(r.get(c, ""))) for r in rows)) for c in cols]
    lines = ["  ".join(c.ljust(w) for c, w in zip(cols, widths, strict=True))]
    lines += ["  ".join(fmt(r.get(c, "")).ljust(w) for c, w in zip(cols, widths, strict=True)) for r in rows]
    return "\n".join(lines)


# -- accuracy ---------------------------------------------------------------------------------------
ACCURACY_SCENES = "oscillator,sheet"  # the default set; the can (slow: a 2e-8 s reference) is asked for by name


def _scene(name: str, integrator: str, dt, precision: str):
    """(simulation, simulated seconds) of a reference scene."""
    from crushfx.benchscenes import cloth_grid, oscillator

    solver = {"integrator": integrator, "dt": dt, "precision": precision, "cg_tolerance": 1e-7}
    if name == "oscillator":
        v, e = oscillator()
        cfg = {"gravity": [0, 0, 0], "body": {"mass": 2.0}, "solver": solver,
               "springs": {"stiffness": 100.0, "damping": 0.0, "strain_iterations": 0}}
        sim = _sim(cfg, v, edges=e)
        x = sim.positions()
        x[1, 0] = 1.1
        sim.set_positions(x)
        return sim, 1.0
    if name == "sheet":  # a hanging cloth, pinned at two corners, swinging under gravity
        v, t, e = cloth_grid(12, 0.05)
        v = v[:, [0, 2, 1]]  # hang it in the xy plane
        cfg = {"body": {"mass": 0.05}, "solver": solver,
               "springs": {"stiffness": 200.0, "damping": 0.01, "strain_iterations": 0}}
        sim = _sim(cfg, v, edges=e, triangles=t)
        sim.pin([0, 11])
        return sim, 0.5
    if name == "can":
        import crushfx

        cfg = crushfx.load_config("configs/can_crush.toml", overrides=[
            f"solver.integrator=\"{integrator}\"", f"solver.dt={dt}", f"solver.precision=\"{precision}\""])
        return crushfx.Simulation(cfg), 0.01  # the press reaches the can at 1.7 ms and crushes for the rest
    raise SystemExit(f"bench: unknown scene {name!r}")


def _run_to(sim, t_end: float) -> float:
    """Step to t_end (s) in chunks; returns wall seconds."""
    n = max(1, int(round(t_end / sim.dt)))
    chunk = max(1, min(n, 200))
    t0 = time.perf_counter()
    done = 0
    while done < n:
        k = min(chunk, n - done)
        sim.step(k)
        done += k
    return time.perf_counter() - t0


def _stable_dt(name: str) -> float:
    sim, _ = _scene(name, "symplectic_euler", 1e-4, "f64")
    try:
        return sim.solver.dt_stable
    finally:
        sim.close()


def bench_accuracy(args) -> list[dict]:
    """Error against a reference run vs wall seconds per simulated second, per integrator x dt x precision."""
    rows = []
    for name in args.scenes.split(","):
        dts = _stable_dt(name) * np.array([0.9, 0.3, 0.1, 0.03, 0.009])
        ref = None
        if name != "oscillator":  # f64 Verlet (second order) at dt 16x below the smallest tested
            sim, t_end = _scene(name, "verlet", float(dts[-1] / 16), "f64")
            _run_to(sim, t_end)
            ref, ref_t = sim.positions(), sim.time
            sim.close()
        for integrator in INTEGRATORS:
            grid = (np.concatenate([[10 * dts[0], 3 * dts[0]], dts]) if integrator == "implicit_euler" else dts)
            for precision in ("f32", "f64"):
                for dt in grid:
                    sim, t_end = _scene(name, integrator, float(dt), precision)
                    _run_to(sim, min(t_end, 2 * sim.dt))  # compile outside the timing
                    sim.close()
                    sim, t_end = _scene(name, integrator, float(dt), precision)
                    try:
                        wall = _run_to(sim, t_end)
                        x = sim.positions()
                    except Exception as exc:  # UnstableError: record it, never a silent NaN
                        rows.append({"scene": name, "integrator": integrator, "precision": precision,
                                     "dt": float(dt), "error": math.inf, "cost": math.nan, "note": type(exc).__name__})
                        sim.close()
                        continue
                    if ref is None:
                        w = math.sqrt(200.0)
                        exact = 0.1 * math.cos(w * sim.time)
                        err = abs(x[1, 0] - x[0, 0] - 1.0 - exact)
                    else:
                        err = float(np.sqrt(np.mean(np.sum((x - ref) ** 2, axis=1))))
                        if abs(sim.time - ref_t) > 0.5 * sim.dt:
                            err = math.nan
                    rows.append({"scene": name, "integrator": integrator, "precision": precision, "dt": float(dt),
                                 "error": err, "cost": wall / sim.time, "note": ""})
                    sim.close()
    print(_table(rows, ["scene", "integrator", "precision", "dt", "error", "cost", "note"]))
    print("error: m (oscillator: |x - x_exact| of the spring extension; else RMS position error against an f64 "
          "Verlet run at dt_min / 16); cost: wall seconds per simulated second")
    scenes = sorted({r["scene"] for r in rows}, key=args.scenes.split(",").index)
    out_name = "accuracy" if args.scenes == ACCURACY_SCENES else "accuracy_" + "_".join(scenes)
    _save(out_name, rows)
    plt = _plt()
    fig, axes = plt.subplots(1, len(scenes), figsize=(5.5 * len(scenes), 4.5), squeeze=False)
    for ax, name in zip(axes[0], scenes, strict=True):
        for integrator in INTEGRATORS:
            for precision, style in (("f32", "--"), ("f64", "-")):
                pts = [(r["cost"], r["error"]) for r in rows if r["scene"] == name and r["integrator"] == integrator
                       and r["precision"] == precision and math.isfinite(r["error"]) and r["error"] > 0]
                if pts:
                    c, e = zip(*sorted(pts), strict=True)
                    ax.loglog(c, e, style, marker="o", ms=3, label=f"{integrator} {precision}")
        ax.set(title=name, xlabel="wall s per simulated s", ylabel="error (m)")
        ax.grid(True, which="both", alpha=0.3)
    axes[0][0].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(OUT / f"{out_name}_pareto.png", dpi=110)
    return rows


# -- stability --------------------------------------------------------------------------------------
def _stable_cell(integrator: str, k: float, dt: float, v, t, e, mass: float, steps: int) -> tuple[bool, float]:
    """Run the perturbed grid ``steps`` steps: (stable = finite and E <= 10 E0 throughout, the solver's dt bound)."""
    cfg = {"gravity": [0, 0, 0], "body": {"mass": mass},
           "springs": {"stiffness": float(k), "damping": 0.0, "strain_iterations": 0},
           "solver": {"integrator": integrator, "dt": float(dt), "cg_iterations": 100}}
    sim = _sim(cfg, v, edges=e, triangles=t)
    sim.set_positions(v + np.random.default_rng(0).normal(0, 0.005, v.shape))
    s = sim.stats()
    e0 = s["kinetic_energy"] + s["elastic_energy"]
    stable = True
    try:
        for _ in range(steps // 50):
            sim.step(50)
            s = sim.stats()
            if not s["kinetic_energy"] + s["elastic_energy"] <= 10 * e0:
                stable = False
                break
    except Exception:  # UnstableError
        stable = False
    bound = sim.solver.dt_stable
    sim.close()
    return stable, bound


def omega_max_assembled(vertices: np.ndarray, edges: np.ndarray, k: float, m: float) -> float:
    """Largest angular frequency (rad/s) of the assembled spring network at rest: sqrt of the largest eigenvalue
    of M^-1 K, K the 3N x 3N stiffness matrix sum_s k (d d^T) over springs (unit d), equal masses m. Dense: for
    the small stability body only."""
    n = len(vertices)
    stiffness = np.zeros((3 * n, 3 * n))
    for i, j in edges:
        d = vertices[j] - vertices[i]
        block = k * np.outer(d, d) / np.dot(d, d)
        for a, b, sign in ((i, i, 1), (j, j, 1), (i, j, -1), (j, i, -1)):
            stiffness[3 * a:3 * a + 3, 3 * b:3 * b + 3] += sign * block
    return float(np.sqrt(np.linalg.eigvalsh(stiffness / m).max()))


def bench_stability(args) -> list[dict]:
    """Stable (finite, energy <= 10 x initial over the run) or not on a k x dt grid, per integrator; for the
    explicit integrators the boundary is then bisected (in log dt) to within a few per cent."""
    from crushfx.benchscenes import cloth_grid

    ks = np.logspace(1, 7, 7)
    dts = np.logspace(-6, -2, 9)
    v, t, e = cloth_grid(4, 0.1)
    mass = 0.1
    m = mass / len(v)
    rows = []
    for integrator in INTEGRATORS:
        for k in ks:
            for dt in dts:
                stable, bound = _stable_cell(integrator, k, dt, v, t, e, mass, args.steps)
                rows.append({"integrator": integrator, "k": float(k), "dt": float(dt), "stable": stable,
                             "dt_gershgorin": bound, "dt_2_over_wmax": 2.0 / math.sqrt(2 * k / m)})
    summary = []
    for integrator in INTEGRATORS:
        for k in ks:
            cells = [r for r in rows if r["integrator"] == integrator and r["k"] == k]
            ok = [r["dt"] for r in cells if r["stable"]]
            bad = [r["dt"] for r in cells if not r["stable"]]
            lo, hi = (max(ok) if ok else 0.0), (min(bad) if bad else math.inf)
            if 0.0 < lo < hi < math.inf:
                for _ in range(args.bisect):  # log-bisection of the boundary
                    mid = math.sqrt(lo * hi)
                    if _stable_cell(integrator, k, mid, v, t, e, mass, args.steps)[0]:
                        lo = mid
                    else:
                        hi = mid
            theory = cells[0]["dt_2_over_wmax"]
            exact = 2.0 / omega_max_assembled(v, e, float(k), m)
            boundary = math.sqrt(lo * hi) if 0.0 < lo < hi < math.inf else lo
            summary.append({"integrator": integrator, "k": float(k), "largest_stable_dt": lo,
                            "smallest_unstable_dt": hi, "2/w_max": theory,
                            "boundary/theory": boundary / theory if hi < math.inf else math.inf,
                            "2/w_assembled": exact,
                            "boundary/assembled": boundary / exact if hi < math.inf else math.inf,
                            "gershgorin_dt": cells[0]["dt_gershgorin"],
                            "agrees_x2": bool(hi == math.inf or theory / 2 <= boundary <= 2 * theory)})
    print(_table(summary, ["integrator", "k", "largest_stable_dt", "smallest_unstable_dt", "2/w_max",
                           "boundary/theory", "2/w_assembled", "boundary/assembled", "gershgorin_dt", "agrees_x2"]))
    print(f"grid: 4x4 cloth (stretch+shear+bend), {mass} kg, {args.steps} steps, stable = finite and E <= 10 E0; "
          f"half-decade dt grid, then {args.bisect} log-bisections of each explicit boundary")
    _save("stability", {"cells": rows, "summary": summary})
    plt = _plt()
    fig, axes = plt.subplots(1, 3, figsize=(14, 4.2), sharey=True)
    for ax, integrator in zip(axes, INTEGRATORS, strict=True):
        grid = np.array([[next(r["stable"] for r in rows if r["integrator"] == integrator and r["k"] == k
                               and r["dt"] == dt) for dt in dts] for k in ks], float)
        ax.pcolormesh(np.log10(dts), np.log10(ks), grid, cmap="RdYlGn", vmin=0, vmax=1, shading="nearest")
        theory = [2.0 / math.sqrt(2 * k / m) for k in ks]
        gersh = [next(r["dt_gershgorin"] for r in rows if r["k"] == k) for k in ks]
        ax.plot(np.log10(theory), np.log10(ks), "k-", lw=2, label="2 / w_max")
        ax.plot(np.log10(gersh), np.log10(ks), "b--", lw=1.5, label="solver's Gershgorin dt")
        measured = [(math.sqrt(r["largest_stable_dt"] * r["smallest_unstable_dt"]), r["k"]) for r in summary
                     if r["integrator"] == integrator and 0 < r["largest_stable_dt"]
                     and r["smallest_unstable_dt"] < math.inf]
        if measured:
            mdt, mk = zip(*measured, strict=True)
            ax.plot(np.log10(mdt), np.log10(mk), "ko", mfc="white", ms=6, label="measured boundary (bisected)")
        ax.set(title=f"{integrator} (green: stable)", xlabel="log10 dt (s)", xlim=(-6.25, -1.75))
    axes[0].set_ylabel("log10 k (N/m)")
    axes[0].legend(fontsize=8, loc="lower left")
    fig.tight_layout()
    fig.savefig(OUT / "stability.png", dpi=110)
    return summary


# -- throughput -------------------------------------------------------------------------------------
def _grid_body(n: int, integrator: str, substeps: int, dt: float, damping: float, k: float, mass_per: float):
    from crushfx.benchscenes import cloth_grid

    v, t, e = cloth_grid(n, 0.1)
    cfg = {"body": {"mass": mass_per * len(v)},
           "springs": {"stiffness": k, "damping": damping, "strain_iterations": 0},
           "solver": {"integrator": integrator, "dt": dt, "substeps": substeps},
           "walls": [{"type": "plane", "point": [0, -1.0, 0]}]}
    return _sim(cfg, v, edges=e, triangles=t)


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
    from crushfx import reference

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
    print(_table(rows, ["body", "threads", "integrator", "vertices", "springs", "steps_per_s",
                        "ns_per_spring_step", "x_reference", "ms_per_frame", "launches_per_step", "finite"]))
    print(f"medians of {args.repeats} run(s); x_reference = median over runs of (this / reference_gather) in the "
          "same run and thread count")
    print("grid: Warp cloth set-up (stretch+shear+bend springs, k = 1000, 0.1 kg per particle, spacing 0.1, "
          "damping 10, 16 substeps per 1/60 s frame, floor); reference_gather: hand-written Taichi gather")
    name = f"throughput_grid{args.grid}" if args.grid else "throughput"
    _save(name, rows)
    plt = _plt()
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


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m crushfx.bench", description=__doc__.splitlines()[0])
    sub = p.add_subparsers(dest="cmd", required=True)
    for name in ("accuracy", "stability", "throughput", "all", "_child"):
        s = sub.add_parser(name)
        s.add_argument("--scenes", default=ACCURACY_SCENES, help="accuracy: comma list of oscillator,sheet,can")
        s.add_argument("--steps", type=int, default=200, help="stability: steps per cell")
        s.add_argument("--bisect", type=int, default=5, help="stability: bisections of each explicit boundary")
        s.add_argument("--sizes", default="32,64,128", help="throughput: grid sides (632 gives 400k vertices)")
        s.add_argument("--grid", type=int, default=0, help="throughput: only this grid side (Warp set-up: 128)")
        s.add_argument("--seconds", type=float, default=1.0, help="throughput: timing per case, s")
        s.add_argument("--threads", type=int, default=2)
        s.add_argument("--repeats", type=int, default=3, help="throughput: runs to take medians over")
        s.add_argument("--can", action="store_true")
    args = p.parse_args(argv)
    if args.cmd == "_child":
        _throughput_child(args)
        return 0
    import crushfx

    crushfx.init("cpu")
    for name, fn in (("accuracy", bench_accuracy), ("stability", bench_stability), ("throughput", bench_throughput)):
        if args.cmd in (name, "all"):
            print(f"== bench {name}")
            fn(args)
    return 0


if __name__ == "__main__":
    sys.exit(main())
