"""The Python API's arguments: bad input is one clear error naming the argument (never a silent coercion, a default
that blows up, or a traceback from inside numpy or Taichi), and the defaults make a body that behaves."""

import math
import warnings

import numpy as np
import pytest

import crushfx
from crushfx import runtime

TWO = {"vertices": [[0.0, 0.0, 0.0], [0.1, 0.0, 0.0]], "edges": [[0, 1]]}


@pytest.mark.parametrize("mesh", ["sphere", "cube", "sheet"])
def test_the_default_dt_keeps_a_built_in_body_stable(make_sim, mesh):
    """solver.dt's default is "auto" (half the explicit stable dt): a resting body of the defaults keeps its
    shape (the fixed 1e-4 s it used to be was 2-10x past the stable dt of every built-in mesh; the sphere reached
    6.5 kJ and 104 % strain in a frame, finite, so nothing said so). A frame later every spring is within 1 % of
    its rest length and the kinetic energy is under what a 1 m/s drift would give."""
    sim = make_sim({"gravity": [0, 0, 0], "body": {"mesh": mesh}})
    assert sim.cfg.solver.dt == "auto" and sim.dt == pytest.approx(0.5 * sim.solver.dt_stable)
    for _ in range(3):
        sim.step_frame()
    s = sim.stats()
    assert s["finite"] and s["max_strain"] < 0.01
    assert s["kinetic_energy"] < 0.5 * sim.arrays.masses.sum() * 1.0**2


def test_a_fixed_dt_past_the_explicit_limit_is_said_at_the_build(make_sim):
    """A fixed explicit dt above the stable dt is a warning naming both (the stability bench crosses the limit on
    purpose, so it is not refused); xpbd and implicit Euler are stable at any dt and say nothing."""
    with pytest.warns(UserWarning, match=r"solver.dt = 0.0001 s is [\d.]+x the explicit stable dt") as seen:
        sim = make_sim({"solver": {"dt": 1e-4}, "body": {"mesh": "sphere"}})
    ratio = float(str(seen[0].message).split(" s is ")[1].split("x")[0])
    assert ratio == pytest.approx(1e-4 / sim.solver.dt_stable, rel=1e-2) and ratio > 1
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        for integrator in ("xpbd", "implicit_euler"):
            make_sim({"solver": {"dt": 1e-4, "integrator": integrator}, "body": {"mesh": "sphere"}})
        make_sim({"solver": {"dt": 1e-6}, "body": {"mesh": "sphere"}})


@pytest.mark.parametrize("call, error, needle", [
    (lambda s: s.step(-1), ValueError, "step: n: expected an integer >= 0, got -1"),
    (lambda s: s.step(2.7), ValueError, "step: n"),
    (lambda s: s.step("3"), ValueError, "step: n"),
    (lambda s: s.step(True), ValueError, "step: n"),
    (lambda s: s.pin([1.7]), ValueError, "indices: expected integer particle indices"),
    (lambda s: s.pin([True, False]), ValueError, "indices: expected integer particle indices"),
    (lambda s: s.pin([2]), IndexError, "indices: particle index 2 out of range [0, 2)"),
    (lambda s: s.unpin([0, -1]), IndexError, "indices: particle index -1 out of range [0, 2)"),
    (lambda s: s.pin([0], velocity=(np.nan, 0, 0)), ValueError, "pin: velocity: contains NaN or Inf"),
    (lambda s: s.pin([0], velocity=(1, 2)), ValueError, "pin: velocity: expected 3 numbers"),
    (lambda s: s.apply_acceleration([np.inf, 0, 0]), ValueError, "apply_acceleration: a: contains NaN or Inf"),
    (lambda s: s.apply_acceleration(3.0), ValueError, "apply_acceleration: a: expected 3 numbers"),
    (lambda s: s.apply_acceleration(["x", 0, 0]), ValueError, "apply_acceleration: a: expected 3 numbers"),
    (lambda s: s.set_positions("abc"), ValueError, "positions: expected"),
    (lambda s: s.apply_acceleration(["1", "2", "3"]), ValueError, "apply_acceleration: a: expected 3 numbers"),
    (lambda s: s.apply_acceleration([True, False, True]), ValueError, "apply_acceleration: a: expected 3 numbers"),
    (lambda s: s.apply_acceleration(np.zeros(40)), ValueError, "got ndarray of shape (40,), float64"),
    (lambda s: s.step(np.arange(40)), ValueError, "got ndarray of shape (40,)"),
])
def test_bad_arguments_name_themselves_and_change_nothing(make_sim, call, error, needle):
    sim = make_sim({"gravity": [0, 0, 0]}, **TWO)
    before = (sim.positions(), sim.velocities(), sim.pinned(), sim.solver.push.copy(), sim.solver.n_steps)
    with pytest.raises(error) as err:
        call(sim)
    assert needle in str(err.value) and "\n" not in str(err.value)
    after = (sim.positions(), sim.velocities(), sim.pinned(), sim.solver.push, sim.solver.n_steps)
    assert all(np.array_equal(a, b) for a, b in zip(before, after, strict=True))


