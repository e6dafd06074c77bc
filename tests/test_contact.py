"""Self-contact oracles (physics/contact/self_contact.py): nothing passes through itself, at any speed; layers keep
the thickness; friction is Coulomb's. Intersections are counted by the exact audit (crushfx.geometry.audit)."""

import math
import os
import subprocess
import sys

import numpy as np
import pytest
import taichi as ti

import crushfx
from crushfx import runtime
from crushfx.checkpoint import load_state, save_state
from crushfx.geometry import sheet
from crushfx.geometry.audit import count_intersecting_pairs
from crushfx.physics.contact.proximity import point_triangle, segment_segment
from crushfx.physics.solver import press_speed


def contact_cfg(**sections) -> dict:
    cfg = {"gravity": [0.0, -9.81, 0.0], "solver": {"dt": 1e-4, "substeps": 10},
           "springs": {"stiffness": 200.0, "damping": 0.01, "bending_rings": 2, "strain_iterations": 2},
           "body": {"mass": 0.05}, "contact": {"self": True, "thickness": 0.004, "friction": 0.3}}
    for key, value in sections.items():
        cfg.setdefault(key, {}).update(value) if isinstance(value, dict) else cfg.__setitem__(key, value)
    return cfg


def two_layers(lower: np.ndarray, upper: np.ndarray, tris: np.ndarray):
    """One mesh of two disconnected copies of a sheet's triangles."""
    return np.vstack([lower, upper]), np.vstack([tris, tris + len(lower)])


def test_contact_off_allocates_nothing_and_bad_keys_name_themselves(make_sim):
    v, t = sheet(0.1, 0.1, 4, 4)
    sim = make_sim({"contact": {"self": False}}, vertices=v, triangles=t)
    assert sim.solver.contact is None and "contact_thickness" not in sim.stats()
    for bad, key in (({"thickness": -1.0}, "contact.thickness"), ({"thickness": "thin"}, "contact.thickness"),
                     ({"query_radius": 1.0}, "contact.query_radius"), ({"slef": True}, "contact.slef")):
        with pytest.raises(crushfx.ConfigError, match=key.replace(".", r"\.")):
            crushfx.load_config({"contact": bad})


def test_auto_thickness_is_a_fifth_of_the_median_edge(make_sim):
    v, t = sheet(0.3, 0.3, 7, 7)  # 5 cm edges (and 7 cm diagonals)
    sim = make_sim(contact_cfg(contact={"thickness": "auto"}), vertices=v, triangles=t)
    assert sim.stats()["contact_thickness"] == pytest.approx(0.2 * 0.05, rel=1e-6)


@ti.kernel
def _closest(p: ti.types.ndarray(), tri: ti.types.ndarray(), seg: ti.types.ndarray(), out: ti.types.ndarray()):
    for k in range(p.shape[0]):
        x = ti.Vector([p[k, 0], p[k, 1], p[k, 2]], dt=ti.f64)
        a = ti.Vector([tri[k, 0, 0], tri[k, 0, 1], tri[k, 0, 2]], dt=ti.f64)
        b = ti.Vector([tri[k, 1, 0], tri[k, 1, 1], tri[k, 1, 2]], dt=ti.f64)
        c = ti.Vector([tri[k, 2, 0], tri[k, 2, 1], tri[k, 2, 2]], dt=ti.f64)
        w = point_triangle(x, a, b, c, ti.f64)
        out[k, 0] = (x - (w[0] * a + w[1] * b + w[2] * c)).norm()
        out[k, 1] = ti.min(w[0], w[1], w[2])
        p1 = ti.Vector([seg[k, 0, 0], seg[k, 0, 1], seg[k, 0, 2]], dt=ti.f64)
        q1 = ti.Vector([seg[k, 1, 0], seg[k, 1, 1], seg[k, 1, 2]], dt=ti.f64)
        p2 = ti.Vector([seg[k, 2, 0], seg[k, 2, 1], seg[k, 2, 2]], dt=ti.f64)
        q2 = ti.Vector([seg[k, 3, 0], seg[k, 3, 1], seg[k, 3, 2]], dt=ti.f64)
        st = segment_segment(p1, q1, p2, q2, ti.f64)
        out[k, 2] = ((p1 + st[0] * (q1 - p1)) - (p2 + st[1] * (q2 - p2))).norm()


