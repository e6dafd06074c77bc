"""Command line: ``python main.py [SCENE.toml] [--headless] [--frames N] [--out FILE] [--set KEY=VALUE ...]``.

Exit codes: 0 done, 2 bad input (one line naming the file, key or option), 3 the simulation went non-finite.
"""

import argparse
import os
import sys
import tempfile
import warnings
from pathlib import Path

from crushfx.errors import ConfigError, OneLineParser, at_least

ROOT = Path(__file__).resolve().parent.parent
DEFAULT_SCENE = ROOT / "configs" / "can_crush.toml"
EXPORT_FORMATS = ("ply", "obj", "vtu", "usd", "usda", "usdc", "pc2", "mdd")  # crushfx.export.EXPORT_FORMATS


class BadInput(Exception):
    """A problem with what the user gave: printed as one line, exit code 2."""


class _Parser(OneLineParser):
    failure = BadInput


def _export_formats(text: str) -> tuple[str, ...]:
    """--export-format's value: one format or several, comma-separated, each once."""
    formats = tuple(f.strip() for f in text.split(","))
    bad = [f for f in formats if f not in EXPORT_FORMATS]
    if bad or len(set(formats)) != len(formats):
        what = f"unknown format {bad[0]!r}" if bad else "a format named twice"
        raise argparse.ArgumentTypeError(f"{what} in {text!r}; use one or more of {', '.join(EXPORT_FORMATS)}")
    return formats


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(prog="crushfx", description="CrushFX soft-body sandbox: open a scene in a window or render it.")
    p.add_argument("scene", nargs="?", help="scene TOML file (default: configs/can_crush.toml)")
    p.add_argument("--headless", action="store_true", help="render to a video instead of opening a window")
    p.add_argument("--frames", type=int, help="frames to render headless (default: render.frames of the scene)")
    p.add_argument("--out", help="output video, .mp4 or .gif (default: the project's recordings/<scene>.mp4)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override a config key with a TOML value, e.g. --set springs.stiffness=2e4 (repeatable)")
    p.add_argument("--export", metavar="DIR", help="write the deformed surface of every frame to DIR")
    p.add_argument("--export-format", type=_export_formats, action="append", metavar="FMT[,FMT...]",
                   help="for --export: a mesh per frame (ply, obj, vtu), one time-sampled USD file (usd, usda, usdc) "
                   "or a point cache plus rest mesh (pc2, mdd); single files are DIR/<scene>.<ext>; several "
                   "formats, comma-separated or repeated, are written in the same run (e.g. usdc,pc2); default ply")
    p.add_argument("--trace", metavar="FILE.jsonl", help="write one JSON line of state per frame")
    p.add_argument("--arch", choices=("cpu", "gpu", "vulkan", "cuda", "auto"), default="cpu",
                   help="Taichi backend: cpu, gpu (the best GPU backend there is), vulkan, cuda or auto (default cpu)")
    p.add_argument("--threads", type=int, help="CPU threads for Taichi, 1 to 256 (default: all cores)")
    p.add_argument("--record", metavar="FILE.mp4", help="interactive: record the session as shown")
    # interactive: quit after N >= 1 frames (0 ran one frame and reported "0.0 fps after the first 10")
    p.add_argument("--benchmark-frames", type=at_least(1), help=argparse.SUPPRESS)
    p.add_argument("--no-progress", action="store_true", help="headless: no progress bar")
    p.add_argument("--save-state", metavar="FILE.npz", help="headless: write a state checkpoint at the end")
    p.add_argument("--checkpoint-every", type=int, metavar="K", help="headless: also every K frames (--save-state)")
    p.add_argument("--resume", metavar="FILE.npz", help="continue from a checkpoint of the same scene (headless: "
                   "render from its frame on; the window: play on from it)")
    return p


