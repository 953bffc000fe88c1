"""Model updating from identified modes: damping and inertia so that the model's
eigenvalues match the measured ones.

As the Bristol rig's authors did from a free decay (K. H. Lee, D. A. W. Barton,
L. Renson, "Analysis of self-excited flutter oscillations with control-based
continuation"; see data/bristol-flutter-rig/README.md): the pitch damping c_a,
the plunge damping c_h and the pitch inertia I_a are adjusted; when I_a changes, k_a0 is
tied to it by the measured wind-off pitch frequency (k_a0 = I_a w_a^2), so the wind-off
pitch frequency stays what was measured.

Method: weighted nonlinear least squares (scipy.optimize.least_squares, trust-region
reflective) on log-parameters, residuals (lambda_model - lambda_identified) / |lambda|
for the real and imaginary parts of each mode at each speed, each weighted by the
identification's standard deviation when known. Model modes are matched to identified
ones by nearest eigenvalue.

:func:`fit_decay_authors_grey_box` is the authors' own procedure (their MATLAB grey-box
output-error fit of structure + apparent mass to the decay, unknowns r_a, c_a, c_h).
"""
from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy.optimize import least_squares

from aeroelastic_twin.errors import DataError, NoFlutterError, ParameterError, SolverError
from aeroelastic_twin.physics.flutter import flutter_speed, oscillatory_eigenvalues
from aeroelastic_twin.physics.model import AeroelasticModel
from aeroelastic_twin.physics.parameters import RigParameters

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
    lam = oscillatory_eigenvalues(np.linalg.eigvals(model.state_matrix(float(U))))[0]
    return lam[np.argsort(np.abs(lam.imag))]


def _safe_flutter(params: RigParameters) -> float:
    try:
        return flutter_speed(AeroelasticModel(params)).flutter_speed_mps
    except (NoFlutterError, SolverError):
        return math.nan


def _check_observations(names: tuple[str, ...], observations: Sequence[ModeObservation],
                        tie_pitch_frequency: bool) -> None:
    """Refuse unknown or conflicting fields and observations without two finite modes."""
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


def _as_arrays(observations: Sequence[ModeObservation]) -> list[tuple]:
    """(speed m/s, eigenvalues 1/s, real std or None, imag std or None) per observation."""
    return [(ob.speed_mps, np.asarray(ob.eigenvalues, dtype=complex),
             None if ob.real_std is None else np.asarray(ob.real_std, dtype=float),
             None if ob.imag_std is None else np.asarray(ob.imag_std, dtype=float)) for ob in observations]


def _rig_builder(params: RigParameters, names: tuple[str, ...], tie_pitch_frequency: bool):
    """A function x -> RigParameters with ``names`` set to x (SI units); with the tie,
    k_a0 follows I_a so that k_a0 / I_a (rad^2/s^2) keeps its starting value."""
    w_pitch2 = params.k_a0 / params.I_a

    def build(x: np.ndarray) -> RigParameters:
        kw = dict(zip(names, (float(v) for v in x)))
        if tie_pitch_frequency and "I_a" in kw:
            kw["k_a0"] = kw["I_a"] * w_pitch2
        return params.replace(**kw)

    return build


def _mode_residuals(model: AeroelasticModel, obs: list[tuple]) -> list[float]:
    """Weighted real and imaginary misfits (-) of the model's modes, nearest match per
    identified mode; 10 per part when the model has no finite oscillatory pair."""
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
    return out


