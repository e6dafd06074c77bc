"""Exact audit of mesh self-intersection: which pairs of non-adjacent triangles intersect.

Rule. Two triangles are *adjacent* when they share a vertex index; adjacent pairs are never reported. A
non-adjacent pair (a, b) *intersects* when their closed point sets meet: some edge of one triangle (segment,
endpoints included) meets the other triangle (interior or boundary). Touching counts: a vertex resting exactly on
the other triangle, or two edges crossing at a point, is an intersection; a gap of any size, even 1e-9 of the
mesh size, is not.

- Non-coplanar pairs: an edge whose endpoints are strictly on one side of the other triangle's plane misses it;
  otherwise the line of the edge meets the plane on the segment, and it meets the closed triangle iff the three
  orientations orient3d(P, Q, A, B), (P, Q, B, C), (P, Q, C, A) are all >= 0 or all <= 0. An edge lying in the
  other plane is skipped: when two non-coplanar triangles meet, an endpoint of their common segment is always
  found by a non-coplanar edge (the edge's own vertex, or the other triangle's edge crossing it).
- Coplanar pairs (every corner of one on the other's plane): the triangles are projected onto the axis plane
  that drops the largest normal component, and meet iff one of the 9 edge pairs meets (closed segments) or a
  corner of one lies in the other (closed).

Exactness. Every decision is the sign of an orient3d / orient2d determinant of the float64 input coordinates. The
determinant is evaluated in float64 with a forward error bound (Shewchuk 1997, stage A, widened); a sign the
bound cannot certify (near-zero, or exactly zero as on flat or faceted regions) is recomputed exactly in integer
arithmetic (the batch's float64 values scaled by one power of two into Python integers), so the answer is exact
for any float64 input (barring underflow, below 1e-150 m). Degenerate (zero-area) triangles are outside the rule;
remove them first (``topology.drop_degenerate``).

Welding. Display meshes duplicate vertices at seams; copies of one position have different indices, so the two
sides of a seam would count as non-adjacent *touching* triangles. ``weld=True`` merges coincident vertices
(``weld.weld``, default tolerance) before the adjacency test. ``Simulation.mesh()`` is already welded.

Method. Broad phase: triangle AABBs in a uniform grid (cell = mean AABB extent), built by sorting cell keys; the
pairs within each cell are generated in chunks of at most ``_CHUNK`` candidates, each pair kept only in the cell
holding the low corner of its AABB overlap (no duplicates, no ``np.unique``); closed AABB overlap and adjacency
are filtered out. Narrow phase, vectorised over the chunk: corner-vs-plane signs reject most pairs, the
surviving edges get the three-orientation test, coplanar pairs the 2D test.

Timings (``python -m crushfx.geometry.audit``: median of 7, welded meshes, no intersections; 2-core machine shared
with other jobs, under ``nice``):
    can (default, as in configs/can_crush.toml)    2,560 triangles     35 ms
    icosphere(0.5, 4)                               5,120 triangles     18 ms
    icosphere(0.5, 5)                              20,480 triangles     90 ms
    icosphere(0.5, 6)                              81,920 triangles    390-480 ms
    icosphere(0.5, 7)                             327,680 triangles    1.7 s
The can costs more per triangle than the spheres: its faceted wall and flat lids give many exactly coplanar
candidate pairs, decided by the exact integer stage.
"""

from __future__ import annotations

import numpy as np

from crushfx.errors import MeshError

_CHUNK = 1 << 20  # candidate pairs per narrow-phase batch (bounds memory to ~ a few hundred MB)
_O3_BOUND = 1e-15  # > Shewchuk's o3derrboundA = (7 + 56 eps) eps = 7.8e-16
_O2_BOUND = 1e-15  # > ccwerrboundA = (3 + 16 eps) eps = 3.3e-16
_MAX_CELL_ENTRIES = 64  # grid entries per triangle, on average, before the cell size is doubled

_EDGES = ((0, 1), (1, 2), (2, 0))


# -- exact predicates ------------------------------------------------------------------------------------------