def main(argv: list[str] | None = None) -> int:
    with warnings.catch_warnings():  # restores Python's own display when main() returns
        warnings.showwarning = _one_line_warning
        try:
            return _run(build_parser().parse_args(argv))
        except BadInput as exc:
            print(f"error: {exc}", file=sys.stderr)
            return 2


def _one_line_warning(message, category, filename, lineno, file=None, line=None) -> None:
    """A warning at the command line is one line on stderr (``warning: ...``), without Python's source line."""
    print("warning: " + " ".join(str(message).split()), file=file or sys.stderr)


def _run(args) -> int:
    from crushfx import runtime
    from crushfx.config import load_config
    from crushfx.errors import MeshError, UnstableError
    from crushfx.export import ExportError

    for option in ("--out", "--trace", "--export", "--save-state", "--resume", "--record"):
        value = getattr(args, option[2:].replace("-", "_"))
        if value is not None and not value.strip():  # "" would fall back to a default or write nothing
            raise BadInput(f"{option}: an empty path")
    if args.export_format:  # repeated: the formats of every --export-format, each once
        formats = [f for group in args.export_format for f in group]
        if len(set(formats)) != len(formats):
            raise BadInput(f"--export-format: a format named twice in {','.join(formats)}")
        args.export_format = tuple(formats)
    if args.frames is not None and args.frames < 1:
        raise BadInput(f"--frames: must be >= 1, got {args.frames}")
    if args.threads is not None:
        try:
            runtime.check_threads(args.threads)
        except ConfigError as exc:
            raise BadInput(str(exc)) from None
    for option, value in (("--out", args.out), ("--record", args.record)):
        if value and Path(value).suffix.lower() not in (".mp4", ".gif"):
            raise BadInput(f"{option} {value}: must end in .mp4 or .gif")
    if args.checkpoint_every is not None and args.checkpoint_every < 1:
        raise BadInput(f"--checkpoint-every: K must be >= 1, got {args.checkpoint_every}")
    if args.checkpoint_every is not None and not args.save_state:
        raise BadInput("--checkpoint-every: needs --save-state FILE.npz (where the checkpoints go)")
    if args.save_state and Path(args.save_state).suffix.lower() != ".npz":
        raise BadInput(f"--save-state {args.save_state}: must end in .npz")
    if args.export_format and not args.export:
        raise BadInput("--export-format: needs --export DIR (where the files go)")
    scene = Path(args.scene) if args.scene else DEFAULT_SCENE
    try:
        cfg = load_config(scene, args.overrides)
        headless = args.headless or not os.environ.get("DISPLAY")
        if headless and not args.out:  # the default video, once (a resumed run's names its checkpoint's frame)
            args.out = str(_default_out(scene, args.resume))
        _check_outputs(args, headless, cfg)
        if not headless:
            from crushfx.render.display import display_problem

            problem = display_problem()
            if problem:
                raise BadInput(f"{problem}; render headless instead: python main.py {scene} --headless")
        if args.resume:  # a bad or foreign checkpoint is refused before the scene is built
            from crushfx.checkpoint import check_file

            meta = check_file(args.resume, cfg)
            _resume_start(args, meta["frame"], cfg, headless)
            _resume_outputs(args, meta, headless)
        runtime.init(args.arch, threads=args.threads)
        from crushfx.simulation import Simulation

        with Simulation(cfg) as sim:  # fields freed on the way out (main() may run many times in one process)
            _drive(sim, args, scene, cfg, headless)
    except (ConfigError, MeshError, ExportError) as exc:
        raise BadInput(str(exc)) from None
    except UnstableError as exc:
        print(f"unstable: {exc}", file=sys.stderr)
        return 3
    except OSError as exc:  # an output that failed after the checks (the disk filled up, a folder went away)
        name = exc.filename2 or exc.filename  # a rename names its source (the temporary file) first
        if name is None:
            raise
        raise BadInput(f"{name}: cannot write ({exc.strerror or exc})") from None
    except KeyboardInterrupt as exc:  # crushfx.checkpoint.Interrupted: a headless run stopped after a whole frame
        print(getattr(exc, "message", "interrupted"), file=sys.stderr)
        return getattr(exc, "exit_code", 130)
    return 0


