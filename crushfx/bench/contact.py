"""``python -m crushfx.bench contact [--frames 100] [--drag 30] [--push 45] [--sheet 100] [--repeats 3]``: the cost
of self-contact.

1. The default can over its crush (``--frames`` frames from the start, press down and back): ms per frame with
   ``contact.self`` on and off, same process, runs alternated; the ratio is the median of per-pair ratios. The same
   runs per solver step (``dt = "auto"`` takes more steps per frame with contact: both counts are printed), with
   the detections per timed frame and the cached pairs at the end.
   Then the crushed can dragged as the window's mouse does (``--drag`` frames): its top vertex on the pick spring
   (render/panel.py pick_spring, 4 Hz) toward a target moving along x and a little up at 0.3 m/s; ms per frame,
   detections per frame, and how far the can went toward the target.
   And, in a run of its own, the crushed can pushed as W A S D push it (``--push`` frames): ``controls.acceleration``
   (20 m/s^2) along x on top of gravity, on the floor's friction; ms per frame, detections and gap measurements
   (``stats()["contact_gap_passes"]``) per frame, and the speed it reached.
2. A sheet of ``--sheet`` x ``--sheet`` vertices folded in two (a lower and an upper layer 1.5 thicknesses apart,
   joined by a half circle), falling onto the floor under gravity so its layers press together: ms per step on
   and off. Detections and cached pairs are reported with the "on" figures.
"""

from __future__ import annotations

import math
import statistics
import time

import numpy as np

import crushfx
from crushfx.bench.common import CONFIGS, save, table
from crushfx.errors import OneLineParser, at_least, first_paragraph
from crushfx.render.panel import pick_spring


