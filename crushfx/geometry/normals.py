"""Vertex normals, and seamless normals for display meshes with duplicated seam vertices."""

from __future__ import annotations

import numpy as np

_UP = np.array([0.0, 1.0, 0.0])


def vertex_normals(points: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """Area-weighted unit normals (N, 3) float64 of ``points`` (N, 3) float over ``triangles`` (T, 3) int.

    Each point sums the unnormalised cross products (twice the area times the unit normal) of its triangles,
    then normalises. A point with no adjacent area (isolated, or only degenerate triangles) gets (0, 1, 0).
    """
    p = np.asarray(points, dtype=np.float64)
    t = np.asarray(triangles, dtype=np.int64).reshape(-1, 3)
    n = len(p)
    face = np.cross(p[t[:, 1]] - p[t[:, 0]], p[t[:, 2]] - p[t[:, 0]])
    idx = t.ravel()
    acc = np.stack([np.bincount(idx, weights=np.repeat(face[:, k], 3), minlength=n) for k in range(3)], 1)
    length = np.linalg.norm(acc, axis=1)
    scale = np.abs(acc).max() if acc.size else 0.0
    ok = length > 1e-300 + 1e-14 * scale
    out = np.tile(_UP, (n, 1))
    out[ok] = acc[ok] / length[ok, None]
    return out


def seamless_normals(
    display_vertices_to_point: np.ndarray, points: np.ndarray, triangles_in_points: np.ndarray
) -> np.ndarray:
    """Normals (V, 3) float64 for display vertices, computed on welded points and gathered back.

    ``display_vertices_to_point`` (V,) int from ``weld``; ``points`` (N, 3); ``triangles_in_points`` (T, 3) int.
    Display vertices that share a point (UV seams, poles) get bit-identical normals, so no seam shows in the
    shading (the seed's fix for Unity's per-vertex normals).
    """
    return vertex_normals(points, triangles_in_points)[np.asarray(display_vertices_to_point, dtype=np.int64)]
