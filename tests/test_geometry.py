"""Tests of crushfx.geometry (numpy only): primitives, welding, topology, springs, I/O, subdivision, placement."""

from __future__ import annotations

import time
from collections import deque

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from crushfx.errors import MeshError
from crushfx.geometry import (
    PRIMITIVES,
    boundary_edges,
    can,
    catmull_clark,
    catmull_clark_vertices,
    csr_adjacency,
    cube,
    drop_degenerate,
    fit,
    icosphere,
    is_watertight,
    load_mesh,
    lumped_masses,
    make_primitive,
    place,
    quads_to_triangles,
    ring_springs,
    save_mesh,
    seamless_normals,
    sheet,
    triangle_areas,
    unique_edges,
    uv_sphere,
    vertex_normals,
    weld,
    weld_triangles,
)


def welded(mesh):
    """(points, triangles in points, vertex_to_point) of a display mesh."""
    v, t = mesh
    p, v2p = weld(v)
    return p, weld_triangles(t, v2p), v2p


# ---------------------------------------------------------------- primitives


@pytest.mark.parametrize("n", [2, 3, 5, 10])
def test_cube_counts_and_welding(n):
    v, t = cube(n)
    assert v.shape == (6 * n * n, 3) and v.dtype == np.float64
    assert t.shape == (12 * (n - 1) ** 2, 3) and t.dtype == np.int64
    p, tp, _ = welded((v, t))
    assert len(p) == 6 * n * n - 12 * n + 8
    assert is_watertight(tp)
    assert not is_watertight(t)  # the display mesh has duplicated edge vertices, so it is open
    assert np.allclose(np.abs(v).max(axis=0), 0.5)


def test_cube2_is_unity_cube():
    v, t = cube(2)
    assert len(v) == 24 and len(t) == 12
    assert len(weld(v)[0]) == 8


@pytest.mark.parametrize("name", sorted(PRIMITIVES))
def test_primitives_closed_outward_and_clean(name):
    v, t = make_primitive(name, {})
    p, tp, _ = welded((v, t))
    kept, dropped = drop_degenerate(p, tp)
    assert dropped == 0
    assert triangle_areas(p, tp).min() > 0
    nrm = vertex_normals(p, tp)
    if name == "sheet":
        assert np.allclose(nrm, [0.0, 1.0, 0.0])
        assert np.all(v[:, 1] == 0.0)
        assert len(boundary_edges(tp)) == 2 * (32 - 1) * 2
        return
    assert is_watertight(tp)
    # Signed volume (divergence theorem) is positive only for outward winding.
    a, b, c = p[tp[:, 0]], p[tp[:, 1]], p[tp[:, 2]]
    assert np.einsum("ij,ij->i", a, np.cross(b, c)).sum() / 6.0 > 0
    if name != "can":  # the can's recessed lids are concave, the other solids star-shaped about the origin
        assert np.all(np.einsum("ij,ij->i", nrm, p) > 0)


def test_cube_outward_normals():
    p, tp, _ = welded(cube(6))
    assert np.all(np.einsum("ij,ij->i", vertex_normals(p, tp), p) > 0)


def test_uv_sphere_seam_and_seamless_normals():
    v, t = uv_sphere()
    p, tp, v2p = welded((v, t))
    assert len(p) < len(v)
    assert len(p) == 2 + (16 - 1) * 32  # one point per pole, one per ring column
    assert is_watertight(tp)
    nd = seamless_normals(v2p, p, tp)
    assert nd.shape == v.shape
    # Display vertices sharing a point get exactly the same normal.
    first = np.zeros(len(p), dtype=np.int64)
    first[v2p[::-1]] = np.arange(len(v))[::-1]
    assert np.array_equal(nd, nd[first[v2p]])
    radial = v / np.linalg.norm(v, axis=1, keepdims=True)
    angle = np.degrees(np.arccos(np.clip(np.einsum("ij,ij->i", nd, radial), -1, 1)))
    assert angle.max() < 5.0
    # The unwelded normals differ across the seam: that is the bug seamless normals fix.
    raw = vertex_normals(v, t)
    assert not np.allclose(raw, nd, atol=1e-3)


