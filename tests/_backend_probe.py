"""Measure the physics oracles and every scene of configs/ on one Taichi backend, all in one process.

``python tests/_backend_probe.py ARCH OUT_DIR`` initialises Taichi on ARCH ("vulkan" in tests/test_backends.py,
which pays Vulkan's start-up and compiles once for every check), writes OUT_DIR/oracles.json (the measured
numbers; the test asserts on them) and OUT_DIR/scenes.npz (positions of every scene at each horizon).
tests/test_backends.py calls the same functions in its own CPU process for the reference.
Everything here is float32: the precision a GPU runs."""

import json
import math
import sys
from pathlib import Path

import numpy as np
from test_physics import oscillation, stretch, two_body

import crushfx
from crushfx import runtime
from crushfx.physics.solver import press_speed

ROOT = Path(__file__).resolve().parent.parent
# steps after which every scene's positions are kept: 5 (before any crack, yield or strain-limit sweep moves
# anything; the resting bodies already touch the floor), then 1 and 3 frames (contact, plasticity, the strain
# limit and cracks at work, in the scenes that have them by then)
EARLY_STEPS = 5
FRAMES = (1, 3)


def _two_body(k=100.0, c=0.0, dt=1e-4, **extra):
    return two_body(lambda cfg, **arrays: crushfx.Simulation.from_mesh(config=cfg, **arrays), k=k, c=c, dt=dt,
                    precision="f32", **extra)


def oscillator() -> dict:
    """Two 1 kg particles on k = 100 N/m stretched by 0.1 m: period from zero crossings, energy band / E0."""
    k, dt = 100.0, 1e-4
    with _two_body(k=k, dt=dt) as sim:
        period, energy = oscillation(sim, k, dt)
        backend = sim.stats()["backend"]
    return {"period": period, "band": float(np.ptp(energy) / (0.5 * k * 0.1**2)), "backend": backend}


def plasticity(s=0.2, yield_strain=0.05) -> dict:
    """A spring stretched by s past yield, held 5 steps, released 2000: its rest length and final length."""
    with _two_body(c=10.0, plasticity={"enabled": True, "yield_strain": yield_strain, "hardening": 0.0}) as sim:
        stretch(sim, 1.0 + s)
        sim.pin([0, 1])
        sim.step(5)
        held = float(sim.rest_lengths()[0])
        sim.unpin([0, 1])
        sim.step(2000)
        return {"held": held, "rest": float(sim.rest_lengths()[0]), "plastic_springs": sim.stats()["plastic_springs"]}


def walls() -> dict:
    """Largest excursion (m) past a box at 1e4 m/s, dt 1e-2, and past a plane and a moving press at 1e4 m/s."""
    rng = np.random.default_rng(0)
    x = rng.uniform(-0.2, 0.2, (64, 3))
    edges = np.stack([np.arange(0, 64, 2), np.arange(1, 64, 2)], axis=1)
    v = rng.normal(size=(64, 3))
    v = 1e4 * v / np.linalg.norm(v, axis=1, keepdims=True)
    out = {}
    for name, wall, dt in (("box", [{"type": "box", "min": [-0.5] * 3, "max": [0.5] * 3}], 1e-2),
                           ("press", [{"type": "plane", "point": [0, -0.5, 0], "normal": [0, 1, 0]},
                                      {"type": "press", "point": [0, 0.5, 0], "normal": [0, -1, 0],
                                       "velocity": [0, -50.0, 0], "travel": 0.9}], 1e-3)):
        cfg = {"gravity": [0, 0, 0], "walls": wall, "solver": {"dt": dt},
               "springs": {"stiffness": 10.0, "damping": 0.0, "strain_iterations": 0}}
        worst = 0.0
        with crushfx.Simulation.from_mesh(config=cfg, vertices=x, edges=edges) as sim:
            sim.set_velocities(v)
            for _ in range(20):
                sim.step(1)
                p = sim.positions()
                if name == "box":
                    worst = max(worst, float(np.abs(p).max() - 0.5))
                else:
                    top = 0.5 - min(50.0 * sim.time, 0.9)
                    worst = max(worst, float(-0.5 - p[:, 1].min()), float(p[:, 1].max() - top))
        out[name] = worst
    return out