def test_closest_points_match_dense_sampling():
    rng = np.random.default_rng(3)
    n = 64
    p, tri, seg = rng.normal(size=(n, 3)), rng.normal(size=(n, 3, 3)), rng.normal(size=(n, 4, 3))
    seg[:8, 3] = seg[:8, 2] + 1e-3 * (seg[:8, 1] - seg[:8, 0])  # near-parallel and short segments too
    out = np.zeros((n, 3))
    _closest(p, tri, seg, out)
    u = np.linspace(0, 1, 201)
    uu, vv = np.meshgrid(u, u)
    inside = (uu + vv) <= 1
    bary = np.stack([1 - uu[inside] - vv[inside], uu[inside], vv[inside]], 1)
    for k in range(n):
        samples = bary @ tri[k]
        sampled = np.linalg.norm(samples - p[k], axis=1).min()
        assert out[k, 1] >= -1e-12  # weights in the simplex
        assert out[k, 0] <= sampled + 1e-9 and out[k, 0] >= sampled - 0.02 * np.ptp(tri[k]) - 1e-9
        a = seg[k, 0] + u[:, None] * (seg[k, 1] - seg[k, 0])
        b = seg[k, 2] + u[:, None] * (seg[k, 3] - seg[k, 2])
        sampled = np.linalg.norm(a[:, None] - b[None], axis=2).min()
        assert out[k, 2] <= sampled + 1e-9 and out[k, 2] >= sampled - 0.01 * np.ptp(seg[k]) - 1e-9


def test_triangle_fired_at_100_m_per_s_never_crosses_a_pinned_sheet(make_sim):
    v, t = sheet(0.2, 0.2, 9, 9)
    bullet = np.array([[0.0, 0.03, 0.0], [0.01, 0.03, 0.0], [0.0, 0.03, 0.01]])
    verts = np.vstack([v, bullet])
    tris = np.vstack([t, [[len(v), len(v) + 2, len(v) + 1]]])
    sim = make_sim(contact_cfg(gravity=[0.0, 0.0, 0.0], solver={"dt": 1e-4}), vertices=verts, triangles=tris)
    sim.pin(np.arange(len(v)))
    vel = np.zeros((len(verts), 3))
    vel[len(v):, 1] = -100.0  # 1 cm per step: 2.5 thicknesses
    sim.set_velocities(vel)
    for _ in range(60):
        sim.step(1)
        x = sim.positions()
        assert np.all(x[len(v):, 1] > 0.0), "the triangle passed through the sheet"
        assert count_intersecting_pairs(x, tris) == 0
    assert np.all(x[len(v):, 1] < 0.01)  # it did arrive at the sheet


def test_sheet_dropped_on_a_pinned_sheet_rests_on_it(make_sim):
    v, t = sheet(0.16, 0.16, 9, 9)
    upper = v * [0.5, 1, 0.5] + [0.0, 0.02, 0.0]
    verts, tris = two_layers(v, upper, t)
    d = 0.004
    sim = make_sim(contact_cfg(contact={"thickness": d}), vertices=verts, triangles=tris)
    sim.pin(np.arange(len(v)))
    for _ in range(30):  # 0.3 s: it falls 2 cm in 64 ms, then rests
        sim.step(100)
        assert count_intersecting_pairs(*sim.mesh()) == 0
    x = sim.positions()[len(v):]
    assert 0.5 * d <= x[:, 1].min() and x[:, 1].mean() <= 1.5 * d  # on the sheet, a thickness above it
    assert np.abs(sim.velocities()[len(v):]).max() < 0.05


def _fold(n_flat: int, n_bend: int, length: float, radius: float, width: float, nz: int):
    """A strip folded 180 degrees: a lower layer at y = 0 (x from length to 0), a half circle of ``radius``, and an
    upper layer at y = 2 radius (x from 0 to length); (vertices, triangles, lower-layer ids, upper-layer ids)."""
    xs = np.linspace(length, 0.0, n_flat, endpoint=False)
    ang = np.linspace(-0.5 * np.pi, 0.5 * np.pi, n_bend, endpoint=False)
    path = np.concatenate([np.stack([xs, np.zeros_like(xs)], 1),
                           np.stack([-radius * np.cos(ang), radius + radius * np.sin(ang)], 1),
                           np.stack([xs[::-1], np.full_like(xs, 2 * radius)], 1)])
    zs = np.linspace(-0.5 * width, 0.5 * width, nz)
    m = len(path)
    verts = np.array([[px, py, z] for z in zs for px, py in path])
    tris = [[k * m + i, (k + 1) * m + i, k * m + i + 1] for k in range(nz - 1) for i in range(m - 1)]
    tris += [[k * m + i + 1, (k + 1) * m + i, (k + 1) * m + i + 1] for k in range(nz - 1) for i in range(m - 1)]
    ids = np.arange(len(verts)).reshape(nz, m)
    return verts, np.array(tris), ids[:, :n_flat].ravel(), ids[:, -n_flat:].ravel()


