"""Analytic oracles for the core physics contracts of DESIGN.md: springs, mass, stability, strain limit,
plasticity, walls, pins, welding and n-ring springs, seamless normals."""

import math
import warnings
from pathlib import Path

import numpy as np
import pytest
from conftest import tol

import crushfx
from crushfx import geometry as geo

CONFIGS = Path(__file__).resolve().parent.parent / "configs"
EXPLICIT = 'solver.integrator="symplectic_euler"'
FLOOR = 'walls=[{type = "plane", point = [0.0, -1.0, 0.0], normal = [0.0, 1.0, 0.0]}]'  # fracture with a wall
TWO = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0]])
EDGE = np.array([[0, 1]])


def two_body(make_sim, k=100.0, c=0.0, mass=2.0, dt=1e-4, precision="f64", **extra):
    cfg = {"gravity": [0, 0, 0], "body": {"mass": mass},
           "springs": {"stiffness": k, "damping": c, "strain_iterations": 0},
           "solver": {"dt": dt, "precision": precision}}
    for section, values in extra.items():
        cfg.setdefault(section, {}).update(values)
    return make_sim(cfg, vertices=TWO, edges=EDGE)


def stretch(sim, length):
    x = sim.positions()
    x[1] = x[0] + [length, 0.0, 0.0]
    sim.set_positions(x)