def strain_limit() -> dict:
    """One spring stretched to 3 m with max_strain 0.1 and one sweep (exact: 1.1 m); an 8x8 sheet stretched to
    1.6x with max_strain 0.2 and 60 sweeps: its largest strain after one step."""
    with _two_body(k=0.0, springs={"max_strain": 0.1, "strain_iterations": 1}) as sim:
        stretch(sim, 3.0)
        sim.step(1)
        x = sim.positions()
        one = float(np.linalg.norm(x[1] - x[0]))
    cfg = {"gravity": [0, 0, 0], "body": {"mesh": "sheet", "params": {"nx": 8, "nz": 8}},
           "springs": {"stiffness": 0.0, "damping": 0.0, "bending_rings": 2, "max_strain": 0.2,
                       "strain_iterations": 60},
           "solver": {"dt": 1e-3}}  # no spring force at all: only the sweeps move it (and no explicit dt limit)
    with crushfx.Simulation(cfg) as sim:
        sim.set_positions(sim.positions() * [1.6, 1.0, 1.0])
        before = sim.stats()["max_strain"]
        sim.step(1)
        return {"one_spring": one, "sheet_before": before, "sheet_after": sim.stats()["max_strain"]}


def fracture() -> dict:
    """The pulled strip of tests/test_fracture.py (20 x 10 cm, ends at -+0.3 m/s): events, and the principal
    direction (3,) of the separated edges in rest coordinates."""
    from test_fracture import crack_direction, strip_cfg

    with crushfx.Simulation(strip_cfg()) as sim:
        for _ in range(120):
            sim.step_frame()
            if sim.stats()["fractures"] >= 6:
                break
        return {"events": sim.stats()["fractures"], "direction": crack_direction(sim).tolist(),
                "finite": sim.stats()["finite"]}


def elastic_membrane(frames: int = 10) -> dict:
    """The same strip with fracture.toughness = inf (the crack test compiled out): its fractures, whether it stayed
    finite, and its positions (N, 3) m after ``frames`` frames."""
    from test_fracture import strip_cfg

    with crushfx.Simulation(strip_cfg(toughness=math.inf)) as sim:
        for _ in range(frames):
            sim.step_frame()
        return {"fractures": sim.stats()["fractures"], "finite": sim.stats()["finite"],
                "positions": sim.positions().tolist()}


def pieces() -> dict:
    """tests/test_contact.py's two pieces (self-contact's translation per group of pieces): a sheet flying away from
    a pinned one at 5 m/s (its detections and speed after 40 steps), and two sheets flying at each other at 2 x 8
    m/s (apart in two groups at first; per step whether they crossed or intersected; their gap at the end)."""
    from test_contact import contact_cfg, two_layers

    from crushfx.geometry import sheet
    from crushfx.geometry.audit import count_intersecting_pairs

    v, t = sheet(0.1, 0.1, 6, 6)
    n = len(v)
    verts, tris = two_layers(v, v + [0.0, 0.02, 0.0], t)
    cfg = contact_cfg(gravity=[0.0, 0.0, 0.0], springs={"stiffness": 50.0})
    with crushfx.Simulation.from_mesh(config=cfg, vertices=verts, triangles=tris) as sim:
        sim.pin(np.arange(n))
        vel = np.zeros((len(verts), 3))
        vel[n:, 1] = 5.0
        sim.set_velocities(vel)
        sim.step(40)
        away = {"detections": sim.solver.contact.detections, "speed_min": float(sim.velocities()[n:, 1].min()),
                "speed_max": float(sim.velocities()[n:, 1].max())}
    verts, tris = two_layers(v, v + [0.0, 0.03, 0.0], t)
    with crushfx.Simulation.from_mesh(config=contact_cfg(gravity=[0.0, 0.0, 0.0], contact={"thickness": 0.004},
                                                         springs={"stiffness": 50.0}),
                                      vertices=verts, triangles=tris) as sim:
        vel = np.zeros((len(verts), 3))
        vel[:n, 1], vel[n:, 1] = 8.0, -8.0
        sim.set_velocities(vel)
        c = sim.solver.contact
        sim.step(2)
        apart = int(c.slot_group[0]) != int(c.slot_group[1]) and c.detections == 1
        crossed = intersecting = 0
        for _ in range(40):
            sim.step(1)
            x = sim.positions()
            crossed += int(not np.all(x[n:, 1] > x[:n, 1]))
            intersecting += count_intersecting_pairs(x, tris)
        meet = {"apart_at_first": bool(apart), "crossed": crossed, "intersecting": intersecting,
                "detections": c.detections, "gap_min": float((x[n:, 1] - x[:n, 1]).min())}
    return {"away": away, "meet": meet}


