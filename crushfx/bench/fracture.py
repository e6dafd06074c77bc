"""Fracture timings for BENCHMARKS.md: ``python -m crushfx.bench fracture [--repeats 5]``.

1. Cost per step of the fracture phase: configs/sheet_tear.toml with toughness out of reach (no event, so only
   the element-force kernel and the counter read), against the same scene with fracture.enabled = false, same dt.
2. split against snap: the same scene pulled through its tear (events included), same dt, same number of steps.
3. ``--scenes``: configs/sheet_tear.toml and configs/glass_pane.toml as they are (dt = "auto"), ``--frames`` frames
   with fracture on against the same scene with fracture.enabled = false (with its own dt = "auto", and with the dt
   the scene has with fracture on), ms per frame, and the stable dt of the uncracked mesh, its lowest over the run
   and at the end (issue #12 part 3: <= 3x; >= 0.5x); and against the same material that never cracks
   (fracture.toughness = inf, same dt: the elements' forces without the crack test and the remeshing), which is
   what the crack test and the remeshing themselves cost.
Each figure is the median of ``repeats`` runs after a warm-up (compilation) run; the ratios come from one run.
``--scenes`` also writes recordings/bench/fracture_scenes.json and a bar plot, fracture_scenes.png."""

import statistics
import time
from pathlib import Path

import numpy as np

import crushfx
from crushfx.bench.common import CONFIGS, OUT, pyplot, save, save_figure
from crushfx.errors import OneLineParser, at_least, first_paragraph


def _time_steps(overrides: list[str], steps: int) -> tuple[float, dict]:
    sim = crushfx.Simulation(crushfx.load_config(CONFIGS / "sheet_tear.toml", overrides))
    try:
        sim.step(10)  # compile
        t0 = time.perf_counter()
        sim.step(steps)
        return (time.perf_counter() - t0) / steps, sim.stats()
    finally:
        sim.close()


def _timed(obj, name: str, spent: dict) -> None:
    """Wrap the method obj.name (on the instance) so that each call adds its wall time (s) to spent[name] and, when
    it returns True, one to spent[name + "_true"]."""
    method = getattr(obj, name)
    spent[name], spent[name + "_true"] = 0.0, 0

    def timed(*args, **kwargs):
        t0 = time.perf_counter()
        result = method(*args, **kwargs)
        spent[name] += time.perf_counter() - t0
        spent[name + "_true"] += result is True
        return result

    setattr(obj, name, timed)


def _time_frames(scene, overrides: list[str], frames: int) -> tuple[float, dict]:
    """(s per frame over ``frames`` frames after a one-frame warm-up, stats with dt_stable0 and dt_stable_min, and
    where the host time went: ms per frame in the remeshes (Solver._remesh: the crack, the uploads, self-contact's
    rebuild, the new stable dt) and in self-contact's detections, with their counts)."""
    sim = crushfx.Simulation(crushfx.load_config(scene, overrides))
    try:
        dt0, dt_first, steps = sim.solver.dt_stable, sim.dt, sim.cfg.solver.substeps
        sim.step_frame()  # compile
        spent: dict = {}
        if sim.solver.fracture is not None:
            _timed(sim.solver, "_remesh", spent)
        if sim.solver.contact is not None:
            _timed(sim.solver.contact, "detect", spent)
        detections0 = sim.stats().get("contact_detections", 0)
        lowest = sim.solver.dt_stable
        t0 = time.perf_counter()
        for _ in range(frames):
            sim.step_frame()
            lowest = min(lowest, sim.solver.dt_stable)
        per_frame = (time.perf_counter() - t0) / frames
        st = sim.stats()
        return per_frame, {**st, "dt_stable0": dt0, "dt_stable_min": lowest, "dt0": dt_first,
                           "steps_per_frame": steps, "remesh_ms": 1e3 * spent.get("_remesh", 0.0) / frames,
                           "remeshes": spent.get("_remesh_true", 0),
                           "detect_ms": 1e3 * spent.get("detect", 0.0) / frames,
                           "detections": st.get("contact_detections", 0) - detections0}
    finally:
        sim.close()


def plot(rows: list[dict]) -> Path:
    """recordings/bench/fracture_scenes.png: ms per frame of each scene's runs, side by side, with the ratios."""
    plt = pyplot()
    runs = (("off_same_dt", "fracture.enabled = false\n(same dt)"),
            ("uncrackable", "toughness = inf\n(same material)"), ("on", "fracture on"))
    fig, axes = plt.subplots(1, len(rows), figsize=(5 * len(rows), 4))
    for ax, row in zip(np.atleast_1d(axes), rows, strict=True):
        values = [row[f"{key}_ms"] for key, _ in runs]
        ax.bar(range(len(runs)), values, color=["#8a9aa8", "#5b8fb9", "#d9822b"])
        ax.set_xticks(range(len(runs)), [label for _, label in runs], fontsize=8)
        for k, v in enumerate(values):
            ax.text(k, v, f"{v:.2f}", ha="center", va="bottom", fontsize=8)
        ax.set_title(f"{Path(row['scene']).stem}: on/off x{row['on_over_off_same_dt']:.2f}, "
                     f"on/uncrackable x{row['on_over_uncrackable']:.2f}", fontsize=9)
        ax.set_ylabel("ms per frame (median)")
    fig.tight_layout()
    path = save_figure(fig, OUT / "fracture_scenes.png")
    plt.close(fig)
    return path


