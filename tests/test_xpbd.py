"""Oracles for solver.integrator = "xpbd" (physics/integrators/xpbd.py): compliance, period, energy, extremes,
plasticity, walls, pins, pick, push, the two loop forms, dt = "auto" and bad input."""

import math

import numpy as np
import pytest
from conftest import tol

from crushfx.bench.scenes import cloth_grid
from crushfx.cli import main
from crushfx.physics.integrators import xpbd

TWO = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0]])
EDGE = np.array([[0, 1]])
G = 9.81


def two_body(make_sim, k=100.0, c=0.0, mass=2.0, dt=1e-3, gravity=(0, 0, 0), vertices=TWO, **extra):
    cfg = {"gravity": list(gravity), "body": {"mass": mass},
           "springs": {"stiffness": k, "damping": c, "strain_iterations": 0},
           "solver": {"integrator": "xpbd", "dt": dt, "precision": "f64"}}
    for section, values in extra.items():
        cfg.setdefault(section, {}).update(values)
    return make_sim(cfg, vertices=vertices, edges=EDGE)


def test_hanging_mass_settles_at_mg_over_k(make_sim):
    """Compliance alpha = 1 / k: a 1 kg mass under a pinned point settles at elongation m g / k (within 1 %; the
    compliant projection makes it exact up to round-off once the dashpot has damped the bounce)."""
    k, m = 100.0, 1.0
    sim = two_body(make_sim, k=k, c=2.0, gravity=(0, -G, 0), vertices=np.array([[0.0, 0, 0], [0, -1.0, 0]]))
    sim.pin([0])
    sim.step(20000)
    elongation = -sim.positions()[1, 1] - 1.0
    assert elongation == pytest.approx(m * G / k, rel=1e-2)
    assert elongation == pytest.approx(m * G / k, rel=1e-9)


def _period(make_sim, steps_per_period):
    """(measured period, omega h) of the free two-particle oscillator (k = 100 N/m, 1 kg each, 10 % stretch)."""
    omega = math.sqrt(100.0 * 2.0)
    dt = 2 * math.pi / omega / steps_per_period
    sim = two_body(make_sim, dt=dt)
    x = sim.positions()
    x[1, 0] = 1.1
    sim.set_positions(x)
    ext = []
    for _ in range(int(3.2 * steps_per_period)):
        sim.step(1)
        x = sim.positions()
        ext.append(x[1, 0] - x[0, 0] - 1.0)
    ext = np.array(ext)
    up = np.nonzero((ext[:-1] < 0) & (ext[1:] >= 0))[0]
    crossings = dt * (up + 1) - ext[up] * dt / (ext[up + 1] - ext[up])
    return np.diff(crossings).mean(), omega * dt


@pytest.mark.parametrize("steps_per_period", [60, 600])
def test_oscillator_period_converges(make_sim, steps_per_period):
    """One spring, one constraint pass: the XPBD substep is exactly backward Euler on x'' = -w^2 x (e' = (e + h v) /
    (1 + w^2 h^2)), whose period is 2 pi h / atan(w h). Its error against 2 pi / w is (w h)^2 / 3 to first order:
    3.7e-3 at 60 substeps per period, 3.7e-5 at 600; the test allows (w h)^2 / 3 + 1e-4 and checks the discrete
    period to 1e-3 (zero crossings are interpolated linearly)."""
    period, wh = _period(make_sim, steps_per_period)
    exact = 2 * math.pi / math.sqrt(200.0)
    assert period == pytest.approx(exact * wh / math.atan(wh), rel=1e-3)
    assert abs(period / exact - 1) <= wh * wh / 3 + 1e-4


def test_free_oscillation_energy_never_grows(make_sim):
    sim = two_body(make_sim, dt=5e-3)
    x = sim.positions()
    x[1, 0] = 1.2
    sim.set_positions(x)
    energies = []
    for _ in range(400):
        sim.step(1)
        s = sim.stats()
        energies.append(s["kinetic_energy"] + s["elastic_energy"])
    e = np.array(energies)
    assert e[0] <= 0.5 * 100.0 * 0.2**2 * (1 + 1e-9)
    assert np.all(np.diff(e) <= 1e-12)  # backward-Euler-like: monotone decay
    assert e[-1] > 0.05 * e[0]  # but not frozen: it still oscillates


