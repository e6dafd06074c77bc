"""Fracture remeshing on the host (numpy only, no Taichi): a crack at a node along a plane.

A fracture event (fem.py finds them) is a node p and a unit plane normal n through p's current position.
Topology changes are rare, so they are done here on host arrays and uploaded once per step that had any
(physics/fracture/phase.py). Two modes (``fracture.remesh``):

- ``split`` (O'Brien & Hodgins 1999, section "remeshing"): every triangle incident to p whose opposite edge
  (a, b) the plane crosses at a fraction s in [snap, 1 - snap] is cut at a new node q = a + s (b - a) into
  (p, a, q) and (p, q, b), and the triangle across (a, b) is cut at the same q so the mesh stays conforming;
  q is a crack tip (not duplicated). A crossing nearer a corner than ``snap_fraction`` snaps to it (no sliver).
- ``snap``: no cut at all; the crack follows the existing edges of p's fan nearest the plane.

Then p is duplicated: each of its (possibly cut) triangles goes to the side of the plane its centroid lies on;
the negative side takes the new particle p'. No side empty -> no crack (returns an empty set).

Stable dt (DESIGN.md "Fracture keeps the time step"): a node's mass is the sum of its triangles' corner masses
(``corner_mass``, each node's mass shared among its triangles by rest area at the start). A cut child takes its
parent's corner masses times its share of the parent's area (q takes the role of the corner it replaced), and p'
takes p's corner masses of the triangles that go to it: every triangle keeps its mass per unit area, so a small
piece has a small mass and a small stiffness together and no node becomes light for its stiffness. The stiffness
per unit mass of a triangle grows as 1 / altitude^2 (kappa); a cut whose children would exceed KAPPA_GROWTH times
the uncracked mesh's worst snaps to the node instead (no sliver, no small element). Masses move between nodes
as float64 differences, so the total mass is conserved to round-off.

Rest data: each triangle keeps the 2D material frame it was born in
(``tri_uv``, the u, v of its corners); cut children take the parent's frame (q's u, v interpolated), so the
children's rest shapes tile the parent's exactly and inherit its plastic strain.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from crushfx.geometry import boundary_edges

# A cut is made only when none of its children is stiffer per unit mass than KAPPA_GROWTH times the uncracked mesh's
# worst triangle (see kappa); otherwise the crack snaps to p's edges there. 3: each element's own stable dt stays
# >= 1 / sqrt(3) = 0.58 of the uncracked mesh's, which keeps the whole mesh's >= 0.5 (tests/test_fracture.py). On a
# grid of right triangles that admits one level of cuts (a hypotenuse cut near its middle gives children at 2x, a
# leg cut near its middle 2.4-3.5x) and none of the children's children (another 2x at least).
KAPPA_GROWTH = 3.0
# Per-particle dynamic arrays the host carries through a remesh: copied for p', interpolated for q.
STATE_KEYS = ("x", "x_prev", "v", "pin_v")


def rest_frames(rest_x: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """Material coordinates (T, 3, 2) float64, m: each triangle's corners in its own orthonormal rest frame
    (origin at corner 0, u along edge 0-1, v in the plane, counter-clockwise)."""
    a, b, c = (rest_x[triangles[:, k]] for k in range(3))
    e1 = b - a
    e1 /= np.maximum(np.linalg.norm(e1, axis=1, keepdims=True), 1e-300)
    nrm = np.cross(b - a, c - a)
    e2 = np.cross(nrm, e1)
    e2 /= np.maximum(np.linalg.norm(e2, axis=1, keepdims=True), 1e-300)
    uv = np.zeros((len(triangles), 3, 2))
    for k, pt in enumerate((a, b, c)):
        d = pt - a
        uv[:, k, 0] = np.einsum("ij,ij->i", d, e1)
        uv[:, k, 1] = np.einsum("ij,ij->i", d, e2)
    return uv


def beta_area(uv: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """eq. 3: beta = [[u1 u2 u3], [v1 v2 v3], [1 1 1]]^-1 per triangle, returned as its first two columns
    (T, 3, 2) 1/m, and the rest areas (T,) m^2. Closed form (the cofactors over the determinant): column 0 is
    (v2 - v3, v3 - v1, v1 - v2) / det, column 1 (u3 - u2, u1 - u3, u2 - u1) / det, det = 2 x the signed area (a
    batched np.linalg.inv took about 1 ms per call on a 1,200-triangle sheet, four calls per fracture event)."""
    u, v = uv[:, :, 0], uv[:, :, 1]
    det = u[:, 0] * (v[:, 1] - v[:, 2]) - u[:, 1] * (v[:, 0] - v[:, 2]) + u[:, 2] * (v[:, 0] - v[:, 1])
    beta = np.empty((len(uv), 3, 2))
    beta[:, :, 0] = v[:, [1, 2, 0]] - v[:, [2, 0, 1]]
    beta[:, :, 1] = u[:, [2, 0, 1]] - u[:, [1, 2, 0]]
    with np.errstate(divide="ignore", invalid="ignore"):
        beta /= det[:, None, None]
    return beta, 0.5 * np.abs(det)


def incidence_csr(n: int, triangles: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Particle -> (3 t + corner) lists: (start (n+1,), entry (3T,)) int32, entries ascending per particle."""
    flat = triangles.reshape(-1)
    order = np.argsort(flat, kind="stable")
    start = np.zeros(n + 1, np.int64)
    np.cumsum(np.bincount(flat, minlength=n), out=start[1:])
    return start.astype(np.int32), order.astype(np.int32)


