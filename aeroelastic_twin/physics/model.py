"""The assembled aeroelastic model: second-order matrices, state space B(U), nonlinear RHS.

Second-order form (docs/model.md, paper eq. 28-32), p = [h, alpha] (quasi-steady) or
[h, alpha, xbar] (unsteady):

    M1 p'' + D1(U) p' + K1(U) p + G(h, h', alpha, alpha') = E_g(U) w_g

with G the named effects' generalized forces (effects.py) and w_g an upward gust
velocity (m/s). State Z = [h, h', alpha, alpha', xbar, xbar'] (the last two only when
unsteady), so that Z' = B(U) Z + N(Z) + e(U) w_g.
"""
from __future__ import annotations

from functools import cached_property

import numpy as np

from aeroelastic_twin.physics.aerodynamics import aero_matrices, gust_column
from aeroelastic_twin.physics.effects import StructuralNonlinearity, linear_damping_delta
from aeroelastic_twin.physics.parameters import RigParameters

STATE_NAMES_QS = ("h", "h_dot", "alpha", "alpha_dot")
STATE_NAMES_UNSTEADY = STATE_NAMES_QS + ("xbar", "xbar_dot")
# indices of the plunge and pitch states in Z
H, H_DOT, ALPHA, ALPHA_DOT = 0, 1, 2, 3