def test_press_squeezing_a_folded_sheet_keeps_its_layers_apart(make_sim):
    d = 0.003
    verts, tris, lower, upper = _fold(10, 8, 0.1, 0.006, 0.05, 5)
    # the press stops 1.3 thicknesses above the floor: a stack thinner than its thickness is the walls' to make
    walls = [{"type": "plane", "point": [0, -0.001, 0], "normal": [0, 1, 0]},
             {"type": "press", "point": [0, 0.013, 0], "normal": [0, -1, 0], "velocity": [0, -0.5, 0],
              "travel": 0.014 - 1.3 * d}]
    cfg = contact_cfg(contact={"thickness": d}, springs={"stiffness": 50.0}, walls=walls, gravity=[0, 0, 0])
    sim = make_sim(cfg, vertices=verts, triangles=tris)
    for _ in range(40):  # 40 ms: the press closes the 14 mm gap to 1.3 d, squeezing the layers together
        sim.step(10)
        x = sim.positions()
        assert count_intersecting_pairs(x, tris) == 0
    gap = x[upper, 1].reshape(5, -1) - x[lower, 1].reshape(5, -1)[:, ::-1]  # same x: the lower layer runs back
    assert gap.min() >= 0.5 * d, f"layers {gap.min() * 1e3:.2f} mm apart, thickness {d * 1e3} mm"
    assert x[upper, 1].max() < 0.008  # squeezed well below the 12 mm of the fold


@pytest.mark.parametrize("integrator", ["xpbd", "symplectic_euler"])
def test_fused_contact_frame_is_bit_identical_to_the_per_step_path(make_sim, monkeypatch, integrator):
    """The serialized frames run the contact phase inside their kernel (advance_contact, stopping for each
    detection): the same positions and velocities, bit for bit, as one advance(1) and contact.apply per step.

    Bit for bit with all of Taichi's IR optimizations on (its advanced passes and its control-flow-graph passes),
    where the two kernels reach LLVM in the same shape. Without either (the suite compiles without the advanced
    ones, tests/conftest.py; CrushFX ships on the CPU without the control-flow-graph ones, runtime.py) LLVM contracts
    and reassociates multiply-adds differently in the two kernels, and they agree to round-off (1e-6 m after 300
    steps). So the test runs itself in a process with both on."""
    full = {"TI_ADVANCED_OPTIMIZATION": "1", "TI_CFG_OPTIMIZATION": "1"}
    if any(os.environ.get(name) != value for name, value in full.items()):
        res = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider",
                              f"{__file__}::test_fused_contact_frame_is_bit_identical_to_the_per_step_path[{integrator}]"],
                             env={**os.environ, **full}, capture_output=True, text=True, timeout=300)
        assert res.returncode == 0 and "1 passed" in res.stdout, res.stdout[-3000:]
        return
    from crushfx.physics.integrators import frame, xpbd

    d = 0.003
    verts, tris, _, _ = _fold(8, 6, 0.08, 0.006, 0.04, 4)
    walls = [{"type": "plane", "point": [0, -0.001, 0], "normal": [0, 1, 0]},
             {"type": "press", "point": [0, 0.013, 0], "normal": [0, -1, 0], "velocity": [0, -0.5, 0],
              "travel": 0.014 - 1.3 * d}]
    cfg = contact_cfg(contact={"thickness": d, "query_radius": 2.0}, springs={"stiffness": 50.0}, walls=walls,
                      gravity=[0, 0, 0], solver={"integrator": integrator})  # radius 2: more detections mid-call
    out = []
    for fused in (True, False):
        if not fused:
            monkeypatch.delattr(xpbd.XPBD, "advance_contact")
            monkeypatch.delattr(frame.SerialFrame, "advance_contact")
        sim = make_sim(cfg, vertices=verts, triangles=tris)
        for _ in range(12):
            sim.step(25)
        out.append((sim.positions(), sim.velocities(), sim.solver.contact.detections, sim.solver.launches))
    (x1, v1, det1, launches1), (x2, v2, det2, launches2) = out
    assert det1 == det2 > 3  # detections happened mid-call, and at the same steps
    assert launches1 < launches2  # the fused path did run
    assert np.array_equal(x1, x2) and np.array_equal(v1, v2)
    assert x1[:, 1].max() < 0.012  # the press did squeeze the fold


