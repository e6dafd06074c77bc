"""The command line as a user meets it: outputs appear whole, bad input is one line and exit code 2,
a blow-up is exit code 3 with the stable dt."""

import json
import os
import subprocess
import sys
from pathlib import Path

import imageio.v3 as iio
import meshio
import pytest

from crushfx.cli import main

ROOT = Path(__file__).resolve().parent.parent


def run_cli(*args, timeout=300):
    env = {k: v for k, v in os.environ.items() if k != "DISPLAY"}
    return subprocess.run([sys.executable, str(ROOT / "main.py"), *args], capture_output=True, text=True,
                          timeout=timeout, env=env, cwd=ROOT)


def one_error_line(stderr: str) -> str:
    lines = [ln for ln in stderr.splitlines() if ln.strip() and not ln.startswith("[Taichi]")]
    assert len(lines) == 1, stderr
    assert "Traceback" not in stderr
    return lines[0]


def test_headless_render_export_and_trace(tmp_path, capsys):
    out, export, trace = tmp_path / "can.mp4", tmp_path / "frames", tmp_path / "t.jsonl"
    code = main(["configs/can_crush.toml", "--headless", "--frames", "4", "--out", str(out), "--export", str(export),
                 "--trace", str(trace), "--no-progress", "--set", "render.width=320", "--set", "render.height=180"])
    assert code == 0
    frames = list(iio.imiter(out))
    assert len(frames) == 4 and frames[0].shape == (180, 320, 3)
    meshes = sorted(export.glob("*.ply"))
    assert len(meshes) == 4
    m = meshio.read(meshes[-1])
    assert m.cells_dict["triangle"].max() < len(m.points)
    rows = [json.loads(line) for line in trace.read_text().splitlines()]
    assert [r["frame"] for r in rows] == [0, 1, 2, 3]
    assert {"frame", "time", "com", "accel", "kinetic_energy", "plastic_springs", "fractures"} <= set(rows[0])
    assert rows[-1]["time"] > rows[0]["time"]
    assert not [p for p in tmp_path.rglob(".*partial*")]  # nothing half-written left behind
    assert "arning" not in capsys.readouterr().err  # PLY has no int64: the indices go as int32, meshio says nothing


@pytest.mark.parametrize("fmt", ["obj", "vtu"])
def test_export_formats(tmp_path, fmt):
    code = main(["configs/bouncy.toml", "--headless", "--frames", "2", "--out", str(tmp_path / "b.gif"),
                 "--export", str(tmp_path), "--export-format", fmt, "--no-progress",
                 "--set", "render.width=160", "--set", "render.height=120"])
    assert code == 0
    assert len(list(tmp_path.glob(f"*.{fmt}"))) == 2
    assert len(list(iio.imiter(tmp_path / "b.gif"))) == 2


@pytest.mark.parametrize("args,needle", [
    (["configs/nope.toml"], "nope.toml"),
    (["configs/can_crush.toml", "--set", "springs.stiffness=-3"], "springs.stiffness"),
    (["configs/can_crush.toml", "--set", "springs.stifness=3"], "springs.stifness"),
    (["configs/can_crush.toml", "--set", "body.mesh=missing/part.obj"], "missing/part.obj"),
    (["configs/can_crush.toml", "--set", "body.mesh=teapot"], "body.mesh"),
    (["configs/can_crush.toml", "--out", "x.avi"], "--out"),
    (["configs/can_crush.toml", "--record", "x.avi"], "--record"),
    (["configs/can_crush.toml", "--frames", "0"], "--frames"),
    (["configs/can_crush.toml", "--benchmark-frames", "0"], "--benchmark-frames"),  # it ran one frame
    (["configs/can_crush.toml", "--threads", "100000"], "--threads: must be an integer from 1 to 256"),  # not 100k
    (["configs/can_crush.toml", "--bogus"], "--bogus"),
    (["configs/can_crush.toml", "--export", "x", "--export-format", "ply,fbx"], "--export-format"),
    (["configs/can_crush.toml", "--export", "x", "--export-format", "ply,ply"], "--export-format"),
    # xpbd's dt = "auto" for a fall at 1e12 m/s^2: 5e6 substeps a frame (a hang, or an overflow traceback)
    (["configs/bouncy.toml", "--set", "gravity=[0,0,1e12]"], 'solver.dt = "auto": xpbd would cut a frame into 5.1e+06'),
    (["configs/bouncy.toml", "--set", "gravity=[0,0,1e20]"], "gravity[2]: must be within +-1e+12"),  # overflows later
])
def test_bad_input_is_one_line_and_exit_2(capsys, args, needle):
    assert main([*args, "--headless", "--no-progress"]) == 2
    line = one_error_line(capsys.readouterr().err)
    assert needle in line


