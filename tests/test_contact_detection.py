"""Self-contact's detection (physics/contact/self_contact.py ``SelfContact.detect``) finds exactly the pairs of the
definition: every (vertex, triangle) and every (edge e < edge f) pair closer than the query radius R, outside the
topological filter. The oracle is a brute-force numpy search over all pairs, in float64, with distances computed
independently of the kernels' closest-point code (a point-triangle distance is the plane's inside the triangle,
else the nearest edge's; a segment-segment distance is the lines' when both closest points are interior, else the
nearest endpoint-segment distance). Pairs within round-off of R (the kernels compute in float32) may fall either
way; every other pair must be in the cache exactly when the oracle says so, and no pair twice."""

import numpy as np
import pytest

import crushfx
from crushfx import runtime
from crushfx.bench.contact import folded_sheet
from crushfx.geometry import ring_springs


def _point_segment(p, a, b):
    ab = b - a
    t = np.clip(np.einsum("ij,ij->i", p - a, ab) / np.maximum(np.einsum("ij,ij->i", ab, ab), 1e-300), 0.0, 1.0)
    return np.linalg.norm(p - (a + t[:, None] * ab), axis=1)


def point_triangle_distance(p, a, b, c):
    """(K,) distances of points p (K, 3) to triangles abc (each (K, 3))."""
    n = np.cross(b - a, c - a)
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    h = np.einsum("ij,ij->i", p - a, n)
    q = p - h[:, None] * n  # p projected on the plane: inside when it is on the inner side of all three edges
    inside = np.ones(len(p), bool)
    for u, v in ((a, b), (b, c), (c, a)):
        inside &= np.einsum("ij,ij->i", np.cross(v - u, q - u), n) >= 0
    edge = np.minimum(np.minimum(_point_segment(p, a, b), _point_segment(p, b, c)), _point_segment(p, c, a))
    return np.where(inside, np.abs(h), edge)


def segment_distance(p1, q1, p2, q2):
    """(K,) distances of segments p1q1 to p2q2 (each (K, 3))."""
    d1, d2, r = q1 - p1, q2 - p2, p1 - p2
    a, e = np.einsum("ij,ij->i", d1, d1), np.einsum("ij,ij->i", d2, d2)
    b, c, f = np.einsum("ij,ij->i", d1, d2), np.einsum("ij,ij->i", d1, r), np.einsum("ij,ij->i", d2, r)
    den = a * e - b * b
    with np.errstate(divide="ignore", invalid="ignore"):
        s, t = (b * f - c * e) / den, (a * f - b * c) / den  # the lines' closest points
    interior = (den > 1e-12 * a * e) & (s > 0) & (s < 1) & (t > 0) & (t < 1)
    s, t = np.where(interior, s, 0.0), np.where(interior, t, 0.0)
    lines = np.linalg.norm(p1 + s[:, None] * d1 - p2 - t[:, None] * d2, axis=1)
    ends = np.minimum.reduce([_point_segment(p1, p2, q2), _point_segment(q1, p2, q2),
                              _point_segment(p2, p1, q1), _point_segment(q2, p1, q1)])
    return np.where(interior, np.minimum(lines, ends), ends)


def _boxes_within(lo_a, hi_a, lo_b, hi_b, r):
    """(A, B) mask: box a and box b (each (., 3)) are within r of each other on every axis."""
    return ((lo_a[:, None] <= hi_b[None] + r) & (hi_a[:, None] >= lo_b[None] - r)).all(axis=2)


def brute_force_pairs(x, rest, tris, edges, r, rings):
    """{(v, t)}, {(e, f)}, and the same sets' pairs within round-off of r, by an O(n^2) search (float64)."""
    n = len(x)
    rest_id = np.unique(rest, axis=0, return_inverse=True)[1].reshape(-1)
    near = set()
    if rings > 0:
        pairs, ring = ring_springs(n, tris, rings)
        near = {(int(i), int(j)) for (i, j), k in zip(pairs, ring, strict=True) if k <= rings}

    def is_near(us, vs):
        return any(rest_id[u] == rest_id[v] or (min(u, v), max(u, v)) in near for u in us for v in vs)

    eps = 64 * np.finfo(np.float32).eps * max(float(np.ptp(x, axis=0).max()), r)
    vt, ee, edge_vt, edge_ee = set(), set(), set(), set()
    tlo, thi = x[tris].min(axis=1), x[tris].max(axis=1)
    for k0 in range(0, n, 256):
        v, t = np.nonzero(_boxes_within(x[k0:k0 + 256], x[k0:k0 + 256], tlo, thi, r))
        v += k0
        dist = point_triangle_distance(x[v], *(x[tris[t, q]] for q in range(3)))
        keep = dist < r + eps  # the filter below is a Python loop: only over the pairs it can matter for
        for vi, ti_, di in zip(v[keep], t[keep], dist[keep], strict=True):
            if not is_near([vi], tris[ti_]):
                (vt if di < r - eps else edge_vt).add((int(vi), int(ti_)))
    elo, ehi = x[edges].min(axis=1), x[edges].max(axis=1)
    for k0 in range(0, len(edges), 256):
        e, f = np.nonzero(_boxes_within(elo[k0:k0 + 256], ehi[k0:k0 + 256], elo, ehi, r))
        e += k0
        e, f = e[e < f], f[e < f]
        dist = segment_distance(*(x[edges[e, q]] for q in range(2)), *(x[edges[f, q]] for q in range(2)))
        keep = dist < r + eps
        for ei, fi, di in zip(e[keep], f[keep], dist[keep], strict=True):
            if not is_near(edges[ei], edges[fi]):
                (ee if di < r - eps else edge_ee).add((int(ei), int(fi)))
    return vt, ee, edge_vt, edge_ee


