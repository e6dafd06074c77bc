"""Headless runs: step a simulation frame by frame, render each frame offscreen to a video, and optionally
export the surface and a JSON trace. Every output is written to a temporary name and renamed when complete."""

import contextlib
import json
import os
import time
from pathlib import Path

import numpy as np
import taichi as ti
from tqdm import tqdm

from crushfx.config import Model, odd_size_problem
from crushfx.errors import ConfigError, UnstableError
from crushfx.export import ExportError, check_format, folder_in_the_way, open_exporter, scene_name


class TraceWriter:
    """One JSON object per line: frame, time, com, accel, kinetic_energy, plastic_springs, fractures, backend."""

    def __init__(self, path: str | Path):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.tmp = self.path.with_name(f".{self.path.name}.partial")
        self.file = open(self.tmp, "w", encoding="utf-8")  # noqa: SIM115 - closed in finish()

    def write(self, frame: int, sim, extra: dict | None = None, stats: dict | None = None) -> None:
        """``stats``: the figures of ``sim.stats()`` the row uses, when the caller has them already."""
        s = stats if stats is not None else sim.stats()
        row = {
            "frame": frame, "time": s["time"], "com": sim.center_of_mass().tolist(),
            "accel": sim.solver.push.tolist(), "kinetic_energy": s["kinetic_energy"],
            "plastic_springs": s["plastic_springs"], "fractures": s["fractures"], "backend": s["backend"],
        }
        row.update(extra or {})
        try:
            self.file.write(json.dumps(row) + "\n")
            self.file.flush()
        except OSError as exc:  # a full disk: name the trace, not the hidden temporary file
            raise OSError(exc.errno, exc.strerror or str(exc), str(self.path)) from exc

    def finish(self) -> None:
        """Close and rename into place; if that fails, nothing partial is left."""
        try:
            self.file.close()
            os.replace(self.tmp, self.path)
        finally:
            self.tmp.unlink(missing_ok=True)

    def abort(self) -> None:
        try:
            self.file.close()
        finally:
            self.tmp.unlink(missing_ok=True)


def nothing_starts(sim) -> str | None:
    """Why a headless render of ``sim`` would show its rest mesh in every frame, or None: a direct scene with
    direct.autostart = false waits for the window's left mouse button."""
    cfg = sim.cfg
    if cfg.model is Model.DIRECT and not cfg.direct.autostart and not sim.running:
        return ("direct.autostart = false: nothing starts the crush in a headless render (the window's left mouse "
                "button does), so every frame would be the rest mesh; set it true to render the crush")
    return None


def render_headless(sim, out: Path, frames: int, export_dir=None, export_format="ply", trace=None,
                    progress: bool = True, start_frame: int = 0, save_state=None,
                    checkpoint_every: int | None = None, timer=None) -> Path | None:
    """Render frames ``start_frame`` .. ``frames - 1`` of ``sim`` to ``out``; returns the written path. On a
    non-finite state the frames rendered so far are kept (a valid, shorter video) and UnstableError propagates.

    ``export_dir``: the body (and walls) of every frame in ``export_format`` (crushfx.export: a file per frame,
    or one USD / PC2 / MDD file named after the scene, finished with the frames so far when the run stops early);
    a sequence of formats writes each of them.

    ``save_state`` (.npz): a checkpoint at the end, and every ``checkpoint_every`` frames. A checkpoint at frame k
    holds the state of frame k, which this run has not rendered (at the end: the frame after the last, one more
    frame simulated), so a run resumed from it renders k first: its video, trace and exports continue the ones
    before, without a frame twice. SIGINT / SIGTERM stop the run at the end of the current frame: video and trace
    are finished with the frames so far, a checkpoint of the next frame goes to ``save_state`` (or
    ``<out>.interrupted.npz``) and :class:`crushfx.checkpoint.Interrupted` propagates.

    Each frame is submitted to GGUI, the next one simulates while a worker thread renders it, then it is converted
    and queued to the encoder thread. ``timer`` (:class:`crushfx.render.recorder.StageTimer`): per frame, ms spent in
    update / draw / wait / render / convert (Offscreen), simulate (the next frame's steps) and encode (handing the
    frame to the encoder thread)."""
    from crushfx import checkpoint

    if not 0 <= start_frame < frames:
        raise ConfigError(f"render_headless: start_frame {start_frame} must be from 0 to frames - 1 ({frames - 1})")
    if save_state is not None or checkpoint_every:
        checkpoint.check_resumable(sim)
    cfg = sim.cfg
    if (problem := odd_size_problem(out, cfg.render)) is not None:
        raise ConfigError(problem)
    if (problem := nothing_starts(sim)) is not None:
        raise ConfigError(problem)
    stop = checkpoint.StopRequest()
    with stop:  # from before the first output opens: a signal during the set-up stops after the first frame
        path = _render_frames(sim, out, frames, export_dir, export_format, trace, progress, start_frame, save_state,
                              checkpoint_every, timer, stop)
    if stop.requested:  # it came while the outputs were put in place, and waited for them
        raise checkpoint.interrupted_at_the_end(stop, frames, save_state)
    return path


