"""Tests of crushfx.geometry.audit: exact self-intersection of non-adjacent triangles (numpy only)."""

from __future__ import annotations

import itertools
from fractions import Fraction

import numpy as np
import pytest

import crushfx
from crushfx import builder
from crushfx.geometry import can, count_intersecting_pairs, cube, icosphere, intersecting_pairs, uv_sphere, weld
from crushfx.geometry.audit import intersecting_triangles

T1 = [[0.0, 0.0, 0.0], [2.0, 0.0, 0.0], [0.0, 2.0, 0.0]]  # in the plane z = 0


def _two(second):
    return np.array(T1 + second, float), np.array([[0, 1, 2], [3, 4, 5]])


def test_crossing_triangles_one_pair():
    v, t = _two([[0.5, 0.5, -1.0], [0.5, 0.5, 1.0], [-3.0, -3.0, 0.5]])
    assert intersecting_pairs(v, t).tolist() == [[0, 1]]
    assert count_intersecting_pairs(v, t) == 1
    assert intersecting_triangles(v, t).tolist() == [0, 1]


def test_separated_triangles_zero():
    v, t = _two([[0.5, 0.5, 0.1], [0.5, 0.5, 1.0], [1.5, 0.2, 0.5]])
    assert count_intersecting_pairs(v, t) == 0
    v, t = _two([[5.0, 5.0, -1.0], [5.0, 5.0, 1.0], [6.0, 5.0, 0.0]])  # crosses the plane, outside the triangle
    assert count_intersecting_pairs(v, t) == 0


def test_shared_vertex_excludes_the_pair():
    # The second triangle passes through the first one's interior but shares its vertex 0.
    v = np.array(T1 + [[0.5, 0.5, -1.0], [0.5, 0.5, 1.0]], float)
    assert count_intersecting_pairs(v, [[0, 1, 2], [0, 3, 4]]) == 0
    # The same geometry with vertex 0 duplicated under a new index: the pair counts, unless welded.
    v2 = np.vstack([v, v[:1]])
    assert intersecting_pairs(v2, [[0, 1, 2], [5, 3, 4]]).tolist() == [[0, 1]]
    assert count_intersecting_pairs(v2, [[0, 1, 2], [5, 3, 4]], weld=True) == 0


@pytest.mark.parametrize("gap, expected", [(0.0, 1), (1e-9, 0), (-1e-9, 1)])
def test_vertex_touching_vs_missing(gap, expected):
    """Closed sets: a corner exactly on the other triangle counts, 1e-9 above it does not, 1e-9 below crosses."""
    v, t = _two([[0.5, 0.5, gap], [0.5, 0.5, 1.0], [1.0, 0.3, 1.0]])
    assert count_intersecting_pairs(v, t) == expected


@pytest.mark.parametrize("gap, expected", [(0.0, 1), (1e-9, 0)])
def test_edge_touching_boundary_vs_missing(gap, expected):
    """An edge crossing the first triangle's hypotenuse (x + y = 2) exactly on it, and 1e-9 beyond it."""
    d = gap / np.sqrt(2.0)
    v, t = _two([[1.0 + d, 1.0 + d, -1.0], [1.0 + d, 1.0 + d, 1.0], [3.0, 3.0, 0.0]])
    assert count_intersecting_pairs(v, t) == expected


def test_coplanar_pairs():
    # Tilted plane z = x + 2 y, dyadic coordinates: every orientation is exactly 0 and is decided exactly.
    def on_plane(pts):
        return [[x, y, x + 2 * y] for x, y in pts]

    base = [(0.0, 0.0), (1.0, 0.0), (0.0, 1.0)]
    for second, expected in [
        ([(0.25, 0.25), (0.5, 0.25), (0.25, 0.5)], 1),  # inside: edges lie in the other triangle
        ([(0.5, 0.5), (1.0, 1.0), (0.5, 1.0)], 1),  # a corner exactly on the hypotenuse
        ([(0.5, 0.5 + 2.0**-30), (1.0, 1.0), (0.5, 1.0)], 0),  # just off it
        ([(2.0, 2.0), (3.0, 2.0), (2.0, 3.0)], 0),  # apart
        ([(-0.5, 0.25), (1.5, 0.25), (0.5, -2.0)], 1),  # overlap, no corner of either inside the other
    ]:
        v = np.array(on_plane(base) + on_plane(second))
        assert count_intersecting_pairs(v, [[0, 1, 2], [3, 4, 5]]) == expected, second