def test_icosphere_welded():
    v, t = icosphere(radius=0.5, subdivisions=2)
    assert v.shape == (162, 3) and t.shape == (320, 3)
    assert len(weld(v)[0]) == len(v)
    assert np.allclose(np.linalg.norm(v, axis=1), 0.5)
    assert is_watertight(t)


def test_can_shape():
    v, t = can(radius=0.033, height=0.122, rim=0.004)
    assert np.isclose(np.abs(v[:, 1]).max(), 0.061)
    assert np.isclose(np.linalg.norm(v[:, [0, 2]], axis=1).max(), 0.033)
    lid = v[np.linalg.norm(v[:, [0, 2]], axis=1) < 0.02]  # lid centres sit rim below the ends
    assert np.isclose(np.abs(lid[:, 1]).max(), 0.061 - 0.004)


# ---------------------------------------------------------------- make_primitive errors


@pytest.mark.parametrize(
    ("name", "params", "needle"),
    [
        ("teapot", {}, "teapot"),
        ("cube", {"radius": 1.0}, "radius"),
        ("cube", {"n": 1}, "'n'"),
        ("cube", {"n": 2.5}, "'n'"),
        ("cube", {"n": "ten"}, "'n'"),
        ("cube", {"size": float("nan")}, "'size'"),
        ("cube", {"size": -1.0}, "'size'"),
        ("icosphere", {"subdivisions": 9}, "subdivisions"),
        ("can", {"rim": 0.05}, "rim"),
    ],
)
def test_make_primitive_errors(name, params, needle):
    with pytest.raises(MeshError, match=needle) as err:
        make_primitive(name, params)
    assert "\n" not in str(err.value)


def test_make_primitive_lists_valid_choices():
    with pytest.raises(MeshError, match="sheet"):
        make_primitive("teapot", {})
    with pytest.raises(MeshError, match="size"):
        make_primitive("cube", {"radius": 1.0})


def test_make_primitive_too_many_vertices_fails_before_allocating():
    t0 = time.perf_counter()
    with pytest.raises(MeshError, match="600,000,000,000,000"):
        make_primitive("cube", {"n": 10**7})
    assert time.perf_counter() - t0 < 0.5


# ---------------------------------------------------------------- welding


def test_weld_straddling_cell_boundaries_and_order():
    rng = np.random.default_rng(1)
    base = rng.random((500, 3))
    jitter = base + rng.normal(scale=1e-9, size=base.shape)
    p, v2p = weld(np.concatenate([base, jitter]), tol=1e-6)
    assert len(p) == 500
    assert np.array_equal(v2p, np.tile(np.arange(500), 2))
    assert np.array_equal(p, base)  # first occurrence keeps its exact coordinates
    # Two vertices 2e-5 apart on either side of the cell boundary x = 0.5 (cell side = tol = 1e-3) still merge;
    # a chain of links closer than tol merges transitively.
    v = np.array([[0.0, 0, 0], [0.5 - 1e-5, 0, 0], [0.5 + 1e-5, 0, 0], [1, 1, 1], [0.5 + 9e-4, 0, 0]])
    assert np.array_equal(weld(v, tol=1e-3)[1], [0, 1, 1, 2, 1])


# ---------------------------------------------------------------- topology


def test_piece_slots_rank_the_pieces_by_size():
    """geometry.piece_slots (self-contact's pieces): the connected parts over the triangles, the largest in slot 0,
    the smallest sharing the last slot; a vertex in no triangle is a piece of its own."""
    from crushfx.geometry.topology import piece_slots

    v, t = sheet(0.1, 0.1, 4, 4)  # 16 vertices, 18 triangles
    small = np.array([[0, 1, 2]])
    tris = np.vstack([small + 16, t, small + 19])  # a triangle, the sheet, another triangle; vertex 22 alone
    slots = piece_slots(23, tris, 8)
    assert np.all(slots[:16] == 0) and slots.dtype == np.int32
    assert sorted({int(slots[16]), int(slots[19]), int(slots[22])}) == [1, 2, 3]
    assert len(set(slots[16:19])) == 1 and len(set(slots[19:22])) == 1
    two = piece_slots(23, tris, 2)
    assert np.all(two[:16] == 0) and np.all(two[16:] == 1)
    assert np.all(piece_slots(16, t, 8) == 0)


