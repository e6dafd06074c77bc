"""Headless rendering: an offscreen GGUI window whose frames go to an mp4 or gif through imageio.

Frames are written to a hidden temporary name beside the output and renamed into place when the file is
complete, so a crash never leaves a truncated file under the final name.
"""

import os
from pathlib import Path

import imageio.v2 as imageio
import numpy as np
import taichi as ti

from crushfx.config import RenderConfig
from crushfx.render.camera import light_scene, make_camera
from crushfx.render.view import SceneView

VIDEO_SUFFIXES = (".mp4", ".gif")


def frame_from_window(window) -> np.ndarray:
    """The window's colour buffer as an (H, W, 3) uint8 image, top row first."""
    img = window.get_image_buffer_as_numpy()  # (W, H, 4) float, origin bottom-left
    rgb = np.clip(img[:, :, :3], 0.0, 1.0).transpose(1, 0, 2)[::-1]
    return (rgb * 255.0 + 0.5).astype(np.uint8)


def _coverage(image: np.ndarray, background) -> int:
    """Number of pixels that differ from the background colour by more than a few levels."""
    bg = np.asarray(background, float) * 255.0
    return int((np.abs(image.astype(np.int16) - bg.astype(np.int16)).max(axis=2) > 8).sum())


class Offscreen:
    """An invisible GGUI window drawing one simulation's scene."""

    def __init__(self, sim, render: RenderConfig):
        self.render = render
        self.window = ti.ui.Window("CrushFX", (render.width, render.height), show_window=False, vsync=False)
        self.canvas = self.window.get_canvas()
        self.scene = self.window.get_scene()
        self.camera = make_camera(render)
        self.view = SceneView(sim, render)
        self._last_cover = 0  # coverage of the previous frame, pixels

    # GGUI 1.7 offscreen on lavapipe now and then (a few frames in a hundred, measured) returns a frame in which the
    # body's mesh is missing while the walls are drawn, sometimes for two draws running. A frame whose coverage
    # (pixels off the background) falls below 90 % of the previous frame's is drawn again, up to MAX_DRAWS times,
    # keeping the draw that covers most; a body that really shrinks that fast only costs the extra draws.
    MAX_DRAWS = 6

    def frame(self) -> np.ndarray:
        """The current state drawn as an (H, W, 3) uint8 image."""
        self.view.update()
        image = self._draw()
        cover = _coverage(image, self.render.background)
        for _ in range(self.MAX_DRAWS - 1):
            if cover >= 0.9 * self._last_cover:
                break
            again = self._draw()
            again_cover = _coverage(again, self.render.background)
            if again_cover > cover:
                image, cover = again, again_cover
        self._last_cover = cover
        return image

    def _draw(self) -> np.ndarray:
        self.canvas.set_background_color(tuple(self.render.background))
        self.scene.set_camera(self.camera)
        light_scene(self.scene, self.render)
        self.view.draw(self.scene)
        self.canvas.scene(self.scene)
        return frame_from_window(self.window)

    def close(self) -> None:
        self.view.destroy()
        self.window.destroy()


class VideoWriter:
    """Append frames to ``path`` (.mp4 or .gif); ``finish()`` renames the complete file into place."""

    def __init__(self, path: str | Path, fps: int):
        self.path = Path(path)
        if self.path.suffix.lower() not in VIDEO_SUFFIXES:
            raise ValueError(f"{self.path}: output must end in .mp4 or .gif")
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.tmp = self.path.with_name(f".{self.path.stem}.partial{self.path.suffix}")
        if self.path.suffix.lower() == ".gif":
            self.writer = imageio.get_writer(self.tmp, mode="I", duration=1000.0 / fps, loop=0)
        else:
            self.writer = imageio.get_writer(self.tmp, fps=fps, codec="libx264", quality=7, macro_block_size=2,
                                             pixelformat="yuv420p", ffmpeg_log_level="error")
        self.frames = 0

    def append(self, frame: np.ndarray) -> None:
        self.writer.append_data(frame)
        self.frames += 1

    def finish(self) -> Path | None:
        """Close and rename into place; with no frame written, remove the temporary file and return None."""
        self.writer.close()
        if self.frames == 0:
            self.tmp.unlink(missing_ok=True)
            return None
        os.replace(self.tmp, self.path)
        return self.path

    def abort(self) -> None:
        try:
            self.writer.close()
        finally:
            self.tmp.unlink(missing_ok=True)
