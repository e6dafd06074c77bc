"""``model = "direct"``: :class:`DirectSimulation`, the seed's Approach 2 behind the same surface as the springs.

The renderer, the recorder, the headless loop and the window use a simulation through ``sim.solver.model`` /
``sim.solver.state`` / ``sim.solver.walls`` / ``sim.solver.push``, ``sim.arrays``, ``sim.cfg``, ``sim.time``,
``step_frame()``, ``stats()``, ``mesh()`` and ``center_of_mass()``; this class has all of them, so the direct
model shares geometry, rendering, window, recorder and CLI with the spring model. Controls for the window:
``set_direction`` (also reached by ``apply_acceleration``, what WASD calls), ``start`` / ``pause`` / ``toggle``,
``reset``, and the attributes ``strength``, ``radius``, ``max_deviation``, ``c``, ``noise``, ``bulge`` (checked when
set).
"""

import math

import numpy as np
import taichi as ti

from crushfx import builder, runtime
from crushfx import geometry as geo
from crushfx.builder import BodyArrays
from crushfx.config import Config, DirectFilter, load_config
from crushfx.direct import kernels
from crushfx.direct.controls import SLIDERS
from crushfx.direct.fields import DirectModel, DirectState, noise_vectors
from crushfx.errors import ConfigError, MeshError, UnstableError
from crushfx.lifecycle import OwnsSolver, count, vector3
from crushfx.physics.fields import FieldGroup


def direct_arrays(cfg: Config, vertices: np.ndarray, triangles: np.ndarray) -> BodyArrays:
    """Weld a display surface into particles for the direct model: no springs, uniform masses (for the API only)."""
    vertices = np.asarray(vertices, dtype=np.float64)
    points, to_point = geo.weld(vertices)
    tris = geo.weld_triangles(np.asarray(triangles, dtype=np.int64).reshape(-1, 3), to_point)
    keep = geo.distinct_corners(tris)
    if not keep.any():
        raise MeshError(f"{cfg.body.mesh}: no usable triangles for the direct model")
    display_tris = np.asarray(triangles, dtype=np.int64).reshape(-1, 3)[keep]
    return BodyArrays(
        positions=points, masses=np.full(len(points), cfg.body.mass / len(points)),
        springs=np.zeros((0, 2), np.int64), spring_ring=np.zeros(0, np.int64), rest_lengths=np.zeros(0),
        stiffness=np.zeros(0), triangles=tris[keep], display_to_particle=to_point.astype(np.int64),
        display_triangles=display_tris,
    )


def unit_vector(vec, name: str) -> np.ndarray:
    v = vector3(vec, name)
    n = float(np.linalg.norm(v))
    if n < 1e-12:
        raise ValueError(f"{name}: must be a finite non-zero vector, got {v.tolist()}")
    return v / n


class _Positive:
    """A control attribute that must be a finite number > 0 (>= 0 with ``zero_ok``); ValueError naming it."""

    def __init__(self, name: str, zero_ok: bool = False):
        self.name, self.zero_ok = name, zero_ok

    def __get__(self, obj, owner=None):
        if obj is None:
            return self
        try:
            return obj.__dict__[self.name]
        except KeyError:
            raise AttributeError(self.name) from None

    def __set__(self, obj, value) -> None:
        obj.__dict__[self.name] = _control(self.name, value, self.zero_ok)


def _control(name: str, value, zero_ok: bool) -> float:
    """``value`` as a finite float > 0 (>= 0 with ``zero_ok``), else ValueError naming ``direct.<name>``."""
    try:
        v = float(value)
    except (TypeError, ValueError):
        v = math.nan
    if not math.isfinite(v) or v < 0 or (v == 0 and not zero_ok):
        raise ValueError(f"direct.{name}: must be a finite number {'>= 0' if zero_ok else '> 0'}, got {value!r}")
    return v


