"""The panel's live tuning on a running simulation (no window): each change must show in the physics at once."""

import math

import numpy as np

from crushfx.config import Integrator, load_config
from crushfx.render.panel import Tuning, pick_spring
from crushfx.render.window import _carry_state

DT = 1e-4
MASS = 0.2  # kg, two particles of 0.1


def pair_config(**extra):
    cfg = {"gravity": [0.0, -9.81, 0.0], "solver": {"dt": DT, "substeps": 1},
           "springs": {"stiffness": 100.0, "damping": 0.0, "strain_iterations": 0}, "body": {"mass": MASS}}
    cfg.update(extra)
    return load_config(cfg)


def pair(make_sim, stretch=0.01, cfg=None):
    x = np.array([[0.0, 0.0, 0.0], [0.1, 0.0, 0.0]])
    sim = make_sim(cfg or pair_config(), vertices=x, edges=np.array([[0, 1]]))
    sim.set_positions(x + np.array([[-0.5 * stretch, 0, 0], [0.5 * stretch, 0, 0]]))
    return sim


def spring_accel_x(sim):
    """x-acceleration of particle 0 over one step from rest: the spring pulls it toward +x (Hooke)."""
    sim.set_velocities(np.zeros((2, 3)))
    sim.step(1)
    return sim.velocities()[0, 0] / sim.dt


def test_stiffness_change_applies_to_the_next_step(make_sim):
    sim = pair(make_sim)
    tuning = Tuning.from_config(sim.cfg)
    a0 = spring_accel_x(sim)
    assert math.isclose(a0, 100.0 * 0.01 / 0.1, rel_tol=1e-3)  # F = k (L - L0) on m = 0.1 kg
    sim2 = pair(make_sim)
    tuning.stiffness = 300.0
    tuning.apply(sim2, {"stiffness"})
    # Hooke with the new k; 1e-3: float32 positions and the one-step change of L (v dt ~ 1e-6 of 0.01)
    assert math.isclose(spring_accel_x(sim2), 300.0 * 0.01 / 0.1, rel_tol=1e-3)


def test_gravity_checkbox_and_damping_are_live(make_sim):
    sim = pair(make_sim, stretch=0.0)
    tuning = Tuning.from_config(sim.cfg)
    assert tuning.gravity
    sim.step(1)
    assert math.isclose(sim.velocities()[0, 1], -9.81 * DT, rel_tol=1e-5)
    tuning.gravity = False
    tuning.apply(sim, {"gravity"})
    v = sim.velocities()
    sim.step(1)
    np.testing.assert_allclose(sim.velocities(), v, atol=1e-9)  # no force at all: velocity unchanged
    tuning.gravity = True
    tuning.apply(sim, {"gravity"})
    np.testing.assert_allclose(sim.solver.gravity, [0.0, -9.81, 0.0])
    tuning.damping = 0.5
    tuning.apply(sim, {"damping"})
    assert sim.solver.damping == 0.5


def test_plasticity_and_strain_limit_attributes_follow_the_sliders(make_sim):
    cfg = pair_config(plasticity={"enabled": True, "yield_strain": 0.05},
                      springs={"stiffness": 100.0, "damping": 0.0, "strain_iterations": 2, "max_strain": 0.5})
    sim = pair(make_sim, stretch=0.0, cfg=cfg)
    tuning = Tuning.from_config(sim.cfg)
    tuning.yield_strain, tuning.hardening, tuning.max_strain = 0.01, 0.7, 0.2
    tuning.apply(sim, {"yield_strain", "hardening", "max_strain"})
    assert sim.solver.plasticity.yield_strain == 0.01 and sim.solver.plasticity.hardening == 0.7
    # The strain limit (now 20 %, was 50 %) holds the spring: stretched 40 % from its 0.1 m rest length, one step
    # brings it back to 0.12 m; with the old limit it would stay near 0.14 m.
    x = sim.positions()
    x[1, 0] = 0.14
    sim.set_positions(x)
    sim.step(1)
    length = float(np.linalg.norm(np.diff(sim.positions(), axis=0)))
    assert length <= 0.12 * (1 + 1e-5)  # float32 relative round-off
    # Plasticity at the new 1 % yield then moved the rest length: it yielded, and the elastic strain left is
    # at most the (hardened) yield strain 0.01 + 0.7 p.
    lr, p = sim.rest_lengths()[0], sim.plastic_strain()[0]
    assert lr > 0.1 * 1.01 and p > 0
    assert (length - lr) / lr <= 0.01 + 0.7 * p + 1e-5


