"""The GPU code path, run here on Taichi's Vulkan backend over lavapipe (software Vulkan), against the CPU.

One subprocess (tests/_backend_probe.py) initialises Vulkan once and measures the physics oracles and every scene
of configs/; this CPU process computes the same scenes twice, with the CPU's serialized forms (the default) and
with the GPU's parallel forms (runtime.serial_ok() patched false), and the test compares.

Tolerances (float32 everywhere): positions agree to POS_TOL = 1e-7 m, about 7 ulps at the scenes' 0.1-0.3 m
(measured: at most 3e-8 m over 3 explicit frames; xpbd and self-contact scenes get XPBD_TOL and CONTACT_TOL). Horizons:
5 steps (before any crack, yield or strain-limit correction; resting bodies already touch the floor), 1 frame and
3 frames (cracks in glass_pane, sheet_tear and ductile_tear; contact with the press in the cans). After a crack,
particles created by a split are numbered in the order the parallel node loop found the events, so the scenes
with fractures are compared as sets of positions (Hausdorff distance) plus the centre of mass and the crack count.
"""

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import crushfx
from crushfx import runtime

ROOT = Path(__file__).resolve().parent.parent
POS_TOL = 1e-7  # m
MEMBRANE_TOL = 1e-7  # m: the uncrackable strip after 10 frames (serial against parallel CPU forms: 7e-9 m)
# Self-contact's response is Gauss-Seidel on the CPU and Jacobi (averaged per vertex) on GPU backends: the same
# physics, not the same bits (fine patches such as a UV sphere's poles are in contact from the start, 46 um apart
# after 5 steps), and a buckling can is a bifurcation that turns rounding into a different fold (2.9 mm at a vertex
# after one xpbd frame under the press). So the scenes with contact compare their shape at every horizon: the
# extent along each axis and the centre of mass within CONTACT_TOL.
CONTACT_TOL = 3e-3  # m: 5 % of the can's 66 mm diameter (1.6 mm seen in x after 3 frames)
# The GPU's own forms run on the CPU do the same Jacobi arithmetic, so there the shapes agree to rounding amplified by
# the contact (float atomics' order differs between runs): 7 um in the extents of can_crush after 3 frames, 1.3e-4 m
# at a vertex. Before runtime.init checked lavapipe's atomics it was 1.3 mm (11 mm at a vertex).
PARALLEL_CONTACT_TOL = 1e-4  # m
# xpbd's frames are 1/30 s (30-60 big substeps): 1 and 3 frames reach the walls, where float32 rounding differences
# (Vulkan contracts multiply-adds) grow through the impacts: 1.6e-7 m after one frame of bouncy, 5.5e-6 m after three.
# A ten-thousandth of the 0.2 m bodies.
XPBD_TOL = 2e-5  # m
sys.path.insert(0, str(Path(__file__).resolve().parent))
import _backend_probe as probe  # noqa: E402

# one worker runs this module under pytest-xdist (make test): its module-scoped fixture is made once
pytestmark = pytest.mark.xdist_group("backends")


@pytest.fixture(scope="module")
def probes(tmp_path_factory):
    """The Vulkan subprocess, and meanwhile (it is mostly single-threaded shader compilation) the CPU references:
    ((oracles, scenes) on Vulkan, (serial, parallel) CPU scenes)."""
    out = tmp_path_factory.mktemp("vulkan")
    log = open(out / "probe.log", "w")  # a file, not a pipe: nobody reads a pipe while the CPU scenes run
    proc = subprocess.Popen([sys.executable, str(ROOT / "tests" / "_backend_probe.py"), "vulkan", str(out)], cwd=ROOT,
                            stdout=log, stderr=subprocess.STDOUT)
    try:
        serial = probe.scenes()
        with pytest.MonkeyPatch.context() as mp:
            mp.setattr(runtime, "serial_ok", lambda: False)
            parallel = probe.scenes()
        proc.wait(timeout=400)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        log.close()
    assert proc.returncode == 0, (out / "probe.log").read_text()[-3000:]
    return (json.loads((out / "oracles.json").read_text()), dict(np.load(out / "scenes.npz"))), (serial, parallel)


@pytest.fixture(scope="module")
def vulkan(probes):
    return probes[0]


@pytest.fixture(scope="module")
def cpu_scenes(probes):
    return probes[1]


