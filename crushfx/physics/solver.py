"""The solver: one step is a short script of named phases, each doing nothing when the scene has none of it.

    external + internal forces -> integrate -> strain limit -> plasticity -> wall raycasts

A phase the scene does not enable allocates no fields and launches no kernel (DESIGN.md "One step").
"""


import math
import warnings

import numpy as np
import taichi as ti

from crushfx import memory, runtime
from crushfx.builder import BodyArrays, initial_motion
from crushfx.config import MAX_SUBSTEPS, Config, Integrator
from crushfx.errors import ConfigError, UnstableError
from crushfx.physics import diagnostics, fracture
from crushfx.physics.constraints import Plasticity, StrainLimit
from crushfx.physics.contact.self_contact import SelfContact
from crushfx.physics.contact.walls import WallSet
from crushfx.physics.fields import Uploads
from crushfx.physics.forces import ExternalForces
from crushfx.physics.fracture.frame import FractureFrame
from crushfx.physics.fracture.xpbd_frame import XPBDFracture
from crushfx.physics.integrators import bending, frame, xpbd
from crushfx.physics.integrators.explicit import SymplecticEuler, Verlet
from crushfx.physics.integrators.implicit import ImplicitEuler
from crushfx.physics.model import Model, State

INTEGRATORS = {Integrator.SYMPLECTIC_EULER: SymplecticEuler, Integrator.VERLET: Verlet,
               Integrator.IMPLICIT_EULER: ImplicitEuler}
# dt = "auto" for implicit Euler is accuracy-limited, not stability-limited: safety * IMPLICIT_DT_FACTOR times the
# explicit stable dt (the stiffest spring mode then has omega dt ~ 10 safety and is damped away, as it is invisible
# anyway, while CG iterations grow ~ omega dt), and never above IMPLICIT_DT_MAX (gravity and contact motion).
IMPLICIT_DT_FACTOR = 10.0
IMPLICIT_DT_MAX = 2e-3  # s
# dt = "auto" for xpbd: a rendered frame of 1 / render.fps s is cut into n substeps, n = the larger of
# solver.substeps and the count that keeps the scene's fastest expected motion (xpbd_speed) under XPBD_TRAVEL of
# the XPBD_EDGE_PERCENTILE-th percentile edge per substep (so a few tiny polar or cap edges do not set the pace).
# The raycast stops tunnelling at any speed; this keeps an impact from moving one particle past its neighbours
# within a substep. Stiff bodies need more than that (bouncy: at 28 substeps its 3.5 m/s, k = 3000 N/m ball
# bouncing with restitution 0.9 tangled its 3.8 mm polar edges; at 60 it stays within 0.15 strain): their scenes
# set solver.substeps.
WALL_START_SLACK = 1e-6  # m: a body starting deeper than this behind a wall is warned of (walls push it out)
XPBD_TRAVEL = 0.5
XPBD_EDGE_PERCENTILE = 10


def press_speed(cfg: Config) -> float:
    """The fastest press's speed (m/s), 0 without one (only presses move: config.py)."""
    return max((float(np.linalg.norm(w.velocity)) for w in cfg.walls), default=0.0)


def xpbd_speed(cfg: Config, arrays: BodyArrays) -> float:
    """The fastest motion (m/s) a scene is expected to make: its initial velocity, plus its fastest press or pin, plus
    a fall from rest over the body's size, sqrt(2 |g| size). WASD pushes are input and not foreseen."""
    x = arrays.positions
    size = float(np.linalg.norm(x.max(axis=0) - x.min(axis=0))) if len(x) else 0.0
    kinematic = max([press_speed(cfg)] + [float(np.linalg.norm(p.velocity)) for p in cfg.pins])
    fall = math.sqrt(2 * float(np.linalg.norm(cfg.gravity)) * size)
    return float(np.linalg.norm(cfg.body.velocity)) + kinematic + fall


def xpbd_edge(arrays: BodyArrays) -> float:
    """The XPBD_EDGE_PERCENTILE-th percentile of the edge (ring-1) springs' rest lengths (m), 0 without springs."""
    edges = arrays.rest_lengths[arrays.spring_ring <= 1] if arrays.n_springs else np.zeros(0)
    return float(np.percentile(edges, XPBD_EDGE_PERCENTILE)) if len(edges) else 0.0


