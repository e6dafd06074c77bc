"""Issue 15: the OBJ files people have load (UV seams, v/vt/vn corners, quads, n-gons, negative indices, groups),
in file order, and a file that cannot be read always says why."""

import re

import numpy as np
import pytest

import crushfx
from crushfx.builder import load_surface
from crushfx.cli import main
from crushfx.errors import MeshError
from crushfx.geometry import cube, is_watertight, load_mesh, triangle_areas
from crushfx.geometry.meshio_io import _one_line

# A unit cube written the way modelling tools write it: 8 positions, 14 texture coordinates (a UV cross with
# seams, so vt != v), 6 normals, v/vt/vn quads in two objects and groups with materials, a pentagon (the top face
# split at an extra vertex), negative (relative) indices, a continued line, comments and smoothing groups.
CUBE = """# exported by a modelling tool
mtllib cube.mtl
o Cube
v 0 0 0
v 1 0 0
v 1 1 0
v 0 1 0
v 0 0 1
v 1 0 1
v 1 1 1
v 0 1 1
vt 0.25 0
vt 0.5 0
vt 0 0.25
vt 0.25 0.25
vt 0.5 0.25
vt 0.75 0.25
vt 1 0.25
vt 0 0.5
vt 0.25 0.5
vt 0.5 0.5
vt 0.75 0.5
vt 1 0.5
vt 0.25 0.75
vt 0.5 0.75
vn 0 0 -1
vn 0 0 1
vn 0 -1 0
vn 0 1 0
vn -1 0 0
vn 1 0 0
g bottom_and_back
usemtl metal
s off
f 1/1/1 4/4/1 3/5/1 2/2/1
f 5/8/2 6/9/2 7/10/2 8/13/2
f 1/3/3 2/4/3 6/9/3 5/8/3
g sides
usemtl paint
s 1
f 1//5 5//5 8//5 4//5
f 2/6 3/7 7/12 6/11
o Lid
v 0.5 1 0.5
f -8/14 -1/14 -2/14 -5/14 -6/14 \\
  -7/14
f 4 3 -1
"""


def expected_triangles() -> np.ndarray:
    quads = [[0, 3, 2, 1], [4, 5, 6, 7], [0, 1, 5, 4], [0, 4, 7, 3], [1, 2, 6, 5]]
    tris = [[q[0], q[j], q[j + 1]] for q in quads for j in (1, 2)]
    hexagon = [1, 8, 7, 4, 3, 2]  # -8 .. -7 with 9 vertices defined: 2, 9, 8, 5, 4, 3 (1-based)
    tris += [[hexagon[0], hexagon[j], hexagon[j + 1]] for j in range(1, 5)]
    return np.array([*tris, [3, 2, 8]])


def test_textured_obj_with_seams_loads_in_file_order(tmp_path):
    path = tmp_path / "cube.obj"
    path.write_text(CUBE)
    v, t = load_mesh(path)
    positions = [[float(x) for x in line.split()[1:]] for line in CUBE.splitlines() if line.startswith("v ")]
    assert np.array_equal(v, positions)  # nothing merged, nothing reordered, no seam vertex added
    assert np.array_equal(t, expected_triangles())
    # every face keeps its winding: the five quads are unit squares, the hexagon's fan covers an area of its own
    assert np.allclose(triangle_areas(v, t)[:10], 0.5)


def seamed_sphere(path, n_lon=24, n_lat=12) -> tuple[int, int]:
    """A UV sphere written like spot.obj: `f v/vt` triangles, one extra texture-coordinate column at the seam and
    extra ones at the poles (so vt outnumbers v), CRLF line ends. Returns (vertices, triangles)."""
    lines, vts = ["o sphere", "g body", "usemtl skin"], []
    lines.append("v 0 1 0")
    for i in range(1, n_lat):
        th = np.pi * i / n_lat
        lines += [f"v {np.sin(th) * np.cos(2 * np.pi * j / n_lon):.6f} {np.cos(th):.6f} "
                  f"{np.sin(th) * np.sin(2 * np.pi * j / n_lon):.6f}" for j in range(n_lon)]
    lines.append("v 0 -1 0")
    for i in range(n_lat + 1):
        vts += [f"vt {j / n_lon:.6f} {1 - i / n_lat:.6f}" for j in range(n_lon + 1)]
    lines += vts

    def v(i, j):  # 1-based position index of ring i (1 .. n_lat - 1), column j (wraps)
        return 2 + (i - 1) * n_lon + j % n_lon

    def vt(i, j):  # 1-based texture index: column n_lon is the seam's copy of column 0
        return 1 + i * (n_lon + 1) + j

    faces = []
    for j in range(n_lon):
        faces.append(f"f 1/{vt(0, j)} {v(1, j + 1)}/{vt(1, j + 1)} {v(1, j)}/{vt(1, j)}")
        last = 2 + (n_lat - 1) * n_lon
        faces.append(f"f {last}/{vt(n_lat, j)} {v(n_lat - 1, j)}/{vt(n_lat - 1, j)} "
                     f"{v(n_lat - 1, j + 1)}/{vt(n_lat - 1, j + 1)}")
        for i in range(1, n_lat - 1):
            a, b, c, d = v(i, j), v(i, j + 1), v(i + 1, j + 1), v(i + 1, j)
            ta, tb, tc, td = vt(i, j), vt(i, j + 1), vt(i + 1, j + 1), vt(i + 1, j)
            faces += [f"f {a}/{ta} {b}/{tb} {c}/{tc}", f"f {a}/{ta} {c}/{tc} {d}/{td}"]
    path.write_bytes(("\r\n".join(lines + faces) + "\r\n").encode())
    return 2 + (n_lat - 1) * n_lon, len(faces)


