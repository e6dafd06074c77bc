"""XPBD membrane constraints for fracture's triangle elements: Green-strain (strain-based dynamics) blocks.

Under xpbd the O'Brien-Hodgins elements (physics/fracture/fem.py) cannot stay an explicit force: xpbd's substeps
(1 / (fps n), about 3e-4 s for sheet_tear) are far above the elements' explicit stable dt (1e-5 s there), so each
triangle is instead one compliant XPBD constraint of three rows, the independent components of its Green strain

    F = P beta (3x2, fem.py eq. 7),   E = (F^T F - I - eps_p) / 2,   C = (E11, E22, E12)

(eps_p: the element's plastic strain with plasticity on, fem.py), with the compliance matrix alpha = K^-1 and the
damping matrix B of

    K = area [[lam + 2 mu, lam, 0], [lam, lam + 2 mu, 0], [0, 0, 4 mu]]   (N m; fracture.lambda, .mu in N/m)
    B = area [[phi + 2 psi, phi, 0], [phi, phi + 2 psi, 0], [0, 0, 4 psi]]  (N m s; fracture.phi, .psi).

Why this form: 1/2 C^T K C = area (mu E:E + lambda / 2 tr(E)^2) is exactly the St Venant-Kirchhoff energy whose
gradient fem.py's explicit nodal forces are (eqs. 10-16 with eps = 2 E), and 1/2 C'^T B C' the Rayleigh
dissipation of its viscous stress (phi, psi; nu = 2 E'). So the xpbd membrane has the explicit elements'
stiffness at every strain, not only near rest, and the stress the crack test reads (fem.py at the same F) is the
stress the constraint holds. The Macklin & Mueller 2021 hydrostatic / deviatoric pair would model a neo-Hookean
material (a different energy, equal only to first order) and needs an inversion-safe 2D volume term that a
membrane in 3D does not have; Green strain is invariant to rotation and to out-of-plane motion, as the elements are.

One projection of triangle t (XPBD eq. 18 in block form, Macklin, Mueller, Chentanez 2016; lambda is the 3-vector
multiplier, J = dC/dx (3x9), W the corners' inverse masses, 0 when pinned, h the substep), multiplied through by
h^2 K so that neither K nor alpha is inverted (mu = 0 or lambda = 0 stay well defined):

    (h^2 K J W J^T + I) dlambda = -h^2 K C - lambda,   x_k += w_k J_k^T dlambda

with the rows of J per corner k (beta_k: row k of beta, f_1, f_2 the columns of F):
    dE11/dx_k = beta_k1 f_1,  dE22/dx_k = beta_k2 f_2,  dE12/dx_k = (beta_k1 f_2 + beta_k2 f_1) / 2.
At rest the fixed point of a substep is K C J = the external load: the St Venant-Kirchhoff equilibrium, up to the
one-pass Gauss-Seidel bias of order h^2 g / edge (tests/test_xpbd_fracture.py: a strip hanging under its own weight
settles within 0.6 % of the explicit elements at 200 substeps per frame; +2 % at 100, +55 % at 20).

The viscous stress is not in the projection (XPBD eq. 26's gamma = alpha~ beta~ / h): with psi / (h mu) ~ 10 (a
damped test strip) the damping term there resists each constraint's neighbours' not-yet-corrected moves and the
strip hung 8x too far. Instead, after v = (x - x_prev) / h, ``damp`` applies it implicitly to the velocities,
per triangle: (M + h J^T B J) dv = -h J^T B J v, i.e. (h B J W J^T + I) y = h B J v, v_k -= w_k J_k^T y. It is
zero at rest (no effect on the equilibrium) and unconditionally stable.
"""

import taichi as ti

from crushfx.physics.fields import FieldGroup


