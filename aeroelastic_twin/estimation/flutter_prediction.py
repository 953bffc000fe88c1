"""Data-driven flutter prediction from modes identified at increasing tunnel speeds.

Two classical sub-critical predictors, both fitted against dynamic pressure q = rho U^2 / 2:

- Zimmerman-Weissenburger flutter margin (N. H. Zimmerman and J. T. Weissenburger,
  "Prediction of flutter onset speed based on flight testing at subcritical speeds",
  J. Aircraft 1(4):190-202, 1964). For two coupled modes lambda_j = -beta_j +/- i omega_j
  the characteristic polynomial s^4 + a3 s^3 + a2 s^2 + a1 s + a0 is stable iff Routh's
  discriminant a1 a2 a3 - a1^2 - a0 a3^2 > 0; the flutter margin is that discriminant
  divided by a3^2,

      F = [a1 a2 a3 - a1^2 - a0 a3^2] / a3^2   (1/s^4),

  which is zero at flutter and, for quasi-steady aerodynamics, a quadratic in q
  (Zimmerman & Weissenburger). Fitting F(q) = B0 + B1 q + B2 q^2 and taking its first
  positive root gives q_f, hence U_f = sqrt(2 q_f / rho).
- Damping extrapolation: the decay rate beta (1/s) of the least-stable mode fitted by a
  quadratic (linear with only two speeds) and extrapolated to zero, once against q and
  once against U; neither is exact, so the estimate is the mean of the two roots and the
  band the union of the two bands (a model-form allowance).

Uncertainty: Monte Carlo propagation of each speed's identified eigenvalue standard
deviations (independent Gaussian decay rates and frequencies per mode and speed), the
fit repeated per draw, widened by the Birge ratio sqrt(chi^2/dof) of the weighted fit
when the points scatter more than their standard deviations allow (R. T. Birge, Phys.
Rev. 40:207, 1932); the band is the 2.5 and 97.5 percentiles (95 %). Draws whose fit
has no positive root in range are counted; they widen the band to infinity when more
than 2.5 % of draws fail.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from aeroelastic_twin.errors import DataError, ParameterError


def zw_margin(eigenvalues: np.ndarray) -> np.ndarray:
    """Zimmerman-Weissenburger flutter margin F (1/s^4) of two-mode eigenvalue sets.

    ``eigenvalues`` is (..., 2) complex (1/s), one pole per mode with Im > 0.
    """
    lam = np.asarray(eigenvalues)
    b1, b2 = -lam[..., 0].real, -lam[..., 1].real
    w1, w2 = np.abs(lam[..., 0].imag), np.abs(lam[..., 1].imag)
    # coefficients of (s^2 + 2 b1 s + b1^2 + w1^2)(s^2 + 2 b2 s + b2^2 + w2^2)
    m1, m2 = b1**2 + w1**2, b2**2 + w2**2
    a3 = 2 * (b1 + b2)
    a2 = m1 + m2 + 4 * b1 * b2
    a1 = 2 * b1 * m2 + 2 * b2 * m1
    a0 = m1 * m2
    with np.errstate(divide="ignore", invalid="ignore"):
        return (a1 * a2 * a3 - a1**2 - a0 * a3**2) / a3**2


def dynamic_pressure(speed_mps, rho: float):
    """q = rho U^2 / 2 (Pa)."""
    return 0.5 * rho * np.asarray(speed_mps, dtype=float) ** 2


@dataclass(frozen=True)
class FlutterPrediction:
    """A predicted flutter speed with its 95 % band.

    Attributes
    ----------
    method : 'zimmerman-weissenburger' or 'damping-extrapolation'.
    flutter_speed_mps : best estimate (m/s), NaN if the fit has no root ahead.
    low_mps, high_mps : 2.5 and 97.5 percentiles of the Monte Carlo draws (m/s);
        high is inf when too many draws predict no flutter.
    coefficients : polynomial in q (Pa), highest power first (numpy.polyval order).
    speeds_mps : speeds used. margins : F (1/s^4) or decay rate (1/s) at those speeds.
    failed_fraction : share of Monte Carlo draws without a root.
    birge_ratio : sqrt(chi^2/dof) of the weighted fit (>= 1), the factor the draws were
        widened by.
    """

    method: str
    flutter_speed_mps: float
    low_mps: float
    high_mps: float
    coefficients: np.ndarray
    speeds_mps: np.ndarray
    margins: np.ndarray
    failed_fraction: float
    birge_ratio: float = 1.0

    def margin_at(self, speed_mps: float, rho: float) -> float:
        """The fitted margin (F or decay rate) at a speed (m/s)."""
        return float(np.polyval(self.coefficients, dynamic_pressure(speed_mps, rho)))

    def to_dict(self) -> dict:
        return {
            "method": self.method,
            "flutter_speed_mps": self.flutter_speed_mps,
            "flutter_speed_low_mps": self.low_mps,
            "flutter_speed_high_mps": self.high_mps,
            "speeds_mps": self.speeds_mps.tolist(),
            "margins": self.margins.tolist(),
            "failed_fraction": self.failed_fraction,
        }


def _first_root_ahead(coeffs: np.ndarray, q_min: float, q_max: float) -> np.ndarray:
    """First real root q in (q_min, q_max) (Pa) of each linear or quadratic polynomial.

    ``coeffs`` rows are highest power first; vectorised closed forms (NaN: no root).
    """
    coeffs = np.atleast_2d(np.asarray(coeffs, dtype=float))
    if coeffs.shape[1] == 2:
        with np.errstate(divide="ignore", invalid="ignore"):
            r = -coeffs[:, 1] / coeffs[:, 0]
        return np.where((r > q_min) & (r < q_max), r, np.nan)
    a, b, c = coeffs.T
    with np.errstate(divide="ignore", invalid="ignore"):
        disc = b * b - 4 * a * c
        sq = np.sqrt(np.where(disc >= 0, disc, np.nan))
        # numerically stable pair of roots
        qq = -0.5 * (b + np.copysign(sq, b))
        r1, r2 = qq / a, c / qq
    lin = np.abs(a) <= 1e-14 * (np.abs(b) + np.abs(c)) * max(1.0, q_max)
    with np.errstate(divide="ignore", invalid="ignore"):
        r_lin = -c / b
    roots = np.stack([np.where(lin, r_lin, r1), np.where(lin, np.nan, r2)], axis=1)
    roots = np.where((roots > q_min) & (roots < q_max), roots, np.nan)
    with np.errstate(invalid="ignore"):
        lowest = np.nanmin(np.where(np.isnan(roots), np.inf, roots), axis=1)
        return np.where(np.all(np.isnan(roots), axis=1), np.nan, lowest)


def _fit_rows(q: np.ndarray, values: np.ndarray, weights: np.ndarray, degree: int) -> np.ndarray:
    """Weighted least-squares polynomial fits for each row of ``values`` (highest power first)."""
    V = np.vander(q, degree + 1)  # (n, deg+1)
    Vw = V * weights[:, None]
    pinv = np.linalg.pinv(Vw)  # (deg+1, n)
    return (values * weights[None, :]) @ pinv.T


def _check_prediction_inputs(U: np.ndarray, lam: np.ndarray, rho: float, method: str) -> None:
    """Refuse an unknown method, mis-shaped or non-finite modes and a bad density."""
    if method not in ("zimmerman-weissenburger", "damping-extrapolation"):
        raise ParameterError(f"method = {method!r}: use 'zimmerman-weissenburger' or "
                             "'damping-extrapolation'.")
    if U.ndim != 1 or U.size < 2 or lam.shape != (U.size, 2):
        raise DataError(f"need eigenvalues (n, 2) at n >= 2 speeds; got speeds {U.shape}, "
                        f"eigenvalues {lam.shape}.")
    if not (np.all(np.isfinite(U)) and np.all(np.isfinite(lam))):
        raise DataError("speeds and eigenvalues must be finite.")
    if not (np.isfinite(rho) and rho > 0):
        raise ParameterError(f"rho = {rho!r} kg/m^3: must be positive.")


def _margin_function(method: str, lam: np.ndarray):
    """lams (..., 2) 1/s -> margin: ZW's F (1/s^4), or the decay rate (1/s) of the mode
    least stable at the highest speed of ``lam``."""
    if method == "zimmerman-weissenburger":
        return zw_margin
    k = int(np.argmin(-lam[-1].real))
    return lambda lams: -lams[..., k].real


def _margin_std(margins, lams: np.ndarray, s_sig: np.ndarray, f_sig: np.ndarray) -> np.ndarray:
    """Per-speed standard deviation of the margin by first-order propagation of the
    decay-rate (1/s) and frequency (Hz) standard deviations."""
    eps = 1e-6
    base = margins(lams)
    var = np.zeros_like(base)
    for k in range(2):
        for part, sig in ((1.0, -s_sig[:, k]), (1j, 2 * np.pi * f_sig[:, k])):
            d = np.zeros_like(lams)
            d[:, k] = part * np.abs(lams[:, k]) * eps
            deriv = (margins(lams + d) - base) / (np.abs(lams[:, k]) * eps)
            var += (deriv * sig) ** 2
    return np.sqrt(var)


def _birge_ratio(coeffs: np.ndarray, x: np.ndarray, m0: np.ndarray, w: np.ndarray, dof: int) -> float:
    """sqrt(chi^2 / dof) of the weighted fit, at least 1 (1 without spare points)."""
    if dof <= 0:
        return 1.0
    chi2 = float(np.sum(((np.polyval(coeffs, x) - m0) * w) ** 2))
    return max(1.0, float(np.sqrt(chi2 / dof)))


def _speed_band(speeds: np.ndarray, failed: np.ndarray) -> tuple[float, float]:
    """2.5 and 97.5 percentiles (m/s) of the draws' speeds, failed draws at infinity."""
    # a failed draw means "no flutter ahead": it sits above every root
    U_draws = np.sort(np.concatenate([speeds, np.full(int(failed.sum()), np.inf)]))
    lo = U_draws[int(np.floor(0.025 * (U_draws.size - 1)))]
    hi = U_draws[int(np.ceil(0.975 * (U_draws.size - 1)))]
    return float(lo), float(hi)


