"""The direct mesh-deformation model (model = "direct", seed 000 Approach 2) and body.subdivide on the config path."""

from pathlib import Path

import numpy as np
import pytest
from conftest import tol

import crushfx
from crushfx import builder
from crushfx import geometry as geo
from crushfx.direct import DirectSimulation
from crushfx.headless import frame_is_blank

CONFIGS = Path(__file__).resolve().parent.parent / "configs"
SMALL_CAN = {"mesh": "can", "params": {"n_around": 16, "n_height": 8}}


def direct_cfg(body=None, **direct):
    return {"model": "direct", "body": body or SMALL_CAN, "direct": direct}


def test_simulation_dispatches_on_model(make_sim):
    sim = make_sim(direct_cfg())
    assert isinstance(sim, DirectSimulation)
    assert not isinstance(make_sim({"body": SMALL_CAN}), DirectSimulation)


@pytest.mark.parametrize("clamp, c", [("sqrt", 1.0), ("sqrt", 0.05), ("tanh", 1.0), ("sin", 3.0)])
def test_display_never_leaves_original_by_more_than_max_deviation(make_sim, clamp, c):
    # |display - original| = max_deviation * |f(x)| and |f| <= 1 for every clamp; only f32 rounding of the stored
    # positions (|x| <= 0.07 m) can add to it. The residual grows far past max_deviation, so the bound is reached.
    max_dev = 0.01
    sim = make_sim(direct_cfg(strength=0.3, clamp=clamp, c=c, max_deviation=max_dev))
    x0 = sim.original()
    bound = max_dev + tol("f32", np.abs(x0).max())
    largest_residual = 0.0
    for _ in range(25):
        sim.step_frame()
        dev = np.linalg.norm(sim.positions() - x0, axis=1)
        assert dev.max() <= bound
        largest_residual = max(largest_residual, np.linalg.norm(sim.deformed() - x0, axis=1).max())
    assert largest_residual > 5 * max_dev  # the clamp really had work to do
    assert dev.max() > 0.5 * max_dev


def test_deformed_buffer_is_independent_of_the_clamp(make_sim):
    # No feedback: the clamp only writes the display buffer, so the deformed buffer is bit-identical for every f,
    # c, max_deviation, axis mask and display filter.
    variants = [{}, {"clamp": "tanh", "c": 4.0}, {"clamp": "sin", "c": 7.0, "max_deviation": 0.003},
                {"axes": [0, 1, 0], "filter": "along"}]
    results = []
    for v in variants:
        sim = make_sim(direct_cfg(strength=0.2, **v))
        for _ in range(20):
            sim.step_frame()
        results.append((sim.deformed(), sim.positions()))
    for deformed, _ in results[1:]:
        assert np.array_equal(deformed, results[0][0])
    assert not np.array_equal(results[0][1], results[2][1])  # while the displays differ


def test_axis_mask_and_along_filter(make_sim):
    sim = make_sim(direct_cfg(strength=0.2, axes=[0, 1, 0]))
    for _ in range(10):
        sim.step_frame()
    moved = sim.positions() - sim.original()
    assert np.all(moved[:, [0, 2]] == 0.0) and np.abs(moved[:, 1]).max() > 0
    sim = make_sim(direct_cfg(strength=0.2, filter="along", force=[1, 0, 0]))
    for _ in range(10):
        sim.step_frame()
    moved = sim.positions() - sim.original()
    assert np.all(moved[:, [1, 2]] == 0.0) and np.abs(moved[:, 0]).max() > 0


def test_welded_groups_never_separate(make_sim):
    # A cube has each edge and corner vertex once per face; the view's display vertices of one particle must
    # coincide exactly at every frame (no gaps), and they are many.
    from crushfx.render.view import SceneView

    sim = make_sim(direct_cfg(body={"mesh": "cube", "params": {"n": 6, "size": 0.1}}, strength=0.2, noise=1.0))
    d2p = sim.arrays.display_to_particle
    assert np.bincount(d2p).max() == 3  # corners are shared by three faces
    view = SceneView(sim, sim.cfg.render)
    try:
        for _ in range(12):
            sim.step_frame()
            view.update()
            v = view.vertex_position.to_numpy()[: len(d2p)]
            first = np.zeros((sim.n_particles, 3), np.float32)
            first[d2p[::-1]] = v[::-1]  # the first display vertex of each particle
            assert np.array_equal(v, first[d2p])
        assert np.abs(v - sim.original()[d2p]).max() > 0.005  # it did deform
    finally:
        view.destroy()


def test_seed_reproducible(make_sim):
    a, b, c = (make_sim(direct_cfg(strength=0.1, noise=0.5, seed=s)) for s in (4, 4, 5))
    for _ in range(15):
        for s in (a, b, c):
            s.step_frame()
        assert np.array_equal(a.positions(), b.positions())
    assert np.abs(a.positions() - c.positions()).max() > 1e-3