def _unwritable(tmp: Path) -> list:
    """(args, needle) of outputs that cannot be written or options that do not apply, in the folder ``tmp``."""
    (tmp / "folder.mp4").mkdir()
    (tmp / "file.txt").write_text("x")
    return [
        (["--out", str(tmp / "folder.mp4")], "--out"),  # a folder where the video goes
        (["--export", str(tmp / "file.txt")], "--export"),  # a file where the folder goes
        (["--trace", str(tmp / "file.txt" / "t.jsonl")], "--trace"),  # a file on the way
        (["--save-state", "/proc/crushfx/x.npz"], "--save-state"),  # nowhere to write
        (["--export-format", "usd"], "--export-format"),  # without --export: nothing would be written
        (["--record", str(tmp / "r.mp4")], "--record"),  # the window's option, headless
        (["--set", "render.width=161"], "render.width"),  # H.264 needs even sizes
        (["--set", "render.color=[2.0, 0.0, 0.0]"], "render.color"),
        (["--trace", str(tmp / "v.mp4")], "the same file as --trace"),  # --out is v.mp4 too
        # the export folder, or an output, where another output's file goes: found at the end of the run before
        (["--export", str(tmp / "v.mp4")], "--export " + str(tmp / "v.mp4") + ": the same path as --out, a file"),
        (["--export", str(tmp / "e"), "--trace", str(tmp / "e")], "--export " + str(tmp / "e") + ": the same path"),
        (["--export", str(tmp / "x.npz"), "--save-state", str(tmp / "x.npz")], "the same path as --save-state"),
        (["--trace", str(tmp / "t3"), "--out", str(tmp / "t3" / "v.mp4")], "inside --trace"),
        (["--export", str(tmp / "v.mp4" / "frames")], "inside --out"),
        # an empty path fell back to the default video, or wrote nothing
        (["--out", ""], "--out: an empty path"), (["--trace", ""], "--trace: an empty path"),
        (["--export", ""], "--export: an empty path"), (["--save-state", " "], "--save-state: an empty path"),
        (["--resume", ""], "--resume: an empty path"),
        # repeated, the formats add up (below); a format in two of them is refused
        (["--export", str(tmp / "e"), "--export-format", "usd", "--export-format", "ply,usd"], "named twice"),
    ]


def test_outputs_that_cannot_be_written_are_refused_before_the_run(tmp_path, capsys, monkeypatch):
    """Each is one line naming the option or key, exit 2, before Taichi is initialised (nothing simulated), and
    nothing is written: the folder holds only what the test put there."""
    from crushfx import runtime

    cases = _unwritable(tmp_path)
    before = sorted(tmp_path.rglob("*"))
    monkeypatch.setattr(runtime, "init", lambda *a, **k: pytest.fail("initialised before the outputs were checked"))
    for args, needle in cases:
        code = main(["configs/bouncy.toml", "--headless", "--no-progress", "--frames", "1",
                     *(["--out", str(tmp_path / "v.mp4")] if args[0] != "--out" else []), *args])
        line = one_error_line(capsys.readouterr().err)
        assert code == 2 and needle in line, (args, line)
    assert sorted(tmp_path.rglob("*")) == before


