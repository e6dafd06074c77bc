"""Linearised backward Euler (Baraff & Witkin 1998), solved matrix-free with Jacobi-preconditioned CG in Taichi.

One step h solves for the velocity change dv (N, 3):

    (M - h D - h^2 K) dv = h (f(x, v) + h K v),    v' = v + dv,   x' = x + h v'          (Baraff-Witkin eq. 18)

with K = df/dx and D = df/dv. For a spring (i, j), n = (x_j - x_i) / L, the blocks are
    K_ij = k [ n n^T + max(0, 1 - Lr / L) (I - n n^T) ],   D_ij = c n n^T,   K_ii = -sum_j K_ij, D_ii = -sum_j D_ij,
the transverse term clamped at zero so the system stays symmetric positive definite under compression (Choi & Ko
2002). So (A p)_i = m_i p_i + sum_j B_ij (p_i - p_j) with B_ij = h D_ij + h^2 K_ij, evaluated on the fly by a
gather over the CSR adjacency: no matrix is stored. Pinned particles have dv prescribed (pin velocity - v) and
their rows filtered out of the CG (Baraff-Witkin section 5.3). External and extra (fracture) forces are explicit.
"""


import numpy as np
import taichi as ti

from crushfx import runtime
from crushfx.physics.fields import FieldGroup