@dataclass
class Topology:
    """Host copy of what a crack changes. N particles, T triangles, V display vertices; float64 / int64.

    rest_x (N, 3) m; masses (N,) kg; triangles (T, 3); tri_uv (T, 3, 2) m; tri_plastic (T, 2, 2) and tri_plastic_acc
    (T,) or None; display_to_particle (V,); display_triangles (T, 3); particle_display (N,) a display vertex of
    each particle; origin (N,) the original particle each one descends from (-1 for crack-tip nodes q);
    parent (N,) this batch's pre-crack particle of each one (-1 for q); state: STATE_KEYS -> (N, 3) and
    "pinned" (N,) int; corner_mass (T, 3) kg, each particle's mass the sum of its corners (None: each particle's
    mass shared among its triangles by rest area on construction)."""

    rest_x: np.ndarray
    masses: np.ndarray
    triangles: np.ndarray
    tri_uv: np.ndarray
    tri_plastic: np.ndarray | None
    tri_plastic_acc: np.ndarray | None
    display_to_particle: np.ndarray
    display_triangles: np.ndarray
    particle_display: np.ndarray
    origin: np.ndarray
    parent: np.ndarray
    state: dict
    corner_mass: np.ndarray | None = None

    def __post_init__(self):
        if self.corner_mass is None:
            self.corner_mass = corner_masses(self.masses, self.triangles, rest_areas(self.tri_uv))

    @property
    def n(self) -> int:
        return len(self.rest_x)

    def _add_particle(self, rest, mass, state_row: dict, origin: int, parent: int) -> int:
        i = self.n
        self.rest_x = np.vstack([self.rest_x, rest[None]])
        self.masses = np.append(self.masses, mass)
        for key, value in state_row.items():
            self.state[key] = np.concatenate([self.state[key], np.asarray(value)[None]])
        self.origin = np.append(self.origin, origin)
        self.parent = np.append(self.parent, parent)
        self.particle_display = np.append(self.particle_display, len(self.display_to_particle))
        self.display_to_particle = np.append(self.display_to_particle, i)
        return i

    def _add_triangle(self, tri, uv, disp, src: int) -> int:
        self.triangles = np.vstack([self.triangles, np.asarray(tri)[None]])
        self.tri_uv = np.concatenate([self.tri_uv, uv[None]])
        self.display_triangles = np.vstack([self.display_triangles, np.asarray(disp)[None]])
        self.corner_mass = np.concatenate([self.corner_mass, np.zeros((1, 3))])
        if self.tri_plastic is not None:
            self.tri_plastic = np.concatenate([self.tri_plastic, self.tri_plastic[src][None]])
            self.tri_plastic_acc = np.append(self.tri_plastic_acc, self.tri_plastic_acc[src])
        return len(self.triangles) - 1

    def _edge_node(self, a: int, b: int, s: float) -> int:
        """New crack-tip particle q = a + s (b - a), massless until the cuts give it corners (``_cut``)."""
        row = {k: (1.0 - s) * self.state[k][a] + s * self.state[k][b] for k in STATE_KEYS}
        row["pinned"] = self.state["pinned"][a] & self.state["pinned"][b]
        rest = (1.0 - s) * self.rest_x[a] + s * self.rest_x[b]
        return self._add_particle(rest, 0.0, row, -1, -1)

    def _cut(self, t: int, k: int, q: int, s: float) -> tuple[int, int]:
        """Cut triangle t (corners c_0..c_2), whose edge c_k -> c_k+1 holds q at fraction s from c_k, into
        (c_k, q, c_k+2) in place and (q, c_k+1, c_k+2) appended; orientation kept. Returns (t, new index).
        The children take the parent's corner masses times their area shares s and 1 - s; q takes the role of
        c_k+1 in the first and of c_k in the second, so c_k gives q (1 - s) of its corner and c_k+1 gives s."""
        tri, uv, disp = self.triangles[t].copy(), self.tri_uv[t].copy(), self.display_triangles[t].copy()
        cm = self.corner_mass[t].copy()
        k1, k2 = (k + 1) % 3, (k + 2) % 3
        uv_q = (1.0 - s) * uv[k] + s * uv[k1]
        vq = self.particle_display[q]
        self.triangles[t] = (tri[k], q, tri[k2])
        self.tri_uv[t] = (uv[k], uv_q, uv[k2])
        self.display_triangles[t] = (disp[k], vq, disp[k2])
        new = self._add_triangle((q, tri[k1], tri[k2]), np.stack([uv_q, uv[k1], uv[k2]]), (vq, disp[k1], disp[k2]), t)
        self.corner_mass[t] = s * cm[[k, k1, k2]]
        self.corner_mass[new] = (1.0 - s) * cm[[k, k1, k2]]
        give_k, give_k1 = (1.0 - s) * cm[k], s * cm[k1]
        self.masses[tri[k]] -= give_k
        self.masses[tri[k1]] -= give_k1
        self.masses[q] += give_k + give_k1
        return t, new


