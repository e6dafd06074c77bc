"""``python -m crushfx.bench accuracy``: error against cost per integrator and dt (oscillator, sheet, can)."""

from __future__ import annotations

import math
import time

import numpy as np

from crushfx.bench.common import CONFIGS, INTEGRATORS, OUT, pyplot, save, save_figure, sim_from_mesh, table
from crushfx.errors import ConfigError

SCENE_NAMES = ("oscillator", "sheet", "can")
ACCURACY_SCENES = "oscillator,sheet"  # the default set; the can (slow: a 2e-8 s reference) is asked for by name


def _scene(name: str, integrator: str, dt, precision: str):
    """(simulation, simulated seconds) of a reference scene."""
    from crushfx.bench.scenes import cloth_grid, oscillator

    solver = {"integrator": integrator, "dt": dt, "precision": precision, "cg_tolerance": 1e-7}
    if name == "oscillator":
        v, e = oscillator()
        cfg = {"gravity": [0, 0, 0], "body": {"mass": 2.0}, "solver": solver,
               "springs": {"stiffness": 100.0, "damping": 0.0, "strain_iterations": 0}}
        sim = sim_from_mesh(cfg, v, edges=e)
        x = sim.positions()
        x[1, 0] = 1.1
        sim.set_positions(x)
        return sim, 1.0
    if name == "sheet":  # a hanging cloth, pinned at two corners, swinging under gravity
        v, t, e = cloth_grid(12, 0.05)
        v = v[:, [0, 2, 1]]  # hang it in the xy plane
        cfg = {"body": {"mass": 0.05}, "solver": solver,
               "springs": {"stiffness": 200.0, "damping": 0.01, "strain_iterations": 0}}
        sim = sim_from_mesh(cfg, v, edges=e, triangles=t)
        sim.pin([0, 11])
        return sim, 0.5
    if name == "can":
        import crushfx

        cfg = crushfx.load_config(CONFIGS / "can_crush.toml", overrides=[
            f"solver.integrator=\"{integrator}\"", f"solver.dt={dt}", f"solver.precision=\"{precision}\""])
        return crushfx.Simulation(cfg), 0.01  # the press reaches the can at 1.7 ms and crushes for the rest
    raise ConfigError(f"--scenes: unknown scene {name!r} ({', '.join(SCENE_NAMES)})")


def _run_to(sim, t_end: float) -> tuple[float, int, np.ndarray, float]:
    """Step to t_end (s) in chunks: (wall seconds and steps timed, the positions and the time at t_end). The first
    step compiles the scene's kernels (a new simulation compiles its own: its fields are compiled into them) and is
    not timed; when it alone reaches t_end, one more step after it is timed instead."""
    n = max(1, int(round(t_end / sim.dt)))
    sim.step(1)
    done, wall = 1, 0.0
    while done < n:
        k = min(200, n - done)
        t0 = time.perf_counter()
        sim.step(k)
        wall += time.perf_counter() - t0
        done += k
    x, t_x = sim.positions(), sim.time
    if n == 1:
        t0 = time.perf_counter()
        sim.step(1)
        wall = time.perf_counter() - t0
    return wall, max(n - 1, 1), x, t_x


def _stable_dt(name: str) -> float:
    sim, _ = _scene(name, "symplectic_euler", "auto", "f64")  # only its dt_stable is read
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
            _, _, ref, ref_t = _run_to(sim, t_end)
            sim.close()
        for integrator in INTEGRATORS:
            large = integrator in ("implicit_euler", "xpbd")  # unconditionally stable: larger steps too
            grid = np.concatenate([[10 * dts[0], 3 * dts[0]], dts]) if large else dts
            for precision in ("f32", "f64"):
                for dt in grid:
                    sim, t_end = _scene(name, integrator, float(dt), precision)
                    try:
                        wall, timed, x, t_x = _run_to(sim, t_end)
                    except Exception as exc:  # UnstableError: record it, never a silent NaN
                        rows.append({"scene": name, "integrator": integrator, "precision": precision,
                                     "dt": float(dt), "error": math.inf, "cost": math.nan, "note": type(exc).__name__})
                        sim.close()
                        continue
                    if ref is None:
                        w = math.sqrt(200.0)
                        exact = 0.1 * math.cos(w * t_x)
                        err = abs(x[1, 0] - x[0, 0] - 1.0 - exact)
                    else:
                        err = float(np.sqrt(np.mean(np.sum((x - ref) ** 2, axis=1))))
                        if abs(t_x - ref_t) > 0.5 * sim.dt:
                            err = math.nan
                    rows.append({"scene": name, "integrator": integrator, "precision": precision, "dt": float(dt),
                                 "error": err, "cost": wall / (timed * sim.dt), "note": ""})
                    sim.close()
    print(table(rows, ["scene", "integrator", "precision", "dt", "error", "cost", "note"]))
    print("error: m (oscillator: |x - x_exact| of the spring extension; else RMS position error against an f64 "
          "Verlet run at dt_min / 16); cost: wall seconds per simulated second, the first step (it compiles) not timed")
    scenes = sorted({r["scene"] for r in rows}, key=args.scenes.split(",").index)
    out_name = "accuracy" if args.scenes == ACCURACY_SCENES else "accuracy_" + "_".join(scenes)
    save(out_name, rows)
    plt = pyplot()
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
    save_figure(fig, OUT / f"{out_name}_pareto.png")
    return rows


# -- stability --------------------------------------------------------------------------------------
