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
    (["configs/can_crush.toml", "--bogus"], "--bogus"),
    (["configs/can_crush.toml", "--export", "x", "--export-format", "ply,fbx"], "--export-format"),
    (["configs/can_crush.toml", "--export", "x", "--export-format", "ply,ply"], "--export-format"),
])
def test_bad_input_is_one_line_and_exit_2(capsys, args, needle):
    assert main([*args, "--headless", "--no-progress"]) == 2
    line = one_error_line(capsys.readouterr().err)
    assert needle in line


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
