"""Input handling as pure functions (numpy, no window): keys -> push acceleration, orbit / zoom / move camera
math, the pick ray through a mouse position, and the particle nearest to a ray.

Conventions match GGUI (checked against ``ti.ui.Camera``'s own view and projection matrices in the tests):
a cursor position is ``(u, v)`` in ``[0, 1]^2`` with the origin at the bottom-left corner of the window; the
camera's ``fov`` is the vertical field of view in degrees; ``up`` is the world's up (the ground plane is
normal to it). Positions are metres, accelerations m/s^2.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass, field

import numpy as np

UP = np.array([0.0, 1.0, 0.0])

# Push keys: (key, which camera axis, sign). W/S forward/back, D/A right/left, E/Q up/down.
PUSH_KEYS = (("w", "forward", 1.0), ("s", "forward", -1.0), ("d", "right", 1.0), ("a", "right", -1.0),
             ("e", "up", 1.0), ("q", "up", -1.0))
MIN_PITCH_COS = 0.02  # orbit stops this close (cosine) to looking straight up or down


def _unit(v: np.ndarray) -> np.ndarray:
    n = float(np.linalg.norm(v))
    if n < 1e-12:
        raise ValueError("zero-length vector")
    return v / n


def ground_axes(position, lookat, up=UP) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The camera's forward and right directions projected on the ground plane (normal to ``up``), and ``up``:
    three (3,) unit vectors, right = forward x up. When the camera looks straight down or up, the screen's up
    direction is undefined, so forward falls back to the one whose right is +x."""
    up = _unit(np.asarray(up, float))
    view = np.asarray(lookat, float) - np.asarray(position, float)
    flat = view - np.dot(view, up) * up
    if np.linalg.norm(flat) < 1e-9 * max(np.linalg.norm(view), 1e-30):
        flat = np.cross(up, [1.0, 0.0, 0.0]) if abs(up[0]) < 0.9 else np.cross(up, [0.0, 0.0, 1.0])
    forward = _unit(flat)
    right = _unit(np.cross(forward, up))
    return forward, right, up


def screen_up(position, lookat, up=UP) -> np.ndarray:
    """The camera's up vector (3,): ``up`` (the world's), or, when the camera looks straight along it (a top-down
    view), ground_axes' forward, so that W still pushes toward the top of the screen. (GGUI given an up vector
    along the view drew nothing: a blank frame.)"""
    up = _unit(np.asarray(up, float))
    view = _unit(np.asarray(lookat, float) - np.asarray(position, float))
    return ground_axes(position, lookat, up)[0] if abs(float(np.dot(view, up))) > 1.0 - 1e-9 else up


def push_direction(keys: Iterable[str], position, lookat, up=UP) -> np.ndarray:
    """Sum of the axes of the held push keys (W A S D Q E), (3,): opposite keys cancel; not normalised."""
    forward, right, upv = ground_axes(position, lookat, up)
    axes = {"forward": forward, "right": right, "up": upv}
    held = {k.lower() for k in keys}
    d = np.zeros(3)
    for key, axis, sign in PUSH_KEYS:
        if key in held:
            d += sign * axes[axis]
    return d


def push_acceleration(keys: Iterable[str], position, lookat, magnitude: float, up=UP) -> np.ndarray:
    """The push acceleration (3,) m/s^2 for the held keys: ``magnitude`` along the (normalised) sum of their
    directions, so W+D pushes diagonally as hard as W alone; zero when no key or only cancelling keys are held."""
    d = push_direction(keys, position, lookat, up)
    n = float(np.linalg.norm(d))
    return np.zeros(3) if n < 1e-9 else float(magnitude) * d / n


