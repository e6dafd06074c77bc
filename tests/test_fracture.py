"""Fracture (O'Brien & Hodgins 1999 on triangles): element forces, separation tensor, remeshing, scenes."""

import numpy as np
import pytest
from conftest import tol

from crushfx.geometry import boundary_edges
from crushfx.physics.fracture import Fracture, fem

W, D = 0.2, 0.1  # strip, m: pulled along x


def strip_cfg(pull=0.3, toughness=0.05, remesh="split", precision="f32", psi=0.02, nx=21, nz=11, **fracture):
    """A 20 x 10 cm membrane strip (x-z plane) whose two short ends are pinned and moved at -+pull m/s along x."""
    return {
        "gravity": [0.0, 0.0, 0.0],
        "solver": {"dt": "auto", "substeps": 50, "precision": precision},
        "springs": {"stiffness": 0.0, "damping": 0.0, "strain_iterations": 0, "bending_rings": 2},
        "fracture": {"enabled": True, "lambda": 100.0, "mu": 100.0, "psi": psi, "toughness": toughness,
                     "remesh": remesh, **fracture},
        "body": {"mesh": "sheet", "mass": 0.01, "params": {"width": W, "depth": D, "nx": nx, "nz": nz}},
        "pins": [{"min": [-1, -1, -1], "max": [-W / 2 + 1e-3, 1, 1], "velocity": [-pull, 0, 0]},
                 {"min": [W / 2 - 1e-3, -1, -1], "max": [1, 1, 1], "velocity": [pull, 0, 0]}],
    }


def element_forces(sim) -> np.ndarray:
    """(N, 3) element forces of the current state (one compute, no step)."""
    sim.solver.fracture.forces()
    return sim.solver.fracture.elements.particle_force.to_numpy()[: sim.n_particles].astype(np.float64)


def crack_edges(sim) -> np.ndarray:
    """(K, 2) boundary edges of the current mesh with an endpoint flagged as on a crack and not on the original
    boundary: the separated edges."""
    fr = sim.solver.fracture
    be = boundary_edges(sim.arrays.triangles)
    o = fr.topo.origin[be]
    lo, hi = o.min(axis=1), o.max(axis=1)
    new = (lo < 0) | ~np.isin(lo * fr.n0 + hi, fr.original_boundary)
    return be[new]


def assert_mesh_valid(sim, total_mass):
    a, fr = sim.arrays, sim.solver.fracture
    n, t = a.triangles, sim.n_particles
    assert n.min() >= 0 and n.max() < t, "triangle index out of range"
    assert np.array_equal(a.display_to_particle[a.display_triangles], n), "display mesh disagrees with particles"
    assert len(np.unique(n)) == t, "a particle belongs to no triangle"
    for x in (a.positions, sim.positions()):  # rest and current areas (m^2; a grid cell is 5e-5)
        area = 0.5 * np.linalg.norm(np.cross(x[n[:, 1]] - x[n[:, 0]], x[n[:, 2]] - x[n[:, 0]]), axis=1)
        assert area.min() > 1e-9, "zero-area triangle"
    # one particle per welded node: particles that share a rest position (the two sides of a crack) never share a
    # triangle, so every welded node of a connected piece is one particle
    for tri in n:
        assert len({tuple(np.round(a.positions[k], 9)) for k in tri}) == 3
    # mass conserved to round-off across every remesh (float64 host masses, and the float32 field)
    assert abs(a.masses.sum() - total_mass) <= 1e-12 * total_mass
    field = sim.solver.model.particle_mass.to_numpy().astype(np.float64)
    assert abs(field.sum() - total_mass) <= tol("f32", total_mass) * len(field) ** 0.5
    assert np.all(field[t:] == 0.0), "headroom slots must stay massless"
    # the force-gather CSR lists exactly each particle's triangle corners
    start = fr.elements.inc_start.to_numpy()[: t + 1]
    entry = fr.elements.inc_entry.to_numpy()[: 3 * len(n)]
    assert np.array_equal(n.reshape(-1)[entry], np.repeat(np.arange(t), np.diff(start)))
    # springs: in range, and none across a crack (every spring joins particles within bending_rings on the mesh)
    s = a.springs
    assert s.min() >= 0 and s.max() < t
    from crushfx.geometry import ring_springs
    ref, _ = ring_springs(t, n, sim.cfg.springs.bending_rings)
    assert np.array_equal(np.sort(s, axis=1), ref)


