"""LCO branches of the model by single-harmonic balance with bias (describing function).

Used by the discrepancy workflow to compare the model with measured limit cycles that
cannot be replayed open loop (LCOs held on the unstable branch by control-based
continuation, or summary amplitudes). For a pitch oscillation
alpha = alpha_0 + A cos(theta), the pitch-moment effects (effects.StructuralNonlinearity,
any of quadratic, cubic, free-play) are replaced by

- a mean moment M_0(alpha_0, A) (average over theta), balanced statically by the linear
  rig: alpha_0 = -C(U) M_0 with C(U) = [K1(U)^-1]_(alpha, alpha), and
- an equivalent stiffness k_eq = k_a0 + M_1 / A, M_1 the cos(theta) coefficient.

The LCO speed at amplitude A is the linear flutter speed of the rig with k_a0 -> k_eq
(tabulated once per linear rig, then interpolated), so a whole branch costs
microseconds. Stability: for flutter that grows with speed, a point is stable when the
branch speed increases with amplitude (dU/dA > 0). Limits: the second harmonic that a
quadratic term feeds back into the first is neglected, and plunge and friction effects
are not represented (only pitch-moment effects).
Reference: Gelb & Vander Velde, "Multiple-input describing functions", 1968.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from .effects import StructuralNonlinearity
from scipy.optimize import brentq

from .flutter import flutter_mode_shape, flutter_speed, max_growth_rate
from .model import ALPHA, H, AeroelasticModel
from .parameters import RigParameters

PITCH_MOMENT_EFFECTS = ("pitch_quadratic_stiffness", "pitch_cubic_stiffness", "pitch_freeplay")
_THETA = np.linspace(0.0, 2 * np.pi, 96, endpoint=False)


@dataclass(frozen=True)
class LcoBranch:
    """LCO branch versus pitch amplitude.

    Attributes
    ----------
    pitch_amplitude_rad : (N,) first-harmonic pitch amplitude A (rad).
    speed_mps : (N,) speed of the LCO (m/s), NaN where the rig does not flutter.
    plunge_amplitude_m : (N,) first-harmonic plunge amplitude (m).
    pitch_mean_rad : (N,) mean pitch alpha_0 (rad). frequency_hz : (N,) (Hz).
    stable : (N,) bool. hopf_speed_mps : linear flutter speed (m/s).
    """

    pitch_amplitude_rad: np.ndarray
    speed_mps: np.ndarray
    plunge_amplitude_m: np.ndarray
    pitch_mean_rad: np.ndarray
    frequency_hz: np.ndarray
    stable: np.ndarray
    hopf_speed_mps: float

    def amplitude_at(self, speed_mps: float, branch: str, signal: str = "h",
                     near: float | None = None) -> float:
        """Amplitude (m or rad) of the ``branch`` LCO at ``speed_mps``; 0 when there is none."""
        amp = self.plunge_amplitude_m if signal == "h" else self.pitch_amplitude_rad
        U = self.speed_mps
        want_stable = branch == "stable"
        hits = []
        for i in range(U.size - 1):
            u0, u1 = U[i], U[i + 1]
            if not (np.isfinite(u0) and np.isfinite(u1)):
                continue
            if (u0 - speed_mps) * (u1 - speed_mps) <= 0 and u0 != u1:
                if bool(self.stable[i]) == want_stable or bool(self.stable[i + 1]) == want_stable:
                    s = (speed_mps - u0) / (u1 - u0)
                    hits.append(float(amp[i] + s * (amp[i + 1] - amp[i])))
        if not hits:
            return 0.0
        if near is None:
            return hits[0]
        return min(hits, key=lambda a: abs(a - near))

    def speed_at(self, amplitude: float, signal: str = "h") -> float:
        """Branch speed (m/s) at a given amplitude (first crossing, NaN if out of range)."""
        amp = self.plunge_amplitude_m if signal == "h" else self.pitch_amplitude_rad
        ok = np.isfinite(self.speed_mps) & np.isfinite(amp)
        a, u = amp[ok], self.speed_mps[ok]
        for i in range(a.size - 1):
            if (a[i] - amplitude) * (a[i + 1] - amplitude) <= 0 and a[i] != a[i + 1]:
                s = (amplitude - a[i]) / (a[i + 1] - a[i])
                return float(u[i] + s * (u[i + 1] - u[i]))
        return math.nan

    @property
    def criticality(self) -> str:
        """'subcritical' when small LCOs exist below the Hopf speed, else 'supercritical'."""
        ok = np.isfinite(self.speed_mps)
        if ok.sum() < 2:
            return "none"
        first = self.speed_mps[ok][:3]
        return "subcritical" if np.nanmean(first) < self.hopf_speed_mps else "supercritical"

    @property
    def fold_speed_mps(self) -> float | None:
        """Lowest branch speed where stability changes (m/s), or None."""
        ok = np.isfinite(self.speed_mps)
        st = self.stable[ok]
        U = self.speed_mps[ok]
        change = np.nonzero(st[1:] != st[:-1])[0]
        return float(U[change[0]]) if change.size else None


def _linear_key(p: RigParameters) -> str:
    import json

    d = p.to_dict()
    d["effects"] = {k: v for k, v in d["effects"].items() if k not in PITCH_MOMENT_EFFECTS}
    d.pop("name", None)
    return json.dumps(d, sort_keys=True)


@lru_cache(maxsize=32)
def _stiffness_table(key: str) -> tuple[np.ndarray, ...]:
    """Flutter speed, frequency and |h/alpha| of the flutter mode vs pitch stiffness."""
    import json

    from .parameters import parameters_from_dict

    p = parameters_from_dict(json.loads(key))
    base = flutter_speed(AeroelasticModel(p), 0.05, 300.0)
    U0 = base.flutter_speed_mps
    ks = p.k_a0 * np.concatenate([np.linspace(0.1, 0.9, 12), np.linspace(0.94, 1.1, 6),
                                  np.linspace(1.2, 4.0, 16)])
    Uf, ff, ratio = (np.full(ks.size, np.nan) for _ in range(3))
    grid = np.linspace(0.05 * U0, 5.0 * U0, 80)
    for i, k in enumerate(ks):
        m = AeroelasticModel(p.replace(k_a0=float(k)))
        # Bracket the first crossing on a grid (one batched eig), refine with Brent.
        lam = np.linalg.eigvals(m.state_matrices(grid))
        growth = np.max(np.where(np.abs(lam.imag) > 1e-9, lam.real, -np.inf), axis=1)
        cross = np.nonzero((growth[:-1] < 0) & (growth[1:] >= 0))[0]
        if growth[0] >= 0 or cross.size == 0:
            continue
        j = int(cross[0])
        u = float(brentq(lambda x: max_growth_rate(m, x), grid[j], grid[j + 1], xtol=1e-7))
        lam_f, v = flutter_mode_shape(m, u)
        Uf[i], ff[i] = u, abs(lam_f.imag) / (2 * np.pi)
        ratio[i] = abs(v[H]) / max(abs(v[ALPHA]), 1e-300)
    Us = np.linspace(0.02 * U0, 1.5 * U0, 60)
    m0 = AeroelasticModel(p)
    comp = np.array([np.linalg.inv(m0.matrices(u)[2])[1, 1] for u in Us])
    return ks, Uf, ff, ratio, Us, comp, np.array([U0])


def lco_branch(params: RigParameters, pitch_amplitudes: np.ndarray, n_iter: int = 6) -> LcoBranch:
    """Describing-function LCO branch of ``params`` at the given pitch amplitudes (rad)."""
    A = np.asarray(pitch_amplitudes, dtype=float)
    ks, Uf, ff, ratio, Us, comp, U0 = _stiffness_table(_linear_key(params))
    ok = np.isfinite(Uf)
    nl = StructuralNonlinearity({k: v for k, v in params.effects.items() if k in PITCH_MOMENT_EFFECTS},
                                params.k_a0)
    cos = np.cos(_THETA)
    U = np.full(A.size, float(U0[0]))
    a0 = np.zeros(A.size)
    keq = np.full(A.size, params.k_a0)
    for _ in range(n_iter):
        C = np.interp(U, Us, comp)
        for _newton in range(4):
            alpha = a0[:, None] + A[:, None] * cos[None, :]
            m = nl.pitch_moment(alpha, np.zeros_like(alpha))
            M0 = m.mean(axis=1)
            dM = (nl.pitch_moment(alpha + 1e-7, np.zeros_like(alpha)).mean(axis=1) - M0) / 1e-7
            g = a0 + C * M0
            a0 = a0 - g / (1.0 + C * dM)
        alpha = a0[:, None] + A[:, None] * cos[None, :]
        M1 = 2.0 * (nl.pitch_moment(alpha, np.zeros_like(alpha)) * cos).mean(axis=1)
        keq = params.k_a0 + M1 / np.maximum(A, 1e-300)
        inside = (keq >= ks[ok].min()) & (keq <= ks[ok].max())
        U = np.where(inside, np.interp(keq, ks[ok], Uf[ok]), np.nan)
        U = np.where(np.isfinite(U), U, float(U0[0]))
    inside = (keq >= ks[ok].min()) & (keq <= ks[ok].max())
    # No static balance (e.g. a quadratic spring alone beyond its saddle): no LCO there.
    alpha = a0[:, None] + A[:, None] * cos[None, :]
    balance = np.abs(a0 + np.interp(U, Us, comp) * nl.pitch_moment(alpha, np.zeros_like(alpha)).mean(axis=1))
    converged = np.isfinite(a0) & (balance <= 1e-6 + 1e-3 * np.abs(A))
    U = np.where(inside & converged, U, np.nan)
    f = np.interp(keq, ks[ok], ff[ok])
    H_amp = np.interp(keq, ks[ok], ratio[ok]) * A
    dU = np.gradient(np.where(np.isfinite(U), U, 0.0), A) if A.size > 1 else np.zeros(1)
    return LcoBranch(pitch_amplitude_rad=A, speed_mps=U, plunge_amplitude_m=H_amp, pitch_mean_rad=a0,
                     frequency_hz=f, stable=dU > 0, hopf_speed_mps=float(U0[0]))