def test_same_point_ids_match_equal_rows_exactly():
    """geometry.same_point_ids (self-contact's "same vertex" filter, a crack's two faces): two rows get one id exactly
    when they are equal, -0.0 and 0.0 alike: the same partition as np.unique over rows, whatever the order."""
    from crushfx.geometry.topology import same_point_ids

    rng = np.random.default_rng(3)
    p = rng.standard_normal((60, 3))
    p = np.vstack([p, p[[5, 7, 7]], p[:1] + np.array([0.0, 0.0, 1e-15])])  # copies, and a row 1e-15 off row 0
    p[10], p[11] = [0.0, 1.0, 2.0], [-0.0, 1.0, 2.0]
    ids = same_point_ids(p)
    want = np.unique(p, axis=0, return_inverse=True)[1].reshape(-1)  # compares values: -0.0 == 0.0
    assert ids.shape == (len(p),)
    np.testing.assert_array_equal(ids[:, None] == ids[None, :], want[:, None] == want[None, :])
    assert ids[10] == ids[11] and ids[5] == ids[60] and ids[7] == ids[61] == ids[62] and ids[0] != ids[63]
    assert len(same_point_ids(np.zeros((0, 3)))) == 0


def test_drop_degenerate():
    p = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [2, 0, 0], [1, 1, 0]], dtype=float)
    t = np.array([[0, 1, 2], [0, 0, 1], [0, 1, 3], [2, 1, 0], [1, 4, 2], [1, 2, 0]])
    kept, dropped = drop_degenerate(p, t)
    # repeated index (row 1), zero area (0,1,3 are collinear), two duplicates of row 0 (any winding)
    assert dropped == 4
    assert np.array_equal(kept, [[0, 1, 2], [1, 4, 2]])
    # every point at one place: no triangle has an area (the bounding box is 0, the tolerance falls back to 1 m)
    kept, dropped = drop_degenerate(np.ones((3, 3)), [[0, 1, 2]])
    assert dropped == 1 and kept.shape == (0, 3)


def test_unique_edges_and_csr():
    t = np.array([[0, 1, 2], [2, 1, 3]])
    e = unique_edges(t)
    assert np.array_equal(e, [[0, 1], [0, 2], [1, 2], [1, 3], [2, 3]])
    off, nb, pi = csr_adjacency(4, e)
    assert np.array_equal(off, [0, 2, 5, 8, 10])
    assert np.array_equal(nb[off[1] : off[2]], [0, 2, 3])
    assert np.all(np.sort(e[pi], axis=1) == np.sort(np.stack([np.repeat(np.arange(4), np.diff(off)), nb], 1), axis=1))
    assert np.array_equal(boundary_edges(t), [[0, 1], [0, 2], [1, 3], [2, 3]])


def bfs_ring_pairs(n, triangles, rings):
    """Oracle: {(i, j): distance} for i < j with graph distance 1..rings, by plain BFS from each point."""
    adj = [set() for _ in range(n)]
    for a, b, c in triangles.tolist():
        adj[a] |= {b, c}
        adj[b] |= {a, c}
        adj[c] |= {a, b}
    out = {}
    for s in range(n):
        dist = {s: 0}
        queue = deque([s])
        while queue:
            u = queue.popleft()
            if dist[u] == rings:
                continue
            for w in adj[u]:
                if w not in dist:
                    dist[w] = dist[u] + 1
                    queue.append(w)
        out.update({(s, j): d for j, d in dist.items() if j > s})
    return out


@pytest.mark.parametrize("mesh", ["cube", "sheet"])
@pytest.mark.parametrize("rings", [1, 2, 3])
def test_ring_springs_against_bfs(mesh, rings):
    if mesh == "cube":
        p, tp, _ = welded(cube(3))
    else:
        p, tp = sheet(nx=7, nz=5)
    pairs, ring = ring_springs(len(p), tp, rings)
    assert pairs.dtype == np.int64 and ring.dtype == np.int8
    assert np.all(pairs[:, 0] < pairs[:, 1])
    assert len(np.unique(pairs, axis=0)) == len(pairs)
    assert np.array_equal(pairs[ring == 1], unique_edges(tp))
    oracle = bfs_ring_pairs(len(p), tp, rings)
    got = {(int(i), int(j)): int(r) for (i, j), r in zip(pairs, ring, strict=True)}
    assert got == oracle
    for k in range(1, rings + 1):
        assert np.count_nonzero(ring == k) == sum(1 for d in oracle.values() if d == k)


