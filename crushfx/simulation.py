"""The public Python API: :class:`Simulation` builds geometry -> body -> solver phases from a Config."""

from __future__ import annotations

import dataclasses

import numpy as np

from crushfx import builder, memory, runtime
from crushfx.config import Config, Model, load_config
from crushfx.errors import MeshError
from crushfx.lifecycle import OwnsSolver, count, particle_indices, vector3
from crushfx.physics import diagnostics
from crushfx.physics.solver import Solver


class Simulation(OwnsSolver):
    """A soft body in a scene. ``cfg`` is a :class:`Config`, a dict with the TOML keys, or a path to a scene.

    Positions are metres, velocities m/s, time seconds. Arrays returned are float64 numpy copies."""

    def __new__(cls, cfg: Config | dict | str | None = None, *, _arrays: builder.BodyArrays | None = None):
        """``model = "direct"`` gives a :class:`crushfx.direct.DirectSimulation` (seed 000 Approach 2: the
        stepping, state and export surface, without pins, springs or set_positions)."""
        if cls is Simulation:
            cfg = cfg if isinstance(cfg, Config) else load_config(cfg)
            if cfg.model is Model.DIRECT:
                from crushfx.direct import DirectSimulation

                return DirectSimulation(cfg, _arrays=_arrays)
        return super().__new__(cls)

    def __init__(self, cfg: Config | dict | str | None = None, *, _arrays: builder.BodyArrays | None = None):
        self.cfg = cfg if isinstance(cfg, Config) else load_config(cfg)
        if not runtime.initialized():
            runtime.init("cpu")
        self.arrays = _arrays if _arrays is not None else builder.build_body(self.cfg)
        self.solver = Solver(self.cfg, self.arrays)
        if self.solver.frame_substeps != self.cfg.solver.substeps:  # xpbd's dt = "auto" chose the frame's substeps
            self.cfg = dataclasses.replace(self.cfg, solver=dataclasses.replace(
                self.cfg.solver, substeps=self.solver.frame_substeps))

    @classmethod
    def from_mesh(cls, vertices, triangles=None, edges=None, config: Config | dict | None = None, weld: bool = False):
        """A body from arrays: vertices (N, 3) m; triangles (T, 3) int, optional; edges (S, 2) int, optional.

        ``edges`` given: exactly those springs. Triangles only: springs from the n-ring rule. Vertices become
        particles one to one unless ``weld`` merges coincident ones (then ``positions()`` has the welded count, and
        the edges' vertex indices are mapped onto the particles they weld into)."""
        cfg = config if isinstance(config, Config) else load_config({} if config is None else config)
        if not isinstance(weld, bool | np.bool_):
            raise ValueError(f"from_mesh: weld must be True or False, got {weld!r}")
        if triangles is None and edges is None:
            raise MeshError("from_mesh: give triangles, edges, or both")
        arrays = builder.build_from_surface(cfg, vertices, triangles, edges, weld=weld)
        return cls(cfg, _arrays=arrays)


    # -- stepping -----------------------------------------------------------------------------------
    @property
    def dt(self) -> float:
        return self.solver.dt

    @property
    def time(self) -> float:
        return self.solver.time

    @property
    def frame_dt(self) -> float:
        """Simulated seconds per rendered frame: dt * solver.substeps."""
        return self.solver.dt * self.cfg.solver.substeps

    def step(self, n: int = 1) -> None:
        """Advance n solver steps of ``dt``; raises UnstableError if the state became non-finite."""
        self.solver.step(count(n, "step: n"))
        self.solver.check_finite()

    def step_frame(self) -> None:
        """Advance one rendered frame: ``solver.substeps`` steps."""
        self.step(self.cfg.solver.substeps)

    def apply_acceleration(self, a) -> None:
        """A uniform acceleration (3,) m/s^2 on the whole body, on top of gravity, until changed (WASD)."""
        self.solver.set_push(vector3(a, "apply_acceleration: a"))

    # -- state access -------------------------------------------------------------------------------

    def positions(self) -> np.ndarray:
        return self.solver.state.particle_x.to_numpy()[: self.n_particles].astype(np.float64)

    def velocities(self) -> np.ndarray:
        return self.solver.state.particle_v.to_numpy()[: self.n_particles].astype(np.float64)

    def set_positions(self, x) -> None:
        x = self._check_array(x, "positions")
        self.solver.state.particle_x.from_numpy(x)
        self.solver.state.particle_x_prev.from_numpy(x)
        if self.solver.contact is not None:
            self.solver.contact.invalidate()  # an intersecting pose set here is the caller's; none is created later

    def set_velocities(self, v) -> None:
        self.solver.state.particle_v.from_numpy(self._check_array(v, "velocities"))

    def _check_array(self, a, name: str) -> np.ndarray:
        try:
            a = np.asarray(a, dtype=np.float64)
        except (TypeError, ValueError):
            raise ValueError(f"{name}: expected an ({self.n_particles}, 3) array of numbers") from None
        if a.shape != (self.n_particles, 3):
            raise ValueError(f"{name}: expected shape ({self.n_particles}, 3), got {a.shape}")
        if not np.all(np.isfinite(a)):
            raise ValueError(f"{name}: contain NaN or Inf")
        a = a.astype(self.solver.model.np_real)
        headroom = self.solver.model.n_particles - len(a)  # fracture capacity: idle slots stay at rest at 0
        return np.concatenate([a, np.zeros((headroom, 3), a.dtype)]) if headroom > 0 else a

    def pin(self, indices, velocity=(0.0, 0.0, 0.0)) -> None:
        """Make particles kinematic: they move at ``velocity`` (3,) m/s whatever the forces."""
        idx = particle_indices(indices, self.n_particles)
        self.solver.state.set_pins(idx, True, vector3(velocity, "pin: velocity"))

    def unpin(self, indices) -> None:
        self.solver.state.set_pins(particle_indices(indices, self.n_particles), False)

    def pinned(self) -> np.ndarray:
        """Indices of the pinned particles."""
        return np.nonzero(self.solver.state.particle_pinned.to_numpy()[: self.n_particles])[0]

    def springs(self) -> np.ndarray:
        """(S, 2) int64 particle pairs."""
        self.check_open()
        return self.arrays.springs.copy()

    def rest_lengths(self) -> np.ndarray:
        """(S,) float64 current rest lengths Lr, m (they move when springs yield)."""
        return self.solver.state.spring_rest_length.to_numpy()[: self.arrays.n_springs].astype(np.float64)

    def plastic_strain(self) -> np.ndarray:
        """(S,) float64 accumulated plastic strain per spring."""
        return self.solver.state.spring_plastic_strain.to_numpy()[: self.arrays.n_springs].astype(np.float64)

    def mesh(self) -> tuple[np.ndarray, np.ndarray]:
        """The current surface: (particle positions (N, 3), triangles (T, 3) in particle indices)."""
        return self.positions(), self.arrays.triangles.copy()

    def stats(self) -> dict:
        """Scalars of the current state: time (s), kinetic_energy and elastic_energy (J), plastic_springs (count),
        fractures (count), max_strain (max |L - Lr| / Lr), finite (bool), dt and dt_stable (s), steps, backend (the
        Taichi backend in use: "x64", "vulkan", "cuda", ...)."""
        strain_e, strain_total, yielded, bad, kinetic, elastic = diagnostics.summary(self.solver.model,
                                                                                   self.solver.state)
        return {
            "time": self.time, "steps": self.solver.n_steps, "backend": runtime.backend(),
            "kinetic_energy": float(kinetic), "elastic_energy": float(elastic), "plastic_springs": int(yielded),
            "fractures": self.solver.fracture.fractures if self.solver.fracture is not None else 0,
            "max_strain": float(strain_e), "max_total_strain": float(strain_total),
            "finite": bool(bad < 0), "dt": self.solver.dt, "dt_stable": self.solver.dt_stable,
            **self._contact_stats(),
            "particles": self.n_particles, "springs": self.arrays.n_springs, "triangles": len(self.arrays.triangles),
            **memory.simulation_memory(self.solver),  # field_bytes, bytes_per_particle, bytes_per_spring
        }

    def _contact_stats(self) -> dict:
        c = self.solver.contact
        if c is None:
            return {}
        return {"contact_thickness": c.thickness, "contact_pairs": c.pairs(), "contact_detections": c.detections,
                "contact_gap_passes": int(c.refreshes[None])}

    def center_of_mass(self) -> np.ndarray:
        return np.average(self.positions(), axis=0, weights=self.arrays.masses)

    # -- scene set-up -------------------------------------------------------------------------------
    def reset(self) -> None:
        """Back to the initial state (same springs, rest lengths restored, pins from the config)."""
        if self.solver.fracture is not None:  # the uncracked mesh again, its state, springs and stable dt
            self.solver.fracture.reset()
            self.solver.set_stiffness(self.arrays.stiffness)
        else:
            self.solver.state.reset(self.arrays)
        if hasattr(self.solver.integrator, "reset"):  # xpbd: the hinges' rest angles
            self.solver.integrator.reset()
        if self.solver.xpbd_fracture is not None:  # xpbd with fracture: the uncracked hinges and constraint lists
            if self.solver.bending is not None:
                self.solver.bending.reset()
            self.solver.xpbd_fracture.rebuild()
            self.solver.xpbd_fracture.restart()
        self.solver.time = 0.0
        self.solver.n_steps = 0
        if self.solver.contact is not None:
            self.solver.contact.rebuild(self.arrays)  # the uncracked topology again, when there was fracture
