"""Tunnel turbulence: a seedable vertical gust with the Dryden spectrum.

Dryden vertical-gust shaping filter (MIL-F-8785C form), time constant T = L/U:

    H(s) = K (1 + sqrt(3) T s) / (1 + T s)^2

driven by white noise. K is set so that the gust's standard deviation equals the
requested intensity sigma_w exactly (from the discrete steady-state covariance), so the
user's number means what it says at every speed.
"""
from __future__ import annotations

import numpy as np
from scipy.linalg import solve_discrete_lyapunov

from aeroelastic_twin.errors import ParameterError
from aeroelastic_twin.nonlinear.integrate import expm_small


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
        # expm_small: scipy's expm costs ms per tiny matrix on a loaded machine (ramps redo this)
        self._Ad = expm_small(A * self.dt)
        # Process-noise covariance of unit white noise over one step (Van Loan).
        n = 2
        M = np.zeros((2 * n, 2 * n))
        M[:n, :n] = -A
        M[:n, n:] = np.outer(Bc, Bc)
        M[n:, n:] = A.T
        E = expm_small(M * self.dt)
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
        return float(self.block(U, 1)[0])  # one arithmetic for every block size

    def series(self, U: np.ndarray) -> np.ndarray:
        """w_g at consecutive steps for the speeds U (m/s), one sample per entry."""
        U = np.asarray(U, dtype=float)
        return np.array([self.step(u) for u in U])

    def block(self, U: float, n: int) -> np.ndarray:
        """w_g at n consecutive steps at one speed U (m/s); equals n calls of :meth:`step`
        exactly (same draws in the same order, same arithmetic), so blocks of any size give
        the same gust. The 2-state recursion runs on plain floats: a few numpy calls per
        block instead of a few per sample."""
        if self.sigma == 0.0 or n <= 0:
            return np.zeros(max(n, 0))
        if self._cache_U is None or abs(U - self._cache_U) > 1e-6 * max(1.0, U):
            self._discretise(float(U))
        (a11, a12), (a21, a22) = self._Ad.tolist()
        (l11, l12), (l21, l22) = self._Ld.tolist()
        c1, c2 = (self._gain * self._C).tolist()
        x1, x2 = self.x.tolist()
        out = [0.0] * n
        for i, (e1, e2) in enumerate(self.rng.standard_normal((n, 2)).tolist()):
            x1, x2 = (a11 * x1 + a12 * x2 + l11 * e1 + l12 * e2,
                      a21 * x1 + a22 * x2 + l21 * e1 + l22 * e2)
            out[i] = c1 * x1 + c2 * x2
        self.x = np.array([x1, x2])
        return np.array(out)