def _welded(v, t):
    p, to_point = weld(v)
    return p, to_point[t]


@pytest.mark.parametrize("mesh", ["icosphere", "cube", "uv_sphere", "can"])
def test_closed_primitives_report_zero(mesh):
    v, t = {"icosphere": icosphere(0.5, 3), "cube": cube(6), "uv_sphere": uv_sphere(), "can": can()}[mesh]
    assert count_intersecting_pairs(*_welded(v, t)) == 0
    assert count_intersecting_pairs(v, t, weld=True) == 0


def test_unwelded_seam_touches():
    """The display can duplicates seam vertices: the two sides of the seam touch without sharing an index."""
    v, t = can()
    assert count_intersecting_pairs(v, t) > 0
    assert count_intersecting_pairs(v, t, weld=True) == 0


def test_vertex_pushed_through_the_opposite_side():
    p, t = _welded(*icosphere(0.5, 2))
    k = 0
    anti = int(np.argmin(np.linalg.norm(p + p[k], axis=1)))
    assert np.linalg.norm(p[anti] + p[k]) < 1e-12  # the icosphere is symmetric: -p[k] is a vertex
    moved = p.copy()
    moved[k] = -1.2 * p[k]  # a spike from vertex k's ring out through the antipode
    fan_k = set(np.nonzero(np.any(t == k, axis=1))[0].tolist())
    fan_anti = set(np.nonzero(np.any(t == anti, axis=1))[0].tolist())
    pairs = intersecting_pairs(moved, t)
    assert len(pairs) > 0
    assert set(intersecting_triangles(moved, t).tolist()) == fan_k | fan_anti
    for a, b in pairs.tolist():
        assert (a in fan_k and b in fan_anti) or (b in fan_k and a in fan_anti)


def test_undeformed_can_scene_reports_zero():
    """The body of configs/can_crush.toml, as ``Simulation.mesh()`` sees it at rest (welded particles)."""
    arrays = builder.build_body(crushfx.load_config("configs/can_crush.toml"))
    assert len(arrays.triangles) == 2560
    assert count_intersecting_pairs(arrays.positions, arrays.triangles) == 0


# -- brute-force reference: exact rationals, parametric solves, all 6 edges with the full closed test -----------


def _sub(a, b):
    return [x - y for x, y in zip(a, b, strict=True)]


def _cross(a, b):
    return [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]


def _dot(a, b):
    return sum(x * y for x, y in zip(a, b, strict=True))


def _seg_seg_2d(p, q, a, b):
    d, e, w = _sub(q, p), _sub(b, a), _sub(a, p)
    den = d[0] * e[1] - d[1] * e[0]
    if den != 0:
        t = (w[0] * e[1] - w[1] * e[0]) / den
        s = (w[0] * d[1] - w[1] * d[0]) / den
        return 0 <= t <= 1 and 0 <= s <= 1
    if w[0] * d[1] - w[1] * d[0] != 0:
        return False  # parallel, not collinear
    dd = _dot(d, d) or 1
    ta, tb = _dot(w, d) / dd, _dot(_sub(b, p), d) / dd
    if _dot(d, d) == 0:  # p == q: a point on segment ab?
        return min(a[0], b[0]) <= p[0] <= max(a[0], b[0]) and min(a[1], b[1]) <= p[1] <= max(a[1], b[1])
    return max(min(ta, tb), 0) <= min(max(ta, tb), 1)


