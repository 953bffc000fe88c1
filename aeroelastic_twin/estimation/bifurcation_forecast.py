"""Bifurcation forecast before flutter, from the amplitude dependence of pluck decays.

Near a Hopf bifurcation the flutter mode's amplitude A obeys, to cubic order, the normal
form dA/dt = -sigma(A) A with sigma(A) = sigma0(U) + beta(U) A^2 (Ghadami & Epureanu
2016, J. Comput. Nonlinear Dynam. 11(6) 061009: the recovery rate after a perturbation,
measured before flutter, gives the post-flutter behaviour). With A the pitch amplitude
(rad) of the mode and z' = lambda z + c1 |z|^2 z (nonlinear.normal_form), beta =
-Re c1 / (4 |q_alpha|^2) 1/(s rad^2). beta > 0 (decay faster at large amplitude) is a
supercritical Hopf: a stable LCO of amplitude A^2 = -sigma0(U) / beta grows from U_f.
beta < 0 is subcritical: an unstable LCO A^2 = sigma0(U) / |beta| exists below U_f, and
a large enough disturbance there can jump to a large LCO before the linear flutter speed.

Per dwell (``measure_pluck_decay``, called by estimation.dwell_id for ``analyse`` and
the live estimator alike): the pitch signal after the pluck is bandpassed around the
flutter mode, its envelope A(t) is kept while it rings ``k_background`` (4) times
above the background (the RMS envelope of the dwell's quiet last quarter, the
turbulence-driven response), and ``fit_decay`` fits ln A(t) = c - sigma0 t - beta
int A^2 dt by generalised least squares. The covariance of ln A is that of a stationary
response of the same mode (B^2 / 2 / (A_i A_j) exp(-sigma0 |t_i - t_j|)), so the std
of beta allows for the slowly varying turbulence response that biases the decay.

Across speeds (``forecast_bifurcation``): beta of the dwells at or above
``near_fraction`` of U_f (those nearest the Hopf, whose beta is the one that counts)
is combined by inverse variance; the criticality is decided when |beta| exceeds
``z_decide`` std and no dwell shows the opposite sign by ``z_conflict`` std; otherwise
``undetermined`` with the reason. LCO amplitude versus speed: A = sqrt(-sigma0(U) /
beta) with sigma0 linear from the top speed's fitted value to zero at the predicted U_f.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Any, Sequence

import numpy as np
from scipy.linalg import solve_triangular
from scipy.ndimage import uniform_filter1d
from scipy.signal import butter, sosfiltfilt

#: independent error of each ln A sample (-): envelope ripple and model error beyond the
#: turbulence response (1 %)
FLOOR_LN = 0.01


@dataclass(frozen=True)
class ForecastSettings:
    """Settings of the decay measurement and the decision (SI units).

    Attributes
    ----------
    band_ratio : bandpass from f0 / band_ratio to f0 * band_ratio around the flutter
        mode's frequency f0 (-), narrowed to stop short of the other mode.
    envelope_rate_hz : rate of the envelope samples fitted (Hz; about the band's width:
        the period-averaged envelope varies no faster, and the fit is O(n^3)).
    skip_s : skipped after the pluck (s): filter transient and the other mode's ring.
    quiet_fraction : last fraction of the dwell whose envelope is the background (-).
    k_background : the envelope must exceed this times the background RMS envelope (-).
    min_cycles : fewest cycles of the flutter mode above the background for a fit (-).
    near_fraction : dwells at or above this fraction of U_f are combined (-).
    z_decide : |beta| / std needed to decide. z_conflict : a dwell whose beta has the
        opposite sign by this many of its own std makes the answer undetermined.
    min_speeds : fitted dwells needed in the combination (one speed cannot show that the
        dependence is not an artefact of that decay).
    lco_model_rel_std : relative std (-, on ln A) of the forecast LCO amplitude from the
        cubic model itself (sigma0 linear in U, beta read at the amplitudes the plucks
        reached), added in quadrature to the fits' own in the amplitude band. 0.10 covered
        every right forecast of the tuning seeds 0-23 but 2 of 8 on report seeds 1000-1035
        (a quadratic spring outweighing a hardening cubic: x2.2; bristol_model1 supercritical:
        x0.34-0.56); 0.5 covers all of both, reported on fresh seeds 2000-2035
        (docs/estimation.md). The amplitude is known to a factor of about 2.7 (95 %).
    """

    band_ratio: float = 1.3
    envelope_rate_hz: float = 2.0
    skip_s: float = 3.0
    quiet_fraction: float = 0.25
    k_background: float = 4.0
    min_cycles: float = 6.0
    near_fraction: float = 0.75
    z_decide: float = 3.0
    z_conflict: float = 2.0
    min_speeds: int = 2
    lco_model_rel_std: float = 0.5


@dataclass(frozen=True)
class PluckDecay:
    """The flutter mode's pitch envelope after one pluck.

    Attributes
    ----------
    t_s : (n,) times from the pluck (s), from ``skip_s`` to the dwell's end.
    amplitude_rad : (n,) envelope (rad). plunge_m : (n,) the plunge's envelope (m).
    quiet_from_s : start of the dwell's quiet end (s; its last ``quiet_fraction``).
    background_rad : RMS envelope of the quiet end (rad), pluck included if it still rings.
    frequency_hz : centre of the band (Hz).
    fit : its ``fit_decay`` (made once, at the dwell's end, not at every live update).
    """

    t_s: np.ndarray
    amplitude_rad: np.ndarray
    plunge_m: np.ndarray
    quiet_from_s: float
    background_rad: float
    frequency_hz: float
    fit: Any = None  # fit_decay's DecayFit with the measuring settings (speed NaN), or None


@dataclass(frozen=True)
class DecayFit:
    """sigma(A) = sigma0 + beta A^2 of one decay at one speed.

    speed_mps (m/s); sigma0 (1/s) and its std; beta (1/(s rad^2)) and its std;
    amplitude range fitted (rad); plunge/pitch ratio (m/rad).
    """

    speed_mps: float
    sigma0: float
    sigma0_std: float
    beta: float
    beta_std: float
    amplitude_max_rad: float
    amplitude_min_rad: float
    plunge_per_pitch_m_rad: float = math.nan


@dataclass(frozen=True)
class BifurcationForecast:
    """Criticality ('supercritical' | 'subcritical' | 'undetermined'), confidence (0-1),
    the forecast LCO [{speed_mps, pitch_amplitude_rad, plunge_amplitude_m, stable}],
    the combined amplitude coefficient beta (1/(s rad^2)) and its std, and a reason."""

    criticality: str
    confidence: float
    lco: list[dict[str, Any]] = field(default_factory=list)
    coefficient_per_s_rad2: float = math.nan
    coefficient_std: float = math.nan
    speeds_mps: tuple[float, ...] = ()
    reason: str = ""
    per_speed: tuple[tuple[float, float, float], ...] = ()  # (U m/s, beta, std) of each decay

    def to_dict(self) -> dict[str, Any]:
        c, cs = self.coefficient_per_s_rad2, self.coefficient_std
        return {"criticality": self.criticality, "confidence": self.confidence, "lco": self.lco,
                "decay_rate_amplitude_coefficient_per_s_rad2": c if math.isfinite(c) else None,
                "decay_rate_amplitude_coefficient_std": cs if math.isfinite(cs) else None,
                "speeds_mps": list(self.speeds_mps), "reason": self.reason,
                "per_speed": [{"speed_mps": u, "coefficient": c, "std": sd} for u, c, sd in self.per_speed]}


def forecast_rows(dwells: Sequence[tuple[float, Any, bool]], highest_stable_speed_mps: float,
                  tolerance_mps: float = 0.05) -> list[tuple[float, Any]]:
    """The dwells the forecast may use: (speed m/s, modes) of the up-sweep in time order,
    up to the first limit cycle, at speeds up to the highest speed flown stable.

    The one selection of ``analyse`` and the live estimator. A dwell in limit cycle (or
    after one: the rig may stay on the branch), a speed flown a second time on the way
    down, or one above the highest stable speed (a dwell the fusion did not measure as
    decaying) is no pre-flutter free decay.

    Parameters
    ----------
    dwells : (speed m/s, ModalEstimate or None, in LCO) per dwell, in time order.
    highest_stable_speed_mps : the fusion's highest speed measured stable (m/s; NaN: none,
        so no row).
    tolerance_mps : speeds within this of each other are one speed (m/s).
    """
    rows: list[tuple[float, Any]] = []
    top = -math.inf
    for U, modes, lco in dwells:
        if lco:
            break
        if not math.isfinite(U) or U <= top + tolerance_mps:
            continue  # not a new highest speed: a down-sweep or a repeated speed
        top = U
        if modes is not None and U <= highest_stable_speed_mps + tolerance_mps:
            rows.append((float(U), modes))
    return rows


# --- one dwell: the envelope of the pluck decay -------------------------------------------

def _band(frequencies_hz: np.ndarray, k: int, ratio: float) -> tuple[float, float]:
    """(low, high) Hz around mode k, stopping halfway (geometrically) to any other mode."""
    f0 = float(frequencies_hz[k])
    lo, hi = f0 / ratio, f0 * ratio
    for j, f in enumerate(frequencies_hz):
        if j != k and np.isfinite(f) and f > 0:
            mid = math.sqrt(f0 * float(f))
            lo, hi = (max(lo, mid), hi) if f < f0 else (lo, min(hi, mid))
    return lo, hi


def _envelope(x: np.ndarray, rate_hz: float, band: tuple[float, float], f0_hz: float) -> np.ndarray:
    """Envelope sqrt(x^2 + (x' / w0)^2) of x bandpassed to ``band`` (Hz), zero phase.

    Local in time, unlike a Hilbert transform, whose 1/t kernel spreads the jump at the
    record's start (a pluck's peak) over many seconds and bends the decay's logarithm.
    """
    sos = butter(2, band, btype="bandpass", fs=rate_hz, output="sos")
    xb = sosfiltfilt(sos, x - np.mean(x))
    a2 = xb**2 + (np.gradient(xb) * rate_hz / (2 * np.pi * f0_hz)) ** 2
    # mean over one period: removes the ripple at twice the frequency that the
    # quadrature leaves when the mode's frequency is not exactly f0
    n = max(int(round(rate_hz / f0_hz)), 1)
    return np.sqrt(np.maximum(uniform_filter1d(a2, n, mode="nearest"), 0.0))


def measure_pluck_decay(y: np.ndarray, rate_hz: float, k0: int, frequencies_hz: np.ndarray,
                        decay_rates: np.ndarray,
                        settings: ForecastSettings | None = None) -> tuple[PluckDecay | None, str]:
    """The flutter mode's pitch envelope after a pluck, or None and why.

    Parameters
    ----------
    y : (N, 2) [h m, alpha rad] from the dwell's start at ``rate_hz`` (Hz).
    k0 : sample of the pluck's peak.
    frequencies_hz, decay_rates : the dwell's identified modes (Hz, 1/s); the least
        damped one is the flutter mode.
    """
    s = settings or ForecastSettings()
    if y.ndim != 2 or y.shape[1] < 2 or not frequencies_hz.size:
        return None, "no pitch channel or no identified mode"
    k = int(np.argmin(decay_rates))
    f0 = float(frequencies_hz[k])
    lo, hi = _band(np.asarray(frequencies_hz, dtype=float), k, s.band_ratio)
    if not (0 < lo < f0 < hi < 0.45 * rate_hz):
        return None, f"flutter mode at {f0:.3g} Hz has no clear band"
    part = y[k0:]
    n_quiet = int(s.quiet_fraction * part.shape[0])
    if part.shape[0] < 4 * rate_hz or n_quiet < rate_hz / lo:
        return None, "dwell too short after the pluck"
    env_a = _envelope(part[:, 1], rate_hz, (lo, hi), f0)
    env_h = _envelope(part[:, 0], rate_hz, (lo, hi), f0)
    background = float(np.sqrt(np.mean(env_a[-n_quiet:] ** 2)))
    start = int(s.skip_s * rate_hz)
    if env_a[start] < s.k_background * background:
        return None, f"pluck rings at most {env_a[start] / background:.1f}x the background"
    idx = np.arange(start, part.shape[0], max(int(round(rate_hz / s.envelope_rate_hz)), 1))
    rec = PluckDecay(t_s=idx / rate_hz, amplitude_rad=env_a[idx], plunge_m=env_h[idx],
                     quiet_from_s=(part.shape[0] - n_quiet) / rate_hz, background_rad=background,
                     frequency_hz=f0)
    return replace(rec, fit=fit_decay(rec, math.nan, s)), ""


def _gls(X: np.ndarray, y: np.ndarray, t: np.ndarray, A: np.ndarray, B: float, corr_rate: float):
    """Generalised least squares of y = X coef with the covariance of ln A under a
    stationary response of RMS envelope B (rad) correlated at ``corr_rate`` (1/s):
    (coef, whitened X, whitened y), or None when the covariance is not positive."""
    C = 0.5 * B**2 / np.outer(A, A) * np.exp(-corr_rate * np.abs(t[:, None] - t[None, :]))
    C += np.diag(np.full(t.size, FLOOR_LN**2))
    try:
        L = np.linalg.cholesky(C)
    except np.linalg.LinAlgError:
        return None
    Xw, yw = solve_triangular(L, X, lower=True), solve_triangular(L, y, lower=True)
    return np.linalg.lstsq(Xw, yw, rcond=None)[0], Xw, yw


def _decay_range(d: PluckDecay, B: float, s: ForecastSettings) -> int:
    """Samples from the start while the envelope exceeds k_background x B (contiguous:
    the decay ends where it first falls to the background)."""
    above = d.amplitude_rad > s.k_background * B
    return int(np.argmin(above)) if not above.all() else above.size


def _fit_range(d: PluckDecay, n: int, B: float) -> tuple[float, DecayFit] | None:
    """GLS fit of the first n envelope samples with background B (rad): (the fitted
    ln A at the last sample, fit)."""
    t, A = d.t_s[:n], d.amplitude_rad[:n]
    a2 = np.maximum(A**2 - B**2, 0.0)
    integral = np.concatenate([[0.0], np.cumsum(0.5 * (a2[1:] + a2[:-1]) * np.diff(t))])
    X = np.column_stack([np.ones_like(t), -t, -integral])
    y = np.log(A)
    coef = np.linalg.lstsq(X, y, rcond=None)[0]
    B_eff = B
    for _ in range(3):  # the covariance depends on sigma0 and on B: refine both
        sol = _gls(X, y, t, A, B_eff, max(float(coef[1]), 0.02))
        if sol is None:
            return None
        coef, Xw, yw = sol
        in_phase = (y - X @ coef) * A  # the residual as an additive response (rad)
        B_eff = max(B, math.sqrt(2.0 * float(np.mean(in_phase**2))))
    XtX = Xw.T @ Xw
    if np.linalg.cond(XtX) > 1e14:
        return None
    cov = np.linalg.inv(XtX) * max(1.0, float(np.sum((yw - Xw @ coef) ** 2)) / (t.size - 3))
    ratio = float(np.median(d.plunge_m[:n] / A))
    return float(X[-1] @ coef), DecayFit(speed_mps=math.nan, sigma0=float(coef[1]), sigma0_std=math.sqrt(cov[1, 1]),
                          beta=float(coef[2]), beta_std=math.sqrt(cov[2, 2]),
                          amplitude_max_rad=float(A.max()), amplitude_min_rad=float(A.min()),
                          plunge_per_pitch_m_rad=ratio)


def fit_decay(d: PluckDecay, speed_mps: float, settings: ForecastSettings | None = None) -> DecayFit | None:
    """sigma(A) = sigma0 + beta A^2 of one envelope by generalised least squares.

    Model: ln A(t) = c - sigma0 t - beta int_0^t (A^2 - B^2) dt (the measured envelope
    squared exceeds the mode's by the background's B^2 on average; ln A itself is
    unbiased while A > B), fitted while A > k_background B. Error covariance: the
    stationary response of the same mode, B^2 / (2 A_i A_j) exp(-sigma0 |t_i - t_j|),
    with B the larger of the background's and the one the fit's own residuals show (a
    quiet end of a few correlation times may happen to be quiet); the std is scaled up
    by the whitened residuals when chi^2 / dof > 1. A slow decay still rings in the
    quiet end, so B is refined once: the quiet end's power less the fitted decay's
    there (at least a quarter of the first B). None when too short or singular.
    """
    s = settings or ForecastSettings()
    B = d.background_rad
    if not B > 0:
        return None
    quiet = d.t_s >= d.quiet_from_s
    out = None
    for _ in range(2):
        n = _decay_range(d, B, s)
        if n < 6 or d.t_s[n - 1] - d.t_s[0] < s.min_cycles / d.frequency_hz:
            return out  # the last good fit, if any
        sol = _fit_range(d, n, B)
        if sol is None:
            return out
        ln_end, fit = sol
        out = replace(fit, speed_mps=float(speed_mps))
        if not fit.sigma0 > 0:
            break
        # the decay's own power in the quiet end: from the fit's last sample at sigma0
        # (small there, so its amplitude dependence is spent)
        ln_pred = ln_end - fit.sigma0 * (d.t_s[quiet] - d.t_s[n - 1])
        pred2 = float(np.mean(np.exp(2 * ln_pred)))
        B = math.sqrt(max(d.background_rad**2 - pred2, (0.25 * d.background_rad) ** 2))
    return out


def decay_fits(rows: Sequence[tuple[float, Any]], settings: ForecastSettings | None = None) -> list[DecayFit]:
    """The decay fit of every row whose modes carry a ``pluck_decay`` (the one made when
    it was measured, unless other ``settings`` are given)."""
    fits = []
    for U, m in rows:
        d = getattr(m, "pluck_decay", None) if m is not None else None
        if d is None:
            continue
        f = d.fit if settings is None else fit_decay(d, U, settings)
        f = replace(f, speed_mps=float(U)) if f is not None else None
        if f is not None and math.isfinite(f.beta_std) and f.beta_std > 0:
            fits.append(f)
    return fits


# --- all speeds: the decision ---------------------------------------------------------------

def forecast_bifurcation(rows: Sequence[tuple[float, Any]], flutter_speed_mps: float,
                         settings: ForecastSettings | None = None,
                         fractions: Sequence[float] = (0.9, 0.95, 1.02, 1.05, 1.1),
                         flutter_speed_std_mps: float = math.nan) -> BifurcationForecast:
    """Forecast the Hopf's criticality and LCO branch from pre-flutter pluck decays.

    Parameters
    ----------
    rows : (speed m/s, modal_id.ModalEstimate) per dwell, from ``forecast_rows``.
    flutter_speed_mps : predicted U_f (m/s; NaN: the top speed flown stands in for the
        selection of near dwells, and no LCO amplitudes are forecast).
    fractions : speeds of the LCO forecast, as fractions of U_f.
    flutter_speed_std_mps : the predicted U_f's std (m/s), for the amplitude bands (NaN:
        left out of them).
    """
    return decide(decay_fits(rows, settings), len(rows), flutter_speed_mps, settings, fractions,
                  flutter_speed_std_mps)


def decide(fits: Sequence[DecayFit], n_rows: int, flutter_speed_mps: float,
           settings: ForecastSettings | None = None,
           fractions: Sequence[float] = (0.9, 0.95, 1.02, 1.05, 1.1),
           flutter_speed_std_mps: float = math.nan) -> BifurcationForecast:
    """The forecast from the per-dwell decay fits (see the module docstring)."""
    s = settings or ForecastSettings()
    per_speed = tuple((f.speed_mps, f.beta, f.beta_std) for f in fits)
    speeds = tuple(f.speed_mps for f in fits)
    if not fits:
        return BifurcationForecast("undetermined", 0.0, speeds_mps=speeds,
                                   reason=f"free decays ringing above the background at 0 speed(s) of "
                                   f"{n_rows} usable: no pluck or hammer hit rang "
                                   f"{s.k_background:g}x above the turbulence response")
    U_ref = flutter_speed_mps if math.isfinite(flutter_speed_mps) else max(speeds)
    near = [f for f in fits if f.speed_mps >= s.near_fraction * U_ref]
    if len(near) < s.min_speeds:
        return BifurcationForecast("undetermined", 0.0, speeds_mps=speeds, per_speed=per_speed,
                                   reason=f"decays at {len(near)} speed(s) at or above "
                                   f"{s.near_fraction:g} U_f (< {s.min_speeds})")
    beta, std = _combined(near)
    z = beta / std
    confidence = float(math.erf(abs(z) / math.sqrt(2)))
    out = dict(coefficient_per_s_rad2=beta, coefficient_std=std, speeds_mps=speeds, per_speed=per_speed)
    if abs(z) < s.z_decide:
        return BifurcationForecast("undetermined", confidence, [], reason=(
            f"amplitude dependence of the decay rate {beta:.3g} +/- {std:.2g} 1/(s rad^2) is within "
            f"{s.z_decide:g} std of zero"), **out)
    against = [f for f in near if np.sign(f.beta) != np.sign(beta) and abs(f.beta) >= s.z_conflict * f.beta_std]
    if against:
        return BifurcationForecast("undetermined", confidence, [], reason=(
            "the speeds disagree on the sign of the amplitude dependence: "
            + ", ".join(f"{f.speed_mps:.2f} m/s {f.beta:.3g} +/- {f.beta_std:.2g}" for f in against)
            + f" against {beta:.3g} +/- {std:.2g} combined"), **out)
    crit = "supercritical" if beta > 0 else "subcritical"
    lco = _lco_branch(fits, (beta, std), (flutter_speed_mps, flutter_speed_std_mps), fractions, crit,
                      s.lco_model_rel_std)
    return BifurcationForecast(crit, confidence, lco, reason=(
        "decay rate " + ("grows" if beta > 0 else "falls") + f" with amplitude: beta {beta:.3g} +/- "
        f"{std:.2g} 1/(s rad^2) from {len(near)} speed(s)"), **out)


def _combined(fits: Sequence[DecayFit]) -> tuple[float, float]:
    """Inverse-variance mean of beta (1/(s rad^2)) and its std."""
    w = np.array([1.0 / f.beta_std**2 for f in fits])
    b = np.array([f.beta for f in fits])
    return float(np.sum(w * b) / np.sum(w)), float(1.0 / math.sqrt(np.sum(w)))


def _lco_branch(fits: Sequence[DecayFit], beta: tuple[float, float], U_f: tuple[float, float], fractions,
                crit: str, model_rel_std: float = 0.0) -> list[dict[str, Any]]:
    """LCO amplitudes A^2 = -sigma0(U) / beta where positive (stable if supercritical),
    sigma0 linear from the top speed's fitted value to zero at U_f; beta and U_f as (value,
    std). 95 % band by the delta method on ln A^2 = ln sigma0_top + ln((1 - frac) U_f /
    (U_f - U_top)) - ln|beta|: the relative stds of sigma0_top and beta and, when given,
    U_f's (its weight 1/U_f - 1/(U_f - U_top) is large when the top speed is near U_f),
    and the cubic model's own ``model_rel_std`` on ln A."""
    (b, b_std), (U, U_std) = beta, U_f
    if not math.isfinite(U):
        return []
    top = max(fits, key=lambda f: f.speed_mps)
    if U <= top.speed_mps or not top.sigma0 > 0:
        return []
    slope = -top.sigma0 / (U - top.speed_mps)
    ratio = top.plunge_per_pitch_m_rad
    var_ln = (top.sigma0_std / top.sigma0) ** 2 + (b_std / b) ** 2
    if math.isfinite(U_std):
        var_ln += (U_std * (1.0 / U - 1.0 / (U - top.speed_mps))) ** 2
    var_ln_a = 0.25 * var_ln + model_rel_std**2  # ln A = ln A^2 / 2
    half = 1.96 * math.sqrt(var_ln_a) if math.isfinite(var_ln_a) else math.inf
    out = []
    for frac in fractions:
        u = frac * U
        a2 = -slope * (u - U) / b
        if a2 > 0:
            a = math.sqrt(a2)
            out.append({"speed_mps": u, "pitch_amplitude_rad": a,
                        "pitch_amplitude_low_rad": a * math.exp(-half),
                        "pitch_amplitude_high_rad": a * math.exp(half) if math.isfinite(half) else None,
                        "plunge_amplitude_m": a * ratio if math.isfinite(ratio) else None,
                        "stable": crit == "supercritical"})
    return out
