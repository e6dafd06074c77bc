"""Catmull-Clark subdivision of welded triangle/quad meshes, vectorised with bincount.

One iteration (Catmull & Clark 1978), with P the old points:
  face point   F_f = mean of the face's corners;
  edge point   interior edge: mean of (its two endpoints' midpoint, mean of its adjacent face points);
               boundary edge (one face): the edge midpoint;
  vertex point interior: (F + 2 R + (n - 3) P) / n, F = mean adjacent face point, R = mean adjacent edge
               midpoint, n = number of adjacent edges;
               boundary (exactly two boundary edges): 3/4 P + 1/8 (sum of the two boundary neighbours), so open
               borders stay on their curve and a flat sheet stays flat; other non-manifold points stay put.
Each corner of each face becomes one quad (vertex point, next edge point, face point, previous edge point),
keeping the face's winding.
"""

from __future__ import annotations

import numpy as np

from crushfx.errors import MeshError
from crushfx.geometry.topology import unique_edges


def _flatten_faces(faces) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, int]:
    """Corners of all faces: vertex (C,), face id (C,), next-corner vertex (C,), previous-corner index (C,),
    all int64; and the face count."""
    blocks = faces if isinstance(faces, (list, tuple)) else [faces]
    verts, fids, nexts, prevs = [], [], [], []
    n_faces = n_corners = 0
    for block in blocks:
        b = np.asarray(block, dtype=np.int64)
        if b.size == 0:
            continue
        if b.ndim != 2 or b.shape[1] not in (3, 4):
            raise MeshError(f"catmull_clark: faces must be (F, 3) triangles or (F, 4) quads, got {b.shape}")
        k = b.shape[1]
        verts.append(b.ravel())
        nexts.append(np.roll(b, -1, axis=1).ravel())
        fids.append(np.repeat(np.arange(n_faces, n_faces + len(b), dtype=np.int64), k))
        prevs.append(np.roll(n_corners + np.arange(b.size, dtype=np.int64).reshape(-1, k), 1, axis=1).ravel())
        n_faces += len(b)
        n_corners += b.size
    if n_faces == 0:
        raise MeshError("catmull_clark: no faces to subdivide")
    return np.concatenate(verts), np.concatenate(fids), np.concatenate(nexts), np.concatenate(prevs), n_faces


def _sum_rows(index: np.ndarray, values: np.ndarray, n: int) -> np.ndarray:
    """Scatter-add (M, 3) ``values`` into (n, 3) rows by ``index`` (M,) int."""
    return np.stack([np.bincount(index, weights=values[:, k], minlength=n) for k in range(3)], 1)