def _fit_along(x: np.ndarray, x_max: float, to_speed, m0: np.ndarray, w: np.ndarray, degree: int,
               margins, lam: np.ndarray, noise: np.ndarray) -> tuple[float, float, float, float, float, np.ndarray]:
    """Fit the margins against one abscissa (q Pa or U m/s) and propagate the draws.

    Returns (estimate m/s, band low m/s, band high m/s, failed fraction, Birge ratio,
    coefficients of the fit, highest power first).
    """
    coeffs = _fit_rows(x, m0[None, :], w, degree)[0]
    x_f = _first_root_ahead(coeffs, x.min(), x_max)[0]  # roots below the data are spurious
    # Birge ratio: when the points scatter about the fit more than their standard
    # deviations say, widen the draws by sqrt(chi^2 / dof).
    birge = _birge_ratio(coeffs, x, m0, w, x.size - (degree + 1))
    M = margins(lam[None] + birge * noise)
    x_draws = _first_root_ahead(_fit_rows(x, M, w, degree), x.min(), x_max)
    failed = ~np.isfinite(x_draws)
    lo, hi = _speed_band(to_speed(x_draws[~failed]), failed)
    centre = float(to_speed(x_f)) if np.isfinite(x_f) else float("nan")
    return centre, lo, hi, float(failed.mean()), birge, coeffs


