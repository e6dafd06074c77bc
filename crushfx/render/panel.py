"""The window's GGUI panel: live read-outs (fps, solver steps/s, time, energy, yielded springs, fractures, sim and
draw milliseconds per frame) and the parameters a person tunes while the body moves.

:class:`Tuning` holds the tunable values; :meth:`Tuning.apply` pushes the live ones into a running simulation
(per-spring stiffness, damping, gravity, strain-limit and plasticity attributes read on every step) and
:meth:`Tuning.config` writes all of them into a Config for the rebuilds (bending rings on reset, integrator now).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

from crushfx import builder
from crushfx.config import Config, Integrator, replace
from crushfx.render.input import on_panel

# Live parameters; "bending_rings" is applied on reset, "integrator" by rebuilding at once (state carried over).
LIVE = ("stiffness", "damping", "yield_strain", "hardening", "max_strain", "acceleration", "substeps", "gravity")
REBUILD_ON_RESET = ("bending_rings",)
REBUILD_NOW = ("integrator",)
REAL_TIME_TOLERANCE = 0.95  # below this fraction of real time the panel warns


@dataclass
class Tuning:
    """What the panel's sliders hold. SI units: N/m, N s/m, strains, m/s^2; drag_hz is the pick spring's natural
    frequency for the whole body's mass (k = M (2 pi f)^2)."""

    stiffness: float
    damping: float
    bending_rings: int
    yield_strain: float
    hardening: float
    max_strain: float
    acceleration: float
    substeps: int
    gravity: bool
    integrator: Integrator
    gravity_vector: tuple = (0.0, -9.81, 0.0)  # m/s^2 when gravity is on: the scene's own, or Earth's
    drag_hz: float = 4.0

    @classmethod
    def from_config(cls, cfg: Config) -> Tuning:
        return cls(stiffness=cfg.springs.stiffness, damping=cfg.springs.damping,
                   bending_rings=cfg.springs.bending_rings, yield_strain=cfg.plasticity.yield_strain,
                   hardening=cfg.plasticity.hardening, max_strain=cfg.springs.max_strain,
                   acceleration=cfg.controls.acceleration, substeps=cfg.solver.substeps,
                   gravity=any(cfg.gravity), integrator=cfg.solver.integrator,
                   gravity_vector=tuple(cfg.gravity) if any(cfg.gravity) else (0.0, -9.81, 0.0))

    def apply(self, sim, changed) -> None:
        """Push the live parameters named in ``changed`` into ``sim`` (no restart, state kept)."""
        solver = sim.solver
        if "stiffness" in changed:
            springs = dataclasses.replace(sim.cfg.springs, stiffness=float(self.stiffness))
            solver.set_stiffness(builder.spring_stiffness(dataclasses.replace(sim.cfg, springs=springs),
                                                          sim.arrays.spring_ring))
        if "damping" in changed:
            solver.set_damping(self.damping)
        if "gravity" in changed:
            solver.set_gravity(self.gravity_vector if self.gravity else (0.0, 0.0, 0.0))
        if "max_strain" in changed and solver.strain_limit is not None:
            solver.strain_limit.max_strain = float(self.max_strain)
        if solver.plasticity is not None:
            if "yield_strain" in changed:
                solver.plasticity.yield_strain = float(self.yield_strain)
            if "hardening" in changed:
                solver.plasticity.hardening = float(self.hardening)

    def config(self, base: Config) -> Config:
        """``base`` with every tuned value written in (validated like a loaded scene)."""
        return replace(
            base,
            gravity=list(self.gravity_vector) if self.gravity else [0.0, 0.0, 0.0],
            springs={"stiffness": float(self.stiffness), "damping": float(self.damping),
                     "bending_rings": int(self.bending_rings), "max_strain": float(self.max_strain)},
            plasticity={"yield_strain": float(self.yield_strain), "hardening": float(self.hardening)},
            solver={"substeps": int(self.substeps), "integrator": self.integrator.value},
            controls={"acceleration": float(self.acceleration)},
        )


@dataclass
class Readout:
    """One frame's figures for the panel: wall-clock fps, solver steps per wall second, sim time (s), kinetic
    energy (J), yielded springs, fractures, sim and draw ms per frame (moving averages), and the real-time factor
    (simulated seconds per wall second), and the Taichi backend in use ("x64", "vulkan", ...)."""

    fps: float = 0.0
    steps_per_s: float = 0.0
    time: float = 0.0
    kinetic_energy: float = 0.0
    plastic_springs: int = 0
    fractures: int = 0
    sim_ms: float = 0.0
    draw_ms: float = 0.0
    real_time: float = 1.0
    paused: bool = False
    message: str = ""
    alert: bool = False  # the message is an error (red), else a notice
    backend: str = ""


