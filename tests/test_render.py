"""Smoke render of every scene in configs/: a few frames offscreen, not blank, and the scene moves."""

import math
import sys
import time
from pathlib import Path

import imageio.v3 as iio
import numpy as np
import pytest

import crushfx
from crushfx.headless import frame_is_blank, render_headless

SCENES = sorted(Path("configs").glob("*.toml"))


@pytest.mark.parametrize("path", SCENES, ids=lambda p: p.stem)
def test_scene_renders(tmp_path, path):
    cfg = crushfx.load_config(path, ["render.width=320", "render.height=180"])
    sim = crushfx.Simulation(cfg)
    try:
        out = render_headless(sim, tmp_path / f"{path.stem}.mp4", frames=10, progress=False)
    finally:
        sim.close()
    frames = np.stack(list(iio.imiter(out)))
    assert frames.shape[0] == 10
    assert not any(frame_is_blank(f) for f in frames)
    # something moved: some pixels changed by more than a compression-noise level (slow scenes move little)
    assert (np.abs(frames[-1].astype(int) - frames[0].astype(int)).max(axis=2) > 40).mean() > 1e-4


def test_a_top_down_camera_shows_the_body(tmp_path):
    """A camera straight above the body (a configuration audit: GGUI given the world's up along the view drew only
    the background, exit 0)."""
    cfg = crushfx.load_config("configs/bouncy.toml", ["render.width=96", "render.height=64",
                                                      "render.camera_position=[0.0, 1.0, 0.0]",
                                                      "render.camera_lookat=[0.0, -0.05, 0.0]",
                                                      "render.show_walls=false"])  # the ball alone
    with crushfx.Simulation(cfg) as sim:
        out = render_headless(sim, tmp_path / "top.gif", frames=1, progress=False)
    frame = iio.imread(out, index=0)[..., :3].astype(np.int16)
    bg = (np.asarray(cfg.render.background) * 255).astype(np.int16)
    assert (np.abs(frame - bg).max(axis=2) > 8).mean() > 0.02  # the ball covers some of the frame


@pytest.mark.parametrize("suffix", [".mp4", ".gif"])
def test_a_recording_keeps_its_first_frame_size(tmp_path, suffix):
    """A window audit: resizing the window while recording an .mp4 ended the session ("All images in a movie
    should have same size") and removed the recording and the trace; a .gif mixed sizes. Later frames are scaled
    to the first one's size."""
    from crushfx.render.recorder import VideoWriter

    writer = VideoWriter(tmp_path / f"r{suffix}", 30)
    for h, w in ((64, 96), (36, 64), (128, 192)):  # a left-to-right ramp: a wrong column mapping shows
        ramp = np.linspace(0, 250, w)[None, :, None] * np.ones((h, 1, 3))
        writer.append(ramp.astype(np.uint8))
    frames = np.stack(list(iio.imiter(writer.finish())))[..., :3].astype(int)
    assert frames.shape[:3] == (3, 64, 96)
    want = np.linspace(0, 250, 96)
    for f in frames:  # each column's level where the ramp puts it (codec and nearest-neighbour error)
        assert np.abs(np.median(f, axis=(0, 2)) - want).max() < 12


def test_no_frame_loses_the_body(tmp_path):
    """GGUI offscreen sometimes drops the body's mesh from a draw (measured: a few frames in a hundred); the
    recorder redraws such frames. Over 60 frames of the bouncing metal ball no frame's coverage dips below 90 % of
    its neighbours' mean."""
    cfg = crushfx.load_config("configs/metal_ball.toml", ["render.width=320", "render.height=180"])
    sim = crushfx.Simulation(cfg)
    try:
        out = render_headless(sim, tmp_path / "ball.mp4", frames=60, progress=False)
    finally:
        sim.close()
    frames = np.stack(list(iio.imiter(out))).astype(np.int16)
    bg = (np.asarray(cfg.render.background) * 255).astype(np.int16)
    cover = (np.abs(frames - bg).max(axis=3) > 8).sum(axis=(1, 2))
    ratio = cover[1:-1] / (0.5 * (cover[:-2] + cover[2:]))
    assert ratio.min() > 0.9, np.nonzero(ratio <= 0.9)[0] + 1