def test_good_index_forms_still_pin(make_sim):
    sim = make_sim({"gravity": [0, 0, 0]}, **TWO)
    sim.pin(np.int64(1), velocity=np.array([0.0, 1.0, 0.0]))
    sim.pin([])
    assert sim.pinned().tolist() == [1]
    sim.pin(np.nonzero(np.array([True, False])))  # np.nonzero / np.where of a mask: its 1-tuple
    assert sim.pinned().tolist() == [0, 1]
    sim.unpin(np.array([[0]]))  # any integer array, flattened as before
    assert sim.pinned().tolist() == [1]
    sim.step(np.int32(10))
    assert sim.velocities()[1].tolist() == [0.0, 1.0, 0.0] and sim.solver.n_steps == 10


def test_a_closed_simulation_says_so(make_sim):
    sim = make_sim({"gravity": [0, 0, 0]}, **TWO)
    sim.close()
    x = np.zeros((2, 3))
    # every call of the README's API table (springs() read a host copy and answered after close)
    for use in (lambda: sim.step(1), sim.step_frame, sim.positions, sim.velocities, lambda: sim.set_positions(x),
                lambda: sim.set_velocities(x), lambda: sim.pin([0]), lambda: sim.unpin([0]), sim.pinned, sim.springs,
                sim.rest_lengths, sim.plastic_strain, sim.mesh, sim.stats, lambda: sim.apply_acceleration([0, 0, 0]),
                sim.center_of_mass, sim.reset):
        with pytest.raises(RuntimeError, match="this Simulation is closed"):
            use()
    sim.close()  # twice is fine


@pytest.mark.parametrize("source, needle", [
    (42, "got int"), ([1], "got list"), (b"configs/bouncy.toml", "got bytes")])
def test_load_config_refuses_what_is_not_a_scene(source, needle):
    with pytest.raises(crushfx.ConfigError, match=f"load_config: expected a scene path.*{needle}"):
        crushfx.load_config(source)


@pytest.mark.parametrize("overrides", ["solver.dt=1e-5", [3], ("solver.dt=1e-5", None)])
def test_overrides_must_be_a_list_of_strings(overrides):
    with pytest.raises(crushfx.ConfigError, match="overrides: expected a list of 'KEY=VALUE' strings"):
        crushfx.load_config(None, overrides)
    assert crushfx.load_config(None, ["solver.dt=1e-5"]).solver.dt == 1e-5


def test_from_mesh_weld_is_a_bool(make_sim):
    with pytest.raises(ValueError, match="from_mesh: weld must be True or False, got 'no'"):
        make_sim({"gravity": [0, 0, 0]}, weld="no", **TWO)
    with pytest.raises(crushfx.ConfigError, match="got list"):
        make_sim([1], **TWO)


