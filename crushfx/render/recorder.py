"""Headless rendering: an offscreen GGUI window whose frames go to an mp4 (imageio's ffmpeg) or a gif
(:mod:`crushfx.render.gif`).

Frames are written to a hidden temporary name beside the output and renamed into place when the file is
complete, so a crash never leaves a truncated file under the final name. Encoding runs on a worker thread
(bounded queue) while the next frame simulates; see :class:`VideoWriter`.
"""

import ctypes
import ctypes.util
import errno
import os
import queue
import threading
import time
from concurrent.futures import Future, ThreadPoolExecutor
from pathlib import Path

import imageio.v2 as imageio
import numpy as np
import taichi as ti

from crushfx.config import RenderConfig
from crushfx.render.camera import light_scene, make_camera
from crushfx.render.gif import GifFile, GifStream
from crushfx.render.view import SceneView

VIDEO_SUFFIXES = (".mp4", ".gif")
COVER_LEVELS = 8  # a pixel "covered" differs from the background by more than this many levels in some channel
M_PERTURB = -6  # glibc mallopt parameter: fill freshly allocated and freed heap blocks with a byte pattern


def steady_heap() -> bool:
    """Turn on glibc's heap perturbation (``mallopt(M_PERTURB)``, what MALLOC_PERTURB_ does) for this process.

    GGUI 1.7 on lavapipe drops the body's mesh from a few draws in a hundred: the walls are drawn, the body is not.
    Drawing one unchanged state again and again, 44 of 900 draws of the sphere scenes (metal_ball, bouncy, bubble)
    lost the body, 12 of 200 in a shown window; with heap perturbation on, 0 of 900 and 0 of 600 (BENCHMARKS.md
    "Headless rendering"). ``ti.sync()`` before drawing, a pause before the read-back and single-threaded llvmpipe
    (LP_NUM_THREADS=0) did not help. GGUI allocates every renderable's buffers per draw and frees them right after
    submitting; which read in the driver the perturbation makes deterministic is not pinned down, so the recorder
    keeps its coverage check as a guard. Costs a memset per malloc/free. True when set (glibc only; elsewhere a
    no-op that returns False)."""
    name = ctypes.util.find_library("c")
    try:
        libc = ctypes.CDLL(name) if name else None
        return bool(libc is not None and libc.mallopt(M_PERTURB, 0xA5))
    except (OSError, AttributeError):
        return False


TILE = 16  # pixels per side of the conversion kernel's tiles (a flat 2-D range ran 5x slower, measured)