def test_conversion_kernel_matches_numpy():
    """The read-back kernel equals the numpy reference exactly: (W, H, 4) floats, origin bottom-left -> (H, W, 3)
    uint8 top row first, rounded, clamped; its coverage equals the numpy count. Odd sizes cross the tile edges."""
    from crushfx.render.recorder import COVER_LEVELS, _background_levels, _coverage, _rgb8

    rng = np.random.default_rng(3)
    img = (rng.integers(0, 256, (37, 23, 4)) / 255.0).astype(np.float32)
    img[0, 0, :3] = (-0.2, 1.3, 0.5)  # out of range: clamped
    img[5, 7, :3] = 0.1  # near the background
    background = (0.1, 0.1, 0.1)
    ref = (np.clip(img[:, :, :3], 0.0, 1.0).transpose(1, 0, 2)[::-1] * 255.0 + 0.5).astype(np.uint8)
    out = np.zeros((23, 37, 3), np.uint8)
    cover = _rgb8(img, out, _background_levels(background), COVER_LEVELS)
    assert np.array_equal(out, ref)
    assert cover == _coverage(ref, background)
    assert 0 < cover < 37 * 23


def test_heap_fix_alone_keeps_the_body():
    """The cause-side fix that Offscreen applies, without the redraw guard: 150 draws of one unchanged metal-ball
    state all cover the same pixels. Without the heap perturbation 5 to 22 of 200-300 such draws lost the body
    (measured), so an unfixed renderer passes this with probability below 3 %."""
    from crushfx.render.recorder import Offscreen

    if not sys.platform.startswith("linux"):
        pytest.skip("the fix is glibc's heap perturbation")
    cfg = crushfx.load_config("configs/metal_ball.toml", ["render.width=320", "render.height=180"])
    sim = crushfx.Simulation(cfg)
    off = Offscreen(sim, cfg.render)
    try:
        sim.step_frame()
        off.view.update()
        covers = np.array([off._draw()[1] for _ in range(150)])
    finally:
        off.close()
        sim.close()
    assert covers.min() == covers.max() > 1000, np.unique(covers, return_counts=True)


def _gray_frames(n):
    return [np.full((48, 64, 3), 20 * i, np.uint8) for i in range(n)]


def test_video_writer_thread_writes_every_frame_in_order(tmp_path):
    """Frames queued to the encoder thread all reach the file, in order (uniform grey levels survive x264 within a
    few levels); the file appears under its name only after finish()."""
    from crushfx.render.recorder import VideoWriter

    path = tmp_path / "g.mp4"
    writer = VideoWriter(path, 10)
    for frame in _gray_frames(12):  # more than the queue holds: append blocks, nothing is dropped
        writer.append(frame)
    assert not path.exists()
    assert writer.finish() == path
    means = [float(f.mean()) for f in iio.imiter(path)]
    assert len(means) == 12
    assert np.allclose(means, [20 * i for i in range(12)], atol=3), means
    assert not writer.tmp.exists()


