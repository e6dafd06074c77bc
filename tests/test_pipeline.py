"""The window's simulation worker (crushfx.render.pipeline), without a window: the mirror it writes must hold the
state an in-process simulation reaches under the same inputs, frame for frame."""

import numpy as np
import pytest

import crushfx
from crushfx.render import pipeline
from crushfx.render.panel import Tuning

SCENE = {
    "gravity": [0.0, -9.81, 0.0],
    "solver": {"integrator": "xpbd", "dt": "auto", "substeps": 10},
    "springs": {"stiffness": 200.0, "damping": 0.01, "bending_rings": 2},
    "plasticity": {"enabled": True, "yield_strain": 0.02},
    "body": {"mesh": "icosphere", "params": {"radius": 0.1, "subdivisions": 2}, "mass": 0.1,
             "velocity": [0.3, 0.0, 0.0]},
    "walls": [{"type": "plane", "point": [0.0, -0.12, 0.0], "normal": [0.0, 1.0, 0.0], "friction": 0.3}],
}
PUSH = ([0.0, 0.0, 0.0], [2.0, 0.0, 0.0], [2.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 0.0, 0.0], [0.0, 0.0, 0.0])


def _state(sim):
    return sim.positions(), sim.velocities(), sim.rest_lengths(), sim.time


@pytest.fixture
def pair():
    crushfx.init("cpu")
    cfg = crushfx.load_config(SCENE)
    mirror, reference = crushfx.Simulation(cfg), crushfx.Simulation(cfg)
    assert pipeline.problem(mirror) is None
    worker = pipeline.SimWorker(mirror)
    yield mirror, reference, worker
    worker.close()
    mirror.close()
    reference.close()


def test_the_mirror_follows_the_worker_frame_for_frame(pair):
    mirror, reference, worker = pair
    n = mirror.cfg.solver.substeps
    pick = (5, (0.05, 0.1, 0.0), 2.0, 0.05)  # a pick spring on particle 5 for the middle frames
    order = []
    for k, push in enumerate(PUSH):
        p = pick if 1 <= k <= 3 else (-1, (0.0, 0.0, 0.0), 0.0, 0.0)
        if len(worker.pending) == pipeline.DEPTH:
            order.append(worker.collect(mirror)[1]["frame"])
        worker.submit(n, push, p, {"frame": k})
        reference.apply_acceleration(push)
        reference.solver.set_pick(*p)
        reference.step(n)
    while worker.pending:
        order.append(worker.collect(mirror)[1]["frame"])
    assert order == list(range(len(PUSH)))
    for a, b in zip(_state(mirror), _state(reference), strict=True):
        np.testing.assert_array_equal(a, b)
    assert mirror.solver.n_steps == reference.solver.n_steps == n * len(PUSH)
    assert np.abs(mirror.positions()[:, 0].mean() - reference.arrays.positions[:, 0].mean()) > 1e-3  # it moved


def test_reset_and_tuning_reach_the_worker(pair):
    mirror, reference, worker = pair
    n = mirror.cfg.solver.substeps
    for _ in range(3):
        worker.submit(n, (0.0, 0.0, 0.0), (-1, (0.0, 0.0, 0.0), 0.0, 0.0), {})
        worker.collect(mirror)
    worker.call("reset")
    tuning = Tuning.from_config(mirror.cfg)
    tuning.stiffness, tuning.damping = 50.0, 0.05
    worker.call("tune", tuning, {"stiffness", "damping"})
    tuning.apply(reference, {"stiffness", "damping"})
    worker.submit(n, (0.0, 0.0, 0.0), (-1, (0.0, 0.0, 0.0), 0.0, 0.0), {})
    worker.collect(mirror)
    reference.step(n)  # from the initial state, with the tuned springs
    for a, b in zip(_state(mirror), _state(reference), strict=True):
        np.testing.assert_array_equal(a, b)


def test_a_worker_that_dies_is_an_error_not_a_hang(pair):
    mirror, _reference, worker = pair
    worker.proc.kill()
    worker.proc.join()
    with pytest.raises(RuntimeError, match="worker exited"):  # on sending, or on waiting for the frame
        worker.submit(mirror.cfg.solver.substeps, (0.0, 0.0, 0.0), (-1, (0.0, 0.0, 0.0), 0.0, 0.0), {})
        worker.collect(mirror)


def test_scenes_it_does_not_take():
    crushfx.init("cpu")
    cfg = crushfx.load_config({**SCENE, "fracture": {"enabled": True}})
    with crushfx.Simulation(cfg) as sim:
        assert "fracture" in pipeline.problem(sim)


def test_a_blow_up_on_the_worker_is_an_unstable_error_in_the_window(pair):
    mirror, _reference, worker = pair
    worker.submit(10, (3e38, 0.0, 0.0), (-1, (0.0, 0.0, 0.0), 0.0, 0.0), {})  # a push that overflows float32
    with pytest.raises(crushfx.UnstableError, match="non-finite"):
        worker.collect(mirror)
    assert np.isfinite(mirror.positions()).all()  # the mirror keeps the last good frame


def test_closing_with_frames_in_flight_stops_the_worker_cleanly():
    """Closing the window with frames in flight: their replies are drained, so the worker reads "close" and exits
    by itself (a reply larger than the pipe's buffer, left unread, blocked the worker in its send: closing the
    can's window took the 10 s join timeout, then a terminate)."""
    import signal
    import time

    crushfx.init("cpu")
    cfg = crushfx.load_config({**SCENE, "body": {**SCENE["body"], "params": {"radius": 0.1, "subdivisions": 4}}})
    with crushfx.Simulation(cfg) as mirror:
        worker = pipeline.SimWorker(mirror)
        try:
            for _ in range(pipeline.DEPTH):
                worker.submit(1, (0.0, 0.0, 0.0), (-1, (0.0, 0.0, 0.0), 0.0, 0.0), {})
        finally:
            worker.close()
        assert worker.proc.exitcode == 0, worker.proc.exitcode  # -SIGTERM: it had to be terminated
        # a worker that does not answer in time (a frame of a million steps here, as a hung kernel would be) is
        # terminated after the timeout: the close does not wait for it without end
        worker = pipeline.SimWorker(mirror)
        worker.submit(1, (0.0, 0.0, 0.0), (-1, (0.0, 0.0, 0.0), 0.0, 0.0), {})
        worker.collect(mirror)
        worker.submit(10 ** 6, (0.0, 0.0, 0.0), (-1, (0.0, 0.0, 0.0), 0.0, 0.0), {})
        t0 = time.perf_counter()
        worker.close(timeout=1.0)
        assert time.perf_counter() - t0 < 5.0 and worker.proc.exitcode == -signal.SIGTERM
