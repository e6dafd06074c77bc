"""``python -m crushfx.wedge SCENE.toml --param KEY=SPEC ... --out DIR [--engine local|ray] ...``: a parameter sweep.

Exit codes: 0 every variant complete; 1 some variant failed (each named); 2 bad input (one line naming the option,
key or spec; nothing written), a Ray cluster that cannot be joined included; 130 / 143 interrupted (Ctrl-C /
SIGTERM: the workers are stopped, unfinished folders removed; a rerun finishes what is missing).
"""

from __future__ import annotations

import argparse
import fcntl
import re
import shutil
import signal
import sys
from collections import deque
from pathlib import Path

from crushfx import runtime
from crushfx.cli import EXPORT_FORMATS, BadInput, writable
from crushfx.config import parse_override
from crushfx.errors import ConfigError, OneLineParser
from crushfx.wedge import engines, report, tomlw
from crushfx.wedge.engines import INTERRUPTED
from crushfx.wedge.spec import Mode, SpecError, expand, parse_param
from crushfx.wedge.variant import FAILED, Variant, is_complete, place, read_metrics, resolve

ATTEMPTS = 2  # a failed variant is retried once (a crash, a killed worker), unless its exit says it would fail again
SAME_AGAIN = (2, 3)  # the worker's exits for a scene it refused and an unstable run: deterministic, not retried
STALE = re.compile(r"\.tmp-[0-9a-f]{12}")  # a variant's temporary folder (variant.py), left by a killed driver
LOCK = ".wedge.lock"  # held by the driver running into DIR: a second one would remove the first one's folders


class _Parser(OneLineParser):
    failure = SpecError


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(prog="crushfx.wedge", description="Run a scene over a sweep of parameters: one folder per variant, "
                "wedge.csv, a contact sheet and plots.")
    p.add_argument("scene", help="scene TOML file")
    p.add_argument("--param", action="append", default=[], metavar="KEY=SPEC", required=True,
                   help="a varied key: a TOML list [a, b], start:stop:count, log:start:stop:count (repeatable)")
    p.add_argument("--mode", choices=[m.value for m in Mode], default="product",
                   help="product (every combination, default), zip (i-th values together), random (--samples)")
    p.add_argument("--samples", type=int, help="--mode random: number of variants drawn")
    p.add_argument("--seed", type=int, help="--mode random: seed (default 0)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override a key for every variant, as the CLI's --set (repeatable)")
    p.add_argument("--out", required=True, metavar="DIR", help="the wedge's folder")
    p.add_argument("--frames", type=int, help="frames per variant (default: render.frames of the scene)")
    p.add_argument("--engine", choices=("local", "ray"), default="local", help="local process pool (default) or Ray")
    p.add_argument("--address", help="ray: auto or ray://host:10001 joins a cluster (default: a local instance)")
    p.add_argument("--workers", type=int, help="variants at once (local default: the cores; ray: CPUs / --threads)")
    p.add_argument("--threads", type=int, help="Taichi CPU threads per variant (local default: cores / workers; "
                   "ray default 1, also the num_cpus of each task)")
    p.add_argument("--arch", choices=("cpu", "gpu", "auto"), default="cpu", help="Taichi backend per variant")
    p.add_argument("--export-format", choices=EXPORT_FORMATS, help="also export every frame's mesh to <id>/meshes/")
    p.add_argument("--force", action="store_true", help="run every variant again, complete or not")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    return p


def _check_options(args) -> None:
    for name in ("frames", "workers", "threads", "samples"):
        value = getattr(args, name)
        if value is not None and value < 1:
            raise SpecError(f"--{name}: must be >= 1, got {value}")
    if args.threads is not None:  # each variant's Taichi would start them all
        runtime.check_threads(args.threads)
    if args.address and args.engine != "ray":
        raise SpecError("--address: only with --engine ray")
    if not args.out.strip():  # Path("") is the current folder
        raise SpecError("--out: an empty path")
    out = Path(args.out)
    try:
        writable("--out", out, folder=True)
    except BadInput as exc:
        raise SpecError(str(exc)) from None
    if Path(args.scene).is_dir():
        raise SpecError(f"{args.scene}: a folder, not a scene file")
    if not Path(args.scene).is_file():
        raise SpecError(f"{args.scene}: no such scene file")



