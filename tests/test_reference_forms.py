"""The throughput bench's hand-written references (crushfx/bench/reference.py) step the same physics as CrushFX:
after 100 substeps of a cloth grid with random velocities, springs, damping, gravity and a floor it reaches, every
form agrees with the others to 1e-6 m (issue #12.2's agreement check), CrushFX both in its serialized frame and in
its parallel kernels."""

import numpy as np
import pytest

from crushfx.bench import reference
from crushfx.bench.scenes import cloth_grid
from crushfx.physics.integrators import frame

N, SPACING, K, MASS, DAMPING, DT, FLOOR = 8, 0.01, 1000.0, 1e-3, 0.05, 2e-4, -5e-4
STEPS = 100


def _velocities():
    return np.random.default_rng(3).normal(0.0, 0.05, (N * N, 3))


def _crushfx(make_sim):
    v, t, e = cloth_grid(N, SPACING)
    cfg = {"body": {"mass": MASS * N * N}, "solver": {"dt": DT},
           "springs": {"stiffness": K, "damping": DAMPING, "strain_iterations": 0},
           "walls": [{"type": "plane", "point": [0, FLOOR, 0], "friction": 0.0}]}
    sim = make_sim(cfg, vertices=v, triangles=t, edges=e)
    sim.set_velocities(_velocities())
    return sim


@pytest.mark.parametrize("form", sorted(reference.REFERENCES))
@pytest.mark.parametrize("serial", [True, False])
def test_references_agree_with_crushfx(make_sim, monkeypatch, form, serial):
    monkeypatch.setattr(frame, "SERIAL_SPRINGS", frame.SERIAL_SPRINGS if serial else 0)
    sim = _crushfx(make_sim)
    assert (sim.solver.frame is not None) == serial
    sim.step(STEPS)
    ref = reference.REFERENCES[form](N, SPACING, K, MASS, DAMPING, FLOOR, DT, velocity=_velocities())
    ref.advance(STEPS // 2)  # two calls: the double buffer flips, the serial frame restarts
    ref.advance(STEPS - STEPS // 2)
    x, xr = sim.positions(), ref.positions()
    ref.close()
    x0 = cloth_grid(N, SPACING)[0]
    assert np.abs(x - x0).max() > 2e-4  # it moved
    assert x[:, 1].min() == pytest.approx(FLOOR, abs=1e-7)  # the floor was reached
    assert np.ptp(np.linalg.norm(x[1:] - x[:-1], axis=1)) > 1e-4  # the springs were deformed
    assert np.abs(x - xr).max() < 1e-6