def test_repeated_export_formats_are_all_written(tmp_path, capsys):
    """``--export-format usd --export-format pc2`` writes both (the first was dropped without a word)."""
    out = tmp_path / "e"
    assert main(["configs/bouncy.toml", "--headless", "--no-progress", "--frames", "2", "--out",
                 str(tmp_path / "v.gif"), "--set", "render.width=64", "--set", "render.height=48", "--export", str(out),
                 "--export-format", "usda", "--export-format", "pc2"]) == 0
    assert sorted(p.name for p in out.iterdir()) == ["bouncy.obj", "bouncy.pc2", "bouncy.usda"]


def test_an_odd_frame_size_is_fine_for_a_gif(tmp_path, capsys):
    code = main(["configs/bouncy.toml", "--headless", "--no-progress", "--frames", "1",
                 "--out", str(tmp_path / "o.gif"), "--set", "render.width=161", "--set", "render.height=91"])
    assert code == 0 and iio.imread(tmp_path / "o.gif", index=0).shape == (91, 161, 3)


@pytest.mark.parametrize("failing", ["v.mp4", "t.jsonl", "scene.usda"])
def test_a_failed_write_is_one_line_and_leaves_nothing_partial(tmp_path, capsys, monkeypatch, failing):
    """The disk fills up as one finished output is renamed into place (os.replace names its source, the hidden
    temporary file, first): exit 2 with one line naming the output, and no temporary file left; what is in place is
    whole (every per-frame PLY readable)."""
    import errno

    real = os.replace

    def replace(src, dst):
        if Path(dst).name == failing:
            raise OSError(errno.ENOSPC, "No space left on device", str(src), None, str(dst))
        return real(src, dst)

    scene = tmp_path / "scene.toml"  # the USD export is named after it
    scene.write_text((ROOT / "configs" / "bouncy.toml").read_text())
    monkeypatch.setattr(os, "replace", replace)
    code = main([str(scene), "--headless", "--no-progress", "--frames", "2", "--out", str(tmp_path / "v.mp4"),
                 "--trace", str(tmp_path / "t.jsonl"), "--export", str(tmp_path / "exp"), "--export-format", "ply,usda",
                 "--set", "render.width=160", "--set", "render.height=90"])
    line = one_error_line(capsys.readouterr().err)
    assert code == 2 and line.startswith("error: ") and f"{failing}: cannot write (No space left" in line, line
    assert "partial" not in line
    left = [p for p in tmp_path.rglob("*") if p.is_file()]
    assert not [p for p in left if "partial" in p.name or p.name == failing], left
    for ply in (p for p in left if p.suffix == ".ply"):
        assert len(meshio.read(ply).points) > 0


def test_headless_options_are_refused_in_the_window(tmp_path, capsys, monkeypatch):
    """With a display (the check comes before the window opens): --frames, --out, --export, --save-state name
    themselves (the window plays until Esc and records with --record)."""
    monkeypatch.setenv("DISPLAY", ":0")
    for args in (["--frames", "10"], ["--out", str(tmp_path / "v.mp4")], ["--export", str(tmp_path / "e")],
                 ["--save-state", str(tmp_path / "s.npz")]):
        assert main(["configs/bouncy.toml", *args]) == 2
        line = one_error_line(capsys.readouterr().err)
        assert line.startswith(f"error: {args[0]}: a headless option"), line
    assert list(tmp_path.iterdir()) == []


