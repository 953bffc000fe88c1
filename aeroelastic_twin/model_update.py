"""Model updating from identified modes: damping and inertia so that the model's
eigenvalues match the measured ones.

As the Bristol rig's authors did from a free decay (K. H. Lee, D. A. W. Barton,
L. Renson, "Analysis of self-excited flutter oscillations with control-based
continuation"; see shared/data/bristol-flutter-rig/README.md): the pitch damping c_a,
the plunge damping c_h and the pitch inertia I_a are adjusted; when I_a changes, k_a0 is
tied to it by the measured wind-off pitch frequency (k_a0 = I_a w_a^2), so the wind-off
pitch frequency stays what was measured.

Method: weighted nonlinear least squares (scipy.optimize.least_squares, trust-region
reflective) on log-parameters, residuals (lambda_model - lambda_identified) / |lambda|
for the real and imaginary parts of each mode at each speed, each weighted by the
identification's standard deviation when known. Model modes are matched to identified
ones by nearest eigenvalue.
"""
from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy.optimize import least_squares

from .errors import DataError, NoFlutterError, ParameterError, SolverError
from .flutter import _oscillatory, flutter_speed
from .model import AeroelasticModel
from .parameters import RigParameters

UPDATABLE = ("c_a", "c_h", "I_a", "m_T", "k_h", "k_a0")


@dataclass(frozen=True)
class ModeObservation:
    """Identified modes at one speed: eigenvalues (1/s, Im > 0) and optional std of
    their real and imaginary parts (1/s)."""

    speed_mps: float
    eigenvalues: np.ndarray
    real_std: np.ndarray | None = None
    imag_std: np.ndarray | None = None


@dataclass(frozen=True)
class ModelUpdate:
    """Result of a model update.

    Attributes
    ----------
    params : updated RigParameters. initial : the starting RigParameters.
    updated : {name: value} of the updated fields (SI units).
    residual_rms : RMS of the weighted residuals at the solution (-).
    flutter_speed_mps, initial_flutter_speed_mps : linear U_f after and before (m/s),
        NaN if no flutter is found below 100 m/s.
    model_eigenvalues : (n_obs, 2) model eigenvalues at the observed speeds after update.
    """

    params: RigParameters
    initial: RigParameters
    updated: dict[str, float]
    residual_rms: float
    flutter_speed_mps: float
    initial_flutter_speed_mps: float
    model_eigenvalues: np.ndarray

    def to_dict(self) -> dict:
        return {
            "updated": self.updated,
            "residual_rms": self.residual_rms,
            "flutter_speed_mps": self.flutter_speed_mps,
            "initial_flutter_speed_mps": self.initial_flutter_speed_mps,
        }


def _modes(model: AeroelasticModel, U: float) -> np.ndarray:
    lam = _oscillatory(np.linalg.eigvals(model.state_matrix(float(U))))[0]
    return lam[np.argsort(np.abs(lam.imag))]


def _safe_flutter(params: RigParameters) -> float:
    try:
        return flutter_speed(AeroelasticModel(params)).flutter_speed_mps
    except (NoFlutterError, SolverError):
        return math.nan