def test_a_seamed_model_like_spot_runs_through_the_cli(tmp_path, capsys, make_sim):
    path = tmp_path / "spot_like.obj"
    n_v, n_t = seamed_sphere(path)
    text = path.read_text()
    assert text.count("\nvt ") > text.count("\nv ")  # the case meshio 5.3 refuses
    v, t = load_mesh(path)
    assert v.shape == (n_v, 3) and t.shape == (n_t, 3)
    assert np.allclose(np.linalg.norm(v, axis=1), 1.0, atol=1e-5)
    sim = make_sim({"body": {"mesh": str(path)}})
    assert sim.n_particles == n_v and len(sim.arrays.triangles) == n_t and is_watertight(sim.arrays.triangles)
    out = tmp_path / "spot.gif"
    assert main(["configs/bouncy.toml", "--headless", "--frames", "2", "--out", str(out), "--no-progress",
                 "--set", f"body.mesh={path}", "--set", "body.params={}", "--set", "render.width=64",
                 "--set", "render.height=48"]) == 0
    assert out.exists()


@pytest.mark.parametrize("body,why", [
    ("v 0 0 0\nv 1 0\n", r"line 2: a vertex needs x y z"),
    ("v 0 0 0\nv 1 0 zero\n", r"line 2: vertex coordinates are not numbers"),
    ("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 x\n", r"line 4: face corner 'x' is not an index"),
    ("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 0 1 2\n", r"line 4: face index 0 \(OBJ indices count from 1\)"),
    ("v 0 0 0\nv 1 0 0\nv 0 1 0\n# c\nf 1/1 2/2\n", r"line 5: a face needs at least 3 corners"),
    ("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 9\nf 1 2 3\n",
     r"line 4: face index 9 is past the file's 3 vertices \(OBJ indices count from 1\)"),
    ("v 0 0 0\nv 1 0 0\nv 0 1 0\nf -1 -2 -4\n", r"line 4: face index -4 reaches before the first vertex \(3 defined"),
    ("vt 0 0\nvn 0 0 1\n", r"the file has no points"),
    ("v 0 0 0\nv 1 0 0\nl 1 2\n", r"no triangle, quad or polygon cells"),
])
def test_bad_obj_lines_are_named_with_the_reason(tmp_path, body, why):
    path = tmp_path / "bad.obj"
    path.write_text(body)
    with pytest.raises(MeshError, match=rf"^{re.escape(str(path))}: .*{why}"):
        load_mesh(path)


def test_a_face_may_name_a_vertex_defined_further_down(tmp_path):
    """A positive index is absolute (OBJ): a face before its vertices is read, in range once the file is read."""
    path = tmp_path / "late.obj"
    path.write_text("f 1 2 3\nv 0 0 0\nv 1 0 0\nv 0 1 0\n")
    v, t = load_mesh(path)
    assert v.shape == (3, 3) and t.tolist() == [[0, 1, 2]]


def test_the_reason_is_never_empty(tmp_path):
    assert _one_line(ValueError()) == "ValueError, with no message"
    assert _one_line(KeyError("x")) == "KeyError: 'x'"
    for name, data in [("a.ply", b"ply\nformat ascii 1.0\nelement vertex 2\nend_header\n1 2\n"),
                       ("b.vtu", b"<VTKFile>"), ("c.stl", b"solid x\nfacet\n"), ("d.off", b"OFF\n3 1 0\n1 2\n")]:
        path = tmp_path / name
        path.write_bytes(data)
        with pytest.raises(MeshError) as err:
            load_mesh(path)
        message = str(err.value)
        assert message.startswith(str(path)) and "()" not in message and "\n" not in message
        assert len(message) > len(str(path)) + 10, message


