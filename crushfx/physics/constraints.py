"""Position-level spring constraints: the strain limit (Provot) and bilinear plasticity.

Both read the plastic rest length Lr, which equals the mesh rest length L0 until a spring yields.
"""


import taichi as ti

from crushfx import runtime
from crushfx.physics.fields import FieldGroup


@ti.data_oriented
class StrainLimit:
    """Provot's deformation constraint (the seed's "maximum deformation"): a spring longer than Lr (1 + s) or
    shorter than Lr (1 - s) is brought back to that bound, its ends moved in proportion to their inverse
    masses, and their velocities changed by the same displacement / dt so the correction does not bounce back.

    Gauss-Seidel sweeps over the springs in a serial loop: deterministic, converges on chains and sheets in a
    few sweeps, and its atomics-free adds cost ~10 ns per spring (DESIGN.md performance facts).

    On a GPU backend (``runtime.serial_ok()`` false) a sweep is Jacobi instead, two parallel loops: every
    particle gathers, over its CSR adjacency, the corrections of its violated springs computed from the same
    positions and moves by min(OMEGA / their number, 1) times their sum (dx (N, 3) m, a scratch field allocated
    only there); then x += dx and v += dx / dt. For one spring it is the same exact projection; on a mesh it
    converges more slowly per sweep (an 8x8 sheet stretched 1.6x: 4e-5 over the bound after 60 sweeps, where
    Gauss-Seidel is within 1e-6), so a GPU scene may want more strain_iterations."""

    OMEGA = 1.5  # Jacobi over-relaxation: a particle moves by min(OMEGA / active springs, 1) x their summed corrections

    def __init__(self, model, state, max_strain: float, iterations: int):
        self.model, self.state = model, state
        self.max_strain, self.iterations = max_strain, iterations
        self.jacobi = not runtime.serial_ok()  # compile-time switch
        self.launches = iterations if self.jacobi else 1  # kernel launches per apply()
        self.fields = None
        if self.jacobi:
            self.fields = FieldGroup()
            self.dx = self.fields.vector(3, model.real, model.n_particles)
            self.fields.finalize()

    def apply(self, dt: float) -> None:
        if self.iterations > 0 and self.model.n_springs > 0:
            if self.jacobi:
                for _sweep in range(self.iterations):
                    self._jacobi(self.model, self.state, dt, self.max_strain)
            else:
                self._apply(self.model, self.state, dt, self.max_strain, self.iterations)

    @ti.kernel
    def _jacobi(self, model: ti.template(), state: ti.template(), dt: ti.f64, max_strain: ti.f64):
        """One Jacobi sweep (GPU backends): gather the mean correction per particle, then apply it."""
        inv_h = ti.cast(1.0 / dt, model.real)
        ms = ti.cast(max_strain, model.real)
        for i in range(model.n_particles):
            delta = ti.Vector.zero(model.real, 3)
            count = 0
            wi = model.particle_inv_mass[i] * (1 - state.particle_pinned[i])
            for a in range(model.adj_start[i], model.adj_start[i + 1]):
                j = model.adj_other[a]
                d = state.particle_x[j] - state.particle_x[i]  # points from i to j
                length = d.norm()
                lr = state.spring_rest_length[model.adj_spring[a]]
                target = ti.math.clamp(length, lr * (1 - ms), lr * (1 + ms))
                wj = model.particle_inv_mass[j] * (1 - state.particle_pinned[j])
                if target != length and length > 1e-12 and wi + wj > 0:
                    delta += wi * (length - target) / (length * (wi + wj)) * d
                    count += 1
            self.dx[i] = ti.min(self.OMEGA / ti.max(count, 1), 1.0) * delta
        for i in range(model.n_particles):
            state.particle_x[i] += self.dx[i]
            state.particle_v[i] += self.dx[i] * inv_h

    @ti.kernel
    def _apply(self, model: ti.template(), state: ti.template(), dt: ti.f64, max_strain: ti.f64, sweeps: ti.i32):
        inv_h = ti.cast(1.0 / dt, model.real)
        ms = ti.cast(max_strain, model.real)
        ti.loop_config(serialize=True)
        for _sweep in range(sweeps):
            for s in range(model.n_springs):
                self.project(model, state, s, inv_h, ms)

    @ti.func
    def project(self, model: ti.template(), state: ti.template(), s, inv_h, ms):
        """Bring spring s back inside Lr (1 +- ms), velocities changed by the displacement * inv_h (1/s)."""
        ij = model.spring_ends[s]
        i, j = ij[0], ij[1]
        d = state.particle_x[j] - state.particle_x[i]
        length = d.norm()
        lr = state.spring_rest_length[s]
        target = ti.math.clamp(length, lr * (1 - ms), lr * (1 + ms))
        wi = model.particle_inv_mass[i] * (1 - state.particle_pinned[i])
        wj = model.particle_inv_mass[j] * (1 - state.particle_pinned[j])
        if target != length and length > 1e-12 and wi + wj > 0:
            corr = (length - target) / (length * (wi + wj)) * d
            state.particle_x[i] += wi * corr
            state.particle_x[j] -= wj * corr
            state.particle_v[i] += wi * corr * inv_h
            state.particle_v[j] -= wj * corr * inv_h