def rest_areas(uv: np.ndarray) -> np.ndarray:
    d1, d2 = uv[:, 1] - uv[:, 0], uv[:, 2] - uv[:, 0]
    return 0.5 * np.abs(d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0])


def corner_masses(masses: np.ndarray, triangles: np.ndarray, areas: np.ndarray) -> np.ndarray:
    """(T, 3) kg: each particle's mass (N,) shared among its triangles' corners by rest area (T,); rows sum per
    particle to its mass."""
    total = np.zeros(len(masses))
    np.add.at(total, triangles, np.repeat(areas[:, None], 3, axis=1))
    share = areas[:, None] / np.maximum(total[triangles], 1e-300)
    return masses[triangles] * share


def kappa(uv: np.ndarray) -> np.ndarray:
    """(T,) 1/m^2: max_a |grad N_a| sum_b |grad N_b| of each triangle (T, 3, 2) in its rest frame. A triangle's
    element stiffness per unit mass (the Gershgorin term of physics/fracture/phase.py element_stability, with
    masses proportional to area) is proportional to it: 1 / altitude^2, large for slivers and small pieces."""
    beta, _area = beta_area(uv)
    grad = np.linalg.norm(beta, axis=2)
    return grad.max(axis=1) * grad.sum(axis=1)


def element_w2(topo: Topology, nodes) -> np.ndarray:
    """(len(nodes),) 1/(kg s^2) per (N/m): each node's Gershgorin term of the element stiffness without the material
    factor (physics/fracture/phase.py element_stability): sum over its triangles of area |gN_a| sum_b |gN_b| /
    sqrt(m_a m_b), from the rest frames and the current masses."""
    nodes = np.asarray(sorted(nodes), np.int64)
    tris = np.nonzero(np.isin(topo.triangles, nodes).any(axis=1))[0]
    beta, area = beta_area(topo.tri_uv[tris])
    scaled = np.linalg.norm(beta, axis=2) / np.sqrt(topo.masses[topo.triangles[tris]])
    coupling = area[:, None] * scaled * scaled.sum(axis=1, keepdims=True)
    return np.bincount(topo.triangles[tris].reshape(-1), coupling.reshape(-1), topo.n)[nodes]