def _solve_log_least_squares(residuals, x0: np.ndarray, bounds_factor: float):
    """Trust-region fit of log-parameters within [x0 / f, x0 * f]; SolverError on failure."""
    lo = np.log(x0 / bounds_factor)
    hi = np.log(x0 * bounds_factor)
    try:
        sol = least_squares(residuals, np.log(x0), bounds=(lo, hi), x_scale=1.0, method="trf")
    except ValueError as exc:
        raise SolverError(f"model update failed: {exc}") from exc
    if not sol.success:
        raise SolverError(f"model update did not converge: {sol.message}")
    return sol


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
    _check_observations(names, observations, tie_pitch_frequency)
    x0 = np.array([getattr(params, n) for n in names], dtype=float)
    if np.any(x0 <= 0):
        # a zero damping cannot be scaled in log space: start from a small positive value
        x0 = np.where(x0 > 0, x0, 1e-3)
    build = _rig_builder(params, names, tie_pitch_frequency)
    obs = _as_arrays(observations)
    sol = _solve_log_least_squares(
        lambda logx: np.array(_mode_residuals(AeroelasticModel(build(np.exp(logx))), obs)),
        x0, bounds_factor)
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
class GreyBoxDecayFit:
    """Result of :func:`fit_decay_authors_grey_box`.

    Attributes
    ----------
    params : updated RigParameters (I_a, k_a0 = I_a w_a^2, c_a, c_h, k_h = m_T w_h^2).
    initial : the starting RigParameters.
    radius_of_gyration : fitted r_a = sqrt(I_a / m_w) / b (-).
    updated : {name: value} of r_a and the updated rig fields (SI units).
    frequencies_hz, damping_ratios : (2,) modes of the fitted grey-box model, ascending
        frequency (Hz, -): the modes identified from the decay.
    initial_state : fitted (h m, alpha rad, h' m/s, alpha' rad/s) at the window start.
    offsets : (plunge m, pitch rad) removed from the measurements (given or fitted).
    rms_error : (plunge m, pitch rad) RMS output error after the fit.
    flutter_speed_mps, initial_flutter_speed_mps : linear U_f of the full model after and
        before (m/s), NaN if none below 100 m/s.
    reweightings : number of noise-covariance reweightings until convergence.
    t, h_model, alpha_model : fitted response (s, m, rad; offsets included).
    """

    params: RigParameters
    initial: RigParameters
    radius_of_gyration: float
    updated: dict[str, float]
    frequencies_hz: np.ndarray
    damping_ratios: np.ndarray
    initial_state: np.ndarray
    offsets: tuple[float, float]
    rms_error: tuple[float, float]
    flutter_speed_mps: float
    initial_flutter_speed_mps: float
    reweightings: int
    t: np.ndarray
    h_model: np.ndarray
    alpha_model: np.ndarray

    def to_dict(self) -> dict:
        return {
            "updated": self.updated,
            "frequencies_hz": self.frequencies_hz.tolist(),
            "damping_ratios": self.damping_ratios.tolist(),
            "offsets": list(self.offsets),
            "rms_error": list(self.rms_error),
            "flutter_speed_mps": self.flutter_speed_mps,
            "initial_flutter_speed_mps": self.initial_flutter_speed_mps,
        }


def _free_response(A: np.ndarray, x0: np.ndarray, dt: float, n: int) -> np.ndarray:
    """x(k dt) = expm(A k dt) x0 for k = 0..n-1, as an (n, len(x0)) array: exact for the
    linear model; powers of expm(A dt) by doubling (about log2(n) matrix products)."""
    from aeroelastic_twin.nonlinear.integrate import expm_small  # scipy's expm costs ~8 ms for a 4 x 4 here

    X = x0[:, None]
    P = expm_small(A * dt)
    while X.shape[1] < n:
        X = np.hstack([X, P @ X])
        P = P @ P
    return X[:, :n].T


def _decay_record(t, h, alpha) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    """The record as float arrays and its sample step (s); DataError when unusable."""
    t = np.asarray(t, dtype=float)
    h = np.asarray(h, dtype=float)
    alpha = np.asarray(alpha, dtype=float)
    if not (t.shape == h.shape == alpha.shape and t.ndim == 1 and t.size >= 50):
        raise DataError("t, h and alpha must be 1-D arrays of the same length (>= 50 samples).")
    if not (np.all(np.isfinite(t)) and np.all(np.isfinite(h)) and np.all(np.isfinite(alpha))):
        raise DataError("the decay record contains NaN or infinite samples.")
    dts = np.diff(t)
    dt = float(np.mean(dts))
    if not (dt > 0 and np.max(np.abs(dts - dt)) < 1e-6 * dt + 1e-12):
        raise DataError(f"t: samples must be uniform and increasing (mean step {dt} s).")
    return t, h, alpha, dt