def test_a_streamed_gif_is_on_disk_as_it_records_and_has_the_held_writers_pixels(tmp_path):
    """The window's --record .gif (VideoWriter(stream=True)): each frame reaches the file when the next one comes
    (its delay is known then), not at the end (imageio's writer held them all: 6.4 GB after a 37 s session), and
    the finished file has the frames, their timing and their pixels exactly as the held, optimised writer (what
    headless runs write) gives them."""
    from crushfx.render.recorder import VideoWriter

    rng = np.random.default_rng(1)
    frames = [(rng.random((48, 64, 3)) * 255).astype(np.uint8) for _ in range(6)]
    sizes = []
    writer = VideoWriter(tmp_path / "s.gif", 10, stream=True)
    for frame in frames:
        writer.append(frame)
        deadline = time.monotonic() + 10
        while writer.encoded < writer.frames and time.monotonic() < deadline:
            time.sleep(0.01)
        sizes.append(writer.tmp.stat().st_size)
    assert all(b > a for a, b in zip(sizes, sizes[1:], strict=False)), sizes  # growing with every frame
    assert writer.finish() == tmp_path / "s.gif"
    reference = VideoWriter(tmp_path / "r.gif", 10)
    for frame in frames:
        reference.append(frame)
    reference.finish()
    streamed, held = iio.imread(tmp_path / "s.gif", index=None), iio.imread(tmp_path / "r.gif", index=None)
    assert streamed.shape == held.shape == (6, 48, 64, 3) and np.array_equal(streamed, held)
    assert iio.immeta(tmp_path / "s.gif")["duration"] == iio.immeta(tmp_path / "r.gif")["duration"] == 100
    assert iio.immeta(tmp_path / "s.gif")["loop"] == 0


def test_video_writer_thread_reports_encoder_errors(tmp_path):
    """An encoder failure on the worker thread reaches the caller (append or finish raises, naming the file), and
    neither the final file nor the temporary one is left."""
    from crushfx.render.recorder import VideoWriter

    path = tmp_path / "bad.mp4"
    writer = VideoWriter(path, 10)
    real, calls = writer.writer.append_data, []

    def failing(frame):
        calls.append(1)
        if len(calls) == 3:
            raise OSError("disk full")
        real(frame)

    writer.writer.append_data = failing
    with pytest.raises(OSError, match="encoding failed: disk full") as failed:  # noqa: PT012 - append or finish
        for frame in _gray_frames(10):
            writer.append(frame)
        writer.finish()
    assert failed.value.filename == str(path)  # the CLI's one line names the video
    assert not path.exists() and not writer.tmp.exists()


def test_failed_step_keeps_the_frames_drawn_before_it(tmp_path):
    """The frame rendering on the worker thread while the next step fails is still written: a step that raises
    UnstableError on its third call leaves a complete video of frames 0, 1, 2 and propagates the error."""
    from crushfx.errors import UnstableError

    cfg = crushfx.load_config("configs/metal_ball.toml", ["render.width=160", "render.height=96"])
    sim = crushfx.Simulation(cfg)
    real, calls = sim.step_frame, []

    def failing():
        calls.append(1)
        if len(calls) == 3:
            raise UnstableError("non-finite (test)")
        real()

    sim.step_frame = failing
    out = tmp_path / "short.mp4"
    try:
        with pytest.raises(UnstableError, match="test"):
            render_headless(sim, out, frames=10, progress=False)
    finally:
        sim.close()
    frames = np.stack(list(iio.imiter(out)))
    assert frames.shape[0] == 3
    assert not any(frame_is_blank(f) for f in frames)
    assert not list(tmp_path.glob(".*partial*"))


def _cs(frames: int, fps: int) -> int:
    """100 * frames / fps rounded to the centisecond, halves up (what a GIF's delays should add up to)."""
    return (200 * frames + fps) // (2 * fps)


@pytest.mark.parametrize("stream", [False, True])
@pytest.mark.parametrize("fps,copies", [(30, [1] * 90), (60, [1] * 90), (60, [1] * 8), (60, [1] * 2),
                                        (24, [1, 3, 1, 2] * 20), (50, [1] * 40), (7, [1] * 30), (240, [1] * 100),
                                        (240, [1] * 7)])
