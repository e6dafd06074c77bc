"""The fracture phase: O'Brien-Hodgins element forces every step, remeshing when a node cracks.

Built only when ``fracture.enabled``; a scene without it allocates none of this and launches none of its kernels
(the integrator's ``extra_force`` switch is compiled out). With ``fracture.toughness = inf`` the elements are an
elastic membrane that never cracks (a configured notch is still cut, and with ``plasticity.enabled`` the elements
still yield): the crack test (bounds, split, separation tensor, events) is compiled out of every kernel, its
per-node and per-corner fields shrink to one slot, and ``remesh()`` reads nothing back. Per step:

1. ``forces()`` (before integrating): one kernel computes every triangle's forces (physics/fracture/fem.py, eqs. 1-16),
   gathers them per particle into ``particle_force`` (the integrator adds it: the stress that cracks is the
   stress that moves), builds each node's separation tensor (eq. 17) and writes nodes whose largest eigenvalue
   exceeds ``fracture.toughness`` into a bounded event buffer.
2. ``remesh()`` (after the walls): reads the 0-D event counter; when non-zero, downloads the live state once,
   cracks up to ``fracture.max_events_per_step`` nodes in numpy (physics/fracture/remesh.py, largest eigenvalue first,
   skipping nodes next to one already cracked this step; they are seen again next step), rebuilds springs (cut
   across the crack: ring springs are re-derived from the cracked triangles, keeping the rest length and
   plastic state of every spring that survives), both CSR adjacencies, masses and the display mesh, and uploads
   them into the preallocated capacity (every field in one launch, a physics/fields.py FieldWriter).
   Running out of capacity raises ConfigError naming the key to raise.

Capacity: the Model and State are allocated with ``fracture.max_new_particles`` / ``max_new_triangles`` headroom
(springs: the mesh's springs per particle, doubled, times the particle headroom). Slots past the live counts are
inert: zero mass and inverse mass, pinned at rest, springs (0, 0) of zero length, triangles of zero area. The
live counts are the host-side ``BodyArrays`` (mutated in place, so ``Simulation.arrays`` and ``Solver.arrays``
follow), which is what ``sim.positions()``, ``sim.mesh()`` and the view read.
"""

import copy
import math

import numpy as np

from crushfx.builder import BodyArrays, spring_stiffness
from crushfx.config import Config, Remesh
from crushfx.errors import ConfigError, MeshError
from crushfx.geometry import ring_springs
from crushfx.physics.fields import FieldWriter
from crushfx.physics.fracture import remesh, transfer
from crushfx.physics.fracture.fem import ElementForces

# A split crack whose nodes' element stiffness per mass (remesh.element_w2) would exceed the uncracked mesh's worst
# node's by 1 / MIN_DT_SHARE is made as a snap crack instead, and a snap crack that would is not made (its node is
# retried after the cooldown): the stable dt then stays >= MIN_DT_SHARE of the uncracked mesh's even where the
# viscous term limits it (dt ~ 2 / g scales as 1 / the term; 1 / sqrt where stiffness limits). DESIGN.md "Fracture
# keeps the time step"; remesh.py.
MIN_DT_SHARE = 0.6
COOLDOWN_STEPS = 10  # a candidate whose fan could not be separated is not retried for this many steps


def capacity(cfg: Config, arrays: BodyArrays) -> tuple[int, int, int]:
    """(particles, springs, triangles) to allocate for a body that may fracture."""
    fc = cfg.fracture
    n, s, t = arrays.n_particles, arrays.n_springs, len(arrays.triangles)
    per_particle = math.ceil(2.0 * s / max(n, 1))
    return n + fc.max_new_particles, s + per_particle * fc.max_new_particles + 8, t + fc.max_new_triangles


