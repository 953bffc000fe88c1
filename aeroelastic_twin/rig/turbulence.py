"""Tunnel turbulence: a seedable vertical gust with the Dryden spectrum.

Dryden vertical-gust shaping filter (MIL-F-8785C form), time constant T = L/U:

    H(s) = K (1 + sqrt(3) T s) / (1 + T s)^2

driven by white noise. K is set so that the gust's standard deviation equals the
requested intensity sigma_w exactly (from the discrete steady-state covariance), so the
user's number means what it says at every speed.
"""
from __future__ import annotations

import numpy as np
from scipy.linalg import expm, solve_discrete_lyapunov

from aeroelastic_twin.errors import ParameterError


class DrydenGust:
    """Vertical gust w_g (m/s, upward) sampled at a fixed step, speed-dependent.

    Parameters
    ----------
    intensity_mps : gust standard deviation sigma_w (m/s); 0 gives no gust.
    length_scale_m : turbulence length scale L (m).
    dt : sample step (s). seed : random seed (same seed, same gust).
    """

    def __init__(self, intensity_mps: float, length_scale_m: float = 0.5, dt: float = 1e-3,
                 seed: int | None = 0):
        for key, v, unit in (("intensity_mps", intensity_mps, "m/s"),
                             ("length_scale_m", length_scale_m, "m"), ("dt", dt, "s")):
            if not np.isfinite(v) or v < 0 or (key != "intensity_mps" and v == 0):
                raise ParameterError(f"turbulence.{key} = {v} {unit}: must be finite and positive.")
        self.sigma = float(intensity_mps)
        self.L = float(length_scale_m)
        self.dt = float(dt)
        self.rng = np.random.default_rng(seed)
        self.x = np.zeros(2)
        self._cache_U: float | None = None

    def _discretise(self, U: float) -> None:
        T = self.L / max(U, 1e-3)
        A = np.array([[0.0, 1.0], [-1.0 / T**2, -2.0 / T]])
        Bc = np.array([0.0, 1.0 / T**2])
        self._Ad = expm(A * self.dt)
        # Process-noise covariance of unit white noise over one step (Van Loan).
        n = 2
        M = np.zeros((2 * n, 2 * n))
        M[:n, :n] = -A
        M[:n, n:] = np.outer(Bc, Bc)
        M[n:, n:] = A.T
        E = expm(M * self.dt)
        Qd = E[n:, n:].T @ E[:n, n:]
        Qd = 0.5 * (Qd + Qd.T)
        self._Ld = np.linalg.cholesky(Qd + 1e-30 * np.eye(n))
        self._C = np.array([1.0, np.sqrt(3.0) * T])
        P = solve_discrete_lyapunov(self._Ad, Qd)
        self._gain = self.sigma / np.sqrt(self._C @ P @ self._C) if self.sigma > 0 else 0.0
        if self._cache_U is None:  # start in the stationary distribution
            self.x = np.linalg.cholesky(P + 1e-30 * np.eye(n)) @ self.rng.standard_normal(n)
        self._cache_U = U

    def step(self, U: float) -> float:
        """Advance one step at speed U (m/s) and return w_g (m/s)."""
        if self.sigma == 0.0:
            return 0.0
        if self._cache_U is None or abs(U - self._cache_U) > 1e-6 * max(1.0, U):
            self._discretise(float(U))
        self.x = self._Ad @ self.x + self._Ld @ self.rng.standard_normal(2)
        return float(self._gain * (self._C @ self.x))

    def series(self, U: np.ndarray) -> np.ndarray:
        """w_g at consecutive steps for the speeds U (m/s), one sample per entry."""
        U = np.asarray(U, dtype=float)
        return np.array([self.step(u) for u in U])
