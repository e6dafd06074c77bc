"""Run a few scenes a fixed number of steps and print one JSON line per case: sha256 of the positions' bytes.

Used by tests/test_reliability.py in subprocesses with CRUSHFX_THREADS=1 and 2 (a thread count is fixed at
ti.init, so each count needs its own process). Cases cover every kernel form a step can use: the serialized
small-scene frame, parallel spring kernels (> frame.SERIAL_SPRINGS springs), xpbd's serial frame and coloured
parallel kernels, implicit Euler's CG reductions,
parallel fracture elements with remeshing (> fem.SERIAL_TRIANGLES triangles), and the direct model."""

import hashlib
import json
import sys

import crushfx
from crushfx.physics.integrators import frame

SERIAL_SPRINGS = frame.SERIAL_SPRINGS

CASES = {
    "can_serial": ("configs/can_crush.toml", ["solver.integrator=\"symplectic_euler\""], 3 * 40),
    "sphere_parallel": ("configs/metal_ball.toml", ["solver.integrator=\"symplectic_euler\"",
                                                    "body.params={radius = 0.1, n_lon = 96, n_lat = 48}"], 60),
    "xpbd_serial": ("configs/can_crush.toml", [], 3 * 50),
    "xpbd_parallel": ("configs/metal_ball.toml", ["body.params={radius = 0.1, n_lon = 96, n_lat = 48}"], 60),
    "implicit": ("configs/can_crush.toml", ["solver.integrator=\"implicit_euler\"", "solver.dt=2e-4",
                                             "solver.precision=\"f64\"", "walls.1.point=[0.0, 0.11, 0.0]",
                                             "walls.1.velocity=[0.0, -5.0, 0.0]",
                                             "body.params={n_around = 96, n_height = 48}"], 30),
    "fracture_parallel": ("configs/glass_pane.toml", ["body.params={width = 0.2, depth = 0.2, nx = 90, nz = 90}",
                                                       "pins.0.velocity=[0.0, -30.0, 0.0]"], 400),
    "direct": ("configs/direct_barrel.toml", [], 40),
}


def main(names, extra):
    crushfx.init("cpu")
    for name in names:
        scene, overrides, steps = CASES[name]
        # "parallel" cases: the parallel per-substep kernels, which the solver picks for scenes over
        # frame.SERIAL_SPRINGS springs (4M: too big for a probe), so the threshold is lowered for them
        frame.SERIAL_SPRINGS = 0 if name == "sphere_parallel" else SERIAL_SPRINGS
        with crushfx.Simulation(crushfx.load_config(scene, overrides + extra)) as sim:
            sim.step(steps)
            x = sim.positions()
            print(json.dumps({"case": name, "sha": hashlib.sha256(x.tobytes()).hexdigest(),
                              "fractures": sim.stats()["fractures"], "springs": sim.stats()["springs"]}), flush=True)


if __name__ == "__main__":
    sep = sys.argv.index("--") if "--" in sys.argv else len(sys.argv)
    main(sys.argv[1:sep] or list(CASES), sys.argv[sep + 1:])
