"""Stability at the extremes (issue 6): each case stays finite and bounded, or raises UnstableError, never a NaN."""

import numpy as np
import pytest

import crushfx
from crushfx.bench.scenes import cloth_grid

INTEGRATORS = ["symplectic_euler", "verlet", "implicit_euler"]


def total_energy(sim):
    s = sim.stats()
    return s["kinetic_energy"] + s["elastic_energy"]


def perturbed_sheet(make_sim, integrator, k, dt, n=6, amplitude=0.01, **extra):
    """An n x n cloth grid (spacing 0.1 m, 0.1 kg) without gravity, its vertices displaced at random."""
    v, t, e = cloth_grid(n, 0.1)
    cfg = {"gravity": [0, 0, 0], "body": {"mass": 0.1},
           "springs": {"stiffness": k, "damping": 0.0, "strain_iterations": 0},
           "solver": {"integrator": integrator, "dt": dt, "cg_iterations": 200}}
    for section, values in extra.items():
        cfg.setdefault(section, {}).update(values)
    sim = make_sim(cfg, vertices=v, triangles=t, edges=e)
    sim.set_positions(v + np.random.default_rng(1).normal(0, amplitude, v.shape))
    return sim


@pytest.mark.parametrize("integrator", INTEGRATORS)
def test_stiff_springs_with_auto_dt_stay_finite(make_sim, integrator):
    """k = 1e7 N/m with dt = "auto": finite, and the energy never exceeds the initial energy by more than the
    symplectic band (explicit: ~ w dt = 2 safety = 1, so at most 2x) or at all (implicit, dissipative)."""
    sim = perturbed_sheet(make_sim, integrator, 1e7, "auto")
    e0 = total_energy(sim)
    for _ in range(10):
        sim.step(20)
        assert total_energy(sim) <= (1.0 + 1e-3 if integrator == "implicit_euler" else 2.0) * e0


def test_implicit_euler_at_large_dt_and_stiffness_is_bounded(make_sim):
    """Implicit Euler at dt = 1e-2 s with k = 1e6 N/m (w dt ~ 100 times the explicit limit): energy only decays."""
    sim = perturbed_sheet(make_sim, "implicit_euler", 1e6, 1e-2)
    assert sim.dt > 50 * sim.solver.dt_stable
    energy = [total_energy(sim)]
    for _ in range(20):
        sim.step(1)
        energy.append(total_energy(sim))
    assert np.all(np.isfinite(energy))
    assert max(energy[1:]) <= energy[0] * (1 + 1e-3)  # CG stops at 1e-5 relative residual: round-off only


@pytest.mark.parametrize("integrator", INTEGRATORS)
def test_mass_ratio_1e6_between_neighbours(make_sim, integrator):
    """Alternating 1 kg / 1e-6 kg particles on a sheet: the auto dt follows the light ones (set_masses re-derives
    it) and the energy stays bounded."""
    sim = perturbed_sheet(make_sim, integrator, 100.0, "auto")
    dt_uniform = sim.solver.dt_stable
    m = np.where(np.arange(sim.n_particles) % 2 == 0, 1.0, 1e-6)
    sim.solver.set_masses(m)
    # w_light^2 / w_uniform^2 ~ (1 / 1e-6) / (2 / 2.8e-3 kg): the stable dt shrinks ~37x
    assert sim.solver.dt_stable < dt_uniform / 30
    e0 = total_energy(sim)
    sim.step(400)
    assert total_energy(sim) <= (1.0 + 1e-3 if integrator == "implicit_euler" else 2.0) * e0


@pytest.mark.parametrize("integrator", INTEGRATORS)
@pytest.mark.parametrize("gap", [0.0, 1e-9])
def test_zero_and_near_zero_length_springs(make_sim, integrator, gap):
    """Coincident (and 1e-9 m apart) vertices joined by springs, with the strain limit and plasticity on: the
    zero-length direction is skipped (no division by L = 0), everything stays finite."""
    x = np.array([[0, 0, 0], [gap, 0, 0], [0.1, 0, 0], [0.1, 0.1, 0]], float)
    edges = np.array([[0, 1], [1, 2], [0, 2], [2, 3], [1, 3]])
    cfg = {"solver": {"integrator": integrator, "dt": "auto"}, "springs": {"stiffness": 1e3, "strain_iterations": 2},
           "plasticity": {"enabled": True}, "walls": [{"type": "plane", "point": [0, -0.05, 0]}]}
    sim = make_sim(cfg, vertices=x, edges=edges)
    sim.step(500)  # step() raises UnstableError on any non-finite value
    assert sim.stats()["finite"] and sim.positions()[:, 1].min() >= -0.05 - 1e-6