def xpbd_substeps(cfg: Config, arrays: BodyArrays, contact_gap: float | None = None) -> int:
    """Substeps per rendered frame that dt = "auto" takes for xpbd (see XPBD_TRAVEL): dt = 1 / (fps n). With
    self-contact, also enough that no wall moves more than CONTACT_WALL_TRAVEL of ``contact_gap`` (m; SelfContact
    .rest_gap) in a substep: a vertex moves at most GAMMA = 0.4 of its gap per substep, so a press faster than that
    leaves the vertices it pushes behind it, farther every substep.
    With fracture, also enough for XPBD_MEMBRANE_CFL (and a step is cut finer while a crack may grow:
    xpbd_crack_dt, physics/fracture/xpbd_frame.py)."""
    edge = xpbd_edge(arrays)
    if edge <= 0:
        return cfg.solver.substeps
    speed = xpbd_speed(cfg, arrays)
    needs = {f"its fastest expected motion, {speed:.3g} m/s (body.velocity, presses, pins and a fall under gravity), "
             f"under {XPBD_TRAVEL} of a {edge:.3g} m edge a substep": speed / (cfg.render.fps * XPBD_TRAVEL * edge)}
    if contact_gap:
        needs[f"its press under {CONTACT_WALL_TRAVEL} of the {contact_gap:.3g} m contact gap a substep"] = \
            press_speed(cfg) / (cfg.render.fps * CONTACT_WALL_TRAVEL * contact_gap)
    if cfg.fracture.enabled:
        needs[f"the membrane's wave under {XPBD_MEMBRANE_CFL} of an edge a substep"] = \
            membrane_wave_speed(cfg, arrays) / (cfg.render.fps * XPBD_MEMBRANE_CFL * edge)
    why, need = max(needs.items(), key=lambda item: math.inf if math.isnan(item[1]) else item[1])  # NaN: the worst
    if not need <= MAX_SUBSTEPS:  # also inf or NaN (a speed past float range)
        raise ConfigError(f'solver.dt = "auto": xpbd would cut a frame into {need:.3g} substeps (at most '
                          f"{MAX_SUBSTEPS}) to keep {why}; lower those speeds, or give solver.dt")
    return max(cfg.solver.substeps, math.ceil(need))


def xpbd_crack_dt(cfg: Config, arrays: BodyArrays) -> float:
    """The longest substep (s) xpbd's crack test may follow: XPBD_FRACTURE_CFL of the time the membrane's pressure
    wave takes to cross the percentile edge (inf without fracture or edges, or with fracture.toughness = inf: no
    crack to follow)."""
    edge = xpbd_edge(arrays)
    speed = membrane_wave_speed(cfg, arrays) if cfg.fracture.enabled and cfg.fracture.cracks else 0.0
    return XPBD_FRACTURE_CFL * edge / speed if edge > 0 and speed > 0 else math.inf


# With self-contact, a wall moves at most this fraction of SelfContact.rest_gap per substep. The contact bound lets a
# vertex move GAMMA = 0.4 of its gap per substep (after the walls had their say), so a press that moves more leaves
# the vertices it pushes behind it. The default can: at 0.4 of the thickness (88 substeps; 10 % of its vertices have
# gaps of 0.8 thickness at rest) its top cap went 11.6 mm through the press; at 0.4 of the gap (110) the pushed
# vertices lag transiently in the serialized form and 2.4 mm in the parallel (GPU) form, whose Jacobi response
# squeezes pairs a little more; at 0.3 (147) both stay within 0.05 mm of the press, less than one substep's travel.
CONTACT_WALL_TRAVEL = 0.3
# With fracture, a substep is at most this fraction of the time the membrane's fastest (pressure) wave takes to cross
# the percentile edge while a crack may grow (the crack refinement, physics/fracture/xpbd_frame.py): a crack runs at
# a good part of that speed, and the crack test runs once per substep, so a longer substep finds many over-toughness
# nodes at once, away from the tip, and the crack branches. Measured on
# sheet_tear (c = 60 m/s, 1 cm edges, 30 fps): 60 substeps (10x this bound) shattered the sheet, 300 (2/3) branched,
# 400 (1/2) tore cleanly but 40 % late, 600 (1/3) tore like the explicit reference (18 nodes at t = 0.03 s);
# more iterations per substep did not help (10 at 60 substeps: 52 nodes, branched).
XPBD_FRACTURE_CFL = 1.0 / 3.0
# With fracture, a step (unrefined) is at most the time the pressure wave takes to cross the percentile edge: the
# torn halves of sheet_tear then fold as the explicit reference's do (at 60 steps per frame, 3.3 crossings each,
# they crumpled twice as early; 120: in between; 200, this bound: the reference's shapes at 67, 133 and 267 ms).
XPBD_MEMBRANE_CFL = 1.0