def test_from_mesh_weld_maps_the_given_edges_onto_the_welded_particles(make_sim):
    """weld=True with edges (the springs of Simulation.from_mesh, numpy only): coincident vertices become one
    particle and each edge joins the particles its vertices weld into, the same body as the welded arrays given
    directly; an edge whose two ends weld together, or two edges that become one pair, are refused naming the rows
    and the weld (it was ignored: 6 particles and no refusal)."""
    from crushfx import builder

    cfg = crushfx.load_config({"gravity": [0, 0, 0]})
    square = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], float)
    v = np.concatenate([square[:3], square[[0, 2, 3]]])  # two triangles, corners 0 and 2 given twice
    tris = np.array([[0, 1, 2], [3, 4, 5]])
    edges = np.array([[0, 1], [1, 2], [2, 0], [4, 5], [5, 3]])
    welded = builder.build_from_surface(cfg, v, tris, edges, weld=True)
    direct = builder.build_from_surface(cfg, square, np.array([[0, 1, 2], [0, 2, 3]]),
                                        np.array([[0, 1], [1, 2], [2, 0], [2, 3], [3, 0]]), weld=False)
    np.testing.assert_array_equal(welded.positions, direct.positions)
    np.testing.assert_array_equal(welded.springs, direct.springs)
    np.testing.assert_array_equal(welded.rest_lengths, direct.rest_lengths)
    np.testing.assert_array_equal(welded.display_to_particle, [0, 1, 2, 0, 2, 3])
    with pytest.raises(crushfx.MeshError, match=r"rows 2 \[0, 2\] and 5 \[3, 4\] weld into one pair of particles "
                                                r"\[0, 2\]; give one of them"):
        builder.build_from_surface(cfg, v, tris, np.concatenate([edges, [[3, 4]]]), weld=True)
    with pytest.raises(crushfx.MeshError, match=r"row 1 \[0, 3\] joins two vertices that weld=True merges into "
                                                r"particle 0"):
        builder.build_from_surface(cfg, v, tris, np.array([[0, 1], [0, 3]]), weld=True)
    assert len(builder.build_from_surface(cfg, v, tris, edges, weld=False).positions) == 6  # one to one
    sim = make_sim(cfg, vertices=v, triangles=tris, edges=edges, weld=True)  # the API passes weld on
    assert sim.positions().shape == (4, 3) and sim.springs().tolist() == direct.springs.tolist()


@pytest.mark.parametrize("arch, threads, needle", [
    ("cuda", None, "--arch cuda: Taichi already runs on"), ("vulkan", None, "--arch vulkan: Taichi already runs"),
    ("gpu", None, "--arch gpu: Taichi already runs"), ("cpu", 7, "--threads 7: Taichi already runs with"),
    ("tpu", None, "--arch: must be one of"), ("cpu", -1, "--threads: must be an integer from 1 to 256, got -1"),
    ("cpu", 1.5, "--threads: must be an integer from 1"), ("cpu", 100000, "from 1 to 256, got 100000")])
def test_a_second_init_asking_for_another_setup_is_refused(arch, threads, needle):
    """Taichi is set up once per process (conftest: the CPU, default threads): asking for another backend or
    thread count afterwards is refused, not silently ignored; asking for the same returns it."""
    with pytest.raises(crushfx.ConfigError, match=needle.replace("[", r"\[")):
        crushfx.init(arch, threads=threads)
    assert crushfx.init("cpu") == crushfx.init("auto") == runtime.backend()


def test_direct_controls_are_checked_when_set():
    """The direct model's panel values: a bad radius is refused when it is set, before an update uses it."""
    with crushfx.Simulation("configs/direct_cube50.toml") as sim:
        before = (sim.time, sim.positions())
        for name, value in (("radius", -1.0), ("max_deviation", 0.0), ("c", math.nan), ("noise", -0.1),
                            ("strength", math.inf), ("radius", "wide")):
            with pytest.raises(ValueError, match=f"direct.{name}: must be a finite number"):
                setattr(sim, name, value)
        with pytest.raises(ValueError, match="apply_acceleration: a: contains NaN"):
            sim.apply_acceleration([np.nan, 0, 0])
        with pytest.raises(ValueError, match="step: n"):
            sim.step(-3)
        assert sim.time == before[0] and np.array_equal(sim.positions(), before[1])
        sim.radius, sim.noise = 0.04, 0.0
        sim.step_frame()
        assert sim.radius == 0.04 and sim.time > 0