def update_model(params: RigParameters, observations: Sequence[ModeObservation],
                 parameters: Sequence[str] = ("c_a", "c_h", "I_a"), *,
                 tie_pitch_frequency: bool = True, bounds_factor: float = 20.0) -> ModelUpdate:
    """Fit ``parameters`` of ``params`` to identified modes.

    Parameters
    ----------
    params : starting rig. observations : identified modes at one or more speeds.
    parameters : fields to update, from UPDATABLE.
    tie_pitch_frequency : when I_a is updated, keep k_a0 / I_a (the wind-off pitch
        frequency squared, rad^2/s^2) fixed, as a measured wind-off frequency dictates.
    bounds_factor : each parameter stays within [value / f, value * f].

    Raises
    ------
    ParameterError for unknown fields; DataError for unusable observations;
    SolverError when the fit fails.
    """
    names = tuple(parameters)
    bad = [n for n in names if n not in UPDATABLE]
    if bad or not names:
        raise ParameterError(f"parameters = {names!r}: choose from {UPDATABLE}.")
    if tie_pitch_frequency and "I_a" in names and "k_a0" in names:
        raise ParameterError("parameters: k_a0 is tied to I_a (tie_pitch_frequency); do not fit both.")
    if not observations:
        raise DataError("no identified modes to update the model from.")
    for ob in observations:
        lam = np.asarray(ob.eigenvalues)
        if lam.shape != (2,) or not np.all(np.isfinite(lam)) or not np.isfinite(ob.speed_mps):
            raise DataError(f"observation at {ob.speed_mps} m/s: need two finite eigenvalues (1/s).")
    x0 = np.array([getattr(params, n) for n in names], dtype=float)
    if np.any(x0 <= 0):
        # a zero damping cannot be scaled in log space: start from a small positive value
        x0 = np.where(x0 > 0, x0, 1e-3)
    w_pitch2 = params.k_a0 / params.I_a

    def build(x: np.ndarray) -> RigParameters:
        kw = dict(zip(names, (float(v) for v in x)))
        if tie_pitch_frequency and "I_a" in kw:
            kw["k_a0"] = kw["I_a"] * w_pitch2
        return params.replace(**kw)

    obs = [(ob.speed_mps, np.asarray(ob.eigenvalues, dtype=complex),
            None if ob.real_std is None else np.asarray(ob.real_std, dtype=float),
            None if ob.imag_std is None else np.asarray(ob.imag_std, dtype=float)) for ob in observations]

    def residuals(logx: np.ndarray) -> np.ndarray:
        model = AeroelasticModel(build(np.exp(logx)))
        out = []
        for U, lam_id, s_re, s_im in obs:
            lam_m = _modes(model, U)
            if not np.all(np.isfinite(lam_m)):
                out.extend([10.0] * 4)
                continue
            for k in range(2):
                j = int(np.argmin(np.abs(lam_m - lam_id[k])))
                scale = abs(lam_id[k])
                # weights: the identification std when known, else 1 % of |lambda|
                wr = scale * 0.01 if s_re is None or not np.isfinite(s_re[k]) or s_re[k] <= 0 else s_re[k]
                wi = scale * 0.01 if s_im is None or not np.isfinite(s_im[k]) or s_im[k] <= 0 else s_im[k]
                out.append((lam_m[j].real - lam_id[k].real) / wr)
                out.append((lam_m[j].imag - lam_id[k].imag) / wi)
        return np.array(out)

    lo = np.log(x0 / bounds_factor)
    hi = np.log(x0 * bounds_factor)
    try:
        sol = least_squares(residuals, np.log(x0), bounds=(lo, hi), x_scale=1.0, method="trf")
    except ValueError as exc:
        raise SolverError(f"model update failed: {exc}") from exc
    if not sol.success:
        raise SolverError(f"model update did not converge: {sol.message}")
    new = build(np.exp(sol.x))
    model = AeroelasticModel(new)
    updated = {n: float(getattr(new, n)) for n in names}
    if tie_pitch_frequency and "I_a" in names:
        updated["k_a0"] = float(new.k_a0)
    return ModelUpdate(
        params=new, initial=params, updated=updated,
        residual_rms=float(np.sqrt(np.mean(sol.fun ** 2))),
        flutter_speed_mps=_safe_flutter(new), initial_flutter_speed_mps=_safe_flutter(params),
        model_eigenvalues=np.array([_modes(model, U) for U, *_ in obs]),
    )