def test_bouncing_box_energy_never_grows(make_sim):
    """A cube dropped on a floor with restitution 0.8: kinetic + gravitational + elastic energy never exceeds its
    start (1e-3 of it for the wall projections' round-off)."""
    cfg = {"gravity": [0, -G, 0], "body": {"mesh": "cube", "mass": 0.2, "scale": 0.1, "position": [0, 0.3, 0]},
           "solver": {"integrator": "xpbd", "dt": 1 / 1800, "precision": "f64"},
           "springs": {"stiffness": 500.0, "damping": 0.01},
           "walls": [{"type": "plane", "point": [0, 0, 0], "normal": [0, 1, 0], "restitution": 0.8, "friction": 0.0}]}
    sim = make_sim(cfg)
    m = sim.arrays.masses

    def energy():
        s = sim.stats()
        return s["kinetic_energy"] + s["elastic_energy"] + G * float(m @ sim.positions()[:, 1])

    e0 = energy()
    es = []
    for _ in range(60):
        sim.step(30)
        es.append(energy())
        assert sim.positions()[:, 1].min() >= -tol("f64", 1.0)
    assert max(es) <= e0 + 1e-3 * abs(e0)
    assert min(s for s in es) < e0 - 0.05 * abs(e0)  # the floor took energy out


def test_extreme_stiffness_and_mass_ratio_stay_bounded(make_sim):
    """k = 1e9 N/m at 1/600 s steps (w h ~ 7e1): finite, the stretch only shrinks. Mass ratio 1e6 across a spring:
    finite, energy never grows, the centre of mass stays."""
    sim = two_body(make_sim, k=1e9, dt=1 / 600)
    x = sim.positions()
    x[1, 0] = 1.1
    sim.set_positions(x)
    for _ in range(20):
        sim.step(30)
        x = sim.positions()
        assert np.all(np.isfinite(x)) and abs(np.linalg.norm(x[1] - x[0]) - 1.0) <= 0.1 + 1e-12
    sim = two_body(make_sim, k=1e4, dt=1 / 600)
    sim.solver.set_masses(np.array([1e-3, 1e3]))  # mass ratio 1e6
    x = sim.positions()
    x[1, 0] = 1.1
    sim.set_positions(x)
    com0 = sim.center_of_mass()
    energies = []
    for _ in range(40):
        sim.step(30)
        s = sim.stats()
        assert s["finite"]
        energies.append(s["kinetic_energy"] + s["elastic_energy"])
    assert energies[0] <= 0.5 * 1e4 * 0.1**2 * (1 + 1e-9) and np.all(np.diff(energies) <= 1e-9 * energies[0])
    assert np.abs(sim.center_of_mass() - com0).max() < 1e-9  # equal and opposite corrections: momentum kept


def test_fast_particle_never_passes_a_wall(make_sim):
    """1000 m/s toward a plane and inside a box, at 1/600 s steps (1.7 m per step): every particle stays in."""
    rng = np.random.default_rng(1)
    n = 32
    x = rng.uniform(-0.2, 0.2, (n, 3))
    edges = np.stack([np.arange(0, n, 2), np.arange(1, n, 2)], axis=1)
    cfg = {"gravity": [0, 0, 0], "solver": {"integrator": "xpbd", "dt": 1 / 600},
           "springs": {"stiffness": 10.0, "damping": 0.0, "strain_iterations": 0},
           "walls": [{"type": "box", "min": [-0.5] * 3, "max": [0.5] * 3},
                     {"type": "plane", "point": [0.3, 0, 0], "normal": [-1, 0, 0]}]}
    sim = make_sim(cfg, vertices=x, edges=edges)
    v = rng.normal(size=(n, 3))
    sim.set_velocities(1e3 * v / np.linalg.norm(v, axis=1, keepdims=True))
    for _ in range(30):
        sim.step(1)
        p = sim.positions()
        assert np.all(np.abs(p) <= 0.5 + tol("f32", 0.5)) and np.all(p[:, 0] <= 0.3 + tol("f32", 0.3))


