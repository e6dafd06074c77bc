"""Shared test set-up: one Taichi CPU init per session, and precision-aware tolerances.

The suite compiles kernels without Taichi's advanced IR optimizations (TI_ADVANCED_OPTIMIZATION=0, inherited by
the CLI and probe subprocesses): building the default can's kernels takes 43 % less CPU time (7.0 -> 4.0 s), and
nearly every test builds a new scene, whose fields' addresses are compiled into its kernels. The physics is the
same; the oracles and the bit-identity comparisons hold within one setting. Set it to 1 to test as shipped."""

import os

os.environ.setdefault("TI_ADVANCED_OPTIMIZATION", "0")

import numpy as np  # noqa: E402
import pytest  # noqa: E402

import crushfx  # noqa: E402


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