def _wind_off_frequencies(params: RigParameters, pitch_rad_s: float | None,
                          plunge_rad_s: float | None) -> tuple[float, float]:
    """Measured wind-off (w_a, w_h) in rad/s, defaulting to those of ``params``."""
    w_a = math.sqrt(params.k_a0 / params.I_a) if pitch_rad_s is None else float(pitch_rad_s)
    w_h = math.sqrt(params.k_h / params.m_T) if plunge_rad_s is None else float(plunge_rad_s)
    for name, v in (("pitch_frequency_rad_s", w_a), ("plunge_frequency_rad_s", w_h)):
        if not (np.isfinite(v) and v > 0):
            raise ParameterError(f"{name} = {v!r} rad/s: must be finite and > 0.")
    return w_a, w_h


def _start_values(params: RigParameters, start) -> tuple[float, float, float, float]:
    """Starting (r_a -, c_a kg m^2/s, c_h kg/s) and the lower bound of r_a (-)."""
    if start is None:
        start = (math.sqrt(params.I_a / params.m_w) / params.b, params.c_a, params.c_h)
    r0, ca0, ch0 = (float(v) for v in start)
    # r_a must keep I_a above the static moment's bound m_w (x_a b)^2 (RigParameters)
    r_min = abs(params.x_a) * 1.001
    if not (np.isfinite(r0) and r0 > r_min and ca0 >= 0 and ch0 >= 0):
        raise ParameterError(f"start = {start!r}: need r_a > |x_a| = {abs(params.x_a)} and "
                             "damping >= 0 (kg m^2/s, kg/s).")
    return r0, ca0, ch0, r_min