def _hold_and_release(make_sim, s, yield_strain=0.05, hardening=0.0):
    sim = two_body(make_sim, k=100.0, c=10.0, plasticity={"enabled": True, "yield_strain": yield_strain,
                                                          "hardening": hardening})
    x = sim.positions()
    x[1] = x[0] + [1.0 + s, 0.0, 0.0]
    sim.set_positions(x)
    sim.pin([0, 1])
    sim.step(5)
    held = sim.rest_lengths()[0]
    sim.unpin([0, 1])
    sim.step(5000)
    x = sim.positions()
    return sim, held, np.linalg.norm(x[1] - x[0])


@pytest.mark.parametrize("s", [0.2, -0.3])
def test_plasticity_yield_point(make_sim, s):
    """The explicit oracles hold for xpbd (required within 1 %; the same rule makes them exact): stretched or
    compressed past yield, held, released: Lr = L0 (1 + s) / (1 +- ey), and it comes to rest there."""
    ey = 0.05
    sim, held, final_length = _hold_and_release(make_sim, s, ey)
    expected = (1.0 + s) / (1.0 + math.copysign(ey, s))
    assert held == pytest.approx(expected, rel=1e-12)
    assert sim.rest_lengths()[0] == pytest.approx(expected, rel=1e-12)
    assert final_length == pytest.approx(expected, rel=1e-6)


def test_plasticity_below_yield_and_hardening(make_sim):
    sim, held, final_length = _hold_and_release(make_sim, 0.04, 0.05)
    assert held == 1.0 and sim.plastic_strain()[0] == 0.0 and final_length == pytest.approx(1.0, rel=1e-6)
    y, h, s = 0.05, 2.0, 0.3
    sim, held, _ = _hold_and_release(make_sim, s, y, h)
    p = sim.plastic_strain()[0]
    assert (1.0 + s - held) / held == pytest.approx(y + h * p, rel=1e-2)
    assert (1.0 + s - held) / held == pytest.approx(y + h * p, rel=1e-10)


def test_strain_limit_pins_and_push(make_sim):
    """Strain limit: a spring pulled by a pin at 10 m/s stays within Lr (1 + max_strain). Pins move at their
    velocity. WASD push: constraints conserve momentum, so the free centre of mass moves as h^2 a n (n + 1) / 2."""
    sim = two_body(make_sim, k=1.0, springs={"max_strain": 0.2, "strain_iterations": 1})
    sim.pin([1], velocity=(10.0, 0, 0))
    sim.step(20)
    x = sim.positions()
    assert x[1, 0] == pytest.approx(1.0 + 10.0 * 20 * 1e-3, rel=1e-12)
    assert np.linalg.norm(x[1] - x[0]) <= 1.2 + 1e-9
    sim = two_body(make_sim, k=100.0, c=0.5)
    sim.apply_acceleration((0.0, 0.0, 3.0))
    n, h = 200, 1e-3
    sim.step(n)
    assert sim.center_of_mass()[2] == pytest.approx(3.0 * h * h * n * (n + 1) / 2, rel=1e-9)


def test_pick_attachment_pulls_to_the_target(make_sim):
    sim = two_body(make_sim, k=50.0, c=1.0)
    sim.solver.set_pick(1, (1.5, 0.5, 0.0), stiffness=1e4, damping=50.0)
    sim.step(3000)
    # the picked particle ends near the target, held back only by the spring: offset = k_spring ext / k_pick
    x = sim.positions()
    assert np.linalg.norm(x[1] - [1.5, 0.5, 0.0]) < 1e-2
    sim.solver.set_pick(-1, (0, 0, 0))
    sim.step(8000)
    assert abs(np.linalg.norm(sim.positions()[1] - sim.positions()[0]) - 1.0) < 1e-3  # released: back to rest


