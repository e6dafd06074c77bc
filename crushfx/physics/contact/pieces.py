"""Self-contact's translations per group of pieces (physics/contact/self_contact.py, 1. and 2. b.).

The b_far bound is measured from a translation T that follows the body's mean drift, so that a body flying as a
whole is not detected again for it. A cracked body can fly apart: glass_pane's punch carries the plug it broke out
away from the pane at 3 m/s, and one T cannot follow both (the plug's vertices passed REDETECT x b_far twice a
frame, 183 of its 218 detections). So the vertices are partitioned into groups, each with its own T:

- Pieces: the connected parts of the mesh (host, at every rebuild: geometry.piece_slots), the largest MAX_SLOTS - 1
  in slots of their own and the rest sharing the last one. Every primitive (edge, triangle) lies in one slot.
- Groups, at each detection: slots are joined when a cached pair links them, or when their boxes at X0 (the
  slots' vertices' bounding boxes) are closer than R + b_far. A group is a set of slots, its T the common
  translation of the bounds in self_contact.py, which follows the group's free vertices' mean drift.
- Why nothing is missed. Cached pairs lie in one group, so their two corners' anchors move by the same T (the gap
  bound's argument is unchanged). An uncached pair in one group: as before (a common T). An uncached pair across
  two groups G, H: its points are convex combinations of corners each within b_far of X0 + T of its group, and
  X0 lies in its slot's box, so the pair is at least boxgap(box_a + T_G, box_b + T_H) - 2 b_far apart, which is at
  least d while the boxes, moved by their groups' T, stay R apart. _follow checks that after every step, before it
  moves any T: a move that would bring two slots of different groups closer than R is not made (every vertex then
  stays within b_far of its group's old X0 + T, the clamp sees to that) and the next step detects again; so does
  a move after which one more step at the same relative speed would. A mesh of one piece that cannot crack (most
  scenes) compiles none of this (``grouped``, a compile-time switch): one T, as before.
"""

import taichi as ti

from crushfx.physics.loops import past, span, wide_block

MAX_SLOTS = 8  # pieces with a translation of their own (the largest; smaller ones share the last slot)
FAR_AWAY = 1e30  # m: an empty box's corners


@ti.func
def box_gap(lo_a, hi_a, lo_b, hi_b, shift):
    """Distance (m) between box a and box b moved by ``shift`` (0 where they overlap)."""
    gap = ti.max(lo_b + shift - hi_a, lo_a - hi_b - shift, 0.0)
    return gap.norm()