def test_patch_test_rigid_motion_gives_zero_force(make_sim):
    """An affine rest-preserving motion (rotation + translation, with the matching rigid velocity field) has
    eps = 0 and nu = 0 (eqs. 4-5), so zero elastic and viscous force; measured against the force of a 1 % stretch.
    float64: the residual is round-off of F^T F, eps |x| |beta| ~ 1e-14 of the 1 % strain, bound 1e-9."""
    sim = make_sim(strip_cfg(precision="f64", psi=0.5))
    x0 = sim.positions()
    sim.set_positions(x0 * np.array([1.01, 1.0, 1.0]))
    scale = np.abs(element_forces(sim)).max()
    assert scale > 0
    th = 0.7
    rot = np.array([[np.cos(th), -np.sin(th), 0.0], [np.sin(th), np.cos(th), 0.0], [0.0, 0.0, 1.0]])
    x = x0 @ rot.T + np.array([0.3, -0.1, 0.2])
    omega = np.array([0.2, -1.0, 3.0])
    sim.set_positions(x)
    sim.set_velocities(np.cross(omega, x) + np.array([0.5, 0.0, 0.0]))
    assert np.abs(element_forces(sim)).max() <= 1e-9 * scale


def test_eigen_split_reconstructs_sigma():
    """eqs. 12-13: sigma+ + sigma- = sigma, sigma+ >= 0 and sigma- <= 0 (float32 kernel code)."""
    rng = np.random.default_rng(1)
    s = rng.normal(size=(200, 2, 2)) * 10.0
    s = s + s.transpose(0, 2, 1)
    plus, minus = fem.eigen_split(s)
    scale = np.abs(s).max()
    assert np.abs(plus + minus - s).max() <= tol("f32", scale)
    assert np.linalg.eigvalsh(plus).min() >= -tol("f32", scale)
    assert np.linalg.eigvalsh(minus).max() <= tol("f32", scale)


def test_jacobi_eigen_decomposition():
    """The 3x3 symmetric eigen-solver of the separation tensor, against LAPACK, including repeated eigenvalues."""
    rng = np.random.default_rng(2)
    a = rng.normal(size=(100, 3, 3))
    a = a + a.transpose(0, 2, 1)
    a[0] = np.diag([2.0, 2.0, -1.0])
    w, v = fem.jacobi_eig3(a)
    scale = np.abs(a).max()
    assert np.abs(np.sort(w, axis=1) - np.linalg.eigvalsh(a)).max() <= tol("f32", scale)
    assert np.abs(a @ v - v * w[:, None, :]).max() <= 4 * tol("f32", scale)