def test_the_pick_yields_to_the_strain_limit(make_sim):
    """The pick attachment is one more constraint of the substep, projected before the springs: a stiff pick toward a
    target 4 m away drags the pair along with the spring held at Lr (1 + max_strain) after every substep. Projected
    after the springs (as it was), the pick had the last word and the spring ended substeps past its limit (1.2015 m
    here). On the crushed can its jump each substep (up to 9.8 mm of the picked vertex, against a 0.46 mm bound) was
    clamped by self-contact's bounds with its speed, and the dragged can slid away from the mouse
    (tests/test_contact.py)."""
    sim = two_body(make_sim, k=1.0, mass=2.0, springs={"max_strain": 0.2, "strain_iterations": 1})
    sim.solver.set_pick(1, (5.0, 0.0, 0.0), stiffness=400.0, damping=0.0)
    for _ in range(50):
        sim.step(1)
        x = sim.positions()
        assert np.linalg.norm(x[1] - x[0]) <= 1.2 + 1e-9
    assert x[0, 0] > 0.05  # the spring carried the pull to the other particle


def test_serial_and_coloured_parallel_paths_agree(make_sim, monkeypatch):
    """The serialized frame and the per-colour parallel kernels visit the constraints in the same colour order: a
    sheet with strain limit, plasticity, hinges, a floor and the pick ends in the same state (f64; bit-identical
    without hinges, with them LLVM contracts the hinge arithmetic differently in the two kernels: 1e-16 m measured)."""
    v, t, e = cloth_grid(8, 0.05)
    cfg = {"solver": {"integrator": "xpbd", "dt": 1e-3, "precision": "f64"},
           "body": {"mass": 0.1, "velocity": [0, -2, 0]},
           "springs": {"stiffness": 20.0, "damping": 0.05, "max_strain": 0.1, "strain_iterations": 2,
                       "dihedral_stiffness": 1e-3, "dihedral_damping": 1e-5},
           "plasticity": {"enabled": True, "yield_strain": 0.01},
           "walls": [{"type": "plane", "point": [0, -0.01, 0], "normal": [0, 1, 0]}]}
    out = []
    for threshold in (xpbd.SERIAL_SPRINGS, 0):
        monkeypatch.setattr(xpbd, "SERIAL_SPRINGS", threshold)
        sim = make_sim(cfg, vertices=v, triangles=t, edges=e)
        sim.set_velocities(np.outer(-8.0 * v[:, 0] / v[:, 0].max(), [0, 1, 0]))
        sim.solver.set_pick(5, v[5] + [0.0, 0.05, 0.02], stiffness=50.0, damping=0.1)
        sim.step(40)
        out.append((sim.positions(), sim.rest_lengths(), sim.solver.integrator.serial,
                    sim.solver.bending.angles()[0]))
    assert out[0][2] and not out[1][2]
    assert np.abs(out[0][0] - out[1][0]).max() < 1e-12 and np.abs(out[0][1] - out[1][1]).max() < 1e-12
    assert np.abs(out[0][3] - out[1][3]).max() < 1e-9 and np.any(out[0][3] != 0)  # hinges yielded too
    assert np.any(out[0][1] != np.linalg.norm(v[e[:, 1]] - v[e[:, 0]], axis=1))  # plasticity did act
    for rows in (e, sim.solver.bending.hinges):
        order, starts = xpbd.color_springs(rows, len(v))
        assert sorted(order) == list(range(len(rows)))
        for c in range(len(starts) - 1):
            ends = rows[order[starts[c]:starts[c + 1]]].ravel()
            assert len(np.unique(ends)) == len(ends)  # a colour's constraints share no particle


def test_dt_auto_takes_the_frame_in_substeps(make_sim):
    """dt = "auto": one frame is 1 / fps, cut into max(solver.substeps, the speed-based count) substeps."""
    cfg = {"solver": {"integrator": "xpbd", "dt": "auto", "substeps": 7}, "render": {"fps": 50},
           "body": {"mesh": "sphere", "velocity": [40.0, 0, 0]}}
    sim = make_sim(cfg)
    assert sim.frame_dt == pytest.approx(1 / 50, rel=1e-12)
    assert sim.cfg.solver.substeps > 7  # 40 m/s: more than 7 substeps per frame
    slow = make_sim({**cfg, "body": {"mesh": "sphere"}, "gravity": [0, 0, 0]})
    assert slow.cfg.solver.substeps == 7 and slow.dt == pytest.approx(1 / 350, rel=1e-12)


