"""Model-based flutter margin: update the twin's model from identified modes, then U_f.

Maximum a posteriori fit (scipy.optimize.least_squares, trust-region reflective) of the
log of the free parameters theta = (c_a, c_h, k_a0, k_h) of the linear model, with a
Gaussian prior on log theta centred on the config's values (relative std
``DEFAULT_PRIOR_REL_STD``; the config holds no uncertainties, so these are engineering
allowances: dampings are poorly known, stiffnesses are measured wind-off). Data
residuals are (lambda_model - lambda_identified) for the real and imaginary parts of
each well-identified mode at each speed, divided by the identification std, floored
(``decay_floor_per_s`` + ``decay_floor_rel`` |Re lambda| and ``imag_floor_rel`` |Im lambda|)
because a jackknife std does not include model-form error.

Weights at the model's poles (``reweight_passes``): the identification's decay-rate std is
relative to the decay rate it read (SSI floor, decay-fit floors), so a reading too lightly
damped came with a small std and pulled the fit most: the update leaned to low damping,
i.e. a low U_f (bristol_model1 tuning seeds, docs/estimation.md "Model-based margin"). After
the first fit the stds are re-evaluated at the fitted model's pole lambda_m: the relative
std times |Re lambda_m| (the ratio |Re lambda_m| / |Re lambda| limited to
1/``max_std_rescale``..``max_std_rescale``), the floors at lambda_m, and the fit is repeated
(iteratively reweighted least squares). The part of a std an observation states as absolute
(a sweep window's, dwell_id.with_sweep_allowance: its errors do not scale with the decay rate)
is kept as it is.

Each pole's speed: an observation may give every pole the speed it was read at (the mean
airspeed over its readings' samples, dwell_id.DwellModes) and that speed's spread; the
model's eigenvalue is evaluated at the pole's own speed, and |d lambda_model / dU| times
the spread is added to its stds in quadrature (within a sweep window the speed a reading
describes is known only to its spread).

Uncertainty: Gauss-Newton covariance (J^T J)^-1 of log theta at the solution, scaled
by chi^2/dof of the data residuals when it exceeds 1, propagated to U_f by its finite-
difference gradient; the band is U_f +/- 1.96 sigma.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Sequence

import numpy as np
from scipy.optimize import least_squares

from aeroelastic_twin.errors import DataError, NoFlutterError, ParameterError, SolverError
from aeroelastic_twin.estimation.mode_shape import model_shape, pitch_stiffness_shift
from aeroelastic_twin.physics.flutter import flutter_speed, oscillatory_eigenvalues
from aeroelastic_twin.physics.model import AeroelasticModel

#: Prior relative standard deviations of the free parameters (-).
DEFAULT_PRIOR_REL_STD = {"c_a": 0.3, "c_h": 0.3, "k_a0": 0.05, "k_h": 0.05}
Z95 = 1.959963984540054


@dataclass(frozen=True)
class ModelMargin:
    """Result of the model update and its flutter speed.

    Attributes
    ----------
    params : updated RigParameters. updated : {name: value} (SI). rel_std : {name: posterior
    relative std} (-). flutter_speed_mps, low_mps, high_mps : U_f of the updated model and
    its 95 % band (m/s). prior_flutter_speed_mps : U_f of the prior model (m/s).
    chi2_per_dof : of the data residuals (-). n_modes_observed : modes used.
    n_shapes_observed : mode shapes (alpha / h readings) used.
    """

    params: Any
    updated: dict[str, float]
    rel_std: dict[str, float]
    flutter_speed_mps: float
    low_mps: float
    high_mps: float
    prior_flutter_speed_mps: float
    chi2_per_dof: float
    n_modes_observed: int
    max_chi2_per_dof: float = 25.0
    max_rel_band: float = 0.3
    n_shapes_observed: int = 0

    def check_failure(self) -> str:
        """'' when the update passes its checks, else why not."""
        if not math.isfinite(self.flutter_speed_mps):
            return "updated model has no flutter below 100 m/s"
        if not (math.isfinite(self.low_mps) and math.isfinite(self.high_mps)):
            return "band unbounded"
        if self.chi2_per_dof > self.max_chi2_per_dof:
            return (f"updated model does not explain the identified modes (chi^2/dof "
                    f"{self.chi2_per_dof:.1f} > {self.max_chi2_per_dof})")
        width = (self.high_mps - self.low_mps) / self.flutter_speed_mps
        if width > self.max_rel_band:
            return f"band {width:.0%} of U_f wide (> {self.max_rel_band:.0%}): data do not constrain the model"
        return ""

    def to_dict(self) -> dict[str, Any]:
        return {"updated": self.updated, "relative_std": self.rel_std,
                "flutter_speed_mps": self.flutter_speed_mps, "flutter_speed_low_mps": self.low_mps,
                "flutter_speed_high_mps": self.high_mps,
                "prior_flutter_speed_mps": self.prior_flutter_speed_mps,
                "chi2_per_dof": self.chi2_per_dof, "n_modes_observed": self.n_modes_observed,
                "n_shapes_observed": self.n_shapes_observed}


def _stds(lam: np.ndarray, ref: np.ndarray, s_re: np.ndarray, s_im: np.ndarray, floor_abs: float,
          floor_rel: float, imag_rel: float, max_rescale: float, s_abs: np.ndarray | float = 0.0
          ) -> tuple[np.ndarray, np.ndarray]:
    """Real and imaginary stds (1/s) of identified poles ``lam`` evaluated at the poles ``ref``
    (the identified ones, or the model's): relative decay-rate std times |Re ref|, floors at ref.
    ``s_abs`` (1/s): the part of ``s_re`` (in quadrature) that is absolute, kept unscaled."""
    scale = np.clip(np.abs(ref.real) / np.maximum(np.abs(lam.real), 1e-12), 1.0 / max_rescale, max_rescale)
    s_rel = np.sqrt(np.maximum(s_re**2 - np.square(s_abs), 0.0))
    sr = np.hypot(np.hypot(s_rel * scale, s_abs), floor_abs + floor_rel * np.abs(ref.real))
    si = np.hypot(s_im, imag_rel * np.abs(ref.imag))
    return sr, si


@dataclass
class _Obs:
    """One speed's identified poles: row speed (m/s), poles lam (1/s), their raw real and
    imaginary stds (1/s), each pole's own speed and the speed's spread (m/s), and the stds
    the fit uses (sr, si, 1/s: floors, reweighting and the speed spread applied)."""

    speed: float
    lam: np.ndarray
    s_re: np.ndarray
    s_im: np.ndarray
    speeds: np.ndarray
    speed_std: np.ndarray
    s_abs: np.ndarray = 0.0
    sr: np.ndarray = None
    si: np.ndarray = None


def _poles(model: AeroelasticModel, U: float) -> np.ndarray:
    return oscillatory_eigenvalues(np.linalg.eigvals(model.state_matrix(U)))[0]


def _matched(model: AeroelasticModel, speeds: np.ndarray, lam: np.ndarray) -> np.ndarray:
    """The model's pole nearest each identified pole ``lam[k]``, at its speed ``speeds[k]``."""
    out = np.full(lam.size, np.nan, complex)
    for k in range(lam.size):
        lm = _poles(model, float(speeds[k]))
        if np.all(np.isfinite(lm)):
            out[k] = lm[int(np.argmin(np.abs(lm - lam[k])))]
    return out


def _speed_derivative(model: AeroelasticModel, speeds: np.ndarray, lam: np.ndarray, spread: np.ndarray
                      ) -> np.ndarray:
    """d lambda_model / dU (1/s per m/s) of the model pole matched to each identified pole,
    by central differences; 0 where the speed has no spread (nothing to carry)."""
    out = np.zeros(lam.size, complex)
    for k in np.flatnonzero(spread > 0):
        u = float(speeds[k])
        h = max(1e-3 * abs(u), 1e-3)
        m0 = _matched(model, np.array([u]), lam[k:k + 1])[0]
        if not np.isfinite(m0):
            continue
        mp = _matched(model, np.array([u + h]), np.array([m0]))[0]
        mn = _matched(model, np.array([u - h]), np.array([m0]))[0]
        if np.isfinite(mp) and np.isfinite(mn):
            out[k] = (mp - mn) / (2 * h)
    return out


def _shape_terms(params: Any, prior_model: AeroelasticModel, shapes: Sequence[tuple],
                 floors: tuple[float, float], correction_rel: float, timing_std_s: float) -> list[tuple]:
    """(speed m/s, pole 1/s, ratio rad/m, ln|r| std, phase std rad, pitch amplitude^2 rad^2)
    per usable shape reading: stds with the floors, ``correction_rel`` times what the
    springs' stiffness shift moves the prior model's shape and (phase) |Im pole| times the
    timing std, in quadrature."""
    if not (math.isfinite(timing_std_s) and timing_std_s >= 0):
        raise ParameterError(f"model update: shape_timing_std_s = {timing_std_s!r} s must be finite and >= 0.")
    fl, fp = (float(v) for v in floors)
    if not (math.isfinite(fl) and math.isfinite(fp) and fl >= 0 and fp >= 0):
        raise ParameterError(f"model update: shape_floors = {floors!r} (-, rad) must be finite and >= 0.")
    if not (math.isfinite(correction_rel) and correction_rel >= 0):
        raise ParameterError(f"model update: shape_correction_rel = {correction_rel!r} (-) must be >= 0.")
    out = []
    for u, pole, g in shapes:
        r, a2 = complex(g.ratio), float(g.pitch_amplitude2_rad2)
        if not (math.isfinite(u) and u > 0 and np.isfinite(r) and r != 0 and math.isfinite(a2) and a2 >= 0
                and math.isfinite(g.log_std) and math.isfinite(g.phase_std)):
            continue  # an unusable reading adds nothing
        r0, _ = model_shape(prior_model, u, pole)
        shift = pitch_stiffness_shift(params, a2)
        r1, _ = model_shape(AeroelasticModel(params.replace(k_a0=params.k_a0 + shift)), u, pole)
        moved = r1 / r0 if np.isfinite(r0) and np.isfinite(r1) and r0 != 0 else 1.0
        sl = math.sqrt(g.log_std ** 2 + fl ** 2 + (correction_rel * math.log(abs(moved))) ** 2)
        sp = math.sqrt(g.phase_std ** 2 + fp ** 2 + (correction_rel * float(np.angle(moved))) ** 2
                       + (abs(complex(pole).imag) * timing_std_s) ** 2)
        if sl > 0 and sp > 0:
            out.append((float(u), complex(pole), r, sl, sp, a2))
    return out


def _flutter(params: Any) -> float:
    try:
        return float(flutter_speed(AeroelasticModel(params)).flutter_speed_mps)
    except (NoFlutterError, SolverError):
        return math.nan


def model_margin(params: Any, observations: Sequence[tuple], *,
                 prior_rel_std: dict[str, float] | None = None, decay_floor_per_s: float = 0.01,
                 decay_floor_rel: float = 0.05, imag_floor_rel: float = 0.002, reweight_passes: int = 2,
                 max_std_rescale: float = 3.0, shapes: Sequence[tuple] = (),
                 shape_floors: tuple[float, float] = (0.005, 0.005),
                 shape_correction_rel: float = 0.3, shape_timing_std_s: float = 0.0) -> ModelMargin:
    """Update the model from identified modes and give its flutter speed with a band.

    Parameters
    ----------
    params : prior RigParameters (from the config).
    observations : (speed m/s, eigenvalues (k,) 1/s, real std (k,) 1/s, imag std (k,) 1/s
        [, pole speeds (k,) m/s [, pole speed spreads (k,) m/s [, absolute part of the real
        std (k,) 1/s]]]) per speed; NaN stds use the floors. The absolute part (in
        quadrature; 0 by default) is not rescaled by the reweighting. Each pole's model
        eigenvalue is evaluated at its own speed (the mean over the samples it was read on;
        default the row's), and |d lambda_model / dU|
        times its speed spread is added to its stds in quadrature (the prior model's
        derivative on the first fit, the fitted model's on the reweighting passes).
    prior_rel_std : {name: relative std} of the free parameters; DEFAULT_PRIOR_REL_STD.
    decay_floor_per_s, decay_floor_rel, imag_floor_rel : std floors (1/s, -, -).
    reweight_passes : fits repeated with the stds and floors at the fitted model's poles
        (0: at the identified poles only, the old weighting).
    max_std_rescale : limit of the factor |Re lambda_model| / |Re lambda_identified| on a
        decay-rate std (-): a reading near zero damping keeps some weight.
    shapes : (speed m/s, pole 1/s, mode_shape.ShapeReading) per mode shape read: the
        model's alpha / h of its mode nearest the pole at that speed, with k_a0 raised by
        mode_shape.pitch_stiffness_shift at the reading's pitch amplitude, is fitted to the
        reading's ln|alpha / h| and phase.
    shape_floors : (ln|r| -, phase rad) added in quadrature to every shape std (model form).
    shape_correction_rel : a further std, this fraction of what the springs' stiffness
        shift moves the prior model's shape (-): the shift is a single-degree-of-freedom
        estimate.
    shape_timing_std_s : std of the timing error between the pitch and plunge samples (s):
        a delay tau moves the phase of alpha / h by |Im lambda| tau, which joins the phase std.
    """
    if not (isinstance(reweight_passes, int) and reweight_passes >= 0):
        raise ParameterError(f"model update: reweight_passes = {reweight_passes!r} (-) must be a whole number >= 0.")
    if not (math.isfinite(max_std_rescale) and max_std_rescale >= 1.0):
        raise ParameterError(f"model update: max_std_rescale = {max_std_rescale!r} (-) must be >= 1.")
    prior = dict(prior_rel_std or DEFAULT_PRIOR_REL_STD)
    names = tuple(prior)
    x0 = np.array([float(getattr(params, n)) for n in names])
    if np.any(~np.isfinite(x0)) or np.any(x0 <= 0):
        raise ParameterError(f"model update: prior values {dict(zip(names, x0))} must be positive.")
    sig_p = np.log1p(np.array([prior[n] for n in names]))
    obs = []
    for o in observations:
        U, lam, s_re, s_im = o[:4]
        lam = np.atleast_1d(np.asarray(lam, complex))
        ok = np.isfinite(lam)
        if not (math.isfinite(U) and ok.any()):
            continue
        s_re = np.nan_to_num(np.atleast_1d(np.asarray(s_re, float)), nan=0.0)[ok]
        s_im = np.nan_to_num(np.atleast_1d(np.asarray(s_im, float)), nan=0.0)[ok]
        # each pole's own speed (the mean over its readings' samples) and the speed's spread there
        u_k = np.broadcast_to(np.asarray(o[4], float), lam.shape)[ok] if len(o) > 4 else np.full(ok.sum(), U)
        u_k = np.where(np.isfinite(u_k), u_k, float(U))
        sd_u = np.broadcast_to(np.asarray(o[5], float), lam.shape)[ok] if len(o) > 5 else np.zeros(ok.sum())
        sd_u = np.where(np.isfinite(sd_u) & (sd_u > 0), sd_u, 0.0)
        if np.any(u_k <= 0) or np.any(~np.isfinite(u_k)):
            raise ParameterError(f"model update: pole speeds {u_k.tolist()} m/s must be positive.")
        # the absolute part of the decay-rate std (a sweep window's allowance): not rescaled
        s_abs = np.broadcast_to(np.asarray(o[6], float), lam.shape)[ok] if len(o) > 6 else np.zeros(ok.sum())
        if np.any(s_abs < 0):
            raise ParameterError(f"model update: absolute decay-rate stds {s_abs.tolist()} 1/s must be >= 0.")
        s_abs = np.minimum(np.nan_to_num(s_abs, nan=0.0, posinf=0.0), s_re)
        obs.append(_Obs(float(U), lam[ok], s_re, s_im, u_k, sd_u, s_abs))
    if not obs:
        raise DataError("model update: no finite identified eigenvalue.")
    prior_model = AeroelasticModel(params)
    shp = _shape_terms(params, prior_model, shapes, shape_floors, shape_correction_rel, shape_timing_std_s)
    n_data = 2 * sum(o.lam.size for o in obs) + 2 * len(shp)

    def build(logx: np.ndarray):
        return params.replace(**{n: float(v) for n, v in zip(names, np.exp(logx))})

    def weigh(model: AeroelasticModel | None) -> None:
        """The stds at the identified poles (model None) or at ``model``'s, with the speed
        spread's share (|d lambda / dU| times the spread, in quadrature, from ``model`` or
        the prior's)."""
        for o in obs:
            ref = o.lam
            if model is not None:
                m = _matched(model, o.speeds, o.lam)
                if not np.all(np.isfinite(m)):
                    continue
                ref = m
            sr, si = _stds(o.lam, ref, o.s_re, o.s_im, decay_floor_per_s, decay_floor_rel, imag_floor_rel,
                           1.0 if model is None else max_std_rescale, o.s_abs)
            d = _speed_derivative(model or prior_model, o.speeds, o.lam, o.speed_std)
            o.sr, o.si = np.hypot(sr, np.abs(d.real) * o.speed_std), np.hypot(si, np.abs(d.imag) * o.speed_std)

    def data_res(logx: np.ndarray) -> np.ndarray:
        model = AeroelasticModel(build(logx))
        out = []
        cache: dict[float, np.ndarray] = {}
        for o in obs:
            for k in range(o.lam.size):
                u = float(o.speeds[k])
                if u not in cache:
                    cache[u] = _poles(model, u)
                lm = cache[u]
                if not np.all(np.isfinite(lm)):
                    out += [1e3, 1e3]
                    continue
                m = lm[int(np.argmin(np.abs(lm - o.lam[k])))]
                out += [(m.real - o.lam[k].real) / o.sr[k], (m.imag - o.lam[k].imag) / o.si[k]]
        if shp:
            q = build(logx)
            for u, pole, r, sl, sp, a2 in shp:
                rm, _ = model_shape(AeroelasticModel(q.replace(k_a0=q.k_a0 + pitch_stiffness_shift(q, a2))), u, pole)
                if not np.isfinite(rm) or rm == 0:
                    out += [1e3, 1e3]
                    continue
                out += [math.log(abs(rm) / abs(r)) / sl, float(np.angle(rm / r)) / sp]
        return np.array(out)

    def residuals(logx: np.ndarray) -> np.ndarray:
        return np.concatenate([data_res(logx), (logx - np.log(x0)) / sig_p])

    try:
        weigh(None)
        sol = least_squares(residuals, np.log(x0), method="trf", x_scale=sig_p)
        for _ in range(reweight_passes):
            # stds at the fitted model's poles, so a reading's weight does not follow its own error
            weigh(AeroelasticModel(build(sol.x)))
            sol = least_squares(residuals, sol.x, method="trf", x_scale=sig_p)
    except ValueError as exc:
        raise SolverError(f"model update failed: {exc}") from exc
    J = sol.jac
    chi2 = float(np.sum(data_res(sol.x) ** 2))
    chi2_dof = chi2 / max(n_data - len(names), 1)
    try:
        cov = np.linalg.inv(J.T @ J) * max(1.0, chi2_dof)
    except np.linalg.LinAlgError as exc:
        raise SolverError(f"model update: singular normal matrix ({exc})") from exc
    new = build(sol.x)
    U_f = _flutter(new)
    lo = hi = math.nan
    if math.isfinite(U_f):
        grad = np.empty(len(names))
        for k in range(len(names)):
            d = np.zeros(len(names))
            d[k] = 1e-3
            grad[k] = (_flutter(build(sol.x + d)) - _flutter(build(sol.x - d))) / 2e-3
        sd = float(np.sqrt(max(grad @ cov @ grad, 0.0))) if np.all(np.isfinite(grad)) else math.nan
        lo, hi = U_f - Z95 * sd, U_f + Z95 * sd
    return ModelMargin(
        params=new, updated={n: float(getattr(new, n)) for n in names},
        rel_std={n: float(math.sqrt(cov[k, k])) for k, n in enumerate(names)},
        flutter_speed_mps=U_f, low_mps=lo, high_mps=hi, prior_flutter_speed_mps=_flutter(params),
        chi2_per_dof=chi2_dof, n_modes_observed=sum(o.lam.size for o in obs), n_shapes_observed=len(shp))
