"""Issue 7: long runs and big meshes. The soak test is marked ``soak`` (``pytest -m soak``); it runs 100 000 steps
of the can scene at a reduced mesh resolution. The big-mesh test builds and steps a 10^6-triangle sphere."""

import resource

import numpy as np
import pytest

import crushfx
from crushfx.physics.fields import FieldGroup


def peak_rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # Linux: KiB


@pytest.mark.soak
def test_can_soak_100k_steps(make_sim):
    """100 000 steps of the crushed can (a coarser can so CI stays near a minute): finite throughout, energy
    bounded by the work the press can do, peak RSS flat over the second half, no field tree allocated while
    stepping."""
    cfg = crushfx.load_config("configs/can_crush.toml", ["body.params={n_around = 16, n_height = 12}"])
    sim = make_sim(cfg)
    frame = cfg.solver.substeps
    chunks = 100_000 // frame
    # bound: initial energy plus the press's work; the press moves 2 x 8 cm at most against forces the springs
    # can exert before the strain limit (stiffness * max_strain * L per spring, summed over all springs): generous
    # but finite, a blow-up exceeds it by orders of magnitude
    rest = sim.rest_lengths()
    bound = 1.0 + 2 * 0.08 * float(np.sum(cfg.springs.stiffness * cfg.springs.max_strain * rest))
    allocations = FieldGroup.allocations
    worst = 0.0
    rss_half = None
    for c in range(chunks):
        sim.step(frame)  # raises UnstableError on NaN / divergence
        s = sim.stats()
        worst = max(worst, s["kinetic_energy"] + s["elastic_energy"])
        if c == chunks // 2:
            rss_half = peak_rss_mb()
    assert sim.stats()["steps"] == chunks * frame >= 99_960
    assert sim.stats()["finite"] and worst < bound, (worst, bound)
    assert FieldGroup.allocations == allocations  # stepping never allocates
    assert peak_rss_mb() - rss_half < 5.0  # MB: flat


def test_million_triangle_sphere_builds_and_steps(make_sim):
    """A 998 000-triangle uv sphere: welded, ring-2 springs built, 3 steps finite; the field bytes per particle and
    per spring are those of the field layout (physics/model.py: 17 reals + 8 bytes; 4 reals + 24 bytes, and 4 reals
    more for the force gather's copies of rest length and stiffness in adjacency order, without plasticity)."""
    sim = make_sim({"body": {"mesh": "sphere", "params": {"radius": 0.1, "n_lon": 1000, "n_lat": 500}},
                    "walls": [{"type": "plane", "point": [0, -0.2, 0]}], "solver": {"dt": "auto"}})
    s = sim.stats()
    assert s["triangles"] == 998_000 and s["particles"] == 499_002 and s["springs"] > 5_000_000
    sim.step(3)
    assert sim.stats()["finite"] and np.all(np.isfinite(sim.positions()))
    # approx: adj_start has N + 1 entries, 4 bytes more than N x its share
    assert sim.solver.model.static_rest  # no plasticity, no fracture: the adjacency-ordered copies exist
    assert s["bytes_per_particle"] == pytest.approx(17 * 4 + 8, abs=1e-4) and s["bytes_per_spring"] == 8 * 4 + 24
    assert s["field_bytes"] >= s["bytes_per_particle"] * s["particles"] + s["bytes_per_spring"] * s["springs"]
