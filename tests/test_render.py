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
