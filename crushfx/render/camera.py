"""Camera and lights for a GGUI scene, shared by the window and the recorder."""

import numpy as np
import taichi as ti

from crushfx.config import RenderConfig
from crushfx.render.input import screen_up


def make_camera(render: RenderConfig):
    cam = ti.ui.Camera()
    cam.position(*render.camera_position)
    cam.lookat(*render.camera_lookat)
    cam.up(*map(float, screen_up(render.camera_position, render.camera_lookat)))
    cam.fov(render.fov)
    return cam


def light_scene(scene, render: RenderConfig, position=None, lookat=None) -> None:
    """Ambient plus a key light above and behind the camera at ``position`` looking at ``lookat`` (default: the
    scene's camera; the window passes its own, so an orbited view stays lit from behind the viewer)."""
    pos = np.asarray(render.camera_position if position is None else position, float)
    look = np.asarray(render.camera_lookat if lookat is None else lookat, float)
    dist = float(np.linalg.norm(pos - look)) or 1.0
    key = pos + np.array([0.3, 1.0, 0.2]) * dist
    scene.ambient_light((0.35, 0.35, 0.38))
    scene.point_light(pos=tuple(key), color=(0.85, 0.85, 0.8))