def folded_sheet(n: int, width: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """An n x n grid of ``width`` m folded in two along x: (vertices (n*n, 3), triangles)."""
    h = width / (n - 1)
    radius = 0.75 * 0.2 * h * 1.4  # the layers start 1.5 auto thicknesses (0.2 x the ~1.4 h median edge) apart
    s = np.arange(n) * h  # arc length along the strip
    half = 0.5 * (s[-1] - np.pi * radius)
    x = np.where(s < half, half - s, 0.0)
    ang = np.clip((s - half) / radius, 0.0, np.pi)
    bend = (s >= half) & (s <= half + np.pi * radius)
    y = np.where(bend, radius - radius * np.cos(ang), np.where(s > half, 2 * radius, 0.0))
    x = np.where(bend, -radius * np.sin(ang), x)
    x = np.where(s > half + np.pi * radius, s - half - np.pi * radius, x)
    zs = np.arange(n) * h
    verts = np.array([[xi, yi + 0.01, z] for z in zs for xi, yi in zip(x, y, strict=True)])
    tris = []
    for k in range(n - 1):
        for i in range(n - 1):
            a = k * n + i
            tris += [[a, a + n, a + 1], [a + 1, a + n, a + n + 1]]
    return verts, np.array(tris)


DRAG_SPEED = 0.3  # m/s, the target's
DRAG_DIRECTION = np.array([1.0, 0.2, 0.0]) / math.hypot(1.0, 0.2)  # along the floor, a little up


def _drag(sim, frames: int) -> dict:
    """The crushed can's top vertex pulled as the window's drag does, for ``frames`` frames: ms per frame (median),
    detections per frame and how far (m) the centre of mass went toward the target (DRAG_SPEED, DRAG_DIRECTION)."""
    x0, com0 = sim.positions(), sim.center_of_mass()
    top = int(np.argmax(x0[:, 1]))
    k, damping = pick_spring(float(sim.arrays.masses.sum()), float(sim.arrays.masses[top]), sim.dt, 4.0)
    before = sim.stats().get("contact_detections", 0)
    ms = []
    for frame in range(frames):
        sim.solver.set_pick(top, x0[top] + DRAG_DIRECTION * DRAG_SPEED * (frame + 1) * sim.frame_dt, k, damping)
        t0 = time.perf_counter()
        sim.step_frame()
        ms.append((time.perf_counter() - t0) * 1e3)
    sim.solver.set_pick(-1, (0.0, 0.0, 0.0))
    return {"ms": statistics.median(ms), "detections_per_frame": (sim.stats().get("contact_detections", 0) - before)
            / frames, "along_m": float(np.dot(sim.center_of_mass() - com0, DRAG_DIRECTION)),
            "target_m": DRAG_SPEED * frames * sim.frame_dt}


def _push(sim, frames: int) -> dict:
    """The crushed can pushed along x at ``controls.acceleration`` for ``frames`` frames, as the D key does with the
    default camera: ms per frame (median), detections and gap measurements per frame, the speed reached (m/s)."""
    st0, com0 = sim.stats(), sim.center_of_mass()
    sim.apply_acceleration((sim.cfg.controls.acceleration, 0.0, 0.0))
    ms = []
    for _ in range(frames):
        t0 = time.perf_counter()
        sim.step_frame()
        ms.append((time.perf_counter() - t0) * 1e3)
    sim.apply_acceleration((0.0, 0.0, 0.0))
    st = sim.stats()
    per_frame = {f"{key}_per_frame": (st.get(f"contact_{key}", 0) - st0.get(f"contact_{key}", 0)) / frames
                 for key in ("detections", "gap_passes")}
    speed = float(np.average(sim.velocities()[:, 0], weights=sim.arrays.masses))
    return {"ms": statistics.median(ms), **per_frame, "speed_m_s": speed,
            "moved_mm": 1e3 * float(sim.center_of_mass()[0] - com0[0])}


AFTER_CRUSH = {"drag": _drag, "push": _push}


def _time_can(contact: bool, frames: int, after: str | None = None, after_frames: int = 0) -> tuple[float, dict]:
    """ms per frame over frames 2..``frames`` of the default can (the first compiles), and what the frames took:
    solver steps per frame (``dt = "auto"`` takes more with contact), detections in the timed frames, cached pairs;
    then ``after_frames`` frames of the crushed can dragged or pushed (AFTER_CRUSH[after], under its name)."""
    cfg = crushfx.load_config(CONFIGS / "can_crush.toml", overrides=[f"contact.self={str(contact).lower()}"])
    sim = crushfx.Simulation(cfg)
    try:
        sim.step_frame()  # compile
        before = sim.stats().get("contact_detections", 0)
        t0 = time.perf_counter()
        for _ in range(frames - 1):
            sim.step_frame()
        ms = (time.perf_counter() - t0) / (frames - 1) * 1e3
        st = sim.stats()
        info = {"steps_per_frame": sim.cfg.solver.substeps}
        if contact:
            info.update(contact_pairs=st["contact_pairs"],
                        detections_per_frame=(st["contact_detections"] - before) / (frames - 1))
        if after is not None and after_frames > 0:
            info[after] = AFTER_CRUSH[after](sim, after_frames)
        return ms, info
    finally:
        sim.close()


def _time_sheet(contact: bool, n: int, steps: int) -> tuple[float, dict]:
    v, t = folded_sheet(n)
    cfg = {"solver": {"dt": 2e-4}, "springs": {"stiffness": 1000.0, "damping": 0.05, "strain_iterations": 0},
           "body": {"mass": 1e-3 * n * n}, "contact": {"self": contact},
           "walls": [{"type": "plane", "point": [0, 0, 0], "normal": [0, 1, 0]}]}
    sim = crushfx.Simulation.from_mesh(v, triangles=t, config=cfg)
    try:
        sim.step(2)  # compile
        t0 = time.perf_counter()
        sim.step(steps)
        ms = (time.perf_counter() - t0) / steps * 1e3
        st = sim.stats()
        return ms, {k: st[k] for k in ("contact_pairs", "contact_detections") if k in st}
    finally:
        sim.close()


def _on_off_row(case: str, unit: str, runs: dict) -> dict:
    """A table row of ``runs`` {True: [with self-contact], False: [without]}: their medians and the median of the
    per-run on/off ratios."""
    return {"case": case, "unit": unit, "off": statistics.median(runs[False]), "on": statistics.median(runs[True]),
            "x_off": statistics.median(a / b for a, b in zip(runs[True], runs[False], strict=True))}


def main(argv=None) -> int:
    p = OneLineParser(prog="python -m crushfx.bench contact", description=first_paragraph(__doc__))
    p.add_argument("--frames", type=at_least(2), default=100, help="can frames from the start (the crush is 0-80)")
    p.add_argument("--drag", type=at_least(0), default=30, help="frames the crushed can is then dragged (0: none)")
    p.add_argument("--push", type=at_least(0), default=45,
                   help="frames the crushed can is pushed, in a run of its own (0: none)")
    p.add_argument("--sheet", type=at_least(2), default=100, help="folded sheet side in vertices (316: 100k vertices)")
    p.add_argument("--steps", type=at_least(1), default=200, help="sheet steps timed")
    p.add_argument("--repeats", type=at_least(1), default=3, help="runs to take medians over")
    p.add_argument("--threads", type=at_least(1), default=2, help="CPU threads")
    args = p.parse_args(argv)
    crushfx.init("cpu", threads=args.threads)
    rows = []
    can, drag, push = {True: [], False: []}, {True: [], False: []}, {True: [], False: []}
    sheet = {True: [], False: []}
    info, can_info = {}, {True: {}, False: {}}
    for _ in range(args.repeats):
        for on in (False, True):
            ms, extra = _time_can(on, args.frames, "drag", args.drag)
            can[on].append(ms)
            if args.drag > 0:
                drag[on].append(extra.pop("drag"))
            can_info[on].update(extra)
            if args.push > 0:
                push[on].append(_time_can(on, args.frames, "push", args.push)[1]["push"])
            ms, extra = _time_sheet(on, args.sheet, args.steps)
            sheet[on].append(ms)
            info.update(extra)
    # the can per solver step too: with contact, dt = "auto" cuts a frame into more steps
    steps = {on: can_info[on]["steps_per_frame"] for on in (False, True)}
    can_step = {on: [ms / steps[on] for ms in can[on]] for on in (False, True)}
    cases = ((f"can_crush, {args.frames - 1} frames (frame)", can, "ms_per_frame"),
             ("can_crush, the same runs (step)", can_step, "ms_per_step"),
             (f"folded sheet {args.sheet}x{args.sheet} (step)", sheet, "ms_per_step"))
    rows += [_on_off_row(name, unit, runs) for name, runs, unit in cases]
    for row in rows[:2]:
        row.update(steps_off=steps[False], steps_on=steps[True], contact_pairs=can_info[True]["contact_pairs"],
                   detections_per_frame=can_info[True]["detections_per_frame"])
    rows[-1].update(info)
    if args.drag > 0:  # the crushed can dragged: on and off each crushed and dragged in its own run
        runs = {on: [d["ms"] for d in drag[on]] for on in (False, True)}
        rows.append({**_on_off_row(f"can_crush dragged, {args.drag} frames (frame)", "ms_per_frame", runs),
                     "detections_per_frame": statistics.median(d["detections_per_frame"] for d in drag[True]),
                     "along_mm_off": 1e3 * statistics.median(d["along_m"] for d in drag[False]),
                     "along_mm_on": 1e3 * statistics.median(d["along_m"] for d in drag[True]),
                     "target_mm": 1e3 * drag[True][0]["target_m"]})
    if args.push > 0:  # the crushed can pushed, in runs of its own
        runs = {on: [d["ms"] for d in push[on]] for on in (False, True)}
        rows.append({**_on_off_row(f"can_crush pushed, {args.push} frames (frame)", "ms_per_frame", runs),
                     **{key: statistics.median(d[key] for d in push[True])
                        for key in ("detections_per_frame", "gap_passes_per_frame")},
                     **{f"{key}_{name}": statistics.median(d[key] for d in push[on])
                        for key in ("speed_m_s", "moved_mm") for on, name in ((False, "off"), (True, "on"))}})
    print(table(rows, ["case", "unit", "off", "on", "x_off", "steps_off", "steps_on", "detections_per_frame",
                       "gap_passes_per_frame", "contact_pairs", "contact_detections", "along_mm_off", "along_mm_on",
                       "target_mm", "speed_m_s_off", "speed_m_s_on"]))
    print(f"medians of {args.repeats} run(s), {args.threads} thread(s); x_off = median of per-run on/off ratios")
    save("contact", rows)
    return 0
