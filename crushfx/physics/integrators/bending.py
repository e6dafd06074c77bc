"""Dihedral-angle bending constraints for xpbd, with a plastic rest angle (``springs.dihedral_stiffness`` > 0).

Each interior edge (x3, x4) shared by triangles (x1, x3, x4) and (x2, x4, x3) is a hinge with the signed angle

    theta = atan2((n1^ x n2^) . e^, n1^ . n2^),   n1 = (x1 - x3) x (x1 - x4),  n2 = (x2 - x4) x (x2 - x3),  e = x4 - x3

(0 when flat). Its gradients are Bridson et al. 2003's (grad theta = -u, checked against finite differences):
    u1 = |e| n1 / |n1|^2,  u2 = |e| n2 / |n2|^2,
    u3 = (x1 - x4).e / |e| n1 / |n1|^2 + (x2 - x4).e / |e| n2 / |n2|^2,
    u4 = -(x1 - x3).e / |e| n1 / |n1|^2 - (x2 - x3).e / |e| n2 / |n2|^2.
XPBD constraint C = theta - theta_r (wrapped to [-pi, pi]), compliance 1 / k_b (k_b in N m / rad: energy
1/2 k_b C^2), a dashpot c_b (N m s / rad) as for the springs: gamma = c_b / (k_b h) (XPBD eq. 26).
Plasticity with the springs' keys, the angle change in radians as the strain: past
ey = yield_strain + hardening * p the rest angle moves so that |theta - theta_r| = ey exactly (p += that move):
    delta = (|e| - yield - h p) / (1 + h).
"""


import numpy as np
import taichi as ti

from crushfx.physics.fields import FieldGroup, write_fields
from crushfx.physics.fracture.remesh import inherit_springs


def hinges(triangles: np.ndarray) -> np.ndarray:
    """(B, 4) int64 [x1, x2, x3, x4] for every edge shared by exactly two triangles (x1, x2 opposite)."""
    tri = np.asarray(triangles, np.int64).reshape(-1, 3)
    if len(tri) == 0:
        return np.zeros((0, 4), np.int64)
    edges = np.concatenate([tri[:, [1, 2]], tri[:, [2, 0]], tri[:, [0, 1]]])
    opposite = np.concatenate([tri[:, 0], tri[:, 1], tri[:, 2]])
    key = np.sort(edges, axis=1)
    order = np.lexsort((key[:, 1], key[:, 0]))
    key, edges, opposite = key[order], edges[order], opposite[order]
    same = np.all(key[1:] == key[:-1], axis=1)
    first = np.nonzero(same)[0]
    # exactly two: not part of a run of three or more (non-manifold edges get no hinge)
    ok = np.ones(len(first), bool)
    ok &= ~np.isin(first - 1, first) & ~np.isin(first + 1, first)
    first = first[ok]
    a, b = first, first + 1
    return np.stack([opposite[a], opposite[b], edges[a, 0], edges[a, 1]], axis=1)


def hinge_angles(x: np.ndarray, h: np.ndarray) -> np.ndarray:
    """(B,) signed dihedral angles (rad) of hinges h (B, 4) at positions x (N, 3) (the formula above)."""
    x1, x2, x3, x4 = (x[h[:, k]] for k in range(4))
    n1 = np.cross(x1 - x3, x1 - x4)
    n2 = np.cross(x2 - x4, x2 - x3)
    e = x4 - x3
    n1 /= np.maximum(np.linalg.norm(n1, axis=1, keepdims=True), 1e-30)
    n2 /= np.maximum(np.linalg.norm(n2, axis=1, keepdims=True), 1e-30)
    e /= np.maximum(np.linalg.norm(e, axis=1, keepdims=True), 1e-30)
    return np.arctan2(np.einsum("ij,ij->i", np.cross(n1, n2), e), np.einsum("ij,ij->i", n1, n2))