@ti.data_oriented
class Pieces:
    """The piece and group half of :class:`~crushfx.physics.contact.self_contact.SelfContact` (its fields)."""

    def _piece_fields(self, g, real, n: int) -> None:
        """Allocate in field group g: the vertices' slots, the slots' boxes and groups, and per group its T."""
        s = MAX_SLOTS
        self.piece = g.scalar(ti.i32, n)  # each vertex's slot (geometry.piece_slots)
        self.n_slots = g.scalar(ti.i32)
        self.slot_lo = g.vector(3, real, s)  # m, the slot's box at the last detection
        self.slot_hi = g.vector(3, real, s)
        self.slot_group = g.scalar(ti.i32, s)  # the slot's group: its lowest slot
        self.slot_link = g.scalar(ti.i32, s * s)  # scratch of the detection: slots a, b to join
        self.shift = g.vector(3, real, s)  # m, per group: the translation T the b_far bound is measured from
        self.shift_sum = g.vector(3, real, s)  # m, scratch: the free vertices' summed drift, then the candidate T
        self.shift_n = g.scalar(ti.i32, s)
        self.shift_anchor = g.vector(3, real, s)  # m, T when the anchors were last set
        self.shift_step = g.vector(3, real, s)  # m, how far T moved at the start of this step
        self.shift_dev = g.scalar(real, s)  # m, scratch: the largest drift from x0 + candidate T

    @ti.func
    def _group_of(self, i):
        """Vertex i's group (0 without ``grouped``: one piece, one T)."""
        g = 0
        if ti.static(self.grouped):
            g = self.slot_group[self.piece[i]]
        return g

    @ti.func
    def _n_groups(self):
        """The group indices in use are below this (1 without ``grouped``)."""
        n = 1
        if ti.static(self.grouped):
            n = self.n_slots[None]
        return n

    @ti.func
    def _reset_groups(self, state: ti.template()):
        """At a detection (X0 = the current positions): every slot its own group at T = 0, and its box."""
        ti.loop_config(serialize=self.serial)
        for s in range(MAX_SLOTS):
            self.slot_lo[s] = ti.Vector([FAR_AWAY, FAR_AWAY, FAR_AWAY], dt=self.slot_lo.dtype)
            self.slot_hi[s] = -self.slot_lo[s]
            self.slot_group[s] = s
            self.shift[s] = ti.Vector.zero(self.shift.dtype, 3)
        if ti.static(self.grouped):
            ti.loop_config(serialize=self.serial, block_dim=ti.static(wide_block()))
            for i in range(span(self.n_live[None], state.particle_x.shape[0])):  # physics/loops.py
                if past(i, self.n_live[None]):
                    continue
                s = self.piece[i]
                ti.atomic_min(self.slot_lo[s], state.particle_x[i])
                ti.atomic_max(self.slot_hi[s], state.particle_x[i])

    @ti.func
    def _link_groups(self, model: ti.template(), near):
        """After the queries: join the slots that a cached pair links or whose boxes are closer than ``near`` (m),
        transitively (each slot's group is then the lowest slot it is joined to). Nothing without ``grouped``."""
        if ti.static(self.grouped):
            self._join(model, near)

    @ti.func
    def _join(self, model: ti.template(), near):
        ti.loop_config(serialize=self.serial)
        for k in range(MAX_SLOTS * MAX_SLOTS):
            self.slot_link[k] = 0
        some = ti.cast(self.n_slots[None] > 1, ti.i32)  # one slot: nothing to join (loops of no iterations)
        n_vt, n_ee = ti.min(self.n_vt[None], self.capacity) * some, ti.min(self.n_ee[None], self.capacity) * some
        ti.loop_config(serialize=self.serial, block_dim=ti.static(wide_block()))
        for p in range(span(n_vt, self.capacity)):
            if past(p, n_vt):
                continue
            vt = self.vt_pairs[p]
            self.slot_link[self.piece[vt[0]] * MAX_SLOTS + self.piece[model.tri_indices[vt[1]][0]]] = 1
        ti.loop_config(serialize=self.serial, block_dim=ti.static(wide_block()))
        for p in range(span(n_ee, self.capacity)):
            if past(p, n_ee):
                continue
            ef = self.ee_pairs[p]
            self.slot_link[self.piece[self.edge_ends[ef[0]][0]] * MAX_SLOTS + self.piece[self.edge_ends[ef[1]][0]]] = 1
        for _ in range(1):  # one thread: at most MAX_SLOTS^2 pairs, MAX_SLOTS times over
            if some:
                n = self.n_slots[None]
                for a in range(n):
                    for b in range(n):
                        if box_gap(self.slot_lo[a], self.slot_hi[a], self.slot_lo[b], self.slot_hi[b],
                                   0.0 * self.slot_lo[a]) < near:
                            self.slot_link[a * MAX_SLOTS + b] = 1
                for _sweep in range(MAX_SLOTS):  # a chain of joins is shorter than MAX_SLOTS
                    for a in range(n):
                        for b in range(n):
                            if self.slot_link[a * MAX_SLOTS + b]:
                                low = ti.min(self.slot_group[a], self.slot_group[b])
                                self.slot_group[a] = low
                                self.slot_group[b] = low

    @ti.func
    def _apart(self, candidate: ti.template()):
        """(least box gap, least box gap less the two groups' relative move of T in it) over the pairs of slots in
        different groups, their boxes moved by each group's T in ``candidate`` (m; FAR_AWAY with one group)."""
        least, ahead = FAR_AWAY, FAR_AWAY
        n = self.n_slots[None]
        for a in range(n):
            for b in range(a + 1, n):
                ga, gb = self.slot_group[a], self.slot_group[b]
                if ga != gb:
                    gap = box_gap(self.slot_lo[a] + candidate[ga], self.slot_hi[a] + candidate[ga],
                                  self.slot_lo[b], self.slot_hi[b], candidate[gb])
                    moved = ((candidate[ga] - self.shift[ga]) - (candidate[gb] - self.shift[gb])).norm()
                    least = ti.min(least, gap)
                    ahead = ti.min(ahead, gap - moved)
        return least, ahead