def element_stability(arrays: BodyArrays, cfg: Config, uv: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Per-particle Gershgorin terms (w2 (N,) 1/s^2, g (N,) 1/s) of the element forces for the explicit stable dt.

    Linearised at rest, a triangle's stiffness block between corners a, b is bounded by area (lambda + 2 mu)
    |grad N_a| |grad N_b| and its viscous block by area (phi + 2 psi) |grad N_a| |grad N_b| (grad N = rows of beta);
    with the mass scaling of the spring bound, w2_a = sum area (lambda + 2 mu) |gN_a| |gN_b| / sqrt(m_a m_b). St
    Venant-Kirchhoff stiffens in tension: at a stretch 1 + e the tangent stiffness grows by about (3 (1+e)^2 - 1)/2
    and the viscous term by (1+e)^2; both factors are taken at e = springs.max_strain (the strain the scene
    allows), so the bound still holds for a sheet pulled that far. ``uv``: the triangles' rest frames (T, 3, 2)
    when known (the remesher's Topology.tri_uv, what the elements use), else derived from the rest positions."""
    fc = cfg.fracture
    uv = remesh.rest_frames(arrays.positions, arrays.triangles) if uv is None else uv
    beta, area = remesh.beta_area(uv)
    grad = np.linalg.norm(beta, axis=2)  # (T, 3): |grad N_a|
    m = arrays.masses[arrays.triangles]  # (T, 3)
    scaled = grad / np.sqrt(m)
    coupling = scaled * scaled.sum(axis=1, keepdims=True)  # |gN_a| / sqrt(m_a) * sum_b |gN_b| / sqrt(m_b)
    stretch2 = (1.0 + cfg.springs.max_strain) ** 2
    n, corners = arrays.n_particles, arrays.triangles.reshape(-1)
    w2 = np.bincount(corners, (area[:, None] * (fc.lam + 2 * fc.mu) * 0.5 * (3 * stretch2 - 1) * coupling).ravel(), n)
    g = np.bincount(corners, (area[:, None] * (fc.phi + 2 * fc.psi) * stretch2 * coupling).ravel(), n)
    return w2, g


class Fracture:
    """Owns the element fields and the host topology of a fracturing body; see the module docstring."""

    def __init__(self, cfg: Config, arrays: BodyArrays, model, state):
        if len(arrays.triangles) == 0:
            raise MeshError("fracture.enabled: the body has no triangles to crack")
        self.cfg, self.fc = cfg, cfg.fracture
        self.arrays, self.model, self.state = arrays, model, state
        self.original = copy.deepcopy(arrays)
        self.ring_springs = bool(arrays.n_springs) and bool(np.all(arrays.spring_ring > 0))
        self.n_cap, self.s_cap, self.t_cap = model.n_particles, model.n_springs, model.n_triangles
        buffer = max(64, 4 * self.fc.max_events_per_step)
        self.elements = ElementForces(model.real, self.n_cap, self.t_cap, buffer, cfg.plasticity.enabled,
                                      cfg.solver.deterministic, self.fc.cracks)
        self.n0 = arrays.n_particles
        self.original_boundary = remesh.boundary_keys(arrays.triangles, self.n0)
        # cuts stay within this stiffness per unit mass (remesh.kappa): the uncracked mesh's worst, times the growth
        self.max_kappa = remesh.KAPPA_GROWTH * float(remesh.kappa(remesh.rest_frames(arrays.positions,
                                                                                     arrays.triangles)).max())
        self.fractures = 0  # nodes cracked so far
        self.version = 0  # bumps at every topology change (the view rebuilds its buffers)
        self.n_steps = 0
        self._cooldown: dict[int, int] = {}
        self._writers: dict[tuple, FieldWriter] = {}  # by the ids of their fields (_write)
        self._reset_topology()
        # no crack takes a node past this: the uncracked nodes' largest element term, / MIN_DT_SHARE
        self.max_w2 = float(remesh.element_w2(self.topo, range(self.topo.n)).max()) / MIN_DT_SHARE
        self._notch()
        # compile the host copies of a cracking step now rather than in the first one: the event rows, and the
        # download and upload of a remesh (the same values back: nothing changes on the device)
        if self.elements.cracks:
            self.elements.events()
        self._download()
        self._upload_all(self._old_rest, self._old_plastic)

    def destroy(self) -> None:
        self.elements.fields.destroy()

    @property
    def fields(self):
        return self.elements.fields

    # -- set-up -------------------------------------------------------------------------------------
    def _reset_topology(self) -> None:
        a = self.arrays
        uv = remesh.rest_frames(a.positions, a.triangles)
        plastic = self.cfg.plasticity.enabled
        particle_display = np.zeros(a.n_particles, np.int64)
        particle_display[a.display_to_particle[::-1]] = np.arange(len(a.display_to_particle))[::-1]
        self.topo = remesh.Topology(
            rest_x=a.positions.copy(), masses=a.masses.copy(), triangles=a.triangles.copy(), tri_uv=uv,
            tri_plastic=np.zeros((len(uv), 2, 2)) if plastic else None,
            tri_plastic_acc=np.zeros(len(uv)) if plastic else None,
            display_to_particle=a.display_to_particle.copy(), display_triangles=a.display_triangles.copy(),
            particle_display=particle_display, origin=np.arange(a.n_particles), parent=np.arange(a.n_particles),
            state={})
        self.spring_l0 = a.rest_lengths.copy()
        self.crack = np.zeros(a.n_particles, np.int32)
        self._upload_elements()  # (the headroom past the live particles is pinned by State.reset)

    def reset(self) -> None:
        """Back to the uncracked body: arrays, model and state (headroom pinned)."""
        o = self.original
        for name in ("positions", "masses", "springs", "spring_ring", "rest_lengths", "stiffness", "triangles",
                     "display_to_particle", "display_triangles"):
            setattr(self.arrays, name, getattr(o, name).copy())
        self.fractures, self.n_steps, self._cooldown = 0, 0, {}
        self._upload_model()
        self.state.reset(self.arrays)
        self._reset_topology()
        self._notch()
        self.version += 1

    def _notch(self) -> None:
        """``fracture.notch_from`` -> ``notch_to``: crack the free nodes nearest the segment (sampled at half the
        mean edge length) along ``notch_normal`` before the first step: a flaw where a tear starts. Pinned nodes are
        skipped, the config's pins among them (they are in the state the build writes before this phase)."""
        fc = self.fc
        a, b = np.asarray(fc.notch_from), np.asarray(fc.notch_to)
        if np.array_equal(a, b):
            return
        self._download()
        x, free = self.topo.rest_x, self.topo.state["pinned"] == 0
        edges = x[self.arrays.triangles[:, 1]] - x[self.arrays.triangles[:, 0]]
        h = 0.5 * float(np.mean(np.linalg.norm(edges, axis=1)))
        nodes = []
        for t in np.linspace(0.0, 1.0, max(2, int(np.linalg.norm(b - a) / h) + 1)):
            d = np.linalg.norm(x[: self.n0] - (a + t * (b - a)), axis=1)
            d[~free[: self.n0]] = np.inf
            nodes.append(int(np.argmin(d)))
        for p in dict.fromkeys(nodes):  # in order, each once
            self._crack(p, np.asarray(fc.notch_normal, float), self.fc.remesh is Remesh.SPLIT)
        self._commit()

    # -- per step -----------------------------------------------------------------------------------
    def forces(self) -> None:
        """Element forces into ``elements.particle_force`` and crack candidates into the event buffer."""
        fc, pc = self.fc, self.cfg.plasticity
        self.elements.compute(self.model, self.state, fc.lam, fc.mu, fc.phi, fc.psi, fc.toughness,
                              pc.yield_strain, pc.hardening)

    def remesh(self, steps: int = 1, candidates: int | None = None) -> bool:
        """Crack the candidate nodes of the last step (``steps`` solver steps since the last call; ``candidates``:
        how many it found, when the caller has that count, else ``elements.event_count`` is read); True when the
        topology changed."""
        self.n_steps += steps
        if not self.elements.cracks:
            return False
        if candidates is None:
            candidates = int(self.elements.event_count[None])
        if candidates == 0:
            return False
        _count, ev = self.elements.events(candidates)
        order = np.lexsort((ev["node"], -ev["value"]))
        ready = [int(i) for i in order if self._cooldown.get(int(ev["node"][i]), -1) < self.n_steps]
        if not ready:
            return False
        self._download()
        touched: set = set()
        cracked = 0
        split = self.fc.remesh is Remesh.SPLIT
        for i in ready:
            if cracked >= self.fc.max_events_per_step:
                break
            p = int(ev["node"][i])
            if p in touched:
                continue
            changed = self._crack(p, ev["normal"][i], split)
            if not changed:
                self._cooldown[p] = self.n_steps + COOLDOWN_STEPS
                continue
            cracked += 1
            touched |= changed
            if ev["value2"][i] > self.fc.toughness:  # a second plane (eq. 17's second eigenvalue): both halves
                for node in (p, self.topo.n - 1):
                    touched |= self._crack(node, ev["normal2"][i], split)
        if cracked == 0:
            return False
        self.fractures += cracked
        self._commit()
        return True

    def _crack(self, p: int, normal, split: bool) -> set:
        if self.topo.n + 3 > self.n_cap:
            raise ConfigError(f"fracture.max_new_particles = {self.fc.max_new_particles} is used up after "
                              f"{self.fractures} fractures; raise it")
        if len(self.topo.triangles) + 4 > self.t_cap:
            raise ConfigError(f"fracture.max_new_triangles = {self.fc.max_new_triangles} is used up after "
                              f"{self.fractures} fractures; raise it")
        before = copy.deepcopy(self.topo)
        changed = remesh.crack_node(self.topo, p, normal, split, self.fc.snap_fraction, self.max_kappa)
        if split and changed and remesh.element_w2(self.topo, changed).max() > self.max_w2:
            self.topo = copy.deepcopy(before)  # the cut would lower the stable dt too far: along p's edges instead
            changed = remesh.crack_node(self.topo, p, normal, False, self.fc.snap_fraction)
        if changed and remesh.element_w2(self.topo, changed).max() > self.max_w2:
            self.topo = before  # a piece too light for its stiffness would break off: not here (cooldown)
            changed = set()
        return changed

    # -- host <-> device (only in a step that cracked) ------------------------------------------------
    def _download(self) -> None:
        """The live state, rest lengths and plastic strains to the host (physics/fracture/transfer.py: a few
        launches, live rows only)."""
        n, st, s = self.topo.n, self.state, self.arrays.n_springs
        rows = [(st.particle_x, n), (st.particle_x_prev, n), (st.particle_v, n), (st.particle_pin_velocity, n),
                (st.particle_pinned, n), (st.spring_rest_length, s), (st.spring_plastic_strain, s)]
        if self.topo.tri_plastic is not None:
            t = len(self.topo.triangles)
            rows += [(self.elements.tri_plastic, t), (self.elements.tri_plastic_acc, t)]
        got = transfer.download(rows)
        x, x_prev, v, pin_v, pinned, self._old_rest, self._old_plastic = got[:7]
        self.topo.state = {"x": x, "x_prev": x_prev, "v": v, "pin_v": pin_v, "pinned": pinned.astype(np.int64)}
        self.topo.parent = np.arange(n)
        self._old_springs = self.arrays.springs.copy()
        if self.topo.tri_plastic is not None:
            self.topo.tri_plastic, self.topo.tri_plastic_acc = got[7:]

    def _commit(self) -> None:
        """New topology -> BodyArrays (in place) -> every field it feeds."""
        topo, a = self.topo, self.arrays
        springs, ring, rest, plastic, l0 = self._new_springs()
        if len(springs) > self.s_cap:
            raise ConfigError(f"fracture.max_new_particles = {self.fc.max_new_particles}: the spring headroom "
                              f"({self.s_cap}) is used up after {self.fractures} fractures; raise it")
        a.positions, a.masses, a.triangles = topo.rest_x.copy(), topo.masses.copy(), topo.triangles.copy()
        a.springs, a.spring_ring, a.rest_lengths = springs, ring, l0
        a.stiffness = spring_stiffness(self.cfg, ring) if self.ring_springs else self._old_stiffness(springs)
        a.display_to_particle, a.display_triangles = topo.display_to_particle.copy(), topo.display_triangles.copy()
        self.spring_l0 = l0
        self.crack = remesh.crack_particles(topo, self.original_boundary)
        self._upload_all(rest, plastic)
        self.version += 1

    def _upload_all(self, rest: np.ndarray, plastic: np.ndarray) -> None:
        """Every field a crack changes, from ``arrays``, ``topo`` and the springs' rest lengths and plastic strains
        (S,): model, state and element rows in one launch, the padding past them inert."""
        topo, st = self.topo, self.state
        self._write([(f, arr, fill) for f, arr, _dtype, fill in self.model.upload_rows(self.arrays)]
                    + [(st.particle_x, topo.state["x"], 0), (st.particle_x_prev, topo.state["x_prev"], 0),
                       (st.particle_v, topo.state["v"], 0), (st.particle_pin_velocity, topo.state["pin_v"], 0),
                       (st.particle_pinned, topo.state["pinned"], 1), (st.spring_rest_length, rest, 0),
                       (st.spring_plastic_strain, plastic, 0)]
                    + self._element_rows())

    def _write(self, rows: list) -> None:
        """rows: (field, array, fill): each field's first len(array) rows, ``fill`` past them, in one launch. One
        FieldWriter per list of fields (a remesh always sends the same list), compiled at its first write: the
        phase's build writes each list once, so no cracking step compiles."""
        key = tuple(id(f) for f, _, _ in rows)
        if key not in self._writers:
            self._writers[key] = FieldWriter([f for f, _, _ in rows])
        self._writers[key].write([(np.asarray(a), fill) for _, a, fill in rows])

    def _old_stiffness(self, springs: np.ndarray) -> np.ndarray:
        idx = remesh.inherit_springs(springs, self.topo.parent, self._old_springs)
        return np.where(idx >= 0, self.arrays.stiffness[np.maximum(idx, 0)], self.cfg.springs.stiffness)

    def _new_springs(self):
        """(springs (S', 2), ring (S',), Lr (S',), plastic strain (S',), L0 (S',)) after the cracks of this step."""
        topo = self.topo
        if self.ring_springs:
            springs, ring = ring_springs(topo.n, topo.triangles, self.cfg.springs.bending_rings)
            springs, ring = springs.astype(np.int64), ring.astype(np.int64)
        else:  # user-given springs: an end on a duplicated node follows the side the other end is on
            springs, ring = self._remap_user_springs(), self.arrays.spring_ring.copy()
        idx = remesh.inherit_springs(springs, topo.parent, self._old_springs)
        fresh = np.linalg.norm(topo.rest_x[springs[:, 1]] - topo.rest_x[springs[:, 0]], axis=1) if len(springs) \
            else np.zeros(0)
        keep = idx >= 0
        j = np.maximum(idx, 0)
        l0 = np.where(keep, self.spring_l0[j] if len(self.spring_l0) else 0.0, fresh)
        rest = np.where(keep, self._old_rest[j] if len(self._old_rest) else 0.0, fresh)
        plastic = np.where(keep, self._old_plastic[j] if len(self._old_plastic) else 0.0, 0.0)
        return springs, ring, rest, plastic, l0

    def _remap_user_springs(self) -> np.ndarray:
        topo = self.topo
        springs = self._old_springs.copy()
        for child in np.nonzero(topo.parent[: topo.n] != np.arange(topo.n))[0]:
            p = topo.parent[child]
            if p < 0:
                continue
            tri_of_child = np.unique(topo.triangles[(topo.triangles == child).any(axis=1)])
            for end in (0, 1):
                hit = (springs[:, end] == p) & np.isin(springs[:, 1 - end], tri_of_child)
                springs[hit, end] = child
        return np.sort(springs, axis=1)

    def _upload_model(self) -> None:
        self.model.upload(self.arrays)

    def _upload_elements(self) -> None:
        self._write(self._element_rows())

    def _element_rows(self) -> list:
        """(field, array, fill) of the element data: rest shapes, areas, the incidence CSR, crack flags, and the
        live counts the kernels loop over (0-D fields, written in the same launch)."""
        topo, e = self.topo, self.elements
        beta, area = remesh.beta_area(topo.tri_uv)
        start, entry = remesh.incidence_csr(topo.n, topo.triangles)
        scale = 0.5 * area[:, None] * np.linalg.norm(beta, axis=2)  # (T, 3): (area / 2) |beta_k|
        rows = [(e.tri_beta, beta, 0), (e.tri_area, area, 0), (e.tri_corner_scale, scale, 0),
                (e.inc_start, start, start[-1]),
                (e.inc_entry, entry, 0), (e.particle_crack, self.crack, 0), (e.live_triangles, len(topo.triangles), 0),
                (e.live_particles, topo.n, 0), (e.live_springs, self.arrays.n_springs, 0)]
        if topo.tri_plastic is not None:
            rows += [(e.tri_plastic, topo.tri_plastic, 0), (e.tri_plastic_acc, topo.tri_plastic_acc, 0)]
        return rows

    # -- queries ------------------------------------------------------------------------------------
    def crack_particles(self) -> np.ndarray:
        """Indices of the particles on a crack edge."""
        return np.nonzero(self.crack)[0]