def _as_integers(coords: np.ndarray) -> np.ndarray:
    """Exact integers (object array, same shape) ``coords * 2**-e`` for the smallest ``e`` that makes every float64
    of ``coords`` an integer: a common exact scale, so integer arithmetic decides signs exactly."""
    mant, ex = np.frexp(coords)  # coords = mant * 2**ex, 0.5 <= |mant| < 1 (mant = ex = 0 for 0)
    m = (mant * 2.0**53).astype(np.int64)  # exact: |m| < 2**53
    ex = ex.astype(np.int64) - 53
    nz = m != 0
    if not np.any(nz):
        return np.zeros(coords.shape, dtype=object)
    shift = np.where(nz, ex - ex[nz].min(), 0)
    powers, inverse = np.unique(shift, return_inverse=True)
    scale = np.array([1 << int(k) for k in powers], dtype=object)[inverse.reshape(shift.shape)]
    return m.astype(object) * scale


def _det3(ad, bd, cd, permanent: bool = True):
    """det[ad; bd; cd] and (if ``permanent``) its permanent, for (M, 3) arrays (float64 or exact integer objects)."""
    adx, ady, adz = ad[:, 0], ad[:, 1], ad[:, 2]
    bdx, bdy, bdz = bd[:, 0], bd[:, 1], bd[:, 2]
    cdx, cdy, cdz = cd[:, 0], cd[:, 1], cd[:, 2]
    bc1, bc2 = bdx * cdy, bdy * cdx
    ca1, ca2 = cdx * ady, cdy * adx
    ab1, ab2 = adx * bdy, ady * bdx
    det = adz * (bc1 - bc2) + bdz * (ca1 - ca2) + cdz * (ab1 - ab2)
    if not permanent:
        return det, None
    perm = (abs(bc1) + abs(bc2)) * abs(adz) + (abs(ca1) + abs(ca2)) * abs(bdz) + (abs(ab1) + abs(ab2)) * abs(cdz)
    return det, perm


def _exact_signs(det) -> np.ndarray:
    return ((det > 0).astype(np.int8) - (det < 0).astype(np.int8)).astype(np.int8)


def orient3d(a: np.ndarray, b: np.ndarray, c: np.ndarray, d: np.ndarray) -> np.ndarray:
    """Exact sign (M,) int8 of det[a - d; b - d; c - d] for points (M, 3) float64: +1, 0 or -1.

    float64 with a forward error bound; the uncertain rows again in exact integers."""
    det, perm = _det3(a - d, b - d, c - d)
    sign = np.sign(det).astype(np.int8)
    # perm == 0: every product holds an exactly-zero difference (x - y == 0 only if x == y), so det is exactly 0.
    unsure = np.nonzero((np.abs(det) <= _O3_BOUND * perm) & (perm > 0.0))[0]
    if len(unsure):
        q = _as_integers(np.stack([a[unsure], b[unsure], c[unsure], d[unsure]]))
        sign[unsure] = _exact_signs(_det3(q[0] - q[3], q[1] - q[3], q[2] - q[3], False)[0])
    return sign


def _det2(a, b, c):
    l_ = (a[:, 0] - c[:, 0]) * (b[:, 1] - c[:, 1])
    r_ = (a[:, 1] - c[:, 1]) * (b[:, 0] - c[:, 0])
    return l_ - r_, abs(l_) + abs(r_)


def orient2d(a: np.ndarray, b: np.ndarray, c: np.ndarray) -> np.ndarray:
    """Exact sign (M,) int8 of det[a - c; b - c] for points (M, 2) float64."""
    det, perm = _det2(a, b, c)
    sign = np.sign(det).astype(np.int8)
    unsure = np.nonzero((np.abs(det) <= _O2_BOUND * perm) & (perm > 0.0))[0]
    if len(unsure):
        q = _as_integers(np.stack([a[unsure], b[unsure], c[unsure]]))
        sign[unsure] = _exact_signs(_det2(q[0], q[1], q[2])[0])
    return sign


# -- narrow phase ----------------------------------------------------------------------------------------------