@pytest.mark.parametrize("force", [(0.0, -1.0, 0.0), (1.0, 0.0, 0.0)])
def test_crush_front_moves_along_the_force(make_sim, force):
    # The centroid of the deformed buffer is recomputed every frame and moves along the force; the can is
    # symmetric about its axis and there is no noise, so sideways drift is only discretisation asymmetry.
    sim = make_sim(direct_cfg(strength=0.1, noise=0.0, force=list(force)))
    d = np.asarray(force)
    c_prev = sim.centroid()
    for _ in range(20):
        sim.step_frame()
        c = sim.centroid()
        step = c - c_prev
        assert step @ d > 0
        assert np.linalg.norm(step - (step @ d) * d) < 0.05 * (step @ d)
        c_prev = c


def test_timeline_and_set_direction_turn_the_force(make_sim):
    # With no bulge and no noise every vertex moves along d, so the centroid's step is parallel to d: the turn
    # shows in the first frame after the key's time (0.5 s = frame 15 at 30 fps).
    sim = make_sim(direct_cfg(body={"mesh": "cube", "params": {"n": 8, "size": 0.1}}, strength=0.1, bulge=0.0,
                              noise=0.0, timeline=[{"time": 0.5, "direction": [2.0, 0.0, 0.0]}]))
    directions = []
    for _ in range(25):
        c0 = sim.centroid()
        sim.step_frame()
        step = sim.centroid() - c0
        directions.append(step / np.linalg.norm(step))
    np.testing.assert_allclose(directions[:15], [[0, -1, 0]] * 15, atol=1e-4)
    np.testing.assert_allclose(directions[15:], [[1, 0, 0]] * 10, atol=1e-4)
    np.testing.assert_allclose(sim.solver.push, [0.1, 0.0, 0.0])
    sim.apply_acceleration([0.0, 0.0, 5.0])  # what WASD calls: turns the force
    c0 = sim.centroid()
    sim.step_frame()
    step = sim.centroid() - c0
    np.testing.assert_allclose(step / np.linalg.norm(step), [0, 0, 1], atol=1e-4)
    with pytest.raises(ValueError, match="direction"):
        sim.set_direction([0, 0, 0])
    sim.pause()
    x = sim.positions()
    sim.step_frame()
    assert np.array_equal(sim.positions(), x) and sim.time == pytest.approx(26 / 30)
    sim.reset()
    assert sim.time == 0.0 and np.array_equal(sim.deformed(), sim.original())
    np.testing.assert_array_equal(sim.direction, [0.0, -1.0, 0.0])


def _welded_counts(mesh: dict) -> tuple[int, int, int]:
    v, t = geo.make_primitive(mesh["mesh"], mesh.get("params"))
    points, to_point = geo.weld(v)
    tris, _ = geo.drop_degenerate(points, geo.weld_triangles(t, to_point))
    return len(points), len(geo.unique_edges(tris)), len(tris)


@pytest.mark.parametrize("model", ["direct", "springs"])
def test_subdivide_on_the_config_path(make_sim, model):
    # One Catmull-Clark iteration of a welded triangle mesh: N + E + F points, 3F quads = 6F triangles. A second
    # one: each old edge splits in two and each triangle adds 3 inner edges (E' = 2E + 3F) and has 3 quads.
    n, e, f = _welded_counts(SMALL_CAN)
    sim = make_sim({"model": model, "body": {**SMALL_CAN, "subdivide": 1}})
    assert sim.n_particles == n + e + f
    assert len(sim.arrays.triangles) == 6 * f
    assert geo.is_watertight(sim.arrays.triangles)
    cfg = crushfx.load_config({"body": {**SMALL_CAN, "subdivide": 2}})
    points, tris = builder.load_surface(cfg)
    assert len(points) == (n + e + f) + (2 * e + 3 * f) + 3 * f
    assert len(tris) == 2 * 4 * 3 * f


@pytest.mark.parametrize("bad, key", [
    ({"direct": {"force": [0, 0, 0]}}, "direct.force"),
    ({"direct": {"axes": [1, 0.5, 0]}}, "direct.axes"),
    ({"direct": {"clamp": "cube"}}, "direct.clamp"),
    ({"direct": {"timeline": [{"time": 1.0, "direction": [1, 0, 0]}, {"time": 1.0, "direction": [0, 0, 1]}]}},
     "direct.timeline[1].time"),
    # a key needs both: without a direction it turned the force down, without a time it turned it at t = 0
    ({"direct": {"timeline": [{"time": 1.0}]}}, "direct.timeline[0]: needs direction"),
    ({"direct": {"timeline": [{"direction": [1, 0, 0]}]}}, "direct.timeline[0]: needs time"),
    ({"direct": {"radius": 0}}, "direct.radius"),
    ({"direct": {"wobble": 1}}, "direct.wobble"),
    ({"body": {"subdivide": -1}}, "body.subdivide"),
])
def test_bad_direct_config_names_the_key(bad, key):
    with pytest.raises(crushfx.ConfigError, match=key.replace("[", r"\[").replace("]", r"\]")):
        crushfx.load_config({"model": "direct", **bad})


