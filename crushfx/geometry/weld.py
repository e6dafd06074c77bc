"""Vertex welding: merge display vertices that share a position into simulation points.

Display meshes duplicate vertices at UV seams, hard edges and poles; a spring-mass body needs one particle per
position or the duplicates drift apart and the surface tears. Welding is transitive: vertices closer than
``tol`` are linked, and every connected group of links becomes one point.

Method (vectorised, exact for the stated rule): vertices are bucketed in a grid of cells of side ``h >= tol``.
Any two vertices closer than ``tol`` lie in the same cell or in face/edge/corner-adjacent cells, so each vertex
is compared with every vertex of its own cell and of the 13 "forward" neighbour cells (the other 13 are covered
by symmetry). This handles vertices that straddle a cell boundary, which a plain ``quantise + np.unique`` would
miss. Linked pairs are merged by min-label propagation with pointer jumping.
"""

from __future__ import annotations

import numpy as np

from crushfx.errors import MeshError
from crushfx.geometry.topology import components

_MIN_ABS_TOL = 1e-12  # metres; the default tolerance never falls below this
_MAX_CELLS_PER_AXIS = 1_000_000  # keeps the int64 cell key (cells per axis ^ 3) far from overflow

# The 13 neighbour offsets with (dx, dy, dz) lexicographically positive: together with the own cell, every
# unordered pair of adjacent cells is visited exactly once.
_FORWARD = np.array(
    [(dx, dy, dz) for dx in (-1, 0, 1) for dy in (-1, 0, 1) for dz in (-1, 0, 1) if (dx, dy, dz) > (0, 0, 0)],
    dtype=np.int64,
)


def _expand(starts: np.ndarray, counts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """For ranges ``[starts[k], starts[k] + counts[k])`` return (owner k, member index), both (sum counts,) int64."""
    owner = np.repeat(np.arange(len(starts), dtype=np.int64), counts)
    first = np.cumsum(counts) - counts
    member = np.repeat(starts, counts) + (np.arange(len(owner), dtype=np.int64) - np.repeat(first, counts))
    return owner, member


def default_tolerance(vertices: np.ndarray) -> float:
    """Default weld distance (m): 1e-6 of the bounding-box diagonal, at least 1e-12 m."""
    if len(vertices) == 0:
        return _MIN_ABS_TOL
    diag = float(np.linalg.norm(vertices.max(axis=0) - vertices.min(axis=0)))
    return max(1e-6 * diag, _MIN_ABS_TOL)


def weld(vertices: np.ndarray, tol: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Merge vertices closer than ``tol`` (m; default ``default_tolerance``), transitively.

    ``vertices``: (V, 3) float. Returns ``points`` (N, 3) float64 and ``vertex_to_point`` (V,) int64. Points are
    numbered in order of first occurrence and take the position of their first vertex, so the result is
    deterministic and exact duplicates keep their coordinates bit for bit.
    """
    v = np.asarray(vertices, dtype=np.float64)
    if v.ndim != 2 or v.shape[1] != 3:
        raise MeshError(f"weld: vertices must have shape (V, 3), got {v.shape}")
    if not np.all(np.isfinite(v)):
        raise MeshError("weld: vertices contain non-finite coordinates")
    n = len(v)
    if n == 0:
        return v.copy(), np.zeros(0, dtype=np.int64)
    if tol is None:
        tol = default_tolerance(v)
    tol = float(tol)
    if not np.isfinite(tol) or tol < 0.0:
        raise MeshError(f"weld: tol must be a finite number >= 0, got {tol!r}")

    lo = v.min(axis=0)
    span = float((v.max(axis=0) - lo).max())
    h = max(tol, span / _MAX_CELLS_PER_AXIS, _MIN_ABS_TOL)
    cell = np.floor((v - lo) / h).astype(np.int64) + 1  # +1 so that neighbour offsets stay >= 0
    dims = cell.max(axis=0) + 2
    key = (cell[:, 0] * dims[1] + cell[:, 1]) * dims[2] + cell[:, 2]

    order = np.argsort(key, kind="stable")
    skey = key[order]
    ukeys, ustart, ucount = np.unique(skey, return_index=True, return_counts=True)

    pa, pb = [], []
    # Own cell: each vertex against the vertices after it in the same cell.
    cell_id = np.searchsorted(ukeys, skey)
    after = ustart[cell_id] + ucount[cell_id] - np.arange(n) - 1
    owner, member = _expand(np.arange(n, dtype=np.int64) + 1, after)
    pa.append(owner)
    pb.append(member)
    # Forward neighbour cells.
    for d in _FORWARD:
        nkey = skey + (d[0] * dims[1] + d[1]) * dims[2] + d[2]
        idx = np.clip(np.searchsorted(ukeys, nkey), 0, len(ukeys) - 1)
        hit = ukeys[idx] == nkey
        src = np.nonzero(hit)[0]
        owner, member = _expand(ustart[idx[src]], ucount[idx[src]])
        pa.append(src[owner])
        pb.append(member)
    a = order[np.concatenate(pa)]
    b = order[np.concatenate(pb)]
    diff = v[a] - v[b]
    d2 = np.einsum("ij,ij->i", diff, diff)
    close = d2 < tol * tol if tol > 0.0 else d2 == 0.0
    label = components(n, a[close], b[close])

    roots = np.unique(label)  # ascending smallest member index == first-occurrence order
    vertex_to_point = np.searchsorted(roots, label).astype(np.int64)
    return v[roots].copy(), vertex_to_point


def weld_triangles(triangles: np.ndarray, vertex_to_point: np.ndarray) -> np.ndarray:
    """Re-index ``triangles`` (T, 3) int of display vertices into points: returns (T, 3) int64.

    Triangles that collapse (two corners welded together) are kept; ``topology.drop_degenerate`` removes them.
    """
    t = np.asarray(triangles, dtype=np.int64)
    return np.asarray(vertex_to_point, dtype=np.int64)[t]
