"""Aerodynamic loads: quasi-steady and unsteady (indicial, augmented lag state).

Equations from the seed paper (eq. 3-5, 18-32) as restated in docs/model.md.
Loads are per unit span, as in the paper's formulation. An indicial (Wagner-function)
approximation phi(tau) = c0 - c1 exp(-c2 tau) - c3 exp(-c4 tau) is plain data: add a
new one to INDICIAL to use it from a config file.
"""
from __future__ import annotations

import math

import numpy as np

# name -> (c0, c1, c2, c3, c4) for phi(tau) = c0 - c1 exp(-c2 tau) - c3 exp(-c4 tau)
INDICIAL: dict[str, tuple[float, float, float, float, float]] = {
    # R. T. Jones (1940); the seed paper calls it Sears's approximation.
    "jones": (1.0, 0.165, 0.0455, 0.335, 0.3),
}


def aero_matrices(rho: float, b: float, a: float, U: float, model: str,
                  c: tuple[float, float, float, float, float]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Aerodynamic mass, damping and stiffness added to the structure's left-hand side.

    For ``model == "quasi-steady"`` the matrices are 2x2 over p = [h, alpha]; for
    ``"unsteady"`` they are 3x3 over p = [h, alpha, xbar] and include the lag-state row.
    Returns (Ma, Da, Ka) so that M1 = Ms + Ma, D1 = Ds + Da, K1 = Ks + Ka (docs/model.md).
    """
    pi = math.pi
    c0, c1, c2, c3, c4 = c
    e = 1.0 if model == "quasi-steady" else c0 - c1 - c3
    n = 2 if model == "quasi-steady" else 3
    Ma = np.zeros((n, n))
    Da = np.zeros((n, n))
    Ka = np.zeros((n, n))
    # apparent mass (non-circulatory)
    Ma[0, 0] = pi * rho * b**2
    Ma[0, 1] = Ma[1, 0] = -a * pi * rho * b**3
    Ma[1, 1] = pi * (1.0 / 8.0 + a**2) * rho * b**4
    # circulatory terms with C = e (immediate part of the Wagner response)
    Da[0, 0] = 2 * pi * rho * b * U * e
    Da[0, 1] = (1 + e * (1 - 2 * a)) * pi * rho * b**2 * U
    Da[1, 0] = -2 * pi * (a + 0.5) * rho * b**2 * e * U
    Da[1, 1] = (0.5 - a) * (1 - e * (1 + 2 * a)) * pi * rho * b**3 * U
    Ka[0, 1] = 2 * pi * rho * b * U**2 * e
    Ka[1, 1] = -2 * pi * (0.5 + a) * rho * e * b**2 * U**2
    if n == 3:
        s1 = c1 * c2 + c3 * c4
        s2 = c2 * c4 * (c1 + c3)
        Da[0, 2] = 2 * pi * rho * U**2 * b * s1
        Da[1, 2] = -2 * pi * rho * b**2 * U**2 * (a + 0.5) * s1
        Da[2, 0] = -1.0 / b
        Da[2, 1] = a - 0.5
        Da[2, 2] = (c2 + c4) * U / b
        Ka[0, 2] = 2 * pi * rho * U**3 * s2
        Ka[1, 2] = -2 * pi * rho * b * U**3 * (a + 0.5) * s2
        Ka[2, 1] = -U / b
        Ka[2, 2] = c2 * c4 * U**2 / b**2
        Ma[2, 2] = 1.0
    return Ma, Da, Ka


def gust_column(rho: float, b: float, a: float, U: float, model: str,
                c: tuple[float, float, float, float, float]) -> np.ndarray:
    """Left-hand-side load per unit vertical gust velocity w_g (m/s, upward positive).

    An upward gust adds to the downwash Q exactly as a downward plunge velocity h' does,
    so the column is the aerodynamic part of D1[:, 0] (Wagner lag used for the gust
    too, a common approximation to Kussner's function).
    """
    _, Da, _ = aero_matrices(rho, b, a, U, model, c)
    return Da[:, 0].copy()