def test_ring_springs_large_mesh_is_fast():
    v, t = sheet(nx=300, nz=300)
    t0 = time.perf_counter()
    pairs, ring = ring_springs(len(v), t, 2)
    assert time.perf_counter() - t0 < 3.0
    assert np.count_nonzero(ring == 1) == len(unique_edges(t))


def test_lumped_masses():
    p, t = sheet(nx=9, nz=9)
    for mode in ("uniform", "area"):
        m = lumped_masses(p, t, 2.5, mode)
        assert m.shape == (81,) and np.isclose(m.sum(), 2.5) and np.all(m > 0)
    m = lumped_masses(p, t, 2.5, "area").reshape(9, 9)
    corner, edge, interior = m[0, 0], m[0, 4], m[4, 4]
    assert corner < edge < interior
    # A point with no triangle still gets mass.
    p2 = np.concatenate([p, [[5.0, 5.0, 5.0]]])
    m2 = lumped_masses(p2, t, 1.0, "area")
    assert m2[-1] > 0 and np.isclose(m2.sum(), 1.0)
    with pytest.raises(MeshError, match="distribution"):
        lumped_masses(p, t, 1.0, "volume")


# ---------------------------------------------------------------- I/O


@pytest.mark.parametrize("ext", [".ply", ".obj", ".vtu", ".stl", ".off"])
def test_save_load_round_trip(tmp_path, ext):
    v, t = icosphere(subdivisions=1)
    path = tmp_path / f"ball{ext}"
    save_mesh(path, v, t)
    v2, t2 = load_mesh(path)
    assert v2.dtype == np.float64 and t2.dtype == np.int64
    if ext == ".stl":  # STL stores float32 triangle soup; compare after welding
        p2, v2p = weld(v2)
        assert len(p2) == len(v) and np.allclose(np.sort(p2, axis=0), np.sort(v, axis=0), atol=1e-6)
        assert len(t2) == len(t)
        return
    assert np.allclose(v2, v) and np.array_equal(t2, t)
    assert [f.name for f in tmp_path.iterdir()] == [path.name]  # no temporary file left behind


def test_save_unsupported_extension(tmp_path):
    with pytest.raises(MeshError, match="unsupported"):
        save_mesh(tmp_path / "x.xyz", *cube(2))


def test_load_quads_polygons_and_parts(tmp_path):
    path = tmp_path / "quads.obj"
    path.write_text("v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nv 0 0 1\nv 1 0 1\nv 1 1 1\nf 1 2 3 4\nf 5 6 7\n")
    v, t = load_mesh(path)
    assert v.shape == (7, 3)
    assert len(t) == 3
    assert np.isclose(triangle_areas(v, t).sum(), 1.5)
    assert np.array_equal(np.sort(t[:2].ravel()), [0, 0, 1, 2, 2, 3])


def test_load_errors(tmp_path):
    missing = tmp_path / "nope.obj"
    with pytest.raises(MeshError, match="nope.obj"):
        load_mesh(missing)
    bad_index = tmp_path / "bad_index.off"
    bad_index.write_text("OFF\n3 1 0\n0 0 0\n1 0 0\n0 1 0\n3 0 1 7\n")
    with pytest.raises(MeshError, match=r"bad_index\.off.*indices"):
        load_mesh(bad_index)
    nan = tmp_path / "nan.obj"
    nan.write_text("v 0 0 0\nv nan 0 0\nv 0 1 0\nf 1 2 3\n")
    with pytest.raises(MeshError, match=r"nan\.obj.*non-finite"):
        load_mesh(nan)
    points_only = tmp_path / "points.obj"
    points_only.write_text("v 0 0 0\nv 1 0 0\n")
    with pytest.raises(MeshError, match=r"points\.obj"):
        load_mesh(points_only)