def test_separation_tensor_threshold(make_sim):
    """eq. 17 recomputed in numpy from the kernel's f+ / f- sets; a toughness just above the largest eigenvalue
    gives no candidate, just below it gives exactly the nodes above (the kernel's threshold and ordering)."""
    sim = make_sim(strip_cfg(toughness=1e9))
    fr = sim.solver.fracture
    sim.set_positions(sim.positions() * np.array([1.08, 1.0, 1.0]))
    fr.forces()
    n_tri = len(sim.arrays.triangles)
    fp = fr.elements.tri_fplus.to_numpy()[: 3 * n_tri].astype(np.float64)
    fm = fr.elements.tri_fminus.to_numpy()[: 3 * n_tri].astype(np.float64)

    def m(a):
        return np.einsum("ki,kj->kij", a, a) / np.maximum(np.linalg.norm(a, axis=1), 1e-30)[:, None, None]

    owner = sim.arrays.triangles.reshape(-1)
    n = sim.n_particles
    zeta = np.zeros((n, 3, 3))
    sp, sm = np.zeros((n, 3)), np.zeros((n, 3))
    np.add.at(sp, owner, fp)
    np.add.at(sm, owner, fm)
    np.add.at(zeta, owner, m(fp) - m(fm))
    zeta = 0.5 * (zeta - m(sp) + m(sm))
    lam = np.linalg.eigvalsh(zeta)[:, -1]
    lam[sim.pinned()] = -np.inf  # pinned particles never crack
    top = lam.max()
    assert top > 0
    real = fr.cfg.fracture

    def candidates(toughness):
        fr.elements.compute(sim.solver.model, sim.solver.state, real.lam, real.mu, real.phi, real.psi, toughness)
        count, rows = fr.elements.events()
        return count, set(rows["node"].tolist())

    assert candidates(top * 1.01)[0] == 0
    count, nodes = candidates(top * 0.9)
    # float32 kernel against float64 numpy: nodes within 0.1 % of the threshold may fall either way; the buffer
    # keeps the first E candidates, the count is all of them
    sure, maybe = np.sum(lam > top * 0.9 * 1.001), set(np.nonzero(lam > top * 0.9 * 0.999)[0])
    assert sure <= count <= len(maybe) and nodes <= maybe and len(nodes) == min(count, fr.elements.max_events)


def crack_direction(sim) -> np.ndarray:
    """Principal direction (3,) of the separated edges, in rest coordinates: sum of d d^T / |d| over crack edges."""
    e = crack_edges(sim)
    d = sim.arrays.positions[e[:, 1]] - sim.arrays.positions[e[:, 0]]
    t = np.einsum("ki,kj->ij", d, d / np.maximum(np.linalg.norm(d, axis=1), 1e-30)[:, None])
    return np.linalg.eigh(t)[1][:, -1]


@pytest.mark.parametrize("mode", ["split", "snap"])
def test_pulled_strip_cracks_perpendicular_and_mesh_stays_valid(make_sim, mode):
    """A uniaxially pulled strip cracks; the separated edges run perpendicular to the pull (within 30 degrees:
    snap follows the grid's 0 / 45 / 90 degree edges); after every frame with an event the mesh is valid and the
    mass conserved. split adds triangles, snap adds none."""
    sim = make_sim(strip_cfg(remesh=mode))
    total = sim.arrays.masses.sum()
    t0 = len(sim.arrays.triangles)
    events = 0
    for _ in range(120):
        sim.step_frame()
        if sim.stats()["fractures"] != events:
            events = sim.stats()["fractures"]
            assert_mesh_valid(sim, total)
        if events >= 6:
            break
    assert events >= 6
    assert abs(crack_direction(sim)[0]) < np.cos(np.radians(60.0))
    assert sim.stats()["finite"]
    if mode == "snap":
        assert len(sim.arrays.triangles) == t0
    else:  # a plane along the grid passes through nodes (snapped); oblique planes cut (test_split_cuts_...)
        assert len(sim.arrays.triangles) >= t0
    vertices, triangles = sim.mesh()
    assert len(vertices) == sim.n_particles and triangles.max() < len(vertices)


def test_pure_compression_never_cracks(make_sim):
    """The same strip and toughness that crack under tension, compressed by the same speed for as long: sigma+ = 0
    in every element (no tensile stress under in-plane compression), so no fracture."""
    sim = make_sim(strip_cfg(pull=-0.3))
    for _ in range(60):
        sim.step_frame()
    assert sim.stats()["fractures"] == 0
    x = sim.positions()
    assert np.ptp(x[:, 0]) < 0.9 * W  # it really was compressed


