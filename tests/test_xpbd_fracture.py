"""O'Brien-Hodgins fracture under solver.integrator = "xpbd": the membrane constraints' stiffness
(physics/integrators/membrane.py), cracks, remeshing and the rebuilt constraint lists
(physics/fracture/xpbd_frame.py)."""

import numpy as np
import pytest
from test_fracture import assert_mesh_valid, crack_direction, strip_cfg

import crushfx
from crushfx.physics.integrators import bending

G = 9.81
W, L, M, MU, PSI = 0.02, 0.1, 0.002, 10.0, 0.15  # hanging strip: m, m, kg, N/m, N s/m (about half critical)


def hanging_cfg(integrator: str, lam: float, **solver) -> dict:
    """A 2 x 10 cm membrane strip (x-z plane, 1 cm elements) pinned along its top edge, hanging under its own
    weight; no springs, fracture on but too tough to crack: only the elements carry the load."""
    return {"gravity": [0.0, 0.0, -G],
            "solver": {"integrator": integrator, "dt": "auto", "precision": "f64", **solver},
            "springs": {"stiffness": 0.0, "damping": 0.0, "strain_iterations": 0, "bending_rings": 1},
            "fracture": {"enabled": True, "lambda": lam, "mu": MU, "psi": PSI, "toughness": 1e9},
            "body": {"mesh": "sheet", "mass": M, "params": {"width": W, "depth": L, "nx": 3, "nz": 11}},
            "pins": [{"min": [-1, -1, L / 2 - 1e-3], "max": [1, 1, 1]}]}


def settled_elongation(sim, seconds: float = 0.3) -> float:
    sim.step(int(round(seconds / sim.dt)))
    assert sim.stats()["fractures"] == 0
    return float(L / 2 - sim.positions()[:, 2].min() - L)


def self_weight_elongation(lam: float) -> float:
    """Exact elongation (m) of the continuum strip with lambda = 0 (no lateral stress, so a uniaxial St Venant-
    Kirchhoff state): at height s above the bottom the nominal stress rho g s = mu (l^3 - l) for the stretch l."""
    assert lam == 0.0
    s = np.linspace(0.0, L, 4001)
    stretch = np.array([max(r.real for r in np.roots([MU, 0.0, -MU, -(M / (W * L)) * G * h]) if abs(r.imag) < 1e-9)
                        for h in s])
    return float(np.sum(0.5 * (stretch[1:] + stretch[:-1] - 2.0) * np.diff(s)))


@pytest.mark.parametrize("lam", [0.0, MU])
def test_membrane_constraints_have_the_elements_stiffness(make_sim, lam):
    """The xpbd membrane (Green-strain constraints, compliance K^-1 of the St Venant-Kirchhoff energy) hangs where
    the explicit elements put it: within 2 % (measured +0.5 % at lambda = 0, +0.6 % at lambda = mu), at 200
    substeps per frame (h = 0.17 ms; the one-pass Gauss-Seidel sag bias is O(h^2 g / edge): +2 % at 100 substeps,
    +55 % at 20). With lambda = 0 both are also within 2 % of the continuum's exact self-weight elongation
    (measured: explicit +0.7 %, xpbd +1.2 %; the linear elements' discretisation)."""
    explicit = settled_elongation(make_sim(hanging_cfg("symplectic_euler", lam)))
    sim = make_sim(hanging_cfg("xpbd", lam, substeps=200))
    assert sim.dt == pytest.approx(1 / (30 * 200), rel=1e-12)
    xp = settled_elongation(sim)
    assert xp == pytest.approx(explicit, rel=0.02)
    if lam == 0.0:
        exact = self_weight_elongation(lam)
        assert explicit == pytest.approx(exact, rel=0.02)
        assert xp == pytest.approx(exact, rel=0.02)
    assert 0.01 < xp / L < 0.05  # a real strain (2-3 %), not a rounding artefact


def xpbd_strip(**extra) -> dict:
    cfg = strip_cfg()
    cfg["solver"]["integrator"] = "xpbd"
    for section, values in extra.items():
        cfg.setdefault(section, {}).update(values)
    return cfg