def test_degenerate_triangle_in_the_input(make_sim):
    """A zero-area triangle (three collinear vertices) is dropped with a warning; the body steps finitely."""
    v, t, _ = cloth_grid(4, 0.1)
    v = np.vstack([v, [[0.5, 0, 0], [0.6, 0, 0], [0.7, 0, 0]]])
    t = np.vstack([t, [[16, 17, 18], [3, 16, 17]]])
    with pytest.warns(UserWarning, match="degenerate"):
        sim = make_sim({"solver": {"dt": "auto"}}, vertices=v, triangles=t)
    sim.step(200)
    assert sim.stats()["finite"]


@pytest.mark.parametrize("integrator", INTEGRATORS)
def test_press_to_zero_gap_squeezes_flat(make_sim, integrator):
    """A press driven down to the floor (zero gap) squeezes a small can flat: nothing below the floor or above the
    press, nothing NaN."""
    top = 0.06
    cfg = {"solver": {"integrator": integrator, "dt": "auto"},
           "body": {"mesh": "can", "mass": 0.015, "scale": 0.4, "position": [0, 0.0245, 0], "params": {"n_around": 12}},
           "springs": {"stiffness": 60.0, "max_strain": 0.3, "strain_iterations": 2}, "plasticity": {"enabled": True},
           "walls": [{"type": "plane"}, {"type": "press", "point": [0, top, 0], "normal": [0, -1, 0],
                                        "velocity": [0, -2.0, 0], "travel": top}]}
    sim = make_sim(cfg)
    y_max = sim.positions()[:, 1].max()
    assert 0.04 < y_max < top and sim.positions()[:, 1].min() >= 0
    while sim.time < top / 2.0 + 0.01:
        sim.step(200)
        press = top - min(2.0 * sim.time, top)
        y = sim.positions()[:, 1]
        assert y.min() >= -1e-6 and y.max() <= press + 1e-6  # f32 round-off on a 0.06 m coordinate
    assert np.ptp(sim.positions()[:, 1]) < 1e-5  # flat


@pytest.mark.parametrize("integrator", INTEGRATORS)
def test_huge_push_inside_a_box(make_sim, integrator):
    """A WASD push of 1e6 m/s^2 slams the body into the box walls: it stays inside and finite, or stops with
    UnstableError naming a stable dt (never a silent NaN)."""
    cfg = {"solver": {"integrator": integrator, "dt": "auto"},
           "body": {"mesh": "sphere", "mass": 0.05, "scale": 0.1},
           "springs": {"stiffness": 500.0, "strain_iterations": 2},
           "walls": [{"type": "box", "min": [-0.2, -0.2, -0.2], "max": [0.2, 0.2, 0.2]}]}
    sim = make_sim(cfg)
    sim.apply_acceleration([1e6, 0, 0])
    try:
        for _ in range(5):
            sim.step(100)
            x = sim.positions()
            assert np.all(np.abs(x) <= 0.2 + 1e-6)
    except crushfx.UnstableError as exc:
        assert "stable dt" in str(exc)
        return
    assert sim.stats()["finite"]


def test_stability_bench_runs_every_step_it_is_given():
    """The stability bench's cell runs exactly its steps (a user audit: below 50 it ran none and called every cell
    stable): the 4 x 4 grid at k = 1e7 N/m and dt = 1e-2 s (about 300x the explicit limit) blows up within 5 steps,
    and stays stable at dt = 1e-6 s."""
    from crushfx.bench.stability import _stable_cell

    v, t, e = cloth_grid(4, 0.1)
    assert _stable_cell("symplectic_euler", 1e7, 1e-2, v, t, e, 0.1, 5)[0] is False
    assert _stable_cell("symplectic_euler", 1e7, 1e-6, v, t, e, 0.1, 5)[0] is True
