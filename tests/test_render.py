"""Smoke render of every scene in configs/: a few frames offscreen, not blank, and the scene moves."""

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


def test_a_streamed_gif_is_on_disk_as_it_records_and_has_imageios_pixels(tmp_path):
    """The window's --record .gif (VideoWriter(stream=True)): each frame reaches the file when it is encoded, not
    at the end (imageio's writer held them all: 6.4 GB after a 37 s session), and the finished file has the frames,
    their timing and their pixels exactly as imageio's optimised writer gives them."""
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