def test_oracles_on_vulkan(vulkan):
    """The analytic oracles of test_physics / test_fracture, float32, on the Vulkan backend."""
    o = vulkan[0]
    osc = o["oscillator"]
    assert osc["backend"] == "vulkan"
    omega, dt = np.sqrt(200.0), 1e-4
    assert osc["period"] == pytest.approx(2 * np.pi / omega, rel=2e-3)
    assert 0.8 * omega * dt < osc["band"] < 1.1 * omega * dt  # symplectic Euler's band, no drift
    pl = o["plasticity"]  # Lr = L0 (1 + s) / (1 + ey), and release does not move it again
    assert pl["held"] == pytest.approx(1.2 / 1.05, rel=1e-6) and pl["rest"] == pl["held"]
    assert pl["plastic_springs"] == 1
    assert o["walls"]["box"] <= 64 * np.finfo(np.float32).eps * 0.5  # no tunnelling at 1e4 m/s
    assert o["walls"]["press"] <= 64 * np.finfo(np.float32).eps * 0.5
    sl = o["strain_limit"]
    assert sl["one_spring"] == pytest.approx(1.1, rel=1e-6)  # one Jacobi sweep is exact for one spring
    assert sl["sheet_before"] > 0.5
    # Jacobi sweeps (the GPU form) converge more slowly than the CPU's Gauss-Seidel (within 1e-6 there)
    assert sl["sheet_after"] <= 0.2 + 1e-4
    fr = o["fracture"]  # the pulled strip cracks perpendicular to the pull
    assert fr["events"] >= 6 and fr["finite"]
    assert abs(fr["direction"][0]) < np.cos(np.radians(60.0))


def test_uncrackable_membrane_is_the_same_on_cpu_and_vulkan(vulkan):
    """fracture.toughness = inf on Vulkan (the per-substep element kernels without the crack test): no event, and
    the pulled strip where the CPU's serialized frame puts it, to float32 rounding."""
    el = vulkan[0]["elastic_membrane"]
    assert el["fractures"] == 0 and el["finite"]
    cpu = probe.elastic_membrane()
    np.testing.assert_allclose(np.array(el["positions"]), np.array(cpu["positions"]), rtol=0, atol=MEMBRANE_TOL)


def test_pieces_keep_their_own_translations_on_vulkan(vulkan):
    """Self-contact's translation per group of pieces in the GPU form (parallel loops, Jacobi response): a piece
    flying away is detected once and keeps its speed; two pieces flying at each other start in two groups, never
    cross or intersect, and end a thickness apart (tests/test_contact.py's oracles, on Vulkan)."""
    away, meet = vulkan[0]["pieces"]["away"], vulkan[0]["pieces"]["meet"]
    assert away["detections"] == 1
    assert away["speed_min"] == pytest.approx(5.0, rel=1e-5) and away["speed_max"] == pytest.approx(5.0, rel=1e-5)
    assert meet["apart_at_first"] and meet["crossed"] == 0 and meet["intersecting"] == 0
    assert meet["detections"] > 1 and meet["gap_min"] > 0.5 * 0.004


def test_atomics_in_divergent_loops_count_on_vulkan(vulkan):
    """Atomic adds inside loops whose trip counts differ between threads all count on the Vulkan backend as
    initialised (lavapipe loses about 4 % with 128-thread blocks; runtime.init narrows them when it does)."""
    assert vulkan[0]["atomics_in_loops"] is True
    assert vulkan[0]["block_dim"] in (None, *runtime.SAFE_BLOCK_DIMS)


def test_wide_blocks_only_where_atomics_in_branches_count_on_vulkan(vulkan):
    """Where the blocks were narrowed, the loops without atomics in inner loops (physics/loops.py wide_block) get
    128-thread blocks back only if atomic adds and minima made in branches count in them (checked again here, in
    128-thread blocks); where nothing was narrowed they keep Taichi's default."""
    o = vulkan[0]
    if o["block_dim"] is None:
        assert o["wide_block"] is None
    else:
        assert o["wide_block"] == (runtime.WIDE_BLOCK if o["atomics_in_branches"] else None)