def colour_classes_ok(order: np.ndarray, starts: list, rows: np.ndarray) -> bool:
    """``order`` is a permutation of the rows, and no two rows of one colour share a particle."""
    if sorted(order.tolist()) != list(range(len(rows))):
        return False
    for lo, hi in zip(starts[:-1], starts[1:], strict=True):
        ids = rows[order[lo:hi]].reshape(-1)
        if len(np.unique(ids)) != len(ids):
            return False
    return True


def assert_constraints_rebuilt(sim) -> None:
    """Every xpbd constraint list is the current mesh's: springs, triangles, hinges, each validly coloured."""
    xf, a = sim.solver.xpbd_fracture, sim.arrays
    hinges = bending.hinges(a.triangles)
    assert xf.counts.to_numpy().tolist() == [a.n_springs, len(a.triangles), len(hinges)]
    assert np.array_equal(sim.solver.bending.hinges, hinges)
    for field, starts, rows in ((xf.spring_order, xf.starts[0], a.springs), (xf.tri_order, xf.starts[1], a.triangles),
                                (xf.hinge_order, xf.starts[2], hinges)):
        assert colour_classes_ok(field.to_numpy()[: len(rows)], starts, rows)


def test_pulled_strip_cracks_perpendicular_to_the_pull(make_sim):
    """The uniaxially pulled strip of test_fracture.py under xpbd (membrane constraints, crack test after each
    substep): the separated edges run across the pull (the crack normal within 15 degrees of x); after every
    substep with an event the mesh is valid, the mass conserved, and every constraint list (springs, membrane
    triangles, dihedral hinges) rebuilt and coloured for the new mesh."""
    sim = make_sim(xpbd_strip(springs={"dihedral_stiffness": 1e-4}))
    total = sim.arrays.masses.sum()
    # dt = "auto": a step per crossing of the membrane's wave (XPBD_MEMBRANE_CFL), not 50, and 3 per crossing while a
    # crack may grow (XPBD_FRACTURE_CFL)
    substeps = sim.cfg.solver.substeps
    assert substeps >= 80 and substeps * sim.solver.xpbd_fracture.refinement(sim.dt) >= 200
    events = 0
    for _ in range(2000):
        sim.step(1)
        if sim.stats()["fractures"] != events:
            events = sim.stats()["fractures"]
            assert_mesh_valid(sim, total)
            assert_constraints_rebuilt(sim)
        if events >= 6:
            break
    assert events >= 6
    assert abs(crack_direction(sim)[0]) < np.sin(np.radians(15.0))
    assert sim.stats()["finite"]
    sim.reset()  # the uncracked lists again
    assert sim.stats()["fractures"] == 0
    assert_constraints_rebuilt(sim)


def test_serial_and_parallel_forms_agree_and_runs_repeat(make_sim):
    """The serialized frame and the per-colour kernels run the same arithmetic in the same order, the pick included:
    the same cracks and the same positions (f64, to round-off) over substeps that crack; two serial runs are
    bit-identical."""
    sims = [make_sim(xpbd_strip(solver={"precision": "f64"})) for _ in range(3)]
    sims[1].solver.xpbd_fracture.serial = False
    x = sims[0].positions()
    k = int(np.argmin(np.linalg.norm(x - x.mean(axis=0), axis=1)))  # a middle particle, dragged off the strip
    for sim in sims:
        sim.solver.set_pick(k, x[k] + [0.0, 0.0, 0.02], stiffness=5.0, damping=0.01)
        for _ in range(60):
            sim.step(1)
    a, b, c = sims
    assert a.stats()["fractures"] == b.stats()["fractures"] > 0
    assert np.allclose(a.positions(), b.positions(), rtol=0, atol=1e-9)
    assert np.array_equal(a.positions(), c.positions()) and np.array_equal(a.arrays.triangles, c.arrays.triangles)


