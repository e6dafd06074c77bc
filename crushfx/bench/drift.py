"""``python -m crushfx.bench drift [--frames 100] [--drag 30] [--threads 2]``: what makes the dragged crushed can
detect again, and what following a rotation too would save.

Self-contact measures each vertex's drift from its position at the last detection less a translation T common to
its group (physics/contact/self_contact.py, 1.): a body that falls or slides as a whole is not detected again. The
crushed can dragged by its top vertex (as ``bench contact`` drags it: the window's pick spring, 0.3 m/s, the
solver's steps per frame) tilts and turns as well, and detects again several times a frame. This runs the default
can's crush (``--frames``), then ``--drag`` frames of the drag one solver step at a time, keeping every step's
positions (host copies: an analysis, not a timing), and replays the detection rule on that trajectory: a detection
once some free vertex's drift plus its last step's motion passes ``REDETECT`` x b_far, the drift and the step each
measured (a) less the group's mean motion (the ideal translation: T follows it always) and (b) less the best rigid
motion (Kabsch: the rotation and translation that fit the vertices' mass-weighted motion). Printed: the
detections per frame the solver made, and the two replays'. The replays leave out the solver's other triggers (a
fast group, T held back) and the feedback of detections on the motion, so they are the rule's own count, not a
prediction of the solver's.
"""

from __future__ import annotations

import numpy as np

import crushfx
from crushfx.bench.common import CONFIGS, save, table
from crushfx.bench.contact import DRAG_DIRECTION, DRAG_SPEED
from crushfx.errors import OneLineParser, at_least, first_paragraph
from crushfx.physics.contact.self_contact import REDETECT
from crushfx.render.panel import pick_spring


def _drag_trajectory(frames: int, drag: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, float, int, int]:
    """The crushed can dragged: (positions (steps + 1, N, 3) m, masses (N,), free (N,) bool, b_far m, detections
    during the drag, solver steps per frame)."""
    cfg = crushfx.load_config(CONFIGS / "can_crush.toml", ["contact.self=true"])
    with crushfx.Simulation(cfg) as sim:
        for _ in range(frames):
            sim.step_frame()
        contact = sim.solver.contact
        x0 = sim.positions()
        top = int(np.argmax(x0[:, 1]))
        k, damping = pick_spring(float(sim.arrays.masses.sum()), float(sim.arrays.masses[top]), sim.dt, 4.0)
        before, xs = contact.detections, [x0]
        for frame in range(drag):
            sim.solver.set_pick(top, x0[top] + DRAG_DIRECTION * DRAG_SPEED * (frame + 1) * sim.frame_dt, k, damping)
            for _ in range(sim.cfg.solver.substeps):  # the solver's (xpbd's dt = "auto" chooses them), not the file's
                sim.step(1)
                xs.append(sim.positions())
        free = np.ones(len(x0), bool)
        free[sim.pinned()] = False
        return (np.array(xs), sim.arrays.masses, free, contact.far, contact.detections - before,
                sim.cfg.solver.substeps)


def _less_translation(a: np.ndarray, b: np.ndarray, w: np.ndarray) -> np.ndarray:
    """|b_i - a_i - the mass-weighted mean drift| (N,), m."""
    d = b - a
    return np.linalg.norm(d - np.average(d, axis=0, weights=w), axis=1)


def _less_rigid(a: np.ndarray, b: np.ndarray, w: np.ndarray) -> np.ndarray:
    """|b_i - (R (a_i - ca) + cb)| (N,), m, for the rotation R that best maps a onto b (mass-weighted Kabsch)."""
    ca, cb = np.average(a, axis=0, weights=w), np.average(b, axis=0, weights=w)
    h = ((a - ca) * w[:, None]).T @ (b - cb)
    u, _, vt = np.linalg.svd(h)
    flip = np.diag([1.0, 1.0, np.sign(np.linalg.det(vt.T @ u.T))])
    r = vt.T @ flip @ u.T
    return np.linalg.norm(b - ((a - ca) @ r.T + cb), axis=1)


def replay(xs: np.ndarray, w: np.ndarray, limit: float, residual) -> int:
    """Detections of the rule on the trajectory ``xs`` (steps + 1, N, 3): one whenever some vertex's ``residual``
    drift since the last detection plus its last step's motion (less the same common motion, as the solver takes
    the step less T's move) passes ``limit`` (m)."""
    count, at = 0, 0
    for s in range(1, len(xs)):
        if (residual(xs[at], xs[s], w) + residual(xs[s - 1], xs[s], w)).max() > limit:
            count, at = count + 1, s
    return count


def main(argv=None) -> int:
    p = OneLineParser(prog="python -m crushfx.bench drift", description=first_paragraph(__doc__))
    p.add_argument("--frames", type=at_least(1), default=100, help="can frames crushed before the drag")
    p.add_argument("--drag", type=at_least(1), default=30, help="frames dragged")
    p.add_argument("--threads", type=at_least(1), default=2, help="CPU threads")
    args = p.parse_args(argv)
    crushfx.init("cpu", threads=args.threads)
    xs, masses, free, b_far, detections, substeps = _drag_trajectory(args.frames, args.drag)
    x, w = xs[:, free], masses[free]
    limit = REDETECT * b_far
    rows = [{"case": "the solver (every trigger)", "detections": detections},
            {"case": "replay: drift less the mean (translation)", "detections": replay(x, w, limit, _less_translation)},
            {"case": "replay: drift less a rigid motion", "detections": replay(x, w, limit, _less_rigid)}]
    for row in rows:
        row["per_frame"] = row["detections"] / args.drag
    print(table(rows, ["case", "detections", "per_frame"]))
    print(f"the crushed can ({args.frames} frames) dragged {args.drag} frames of {substeps} steps; b_far "
          f"{b_far * 1e3:.3g} mm, a detection at {REDETECT} of it")
    save("drift", rows)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