@ti.data_oriented
class ImplicitEuler:
    """Owns the CG vectors (N, 3) in the body's precision and the f64 dot-product scalars."""

    explicit = False
    DOT_BLOCK = 256  # particles per block of the GPU backends' deterministic dot product

    def __init__(self, model, state, external, walls=None, extra_force=None, cg_iterations=100, cg_tolerance=1e-5,
                 deterministic=True):
        self.model, self.state, self.external, self.extra_force = model, state, external, extra_force
        self.cg_iterations, self.cg_tolerance = int(cg_iterations), float(cg_tolerance)
        self.has_extra = extra_force is not None  # compile-time switch
        # deterministic: each dot product is written per particle, then summed in index order by a serial loop
        # (the same sum at any thread count); else a float atomic add whose order depends on the threads
        self.deterministic = bool(deterministic)
        n, real = model.n_particles, model.real
        g = self.fields = FieldGroup()
        self.dv, self.r, self.z, self.p, self.q = (g.vector(3, real, n) for _ in range(5))
        self.inv_diag = g.vector(3, real, n)  # Jacobi preconditioner, 1/kg
        self.rz = g.scalar(ti.f64)  # r . z of the current iterate
        self.rz_new = g.scalar(ti.f64)
        self.pq = g.scalar(ti.f64)  # p . A p
        # a GPU backend sums the terms in fixed blocks of DOT_BLOCK (a parallel loop), then the blocks in order: the
        # same fixed order, no single-thread pass over every particle (runtime.serial_ok())
        self.blocked = not runtime.serial_ok()
        self.n_blocks = (n + self.DOT_BLOCK - 1) // self.DOT_BLOCK
        if self.deterministic:
            self.dot = g.scalar(ti.f64, n)  # per-particle terms of the dot product being summed
            if self.blocked:
                self.dot_block = g.scalar(ti.f64, self.n_blocks)
        g.finalize()
        self.last_iterations = 0  # CG iterations of the latest step
        self.last_residual = 0.0  # its relative preconditioned residual

    def advance(self, n: int, dt: float, damping: float, t0: float, restart: bool) -> int:
        """n backward-Euler steps of dt (s); returns the kernel launches."""
        launches = 0
        for _ in range(n):
            self._setup(self.model, self.state, self.external, dt, damping)
            self._residual(self.model, self.state, dt, damping)
            launches += 2
            rz0 = self.rz[None]
            it = 0
            while rz0 > 0 and it < self.cg_iterations:
                self._apply_a(self.model, self.state, dt, damping)
                self._update(self.model)
                launches += 2
                it += 1
                rz = self.rz_new[None]
                if not np.isfinite(rz) or rz <= self.cg_tolerance**2 * rz0:
                    self.rz[None] = rz
                    break
                self._direction(self.model)
                launches += 1
            self.last_iterations = it
            self.last_residual = float(np.sqrt(max(self.rz[None], 0.0) / rz0)) if rz0 > 0 else 0.0
            self._finish(self.model, self.state, dt)
            launches += 1
        return launches

    @ti.func
    def _block(self, model: ti.template(), state: ti.template(), a, i, h, c):
        """(j, n, L, k_l, k_t) of adjacency slot a of particle i: B_ij = h c n n^T + h^2 (k_l n n^T + k_t (I - nn^T))
        is returned as its two coefficients  bl = h c + h^2 k,  bt = h^2 k max(0, 1 - Lr / L)."""
        s = model.adj_spring[a]
        j = model.adj_other[a]
        d = state.particle_x[j] - state.particle_x[i]
        length = d.norm()
        n = ti.Vector.zero(model.real, 3)
        k = model.spring_stiffness[s]
        bt = ti.cast(0.0, model.real)
        if length > 1e-12:
            n = d / length
            bt = h * h * k * ti.max(0.0, 1.0 - state.spring_rest_length[s] / length)
        return j, n, length, s, h * c + h * h * k, bt

    @ti.func
    def _apply_block(self, n, bl, bt, w):
        """B w for B = bl n n^T + bt (I - n n^T)."""
        wn = n.dot(w)
        return bl * wn * n + bt * (w - wn * n)

    @ti.kernel
    def _setup(self, model: ti.template(), state: ti.template(), ext: ti.template(), dt: ti.f64, damping: ti.f64):
        """r <- h (f + h K v) (the right-hand side), dv <- prescribed for pins, 0 else, and the Jacobi diagonal."""
        h, c = ti.cast(dt, model.real), ti.cast(damping, model.real)
        for i in range(model.n_particles):
            x, v, m = state.particle_x[i], state.particle_v[i], model.particle_mass[i]
            f = ext.force(i, x, v, m)
            if ti.static(self.has_extra):
                f += self.extra_force[i]
            h2kv = ti.Vector.zero(model.real, 3)
            diag = ti.Vector([m, m, m])
            for a in range(model.adj_start[i], model.adj_start[i + 1]):
                j, n, length, s, bl, bt = self._block(model, state, a, i, h, c)
                if length > 1e-12:
                    # the spring force of forces.spring_force, and h^2 K_ij (v_j - v_i) (B_ij without its damping)
                    dvel = state.particle_v[j] - v
                    f += (model.spring_stiffness[s] * (length - state.spring_rest_length[s]) + c * dvel.dot(n)) * n
                    h2kv += self._apply_block(n, bl - h * c, bt, dvel)
                    diag += (bl - bt) * n * n + bt  # the diagonal of B = bl n n^T + bt (I - n n^T)
            self.r[i] = h * f + h2kv
            self.inv_diag[i] = 1.0 / diag
            dv = ti.Vector.zero(model.real, 3)
            if state.particle_pinned[i]:
                dv = state.particle_pin_velocity[i] - v
            self.dv[i] = dv

    @ti.func
    def _a_times(self, model: ti.template(), state: ti.template(), w: ti.template(), i, h, c):
        """(A w)_i = m_i w_i + sum_j B_ij (w_i - w_j)."""
        out = model.particle_mass[i] * w[i]
        for a in range(model.adj_start[i], model.adj_start[i + 1]):
            j, n, length, s, bl, bt = self._block(model, state, a, i, h, c)
            if length > 1e-12:
                out += self._apply_block(n, bl, bt, w[i] - w[j])
        return out

    @ti.func
    def _add(self, total: ti.template(), i, term):
        """Particle i's term of a dot product: kept for the ordered sum (deterministic) or added atomically."""
        if ti.static(self.deterministic):
            self.dot[i] = term
        else:
            total[None] += term

    @ti.func
    def _ordered_sum(self, model: ti.template(), total: ti.template()):
        """Deterministic mode: add the per-particle terms kept by ``_add`` in index order (a serial loop)."""
        if ti.static(self.deterministic and not self.blocked):
            ti.loop_config(serialize=True)
            for i in range(model.n_particles):
                total[None] += self.dot[i]
        if ti.static(self.deterministic and self.blocked):
            for b in range(self.n_blocks):
                part = ti.cast(0.0, ti.f64)
                for i in range(b * self.DOT_BLOCK, ti.min((b + 1) * self.DOT_BLOCK, model.n_particles)):
                    part += self.dot[i]
                self.dot_block[b] = part
            ti.loop_config(serialize=True)
            for b in range(self.n_blocks):
                total[None] += self.dot_block[b]

    @ti.kernel
    def _residual(self, model: ti.template(), state: ti.template(), dt: ti.f64, damping: ti.f64):
        """r <- b - A dv0 on free particles (0 on pins), z = P r, p = z, rz = r . z."""
        h, c = ti.cast(dt, model.real), ti.cast(damping, model.real)
        self.rz[None] = 0.0
        for i in range(model.n_particles):
            r = ti.Vector.zero(model.real, 3)
            if not state.particle_pinned[i]:
                r = self.r[i] - self._a_times(model, state, self.dv, i, h, c)
            z = self.inv_diag[i] * r
            self.r[i], self.z[i], self.p[i] = r, z, z
            self._add(self.rz, i, ti.cast(r.dot(z), ti.f64))
        self._ordered_sum(model, self.rz)

    @ti.kernel
    def _apply_a(self, model: ti.template(), state: ti.template(), dt: ti.f64, damping: ti.f64):
        """q <- A p (filtered: 0 on pins), pq = p . q."""
        h, c = ti.cast(dt, model.real), ti.cast(damping, model.real)
        self.pq[None] = 0.0
        for i in range(model.n_particles):
            q = ti.Vector.zero(model.real, 3)
            if not state.particle_pinned[i]:
                q = self._a_times(model, state, self.p, i, h, c)
            self.q[i] = q
            self._add(self.pq, i, ti.cast(self.p[i].dot(q), ti.f64))
        self._ordered_sum(model, self.pq)

    @ti.kernel
    def _update(self, model: ti.template()):
        """dv += alpha p, r -= alpha q, z = P r, rz_new = r . z  (alpha = rz / pq)."""
        alpha = ti.cast(0.0, model.real)
        if self.pq[None] > 0:
            alpha = ti.cast(self.rz[None] / self.pq[None], model.real)
        self.rz_new[None] = 0.0
        for i in range(model.n_particles):
            self.dv[i] += alpha * self.p[i]
            r = self.r[i] - alpha * self.q[i]
            z = self.inv_diag[i] * r
            self.r[i], self.z[i] = r, z
            self._add(self.rz_new, i, ti.cast(r.dot(z), ti.f64))
        self._ordered_sum(model, self.rz_new)

    @ti.kernel
    def _direction(self, model: ti.template()):
        """p <- z + beta p  (beta = rz_new / rz), rz <- rz_new."""
        beta = ti.cast(self.rz_new[None] / self.rz[None], model.real)
        for i in range(model.n_particles):
            self.p[i] = self.z[i] + beta * self.p[i]
        self.rz[None] = self.rz_new[None]

    @ti.kernel
    def _finish(self, model: ti.template(), state: ti.template(), dt: ti.f64):
        """v' = v + dv,  x' = x + h v'."""
        h = ti.cast(dt, model.real)
        for i in range(model.n_particles):
            v = state.particle_v[i] + self.dv[i]
            state.particle_x_prev[i] = state.particle_x[i]
            state.particle_v[i] = v
            state.particle_x[i] += h * v
