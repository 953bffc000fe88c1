"""Linear analysis: eigenvalues versus speed, tracked modes, flutter and divergence.

Flutter is the speed where the real part of an oscillatory eigenvalue of B(U) crosses
zero (paper sect. 4); divergence is where a real eigenvalue does, i.e. det K1(U) = 0.
Both are bracketed on a speed grid. Flutter is bracketed by the sign of a Hurwitz
determinant of the characteristic polynomial (no eigenvalues on the grid) and refined by
Newton on the critical eigenvalue with its analytic derivative (left/right eigenvectors
and dB/dU); divergence is refined with Brent's method on det K1.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import cached_property, lru_cache

import numpy as np
from scipy.optimize import brentq, linear_sum_assignment

from aeroelastic_twin.errors import NoFlutterError, SolverError
from aeroelastic_twin.physics.model import AeroelasticModel

MODE_NAMES = ("plunge", "pitch")  # wind-off mode order: lower frequency first


def eigenvalues(model: AeroelasticModel, U: float) -> np.ndarray:
    """Eigenvalues of B(U) (1/s), sorted by imaginary part."""
    lam = np.linalg.eigvals(model.state_matrix(float(U)))
    return lam[np.argsort(lam.imag)]


def oscillatory_eigenvalues(lam: np.ndarray, n_modes: int = 2) -> np.ndarray:
    """The n_modes eigenvalues with positive imaginary part and largest |Im| (by row)."""
    lam = np.atleast_2d(lam)
    key = np.where(lam.imag > 1e-9, lam.imag, -np.inf)
    idx = np.argsort(-key, axis=-1)[..., :n_modes]
    out = np.take_along_axis(lam, idx, axis=-1)
    if np.any(~np.isfinite(np.take_along_axis(key, idx, axis=-1))):
        out = np.where(np.take_along_axis(key, idx, axis=-1) > -np.inf, out, np.nan + 0j)
    return out


@dataclass(frozen=True)
class RootLocus:
    """Tracked oscillatory eigenvalues over a speed range.

    Attributes
    ----------
    speeds : (N,) m/s. eigenvalues : (N, 2) complex, 1/s, column j follows one mode.
    all_eigenvalues : (N, n_states) complex, every eigenvalue (unsorted by mode).
    mode_names : names of the columns, by wind-off frequency (lower first).
    """

    speeds: np.ndarray
    eigenvalues: np.ndarray
    all_eigenvalues: np.ndarray
    mode_names: tuple[str, ...] = MODE_NAMES

    @property
    def frequencies_hz(self) -> np.ndarray:
        """Damped frequency |Im lambda| / 2 pi (Hz), (N, 2)."""
        return np.abs(self.eigenvalues.imag) / (2 * np.pi)

    @property
    def natural_frequencies_hz(self) -> np.ndarray:
        """Undamped natural frequency |lambda| / 2 pi (Hz), (N, 2)."""
        return np.abs(self.eigenvalues) / (2 * np.pi)

    @property
    def damping_ratios(self) -> np.ndarray:
        """zeta = -Re lambda / |lambda| (-), (N, 2); negative means growing."""
        return -self.eigenvalues.real / np.abs(self.eigenvalues)


def root_locus(model: AeroelasticModel, speeds: np.ndarray) -> RootLocus:
    """Eigenvalues at every speed, oscillatory modes tracked across crossings.

    Tracking matches each speed's eigenvalues to the previous speed's by minimum total
    distance (assignment problem), so modes keep their identity where frequencies cross.
    """
    speeds = np.asarray(speeds, dtype=float)
    if speeds.ndim != 1 or speeds.size == 0 or not np.all(np.isfinite(speeds)):
        raise ValueError("speeds must be a non-empty 1-D array of finite values in m/s.")
    lam_all = np.linalg.eigvals(model.state_matrices(speeds))
    osc = oscillatory_eigenvalues(lam_all)
    tracked = np.empty_like(osc)
    # Order the first speed by frequency (plunge mode lower).
    first = osc[0][np.argsort(np.abs(osc[0].imag))]
    tracked[0] = first
    _track(osc, tracked)
    return RootLocus(speeds=speeds, eigenvalues=tracked, all_eigenvalues=lam_all)


def _track(osc: np.ndarray, tracked: np.ndarray) -> None:
    """Fill tracked[1:] with the rows of osc matched to the previous speed's modes.

    The prediction is a linear extrapolation (keeps identity through close approaches);
    the match minimises the total distance (assignment problem; two modes: swap or not).
    """
    if osc.shape[1] == 2:
        rows = np.where(np.isfinite(osc), osc, 1e12).tolist()
        p0, p1 = complex(tracked[0, 0]), complex(tracked[0, 1])
        q0 = q1 = None
        for i in range(1, len(rows)):
            a, b = rows[i]
            e0, e1 = (p0, p1) if q0 is None else (2 * p0 - q0, 2 * p1 - q1)
            swap = abs(e0 - b) + abs(e1 - a) < abs(e0 - a) + abs(e1 - b)
            q0, q1 = p0, p1
            p0, p1 = (b, a) if swap else (a, b)
            if swap:
                tracked[i] = osc[i, ::-1]
            else:
                tracked[i] = osc[i]
        return
    for i in range(1, len(osc)):
        prev = tracked[i - 1]
        pred = prev if i < 2 else 2 * prev - tracked[i - 2]
        cost = np.abs(pred[:, None] - osc[i][None, :])
        cost = np.where(np.isfinite(cost), cost, 1e12)
        _, cols = linear_sum_assignment(cost)
        tracked[i] = osc[i][cols]


@dataclass(frozen=True)
class FlutterResult:
    """Linear flutter and divergence of one model.

    Attributes
    ----------
    aero : aerodynamic model name. flutter_speed_mps : U_f (m/s).
    flutter_frequency_hz : Im(lambda)/2 pi at U_f (Hz). flutter_eigenvalue : lambda(U_f).
    growth_rate_slope : d Re(lambda)/dU at U_f (1/m), analytic.
    divergence_speed_mps : first speed with det K1 = 0 (m/s), or None in the range.
    mode (property) : which wind-off mode flutters; found on first use by tracking the
    modes from the low end of the range (it costs more than the flutter solve itself).
    """

    aero: str
    flutter_speed_mps: float
    flutter_frequency_hz: float
    flutter_eigenvalue: complex
    growth_rate_slope: float
    divergence_speed_mps: float | None
    speed_range_mps: tuple[float, float]
    model: AeroelasticModel | None = field(default=None, repr=False, compare=False)

    @cached_property
    def mode(self) -> str:
        """Name of the wind-off mode that flutters (MODE_NAMES)."""
        return _flutter_mode_name(self.model, self.speed_range_mps[0], self.flutter_speed_mps)

    def to_dict(self) -> dict:
        return {
            "aero": self.aero,
            "flutter_speed_mps": self.flutter_speed_mps,
            "flutter_frequency_hz": self.flutter_frequency_hz,
            "flutter_eigenvalue": [self.flutter_eigenvalue.real, self.flutter_eigenvalue.imag],
            "growth_rate_slope_per_m": self.growth_rate_slope,
            "flutter_mode": self.mode,
            "divergence_speed_mps": self.divergence_speed_mps,
            "speed_range_mps": list(self.speed_range_mps),
        }


def max_growth_rate(model: AeroelasticModel, U: float) -> float:
    """Largest real part among the oscillatory eigenvalues at U (1/s)."""
    lam = oscillatory_eigenvalues(np.linalg.eigvals(model.state_matrix(float(U))))[0]
    return float(np.nanmax(lam.real))


def _divergence_speed(model: AeroelasticModel, speeds: np.ndarray) -> float | None:
    """First speed (m/s) in the grid range where det K1(U) changes sign, else None."""
    dets = np.linalg.det(model.stiffness_matrices(speeds))
    sign_change = np.nonzero(np.sign(dets[:-1]) * np.sign(dets[1:]) < 0)[0]
    if sign_change.size == 0:
        return None
    i = int(sign_change[0])
    return float(brentq(lambda u: np.linalg.det(model.stiffness_matrices(u)), speeds[i], speeds[i + 1],
                        xtol=1e-9))


def _det_small(P: np.ndarray) -> np.ndarray:
    """Determinants of a stack (..., m, m): explicit for m <= 3 (one pass), else LAPACK."""
    m = P.shape[-1]
    if m == 2:
        return P[..., 0, 0] * P[..., 1, 1] - P[..., 0, 1] * P[..., 1, 0]
    if m == 3:
        return (P[..., 0, 0] * (P[..., 1, 1] * P[..., 2, 2] - P[..., 1, 2] * P[..., 2, 1])
                - P[..., 0, 1] * (P[..., 1, 0] * P[..., 2, 2] - P[..., 1, 2] * P[..., 2, 0])
                + P[..., 0, 2] * (P[..., 1, 0] * P[..., 2, 1] - P[..., 1, 1] * P[..., 2, 0]))
    return np.linalg.det(P)


@lru_cache(maxsize=8)
def _interpolation_matrix(n: int) -> tuple[np.ndarray, np.ndarray]:
    """Chebyshev nodes on [-1, 1] (n + 1 of them) and the inverse of their Vandermonde."""
    x = np.cos(np.pi * (np.arange(n + 1) + 0.5) / (n + 1))
    return x, np.linalg.inv(np.vander(x, n + 1, increasing=True))


def characteristic_coefficients(model: AeroelasticModel, speeds: np.ndarray) -> np.ndarray:
    """Coefficients a_0 = 1, a_1 .. a_n of det(s I - B(U)) at each speed, shape (N, n + 1).

    det(s I - B) = det(s^2 I + s M1^-1 D1 + M1^-1 K1) (second-order form); that degree-n
    polynomial is sampled at n + 1 Chebyshev points scaled to the modal frequencies and
    interpolated (well conditioned). No eigenvalues.
    """
    B = model.state_matrices(speeds)
    pos, vel = np.arange(0, model.n_states, 2), np.arange(1, model.n_states, 2)
    Kt = -B[..., vel[:, None], pos[None, :]]
    Dt = -B[..., vel[:, None], vel[None, :]]
    n, m = model.n_states, model.n_dof
    radius = math.sqrt(float(np.max(np.abs(Kt[..., np.arange(m), np.arange(m)])))) or 1.0
    x, Vinv = _interpolation_matrix(n)
    s = (radius * x)[:, None, None]
    P = s * s * np.eye(m) + s * Dt[..., None, :, :] + Kt[..., None, :, :]
    c = (_det_small(P) @ Vinv.T) / radius ** np.arange(n + 1)
    return c[..., ::-1]   # descending powers: a_0 (= 1) first


def routh_pivots(model: AeroelasticModel, speeds: np.ndarray) -> np.ndarray:
    """First column r_1 .. r_n of the Routh array of det(s I - B(U)), shape (N, n).

    All positive: every eigenvalue is in the left half-plane (Routh-Hurwitz). The
    Hurwitz determinants are their running products, Delta_k = r_1 ... r_k; Delta_{n-1}
    is a positive multiple of the product of (lambda_i + lambda_j) over eigenvalue pairs,
    so from a stable start it first vanishes where a complex pair crosses the imaginary
    axis: its sign brackets flutter without any eigenvalues.
    """
    a = characteristic_coefficients(model, speeds)
    n = a.shape[-1] - 1
    width = n // 2 + 1
    upper = np.zeros(a.shape[:-1] + (width,))
    lower = np.zeros(a.shape[:-1] + (width,))
    upper[..., :(n + 2) // 2] = a[..., 0::2]
    lower[..., :(n + 1) // 2] = a[..., 1::2]
    pivots = np.empty(a.shape[:-1] + (n,))
    pivots[..., 0] = lower[..., 0]
    with np.errstate(divide="ignore", invalid="ignore"):
        for k in range(1, n):
            nxt = np.zeros_like(lower)
            nxt[..., :-1] = upper[..., 1:] - upper[..., :1] / lower[..., :1] * lower[..., 1:]
            upper, lower = lower, nxt
            pivots[..., k] = nxt[..., 0]
    return pivots


def _critical_eigenvalue(model: AeroelasticModel, U: float) -> tuple[complex, complex]:
    """The least-stable oscillatory eigenvalue at U and its derivative d lambda / dU (1/m).

    d lambda / dU = w (dB/dU) v with v the right and w the left eigenvector, w v = 1.
    """
    lam, V = np.linalg.eig(model.state_matrix(U))
    osc = np.nonzero(lam.imag > 1e-9)[0]
    if osc.size == 0:
        return complex(-np.inf), complex(0.0)
    k = int(osc[np.argmax(lam[osc].real)])
    unit = np.zeros(lam.size)
    unit[k] = 1.0
    w = np.linalg.solve(V.T, unit)     # row k of V^-1: the left eigenvector, w v = 1
    dlam = w @ model.state_matrix_derivative(U) @ V[:, k]
    return complex(lam[k]), complex(dlam)


def _newton_flutter(model: AeroelasticModel, a: float, b: float, lam_a: complex,
                    lam_b: complex, xtol: float) -> tuple[float, complex, complex]:
    """Root of the growth rate in [a, b] (m/s) by safeguarded Newton on the tracked eigenvalue.

    lam_a, lam_b: critical eigenvalues at a and b (Re lam_a < 0 <= Re lam_b). Newton steps use the analytic
    d Re(lambda)/dU; a step that leaves the bracket (which shrinks with the sign of every
    iterate) is replaced by bisection. Returns (U_f, lambda, d lambda/dU) at the last iterate,
    within 0.1 xtol of U_f.
    """
    ga, gb = lam_a.real, lam_b.real
    U = a - ga * (b - a) / (gb - ga) if np.isfinite(ga) and gb != ga else 0.5 * (a + b)
    for _ in range(100):
        lam, dlam = _critical_eigenvalue(model, U)
        g, dg = lam.real, dlam.real
        if g == 0.0:
            return U, lam, dlam
        if g < 0:
            a = U
        else:
            b = U
        nxt = U - g / dg if dg != 0.0 and np.isfinite(dg) else 0.5 * (a + b)
        if not a < nxt < b:
            nxt = 0.5 * (a + b)
        if abs(nxt - U) <= 0.1 * xtol or b - a <= xtol:
            return nxt, lam, dlam
        U = nxt
    raise SolverError(f"flutter refinement did not converge in [{a}, {b}] m/s")  # pragma: no cover


def _growth_on_grid(model: AeroelasticModel, speeds: np.ndarray) -> np.ndarray:
    """Largest oscillatory growth rate (1/s) at each speed; no oscillatory pair counts as stable."""
    lam = oscillatory_eigenvalues(np.linalg.eigvals(model.state_matrices(speeds)))
    return np.max(np.where(np.isnan(lam.real), -np.inf, lam.real), axis=1)


def _flutter_bracket(model: AeroelasticModel, speeds: np.ndarray,
                     pivots: np.ndarray) -> tuple[float, float, complex, complex] | None:
    """Grid cell (lo, hi in m/s; critical eigenvalues there) of the first oscillatory
    instability, or None if there is none in the grid.

    Candidate cells come from sign changes of Delta_{n-1} (Routh pivots, batched and
    cheap); each is confirmed by the growth rates at its ends. If none is confirmed (e.g.
    after divergence, where real pairs can also zero it), every grid speed's eigenvalues
    are used instead.
    """
    D = np.prod(pivots[:, :-1], axis=1)
    for i in np.nonzero(~(np.sign(D[:-1]) * np.sign(D[1:]) > 0))[0][:4]:
        lo, hi = float(speeds[i]), float(speeds[i + 1])
        lam_lo, lam_hi = _critical_eigenvalue(model, lo)[0], _critical_eigenvalue(model, hi)[0]
        if lam_lo.real < 0 <= lam_hi.real:
            return lo, hi, lam_lo, lam_hi
    growth = _growth_on_grid(model, speeds)
    crossings = np.nonzero((growth[:-1] < 0) & (growth[1:] >= 0))[0]
    if crossings.size == 0:
        return None
    i = int(crossings[0])
    lo, hi = float(speeds[i]), float(speeds[i + 1])
    return lo, hi, _critical_eigenvalue(model, lo)[0], _critical_eigenvalue(model, hi)[0]


def _flutter_mode_name(model: AeroelasticModel, U_min: float, U_f: float) -> str:
    """Which wind-off mode flutters: track the modes from U_min up to U_f."""
    locus = root_locus(model, np.linspace(U_min, U_f, MODE_TRACKING_SPEEDS))
    return MODE_NAMES[int(np.argmax(locus.eigenvalues[-1].real))]


#: Speeds of the root locus that names the fluttering mode (from U_min to U_f).
MODE_TRACKING_SPEEDS = 40


def flutter_speed(model: AeroelasticModel, U_min: float = 0.05, U_max: float = 100.0,
                  n_grid: int = 200, xtol: float = 1e-9) -> FlutterResult:
    """Lowest flutter speed in [U_min, U_max] (m/s), refined to ``xtol`` m/s.

    The first unstable grid cell is bracketed (Hurwitz indicator over ``n_grid`` speeds),
    then refined by Newton on the critical eigenvalue with its analytic derivative.
    Raises NoFlutterError when no oscillatory mode becomes unstable in the range.
    """
    if not (0.0 <= U_min < U_max) or not np.isfinite(U_max):
        raise ValueError(f"speed range [{U_min}, {U_max}] m/s must satisfy 0 <= U_min < U_max.")
    if n_grid < 3:
        raise ValueError(f"n_grid = {n_grid}: need at least 3 grid speeds.")
    speeds = np.linspace(U_min, U_max, n_grid)
    pivots = routh_pivots(model, speeds)
    g0 = -np.inf if np.all(pivots[0] > 0) else max_growth_rate(model, U_min)
    if np.isfinite(g0) and g0 >= 0:
        raise SolverError(
            f"the model is already unstable at U_min = {U_min} m/s (max growth rate "
            f"{g0:.3g} 1/s): check damping and stiffness parameters."
        )
    divergence = _divergence_speed(model, speeds)
    bracket = _flutter_bracket(model, speeds, pivots)
    if bracket is None:
        raise NoFlutterError(
            f"no flutter between {U_min} and {U_max} m/s for aero model '{model.params.aero}' "
            f"(max growth rate stays {_growth_on_grid(model, speeds).max():.3g} 1/s or below)."
        )
    U_f, lam_f, dlam_f = _newton_flutter(model, *bracket, xtol)
    return FlutterResult(
        aero=model.params.aero,
        flutter_speed_mps=U_f,
        flutter_frequency_hz=float(abs(lam_f.imag) / (2 * np.pi)),
        flutter_eigenvalue=lam_f,
        growth_rate_slope=float(dlam_f.real),
        divergence_speed_mps=divergence,
        speed_range_mps=(float(U_min), float(U_max)),
        model=model,
    )


def flutter_mode_shape(model: AeroelasticModel, U: float) -> tuple[complex, np.ndarray]:
    """The least-stable oscillatory eigenvalue at U and its right eigenvector (unit norm)."""
    lam, vecs = np.linalg.eig(model.state_matrix(float(U)))
    osc = np.nonzero(lam.imag > 1e-9)[0]
    k = osc[np.argmax(lam[osc].real)]
    v = vecs[:, k]
    return complex(lam[k]), v / np.linalg.norm(v)