def test_a_loaded_mesh_is_sized_by_its_triangles_not_its_unused_points(tmp_path):
    """body.fit takes the box of the triangles' corners: two unused points 5 m away (free particles) move with the
    body but do not size it (the unit cube came out 0.033 m instead of body.size)."""
    v, t = cube(2)
    far = np.array([[5.0, 5.0, 5.0], [6.0, 6.0, 6.0]])
    path = tmp_path / "unused.obj"
    sliver = [[0, 0, len(v) + 1]]  # a triangle of repeated corners, which the builder drops, reaching a far point
    path.write_text("".join(f"v {a} {b} {c}\n" for a, b, c in np.vstack([v, far]))
                    + "".join(f"f {a + 1} {b + 1} {c + 1}\n" for a, b, c in [*t, *sliver]))
    cfg = crushfx.load_config({"body": {"mesh": str(path), "size": 0.2, "position": [0.0, 1.0, 0.0]}})
    x, tris = load_surface(cfg)
    body = x[np.unique(t)]
    assert np.allclose(body.max(axis=0) - body.min(axis=0), 0.2)
    assert np.allclose(0.5 * (body.max(axis=0) + body.min(axis=0)), [0.0, 1.0, 0.0])
    assert len(x) == len(v) + 2 and np.allclose(x[-1] - x[-2], 0.2)  # the free points at the body's scale


def test_off_files_with_quads_polygons_and_colours_load(tmp_path):
    """OFF as modelling tools and shape benchmarks write it: quads and n-gons (meshio 5.3 reads triangles only and
    exits: "no reader accepts its contents"), COFF's vertex colours, a face colour, comments, the counts on the
    header's line. Fan-triangulated in file order; a file shorter than its counts says so."""
    cube_off = """COFF 8 7 0  # a unit cube: five quads and the top as two triangles
0 0 0 255 0 0 255
1 0 0 255 0 0 255
1 1 0 255 0 0 255
0 1 0 255 0 0 255
0 0 1 0 255 0 255
1 0 1 0 255 0 255
1 1 1 0 255 0 255
0 1 1 0 255 0 255
4 0 3 2 1
4 0 1 5 4 0.5 0.5 0.5
4 1 2 6 5
4 2 3 7 6
4 3 0 4 7
3 4 5 6
3 4 6 7
"""
    path = tmp_path / "cube.off"
    path.write_text(cube_off)
    v, t = load_mesh(path)
    assert v.shape == (8, 3) and len(t) == 12 and is_watertight(t)
    assert np.isclose(triangle_areas(v, t).sum(), 6.0)
    assert t[:2].tolist() == [[0, 3, 2], [0, 2, 1]]  # the first quad, fanned keeping its winding
    pentagon = tmp_path / "pentagon.off"
    pentagon.write_text("OFF\n# a comment line\n5 1 0\n0 0 0\n1 0 0\n1.5 1 0\n0.5 1.5 0\n-0.5 1 0\n5 0 1 2 3 4\n")
    v, t = load_mesh(pentagon)
    assert t.tolist() == [[0, 1, 2], [0, 2, 3], [0, 3, 4]]
    short = tmp_path / "short.off"
    short.write_text("OFF\n4 2 0\n0 0 0\n1 0 0\n0 1 0\n0 0 1\n3 0 1 2\n")
    with pytest.raises(MeshError, match=r"short\.off: the file ends after 1 faces \(its size line gives 4 vertices "
                                        r"and 2 faces\)"):
        load_mesh(short)
    four = tmp_path / "four.off"
    four.write_text("C4OFF\n3 1 0\n0 0 0 1 0 0 0 1\n1 0 0 1 0 0 0 1\n0 1 0 1 0 0 0 1\n3 0 1 2\n")
    with pytest.raises(MeshError, match=r"four\.off: line 1: C4OFF OFF is not read \(only ASCII 3D OFF\)"):
        load_mesh(four)  # its w coordinates would have been taken for colours
    two = tmp_path / "two.off"
    two.write_text("OFF\n3 1 0\n0 0 0\n1 0 0\n0 1 0\n2 0 1\n")
    with pytest.raises(MeshError, match=r"two\.off: line 6: a face needs a corner count >= 3"):
        load_mesh(two)
