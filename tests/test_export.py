"""Issue 15: exports that open in Blender and Houdini. One time-sampled USD file (read back with pxr), PC2 / MDD
point caches (read back by the small readers here) with their rest OBJ, all equal to the per-frame PLY export;
fracture's changing topology in USD; a run stopped by Ctrl-C leaves a valid USD file of the frames so far."""

import json
import os
import signal
import struct
import subprocess
import sys
import time
from pathlib import Path

import imageio.v3 as iio
import meshio
import numpy as np
import pytest
from pxr import Usd, UsdGeom, UsdUtils

import crushfx
from crushfx import cli
from crushfx.cli import main
from crushfx.export import EXPORT_FORMATS, open_exporter
from crushfx.geometry import load_mesh

# one worker runs this module under pytest-xdist (make test): its module-scoped fixture is made once
pytestmark = pytest.mark.xdist_group("export")

ROOT = Path(__file__).resolve().parent.parent
SMALL = ["--headless", "--no-progress", "--set", "render.width=96", "--set", "render.height=64"]
FRAMES = 3


def f32_close(a, b, scale=1.0) -> bool:
    """Equal to float32 rounding of coordinates of magnitude ``scale`` (m)."""
    return np.allclose(a, b, rtol=0.0, atol=4 * np.finfo(np.float32).eps * scale)


def usd_errors(path) -> list[str]:
    """Errors from pxr's checkers: UsdUtils.ComplianceChecker where this usd-core has it (it was replaced by the
    UsdValidation framework, which runs the same checks, in the newest releases), and every registered
    UsdValidation validator. At least one of the two must run."""
    errors, ran = [], 0
    if hasattr(UsdUtils, "ComplianceChecker"):
        checker = UsdUtils.ComplianceChecker()
        checker.CheckCompliance(str(path))
        errors += list(checker.GetErrors()) + list(checker.GetFailedChecks())
        ran += 1
    try:
        from pxr import UsdValidation
    except ImportError:
        UsdValidation = None
    if UsdValidation is not None:
        context = UsdValidation.ValidationContext(UsdValidation.ValidationRegistry().GetOrLoadAllValidators())
        errors += [e.GetMessage() for e in context.Validate(Usd.Stage.Open(str(path)))
                   if e.GetType() == UsdValidation.ValidationErrorType.Error]
        ran += 1
    assert ran, "no USD compliance checker in this usd-core"
    return errors


def read_pc2(path: Path) -> tuple[dict, np.ndarray]:
    """A PC2 reader after Blender's: the 32-byte little-endian header, then (samples, points, 3) float32."""
    data = path.read_bytes()
    magic, version, points, start, rate, samples = struct.unpack("<12siiffi", data[:32])
    assert len(data) == 32 + samples * points * 12
    header = {"magic": magic, "version": version, "points": points, "start": start, "rate": rate, "samples": samples}
    return header, np.frombuffer(data, "<f4", offset=32).reshape(samples, points, 3)


