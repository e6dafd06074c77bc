"""Shared test set-up: one Taichi CPU init per session, and precision-aware tolerances."""

import numpy as np
import pytest

import crushfx


@pytest.fixture(scope="session", autouse=True)
def taichi_cpu():
    crushfx.init("cpu")


def tol(precision: str = "f32", scale: float = 1.0) -> float:
    """Round-off tolerance for a quantity of magnitude ``scale`` computed in ``precision``."""
    eps = np.finfo(np.float32 if precision == "f32" else np.float64).eps
    return float(64 * eps * max(abs(scale), 1e-30))


@pytest.fixture
def make_sim():
    """Build simulations that are closed (their fields freed) when the test ends."""
    made = []

    def _make(cfg=None, **kwargs):
        sim = crushfx.Simulation.from_mesh(config=cfg, **kwargs) if kwargs else crushfx.Simulation(cfg)
        made.append(sim)
        return sim

    yield _make
    for sim in made:
        sim.close()