def test_the_wide_block_loops_compute_what_the_cpu_does_on_vulkan(vulkan, cpu_scenes):
    """What self-contact's loops in wide blocks made at the rest detection with atomics in branches: every vertex's
    gap (float minima over its pairs' distances) to float32 rounding, and the pieces' boxes (float minima and maxima
    of positions) exactly, against the CPU's serial and parallel forms."""
    vk = vulkan[1]
    gaps = [k for k in vk if k.endswith("/rest/gap")]
    boxes = [k for k in vk if k.endswith("/rest/boxes")]
    assert len(gaps) >= 4 and boxes  # the contact scenes; glass_pane may crack
    for label, ref in zip(("serial forms", "parallel forms"), cpu_scenes, strict=True):
        for key in gaps:
            assert np.ptp(ref[key]) > 0, (label, key)  # minima taken, not only the fill value
            np.testing.assert_allclose(vk[key], ref[key], rtol=0, atol=POS_TOL, err_msg=f"{label}: {key}")
        for key in boxes:
            np.testing.assert_array_equal(vk[key], ref[key], err_msg=f"{label}: {key}")


def test_contact_detection_finds_the_same_pairs_on_vulkan(vulkan, cpu_scenes):
    """Self-contact's first detection at the rest pose finds exactly the CPU's candidate pairs (serial and parallel
    forms). Before runtime.init checked the backend, lavapipe found 2003 of can_crush_left's 2304 vertex-triangle
    pairs (the atomic slot counter inside the hash-cell loops lost adds) and the press ran into the can. The same
    for the active lists the response reads (taken by an atomic counter in a branch, in 128-thread blocks where
    runtime.init allows them)."""
    vk = vulkan[1]
    keys = [k for k in vk if k.split("/rest/")[-1] in ("vt_pairs", "ee_pairs", "vt_active", "ee_active")]
    assert len(keys) >= 8  # the contact scenes (both cans at least)
    for label, ref in zip(("serial forms", "parallel forms"), cpu_scenes, strict=True):
        assert all(len(ref[f"{s}/rest/vt_pairs"]) > 1000 for s in ("can_crush", "can_crush_left")), label
        assert all(len(ref[f"{s}/rest/{k}_active"]) > 100 for s in ("can_crush", "can_crush_left")
                   for k in ("vt", "ee")), label
        for key in keys:
            np.testing.assert_array_equal(vk[key], ref[key], err_msg=f"{label}: {key}")


def test_jacobi_strain_limit_is_the_same_on_cpu_and_vulkan(vulkan):
    """The GPU's Jacobi form computes the same numbers on the CPU (to float32 rounding)."""
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(runtime, "serial_ok", lambda: False)
        cpu = probe.strain_limit()
    assert vulkan[0]["strain_limit"]["sheet_after"] == pytest.approx(cpu["sheet_after"], abs=1e-6)


def _on_force_axis(stem: str, x0: np.ndarray) -> np.ndarray:
    """Direct model: particles on the force axis through the centroid, where the bulge direction l / |l| is set
    by rounding (|l| ~ 1e-12 m), so any change in summation order turns it: excluded, and counted."""
    cfg = crushfx.load_config(ROOT / "configs" / f"{stem}.toml")
    d = np.asarray(cfg.direct.force, float)
    d /= np.linalg.norm(d)
    q = x0 - x0.mean(axis=0)
    lateral = q - np.outer(q @ d, d)
    return np.linalg.norm(lateral, axis=1) < 1e-6


def _hausdorff(a, b) -> float:
    """Largest distance (m) from a point of either set to the nearest point of the other."""
    def one_way(p, q):
        return max(float(np.sqrt(((p[k:k + 256, None] - q[None]) ** 2).sum(-1)).min(axis=1).max())
                   for k in range(0, len(p), 256))
    return max(one_way(a, b), one_way(b, a))