def test_the_response_reading_only_the_active_pairs_pushes_as_reading_all(make_sim):
    """The response reads only the pairs that can be touching before the next gap measurement (the active lists,
    self_contact.py 2. a.) while every vertex stays within its motion allowance, and every pair otherwise: the same
    pushes in the same order as reading every pair always (active_margin 1e30 makes every pair active)."""
    d = 0.003
    verts, tris, _, _ = _fold(8, 6, 0.08, 0.006, 0.04, 4)
    walls = [{"type": "plane", "point": [0, -0.001, 0], "normal": [0, 1, 0]},
             {"type": "press", "point": [0, 0.013, 0], "normal": [0, -1, 0], "velocity": [0, -0.5, 0],
              "travel": 0.014 - 1.3 * d, "retract": True}]
    cfg = contact_cfg(contact={"thickness": d}, springs={"stiffness": 50.0}, walls=walls, gravity=[0, 0, 0],
                      solver={"integrator": "xpbd"})
    out = []
    for margin in (0.0, 1e30):
        sim = make_sim(cfg, vertices=verts, triangles=tris)
        c = sim.solver.contact
        c.active_margin[None] = margin
        shorter = 0
        for _ in range(16):
            sim.step(25)
            shorter += c.n_vt_active[None] + c.n_ee_active[None] < c.pairs()
        out.append((sim.positions(), sim.velocities(), c.refreshes[None], shorter))
    (x1, v1, refreshes1, shorter1), (x2, v2, refreshes2, shorter2) = out
    assert shorter1 >= 8 and shorter2 == 0  # the active lists were shorter than the cache in most calls
    assert refreshes1 == refreshes2 and np.array_equal(x1, x2) and np.array_equal(v1, v2)
    assert x1[:, 1].max() < 0.012  # the press did squeeze the fold


def test_a_fold_falling_as_a_whole_is_detected_once(make_sim):
    """The b_far bound is measured from a translation that follows the body's mean drift: a folded sheet in free fall
    (4.4 mm in 30 ms, three times b_far) keeps its first candidate pairs, and its layers their distance."""
    d = 0.003
    verts, tris, lower, upper = _fold(8, 6, 0.06, 0.006, 0.04, 4)
    sim = make_sim(contact_cfg(contact={"thickness": d, "query_radius": 2.0}, springs={"stiffness": 50.0}),
                   vertices=verts, triangles=tris)
    sim.step(300)
    x = sim.positions()
    c = sim.solver.contact
    assert x[:, 1].mean() - verts[:, 1].mean() < -0.004 < -2 * c.far  # it did fall
    assert c.detections == 1 and c.pairs() > 0
    gap = x[upper, 1].reshape(4, -1) - x[lower, 1].reshape(4, -1)[:, ::-1]
    assert np.abs(gap - 0.012).max() < 1e-4 and count_intersecting_pairs(x, tris) == 0


def test_a_thrown_body_keeps_its_speed(make_sim):
    """Both bounds are measured from a translation that follows the body: the thrown metal ball (3 m/s, zero
    gravity) flies as without self-contact until it reaches its wall. Measured from the anchors alone, the gap bound
    held the 194 vertices with a near pair to 0.4 of their gap per step (1.5 mm against 3.3 mm) and the ball slowed
    to 0.4 m/s; following the start of each step, T lagged a step behind and every vertex was clamped at b_far."""
    sim = make_sim(crushfx.load_config("configs/metal_ball.toml"))
    v0 = sim.velocities().mean(axis=0)
    sim.step(50)  # 55 mm: the wall is 100 mm past the ball
    assert np.abs(sim.velocities().mean(axis=0) - v0).max() < 1e-4  # float32 round-off: 4e-6 m/s
    assert sim.solver.contact.pairs() > 0


def test_a_piece_flying_away_is_not_detected_again_for_it(make_sim):
    """Each group of pieces has its own translation (physics/contact/pieces.py): a sheet flying away from a pinned one
    at 5 m/s (zero gravity; 20 mm in 40 steps, five times b_far) keeps its first candidate pairs and its speed. With
    one translation for the whole mesh (which the pinned sheet holds back) its vertices neared b_far from it every
    10 steps: 4 detections."""
    v, t = sheet(0.1, 0.1, 6, 6)
    verts, tris = two_layers(v, v + [0.0, 0.02, 0.0], t)
    sim = make_sim(contact_cfg(gravity=[0.0, 0.0, 0.0], springs={"stiffness": 50.0}), vertices=verts, triangles=tris)
    sim.pin(np.arange(len(v)))
    vel = np.zeros((len(verts), 3))
    vel[len(v):, 1] = 5.0
    sim.set_velocities(vel)
    c = sim.solver.contact
    sim.step(40)
    assert sim.positions()[len(v):, 1].min() - 0.02 > 4.9 * c.far  # it did fly off
    assert c.detections == 1
    np.testing.assert_allclose(sim.velocities()[len(v):, 1], 5.0, rtol=1e-5)


