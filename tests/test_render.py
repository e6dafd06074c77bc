"""Smoke render of every scene in configs/: a few frames offscreen, not blank, and the scene moves."""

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