def oscillation(sim, k: float, dt: float) -> tuple[float, list]:
    """The two-body ``sim`` stretched by 0.1 m on a spring of k N/m, run for 3 periods at dt: its measured period
    (s, the mean spacing of the separation's upward zero crossings, linearly interpolated) and its total energy
    (J) every 50 steps."""
    stretch(sim, 1.1)
    n = int(round(3 * 2 * math.pi / math.sqrt(2 * k) / dt))
    sep, energy = [], []
    for _ in range(n // 50):
        sim.step(50)
        x = sim.positions()
        s = sim.stats()
        sep.append(x[1, 0] - x[0, 0])
        energy.append(s["kinetic_energy"] + s["elastic_energy"])
    sep = np.array(sep) - 1.0
    t = 50 * dt * np.arange(1, len(sep) + 1)
    up = np.nonzero((sep[:-1] < 0) & (sep[1:] >= 0))[0]
    crossings = t[up] - sep[up] * (t[up + 1] - t[up]) / (sep[up + 1] - sep[up])
    return float(np.diff(crossings).mean()), energy


@pytest.mark.parametrize("precision", ["f32", "f64"])
def test_oscillator_period_and_energy_band(make_sim, precision):
    """Two particles of m = 1 kg on a spring: omega = sqrt(k (1/m1 + 1/m2)); symplectic Euler keeps the total
    energy in a band of relative width about omega dt / 2 (a modified-energy argument), no drift."""
    k, dt = 100.0, 1e-4
    sim = two_body(make_sim, k=k, dt=dt, precision=precision)
    omega = math.sqrt(k * 2.0)
    period = 2 * math.pi / omega
    measured, energy = oscillation(sim, k, dt)
    assert measured == pytest.approx(period, rel=2e-3)
    e0 = 0.5 * k * 0.1**2
    band = np.ptp(energy) / e0
    # symplectic Euler conserves v^2 + w^2 x^2 - dt w^2 x v exactly, so E swings by dt*w*E peak to peak (first
    # order in dt*w; 10 % allowance for higher orders and the 50-step sampling), and never drifts
    assert 0.8 * omega * dt < band < 1.1 * omega * dt
    assert abs(np.mean(energy) - e0) / e0 < omega * dt


def test_spring_force_formula(make_sim):
    """One step from a known state gives v1 = v0 + dt f / m with f = -k (L - L0) d - c ((vi - vj) . d) d."""
    k, c, m, dt = 50.0, 0.7, 1.0, 1e-3
    sim = two_body(make_sim, k=k, c=c, mass=2 * m, dt=dt)
    x = np.array([[0.0, 0.0, 0.0], [1.2, 0.5, 0.0]])
    v = np.array([[0.3, -0.2, 0.1], [-0.1, 0.4, 0.0]])
    sim.set_positions(x)
    sim.set_velocities(v)
    rest = 1.0
    d = (x[0] - x[1]) / np.linalg.norm(x[0] - x[1])
    length = np.linalg.norm(x[0] - x[1])
    f0 = -k * (length - rest) * d - c * np.dot(v[0] - v[1], d) * d
    sim.step(1)
    np.testing.assert_allclose(sim.velocities()[0], v[0] + dt * f0 / m, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(sim.velocities()[1], v[1] - dt * f0 / m, rtol=1e-12, atol=1e-12)


def test_stable_dt_is_the_oscillator_limit(make_sim):
    """dt_stable = 2 / omega for one undamped spring; 0.95 of it stays bounded, 1.05 of it blows up (and the build
    warns of that one only)."""
    k = 100.0
    sim = two_body(make_sim, k=k)
    omega = math.sqrt(2 * k)
    assert sim.stats()["dt_stable"] == pytest.approx(2 / omega, rel=1e-12)
    for factor, bounded in ((0.95, True), (1.05, False)):
        with warnings.catch_warnings(record=True) as said:
            warnings.simplefilter("always")
            s = two_body(make_sim, k=k, dt=factor * 2 / omega)
        assert [f"{factor:.3g}x the explicit stable dt" in str(w.message) for w in said] == ([] if bounded else [True])
        stretch(s, 1.1)
        try:
            s.step(400)
            e = s.stats()["elastic_energy"] + s.stats()["kinetic_energy"]
            stayed_bounded = e < 10 * 0.5 * k * 0.01
        except crushfx.UnstableError:
            stayed_bounded = False
        assert stayed_bounded == bounded


def test_damped_stable_dt_accounts_for_damping(make_sim):
    """With damping only (k = 0) the limit is 2 / g with g = c (1/m1 + 1/m2): the relative velocity of a pure
    damper decays when dt is below it and grows when above."""
    c, m = 4.0, 1.0
    g = c * 2 / m
    for factor, decays in ((0.9, True), (1.1, False)):
        with warnings.catch_warnings(record=True) as said:
            warnings.simplefilter("always")
            sim = two_body(make_sim, k=0.0, c=c, mass=2 * m, dt=factor * 2 / g)
        assert len(said) == (0 if decays else 1)  # the damping limit is the one the build warns of
        assert sim.stats()["dt_stable"] == pytest.approx(2 / g, rel=1e-12)
        sim.set_velocities(np.array([[1.0, 0, 0], [-1.0, 0, 0]]))
        try:
            sim.step(60)
            decayed = np.linalg.norm(sim.velocities()[0] - sim.velocities()[1]) < 2.0
        except crushfx.UnstableError:
            decayed = False
        assert decayed == decays


def test_unstable_run_raises_with_stable_dt(make_sim):
    with pytest.warns(UserWarning, match="explicit stable dt"):
        sim = two_body(make_sim, k=1e4, dt=0.05)
    stretch(sim, 1.5)
    with pytest.raises(crushfx.UnstableError, match="stable dt"):
        sim.step(2000)


def test_free_fall_matches_symplectic_euler(make_sim):
    """Under gravity only, symplectic Euler gives y_n = y_0 + g dt^2 n (n + 1) / 2 exactly."""
    n, g = 200, -9.81
    sim = make_sim({"gravity": [0, g, 0], "solver": {"dt": "auto", "precision": "f64"}, "body": {"mesh": "icosphere"}})
    dt = sim.dt
    y0 = sim.center_of_mass()[1]
    sim.step(n)
    assert sim.center_of_mass()[1] == pytest.approx(y0 + g * dt * dt * n * (n + 1) / 2, rel=1e-10)


def test_apply_acceleration_moves_the_centre_of_mass(make_sim):
    n = 100
    sim = make_sim({"gravity": [0, 0, 0], "solver": {"dt": "auto", "precision": "f64"}, "body": {"mesh": "icosphere"}})
    dt = sim.dt
    c0 = sim.center_of_mass()
    sim.apply_acceleration([2.0, 0.0, -1.0])
    sim.step(n)
    expected = c0 + np.array([2.0, 0.0, -1.0]) * dt * dt * n * (n + 1) / 2
    np.testing.assert_allclose(sim.center_of_mass(), expected, rtol=1e-9, atol=1e-12)


@pytest.mark.parametrize("distribution", ["uniform", "area"])
def test_mass_from_body_mass(make_sim, distribution):
    sim = make_sim({"body": {"mesh": "sheet", "mass": 0.3, "mass_distribution": distribution}, "gravity": [0, 0, 0]})
    masses = sim.solver.model.particle_mass.to_numpy()[: sim.n_particles]
    assert masses.sum() == pytest.approx(0.3, rel=1e-6)
    assert (np.ptp(masses) == pytest.approx(0.0, abs=1e-9)) == (distribution == "uniform")


def test_strain_limit_single_spring_exact(make_sim):
    """Provot: after the step no spring is outside Lr (1 +- max_strain); for one spring one sweep is exact."""
    for length, bound in ((3.0, 1.1), (0.5, 0.9)):
        sim = two_body(make_sim, k=0.0, springs={"max_strain": 0.1, "strain_iterations": 1})
        stretch(sim, length)
        sim.step(1)
        x = sim.positions()
        assert np.linalg.norm(x[1] - x[0]) == pytest.approx(bound, rel=1e-12)
        assert sim.stats()["max_strain"] == pytest.approx(0.1, rel=1e-9)


def test_strain_limit_on_a_stretched_sheet(make_sim):
    """A sheet stretched to 1.6x in one step ends with every spring within the limit (Gauss-Seidel sweeps)."""
    sim = make_sim({"gravity": [0, 0, 0], "body": {"mesh": "sheet", "params": {"nx": 8, "nz": 8}},
                    "springs": {"stiffness": 0.0, "damping": 0.0, "bending_rings": 2, "max_strain": 0.2,
                                "strain_iterations": 60},
                    "solver": {"dt": 1e-3, "precision": "f64"}})
    sim.set_positions(sim.positions() * [1.6, 1.0, 1.0])
    assert sim.stats()["max_strain"] > 0.5
    sim.step(1)
    assert sim.stats()["max_strain"] <= 0.2 + 1e-6


def _hold_and_release(make_sim, s, yield_strain=0.05, hardening=0.0):
    sim = two_body(make_sim, k=100.0, c=10.0, plasticity={"enabled": True, "yield_strain": yield_strain,
                                                          "hardening": hardening})
    stretch(sim, 1.0 + s)
    sim.pin([0, 1])
    sim.step(5)
    held = sim.rest_lengths()[0]
    sim.unpin([0, 1])
    sim.step(20000)
    x = sim.positions()
    return sim, held, np.linalg.norm(x[1] - x[0])


@pytest.mark.parametrize("s", [0.2, -0.3])
def test_plasticity_yield_point(make_sim, s):
    """Stretched (or compressed) past yield, held, released: Lr = L0 (1 + s) / (1 +- ey), and it stays."""
    ey = 0.05
    sim, held, final_length = _hold_and_release(make_sim, s, ey)
    expected = (1.0 + s) / (1.0 + math.copysign(ey, s))
    assert held == pytest.approx(expected, rel=1e-12)
    assert sim.rest_lengths()[0] == pytest.approx(expected, rel=1e-12)  # release does not move it again
    assert final_length == pytest.approx(expected, rel=1e-6)  # the spring comes to rest at its new length
    assert sim.stats()["plastic_springs"] == 1


def test_plasticity_below_yield_changes_nothing(make_sim):
    sim, held, final_length = _hold_and_release(make_sim, 0.04, 0.05)
    assert held == 1.0 and sim.rest_lengths()[0] == 1.0
    assert sim.plastic_strain()[0] == 0.0
    assert final_length == pytest.approx(1.0, rel=1e-6)


def test_plasticity_hardening_raises_the_yield(make_sim):
    """With hardening h the spring stops where |e| = yield + h p, p counting the new plastic strain."""
    y, h, s = 0.05, 2.0, 0.3
    sim, held, _ = _hold_and_release(make_sim, s, y, h)
    p = sim.plastic_strain()[0]
    assert p == pytest.approx(held - 1.0, rel=1e-12)  # p = (Lr - L0) / L0 in tension
    assert (1.0 + s - held) / held == pytest.approx(y + h * p, rel=1e-10)
    assert 1.0 < held < (1.0 + s) / (1.0 + y)  # hardening: less plastic flow than the perfectly plastic spring


def _particles_toward_wall(make_sim, walls, speed, dt, n=64, seed=0):
    rng = np.random.default_rng(seed)
    x = rng.uniform(-0.2, 0.2, (n, 3))
    edges = np.stack([np.arange(0, n, 2), np.arange(1, n, 2)], axis=1)
    sim = make_sim({"gravity": [0, 0, 0], "walls": walls, "solver": {"dt": dt},
                    "springs": {"stiffness": 10.0, "damping": 0.0, "strain_iterations": 0}}, vertices=x, edges=edges)
    v = rng.normal(size=(n, 3))
    sim.set_velocities(speed * v / np.linalg.norm(v, axis=1, keepdims=True))
    return sim


@pytest.mark.parametrize("speed,dt", [(1.0, 1e-3), (1e3, 1e-3), (1e4, 1e-2), (1e6, 1e-4)])
def test_no_tunnelling_through_box(make_sim, speed, dt):
    """However fast and however large the step, no particle ends outside the box."""
    sim = _particles_toward_wall(make_sim, [{"type": "box", "min": [-0.5] * 3, "max": [0.5] * 3}], speed, dt)
    for _ in range(20):
        sim.step(1)
        assert np.all(np.abs(sim.positions()) <= 0.5 + tol("f32", 0.5))


@pytest.mark.parametrize("response", ["project", "revert"])
def test_no_tunnelling_through_plane_and_press(make_sim, response):
    walls = [{"type": "plane", "point": [0, -0.5, 0], "normal": [0, 1, 0], "response": response},
             {"type": "press", "point": [0, 0.5, 0], "normal": [0, -1, 0], "velocity": [0, -50.0, 0],
              "travel": 0.9, "response": response}]
    sim = _particles_toward_wall(make_sim, walls, 1e4, 1e-3)
    for i in range(60):
        sim.step(1)
        y = sim.positions()[:, 1]
        press_y = 0.5 - min(50.0 * sim.time, 0.9)
        assert np.all(y >= -0.5 - tol("f32", 0.5)), i
        assert np.all(y <= press_y + tol("f32", 0.5)), i


@pytest.mark.parametrize("response", ["project", "revert"])
def test_fixed_walls_baked_into_the_kernel_match_the_general_raycast(make_sim, response):
    """Walls that never move are constants of the raycast (walls.py WallSet.fixed): particles thrown at a box, a
    tilted plane (friction, restitution) and a press at rest end where the general path over the wall fields puts
    them, to round-off (the compiler folds constants in its own order), and no particle tunnels through any."""
    walls = [{"type": "box", "min": [-0.5] * 3, "max": [0.5] * 3, "friction": 0.3, "restitution": 0.5,
              "response": response},
             {"type": "plane", "point": [0.1, -0.3, 0.0], "normal": [0.3, 1.0, -0.2], "friction": 0.1,
              "restitution": 0.2, "response": response},
             {"type": "press", "point": [0, 0.4, 0], "normal": [0, -1, 0], "velocity": [0, 0, 0], "travel": 0.0,
              "response": response}]
    out = []
    for baked in (True, False):
        sim = _particles_toward_wall(make_sim, walls, 30.0, 1e-3)
        assert sim.solver.walls.static
        sim.solver.walls.static = baked  # before the first step compiles the raycast
        sim.step(30)
        out.append(sim.positions())
        n = np.array([0.3, 1.0, -0.2]) / np.linalg.norm([0.3, 1.0, -0.2])
        assert np.all(np.abs(out[-1]) <= 0.5 + tol("f32", 0.5))
        assert np.all((out[-1] - [0.1, -0.3, 0.0]) @ n >= -tol("f32", 0.5))
        assert np.all(out[-1][:, 1] <= 0.4 + tol("f32", 0.5))
    assert np.abs(out[0] - out[1]).max() <= tol("f32", 0.5)


def test_wall_restitution_and_friction(make_sim):
    """A particle hitting the floor at (vt, -vn): restitution e gives +e vn, Coulomb friction mu removes
    mu (1 + e) vn of the tangential speed."""
    e, mu, vt, vn, dt = 0.5, 0.2, 3.0, 2.0, 1e-3
    x = np.array([[0.0, 0.001, 0.0], [5.0, 5.0, 5.0]])
    sim = make_sim({"gravity": [0, 0, 0], "solver": {"dt": dt, "precision": "f64"},
                    "springs": {"stiffness": 0.0, "damping": 0.0, "strain_iterations": 0},
                    "walls": [{"type": "plane", "friction": mu, "restitution": e}]}, vertices=x, edges=EDGE)
    sim.set_velocities(np.array([[vt, -vn, 0.0], [0.0, 0.0, 0.0]]))
    sim.step(1)
    v = sim.velocities()[0]
    assert v[1] == pytest.approx(e * vn, rel=1e-12)
    assert v[0] == pytest.approx(vt - mu * (1 + e) * vn, rel=1e-12)
    assert sim.positions()[0, 1] == pytest.approx(0.0, abs=1e-15)
    assert sim.positions()[0, 0] == pytest.approx(dt * v[0], rel=1e-12)  # the slide lost what the velocity lost


@pytest.mark.parametrize("integrator", ["symplectic_euler", "xpbd"])
@pytest.mark.parametrize("angle, sticks", [(20.0, True), (40.0, False)])
def test_a_particle_on_a_tilted_wall_sticks_below_the_friction_angle_and_slides_above(make_sim, integrator, angle,
                                                                                      sticks):
    """Static friction holds the position, not only the velocity: below the friction angle (atan 0.5 = 26.6 deg) a
    particle resting on the wall stays where it is (when friction acted on the velocity alone, each step's slide
    under gravity, g sin h^2, stayed: 1.34 mm in 0.4 s at 20 deg); above it, it slides at g (sin - mu cos)."""
    mu, dt = 0.5, 1e-3
    th = math.radians(angle)
    normal = [-math.sin(th), math.cos(th), 0.0]  # downhill is -x
    x = np.array([[0.0, 0.0, 0.0], [5.0, 5.0, 5.0]])
    sim = make_sim({"gravity": [0, -9.81, 0], "solver": {"dt": dt, "precision": "f64", "integrator": integrator},
                    "springs": {"stiffness": 0.0, "damping": 0.0, "strain_iterations": 0},
                    "walls": [{"type": "plane", "normal": normal, "friction": mu}]}, vertices=x, edges=EDGE)
    sim.pin([1])
    downhill = np.array([-math.cos(th), -math.sin(th), 0.0])
    along = []
    for _ in range(3):  # three positions 0.2 s apart
        along.append(sim.positions()[0] @ downhill)
        sim.step(200)
    if sticks:
        assert abs(along[2] - along[0]) < 1e-9, f"crept {(along[2] - along[0]) * 1e3:.3f} mm in 0.4 s"
    else:
        accel = (along[2] - 2 * along[1] + along[0]) / 0.2 ** 2
        assert accel == pytest.approx(9.81 * (math.sin(th) - mu * math.cos(th)), rel=0.02)


def test_revert_response_returns_to_previous_position(make_sim):
    x = np.array([[0.3, 0.01, 0.2], [5.0, 5.0, 5.0]])
    sim = make_sim({"gravity": [0, 0, 0], "solver": {"dt": 1e-2, "precision": "f64"},
                    "springs": {"stiffness": 0.0, "damping": 0.0, "strain_iterations": 0},
                    "walls": [{"type": "plane", "response": "revert", "friction": 0.0}]}, vertices=x, edges=EDGE)
    sim.set_velocities(np.array([[1.0, -5.0, 0.0], [0.0, 0.0, 0.0]]))
    sim.step(1)
    np.testing.assert_allclose(sim.positions()[0], x[0], rtol=1e-12)


def test_pinned_particles_move_at_their_velocity(make_sim):
    sim = two_body(make_sim, k=100.0, dt=1e-3)
    stretch(sim, 1.5)
    sim.pin([0], velocity=(0.0, 1.0, 0.0))
    x0 = sim.positions()[0]
    sim.step(100)
    np.testing.assert_allclose(sim.positions()[0], x0 + [0.0, 0.1, 0.0], atol=1e-12)
    assert list(sim.pinned()) == [0]


def test_config_pins_and_body_velocity_are_the_initial_state_and_what_reset_restores(make_sim):
    """[[pins]] boxes in order (the later one wins where two overlap) and body.velocity for the free particles are
    in the state the build writes; reset() restores exactly them, dropping a pin made through the API."""
    x = np.array([[0.0, 0, 0], [1.0, 0, 0], [2.0, 0, 0], [3.0, 0, 0]])
    cfg = {"gravity": [0, 0, 0], "solver": {"dt": 1e-3, "precision": "f64"},
           "body": {"velocity": [0.0, 0.0, 2.0]}, "springs": {"stiffness": 0.0, "damping": 0.0},
           "pins": [{"min": [-0.5, -1, -1], "max": [1.5, 1, 1], "velocity": [1.0, 0, 0]},
                    {"min": [0.5, -1, -1], "max": [1.5, 1, 1], "velocity": [0.0, -1.0, 0]}]}
    sim = make_sim(cfg, vertices=x, edges=np.array([[0, 1], [2, 3]]))
    want = np.array([[1.0, 0, 0], [0, -1.0, 0], [0, 0, 2.0], [0, 0, 2.0]])
    for _ in range(2):
        assert list(sim.pinned()) == [0, 1]
        np.testing.assert_array_equal(sim.velocities(), want)
        sim.step(10)  # no force: every particle moves at its initial velocity
        np.testing.assert_allclose(sim.positions(), x + 10 * 1e-3 * want, atol=1e-14)
        sim.pin([3])
        sim.reset()
    np.testing.assert_array_equal(sim.positions(), x)


def test_a_pin_box_holding_no_particle_names_the_box_before_allocating(make_sim):
    from crushfx.physics.fields import FieldGroup

    live = FieldGroup.live_bytes
    cfg = {"pins": [{"min": [5.0, 5, 5], "max": [6.0, 6, 6]}]}
    with pytest.raises(crushfx.ConfigError, match=r"pins: the box \(5.0, 5.0, 5.0\)\.\.\(6.0, 6.0, 6.0\) holds no"):
        make_sim(cfg, vertices=TWO, edges=EDGE)
    assert FieldGroup.live_bytes == live  # refused before any field was allocated


@pytest.mark.parametrize("scene,overrides", [(s.name, []) for s in sorted(CONFIGS.glob("*.toml"))
                                             if not s.name.startswith("direct")]
                         + [("can_crush.toml", [EXPLICIT]), ("sheet_tear.toml", [EXPLICIT]),
                            ("bouncy.toml", ['solver.integrator="verlet"']),
                            ("bouncy.toml", ['solver.integrator="implicit_euler"']),
                            ("sheet_tear.toml", [FLOOR]), ("sheet_tear.toml", [FLOOR, EXPLICIT])])
def test_a_build_writes_its_fields_in_one_launch_before_any_kernel_reads_them(make_sim, monkeypatch, scene,
                                                                              overrides):
    """Every object's build-time writes are queued and sent as one FieldWriter launch (fields.Uploads); no kernel
    and no Python-scope field access runs while a write is queued (it would read stale fields, or be overwritten by
    the send). Without fracture that is the build's only launch; with it, model and state are sent before the
    fracture phase (it reads the body while it is built) and the objects after it write at once."""
    from taichi.lang import kernel_impl
    from taichi.lang.field import ScalarField
    from taichi.lang.matrix import MatrixField

    from crushfx.physics.fields import Uploads

    launches, launch, before = [], kernel_impl.Kernel.launch_kernel, Uploads.pending()

    def checked(kernel, *args):
        assert Uploads.pending() == before, f"{kernel.func.__qualname__} ran while writes were queued"
        launches.append(kernel.func.__qualname__)
        return launch(kernel, *args)

    def guarded(method):
        def access(field, *args):
            assert Uploads.pending() == before, "a field was read or written from Python while writes were queued"
            return method(field, *args)
        return access

    monkeypatch.setattr(kernel_impl.Kernel, "launch_kernel", checked)
    for cls in (ScalarField, MatrixField):
        for name in ("__getitem__", "__setitem__"):
            monkeypatch.setattr(cls, name, guarded(getattr(cls, name)))
    sim = make_sim(crushfx.load_config(CONFIGS / scene, overrides))
    monkeypatch.undo()
    assert Uploads.pending() == before
    upload = "_Layout._copy"  # the kernel of a FieldWriter (and of a FieldReader, which no build uses)
    # xpbd with self-contact and a moving wall paces its substeps by the contact gaps at rest (solver.xpbd_substeps):
    # its build then detects once, after the upload (the detection the first step would otherwise run)
    paced = sim.solver.contact is not None and sim.solver.contact.detections == 1
    if sim.solver.fracture is None and not paced:
        assert launches == [upload]
    elif paced:
        assert launches[:2] == [upload, "Detection._detect"] and sim.solver.contact.stale is False
    else:
        assert launches[0] == upload


def test_field_reader_and_writer_round_trip_every_kind_of_field_exactly():
    """FieldReader (checkpoints: one kernel for all of a body's fields) returns what to_numpy returns, dtype and
    shape included, for scalar, vector and matrix fields, 0-D ones, f32, f64 and i32; FieldWriter writes it back
    exactly; a 64-bit integer field, which int32 cannot carry, is refused."""
    import taichi as ti

    from crushfx.physics.fields import FieldGroup, FieldReader, FieldWriter

    g = FieldGroup()
    fields = [g.scalar(ti.f32, 7), g.vector(3, ti.f64, 5), g.matrix(3, 2, ti.f32, 4), g.scalar(ti.i32, 6),
              g.vector(3, ti.f32), g.scalar(ti.i32)]
    wide = g.scalar(ti.i64, 2)
    g.finalize()
    try:
        rng = np.random.default_rng(7)
        values = [rng.normal(size=7).astype(np.float32), rng.normal(size=(5, 3)),
                  rng.normal(size=(4, 3, 2)).astype(np.float32), rng.integers(-2**31, 2**31 - 1, 6),
                  rng.normal(size=3).astype(np.float32), np.int64(-123456789)]
        FieldWriter(fields).write(values)
        got = FieldReader(fields).read()
        for f, v, a in zip(fields, values, got, strict=True):
            ref = f.to_numpy()
            assert a.dtype == ref.dtype and a.shape == ref.shape and np.array_equal(a, ref)
            assert np.array_equal(a, np.asarray(v).astype(ref.dtype))
        with pytest.raises(TypeError, match="i64"):
            FieldReader([wide])
    finally:
        g.destroy()


def test_welding_and_ring_springs_on_a_cube(make_sim):
    """cube(n=2) has 24 display vertices and 8 particles; ring-1 springs are the 18 mesh edges."""
    sim = make_sim({"body": {"mesh": "cube", "params": {"n": 2}}, "springs": {"bending_rings": 1}})
    assert sim.n_particles == 8 and len(sim.arrays.display_to_particle) == 24
    assert len(sim.springs()) == 18
    sim3 = make_sim({"body": {"mesh": "cube", "params": {"n": 4}}, "springs": {"bending_rings": 3}})
    assert sim3.n_particles == 6 * 16 - 12 * 4 + 8
    _, tris = sim3.mesh()
    pairs, ring = geo.ring_springs(sim3.n_particles, tris, 3)
    assert len(sim3.springs()) == len(pairs)
    np.testing.assert_allclose(sim3.rest_lengths(),
                               np.linalg.norm(np.diff(sim3.positions()[sim3.springs()], axis=1)[:, 0], axis=1))


def test_edges_given_are_exactly_the_springs(make_sim):
    x = np.eye(3)
    edges = np.array([[0, 1], [1, 2]])
    sim = make_sim({}, vertices=x, edges=edges, triangles=np.array([[0, 1, 2]]))
    np.testing.assert_array_equal(sim.springs(), edges)


def test_seamless_normals_on_a_uv_sphere(make_sim):
    """Display vertices at the UV seam share their particle's normal, and normals are close to radial."""
    from crushfx.render.view import SceneView

    sim = make_sim({"body": {"mesh": "sphere"}})
    view = SceneView(sim, sim.cfg.render)
    view.update()
    normals = view.vertex_normal.to_numpy()
    vp = sim.arrays.display_to_particle
    assert len(vp) > sim.n_particles  # the mesh really has seam duplicates
    for p in np.nonzero(np.bincount(vp) > 1)[0][:50]:
        group = normals[vp == p]
        assert np.abs(group - group[0]).max() == 0.0
    positions = view.vertex_position.to_numpy()
    radial = positions / np.linalg.norm(positions, axis=1, keepdims=True)
    assert np.min(np.sum(radial * normals, axis=1)) > math.cos(math.radians(6))
    view.destroy()


def test_can_crush_yields_and_stays_above_the_floor(make_sim):
    """The default scene: after the press has come down, many springs have yielded (the can is crumpled),
    the can is shorter than it was, nothing went through the floor, the state is finite."""
    sim = make_sim(crushfx.load_config("configs/can_crush.toml"))
    h0 = np.ptp(sim.positions()[:, 1])
    for _ in range(40):
        sim.step_frame()
    s = sim.stats()
    y = sim.positions()[:, 1]
    assert s["finite"] and s["plastic_springs"] > 0.2 * s["springs"]
    assert np.ptp(y) < 0.7 * h0
    assert y.min() >= -1e-6


def test_a_body_starting_behind_a_wall_is_warned_of(make_sim):
    """A body that starts behind a wall is put in front by the first steps, which gives it kinetic energy (bouncy
    moved 0.25 m along x, 0.05 m through its box's side wall, from rest: 1.35 J after its first frame): one warning
    at the build, naming the depth; the shipped scenes start in front of theirs."""
    with pytest.warns(UserWarning, match=r"the body starts 0\.05 m behind a wall"):
        make_sim(crushfx.load_config("configs/bouncy.toml", ["body.position=[0.25, 0.0, 0.0]"]))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        make_sim(crushfx.load_config("configs/bouncy.toml"))