class Panel:
    """The GGUI sub-window on the left of the window. ``rect`` is (x, y, w, h) as fractions of the window with y
    measured from the top (GGUI's sub-window convention)."""

    def __init__(self, cfg: Config, has_plasticity: bool, has_strain_limit: bool,
                 rect=(0.0, 0.0, 0.32, 1.0)):
        self.rect = rect
        self.has_plasticity = has_plasticity
        self.has_strain_limit = has_strain_limit
        s = cfg.springs
        self.ranges = {
            "stiffness": (0.1 * s.stiffness, 10.0 * s.stiffness) if s.stiffness > 0 else (0.0, 1e3),
            "damping": (0.0, max(10.0 * s.damping, 0.01)),
            "yield_strain": (0.002, 0.2),
            "hardening": (0.0, max(5.0, 2.0 * cfg.plasticity.hardening)),
            "max_strain": (0.05, 0.9),
            "acceleration": (0.0, max(5.0 * cfg.controls.acceleration, 10.0)),
            "substeps": (1, max(4 * cfg.solver.substeps, 10)),
            "drag_hz": (0.5, 20.0),
        }

    def contains(self, cursor, shape=None, first_shape=None) -> bool:
        """Whether a cursor (u, v), origin bottom-left, lies on the panel (clicks there are not picks); see
        :func:`on_panel`."""
        return on_panel(self.rect, cursor, shape, first_shape)

    def draw(self, gui, tuning: Tuning, r: Readout) -> tuple[set[str], set[str]]:
        """Draw the panel; returns (names of the tuning values changed, buttons clicked: "reset", "pause")."""
        changed, clicked = set(), set()
        with gui.sub_window("CrushFX", *self.rect) as w:
            w.text(f"{r.fps:.1f} fps, {r.steps_per_s:.0f} solver steps/s")
            w.text(f"backend: {r.backend}")
            w.text(f"per frame: sim {r.sim_ms:.1f} ms, draw {r.draw_ms:.1f} ms")
            w.text(f"t = {r.time:.4f} s   KE = {r.kinetic_energy:.3e} J")
            w.text(f"yielded springs {r.plastic_springs}   fractures {r.fractures}")
            if r.paused:  # no frame runs: the last factor would read as the present one
                w.text("real time: paused")
            elif r.real_time < REAL_TIME_TOLERANCE:
                w.text(f"cannot keep real time: {r.real_time:.3f}x", color=(1.0, 0.55, 0.2))
            else:
                w.text(f"real time {r.real_time:.2f}x")
            # one status line that is always there, so the controls below never move under the mouse: the message
            # (an error in red, a notice in green), else PAUSED
            if r.message:
                w.text(r.message, color=(1.0, 0.4, 0.4) if r.alert else (0.6, 0.9, 0.6))
            else:
                w.text("PAUSED (Space resumes, N steps one frame)" if r.paused else "", color=(0.6, 0.8, 1.0))
            self._float(w, tuning, changed, "stiffness", "stiffness")
            self._float(w, tuning, changed, "damping", "damping")
            rings = w.slider_int("rings (R)", tuning.bending_rings, 1, 6)  # applied on R
            if rings != tuning.bending_rings:
                tuning.bending_rings = rings
                changed.add("bending_rings")
            if self.has_strain_limit:
                self._float(w, tuning, changed, "max_strain", "max strain")
            if self.has_plasticity:
                self._float(w, tuning, changed, "yield_strain", "yield")
                self._float(w, tuning, changed, "hardening", "hardening")
            self._float(w, tuning, changed, "acceleration", "push")
            self._float(w, tuning, changed, "drag_hz", "drag Hz")
            lo, hi = self.ranges["substeps"]
            sub = w.slider_int("substeps", tuning.substeps, lo, hi)
            if sub != tuning.substeps:
                tuning.substeps = sub
                changed.add("substeps")
            g = w.checkbox("gravity", tuning.gravity)
            if g != tuning.gravity:
                tuning.gravity = g
                changed.add("gravity")
            self._integrator(w, tuning, changed)
            if w.button("reset (R)"):
                clicked.add("reset")
            if w.button("resume (Space)" if r.paused else "pause (Space)"):
                clicked.add("pause")
            w.text("WASD push, Q/E down/up")
            w.text("right-drag orbit, Z/X zoom, arrows move")
            w.text("F camera follows the body")
            w.text("left-drag pulls, P screenshot, Esc quit")
        return changed, clicked

    def _float(self, w, tuning: Tuning, changed: set, name: str, label: str) -> None:
        lo, hi = self.ranges[name]
        old = getattr(tuning, name)
        new = w.slider_float(label, float(old), float(lo), float(hi))
        # GGUI sliders hold float32: a value that differs only by that rounding is not a change
        if not math.isclose(new, old, rel_tol=1e-6, abs_tol=1e-12):
            setattr(tuning, name, float(new))
            changed.add(name)

    @staticmethod
    def _integrator(w, tuning: Tuning, changed: set) -> None:
        members = list(Integrator)  # read at run time: other integrators may be registered
        if len(members) == 1:
            w.text(f"integrator: {members[0].value}")
            return
        w.text("integrator")
        for m in members:
            on = w.checkbox(m.value, tuning.integrator is m)
            if on and tuning.integrator is not m:
                tuning.integrator = m
                changed.add("integrator")


def pick_spring(total_mass: float, particle_mass: float, dt: float, hz: float) -> tuple[float, float]:
    """Stiffness (N/m) and damping (N s/m) of the mouse-drag spring on one particle: the whole body's mass on it
    would ring at ``hz`` with damping ratio 0.7, k = M (2 pi f)^2, c = 1.4 sqrt(k M); both capped so the picked
    particle alone stays inside the explicit limits (k dt^2 / m < 4, c dt / m < 2) with a factor 4 to spare."""
    k = total_mass * (2.0 * math.pi * hz) ** 2
    c = 1.4 * math.sqrt(k * total_mass)
    k = min(k, particle_mass / dt**2)
    c = min(c, 0.5 * particle_mass / dt)
    return float(k), float(c)

