"""``python -m crushfx.bench backend``: what a step and a self-contact detection cost on a Taichi backend (by default
Vulkan; here that is lavapipe, the software driver), for the scenes with self-contact, in float32.

Per scene: the scene built, one frame stepped (its kernels compiled), then ``--steps`` single steps and
``--detections`` detections, each timed to ``ti.sync()`` (the GPU's queue drained): medians in ms. The figures say
how fast the GPU forms run where they are tested; on lavapipe they are a CPU's speed through a software driver, not
a GPU's.
"""

from __future__ import annotations

import statistics
import time

from crushfx.bench.common import OUT, pyplot, save, save_figure, scene_files, table
from crushfx.errors import ConfigError, OneLineParser, at_least, first_paragraph

SCENES = "can_crush,can_crush_left,metal_ball,glass_pane"


def _median_ms(fn, n: int) -> float:
    import taichi as ti

    times = []
    for _ in range(n):
        t = time.perf_counter()
        fn()
        ti.sync()
        times.append(time.perf_counter() - t)
    return 1e3 * statistics.median(times)


def measure(path, steps: int, detections: int) -> dict:
    import taichi as ti

    import crushfx

    cfg = crushfx.load_config(path, ['solver.precision="f32"'])
    with crushfx.Simulation(cfg) as sim:
        t = time.perf_counter()
        sim.step_frame()
        ti.sync()
        first = time.perf_counter() - t
        contact = sim.solver.contact
        row = {"scene": path.stem, "particles": sim.n_particles, "first_frame_s": first,
               "step_ms": _median_ms(lambda: sim.step(1), steps)}
        row["detect_ms"] = _median_ms(contact.detect, detections) if contact is not None else None
    return row


def main(argv=None) -> int:
    p = OneLineParser(prog="python -m crushfx.bench backend", description=first_paragraph(__doc__))
    p.add_argument("--arch", default="vulkan",
                   help="Taichi backend (as the CLI's --arch): vulkan, gpu, cuda, cpu or auto")
    p.add_argument("--scenes", default=SCENES, help="comma list of configs/ names or scene files")
    p.add_argument("--steps", type=at_least(1), default=20, help="single steps timed per scene")
    p.add_argument("--detections", type=at_least(1), default=5, help="self-contact detections timed per scene")
    args = p.parse_args(argv)
    import crushfx
    from crushfx import runtime

    paths = scene_files(p, args.scenes)
    for path in paths:
        try:
            direct = crushfx.load_config(path).model.value == "direct"
        except ConfigError as e:  # a scene file that does not load: its own one line
            p.error(str(e))
        if direct:
            p.error(f"--scenes: {path.stem} is a direct-model scene (no solver steps to time)")
    try:
        backend = crushfx.init(args.arch)
    except ConfigError as e:  # an unknown or absent backend: one line naming --arch
        p.error(str(e))
    rows = [measure(path, args.steps, args.detections) for path in paths]
    print(f"backend {backend}, block_dim {runtime.gpu_block_dim()}, wide blocks {runtime.gpu_wide_block()}")
    print(table(rows, ["scene", "particles", "first_frame_s", "step_ms", "detect_ms"]))
    out = save("backend", {"backend": backend, "block_dim": runtime.gpu_block_dim(),
                           "wide_block": runtime.gpu_wide_block(), "rows": rows})
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(7, 3.5))
    names = [r["scene"] for r in rows]
    xs = range(len(rows))
    ax.bar([x - 0.2 for x in xs], [r["step_ms"] for r in rows], 0.4, label="a step")
    ax.bar([x + 0.2 for x in xs], [r["detect_ms"] or 0.0 for r in rows], 0.4, label="a detection")
    ax.set_xticks(list(xs), names)
    ax.set_ylabel("ms (median)")
    ax.set_title(f"self-contact scenes on {backend} (float32)")
    ax.legend()
    fig.tight_layout()
    save_figure(fig, OUT / "backend.png")
    print(f"wrote {out} and {OUT / 'backend.png'}")
    return 0