def _cut_ok(topo: Topology, t: int, k: int, s: float, max_kappa: float) -> bool:
    """Whether cutting triangle t's edge k -> k+1 at s leaves both children within ``max_kappa``."""
    uv = topo.tri_uv[t]
    k1, k2 = (k + 1) % 3, (k + 2) % 3
    uv_q = (1.0 - s) * uv[k] + s * uv[k1]
    children = np.stack([np.stack([uv[k], uv_q, uv[k2]]), np.stack([uv_q, uv[k1], uv[k2]])])
    return bool(np.all(kappa(children) <= max_kappa))


def _cut_fits(topo: Topology, t: int, k: int, a: int, b: int, s: float, max_kappa: float) -> bool:
    """_cut_ok for triangle t (edge a -> b at s) and for every triangle across edge (a, b)."""
    if not np.isfinite(max_kappa):
        return True
    if not _cut_ok(topo, t, k, s, max_kappa):
        return False
    across = np.nonzero((topo.triangles == a).any(axis=1) & (topo.triangles == b).any(axis=1))[0]
    for u in across:
        tri = topo.triangles[u]
        ka, kb = int(np.nonzero(tri == a)[0][0]), int(np.nonzero(tri == b)[0][0])
        forward = (ka + 1) % 3 == kb
        if u != t and not _cut_ok(topo, int(u), ka if forward else kb, s if forward else 1.0 - s, max_kappa):
            return False
    return True