def test_infinite_toughness_is_an_elastic_membrane_that_never_cracks(make_sim):
    """fracture.toughness = inf: the crack test is compiled out of the fused frame and the per-substep kernels
    (their per-node and per-corner crack fields shrink to one slot). Until the toughness-0.05 strip's first crack
    both strips move alike: in float64 to round-off (the same element forces: each triangle's f+ + f- in one
    product). The uncrackable one is pulled on without a crack to a state where, at rest, the elastic stress alone
    makes more than half its free nodes crack candidates at toughness 0.05."""
    import math

    frames, first = 40, None
    tough = make_sim(strip_cfg(precision="f64"))
    ref = []
    for k in range(frames):
        tough.step_frame()
        if tough.stats()["fractures"]:
            first = k
            break
        ref.append(tough.positions())
    assert first is not None and first >= 2
    for fused in (True, False):
        sim = make_sim(strip_cfg(precision="f64", toughness=math.inf))
        el = sim.solver.fracture.elements
        assert not el.cracks and sim.solver.fracture_frame is not None
        assert el.tri_fminus.shape == el.node_bound.shape == (1,)
        if not fused:
            sim.solver.fracture_frame = None  # the GPU / large-mesh path
        for k in range(frames):
            sim.step_frame()
            if k < first:
                np.testing.assert_allclose(sim.positions(), ref[k], rtol=0, atol=1e-12)
        assert sim.stats()["fractures"] == 0 and el.event_count[None] == 0 and sim.stats()["finite"]
        assert_mesh_valid(sim, tough.arrays.masses.sum())
    tough.reset()  # the uncracked strip at toughness 0.05 again (the same mesh), in the final state, at rest
    tough.set_positions(sim.positions())
    tough.solver.fracture.forces()
    free = int((tough.solver.state.particle_pinned.to_numpy()[: tough.n_particles] == 0).sum())
    assert tough.solver.fracture.elements.event_count[None] > free / 2


def test_capacity_runs_out_with_a_clear_error(make_sim):
    from crushfx.errors import ConfigError

    sim = make_sim(strip_cfg(max_new_particles=4, max_new_triangles=8))
    with pytest.raises(ConfigError, match="fracture.max_new"):
        for _ in range(120):
            sim.step_frame()


def test_disabled_fracture_allocates_nothing(make_sim):
    """fracture.enabled = false: no fracture object, fields sized exactly, the integrator's extra force compiled
    out; the same strip with fracture on has the headroom."""
    cfg = strip_cfg()
    cfg["fracture"]["enabled"] = False
    sim = make_sim(cfg)
    assert sim.solver.fracture is None
    assert sim.solver.model.n_particles == sim.n_particles
    assert sim.solver.model.n_triangles == len(sim.arrays.triangles)
    assert sim.solver.state.particle_x.shape == (sim.n_particles,)
    assert sim.solver.integrator.extra_force is None
    on = make_sim(strip_cfg())
    assert isinstance(on.solver.fracture, Fracture)
    assert on.solver.model.n_particles == on.n_particles + on.cfg.fracture.max_new_particles


def test_auto_dt_stable_with_strong_viscosity(make_sim):
    """DESIGN.md Stability: a pulled sheet with psi = 10 blew up where the elastic limit alone looked safe. The
    stable dt includes the element and viscous terms (a Gershgorin bound): dt = "auto" (half of it) stays finite
    over 3000 steps, and 8 x the bound really is unstable (so the viscous term is what limits, and the bound is
    conservative by less than 8x)."""
    import crushfx

    sim = make_sim(strip_cfg(psi=10.0, toughness=1e9, pull=1.0))
    sim.step(3000)
    assert sim.stats()["finite"]
    cfg = strip_cfg(psi=10.0, toughness=1e9, pull=1.0)
    cfg["solver"]["dt"] = 8.0 * sim.solver.dt_stable
    with pytest.warns(UserWarning, match="is 8x the explicit stable dt"):
        fast = make_sim(cfg)
    with pytest.raises(crushfx.UnstableError):
        fast.step(3000)