@ti.data_oriented
class Plasticity:
    """Bilinear plasticity per spring (DESIGN.md contract). Elastic strain e = (L - Lr) / Lr; the yield strain
    grows linearly with accumulated plastic strain p:  ey = yield * scale + hardening * p, where scale is
    ``plasticity.bending_yield_scale`` for the bending springs (ring >= 2) and 1 for the membrane. Past it, Lr moves
    so that |e| = ey exactly, counting the new plastic increment in p:
        L = Lr' (1 +- (yield + h (p + |Lr' - Lr| / L0)))
    which is the quadratic  (h / L0) Lr'^2 + a Lr' - L = 0  with  a = 1 +- ey - h Lr / L0
    (+ in tension, - in compression). With h = 0 it is Lr' = L / (1 +- yield)."""

    def __init__(self, model, state, yield_strain: float, hardening: float):
        self.model, self.state = model, state
        self.yield_strain, self.hardening = yield_strain, hardening

    def apply(self) -> None:
        if self.model.n_springs > 0:
            self._apply(self.model, self.state, self.yield_strain, self.hardening)

    @ti.kernel
    def _apply(self, model: ti.template(), state: ti.template(), yield_strain: ti.f64, hardening: ti.f64):
        y = ti.cast(yield_strain, model.real)
        h = ti.cast(hardening, model.real)
        for s in range(model.n_springs):
            self.yield_spring(model, state, s, y, h)

    @ti.func
    def yield_spring(self, model: ti.template(), state: ti.template(), s, y, h):
        """Spring s past its yield strain y scale + h p: move its rest length Lr so that |e| = ey (the quadratic)."""
        ij = model.spring_ends[s]
        length = (state.particle_x[ij[1]] - state.particle_x[ij[0]]).norm()
        lr = state.spring_rest_length[s]
        l0 = model.spring_rest_length0[s]
        p = state.spring_plastic_strain[s]
        ey = y * model.spring_yield_scale[s] + h * p
        strain = (length - lr) / lr
        if ti.abs(strain) > ey and l0 > 1e-12:
            sign = 1.0 if strain > 0 else -1.0
            a = 1.0 + sign * ey - h * lr / l0
            b = h / l0
            new_lr = length / a
            if b > 0:
                new_lr = 2.0 * length / (a + ti.sqrt(a * a + 4.0 * b * length))  # stable quadratic root
            state.spring_plastic_strain[s] = p + ti.abs(new_lr - lr) / l0
            state.spring_rest_length[s] = new_lr