def test_pieces_flying_at_each_other_never_pass_through(make_sim):
    """Two sheets 3 cm apart fly at each other at 2 x 8 m/s (1.6 mm a step, 0.4 of the thickness; zero gravity):
    while their groups' boxes stay R apart each follows its own translation, and before they come closer the
    pieces join one group (a detection) and collide: no two triangles ever intersect, and they end a thickness
    apart. (Without the separation test in _follow no detection comes: they pass through each other.)"""
    d = 0.004
    v, t = sheet(0.1, 0.1, 6, 6)
    verts, tris = two_layers(v, v + [0.0, 0.03, 0.0], t)
    sim = make_sim(contact_cfg(gravity=[0.0, 0.0, 0.0], contact={"thickness": d}, springs={"stiffness": 50.0}),
                   vertices=verts, triangles=tris)
    vel = np.zeros((len(verts), 3))
    vel[: len(v), 1], vel[len(v):, 1] = 8.0, -8.0
    sim.set_velocities(vel)
    c = sim.solver.contact
    sim.step(2)
    assert c.detections == 1 and int(c.slot_group[0]) != int(c.slot_group[1])  # apart: two groups
    for _ in range(40):
        sim.step(1)
        x = sim.positions()
        assert count_intersecting_pairs(x, tris) == 0
        assert np.all(x[len(v):, 1] > x[: len(v), 1])  # the upper sheet stays above the lower one
    gap = x[len(v):, 1] - x[: len(v), 1]
    assert c.detections > 1 and gap.min() > 0.5 * d  # they met and the contact held them a thickness apart


def test_the_crushed_can_does_not_depend_on_the_query_radius(make_sim):
    """The cache radius is a speed setting: detecting before a vertex's next step could pass b_far, the can crushes to
    the same height at query radius 3 (the default) and 5 (0.7 mm apart after 6 frames; converged: 39.4 mm).
    Detecting only once a vertex had drifted 0.9 b_far clamped the folds snapping through at b_far, and the can
    stopped 8.6 mm taller at radius 2 than at 4 (48.0 against 39.8 mm)."""
    heights = []
    for radius in (3.0, 5.0):
        sim = make_sim(crushfx.load_config("configs/can_crush.toml", [f"contact.query_radius={radius}",
                                                                       "contact.max_pairs_per_vertex=128"]))
        for _ in range(6):
            sim.step_frame()
        heights.append(float(np.ptp(sim.positions()[:, 1])))
        sim.close()
    assert heights[0] < 0.5 * 0.122  # it was crushed
    assert abs(heights[0] - heights[1]) < 1e-3, heights


