"""Mesh topology on welded points: degenerate triangles, edges, CSR adjacency, n-ring springs, masses.

All index arrays are int64. Unordered pairs are stored as rows ``(i, j)`` with ``i < j`` and encoded, where a
single sortable key is needed, as ``i * n + j`` (``n`` = number of points; fits int64 far beyond 5M points).
"""

from __future__ import annotations

import numpy as np

from crushfx.errors import MeshError


def _as_triangles(triangles: np.ndarray) -> np.ndarray:
    t = np.asarray(triangles, dtype=np.int64)
    if t.size == 0:
        return t.reshape(0, 3)
    if t.ndim != 2 or t.shape[1] != 3:
        raise MeshError(f"triangles must have shape (T, 3), got {t.shape}")
    return t


def triangle_areas(points: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """Areas (T,) float64 in m^2 of ``triangles`` (T, 3) int over ``points`` (N, 3) float (m)."""
    p = np.asarray(points, dtype=np.float64)
    t = _as_triangles(triangles)
    cross = np.cross(p[t[:, 1]] - p[t[:, 0]], p[t[:, 2]] - p[t[:, 0]])
    return 0.5 * np.linalg.norm(cross, axis=1)


def distinct_corners(triangles: np.ndarray) -> np.ndarray:
    """(T,) bool: the triangles (T, 3) whose three indices differ."""
    t = np.asarray(triangles)
    return (t[:, 0] != t[:, 1]) & (t[:, 1] != t[:, 2]) & (t[:, 0] != t[:, 2])


def nondegenerate(points: np.ndarray, triangles: np.ndarray, rel_area: float = 1e-12) -> np.ndarray:
    """(T,) bool: the triangles with three distinct indices, an area above ``rel_area * diag^2`` (diag = the
    bounding-box diagonal of ``points``, 1 m when they all coincide) and no earlier triangle on the same vertex set
    (whatever the winding)."""
    p = np.asarray(points, dtype=np.float64)
    t = _as_triangles(triangles)
    if len(t) == 0:
        return np.zeros(0, bool)
    diag = float(np.linalg.norm(p.max(axis=0) - p.min(axis=0))) or 1.0
    first = np.zeros(len(t), bool)
    first[np.unique(np.sort(t, axis=1), axis=0, return_index=True)[1]] = True
    return distinct_corners(t) & (triangle_areas(p, t) > rel_area * diag * diag) & first


def drop_degenerate(points: np.ndarray, triangles: np.ndarray, rel_area: float = 1e-12) -> tuple[np.ndarray, int]:
    """Remove the triangles :func:`nondegenerate` refuses. ``points`` (N, 3) float, ``triangles`` (T, 3) int.
    Returns the kept triangles (K, 3) int64 in their original order and the number dropped, ``T - K``.
    """
    t = _as_triangles(triangles)
    keep = nondegenerate(points, t, rel_area)
    return t[keep].copy(), int(len(t) - keep.sum())


def _sorted_unique(keys: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Sorted unique values of int64 ``keys`` and their counts, by one sort (faster than numpy 2's hash unique
    for the tens of millions of keys a ring expansion produces)."""
    k = np.sort(keys)
    if len(k) == 0:
        return k, np.zeros(0, dtype=np.int64)
    start = np.flatnonzero(np.r_[True, k[1:] != k[:-1]])
    return k[start], np.diff(np.r_[start, len(k)])


def _pair_keys(pairs: np.ndarray, n: int) -> np.ndarray:
    return pairs[:, 0] * n + pairs[:, 1]


def _triangle_edges(t: np.ndarray) -> np.ndarray:
    """Undirected edges (3T, 2) int64 of triangles, each row sorted, in triangle order."""
    return np.sort(t[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2), axis=1)


def _edge_counts(triangles: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    t = _as_triangles(triangles)
    if len(t) == 0:
        return np.zeros((0, 2), dtype=np.int64), np.zeros(0, dtype=np.int64)
    n = int(t.max()) + 1
    keys, counts = _sorted_unique(_pair_keys(_triangle_edges(t), n))
    return np.stack([keys // n, keys % n], 1), counts


def unique_edges(triangles: np.ndarray) -> np.ndarray:
    """Undirected edges (E, 2) int64 of ``triangles`` (T, 3) int: rows ``i < j``, unique, lexicographically sorted."""
    return _edge_counts(triangles)[0]


def boundary_edges(triangles: np.ndarray) -> np.ndarray:
    """Edges (B, 2) int64 (rows ``i < j``, sorted) used by exactly one triangle: the open border of the mesh."""
    edges, counts = _edge_counts(triangles)
    return edges[counts == 1]


def is_watertight(triangles: np.ndarray) -> bool:
    """True when ``triangles`` (T, 3) int is non-empty and every edge is shared by exactly two triangles."""
    edges, counts = _edge_counts(triangles)
    return bool(len(edges) > 0 and np.all(counts == 2))


def csr_adjacency(n_points: int, pairs: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Compressed-sparse-row neighbour lists of the undirected ``pairs`` (P, 2) int over ``n_points`` points.

    Returns ``offsets`` (n+1,) int64, ``neighbors`` (2P,) int64 and ``pair_index`` (2P,) int64: the neighbours of
    point i are ``neighbors[offsets[i]:offsets[i+1]]``, sorted ascending, and ``pair_index`` gives the row of
    ``pairs`` each one came from.
    """
    pr = np.asarray(pairs, dtype=np.int64).reshape(-1, 2)
    src = np.concatenate([pr[:, 0], pr[:, 1]])
    dst = np.concatenate([pr[:, 1], pr[:, 0]])
    pidx = np.concatenate([np.arange(len(pr), dtype=np.int64)] * 2)
    if len(src) and (src.min() < 0 or src.max() >= n_points):
        raise MeshError(f"csr_adjacency: pair indices must lie in [0, {n_points}), got {src.min()}..{src.max()}")
    order = np.lexsort((dst, src))
    offsets = np.zeros(n_points + 1, dtype=np.int64)
    np.cumsum(np.bincount(src, minlength=n_points), out=offsets[1:])
    return offsets, dst[order], pidx[order]


def _difference_sorted(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Elements of sorted unique ``a`` not in sorted unique ``b`` (both int64)."""
    if len(b) == 0 or len(a) == 0:
        return a
    idx = np.clip(np.searchsorted(b, a), 0, len(b) - 1)
    return a[b[idx] != a]


def ring_springs(n_points: int, triangles: np.ndarray, rings: int) -> tuple[np.ndarray, np.ndarray]:
    """Springs between every pair of points whose graph distance along mesh edges is 1..``rings``.

    The seed's "connect each point to its 1st..nth neighbours": ring 1 are the mesh edges, ring 2 the bending
    springs across a triangle pair, and so on. Breadth-first search from every point at once: the frontier is
    the sorted set of directed keys ``s * n + t`` at distance k; its expansion through the CSR adjacency, minus
    the sets at distance k and k-1 (a neighbour of a distance-k point is at k-1, k or k+1), is distance k+1.

    Returns ``pairs`` (S, 2) int64 with ``i < j`` and ``ring`` (S,) int8, ordered by ring and then
    lexicographically; ring-1 rows equal ``unique_edges(triangles)``.
    """
    if int(rings) != rings or rings < 1 or rings > 127:
        raise MeshError(f"ring_springs: rings must be an integer in 1..127, got {rings!r}")
    n = int(n_points)
    edges = unique_edges(triangles)
    if len(edges) and edges.max() >= n:
        raise MeshError(f"ring_springs: triangles reference point {edges.max()} but n_points is {n}")
    out_pairs = [edges]
    out_ring = [np.ones(len(edges), dtype=np.int8)]
    if rings == 1 or len(edges) == 0:
        return edges, out_ring[0]
    offsets, nbrs, _ = csr_adjacency(n, edges)
    deg = np.diff(offsets)
    prev = np.arange(n, dtype=np.int64) * (n + 1)  # distance 0: keys s * n + s
    cur = np.sort(np.concatenate([_pair_keys(edges, n), edges[:, 1] * n + edges[:, 0]]))  # distance 1, directed
    for k in range(2, int(rings) + 1):
        s, t = cur // n, cur % n
        counts = deg[t]
        src = np.repeat(s, counts)
        first = np.cumsum(counts) - counts
        within = np.arange(len(src), dtype=np.int64) - np.repeat(first, counts)
        dst = nbrs[np.repeat(offsets[t], counts) + within]
        last = k == rings
        if last:  # only the i < j half is returned; no further expansion needs the full set
            m = src < dst
            src, dst = src[m], dst[m]
        nxt = _sorted_unique(src * n + dst)[0]
        nxt = _difference_sorted(_difference_sorted(nxt, cur), prev)
        half = nxt if last else nxt[(nxt // n) < (nxt % n)]
        out_pairs.append(np.stack([half // n, half % n], 1))
        out_ring.append(np.full(len(half), k, dtype=np.int8))
        if len(nxt) == 0:
            break
        prev, cur = cur, nxt
    return np.concatenate(out_pairs), np.concatenate(out_ring)


def lumped_masses(
    points: np.ndarray, triangles: np.ndarray, total_mass: float, distribution: str = "area"
) -> np.ndarray:
    """Per-point masses (N,) float64 in kg summing to ``total_mass`` (kg).

    ``distribution`` "uniform": ``total_mass / N`` each. "area": each point gets a third of the area of its
    adjacent triangles (lumped mass matrix), normalised to ``total_mass``; a point with no adjacent area gets the
    mean lumped mass first, so no particle is massless.
    """
    p = np.asarray(points, dtype=np.float64)
    n = len(p)
    if n == 0:
        raise MeshError("lumped_masses: the mesh has no points")
    if not np.isfinite(total_mass) or total_mass <= 0:
        raise MeshError(f"lumped_masses: total_mass must be a finite number > 0 kg, got {total_mass!r}")
    if distribution == "uniform":
        return np.full(n, float(total_mass) / n)
    if distribution != "area":
        raise MeshError(f"lumped_masses: distribution must be 'uniform' or 'area', got {distribution!r}")
    t = _as_triangles(triangles)
    lumped = np.bincount(t.ravel(), weights=np.repeat(triangle_areas(p, t) / 3.0, 3), minlength=n)
    positive = lumped > 0
    if not positive.any():
        return np.full(n, float(total_mass) / n)
    lumped[~positive] = lumped[positive].mean()
    return lumped * (float(total_mass) / lumped.sum())


def same_point_ids(points: np.ndarray) -> np.ndarray:
    """(N,) int64: one id per distinct row of ``points`` (N, 3) float, equal exactly where the rows are equal (-0.0
    and 0.0 alike). The rows' bytes are compared as one value each: 4x faster than np.unique(axis=0), which sorts
    by each column in turn (0.24 against 0.06 ms for glass_pane's 700 points, at every fracture event)."""
    p = np.ascontiguousarray(np.asarray(points, dtype=np.float64).reshape(-1, 3) + 0.0)  # + 0.0: -0.0 -> 0.0
    if len(p) == 0:
        return np.zeros(0, np.int64)
    rows = p.view(np.dtype((np.void, p.dtype.itemsize * 3))).reshape(-1)
    return np.unique(rows, return_inverse=True)[1].reshape(-1).astype(np.int64)


def components(n: int, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Label (n,) int64 of the connected component of each node over edges (a, b): the smallest member index."""
    label = np.arange(n, dtype=np.int64)
    while True:
        m = np.minimum(label[a], label[b])
        new = label.copy()
        np.minimum.at(new, a, m)
        np.minimum.at(new, b, m)
        while True:  # pointer jumping: label[i] <- label[label[i]] until every label is a root
            jumped = new[new]
            if np.array_equal(jumped, new):
                break
            new = jumped
        if np.array_equal(new, label):
            return label
        label = new


def piece_slots(n: int, triangles: np.ndarray, slots: int) -> np.ndarray:
    """(n,) int32: each vertex's slot among at most ``slots``: the connected pieces of the mesh (over its
    triangles) by size, largest first, the smallest ones sharing the last slot (a vertex in no triangle is a piece
    of its own)."""
    tris = np.asarray(triangles, dtype=np.int64).reshape(-1, 3)
    a = np.concatenate([tris[:, 0], tris[:, 1]])
    b = np.concatenate([tris[:, 1], tris[:, 2]])
    _, piece, counts = np.unique(components(n, a, b), return_inverse=True, return_counts=True)
    rank = np.empty(len(counts), np.int64)
    rank[np.argsort(-counts, kind="stable")] = np.arange(len(counts))
    return np.minimum(rank, slots - 1)[piece.reshape(-1)].astype(np.int32)
