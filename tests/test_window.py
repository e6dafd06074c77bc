"""The real interactive window, used as a person would: ``python main.py SCENE --trace T.jsonl`` under Xvfb, driven
with xdotool (hold D; click and drag the body; Esc), checked from the trace it writes.

The scene is a small zero-gravity sphere with no walls, so physics gives exact oracles: internal forces cancel
(momentum conservation), so the centre of mass moves only under the push, exactly as one particle would.
"""

import json
import math
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import imageio.v3 as iio
import numpy as np
import pytest

ROOT = Path(__file__).resolve().parent.parent
WIDTH, HEIGHT = 640, 360
CAMERA, LOOKAT = np.array([0.3, 0.25, 0.9]), np.zeros(3)
PUSH = 2.0  # m/s^2
SCENE = f"""
gravity = [0.0, 0.0, 0.0]
[solver]
dt = "auto"
substeps = 20
[springs]
stiffness = 50.0
damping = 0.01
bending_rings = 2
[body]
mesh = "icosphere"
params = {{ radius = 0.1, subdivisions = 2 }}
mass = 0.1
[controls]
acceleration = {PUSH}
[render]
width = {WIDTH}
height = {HEIGHT}
camera_position = {CAMERA.tolist()}
camera_lookat = {LOOKAT.tolist()}
"""

pytestmark = [
    pytest.mark.window,
    pytest.mark.xdist_group("window"),  # one Xvfb for the module under pytest-xdist
    pytest.mark.skipif(shutil.which("Xvfb") is None or shutil.which("xdotool") is None,
                       reason="needs Xvfb and xdotool (apt-get install xvfb xdotool)"),
]