class DirectSolver:
    """Owns the fields and runs one update: centroid -> push (deformed buffer) -> clamp (display buffer)."""

    def __init__(self, cfg: Config, arrays: BodyArrays):
        if cfg.solver.precision == "f64" and not runtime.f64_ok():
            raise ConfigError(f"{cfg.source}: solver.precision: f64 is not supported by the {runtime.backend()} "
                              "backend on this device (no 64-bit floats); use \"f32\" or --arch cpu")
        self.real = ti.f64 if cfg.solver.precision == "f64" else ti.f32
        d = cfg.direct
        noise = noise_vectors(arrays.n_particles, arrays.triangles, d.seed, d.noise_smoothing)
        self.model = DirectModel(arrays, noise, self.real)
        self.model.wide = kernels.wide(self.real)  # the kernels' weights: f64 where the backend has it
        self.state = DirectState(arrays.n_particles, self.real)
        self.walls = None  # the direct model collides with nothing
        self.plasticity = self.strain_limit = None  # nor has springs: the window's spring panel sees no such phase
        self.direction = unit_vector(d.force, "direct.force")
        self.strength = d.strength
        # a GPU backend sums the centroid in parallel blocks (runtime.serial_ok()); the CPU in one serial loop
        self.blocks = None if runtime.serial_ok() else FieldGroup()
        if self.blocks is not None:
            self.centroid_blocks = self.blocks.vector(3, self.real, -(-arrays.n_particles // kernels.CENTROID_BLOCK))
            self.blocks.finalize()
        kernels.reset(self.model, self.state)
        self.centroid()

    def centroid(self) -> None:
        """state.centroid <- the mean of the deformed buffer (one kernel)."""
        if self.blocks is None:
            kernels.centroid(self.model, self.state)
        else:
            kernels.centroid_blocked(self.model, self.state, self.centroid_blocks)

    @property
    def push(self) -> np.ndarray:
        """(3,) the current push, strength (m/s) along the force direction (the trace's ``accel``)."""
        return self.strength * self.direction

    def set_pick(self, index: int, target, stiffness: float = 0.0, damping: float = 0.0) -> None:
        """The spring model's mouse drag; the direct model moves no particle by hand, so this does nothing."""

    def destroy(self) -> None:
        self.model.destroy()
        self.state.destroy()
        if self.blocks is not None:
            self.blocks.destroy()


class DirectSimulation(OwnsSolver):
    """A body deformed directly. ``cfg`` is a Config, a dict with the TOML keys, or a path, with model = "direct".

    A rendered frame is ``solver.substeps`` updates of ``dt = 1 / (render.fps * solver.substeps)`` s, as for the
    springs (so ``step(cfg.solver.substeps)``, what the window runs, is one frame). ``positions()`` is the display
    buffer."""

    def __init__(self, cfg: Config | dict | str | None = None, *, _arrays: BodyArrays | None = None):
        self.cfg = cfg if isinstance(cfg, Config) else load_config(cfg)
        if self.cfg.walls or self.cfg.pins:
            key = "walls" if self.cfg.walls else "pins"
            raise ConfigError(f"{self.cfg.source}: {key}: the direct model moves vertices directly and takes no {key}")
        if not runtime.initialized():
            runtime.init("cpu")
        if _arrays is None:
            _arrays = direct_arrays(self.cfg, *builder.load_surface(self.cfg))
        self.arrays = _arrays
        self.solver = DirectSolver(self.cfg, self.arrays)
        d = self.cfg.direct
        self.radius, self.max_deviation, self.c = d.radius, d.max_deviation, d.c
        self.noise, self.bulge = d.noise, d.bulge
        self.running = d.autostart
        self.time = 0.0
        self.n_steps = 0
        self._next_key = 0
        self.refresh()

    CONTROLS = tuple(name for name, *_ in SLIDERS)  # the panel's values

    @classmethod
    def checked_controls(cls, values: dict) -> dict:
        """{control: float} of ``values`` (which holds every name in CONTROLS), each checked as its setter checks it
        (ValueError naming it), before any is set: what a checkpoint restores. strength, a property, may be 0."""
        return {k: _control(k, values[k], getattr(cls.__dict__[k], "zero_ok", True)) for k in cls.CONTROLS}

    # -- controls (the window and the panel call these) -----------------------------------------------
    # radius (m), max_deviation (m) and c (the clamp's parameter) must stay > 0, noise and bulge >= 0, as in
    # [direct]: a bad value is refused when it is set, before any update uses it
    radius = _Positive("radius")
    max_deviation = _Positive("max_deviation")
    c = _Positive("c")
    noise = _Positive("noise", zero_ok=True)
    bulge = _Positive("bulge", zero_ok=True)

    @property
    def strength(self) -> float:
        return self.solver.strength

    @strength.setter
    def strength(self, value: float) -> None:
        self.solver.strength = _control("strength", value, zero_ok=True)  # m/s

    @property
    def direction(self) -> np.ndarray:
        """(3,) unit force direction now."""
        return self.solver.direction.copy()

    def set_direction(self, vec) -> None:
        """Point the force along ``vec`` (3,) (normalised; ValueError when zero). Keeps until the next timeline key."""
        self.solver.direction = unit_vector(vec, "direction")

    def apply_acceleration(self, a) -> None:
        """What WASD calls on a spring body: here a non-zero ``a`` (3,) turns the force direction; zero keeps it."""
        self.check_open()
        a = vector3(a, "apply_acceleration: a")
        if np.linalg.norm(a) > 1e-12:
            self.set_direction(a)

    def start(self) -> None:
        self.check_open()
        self.running = True

    def pause(self) -> None:
        self.check_open()
        self.running = False

    def toggle(self) -> None:
        """Start a paused crush or pause a running one (left mouse button)."""
        self.check_open()
        self.running = not self.running

    def reset(self) -> None:
        """Back to the original mesh (right mouse button): buffers, time, direction and timeline from the config;
        the panel's values (strength, radius, ...) and the running flag stay as they are."""
        kernels.reset(self.solver.model, self.solver.state)
        self.solver.centroid()
        self.solver.direction = unit_vector(self.cfg.direct.force, "direct.force")
        self.time, self.n_steps, self._next_key = 0.0, 0, 0
        self.refresh()

    # -- stepping -------------------------------------------------------------------------------------
    @property
    def dt(self) -> float:
        return 1.0 / (self.cfg.render.fps * self.cfg.solver.substeps)

    @property
    def frame_dt(self) -> float:
        return 1.0 / self.cfg.render.fps

    def step(self, n: int = 1) -> None:
        """``n`` updates of ``dt``; paused, nothing moves and time stands still."""
        n = count(n, "step: n")
        if not self.running:
            self.refresh()
            return
        model, state = self.solver.model, self.solver.state
        for _ in range(n):
            self._apply_timeline()
            self.solver.centroid()  # recomputed every frame: the crush front moves through the body
            kernels.push(model, state, ti.Vector(self.solver.direction), self.strength * self.dt, self.radius,
                         self.bulge, self.noise)
            self.time += self.dt
            self.n_steps += 1
        self.solver.centroid()
        self.check_finite()  # once per step(n): within the frame where it happens, like the spring model
        self.refresh()

    def step_frame(self) -> None:
        self.step(self.cfg.solver.substeps)

    def refresh(self) -> None:
        """Recompute the display buffer from the deformed one with the current clamp settings (read only)."""
        d = self.cfg.direct
        kernels.display(self.solver.model, self.solver.state, d.clamp, float(self.c), float(self.max_deviation),
                        ti.Vector([float(a) for a in d.axes]), ti.Vector(self.solver.direction),
                        int(d.filter is DirectFilter.ALONG), float(self.cfg.render.plastic_color_scale))

    def _apply_timeline(self) -> None:
        keys = self.cfg.direct.timeline
        while self._next_key < len(keys) and self.time >= keys[self._next_key].time - 1e-9:
            self.solver.direction = unit_vector(keys[self._next_key].direction, f"direct.timeline[{self._next_key}]")
            self._next_key += 1


    # -- state access ---------------------------------------------------------------------------------

    def positions(self) -> np.ndarray:
        """(N, 3) float64 display buffer, m."""
        return self.solver.state.particle_x.to_numpy()[: self.n_particles].astype(np.float64)

    def deformed(self) -> np.ndarray:
        """(N, 3) float64 deformed buffer (unclamped), m."""
        return self.solver.state.particle_deformed.to_numpy()[: self.n_particles].astype(np.float64)

    def original(self) -> np.ndarray:
        """(N, 3) float64 original positions, m (as stored, in the solver precision)."""
        return self.solver.model.particle_x0.to_numpy()[: self.n_particles].astype(np.float64)

    def display_vertices(self) -> np.ndarray:
        """(V, 3) float64 display vertices: each reads its particle, so welded copies coincide."""
        return self.positions()[self.arrays.display_to_particle]

    def velocities(self) -> np.ndarray:
        self.check_open()
        return np.zeros((self.n_particles, 3))

    def mesh(self) -> tuple[np.ndarray, np.ndarray]:
        return self.positions(), self.arrays.triangles.copy()

    def centroid(self) -> np.ndarray:
        """(3,) centroid of the deformed buffer, m: where the force is applied from."""
        return self.solver.state.centroid.to_numpy().astype(np.float64)

    def center_of_mass(self) -> np.ndarray:
        """(3,) mean of the display buffer, m (the body as drawn)."""
        return self.positions().mean(axis=0)

    def check_finite(self) -> None:
        """Raise UnstableError naming the time, step and first non-finite vertex of the deformed buffer."""
        if not kernels.all_finite(self.solver.model, self.solver.state):
            bad = np.nonzero(~np.all(np.isfinite(self.deformed()) & (np.abs(self.deformed()) <= 1e30), axis=1))[0]
            raise UnstableError(
                f"simulation became non-finite at t = {self.time:.6g} s (step {self.n_steps}, vertex "
                f"{int(bad[0]) if len(bad) else -1} of the direct model's deformed buffer) with dt = {self.dt:.3g} s; "
                f"the direct model has no stability limit: lower direct.strength ({self.strength:.3g} m/s)")

    def stats(self) -> dict:
        """The spring model's keys (energies, plastic springs and fractures are 0 here) plus max_deviation (m, the
        largest |display - original|), centroid (3,), direction (3,), running."""
        model, state = self.solver.model, self.solver.state
        return {
            "time": self.time, "steps": self.n_steps, "kinetic_energy": 0.0, "elastic_energy": 0.0,
            "plastic_springs": 0, "fractures": 0, "max_strain": 0.0, "max_total_strain": 0.0,
            "finite": bool(kernels.all_finite(model, state)), "dt": self.dt, "dt_stable": math.inf,
            "particles": self.n_particles, "springs": 0, "triangles": len(self.arrays.triangles),
            "backend": runtime.backend(),
            "max_deviation": float(kernels.max_deviation(model, state)), "centroid": self.centroid().tolist(),
            "direction": self.direction.tolist(), "running": self.running,
        }