class AeroelasticModel:
    """Pitch-plunge section with linear plunge spring, effects and chosen aerodynamics.

    Parameters
    ----------
    params : RigParameters
        The rig (SI units), aerodynamic model and effects.
    """

    def __init__(self, params: RigParameters):
        self.params = params
        self.unsteady = params.aero == "unsteady"
        self.n_dof = 3 if self.unsteady else 2
        self.n_states = 2 * self.n_dof
        self.state_names = STATE_NAMES_UNSTEADY if self.unsteady else STATE_NAMES_QS
        self.nonlinearity = StructuralNonlinearity(params.effects, params.k_a0, params.k_h)
        # Positions and velocities of p inside Z.
        self._pos = np.arange(0, self.n_states, 2)
        self._vel = self._pos + 1
        # B(U), e(U) are polynomials in U of degree <= 3: store the coefficients once
        # (found by exact evaluation at four speeds) so a speed change costs a few axpys.
        speeds = np.array([0.0, 1.0, 2.0, 3.0])
        vander = np.vander(speeds, 4, increasing=True)
        inv = np.linalg.inv(vander)
        Bs = np.array([self._state_matrix_direct(u) for u in speeds])
        es = np.array([self._gust_input_direct(u) for u in speeds])
        Ks = np.array([self.matrices(u)[2] for u in speeds])
        self._B_coeffs = np.einsum("ij,jkl->ikl", inv, Bs)
        self._e_coeffs = np.einsum("ij,jk->ik", inv, es)
        self._K_coeffs = np.einsum("ij,jkl->ikl", inv, Ks)

    # -- second-order matrices -----------------------------------------------------
    def structural_matrices(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(Ms, Ds, Ks): the structure alone, padded to the model's dof count."""
        p = self.params
        n = self.n_dof
        Ms, Ds, Ks = np.zeros((n, n)), np.zeros((n, n)), np.zeros((n, n))
        dc_h, dc_a = linear_damping_delta(p.effects)
        Ms[0, 0] = p.m_T
        Ms[0, 1] = Ms[1, 0] = p.m_w * p.x_a * p.b
        Ms[1, 1] = p.I_a
        Ds[0, 0] = p.c_h + dc_h
        Ds[1, 1] = p.c_a + dc_a
        Ks[0, 0] = p.k_h
        Ks[1, 1] = p.k_a0
        return Ms, Ds, Ks

    def matrices(self, U: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(M1, D1, K1) at freestream speed U (m/s), docs/model.md's assembled form."""
        p = self.params
        Ms, Ds, Ks = self.structural_matrices()
        Ma, Da, Ka = aero_matrices(p.rho, p.b, p.a, float(U), p.aero, p.indicial)
        return Ms + Ma, Ds + Da, Ks + Ka

    @cached_property
    def mass_inverse(self) -> np.ndarray:
        """M1^-1 (M1 does not depend on U)."""
        M1, _, _ = self.matrices(0.0)
        return np.linalg.inv(M1)

    # -- first-order form ----------------------------------------------------------
    def _state_matrix_direct(self, U: float) -> np.ndarray:
        _, D1, K1 = self.matrices(U)
        Minv = self.mass_inverse
        n = self.n_states
        B = np.zeros((n, n))
        B[self._pos, self._vel] = 1.0
        B[np.ix_(self._vel, self._pos)] = -Minv @ K1
        B[np.ix_(self._vel, self._vel)] = -Minv @ D1
        return B

    def _gust_input_direct(self, U: float) -> np.ndarray:
        p = self.params
        e = np.zeros(self.n_states)
        e[self._vel] = self.mass_inverse @ gust_column(p.rho, p.b, p.a, float(U), p.aero, p.indicial)
        return e

    def state_matrix(self, U: float) -> np.ndarray:
        """B(U): the linear state matrix (1/s units per state), Z' = B Z."""
        c = self._B_coeffs
        return c[0] + U * (c[1] + U * (c[2] + U * c[3]))

    def state_matrices(self, U: np.ndarray) -> np.ndarray:
        """B(U) for an array of speeds, shape U.shape + (n, n)."""
        U = np.asarray(U, dtype=float)[..., None, None]
        c = self._B_coeffs
        return c[0] + U * (c[1] + U * (c[2] + U * c[3]))

    def state_matrix_derivative(self, U: float) -> np.ndarray:
        """dB/dU (1/m per state unit) at speed U (m/s), exact from the polynomial."""
        c = self._B_coeffs
        return c[1] + U * (2.0 * c[2] + 3.0 * U * c[3])

    def stiffness_matrices(self, U) -> np.ndarray:
        """K1(U) for a speed or an array of speeds, shape U.shape + (n_dof, n_dof)."""
        U = np.asarray(U, dtype=float)[..., None, None]
        c = self._K_coeffs
        return c[0] + U * (c[1] + U * (c[2] + U * c[3]))

    def gust_input(self, U) -> np.ndarray:
        """e(U): state rate per unit upward gust velocity (shape U.shape + (n,))."""
        U = np.asarray(U, dtype=float)[..., None]
        c = self._e_coeffs
        return c[0] + U * (c[1] + U * (c[2] + U * c[3]))

    # -- nonlinear terms -----------------------------------------------------------
    def nonlinear_rates(self, Z: np.ndarray) -> np.ndarray:
        """N(Z): rate contribution of the effects' forces, same shape as Z."""
        Z = np.asarray(Z, dtype=float)
        out = np.zeros_like(Z)
        if not self.nonlinearity.active:
            return out
        F_h, M_a = self.nonlinearity(Z[..., H], Z[..., H_DOT], Z[..., ALPHA], Z[..., ALPHA_DOT])
        Minv = self.mass_inverse
        for row, vel_index in enumerate(self._vel):
            out[..., vel_index] = -(Minv[row, 0] * F_h + Minv[row, 1] * M_a)
        return out

    def rhs(self, Z: np.ndarray, U, w_g=0.0) -> np.ndarray:
        """Z' for state(s) Z of shape (..., n), speed(s) U (m/s) broadcast over '...'."""
        Z = np.asarray(Z, dtype=float)
        U_arr = np.asarray(U, dtype=float)
        if U_arr.ndim == 0:
            dZ = Z @ self.state_matrix(float(U_arr)).T
        else:
            dZ = np.einsum("...ij,...j->...i", self.state_matrices(U_arr), Z)
        dZ = dZ + self.nonlinear_rates(Z)
        if np.any(w_g):
            dZ = dZ + np.asarray(w_g, dtype=float)[..., None] * self.gust_input(U_arr)
        return dZ

    def jacobian(self, Z: np.ndarray, U: float, eps: float = 1e-7) -> np.ndarray:
        """dZ'/dZ at one state (central differences on the nonlinear part)."""
        Z = np.asarray(Z, dtype=float)
        J = self.state_matrix(U).copy()
        if self.nonlinearity.active:
            for j in range(self.n_states):
                dz = np.zeros(self.n_states)
                dz[j] = eps * max(1.0, abs(Z[j]))
                J[:, j] += (self.nonlinear_rates(Z + dz) - self.nonlinear_rates(Z - dz)) / (2 * dz[j])
        return J

    def zero_state(self) -> np.ndarray:
        return np.zeros(self.n_states)

    def initial_state(self, h: float = 0.0, alpha: float = 0.0,
                      h_dot: float = 0.0, alpha_dot: float = 0.0) -> np.ndarray:
        """A state with the given plunge (m), pitch (rad) and rates; lag states at rest."""
        Z = self.zero_state()
        Z[H], Z[H_DOT], Z[ALPHA], Z[ALPHA_DOT] = h, h_dot, alpha, alpha_dot
        return Z
