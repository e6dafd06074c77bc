"""Self-contact's detection (physics/contact/self_contact.py, 1.): the candidate pairs at the current positions.

A hash grid of the vertices (counting sort into the slots of their cells) answers each triangle's box grown by R;
a grid of the edges' boxes (each edge in every cell its box overlaps) answers each edge's box grown by R, each pair
(e < f) taken in the lowest cell the two ranges share. Pairs inside the topological filter (a shared vertex, one
rest position, or ``contact.filter_rings`` rings) are skipped; the others closer than R are cached with their
reach (min(d, rest distance)) and distance. On the CPU every loop is serialized (the pairs in a fixed order), but
a large mesh's queries run on both cores, with the pairs in the same fixed order (QUERY_CHUNKS below).
"""

import taichi as ti

from crushfx.physics.contact.proximity import point_triangle, segment_segment
from crushfx.physics.loops import past, span, wide_block

MAX_SPAN = 4  # cells per axis of one primitive's box (normal boxes span 1-3 cells of 1.5 mean edges)
# On the CPU, for a mesh of SPLIT_TRIANGLES or more, the queries run in QUERY_CHUNKS chunks of consecutive
# primitives, on both cores (Taichi 1.7 splits a CPU loop into contiguous per-thread blocks of at least 512
# iterations, so a loop of 1024 runs on two; _interleave deals the chunks out even / odd), each chunk writing its
# pairs in query order into pages of PAGE records it takes from a shared pool; the chunks' records are then copied
# in chunk order: the pairs in the order of one serial loop, whatever the thread count.
QUERY_CHUNKS = 1024
PAGE = 32
SPLIT_TRIANGLES = 2000  # the smallest mesh (rest triangles) whose queries are split: on glass_pane's 1152 the split
# cost 2.3 -> 3.0 ms per detection (thread hand-offs and the copy), on the can's 2560 it saved 6.1 -> 5.2 ms


@ti.func
def _interleave(i):
    """The chunk that iteration i of the chunk loop runs: the first thread's block (i < QUERY_CHUNKS / 2) runs the
    even chunks, the second's the odd ones, so that both get queries from all over the mesh (a crushed part of it
    is a run of consecutive primitives)."""
    half = QUERY_CHUNKS // 2
    return 2 * i if i < half else 2 * (i - half) + 1


@ti.func
def _cell(p, inv_h):
    return ti.floor(p * inv_h, ti.i32)


@ti.func
def _slot(c, mask):
    return ((c[0] * 73856093) ^ (c[1] * 19349663) ^ (c[2] * 83492791)) & mask