@dataclass(frozen=True)
class DecayFit:
    """Result of a time-domain fit of the nonlinear model to a measured free decay.

    Attributes
    ----------
    params : updated RigParameters. updated : {name: value} (SI units).
    initial_state : fitted state at the window start. offsets : (plunge m, pitch rad)
        sensor offsets removed from the measurements.
    rms_error : (plunge m, pitch rad) RMS of the output error after the fit.
    initial_rms_error : the same before the fit (initial state and offsets fitted).
    flutter_speed_mps, initial_flutter_speed_mps : linear U_f after and before (m/s).
    t, h_model, alpha_model : the fitted model response (s, m, rad; offsets included).
    """

    params: RigParameters
    updated: dict[str, float]
    initial_state: np.ndarray
    offsets: tuple[float, float]
    rms_error: tuple[float, float]
    initial_rms_error: tuple[float, float]
    flutter_speed_mps: float
    initial_flutter_speed_mps: float
    t: np.ndarray
    h_model: np.ndarray
    alpha_model: np.ndarray

    def to_dict(self) -> dict:
        return {
            "updated": self.updated,
            "offsets": list(self.offsets),
            "rms_error": list(self.rms_error),
            "initial_rms_error": list(self.initial_rms_error),
            "flutter_speed_mps": self.flutter_speed_mps,
            "initial_flutter_speed_mps": self.initial_flutter_speed_mps,
        }


