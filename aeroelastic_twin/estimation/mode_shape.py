"""A mode's shape as a reading for the model update: pitch over plunge, alpha / h (rad/m,
complex), from free decays or from SSI.

Why: on abdelkefi2013 the pitch-like mode (zeta 0.2-0.35) never passes its checks, and the
flutter mode's frequency and decay rate across speeds pin only k_h and one combination of
c_a and k_a0: with the hidden rig's exact flutter-mode poles the campaign's worst error
was 6 % (docs/estimation.md, "Model-based margin"). The same mode's shape is an
independent reading of the rest: |alpha / h| goes as k_h / k_a0 (d ln|r| / d ln k_a0 =
-1.1, / d ln k_h = +1.07) and its phase moves with c_a (-0.2 rad per unit log c_a) and k_a0
(+0.25-0.33), while a dwell reads it to about 1 % and 0.01 rad. Its phase needs the pitch
and plunge samples on one clock (a delay tau moves it by |Im lambda| tau): the fusion uses
the readings only when FusionSettings.model_shapes is set (off; docs/estimation.md, "The
flutter mode's shape").

Reading (:func:`decay_shape`): the dwell's poles are held fixed and the decay, from
``skip_s`` after the release (the release's non-modal transient and a heavily damped
pole that has died by then are left out), is fitted linearly by a constant and
e^{lambda t} (a cos + b sin) per pole still ringing; the ratio is that of the complex
amplitudes of the chosen pole in the pitch and plunge channels (a ratio of two
amplitudes of the same pole: an error of the pole moves both alike). Its stds are the
scatter of the same fit with windows of the dwell's measured stationary response added
to the fitted decay (as modal_id.background_scatter does for the poles): what the
turbulence-driven response does to it. Without a decay (:func:`ssi_shapes`): SSI's mode
shape rescaled by the channels' stds, with the jackknife's spread.

The pitch springs stiffen or soften the pitch at the mode's amplitude (abdelkefi2013: 3 %
at 20 mrad), which moves |alpha / h| by as much as the parameters do; the reading
therefore carries the mode's effective squared pitch amplitude over the fit
(``pitch_amplitude2_rad2``) and the model update evaluates its model at the equivalent
stiffness :func:`pitch_stiffness_shift` (the single-degree-of-freedom Lindstedt-Poincare
result for the quadratic and cubic pitch springs, A. H. Nayfeh and D. T. Mook, Nonlinear
Oscillations, Wiley 1979, chapter 4).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from aeroelastic_twin.errors import DataError, ParameterError
from aeroelastic_twin.estimation.modal_id import _decay_basis


@dataclass(frozen=True)
class ShapeReading:
    """The shape of one mode read from a free decay.

    Attributes
    ----------
    ratio : alpha / h of the mode (rad/m, complex: x_c(t) = Re(A_c e^{lambda t})).
    log_std : std of ln|ratio| (-). phase_std : std of arg(ratio) (rad).
    pitch_amplitude2_rad2 : the mode's squared pitch amplitude over the fit, weighted as
        the least-squares fit weighs it (sum A^4 / sum A^2 of its envelope A(t), rad^2).
    """

    ratio: complex
    log_std: float
    phase_std: float
    pitch_amplitude2_rad2: float


def _amplitudes(B: np.ndarray, y: np.ndarray, k: int) -> np.ndarray:
    """Complex amplitudes a - i b (per channel, units of y) of pole k of the basis."""
    c = np.linalg.lstsq(B, y, rcond=None)[0]
    return c[1 + 2 * k] - 1j * c[2 + 2 * k]


def decay_shape(y: np.ndarray, rate_hz: float, poles: np.ndarray, k: int, background: np.ndarray,
                skip_s: float = 0.5, n_draws: int = 16) -> ShapeReading:
    """alpha / h of pole ``k`` of ``poles`` from a free decay.

    Parameters
    ----------
    y : (N, 2) [h m, alpha rad] from the release on, at ``rate_hz`` (Hz).
    poles : (m,) the dwell's poles (1/s, Im > 0), held fixed; those decayed by more than
        e^-4.6 (1 %) at ``skip_s`` are left out of the fit.
    k : index of the pole whose shape is read.
    background : (M, 2) the dwell's stationary response (same units and rate).
    skip_s : time after the release left out (s). n_draws : background windows.

    Raises
    ------
    DataError when the record is too short, the pole is not in the fit, or the plunge
    amplitude is zero.
    """
    y = np.asarray(y, float)
    lam = np.atleast_1d(np.asarray(poles, complex))
    if y.ndim != 2 or y.shape[1] != 2:
        raise DataError(f"mode shape: y has shape {y.shape}; need (N, 2) [h m, alpha rad].")
    if not (math.isfinite(rate_hz) and rate_hz > 0):
        raise ParameterError(f"mode shape: rate_hz = {rate_hz!r} Hz must be positive.")
    if not (0 <= k < lam.size) or not np.all(np.isfinite(lam)) or np.any(lam.real >= 0):
        raise DataError(f"mode shape: pole {k} of {lam.tolist()} (1/s) is not a decaying pole.")
    k0 = int(round(skip_s * rate_hz))
    part = y[k0:]
    if part.shape[0] < 50 or not np.all(np.isfinite(part)):
        raise DataError(f"mode shape: {part.shape[0]} finite samples after {skip_s} s; need >= 50.")
    ringing = [j for j in range(lam.size) if j == k or -lam[j].real * skip_s < 4.6]
    kk = ringing.index(k)
    t = np.arange(part.shape[0]) / rate_hz
    B = _decay_basis(t, lam[ringing])
    A = _amplitudes(B, part, kk)
    if abs(A[0]) == 0:
        raise DataError("mode shape: the mode's plunge amplitude is zero.")
    r = complex(A[1] / A[0])
    # the turbulence-driven response's effect: re-fits of the fitted decay plus measured windows
    clean = B @ np.linalg.lstsq(B, part, rcond=None)[0]
    bg = np.asarray(background, float)
    if bg.ndim != 2 or bg.shape[1] != 2 or bg.shape[0] < 50 or not np.all(np.isfinite(bg)):
        log_std = phase_std = math.inf
    else:
        bg = bg - bg.mean(axis=0)
        idx = np.arange(part.shape[0])
        d_log, d_ph = [], []
        for m in range(n_draws):
            Ad = _amplitudes(B, clean + bg[(idx + m * bg.shape[0] // n_draws) % bg.shape[0]], kk)
            if abs(Ad[0]) > 0:
                q = Ad[1] / Ad[0] / r
                d_log.append(math.log(abs(q)))
                d_ph.append(float(np.angle(q)))
        log_std = float(np.sqrt(np.mean(np.square(d_log)))) if len(d_log) >= 3 else math.inf
        phase_std = float(np.sqrt(np.mean(np.square(d_ph)))) if len(d_ph) >= 3 else math.inf
    env2 = abs(A[1]) ** 2 * np.exp(2 * lam[k].real * t)
    return ShapeReading(r, log_std, phase_std, float(np.sum(env2 ** 2) / np.sum(env2)))


def combine_readings(readings: list[ShapeReading]) -> ShapeReading | None:
    """Inverse-variance mean of several readings of one mode (ln|r| and phase apart, phases
    relative to the first), stds scaled by the Birge ratio when they scatter more than
    their stds say; None when none has finite stds."""
    ok = [g for g in readings if math.isfinite(g.log_std) and math.isfinite(g.phase_std)
          and g.log_std > 0 and g.phase_std > 0]
    if not ok:
        return None
    ref = ok[0].ratio
    out = []
    for x, s in (([math.log(abs(g.ratio)) for g in ok], [g.log_std for g in ok]),
                 ([float(np.angle(g.ratio / ref)) for g in ok], [g.phase_std for g in ok])):
        x, w = np.array(x), np.array(s) ** -2.0
        m = float(np.sum(w * x) / np.sum(w))
        sd = float(1 / np.sqrt(np.sum(w)))
        birge = float(np.sqrt(np.sum(w * (x - m) ** 2) / (x.size - 1))) if x.size > 1 else 1.0
        out.append((m, sd * max(birge, 1.0)))
    (lm, ls), (pm, ps) = out
    a2 = float(np.sum([g.pitch_amplitude2_rad2 / g.log_std ** 2 for g in ok]) /
               np.sum([1 / g.log_std ** 2 for g in ok]))
    return ShapeReading(complex(math.exp(lm) * np.exp(1j * (np.angle(ref) + pm))), ls, ps, a2)


def ssi_shapes(modes, y: np.ndarray, min_std: tuple[float, float] = (0.0, 0.0)) -> tuple:
    """Per mode of an SSI estimate (modal_id.identify_modes of ``y`` (N, 2) [h m, alpha rad]):
    its shape alpha / h in rad/m, the SSI shape rescaled by the channels' stds, with the
    jackknife's spread of ln|r| and phase (at least ``min_std``, in quadrature: -, rad) and
    the record's squared pitch amplitude (4/3 mean(alpha^4) / mean(alpha^2) of the centred
    pitch: sum A^4 / sum A^2 of a slowly modulated sinusoid); None per mode where the
    jackknife has fewer than 3 segments. () unless ``y`` has the two channels."""
    y = np.asarray(y, float)
    scale = np.asarray(getattr(modes, "channel_scale", np.zeros(0)), float)
    jack = np.asarray(getattr(modes, "jackknife_shapes", np.empty((0, 0, 0))), complex)
    sh = np.asarray(modes.mode_shapes, complex)
    if y.ndim != 2 or y.shape[1] != 2 or scale.shape != (2,) or sh.shape[0] != 2:
        return ()
    a = y[:, 1] - y[:, 1].mean()
    a2 = float(4.0 / 3.0 * np.mean(a ** 4) / np.mean(a ** 2)) if np.any(a != 0) else 0.0
    out = []
    for k in range(sh.shape[1]):
        if not (np.isfinite(sh[0, k]) and np.isfinite(sh[1, k]) and sh[0, k] != 0 and sh[1, k] != 0):
            out.append(None)
            continue
        r = complex(sh[1, k] / sh[0, k] * scale[1] / scale[0])
        q = np.zeros(0)
        if jack.ndim == 3 and jack.shape[2] > k:
            with np.errstate(divide="ignore", invalid="ignore"):  # failed segments are NaN
                q = jack[:, 1, k] / jack[:, 0, k] * scale[1] / scale[0] / r
        q = q[np.isfinite(q) & (q != 0)]
        if q.size < 3:
            out.append(None)
            continue
        n = q.size
        jl, jp = np.log(np.abs(q)), np.angle(q)
        sl = math.sqrt((n - 1) / n * float(np.sum((jl - jl.mean()) ** 2)))
        sp = math.sqrt((n - 1) / n * float(np.sum((jp - jp.mean()) ** 2)))
        out.append(ShapeReading(r, math.hypot(sl, min_std[0]), math.hypot(sp, min_std[1]), a2))
    return tuple(out)


def pitch_stiffness_shift(params, amplitude2_rad2: float) -> float:
    """Equivalent change of the pitch stiffness (N m/rad) at a pitch oscillation of squared
    amplitude ``amplitude2_rad2`` (rad^2) from the rig's quadratic (k_a1) and cubic (k_a2)
    pitch springs: (3/4 k_a2 - 5/6 k_a1^2 / k_a0) A^2, the frequency shift of
    x'' + w^2 x + a2 x^2 + a3 x^3 = 0 to second order in A (Nayfeh and Mook 1979,
    chapter 4) written as a stiffness. Other effects are not accounted for."""
    e = getattr(params, "effects", None) or {}
    k1 = float(e.get("pitch_quadratic_stiffness", {}).get("k_a1", 0.0))
    k2 = float(e.get("pitch_cubic_stiffness", {}).get("k_a2", 0.0))
    return (0.75 * k2 - 5.0 / 6.0 * k1 ** 2 / float(params.k_a0)) * float(amplitude2_rad2)


def model_shape(model, U: float, pole: complex) -> tuple[complex, complex]:
    """(alpha / h rad/m, eigenvalue 1/s) of the model's mode nearest ``pole`` at speed U (m/s)."""
    from aeroelastic_twin.physics.model import ALPHA, H

    w, V = np.linalg.eig(model.state_matrix(float(U)))
    osc = np.flatnonzero(w.imag > 1e-9)
    if osc.size == 0:
        return complex(math.nan, math.nan), complex(math.nan, math.nan)
    j = int(osc[np.argmin(np.abs(w[osc] - pole))])
    return complex(V[ALPHA, j] / V[H, j]), complex(w[j])