@ti.data_oriented
class Detection:
    """The detection half of :class:`~crushfx.physics.contact.self_contact.SelfContact` (its fields; ``_detect``
    ends with the gap measurement, ``SelfContact._gaps``)."""

    @ti.func
    def _cell_range(self, lo, hi, inv_h):
        """Cells of the box lo..hi, at most MAX_SPAN per axis (the loops over them stay bounded whatever the state);
        a wider box sets overflow, and the host detects again with cells twice as large: no range is cut short, so
        no pair is missed (an item is in every cell its box overlaps, a query walks every cell of its box). Normal
        boxes span 1-3 cells; a wider one means the state is blowing up (the solver reports that at the end of the
        step) or an edge stretched to over twice the cell."""
        clo, chi = _cell(lo, inv_h), _cell(hi, inv_h)
        if (chi - clo >= MAX_SPAN).any():
            self.overflow[None] = 1
        return clo, ti.min(chi, clo + MAX_SPAN - 1)

    @ti.func
    def _item_box(self, state: ti.template(), k, edges: ti.template()):
        """The box (lo, hi) of grid item k: vertex k's position, or edge k's box."""
        p = state.particle_x[k]
        lo, hi = p, p
        if ti.static(edges):
            lo, hi = self.edge_lo[k], self.edge_hi[k]
        return lo, hi

    @ti.func
    def _first_in_slot(self, lo, c, mask) -> ti.i32:
        """No cell of the range lo..c (row-major, before c) hashes to c's slot: an item goes into a slot once."""
        s = _slot(c, mask)
        first = True
        # nested ranges, not ti.ndrange: that one divides to unflatten its index (the loops over cells with it took
        # 13 % more detection time on the crushing can)
        for bx in range(lo[0], c[0] + 1):
            for by in range(lo[1], c[1] + 1):
                for bz in range(lo[2], c[2] + 1):
                    before = bx < c[0] or (bx == c[0] and (by < c[1] or (by == c[1] and bz < c[2])))
                    if before and _slot(ti.Vector([bx, by, bz]), mask) == s:
                        first = False
        return first

    @ti.func
    def _build_grid(self, state: ti.template(), n, cap: ti.template(), inv_h, edges: ti.template(),
                    items: ti.template()):
        """Counting sort of the n (of at most ``cap``) grid items (vertices, or edge boxes over every cell they
        overlap) into the hash slots: ``items[slot_start[s]:slot_start[s+1]]``, with the items' data in the same
        order (a serial fill leaves each slot's items in ascending order, which the edge query relies on); past
        ``items``' size, overflow is set (and nothing lost is read: the host makes the cells larger and detects
        again). (Keeping each entry's slot and rank from the count pass, so that the fill pass need not walk the
        cells again, saved 2-3 % of the can's detection time for 12 more bytes per entry of 8 per edge: not worth
        it.)"""
        ti.loop_config(serialize=self.serial, block_dim=ti.static(wide_block()))
        for s in range(self.table):
            self.slot_count[s] = 0
        self._walk_cells(state, n, cap, inv_h, edges, items, False)  # count each slot's entries
        for _ in range(1):  # exclusive prefix sum, one thread on every backend
            total = 0
            for s in range(self.table):
                self.slot_start[s] = total
                total += self.slot_count[s]
                self.slot_count[s] = 0
            self.slot_start[self.table] = total
            if total > items.shape[0]:
                self.overflow[None] = 1
        self._walk_cells(state, n, cap, inv_h, edges, items, True)  # and fill them

    @ti.func
    def _walk_cells(self, state: ti.template(), n, cap: ti.template(), inv_h, edges: ti.template(),
                    items: ti.template(), fill: ti.template()):
        """Every grid item's cells, each slot once (_first_in_slot): count the slot's entries, or (``fill``) write
        the item and its data at the next place of its slot."""
        mask = self.table - 1
        ti.loop_config(serialize=self.serial)
        for k in range(span(n, cap)):  # physics/loops.py
            if past(k, n):
                continue
            lo, hi = self._item_box(state, k, edges)
            clo, chi = self._cell_range(lo, hi, inv_h)
            for cx in range(clo[0], chi[0] + 1):
                for cy in range(clo[1], chi[1] + 1):
                    for cz in range(clo[2], chi[2] + 1):
                        c = ti.Vector([cx, cy, cz])
                        if self._first_in_slot(clo, c, mask):
                            s = _slot(c, mask)
                            if ti.static(not fill):
                                self.slot_count[s] += 1
                            else:
                                at = self.slot_start[s] + ti.atomic_add(self.slot_count[s], 1)
                                if at < items.shape[0]:
                                    items[at] = k
                                    self.item_clo[at] = clo
                                    if ti.static(edges):
                                        self.item_box[at] = ti.Vector([lo[0], lo[1], lo[2], hi[0], hi[1], hi[2]])
                                    else:
                                        self.item_p[at] = lo

    @ti.func
    def _vt_distance(self, xs: ti.template(), v, t, model: ti.template()):
        tri = model.tri_indices[t]
        a, b, c = xs[tri[0]], xs[tri[1]], xs[tri[2]]
        w = point_triangle(xs[v], a, b, c, model.real)
        return (xs[v] - (w[0] * a + w[1] * b + w[2] * c)).norm()

    @ti.func
    def _ee_distance(self, xs: ti.template(), e, f):
        ea, fa = self.edge_ends[e], self.edge_ends[f]
        st = segment_segment(xs[ea[0]], xs[ea[1]], xs[fa[0]], xs[fa[1]], self.model.real)
        pe = xs[ea[0]] + st[0] * (xs[ea[1]] - xs[ea[0]])
        pf = xs[fa[0]] + st[1] * (xs[fa[1]] - xs[fa[0]])
        return (pe - pf).norm()

    @ti.func
    def _spheres_within(self, a0, a1, b0, b1, r) -> ti.i32:
        """The balls around the two segments' midpoints that hold them are less than r apart: a cheap necessary
        condition for the segments to be closer than r."""
        reach = 0.5 * ((a1 - a0).norm() + (b1 - b0).norm()) + r
        return (0.5 * (a0 + a1 - b0 - b1)).norm_sqr() < reach * reach

    @ti.func
    def _sphere_triangle_within(self, p, a, b, c, r) -> ti.i32:
        """p is less than r from the ball around triangle abc's centroid that holds it: a necessary condition for p
        to be closer than r to the triangle."""
        m = (a + b + c) / 3.0
        reach = ti.max((a - m).norm(), (b - m).norm(), (c - m).norm()) + r
        return (p - m).norm_sqr() < reach * reach

    @ti.func
    def _near(self, u, v, rings) -> ti.i32:
        """u and v are the same vertex (or at the same rest position: rebuild) or within ``rings`` rings of each other
        on the rest mesh."""
        found = self.rest_id[u] == self.rest_id[v]
        if rings > 0:
            for k in range(self.near_start[u], self.near_start[u + 1]):
                if self.near_other[k] == v and self.near_ring[k] <= rings:
                    found = True
        return found

    @ti.func
    def _near_any(self, a, b, rings) -> ti.i32:
        """Some corner in ``a`` (vector) is within ``rings`` of some corner in ``b`` (vector)."""
        found = False
        for i in ti.static(range(a.n)):
            for j in ti.static(range(b.n)):
                if self._near(a[i], b[j], rings):
                    found = True
        return found

    @ti.func
    def _vt_reach(self, model: ti.template(), v, t, d):
        """Pair (v, t)'s reach: min(d, its rest distance), which is d when the rest bounding spheres are 2 d apart
        (then the exact rest distance is not needed)."""
        reach = d
        tri = model.tri_indices[t]
        if self._sphere_triangle_within(self.rest_x[v], self.rest_x[tri[0]], self.rest_x[tri[1]],
                                        self.rest_x[tri[2]], 2 * d):
            reach = ti.min(d, self._vt_distance(self.rest_x, v, t, model))
        return reach

    @ti.func
    def _ee_reach(self, e, f, d):
        """Pair (e, f)'s reach, as in _vt_reach."""
        reach = d
        ea, fa = self.edge_ends[e], self.edge_ends[f]
        if self._spheres_within(self.rest_x[ea[0]], self.rest_x[ea[1]], self.rest_x[fa[0]], self.rest_x[fa[1]],
                                2 * d):
            reach = ti.min(d, self._ee_distance(self.rest_x, e, f))
        return reach

    @ti.func
    def _add(self, ch, pair, reach, dist, pairs: ti.template(), reaches: ti.template(), lowers: ti.template(),
             count: ti.template()):
        """Cache a pair at distance dist: split queries (``split``) into chunk ch's next record (a new page from the
        pool every PAGE records; past the pool it is only counted, and the host reports the full cache), else at the
        next slot of the pair arrays."""
        if ti.static(self.split):
            j = self.chunks.count[ch]
            if j % PAGE == 0:
                page = ti.atomic_add(self.chunks.used[None], 1)
                if j == 0:
                    self.chunks.first[ch] = page
                else:
                    self.chunks.link[ti.min(self.chunks.page[ch], self.chunks.n_pages - 1)] = page
                self.chunks.page[ch] = page
            at = self.chunks.page[ch] * PAGE + j % PAGE
            if self.chunks.page[ch] < self.chunks.n_pages:
                self.chunks.pair[at], self.chunks.reach[at], self.chunks.lower[at] = pair, reach, dist
            self.chunks.count[ch] = j + 1
        else:
            slot = ti.atomic_add(count[None], 1)
            if slot < self.capacity:
                pairs[slot], reaches[slot], lowers[slot] = pair, reach, dist

    @ti.func
    def _compact(self, pairs: ti.template(), reaches: ti.template(), lowers: ti.template(), count: ti.template()):
        """The chunks' records into the pair arrays in chunk order (CPU), count = their total; the pool reset."""
        if ti.static(self.split):
            for _ in range(1):  # a prefix sum: one thread
                total = 0
                for ch in range(QUERY_CHUNKS):
                    self.chunks.base[ch] = total
                    total += self.chunks.count[ch]
                count[None] = total
            for ch in range(QUERY_CHUNKS):
                page = self.chunks.first[ch]
                for j in range(self.chunks.count[ch]):
                    if j > 0 and j % PAGE == 0:
                        page = self.chunks.link[ti.min(page, self.chunks.n_pages - 1)]
                    at, slot = page * PAGE + j % PAGE, self.chunks.base[ch] + j
                    if slot < self.capacity and page < self.chunks.n_pages:
                        pairs[slot], reaches[slot], lowers[slot] = self.chunks.pair[at], self.chunks.reach[at], \
                            self.chunks.lower[at]
                self.chunks.count[ch] = 0
            self.chunks.used[None] = 0

    @ti.func
    def _query_vt(self, model: ti.template(), state: ti.template(), d, r, inv_h):
        """Every (vertex, triangle) pair closer than r, outside the topological filter."""
        if ti.static(self.split):  # the CPU, a large mesh: chunks of triangles, on both threads
            for i in range(QUERY_CHUNKS):
                ch = _interleave(i)
                for t in range(ch * self.n_tris[None] // QUERY_CHUNKS, (ch + 1) * self.n_tris[None] // QUERY_CHUNKS):
                    self._vt_of(model, state, t, ch, d, r, inv_h)
        else:
            ti.loop_config(serialize=self.serial)
            for t in range(span(self.n_tris[None], model.n_triangles)):
                if past(t, self.n_tris[None]):
                    continue
                self._vt_of(model, state, t, 0, d, r, inv_h)
        self._compact(self.vt_pairs, self.vt_reach, self.vt_lower, self.n_vt)

    @ti.func
    def _vt_of(self, model: ti.template(), state: ti.template(), t, ch, d, r, inv_h):
        """Triangle t's pairs (its box grown by r against the vertex grid), recorded by chunk ch."""
        mask = self.table - 1
        tri = model.tri_indices[t]
        x = ti.static(state.particle_x)
        lo = ti.min(x[tri[0]], x[tri[1]], x[tri[2]]) - r
        hi = ti.max(x[tri[0]], x[tri[1]], x[tri[2]]) + r
        clo, chi = self._cell_range(lo, hi, inv_h)
        for cx in range(clo[0], chi[0] + 1):
            for cy in range(clo[1], chi[1] + 1):
                for cz in range(clo[2], chi[2] + 1):
                    c = ti.Vector([cx, cy, cz])
                    s = _slot(c, mask)
                    for k in range(self.slot_start[s], self.slot_start[s + 1]):
                        p = self.item_p[k]  # x[v], in slot order
                        # nested tests, cheapest first: Taichi's `and` evaluates both sides
                        if (p >= lo).all() and (p <= hi).all():
                            if (self.item_clo[k] == c).all():  # its own cell (not another one of this slot)
                                v = self.slot_items[k]
                                if not self._near_any(ti.Vector([v]), tri, self.filter_rings):
                                    dist = self._vt_distance(x, v, t, model)
                                    if dist < r:
                                        self._add(ch, ti.Vector([v, t]), self._vt_reach(model, v, t, d),
                                                  dist, self.vt_pairs, self.vt_reach, self.vt_lower,
                                                  self.n_vt)

    @ti.func
    def _query_ee(self, state: ti.template(), d, r, inv_h):
        """Every (edge, edge) pair closer than r, outside the topological filter: f's box inflated by r against the
        edge boxes in the grid, each pair (e < f) taken in the lowest cell the two ranges share. (The bounding
        spheres' test once made before the distance passed 99 % of the pairs whose boxes overlap: gone.)"""
        if ti.static(self.split):  # the CPU, a large mesh: chunks of edges, on both threads
            for i in range(QUERY_CHUNKS):
                ch = _interleave(i)
                for f in range(ch * self.n_edges[None] // QUERY_CHUNKS,
                               (ch + 1) * self.n_edges[None] // QUERY_CHUNKS):
                    self._ee_of(state, f, ch, d, r, inv_h)
        else:
            ti.loop_config(serialize=self.serial)
            for f in range(span(self.n_edges[None], self.edge_ends.shape[0])):
                if past(f, self.n_edges[None]):
                    continue
                self._ee_of(state, f, 0, d, r, inv_h)
        self._compact(self.ee_pairs, self.ee_reach, self.ee_lower, self.n_ee)

    @ti.func
    def _ee_of(self, state: ti.template(), f, ch, d, r, inv_h):
        """Edge f's pairs with edges e < f, recorded by chunk ch."""
        mask = self.table - 1
        fa = self.edge_ends[f]
        lo, hi = self.edge_lo[f] - r, self.edge_hi[f] + r
        clo, chi = self._cell_range(lo, hi, inv_h)
        for cx in range(clo[0], chi[0] + 1):
            for cy in range(clo[1], chi[1] + 1):
                for cz in range(clo[2], chi[2] + 1):
                    c = ti.Vector([cx, cy, cz])
                    s = _slot(c, mask)
                    for k in range(self.slot_start[s], self.slot_start[s + 1]):
                        e = self.edge_items[k]
                        if ti.static(self.serial):  # a serial fill leaves each slot's items in ascending order
                            if e >= f:
                                break
                        if e < f:
                            b = self.item_box[k]  # edge e's box, in slot order
                            # nested tests, cheapest first: Taichi's `and` evaluates both sides
                            if b[3] >= lo[0] and b[4] >= lo[1] and b[5] >= lo[2] and b[0] <= hi[0] \
                                    and b[1] <= hi[1] and b[2] <= hi[2]:
                                # c is the lowest cell of both ranges. Boxes that overlap have cell ranges
                                # that overlap (floor is monotonic; a range cut at MAX_SPAN redoes the
                                # detection), so that cell is in e's range too: c is not another cell of
                                # this slot
                                if (ti.max(self.item_clo[k], clo) == c).all():
                                    ea = self.edge_ends[e]
                                    if not self._near_any(ea, fa, self.filter_rings):
                                        dist = self._ee_distance(state.particle_x, e, f)
                                        if dist < r:
                                            self._add(ch, ti.Vector([e, f]), self._ee_reach(e, f, d), dist,
                                                      self.ee_pairs, self.ee_reach, self.ee_lower,
                                                      self.n_ee)

    @ti.kernel
    def _detect(self, model: ti.template(), state: ti.template(), d: ti.f64, r: ti.f64, inv_h: ti.f64):
        dr, rr, ih = ti.cast(d, model.real), ti.cast(r, model.real), ti.cast(inv_h, model.real)
        self.n_vt[None] = 0
        self.n_ee[None] = 0
        self.redetect[None] = 0
        self.overflow[None] = 0
        self.refresh[None] = 1
        # serial on a CPU: a parallel loop's thread wake-up costs more than these
        ti.loop_config(serialize=self.serial, block_dim=ti.static(wide_block()))
        for i in range(span(self.n_live[None], model.n_particles)):
            if past(i, self.n_live[None]):
                continue
            self.x0[i] = state.particle_x[i]
            self.stepped[i] = 0
            self.moved[i] = 0
        self._reset_groups(state)  # physics/contact/pieces.py: every slot its own group, T = 0, its box
        ti.loop_config(serialize=self.serial, block_dim=ti.static(wide_block()))
        for e in range(span(self.n_edges[None], self.edge_ends.shape[0])):
            if past(e, self.n_edges[None]):
                continue
            ends = self.edge_ends[e]
            self.edge_lo[e] = ti.min(state.particle_x[ends[0]], state.particle_x[ends[1]])
            self.edge_hi[e] = ti.max(state.particle_x[ends[0]], state.particle_x[ends[1]])
        self._build_grid(state, self.n_live[None], model.n_particles, ih, False, self.slot_items)
        self._query_vt(model, state, dr, rr, ih)
        self._build_grid(state, self.n_edges[None], self.edge_ends.shape[0], ih, True, self.edge_items)
        self._query_ee(state, dr, rr, ih)
        self._link_groups(model, rr + 0.5 * (rr - dr))  # slots closer than R + b_far, or linked by a pair: joined
        self._gaps(model, state, rr)