def _in_tri_2d(p, a, b, c):
    s = [(y[0] - x[0]) * (p[1] - x[1]) - (y[1] - x[1]) * (p[0] - x[0]) for x, y in ((a, b), (b, c), (c, a))]
    return all(v >= 0 for v in s) or all(v <= 0 for v in s)


def _seg_tri(p, q, a, b, c):
    e1, e2, d = _sub(b, a), _sub(c, a), _sub(q, p)
    n = _cross(e1, e2)
    den = _dot(n, d)
    if den != 0:  # p + t d = a + u e1 + v e2 (Cramer)
        w = _sub(p, a)
        t = -_dot(n, w) / den
        x = [pi + t * di for pi, di in zip(p, d, strict=True)]
        if not 0 <= t <= 1:
            return False
        rel = _sub(x, a)
        nn = _dot(n, n)
        u = _dot(_cross(rel, e2), n) / nn
        v = _dot(_cross(e1, rel), n) / nn
        return u >= 0 and v >= 0 and u + v <= 1
    if _dot(n, _sub(p, a)) != 0:
        return False  # parallel to the plane, off it
    k = max(range(3), key=lambda i: abs(n[i]))
    pr = [[pt[i] for i in range(3) if i != k] for pt in (p, q, a, b, c)]
    p2, q2, a2, b2, c2 = pr
    if _in_tri_2d(p2, a2, b2, c2) or _in_tri_2d(q2, a2, b2, c2):
        return True
    return any(_seg_seg_2d(p2, q2, x, y) for x, y in ((a2, b2), (b2, c2), (c2, a2)))


def _brute(v, t):
    vf = [[Fraction(float(x)) for x in row] for row in v]
    out = []
    for i, j in itertools.combinations(range(len(t)), 2):
        if set(t[i].tolist()) & set(t[j].tolist()):
            continue
        hit = False
        for x, y in ((t[i], t[j]), (t[j], t[i])):
            for e0, e1 in ((0, 1), (1, 2), (2, 0)):
                if _seg_tri(vf[x[e0]], vf[x[e1]], vf[y[0]], vf[y[1]], vf[y[2]]):
                    hit = True
        if hit:
            out.append([i, j])
    return np.array(out, np.int64).reshape(-1, 2)


def _soup(seed, n_tri=60, grid=None):
    """Random triangles in the unit cube drawn from a shared vertex pool (so some pairs are adjacent); with
    ``grid``, coordinates snap to multiples of 1/grid (many exactly touching and coplanar pairs)."""
    rng = np.random.default_rng(seed)
    centres = rng.random((n_tri, 1, 3))
    corners = centres + 0.25 * (rng.random((n_tri, 3, 3)) - 0.5)
    if grid:
        corners = np.round(corners * grid) / grid
        corners[: n_tri // 3, :, 2] = np.round(centres[: n_tri // 3, :, 2] * 2) / 2  # flat ones at z = 0, .5, 1
    v = corners.reshape(-1, 3)
    t = np.arange(3 * n_tri).reshape(-1, 3)
    share = rng.random(n_tri) < 0.2  # a fifth reuse a corner of another triangle
    other = rng.integers(0, n_tri, n_tri)
    t[share, 0] = t[other[share], 1]
    area = np.linalg.norm(np.cross(v[t[:, 1]] - v[t[:, 0]], v[t[:, 2]] - v[t[:, 0]]), axis=1)
    distinct = (t[:, 0] != t[:, 1]) & (t[:, 0] != t[:, 2])
    return v, t[(area > 1e-9) & distinct]


@pytest.mark.parametrize("seed, grid", [(0, None), (1, None), (2, 8), (3, 8), (4, 4)])
def test_matches_brute_force_on_random_soups(seed, grid):
    v, t = _soup(seed, grid=grid)
    expected = _brute(v, t)
    got = intersecting_pairs(v, t)
    assert len(expected) > 0  # the soups do intersect: the comparison means something
    assert got.tolist() == expected.tolist()