@ti.kernel
def _rgb8(src: ti.types.ndarray(dtype=ti.f32, ndim=3), dst: ti.types.ndarray(dtype=ti.u8, ndim=3),
          bg: ti.types.vector(3, ti.i32), levels: ti.i32) -> ti.i32:
    """src (W, H, 4) colours in [0, 1], origin bottom-left -> dst (H, W, 3) uint8, top row first (rounded).
    Returns the number of pixels that differ from ``bg`` (0..255 per channel) by more than ``levels`` somewhere."""
    w, h = src.shape[0], src.shape[1]
    covered = 0
    for bi, bj in ti.ndrange((w + TILE - 1) // TILE, (h + TILE - 1) // TILE):
        n = 0
        for a, b in ti.ndrange(TILE, TILE):
            i, j = bi * TILE + a, bj * TILE + b
            if i < w and j < h:
                off = 0
                for c in ti.static(range(3)):
                    v = ti.cast(ti.math.clamp(src[i, j, c], 0.0, 1.0) * 255.0 + 0.5, ti.i32)
                    dst[h - 1 - j, i, c] = ti.cast(v, ti.u8)
                    off = ti.max(off, ti.abs(v - bg[c]))
                if off > levels:
                    n += 1
        covered += n
    return covered


def _background_levels(background) -> ti.Vector:
    return ti.Vector([int(c) for c in (np.asarray(background, float) * 255.0).astype(np.int16)], ti.i32)


def frame_and_coverage(window, background, img: np.ndarray | None = None) -> tuple[np.ndarray, int]:
    """The window's colour buffer (or ``img``, one already read) as an (H, W, 3) uint8 image, top row first, and its
    coverage: the number of pixels off ``background`` (RGB in [0, 1]) by more than COVER_LEVELS. One Taichi kernel
    does both."""
    if img is None:
        img = window.get_image_buffer_as_numpy()  # (W, H, 4) float32, origin bottom-left; GGUI renders here
    out = np.empty((img.shape[1], img.shape[0], 3), np.uint8)
    cover = _rgb8(img, out, _background_levels(background), COVER_LEVELS)
    return out, int(cover)


def frame_from_window(window) -> np.ndarray:
    """The window's colour buffer as an (H, W, 3) uint8 image, top row first."""
    return frame_and_coverage(window, (0.0, 0.0, 0.0))[0]


def _coverage(image: np.ndarray, background) -> int:
    """Number of pixels of an (H, W, 3) uint8 image that differ from the background colour by more than
    COVER_LEVELS (the numpy reference of the kernel's count)."""
    bg = np.asarray(background, float) * 255.0
    return int((np.abs(image.astype(np.int16) - bg.astype(np.int16)).max(axis=2) > COVER_LEVELS).sum())


class StageTimer:
    """Wall-clock ms per named stage and frame: :meth:`add` sums into the current frame (a redrawn frame's draws
    add up), :meth:`next_frame` closes it, adding ``frame``: the wall time since the previous close (or since the
    timer was made). ``frames``: one {stage: ms} dict per closed frame."""

    def __init__(self):
        self.frames: list[dict[str, float]] = []
        self.current: dict[str, float] = {}
        self._last = time.perf_counter()

    def add(self, stage: str, t0: float) -> float:
        """Add the time since ``t0`` (perf_counter seconds) to ``stage``; returns perf_counter now."""
        now = time.perf_counter()
        self.current[stage] = self.current.get(stage, 0.0) + 1e3 * (now - t0)
        return now

    def next_frame(self) -> None:
        self.add("frame", self._last)
        self._last = time.perf_counter()
        self.frames.append(self.current)
        self.current = {}


class Offscreen:
    """An invisible GGUI window drawing one simulation's scene.

    :meth:`frame` draws the current state and returns it. :meth:`submit` + :meth:`collect` split that in two so the
    caller can step the simulation in between: ``submit`` fills the render buffers and hands the scene to GGUI, a
    worker thread then runs GGUI's ``get_image_buffer_as_numpy`` (lavapipe renders there; it releases the GIL), and
    ``collect`` waits for that image and converts it on the calling thread (Taichi kernels are launched from one
    thread only). Between the two nothing may touch this window; the render buffers keep the submitted state, so a
    redraw in ``collect`` draws the submitted frame even after the simulation moved on.

    With a :class:`StageTimer`, each frame adds ``update`` (render buffers), ``draw`` (scene submission), ``wait``
    (waiting in ``collect`` for the render), ``render`` (the worker's time in GGUI: lavapipe draws, GGUI copies the
    image out as floats; overlapped with the caller's work), ``convert`` (to uint8 with the coverage) and, when the
    guard redraws, ``redraw``."""

    def __init__(self, sim, render: RenderConfig, timer: StageTimer | None = None):
        self.render = render
        self.timer = timer
        steady_heap()
        self._imgui_ini = ImguiIni()
        self.window = ti.ui.Window("CrushFX", (render.width, render.height), show_window=False, vsync=False)
        self.canvas = self.window.get_canvas()
        self.scene = self.window.get_scene()
        self.camera = make_camera(render)
        self.view = SceneView(sim, render)
        self._last_cover = 0  # coverage of the previous frame, pixels
        self.redraws = 0  # extra draws the coverage guard asked for
        self._pool = ThreadPoolExecutor(1, thread_name_prefix="crushfx-render")
        self._pending: Future | None = None

    # Guard against dropped meshes (see steady_heap): a frame whose coverage (pixels off the background) falls
    # below 90 % of the previous frame's is drawn again, up to MAX_DRAWS times, keeping the draw that covers most;
    # a body that really shrinks that fast only costs the extra draws. The coverage comes with the conversion.
    MAX_DRAWS = 6

    def frame(self) -> np.ndarray:
        """The current state drawn as an (H, W, 3) uint8 image."""
        self.submit()
        return self.collect()

    @property
    def pending(self) -> bool:
        """True between :meth:`submit` and :meth:`collect`."""
        return self._pending is not None

    def submit(self) -> None:
        """Fill the render buffers from the current state and start rendering them on the worker thread."""
        if self._pending is not None:
            raise RuntimeError("Offscreen.submit: the previous frame was not collected")
        t0 = time.perf_counter()
        self.view.update()
        if self.timer is not None:
            ti.sync()
            self.timer.add("update", t0)
        self._submit_scene()
        self._pending = self._pool.submit(self._render)

    def collect(self) -> np.ndarray:
        """The submitted frame as an (H, W, 3) uint8 image (redrawn while the coverage guard asks)."""
        if self._pending is None:
            raise RuntimeError("Offscreen.collect: nothing submitted")
        t0 = time.perf_counter()
        try:
            img, render_ms = self._pending.result()
        finally:
            self._pending = None
        if self.timer is not None:
            t0 = self.timer.add("wait", t0)
            self.timer.current["render"] = self.timer.current.get("render", 0.0) + render_ms
        image, cover = frame_and_coverage(self.window, self.render.background, img)
        if self.timer is not None:
            self.timer.add("convert", t0)
        for _ in range(self.MAX_DRAWS - 1):
            if cover >= 0.9 * self._last_cover:
                break
            self.redraws += 1
            t0 = time.perf_counter()
            again, again_cover = self._draw()
            if self.timer is not None:
                self.timer.add("redraw", t0)
            if again_cover > cover:
                image, cover = again, again_cover
        self._last_cover = cover
        return image

    def _submit_scene(self) -> None:
        t0 = time.perf_counter()
        self.canvas.set_background_color(tuple(self.render.background))
        self.scene.set_camera(self.camera)
        light_scene(self.scene, self.render)
        self.view.draw(self.scene)
        self.canvas.scene(self.scene)
        if self.timer is not None:
            self.timer.add("draw", t0)

    def _render(self) -> tuple[np.ndarray, float]:
        """Worker thread: GGUI renders the submitted scene and returns it as (W, H, 4) floats; and its ms."""
        t0 = time.perf_counter()
        img = self.window.get_image_buffer_as_numpy()
        return img, 1e3 * (time.perf_counter() - t0)

    def _draw(self) -> tuple[np.ndarray, int]:
        """Submit, render and convert on the calling thread (the guard's redraws)."""
        self._submit_scene()
        img, _ms = self._render()
        return frame_and_coverage(self.window, self.render.background, img)

    def close(self) -> None:
        if self._pending is not None:  # let GGUI finish before the window goes
            self._pending.exception()
            self._pending = None
        self._pool.shutdown(wait=True)
        self.view.destroy()
        self.window.destroy()
        self._imgui_ini.restore()


class ImguiIni:
    """GGUI's Dear ImGui saves its windows' layout to ``imgui.ini`` in the current folder, even for an offscreen
    window that shows no panel: a headless run left that file wherever it was started, and so did the window, whose
    panel is placed every frame. ``restore()`` puts back what was there or removes the file an offscreen window
    made (``window``: the file the interactive window made, whatever it holds). A file that holds only
    the offscreen window's default ``Debug##Default`` layout counts as made by one, so runs side by side in one
    folder (a wedge's workers) leave none behind whichever ends last."""

    OFFSCREEN = b"[Window][Debug##Default]"

    def __init__(self, window: bool = False):
        self.path = Path.cwd() / "imgui.ini"
        self.window = window  # the interactive window's: whatever it saved is removed (its panel is placed in code)
        self.before = self._read()
        if self._offscreen(self.before):
            self.before = None

    def _read(self) -> bytes | None:
        try:
            return self.path.read_bytes()
        except OSError:
            return None

    def _offscreen(self, content: bytes | None) -> bool:
        return content is not None and content.lstrip().startswith(self.OFFSCREEN) and content.count(b"[Window]") == 1

    def restore(self) -> None:
        now = self._read()
        try:
            if self.before is None:
                if self._offscreen(now) or (self.window and now is not None):
                    self.path.unlink(missing_ok=True)
            elif now != self.before:
                self.path.write_bytes(self.before)
        except OSError:
            pass  # a folder nothing can be written in: nothing was left there either


class SessionClock:
    """How many video frames at ``fps`` each frame a window draws stands for, so that its recording plays at the
    pace the window showed it (a window drawing 24 frames a second, recorded at 30 fps, played 1.25x fast when
    each drawn frame was one video frame): the frame drawn at wall time t covers the video frames up to t * fps
    since the first. 0 when no video frame has come due since the last drawn one: that frame is not recorded (nor
    read back). A stall longer than MAX_STALL seconds (a rebuild; an encoder slower than real time, whose waits
    would otherwise grow the next frame's copies without end) is recorded as MAX_STALL seconds."""

    MAX_STALL = 1.0  # s

    def __init__(self, fps: int):
        self.fps = fps
        self.cap = max(1, int(self.MAX_STALL * fps))  # the most video frames one drawn frame stands for
        self.t0: float | None = None
        self.frames = 0  # video frames covered so far

    def copies(self, now: float) -> int:
        if self.t0 is None:
            self.t0 = now
        due = int((now - self.t0) * self.fps + 1e-6) + 1  # (1e-6: 0.1 s at 30 fps is 3 frames, not 2.9999)
        n = max(0, due - self.frames)
        if n > self.cap:  # the clock moves on: the rest of the stall is not in the video
            self.t0 += (n - self.cap) / self.fps
            n = self.cap
        self.frames += n
        return n


def resized(frame: np.ndarray, shape) -> np.ndarray:
    """``frame`` (H, W, C) scaled to ``shape`` (H', W') by nearest neighbour (a recording of a resized window keeps
    its first size; each pixel taken from the nearest one, no filtering)."""
    h, w = frame.shape[:2]
    rows = np.minimum((np.arange(shape[0]) + 0.5) * h / shape[0], h - 1).astype(np.intp)
    cols = np.minimum((np.arange(shape[1]) + 0.5) * w / shape[1], w - 1).astype(np.intp)
    return np.ascontiguousarray(frame[rows][:, cols])


class VideoWriter:
    """Append frames to ``path`` (.mp4 or .gif); ``finish()`` renames the complete file into place.
    ``stream``: a .gif is written as the frames come (:class:`GifStream`: a recording of unknown length), not
    held until the end and optimised.

    A worker thread encodes while the caller goes on (x264 runs in imageio's ffmpeg process; the pipe write
    releases the GIL). At most ``QUEUE`` frames wait; ``append`` blocks beyond that. An encoder error is raised by
    the next ``append`` or by ``finish``; ``finish`` writes every frame appended before it, ``abort`` drops the
    queue and removes the temporary file."""

    QUEUE = 4

    def __init__(self, path: str | Path, fps: int, stream: bool = False):
        self.path = Path(path)
        if self.path.suffix.lower() not in VIDEO_SUFFIXES:
            raise ValueError(f"{self.path}: output must end in .mp4 or .gif")
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.tmp = self.path.with_name(f".{self.path.stem}.partial{self.path.suffix}")
        if self.path.suffix.lower() == ".gif":
            self.writer = GifStream(self.tmp, fps) if stream else GifFile(self.tmp, fps)
        else:
            # x264's veryfast preset: 30 % less encoder CPU than the default (medium) on can_crush, same error
            # against the source frames, a slightly smaller file (BENCHMARKS.md "Headless rendering")
            self.writer = imageio.get_writer(self.tmp, fps=fps, codec="libx264", quality=7, macro_block_size=2,
                                             pixelformat="yuv420p", ffmpeg_log_level="error",
                                             output_params=["-preset", "veryfast"])
        self.frames = 0  # appended
        self.shape = None  # (H, W) of the first frame: every frame is encoded at it (a resized window's too)
        self.encoded = 0  # handed to the encoder by the worker
        self.encode_ms = 0.0  # worker time spent in the encoder
        self._queue: queue.Queue = queue.Queue(self.QUEUE)
        self._error: BaseException | None = None
        self._skip = False  # set by abort: the worker drains the queue without encoding
        self._closed = False
        self._aborted = False
        self._worker = threading.Thread(target=self._work, name="crushfx-encode", daemon=True)
        self._worker.start()

    def _work(self) -> None:
        gif = isinstance(self.writer, GifFile | GifStream)
        while True:
            item = self._queue.get()
            if item is None:
                return
            if self._error is not None or self._skip:
                continue  # drain after a failure or an abort so a blocked put wakes up
            frame, copies = item
            try:
                t0 = time.perf_counter()
                if gif:  # one frame, its delay the copies' time
                    self.writer.append_data(frame, copies)
                else:
                    for _ in range(copies):
                        self.writer.append_data(frame)
                self.encode_ms += 1e3 * (time.perf_counter() - t0)
                self.encoded += copies
            except BaseException as exc:  # noqa: BLE001 - handed to the caller's thread
                self._error = exc

    def _raise(self) -> None:
        if self._error is not None:
            code = getattr(self._error, "errno", None) or errno.EIO  # a full disk breaks ffmpeg's pipe
            raise OSError(code, f"encoding failed: {self._error}", str(self.path)) from self._error

    def append(self, frame: np.ndarray, copies: int = 1) -> None:
        """Queue one (H, W, 3) uint8 frame (not to be modified afterwards), shown for ``copies`` video frames (a
        GIF keeps one frame with their time). After an encoder failure: abort and raise."""
        if self._error is not None:
            self.abort()
            self._raise()
        if self.shape is None:
            self.shape = frame.shape[:2]
        elif frame.shape[:2] != self.shape:  # the window was resized: the encoder takes one size (it failed)
            frame = resized(frame, self.shape)
        self._queue.put((frame, int(copies)))
        self.frames += int(copies)

    def _stop_worker(self) -> None:
        if not self._closed:
            self._closed = True
            self._queue.put(None)
            self._worker.join()

    def finish(self) -> Path | None:
        """Encode what is queued, close and rename into place; with no frame written, remove the temporary file
        and return None (also after abort). An encoder failure removes the temporary file and raises."""
        if self._aborted and self._error is None:
            return None
        try:
            self._stop_worker()
            self._raise()
        except BaseException:
            self.abort()
            raise
        try:
            self.writer.close()
            if self.frames == 0:
                return None
            os.replace(self.tmp, self.path)
            return self.path
        finally:
            self.tmp.unlink(missing_ok=True)

    def abort(self) -> None:
        """Stop encoding, close and remove the temporary file (idempotent)."""
        if self._aborted:
            return
        self._aborted = True
        try:
            if not self._closed:
                self._skip = True  # the worker drops what is left
                self._stop_worker()
            try:
                self.writer.close()
            except Exception:
                if self._error is None:  # after an encoder failure closing may fail too; that one is reported
                    raise
        finally:
            self.tmp.unlink(missing_ok=True)
