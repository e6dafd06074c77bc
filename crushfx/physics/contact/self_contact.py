"""Self-contact of the body's surface: no two non-adjacent triangles ever come to intersect, at any speed.

Contact distance d (``contact.thickness``), query radius R = ``contact.query_radius`` * d.

1. Detection (physics/contact/detection.py), at positions X0: a hash grid (counting sort) of the vertices finds
   every vertex-triangle pair and a grid of the edges' boxes every edge-edge pair closer than R, skipping
   neighbours on the rest mesh (pairs that share a vertex, vertices at one rest position, such as a crack's two
   faces, counting as one; or with corners within ``contact.filter_rings`` rings). A pair closer than d at rest (a
   fine patch of the mesh) keeps its rest distance as its own contact distance, so nothing is pushed apart at the
   start while it is still guarded. The pairs are cached until a vertex's drift from X0 + T plus its motion in the
   step just done (less T's) passes ``REDETECT`` of b_far = (R - d) / 2, so that the next step at that speed would not
   take it past b_far, where it would be clamped and lose its speed (detecting only once the drift itself passed
   0.9 b_far left the default can 8.6 mm taller: 48.0 against 39.4 mm). T is a translation common to a group of
   pieces (0 at the detection; at each step it follows the group's free vertices' mean drift at the integrator's
   end of the step, whenever that keeps every vertex of the group within ``FOLLOW`` b_far of it), so a body that
   falls, slides or flies as a whole is not detected again for it, nor a piece that a crack broke off and that
   flies away from the rest. A group that translates fast (its mean drift over ``FAST_STEP`` b_far ahead of T: a
   step's motion while T follows) is detected again once a vertex is ``FOLLOW_AHEAD`` of the way to that limit,
   before T has to stay behind: a T left behind by a fast body clamps all of it, and the pushed can (20 m/s^2 on
   the floor's friction 0.6: 14.1 m/s^2 by Coulomb) reached 1.07 m/s after 1 s, 0.4 gap a step, against 14.2 m/s
   without self-contact (now 14.3). A mesh of one piece has one group; a group is the pieces that cached pairs or
   nearness link at the detection, and groups stay R apart (physics/contact/pieces.py).
2. Every step, after the other phases (:meth:`SelfContact.apply`, one kernel; or :meth:`SelfContact.substep` inlined
   in the serialized frames' own kernel, physics/integrators/xpbd.py and frame.py ``advance_contact``, which run
   every step up to the next detection in one launch):
   a. response: each cached pair closer than d is pushed apart to d, the correction shared among its corners by
      their weights and inverse masses (a position projection, PBD style: it needs no stiffness, so it leaves the
      explicit stable dt alone), and position-based Coulomb friction removes its closest points' tangential motion
      relative to each other in the step, up to ``friction`` times the normal correction (Macklin et al. 2014,
      "Unified particle physics", sec. 6.1). Every position change of the contact phase (push, friction, the bounds
      of b.) reaches the velocity, v += dx / h, as in PBD's v = (x - x_prev) / h: a correction that moved x and left
      v alone had left resting vertices with 0.1-0.2 m/s they did not move at, and the crushed can crept along the
      floor at 1.7 mm/s with 5e-6 J of kinetic energy (with the walls' friction taking back the slide too,
      walls.py, it rests: 1.1e-11 J, as without self-contact). Each gap measurement gives
      every vertex a motion allowance A_i = max(CALM d, 2 x its motion before the response in the step just done)
      and lists the pairs whose lower bound is under their reach + the largest allowance of each primitive's
      corners (the active lists). In a step where no vertex has moved more than its allowance from its anchor, any
      other pair's bound is still at least its reach, so the response, which would skip it, reads only the active
      lists; in a step where one has, it reads every pair and the gaps are measured again. The same pushes in the
      same order, about 3,900 of the 14,700 cached pairs read on the crushed can at rest;
   b. bounds: each free vertex's displacement from its anchor (its position when the gaps were last measured,
      moved by T's change since then: a common translation changes no distance) is clamped to ``GAMMA`` times its
      gap (the smallest distance of a cached pair it is a corner of, then), and its displacement from X0 + T to
      b_far (its velocity follows the clamp). Measured from the anchor alone, the first bound held a
      vertex with a near pair to 0.4 x its gap per step however the body moved: the thrown metal_ball (3 m/s) slowed
      to 0.4 m/s in flight;
   c. once some vertex has used ``REFRESH`` of its GAMMA x gap, the gaps are measured again and the anchors move to
      the current positions (each pair's carried lower bound less its corners' displacement, or its exact distance
      when that bound nears the displacement; every step while things move fast, rarely at rest).
Why nothing crosses (the conservative bound of Chen et al. 2025, "Offset Geometric Contact"): points of a
primitive are convex combinations of its corners, so the distance of two primitives changes by at most the sum of
their corners' displacements relative to any translation common to both. A cached pair at distance >= delta when
the gaps were measured has corners whose gaps were <= delta, each kept within GAMMA delta of its anchor moved by T's
change (a ball: the straight motion of a step stays in it too, T's change taken linearly over the step), so it stays
at least (1 - 2 GAMMA) delta > 0 apart until the next measurement (a cached pair lies in one group). A pair that
was not cached, in one group, was farther than R at X0 and its corners' displacements since then are each within
b_far of the same T, so the separation of any two of its points changed by at most 2 b_far: it is still farther
than R - 2 b_far = d: not touching, and outside the thickness, so the response misses nothing (a pair across
groups: their boxes, moved by their T, stay R apart, pieces.py). Two triangles can only begin to intersect
through a vertex-triangle or edge-edge contact, and none reaches distance 0. Pinned particles are kinematic and are
not bounded; pairs inside the topological filter are not guarded (with ``filter_rings = 0``, the default, those are
pairs sharing a vertex).

On the CPU every loop is serialized (deterministic, Gauss-Seidel response); on GPU backends the loops are parallel
and the response is JACOBI_PASSES Jacobi passes, each correction averaged over the pairs that touch a vertex.
"""

