"""``python -m crushfx.bench determinism [--threads N]``: the cost of ``solver.deterministic`` where a step has
both forms (BENCHMARKS.md "Determinism").

- implicit_euler: CG dot products summed in index order by a serial loop (deterministic) against float atomic
  adds in the parallel loops, on a can crushed by a press (f64, so the difference is visible in the positions);
- fracture: the node loop (separation tensors, eigenvalues, crack candidates) serialized against parallel, on a
  framed pane punched until it cracks.
Each row: ms per step (best of 3 after a warm-up) and whether the two forms' positions match bit for bit (they need
not: the atomics sum in another order).
"""

import hashlib
import time

import crushfx
from crushfx.bench.common import CONFIGS
from crushfx.errors import OneLineParser, at_least, first_paragraph

CASES = {
    "implicit_euler can (f64)": (CONFIGS / "can_crush.toml", [
        "solver.integrator=\"implicit_euler\"", "solver.dt=2e-4", "solver.precision=\"f64\"",
        "walls.1.point=[0.0, 0.11, 0.0]", "walls.1.velocity=[0.0, -5.0, 0.0]"], 10),
    "fracture pane": (CONFIGS / "glass_pane.toml", ["pins.0.velocity=[0.0, -30.0, 0.0]"], 100),
}
SIZES = {"implicit_euler can (f64)": [("n_around = 96, n_height = 48", "body.params={n_around = 96, n_height = 48}"),
                                      ("n_around = 256, n_height = 128",
                                       "body.params={n_around = 256, n_height = 128}")],
         "fracture pane": [("nx = nz = 150", "body.params={width = 0.2, depth = 0.2, nx = 150, nz = 150}")]}


def run(scene, overrides: list[str], steps: int) -> tuple[float, str, dict]:
    with crushfx.Simulation(crushfx.load_config(scene, overrides)) as sim:
        sim.step(2)
        best = float("inf")
        for _ in range(3):
            t0 = time.perf_counter()
            sim.step(steps)
            best = min(best, (time.perf_counter() - t0) / steps)
        return 1e3 * best, hashlib.sha256(sim.positions().tobytes()).hexdigest()[:12], sim.stats()


def main(argv=None) -> None:
    p = OneLineParser(prog="python -m crushfx.bench determinism", description=first_paragraph(__doc__))
    p.add_argument("--threads", type=at_least(1), default=2, help="CPU threads (default 2)")
    args = p.parse_args(argv)
    crushfx.init("cpu", threads=args.threads)
    print(f"threads = {args.threads}")
    print("| case | size | particles | springs | deterministic ms/step | atomics ms/step | cost | same bits |")
    print("|---|---|---|---|---|---|---|---|")
    for name, (scene, overrides, steps) in CASES.items():
        for label, size in SIZES[name]:
            ms, sha = {}, {}
            for det in (True, False):
                ms[det], sha[det], stats = run(scene, [*overrides, size, f"solver.deterministic={str(det).lower()}"],
                                               steps)
            same = "yes" if sha[True] == sha[False] else "no"
            print(f"| {name} | {label} | {stats['particles']} | {stats['springs']} | {ms[True]:.3f} | {ms[False]:.3f} "
                  f"| {100 * (ms[True] / ms[False] - 1):+.1f} % | {same} |", flush=True)


if __name__ == "__main__":
    main()