def orbit(position, lookat, yaw: float, pitch: float, up=UP) -> np.ndarray:
    """Rotate the camera ``position`` about ``lookat``: ``yaw`` radians about ``up``, then ``pitch`` radians about
    the camera's right axis (positive raises the camera). The distance to ``lookat`` is unchanged; the pitch is
    clamped so the camera never passes over the pole. Returns the new position (3,)."""
    up = _unit(np.asarray(up, float))
    look = np.asarray(lookat, float)
    offset = np.asarray(position, float) - look
    offset = _rotate(offset, up, yaw)
    r = float(np.linalg.norm(offset))
    elevation = math.asin(float(np.clip(np.dot(offset, up) / r, -1.0, 1.0)))
    limit = math.acos(MIN_PITCH_COS)
    new_elevation = float(np.clip(elevation + pitch, -limit, limit))
    horizontal = offset - np.dot(offset, up) * up
    if np.linalg.norm(horizontal) < 1e-12 * r:
        horizontal = np.cross(up, [1.0, 0.0, 0.0]) if abs(up[0]) < 0.9 else np.cross(up, [0.0, 0.0, 1.0])
    h = _unit(horizontal)
    return look + r * (math.cos(new_elevation) * h + math.sin(new_elevation) * up)


def _rotate(v: np.ndarray, axis: np.ndarray, angle: float) -> np.ndarray:
    """Rodrigues' rotation of v about the unit ``axis`` by ``angle`` radians."""
    c, s = math.cos(angle), math.sin(angle)
    return v * c + np.cross(axis, v) * s + axis * np.dot(axis, v) * (1.0 - c)


def zoom(position, lookat, factor: float, min_distance: float = 1e-3) -> np.ndarray:
    """Move the camera along its view line so its distance to ``lookat`` is multiplied by ``factor`` (> 0), never
    closer than ``min_distance`` m. Returns the new position (3,)."""
    if factor <= 0:
        raise ValueError(f"zoom factor must be > 0, got {factor}")
    look = np.asarray(lookat, float)
    offset = np.asarray(position, float) - look
    r = float(np.linalg.norm(offset))
    return look + offset / r * max(r * factor, min_distance)


def move(position, lookat, forward: float, right: float, up=UP) -> tuple[np.ndarray, np.ndarray]:
    """Translate camera and ``lookat`` together by ``forward`` / ``right`` metres along the ground axes (the arrow
    keys). Returns (position, lookat)."""
    f, r, _ = ground_axes(position, lookat, up)
    delta = forward * f + right * r
    return np.asarray(position, float) + delta, np.asarray(lookat, float) + delta


def pick_ray(cursor, size, position, lookat, up=UP, fov: float = 45.0) -> tuple[np.ndarray, np.ndarray]:
    """The ray under the mouse: ``cursor`` (u, v) in [0, 1]^2, origin bottom-left; ``size`` (width, height) px;
    ``fov`` vertical, degrees. Returns (origin (3,) = the camera position, unit direction (3,)).

    Perspective pinhole: the normalised device point (2u - 1, 2v - 1) lies on the image plane at distance 1
    along the view direction, with half-height tan(fov / 2) and half-width aspect * tan(fov / 2)."""
    width, height = size
    eye = np.asarray(position, float)
    f = _unit(np.asarray(lookat, float) - eye)
    r = _unit(np.cross(f, screen_up(position, lookat, up)))
    u = np.cross(r, f)
    half_h = math.tan(math.radians(fov) / 2.0)
    half_w = half_h * float(width) / float(height)
    nx, ny = 2.0 * float(cursor[0]) - 1.0, 2.0 * float(cursor[1]) - 1.0
    return eye, _unit(f + nx * half_w * r + ny * half_h * u)


def ray_distances(points, origin, direction) -> tuple[np.ndarray, np.ndarray]:
    """For points (N, 3): depth t along the unit ray (N,) and perpendicular distance to the ray (N,), m."""
    rel = np.asarray(points, float) - np.asarray(origin, float)
    t = rel @ np.asarray(direction, float)
    perp = np.linalg.norm(rel - t[:, None] * direction, axis=1)
    return t, perp