def membrane_wave_speed(cfg: Config, arrays: BodyArrays) -> float:
    """sqrt((lambda + 2 mu) / rho) (m/s): the fracture membrane's pressure-wave speed, rho = body mass / rest area."""
    x, t = arrays.positions, arrays.triangles
    area = 0.5 * float(np.linalg.norm(np.cross(x[t[:, 1]] - x[t[:, 0]], x[t[:, 2]] - x[t[:, 0]]), axis=1).sum()) \
        if len(t) else 0.0
    rho = float(arrays.masses.sum()) / area if area > 0 else math.inf
    return math.sqrt(max(cfg.fracture.lam + 2 * cfg.fracture.mu, 0.0) / rho)


def stable_dt(arrays: BodyArrays, stiffness: np.ndarray, damping: float, extra=None) -> float:
    """Largest stable explicit dt (s) for the springs, from a Gershgorin bound per particle i:

        w_i^2 = sum_s k_s (1/m_i + 1/sqrt(m_i m_j)),   g_i = sum_s c (1/m_i + 1/sqrt(m_i m_j))

    and symplectic Euler on  x'' = -w^2 x - g x'  being stable for  w^2 dt^2 + 2 g dt < 4, i.e.
    dt < (sqrt(g^2 + 4 w^2) - g) / w^2  (2 / w without damping, 2 / g without stiffness). For one spring between
    two particles, w^2 = k (1/m_i + 1/m_j): the oscillator's own frequency. Pinned particles count as free
    (conservative). ``extra``: per-particle (w2 (N,), g (N,)) of other internal forces added to the springs' (the
    fracture elements, physics/fracture/phase.py element_stability). Returns inf when there is neither."""
    if arrays.n_springs == 0 and extra is None:
        return math.inf
    m = arrays.masses
    i, j = arrays.springs[:, 0], arrays.springs[:, 1]
    cross = 1.0 / np.sqrt(m[i] * m[j])
    n, at_i, at_j = len(m), 1.0 / m[i] + cross, 1.0 / m[j] + cross
    w2 = np.bincount(i, stiffness * at_i, n) + np.bincount(j, stiffness * at_j, n)
    g = np.bincount(i, damping * at_i, n) + np.bincount(j, damping * at_j, n)
    if extra is not None:
        w2, g = w2 + extra[0], g + extra[1]
    with np.errstate(divide="ignore", invalid="ignore"):
        damped = (np.sqrt(g * g + 4 * w2) - g) / np.where(w2 > 0, w2, 1.0)
        limit = np.where(w2 > 0, damped, np.where(g > 0, 2.0 / g, np.inf))
    return float(np.min(limit))


