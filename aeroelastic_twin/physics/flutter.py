"""Linear analysis: eigenvalues versus speed, tracked modes, flutter and divergence.

Flutter is the speed where the real part of an oscillatory eigenvalue of B(U) crosses
zero (paper sect. 4); divergence is where a real eigenvalue does, i.e. det K1(U) = 0.
Both are bracketed on a speed grid and refined with Brent's method.
"""
from __future__ import annotations

from dataclasses import dataclass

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
    for i in range(1, len(speeds)):
        prev = tracked[i - 1]
        # Predict by linear extrapolation to keep identity through close approaches.
        pred = prev if i < 2 else 2 * prev - tracked[i - 2]
        cost = np.abs(pred[:, None] - osc[i][None, :])
        cost = np.where(np.isfinite(cost), cost, 1e12)
        _, cols = linear_sum_assignment(cost)
        tracked[i] = osc[i][cols]
    return RootLocus(speeds=speeds, eigenvalues=tracked, all_eigenvalues=lam_all)


@dataclass(frozen=True)
class FlutterResult:
    """Linear flutter and divergence of one model.

    Attributes
    ----------
    aero : aerodynamic model name. flutter_speed_mps : U_f (m/s).
    flutter_frequency_hz : Im(lambda)/2 pi at U_f (Hz). flutter_eigenvalue : lambda(U_f).
    growth_rate_slope : d Re(lambda)/dU at U_f (1/m). mode : which wind-off mode flutters.
    divergence_speed_mps : first speed with det K1 = 0 (m/s), or None in the range.
    """

    aero: str
    flutter_speed_mps: float
    flutter_frequency_hz: float
    flutter_eigenvalue: complex
    growth_rate_slope: float
    mode: str
    divergence_speed_mps: float | None
    speed_range_mps: tuple[float, float]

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
    dets = np.array([np.linalg.det(model.matrices(u)[2]) for u in speeds])
    sign_change = np.nonzero(np.sign(dets[:-1]) * np.sign(dets[1:]) < 0)[0]
    if sign_change.size == 0:
        return None
    i = int(sign_change[0])
    return float(brentq(lambda u: np.linalg.det(model.matrices(u)[2]), speeds[i], speeds[i + 1],
                        xtol=1e-9))


def flutter_speed(model: AeroelasticModel, U_min: float = 0.05, U_max: float = 100.0,
                  n_grid: int = 200, xtol: float = 1e-9) -> FlutterResult:
    """Lowest flutter speed in [U_min, U_max] (m/s), refined to ``xtol`` m/s.

    Raises NoFlutterError when no oscillatory mode becomes unstable in the range.
    """
    if not (0.0 <= U_min < U_max) or not np.isfinite(U_max):
        raise ValueError(f"speed range [{U_min}, {U_max}] m/s must satisfy 0 <= U_min < U_max.")
    if n_grid < 3:
        raise ValueError(f"n_grid = {n_grid}: need at least 3 grid speeds.")
    speeds = np.linspace(U_min, U_max, n_grid)
    lam = oscillatory_eigenvalues(np.linalg.eigvals(model.state_matrices(speeds)))
    # A speed with no oscillatory pair (possible at U -> 0) counts as stable.
    growth = np.max(np.where(np.isnan(lam.real), -np.inf, lam.real), axis=1)
    crossings = np.nonzero((growth[:-1] < 0) & (growth[1:] >= 0))[0]
    divergence = _divergence_speed(model, speeds)
    if growth[0] >= 0:
        raise SolverError(
            f"the model is already unstable at U_min = {U_min} m/s (max growth rate "
            f"{growth[0]:.3g} 1/s): check damping and stiffness parameters."
        )
    if crossings.size == 0:
        raise NoFlutterError(
            f"no flutter between {U_min} and {U_max} m/s for aero model '{model.params.aero}' "
            f"(max growth rate stays {growth.max():.3g} 1/s or below)."
        )
    i = int(crossings[0])
    try:
        U_f = float(brentq(lambda u: max_growth_rate(model, u), speeds[i], speeds[i + 1],
                           xtol=xtol, rtol=4 * np.finfo(float).eps))
    except ValueError as exc:  # pragma: no cover - bracket is checked above
        raise SolverError(f"flutter root-finding failed in [{speeds[i]}, {speeds[i+1]}] m/s") from exc
    lam_f = oscillatory_eigenvalues(np.linalg.eigvals(model.state_matrix(U_f)))[0]
    k = int(np.nanargmax(lam_f.real))
    du = 1e-4 * max(U_f, 1.0)
    slope = (max_growth_rate(model, U_f + du) - max_growth_rate(model, U_f - du)) / (2 * du)
    # Name the fluttering mode by tracking from the low-speed end.
    locus = root_locus(model, np.linspace(U_min, U_f, 40))
    mode_col = int(np.argmax(locus.eigenvalues[-1].real))
    return FlutterResult(
        aero=model.params.aero,
        flutter_speed_mps=U_f,
        flutter_frequency_hz=float(abs(lam_f[k].imag) / (2 * np.pi)),
        flutter_eigenvalue=complex(lam_f[k]),
        growth_rate_slope=float(slope),
        mode=MODE_NAMES[mode_col],
        divergence_speed_mps=divergence,
        speed_range_mps=(float(U_min), float(U_max)),
    )


def flutter_mode_shape(model: AeroelasticModel, U: float) -> tuple[complex, np.ndarray]:
    """The least-stable oscillatory eigenvalue at U and its right eigenvector (unit norm)."""
    lam, vecs = np.linalg.eig(model.state_matrix(float(U)))
    osc = np.nonzero(lam.imag > 1e-9)[0]
    k = osc[np.argmax(lam[osc].real)]
    v = vecs[:, k]
    return complex(lam[k]), v / np.linalg.norm(v)