def test_config_rebuild_changes_rings_and_integrator(make_sim):
    base = load_config({"gravity": [0, 0, 0], "body": {"mesh": "icosphere", "params": {"subdivisions": 1}},
                        "springs": {"bending_rings": 1}})
    sim = make_sim(base)
    tuning = Tuning.from_config(base)
    tuning.bending_rings = 2
    tuning.integrator = list(Integrator)[-1]
    cfg = tuning.config(base)
    assert cfg.springs.bending_rings == 2 and cfg.solver.integrator is tuning.integrator
    rebuilt = make_sim(cfg)
    assert rebuilt.arrays.n_springs > sim.arrays.n_springs  # ring-2 springs added
    assert cfg.gravity == (0.0, 0.0, 0.0)


def test_carry_state_continues_where_the_old_simulation_was(make_sim):
    cfg = load_config({"body": {"mesh": "icosphere", "params": {"subdivisions": 1}}, "solver": {"dt": 1e-4}})
    old = make_sim(cfg)
    old.set_velocities(np.tile([0.3, 0.0, 0.0], (old.n_particles, 1)))
    old.step(50)
    new = make_sim(load_config(cfg, overrides=[f"solver.integrator=\"{list(Integrator)[-1].value}\""]))
    _carry_state(old, new)
    np.testing.assert_array_equal(new.positions(), old.positions())
    np.testing.assert_array_equal(new.velocities(), old.velocities())
    np.testing.assert_array_equal(new.rest_lengths(), old.rest_lengths())
    assert new.time == old.time


def test_carried_state_is_detected_again_before_self_contact_steps(make_sim):
    """A rebuild that carries the state on continues the motion: an xpbd build with a moving press detects at build
    time (to pace its substeps by the contact gaps), and stepping on with the pairs and bounds of that rest pose
    would clamp every vertex back to within b_far of it (the falling ball moves centimetres in these 3 frames)."""
    cfg = load_config({"body": {"mesh": "icosphere", "params": {"subdivisions": 2, "radius": 0.05},
                                "position": [0.0, 0.08, 0.0]},
                       "solver": {"integrator": "xpbd", "dt": "auto", "substeps": 4}, "contact": {"self": True},
                       "walls": [{"type": "plane"}, {"type": "press", "point": [0.0, 0.15, 0.0],
                                                      "normal": [0.0, -1.0, 0.0], "velocity": [0.0, -0.5, 0.0],
                                                      "travel": 0.05}]})
    old = make_sim(cfg)
    rest = old.positions()
    old.step(3 * old.cfg.solver.substeps)
    new = make_sim(cfg)
    assert new.solver.contact.detections == 1 and not new.solver.contact.stale  # detected at the rest pose
    _carry_state(old, new)
    assert new.solver.contact.stale
    old.step(1)
    new.step(1)
    assert np.abs(old.positions() - rest).max() > 0.01
    # measured: the same to 1e-9 m; with the rest pose's cache 43 mm off
    np.testing.assert_allclose(new.positions(), old.positions(), rtol=0, atol=1e-6)