def test_reset_restores_uncracked_mesh(make_sim):
    """reset() after cracks: the uncracked mesh, the config's pins and body velocity as at the build, and every slot
    of the headroom past the live particles pinned at rest (walls and integrators leave those alone)."""
    cfg = strip_cfg()
    cfg["body"]["velocity"] = [0.0, 0.05, 0.0]
    sim = make_sim(cfg)
    n0, t0 = sim.n_particles, len(sim.arrays.triangles)
    state = sim.solver.state

    def motion():
        return (state.particle_pinned.to_numpy(), state.particle_pin_velocity.to_numpy(), sim.velocities())

    built = motion()
    assert np.all(built[0][n0:] == 1) and 0 < built[0][:n0].sum() < n0  # headroom and both ends pinned
    assert np.all(built[2][built[0][:n0] == 0] == np.float32([0.0, 0.05, 0.0]))  # free particles: body.velocity
    for _ in range(120):
        sim.step_frame()
        if sim.stats()["fractures"]:
            break
    assert sim.n_particles > n0
    sim.reset()
    assert sim.n_particles == n0 and len(sim.arrays.triangles) == t0 and sim.stats()["fractures"] == 0
    for before, after in zip(built, motion(), strict=True):
        np.testing.assert_array_equal(after, before)


def test_crack_edges_are_highlighted_in_the_render():
    """sheet_tear starts with a notch: its first frame already shows the crack colour; later the sheet parts."""
    import crushfx
    from crushfx.headless import frame_is_blank
    from crushfx.render.recorder import Offscreen

    cfg = crushfx.load_config("configs/sheet_tear.toml", ["render.width=320", "render.height=180"])
    with crushfx.Simulation(cfg) as sim:
        off = Offscreen(sim, cfg.render)
        try:
            img = off.frame().astype(float)
        finally:
            off.close()
    assert not frame_is_blank(img.astype(np.uint8))
    crack = np.asarray(cfg.fracture.crack_color) * 255.0
    close = np.linalg.norm(img - crack, axis=2) < 60.0
    assert close.sum() > 10


def _fan_topology():
    """A hexagonal fan around particle 0 at the origin (6 triangles, counter-clockwise), plus one triangle beyond
    edge (1, 2) so a cut there must also split the neighbour."""
    from crushfx.physics.fracture import remesh

    ang = np.radians(np.arange(6) * 60.0)
    x = np.vstack([[0.0, 0.0, 0.0], np.stack([np.cos(ang), np.zeros(6), np.sin(ang)], 1), [[1.2, 0.0, 1.0]]])
    tris = np.array([[0, k % 6 + 1, (k + 1) % 6 + 1] for k in range(6)] + [[2, 1, 7]])
    n = len(x)
    return remesh.Topology(
        rest_x=x.copy(), masses=np.full(n, 0.1), triangles=tris.copy(), tri_uv=remesh.rest_frames(x, tris),
        tri_plastic=None, tri_plastic_acc=None, display_to_particle=np.arange(n), display_triangles=tris.copy(),
        particle_display=np.arange(n), origin=np.arange(n), parent=np.arange(n),
        state={"x": x.copy(), "x_prev": x.copy(), "v": np.zeros((n, 3)), "pin_v": np.zeros((n, 3)),
               "pinned": np.zeros(n, np.int64)})


@pytest.mark.parametrize("split", [True, False])
def test_split_cuts_and_snap_follows_edges(split):
    """An oblique plane through the fan centre (at 25 / 205 degrees: it crosses edges (1,2) and (4,5) inside).
    split: the node is duplicated, two edge nodes are added, the two crossed triangles and the neighbour beyond
    (1, 2) are cut (+3 triangles), every child on one side; snap: only the duplicate, no new triangle. Both: mass
    conserved exactly, rest area conserved, no index out of range."""
    from crushfx.physics.fracture import remesh

    topo = _fan_topology()
    area0, mass0, t0 = remesh.rest_areas(topo.tri_uv).sum(), topo.masses.sum(), len(topo.triangles)
    normal = np.array([np.cos(np.radians(-65.0)), 0.0, np.sin(np.radians(-65.0))])  # plane at 25 / 205 degrees
    changed = remesh.crack_node(topo, 0, normal, split=split, snap=0.25)
    assert changed
    assert topo.n == (len(_fan_topology().rest_x) + (3 if split else 1))
    assert len(topo.triangles) == t0 + (3 if split else 0)
    assert abs(topo.masses.sum() - mass0) <= 1e-15 * mass0 * 10
    assert abs(remesh.rest_areas(topo.tri_uv).sum() - area0) <= 1e-12 * area0
    assert topo.triangles.max() < topo.n and remesh.rest_areas(topo.tri_uv).min() > 0.05
    dup = topo.n - 1  # p' is the last particle added
    for t, tri in enumerate(topo.triangles):
        if 0 in tri or dup in tri:
            c = topo.state["x"][tri].mean(axis=0)
            assert (normal @ c > 0) == (0 in tri), f"triangle {t} is on the wrong side of the crack"
    # the children's material frames tile the parents: recomputing them from the rest positions gives the same areas
    fresh = remesh.rest_areas(remesh.rest_frames(topo.rest_x, topo.triangles))
    assert np.allclose(fresh, remesh.rest_areas(topo.tri_uv), rtol=1e-12)