@ti.data_oriented
class Membrane:
    """The triangles of ``elements`` (physics/fracture/fem.py ElementForces: tri_beta, tri_area, tri_plastic) as
    XPBD constraints. ``iterations`` > 1 keeps a multiplier per triangle (tri_lambda (T, 3), kg m^2)."""

    def __init__(self, elements, iterations: int, real):
        self.el, self.real = elements, real
        self.plastic = elements.plastic
        self.has_lambda = int(iterations) > 1
        g = self.fields = FieldGroup()
        if self.has_lambda:
            self.tri_lambda = g.vector(3, real, elements.t_cap)
        g.finalize()

    @ti.func
    def clear(self, t):
        if ti.static(self.has_lambda):
            self.tri_lambda[t] = ti.Vector.zero(self.real, 3)

    @ti.func
    def solve(self, model: ti.template(), state: ti.template(), t, h, lam, mu, phi, psi):
        """One projection of triangle t (the module docstring); an empty slot (area 0) or a pinned one is skipped."""
        el = self.el
        area = el.tri_area[t]
        idx = model.tri_indices[t]
        w = ti.Vector([model.particle_inv_mass[idx[k]] * (1 - state.particle_pinned[idx[k]])
                       for k in ti.static(range(3))])
        if area > 0 and w.sum() > 0:
            beta = el.tri_beta[t]
            x = ti.Matrix.cols([state.particle_x[idx[0]], state.particle_x[idx[1]], state.particle_x[idx[2]]])
            f = x @ beta  # fem.py eq. 7
            e = 0.5 * (f.transpose() @ f - ti.Matrix.identity(self.real, 2))
            if ti.static(self.plastic):
                e -= 0.5 * el.tri_plastic[t]
            c = ti.Vector([e[0, 0], e[1, 1], e[0, 1]])
            f1 = ti.Vector([f[0, 0], f[1, 0], f[2, 0]])
            f2 = ti.Vector([f[0, 1], f[1, 1], f[2, 1]])
            a = ti.Matrix.zero(self.real, 3, 3)  # J W J^T
            for k in ti.static(range(3)):
                gk = self._grad(beta, f1, f2, k)
                a += w[k] * gk.transpose() @ gk
            kk = area * ti.Matrix([[lam + 2 * mu, lam, 0.0], [lam, lam + 2 * mu, 0.0], [0.0, 0.0, 4 * mu]])
            lam_t = ti.Vector.zero(self.real, 3)
            if ti.static(self.has_lambda):
                lam_t = self.tri_lambda[t]
            m = (h * h * kk) @ a + ti.Matrix.identity(self.real, 3)
            dl = m.inverse() @ (-(h * h) * (kk @ c) - lam_t)
            if ti.static(self.has_lambda):
                self.tri_lambda[t] = lam_t + dl
            for k in ti.static(range(3)):
                state.particle_x[idx[k]] += w[k] * (self._grad(beta, f1, f2, k) @ dl)

    @ti.func
    def _grad(self, beta, f1, f2, k):
        """dC/dx_k (3x3, 1/m): column p is the gradient of row p of C = (E11, E22, E12) at corner k."""
        return ti.Matrix.cols([beta[k, 0] * f1, beta[k, 1] * f2, 0.5 * (beta[k, 0] * f2 + beta[k, 1] * f1)])

    @ti.func
    def damp(self, model: ti.template(), state: ti.template(), t, h, phi, psi):
        """The viscous stress of triangle t on the substep's velocities, implicitly (the module docstring)."""
        el = self.el
        area = el.tri_area[t]
        idx = model.tri_indices[t]
        w = ti.Vector([model.particle_inv_mass[idx[k]] * (1 - state.particle_pinned[idx[k]])
                       for k in ti.static(range(3))])
        if area > 0 and w.sum() > 0 and phi + psi > 0:
            beta = el.tri_beta[t]
            x = ti.Matrix.cols([state.particle_x[idx[0]], state.particle_x[idx[1]], state.particle_x[idx[2]]])
            f = x @ beta
            f1 = ti.Vector([f[0, 0], f[1, 0], f[2, 0]])
            f2 = ti.Vector([f[0, 1], f[1, 1], f[2, 1]])
            a = ti.Matrix.zero(self.real, 3, 3)  # J W J^T
            rate = ti.Vector.zero(self.real, 3)  # J v = dC/dt
            for k in ti.static(range(3)):
                gk = self._grad(beta, f1, f2, k)
                a += w[k] * gk.transpose() @ gk
                rate += gk.transpose() @ state.particle_v[idx[k]]
            hb = h * area * ti.Matrix([[phi + 2 * psi, phi, 0.0], [phi, phi + 2 * psi, 0.0], [0.0, 0.0, 4 * psi]])
            y = (hb @ a + ti.Matrix.identity(self.real, 3)).inverse() @ (hb @ rate)
            for k in ti.static(range(3)):
                state.particle_v[idx[k]] -= w[k] * (self._grad(beta, f1, f2, k) @ y)
