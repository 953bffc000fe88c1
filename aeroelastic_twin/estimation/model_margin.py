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
(iteratively reweighted least squares).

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
                "chi2_per_dof": self.chi2_per_dof, "n_modes_observed": self.n_modes_observed}


def _stds(lam: np.ndarray, ref: np.ndarray, s_re: np.ndarray, s_im: np.ndarray, floor_abs: float,
          floor_rel: float, imag_rel: float, max_rescale: float) -> tuple[np.ndarray, np.ndarray]:
    """Real and imaginary stds (1/s) of identified poles ``lam`` evaluated at the poles ``ref``
    (the identified ones, or the model's): relative decay-rate std times |Re ref|, floors at ref."""
    scale = np.clip(np.abs(ref.real) / np.maximum(np.abs(lam.real), 1e-12), 1.0 / max_rescale, max_rescale)
    sr = np.hypot(s_re * scale, floor_abs + floor_rel * np.abs(ref.real))
    si = np.hypot(s_im, imag_rel * np.abs(ref.imag))
    return sr, si


def _flutter(params: Any) -> float:
    try:
        return float(flutter_speed(AeroelasticModel(params)).flutter_speed_mps)
    except (NoFlutterError, SolverError):
        return math.nan


def model_margin(params: Any, observations: Sequence[tuple], *,
                 prior_rel_std: dict[str, float] | None = None, decay_floor_per_s: float = 0.01,
                 decay_floor_rel: float = 0.05, imag_floor_rel: float = 0.002, reweight_passes: int = 2,
                 max_std_rescale: float = 3.0) -> ModelMargin:
    """Update the model from identified modes and give its flutter speed with a band.

    Parameters
    ----------
    params : prior RigParameters (from the config).
    observations : (speed m/s, eigenvalues (k,) 1/s, real std (k,) 1/s, imag std (k,) 1/s)
        per speed; NaN stds use the floors.
    prior_rel_std : {name: relative std} of the free parameters; DEFAULT_PRIOR_REL_STD.
    decay_floor_per_s, decay_floor_rel, imag_floor_rel : std floors (1/s, -, -).
    reweight_passes : fits repeated with the stds and floors at the fitted model's poles
        (0: at the identified poles only, the old weighting).
    max_std_rescale : limit of the factor |Re lambda_model| / |Re lambda_identified| on a
        decay-rate std (-): a reading near zero damping keeps some weight.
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
    for U, lam, s_re, s_im in observations:
        lam = np.atleast_1d(np.asarray(lam, complex))
        ok = np.isfinite(lam)
        if not (math.isfinite(U) and ok.any()):
            continue
        s_re = np.nan_to_num(np.atleast_1d(np.asarray(s_re, float)), nan=0.0)
        s_im = np.nan_to_num(np.atleast_1d(np.asarray(s_im, float)), nan=0.0)
        obs.append([float(U), lam[ok], *_stds(lam[ok], lam[ok], s_re[ok], s_im[ok], decay_floor_per_s,
                                              decay_floor_rel, imag_floor_rel, 1.0), s_re[ok], s_im[ok]])
    if not obs:
        raise DataError("model update: no finite identified eigenvalue.")
    n_data = 2 * sum(o[1].size for o in obs)

    def build(logx: np.ndarray):
        return params.replace(**{n: float(v) for n, v in zip(names, np.exp(logx))})

    def data_res(logx: np.ndarray) -> np.ndarray:
        model = AeroelasticModel(build(logx))
        out = []
        for U, lam, sr, si, _s_re, _s_im in obs:
            lm = oscillatory_eigenvalues(np.linalg.eigvals(model.state_matrix(U)))[0]
            for k in range(lam.size):
                if not np.all(np.isfinite(lm)):
                    out += [1e3, 1e3]
                    continue
                m = lm[int(np.argmin(np.abs(lm - lam[k])))]
                out += [(m.real - lam[k].real) / sr[k], (m.imag - lam[k].imag) / si[k]]
        return np.array(out)

    def residuals(logx: np.ndarray) -> np.ndarray:
        return np.concatenate([data_res(logx), (logx - np.log(x0)) / sig_p])

    try:
        sol = least_squares(residuals, np.log(x0), method="trf", x_scale=sig_p)
        for _ in range(reweight_passes):
            # stds at the fitted model's poles, so a reading's weight does not follow its own error
            model = AeroelasticModel(build(sol.x))
            for o in obs:
                lm = oscillatory_eigenvalues(np.linalg.eigvals(model.state_matrix(o[0])))[0]
                if not np.all(np.isfinite(lm)):
                    continue
                m = np.array([lm[int(np.argmin(np.abs(lm - v)))] for v in o[1]])
                o[2], o[3] = _stds(o[1], m, o[4], o[5], decay_floor_per_s, decay_floor_rel, imag_floor_rel,
                                   max_std_rescale)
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
        chi2_per_dof=chi2_dof, n_modes_observed=sum(o[1].size for o in obs))
