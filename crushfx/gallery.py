"""Render the README's pictures: ``python -m crushfx.gallery [SCENE.toml ...]``.

For each scene (default: every file in configs/), a strip of four frames spread over the run is written to
recordings/gallery/<scene>.png, and with ``--gif`` a small animated GIF as well. Everything comes from the
project's own offscreen renderer.
"""

from pathlib import Path

import imageio.v2 as imageio
import numpy as np

from crushfx.errors import OneLineParser, first_paragraph
from crushfx.export.base import into_place

ROOT = Path(__file__).resolve().parent.parent


def render_strip(scene: Path, out_dir: Path, frames: int | None, gif: bool, width: int, height: int) -> Path:
    import crushfx
    from crushfx.render.recorder import Offscreen, VideoWriter

    cfg = crushfx.load_config(scene, [f"render.width={width}", f"render.height={height}"])
    sim = crushfx.Simulation(cfg)
    n = frames or cfg.render.frames
    picks = set(np.linspace(0, n - 1, 4).astype(int).tolist())
    offscreen = Offscreen(sim, cfg.render)
    writer = VideoWriter(out_dir / f"{scene.stem}.gif", cfg.render.fps) if gif else None
    shots = []
    try:
        for frame in range(n):
            image = offscreen.frame()
            if frame in picks:
                shots.append(image)
            if writer is not None and frame % 2 == 0:  # every second frame, shown for two: the GIF plays in real
                writer.append(image, copies=min(2, n - frame))  # time (it was written at min(fps, 20): 1.33x fast)
            sim.step_frame()
    finally:
        offscreen.close()
        sim.close()
    if writer is not None:
        writer.finish()
    strip = np.concatenate(shots, axis=1)
    path = out_dir / f"{scene.stem}.png"
    with into_place(path) as tmp:
        imageio.imwrite(tmp, strip)
    return path


def render_closeup(scene: Path, out_dir: Path, frames: tuple[int, ...], camera, lookat, width: int,
                   height: int, name: str = "closeup", fov: float = 24.0) -> Path:
    """Frames ``frames`` of ``scene`` side by side, seen from ``camera`` (m) looking at ``lookat`` through a
    vertical field of view of ``fov`` degrees, into ``<scene>_<name>.png``: a close look at the folds of a crushed
    can (do they stack, or pass through each other?) or at the press on it (does the can stay below the plate?)."""
    import crushfx
    from crushfx.render.recorder import Offscreen

    cfg = crushfx.load_config(scene, [f"render.width={width}", f"render.height={height}",
                                      f"render.camera_position={list(camera)}", f"render.camera_lookat={list(lookat)}",
                                      f"render.fov={fov}"])
    sim = crushfx.Simulation(cfg)
    offscreen = Offscreen(sim, cfg.render)
    shots = []
    try:
        for frame in range(max(frames) + 1):
            if frame in frames:
                shots.append(offscreen.frame())
            sim.step_frame()
    finally:
        offscreen.close()
        sim.close()
    path = out_dir / f"{scene.stem}_{name}.png"
    with into_place(path) as tmp:
        imageio.imwrite(tmp, np.concatenate(shots, axis=1))
    return path


def main(argv=None) -> int:
    p = OneLineParser(prog="crushfx.gallery", description=first_paragraph(__doc__))
    p.add_argument("scenes", nargs="*", help="scene files (default: configs/*.toml)")
    p.add_argument("--out", default=str(ROOT / "recordings" / "gallery"), help="folder the pictures go in")
    p.add_argument("--frames", type=int, help="frames per scene (default: render.frames)")
    p.add_argument("--gif", action="store_true", help="also write an animated GIF per scene")
    p.add_argument("--width", type=int, default=None, help="strip frame width (default 480)")
    p.add_argument("--height", type=int, default=None, help="strip frame height (default 270)")
    p.add_argument("--closeup", action="store_true",
                   help="only the close-ups of the crushed can: its folds, and the press on it from the side")
    args = p.parse_args(argv)
    strip_options = {"scenes": args.scenes or None, "--gif": args.gif or None, "--width": args.width,
                     "--height": args.height, "--frames": args.frames}
    if args.closeup and (given := [name for name, value in strip_options.items() if value is not None]):
        p.error(f"--closeup renders the crushed can's two close-ups at their own frames and sizes: it takes no "
                f"{', '.join(given)}")  # they were ignored
    args.width = 480 if args.width is None else args.width
    args.height = 270 if args.height is None else args.height
    scenes = [Path(s) for s in args.scenes] or sorted((ROOT / "configs").glob("*.toml"))
    missing = [s for s in scenes if not s.is_file()]
    if missing:
        p.error(f"{missing[0]}: no such scene file")
    if args.frames is not None and args.frames < 1:  # 0 fell back to render.frames, -3 failed in numpy
        p.error(f"--frames: must be >= 1, got {args.frames}")
    from crushfx.cli import BadInput, writable

    out = Path(args.out)
    try:
        writable("--out", out, folder=True)  # a file there, or a place nothing can be written: one line, exit 2
        out.mkdir(parents=True, exist_ok=True)
    except BadInput as exc:
        p.error(str(exc))
    except OSError as exc:
        p.error(f"--out {out}: {exc.strerror or exc}")
    import crushfx

    crushfx.init("cpu")
    if args.closeup:  # the press has left by frame 100; the can rests until 150
        can = ROOT / "configs" / "can_crush.toml"
        print(render_closeup(can, out, (100, 149), (0.13, 0.06, 0.15), (0.0, 0.02, 0.0), 640, 480))
        # the press (0.6 m/s, 80 mm of travel) reaches its lowest point at frame 4 and has left by frame 8
        # from the side and far off through a narrow lens, so the plate's near edge hides little of the can
        print(render_closeup(can, out, (2, 4, 6), (0.0, 0.055, 1.2), (0.0, 0.055, 0.0), 400, 360,
                             name="press", fov=6.5))
        return 0
    from crushfx.errors import ConfigError, MeshError

    for scene in scenes:
        try:
            print(render_strip(scene, out, args.frames, args.gif, args.width, args.height))
        except (ConfigError, MeshError) as exc:
            p.error(str(exc))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
