"""The measured bifurcation diagram of a campaign, and the Hopf speed from its unstable branch.

Every record of a :class:`MeasuredExperiment` gives one point: a controlled (CBC) LCO its
mean first-harmonic amplitude on its branch, a free record its late amplitude (last of
``n_windows`` windows; 'sustained' when it keeps the first window's amplitude, as
features.hysteresis_features judges), a summary LCO its amplitudes as given.

Near a subcritical Hopf point the unstable branch has A^2 = m (U - U_H) to leading order
(normal form, docs/nonlinear.md), so a straight-line fit of amplitude squared against
speed over the measured unstable points gives U_H where the line reaches zero, as the
Bristol CBC authors do. Its 1-sigma uncertainty comes from the line's covariance (scaled
by the fit residual) by the delta method.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from aeroelastic_twin.discrepancy.features import (
    SUSTAINED_RATIO,
    MeasuredExperiment,
    MeasuredSegment,
    controlled_lco_points,
    fit_window,
)
from aeroelastic_twin.errors import DataError


@dataclass(frozen=True)
class BifurcationPoint:
    """One record's amplitude: speed (m/s), plunge (m) and pitch (rad) amplitudes,
    frequency (Hz), branch ('stable', 'unstable' or 'free'), source label, sustained."""

    speed_mps: float
    plunge_amplitude_m: float
    pitch_amplitude_rad: float
    frequency_hz: float
    branch: str
    source: str
    controlled: bool
    sustained: bool

    def to_dict(self) -> dict[str, Any]:
        return dict(self.__dict__)


@dataclass(frozen=True)
class HopfFit:
    """Straight line A^2 = slope (U - hopf_speed) through the unstable points.

    hopf_speed_mps, sigma_mps : U_H and its 1-sigma (m/s). slope : (m^2 or rad^2) per m/s.
    signal : 'h' or 'alpha'. n_points : points used. residual_rms : of A^2 (unit^2).
    """

    hopf_speed_mps: float
    sigma_mps: float
    slope: float
    signal: str
    n_points: int
    residual_rms: float

    def to_dict(self) -> dict[str, Any]:
        return dict(self.__dict__)


def _free_point(seg: MeasuredSegment, n_windows: int) -> BifurcationPoint:
    amp, freq, sustained = {}, math.nan, False
    for sig in ("h", "alpha"):
        t, x = seg.signal(sig)
        if t.size < 64:
            amp[sig] = math.nan
            continue
        edges = np.linspace(t[0], t[-1], n_windows + 1)
        first = fit_window(t[t < edges[1]], x[t < edges[1]])
        last = fit_window(t[t >= edges[-2]], x[t >= edges[-2]])
        amp[sig] = last.amplitude if math.isfinite(last.frequency_hz) else 0.0
        if sig == "alpha" or not math.isfinite(freq):
            freq = last.frequency_hz
            sustained = bool(math.isfinite(last.frequency_hz) and last.amplitude >= SUSTAINED_RATIO * first.amplitude)
    return BifurcationPoint(seg.speed_mps, amp["h"], amp["alpha"], freq, "free", seg.label, False, sustained)


def measured_bifurcation(exp: MeasuredExperiment, n_windows: int = 4) -> list[BifurcationPoint]:
    """Every record's point of the measured bifurcation diagram, sorted by speed."""
    out = []
    ctl = [s for s in exp.segments if s.controlled]
    for seg, p in zip(ctl, controlled_lco_points(exp, n_windows)):
        out.append(BifurcationPoint(p.speed_mps, p.plunge_amplitude_m, p.pitch_amplitude_rad, p.frequency_hz,
                                    p.branch, seg.label, True, True))
    out += [_free_point(s, n_windows) for s in exp.segments if not s.controlled]
    out += [BifurcationPoint(p.speed_mps, p.plunge_amplitude_m, p.pitch_amplitude_rad, p.frequency_hz, p.branch,
                             exp.source or "summary", False, True) for p in exp.lco_points]
    return sorted(out, key=lambda p: (p.speed_mps, p.branch))


def hopf_from_unstable_branch(points: list[BifurcationPoint], signal: str = "h") -> HopfFit:
    """U_H from the straight line of amplitude^2 against speed on the unstable branch."""
    key = "plunge_amplitude_m" if signal == "h" else "pitch_amplitude_rad"
    pts = [(p.speed_mps, getattr(p, key)) for p in points
           if p.branch == "unstable" and math.isfinite(getattr(p, key))]
    if len(pts) < 3:
        raise DataError(f"Hopf speed from the unstable branch needs >= 3 unstable {signal} amplitudes; "
                        f"got {len(pts)}.")
    U = np.array([u for u, _ in pts])
    y = np.array([a for _, a in pts]) ** 2
    X = np.stack([U, np.ones_like(U)], axis=1)
    coef, *_ = np.linalg.lstsq(X, y, rcond=None)
    m, b = coef
    if not m < 0:
        raise DataError(f"unstable-branch amplitude^2 does not fall with speed (slope {m:.3g} per m/s): "
                        "no subcritical Hopf point to extrapolate to.")
    r = y - X @ coef
    s2 = float(r @ r) / max(len(U) - 2, 1)
    cov = np.linalg.inv(X.T @ X) * s2
    U_H = -b / m
    grad = np.array([b / m ** 2, -1.0 / m])  # d(U_H)/d(m, b)
    sigma = math.sqrt(max(float(grad @ cov @ grad), 0.0))
    return HopfFit(float(U_H), sigma, float(m), signal, len(U), math.sqrt(float(np.mean(r * r))))