def test_twisted_tube_stays_intersection_free(make_sim):
    around, along, radius, length = 12, 14, 0.02, 0.12
    ang = np.linspace(0, 2 * np.pi, around, endpoint=False)
    ys = np.linspace(0.0, length, along)
    verts = np.array([[radius * np.cos(a), y, radius * np.sin(a)] for y in ys for a in ang])
    tris = []
    for j in range(along - 1):
        for i in range(around):
            a, b = j * around + i, j * around + (i + 1) % around
            tris += [[a, b + around, b], [a, a + around, b + around]]
    tris = np.array(tris)
    cfg = contact_cfg(gravity=[0, 0, 0], contact={"thickness": 0.002}, springs={"stiffness": 100.0})
    sim = make_sim(cfg, vertices=verts, triangles=tris)
    ends = (np.arange(around), np.arange(around) + (along - 1) * around)
    omega = 40 * np.pi  # rad/s each way: the ends turn 1.5 turns against each other in 37.5 ms
    for frame in range(75):
        x = sim.positions()
        for sign, ids in zip((1.0, -1.0), ends, strict=True):
            for i in ids:  # a pinned particle moves at its pin velocity: the tangent of its circle, this frame
                sim.pin([i], velocity=sign * omega * np.array([-x[i, 2], 0.0, x[i, 0]]))
        sim.step(5)  # 5e-4 s per frame
        if frame % 5 == 4:
            assert count_intersecting_pairs(*sim.mesh()) == 0, f"frame {frame}"
    mid = sim.positions()[(along // 2) * around: (along // 2 + 1) * around]
    assert np.linalg.norm(mid[:, [0, 2]], axis=1).mean() < 0.8 * radius  # the waist did collapse into contact


@pytest.mark.parametrize("angle, sticks", [(15.0, True), (40.0, False)])
def test_friction_sticks_below_the_friction_angle_and_slides_above(make_sim, angle, sticks):
    mu = 0.5  # friction angle atan(0.5) = 26.6 degrees
    v, t = sheet(0.3, 0.3, 7, 7)
    small = v * [0.15, 1, 0.15] + [0.0, 0.003, 0.0]
    verts, tris = two_layers(v, small, t)
    th = math.radians(angle)
    rot = np.array([[math.cos(th), -math.sin(th), 0], [math.sin(th), math.cos(th), 0], [0, 0, 1]])
    verts = verts @ rot.T  # tilted about z: downhill is -x
    cfg = contact_cfg(contact={"thickness": 0.002, "friction": mu}, springs={"stiffness": 500.0, "damping": 0.05})
    sim = make_sim(cfg, vertices=verts, triangles=tris)
    sim.pin(np.arange(len(v)))
    sim.step(300)  # 30 ms to land and settle
    downhill = []
    for _ in range(3):  # three positions 50 ms apart
        downhill.append(-sim.positions()[len(v):].mean(0) @ rot[:, 0])
        sim.step(500)
    if sticks:  # held in place: 4e-11 m in 0.1 s (friction on the velocities alone let it creep 2.5e-5 m)
        assert abs(downhill[2] - downhill[0]) < 1e-8
    else:
        accel = (downhill[2] - 2 * downhill[1] + downhill[0]) / 0.05 ** 2
        coulomb = 9.81 * (math.sin(th) - mu * math.cos(th))
        assert accel == pytest.approx(coulomb, rel=0.2)


def _crush(make_sim, scene: str, axis: int, settle: int = 50):
    """Run a press scene to its end, auditing every 5th frame; (crushed, final, initial) extents along ``axis``, the
    deepest any particle was behind a wall, how far the fastest wall moves in a substep (m), how far the centre of
    mass moved in the last ``settle`` frames (m) and the kinetic energy at the end (J)."""
    cfg = crushfx.load_config(scene)
    sim = make_sim(cfg)
    x = sim.positions()
    initial = np.ptp(x[:, axis])
    crushed, behind = initial, 0.0
    settled_from = None
    n = sim.cfg.solver.substeps  # a whole frame (xpbd's dt = "auto" may have raised the config's count)
    chunk = max(1, n // 10)  # xpbd frames are 1/30 s: the press comes and goes in eight
    for frame in range(cfg.render.frames):
        if frame == cfg.render.frames - settle:
            settled_from = sim.center_of_mass()
        for done in range(0, n, chunk):
            sim.step(min(chunk, n - done))
            x = sim.positions()
            crushed = min(crushed, np.ptp(x[:, axis]))
            behind = max(behind, sim.solver.walls.depth_behind(x, sim.time))
        if frame % 5 == 4:
            assert count_intersecting_pairs(*sim.mesh()) == 0, f"{scene}: frame {frame + 1}"
    travel = press_speed(cfg) * sim.dt
    drift = float(np.linalg.norm(sim.center_of_mass() - settled_from))
    return crushed, np.ptp(x[:, axis]), initial, behind, travel, drift, sim.stats()["kinetic_energy"], sim


def _drag_the_crushed_can(sim, frames: int = 16):
    """The window's mouse drag at its default (panel.pick_spring, 4 Hz) on the crushed can's top vertex, toward a
    target moving along x and a little up at 0.3 m/s: the can follows. The pick spring, k = M (2 pi 4 Hz)^2, lags at
    most g (1 + mu) / (2 pi 4 Hz)^2 = 24.8 mm behind a target it drags at a steady pace (the can's whole weight
    lifted, and its floor friction at mu = 0.6), and the picked region may yield. Measured: the can went 131 mm of
    the target's 160, the top vertex 12.7 mm behind it and from 40 to 52 mm from the centre of mass. When the pick
    was projected after the springs (tests/test_xpbd.py), the top vertex was drawn out of the can, to 172 mm from its
    centre of mass, while the can went 2.2 mm (and, pulled by another vertex, 178 mm away from the target)."""
    from crushfx.render.panel import pick_spring

    x0 = sim.positions()
    top = int(np.argmax(x0[:, 1]))
    k, damping = pick_spring(float(sim.arrays.masses.sum()), float(sim.arrays.masses[top]), sim.dt, 4.0)
    direction = np.array([1.0, 0.2, 0.0]) / math.hypot(1.0, 0.2)
    com0 = sim.center_of_mass()
    for frame in range(frames):
        target = x0[top] + direction * 0.3 * (frame + 1) * sim.frame_dt
        sim.solver.set_pick(top, target, k, damping)
        sim.step_frame()
    x = sim.positions()
    travel = 0.3 * frames * sim.frame_dt
    along = float(np.dot(sim.center_of_mass() - com0, direction))
    assert along > 0.5 * travel, f"the can moved {along * 1e3:.1f} mm toward a target that moved {travel * 1e3:.0f}"
    assert np.linalg.norm(x[top] - target) < 9.81 * 1.6 / (2 * math.pi * 4.0) ** 2, "the vertex fell behind the mouse"
    assert np.linalg.norm(x[top] - sim.center_of_mass()) < 2 * np.linalg.norm(x0[top] - com0), "drawn out"
    assert count_intersecting_pairs(*sim.mesh()) == 0
    sim.solver.set_pick(-1, (0.0, 0.0, 0.0))


@pytest.mark.parametrize("scene, axis, rests", [("configs/can_crush.toml", 1, True),
                                                ("configs/can_crush_left.toml", 0, False)])
def test_the_crushed_can_stays_crushed_and_never_passes_through_itself_or_the_press(make_sim, scene, axis, rests,
                                                                                     tmp_path):
    """The press's step may leave a vertex behind it by one substep's travel, which the next substep's raycast
    undoes; no more. (Under xpbd at 88 substeps a frame, where the press moved more per substep than the contact
    bound lets a vertex of the can's top cap move, the cap went 11.6 mm through the press.) The default can, its
    press gone by frame 100, is at rest in the last 50 frames: its centre of mass moves under 10 um (0.1 um
    measured), and its kinetic energy is under that of the whole can moving at 0.2 mm/s, 3e-10 J (1.1e-11 measured,
    as without self-contact). When contact's position corrections did not reach the velocities, 300 vertices kept
    0.1-0.2 m/s they did not move at: 5.5e-6 J, and the can crept 2.8 mm along the floor in those frames; with them
    reaching the velocities but the walls' friction acting on velocities alone, 8e-9 J and 0.5 mm. (The
    side-pressed can is still tumbling to rest.)"""
    crushed, final, initial, behind, travel, drift, energy, sim = _crush(make_sim, scene, axis)
    assert crushed < 0.5 * initial, f"crushed to {crushed / initial:.0%} of its height"
    assert final - crushed <= 0.10 * crushed, f"springback {(final - crushed) / crushed:.1%}"
    assert behind <= travel + 1e-6, f"{behind * 1e3:.2f} mm behind a wall (a substep's travel: {travel * 1e3:.2f})"
    if rests:
        assert drift < 1e-5, f"the resting can moved {drift * 1e3:.3f} mm in 50 frames"
        mass = crushfx.load_config(scene).body.mass
        assert energy < 0.5 * mass * 0.0002 ** 2, f"kinetic energy {energy:.2e} J at rest"
        save_state(sim, tmp_path / "crushed.npz", 0)
        _drag_the_crushed_can(sim)
        load_state(sim, tmp_path / "crushed.npz")
        # then pushed along x at 20 m/s^2 (W A S D), it slides at 20 - 0.6 g by Coulomb (after 1 s: 14.2 m/s
        # without self-contact, 14.3 with it): when the translation T stayed behind a body that both moved and
        # deformed, the bounds clamped all of it to 0.4 gap a step, and after 1 s it went at 1.07 m/s
        along = []
        for frame in range(13):
            if frame % 6 == 0:
                along.append(sim.center_of_mass()[0])
            if frame < 12:
                sim.apply_acceleration([20.0, 0.0, 0.0])
                sim.step_frame()
        accel = (along[2] - 2 * along[1] + along[0]) / (6 * sim.frame_dt) ** 2
        assert accel == pytest.approx(20.0 - 0.6 * 9.81, rel=0.05), f"pushed at {accel:.2f} m/s^2"


def test_the_press_stays_on_the_can_in_the_parallel_form(make_sim, monkeypatch):
    """The GPU backends' form on the CPU (parallel loops, a Jacobi contact response): as the press comes down and
    back (frames 1-6), no particle is behind it by more than one substep's travel. With one Jacobi pass a step the
    folds under it were squeezed closer than in the serial form and it went 3.7 mm into them; with two, once the
    walls' friction held the can's top under the press, 0.33-0.45 mm (three: 0.007 mm)."""
    monkeypatch.setattr(runtime, "serial_ok", lambda: False)
    cfg = crushfx.load_config("configs/can_crush.toml")
    sim = make_sim(cfg)
    assert not sim.solver.contact.serial
    n = sim.cfg.solver.substeps
    behind = 0.0
    for _ in range(6 * 10):
        sim.step(n // 10)
        behind = max(behind, sim.solver.walls.depth_behind(sim.positions(), sim.time))
    travel = press_speed(cfg) * sim.dt
    assert behind <= travel + 1e-6, f"{behind * 1e3:.2f} mm behind the press (a substep's travel: {travel * 1e3:.2f})"


def _thinnest_extent(x: np.ndarray) -> float:
    """The body's extent along its thinnest principal axis (m): a dent's depth whatever the body's spin."""
    q = x - x.mean(axis=0)
    return float(np.ptp(q @ np.linalg.eigh(q.T @ q)[1][:, 0]))


def test_the_metal_ball_keeps_its_dent_in_free_flight(make_sim):
    """Dented flat on the wall at 6 m/s, the ball keeps that dent through 2 s of free flight. It leaves the wall
    spinning, so the dent is measured along the ball's thinnest principal axis (its extent along y grows from 98 to
    143 mm in those 2 s as it turns; the thinnest extent stays 98.8-99.0 mm)."""
    cfg = crushfx.load_config("configs/metal_ball.toml", overrides=[
        "walls=[{type = \"plane\", point = [0.0, -0.12, 0.0], normal = [0.0, 1.0, 0.0], restitution = 0.3}]",
        "body.velocity=[0.0, -6.0, 0.0]"])
    sim = make_sim(cfg)
    diameter = np.ptp(sim.positions()[:, 1])
    for _ in range(60):  # it hits the wall 2 cm below at 6 m/s: step until it has left it, dented
        sim.step(int(round(0.005 / sim.dt)))
        if sim.velocities()[:, 1].mean() > 0 and sim.positions()[:, 1].min() > -0.115:
            break
    assert sim.velocities()[:, 1].mean() > 0, "still on the wall after 0.3 s"
    dent = diameter - _thinnest_extent(sim.positions())
    assert dent > 0.1 * diameter
    sim.step(int(round(2.0 / sim.dt)))  # 2 s of free flight (no gravity, nothing to hit)
    later = diameter - _thinnest_extent(sim.positions())
    assert later == pytest.approx(dent, rel=0.10)


def test_a_fresh_crack_opens_as_without_contact(make_sim):
    """A crack's two faces start at distance 0 (the node is duplicated at its rest position). Guarded as a contact
    pair, such a face could not move at all (its gap allows no motion) and the pulled strip shattered: 91 fractures
    against 19. Vertices at one rest position are one vertex to the filter, so a strip pulled apart, which touches
    nothing else, cracks with self-contact on exactly as with it off (float64: the same triangles and positions)."""
    sys.path.insert(0, os.path.dirname(__file__))
    from test_fracture import strip_cfg

    runs = []
    for contact in (False, True):
        cfg = strip_cfg(precision="f64")
        cfg["contact"] = {"self": contact}
        sim = make_sim(cfg)
        for _ in range(12):
            sim.step_frame()
        runs.append((sim.stats()["fractures"], sim.arrays.triangles.copy(), sim.positions()))
    (f0, t0, x0), (f1, t1, x1) = runs
    assert f0 == f1 and f0 > 10
    assert np.array_equal(t0, t1)
    np.testing.assert_allclose(x1, x0, rtol=0, atol=1e-12)


def test_cracked_pieces_never_pass_through_each_other(make_sim):
    """The glass pane shatters under the punch; its shards (split nodes, new edges: the contact lists are rebuilt at
    every crack) keep clear of each other and of the rest. Coincident nodes on the two faces of a fresh crack are
    one point, so the audit welds them."""
    cfg = crushfx.load_config("configs/glass_pane.toml", overrides=["contact.self=true"])
    sim = make_sim(cfg)
    for frame in range(40):
        sim.step(cfg.solver.substeps)
        if frame % 5 == 4:
            assert count_intersecting_pairs(*sim.mesh(), weld=True) == 0, f"frame {frame + 1}"
    st = sim.stats()
    assert st["fractures"] > 20 and st["contact_pairs"] > 0 and st["finite"]