class Solver:
    """Owns the body's fields and the phases a scene enabled. ``step()`` advances one dt."""

    def __init__(self, cfg: Config, arrays: BodyArrays):
        """The body's initial motion (pins, pin velocities, velocity) comes from ``cfg`` (builder.initial_motion,
        which refuses an empty pin box before any field is allocated) and goes in with the state's first write.

        Every object's first writes are queued on one physics/fields.py Uploads and sent in one launch (one kernel
        compiled per build instead of one per object) at the end; with fracture, model, state and external forces
        are sent before the fracture phase, and the objects after it write at once."""
        self.cfg = cfg
        self.arrays = arrays
        if cfg.solver.precision == "f64" and not runtime.f64_ok():
            raise ConfigError(f"{cfg.source}: solver.precision: f64 is not supported by the {runtime.backend()} "
                              "backend on this device (no 64-bit floats); use \"f32\" or --arch cpu")
        self.real = ti.f64 if cfg.solver.precision == "f64" else ti.f32
        motion = initial_motion(cfg, arrays)
        cap = fracture.capacity(cfg, arrays) if cfg.fracture.enabled else None  # headroom only with fracture
        if cap is not None:  # refused before allocating when the headroom cannot fit this machine
            memory.check_capacity(cap, 8 if self.real == ti.f64 else 4, "fracture.max_new_particles/triangles")
        static_rest = not cfg.plasticity.enabled and not cfg.fracture.enabled  # nothing moves rest lengths
        uploads = Uploads()
        self.model = Model(arrays, self.real, cap, static_rest=static_rest, bending_yield_scale=(
            cfg.plasticity.bending_yield_scale if cfg.plasticity.enabled and arrays.n_springs else None),
            uploads=uploads)
        self.state = State(arrays, self.real, cap, motion, uploads)
        self.external = ExternalForces(self.real, cfg.gravity, uploads)
        if cfg.fracture.enabled:  # the fracture phase reads the body while it is built; after it, every object
            uploads.send()  # writes at once (a crack rewrites self-contact's and the hinges' fields: their writers
            uploads = None  # are then compiled at the build, not in the first cracking step)
        self.fracture = fracture.Fracture(cfg, arrays, self.model, self.state) if cfg.fracture.enabled else None
        self.damping = cfg.springs.damping
        sl = cfg.springs
        self.strain_limit = StrainLimit(self.model, self.state, sl.max_strain, sl.strain_iterations) \
            if sl.strain_iterations > 0 and arrays.n_springs else None
        pc = cfg.plasticity
        self.plasticity = Plasticity(self.model, self.state, pc.yield_strain, pc.hardening) \
            if pc.enabled and arrays.n_springs else None
        self.walls = WallSet(list(cfg.walls), self.real, uploads) if cfg.walls else None
        # Self-contact is the last phase of every step (its bound must see every other phase's motion), so with it
        # the solver runs step by step: the serialized frame and the fused integrator advance one step per call.
        self.contact = SelfContact(cfg.contact, arrays, self.model, self.state, serial=runtime.serial_ok(),
                                   walls=self.walls, uploads=uploads, cracks=cfg.fracture.enabled) \
            if cfg.contact.enabled and len(arrays.triangles) else None
        # Nothing moves positions between integrate and walls: the explicit drift runs the raycast itself (fused).
        # Any phase that does (strain limit, plasticity, fracture) must be listed here.
        fusable = self.strain_limit is None and self.plasticity is None and self.fracture is None
        self.frame_substeps = cfg.solver.substeps  # steps per rendered frame (xpbd with dt = "auto" chooses them)
        self.bending = None  # xpbd's dihedral hinges (physics/integrators/bending.py), when the scene has them
        self.xpbd_fracture = None  # xpbd's fracture frame (physics/fracture/xpbd_frame.py), with fracture on
        if cfg.solver.integrator is Integrator.XPBD:
            self._init_xpbd(cfg, arrays, uploads)
            return
        kind = INTEGRATORS[cfg.solver.integrator]
        self.fused_walls = fusable and kind.explicit and self.walls is not None
        self.integrator = kind(self.model, self.state, self.external, walls=self.walls if self.fused_walls else None,
                               extra_force=self.fracture.elements.particle_force if self.fracture else None,
                               cg_iterations=cfg.solver.cg_iterations, cg_tolerance=cfg.solver.cg_tolerance,
                               deterministic=cfg.solver.deterministic)
        self.fused = fusable and (self.walls is None or self.fused_walls)  # one advance(n) runs all of a step(n)
        self.launches = 0  # kernel launches by step(), for the bench's launches-per-step figure
        # Small explicit scenes: every phase of every substep in one serialized kernel (physics/integrators/frame.py).
        self.frame = frame.SerialFrame(self.integrator, self.strain_limit, self.plasticity, self.walls) \
            if kind.explicit and arrays.n_springs < frame.SERIAL_SPRINGS and self.fracture is None \
            and runtime.serial_ok() else None  # a GPU backend runs each substep's phases as parallel kernels
        # The same for small fracturing scenes on a CPU: substeps run on the device until a crack candidate appears
        # (physics/fracture/frame.py); elsewhere (GPU, large meshes) the per-substep kernels below.
        # With self-contact its phase runs inside the frame too (the frame stops for a detection as well).
        self.fracture_frame = FractureFrame(self.integrator, self.fracture.elements, self.strain_limit,
                                            self.plasticity, self.walls, self.contact) \
            if self.fracture is not None and kind.explicit and runtime.serial_ok() and self.fracture.elements.serial \
            and arrays.n_springs < frame.GATHER_SERIAL_SPRINGS else None
        self._init_common(cfg, arrays, uploads)
        if self.fracture_frame is not None:  # its kernel tests the state it leaves: check_finite's own kernel runs
            diagnostics.health_check(self.model, self.state)  # only after a remesh then, compiled here, not mid-run

    def _init_xpbd(self, cfg: Config, arrays: BodyArrays, uploads: Uploads | None) -> None:
        """XPBD runs every phase itself (strain limit, plasticity, walls, pick) in one advance(n); advance(1) is
        exactly one substep (x_prev its start), so a phase that must run between substeps can loop over it."""
        on_cpu = runtime.serial_ok()
        fr = self.fracture
        # with fracture: hinge slots for the remeshed triangles (an interior edge per 2 of 3 triangle edges)
        self.bending = bending.Bending(arrays.triangles, arrays.positions, cfg.springs.dihedral_stiffness,
                                       cfg.springs.dihedral_damping, self.real,
                                       capacity=3 * self.model.n_triangles // 2 + 1 if fr is not None else None,
                                       uploads=uploads) \
            if cfg.springs.dihedral_stiffness > 0 and len(arrays.triangles) else None
        serial = on_cpu and arrays.n_springs < xpbd.SERIAL_SPRINGS
        self.integrator = xpbd.XPBD(self.model, self.state, self.external, walls=self.walls,
                                    strain_limit=self.strain_limit, plasticity=self.plasticity,
                                    iterations=cfg.solver.iterations, serial=serial,
                                    springs=arrays.springs if fr is None else None,
                                    bending=self.bending if fr is None else None, uploads=uploads)
        self.fused_walls, self.fused, self.frame, self.fracture_frame = self.walls is not None, fr is None, None, None
        # With fracture, its own frame (physics/fracture/xpbd_frame.py) runs the substeps: springs, the membrane
        # constraints and hinges over lists it rebuilds after each remesh, and the crack test after each substep.
        self.xpbd_fracture = XPBDFracture(self.integrator, fr, self.bending, cfg.solver.iterations,
                                          serial=serial and fr.elements.serial) if fr is not None else None
        if self.xpbd_fracture is not None:
            self.xpbd_fracture.crack_dt = xpbd_crack_dt(cfg, arrays)
        self.fracture_frame = self.xpbd_fracture
        self.launches = 0
        if cfg.solver.dt == "auto":
            self.frame_substeps = xpbd_substeps(cfg, arrays)
        self._init_common(cfg, arrays, uploads)
        if cfg.solver.dt == "auto" and self.contact is not None and press_speed(cfg) > 0:
            # the gap needs a detection, which reads the fields the build has just written
            self.frame_substeps = xpbd_substeps(cfg, arrays, self.contact.rest_gap())
            self.dt = self._choose_dt(cfg.solver.dt)

    def _init_common(self, cfg: Config, arrays: BodyArrays, uploads: Uploads | None) -> None:
        if uploads is not None:
            uploads.send()  # the build's writes (accel = gravity among them: ExternalForces)
        self.stiffness = arrays.stiffness.copy()
        self.gravity = np.asarray(cfg.gravity, float)
        self.push = np.zeros(3)
        self.dt_stable = stable_dt(arrays, self.stiffness, self.damping, self._element_terms())
        self.dt = self._choose_dt(cfg.solver.dt)
        if self.integrator.explicit and self.dt > self.dt_stable:  # a fixed dt: said once, at the build
            warnings.warn(f"solver.dt = {self.dt:.3g} s is {self.dt / self.dt_stable:.3g}x the explicit stable dt of "
                          f"this scene ({self.dt_stable:.3g} s): expect it to ring or blow up; solver.dt = \"auto\" "
                          f"takes {cfg.solver.safety:g}x of it", stacklevel=2)
        if self.walls is not None and (depth := self.walls.depth_behind(arrays.positions, 0.0)) > WALL_START_SLACK:
            warnings.warn(f"the body starts {depth:.3g} m behind a wall (walls, body.position): the first steps put it "
                          "in front, with the kinetic energy that takes", stacklevel=2)
        self.time = 0.0
        self.n_steps = 0
        self._health = None  # (first non-finite particle or N, top speed) from the last step's frame kernel, or None
        self._body_size = None  # m, for check_finite's divergence test

    def destroy(self) -> None:
        """Free every field this solver allocated (Taichi keeps at most 512 field trees per process)."""
        for owner in (self.model, self.state, self.external, self.walls, self.integrator, self.fracture,
                      self.strain_limit, self.contact, self.fracture_frame, self.bending,
                      getattr(self.xpbd_fracture, "membrane", None)):
            if getattr(owner, "fields", None) is not None:
                owner.fields.destroy()

    # -- parameters ---------------------------------------------------------------------------------
    def _choose_dt(self, dt) -> float:
        if dt == "auto":
            if self.cfg.solver.integrator is Integrator.XPBD:  # unconditionally stable: the frame's substeps
                return 1.0 / (self.cfg.render.fps * self.frame_substeps)
            if not math.isfinite(self.dt_stable):
                return 1e-3
            if not self.integrator.explicit:
                return min(self.cfg.solver.safety * IMPLICIT_DT_FACTOR * self.dt_stable, IMPLICIT_DT_MAX)
            return self.cfg.solver.safety * self.dt_stable
        return float(dt)

    def _element_terms(self):
        if self.fracture is None:
            return None
        return fracture.element_stability(self.arrays, self.cfg, self.fracture.topo.tri_uv)

    def _update_accel(self) -> None:
        self.external.accel[None] = (self.gravity + self.push).tolist()

    def set_push(self, accel) -> None:
        """Uniform push acceleration (3,) m/s^2 on the whole body, added to gravity (what WASD does)."""
        self.push = np.asarray(accel, float).reshape(3)
        self._update_accel()

    def set_gravity(self, gravity) -> None:
        self.gravity = np.asarray(gravity, float).reshape(3)
        self._update_accel()

    def set_stiffness(self, stiffness: np.ndarray) -> None:
        """New per-spring stiffness (S,) N/m; re-derives the stable dt and, with dt = "auto", dt itself."""
        self.stiffness = np.asarray(stiffness, float)
        self.model.set_stiffness(self.stiffness)
        self._refresh_dt()

    def set_masses(self, masses: np.ndarray) -> None:
        """New per-particle masses (N,) kg (all > 0); re-derives the stable dt and, with dt = "auto", dt itself."""
        m = np.asarray(masses, float).reshape(-1)
        if m.shape != (self.arrays.n_particles,) or not np.all(np.isfinite(m) & (m > 0)):
            raise ValueError(f"masses: expected ({self.arrays.n_particles},) positive finite values")
        self.arrays.masses = m
        self.model.set_masses(m)
        self._refresh_dt()

    def set_damping(self, damping: float) -> None:
        self.damping = float(damping)
        self._refresh_dt()

    def _refresh_dt(self) -> None:
        self.dt_stable = stable_dt(self.arrays, self.stiffness, self.damping, self._element_terms())
        if self.cfg.solver.dt == "auto":
            self.dt = self._choose_dt("auto")

    def set_pick(self, index: int, target, stiffness: float = 0.0, damping: float = 0.0) -> None:
        """Pull particle ``index`` toward ``target`` (3,) m with a spring of ``stiffness`` N/m; index -1 releases."""
        self.external.pick_index[None] = int(index)
        self.external.pick_target[None] = list(map(float, target))
        self.external.pick_stiffness[None] = float(stiffness)
        self.external.pick_damping[None] = float(damping)

    # -- the step -----------------------------------------------------------------------------------
    def step(self, n: int = 1) -> None:
        """n solver steps of ``self.dt``; checks for non-finite state once at the end."""
        dt = self.dt
        self._health = None
        if (self.frame is not None or self.fused) and self.contact is None:
            runner = self.frame if self.frame is not None else self.integrator
            self.launches += runner.advance(n, dt, self.damping, self.time, self.n_steps == 0)
            if runner is self.frame:  # the frame kernel checked the state it left: check_finite needs no launch
                self._health = runner.health
            t = self.time
            for _ in range(n):  # summed step by step, as every other path does
                t += dt
            self.time = t
            self.n_steps += n
            return
        if self.frame is not None or self.fused:  # with self-contact: one whole step per call, then the contact
            runner = self.frame if self.frame is not None else self.integrator
            if getattr(runner, "serial", False) and hasattr(runner, "advance_contact"):
                self._step_contact_frame(runner, n)  # all of them in one kernel, stopping for a detection
                return
            for _ in range(n):
                self.contact.begin_step()
                self.launches += runner.advance(1, dt, self.damping, self.time, self.n_steps == 0)
                self.time += dt
                self.launches += self._contact(dt)
                self.n_steps += 1
            return
        if self.fracture_frame is not None:
            self._step_fracture_frame(n)
            return
        for _ in range(n):
            if self.contact is not None:
                self.contact.begin_step()
            if self.fracture is not None:
                self.fracture.forces()  # element forces (the integrator adds them) and crack candidates
            self.launches += self.integrator.advance(1, dt, self.damping, self.time, self.n_steps == 0)
            self.time += dt
            if self.strain_limit is not None:
                self.strain_limit.apply(dt)
            if self.plasticity is not None:
                self.plasticity.apply()
            if self.walls is not None:
                self.walls.apply(self.model, self.state, self.time, dt)
            if self.contact is not None:
                self.launches += self._contact(dt)
            if self.fracture is not None:
                self._remesh(1)
                dt = self.dt
            self.launches += self.strain_limit.launches if self.strain_limit is not None else 0
            self.launches += (self.plasticity is not None) + (self.walls is not None)
            self.n_steps += 1

    def _step_contact_frame(self, runner, n: int) -> None:
        """n steps through a serialized frame with the contact phase inlined after each: one launch per run of steps
        between detections, the same arithmetic as one advance(1) and contact.apply per step."""
        dt, done = self.dt, 0
        while done < n:
            self.contact.begin_step()
            k = runner.advance_contact(self.contact, n - done, dt, self.damping, self.time, self.n_steps == 0)
            for _ in range(k):
                self.time += dt
            self.n_steps += k
            done += k
            self.launches += 1
            if self.contact.redetect[None]:
                self.contact.detect()
                self.launches += 1

    def _contact(self, dt: float) -> int:
        return self.contact.apply(dt, self.time)

    def _step_fracture_frame(self, n: int) -> None:
        """n steps through the fused fracture frame: one launch per run of steps without a crack candidate."""
        done, changed = 0, False
        inline = getattr(self.fracture_frame, "has_contact", False)  # the explicit frame runs the contact phase
        while done < n:
            dt = self.dt
            if self.contact is not None:
                self.contact.begin_step()
            k = self.fracture_frame.advance(1 if self.contact is not None and not inline else n - done, dt,
                                            self.damping, self.time, self.n_steps == 0, self.cfg.fracture,
                                            self.cfg.plasticity)
            self.launches += 1
            # xpbd's crack refinement: a call may stop inside a refined step (k = 0) and the next go on with it; the
            # contact phase then follows the last substep the call ran (x_prev and v are that substep's: its h is
            # dt / sub_n; the pushes and clamps add dx / h to v, the walls' friction takes back h delta v_t)
            subs, h, end = k, dt, 0.0
            if self.fracture_frame is self.xpbd_fracture:
                xf = self.xpbd_fracture
                subs, ns, left = int(xf.subs_done[None]), int(xf.sub_n[None]), int(xf.sub_left[None])
                h = dt / ns
                end = (ns - left) * (dt / ns) if k == 0 else 0.0
            for _ in range(k):
                self.time += dt
            if self.contact is not None:
                if not inline:
                    self.launches += self.contact.apply(h, self.time + end)
                elif self.contact.redetect[None]:  # the frame stopped for a detection
                    self.contact.detect()
                    self.launches += 1
            self.n_steps += k
            done += k
            changed = self._remesh(subs, self.fracture_frame.candidates)
        # the explicit frame's kernel checked the state it left; a remesh after it adds particles: check those too
        self._health = None if changed else self.fracture_frame.health

    def _remesh(self, steps: int, candidates: int | None = None) -> bool:
        """Crack this step's candidates (``steps`` solver steps since the last call; ``candidates``: their count when
        the caller has it, else read from the device); after a topology change (returns True), re-derive the stable
        dt, and refuse a fixed dt that the new mesh makes unstable (UnstableError, naming the event), rather than
        let it blow up later."""
        if not self.fracture.remesh(steps, candidates):
            return False
        before = self.dt_stable
        if self.xpbd_fracture is not None:  # the hinges of the new triangles, then every constraint list recoloured
            if self.bending is not None:
                topo = self.fracture.topo
                self.bending.rebuild(self.arrays.triangles, topo.rest_x, topo.parent)
            self.xpbd_fracture.rebuild()
        if self.contact is not None:
            self.contact.rebuild(self.arrays)  # new edges and neighbours; the next step detects again
        self.stiffness = self.arrays.stiffness.copy()  # springs were cut and redistributed
        self._refresh_dt()
        if self.cfg.solver.dt != "auto" and self.integrator.explicit and before >= self.dt > self.dt_stable:
            raise UnstableError(
                f"fracture remeshing at t = {self.time:.6g} s (step {self.n_steps}, {self.fracture.fractures} "
                f"fractures so far) made the fixed dt = {self.dt:.3g} s unstable (the explicit stable dt was "
                f"{before:.3g} s): {self._dt_advice('the explicit stable dt is now')}")
        return True

    # A particle that moves this many body sizes in one step is not being simulated, whatever walls keep it finite.
    DIVERGED_STEPS_PER_SIZE = 1000.0

    def check_finite(self) -> None:
        """Raise :class:`UnstableError` if any position or velocity is NaN/Inf, or a particle moves more than
        DIVERGED_STEPS_PER_SIZE body sizes in one step (an explicit blow-up that walls keep finite), naming the
        time, the step, the particle, the most strained spring and a stable dt. Right after a step(n) that ran the
        serialized frame, from the test that kernel ran on the state it left (no launch); else one kernel."""
        health, self._health = self._health, None
        bad, speed = health if health is not None else diagnostics.health_check(self.model, self.state)
        what = f"non-finite (particle {bad})"
        if bad == self.model.n_particles:
            if self._body_size is None:
                x = self.arrays.positions
                self._body_size = float(np.linalg.norm(x.max(axis=0) - x.min(axis=0))) or 1.0
            if speed * self.dt <= self.DIVERGED_STEPS_PER_SIZE * self._body_size:
                return
            fastest = int(np.argmax(np.linalg.norm(self.state.particle_v.to_numpy()[: self.model.n_particles], axis=1)))
            what = (f"divergent (particle {fastest} moves {speed * self.dt:.3g} m per step, the body is "
                    f"{self._body_size:.3g} m)")
        raise UnstableError(  # the state is checked after each step() call and frame, not each step within one
            f"simulation became {what} at t = {self.time:.6g} s (step {self.n_steps}, where it was checked: the end "
            f"of the step() call or frame{self._worst_spring()}) "
            f"with dt = {self.dt:.3g} s; {self._dt_advice()}"
        )

    def _dt_advice(self, lead: str = "the explicit stable dt for this scene is") -> str:
        """What an unstable message suggests: half the explicit stable dt, when the scene has a finite one."""
        if math.isfinite(self.dt_stable) and self.dt_stable > 0:
            return (f"{lead} about {self.dt_stable:.3g} s (try --set solver.dt={0.5 * self.dt_stable:.3g} or "
                    "solver.dt=\"auto\")")
        return (f"this scene has no finite explicit stable dt ({self.dt_stable:.3g} s: check its masses, stiffnesses "
                "and velocities)")

    def _worst_spring(self) -> str:
        """", most strained spring S (i-j)" from host copies: only called once, when the run has failed."""
        if self.arrays.n_springs == 0:
            return ""
        x = self.state.particle_x.to_numpy().astype(np.float64)
        rest = self.state.spring_rest_length.to_numpy()[: self.arrays.n_springs].astype(np.float64)
        ends = self.arrays.springs
        with np.errstate(all="ignore"):
            strain = np.abs(np.linalg.norm(x[ends[:, 1]] - x[ends[:, 0]], axis=1) - rest) / np.maximum(rest, 1e-30)
        strain = np.where(np.isfinite(strain), strain, np.inf)
        s = int(np.argmax(strain))
        return f", most strained spring {s} ({ends[s, 0]}-{ends[s, 1]}, strain {strain[s]:.3g})"
