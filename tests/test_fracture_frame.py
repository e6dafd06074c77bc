"""Fracture's fused frame (physics/fracture/frame.py, the CPU's serialized form) against the per-substep kernels that
GPU backends and large meshes run: the same cracks, the state to round-off, fewer launches, and the finiteness test
it returns with its steps."""

import re

import numpy as np
import pytest
from test_fracture import strip_cfg


def test_fused_frame_matches_the_per_substep_kernels(make_sim):
    """The CPU's fused fracture frame (element forces, integration and phases on the device until a crack
    candidate) follows the per-substep kernels through tearing, in fewer launches. It scatters each triangle's and
    each spring's force once where the per-substep kernels gather them per particle, and splits a triangle's
    stress (eqs. 12-14) only for nodes whose bound reaches the toughness: the same arithmetic summed in another
    order, so in float64 the two agree to round-off (1e-12 m) with the same cracks; in float32 they agree to 1e-6 m
    before the first crack (after it, a rounding-close tie between two candidates may pick another crack order)."""
    runs = []
    for fused in (True, False):
        sim = make_sim(strip_cfg(precision="f64"))
        assert sim.solver.fracture_frame is not None
        if not fused:
            sim.solver.fracture_frame = None  # the GPU / large-mesh path
        for _ in range(12):
            sim.step_frame()
        runs.append((sim.positions(), sim.velocities(), sim.stats()["fractures"], sim.solver.launches,
                     sim.mesh()[1]))
    (x1, v1, f1, l1, t1), (x2, v2, f2, l2, t2) = runs
    assert f1 == f2 and f1 > 0 and np.array_equal(t1, t2)  # the same cracks: the same triangles, node for node
    np.testing.assert_allclose(x1, x2, rtol=0, atol=1e-12)
    np.testing.assert_allclose(v1, v2, rtol=0, atol=1e-9)
    assert l1 < l2 / 2
    before = []
    for fused in (True, False):
        sim = make_sim(strip_cfg(toughness=1e6))  # float32, no crack
        if not fused:
            sim.solver.fracture_frame = None
        for _ in range(6):
            sim.step_frame()
        before.append(sim.positions())
    np.testing.assert_allclose(before[0], before[1], rtol=0, atol=1e-6)


def test_fused_frame_checks_the_state_it_leaves(make_sim):
    """The fused fracture frame returns the finiteness test with its steps (no extra launch): through a tear, the
    health the solver keeps for check_finite equals the separate kernel's on the state the step left, bit for bit;
    a step whose last remesh came after the kernel (new particles) keeps none and check_finite launches the kernel;
    and a NaN is caught and named as by the separate kernel."""
    import crushfx
    from crushfx.physics import diagnostics

    sim = make_sim(strip_cfg())
    model, state = sim.solver.model, sim.solver.state
    kept = fallback = 0
    for _ in range(12 * sim.cfg.solver.substeps):  # one step per call: a crack in it is remeshed after the kernel
        before = sim.stats()["fractures"]
        sim.solver.step(1)
        health = sim.solver._health
        if health is None:
            fallback += 1
            assert sim.stats()["fractures"] > before  # only a remesh drops the kernel's test
        else:
            kept += 1
            assert tuple(health) == tuple(diagnostics.health_check(model, state))
        sim.solver.check_finite()
    assert sim.stats()["fractures"] > 0 and fallback > 0 and kept > fallback
    v = state.particle_v.to_numpy()
    v[7, 1] = np.nan
    state.particle_v.from_numpy(v)
    launches = sim.solver.launches
    sim.solver.step(2)
    first = diagnostics.first_nonfinite(model, state)
    assert first >= 0 and sim.solver._health[0] == first and sim.solver.launches == launches + 1
    with pytest.raises(crushfx.UnstableError, match=re.escape(f"non-finite (particle {first})")):
        sim.solver.check_finite()


def test_fused_frame_with_self_contact_matches_the_per_substep_kernels(make_sim):
    """With self-contact, the fused fracture frame runs the contact phase inside (stopping for a detection as well
    as for a crack candidate): it follows the per-substep kernels through cracks and re-detections, in fewer
    launches (a 13 x 13 glass pane punched, in float64, the same cracks and triangles).

    The positions agree to round-off (2.5e-16 m) until a crack plane comes out differently in float32: the
    separation tensor (eq. 17) is a difference of nearly equal sums, so its round-off is far above float64's, and
    fem.sym_eig3 solves it in float32 (which is what snaps the punch's nearly degenerate tensors to one plane in
    both paths). Where one component rounds to the neighbouring float32 value, the plane turns by ~1e-7 rad and
    the cut moves by ~1e-9 m; the punch then carries that to about 2e-7 m and 1e-5 m/s in 14 frames. So: the same
    cracks node for node, and the state within 1e-6 m and 1e-4 m/s (a wrong force is millimetres off)."""
    import crushfx

    runs = []
    for fused in (True, False):
        sim = make_sim(crushfx.load_config("configs/glass_pane.toml",
                                           ["body.params={width = 0.2, depth = 0.2, nx = 13, nz = 13}",
                                            'solver.precision="f64"']))
        assert sim.solver.fracture_frame is not None and sim.solver.contact is not None
        if not fused:
            sim.solver.fracture_frame = None  # the GPU / large-mesh path
        for _ in range(14):
            sim.step_frame()
        runs.append((sim.positions(), sim.velocities(), sim.stats()["fractures"], sim.solver.launches,
                     sim.solver.contact.detections, sim.mesh()[1]))
    (x1, v1, f1, l1, d1, t1), (x2, v2, f2, l2, d2, t2) = runs
    assert f1 == f2 and f1 > 0 and d1 == d2 and d1 > 1 and np.array_equal(t1, t2)
    np.testing.assert_allclose(x1, x2, rtol=0, atol=1e-6)
    np.testing.assert_allclose(v1, v2, rtol=0, atol=1e-4)
    assert l1 < l2 / 10