def read_mdd(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """An MDD reader: big-endian frames, points, frame times (s); then (frames, points, 3) float32."""
    data = path.read_bytes()
    frames, points = struct.unpack(">ii", data[:8])
    assert len(data) == 8 + 4 * frames + frames * points * 12
    times = np.frombuffer(data, ">f4", count=frames, offset=8)
    return times, np.frombuffer(data, ">f4", offset=8 + 4 * frames).reshape(frames, points, 3)


@pytest.fixture(scope="module")
def can_runs(tmp_path_factory):
    """The default scene (a can, a floor and a moving press), FRAMES frames exported as PLY, USDA, PC2 and MDD in
    one run (``--export-format ply,usda,pc2,mdd``): (the export folder, the PLY meshes, the trace's times)."""
    base = tmp_path_factory.mktemp("can")
    out = base / "all"
    assert main(["configs/can_crush.toml", *SMALL, "--frames", str(FRAMES), "--out", str(base / "can.gif"),
                 "--export", str(out), "--export-format", "ply,usda,pc2,mdd", "--trace", str(base / "t.jsonl")]) == 0
    # every format's files side by side, nothing partial left
    assert sorted(p.name for p in out.iterdir()) == sorted([f"frame_{k:05d}.ply" for k in range(FRAMES)] + [
        f"can_crush.{ext}" for ext in ("usda", "pc2", "mdd", "obj")])
    plys = [meshio.read(out / f"frame_{k:05d}.ply") for k in range(FRAMES)]
    times = [json.loads(r)["time"] for r in (base / "t.jsonl").read_text().splitlines()]
    return out, plys, times


def test_the_usd_checkers_catch_a_stage_without_its_metadata(tmp_path):
    """The checkers used below are not vacuous: a mesh with no default prim, up axis or units is reported."""
    stage = Usd.Stage.CreateNew(str(tmp_path / "bare.usda"))
    UsdGeom.Mesh.Define(stage, "/Bare")
    stage.Save()
    assert len(usd_errors(tmp_path / "bare.usda")) >= 1


def test_cli_and_exporters_agree_on_the_formats():
    assert cli.EXPORT_FORMATS == EXPORT_FORMATS


def test_usd_points_equal_the_ply_export_at_every_frame(can_runs):
    base, plys, times = can_runs
    path = base / "can_crush.usda"
    stage = Usd.Stage.Open(str(path))
    fps = crushfx.load_config("configs/can_crush.toml").render.fps
    assert stage.GetTimeCodesPerSecond() == fps and stage.GetFramesPerSecond() == fps
    assert stage.GetRootLayer().HasTimeCodesPerSecond() and stage.GetRootLayer().HasFramesPerSecond()
    assert (stage.GetStartTimeCode(), stage.GetEndTimeCode()) == (0, FRAMES - 1)
    assert UsdGeom.GetStageUpAxis(stage) == UsdGeom.Tokens.y and UsdGeom.GetStageMetersPerUnit(stage) == 1.0
    assert stage.GetDefaultPrim().GetPath() == "/can_crush"
    body = UsdGeom.Mesh(stage.GetPrimAtPath("/can_crush/Body"))
    points, extent = body.GetPointsAttr(), body.GetExtentAttr()
    assert points.GetTimeSamples() == extent.GetTimeSamples() == list(range(FRAMES))
    strain = UsdGeom.PrimvarsAPI(body).GetPrimvar("plasticStrain")
    color = body.GetDisplayColorPrimvar()
    assert strain.GetInterpolation() == color.GetInterpolation() == UsdGeom.Tokens.vertex
    assert strain.GetAttr().GetTimeSamples() == color.GetAttr().GetTimeSamples() == list(range(FRAMES))
    assert not body.GetFaceVertexIndicesAttr().GetTimeSamples()  # no fracture: one topology
    indices = np.asarray(body.GetFaceVertexIndicesAttr().Get())
    assert np.array_equal(indices.reshape(-1, 3), plys[0].cells_dict["triangle"])
    assert set(np.asarray(body.GetFaceVertexCountsAttr().Get())) == {3}
    base_color = np.asarray(crushfx.load_config("configs/can_crush.toml").render.color)
    for k, ply in enumerate(plys):
        p = np.asarray(points.Get(k))
        assert p.dtype == np.float32 and f32_close(p, ply.points, scale=0.2), k
        assert np.allclose(np.asarray(extent.Get(k)), [p.min(axis=0), p.max(axis=0)])
        s, c = np.asarray(strain.Get(k)), np.asarray(color.Get(k))
        assert s.shape == (len(p),) and c.shape == (len(p), 3)
        assert np.allclose(c[s == 0], base_color, atol=1e-6)  # unstrained vertices: the body's colour
    assert body.GetSubdivisionSchemeAttr().Get() == UsdGeom.Tokens.none
    # walls: the floor stands still, the press moves down with the scene's velocity
    floor = UsdGeom.Mesh(stage.GetPrimAtPath("/can_crush/Walls/Wall0"))
    press = UsdGeom.Mesh(stage.GetPrimAtPath("/can_crush/Walls/Press1"))
    assert not floor.GetPointsAttr().GetTimeSamples() and np.allclose(np.asarray(floor.GetPointsAttr().Get())[:, 1], 0)
    assert press.GetPointsAttr().GetTimeSamples() == list(range(FRAMES))
    wall = crushfx.load_config("configs/can_crush.toml").walls[1]
    assert wall.type == "press" and times[-1] * abs(wall.velocity[1]) < wall.travel  # still on its way down
    for k, t in enumerate(times):
        y = np.asarray(press.GetPointsAttr().Get(k))[:, 1]
        assert np.allclose(y, wall.point[1] + wall.velocity[1] * t, atol=1e-6), (k, y, t)
    assert usd_errors(path) == []


def test_point_caches_round_trip_in_the_rest_mesh_order(can_runs):
    base, plys, times = can_runs
    header, pc2 = read_pc2(base / "can_crush.pc2")
    n = len(plys[0].points)
    assert header == {"magic": b"POINTCACHE2\0", "version": 1, "points": n, "start": 0.0, "rate": 1.0,
                      "samples": FRAMES}
    mdd_times, mdd = read_mdd(base / "can_crush.mdd")
    assert mdd.shape == (FRAMES, n, 3)
    # playback seconds, frame / render.fps, as USD, PC2 and Blender's own MDD writer time frames (here also the
    # simulated time: xpbd plays the can in real time; an explicit scene's slow motion is not in the cache's clock)
    fps = crushfx.load_config("configs/can_crush.toml").render.fps
    assert np.allclose(mdd_times, np.arange(FRAMES) / fps, rtol=1e-6)
    for k, ply in enumerate(plys):
        assert f32_close(pc2[k], ply.points, 0.2) and f32_close(mdd[k], ply.points, 0.2), k
    # the rest mesh both caches share: the same vertices in the same order, and the same triangles
    rest_v, rest_t = load_mesh(base / "can_crush.obj")
    assert len(rest_v) == n and np.array_equal(rest_t, plys[0].cells_dict["triangle"])
    assert f32_close(rest_v, pc2[0], 0.2)  # frame 0 is the body at rest, vertex for vertex


def test_usd_fracture_topology_is_time_sampled_and_valid(tmp_path):
    """The glass pane cracks from its first frames: the topology has several samples, the vertex count grows,
    and at every frame every face index is a valid point of that frame."""
    out = tmp_path / "usd"
    assert main(["configs/glass_pane.toml", *SMALL, "--frames", "4", "--set", "body.params.nx=11",
                 "--set", "body.params.nz=11", "--out", str(tmp_path / "g.gif"), "--export", str(out),
                 "--export-format", "usd", "--trace", str(tmp_path / "t.jsonl")]) == 0
    fractures = [json.loads(r)["fractures"] for r in (tmp_path / "t.jsonl").read_text().splitlines()]
    assert fractures[-1] > fractures[0]
    path = out / "glass_pane.usd"
    stage = Usd.Stage.Open(str(path))
    body = UsdGeom.Mesh(stage.GetPrimAtPath("/glass_pane/Body"))
    samples = body.GetFaceVertexIndicesAttr().GetTimeSamples()
    assert len(samples) > 1 and samples == body.GetFaceVertexCountsAttr().GetTimeSamples()
    counts = []
    for k in range(4):
        p = np.asarray(body.GetPointsAttr().Get(k))
        idx = np.asarray(body.GetFaceVertexIndicesAttr().Get(k))
        fvc = np.asarray(body.GetFaceVertexCountsAttr().Get(k))
        assert idx.min() >= 0 and idx.max() < len(p) and fvc.sum() == len(idx), k
        assert len(np.asarray(UsdGeom.PrimvarsAPI(body).GetPrimvar("plasticStrain").Get(k))) == len(p)
        counts.append(len(p))
    assert counts[-1] > counts[0]
    first, last = (np.asarray(body.GetFaceVertexIndicesAttr().Get(t)) for t in (samples[0], samples[-1]))
    assert not np.array_equal(first, last)
    assert usd_errors(path) == []


def test_point_cache_of_a_fracture_scene_is_refused(tmp_path, capsys):
    """Refused before the first frame and before any file: the folder is not even made (usda, then pc2)."""
    code = main(["configs/glass_pane.toml", *SMALL, "--frames", "2", "--out", str(tmp_path / "g.gif"),
                 "--export", str(tmp_path / "pc"), "--export-format", "usda,pc2"])
    assert code == 2
    lines = [ln for ln in capsys.readouterr().err.splitlines() if ln.strip() and not ln.startswith("[Taichi]")]
    assert len(lines) == 1 and "--export-format usd" in lines[0] and "fracture" in lines[0], lines
    assert not (tmp_path / "g.gif").exists() and not (tmp_path / "pc").exists()


def test_direct_model_exports_usd_and_point_caches(tmp_path):
    sets = ["--set", "body.params.n=6", "--frames", str(FRAMES)]
    for fmt in ("usdc", "pc2", "ply"):
        assert main(["configs/direct_cube50.toml", *SMALL, *sets, "--out", str(tmp_path / f"{fmt}.gif"),
                     "--export", str(tmp_path / fmt), "--export-format", fmt]) == 0
    stage = Usd.Stage.Open(str(tmp_path / "usdc" / "direct_cube50.usdc"))
    body = UsdGeom.Mesh(stage.GetPrimAtPath("/direct_cube50/Body"))
    deviation = UsdGeom.PrimvarsAPI(body).GetPrimvar("deviation")
    _, pc2 = read_pc2(tmp_path / "pc2" / "direct_cube50.pc2")
    rest, _ = load_mesh(tmp_path / "pc2" / "direct_cube50.obj")
    for k in range(FRAMES):
        ply = meshio.read(tmp_path / "ply" / f"frame_{k:05d}.ply").points
        p = np.asarray(body.GetPointsAttr().Get(k))
        assert f32_close(p, ply, 0.1) and f32_close(pc2[k], ply, 0.1)
        # deviation (m): how far each vertex is from where it started
        assert np.allclose(np.asarray(deviation.Get(k)), np.linalg.norm(ply - rest, axis=1), atol=1e-6)
    assert np.asarray(deviation.Get(FRAMES - 1)).max() > 0
    assert usd_errors(tmp_path / "usdc" / "direct_cube50.usdc") == []


def test_plastic_strain_primvar_is_the_largest_of_the_springs_at_each_vertex(make_sim, tmp_path):
    """Stretch a ball past yield: the primvar holds, per vertex, the largest plastic strain of its springs, and
    the display colour is red where that reaches render.plastic_color_scale."""
    cfg = crushfx.load_config("configs/bouncy.toml", [
        "plasticity.enabled=true", "plasticity.yield_strain=0.001", "render.plastic_color_scale=0.01",
        "body.params={radius = 0.1, n_lon = 12, n_lat = 6}"])
    sim = make_sim(cfg)
    exporter = open_exporter(tmp_path, "usda", sim, name="ball")
    exporter.add_frame(0, sim)
    sim.set_positions(sim.positions() * 1.05)
    sim.step_frame()
    exporter.add_frame(1, sim)
    assert exporter.finish() == [tmp_path / "ball.usda"]
    springs, strain = sim.springs(), sim.plastic_strain()
    assert strain.max() > 0.01
    expected = np.array([strain[(springs == i).any(axis=1)].max() for i in range(sim.n_particles)])
    stage = Usd.Stage.Open(str(tmp_path / "ball.usda"))
    body = UsdGeom.Mesh(stage.GetPrimAtPath("/bouncy/Body"))
    got = np.asarray(UsdGeom.PrimvarsAPI(body).GetPrimvar("plasticStrain").Get(1))
    assert np.allclose(got, expected, rtol=1e-6) and np.all(np.asarray(
        UsdGeom.PrimvarsAPI(body).GetPrimvar("plasticStrain").Get(0)) == 0)
    colors = np.asarray(body.GetDisplayColorPrimvar().Get(1))
    assert np.allclose(colors[expected >= 0.01], [0.85, 0.12, 0.10], atol=1e-6)
    box = UsdGeom.Mesh(stage.GetPrimAtPath("/bouncy/Walls/Box0"))  # bouncy's box: six sides around the ball
    corners = np.asarray(box.GetPointsAttr().Get())
    assert len(box.GetFaceVertexCountsAttr().Get()) == 6 and np.allclose(np.abs(corners), 0.3)
    assert usd_errors(tmp_path / "ball.usda") == []


def test_ctrl_c_leaves_a_valid_usd_file_of_the_frames_so_far(tmp_path):
    out, trace, export = tmp_path / "i.gif", tmp_path / "i.jsonl", tmp_path / "usd"
    env = {k: v for k, v in os.environ.items() if k != "DISPLAY"}
    proc = subprocess.Popen([sys.executable, str(ROOT / "main.py"), "configs/can_crush.toml", *SMALL, "--frames",
                             "100000", "--out", str(out), "--trace", str(trace), "--export", str(export),
                             "--export-format", "usdc"], cwd=ROOT, env=env, stderr=subprocess.PIPE, text=True)
    partial = tmp_path / ".i.jsonl.partial"
    deadline = time.time() + 120
    while time.time() < deadline and (not partial.exists() or len(partial.read_text().splitlines()) < 3):
        time.sleep(0.2)
    assert (export / ".can_crush.partial.usdc").exists() is False  # the stage is written once, at the end
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 128 + signal.SIGINT, err
    shown = len(list(iio.imiter(out)))
    rows = len(trace.read_text().splitlines())
    stage = Usd.Stage.Open(str(export / "can_crush.usdc"))
    body = UsdGeom.Mesh(stage.GetPrimAtPath("/can_crush/Body"))
    assert body.GetPointsAttr().GetTimeSamples() == list(range(shown)) and rows == shown >= 3
    assert stage.GetEndTimeCode() == shown - 1
    assert not list(tmp_path.rglob(".*partial*"))
    assert usd_errors(export / "can_crush.usdc") == []


def test_into_place_leaves_the_file_complete_or_untouched(tmp_path):
    """The rename every PNG, CSV and JSON output goes through (bench, gallery, wedge, the window's screenshot): a
    write that raises leaves the old file as it was and no partial file; one that ends renames it into place."""
    from crushfx.export.base import into_place

    path = tmp_path / "plot.png"
    path.write_bytes(b"old")
    with pytest.raises(RuntimeError), into_place(path) as tmp:
        tmp.write_bytes(b"half")
        raise RuntimeError("the writer failed")
    assert path.read_bytes() == b"old" and sorted(p.name for p in tmp_path.iterdir()) == ["plot.png"]
    with into_place(path) as tmp:
        assert tmp.parent == path.parent and tmp.suffix == ".png"  # the format is picked from the suffix
        tmp.write_bytes(b"new")
        assert path.read_bytes() == b"old"  # not in place before the block ends
    assert path.read_bytes() == b"new" and sorted(p.name for p in tmp_path.iterdir()) == ["plot.png"]


@pytest.mark.parametrize("option, name, fmt", [("--trace", "scene.usda", "usda"), ("--trace", "scene.obj", "pc2"),
                                               ("--trace", "frame_00001.ply", "ply"),
                                               ("--save-state", "frame_00001.ply", "ply")])
def test_an_output_on_an_export_file_is_refused(tmp_path, capsys, option, name, fmt):
    """Two outputs on one path are refused (exit 2, one line), the export's own files included: a trace written
    over the USD file or a point cache's rest mesh used to leave JSON lines in their place."""
    (tmp_path / "scene.toml").write_text((Path("configs/bouncy.toml")).read_text())
    target = tmp_path / "out" / name
    if option == "--save-state":
        target = target.with_suffix(".npz")  # a state file is .npz: it cannot name a mesh, so this one is fine
    code = main([str(tmp_path / "scene.toml"), *SMALL, "--frames", "1", "--out", str(tmp_path / "s.gif"),
                 "--export", str(tmp_path / "out"), "--export-format", fmt, option, str(target)])
    err = [ln for ln in capsys.readouterr().err.splitlines() if ln.strip() and not ln.startswith("[Taichi]")]
    if option == "--save-state":
        assert code == 0 and target.exists()
        return
    assert code == 2 and len(err) == 1 and f"the --export-format {fmt} export writes that file" in err[0], err
    assert not (tmp_path / "s.gif").exists() and not (tmp_path / "out").exists()


@pytest.mark.parametrize("name, fmt", [("scene.usda", "usda"), ("frame_00000.ply", "ply"), ("scene.obj", "pc2")])
def test_a_folder_where_an_export_file_goes_is_refused_before_the_run(tmp_path, capsys, name, fmt):
    """A folder in the export folder on the path of one of the export's files (the USD file, a frame, a point
    cache's rest mesh) is one line and exit 2 before anything runs (a user audit: found after every frame, the video
    already written)."""
    (tmp_path / "scene.toml").write_text((Path("configs/bouncy.toml")).read_text())
    (tmp_path / "out" / name).mkdir(parents=True)
    code = main([str(tmp_path / "scene.toml"), *SMALL, "--frames", "1", "--out", str(tmp_path / "s.gif"),
                 "--export", str(tmp_path / "out"), "--export-format", fmt])
    err = [ln for ln in capsys.readouterr().err.splitlines() if ln.strip() and not ln.startswith("[Taichi]")]
    assert code == 2 and len(err) == 1, err
    assert f"{name} is a folder where the --export-format {fmt} export writes a file" in err[0], err
    assert not (tmp_path / "s.gif").exists() and [p.name for p in (tmp_path / "out").iterdir()] == [name]


def test_an_api_export_into_a_folder_where_its_file_goes_is_refused_before_the_run(tmp_path):
    """The same check for render_headless called from Python: ExportError (one line) before a frame is rendered,
    nothing written."""
    from crushfx.export import ExportError
    from crushfx.headless import render_headless

    (tmp_path / "out" / "bouncy.usda").mkdir(parents=True)
    with crushfx.Simulation(str(ROOT / "configs" / "bouncy.toml")) as sim:
        with pytest.raises(ExportError, match=r"bouncy\.usda is a folder where the usda export writes a file$"):
            render_headless(sim, tmp_path / "s.gif", frames=2, export_dir=tmp_path / "out", export_format="usda",
                            progress=False)
        assert sim.stats()["steps"] == 0
    assert not (tmp_path / "s.gif").exists() and [p.name for p in (tmp_path / "out").iterdir()] == ["bouncy.usda"]


def test_a_shorter_run_into_the_same_folder_leaves_none_of_the_longer_ones_frames(tmp_path):
    """frame_$F5.ply read after a 2-frame run into a folder that held a 4-frame one shows 2 frames, not 2 of this
    run and 2 of the other; files that are not this format's frames stay."""
    out = tmp_path / "seq"
    for frames in (4, 2):
        assert main(["configs/bouncy.toml", *SMALL, "--frames", str(frames), "--out", str(tmp_path / "s.gif"),
                     "--export", str(out)]) == 0
        (out / "frame_00009.obj").write_text("")
        (out / "frame_notes.ply").write_text("")
    assert sorted(p.name for p in out.iterdir()) == ["frame_00000.ply", "frame_00001.ply", "frame_00009.obj",
                                                      "frame_notes.ply"]
