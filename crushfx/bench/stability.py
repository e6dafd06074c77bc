"""``python -m crushfx.bench stability``: stable/unstable over a stiffness x dt grid, the explicit boundary bisected
and compared with 2/omega_max."""

from __future__ import annotations

import math
import warnings

import numpy as np

from crushfx.bench.common import INTEGRATORS, OUT, pyplot, save, save_figure, sim_from_mesh, table


def _stable_cell(integrator: str, k: float, dt: float, v, t, e, mass: float, steps: int) -> tuple[bool, float]:
    """Run the perturbed grid ``steps`` steps: (stable = finite and E <= 10 E0 throughout, the solver's dt bound)."""
    cfg = {"gravity": [0, 0, 0], "body": {"mass": mass},
           "springs": {"stiffness": float(k), "damping": 0.0, "strain_iterations": 0},
           "solver": {"integrator": integrator, "dt": float(dt), "cg_iterations": 100}}
    with warnings.catch_warnings():  # the grid crosses the explicit limit on purpose: no warning per cell
        warnings.filterwarnings("ignore", message="solver.dt = ")
        sim = sim_from_mesh(cfg, v, edges=e, triangles=t)
    sim.set_positions(v + np.random.default_rng(0).normal(0, 0.005, v.shape))
    s = sim.stats()
    e0 = s["kinetic_energy"] + s["elastic_energy"]
    stable = True
    try:
        for done in range(0, steps, 50):  # every one of the steps, the energy checked every 50
            sim.step(min(50, steps - done))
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
    from crushfx.bench.scenes import cloth_grid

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
    print(table(summary, ["integrator", "k", "largest_stable_dt", "smallest_unstable_dt", "2/w_max",
                           "boundary/theory", "2/w_assembled", "boundary/assembled", "gershgorin_dt", "agrees_x2"]))
    print(f"grid: 4x4 cloth (stretch+shear+bend), {mass} kg, {args.steps} steps, stable = finite and E <= 10 E0; "
          f"half-decade dt grid, then {args.bisect} log-bisections of each explicit boundary")
    save("stability", {"cells": rows, "summary": summary})
    plt = pyplot()
    fig, axes = plt.subplots(1, len(INTEGRATORS), figsize=(4.7 * len(INTEGRATORS), 4.2), sharey=True)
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
    save_figure(fig, OUT / "stability.png")
    return summary


# -- throughput -------------------------------------------------------------------------------------