def _check_outputs(args, headless: bool, cfg) -> None:
    """Every output the run will write can be written there, before anything is built or simulated."""
    from crushfx.config import odd_size_problem

    if headless and args.record:
        why = "" if args.headless else " (no DISPLAY: this run is headless)"
        raise BadInput(f"--record {args.record}: records the interactive window; a headless run writes --out{why}")
    if not headless:
        unused = [o for o, v in (("--frames", args.frames), ("--out", args.out), ("--export", args.export),
                                 ("--save-state", args.save_state), ("--checkpoint-every", args.checkpoint_every)) if v]
        if unused:
            raise BadInput(f"{unused[0]}: a headless option (add --headless); the window records with --record")
    video = ("--out", args.out) if headless else ("--record", args.record)
    if video[1] and (problem := odd_size_problem(video[1], cfg.render)) is not None:
        raise BadInput(problem)
    files = [(option, Path(value)) for option, value in (("--trace", args.trace), ("--save-state", args.save_state),
                                                         video) if value]
    for k, (option, path) in enumerate(files):
        writable(option, path)
        same = [o for o, p in files[:k] if p.resolve() == path.resolve()]
        if same:
            raise BadInput(f"{option} {path}: the same file as {same[0]}")
        _not_on_a_file(option, path, files[:k] + files[k + 1:], same=False)  # the same file: said above
    _not_on_a_checkpoint(args, files, headless, video[1])
    if headless and args.export:
        writable("--export", Path(args.export), folder=True)
        _not_on_a_file("--export", Path(args.export), files)
        from crushfx.export import config_problem, folder_in_the_way, scene_name, written_by

        if (problem := config_problem(args.export_format or (), cfg)) is not None:
            raise BadInput(problem)
        formats, name = args.export_format or ("ply",), scene_name(cfg)
        for option, path in files:
            fmt = written_by(path, args.export, formats, name)
            if fmt is not None:
                raise BadInput(f"{option} {path}: the --export-format {fmt} export writes that file")
        if (in_the_way := folder_in_the_way(args.export, formats, name)) is not None:
            raise BadInput(f"--export {args.export}: {in_the_way[0]} is a folder where the --export-format "
                           f"{in_the_way[1]} export writes a file")


def _not_on_a_checkpoint(args, files: list, headless: bool, video) -> None:
    """BadInput when an output (not --save-state, which may update it) would be written over the checkpoint
    --resume reads, or a trace where an interrupted run saves its checkpoint (the video's name, .interrupted.npz)."""
    for option, path in files:
        if args.resume and option != "--save-state" and path.resolve() == Path(args.resume).resolve():
            raise BadInput(f"{option} {path}: the checkpoint that --resume reads")
        if headless and option == "--trace" and not args.save_state and \
                path.resolve() == Path(video).with_suffix(".interrupted.npz").resolve():
            raise BadInput(f"{option} {path}: where an interrupted run saves its checkpoint (the video's name with "
                           ".interrupted.npz); give another path")


def _not_on_a_file(option: str, path: Path, files: list, same: bool = True) -> None:
    """BadInput when ``path`` is (``same``), or lies inside, the path of one of the other file outputs ``files``:
    the run would end, after every frame, unable to write one of them (the export folder made where the video
    goes)."""
    where = path.resolve()
    for other, file in files:
        if same and file.resolve() == where:
            raise BadInput(f"{option} {path}: the same path as {other}, a file")
        if file.resolve() in where.parents:
            raise BadInput(f"{option} {path}: inside {other} {file}, which is a file")