def _render_frames(sim, out, frames, export_dir, export_format, trace, progress, start_frame, save_state,
                   checkpoint_every, timer, stop) -> Path | None:
    """render_headless's frames under the active ``stop``; the outputs are put in place while it holds signals."""
    from crushfx import checkpoint
    from crushfx.render.recorder import Offscreen, VideoWriter

    outputs = {"--out": out, "--trace": trace, "--export": export_dir}  # what a checkpoint records of this run
    exporter = _Exporters(export_dir, export_format, sim, start_frame) if export_dir else None
    writer = tracer = offscreen = bar = None
    try:
        offscreen = Offscreen(sim, sim.cfg.render, timer)
        writer = VideoWriter(out, sim.cfg.render.fps)
        tracer = TraceWriter(trace) if trace else None
        bar = tqdm(total=frames - start_frame, desc=f"render {out.name}", unit="frame", disable=not progress)
        shown = start_frame  # the frame whose state the simulation holds
        for frame in range(start_frame, frames):
            offscreen.submit()  # GGUI renders this frame on a worker thread while the next one simulates
            if exporter is not None:
                exporter.add_frame(frame, sim)
            if tracer is not None:
                tracer.write(frame, sim)
            if frame + 1 < frames and not stop.requested:
                t0 = time.perf_counter()
                sim.step_frame()
                if timer is not None:
                    ti.sync()
                    timer.add("simulate", t0)
                shown = frame + 1
                if save_state is not None and checkpoint_every and shown % checkpoint_every == 0:
                    checkpoint.save_state(sim, save_state, shown, outputs)
            _write(offscreen, writer, timer)
            bar.update(1)
            if timer is not None:
                timer.next_frame()
            if stop.requested:
                if shown == frame and checkpoint.resumable(sim):  # the signal came before this frame's step:
                    sim.step_frame()  # the checkpoint holds the next frame, as at every other moment
                    shown = frame + 1
                # frames start_frame..frame are written: frame + 1 is the first the run did not render
                raise checkpoint.interrupted(sim, stop, frame + 1, save_state, out, outputs)
        stop.hold()  # every frame is rendered: a signal now waits for the outputs and the checkpoint
    except (UnstableError, KeyboardInterrupt):
        stop.hold()  # a further signal waits: the outputs of the frames so far are finished whole
        _finish_stopped(offscreen, writer, exporter, tracer, timer)
        raise
    except BaseException:
        abort_outputs(writer, exporter, tracer)
        raise
    finally:
        if bar is not None:
            bar.close()
        if offscreen is not None:
            offscreen.close()
    path = finish_outputs(writer, exporter, tracer)
    if save_state is not None:  # the frame after the last rendered one: a run resumed from it renders that first
        sim.step_frame()
        checkpoint.save_state(sim, save_state, frames, outputs)
    return path


def _finish_stopped(offscreen, writer, exporter, tracer, timer) -> None:
    """A run stopped by a blow-up or a signal: the frame drawn before it is written, then every output finished with
    the frames so far (if one cannot be, none is left half-written)."""
    try:
        if offscreen is not None and offscreen.pending:
            _write(offscreen, writer, timer)
    except BaseException:
        abort_outputs(writer, exporter, tracer)
        raise
    finish_outputs(writer, exporter, tracer)


def finish_outputs(writer, exporter, tracer) -> Path | None:
    """Put the video, the exports and the trace in place (each may be None) and return the video's path; if one of
    them cannot be, the ones not yet in place are removed (nothing half-written; what is already in place, such as a
    per-frame mesh, is a whole file)."""
    try:
        path = writer.finish() if writer is not None else None
        for part in (exporter, tracer):
            if part is not None:
                part.finish()
    except BaseException:
        abort_outputs(writer, exporter, tracer)
        raise
    return path


def abort_outputs(*parts) -> None:
    """Nothing partial left behind (what is already in place stays): every part's abort runs, even after one
    fails."""
    with contextlib.ExitStack() as aborts:
        for part in parts:
            if part is not None:
                aborts.callback(part.abort)


class _Exporters:
    """The exporters of one or several formats, driven together."""

    def __init__(self, directory, formats, sim, start_frame: int):
        self.parts = []
        formats = (formats,) if isinstance(formats, str) else formats
        for fmt in formats:  # every format checked before any of them creates a file or the folder
            check_format(fmt, sim)
        if (in_the_way := folder_in_the_way(directory, formats, scene_name(sim.cfg))) is not None:
            raise ExportError(f"export_dir {directory}: {in_the_way[0]} is a folder where the {in_the_way[1]} "
                              "export writes a file")
        try:
            for fmt in formats:
                self.parts.append(open_exporter(directory, fmt, sim, start_frame))
        except BaseException:
            self.abort()
            raise

    def add_frame(self, frame: int, sim) -> None:
        for part in self.parts:
            part.add_frame(frame, sim)

    def finish(self) -> None:
        for part in self.parts:
            part.finish()

    def abort(self) -> None:
        for part in self.parts:
            part.abort()


def _write(offscreen, writer, timer) -> None:
    """Collect the submitted frame and hand it to the encoder thread."""
    image = offscreen.collect()
    t0 = time.perf_counter()
    writer.append(image)
    if timer is not None:
        timer.add("encode", t0)


def frame_is_blank(frame: np.ndarray) -> bool:
    """True when a frame holds (almost) a single colour."""
    return float(frame.reshape(-1, 3).std(axis=0).max()) < 1.0