_HEADERS = [b"", b"ply\n", b"ply\nformat ascii 1.0\nelement vertex 3\n", b"solid x\n", b"OFF\n", b"v 1 2 3\nf 1 2 3\n"]


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(
    ext=st.sampled_from([".obj", ".ply", ".stl", ".off"]),
    header=st.sampled_from(_HEADERS),
    body=st.binary(min_size=0, max_size=400),
)
def test_load_random_bytes_raises_mesh_error(tmp_path, ext, header, body):
    path = tmp_path / f"junk{ext}"
    path.write_bytes(header + body)
    try:
        v, t = load_mesh(path)
    except MeshError as err:
        assert str(err).startswith(str(path))
        assert "\n" not in str(err)
    else:  # random bytes that happen to parse must still be a valid mesh
        assert np.all(np.isfinite(v)) and t.min() >= 0 and t.max() < len(v)


# ---------------------------------------------------------------- subdivision


def test_catmull_clark_face_counts():
    p, tp, _ = welded(cube(3))
    q1p, q1 = catmull_clark(p, tp, 1)
    assert q1.shape == (3 * len(tp), 4)
    q2p, q2 = catmull_clark(p, tp, 2)
    assert q2.shape == (12 * len(tp), 4)
    quads = np.array([[0, 1, 2, 3]])
    square = np.array([[0, 0, 0], [1, 0, 0], [1, 0, -1], [0, 0, -1]], dtype=float)
    assert catmull_clark(square, quads, 1)[1].shape == (4, 4)
    mixed_p = np.concatenate([square, [[2.0, 0, 0]]])
    mp, mq = catmull_clark(mixed_p, [quads, np.array([[1, 4, 2]])], 1)
    assert mq.shape == (7, 4)
    assert len(quads_to_triangles(mq)) == 14


def test_catmull_clark_cube_rounds_and_stays_closed():
    p, tp, _ = welded(cube(3))
    spreads = []
    for it in range(4):
        q_p, q = catmull_clark(p, tp, it) if it else (p, None)
        r = np.linalg.norm(q_p, axis=1)
        spreads.append(r.std() / r.mean())
        assert np.all(np.abs(q_p) <= 0.5 + 1e-12)
        if it:
            tri = quads_to_triangles(q)
            assert is_watertight(tri)
            assert np.all(np.einsum("ij,ij->i", vertex_normals(q_p, tri), q_p) > 0)  # winding kept
    assert all(b < a for a, b in zip(spreads, spreads[1:], strict=False))


def test_catmull_clark_sheet_stays_flat():
    v, t = sheet(nx=6, nz=5)
    q_p, q = catmull_clark(v, t, 2)
    assert np.all(q_p[:, 1] == 0.0)
    assert np.allclose(q_p[:, [0, 2]].min(axis=0), -0.5) and np.allclose(q_p[:, [0, 2]].max(axis=0), 0.5)
    assert np.allclose(vertex_normals(q_p, quads_to_triangles(q)), [0, 1, 0])


def test_catmull_clark_is_fast():
    p, tp, _ = welded(cube(12))
    t0 = time.perf_counter()
    q_p, q = catmull_clark(p, tp, 3)
    assert len(q) >= 50_000
    assert time.perf_counter() - t0 < 3.0


# ---------------------------------------------------------------- placement


def test_fit_and_place():
    v, _ = can()
    out = fit(v, 2.0, (1.0, 2.0, 3.0), (30.0, 45.0, 10.0))
    lo, hi = out.min(axis=0), out.max(axis=0)
    assert np.isclose((hi - lo).max(), 2.0)
    assert np.allclose(0.5 * (lo + hi), [1.0, 2.0, 3.0])
    v, _ = cube(2)
    moved = place(v, 2.0, (0.0, 1.0, 0.0), (0.0, 90.0, 0.0))
    assert np.allclose(moved.mean(axis=0), [0.0, 1.0, 0.0])
    assert np.allclose(np.abs(moved - [0, 1, 0]).max(axis=0), 1.0)
    with pytest.raises(MeshError, match="size"):
        fit(v, 0.0, (0, 0, 0))


@pytest.mark.parametrize("make", [lambda: make_primitive("sheet", {"nx": 5, "nz": 4}),
                                  lambda: make_primitive("icosphere", {"subdivisions": 1})])
def test_catmull_clark_vertices_counts_what_catmull_clark_makes(make):
    """body.subdivide is checked against MAX_VERTICES by this count, before subdividing: an open sheet (boundary
    edges) and a closed icosphere, 1-3 iterations."""
    v, t = make()
    for iterations in (1, 2, 3):
        assert catmull_clark_vertices(len(v), t, iterations) == len(catmull_clark(v, t, iterations)[0])