def _removed_offsets(h: np.ndarray, alpha: np.ndarray, offsets) -> np.ndarray:
    """(plunge m, pitch rad) to subtract: the given ones, else the last tenth's mean."""
    if offsets is None:
        tail = max(1, h.size // 10)
        return np.array([np.mean(h[-tail:]), np.mean(alpha[-tail:])])
    off0 = np.asarray(offsets, dtype=float)
    if off0.shape != (2,) or not np.all(np.isfinite(off0)):
        raise ParameterError(f"offsets = {offsets!r}: need (plunge m, pitch rad), finite.")
    return off0


@dataclass(frozen=True)
class _GreyBox:
    """The grey-box model of a decay: unknowns v = (r_a, c_a, c_h, initial state
    (h m, alpha rad, h' m/s, alpha' rad/s), [plunge m, pitch rad offsets if fitted]).

    ``speed_mps`` None is the authors' structure + apparent mass; a speed adds the rig's
    circulatory aerodynamics at that speed.
    """

    params: RigParameters
    w_a: float
    w_h: float
    speed_mps: float | None
    r_min: float
    fit_offsets: bool
    dt: float
    n: int

    def rig(self, r_a: float, c_a: float, c_h: float) -> RigParameters:
        """The rig with I_a = m_w (r_a b)^2, k_a0 = I_a w_a^2, k_h = m_T w_h^2 (SI)."""
        p = self.params
        I_a = p.m_w * (r_a * p.b) ** 2
        return p.replace(I_a=I_a, k_a0=I_a * self.w_a ** 2, c_a=c_a, c_h=c_h, k_h=p.m_T * self.w_h ** 2)

    def state_matrix(self, p: RigParameters) -> tuple[np.ndarray, list[int]]:
        """State matrix A (1/s) and the indices of h, alpha in its state."""
        model = AeroelasticModel(p)
        if self.speed_mps is not None:
            return model.state_matrix(float(self.speed_mps)), [0, 2]
        # structure + apparent mass: the h, alpha block of the model at zero speed
        M1, D1, K1 = (m[:2, :2] for m in model.matrices(0.0))
        Mi = np.linalg.inv(M1)
        A = np.block([[np.zeros((2, 2)), np.eye(2)], [-Mi @ K1, -Mi @ D1]])
        return A, [0, 1]

    def unpack(self, v: np.ndarray):
        """((r_a, c_a, c_h), initial state, offsets) from the unknowns."""
        # unconstrained for Levenberg-Marquardt: damping enters as |c| (as in the authors'
        # model), r_a is kept above its static bound
        r_a, c_a, c_h = v[:3]
        return ((max(abs(r_a), self.r_min), abs(c_a), abs(c_h)), v[3:7],
                (v[7:9] if self.fit_offsets else np.zeros(2)))

    def response(self, v: np.ndarray) -> np.ndarray:
        """(n, 2) modelled (h m, alpha rad) at the sample times, fitted offsets added."""
        (r_a, c_a, c_h), x0, off = self.unpack(v)
        A, out = self.state_matrix(self.rig(r_a, c_a, c_h))
        z0 = np.zeros(A.shape[0])
        if self.speed_mps is None:
            z0[:] = x0[[0, 1, 2, 3]]  # [h, alpha, h', alpha']
        else:
            z0[[0, 2, 1, 3]] = x0  # Z = [h, h', alpha, alpha', lag...]: lag at rest
        return _free_response(A, z0, self.dt, self.n)[:, out] + off


def _fit_by_reweighting(gb: _GreyBox, y: np.ndarray, v0: np.ndarray, xs: np.ndarray,
                        max_reweightings: int, rtol: float) -> tuple[np.ndarray, int]:
    """Unknowns minimising det(residual covariance) by iterated whitening, and the
    number of reweightings; SolverError when a fit fails."""
    W = np.diag(1.0 / np.std(y, axis=0))
    v = v0
    k = 0
    try:
        for k in range(1, max_reweightings + 1):
            Wk = W
            # Levenberg-Marquardt (MINPACK QR): the SVD of trf's 2N x 9 Jacobian cost ~45 ms
            sol = least_squares(lambda w: ((gb.response(w) - y) @ Wk).ravel(), v, x_scale=xs,
                                method="lm")
            if not np.all(np.isfinite(sol.x)):
                raise SolverError("free-decay grey-box fit produced non-finite parameters.")
            E = gb.response(sol.x) - y
            cov = E.T @ E / gb.n
            W = np.linalg.cholesky(np.linalg.inv(cov))
            done = np.all(np.abs(sol.x[:3] - v[:3]) <= rtol * np.abs(sol.x[:3]) + 1e-12)
            v = sol.x
            if done and k > 1:
                break
    except (ValueError, np.linalg.LinAlgError) as exc:
        raise SolverError(f"free-decay grey-box fit failed: {exc}") from exc
    return v, k


def _grey_box_result(gb: _GreyBox, v: np.ndarray, k: int, y: np.ndarray, off0: np.ndarray,
                     t: np.ndarray) -> GreyBoxDecayFit:
    """The fit's rig, modes (Hz, -), output errors and flutter speeds (m/s)."""
    (r_a, c_a, c_h), x0, off = gb.unpack(v)
    new = gb.rig(r_a, c_a, c_h)
    A, _ = gb.state_matrix(new)
    lam = oscillatory_eigenvalues(np.linalg.eigvals(A))[0]
    lam = lam[np.argsort(np.abs(lam.imag))]
    fit = gb.response(v)
    err = fit - y
    return GreyBoxDecayFit(
        params=new, initial=gb.params, radius_of_gyration=float(r_a),
        updated={"r_a": float(r_a), "I_a": new.I_a, "k_a0": new.k_a0, "c_a": new.c_a,
                 "c_h": new.c_h, "k_h": new.k_h},
        frequencies_hz=np.abs(lam.imag) / (2 * np.pi), damping_ratios=-lam.real / np.abs(lam),
        initial_state=np.asarray(x0, dtype=float),
        offsets=(float(off0[0] + off[0]), float(off0[1] + off[1])),
        rms_error=(float(np.sqrt(np.mean(err[:, 0] ** 2))), float(np.sqrt(np.mean(err[:, 1] ** 2)))),
        flutter_speed_mps=_safe_flutter(new), initial_flutter_speed_mps=_safe_flutter(gb.params),
        reweightings=k, t=t, h_model=fit[:, 0] + off0[0], alpha_model=fit[:, 1] + off0[1],
    )


def fit_decay_authors_grey_box(params: RigParameters, t: np.ndarray, h: np.ndarray,
                               alpha: np.ndarray, *, offsets: tuple[float, float] | None = None,
                               pitch_frequency_rad_s: float | None = None,
                               plunge_frequency_rad_s: float | None = None,
                               start: tuple[float, float, float] | None = None,
                               aerodynamics_speed_mps: float | None = None,
                               max_reweightings: int = 40, rtol: float = 1e-7) -> GreyBoxDecayFit:
    """The Bristol authors' model update from a free decay (their parametrisation).

    K. H. Lee, D. A. W. Barton, L. Renson, "Analysis of self-excited flutter
    oscillations with control-based continuation", data and scripts in
    dawbarton/AeroelasticCBC.jl (src/lee/Linear_system_Identification: a MATLAB
    ``idgrey``/``greyest`` output-error fit). Their grey-box model is the *linear
    structure plus apparent (non-circulatory) air mass*: the mass matrix M1 of the
    aeroelastic model, D = diag(c_h, c_a), K = diag(m_T w_h^2, I_a w_a^2), no
    circulatory lift and no speed-dependent terms. Free parameters: the radius of
    gyration r_a (I_a = m_w (r_a b)^2, and k_a0 = I_a w_a^2 so the measured wind-off
    pitch frequency w_a is kept), c_a and c_h, plus the initial state. The identified
    r_a, c_a, c_h are then put into the full aeroelastic model for the flutter speed.

    Note that the identified c_a, c_h and r_a therefore absorb the aerodynamic damping
    and stiffness acting during the decay, which the full model adds again at every
    speed: the update reproduces the authors' model (and U_f), it is not a
    physically separated structural identification. Pass ``aerodynamics_speed_mps`` to
    fit instead the rig's own linear aeroelastic model at that speed (circulatory
    aerodynamics included, lag states at rest initially) with the same unknowns.

    Criterion: maximum likelihood with unknown output-noise covariance, i.e. the
    determinant of the residual covariance (the System Identification Toolbox default
    for several outputs), minimised by iterated whitening: weighted least squares
    (scipy.optimize.least_squares) with weights chol(inv(cov)), cov re-estimated from
    the residuals until the parameters change by less than ``rtol``.

    Parameters
    ----------
    params : starting rig; b, a, rho, m_w, m_T, x_a are kept, r_a, c_a, c_h start from
        its I_a, c_a, c_h unless ``start`` = (r_a -, c_a kg m^2/s, c_h kg/s) is given.
    t : (N,) uniform sample times (s). h : (N,) plunge (m). alpha : (N,) pitch (rad).
    offsets : (plunge m, pitch rad) rest values subtracted from the record (the authors
        use the mean of the record's last 101 samples); None fits them as constants.
    pitch_frequency_rad_s, plunge_frequency_rad_s : measured wind-off w_a, w_h (rad/s);
        default sqrt(k_a0 / I_a) and sqrt(k_h / m_T) of ``params``.
    aerodynamics_speed_mps : None (authors' model) or the decay's tunnel speed (m/s).
    max_reweightings : limit of the covariance iterations. rtol : their stopping rule.

    Raises
    ------
    DataError for unusable records; ParameterError for bad settings; SolverError when
    the fit fails.
    """
    t, h, alpha, dt = _decay_record(t, h, alpha)
    w_a, w_h = _wind_off_frequencies(params, pitch_frequency_rad_s, plunge_frequency_rad_s)
    U = aerodynamics_speed_mps
    if U is not None and not (np.isfinite(U) and U >= 0):
        raise ParameterError(f"aerodynamics_speed_mps = {U!r} m/s: must be finite and >= 0.")
    r0, ca0, ch0, r_min = _start_values(params, start)
    fit_off = offsets is None
    off0 = _removed_offsets(h, alpha, offsets)
    y = np.column_stack([h - off0[0], alpha - off0[1]])
    gb = _GreyBox(params, w_a, w_h, U, r_min, fit_off, dt, y.shape[0])
    # initial state from the first two samples; the unknowns' scales from the record's spread
    x_init = np.array([y[0, 0], y[0, 1], (y[1, 0] - y[0, 0]) / dt, (y[1, 1] - y[0, 1]) / dt])
    sy = np.std(y, axis=0)
    v0 = np.concatenate([[r0, ca0, ch0], x_init, np.zeros(2) if fit_off else []])
    xs = np.concatenate([[0.1, 0.01, 0.1], sy, sy * w_h, sy if fit_off else []])
    v, k = _fit_by_reweighting(gb, y, v0, xs, max_reweightings, rtol)
    return _grey_box_result(gb, v, k, y, off0, t)