def test_infinite_toughness_never_cracks_or_refines_under_xpbd(make_sim):
    """fracture.toughness = inf under xpbd: no crack test and no crack refinement (crack_dt is inf), in both forms;
    they move as a toughness the pull never reaches (1e6: never warm, so never refined), to round-off in float64,
    and their plastic elements yield as there (the flow rule that the crack test applies runs alone)."""
    import math

    extra = {"plasticity": {"enabled": True, "yield_strain": 0.002}}
    ref = make_sim(xpbd_strip(solver={"precision": "f64"}, fracture={"toughness": 1e6}, **extra))
    for _ in range(40):
        ref.step(1)
    ref_plastic = ref.solver.fracture.elements.tri_plastic_acc.to_numpy()
    assert ref_plastic.max() > 0.05  # the reference's elements did yield
    sim = make_sim(xpbd_strip(solver={"precision": "f64"}, fracture={"toughness": math.inf}, **extra))
    for serial in (True, False):  # one body, reset between the two forms
        xf = sim.solver.xpbd_fracture
        sim.reset()
        xf.serial = serial
        for _ in range(40):
            sim.step(1)
        assert not xf.el.cracks and xf.refinement(sim.dt) == 1
        assert xf.substeps_run == ref.solver.xpbd_fracture.substeps_run
        assert sim.stats()["fractures"] == 0 and sim.stats()["finite"]
        np.testing.assert_allclose(sim.positions(), ref.positions(), rtol=0, atol=1e-12)
        np.testing.assert_allclose(xf.el.tri_plastic_acc.to_numpy(), ref_plastic, rtol=0, atol=1e-12)


def test_config_accepts_fracture_with_xpbd():
    cfg = crushfx.load_config("configs/sheet_tear.toml", ['solver.integrator="xpbd"'])
    assert cfg.fracture.enabled and cfg.solver.integrator.value == "xpbd"


def tear(make_sim, refine_always: bool, seconds: float = 0.04):
    """configs/sheet_tear.toml under xpbd for ``seconds``: (sim, the time of its first crack, the substeps run after
    10 ms). ``refine_always``: every step refined (the crack refinement's reference)."""
    sim = make_sim(crushfx.load_config("configs/sheet_tear.toml", ['solver.integrator="xpbd"']))
    xf = sim.solver.xpbd_fracture
    if refine_always:
        xf.warm_on = xf.warm_off = 0.0
        xf.warm[None] = 1
    first, early = None, None
    while sim.time < seconds:
        sim.step(1)
        if first is None and sim.stats()["fractures"]:
            first = sim.time
        if early is None and sim.time >= 0.01:
            early = xf.substeps_run, sim.solver.n_steps
    return sim, first, early


def cracked_rest_positions(sim) -> set:
    el = sim.solver.xpbd_fracture.el
    crack = el.particle_crack.to_numpy()[: el.live_particles[None]].astype(bool)
    return {tuple(p) for p in np.round(np.asarray(sim.solver.fracture.topo.rest_x)[: len(crack)][crack] * 1e4)}


def test_crack_refinement_tears_as_refining_every_step(make_sim):
    """xpbd's crack refinement (physics/fracture/xpbd_frame.py): a step is one substep while no node's crack bound
    is near the toughness and 3 substeps (XPBD_FRACTURE_CFL) while one is. sheet_tear tears as it does with every
    step refined: the same cracked nodes, all on the straight line from the notch across (x = 0), the first crack
    within a step of the reference's, and the first 10 ms (the pull starts) mostly unrefined."""
    sim, first, early = tear(make_sim, refine_always=False)
    ref, ref_first, ref_early = tear(make_sim, refine_always=True)
    m = sim.solver.xpbd_fracture.refinement(sim.dt)
    assert m == 3 and sim.cfg.solver.substeps >= 200
    assert sim.stats()["fractures"] == ref.stats()["fractures"] >= 18  # notch to the far edge, 1 cm nodes
    cracked = cracked_rest_positions(sim)
    assert cracked == cracked_rest_positions(ref)
    assert all(p[0] == 0 for p in cracked) and len(cracked) >= 18
    assert abs(first - ref_first) <= sim.dt + 1e-12
    assert early[0] < 1.5 * early[1] and ref_early[0] == m * ref_early[1]  # (the pins' start refines 8 of 61)
    assert sim.solver.xpbd_fracture.substeps_run < 0.8 * ref.solver.xpbd_fracture.substeps_run  # (74 %: the tear
    # and its snap-back, 27-40 ms, refine; the flapping halves after it do not: BENCHMARKS.md "Real time (xpbd)")