def oracles() -> dict:
    return {"oscillator": oscillator(), "plasticity": plasticity(), "walls": walls(),
            "strain_limit": strain_limit(), "fracture": fracture(), "elastic_membrane": elastic_membrane(),
            "atomics_in_loops": runtime._atomics_in_loops_ok(), "block_dim": runtime.gpu_block_dim(),
            "atomics_in_branches": runtime._atomics_in_branches_ok(runtime.WIDE_BLOCK),
            "wide_block": runtime.gpu_wide_block(),
            "pieces": pieces()}


def _sorted_rows(pairs: np.ndarray) -> np.ndarray:
    return pairs[np.lexsort(pairs.T[::-1])] if len(pairs) else pairs.reshape(0, 2)


def _behind_walls(sim) -> float:
    """How far (m) the particle deepest behind one of the scene's walls is behind it (0 without walls)."""
    walls = getattr(getattr(sim, "solver", None), "walls", None)
    return walls.depth_behind(sim.positions(), sim.time) if walls is not None else 0.0


def scenes() -> dict:
    """{"<scene>/<horizon>": positions (N, 3) m, ".../com": centre of mass (3,) m, ".../fractures": count,
    ".../behind": the deepest a particle is behind a wall (m)} for every config, horizon "early" (EARLY_STEPS
    steps), "1" and "3" (frames); "<scene>/rest/travel": how far its fastest wall moves in a step (m)."""
    out = {}
    for path in sorted((ROOT / "configs").glob("*.toml")):
        cfg = crushfx.load_config(path, ["solver.precision=\"f32\""])
        from crushfx.direct import DirectSimulation

        cls = DirectSimulation if cfg.model.value == "direct" else crushfx.Simulation
        with cls(cfg) as sim:
            out[f"{path.stem}/rest"] = sim.positions()
            out[f"{path.stem}/rest/com"] = sim.center_of_mass()
            out[f"{path.stem}/rest/fractures"] = np.array(0)
            out[f"{path.stem}/rest/travel"] = np.array(press_speed(cfg) * sim.dt)
            contact = getattr(getattr(sim, "solver", None), "contact", None)
            if contact is not None:  # the first detection (what the first step would do), its pairs sorted
                contact.detect()
                out[f"{path.stem}/rest/vt_pairs"] = _sorted_rows(contact.vt_pairs.to_numpy()[:contact.n_vt[None]])
                out[f"{path.stem}/rest/ee_pairs"] = _sorted_rows(contact.ee_pairs.to_numpy()[:contact.n_ee[None]])
                # what the loops in wide blocks (physics/loops.py) made with atomics in branches: the pairs the
                # response reads until the gaps are measured again (an atomic counter), as corner ids; each vertex's
                # gap (float minima); the pieces' boxes (float minima and maxima, scenes that may crack)
                for kind in ("vt", "ee"):
                    active = getattr(contact, f"{kind}_active").to_numpy()
                    out[f"{path.stem}/rest/{kind}_active"] = _sorted_rows(
                        active[:getattr(contact, f"n_{kind}_active")[None]])
                out[f"{path.stem}/rest/gap"] = contact.gap.to_numpy()[:contact.n_live[None]]
                if contact.grouped:
                    out[f"{path.stem}/rest/boxes"] = np.stack([contact.slot_lo.to_numpy(), contact.slot_hi.to_numpy()])
            done = 0
            for name, steps in (("early", EARLY_STEPS), *((f"{f}", f * cfg.solver.substeps) for f in FRAMES)):
                steps = max(steps, done)  # a scene of fewer than EARLY_STEPS substeps: its frame 1 is at done
                sim.step(steps - done)
                done = steps
                out[f"{path.stem}/{name}"] = sim.positions()
                out[f"{path.stem}/{name}/com"] = sim.center_of_mass()
                out[f"{path.stem}/{name}/fractures"] = np.array(sim.stats()["fractures"])
                out[f"{path.stem}/{name}/behind"] = np.array(_behind_walls(sim))
    return out


def main(arch: str, out_dir: str) -> None:
    crushfx.init(arch)
    out = Path(out_dir)
    (out / "oracles.json").write_text(json.dumps(oracles()))
    np.savez(out / "scenes.npz", **scenes())


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2])