def predict_flutter(speeds_mps: np.ndarray, eigenvalues: np.ndarray, decay_rate_std: np.ndarray,
                    frequency_std_hz: np.ndarray, rho: float, *, method: str = "zimmerman-weissenburger",
                    n_draws: int = 2000, seed: int = 0, max_speed_factor: float = 3.0) -> FlutterPrediction:
    """Predict the flutter speed from identified modes at increasing speeds.

    Parameters
    ----------
    speeds_mps : (n,) tunnel speeds of the identified dwells (m/s), n >= 2.
    eigenvalues : (n, 2) identified poles per speed (1/s), Im > 0.
    decay_rate_std : (n, 2) standard deviations of -Re lambda (1/s).
    frequency_std_hz : (n, 2) standard deviations of the frequencies (Hz).
    rho : air density (kg/m^3).
    method : 'zimmerman-weissenburger' (needs the two modes) or 'damping-extrapolation'.
    n_draws : Monte Carlo draws for the band. seed : their random seed.
    max_speed_factor : roots beyond this multiple of the highest speed are "no flutter".

    Returns
    -------
    FlutterPrediction.
    """
    U = np.asarray(speeds_mps, dtype=float)
    lam = np.asarray(eigenvalues, dtype=complex)
    s_sig = np.asarray(decay_rate_std, dtype=float)
    f_sig = np.asarray(frequency_std_hz, dtype=float)
    _check_prediction_inputs(U, lam, rho, method)
    # Unknown uncertainty: assume 10 % of the decay rate and 1 % of the frequency.
    s_sig = np.where(np.isfinite(s_sig) & (s_sig > 0), s_sig, 0.1 * np.abs(lam.real) + 1e-6)
    f_sig = np.where(np.isfinite(f_sig) & (f_sig > 0), f_sig, 0.01 * np.abs(lam.imag) / (2 * np.pi))
    degree = 2 if U.size >= 3 else 1
    margins = _margin_function(method, lam)
    m0 = margins(lam)
    w = 1.0 / np.maximum(_margin_std(margins, lam, s_sig, f_sig), 1e-12 * np.max(np.abs(m0)))
    rng = np.random.default_rng(seed)
    noise = (-s_sig[None] * rng.standard_normal((n_draws,) + lam.shape)
             + 1j * 2 * np.pi * f_sig[None] * rng.standard_normal((n_draws,) + lam.shape))
    # The abscissa of the fit: ZW's theory says q. For damping extrapolation q and U are
    # both customary and neither is exact; the two fits bracket the model-form error, so
    # the estimate is their mean and the band the union of their bands.
    abscissae = [(dynamic_pressure(U, rho), dynamic_pressure(max_speed_factor * U.max(), rho),
                  lambda r: np.sqrt(2 * r / rho))]
    if method == "damping-extrapolation":
        abscissae.append((U, max_speed_factor * U.max(), lambda r: r))
    fits = [_fit_along(x, x_max, to_speed, m0, w, degree, margins, lam, noise)
            for x, x_max, to_speed in abscissae]
    centres, los, his, fracs, birges, all_coeffs = zip(*fits)
    centre = float(np.mean(centres)) if np.all(np.isfinite(centres)) else float("nan")
    return FlutterPrediction(
        method=method, flutter_speed_mps=centre, low_mps=float(min(los)), high_mps=float(max(his)),
        coefficients=all_coeffs[0], speeds_mps=U, margins=m0, failed_fraction=max(fracs),
        birge_ratio=max(birges),
    )