def test_set_body_mesh_drops_the_params_of_the_mesh_it_replaces(tmp_path, capsys):
    """``--set body.mesh=FILE`` on a sphere scene: the sphere's params go with it (README's --set example works on
    every scene); new ones given with it stay; a scene file that gives a file mesh params is refused, naming them."""
    from crushfx.config import load_config

    assert load_config("configs/bouncy.toml").body.params  # the sphere's radius and resolution
    assert load_config("configs/bouncy.toml", ["body.mesh=parts/can.obj"]).body.params == {}
    assert load_config("configs/bouncy.toml", ["body.mesh=cube", "body.params={n = 3}"]).body.params == {"n": 3}
    mesh, radius = "body.mesh=icosphere", "body.params.radius=0.05"
    for order in ([mesh, radius], [radius, mesh]):
        # a dotted key gives the new mesh a param, in either order (the sphere's n_lon and n_lat were kept with it,
        # and the icosphere refused them: "unknown parameter")
        assert load_config("configs/bouncy.toml", order).body.params == {"radius": 0.05}
    assert main(["configs/direct_barrel.toml", "--headless", "--no-progress", "--frames", "1", "--out",
                 str(tmp_path / "s.gif"), "--set", "body.mesh=sphere", "--set", "body.params.radius=0.05",
                 "--set", "render.width=64", "--set", "render.height=48"]) == 0
    tet = tmp_path / "tet.obj"
    tet.write_text("v 0 0 0\nv 0.1 0 0\nv 0 0.1 0\nv 0 0 0.1\nf 1 2 3\nf 1 2 4\nf 1 3 4\nf 2 3 4\nf 1 1 2\n")
    small = ["--headless", "--no-progress", "--frames", "1", "--out", str(tmp_path / "t.gif"),
             "--set", "render.width=64", "--set", "render.height=48"]
    assert main(["configs/bouncy.toml", *small, "--set", f"body.mesh={tet}"]) == 0
    # the degenerate fifth triangle: one warning line, without Python's source line
    err = [ln for ln in capsys.readouterr().err.splitlines() if ln.strip() and not ln.startswith("[Taichi]")]
    assert err == ["warning: dropped 1 degenerate triangle(s) (zero area, repeated or duplicate vertices)"], err
    scene = tmp_path / "tet.toml"
    scene.write_text(f'[body]\nmesh = "{tet}"\nparams = {{ n = 3 }}\n')
    assert main([str(scene), *small]) == 2
    assert "body.params" in one_error_line(capsys.readouterr().err)


def test_bad_mesh_file_is_named(tmp_path, capsys):
    bad = tmp_path / "broken.obj"
    bad.write_bytes(b"\x00\x01garbage\xff" * 10)
    assert main(["configs/can_crush.toml", "--headless", "--set", f"body.mesh={bad}"]) == 2
    assert "broken.obj" in one_error_line(capsys.readouterr().err)


def test_process_exit_codes(tmp_path):
    """Real processes: exit 2 on a bad key, exit 3 on a blow-up (naming time and a stable dt)."""
    bad = run_cli("configs/can_crush.toml", "--headless", "--set", "solver.substeps=-1")
    assert bad.returncode == 2 and "solver.substeps" in one_error_line(bad.stderr)
    out = tmp_path / "boom.mp4"
    boom = run_cli("configs/can_crush.toml", "--headless", "--frames", "20", "--out", str(out), "--no-progress",
                   "--set", "solver.dt=1e-3", "--set", "springs.strain_iterations=0",
                   "--set", 'solver.integrator="symplectic_euler"')  # explicit: xpbd (the scene's) is stable at any dt
    assert boom.returncode == 3, boom.stderr
    assert "stable dt" in boom.stderr and "t =" in boom.stderr and "spring" in boom.stderr
    assert out.exists()  # the frames before the blow-up are kept as a complete, shorter video
    assert not out.with_name(".boom.partial.mp4").exists()
    # nothing on stdout: Taichi's import banner and its "Starting on arch" line are left out (crushfx/__init__.py,
    # runtime._ti_init); they were on stdout on every command
    assert boom.stdout == "" and "[Taichi]" not in boom.stderr
