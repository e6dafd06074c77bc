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
    def _corners(self, model: ti.template(), state: ti.template(), t):
        """(corner indices, their inverse masses w (0 when pinned), f1, f2 = the columns of F = P beta, beta)."""
        idx = model.tri_indices[t]
        w = ti.Vector([model.particle_inv_mass[idx[k]] * (1 - state.particle_pinned[idx[k]])
                       for k in ti.static(range(3))])
        beta = self.el.tri_beta[t]
        x0, x1, x2 = state.particle_x[idx[0]], state.particle_x[idx[1]], state.particle_x[idx[2]]
        f1 = beta[0, 0] * x0 + beta[1, 0] * x1 + beta[2, 0] * x2  # fem.py eq. 7
        f2 = beta[0, 1] * x0 + beta[1, 1] * x1 + beta[2, 1] * x2
        return idx, w, f1, f2, beta

    @ti.func
    def _jwj(self, w, beta, f1, f2):
        """J W J^T (3x3) from the corner gradients (module docstring) in closed form: with s_ab = sum_k w_k
        beta_ka beta_kb and the dot products d_ij = f_i . f_j, no 3x9 Jacobian is built."""
        s00 = w[0] * beta[0, 0] ** 2 + w[1] * beta[1, 0] ** 2 + w[2] * beta[2, 0] ** 2
        s01 = w[0] * beta[0, 0] * beta[0, 1] + w[1] * beta[1, 0] * beta[1, 1] + w[2] * beta[2, 0] * beta[2, 1]
        s11 = w[0] * beta[0, 1] ** 2 + w[1] * beta[1, 1] ** 2 + w[2] * beta[2, 1] ** 2
        d11, d22, d12 = f1.dot(f1), f2.dot(f2), f1.dot(f2)
        a02 = 0.5 * (s00 * d12 + s01 * d11)
        a12 = 0.5 * (s01 * d22 + s11 * d12)
        a22 = 0.25 * (s00 * d22 + 2.0 * s01 * d12 + s11 * d11)
        return ti.Matrix([[s00 * d11, s01 * d12, a02], [s01 * d12, s11 * d22, a12], [a02, a12, a22]])

    @ti.func
    def _spread(self, beta, f1, f2, y):
        """J^T y per corner: corner k gets beta_k1 u + beta_k2 v (3-vectors u, v)."""
        return f1 * y[0] + 0.5 * f2 * y[2], f2 * y[1] + 0.5 * f1 * y[2]

    @ti.func
    def solve(self, model: ti.template(), state: ti.template(), t, h, lam, mu, phi, psi):
        """One projection of triangle t (the module docstring); an empty slot (area 0) or a pinned one is skipped."""
        area = self.el.tri_area[t]
        idx, w, f1, f2, beta = self._corners(model, state, t)
        if area > 0 and w.sum() > 0:
            c = ti.Vector([0.5 * (f1.dot(f1) - 1.0), 0.5 * (f2.dot(f2) - 1.0), 0.5 * f1.dot(f2)])  # Green strain
            if ti.static(self.plastic):
                ep = self.el.tri_plastic[t]
                c -= 0.5 * ti.Vector([ep[0, 0], ep[1, 1], ep[0, 1]])
            kk = area * ti.Matrix([[lam + 2 * mu, lam, 0.0], [lam, lam + 2 * mu, 0.0], [0.0, 0.0, 4 * mu]])
            lam_t = ti.Vector.zero(self.real, 3)
            if ti.static(self.has_lambda):
                lam_t = self.tri_lambda[t]
            m = (h * h * kk) @ self._jwj(w, beta, f1, f2) + ti.Matrix.identity(self.real, 3)
            dl = m.inverse() @ (-(h * h) * (kk @ c) - lam_t)
            if ti.static(self.has_lambda):
                self.tri_lambda[t] = lam_t + dl
            u, v = self._spread(beta, f1, f2, dl)
            for k in ti.static(range(3)):
                state.particle_x[idx[k]] += w[k] * (beta[k, 0] * u + beta[k, 1] * v)

    @ti.func
    def damp(self, model: ti.template(), state: ti.template(), t, h, phi, psi):
        """The viscous stress of triangle t on the substep's velocities, implicitly (the module docstring)."""
        area = self.el.tri_area[t]
        idx, w, f1, f2, beta = self._corners(model, state, t)
        if area > 0 and w.sum() > 0 and phi + psi > 0:
            v0, v1, v2 = state.particle_v[idx[0]], state.particle_v[idx[1]], state.particle_v[idx[2]]
            g1 = beta[0, 0] * v0 + beta[1, 0] * v1 + beta[2, 0] * v2  # fem.py eq. 8: F' = V beta
            g2 = beta[0, 1] * v0 + beta[1, 1] * v1 + beta[2, 1] * v2
            rate = ti.Vector([f1.dot(g1), f2.dot(g2), 0.5 * (f1.dot(g2) + f2.dot(g1))])  # J v = dE/dt
            hb = h * area * ti.Matrix([[phi + 2 * psi, phi, 0.0], [phi, phi + 2 * psi, 0.0], [0.0, 0.0, 4 * psi]])
            y = (hb @ self._jwj(w, beta, f1, f2) + ti.Matrix.identity(self.real, 3)).inverse() @ (hb @ rate)
            u, v = self._spread(beta, f1, f2, y)
            for k in ti.static(range(3)):
                state.particle_v[idx[k]] -= w[k] * (beta[k, 0] * u + beta[k, 1] * v)