def test_a_closed_direct_simulation_says_so(make_sim):
    """Every call of the direct model's API after close() raises, as the spring model's do (start, pause, toggle and
    velocities answered: they read no field)."""
    sim = make_sim({"model": "direct", "body": SMALL_CAN})
    sim.close()
    for use in (lambda: sim.step(1), sim.step_frame, sim.positions, sim.velocities, sim.mesh, sim.stats, sim.reset,
                sim.start, sim.pause, sim.toggle, sim.center_of_mass, lambda: sim.apply_acceleration([0, 0, 0])):
        with pytest.raises(RuntimeError, match="this DirectSimulation is closed"):
            use()


def test_direct_model_rejects_walls():
    with pytest.raises(crushfx.ConfigError, match="walls"):
        crushfx.Simulation({"model": "direct", "body": SMALL_CAN, "walls": [{"type": "plane"}]})


@pytest.mark.parametrize("scene", ["direct_barrel", "direct_can_subdiv", "direct_cube50", "direct_bobbing"])
def test_scene_renders(make_sim, scene):
    from crushfx.render.recorder import Offscreen

    cfg = crushfx.load_config(CONFIGS / f"{scene}.toml", ["render.width=160", "render.height=96"])
    sim = make_sim(cfg)
    assert isinstance(sim, DirectSimulation)
    off = Offscreen(sim, cfg.render)
    try:
        first = off.frame()
        for _ in range(20):
            sim.step_frame()
        last = off.frame()
    finally:
        off.close()
    assert not frame_is_blank(first) and not frame_is_blank(last)
    assert np.abs(first.astype(int) - last.astype(int)).max() > 30  # the crush shows
    assert sim.stats()["finite"] and sim.stats()["max_deviation"] <= cfg.direct.max_deviation * (1 + 1e-5)


class _FakeGui:
    """Stands in for GGUI's gui: every slider returns ``scale`` times its value; buttons are not pressed."""

    def __init__(self, scale):
        self.scale = scale

    def sub_window(self, *args):
        import contextlib

        return contextlib.nullcontext(self)

    def text(self, *args, **kwargs):
        pass

    def slider_float(self, label, value, lo, hi):
        return min(max(value * self.scale, lo), hi)

    def button(self, label):
        return False


def test_panel_and_mouse_controls(make_sim):
    """The panel's sliders and what seed 000's mouse buttons call (the window's left button toggles, its right one
    resets through the window's R: tests/test_window.py)."""
    from crushfx.direct.controls import DirectPanel

    sim = make_sim(direct_cfg(strength=0.3, max_deviation=0.01))
    for _ in range(10):
        sim.step_frame()
    dev0 = np.linalg.norm(sim.positions() - sim.original(), axis=1).max()
    DirectPanel(sim).draw(_FakeGui(0.5))  # halves every slider: max_deviation 0.01 -> 0.005, shown at once
    assert sim.max_deviation == pytest.approx(0.005) and sim.strength == pytest.approx(0.15)
    dev1 = np.linalg.norm(sim.positions() - sim.original(), axis=1).max()
    assert dev1 <= 0.005 + tol("f32", 0.07) < dev0
    sim.toggle()
    assert not sim.running
    sim.reset()
    assert np.array_equal(sim.positions(), sim.original())


def test_a_headless_render_that_nothing_starts_is_refused(tmp_path, capsys, monkeypatch):
    """direct.autostart = false waits for the window's left mouse button: headless, nothing would start the crush and
    every frame was the rest mesh, silently (time 0 and the same positions in every trace row). One line, exit 2,
    nothing written; without a display and --headless too (the "no display: rendering headless" note came first)."""
    from crushfx.cli import main

    out = tmp_path / "a.mp4"
    monkeypatch.delenv("DISPLAY", raising=False)
    for headless in (["--headless"], []):
        assert main(["configs/direct_barrel.toml", *headless, "--no-progress", "--frames", "2", "--out", str(out),
                     "--set", "direct.autostart=false"]) == 2
        err = [ln for ln in capsys.readouterr().err.splitlines() if ln.strip()]
        assert len(err) == 1 and "direct.autostart = false" in err[0], err
        assert not list(tmp_path.iterdir())