from types import SimpleNamespace

import numpy as np
import taichi as ti

from crushfx.errors import ConfigError
from crushfx.geometry import csr_adjacency, ring_springs, unique_edges
from crushfx.geometry.topology import piece_slots, same_point_ids
from crushfx.physics.contact.detection import PAGE, QUERY_CHUNKS, SPLIT_TRIANGLES, Detection
from crushfx.physics.contact.pieces import FAR_AWAY, MAX_SLOTS, Pieces
from crushfx.physics.contact.proximity import point_triangle, segment_segment
from crushfx.physics.fields import FieldGroup, write_fields
from crushfx.physics.loops import past, span, wide_block

AUTO_THICKNESS = 0.2  # "auto": this fraction of the median rest edge
REDETECT = 0.9  # detect again once a vertex's drift from X0 + T plus its last step's motion passes this of b_far
EXACT_BELOW = 4.0 / 0.4  # a pair's exact distance is needed once its bound is under this many of its own step
# motions: then GAMMA x gap still allows its corners 4 steps of that motion (larger gaps never limit them)
GAMMA = 0.4  # a vertex moves at most this fraction of its gap from its anchor (< 1/2: no cached pair closes)
FOLLOW = 0.5  # T follows the mean drift when that leaves every vertex within this fraction of b_far of x0 + T
# a group whose mean drift is FAST_STEP b_far ahead of T (a step's motion while T follows) is detected again once a
# vertex is FOLLOW_AHEAD of FOLLOW x b_far from that drift (1. above). Pushing the crushed can: 74 detections in 30
# frames against 127, 14.3 m/s after 1 s against 1.07; the press's crush is not fast (147 detections in 250 frames
# against 152 before; at FAST_STEP 0.1, 270)
FAST_STEP = 0.25
FOLLOW_AHEAD = 0.8
REST_GAP_PERCENTILE = 1.0  # rest_gap: the default can has 10 % of its vertices (its top cap) at 0.8 d
REST_GAP_FLOOR = 0.25
# GPU backends: Jacobi response passes per step. With one, the default can's folds under the press (0.6 m/s, 74
# substeps) were squeezed closer than in the CPU's Gauss-Seidel form, their gaps held them back and the press went
# 3.7 mm into them; with two, 0.02 mm, as on the CPU. Since the walls' friction holds the position too (the can's top
# held under the press instead of sliding out), two passes left a vertex 0.33-0.45 mm behind the press at the bottom
# of its stroke (a substep's travel: 0.27 mm; tests/test_contact.py), three 0.007 mm
JACOBI_PASSES = 3
REFRESH = 0.5  # the gaps are measured again (and the anchors moved) once a vertex has used this much of GAMMA x gap
CALM = 0.05  # d: the least motion allowance of a vertex (2. a. above)


def auto_thickness(positions: np.ndarray, triangles: np.ndarray) -> float:
    """``AUTO_THICKNESS`` x the median rest edge of the surface (m): thin enough that a layer's own triangles are
    farther apart than it, and thick enough that b_far is not so small that every few steps detect again."""
    e = unique_edges(triangles)
    lengths = np.linalg.norm(positions[e[:, 1]] - positions[e[:, 0]], axis=1)
    return float(AUTO_THICKNESS * np.median(lengths[lengths > 0]))


def _near_entries(filter_rings: int, arrays, edge_capacity: int) -> int:
    """Room for the topological filter's neighbour lists: the rest mesh's, or (fracture adds edges) 2 entries per
    edge of capacity at ring 1, scaled by the rings asked for."""
    near = ring_springs(arrays.n_particles, arrays.triangles, max(filter_rings, 1))[0]
    return max(2 * len(near), 2 * edge_capacity * max(filter_rings, 1) ** 2)


