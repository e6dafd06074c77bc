"""Walls: every particle's path from its previous to its new position is raycast against every wall.

Colliders are pluggable host-side objects (:class:`Plane`, :class:`Box`, :class:`Press`) that each contribute
half-spaces to one :class:`WallSet`; a single kernel tests every particle against all of them. A half-space is
a point p(t), a unit normal n pointing to the side the body lives on, and a velocity u(t) (presses move).

A path x_prev -> x crosses a wall when its end lies behind it: d1 = (x - p) . n < 0 (the ray enters the wall at
t = d0 / (d0 - d1) of its length). Because the test is on where the path *ends*, no speed or dt can carry a
particle through: it is always put back on the body's side. Responses:
  project (default): x <- x - d1 n (the hit point plus the tangential part of the motion); the velocity
                     relative to the wall loses its inward normal part (times restitution it bounces) and
                     Coulomb friction removes up to friction * |delta v_n| of its tangential part, and the
                     position the same part of the step's slide (x -= h delta v_t): static friction holds the
                     position, not only the velocity (acting on v alone, it let a particle at rest on a slope
                     creep g sin(theta) h^2 a step, 1.3 mm in 0.4 s at 20 degrees and h = 1 ms).
  revert (seed 000): x <- x_prev when x_prev is on the body's side of the wall now, else projected; same
                     velocity response (the position has no slide left to take back).
"""


from dataclasses import dataclass

import numpy as np
import taichi as ti

from crushfx.config import WallConfig, WallResponse, WallType
from crushfx.physics.fields import FieldGroup, write_fields


@dataclass
class HalfSpace:
    """Host description of one wall plane: point (3,), unit normal (3,), velocity (3,) m/s, travel m."""

    point: np.ndarray
    normal: np.ndarray
    velocity: np.ndarray
    travel: float
    retract: bool
    friction: float
    restitution: float
    response: WallResponse


def press_displacement(velocity: np.ndarray, travel: float, retract: bool, t: float) -> tuple[np.ndarray, np.ndarray]:
    """Displacement (m) and velocity (m/s) at time t of a press moving at ``velocity`` over ``travel`` metres
    (travel 0: it never stops); with ``retract`` it goes back to its start at the same speed, then rests."""
    speed = float(np.linalg.norm(velocity))
    if speed == 0.0:
        return np.zeros(3), np.zeros(3)
    if travel <= 0.0:
        return velocity * t, velocity.copy()
    t_end = travel / speed
    if t <= t_end:
        return velocity * t, velocity.copy()
    if retract and t <= 2 * t_end:
        return velocity * (2 * t_end - t), -velocity
    return (np.zeros(3), np.zeros(3)) if retract else (velocity * t_end, np.zeros(3))


class Plane:
    def __init__(self, cfg: WallConfig):
        self.cfg = cfg

    def half_spaces(self) -> list[HalfSpace]:
        n = np.asarray(self.cfg.normal, float)
        return [_half_space(self.cfg, np.asarray(self.cfg.point, float), n / np.linalg.norm(n))]


class Press(Plane):
    """A plane that moves with ``velocity`` over ``travel`` (and back, with ``retract``)."""


class Box:
    """Six inward planes: the body lives inside [min, max] (the seed's four walls, plus floor and ceiling)."""

    def __init__(self, cfg: WallConfig):
        self.cfg = cfg

    def half_spaces(self) -> list[HalfSpace]:
        lo, hi = np.asarray(self.cfg.min, float), np.asarray(self.cfg.max, float)
        out = []
        for axis in range(3):
            n = np.zeros(3)
            n[axis] = 1.0
            out.append(_half_space(self.cfg, lo, n))
            out.append(_half_space(self.cfg, hi, -n))
        return out


COLLIDERS = {WallType.PLANE: Plane, WallType.PRESS: Press, WallType.BOX: Box}


