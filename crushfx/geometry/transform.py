"""Placing meshes in a scene: rotation by XYZ Euler angles, uniform scale, translation."""

from __future__ import annotations

import numpy as np

from crushfx.errors import MeshError


def rotation_matrix(rotation_deg) -> np.ndarray:
    """Rotation (3, 3) float64 for Euler angles (rx, ry, rz) in degrees, applied about x, then y, then z
    (fixed axes): ``R = Rz @ Ry @ Rx``."""
    r = np.asarray(rotation_deg, dtype=np.float64).reshape(3)
    if not np.all(np.isfinite(r)):
        raise MeshError(f"rotation_deg must be three finite angles in degrees, got {rotation_deg!r}")
    cx, cy, cz = np.cos(np.radians(r))
    sx, sy, sz = np.sin(np.radians(r))
    rx = np.array([[1, 0, 0], [0, cx, -sx], [0, sx, cx]])
    ry = np.array([[cy, 0, sy], [0, 1, 0], [-sy, 0, cy]])
    rz = np.array([[cz, -sz, 0], [sz, cz, 0], [0, 0, 1]])
    return rz @ ry @ rx


def _vec3(value, name: str) -> np.ndarray:
    v = np.asarray(value, dtype=np.float64)
    if v.shape != (3,) or not np.all(np.isfinite(v)):
        raise MeshError(f"{name} must be three finite numbers, got {value!r}")
    return v


def _bbox_centre(v: np.ndarray) -> np.ndarray:
    return 0.5 * (v.min(axis=0) + v.max(axis=0))


def fit(vertices: np.ndarray, size: float, position, rotation_deg=(0.0, 0.0, 0.0), used=None) -> np.ndarray:
    """Rotate ``vertices`` (V, 3) about their bounding-box centre, scale uniformly so the largest extent of the
    rotated bounding box is ``size`` (m), and move that box's centre to ``position`` (3,) m. ``used``: the indices
    of the vertices the box is taken over (a mesh's triangle corners: its unused points, free particles, move with
    it but do not size it; they made a unit cube 0.033 m for two points 5 m away); None: all of them.

    Returns (V, 3) float64. Used for loaded meshes, whose units and origin are arbitrary.
    """
    v = np.asarray(vertices, dtype=np.float64)
    if v.ndim != 2 or v.shape[1] != 3 or len(v) == 0:
        raise MeshError(f"fit: vertices must have shape (V, 3) with V > 0, got {v.shape}")
    if not np.isfinite(size) or size <= 0:
        raise MeshError(f"fit: size must be a finite number > 0 m, got {size!r}")
    pos = _vec3(position, "fit: position")
    some = used is not None and len(used) > 0
    box = v[np.asarray(used)] if some else v
    rotated = (v - _bbox_centre(box)) @ rotation_matrix(rotation_deg).T
    inside = rotated[np.asarray(used)] if some else rotated  # the box's points, rotated
    extent = float((inside.max(axis=0) - inside.min(axis=0)).max())
    if extent <= 0.0:
        raise MeshError("fit: the mesh has zero extent (all its triangles' corners coincide), cannot scale it to a "
                        "size")
    return (rotated - _bbox_centre(inside)) * (float(size) / extent) + pos


def place(vertices: np.ndarray, scale=1.0, position=(0.0, 0.0, 0.0), rotation_deg=(0.0, 0.0, 0.0)) -> np.ndarray:
    """Rotate ``vertices`` (V, 3) about the origin, multiply by ``scale`` (scalar or (3,)), then translate by
    ``position`` (3,) m. No recentering: for procedural meshes already built around their origin.

    Returns (V, 3) float64.
    """
    v = np.asarray(vertices, dtype=np.float64)
    s = np.asarray(scale, dtype=np.float64)
    if s.shape not in ((), (3,)) or not np.all(np.isfinite(s)) or np.any(s == 0):
        raise MeshError(f"place: scale must be a non-zero finite number or three of them, got {scale!r}")
    return (v @ rotation_matrix(rotation_deg).T) * s + _vec3(position, "place: position")