def test_gif_delays_add_up_to_the_video_time_and_none_is_under_2_cs(tmp_path, stream, fps, copies):
    """GIF delays are whole centiseconds. Every kept frame starts at its video time rounded to the centisecond, so
    the file lasts what the video does (Pillow's truncation made a 30 fps GIF 10 % fast): exactly for the held
    writer, at most 1 cs more for the streamed one (its frames are on disk before the video ends). No delay is
    under 2 cs (browsers show 0-1 cs frames for 10 cs): a frame that would start too soon after the kept one is
    dropped, and none more than that. Each frame is its own grey level, so the file says which were kept."""
    from PIL import Image

    from crushfx.render.gif import MIN_DELAY, GifFile, GifStream

    path = tmp_path / "t.gif"
    writer = (GifStream if stream else GifFile)(path, fps)
    for i, c in enumerate(copies):
        writer.append_data(np.full((4, 4, 3), 2 * i, np.uint8), c)
    writer.close()
    starts = np.concatenate([[0], np.cumsum(copies)])  # each appended frame's first video frame
    kept, delays = [], []
    with Image.open(path) as im:
        for k in range(im.n_frames):
            im.seek(k)
            kept.append(int(np.asarray(im.convert("RGB"))[0, 0, 0]) // 2)
            delays.append(im.info["duration"] // 10)
    total = _cs(int(starts[-1]), fps)
    assert min(delays) >= MIN_DELAY, delays
    assert total <= sum(delays) <= total + (1 if stream else 0), (sum(delays), total)
    assert kept[0] == 0 and kept == sorted(kept)
    begins = np.concatenate([[0], np.cumsum(delays[:-1])])  # cs at which each kept frame shows
    exact = starts[kept] * 100 / fps
    assert np.all(np.abs(begins - exact) <= 0.5 + 1e-9), (begins, exact)
    if fps <= 100 // MIN_DELAY and all(c == 1 for c in copies):
        assert len(kept) == len(copies)  # at 50 fps or less no frame is dropped
    frame_cs = math.ceil(100 * max(copies) / fps)
    assert max(delays[:-1] or [0]) <= max(MIN_DELAY, frame_cs) + 1  # no more dropped than needed


@pytest.mark.parametrize("stream", [False, True])
@pytest.mark.parametrize("fps", [30, 60])
def test_gif_files_last_as_long_as_the_video(tmp_path, stream, fps):
    """Both GIF writers, 30 frames at 30 and 60 fps: the file's delays add up to 1 s and 0.5 s (they were 0.9 and
    0.3 s), none under 20 ms, read back by Pillow."""
    from PIL import Image

    from crushfx.render.recorder import VideoWriter

    writer = VideoWriter(tmp_path / "t.gif", fps, stream=stream)
    for frame in _gray_frames(12) * 2 + _gray_frames(6):
        writer.append(frame)
    writer.finish()
    with Image.open(tmp_path / "t.gif") as im:
        durations = []
        for k in range(im.n_frames):
            im.seek(k)
            durations.append(im.info["duration"])
    assert sum(durations) == 10 * _cs(30, fps) and min(durations) >= 20, durations


def test_appended_copies_are_video_frames(tmp_path):
    """``append(frame, copies)``: an mp4 gets the frame that many times; a GIF one frame with their time."""
    from crushfx.render.recorder import VideoWriter

    frames = _gray_frames(3)
    mp4, gif = VideoWriter(tmp_path / "c.mp4", 10), VideoWriter(tmp_path / "c.gif", 10)
    for writer in (mp4, gif):
        for frame, copies in zip(frames, (1, 3, 2), strict=True):
            writer.append(frame, copies)
        assert writer.frames == 6
        writer.finish()
    means = [float(f.mean()) for f in iio.imiter(tmp_path / "c.mp4")]
    assert np.allclose(means, [0, 20, 20, 20, 40, 40], atol=3), means
    assert len(iio.imread(tmp_path / "c.gif", index=None)) == 3


def test_session_clock_follows_the_wall_clock():
    """The window's recording: a frame drawn at wall time t covers the video frames up to t * fps (a slow window's
    frames repeat, a fast window's extra frames are not recorded), so the video lasts as long as the session."""
    from crushfx.render.recorder import SessionClock

    clock = SessionClock(30)
    assert [clock.copies(t) for t in (10.0, 10.1, 10.11, 10.5, 10.5, 11.3)] == [1, 3, 0, 12, 0, 24]
    assert clock.frames == int(1.3 * 30) + 1
    # a 5 s stall is one second of video, and the frames after it follow the wall clock from there on
    assert [clock.copies(t) for t in (16.3, 16.4)] == [30, 3]
    assert clock.frames == 40 + 30 + 3


def test_a_one_frame_gif_is_written(tmp_path):
    """A one-frame GIF (``--frames 1``): one frame of 1 / fps, rounded to the centisecond (the held writer's frame
    list and its delays)."""
    from PIL import Image

    from crushfx.render.recorder import VideoWriter

    writer = VideoWriter(tmp_path / "one.gif", 30)
    writer.append(_gray_frames(2)[1])
    assert writer.finish() == tmp_path / "one.gif"
    with Image.open(tmp_path / "one.gif") as im:
        assert im.n_frames == 1 and im.info["duration"] == 30


def test_a_headless_run_leaves_no_imgui_ini_behind(tmp_path):
    """Dear ImGui (inside GGUI) saves imgui.ini in the current folder even for the offscreen window. A headless run
    (its own process, so a file written at exit would show) removes the one it made and one another offscreen run
    left (runs side by side in one folder), and puts back a layout of its own that was there before."""
    import subprocess

    root = Path(__file__).resolve().parent.parent
    args = [sys.executable, str(root / "main.py"), str(root / "configs" / "bouncy.toml"), "--headless",
            "--no-progress", "--frames", "1", "--set", "render.width=64", "--set", "render.height=48", "--out", "o.gif"]
    ini = tmp_path / "imgui.ini"
    for before, after in [(None, None), ("[Window][Debug##Default]\nPos=60,60\nSize=400,400\n", None),
                          ("[Window][Mine]\nPos=1,2\n", "[Window][Mine]\nPos=1,2\n")]:
        if before is not None:
            ini.write_text(before)
        done = subprocess.run(args, cwd=tmp_path, capture_output=True, text=True, timeout=300)
        assert done.returncode == 0, done.stderr
        assert (ini.read_text() if ini.exists() else None) == after, before
        assert sorted(p.name for p in tmp_path.iterdir()) == sorted(["o.gif"] + (["imgui.ini"] if after else []))


def test_the_held_gif_is_imageios_where_its_delays_were_exact(tmp_path):
    """At 20 fps (the gallery's GIFs) 1000 / fps ms is a whole number of centiseconds, so Pillow's truncation lost
    nothing: there GifFile writes the same bytes as imageio's GIF writer did (random frames, so none is merged)."""
    import imageio.v2 as imageio

    from crushfx.render.recorder import VideoWriter

    rng = np.random.default_rng(3)
    frames = [(rng.random((24, 32, 3)) * 255).astype(np.uint8) for _ in range(5)]
    ours = VideoWriter(tmp_path / "ours.gif", 20)
    theirs = imageio.get_writer(tmp_path / "theirs.gif", mode="I", duration=1000.0 / 20, loop=0)
    for frame in frames:
        ours.append(frame)
        theirs.append_data(frame)
    ours.finish()
    theirs.close()
    assert (tmp_path / "ours.gif").read_bytes() == (tmp_path / "theirs.gif").read_bytes()


def test_the_gallerys_gif_plays_in_real_time(tmp_path):
    """The gallery keeps every second frame of its GIF, each shown for two frames of the scene: 12 frames at 30 fps
    play 0.4 s (they were written at 20 fps: 0.3 s, 1.33x fast)."""
    from PIL import Image

    from crushfx.gallery import render_strip

    render_strip(Path(__file__).resolve().parent.parent / "configs" / "bouncy.toml", tmp_path, 12, True, 160, 90)
    with Image.open(tmp_path / "bouncy.gif") as gif:
        delays = []
        for k in range(gif.n_frames):
            gif.seek(k)
            delays.append(gif.info["duration"])
    assert sum(delays) == 400, delays