def nearest_on_ray(points, origin, direction, radius: float, layer: float | None = None) -> int:
    """The particle a click on this ray picks: among points (N, 3) in front of the camera within ``radius`` m of
    the ray, keep the front layer (depth within ``layer`` m of the nearest one, default 2 radius, so a click never
    picks the far side of the body) and return the index closest to the ray there; -1 when none is near."""
    t, perp = ray_distances(points, origin, direction)
    near = (t > 0) & (perp <= radius)
    if not near.any():
        return -1
    front = near & (t <= t[near].min() + (2.0 * radius if layer is None else layer))
    candidates = np.nonzero(front)[0]
    return int(candidates[np.argmin(perp[candidates])])


def point_on_ray(origin, direction, depth: float) -> np.ndarray:
    """origin + depth * direction (3,): where a dragged particle is pulled (the picked depth is kept)."""
    return np.asarray(origin, float) + float(depth) * np.asarray(direction, float)


@dataclass
class OrbitCamera:
    """The window's camera: position and lookat (3,) m, world up, vertical fov in degrees."""

    position: np.ndarray
    lookat: np.ndarray
    fov: float = 45.0
    up: np.ndarray = field(default_factory=lambda: UP.copy())

    @classmethod
    def from_render(cls, render) -> OrbitCamera:
        return cls(np.asarray(render.camera_position, float), np.asarray(render.camera_lookat, float),
                   float(render.fov))

    @property
    def distance(self) -> float:
        return float(np.linalg.norm(self.position - self.lookat))

    def orbit(self, yaw: float, pitch: float) -> None:
        self.position = orbit(self.position, self.lookat, yaw, pitch, self.up)

    def zoom(self, factor: float) -> None:
        self.position = zoom(self.position, self.lookat, factor)

    def move(self, forward: float, right: float) -> None:
        self.position, self.lookat = move(self.position, self.lookat, forward, right, self.up)

    def translate(self, delta) -> None:
        """Move camera and lookat together by ``delta`` (3,) m (F: following the body)."""
        self.position, self.lookat = self.position + delta, self.lookat + delta

    def ray(self, cursor, size) -> tuple[np.ndarray, np.ndarray]:
        return pick_ray(cursor, size, self.position, self.lookat, self.up, self.fov)

    def apply(self, cam) -> None:
        """Copy onto a ``ti.ui.Camera``."""
        cam.position(*map(float, self.position))
        cam.lookat(*map(float, self.lookat))
        cam.up(*map(float, screen_up(self.position, self.lookat, self.up)))
        cam.fov(self.fov)


def follow(camera: OrbitCamera, com, last, hold: bool, limit: float) -> np.ndarray:
    """F, once a frame: translate ``camera`` (position and lookat) by the body's centre of mass ``com`` less the
    ``last`` one followed, so the body stays where it is in the view (a translation: the view's direction, and so
    W A S D's axes, do not change; all three axes, so a bouncing ball bounces the view). Not while ``hold`` (a
    particle is dragged: its target is on a camera ray, and a camera following the body would carry the target
    along, the body chasing it), nor by a move that is not finite or longer than ``limit`` m (a diverged state).
    Returns the centre to follow from next frame (``last`` while ``com`` is not finite)."""
    com = np.asarray(com, float)
    delta = com - last
    if not hold and np.isfinite(delta).all() and np.linalg.norm(delta) <= limit:
        camera.translate(delta)
    return com if np.isfinite(com).all() else last


def on_panel(rect, cursor, shape=None, first_shape=None) -> bool:
    """Whether a cursor (u, v) in [0, 1]^2, origin bottom-left, lies on a GGUI sub-window of ``rect`` (x, y, w, h:
    fractions of the window, y from the top). GGUI sizes a sub-window once, in pixels of the window's first size
    ``first_shape`` (width, height), and keeps them when the window is resized to ``shape``: the fractions are
    taken of the first size (after a resize to 640 px the panel of 0.32 x 960 px covered 0.48 of the window, and
    clicks on its right part picked particles behind it)."""
    x, y, w, h = rect
    sx = first_shape[0] / shape[0] if shape is not None and first_shape is not None else 1.0
    sy = first_shape[1] / shape[1] if shape is not None and first_shape is not None else 1.0
    u, v = float(cursor[0]), 1.0 - float(cursor[1])
    return x * sx <= u <= (x + w) * sx and y * sy <= v <= (y + h) * sy
