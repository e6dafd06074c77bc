"""Per-integrator oracles on the two-particle oscillator (analytic discrete solutions), and the fast paths."""

import math

import numpy as np
import pytest

from crushfx.bench.scenes import cloth_grid, oscillator
from crushfx.physics.integrators import frame

K, MASS = 100.0, 2.0  # N/m; kg in total, 1 kg per particle
OMEGA = math.sqrt(K * (1.0 + 1.0))  # rad/s: omega = sqrt(k (1/m1 + 1/m2))


def osc(make_sim, integrator, dt, precision="f64", c=0.0):
    cfg = {"gravity": [0, 0, 0], "body": {"mass": MASS},
           "springs": {"stiffness": K, "damping": c, "strain_iterations": 0},
           "solver": {"integrator": integrator, "dt": dt, "precision": precision,
                      "cg_tolerance": 1e-9 if precision == "f64" else 1e-5}}
    v, e = oscillator()
    sim = make_sim(cfg, vertices=v, edges=e)
    x = sim.positions()
    x[1, 0] = 1.1  # stretched by 0.1 m, at rest
    sim.set_positions(x)
    return sim


def extension_series(sim, n, energy=True):
    """(n, 2): spring extension (m) and total energy (J, or 0 when not asked) after each of n steps."""
    out = []
    for _ in range(n):
        sim.step(1)
        x = sim.positions()
        e = 0.0
        if energy:
            v = sim.velocities()
            e = 0.5 * (MASS / 2) * (v * v).sum() + 0.5 * K * (np.linalg.norm(x[1] - x[0]) - 1.0) ** 2
        out.append((x[1, 0] - x[0, 0] - 1.0, e))
    return np.array(out)


def measured_period(ext, dt):
    up = np.nonzero((ext[:-1] < 0) & (ext[1:] >= 0))[0]
    t = dt * np.arange(1, len(ext) + 1)
    crossings = t[up] - ext[up] * dt / (ext[up + 1] - ext[up])
    return np.diff(crossings).mean()


@pytest.mark.parametrize("integrator", ["symplectic_euler", "verlet", "implicit_euler"])
def test_oscillator_period_is_the_discrete_one(make_sim, integrator):
    """Each scheme's discrete period, from its amplification matrix on x'' = -w^2 x:
    symplectic Euler and Verlet rotate by theta = acos(1 - (w h)^2 / 2) per step; backward Euler by atan(w h)."""
    dt = 2e-3
    wh = OMEGA * dt
    theta = math.atan(wh) if integrator == "implicit_euler" else math.acos(1 - wh * wh / 2)
    expected = 2 * math.pi * dt / theta
    ext = extension_series(osc(make_sim, integrator, dt), int(3.2 * expected / dt), energy=False)[:, 0]
    # zero crossings are interpolated linearly: error ~ (w h)^2 / 24 of a step per crossing, far below 1e-3
    assert measured_period(ext, dt) == pytest.approx(expected, rel=1e-3)
    if integrator == "implicit_euler":  # its period error (w h)^2 / 3 = 3e-4 is measurable, unlike (w h)^2 / 24
        assert measured_period(ext, dt) != pytest.approx(2 * math.pi / OMEGA, rel=1e-4)


@pytest.mark.parametrize("integrator", ["symplectic_euler", "verlet"])
def test_symplectic_energy_stays_in_a_band(make_sim, integrator):
    """No drift: over 10 periods the total energy stays within a band of relative width ~ w h (modified energy)."""
    dt = 2e-3
    n = int(10 * 2 * math.pi / OMEGA / dt)
    energy = extension_series(osc(make_sim, integrator, dt), n)[:, 1]
    e0 = 0.5 * K * 0.1**2
    assert np.ptp(energy) / e0 < 1.5 * OMEGA * dt
    per = int(2 * math.pi / OMEGA / dt)
    assert abs(energy[-per:].mean() - energy[:per].mean()) / e0 < 0.05 * OMEGA * dt  # bounded, no secular drift


@pytest.mark.parametrize("precision", ["f32", "f64"])
def test_implicit_energy_decays_monotonically(make_sim, precision):
    """Backward Euler on the linear oscillator multiplies E = (m v^2 + k x^2) / 2 by exactly 1 / (1 + (w h)^2) per
    step: monotone decay at a known rate (the linearisation is exact along the spring's axis)."""
    dt = 5e-3
    energy = extension_series(osc(make_sim, "implicit_euler", dt, precision), 200)[:, 1]
    e0 = 0.5 * K * 0.1**2
    ratios = energy[1:] / energy[:-1]
    factor = 1.0 / (1.0 + (OMEGA * dt) ** 2)
    rel = 1e-4 if precision == "f32" else 1e-9  # CG tolerance 1e-5 (f32) / 1e-9 (f64) on dv
    assert np.all(ratios < 1.0)
    assert energy[0] / e0 == pytest.approx(factor, rel=rel)
    assert ratios == pytest.approx(np.full_like(ratios, factor), rel=10 * rel)