def _one_iteration(points: np.ndarray, faces) -> tuple[np.ndarray, np.ndarray]:
    p = points
    n = len(p)
    v, fid, vnext, prev_corner, n_faces = _flatten_faces(faces)
    if v.min() < 0 or v.max() >= n:
        raise MeshError(f"catmull_clark: face indices must lie in [0, {n}), got {v.min()}..{v.max()}")

    # Face points.
    corners_per_face = np.bincount(fid, minlength=n_faces).astype(np.float64)
    face_pt = _sum_rows(fid, p[v], n_faces) / corners_per_face[:, None]

    # Edges: one per unordered corner pair; edge_of_corner is the edge from corner c to the next corner.
    lo, hi = np.minimum(v, vnext), np.maximum(v, vnext)
    keys, edge_of_corner, edge_faces = np.unique(lo * n + hi, return_inverse=True, return_counts=True)
    edge_of_corner = edge_of_corner.ravel()
    e0, e1 = keys // n, keys % n
    n_edges = len(keys)
    mid = 0.5 * (p[e0] + p[e1])
    boundary = edge_faces == 1
    face_sum = _sum_rows(edge_of_corner, face_pt[fid], n_edges)
    edge_pt = np.where(boundary[:, None], mid, 0.5 * mid + 0.5 * face_sum / np.maximum(edge_faces, 1)[:, None])

    # Vertex points, interior rule.
    ends = np.concatenate([e0, e1])
    valence = np.bincount(ends, minlength=n).astype(np.float64)
    r_avg = _sum_rows(ends, np.concatenate([mid, mid]), n) / np.maximum(valence, 1)[:, None]
    faces_at = np.bincount(v, minlength=n).astype(np.float64)
    f_avg = _sum_rows(v, face_pt[fid], n) / np.maximum(faces_at, 1)[:, None]
    safe_n = np.maximum(valence, 1)[:, None]
    vert_pt = (f_avg + 2.0 * r_avg + (valence[:, None] - 3.0) * p) / safe_n
    vert_pt[valence == 0] = p[valence == 0]

    # Boundary rule.
    b0, b1 = e0[boundary], e1[boundary]
    bends = np.concatenate([b0, b1])
    n_bnd = np.bincount(bends, minlength=n)
    nbr_sum = _sum_rows(bends, p[np.concatenate([b1, b0])], n)
    on_curve = n_bnd == 2
    vert_pt[on_curve] = 0.75 * p[on_curve] + 0.125 * nbr_sum[on_curve]
    corner = n_bnd > 2
    vert_pt[corner] = p[corner]

    # New quads: [vertex points | edge points | face points].
    e_prev = edge_of_corner[prev_corner]
    quads = np.stack([v, n + edge_of_corner, n + n_edges + fid, n + e_prev], 1).astype(np.int64)
    return np.concatenate([vert_pt, edge_pt, face_pt]), quads


def catmull_clark(points: np.ndarray, faces, iterations: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """Subdivide a welded mesh ``iterations`` times.

    ``points`` (N, 3) float (m); ``faces`` (F, 3) triangles, (F, 4) quads, or a list of such arrays, int,
    consistently wound. Each iteration turns every k-gon into k quads, so after one iteration a triangle mesh
    has 3F faces and a quad mesh 4F. Returns points (N', 3) float64 and quads (Q, 4) int64; the first N points
    are the moved original points.
    """
    if int(iterations) != iterations or iterations < 0:
        raise MeshError(f"catmull_clark: iterations must be an integer >= 0, got {iterations!r}")
    p = np.asarray(points, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3:
        raise MeshError(f"catmull_clark: points must have shape (N, 3), got {p.shape}")
    if iterations == 0:
        blocks = faces if isinstance(faces, (list, tuple)) else [faces]
        if any(np.asarray(b).shape[-1] != 4 for b in blocks if np.asarray(b).size):
            raise MeshError("catmull_clark: iterations=0 returns quads, so the faces must already be quads")
        return p.copy(), np.concatenate([np.asarray(b, dtype=np.int64).reshape(-1, 4) for b in blocks])
    out = faces
    for _ in range(int(iterations)):
        p, out = _one_iteration(p, out)
    return p, out


def catmull_clark_vertices(n_points: int, triangles, iterations: int) -> int:
    """The points :func:`catmull_clark` makes of ``n_points`` points and ``triangles`` (T, 3) in ``iterations``
    iterations, counted without subdividing: each iteration adds a point per face and per edge (V + E + F); a k-gon
    becomes k quads with 2 new edges each and every edge splits in two (E' = 2 E + k F, F' = k F)."""
    t = np.asarray(triangles, dtype=np.int64).reshape(-1, 3)
    v, e, f, k = int(n_points), len(unique_edges(t)), len(t), 3
    for _ in range(int(iterations)):
        v, e, f, k = v + e + f, 2 * e + k * f, k * f, 4
    return v


def quads_to_triangles(quads: np.ndarray) -> np.ndarray:
    """Split quads (Q, 4) int into triangles (2Q, 3) int64 along the 0-2 diagonal, keeping the winding:
    quad q gives rows 2q = (a, b, c) and 2q + 1 = (a, c, d)."""
    q = np.asarray(quads, dtype=np.int64).reshape(-1, 4)
    return np.stack([q[:, [0, 1, 2]], q[:, [0, 2, 3]]], 1).reshape(-1, 3)
