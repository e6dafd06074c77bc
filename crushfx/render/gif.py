"""GIF files with honest timing: :class:`GifFile` (held, optimised at the end: headless runs and the gallery) and
:class:`GifStream` (written as the frames come: the window's ``--record``), both timed by :class:`GifClock`.

A GIF's frame delay is a whole number of centiseconds. Pillow truncates a duration in ms to it, so a 30 fps video
(33.3 ms) got 3 cs frames and played 10 % fast, and a 60 fps one 1 cs frames, which browsers show for 10 cs
(6x slow). GifClock rounds each frame's start instead, so every frame starts within half a centisecond of its
video time, and drops a frame that would start under MIN_DELAY cs after the one before. A held file (GifFile) lasts
the video's time to the centisecond; a streamed one (GifStream), whose frames are on disk before the video ends,
may last 1 cs longer (a last frame that came under 2 cs before the end is shown for 2).
"""

from pathlib import Path

import numpy as np
from PIL import GifImagePlugin, Image

MIN_DELAY = 2  # cs: browsers show a 0 or 1 cs frame for 10 cs


class GifClock:
    """Frame delays (cs) for frames at ``fps``, each standing for ``copies`` video frames (a window recording
    repeats a frame it drew late). ``add`` a frame: (keep it, the delay of the kept frame before it or None);
    ``last()``: the delay of the last kept frame, once the video has ended."""

    def __init__(self, fps: int):
        self.fps = int(fps)
        self.video_frames = 0
        self.start: int | None = None  # cs at which the last kept frame starts

    def _cs(self) -> int:
        return (200 * self.video_frames + self.fps) // (2 * self.fps)  # round(100 * frames / fps), exactly

    def add(self, copies: int = 1) -> tuple[bool, int | None]:
        now = self._cs()
        self.video_frames += copies
        if self.start is None:
            self.start = now
            return True, None
        if now - self.start < MIN_DELAY:  # too soon after the kept one: dropped, its time goes to that one
            return False, None
        delay, self.start = now - self.start, now
        return True, delay

    def last(self) -> int:
        """The last kept frame's delay to the video's end, cs; under MIN_DELAY when the video ends that soon
        after it starts (the writers fold it into the frame before, or show it for MIN_DELAY)."""
        return self._cs() - (self.start or 0)


class GifFile:
    """A .gif held until ``close()`` and then written by Pillow with each frame's delay (what imageio's writer
    does, with its pixels: Pillow crops each frame to what changed since the one before)."""

    def __init__(self, path: Path, fps: int):
        self.path, self.clock = Path(path), GifClock(fps)
        self.images: list = []
        self.delays: list[int] = []  # ms, whole centiseconds

    def append_data(self, frame: np.ndarray, copies: int = 1) -> None:
        keep, delay = self.clock.add(copies)
        if keep:
            if delay is not None:
                self.delays.append(10 * delay)
            self.images.append(Image.fromarray(np.ascontiguousarray(frame)))

    def close(self) -> None:
        if not self.images:
            return
        last = self.clock.last()
        if last < MIN_DELAY and len(self.images) > 1:  # too short to show: its time goes to the frame before
            self.images.pop()
            self.delays[-1] += 10 * last
        else:
            self.delays.append(10 * max(MIN_DELAY, last))
        first, *rest = self.images
        self.images = []
        first.save(self.path, format="GIF", save_all=bool(rest), append_images=rest,
                   duration=self.delays if rest else self.delays[0], loop=0)  # a list for several frames only


class GifStream:
    """A .gif written frame by frame (a held GIF keeps 1.6 MB per frame at 960x540: a window recording of a few
    minutes would fill the memory). A frame reaches the file when the next kept one arrives (its delay is known
    then); the last at ``close()``. Each frame gets its own adaptive palette (a local colour table), as Pillow's
    writer gives it, and the same pixels; the file is 2-3x larger, as no frame is cropped to what changed since
    the last one (BENCHMARKS.md "Interactive window")."""

    def __init__(self, path: Path, fps: int):
        self.file = open(path, "wb")  # noqa: SIM115 - closed in close()
        self.clock = GifClock(fps)
        self.pending: np.ndarray | None = None
        self.frames = 0  # written

    def append_data(self, frame: np.ndarray, copies: int = 1) -> None:
        keep, delay = self.clock.add(copies)
        if not keep:
            return
        if self.pending is not None:
            self._write(self.pending, delay)
        self.pending = frame

    def _write(self, frame: np.ndarray, delay: int) -> None:
        im = Image.fromarray(np.ascontiguousarray(frame)).convert("P", palette=Image.Palette.ADAPTIVE)
        if self.frames == 0:  # the logical screen, a global palette and the NETSCAPE loop block
            self.file.write(b"".join(GifImagePlugin.getheader(im, None, {"loop": 0})[0]))
        self.file.write(b"".join(GifImagePlugin.getdata(im, duration=10 * delay, include_color_table=True)))
        self.file.flush()  # on disk frame by frame, whatever the frame's size
        self.frames += 1

    def close(self) -> None:
        if self.file.closed:
            return
        try:
            if self.pending is not None:  # the frame before is written: a last frame too short is shown 2 cs
                self._write(self.pending, max(MIN_DELAY, self.clock.last()))
                self.pending = None
            self.file.write(b";")  # the trailer
        finally:
            self.file.close()