def _default_out(scene: Path, resume=None) -> Path:
    """recordings/<scene>.mp4; a run resumed from a checkpoint at frame k: recordings/<scene>_from_<k>.mp4 (the
    first part's video stays; the two play in sequence)."""
    if resume:
        from crushfx.checkpoint import read_meta

        try:
            return ROOT / "recordings" / f"{scene.stem}_from_{int(read_meta(resume)['frame']):05d}.mp4"
        except ConfigError:  # a bad checkpoint: check_file says why, in one line
            pass
    return ROOT / "recordings" / f"{scene.stem}.mp4"


def writable(option: str, path: Path, folder: bool = False) -> None:
    """BadInput naming ``option`` unless a file can be written at ``path`` (``folder``: into the folder ``path``):
    not a folder where a file goes, nor a file where a folder goes, and the nearest existing folder on the way takes
    a file (one is made there and removed). Nothing is created otherwise: missing folders are made by the writers."""
    if folder and path.exists() and not path.is_dir():
        raise BadInput(f"{option} {path}: is a file, not a folder")
    if not folder and path.is_dir():
        raise BadInput(f"{option} {path}: is a folder, not a file")
    where = path if folder else path.parent
    while not where.exists() and where != where.parent:
        where = where.parent
    if not where.is_dir():
        raise BadInput(f"{option} {path}: {where} is a file, not a folder")
    try:
        with tempfile.TemporaryFile(dir=where):
            pass
    except OSError as exc:
        raise BadInput(f"{option} {path}: cannot write in {where} ({exc.strerror or exc})") from None


def _resume_start(args, start: int, cfg, headless: bool) -> None:
    """BadInput when a headless run resumed at frame ``start`` has nothing to render (the window plays on)."""
    frames = args.frames or cfg.render.frames
    if headless and start >= frames:  # a checkpoint at frame k renders from k
        given = f"--frames {frames}" if args.frames else f"the scene's render.frames {frames} (give --frames)"
        raise BadInput(f"--resume {args.resume}: the checkpoint is at frame {start}, nothing to render before "
                       f"{given}")


def _resume_outputs(args, meta: dict, headless: bool) -> None:
    """BadInput when a resumed run would write its video, trace or single-file export (USD, a point cache) where the
    run that saved the checkpoint wrote them: the frames before it would be replaced, not continued."""
    from crushfx.checkpoint import written_by_the_run
    from crushfx.export import SEQUENCE_FORMATS

    planned = {"--trace": args.trace}  # the window writes a trace too
    if headless:
        planned["--out"] = args.out
        if any(fmt not in SEQUENCE_FORMATS for fmt in args.export_format or ("ply",)):  # one file of every frame
            planned["--export"] = args.export  # (files per frame continue in the same folder)
    if (same := written_by_the_run(meta, planned)) is not None:
        option, path = same
        raise BadInput(f"{option} {path}: the run that saved {args.resume} wrote its frames before {meta['frame']} "
                       f"there; this one renders from frame {meta['frame']}: give it another path (the two parts play "
                       "in sequence)")


def _drive(sim, args, scene: Path, cfg, headless: bool) -> None:
    """Resume if asked, then render headless or open the window."""
    start = 0
    if args.resume:
        from crushfx.checkpoint import load_state

        start = load_state(sim, args.resume)  # at the frame _run checked (check_file)
    frames = args.frames or cfg.render.frames
    if headless:
        from crushfx.headless import nothing_starts, render_headless

        if (problem := nothing_starts(sim)) is not None:  # before the note below: a refusal is one line
            raise BadInput(problem)
        if not args.headless:
            print("no display: rendering headless (use --headless to say so)", file=sys.stderr)
        out = Path(args.out)
        render_headless(sim, out, frames=frames, export_dir=args.export,
                        export_format=args.export_format or ("ply",), trace=args.trace,
                        progress=not args.no_progress, start_frame=start, save_state=args.save_state,
                        checkpoint_every=args.checkpoint_every)
    else:
        from crushfx.render import window

        window.run_interactive(sim, scene, record=args.record, trace=args.trace,
                               max_frames=args.benchmark_frames, start_frame=start)
