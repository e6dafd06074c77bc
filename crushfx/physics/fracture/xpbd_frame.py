"""Fracture under xpbd: substeps of springs, membrane constraints and hinges, with the crack test after each one.

Per substep, in this order (physics/integrators/xpbd.py for the shared phases, whose ti.funcs run here):

    predict -> pick -> ``iterations`` passes of: springs, membrane triangles (physics/integrators/membrane.py),
    hinges -> plasticity (springs, hinges) -> v = (x - x_prev) / h -> the membrane's viscous stress on v
    (membrane.py ``damp``) -> the wall raycasts
    -> the crack test: fem.py's element stress (eqs. 1-16, from the substep's end positions and velocities) and
       each node's separation tensor (eq. 17) against ``fracture.toughness``; the serial form splits the stress
       and builds the tensor only around nodes whose bound reaches it (fem.py ``_bounded_test``), the parallel
       form everywhere (the element kernel), with the same candidates and values.

Crack refinement: a step of dt (``1 / (fps n)`` with dt = "auto", n from the scene's speeds and contact only) is one
substep while no free node's crack bound is within WARM_ON of the toughness, and ``refinement(dt)`` substeps of dt
/ m, each short enough for the crack to follow (XPBD_FRACTURE_CFL), from the step after one is until the bound
falls under WARM_OFF. The crack test runs after every substep either way, and a call stops after the substep that
found a candidate, inside its step if need be (``sub_left`` substeps are left; the next call goes on with them).
A torn sheet that only flaps, or a pane that is not being hit, runs the scene's steps; a crack grows through
refined ones (sheet_tear: 201 steps per frame; its first frame, the tear, runs 497 substeps). With
``fracture.toughness = inf`` there is no crack test and no refinement; where the elements are plastic, their flow
rule (which the test applies) still runs at that point of every substep.

The elements' forces are not applied (the membrane constraints carry the elasticity); the test reads the same
stress the explicit path would at that state. A substep whose test found a candidate ends the call: the host
remeshes (physics/fracture/phase.py ``remesh``), the solver calls ``rebuild()`` (every constraint list again:
springs, triangles, hinges, each greedily coloured so that no two constraints of a colour share a particle), and
the next call goes on from there. So a crack is made at the end of the substep that found it, as in the explicit
path (which tests before integrating the next step).

Two forms with the same arithmetic in the same order (constraints in colour order): serial (CPU, small meshes: up
to n substeps in one serialized kernel, stopping after the first with a candidate) and parallel (per substep a
predict kernel, one kernel per colour, a finish kernel, the element kernel and a read of its 0-D event counter).
Fields are sized to fracture's capacity (springs, triangles, hinges = 3/2 the triangle slots); the loops run over
0-D live counts, so a remesh changes no kernel.
"""

import math

import numpy as np
import taichi as ti

from crushfx.physics.fields import FieldGroup
from crushfx.physics.integrators.membrane import Membrane
from crushfx.physics.integrators.xpbd import color_springs, launch_width
from crushfx.physics.loops import past, span, wide_block
from crushfx.physics.model import fill_rows

# The crack refinement: a step is cut into ``refinement(dt)`` substeps (each at most crack_dt, the longest the crack
# test may follow: solver.py XPBD_FRACTURE_CFL) while some free node's Weyl bound of eq. 17's largest eigenvalue
# (fem.py bound_peak) is past WARM_ON x the toughness, until it falls under WARM_OFF x (hysteresis: a refined step
# is stiffer, and the bound drops a little when refinement starts).
WARM_ON = 0.5
WARM_OFF = 0.35