@ti.data_oriented
class SelfContact(Detection, Pieces):
    """Owns the contact fields of one body. ``begin_step()`` before a step, ``apply(dt)`` after it."""

    def __init__(self, cfg, arrays, model, state, serial: bool, walls=None, uploads=None, cracks: bool = False):
        """``walls``: the scene's WallSet; each vertex's step is raycast against it again after the response, so a
        contact push never leaves a particle behind a wall, and before the bounds, so no wall undoes them.

        Fields are sized to the model's capacity (fracture's headroom): :meth:`rebuild` takes a cracked mesh."""
        self.model, self.state, self.serial, self.walls = model, state, serial, walls
        # compile-time: a translation per group of pieces only where there can be more than one piece (a mesh of
        # several, or one that may crack); a mesh of one piece keeps the one T and none of the group work
        self.grouped = bool(cracks) or int(piece_slots(arrays.n_particles, arrays.triangles, 2).max(initial=0)) > 0
        self.has_walls = walls is not None and walls.n_planes > 0
        tris = arrays.triangles
        edges = unique_edges(tris)
        x = arrays.positions
        self.thickness = auto_thickness(x, tris) if cfg.thickness == "auto" else float(cfg.thickness)
        self.radius = cfg.query_radius * self.thickness
        self.far = 0.5 * (self.radius - self.thickness)  # b_far, m
        self.friction = float(cfg.friction)
        lengths = np.linalg.norm(x[edges[:, 1]] - x[edges[:, 0]], axis=1)
        self.cell = 1.5 * float(max(lengths.mean(), self.radius))  # grid cell size, m (1.5: fastest on the can)
        self.filter_rings = cfg.filter_rings
        n, ne = model.n_particles, 3 * model.n_triangles  # capacities (a mesh has at most 3 edges per triangle)
        self.table = 1 << int(np.ceil(np.log2(max(4 * len(edges), 2))))  # hash slots, a power of two
        self.capacity = cfg.max_pairs_per_vertex * n
        real = model.real
        g = self.fields = FieldGroup()
        self.rest_x = g.vector(3, real, n)  # m, positions at rest (the topological filter)
        self.rest_id = g.scalar(ti.i32, n)  # one id per distinct rest position: the filter's "same vertex"
        self.x0 = g.vector(3, real, n)  # m, positions at the last detection
        self._piece_fields(g, real, n)  # the pieces, their groups and each group's T (physics/contact/pieces.py)
        self.gap = g.scalar(real, n)  # m, smallest distance of a cached pair the vertex is a corner of
        self.edge_ends = g.vector(2, ti.i32, ne)
        self.edge_lo = g.vector(3, real, ne)  # m, each edge's box at the last detection
        self.edge_hi = g.vector(3, real, ne)
        self.n_live = g.scalar(ti.i32)  # live particles, triangles, edges (fracture adds them)
        self.n_tris = g.scalar(ti.i32)
        self.n_edges = g.scalar(ti.i32)
        # the topological filter: every vertex's neighbours within max(filter_rings, 1) rings, with the ring
        self.near_start = g.scalar(ti.i32, n + 1)
        self.near_other = g.scalar(ti.i32, _near_entries(cfg.filter_rings, arrays, ne))
        self.near_ring = g.scalar(ti.i32, self.near_other.shape[0])
        self.slot_count = g.scalar(ti.i32, self.table)
        self.slot_start = g.scalar(ti.i32, self.table + 1)
        self.slot_items = g.scalar(ti.i32, n)  # vertex ids by slot
        self.edge_items = g.scalar(ti.i32, 8 * ne)  # edge ids by slot, once per cell their box overlaps
        # each grid entry's data stored in slot order (the queries read them in sequence, not gathered by item): an
        # edge's box (lo, hi) in one record (m; one cache line per slot visited), a vertex's position (m), and the
        # first cell of either
        self.item_box = g.vector(6, real, 8 * ne)
        self.item_clo = g.vector(3, ti.i32, max(n, 8 * ne))  # the lowest cell of the item's range
        self.item_p = g.vector(3, real, n)
        self.overflow = g.scalar(ti.i32)
        self.vt_pairs = g.vector(2, ti.i32, self.capacity)  # (vertex, triangle)
        self.ee_pairs = g.vector(2, ti.i32, self.capacity)  # (edge, edge)
        self.vt_reach = g.scalar(real, self.capacity)  # m, the pair's contact distance: min(d, rest distance)
        self.ee_reach = g.scalar(real, self.capacity)
        self.vt_lower = g.scalar(real, self.capacity)  # m, a lower bound on the pair's distance (end of last step)
        self.ee_lower = g.scalar(real, self.capacity)
        self.anchor = g.vector(3, real, n)  # m, positions when the gaps were last measured
        self.stepped = g.scalar(real, n)  # m, |x - anchor|: how far the vertex has moved since then
        self.n_vt = g.scalar(ti.i32)
        self.n_ee = g.scalar(ti.i32)
        self.redetect = g.scalar(ti.i32)
        self.refresh = g.scalar(ti.i32)  # 1: measure the gaps again at the end of this step
        self.refreshes = g.scalar(ti.i32)  # gap measurements so far (stats)
        # the pairs that may touch before the next gap measurement: their corners (vertex, triangle's three; edge's
        # two, edge's two), lower bound and reach, copied at the measurement so that the response reads them in order
        self.vt_active = g.vector(4, ti.i32, self.capacity)
        self.ee_active = g.vector(4, ti.i32, self.capacity)
        self.vt_active_lower = g.scalar(real, self.capacity)
        self.ee_active_lower = g.scalar(real, self.capacity)
        self.vt_active_reach = g.scalar(real, self.capacity)
        self.ee_active_reach = g.scalar(real, self.capacity)
        self.n_vt_active = g.scalar(ti.i32)
        self.n_ee_active = g.scalar(ti.i32)
        self.allow = g.scalar(real, n)  # m, the vertex's motion allowance A_i
        self.moved = g.scalar(real, n)  # m, |x - anchor| before this step's response
        self.calm = g.scalar(real)  # m, CALM x d
        self.active_margin = g.scalar(real)  # m, added to every pair's active threshold (0; tests: all active)
        self.wide = g.scalar(ti.i32)  # 1: some vertex moved past its allowance in this step; the response reads all
        self.done = g.scalar(ti.i32)  # substeps a fused frame kernel ran (integrators' advance_contact)
        self.clock = g.scalar(ti.f64) if serial else None  # s, a fused frame's time, summed in f64 like the solver's
        self.dx = g.vector(3, real, n) if not serial else None  # Jacobi accumulators (GPU backends)
        self.hits = g.scalar(real, n) if not serial else None
        # the CPU's queries in chunks on a large mesh (detection.py QUERY_CHUNKS): records in pages, then compacted.
        # A namespace, not attributes: scratch of one detection, which a checkpoint does not keep
        self.split = serial and len(tris) >= SPLIT_TRIANGLES
        if self.split:
            pages = self.capacity // PAGE + QUERY_CHUNKS + 1
            self.chunks = SimpleNamespace(
                n_pages=pages,
                count=g.scalar(ti.i32, QUERY_CHUNKS),  # records so far
                first=g.scalar(ti.i32, QUERY_CHUNKS),  # its first page
                page=g.scalar(ti.i32, QUERY_CHUNKS),  # the page it writes
                base=g.scalar(ti.i32, QUERY_CHUNKS),  # where its records go in the pair arrays
                link=g.scalar(ti.i32, pages),  # a page's next page of the same chunk
                used=g.scalar(ti.i32),  # pages taken from the pool
                pair=g.vector(2, ti.i32, pages * PAGE), reach=g.scalar(real, pages * PAGE),
                lower=g.scalar(real, pages * PAGE))
        g.finalize()
        self._writer = None  # made at the first rebuild that is not queued
        self.detections = 0
        self.rebuild(arrays, uploads)

    def rebuild(self, arrays, uploads=None) -> None:
        """Take the body's current topology (at build time, and after fracture cracked it): its rest positions,
        edges and topological filter; the next step detects again. ``uploads``: the write is queued there
        (physics/fields.py Uploads). CALM x d goes with it (the same value every time)."""
        n, tris = arrays.n_particles, arrays.triangles
        edges = unique_edges(tris)
        if len(edges) > self.edge_ends.shape[0]:
            raise ConfigError(f"fracture.max_new_triangles: self-contact's edge headroom ({self.edge_ends.shape[0]}) "
                              "is used up; raise it")
        near, ring = ring_springs(n, tris, max(self.filter_rings, 1))
        start, others, pair = csr_adjacency(n, near)
        if len(others) > self.near_other.shape[0]:
            raise ConfigError("fracture.max_new_triangles: self-contact's neighbour headroom is used up; raise it")
        # vertices at the same rest position are one vertex to the filter: the two faces of a crack (fracture
        # duplicates a node at its rest position) start in contact at distance 0, and guarding such a pair would
        # hold its corners still (a gap of 0 allows no motion), so the crack could not open
        rest_id = same_point_ids(arrays.positions)
        slots = piece_slots(n, tris, MAX_SLOTS)  # the pieces a crack broke off get translations of their own
        self._writer = write_fields(
            [self.rest_x, self.rest_id, self.edge_ends, self.near_start, self.near_other, self.near_ring, self.n_live,
             self.n_tris, self.n_edges, self.calm, self.piece, self.n_slots],
            [arrays.positions, rest_id, edges, (start, start[-1]), others, ring[pair] if len(pair) else np.zeros(0), n,
             len(tris), len(edges), CALM * self.thickness, slots, int(slots.max(initial=0)) + 1], uploads,
            self._writer)
        self.stale = True

    def invalidate(self) -> None:
        """Positions were set from outside (reset, set_positions): detect again before the next step."""
        self.stale = True

    def begin_step(self) -> None:
        if self.stale:
            self.detect()

    def rest_gap(self) -> float:
        """The gap (m) that bounds the vertices' steps at the current positions, for a wall's pace (solver
        xpbd_substeps): the REST_GAP_PERCENTILE-th percentile of the vertices' gaps, at most d (layers pressed together
        sit at d) and at least REST_GAP_FLOOR d (a few slivers closer than that do not set the pace). Detects if the
        cache is stale; one read of the gaps (build time, not per step)."""
        self.begin_step()
        gaps = self.gap.to_numpy()[:self.n_live[None]]
        gaps = gaps[np.isfinite(gaps)]  # a degenerate (zero-length) edge at rest has no defined distance
        low = float(np.percentile(gaps, REST_GAP_PERCENTILE)) if len(gaps) else self.thickness
        return min(max(low, REST_GAP_FLOOR * self.thickness), self.thickness)

    def detect(self) -> None:
        """Cache the candidate pairs and bounds at the current positions."""
        self._detect(self.model, self.state, self.thickness, self.radius, 1.0 / self.cell)
        for _ in range(6):  # a box grew past MAX_SPAN cells, or edges past the grid: larger cells
            if not self.overflow[None]:
                break
            self.cell *= 2.0
            self._detect(self.model, self.state, self.thickness, self.radius, 1.0 / self.cell)
        self.detections += 1
        self.stale = False
        if self.n_vt[None] > self.capacity or self.n_ee[None] > self.capacity:
            raise ConfigError(f"contact.max_pairs_per_vertex: {max(self.n_vt[None], self.n_ee[None])} candidate "
                              f"pairs found, room for {self.capacity}; raise it (or lower contact.query_radius)")

    def apply(self, dt: float, t: float) -> int:
        """Response, walls and bounds after a step of dt (s) ending at time t (s); detects again when needed.
        Returns the kernel launches."""
        self._step(self.model, self.state, self.thickness, self.friction, 1.0 / dt, self.far, t)
        if self.redetect[None]:
            self.detect()
            return 2
        return 1

    def pairs(self) -> int:
        return min(self.n_vt[None], self.capacity) + min(self.n_ee[None], self.capacity)

    @ti.func
    def _vt_motion(self, model: ti.template(), p):
        """How far the two primitives of pair p (vertex-triangle) have moved in this step: (the vertex's motion, the
        farthest of its triangle's corners') - no point of a primitive moves farther than its farthest corner."""
        vt = self.vt_pairs[p]
        tri = model.tri_indices[vt[1]]
        return self.stepped[vt[0]], ti.max(self.stepped[tri[0]], self.stepped[tri[1]], self.stepped[tri[2]])

    @ti.func
    def _ee_motion(self, p):
        ef = self.ee_pairs[p]
        ea, fa = self.edge_ends[ef[0]], self.edge_ends[ef[1]]
        return ti.max(self.stepped[ea[0]], self.stepped[ea[1]]), ti.max(self.stepped[fa[0]], self.stepped[fa[1]])

    @ti.func
    def _gaps(self, model: ti.template(), state: ti.template(), r):
        """gap[i]: a lower bound on the current distance of every cached pair with corner i (r when it has none).
        Each pair's own bound is carried from step to step (less its corners' motion) and replaced by its exact
        distance only once it falls under its reach plus EXACT_BELOW times the larger of the two primitives' motions:
        GAMMA x gap then still allows each of its corners 4 steps of that motion, and the response (which pushes a
        pair only once its bound less the motion since is under its reach) skips a pair that is not near touching,
        so a resting or slow pair costs a few loads however fast the press is (a bound carried down to the reach,
        never renewed, had the response work through 5,000 pairs of the crushed can per step, 400 of them touching).
        The carried value is a lower bound whatever the threshold (it only decides how
        conservative the bound is). Minima are exact in any order, so the loops run in parallel. Only when
        ``refresh`` is set (else no loop has work): the positions become the new anchors."""
        on = self.refresh[None]
        self.refreshes[None] += on
        margin = self.active_margin[None]
        n_vt, n_ee = ti.min(self.n_vt[None], self.capacity) * on, ti.min(self.n_ee[None], self.capacity) * on
        if on:
            self.n_vt_active[None] = 0
            self.n_ee_active[None] = 0
            for g in range(self._n_groups()):
                self.shift_anchor[g] = self.shift[g]
        ti.loop_config(serialize=self.serial, block_dim=ti.static(wide_block()))
        n_live = self.n_live[None] * on
        for i in range(span(n_live, model.n_particles)):  # physics/loops.py
            if past(i, n_live):
                continue
            self.gap[i] = r
            self.anchor[i] = state.particle_x[i]
            self.allow[i] = ti.max(self.calm[None], 2 * self.moved[i])
        ti.loop_config(serialize=self.serial, block_dim=ti.static(wide_block()))
        for p in range(span(n_vt, self.capacity)):
            if past(p, n_vt):
                continue
            vt = self.vt_pairs[p]
            tri = model.tri_indices[vt[1]]
            a, b = self._vt_motion(model, p)
            dist = self.vt_lower[p] - a - b
            if dist < self.vt_reach[p] + EXACT_BELOW * ti.max(a, b):
                dist = self._vt_distance(state.particle_x, vt[0], vt[1], model)
            self.vt_lower[p] = dist
            if dist < self.vt_reach[p] + margin + self.allow[vt[0]] + ti.max(self.allow[tri[0]], self.allow[tri[1]],
                                                                             self.allow[tri[2]]):
                k = ti.atomic_add(self.n_vt_active[None], 1)
                self.vt_active[k] = ti.Vector([vt[0], tri[0], tri[1], tri[2]])
                self.vt_active_lower[k], self.vt_active_reach[k] = dist, self.vt_reach[p]
            ti.atomic_min(self.gap[vt[0]], dist)
            for q in ti.static(range(3)):
                ti.atomic_min(self.gap[tri[q]], dist)
        ti.loop_config(serialize=self.serial, block_dim=ti.static(wide_block()))
        for p in range(span(n_ee, self.capacity)):
            if past(p, n_ee):
                continue
            ef = self.ee_pairs[p]
            a, b = self._ee_motion(p)
            dist = self.ee_lower[p] - a - b
            if dist < self.ee_reach[p] + EXACT_BELOW * ti.max(a, b):
                dist = self._ee_distance(state.particle_x, ef[0], ef[1])
            self.ee_lower[p] = dist
            ea, fa = self.edge_ends[ef[0]], self.edge_ends[ef[1]]
            if dist < self.ee_reach[p] + margin + ti.max(self.allow[ea[0]], self.allow[ea[1]]) + ti.max(
                    self.allow[fa[0]], self.allow[fa[1]]):
                k = ti.atomic_add(self.n_ee_active[None], 1)
                self.ee_active[k] = ti.Vector([ea[0], ea[1], fa[0], fa[1]])
                self.ee_active_lower[k], self.ee_active_reach[k] = dist, self.ee_reach[p]
            for q in ti.static(range(2)):
                ti.atomic_min(self.gap[ea[q]], dist)
                ti.atomic_min(self.gap[fa[q]], dist)

    # -- response and bound ---------------------------------------------------------------------------
    @ti.func
    def _push(self, model: ti.template(), state: ti.template(), ids, w, d, mu, inv_h):
        """One pair with corners ``ids`` (4,) and signed weights ``w`` (4,): gap g = sum w_k x_k, the closest points'
        separation. Its normal n is the same points' separation at the start of the step (x_prev, never crossed: a
        large step may carry the points through each other before the bound is applied, and then g points the wrong
        way). Projects g . n up to d and removes g's tangential motion in the step up to mu times that projection
        (static friction below it, sliding above): correction w_k im_k c / sum(w^2 im) per corner for a change c of
        g, added to x and, divided by h (1 / ``inv_h``), to v."""
        x, v, xp = ti.static(state.particle_x, state.particle_v, state.particle_x_prev)
        gap = ti.Vector.zero(model.real, 3)
        gap0 = ti.Vector.zero(model.real, 3)
        im = ti.Vector.zero(model.real, 4)
        for k in ti.static(range(4)):
            gap += w[k] * x[ids[k]]
            gap0 += w[k] * xp[ids[k]]
            im[k] = model.particle_inv_mass[ids[k]] * (1 - state.particle_pinned[ids[k]])
        side = gap0.norm()
        n = gap0 / side if side > 0 else gap / ti.max(gap.norm(), 1e-30)
        dist = gap.dot(n)  # signed: negative when the step carried them through
        weight = (w * w * im).sum()
        if dist < d and weight > 0:
            # the closest points' tangential motion relative to each other in this step, removed up to mu times the
            # normal correction (position-based Coulomb friction, Macklin et al. 2014 sec. 6.1)
            slide = gap - gap0
            slide -= slide.dot(n) * n
            slide_norm = slide.norm()
            keep = ti.max(0.0, 1.0 - mu * (d - dist) / slide_norm) if slide_norm > 0 else 1.0
            corr = (d - dist) * n - (1.0 - keep) * slide
            for k in ti.static(range(4)):
                ddx = w[k] * im[k] / weight * corr
                if ti.static(self.serial):
                    x[ids[k]] += ddx
                    v[ids[k]] += ddx * inv_h  # v follows the correction (PBD: v = (x - x_prev) / h)
                else:
                    self.dx[ids[k]] += ddx
                    self.hits[ids[k]] += ti.cast(w[k] != 0, model.real)

    @ti.func
    def _respond(self, model: ti.template(), state: ti.template(), m, ih):
        """Every pair (a ``wide`` step) or the active ones (2. a. above), in cache order."""
        wide = self.wide[None]
        n_vt = ti.min(self.n_vt[None], self.capacity) if wide else self.n_vt_active[None]
        n_ee = ti.min(self.n_ee[None], self.capacity) if wide else self.n_ee_active[None]
        x, moved = ti.static(state.particle_x, self.stepped)
        ti.loop_config(serialize=self.serial, block_dim=ti.static(wide_block()))
        for k in range(span(n_vt, self.capacity)):
            if past(k, n_vt):
                continue
            ids, lower, reach = self.vt_active[k], self.vt_active_lower[k], self.vt_active_reach[k]
            if wide:
                vt = self.vt_pairs[k]
                tri = model.tri_indices[vt[1]]
                ids, lower, reach = ti.Vector([vt[0], tri[0], tri[1], tri[2]]), self.vt_lower[k], self.vt_reach[k]
            # a lower bound on the pair's distance now, its last one less both primitives' motion in this step (no
            # point of a primitive moves farther than its farthest corner): only under its reach can it be touching,
            # else skip the closest point
            if lower - moved[ids[0]] - ti.max(moved[ids[1]], moved[ids[2]], moved[ids[3]]) < reach:
                b = point_triangle(x[ids[0]], x[ids[1]], x[ids[2]], x[ids[3]], model.real)
                self._push(model, state, ids, ti.Vector([1.0, -b[0], -b[1], -b[2]], dt=model.real), reach, m, ih)
        ti.loop_config(serialize=self.serial, block_dim=ti.static(wide_block()))
        for k in range(span(n_ee, self.capacity)):
            if past(k, n_ee):
                continue
            ids, lower, reach = self.ee_active[k], self.ee_active_lower[k], self.ee_active_reach[k]
            if wide:
                ef = self.ee_pairs[k]
                ea, fa = self.edge_ends[ef[0]], self.edge_ends[ef[1]]
                ids, lower, reach = ti.Vector([ea[0], ea[1], fa[0], fa[1]]), self.ee_lower[k], self.ee_reach[k]
            if lower - ti.max(moved[ids[0]], moved[ids[1]]) - ti.max(moved[ids[2]], moved[ids[3]]) < reach:
                st = segment_segment(x[ids[0]], x[ids[1]], x[ids[2]], x[ids[3]], model.real)
                self._push(model, state, ids, ti.Vector([1.0 - st[0], st[0], st[1] - 1.0, -st[1]], dt=model.real),
                           reach, m, ih)
        if ti.static(not self.serial):
            ti.loop_config(block_dim=ti.static(wide_block()))
            for i in range(span(self.n_live[None], model.n_particles)):
                if past(i, self.n_live[None]):
                    continue
                if self.hits[i] > 0:
                    state.particle_x[i] += self.dx[i] / self.hits[i]
                    state.particle_v[i] += self.dx[i] * (ih / self.hits[i])
                self.dx[i] = ti.Vector.zero(model.real, 3)
                self.hits[i] = 0

    @ti.func
    def _clamp(self, model: ti.template(), state: ti.template(), ih, far, t, walls: ti.template()):
        """Each free vertex moves at most GAMMA x its gap from its anchor and b_far from x0 (bounds b. above), after
        the walls (``walls``) had their say. Both bounds pull toward points in front of a static wall, so it stays
        in front; a moving press can be left behind by at most its own motion since x_prev, which the next step's
        walls undo (with xpbd, dt = "auto" keeps a press under 0.3 of rest_gap per substep for this, solver.py
        CONTACT_WALL_TRAVEL: a vertex it pushes can follow it)."""
        h = 1.0 / ih  # s, the step
        ti.loop_config(serialize=self.serial, block_dim=ti.static(wide_block()))
        for i in range(span(self.n_live[None], model.n_particles)):
            if past(i, self.n_live[None]):
                continue
            if ti.static(walls and self.has_walls):
                self.walls.collide(state, i, t, h)
            b = GAMMA * self.gap[i]
            g = self._group_of(i)
            # the anchor moved by T's change since the gaps were measured (a common translation keeps distances)
            anchor = self.anchor[i] + self.shift[g] - self.shift_anchor[g]
            if not state.particle_pinned[i]:
                x_prev = state.particle_x_prev[i]
                x_in = state.particle_x[i]
                move = x_in - anchor
                length = move.norm()
                clamped = length > b
                if clamped:  # onto the ball of radius b around the anchor (x_prev is in it)
                    state.particle_x[i] = anchor + move * (b / length)
                centre = self.x0[i] + self.shift[g]
                drift = state.particle_x[i] - centre
                length = drift.norm()
                if length > far:  # the projection onto the ball around x0 + T keeps the first bound (anchor is in it)
                    state.particle_x[i] = centre + drift * (far / length)
                    clamped = True
                if clamped:  # v follows the clamp, as every position change of the contact phase
                    state.particle_v[i] += (state.particle_x[i] - x_in) * ih
                # detect again before the next step at this step's speed (less T's) could pass b_far (1. above)
                if length + (state.particle_x[i] - x_prev - self.shift_step[g]).norm() > REDETECT * far:
                    self.redetect[None] = 1
            self.stepped[i] = (state.particle_x[i] - anchor).norm()  # pinned ones move too
            if ti.static(not walls):  # before the response: past the allowance it reads every pair
                self.moved[i] = self.stepped[i]
                if self.stepped[i] > self.allow[i]:
                    self.wide[None] = 1
            if ti.static(walls) and (self.stepped[i] > REFRESH * b or self.wide[None]):
                self.refresh[None] = 1

    @ti.func
    def _follow(self, model: ti.template(), state: ti.template(), far, d):
        """After the integrator's step, before the bounds: move each group's T (the translation both bounds are
        measured from, physics/contact/pieces.py) to its free vertices' mean drift since x0 at the end of this step,
        if every vertex of the group is then within FOLLOW x b_far of x0 + T (and its anchor was within that of x0 +
        T when the gaps were measured), and no two slots of different groups would then be closer than R = 2 b_far +
        d (else no T moves and the next step detects again); ``shift_step`` is T's move. A body that translates
        (falls, slides, flies) as a whole then needs no detection and keeps its speed (following the start of the
        step instead, T lagged one step behind a thrown ball, whose every vertex was then clamped at b_far); so does
        a piece flying away from the rest. Sound for any T common to a group: two of its points' separation changes
        by (their drift - T) - (the other's drift - T), at most 2 b_far."""
        for _ in range(1):  # one thread: per group (at most MAX_SLOTS)
            for g in range(self._n_groups()):
                self.shift_sum[g] = ti.Vector.zero(model.real, 3)
                self.shift_n[g] = 0
                self.shift_dev[g] = 0.0
        ti.loop_config(serialize=self.serial, block_dim=ti.static(wide_block()))
        for i in range(span(self.n_live[None], model.n_particles)):
            if past(i, self.n_live[None]):
                continue
            if not state.particle_pinned[i]:
                g = self._group_of(i)
                self.shift_sum[g] += state.particle_x[i] - self.x0[i]
                self.shift_n[g] += 1
        for _ in range(1):
            for g in range(self._n_groups()):
                self.shift_sum[g] /= ti.max(self.shift_n[g], 1)
        ti.loop_config(serialize=self.serial, block_dim=ti.static(wide_block()))
        for i in range(span(self.n_live[None], model.n_particles)):
            if past(i, self.n_live[None]):
                continue
            g = self._group_of(i)
            centre = self.x0[i] + self.shift_sum[g]
            ti.atomic_max(self.shift_dev[g], ti.max((self.anchor[i] - self.x0[i] - self.shift_anchor[g]).norm(),
                                                    (state.particle_x[i] - centre).norm()))
        for _ in range(1):
            for g in range(self._n_groups()):  # the candidate: the mean drift, or T where that leaves a vertex too far
                # a group that translates fast (its drift ahead of T): detect before T has to stay behind (below)
                if self.shift_dev[g] > FOLLOW_AHEAD * FOLLOW * far and (
                        self.shift_sum[g] - self.shift[g]).norm() > FAST_STEP * far:
                    self.redetect[None] = 1
                if self.shift_dev[g] > FOLLOW * far:
                    self.shift_sum[g] = self.shift[g]
            keep, ahead = False, FAR_AWAY
            if ti.static(self.grouped):
                least, ahead = self._apart(self.shift_sum)
                keep = least < 2.0 * far + d
            if keep or ahead < 2.0 * far + d:  # two groups' slots now, or at this pace a step ahead, closer than R
                self.redetect[None] = 1
            for g in range(self._n_groups()):
                self.shift_step[g] = ti.Vector.zero(model.real, 3)
                if not keep:
                    self.shift_step[g] = self.shift_sum[g] - self.shift[g]
                    self.shift[g] = self.shift_sum[g]

    @ti.func
    def substep(self, model: ti.template(), state: ti.template(), d, m, ih, far, t):
        """The contact phase of one step of 1 / ih s ending at time t (s) (``model.real`` arguments): 2. a.-c. above.
        Sets ``redetect`` when the cache must be rebuilt before the next step. The serialized frames inline it."""
        self.refresh[None] = 0
        self.wide[None] = 0
        self._follow(model, state, far, d)
        # bound the integrator's motion first, so that a large step which drove layers into each other cannot hold
        # the response back (the second bound, after it, then only limits the push itself)
        self._clamp(model, state, ih, far, t, False)
        for _ in ti.static(range(1 if self.serial else JACOBI_PASSES)):
            self._respond(model, state, m, ih)
        self._clamp(model, state, ih, far, t, True)
        self._gaps(model, state, 2.0 * far + d)

    @ti.func
    def fused_steps(self, model: ti.template(), state: ti.template(), body: ti.template(), p: ti.template(), n, dt, t0,
                    d, mu, inv_h, far):
        """Inside a serialized frame kernel: up to n steps of dt (s, f64) from t0 (s, f64), each
        ``body._fused_step(model, state, step, t, p)`` (the integrator's step ending at time t; ``p``: its parameters)
        then this contact phase, stopping after the first step that asks for a detection (``done`` counts the
        steps; the clock is summed in f64 like the solver's time)."""
        self.done[None] = 0
        self.clock[None] = t0
        ti.loop_config(serialize=True)
        for step in range(n):
            if self.redetect[None]:  # stopped for a detection (a break, not the body under an if: that form ran
                break  # the integrator's step 1.5x slower, 326 against 222 us for the can)
            self.clock[None] += dt  # the end of this step
            t = ti.cast(self.clock[None], model.real)
            body._fused_step(model, state, step, t, p)
            self.substep(model, state, d, mu, inv_h, far, t)
            self.done[None] = step + 1

    @ti.kernel
    def _step(self, model: ti.template(), state: ti.template(), d: ti.f64, mu: ti.f64, inv_h: ti.f64, far: ti.f64,
              t: ti.f64):
        self.substep(model, state, ti.cast(d, model.real), ti.cast(mu, model.real), ti.cast(inv_h, model.real),
                     ti.cast(far, model.real), ti.cast(t, model.real))