def scenes(repeats: int, frames: int) -> None:
    """Per scene: fracture on, off (its own dt = "auto": without the elements' terms the stable dt is much larger,
    so each step moves the body further), off at the dt the scene takes with fracture on (the same substeps
    of the same length, hence the same motion per step: self-contact re-detects about as often), and the same
    material never cracking at that dt. Writes recordings/bench/fracture_scenes.json and .png."""
    rows = []
    for path in (CONFIGS / "sheet_tear.toml", CONFIGS / "glass_pane.toml"):
        scene = f"configs/{path.name}"  # as printed and saved (the JSON takes no Path)
        on, off, same, elastic, info, off_info, parts = [], [], [], [], {}, {}, []
        for _ in range(repeats):
            per_frame, off_info = _time_frames(path, ["fracture.enabled=false"], frames)
            off.append(per_frame)
            per_frame, info = _time_frames(path, [], frames)
            on.append(per_frame)
            parts.append(info)
            same.append(_time_frames(path, ["fracture.enabled=false", f"solver.dt={info['dt0']!r}"], frames)[0])
            elastic.append(_time_frames(path, ["fracture.toughness=inf", f"solver.dt={info['dt0']!r}"], frames)[0])
        ratio = statistics.median(a / b for a, b in zip(on, off, strict=True))
        ratio_same = statistics.median(a / b for a, b in zip(on, same, strict=True))
        ratio_elastic = statistics.median(a / b for a, b in zip(on, elastic, strict=True))
        remesh_ms = statistics.median(p["remesh_ms"] for p in parts)
        detect_ms = statistics.median(p["detect_ms"] for p in parts)
        print(f"{scene}: {frames} frames of {info['steps_per_frame']} steps (on and off alike), fracture on "
              f"{statistics.median(on) * 1e3:.2f} ms/frame (dt {info['dt0']:.3g} s at the start); off "
              f"{statistics.median(off) * 1e3:.2f} ms/frame (dt {off_info['dt0']:.3g} s), on/off x{ratio:.2f}; off at "
              f"the on dt {statistics.median(same) * 1e3:.2f} ms/frame, on/off x{ratio_same:.2f}; the elements "
              f"never cracking (toughness = inf, the on dt) {statistics.median(elastic) * 1e3:.2f} ms/frame, "
              f"on/uncrackable x{ratio_elastic:.2f} (per-run ratios, medians); fractures={info['fractures']} "
              f"triangles={info['triangles']}; stable dt "
              f"{info['dt_stable0']:.3g} s uncracked, lowest {info['dt_stable_min']:.3g} s "
              f"(x{info['dt_stable_min'] / info['dt_stable0']:.2f}), end {info['dt_stable']:.3g} s; of the frame with "
              f"fracture on, {remesh_ms:.2f} ms in {info['remeshes']} remeshes and {detect_ms:.2f} ms in "
              f"{info['detections']} contact detections (host wall time, per frame, medians)")
        rows.append({"scene": scene, "frames": frames, "repeats": repeats, "steps_per_frame": info["steps_per_frame"],
                     "on_ms": 1e3 * statistics.median(on), "off_ms": 1e3 * statistics.median(off),
                     "off_same_dt_ms": 1e3 * statistics.median(same),
                     "uncrackable_ms": 1e3 * statistics.median(elastic), "on_over_off": ratio,
                     "on_over_off_same_dt": ratio_same, "on_over_uncrackable": ratio_elastic,
                     "fractures": info["fractures"], "remeshes": info["remeshes"], "on_remesh_ms": remesh_ms,
                     "detections": info["detections"], "on_detect_ms": detect_ms, "dt_stable0": info["dt_stable0"],
                     "dt_stable_min": info["dt_stable_min"]})
    print(f"wrote {save('fracture_scenes', rows)} and {plot(rows)}")


def main(argv=None) -> None:
    p = OneLineParser(prog="python -m crushfx.bench fracture", description=first_paragraph(__doc__))
    p.add_argument("--repeats", type=at_least(1), default=5, help="runs to take medians over")
    p.add_argument("--steps", type=at_least(1), default=2000, help="steps timed per run (without --scenes)")
    p.add_argument("--scenes", action="store_true", help="sheet_tear and glass_pane, fracture on vs off, per frame")
    p.add_argument("--frames", type=at_least(2), default=90, help="frames per run (with --scenes)")
    args = p.parse_args(argv)
    crushfx.init("cpu")
    if args.scenes:
        scenes(args.repeats, args.frames)
        return
    dt = ["solver.dt=5e-6"]
    cases = {
        "springs only (fracture off)": dt + ["fracture.enabled=false", "springs.stiffness=50.0"],
        "elements only (toughness = inf)": dt + ["fracture.toughness=inf"],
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