def _components(n: int, triangles: np.ndarray) -> np.ndarray:
    """Connected-component label per particle over the triangles (union-find)."""
    parent = np.arange(n)

    def find(a):
        while parent[a] != a:
            parent[a] = parent[parent[a]]
            a = parent[a]
        return a

    for a, b, c in triangles:
        for u, v in ((a, b), (b, c)):
            ru, rv = find(u), find(v)
            if ru != rv:
                parent[ru] = rv
    return np.array([find(i) for i in range(n)])


def test_a_torn_off_piece_can_be_picked_and_dragged(make_sim):
    """After the strip tears in two, the mouse drag (a spring force on one particle) pulls a particle of one piece
    toward the target while the other piece, no longer connected, does not follow."""
    sim = make_sim(strip_cfg())
    labels = None
    for _ in range(300):
        sim.step_frame()
        vertices, triangles = sim.mesh()
        labels = _components(len(vertices), triangles)
        if len(np.unique(labels[np.isin(np.arange(len(vertices)), triangles)])) >= 2:
            break
    else:
        pytest.fail("the strip never tore in two")
    x0 = sim.positions()
    free = np.setdiff1d(np.unique(triangles), sim.pinned())
    left = free[x0[free, 0] < np.median(x0[free, 0])]
    k = int(left[np.argmin(np.abs(x0[left, 0] - x0[left, 0].mean()))])  # the middle of the left piece
    others = free[labels[free] != labels[k]]
    assert len(others) > 0
    target = x0[k] + [0.0, 0.03, 0.0]
    from crushfx.render.panel import pick_spring

    stiffness, damping = pick_spring(float(sim.arrays.masses.sum()), float(sim.arrays.masses[k]), sim.dt, 4.0)
    sim.solver.set_pick(k, target, stiffness, damping)  # what the window does on a left-drag, at its default
    for _ in range(400):  # the drag spring rings at about 4 Hz: give it a good part of a period
        sim.step_frame()
        x1 = sim.positions()
        if np.linalg.norm(x1[k] - target) < 0.5 * np.linalg.norm(x0[k] - target):
            break
    assert np.linalg.norm(x1[k] - target) < 0.5 * np.linalg.norm(x0[k] - target)
    assert np.abs(x1[others, 1] - x0[others, 1]).max() < 0.2 * (x1[k, 1] - x0[k, 1])


SHEET_TOML = """
gravity = [0.0, 0.0, 0.0]
[solver]
dt = {dt}
substeps = 20
[springs]
stiffness = 1000.0
damping = 0.0
strain_iterations = 0
[fracture]
enabled = true
toughness = 1e-2
psi = 1.0
max_new_particles = 1500
max_new_triangles = 3000
[body]
mesh = "sheet"
mass = 1.0
params = {{ width = 1.0, depth = 1.0, nx = {nx}, nz = {nx} }}
[[pins]]
min = [-2.0, -2.0, -2.0]
max = [-0.499, 2.0, 2.0]
velocity = [-0.5, 0.0, 0.0]
[[pins]]
min = [0.499, -2.0, -2.0]
max = [2.0, 2.0, 2.0]
velocity = [0.5, 0.0, 0.0]
"""


