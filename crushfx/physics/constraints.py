"""Position-level spring constraints: the strain limit (Provot) and bilinear plasticity.

Both read the plastic rest length Lr, which equals the mesh rest length L0 until a spring yields.
"""


import taichi as ti


@ti.data_oriented
class StrainLimit:
    """Provot's deformation constraint (the seed's "maximum deformation"): a spring longer than Lr (1 + s) or
    shorter than Lr (1 - s) is brought back to that bound, its ends moved in proportion to their inverse
    masses, and their velocities changed by the same displacement / dt so the correction does not bounce back.

    Gauss-Seidel sweeps over the springs in a serial loop: deterministic, converges on chains and sheets in a
    few sweeps, and its atomics-free adds cost ~10 ns per spring (DESIGN.md performance facts)."""

    def __init__(self, model, state, max_strain: float, iterations: int):
        self.model, self.state = model, state
        self.max_strain, self.iterations = max_strain, iterations

    def apply(self, dt: float) -> None:
        if self.iterations > 0 and self.model.n_springs > 0:
            self._apply(self.model, self.state, dt, self.max_strain, self.iterations)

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
    grows linearly with accumulated plastic strain p:  ey = yield + hardening * p.  Past it, Lr moves so that
    |e| = ey exactly, counting the new plastic increment in p:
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
        """Spring s past its yield strain y + h p: move its rest length Lr so that |e| = ey (the quadratic above)."""
        ij = model.spring_ends[s]
        length = (state.particle_x[ij[1]] - state.particle_x[ij[0]]).norm()
        lr = state.spring_rest_length[s]
        l0 = model.spring_rest_length0[s]
        p = state.spring_plastic_strain[s]
        ey = y + h * p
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