def crack_node(topo: Topology, p: int, normal: np.ndarray, split: bool, snap: float,
               max_kappa: float = np.inf) -> set:
    """Crack particle p along the plane through its current position with unit ``normal`` (3,). A cut whose
    children (in p's triangle or the one across the cut edge) would exceed ``max_kappa`` (1/m^2, see kappa)
    snaps to p's edges instead.

    Returns the set of particles of every triangle changed or made (empty: nothing cracked, nothing changed)."""
    n = np.asarray(normal, float) / max(float(np.linalg.norm(normal)), 1e-300)
    x = topo.state["x"]
    inc = np.nonzero((topo.triangles == p).any(axis=1))[0]
    if len(inc) < 2:
        return set()
    sides, cuts = [], []
    for t in inc:
        k = int(np.nonzero(topo.triangles[t] == p)[0][0])
        a, b = int(topo.triangles[t][(k + 1) % 3]), int(topo.triangles[t][(k + 2) % 3])
        da, db = float(n @ (x[a] - x[p])), float(n @ (x[b] - x[p]))
        if split and da * db < 0.0:
            s = da / (da - db)
            if snap <= s <= 1.0 - snap and _cut_fits(topo, int(t), (k + 1) % 3, a, b, s, max_kappa):
                cuts.append((int(t), (k + 1) % 3, a, b, s, da > 0.0))
                continue
        sides.append((int(t), da + db >= 0.0))  # the centroid's side: n . (c - x_p) = (da + db) / 3
    if not cuts and len({side for _t, side in sides}) < 2:
        return set()
    touched = {p}
    for t, k, a, b, s, a_positive in cuts:
        q = topo._edge_node(a, b, s)
        across = np.nonzero((topo.triangles == a).any(axis=1) & (topo.triangles == b).any(axis=1))[0]
        first, second = topo._cut(t, k, q, s)  # (p, a, q) stays at t, (q, b, p) appended
        sides += [(first, a_positive), (second, not a_positive)]
        for u in across:
            if u == t:
                continue
            tri = topo.triangles[u]
            ka = int(np.nonzero(tri == a)[0][0])
            kb = int(np.nonzero(tri == b)[0][0])
            if (ka + 1) % 3 == kb:  # the edge runs a -> b in u
                topo._cut(int(u), ka, q, s)
            else:  # b -> a
                topo._cut(int(u), kb, q, 1.0 - s)
            touched.update(tri.tolist() + topo.triangles[u].tolist())
        touched.update((a, b, q))
    neg = [t for t, positive in sides if not positive]
    pos = [t for t, positive in sides if positive]
    m_neg = float(sum(topo.corner_mass[t][topo.triangles[t] == p].sum() for t in neg))  # p's corners that go to p'
    row = {k: topo.state[k][p].copy() for k in STATE_KEYS}
    row["pinned"] = topo.state["pinned"][p]
    p2 = topo._add_particle(topo.rest_x[p].copy(), m_neg, row, topo.origin[p], p)
    topo.masses[p] -= m_neg
    vp2 = topo.particle_display[p2]
    for t in neg:
        corner = topo.triangles[t] == p
        topo.triangles[t][corner] = p2
        topo.display_triangles[t][corner] = vp2
    for t in neg + pos:
        touched.update(topo.triangles[t].tolist())
    touched.add(p2)
    return touched


def crack_particles(topo: Topology, original_boundary: np.ndarray) -> np.ndarray:
    """(N,) int32: 1 on the endpoints of boundary edges that were not on the original mesh's boundary (the crack
    edges); ``original_boundary`` are sorted int64 keys i * N0 + j of the original boundary edges (i < j)."""
    be = boundary_edges(topo.triangles)
    flag = np.zeros(topo.n, np.int32)
    if len(be) == 0:
        return flag
    o = topo.origin[be]
    n0 = int(topo.origin.max()) + 1 if topo.n else 1
    lo, hi = np.minimum(o[:, 0], o[:, 1]), np.maximum(o[:, 0], o[:, 1])
    keys = lo * n0 + hi
    is_new = (lo < 0) | ~np.isin(keys, original_boundary)
    flag[be[is_new].reshape(-1)] = 1
    return flag


def boundary_keys(triangles: np.ndarray, n0: int) -> np.ndarray:
    be = boundary_edges(triangles)
    return np.sort(be[:, 0] * n0 + be[:, 1]) if len(be) else np.zeros(0, np.int64)


def inherit_springs(new_springs: np.ndarray, parent: np.ndarray, old_springs: np.ndarray) -> np.ndarray:
    """For each new spring (S', 2), the index of the old spring between the same pre-crack particles, or -1."""
    if len(old_springs) == 0 or len(new_springs) == 0:
        return np.full(len(new_springs), -1, np.int64)
    big = int(max(parent.max(), old_springs.max())) + 2
    pa, pb = parent[new_springs[:, 0]], parent[new_springs[:, 1]]
    lo, hi = np.minimum(pa, pb), np.maximum(pa, pb)
    keys = lo * big + hi
    old_keys = np.minimum(old_springs[:, 0], old_springs[:, 1]) * big + np.maximum(old_springs[:, 0], old_springs[:, 1])
    order = np.argsort(old_keys)
    sk = old_keys[order]
    pos = np.clip(np.searchsorted(sk, keys), 0, len(sk) - 1)
    return np.where((sk[pos] == keys) & (lo >= 0), order[pos], -1)
