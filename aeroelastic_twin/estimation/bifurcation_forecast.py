"""Bifurcation forecast before flutter, from the amplitude dependence of free decays.

Near a Hopf bifurcation the amplitude a of the flutter mode obeys the normal form
da/dt = -beta(U, a) a with beta(U, a) = beta0(U) + c a^2 + ..., so the decay rate of a
pluck's decay depends on its amplitude (Ghadami & Epureanu 2016, J. Comput. Nonlinear
Dynam. 11(6) 061009: the recovery rate after a perturbation, measured before flutter,
gives the post-flutter behaviour). c > 0 (decay faster at large amplitude) is a
supercritical Hopf: a stable LCO of amplitude a^2 = -beta0(U) / c grows from U_f. c < 0
is subcritical: an unstable LCO a^2 = beta0(U) / |c| exists below U_f, and a large
enough disturbance there can jump to a large LCO before the linear flutter speed.

Input (``forecast_rows``: the up-sweep dwells before any limit cycle, up to the highest
speed flown stable; the same rows in ``analyse`` and the live estimator): per speed, the
free-decay fit's early and late halves (modal_id
``amplitude_dependence``: decay rate 1/s, frequency Hz, [plunge m, pitch rad]
amplitudes, decay-rate std 1/s). c is estimated per speed from the two halves against
the pitch amplitude squared (rad^2) and extrapolated to the predicted U_f by a weighted
straight line in U (it changes with speed; the Hopf's is the one at U_f); the
criticality is decided when |c| exceeds ``z_decide`` (3) standard deviations, with
decays at ``min_speeds`` (2) speeds or more, and the speeds agree: at least
``min_significant`` (2) speeds show |c_i| >= ``z_speed`` (2) std_i on their own and all
of those have the sign of the extrapolated c; else it is ``undetermined``.
Confidence: erf(|z| / sqrt 2), the two-sided normal probability. The LCO forecast
uses beta0(U) linear from the least decay rate at the highest speed to zero at the
predicted U_f.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Sequence

import numpy as np


@dataclass(frozen=True)
class BifurcationForecast:
    """Criticality ('supercritical' | 'subcritical' | 'undetermined'), confidence (0-1),
    the forecast LCO [{speed_mps, pitch_amplitude_rad, plunge_amplitude_m, stable}],
    the combined amplitude coefficient c (1/(s rad^2)) and its std, and a reason."""

    criticality: str
    confidence: float
    lco: list[dict[str, Any]] = field(default_factory=list)
    coefficient_per_s_rad2: float = math.nan
    coefficient_std: float = math.nan
    speeds_mps: tuple[float, ...] = ()
    reason: str = ""
    per_speed: tuple[tuple[float, float, float], ...] = ()  # (U m/s, c, std) of each decay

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


def _coefficient(halves: Sequence) -> tuple[float, float, float]:
    """(c 1/(s rad^2), its std, plunge/pitch amplitude ratio m/rad) from two halves."""
    (b1, _f1, a1, s1), (b2, _f2, a2, s2) = halves[:2]
    p1, p2 = float(a1[-1]), float(a2[-1])  # pitch amplitudes (rad): the last channel
    d = p1**2 - p2**2
    if not (d > 0 and math.isfinite(b1) and math.isfinite(b2)):
        return math.nan, math.nan, math.nan
    ratio = float(a1[0]) / p1 if len(a1) > 1 and p1 > 0 else math.nan
    return (b1 - b2) / d, math.hypot(s1, s2) / d, ratio


def forecast_bifurcation(rows: Sequence[tuple[float, Any]], flutter_speed_mps: float, *,
                         z_decide: float = 3.0, min_speeds: int = 2, z_speed: float = 2.0,
                         min_significant: int = 2,
                         fractions: Sequence[float] = (0.9, 0.95, 1.02, 1.05, 1.1)) -> BifurcationForecast:
    """Forecast the Hopf's criticality and LCO branch from pre-flutter pluck decays.

    Parameters
    ----------
    rows : (speed m/s, modal_id.ModalEstimate) per dwell, from ``forecast_rows``.
    flutter_speed_mps : predicted U_f (m/s; NaN: no LCO amplitudes forecast).
    z_decide : |c| / std needed to call the criticality. min_speeds : speeds with a decay
        needed (one speed cannot show that the dependence is not an artefact).
    z_speed, min_significant : at least ``min_significant`` speeds must show |c_i| /
        std_i >= ``z_speed`` and all such speeds must agree in sign with c at U_f.
    fractions : speeds of the LCO forecast, as fractions of U_f.
    """
    coeffs, beta0 = [], []
    for U, m in rows:
        dep = getattr(m, "amplitude_dependence", ()) if m is not None else ()
        if len(dep) >= 2:
            c, cs, ratio = _coefficient(dep)
            if math.isfinite(c) and math.isfinite(cs) and cs > 0:
                coeffs.append((float(U), c, cs, ratio))
        if m is not None and m.eigenvalues.size:
            beta0.append((float(U), float(np.min(m.decay_rates))))
    if len(coeffs) < min_speeds:
        return BifurcationForecast("undetermined", 0.0, speeds_mps=tuple(r[0] for r in coeffs),
                                   reason=f"free decays with an amplitude dependence at {len(coeffs)} "
                                   f"speed(s) (< {min_speeds}) of {len(rows)} usable: no pluck or hammer hit "
                                   "rang above the response, or its late half could not be fitted")
    U = np.array([r[0] for r in coeffs])
    c = np.array([r[1] for r in coeffs])
    sig = np.array([r[2] for r in coeffs])
    per_speed = tuple((float(u), float(ci), float(si)) for u, ci, si in zip(U, c, sig))
    U_eval = flutter_speed_mps if math.isfinite(flutter_speed_mps) else float(U.max())
    c_mean, c_std = _at_flutter(U, c, sig, U_eval)
    z = c_mean / c_std
    confidence = float(math.erf(abs(z) / math.sqrt(2)))
    if abs(z) < z_decide:
        return BifurcationForecast("undetermined", confidence, [], c_mean, c_std, tuple(U.tolist()),
                                   f"amplitude dependence of the decay rate {c_mean:.3g} +/- {c_std:.2g} "
                                   f"1/(s rad^2) is within {z_decide} std of zero", per_speed)
    disagree = _inconsistency(c, sig, c_mean, z_speed, min_significant)
    if disagree:
        return BifurcationForecast("undetermined", confidence, [], c_mean, c_std, tuple(U.tolist()),
                                   disagree, per_speed)
    crit = "supercritical" if c_mean > 0 else "subcritical"
    lco = _lco_branch(beta0, c_mean, flutter_speed_mps, fractions,
                      float(np.nanmedian([r[3] for r in coeffs])), crit)
    return BifurcationForecast(crit, confidence, lco, c_mean, c_std, tuple(U.tolist()),
                               "decay rate " + ("grows" if c_mean > 0 else "falls")
                               + " with amplitude", per_speed)


def _inconsistency(c: np.ndarray, sig: np.ndarray, c_mean: float, z_speed: float,
                   min_significant: int) -> str:
    """'' when the speeds agree on the sign of c, else why not: the speeds whose own
    |c| / std is at least z_speed must number min_significant or more and all share the
    sign of the extrapolated c (on the tuning seeds of bench_campaign the half-decay
    estimates flipped sign between adjacent speeds, so one significant speed is noise)."""
    z = c / sig
    strong = z[np.abs(z) >= z_speed]
    if strong.size < min_significant:
        return (f"amplitude dependence significant (|c| >= {z_speed} std) at {strong.size} speed(s) "
                f"(< {min_significant}): the decays do not show it consistently")
    if np.any(np.sign(strong) != np.sign(c_mean)):
        return (f"the speeds disagree on the sign of the amplitude dependence ({int(np.sum(strong > 0))} "
                f"growing, {int(np.sum(strong < 0))} falling beyond {z_speed} std)")
    return ""


def _at_flutter(U: np.ndarray, c: np.ndarray, sig: np.ndarray, U_f: float) -> tuple[float, float]:
    """c(U) at U_f (1/(s rad^2)) and its std: the amplitude dependence changes with speed
    (noise-free abdelkefi2013 decays: -0.2, 3.1, 8.3, 15 at 0.6-0.9 U_f), and the Hopf's
    is the one at U_f, so a weighted straight line in U is extrapolated there (the
    weighted mean with one distinct speed); widened by the Birge ratio of the fit."""
    w = 1.0 / sig**2
    if np.unique(np.round(U, 3)).size < 2:
        mean = float(np.sum(w * c) / np.sum(w))
        return mean, float(1.0 / math.sqrt(np.sum(w)))
    A = np.column_stack([np.ones_like(U), U - U_f])
    cov = np.linalg.inv(A.T @ (A * w[:, None]))
    coef = cov @ (A.T @ (w * c))
    sd = math.sqrt(cov[0, 0])
    dof = U.size - 2
    if dof > 0:
        birge = math.sqrt(float(np.sum(w * (A @ coef - c) ** 2)) / dof)
        sd *= max(1.0, birge)
    return float(coef[0]), sd


def _lco_branch(beta0, c: float, U_f: float, fractions, ratio: float, crit: str) -> list[dict[str, Any]]:
    """LCO amplitudes a^2 = -beta0(U) / c where positive (stable if supercritical)."""
    if not math.isfinite(U_f) or len(beta0) < 1:
        return []
    beta0 = sorted(beta0)
    U_top, b_top = beta0[-1]
    if U_f <= U_top:
        return []
    slope = -b_top / (U_f - U_top)  # beta0 linear to zero at U_f, through the top speed
    out = []
    for f in fractions:
        u = f * U_f
        b = slope * (u - U_f)
        a2 = -b / c
        if a2 > 0:
            a = math.sqrt(a2)
            out.append({"speed_mps": u, "pitch_amplitude_rad": a,
                        "plunge_amplitude_m": a * ratio if math.isfinite(ratio) else None,
                        "stable": crit == "supercritical"})
    return out