def fit_free_decay(params: RigParameters, t: np.ndarray, h: np.ndarray, alpha: np.ndarray,
                   speed_mps: float, parameters: Sequence[str] = ("c_a", "c_h", "I_a"), *,
                   tie_pitch_frequency: bool = True, fit_rate_hz: float = 250.0,
                   bounds_factor: float = 20.0) -> DecayFit:
    """Fit damping and inertia of the nonlinear model to a measured free decay.

    The output-error method the Bristol authors used on their decay: the full model
    (effects included) is integrated from a fitted initial state over the record and
    compared with the measured plunge and pitch; the unknowns are ``parameters`` (log
    scale, within bounds_factor of their start), the initial state (h, h', alpha,
    alpha'; lag states at rest) and constant sensor offsets of h and alpha. Residuals
    are each channel's error divided by its measured RMS. Needed because a large-
    amplitude decay of a rig with strong pitch-spring nonlinearity (Bristol model 1:
    k_a1 alpha / k_a0 ~ 0.7 at 0.05 rad) does not have the linear model's eigenvalues.

    Parameters
    ----------
    params : starting rig. t : (N,) uniform times (s). h : (N,) plunge (m). alpha : (N,)
    pitch (rad), both with any constant offset. speed_mps : tunnel speed (m/s).
    fit_rate_hz : the record is averaged down to this rate (Hz) for the fit.
    """
    from .integrate import simulate
    from .modal_id import resample_uniform

    names = tuple(parameters)
    bad = [n for n in names if n not in UPDATABLE]
    if bad or not names:
        raise ParameterError(f"parameters = {names!r}: choose from {UPDATABLE}.")
    t = np.asarray(t, dtype=float)
    h = np.asarray(h, dtype=float)
    alpha = np.asarray(alpha, dtype=float)
    if not (t.shape == h.shape == alpha.shape and t.ndim == 1 and t.size >= 50):
        raise DataError("t, h and alpha must be 1-D arrays of the same length (>= 50 samples).")
    if not (np.all(np.isfinite(t)) and np.all(np.isfinite(h)) and np.all(np.isfinite(alpha))):
        raise DataError("the decay record contains NaN or infinite samples.")
    if not (np.isfinite(speed_mps) and speed_mps >= 0):
        raise ParameterError(f"speed_mps = {speed_mps!r} m/s: must be finite and >= 0.")
    n = int(np.floor((t[-1] - t[0]) * fit_rate_hz))
    hs = resample_uniform(t, h, t[0], fit_rate_hz, n)
    as_ = resample_uniform(t, alpha, t[0], fit_rate_hz, n)
    ok = np.isfinite(hs) & np.isfinite(as_)
    ts = (np.arange(n) + 0.5) / fit_rate_hz  # bin centres, relative to t[0]
    duration = float(ts[-1])
    sh, sa = float(np.std(hs[ok])), float(np.std(as_[ok]))
    x0 = np.array([getattr(params, n_) for n_ in names], dtype=float)
    x0 = np.where(x0 > 0, x0, 1e-3)
    w_pitch2 = params.k_a0 / params.I_a
    # initial state and offsets: means and finite differences of the first samples
    off0 = np.array([np.mean(hs[ok]), np.mean(as_[ok])])
    z0 = np.array([hs[0] - off0[0], (hs[1] - hs[0]) * fit_rate_hz,
                   as_[0] - off0[1], (as_[1] - as_[0]) * fit_rate_hz])

    def build(x: np.ndarray) -> RigParameters:
        kw = dict(zip(names, (float(v) for v in x)))
        if tie_pitch_frequency and "I_a" in kw:
            kw["k_a0"] = kw["I_a"] * w_pitch2
        return params.replace(**kw)

    def response(p: RigParameters, state: np.ndarray):
        model = AeroelasticModel(p)
        Z0 = model.initial_state(h=state[0], h_dot=state[1], alpha=state[2], alpha_dot=state[3])
        # outputs at the bin centres ts (the state is fitted at ts[0])
        tr = simulate(model, duration, Z0, float(speed_mps), output_rate=fit_rate_hz,
                      t0=float(ts[0]))
        return tr.h[:n], tr.alpha[:n]

    def unpack(v: np.ndarray):
        m = len(names)
        return np.exp(v[:m]), v[m:m + 4], v[m + 4:m + 6]

    def residuals(v: np.ndarray) -> np.ndarray:
        x, state, off = unpack(v)
        try:
            hm, am = response(build(x), state)
        except SolverError:
            return np.full(2 * int(ok.sum()), 1e3)
        r = np.concatenate([((hm + off[0]) - hs)[ok] / sh, ((am + off[1]) - as_)[ok] / sa])
        return np.where(np.isfinite(r), r, 1e3)

    scale_state = np.array([sh, sh * 20, sa, sa * 20])
    v0 = np.concatenate([np.log(x0), z0, off0])
    lo = np.concatenate([np.log(x0 / bounds_factor), z0 - 20 * scale_state, off0 - 10 * np.array([sh, sa])])
    hi = np.concatenate([np.log(x0 * bounds_factor), z0 + 20 * scale_state, off0 + 10 * np.array([sh, sa])])
    xs = np.concatenate([np.ones(len(names)), scale_state, np.array([sh, sa])])
    # first fit only the initial state and offsets (parameters fixed) for the "before" error
    m = len(names)

    def residuals_state(w: np.ndarray) -> np.ndarray:
        return residuals(np.concatenate([np.log(x0), w]))

    try:
        pre = least_squares(residuals_state, v0[m:], bounds=(lo[m:], hi[m:]), x_scale=xs[m:])
        v1 = np.concatenate([np.log(x0), pre.x])
        sol = least_squares(residuals, v1, bounds=(lo, hi), x_scale=xs)
    except ValueError as exc:
        raise SolverError(f"free-decay fit failed: {exc}") from exc
    if not sol.success:
        raise SolverError(f"free-decay fit did not converge: {sol.message}")

    def errors(v: np.ndarray) -> tuple[float, float]:
        r = residuals(v)
        k_ = int(ok.sum())
        return float(np.sqrt(np.mean(r[:k_] ** 2)) * sh), float(np.sqrt(np.mean(r[k_:] ** 2)) * sa)

    x, state, off = unpack(sol.x)
    new = build(x)
    hm, am = response(new, state)
    updated = {n_: float(getattr(new, n_)) for n_ in names}
    if tie_pitch_frequency and "I_a" in names:
        updated["k_a0"] = float(new.k_a0)
    return DecayFit(
        params=new, updated=updated, initial_state=state, offsets=(float(off[0]), float(off[1])),
        rms_error=errors(sol.x), initial_rms_error=errors(v1),
        flutter_speed_mps=_safe_flutter(new), initial_flutter_speed_mps=_safe_flutter(params),
        t=t[0] + ts, h_model=hm + off[0], alpha_model=am + off[1],
    )