def test_pick_spring_stays_inside_the_explicit_limits():
    for hz in (0.5, 4.0, 20.0):
        for m_i, dt in ((1e-5, 1e-5), (1e-3, 1e-3), (1e-2, 1e-4)):
            k, c = pick_spring(total_mass=0.1, particle_mass=m_i, dt=dt, hz=hz)
            assert k * dt * dt / m_i <= 1.0 + 1e-12  # 4x inside k dt^2 / m < 4
            assert c * dt / m_i <= 0.5 + 1e-12  # 4x inside c dt / m < 2
            assert k > 0 and c > 0
    k, c = pick_spring(total_mass=0.1, particle_mass=1.0, dt=1e-5, hz=4.0)  # uncapped: the body rings at 4 Hz
    assert math.isclose(math.sqrt(k / 0.1) / (2 * math.pi), 4.0, rel_tol=1e-12)
    assert math.isclose(c / (2 * math.sqrt(k * 0.1)), 0.7, rel_tol=1e-12)


def test_the_readout_averages_frame_intervals_not_rates():
    """fps is the inverse of the average frame interval: frames of 17 and 500 ms in turn are 3.9 fps (an average of
    1 / dt read 29); steps/s and the real-time factor follow it; a paused frame steps nothing and keeps the factor
    (the panel then says paused, not a stale factor). With the worker, a frame's steps are those it was submitted
    with (the slider may have moved since: frames in flight)."""
    import types

    from crushfx.render.panel import Readout
    from crushfx.render.window import Sandbox

    app = types.SimpleNamespace(readout=Readout(), sim_ms=[], draw_ms=[], avg_frame_s=None, avg_steps=0.0,
                                tuning=types.SimpleNamespace(substeps=10), sim=types.SimpleNamespace(dt=1e-3),
                                paused=False, message="", alert=False, worker=None, shown=None)
    stats = {"time": 0.0, "kinetic_energy": 0.0, "plastic_springs": 0, "fractures": 0}
    for k in range(400):
        Sandbox._update_readout(app, 5.0, 1.0, (0.017, 0.5)[k % 2], stats)
    r = app.readout
    assert abs(r.fps - 1 / 0.2585) < 0.3, r.fps
    assert abs(r.steps_per_s - 10 * r.fps) < 0.5 and abs(r.real_time - 10 * 1e-3 * r.fps) < 2e-3
    factor = r.real_time
    for _ in range(100):  # paused: no step ran
        Sandbox._update_readout(app, None, 1.0, 0.016, stats)
    assert r.steps_per_s < 0.1 and abs(r.real_time - factor) < 1e-12 and abs(r.fps - 62.5) < 1.0
    app.worker, app.shown = object(), {"substeps": 20}  # the frames shown were submitted with 20, the slider says 10
    for _ in range(400):
        Sandbox._update_readout(app, 5.0, 1.0, 0.02, stats)
    assert abs(r.steps_per_s - 1000.0) < 1.0 and abs(r.real_time - 1.0) < 1e-3


def test_the_panels_reset_waits_for_the_next_frame_as_r_does():
    """The panel is drawn after the frame's step and before its trace row: its reset button, done at once, made that
    row frame 0 at t = 0 with the discarded frame's ms (R's rows start again at 1). The click is kept and done at
    the next frame's start, where R is."""
    import types

    from crushfx.render.window import Sandbox

    resets, rebuilds = [], []
    app = types.SimpleNamespace(reset_asked=False, rebuild_asked=False, tuning=None, worker=None, paused=False,
                                _reset=lambda: resets.append(1),
                                _rebuild=lambda carry_state: rebuilds.append(carry_state),
                                window=types.SimpleNamespace(get_events=lambda kind: []))
    Sandbox._apply(app, set(), {"reset"})
    assert not resets and app.reset_asked  # the frame's row is written before it
    Sandbox._events(app)
    assert resets == [1] and not app.reset_asked
    Sandbox._events(app)
    assert resets == [1]
    # the integrator switch too (at once, the frame's row had the carried frames' state with its own ms)
    Sandbox._apply(app, {"integrator"}, set())
    assert not rebuilds and app.rebuild_asked
    Sandbox._events(app)
    assert rebuilds == [True] and not app.rebuild_asked