@ti.data_oriented
class XPBDFracture:
    """``integrator``: an XPBD built without springs or hinges of its own (its funcs, walls, strain limit and
    plasticity are used); ``fracture``: phase.py Fracture; ``bending``: integrators/bending.py Bending built with
    a capacity, or None; ``serial``: the serialized form (CPU only)."""

    def __init__(self, integrator, fracture, bending=None, iterations: int = 1, serial: bool = True):
        self.it, self.fracture, self.el = integrator, fracture, fracture.elements
        self.model, self.state = integrator.model, integrator.state
        self.bending = bending
        self.has_bend = bending is not None
        self.iterations, self.serial = int(iterations), bool(serial)
        self.membrane = Membrane(self.el, iterations, self.model.real)
        # what physics/fracture/frame.py's kernel returns with its steps and this one does not: the solver then reads
        # the event counter and launches check_finite's own kernel
        self.health, self.candidates = None, None
        self.has_lambda = self.it.has_lambda
        g = self.fields = FieldGroup()
        self.spring_order = g.scalar(ti.i32, self.model.n_springs)
        self.tri_order = g.scalar(ti.i32, self.model.n_triangles)
        self.hinge_order = g.scalar(ti.i32, bending.cap if self.has_bend else 1)
        self.counts = g.vector(3, ti.i32, None)  # live springs, triangles, hinges
        self.steps_done = g.scalar(ti.i32)
        # the crack refinement (module docstring): whether the next step is refined, the current step's substeps and
        # how many of them are left (a call can stop inside a refined step, at a crack), the substeps the last call ran
        self.warm = g.scalar(ti.i32)
        self.sub_n = g.scalar(ti.i32)
        self.sub_left = g.scalar(ti.i32)
        self.subs_done = g.scalar(ti.i32)
        g.finalize()
        self.crack_dt = math.inf  # s: the longest substep the crack test may follow (solver.py XPBD_FRACTURE_CFL)
        self.warm_on, self.warm_off = WARM_ON, WARM_OFF  # x toughness (0, 0: every step refined)
        self.substeps_run = 0  # substeps so far (a refined step counts its own)
        self.starts = ([0], [0], [0])
        self.widths = (1, 1, 1)  # threads per colour launch (launch_width) of springs, triangles, hinges
        self.rebuild()

    def rebuild(self) -> None:
        """Colour the current springs, triangles and hinges into the order fields (after a remesh or reset; the
        hinges themselves are rebuilt by the caller, Bending.rebuild / reset)."""
        a = self.fracture.arrays
        n = a.n_particles
        lists = (a.springs, a.triangles, self.bending.hinges if self.has_bend else np.zeros((0, 4), np.int64))
        starts = []
        for field, rows in zip((self.spring_order, self.tri_order, self.hinge_order), lists, strict=True):
            order, start = color_springs(np.asarray(rows, np.int64), n)
            fill_rows(field, order, np.int32)
            starts.append([int(s) for s in start])
        self.starts = tuple(starts)
        self.widths = tuple(launch_width(start) for start in starts)
        self.counts[None] = [len(rows) for rows in lists]

    def refinement(self, dt: float) -> int:
        """Substeps of a refined step of dt (s): enough that each is at most ``crack_dt``."""
        return max(1, math.ceil(dt / self.crack_dt * (1.0 - 1e-12))) if math.isfinite(self.crack_dt) else 1

    def restart(self) -> None:
        """The next step starts unrefined, at a step boundary (a reset)."""
        self.warm[None], self.sub_n[None], self.sub_left[None] = 0, 0, 0
        self.substeps_run = 0

    def advance(self, n: int, dt: float, damping: float, t0: float, restart: bool, fc, pc) -> int:
        """Up to n steps of dt (s) from time t0 (the start of the current step: a call may resume a refined step
        that the last one stopped inside); stops after the first substep with a crack candidate. ``fc``, ``pc``:
        the fracture and plasticity configs. Returns the steps completed (0 when it stopped inside a refined step);
        ``subs_done`` holds the substeps run (>= 1 when n >= 1)."""
        sl, pl, it = self.it.strain_limit, self.it.plasticity, self.it
        ms = sl.max_strain if it.has_strain else 0.0
        y, hard = (pl.yield_strain, pl.hardening) if it.has_plastic else (0.0, 0.0)
        kb, cb = (self.bending.stiffness, self.bending.damping) if self.has_bend else (0.0, 0.0)
        mat = (fc.lam, fc.mu, fc.phi, fc.psi)
        m, s, e = self.model, self.state, it.external
        refine = self.refinement(dt)
        if self.serial:
            self._frame(m, s, e, dt, damping, t0, n, refine, self.warm_on, self.warm_off, ms, y, hard, kb, cb, *mat,
                        fc.toughness, pc.yield_strain, pc.hardening)
            self.substeps_run += int(self.subs_done[None])
            return int(self.steps_done[None])
        # the step's substep count and those left live in host ints here, written back once at the end: per
        # substep the host reads only the event counter (and, while refinement is possible, warm at a new step)
        steps = subs = 0
        ns, left = int(self.sub_n[None]), int(self.sub_left[None])
        while steps < n:
            if left == 0:  # a new step: refined while warm
                ns = left = refine if refine > 1 and self.warm[None] else 1
            h = dt / ns
            self._substep_k(h, damping, ms, y, hard, kb, cb, mat, t0 + steps * dt + (ns - left + 1) * h)
            left -= 1
            subs += 1
            steps += left == 0
            if not self.el.cracks:  # toughness = inf: no crack test (and no refinement: crack_dt is inf)
                if self.el.plastic:  # the flow rule the crack test applies
                    self.el.flow(m, s, pc.yield_strain, pc.hardening)
                continue
            self.fracture.forces()
            if refine > 1:
                self._warm_k(fc.toughness, self.warm_on, self.warm_off)
            if self.el.event_count[None] > 0:
                break
        self.sub_n[None], self.sub_left[None] = ns, left
        self.subs_done[None] = subs
        self.substeps_run += subs
        return steps

    def _substep_k(self, h, damping, ms, y, hard, kb, cb, mat, t_end) -> None:
        """One substep of h (s) ending at t_end (s) as per-colour kernels (the parallel form)."""
        m, s, e = self.model, self.state, self.it.external
        self.it._predict_k(m, s, e, h)
        self._clear_k()
        for _ in range(self.iterations):
            for lo, hi in zip(self.starts[0][:-1], self.starts[0][1:], strict=True):
                self._springs_k(m, s, lo, hi, self.widths[0], h, damping, ms)
            for lo, hi in zip(self.starts[1][:-1], self.starts[1][1:], strict=True):
                self._tris_k(m, s, lo, hi, self.widths[1], h, *mat)
            for lo, hi in zip(self.starts[2][:-1], self.starts[2][1:], strict=True):
                self._hinges_k(m, s, lo, hi, self.widths[2], h, kb, cb)
        self._finish_k(m, s, h, y, hard)
        for lo, hi in zip(self.starts[1][:-1], self.starts[1][1:], strict=True):
            self._damp_k(m, s, lo, hi, self.widths[1], h, mat[2], mat[3])
        self._walls_k(s, t_end, h)

    @ti.func
    def _update_warm(self, tough, on, off):
        """The on / off hysteresis (x tough; WARM_ON, WARM_OFF) on the substep's bound_peak (module docstring)."""
        peak = self.el.bound_peak[None]
        if peak > on * tough or on <= 0:
            self.warm[None] = 1
        elif peak < off * tough:
            self.warm[None] = 0

    @ti.kernel
    def _warm_k(self, toughness: ti.f64, on: ti.f64, off: ti.f64):
        r = self.model.real
        self._update_warm(ti.cast(toughness, r), ti.cast(on, r), ti.cast(off, r))

    # -- serial: up to n substeps in one kernel -----------------------------------------------------------------
    @ti.func
    def _pass(self, model: ti.template(), state: ti.template(), h, c, ms, la, mu, ph, ps, kb, cb):
        """One Gauss-Seidel pass over every constraint, in colour order."""
        for q in range(self.counts[None][0]):
            self.it._spring(model, state, self.spring_order[q], h, c, ms)
        for q in range(self.counts[None][1]):
            self.membrane.solve(model, state, self.tri_order[q], h, la, mu, ph, ps)
        if ti.static(self.has_bend):
            for q in range(self.counts[None][2]):
                self.bending.solve(model, state, self.hinge_order[q], h, kb, cb)

    @ti.func
    def _velocity(self, state: ti.template(), i, inv_h):
        """v = (x - x_prev) / h (pins keep their velocity); the walls come after the membrane's damping."""
        if not state.particle_pinned[i]:
            state.particle_v[i] = (state.particle_x[i] - state.particle_x_prev[i]) * inv_h

    @ti.func
    def _yield(self, model: ti.template(), state: ti.template(), y, hard):
        if ti.static(self.it.has_plastic):
            for s in range(model.n_springs):
                self.it.plasticity.yield_spring(model, state, s, y, hard)
            if ti.static(self.has_bend):
                for b in range(self.counts[None][2]):
                    self.bending.yield_hinge(state, b, y, hard)

    @ti.func
    def _substep(self, model: ti.template(), state: ti.template(), ext: ti.template(), h, c, inv_h, ms, y, hard,
                 kb, cb, la, mu_, ph, ps, tough, ey, eh, tr, warm_at):
        """One substep of h (s) ending at time tr (s), then its crack test (the module docstring's order)."""
        el = self.el
        for i in range(el.live_particles[None]):  # the headroom past it is inert (pinned at rest)
            self.it._predict(model, state, ext, i, h)
        if ti.static(self.has_lambda):
            for s in range(model.n_springs):
                self.it.spring_lambda[s] = 0.0
            for t in range(el.live_triangles[None]):
                self.membrane.clear(t)
        self.it._pick(model, state, ext, h)  # before the constraints, as physics/integrators/xpbd.py
        for _it in range(self.iterations):
            self._pass(model, state, h, c, ms, la, mu_, ph, ps, kb, cb)
        self._yield(model, state, y, hard)
        for i in range(el.live_particles[None]):
            self._velocity(state, i, inv_h)
        for q in range(self.counts[None][1]):
            self.membrane.damp(model, state, self.tri_order[q], h, ph, ps)
        if ti.static(self.it.has_walls):
            for i in range(el.live_particles[None]):
                self.it.walls.collide(state, i, tr, h)
        if ti.static(el.cracks):  # the crack test on the substep's end state (fem.py), the plastic flow applied
            for i in range(el.live_particles[None]):
                el.node_bound[i] = 0.0
            for e in range(el.live_triangles[None]):  # stress and crack bound only (its forces are not applied)
                if el.tri_area[e] > 0:
                    el._add_bound(model, e, el._element_bound(model, state, e, la, mu_, ph, ps, ey, eh))
            el._bounded_test(model, state, (la, mu_, ph, ps, ey, eh, tough), warm_at)
        elif ti.static(el.plastic):  # toughness = inf: no crack test, but the elements still yield
            for e in range(el.live_triangles[None]):
                if el.tri_area[e] > 0:
                    el._flow(model, state, e, ey, eh)

    @ti.kernel
    def _frame(self, model: ti.template(), state: ti.template(), ext: ti.template(), dt: ti.f64, damping: ti.f64,
               t0: ti.f64, n: ti.i32, refine: ti.i32, warm_on: ti.f64, warm_off: ti.f64, max_strain: ti.f64,
               yield_strain: ti.f64, hardening: ti.f64, kb_: ti.f64, cb_: ti.f64, lam: ti.f64, mu: ti.f64, phi: ti.f64,
               psi: ti.f64, toughness: ti.f64, e_yield: ti.f64, e_hard: ti.f64):
        r = model.real
        c, ms = ti.cast(damping, r), ti.cast(max_strain, r)
        y, hard, kb, cb = ti.cast(yield_strain, r), ti.cast(hardening, r), ti.cast(kb_, r), ti.cast(cb_, r)
        la, mu_, ph, ps = ti.cast(lam, r), ti.cast(mu, r), ti.cast(phi, r), ti.cast(psi, r)
        tough, ey, eh = ti.cast(toughness, r), ti.cast(e_yield, r), ti.cast(e_hard, r)
        el = self.el
        step, subs, go = 0, 0, n > 0
        el.event_count[None] = 0
        while go:  # top-level while: serial
            if self.sub_left[None] == 0:  # a new step: refined while warm
                self.sub_n[None] = refine if self.warm[None] else 1
                self.sub_left[None] = self.sub_n[None]
            ns, left = self.sub_n[None], self.sub_left[None]
            hs = dt / ns
            self._substep(model, state, ext, ti.cast(hs, r), c, ti.cast(1.0 / hs, r), ms, y, hard, kb, cb, la, mu_,
                          ph, ps, tough, ey, eh, ti.cast(t0 + step * dt + (ns - left + 1) * hs, r),
                          ti.cast(warm_off if refine > 1 else 1.0, r))
            if refine > 1:
                self._update_warm(tough, ti.cast(warm_on, r), ti.cast(warm_off, r))
            self.sub_left[None] = left - 1
            subs += 1
            if left == 1:
                step += 1
            go = step < n and el.event_count[None] == 0
        self.steps_done[None] = step
        self.subs_done[None] = subs

    # -- parallel: per substep, one kernel per colour -----------------------------------------------------------
    @ti.kernel
    def _clear_k(self):
        """The membrane constraints' multipliers (the springs' are zeroed by XPBD._predict_k, run just before)."""
        if ti.static(self.has_lambda):
            ti.loop_config(block_dim=ti.static(wide_block()))
            for t in range(span(self.el.live_triangles[None], self.el.t_cap)):  # physics/loops.py
                if not past(t, self.el.live_triangles[None]):
                    self.membrane.clear(t)

    @ti.kernel
    def _springs_k(self, model: ti.template(), state: ti.template(), lo: ti.i32, hi: ti.i32, width: ti.template(),
                   dt: ti.f64, damping: ti.f64, max_strain: ti.f64):
        h, c, ms = ti.cast(dt, model.real), ti.cast(damping, model.real), ti.cast(max_strain, model.real)
        for k in range(width):  # one colour, springs lo..hi (<= width, see launch_width): none share a particle
            if lo + k < hi:
                self.it._spring(model, state, self.spring_order[lo + k], h, c, ms)

    @ti.kernel
    def _tris_k(self, model: ti.template(), state: ti.template(), lo: ti.i32, hi: ti.i32, width: ti.template(),
                dt: ti.f64, lam: ti.f64, mu: ti.f64, phi: ti.f64, psi: ti.f64):
        r = model.real
        for k in range(width):  # one colour, triangles lo..hi (<= width): none share a particle
            if lo + k < hi:
                self.membrane.solve(model, state, self.tri_order[lo + k], ti.cast(dt, r), ti.cast(lam, r),
                                    ti.cast(mu, r), ti.cast(phi, r), ti.cast(psi, r))

    @ti.kernel
    def _hinges_k(self, model: ti.template(), state: ti.template(), lo: ti.i32, hi: ti.i32, width: ti.template(),
                  dt: ti.f64, kb: ti.f64, cb: ti.f64):
        if ti.static(self.has_bend):
            h, k, c = ti.cast(dt, model.real), ti.cast(kb, model.real), ti.cast(cb, model.real)
            for q in range(width):  # one colour, hinges lo..hi (<= width): none share a particle
                if lo + q < hi:
                    self.bending.solve(model, state, self.hinge_order[lo + q], h, k, c)

    @ti.kernel
    def _finish_k(self, model: ti.template(), state: ti.template(), dt: ti.f64, yield_strain: ti.f64,
                  hardening: ti.f64):
        inv_h = ti.cast(1.0 / dt, model.real)
        y, hard = ti.cast(yield_strain, model.real), ti.cast(hardening, model.real)
        self._yield(model, state, y, hard)
        ti.loop_config(block_dim=ti.static(wide_block()))
        for i in range(span(self.el.live_particles[None], self.el.n_cap)):
            if not past(i, self.el.live_particles[None]):
                self._velocity(state, i, inv_h)

    @ti.kernel
    def _damp_k(self, model: ti.template(), state: ti.template(), lo: ti.i32, hi: ti.i32, width: ti.template(),
                dt: ti.f64, phi: ti.f64, psi: ti.f64):
        r = model.real
        for k in range(width):  # one colour, triangles lo..hi (<= width): none share a particle
            if lo + k < hi:
                self.membrane.damp(model, state, self.tri_order[lo + k], ti.cast(dt, r), ti.cast(phi, r),
                                   ti.cast(psi, r))

    @ti.kernel
    def _walls_k(self, state: ti.template(), t: ti.f64, dt: ti.f64):
        if ti.static(self.it.has_walls):
            ti.loop_config(block_dim=ti.static(wide_block()))
            for i in range(span(self.el.live_particles[None], self.el.n_cap)):
                if not past(i, self.el.live_particles[None]):
                    self.it.walls.collide(state, i, ti.cast(t, self.model.real), ti.cast(dt, self.model.real))
