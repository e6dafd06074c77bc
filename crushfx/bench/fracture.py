"""Fracture timings for BENCHMARKS.md: ``python -m crushfx.bench fracture [--repeats 5]``.

1. Cost per step of the fracture phase: configs/sheet_tear.toml with toughness out of reach (no event, so only
   the element-force kernel and the counter read), against the same scene with fracture.enabled = false, same dt.
2. split against snap: the same scene pulled through its tear (events included), same dt, same number of steps.
Each figure is the median of ``repeats`` runs after a warm-up (compilation) run; the ratios come from one run."""

import argparse
import statistics
import time

import crushfx


def _time_steps(overrides: list[str], steps: int) -> tuple[float, dict]:
    sim = crushfx.Simulation(crushfx.load_config("configs/sheet_tear.toml", overrides))
    try:
        sim.step(10)  # compile
        t0 = time.perf_counter()
        sim.step(steps)
        return (time.perf_counter() - t0) / steps, sim.stats()
    finally:
        sim.close()


def main(argv=None) -> None:
    p = argparse.ArgumentParser(prog="python -m crushfx.bench fracture")
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--steps", type=int, default=2000)
    args = p.parse_args(argv)
    crushfx.init("cpu")
    dt = ["solver.dt=5e-6"]
    cases = {
        "springs only (fracture off)": dt + ["fracture.enabled=false", "springs.stiffness=50.0"],
        "fracture on, no event": dt + ["fracture.toughness=1e9"],
        "fracture split, tearing": dt + ["fracture.remesh=\"split\""],
        "fracture snap, tearing": dt + ["fracture.remesh=\"snap\""],
    }
    rows = {name: [] for name in cases}
    info = {}
    for _ in range(args.repeats):
        for name, ov in cases.items():
            per_step, stats = _time_steps(ov, args.steps)
            rows[name].append(per_step)
            info[name] = stats
    base = rows["springs only (fracture off)"]
    for name, values in rows.items():
        med = statistics.median(values)
        ratio = statistics.median(v / b for v, b in zip(values, base, strict=True))
        s = info[name]
        print(f"{name:32s} {med * 1e6:8.1f} us/step  x{ratio:5.2f} vs off (per-run ratio, median)  "
              f"fractures={s['fractures']} particles={s['particles']} triangles={s['triangles']}")
    split, snap = rows["fracture split, tearing"], rows["fracture snap, tearing"]
    ratio = statistics.median(a / b for a, b in zip(split, snap, strict=True))
    print(f"split / snap per-run ratio (median): {ratio:.2f}")


if __name__ == "__main__":
    main()