def _segments_meet_2d(p, q, a, b) -> np.ndarray:
    """(M,) bool: closed 2D segments pq and ab (M, 2) share a point."""
    o1, o2 = orient2d(p, q, a), orient2d(p, q, b)
    o3, o4 = orient2d(a, b, p), orient2d(a, b, q)
    boxes = np.all(np.minimum(p, q) <= np.maximum(a, b), axis=1) & np.all(np.minimum(a, b) <= np.maximum(p, q), axis=1)
    # Non-collinear: the sign conditions decide (and imply box overlap); collinear: the box overlap decides.
    return (o1 * o2 <= 0) & (o3 * o4 <= 0) & boxes


def _point_in_triangle_2d(p, a, b, c) -> np.ndarray:
    """(M,) bool: 2D point p in the closed triangle abc (non-degenerate, either winding)."""
    s1, s2, s3 = orient2d(a, b, p), orient2d(b, c, p), orient2d(c, a, p)
    return ((s1 >= 0) & (s2 >= 0) & (s3 >= 0)) | ((s1 <= 0) & (s2 <= 0) & (s3 <= 0))


def _coplanar_meet(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """(M,) bool for coplanar triangle pairs with corners x, y (M, 3, 3): the closed triangles overlap."""
    n = np.cross(x[:, 1] - x[:, 0], x[:, 2] - x[:, 0])
    drop = np.argmax(np.abs(n), axis=1)
    keep = np.array([[1, 2], [0, 2], [0, 1]])[drop]  # (M, 2) the axes that stay
    rows = np.arange(len(x))[:, None, None]
    x2 = x[rows, np.arange(3)[None, :, None], keep[:, None, :]]  # (M, 3, 2)
    y2 = y[rows, np.arange(3)[None, :, None], keep[:, None, :]]
    hit = _point_in_triangle_2d(x2[:, 0], y2[:, 0], y2[:, 1], y2[:, 2])
    hit |= _point_in_triangle_2d(y2[:, 0], x2[:, 0], x2[:, 1], x2[:, 2])
    for i, j in _EDGES:
        for k, m in _EDGES:
            hit |= _segments_meet_2d(x2[:, i], x2[:, j], y2[:, k], y2[:, m])
    return hit


def _edges_cross(x: np.ndarray, y: np.ndarray, side: np.ndarray) -> np.ndarray:
    """(M,) bool: some edge of triangles x (M, 3, 3) meets closed triangle y, for non-coplanar pairs.

    ``side`` (M, 3) int8: orient3d(y0, y1, y2, x_i) of each corner of x.
    """
    hit = np.zeros(len(x), bool)
    for i, j in _EDGES:
        si, sj = side[:, i], side[:, j]
        test = np.nonzero((si * sj <= 0) & ((si != 0) | (sj != 0)) & ~hit)[0]
        if len(test) == 0:
            continue
        p, q, t = x[test, i], x[test, j], y[test]
        s1 = orient3d(p, q, t[:, 0], t[:, 1])
        s2 = orient3d(p, q, t[:, 1], t[:, 2])
        s3 = orient3d(p, q, t[:, 2], t[:, 0])
        ok = ((s1 >= 0) & (s2 >= 0) & (s3 >= 0)) | ((s1 <= 0) & (s2 <= 0) & (s3 <= 0))
        hit[test[ok]] = True
    return hit


def _narrow(v: np.ndarray, tris: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(M,) bool: candidate pairs (a, b) of non-adjacent triangles that intersect."""
    x, y = v[tris[a]], v[tris[b]]  # (M, 3, 3)
    sx = np.stack([orient3d(y[:, 0], y[:, 1], y[:, 2], x[:, i]) for i in range(3)], axis=1)  # x's corners vs y
    sep = np.all(sx > 0, axis=1) | np.all(sx < 0, axis=1)
    live = np.nonzero(~sep)[0]
    x, y, sx = x[live], y[live], sx[live]
    sy = np.stack([orient3d(x[:, 0], x[:, 1], x[:, 2], y[:, i]) for i in range(3)], axis=1)
    sep = np.all(sy > 0, axis=1) | np.all(sy < 0, axis=1)
    coplanar = np.all(sx == 0, axis=1)
    hit = np.zeros(len(live), bool)
    cp = np.nonzero(coplanar)[0]
    if len(cp):
        hit[cp] = _coplanar_meet(x[cp], y[cp])
    gen = np.nonzero(~coplanar & ~sep)[0]
    if len(gen):
        h = _edges_cross(x[gen], y[gen], sx[gen])
        rest = np.nonzero(~h)[0]
        if len(rest):
            h[rest] = _edges_cross(y[gen[rest]], x[gen[rest]], sy[gen[rest]])
        hit[gen] = h
    out = np.zeros(len(a), bool)
    out[live] = hit
    return out


# -- broad phase -----------------------------------------------------------------------------------------------


def _expand(starts: np.ndarray, counts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """For ranges ``[starts[k], starts[k] + counts[k])``: (owner k, member), both (sum counts,) int64."""
    owner = np.repeat(np.arange(len(starts), dtype=np.int64), counts)
    first = np.cumsum(counts) - counts
    member = np.repeat(starts, counts) + (np.arange(len(owner), dtype=np.int64) - np.repeat(first, counts))
    return owner, member


def _grid(lo: np.ndarray, hi: np.ndarray):
    """Grid of triangle AABBs ``lo, hi`` (T, 3): (origin (3,), cell size h, dims (3,), sorted cell keys, their
    triangles). The cell size starts at the mean AABB extent and doubles while the grid would hold more than
    ``_MAX_CELL_ENTRIES`` entries per triangle."""
    t = len(lo)
    origin = lo.min(axis=0)
    span = float((hi.max(axis=0) - origin).max())
    h = max(float((hi - lo).max(axis=1).mean()), span / 1e5, 1e-300)
    while True:
        c0 = np.floor((lo - origin) / h).astype(np.int64)
        c1 = np.floor((hi - origin) / h).astype(np.int64)
        ext = c1 - c0 + 1
        n_cells = ext.prod(axis=1)
        if n_cells.sum() <= _MAX_CELL_ENTRIES * t:
            break
        h *= 2.0
    dims = c1.max(axis=0) + 1
    owner, local = _expand(np.zeros(t, np.int64), n_cells)
    e = ext[owner]
    iz = local % e[:, 2]
    iy = (local // e[:, 2]) % e[:, 1]
    ix = local // (e[:, 2] * e[:, 1])
    key = ((c0[owner, 0] + ix) * dims[1] + c0[owner, 1] + iy) * dims[2] + c0[owner, 2] + iz
    order = np.argsort(key, kind="stable")
    return origin, h, dims, key[order], owner[order]


def _candidate_chunks(lo: np.ndarray, hi: np.ndarray):
    """Yield (a, b) int64 arrays of triangle pairs a != b with overlapping closed AABBs, each pair exactly once,
    in batches of at most ``_CHUNK`` grid pairs."""
    origin, h, dims, key, tri = _grid(lo, hi)
    n = len(key)
    _, start, count = np.unique(key, return_index=True, return_counts=True)
    cell_of = np.repeat(np.arange(len(start)), count)
    after = start[cell_of] + count[cell_of] - np.arange(n) - 1  # entries after each one in its cell
    cum = np.cumsum(after)
    first = 0
    while first < n:
        base = cum[first - 1] if first else 0
        last = max(int(np.searchsorted(cum, base + _CHUNK, side="right")), first + 1)
        idx = np.arange(first, last, dtype=np.int64)
        first = last
        owner, eb = _expand(idx + 1, after[idx])
        ea = idx[owner]
        a, b = tri[ea], tri[eb]
        ov_lo = np.maximum(lo[a], lo[b])
        ok = np.all(ov_lo <= np.minimum(hi[a], hi[b]), axis=1)
        # Keep a pair only in the cell of the low corner of its AABB overlap (the same floor as in _grid).
        c = np.floor((ov_lo[ok] - origin) / h).astype(np.int64)
        home = (c[:, 0] * dims[1] + c[:, 1]) * dims[2] + c[:, 2] == key[ea[ok]]
        sel = np.nonzero(ok)[0][home]
        yield a[sel], b[sel]


# -- public API ------------------------------------------------------------------------------------------------


def _inputs(vertices, triangles, weld: bool) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(coordinates (N, 3) float64, triangles (T, 3) int64, adjacency indices (T, 3) int64) after checks."""
    v = np.asarray(vertices, dtype=np.float64)
    t = np.asarray(triangles)
    if v.ndim != 2 or v.shape[1] != 3:
        raise MeshError(f"audit: vertices must have shape (N, 3), got {v.shape}")
    if t.size == 0:
        t = np.zeros((0, 3), np.int64)
    if t.ndim != 2 or t.shape[1] != 3 or not np.issubdtype(t.dtype, np.integer):
        raise MeshError(f"audit: triangles must be a (T, 3) integer array, got shape {t.shape} of {t.dtype}")
    t = t.astype(np.int64)
    if t.size and (t.min() < 0 or t.max() >= len(v)):
        raise MeshError(f"audit: triangle index out of range [0, {len(v)})")
    if not np.all(np.isfinite(v)):
        raise MeshError("audit: vertices contain NaN or Inf")
    ids = t
    if weld and len(v):
        from crushfx.geometry.weld import weld as _weld

        ids = _weld(v)[1][t]
    return v, t, ids


def intersecting_pairs(vertices, triangles, weld: bool = False) -> np.ndarray:
    """Pairs (P, 2) int64 ``(a, b)``, ``a < b``, sorted, of triangles that share no vertex and intersect.

    ``vertices`` (N, 3) float m, ``triangles`` (T, 3) int. ``weld``: treat vertices at the same position (within
    ``weld.default_tolerance``) as one when deciding adjacency. The rule (closed sets, touching counts, exact
    float64 predicates) is in the module docstring.
    """
    v, t, ids = _inputs(vertices, triangles, weld)
    if len(t) < 2:
        return np.zeros((0, 2), np.int64)
    corners = v[t]
    lo, hi = corners.min(axis=1), corners.max(axis=1)
    found = []
    for a, b in _candidate_chunks(lo, hi):
        ia, ib = ids[a], ids[b]
        shared = np.zeros(len(a), bool)
        for i in range(3):
            shared |= np.any(ia[:, i : i + 1] == ib, axis=1)
        keep = np.nonzero(~shared)[0]
        a, b = a[keep], b[keep]
        hit = _narrow(v, t, a, b)
        found.append(np.stack([np.minimum(a[hit], b[hit]), np.maximum(a[hit], b[hit])], axis=1))
    if not found:
        return np.zeros((0, 2), np.int64)
    pairs = np.concatenate(found)
    return pairs[np.lexsort((pairs[:, 1], pairs[:, 0]))]


def count_intersecting_pairs(vertices, triangles, weld: bool = False) -> int:
    """Number of intersecting non-adjacent triangle pairs (see ``intersecting_pairs``)."""
    return int(len(intersecting_pairs(vertices, triangles, weld)))


def intersecting_triangles(vertices, triangles, weld: bool = False) -> np.ndarray:
    """Sorted ids (K,) int64 of the triangles in at least one intersecting pair (see ``intersecting_pairs``)."""
    return np.unique(intersecting_pairs(vertices, triangles, weld))


def _timings() -> None:
    """Print median timings of ``intersecting_pairs`` on the default can and on icospheres (the docstring's)."""
    import time

    from crushfx.geometry.primitives import can, icosphere
    from crushfx.geometry.weld import weld as _weld

    meshes = {"can (default)": can()}
    for s in (4, 5, 6, 7):
        meshes[f"icosphere {s}"] = icosphere(0.5, s)
    for name, (v, t) in meshes.items():
        p, to_point = _weld(v)
        t = to_point[t]
        runs = []
        for _ in range(7):
            t0 = time.perf_counter()
            n = len(intersecting_pairs(p, t))
            runs.append(time.perf_counter() - t0)
        print(f"{name:16s} {len(t):8d} triangles  {1e3 * float(np.median(runs)):9.1f} ms  pairs={n}")


if __name__ == "__main__":
    _timings()