@ti.data_oriented
class Bending:
    """The hinges of a body in fields: indices (B, 4), rest angle theta_r (B,) rad, its accumulated plastic
    change p (B,) rad; ``stiffness`` k_b N m / rad."""

    def __init__(self, triangles: np.ndarray, positions: np.ndarray, stiffness: float, damping: float, real,
                 capacity: int | None = None, uploads=None):
        """``capacity``: hinge slots for a body that fractures (``rebuild`` after each remesh; the loops then run
        over a live count, physics/fracture/xpbd_frame.py); None: sized exactly to the mesh's hinges."""
        self.hinges = hinges(triangles)
        self.hinges0 = self.hinges
        self.rest0 = hinge_angles(np.asarray(positions, np.float64), self.hinges)
        self.n = len(self.hinges)
        self.cap = max(self.n, capacity or 0)
        self.stiffness, self.damping = float(stiffness), float(damping)
        self.real = real
        g = self.fields = FieldGroup()
        self.idx = g.vector(4, ti.i32, self.cap)
        self.rest = g.scalar(real, self.cap)
        self.plastic = g.scalar(real, self.cap)
        g.finalize()
        self._writer = None  # made at the first write that is not queued
        self.reset(uploads)

    def reset(self, uploads=None) -> None:
        """The mesh's hinges at their rest angles, no plastic change (``uploads``: queued there, physics/fields.py)."""
        self.hinges, self.n = self.hinges0, len(self.hinges0)
        self._upload(self.rest0, np.zeros(self.n), uploads)

    def _upload(self, rest: np.ndarray, plastic: np.ndarray, uploads=None) -> None:
        self._writer = write_fields([self.idx, self.rest, self.plastic], [self.hinges, rest, plastic], uploads,
                                     self._writer)

    def rebuild(self, triangles: np.ndarray, rest_positions: np.ndarray, parent: np.ndarray) -> None:
        """The hinges of a remeshed body (fracture): every hinge whose edge joins the same pre-crack particles
        (``parent`` (N,), -1 for new ones) as an old hinge keeps that hinge's rest angle and plastic change; a new
        one (a cut edge) starts at its angle in ``rest_positions`` (N, 3) m. Raises ValueError past the capacity."""
        new = hinges(triangles)
        if len(new) > self.cap:
            raise ValueError(f"bending: {len(new)} hinges exceed the capacity {self.cap}")
        rest, plastic = self.angles()
        idx = inherit_springs(new[:, 2:], parent, self.hinges[:, 2:]) if len(new) else np.zeros(0, np.int64)
        keep, j = idx >= 0, np.maximum(idx, 0)
        fresh = hinge_angles(np.asarray(rest_positions, np.float64), new)
        self.hinges, self.n = new, len(new)
        self._upload(np.where(keep, rest[j] if len(rest) else 0.0, fresh),
                     np.where(keep, plastic[j] if len(plastic) else 0.0, 0.0))

    def angles(self) -> tuple[np.ndarray, np.ndarray]:
        """Host copies: (rest angles (B,), accumulated plastic angle change (B,)), rad."""
        return self.rest.to_numpy()[: self.n].astype(np.float64), self.plastic.to_numpy()[: self.n].astype(np.float64)

    @ti.func
    def _geometry(self, state: ti.template(), b):
        """(theta, gradients g1..g4 of theta, ok) of hinge b."""
        q = self.idx[b]
        x1, x2, x3, x4 = state.particle_x[q[0]], state.particle_x[q[1]], state.particle_x[q[2]], state.particle_x[q[3]]
        n1 = (x1 - x3).cross(x1 - x4)
        n2 = (x2 - x4).cross(x2 - x3)
        e = x4 - x3
        el, l1, l2 = e.norm(), n1.norm_sqr(), n2.norm_sqr()
        theta = ti.cast(0.0, self.real)
        g1, g2, g3, g4 = n1 * 0, n1 * 0, n1 * 0, n1 * 0
        ok = el > 1e-12 and l1 > 1e-24 and l2 > 1e-24
        if ok:
            a1, a2 = n1 / l1, n2 / l2
            theta = ti.atan2((n1.cross(n2)).dot(e) / (ti.sqrt(l1 * l2) * el), n1.dot(n2) / ti.sqrt(l1 * l2))
            g1, g2 = -el * a1, -el * a2
            g3 = -((x1 - x4).dot(e) / el * a1 + (x2 - x4).dot(e) / el * a2)
            g4 = (x1 - x3).dot(e) / el * a1 + (x2 - x3).dot(e) / el * a2
        return theta, g1, g2, g3, g4, ok

    @ti.func
    def _wrap(self, c):
        if c > np.pi:
            c -= 2 * np.pi
        elif c < -np.pi:
            c += 2 * np.pi
        return c

    @ti.func
    def solve(self, model: ti.template(), state: ti.template(), b, h, kb, cb):
        """One XPBD projection of hinge b (compliance 1 / kb, dashpot cb; one pass: lambda starts at 0)."""
        theta, g1, g2, g3, g4, ok = self._geometry(state, b)
        q = self.idx[b]
        w = ti.Vector([model.particle_inv_mass[q[k]] * (1 - state.particle_pinned[q[k]]) for k in ti.static(range(4))])
        denom = w[0] * g1.norm_sqr() + w[1] * g2.norm_sqr() + w[2] * g3.norm_sqr() + w[3] * g4.norm_sqr()
        if ok and denom > 1e-30 and kb > 0:
            c = self._wrap(theta - self.rest[b])
            gamma = cb / (kb * h)
            motion = (g1.dot(state.particle_x[q[0]] - state.particle_x_prev[q[0]])
                      + g2.dot(state.particle_x[q[1]] - state.particle_x_prev[q[1]])
                      + g3.dot(state.particle_x[q[2]] - state.particle_x_prev[q[2]])
                      + g4.dot(state.particle_x[q[3]] - state.particle_x_prev[q[3]]))
            dl = (-c - gamma * motion) / ((1 + gamma) * denom + 1.0 / (kb * h * h))
            state.particle_x[q[0]] += w[0] * dl * g1
            state.particle_x[q[1]] += w[1] * dl * g2
            state.particle_x[q[2]] += w[2] * dl * g3
            state.particle_x[q[3]] += w[3] * dl * g4

    @ti.func
    def yield_hinge(self, state: ti.template(), b, y, hard):
        """Plastic rest angle: past ey = y + hard p, theta_r moves so that |theta - theta_r| = ey."""
        theta, _g1, _g2, _g3, _g4, ok = self._geometry(state, b)
        if ok:
            e = self._wrap(theta - self.rest[b])
            p = self.plastic[b]
            ey = y + hard * p
            if ti.abs(e) > ey:
                delta = (ti.abs(e) - y - hard * p) / (1 + hard)
                self.rest[b] = self._wrap(self.rest[b] + ti.math.sign(e) * delta)
                self.plastic[b] = p + delta