def _half_space(cfg: WallConfig, point: np.ndarray, normal: np.ndarray) -> HalfSpace:
    moving = cfg.type is WallType.PRESS
    return HalfSpace(
        point=point, normal=normal, velocity=np.asarray(cfg.velocity, float) if moving else np.zeros(3),
        travel=cfg.travel if moving else 0.0, retract=cfg.retract if moving else False,
        friction=cfg.friction, restitution=cfg.restitution, response=cfg.response,
    )


@ti.data_oriented
class WallSet:
    """All half-spaces of a scene in fields (W = their number), and the raycast kernel."""

    PASSES = 2  # a second pass settles particles pushed behind one wall by projecting onto another (corners)

    def __init__(self, walls: list[WallConfig], real, uploads=None):
        """``uploads``: the planes' write is queued there (physics/fields.py Uploads)."""
        self.colliders = [COLLIDERS[w.type](w) for w in walls]
        self.planes = [h for c in self.colliders for h in c.half_spaces()]
        w = max(len(self.planes), 1)
        self.n_planes = len(self.planes)
        self.real = real
        # No wall moves (no press, or presses at rest): the raycast bakes every plane's (point, normal, friction,
        # restitution, revert) into the kernel as constants (no loads per particle, no motion, branches on friction
        # and response resolved at compile time). A scene with a moving press keeps the general path over the fields.
        self.fixed = tuple((tuple(map(float, h.point)), tuple(map(float, h.normal)), float(h.friction),
                            float(h.restitution), h.response is WallResponse.REVERT) for h in self.planes) \
            if not any(np.any(h.velocity) for h in self.planes) else None
        self.static = self.fixed is not None
        g = self.fields = FieldGroup()
        self.plane_point0 = g.vector(3, real, w)
        self.plane_normal = g.vector(3, real, w)
        self.plane_velocity = g.vector(3, real, w)
        self.plane_travel = g.scalar(real, w)
        self.plane_retract = g.scalar(ti.i32, w)
        self.plane_friction = g.scalar(real, w)
        self.plane_restitution = g.scalar(real, w)
        self.plane_revert = g.scalar(ti.i32, w)
        g.finalize()
        p = self.planes
        write_fields([self.plane_point0, self.plane_normal, self.plane_velocity, self.plane_travel,
                       self.plane_retract, self.plane_friction, self.plane_restitution, self.plane_revert], [
            np.array([h.point for h in p]).reshape(-1, 3), np.array([h.normal for h in p]).reshape(-1, 3),
            np.array([h.velocity for h in p]).reshape(-1, 3), np.array([h.travel for h in p]),
            np.array([int(h.retract) for h in p]), np.array([h.friction for h in p]),
            np.array([h.restitution for h in p]), np.array([int(h.response is WallResponse.REVERT) for h in p])],
            uploads)

    def plane_at(self, k: int, t: float) -> tuple[np.ndarray, np.ndarray]:
        """Host copy of plane k at time t: (point, normal)."""
        h = self.planes[k]
        return h.point + press_displacement(h.velocity, h.travel, h.retract, t)[0], h.normal

    def depth_behind(self, x: np.ndarray, t: float) -> float:
        """How far (m) the deepest of the points x (N, 3) is behind any wall at time t (<= 0: all in front; host)."""
        return max((float(-((x - p) @ n).min()) for p, n in (self.plane_at(k, t) for k in range(self.n_planes))),
                   default=0.0)

    def apply(self, model, state, t: float, dt: float) -> None:
        """Raycast every particle's step x_prev -> x of dt (s, ending at time t) against every wall."""
        if self.n_planes:
            self._apply(model, state, t, dt)

    @ti.func
    def _motion(self, k, t):
        """Point and velocity of plane k at time t (the kernel twin of :func:`press_displacement`)."""
        vel = self.plane_velocity[k]
        disp = vel * 0
        u = vel * 0
        if vel.norm_sqr() > 0:  # a press (a plain wall skips the square root)
            speed = vel.norm()
            travel = self.plane_travel[k]
            t_end = travel / speed
            if travel <= 0 or t <= t_end:
                disp, u = vel * t, vel
            elif self.plane_retract[k] and t <= 2 * t_end:
                disp, u = vel * (2 * t_end - t), -vel
            elif not self.plane_retract[k]:
                disp = vel * t_end
        return self.plane_point0[k] + disp, u

    @ti.kernel
    def _apply(self, model: ti.template(), state: ti.template(), t: ti.f64, dt: ti.f64):
        tr, h = ti.cast(t, model.real), ti.cast(dt, model.real)
        for i in range(model.n_particles):
            self.collide(state, i, tr, h)

    @ti.func
    def collide(self, state: ti.template(), i, tr, h):
        """Raycast particle i's step x_prev -> x of h (s, ending at time tr) against every wall, in place in
        ``state``."""
        if not state.particle_pinned[i]:
            x, v = self.raycast(state.particle_x[i], state.particle_v[i], state.particle_x_prev[i], tr, h)
            state.particle_x[i] = x
            state.particle_v[i] = v

    @ti.func
    def raycast(self, x, v, x_prev, tr, h):
        """The response of a free particle's step x_prev -> x of h (s) with velocity v (ending at time tr) to every
        wall: returns its new (x, v). The fused explicit step calls this right after the particle's own drift."""
        hit = True
        # one wall: a second pass finds the particle on it and its velocity no longer inward, so it is skipped
        for _pass in ti.static(range(self.PASSES if self.n_planes > 1 else 1)):
            if hit:  # a pass that hit nothing changed nothing: another would repeat it
                hit = False
                if ti.static(self.static):  # no wall moves: each plane's data are constants of the kernel
                    for k in ti.static(range(self.n_planes)):
                        plane = ti.static(self.fixed[k])
                        x, v, hit_k = self._respond(x, v, x_prev, h, self._const3(plane[0]),
                                                    self._const3(plane[1]), ti.Vector.zero(self.real, 3),
                                                    self.real(plane[2]), self.real(plane[3]), plane[4])
                        if hit_k:
                            hit = True
                else:
                    for k in range(self.n_planes):
                        p, u = self._motion(k, tr)
                        x, v, hit_k = self._respond(x, v, x_prev, h, p, self.plane_normal[k], u,
                                                    self.plane_friction[k], self.plane_restitution[k],
                                                    self.plane_revert[k])
                        if hit_k:
                            hit = True
        return x, v

    @ti.func
    def _const3(self, c: ti.template()):
        """A (3,) vector of Python floats as a constant of the kernel in the scene's precision (exact in f64)."""
        return ti.Vector([self.real(c[0]), self.real(c[1]), self.real(c[2])])

    @ti.func
    def _respond(self, x, v, x_prev, h, p, n, u, mu, restitution, revert):
        """One wall (point p, unit normal n, velocity u, friction mu): the step x_prev -> x of h (s) with velocity v
        against it; returns (x, v, whether the path ends behind it)."""
        d1 = (x - p).dot(n)
        hit = d1 < 0  # the path ends behind the wall: it hit it
        if hit:
            reverted = revert and (x_prev - p).dot(n) >= 0
            if reverted:
                x = x_prev
            else:
                x -= d1 * n
            v_rel = v - u
            vn = v_rel.dot(n)
            if vn < 0:
                vt = v_rel - vn * n
                dvn = -(1 + restitution) * vn
                if mu > 0:
                    vt_len = vt.norm()
                    if vt_len > 0:
                        taken = ti.min(mu * dvn / vt_len, 1.0) * vt  # Coulomb: at most mu |delta v_n|
                        vt -= taken
                        if not reverted:  # the step's slide loses the same: x ends at x_prev + h v along the wall
                            x -= h * taken
                v = u + vt - restitution * vn * n
        return x, v, hit