def plan(args) -> tuple[list[Variant], list[str], int]:
    """Parse, expand and validate everything; returns (variants, varied keys, the combinations asked for:
    more than the variants when some resolve into the same scene). Raises SpecError."""
    _check_options(args)
    mode = Mode(args.mode)
    params = [parse_param(text, mode) for text in args.param]
    try:
        fixed = {parse_override(text)[0] for text in args.overrides}
    except ConfigError as exc:
        raise SpecError(str(exc)) from None
    for p in params:
        if p.key in fixed:  # the --param would win unsaid
            raise SpecError(f"--param {p.text}: --set {p.key} fixes that key for every variant; leave one out")
    rows = expand(params, mode, args.samples, args.seed)
    variants, _ = resolve(Path(args.scene), args.overrides, rows, {p.key: p.text for p in params}, args.frames,
                               args.export_format, args.arch)
    return variants, [p.key for p in params], len(rows)


def _make_engine(args, out: Path, n_jobs: int):
    cores = engines.cpu_count()
    if args.engine == "local":
        workers = min(args.workers or cores, n_jobs)
        threads = args.threads or min(runtime.MAX_THREADS, max(1, cores // workers))
        return engines.LocalEngine(out, workers), threads
    threads = args.threads or 1
    return engines.RayEngine(out, args.address, args.workers, threads, args.arch), threads


def run_variants(engine, jobs: list[dict], out: Path, progress: bool) -> dict[str, str]:
    """Run every job, retrying a failure once; each finished variant moves into place. Returns {id: message} of the
    failed ones. KeyboardInterrupt: the engine is stopped, unfinished temporary folders removed, and it propagates."""
    from tqdm import tqdm

    queue, attempts, inflight, failed = deque(jobs), dict.fromkeys((j["id"] for j in jobs), 0), {}, {}
    bar = tqdm(total=len(jobs), desc="wedge", unit="variant", disable=not progress)
    done = 0
    try:
        while queue or inflight:
            while queue and len(inflight) < engine.capacity:
                job = queue.popleft()
                attempts[job["id"]] += 1
                inflight[engine.submit(job)] = job
            for handle in engine.wait(list(inflight)):
                job = inflight.pop(handle)
                rc, tmp = engine.result(handle, job)
                if rc == 0:
                    place(tmp, out, job["id"], ok=True)
                    done += 1
                elif attempts[job["id"]] < ATTEMPTS and rc not in INTERRUPTED + SAME_AGAIN:
                    shutil.rmtree(tmp, ignore_errors=True)
                    bar.write(f"variant {job['id']} failed (exit {rc}); retrying once", file=sys.stderr)
                    queue.append(job)
                    continue
                else:
                    metrics = read_metrics(place(tmp, out, job["id"], ok=False))
                    failed[job["id"]] = f"exit {rc}: {metrics.get('message', '')}"
                bar.set_postfix(done=done, failed=len(failed), remaining=len(jobs) - done - len(failed), refresh=False)
                bar.update(1)
    except KeyboardInterrupt:
        try:
            engine.stop(list(inflight))
        finally:  # a second Ctrl-C (or a SIGTERM) while the workers stop still removes the unfinished folders
            for job in jobs:
                shutil.rmtree(out / f".tmp-{job['id']}", ignore_errors=True)
        raise
    finally:
        bar.close()
    return failed


def _rows(variants: list[Variant], out: Path) -> list[dict]:
    """A row per variant: ok (complete), failed (kept in failed/), or not run (an interrupted wedge's)."""
    rows = []
    for v in variants:
        ok = is_complete(out, v.id)
        folder = out / v.id if ok else out / FAILED / v.id
        status = "ok" if ok else "failed" if is_complete(out / FAILED, v.id) else "not run"
        rows.append({"id": v.id, "status": status, **v.params, **read_metrics(folder), "_folder": folder})
    return rows


def _label(value) -> str:
    """A parameter's value for a contact-sheet tile: floats to 4 significant digits (a random draw printed
    1480.787825754662), the rest as TOML writes them (the CSV keeps every digit)."""
    if isinstance(value, float):
        return f"{value:.4g}"
    return tomlw.value(value)


def write_reports(variants: list[Variant], out: Path, keys: list[str]) -> None:
    rows = _rows(variants, out)
    report.write_csv(out / "wedge.csv", rows, keys)
    tiles = []
    for row, v in zip(rows, variants, strict=True):
        lines = [f"{k}={_label(val)}" for k, val in v.params.items()]
        lines.append({"ok": v.id, "not run": f"{v.id} not run"}.get(row["status"],
                                                                       f"{v.id} FAILED exit {row.get('exit_code')}"))
        tiles.append((row["_folder"] / "last_frame.png", lines, row["status"] == "failed"))
    report.contact_sheet(out / "contact_sheet.png", tiles)
    report.plots(out / "plots", rows, keys)


def _lock(out: Path):
    """The open, exclusively locked DIR/.wedge.lock (held while the handle is open: this driver's run), or None when
    another driver holds it."""
    handle = open(out / LOCK, "a")  # noqa: SIM115 - held for the life of the process
    try:
        fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        handle.close()
        return None
    return handle


class _Terminated(KeyboardInterrupt):
    """SIGTERM, handled as Ctrl-C is (exit 143 instead of 130)."""


def _on_sigterm(signum, frame):
    raise _Terminated()


def main(argv: list[str] | None = None) -> int:
    # Ctrl-C is KeyboardInterrupt even when this process was started with SIGINT ignored (a background job of a
    # script, a test runner's worker): Python installs its handler only where SIGINT was not ignored at start.
    signal.signal(signal.SIGINT, signal.default_int_handler)
    previous = signal.signal(signal.SIGTERM, _on_sigterm)
    try:
        return _run(argv)
    except KeyboardInterrupt as exc:  # before or after the variants ran (run_variants reports its own)
        print("interrupted", file=sys.stderr)
        return 143 if isinstance(exc, _Terminated) else 130
    finally:
        signal.signal(signal.SIGTERM, previous)


def _run(argv: list[str] | None) -> int:
    try:
        args = build_parser().parse_args(argv)
        variants, keys, asked = plan(args)
        compile_env = runtime.compile_env()  # the workers compile as this process would (a Ray task's node too)
        out = Path(args.out)
        if args.engine == "ray" and args.address and (args.force or not all(is_complete(out, v.id) for v in variants)):
            engines.check_address(args.address)  # before anything is written; a finished wedge reruns offline
    except (SpecError, ConfigError, engines.EngineError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    out.mkdir(parents=True, exist_ok=True)
    lock = _lock(out)
    if lock is None:
        print(f"error: --out {out}: another wedge is running into this folder ({out / LOCK} is held)",
              file=sys.stderr)
        return 2
    with lock:
        return _run_locked(args, out, variants, keys, asked, compile_env)


def _run_locked(args, out: Path, variants: list[Variant], keys: list[str], asked: int, compile_env: dict) -> int:
    """The wedge, with DIR/.wedge.lock held: what is complete now, the engine, the variants, the reports."""
    todo = [v for v in variants if args.force or not is_complete(out, v.id)]
    try:
        engine, threads = _make_engine(args, out, len(todo)) if todo else (None, 0)
    except engines.EngineError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    plural = "" if len(variants) == 1 else "s"
    dropped = f" ({asked - len(variants)} of {asked} were duplicates)" if asked > len(variants) else ""
    complete = sum(is_complete(out, v.id) for v in variants) if args.force else len(variants) - len(todo)
    print(f"wedge: {len(variants)} variant{plural}{dropped}, {len(todo)} to run"
          + (f" (--force: {complete} complete before)" if args.force else f", {complete} already complete"),
          file=sys.stderr)
    failed: dict[str, str] = {}
    for stale in out.iterdir():  # left by a driver that was killed (only this one runs here now)
        if stale.is_dir() and STALE.fullmatch(stale.name):
            shutil.rmtree(stale, ignore_errors=True)
    if engine is not None:
        print(f"wedge: {engine.describe()}, {threads} thread(s) per variant", file=sys.stderr)
        jobs = [{"id": v.id, "scene_toml": v.scene_toml, "frames": v.frames, "export_format": args.export_format,
                 "threads": threads, "arch": args.arch, "compile_env": compile_env} for v in todo]
        try:
            failed = run_variants(engine, jobs, out, progress=not args.no_progress)
        except KeyboardInterrupt as exc:
            complete = sum(is_complete(out, v.id) for v in variants)
            write_reports(variants, out, keys)  # what is done so far; the rest "not run"
            print(f"interrupted: {complete} of {len(variants)} variants complete ({out / 'wedge.csv'}); rerun the "
                  "same command to finish the rest", file=sys.stderr)
            return 143 if isinstance(exc, _Terminated) else 130
        engine.close()
    write_reports(variants, out, keys)
    print(f"wedge: {out / 'wedge.csv'}, {out / 'contact_sheet.png'}, plots in {out / 'plots'}", file=sys.stderr)
    if failed:
        labels = {v.id: v.label() for v in variants}
        for vid, message in failed.items():
            print(f"failed: {vid} ({labels[vid]}): {message}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