@pytest.mark.parametrize("key,value,integrator", [
    ("solver.integrator", "xpdb", None), ("solver.iterations", "0", "xpbd"), ("solver.substeps", "0", "xpbd"),
    ("fracture.toughness", "0", "xpbd"), ("springs.dihedral_stiffness", "1.0", "verlet")])
def test_bad_input_is_one_line_exit_2(key, value, integrator, capsys):
    extra = ["--set", f"solver.integrator=\"{integrator}\""] if integrator else []
    code = main(["configs/can_crush.toml", "--headless", "--frames", "1", *extra, "--set", f"{key}={value}"])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and key in err[0]


HINGE_V = np.array([[1.0, 0, 0.5], [-1.0, 0, 0.5], [0, 0, 0], [0, 0, 1.0]])  # x1 free, x2 x3 x4 pinned
HINGE_T = np.array([[0, 2, 3], [1, 3, 2]])


def _hinge(make_sim, kb, gravity=(0, -G, 0), **plastic):
    cfg = {"gravity": list(gravity), "body": {"mass": 0.4},
           "solver": {"integrator": "xpbd", "dt": 1e-3, "precision": "f64"},
           "springs": {"stiffness": 1e6, "damping": 0.0, "bending_rings": 1, "strain_iterations": 0,
                       "dihedral_stiffness": kb, "dihedral_damping": 0.2}}
    if plastic:
        cfg["plasticity"] = {"enabled": True, **plastic}
    sim = make_sim(cfg, vertices=HINGE_V, triangles=HINGE_T)
    sim.pin([1, 2, 3])
    return sim


def _fold(sim) -> float:
    x = sim.positions()[0]
    return math.atan2(-x[1], x[0])


def test_dihedral_hinge_balances_gravity(make_sim):
    """A 0.1 kg flap 1 m from its hinge axis under gravity: k_b theta = m g r cos(theta) (compliance 1 / k_b; the
    1e6 N/m edge springs keep r), solved by bisection; within 1 % (measured 3e-5)."""
    kb, m, r = 2.0, 0.1, 1.0
    sim = _hinge(make_sim, kb)
    assert len(sim.solver.bending.hinges) == 1 and sim.solver.bending.rest0[0] == pytest.approx(0.0, abs=1e-12)
    sim.step(10000)
    lo, hi = 0.0, math.pi / 2
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if kb * mid < m * G * r * math.cos(mid) else (lo, mid)
    assert _fold(sim) == pytest.approx(lo, rel=1e-2)


def test_dihedral_plastic_rest_angle(make_sim):
    """The hinge yields like a spring: folded to theta past ey = yield + h p and held, theta_r moves so that
    |theta - theta_r| = ey (h = 0: theta_r = theta - ey); released, it springs back only by ey (within 1 %).
    Below yield, nothing moves."""
    for y, h, fold in ((0.1, 0.0, 0.6), (0.1, 1.5, 0.6), (0.1, 0.0, 0.08)):
        sim = _hinge(make_sim, 2.0, gravity=(0, 0, 0), yield_strain=y, hardening=h)
        x = sim.positions()
        x[0] = [math.cos(fold), -math.sin(fold), 0.5]
        sim.set_positions(x)
        sim.pin([0])
        sim.step(3)
        rest, p = (a[0] for a in sim.solver.bending.angles())
        if fold < y:
            assert rest == 0.0 and p == 0.0
            continue
        assert fold - rest == pytest.approx(y + h * p, rel=1e-6) and p == pytest.approx(rest, rel=1e-9)
        if h == 0:
            assert rest == pytest.approx(fold - y, rel=1e-2)
        sim.unpin([0])
        sim.step(8000)
        assert _fold(sim) == pytest.approx(rest, rel=1e-2)  # at rest at its new angle
        sim.reset()
        assert sim.solver.bending.angles()[0][0] == 0.0  # reset restores the flat hinge