def sheet_pull_cfg(dt="\"auto\"", nx=11):
    """Issue #12's pull, smaller: a 1 m sheet (nx x nx nodes), springs k = 1000, 1 kg, its left and right edges
    pinned and pulled apart at 0.5 m/s each, default elements, toughness 1e-2, psi 1: it shatters at once."""
    import tomllib

    return tomllib.loads(SHEET_TOML.format(dt=dt, nx=nx))


def test_stable_dt_survives_many_fractures(make_sim):
    """DESIGN.md "Fracture keeps the time step": after every frame of a pull that cracks the sheet at well over a
    hundred nodes, the explicit stable dt of the remeshed body stays >= 0.5x the uncracked mesh's (split remeshing
    used to leave slivers and tiny-mass nodes: 300x smaller after ~420 fractures on the 21 x 21 sheet); the mesh
    stays valid, the mass conserved, the state finite."""
    sim = make_sim(sheet_pull_cfg())
    dt0, total = sim.solver.dt_stable, sim.arrays.masses.sum()
    lowest = dt0
    for _ in range(15):
        sim.step_frame()
        lowest = min(lowest, sim.solver.dt_stable)
    assert sim.stats()["fractures"] >= 100
    assert lowest >= 0.5 * dt0, f"stable dt fell to {lowest / dt0:.3g} of the uncracked mesh's"
    assert_mesh_valid(sim, total)
    assert sim.stats()["finite"]


def test_cut_that_would_leave_a_sliver_snaps_to_the_node():
    """The fan's oblique cut with a stiffness-per-mass bound below what its children would have: the node is
    duplicated but nothing is cut (snap), and every particle's mass is still the sum of its corner masses."""
    from crushfx.physics.fracture import remesh

    normal = np.array([np.cos(np.radians(-65.0)), 0.0, np.sin(np.radians(-65.0))])
    for bound, cut in ((np.inf, True), (1.01 * remesh.kappa(_fan_topology().tri_uv).max(), False)):
        topo = _fan_topology()
        mass0, t0, n0 = topo.masses.sum(), len(topo.triangles), topo.n
        assert remesh.crack_node(topo, 0, normal, split=True, snap=0.25, max_kappa=bound)
        assert len(topo.triangles) == t0 + (3 if cut else 0) and topo.n == n0 + (3 if cut else 1)
        assert remesh.kappa(topo.tri_uv).max() <= (np.inf if cut else bound)
        assert abs(topo.masses.sum() - mass0) <= 1e-15 * mass0 * 10
        sums = np.zeros(topo.n)
        np.add.at(sums, topo.triangles, topo.corner_mass)
        assert np.allclose(sums, topo.masses, rtol=1e-12, atol=0.0)


def test_fixed_dt_made_unstable_by_remeshing_is_reported_at_the_event(make_sim, tmp_path, capsys):
    """A fixed dt just inside the uncracked sheet's stable dt: the remesh that lowers the stable dt below it raises
    UnstableError there, naming the event and the new stable dt, with the state still finite (not a NaN later);
    the command line exits 3 with that line."""
    import re

    import crushfx
    from crushfx.cli import main

    dt = 0.99 * make_sim(sheet_pull_cfg()).solver.dt_stable
    sim = make_sim(sheet_pull_cfg(dt=repr(dt)))
    with pytest.raises(crushfx.UnstableError, match="fracture remeshing") as err:
        for _ in range(5):  # raised in the first frame (step 2 here)
            sim.step_frame()
    new = float(re.search(r"stable dt is now about ([0-9.e+-]+) s", str(err.value)).group(1))
    assert new == pytest.approx(sim.solver.dt_stable, rel=1e-2) and new < dt
    assert sim.stats()["finite"] and sim.stats()["fractures"] > 0
    scene = tmp_path / "pull.toml"
    scene.write_text(SHEET_TOML.format(dt=repr(dt), nx=11))
    code = main([str(scene), "--headless", "--frames", "3", "--out", str(tmp_path / "pull.gif"), "--no-progress",
                 "--set", "render.width=160", "--set", "render.height=90"])
    assert code == 3
    assert "fracture remeshing" in capsys.readouterr().err