@pytest.fixture(scope="module")
def display():
    """A private Xvfb server; Xvfb picks a free display number itself (-displayfd) and is killed afterwards."""
    read, write = os.pipe()
    proc = subprocess.Popen(["Xvfb", "-displayfd", str(write), "-screen", "0", "1024x768x24", "-nolisten", "tcp"],
                            pass_fds=(write,), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    os.close(write)
    try:
        with os.fdopen(read) as f:
            number = f.readline().strip()
        if not number:
            pytest.fail("Xvfb did not start")
        yield f":{number}"
    finally:
        proc.terminate()
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


def xdo(display, *args, timeout=60):
    out = subprocess.run(["xdotool", *map(str, args)], env={**os.environ, "DISPLAY": display}, capture_output=True,
                         text=True, timeout=timeout)
    assert out.returncode == 0, f"xdotool {args}: {out.stderr}"
    return out.stdout.strip()


class Session:
    """main.py running in a window on ``display``, writing a trace."""

    def __init__(self, display, tmp_path: Path, record: Path | None = None, scene: Path | None = None):
        self.display = display
        if scene is None:
            scene = tmp_path / "float.toml"
            scene.write_text(SCENE)
        self.trace = tmp_path / "T.jsonl"
        self.log = open(tmp_path / "log.txt", "w+")  # noqa: SIM115 - closed in finish()
        # --benchmark-frames caps the run so a lost Esc cannot hang the test.
        extra = ["--record", str(record)] if record is not None else []
        self.proc = subprocess.Popen([sys.executable, "main.py", str(scene), "--trace", str(self.trace),
                                      "--benchmark-frames", "100000", *extra], cwd=ROOT, stdout=self.log,
                                     stderr=self.log, env={**os.environ, "DISPLAY": display})
        self.window = xdo(display, "search", "--sync", "--name", "CrushFX").split()[0]
        self._wait_for_frames(10)  # kernels compiled, frames flowing
        xdo(display, "windowfocus", "--sync", self.window)

    def _wait_for_frames(self, n, timeout=90):
        partial = self.trace.with_name(f".{self.trace.name}.partial")
        t0 = time.time()
        while time.time() - t0 < timeout:
            try:
                if partial.read_text().count("\n") >= n:
                    return
            except FileNotFoundError:
                pass
            if self.proc.poll() is not None:
                self.fail(f"main.py exited early: {self.output()}")
            time.sleep(0.2)
        self.fail(f"no frames after {timeout} s: {self.output()}")

    def wait_until(self, seen, what, timeout=60):
        """Poll the partial trace until ``seen(rows)`` holds (a loaded machine may take seconds for a frame)."""
        partial = self.trace.with_name(f".{self.trace.name}.partial")
        t0 = time.time()
        while time.time() - t0 < timeout:
            try:
                lines = partial.read_text().split("\n")[:-1]  # complete lines only
            except FileNotFoundError:  # not written yet, or renamed into place as the program ends
                lines = []
            if seen([json.loads(line) for line in lines]):
                return
            if self.proc.poll() is not None:
                self.fail(f"main.py exited early: {self.output()}")
            time.sleep(0.2)
        self.fail(f"{what} not in the trace after {timeout} s: {self.output()}")

    def fail(self, message):
        """Stop main.py first: a window left on the shared display could take the next test's keys."""
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait()
        pytest.fail(message)

    def output(self):
        self.log.seek(0)
        return self.log.read()

    def finish(self):
        sent = subprocess.run(["xdotool", "key", "--window", self.window, "Escape"], capture_output=True, text=True,
                              env={**os.environ, "DISPLAY": self.display}, timeout=60)
        if sent.returncode != 0:  # the window is gone: the program must have ended on its own; say how
            assert self.proc.poll() is not None, f"xdotool Escape: {sent.stderr}"
        try:
            rc = self.proc.wait(timeout=60)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
            pytest.fail(f"main.py did not quit on Esc: {self.output()}")
        out = self.output()
        self.log.close()
        assert rc == 0, out
        return [json.loads(line) for line in self.trace.read_text().splitlines()]


def camera_right():
    """The camera's right direction projected on the ground: (lookat - camera) x up, made horizontal."""
    view = LOOKAT - CAMERA
    right = np.cross(view, [0.0, 1.0, 0.0])
    return right / np.linalg.norm(right)


def test_holding_d_pushes_the_body_to_the_camera_right_and_f_follows_it(display, tmp_path):
    """D pushes along the camera's right (momentum: the centre of mass moves as one particle would). F, pressed
    before D and again after it, makes the camera follow: while on, its lookat keeps its offset from the centre of
    mass to rounding; after the second F it stays put while the body drifts on."""
    s = Session(display, tmp_path)
    xdo(display, "mousemove", "--window", s.window, WIDTH - 20, 20)  # off the body and off the panel
    xdo(display, "key", "f")
    s.wait_until(lambda rows: rows and rows[-1]["follow"], "a frame following the body after F")
    xdo(display, "keydown", "d")
    time.sleep(1.0)
    xdo(display, "keyup", "d")
    time.sleep(0.5)
    s.wait_until(lambda rows: any(any(r["accel"]) for r in rows) and not any(rows[-1]["accel"]), "a frame after D")
    xdo(display, "key", "f")
    s.wait_until(lambda rows: len(rows) > 3 and not any(r["follow"] for r in rows[-3:]), "frames after F again")
    rows = s.finish()

    accel = np.array([r["accel"] for r in rows])
    held = np.nonzero(np.linalg.norm(accel, axis=1) > 0)[0]
    assert len(held) >= 5, "no frame recorded a push while D was held"
    assert np.all(np.diff(held) == 1), "the push must cover one contiguous run of frames (one key press)"
    first, last = held[0], held[-1]
    assert first > 0 and last < len(rows) - 1, "frames without a key must come before and after"
    # While D was held: exactly the configured push along the camera's right; otherwise exactly zero.
    np.testing.assert_allclose(accel[held], np.tile(PUSH * camera_right(), (len(held), 1)), atol=1e-12)
    others = np.setdiff1d(np.arange(len(rows)), held)
    assert np.all(accel[others] == 0.0)
    wall = rows[last]["wall"] - rows[first]["wall"]
    assert 0.5 < wall < 2.0, f"the push lasted {wall:.2f} s of wall time for a 1 s key press"

    com = np.array([r["com"] for r in rows])
    # At rest in zero gravity before the key: the centre of mass does not move (float32 positions of ~0.1 m).
    assert np.abs(com[:first] - com[0]).max() < 1e-7
    # During the key: internal forces cancel, so the COM follows symplectic Euler for a constant acceleration
    # from rest: x_n = a dt^2 n (n + 1) / 2 after n steps, along +right only.
    disp = com[last] - com[first - 1]
    substeps = rows[first]["substeps"]
    n = substeps * len(held)
    dt = (rows[last]["time"] - rows[first - 1]["time"]) / n
    expected = PUSH * dt * dt * n * (n + 1) / 2
    along = float(disp @ camera_right())
    across = float(np.linalg.norm(disp - along * camera_right()))
    # float32 state: momentum round-off grows about n * eps (n ~ 1e3 steps, eps 6e-8), so 1e-4 relative.
    assert math.isclose(along, expected, rel_tol=1e-4), (along, expected)
    assert across < 1e-4 * along
    # After the key: no acceleration, so the COM drifts at the velocity it reached (a n dt).
    after = com[last + 1 :] - com[last]
    t_after = np.array([r["time"] for r in rows[last + 1 :]]) - rows[last]["time"]
    np.testing.assert_allclose(after @ camera_right(), PUSH * n * dt * t_after, rtol=1e-3)

    # F: the camera translates with the centre of mass (the push's axes above are the unmoved camera's: a
    # translation keeps them); before the first F and after the second, its lookat does not move
    follow = np.array([r["follow"] for r in rows])
    lookat = np.array([r["lookat"] for r in rows])
    on = np.nonzero(follow)[0]
    assert len(on) and np.all(np.diff(on) == 1) and on[0] < first and on[-1] > last, "F on before D, off after"
    np.testing.assert_allclose(lookat[on] - com[on], np.tile(lookat[on[0]] - com[on[0]], (len(on), 1)), atol=1e-9)
    assert np.linalg.norm(com[on[-1]] - com[on[0]]) > 0.1, "the body moved while followed"
    assert np.all(lookat[: on[0]] == LOOKAT) and np.all(lookat[on[-1] + 1 :] == lookat[on[-1]])
    assert np.linalg.norm(com[-1] - com[on[-1]]) > 1e-3, "the body drifts on after the second F"


def test_click_and_drag_pulls_the_picked_particle_toward_the_mouse(display, tmp_path):
    s = Session(display, tmp_path)
    cx, cy = WIDTH // 2, HEIGHT // 2  # the camera looks at the sphere's centre: it is drawn in the middle
    xdo(display, "mousemove", "--window", s.window, cx, cy)
    time.sleep(0.2)
    xdo(display, "mousedown", "1")
    time.sleep(0.3)
    xdo(display, "mousemove", "--window", s.window, cx + 120, cy - 60)
    time.sleep(1.5)
    xdo(display, "mouseup", "1")
    time.sleep(0.3)
    s.wait_until(lambda rows: any("pick" in r for r in rows) and "pick" not in rows[-1], "a frame after the release")
    rows = s.finish()

    picked = [r for r in rows if "pick" in r]
    assert len(picked) >= 10, "no frame recorded a picked particle"
    index = {r["pick"] for r in picked}
    assert len(index) == 1, f"one click picks one particle, got {index}"
    assert "pick" not in rows[-1], "the particle is released with the mouse button"
    first = picked[0]
    origin, d = np.array(first["ray_origin"]), np.array(first["ray_direction"])
    np.testing.assert_allclose(origin, CAMERA, atol=1e-9)
    x0 = np.array(first["pick_x"])
    # The click went through the sphere's centre: the picked particle lies on the near side, close to the ray.
    assert np.dot(x0 - origin, d) < np.dot(LOOKAT - origin, d)
    rel = x0 - origin
    assert np.linalg.norm(rel - np.dot(rel, d) * d) < 0.05  # within a couple of edges (edge ~ 0.03 m)

    def off_ray(r):
        o, dd = np.array(r["ray_origin"]), np.array(r["ray_direction"])
        rel = np.array(r["pick_x"]) - o
        return float(np.linalg.norm(rel - np.dot(rel, dd) * dd))

    moved = [r for r in picked if not np.allclose(r["ray_direction"], first["ray_direction"], atol=1e-9)]
    assert len(moved) >= 5, "the mouse moved while the button was held"
    start, end = off_ray(moved[0]), off_ray(moved[-1])
    assert start > 0.05, "the drag moved the mouse ray well away from the particle"
    assert end < 0.5 * start, f"the particle did not follow the mouse: {start:.3f} m -> {end:.3f} m off the ray"
    # A force, not a teleport: the particle approaches over several frames.
    assert off_ray(moved[1]) > end


def test_space_pauses_n_steps_one_frame_r_resets(display, tmp_path):
    """Also records the session (--record): the video lasts as long as the session did on the wall clock, the
    pauses included, whatever the window's frame rate."""
    video = tmp_path / "session.mp4"
    s = Session(display, tmp_path, record=video)
    xdo(display, "mousemove", "--window", s.window, WIDTH - 20, 20)
    for key, wait in (("space", 0.6), ("n", 0.5), ("n", 0.5), ("space", 0.4), ("r", 0.4)):
        xdo(display, "key", key)
        time.sleep(wait)
    # the reset's first frame may come late on a loaded machine: Esc only once a row after it is written
    s.wait_until(lambda rows: any(b["time"] < a["time"] for a, b in zip(rows, rows[1:], strict=False)),
                 "the frame after R")
    rows = s.finish()
    t = np.array([r["time"] for r in rows])
    wall = np.array([r["wall"] for r in rows])
    frame_dt = t[0]  # the first row is written after one frame of substeps from t = 0
    # Paused: no frame is simulated, except one per N: exactly two rows are marked paused, one after the other, each
    # one frame on; and the wall clock shows the pauses around them (the sleeps between the keys: >= 0.4 s each).
    # Slow frames elsewhere (a loaded machine) do not matter.
    stepped = np.nonzero([r.get("paused", False) for r in rows])[0]
    assert len(stepped) == 2 and stepped[1] == stepped[0] + 1, f"expected two N frames, got rows {stepped}"
    a, b = stepped
    np.testing.assert_allclose(np.diff(t[a - 1 : b + 1]), frame_dt, rtol=1e-9)  # each N: one frame
    assert np.all(np.diff(wall)[[a - 1, a, b]] > 0.3), "no pause before, between and after the N frames"
    # R: the simulation restarts from t = 0 (the next row is one frame in).
    drops = np.nonzero(np.diff(t) < 0)[0]
    assert len(drops) == 1 and drops[0] > b
    assert math.isclose(t[drops[0] + 1], frame_dt, rel_tol=1e-9)
    # Rows are numbered as the headless trace's: frame k holds the state after k frames (0 is the initial state),
    # through the pause, the N frames and the reset (the window's rows started at 0 and did not restart on R)
    assert [r["frame"] for r in rows] == [round(x / frame_dt) for x in t]
    # The recording runs from the first simulated frame (the trace's first row) to the last drawn one (a few
    # frames after the last row at most), at the wall clock's pace: before, a frame per drawn frame (2.6x too long
    # when the window drew 78 frames a second, recorded at 30)
    frames, fps = sum(1 for _ in iio.imiter(video)), 30  # render.fps: the scene leaves it at its default
    print(f"recorded {frames} frames = {frames / fps:.2f} s; trace {wall[0]:.2f}-{wall[-1]:.2f} s; {len(rows)} rows;"
          f" drawn at {len(rows) / (wall[-1] - wall[0]):.1f} fps")
    # (a stall of over a second, a loaded machine's, is recorded as one second: SessionClock.MAX_STALL)
    shown = float(np.minimum(np.diff(wall), 1.0).sum())
    assert shown - 1 / fps <= frames / fps <= wall[-1] - wall[0] + 0.25, (frames, wall[0], wall[-1])


def test_the_direct_models_mouse_pauses_and_restarts_the_traces_frames(display, tmp_path):
    """In a direct scene the left button pauses the crush and the right one resets it (seed 000's mouse). Paused,
    time stands still and no frame of the state is counted (the frame numbers went on: rows at one time with frames
    one apart); after the reset time starts again from 0 and so do the frame numbers (they kept counting: frame 276
    at t = 0.033 s)."""
    s = Session(display, tmp_path, scene=ROOT / "configs" / "direct_barrel.toml")
    xdo(display, "mousemove", "--window", s.window, WIDTH // 2, HEIGHT // 2)  # the view, not the panel
    time.sleep(0.2)
    xdo(display, "click", "1")  # pause the crush
    time.sleep(1.0)
    xdo(display, "click", "1")  # and go on
    time.sleep(0.3)
    xdo(display, "click", "3")
    s.wait_until(lambda rows: any(b["time"] < a["time"] for a, b in zip(rows, rows[1:], strict=False))
                 and rows[-1]["time"] > 0.1, "frames after the right button's reset")
    rows = s.finish()
    t = np.array([r["time"] for r in rows])
    frame_dt = t[0]  # the first row is one frame in
    assert np.any(np.diff(t) < 0)
    assert np.max(np.diff([r["wall"] for r in rows])) > 0.6, "no pause: the crush went on through the clicks"
    assert [r["frame"] for r in rows] == [round(x / frame_dt) for x in t]


def test_sigterm_closes_the_window_with_its_recording_and_trace_in_place(display, tmp_path):
    """SIGTERM (what `timeout` and `kill` send) closes the window after a whole frame as Ctrl-C does: exit 143,
    one line saying so, the recording and the trace renamed into place, nothing partial left (the recording and
    trace were lost as hidden .partial files)."""
    video = tmp_path / "r.mp4"
    s = Session(display, tmp_path, record=video)
    time.sleep(1.0)
    s.proc.send_signal(signal.SIGTERM)
    try:
        rc = s.proc.wait(timeout=60)
    except subprocess.TimeoutExpired:
        s.fail("main.py did not stop on SIGTERM")
    out = s.output()
    s.log.close()
    assert rc == 128 + signal.SIGTERM, out
    assert "interrupted by SIGTERM: the window closed after a whole frame" in out, out
    rows = [json.loads(line) for line in s.trace.read_text().splitlines()]
    assert len(rows) >= 10 and sum(1 for _ in iio.imiter(video)) > 0
    assert not list(tmp_path.glob(".*partial*")), list(tmp_path.iterdir())


def test_a_resumed_window_numbers_its_trace_on_from_the_checkpoint(display, tmp_path):
    """A window resumed from a headless checkpoint numbers its trace as the headless run would have gone on: the
    checkpoint of a 3-frame run holds frame 3, so the window's first row is frame 4 (it was 0), and frame k is the
    state k frames of substeps from t = 0."""
    scene = tmp_path / "float.toml"
    scene.write_text(SCENE)
    state, trace = tmp_path / "s.npz", tmp_path / "w.jsonl"
    run = [sys.executable, "main.py", str(scene)]
    out = subprocess.run([*run, "--headless", "--frames", "3", "--out", str(tmp_path / "v.mp4"), "--no-progress",
                          "--save-state", str(state)], cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    out = subprocess.run([*run, "--resume", str(state), "--trace", str(trace), "--benchmark-frames", "8"], cwd=ROOT,
                         capture_output=True, text=True, timeout=300, env={**os.environ, "DISPLAY": display})
    assert out.returncode == 0, out.stderr
    rows = [json.loads(line) for line in trace.read_text().splitlines()]
    frames, t = np.array([r["frame"] for r in rows]), np.array([r["time"] for r in rows])
    assert len(rows) >= 3 and frames[0] == 4 and np.all(np.diff(frames) == 1), frames
    np.testing.assert_allclose(t, frames * (t[1] - t[0]), rtol=1e-9)  # frame k: k frames of substeps from t = 0


def test_no_x_server_exits_2_with_one_line(tmp_path):
    busy = {int(p.name[1:]) for p in Path("/tmp/.X11-unix").glob("X*") if p.name[1:].isdigit()}
    free = next(n for n in range(917, 1000) if n not in busy and not Path(f"/tmp/.X{n}-lock").exists())
    out = subprocess.run([sys.executable, "main.py", "configs/can_crush.toml"], cwd=ROOT, capture_output=True,
                         text=True, timeout=120, env={**os.environ, "DISPLAY": f":{free}"})
    assert out.returncode == 2
    lines = [line for line in out.stderr.splitlines() if line.strip()]
    assert len(lines) == 1, out.stderr
    assert "display" in lines[0] and "--headless" in lines[0]
    assert out.stdout == ""  # Taichi's import banner is left out (crushfx/__init__.py)