def test_every_scene_agrees_with_the_cpu(vulkan, cpu_scenes):
    vk = vulkan[1]
    stems = sorted(p.stem for p in (ROOT / "configs").glob("*.toml"))
    assert stems and all(f"{s}/early" in vk for s in stems)
    for label, ref in zip(("serial forms", "parallel forms"), cpu_scenes, strict=True):
        for key in (k for k in vk if k.count("/") == 1):
            stem = key.split("/")[0]
            a, b = vk[key], ref[key]
            scene = crushfx.load_config(ROOT / "configs" / f"{stem}.toml")
            if scene.contact.enabled:  # Gauss-Seidel against Jacobi contact: compare the shape (see CONTACT_TOL)
                shape_tol = CONTACT_TOL if label == "serial forms" else PARALLEL_CONTACT_TOL
                np.testing.assert_allclose(np.ptp(a, axis=0), np.ptp(b, axis=0), atol=shape_tol, err_msg=key)
                np.testing.assert_allclose(a.mean(axis=0), b.mean(axis=0), atol=shape_tol, err_msg=key)
                continue
            assert a.shape == b.shape, (label, key)
            if stem.startswith("direct"):
                keep = ~_on_force_axis(stem, ref[f"{stem}/rest"])
                assert keep.sum() >= len(keep) - 2, key  # at most the two poles
                a, b = a[keep], b[keep]
            if int(vk[f"{key}/fractures"]) or int(ref[f"{key}/fractures"]):
                assert int(vk[f"{key}/fractures"]) == int(ref[f"{key}/fractures"]), (label, key)
                np.testing.assert_allclose(vk[f"{key}/com"], ref[f"{key}/com"], atol=POS_TOL, err_msg=key)
                assert _hausdorff(a, b) <= POS_TOL, (label, key)
                continue
            tol = XPBD_TOL if not key.endswith("/early") and scene.solver.integrator == "xpbd" else POS_TOL
            np.testing.assert_allclose(a, b, rtol=0, atol=tol, err_msg=f"{label}: {key}")


def test_no_scene_leaves_a_particle_behind_a_wall(vulkan, cpu_scenes):
    """At every horizon, on Vulkan and in both CPU forms, no particle of any scene is behind a wall by more than the
    fastest wall's travel in one step (which the next step's raycast undoes). With xpbd at 88 substeps a frame the
    can's top cap was 9.3 mm through the press after 150 steps, in both CPU forms."""
    for label, out in (("vulkan", vulkan[1]), ("serial forms", cpu_scenes[0]), ("parallel forms", cpu_scenes[1])):
        keys = [k for k in out if k.endswith("/behind")]
        assert len(keys) >= 3 * 12, label  # three horizons of every scene
        for key in keys:
            travel = float(out[key.split("/")[0] + "/rest/travel"])
            assert float(out[key]) <= travel + 1e-6, (label, key, float(out[key]), travel)


def test_f64_refused_where_the_backend_lacks_it(make_sim, monkeypatch):
    """solver.precision = "f64" on a backend without 64-bit floats: one ConfigError naming the key."""
    monkeypatch.setattr(runtime, "f64_ok", lambda: False)
    with pytest.raises(crushfx.ConfigError, match="solver.precision"):
        make_sim({"solver": {"precision": "f64"}})


def test_cli_refuses_an_absent_backend():
    """--arch cuda on a machine without CUDA: one line naming --arch, exit 2."""
    res = subprocess.run([sys.executable, "main.py", "--headless", "--frames", "1", "--arch", "cuda"], cwd=ROOT,
                         capture_output=True, text=True, timeout=120)
    lines = [ln for ln in res.stderr.splitlines() if ln.strip() and not ln.startswith("[Taichi]")]
    assert res.returncode == 2 and len(lines) == 1, res.stderr[-2000:]  # Taichi's own CUDA warnings are kept quiet
    assert lines[0].startswith("error: --arch cuda"), lines


@pytest.mark.skipif(runtime.cfg_passes_env() is not None, reason="TI_CFG_OPTIMIZATION is set")
def test_cpu_init_compiles_without_the_cfg_passes(make_sim):
    """On the CPU, Taichi's control-flow-graph passes are off (runtime.CPU_CFG_OPTIMIZATION: the first frame of a
    contact or fracture scene compiles in 2.3-2.9x less CPU); the backend in use is the CPU and the setting is what
    ti.init got."""
    import taichi as ti

    make_sim()
    assert runtime.backend() in runtime.CPU_BACKENDS
    assert ti.lang.impl.current_cfg().cfg_optimization is runtime.CPU_CFG_OPTIMIZATION is False


def test_cfg_passes_variable_turns_the_passes_on():
    """TI_CFG_OPTIMIZATION=1 in the environment wins over CrushFX's CPU default (a fresh process: one init each)."""
    code = ("from crushfx import runtime; import taichi as ti; runtime.init('cpu'); "
            "print('cfg_optimization', ti.lang.impl.current_cfg().cfg_optimization)")
    done = subprocess.run([sys.executable, "-c", code], cwd=ROOT, env={**os.environ, "TI_CFG_OPTIMIZATION": "1"},
                          capture_output=True, text=True, timeout=120)
    assert done.returncode == 0 and "cfg_optimization True" in done.stdout, done.stderr[-2000:]