@pytest.mark.parametrize(("integrator", "order"), [("symplectic_euler", 1), ("verlet", 2), ("implicit_euler", 1)])
def test_convergence_order(make_sim, integrator, order):
    """Phase-space error sqrt(dx^2 + (dv / w)^2) against x(t) = 0.1 cos(w t) at t = 5/4 period, at h and h / 2:
    log2 of the ratio is the order. The explicit schemes' v is the half-step velocity (x_n - x_{n-1}) / h, compared
    with v(t - h / 2). Symplectic Euler is first order because it takes v_0 as v_{1/2}; Verlet's Taylor start
    makes it 2; backward Euler's amplitude decay is first order."""
    period = 2 * math.pi / OMEGA
    errors = []
    for n in (200, 400):
        sim = osc(make_sim, integrator, period / n)
        m = n + n // 4
        sim.step(m)
        x, v = sim.positions(), sim.velocities()
        t, tv = m * sim.dt, m * sim.dt - (0.0 if integrator == "implicit_euler" else 0.5 * sim.dt)
        dx = x[1, 0] - x[0, 0] - 1.0 - 0.1 * math.cos(OMEGA * t)
        dv = v[1, 0] - v[0, 0] + 0.1 * OMEGA * math.sin(OMEGA * tv)
        errors.append(math.hypot(dx, dv / OMEGA))
    assert math.log2(errors[0] / errors[1]) == pytest.approx(order, abs=0.15)


def test_serial_frame_matches_the_parallel_kernels(make_sim, monkeypatch):
    """The one-kernel serialized frame runs the same phases in the same order as the per-phase kernels: a sheet with
    strain limit, plasticity and a floor ends in the same state (f64; only summation order may differ)."""
    v, t, e = cloth_grid(8, 0.05)
    cfg = {"solver": {"dt": 2e-4, "precision": "f64"}, "body": {"mass": 0.1, "velocity": [0, -2, 0]},
           "springs": {"stiffness": 20.0, "damping": 0.05, "max_strain": 0.1, "strain_iterations": 2},
           "plasticity": {"enabled": True, "yield_strain": 0.01},
           "walls": [{"type": "plane", "point": [0, -0.01, 0], "normal": [0, 1, 0]}]}
    out = []
    for threshold in (frame.SERIAL_SPRINGS, 0):
        monkeypatch.setattr(frame, "SERIAL_SPRINGS", threshold)
        sim = make_sim(cfg, vertices=v, triangles=t, edges=e)
        sim.set_velocities(np.outer(-8.0 * v[:, 0] / v[:, 0].max(), [0, 1, 0]))  # a tilted fall: one edge first
        sim.step(60)
        out.append((sim.positions(), sim.rest_lengths(), sim.solver.launches))
    assert out[0][2] == 1 and out[1][2] == 4 * 60  # one launch per step(n) against four per step
    assert np.abs(out[0][0] - out[1][0]).max() < 1e-12
    assert np.abs(out[0][1] - out[1][1]).max() < 1e-12
    assert np.any(out[0][1] != np.linalg.norm(v[e[:, 1]] - v[e[:, 0]], axis=1))  # plasticity did act


@pytest.mark.parametrize("integrator", ["symplectic_euler", "verlet", "implicit_euler"])
def test_dt_auto_per_integrator_and_live_rechecks(make_sim, integrator):
    """dt = "auto": explicit takes safety * the stable dt (2 / omega for the undamped oscillator); implicit takes
    min(10 safety dt_stable, 2 ms). Quadrupling k halves omega's period (dt / 2); a 4x mass doubles it."""
    sim = osc(make_sim, integrator, "auto")
    factor = 10.0 if integrator == "implicit_euler" else 1.0
    assert sim.solver.dt_stable == pytest.approx(2.0 / OMEGA, rel=1e-12)
    assert sim.dt == pytest.approx(min(0.5 * factor * 2.0 / OMEGA, 2e-3 if factor > 1 else 1.0), rel=1e-12)
    dt0 = sim.dt
    sim.solver.set_stiffness(np.array([4 * K]))
    assert sim.dt == pytest.approx(dt0 / 2 if factor == 1 else min(dt0, 0.5 * 10 * 1.0 / OMEGA), rel=1e-12)
    sim.solver.set_masses(np.array([4.0, 4.0]))
    assert sim.solver.dt_stable == pytest.approx(2.0 / OMEGA, rel=1e-12)  # k x4 and m x4 cancel