def assert_detection_matches_brute_force(sim, label):
    c = sim.solver.contact
    c.detect()
    x = c.state.particle_x.to_numpy()[:c.n_live[None]].astype(np.float64)
    tris = c.model.tri_indices.to_numpy()[:c.n_tris[None]]
    edges = c.edge_ends.to_numpy()[:c.n_edges[None]]
    rest = c.rest_x.to_numpy()[:c.n_live[None]]
    vt, ee, edge_vt, edge_ee = brute_force_pairs(x, rest, tris, edges, c.radius, c.filter_rings)
    for kind, found, want, either in (("vt", c.vt_pairs.to_numpy()[:c.n_vt[None]], vt, edge_vt),
                                      ("ee", c.ee_pairs.to_numpy()[:c.n_ee[None]], ee, edge_ee)):
        got = {tuple(int(i) for i in p) for p in found}
        assert len(got) == len(found), f"{label}: {kind} pairs cached twice"
        assert want, f"{label}: no {kind} pairs to compare"
        missed, extra = want - got, got - want - either
        assert not missed and not extra, f"{label} {kind}: {len(missed)} missed {sorted(missed)[:5]}, " \
                                         f"{len(extra)} extra {sorted(extra)[:5]} (of {len(want)})"


@pytest.mark.parametrize("serial", [True, False], ids=["serial", "parallel"])
def test_detection_on_a_folded_sheet_finds_the_brute_force_pairs(make_sim, monkeypatch, serial):
    """A sheet folded onto itself, its layers squeezed to 1.3 thicknesses apart (0.63 R: pairs across the layers are
    well inside R) or 1.8 (0.9 R: jittered by up to 0.3 thicknesses, many straddle it), at rest, jittered and after
    40 steps of falling onto the floor, with and without the ring filter; the parallel (GPU) forms on the CPU too."""
    if not serial:
        monkeypatch.setattr(runtime, "serial_ok", lambda: False)
    rng = np.random.default_rng(5)
    for rings, squeeze in ((0, 0.6), (2, 0.6), (0, 0.85)):
        v, t = folded_sheet(16)
        v[:, 1] = 0.01 + squeeze * (v[:, 1] - 0.01)
        cfg = {"solver": {"dt": 2e-4}, "springs": {"stiffness": 1000.0, "damping": 0.05, "strain_iterations": 0},
               "body": {"mass": 0.25}, "contact": {"self": True, "filter_rings": rings},
               "walls": [{"type": "plane", "point": [0, 0, 0], "normal": [0, 1, 0]}]}
        sim = make_sim(cfg, vertices=v, triangles=t)
        label = f"rings {rings}, layers {squeeze}"
        assert_detection_matches_brute_force(sim, f"{label}, rest")
        d = sim.solver.contact.thickness
        sim.set_positions(v + rng.uniform(-0.3 * d, 0.3 * d, v.shape) / np.sqrt(3))
        assert_detection_matches_brute_force(sim, f"{label}, jittered")
        sim.step(40)
        assert_detection_matches_brute_force(sim, f"{label}, 40 steps")


def test_detection_during_the_can_crush_finds_the_brute_force_pairs(make_sim):
    """The default can, as the press crushes it (frames 2, 4, 6) and crushed (frame 20)."""
    sim = make_sim(crushfx.load_config("configs/can_crush.toml"))
    done = 0
    for frame in (2, 4, 6, 20):
        for _ in range(frame - done):
            sim.step_frame()
        done = frame
        assert_detection_matches_brute_force(sim, f"frame {frame}")


def test_a_box_wider_than_the_grid_allows_grows_the_cells_and_misses_nothing(make_sim):
    """A vertex of the folded sheet dragged 10 cells away: its triangles' and edges' boxes span more cells than a
    query walks (MAX_SPAN), so the detection is made again with larger cells (it used to cut the range and skip the
    cells past it); the pairs are still the brute-force ones, the long edges' included."""
    v, t = folded_sheet(16)
    v[:, 1] = 0.01 + 0.85 * (v[:, 1] - 0.01)
    cfg = {"solver": {"dt": 2e-4}, "springs": {"stiffness": 1000.0, "damping": 0.05, "strain_iterations": 0},
           "body": {"mass": 0.25}, "contact": {"self": True}}
    sim = make_sim(cfg, vertices=v, triangles=t)
    c = sim.solver.contact
    cell = c.cell
    x = v.copy()
    far = np.argmax(x[:, 0])  # a corner of the top layer's free end, dragged back over both layers
    x[far] = x[:, 0].min() - 10 * cell, x[far, 1], x[far, 2]
    sim.set_positions(x)
    assert_detection_matches_brute_force(sim, "dragged vertex")
    assert c.cell > cell
