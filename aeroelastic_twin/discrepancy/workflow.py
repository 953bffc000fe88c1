"""Discrepancy workflow: where model and measurement disagree, which effect is missing.

Steps (issue 8):

1. Replay the measured experiment in the model: every free segment at its speed, from
   its pluck or measured start state, sampled over the same duration (no turbulence:
   the replay is the deterministic response the features are compared with).
2. Features (features.py) of measurement and replay; the gap of each feature is
   z = (model - measured) / sigma with sigma the measurement's uncertainty, so
   |z| > 3 marks a significant disagreement. The overall **gap** is
   sqrt(mean(z^2)) over the features considered: about 1 when the model agrees within
   noise, larger when it does not.
3. Candidates: every vocabulary effect (effects.VOCABULARY), ``unsteady_aerodynamics``
   when the baseline is quasi-steady, and pairs. A linearised score test (one replay
   per candidate at a typical strength) prunes them; the best are fitted by bounded
   least squares on the training speeds, then scored on held-out speeds. Ranking by
   AIC = chi^2_train + 2 k (k parameters), with evidence ratios exp(-dAIC / 2).
4. The winner is named with its parameters and 1-sigma uncertainty, or ``none`` when the
   baseline already agrees within noise (training gap < ``none_gap``) or no candidate
   halves the held-out gap.
5. The updated configuration is the baseline with the effect added.

Measured LCOs that cannot be replayed open loop (controlled CBC records, summary
amplitudes) are compared with the model's LCO branch by harmonic balance
(continuation.amplitude_branch, all effects, ``lco_harmonics`` harmonics); summary flutter
points with flutter.flutter_speed.
"""
from __future__ import annotations

import math
import warnings
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
from scipy.optimize import least_squares

from aeroelastic_twin.discrepancy.features import (
    GLOBAL_KINDS,
    HYSTERESIS_KINDS,
    Feature,
    MeasuredExperiment,
    MeasuredSegment,
    controlled_lco_points,
    experiment_features,
    hysteresis_features,
    segment_features,
)
from aeroelastic_twin.errors import DataError, NoFlutterError, ParameterError, SolverError
from aeroelastic_twin.nonlinear.continuation import AmplitudeBranch, amplitude_branch
from aeroelastic_twin.nonlinear.integrate import simulate
from aeroelastic_twin.physics.effects import VOCABULARY, pitch_sensor_offset
from aeroelastic_twin.physics.flutter import flutter_speed
from aeroelastic_twin.physics.model import ALPHA, AeroelasticModel
from aeroelastic_twin.physics.parameters import RigParameters

NONE = "none"
UNSTEADY = "unsteady_aerodynamics"
#: Pairs always tried when one of their members is among the best singles: the paper's
#: and the Bristol rig's polynomial pitch spring needs both terms.
PHYSICAL_PAIRS = (("pitch_quadratic_stiffness", "pitch_cubic_stiffness"),)
PENALTY_Z = 1.0e3  # residual of a feature the model cannot produce (diverged replay)
STABILITY_WEIGHT = 5.0  # z units per unit mismatch of the soft stability sign of an LCO


@dataclass(frozen=True)
class DiagnoseSettings:
    """Settings of :func:`diagnose`.

    n_windows : windows per segment (-). output_rate_hz : replay sampling (Hz).
    dt_s : replay integration step (s), None = 2.5 ms, or 1 ms with friction or free-play.
    holdout_speeds : speeds held out for scoring (m/s); None = every other interior speed.
    max_candidates : singles fitted after the score test (-). try_pairs : also fit pairs.
    none_gap : training gap below which the baseline already agrees within noise (-).
    min_improvement : the winner must bring the held-out gap below this fraction of the
    baseline's (-). aic_margin : minimum AIC drop versus the baseline (-).
    max_nfev : least-squares evaluations per candidate (-).
    branch_max_nfev : the same when there are no replays, only LCO branches and flutter
    points (evaluations cost ~0.1 s, and the pitch-spring valley is narrow and curved) (-).
    lco_harmonics : harmonics H of the LCO branch (harmonic balance) compared with
    controlled or summary LCOs (-); H = 4 puts the Bristol fold within 1e-3 m/s of H = 10.
    """

    n_windows: int = 4
    output_rate_hz: float = 200.0
    dt_s: float | None = None
    holdout_speeds: tuple[float, ...] | None = None
    max_candidates: int = 2
    try_pairs: bool = True
    none_gap: float = 1.0
    min_improvement: float = 0.5
    aic_margin: float = 10.0
    max_nfev: int = 6
    branch_max_nfev: int = 30
    lco_harmonics: int = 4

    def __post_init__(self) -> None:
        if not (isinstance(self.n_windows, int) and 1 <= self.n_windows <= 50):
            raise ParameterError(f"n_windows = {self.n_windows!r}: expected an integer in 1..50.")
        for key, unit in (("output_rate_hz", "Hz"), ("none_gap", "-"), ("min_improvement", "-")):
            v = getattr(self, key)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ParameterError(f"{key} = {v!r} {unit}: must be a positive number.")
        if self.dt_s is not None and not (math.isfinite(self.dt_s) and 0 < self.dt_s <= 0.01):
            raise ParameterError(f"dt_s = {self.dt_s!r} s: must be in (0, 0.01].")
        if self.max_candidates < 1 or self.max_nfev < 2 or self.branch_max_nfev < 2:
            raise ParameterError(f"max_candidates = {self.max_candidates}, max_nfev = {self.max_nfev}, "
                                 f"branch_max_nfev = {self.branch_max_nfev}: need >= 1, >= 2 and >= 2.")
        if not (isinstance(self.lco_harmonics, int) and 1 <= self.lco_harmonics <= 16):
            raise ParameterError(f"lco_harmonics = {self.lco_harmonics!r}: expected an integer in 1..16.")


# --------------------------------------------------------------------------------------
# replay
def replay_step(params: RigParameters, settings: DiagnoseSettings) -> float:
    """Integration step (s) for a replay of ``params``: finer for non-smooth effects."""
    if settings.dt_s is not None:
        return settings.dt_s
    rough = ("pitch_coulomb_friction" in params.effects) or ("pitch_freeplay" in params.effects)
    return 1e-3 if rough else 2.5e-3


def _start_state(model: AeroelasticModel, seg: MeasuredSegment, offset: float) -> np.ndarray:
    if seg.pluck_h_m is not None:
        return model.initial_state(h=seg.pluck_h_m)
    if seg.start_state is not None:
        h, hd, a, ad = seg.start_state
        return model.initial_state(h=h, h_dot=hd, alpha=a - offset, alpha_dot=ad)

    def first(t: np.ndarray, x: np.ndarray) -> tuple[float, float]:
        if t.size < 3:
            return 0.0, 0.0
        n = min(t.size - 1, max(2, int(np.searchsorted(t, t[0] + 0.01))))
        slope = np.polyfit(t[:n + 1] - t[0], x[:n + 1], 1)
        return float(slope[1]), float(slope[0])

    h, hd = first(seg.t_h, seg.h)
    a, ad = first(seg.t_alpha, seg.alpha)
    return model.initial_state(h=h, h_dot=hd, alpha=a - offset, alpha_dot=ad)


def replay(params: RigParameters, segments: list[MeasuredSegment],
           settings: DiagnoseSettings = DiagnoseSettings()) -> list[MeasuredSegment]:
    """The model's free response for each measured segment, as segments of the same shape.

    All segments are integrated together as one batch (one speed each) over the longest
    duration; each is cut to its own duration. The pitch-sensor offset effect is applied
    to the replayed pitch, as the encoder would.
    """
    free = [s for s in segments if not s.controlled]
    if not free:
        return []
    model = AeroelasticModel(params)
    offset = pitch_sensor_offset(params.effects)
    Z0 = np.stack([_start_state(model, s, offset) for s in free])
    speeds = np.array([s.speed_mps for s in free])
    duration = max(s.duration_s for s in free)
    traj = simulate(model, duration, Z0, U=speeds, dt=replay_step(params, settings),
                    output_rate=settings.output_rate_hz)
    if not np.all(np.isfinite(traj.Z)) or np.max(np.abs(traj.Z[..., ALPHA])) > 3.0:
        raise SolverError("replay left the physical range (|alpha| > 3 rad).")
    out = []
    for i, s in enumerate(free):
        keep = traj.t <= s.duration_s + 1e-9
        t = traj.t[keep]
        a = traj.alpha[keep, i] + offset
        h = traj.h[keep, i]
        out.append(replace(s, t_alpha=t if s.alpha.size else np.zeros(0),
                           alpha=a if s.alpha.size else np.zeros(0),
                           t_h=t if s.h.size else np.zeros(0), h=h if s.h.size else np.zeros(0)))
    return out


# --------------------------------------------------------------------------------------
# model features
@dataclass
class ModelEvaluation:
    """Model values of the measured features (name -> value) and fitting residuals."""

    values: dict[str, float]
    proxy: dict[str, tuple[float, float]]  # smooth residuals of LCO features (z units)
    branch: AmplitudeBranch | None = None
    flutter: Any = None
    failed: str = ""
    replayed: list[MeasuredSegment] = field(default_factory=list)


def _lco_amplitude_grid(points) -> np.ndarray:
    amax = max([p.pitch_amplitude_rad for p in points if math.isfinite(p.pitch_amplitude_rad)] or [0.05])
    # 64 points: the harmonic-balance branch costs ~1 ms per point; linear interpolation
    # between points 0.05 amax apart is well inside the 3 % amplitude uncertainty.
    return np.linspace(amax * 0.01, amax * 3.0, 64)


_CBC_CACHE: dict[int, tuple[MeasuredExperiment, list]] = {}


def _controlled_points(exp: MeasuredExperiment, n_windows: int) -> list:
    """controlled_lco_points, computed once per experiment object (they are measured data)."""
    hit = _CBC_CACHE.get(id(exp))
    if hit is None or hit[0] is not exp:
        if len(_CBC_CACHE) > 8:
            _CBC_CACHE.clear()
        hit = (exp, controlled_lco_points(exp, n_windows))
        _CBC_CACHE[id(exp)] = hit
    return hit[1]


def evaluate(params: RigParameters, exp: MeasuredExperiment, measured: dict[str, Feature],
             settings: DiagnoseSettings) -> ModelEvaluation:
    """Model values of every measured feature of ``exp`` (only those named in ``measured``)."""
    values: dict[str, float] = {}
    proxy: dict[str, float] = {}
    ev = ModelEvaluation(values, proxy)
    idx = [i for i, s in enumerate(exp.segments) if not s.controlled]
    wanted_segments = {n.split(".")[0] for n in measured if n.startswith("seg")}
    # Hysteresis features compare the free sweep records together: replay them all.
    want_hyst = any(f.kind in HYSTERESIS_KINDS for f in measured.values())
    idx = [i for i in idx if want_hyst or f"seg{i:02d}" in wanted_segments]
    if idx:
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", RuntimeWarning)
                rep = replay(params, [exp.segments[i] for i in idx], settings)
            ev.replayed = rep
            for i, seg in zip(idx, rep):
                if f"seg{i:02d}" not in wanted_segments:
                    continue
                for f in segment_features(seg, i, n_windows=settings.n_windows):
                    values[f.name] = f.value
            if want_hyst:
                for f in hysteresis_features(replace(exp, segments=tuple(rep)), n_windows=settings.n_windows):
                    values[f.name] = f.value
        except (SolverError, DataError, FloatingPointError, np.linalg.LinAlgError) as exc:
            ev.failed = f"replay failed: {exc}"
    if "flutter_speed" in measured:
        U = measured["flutter_speed"].value
        try:
            fr = flutter_speed(AeroelasticModel(params), 0.1 * U, 5.0 * U)
            ev.flutter = fr
            values["flutter_speed"] = fr.flutter_speed_mps
            values["flutter_frequency"] = fr.flutter_frequency_hz
        except (NoFlutterError, SolverError) as exc:
            ev.failed = ev.failed or f"flutter: {exc}"
    lco_feats = [f for f in measured.values() if f.kind == "lco_amplitude"]
    if lco_feats:
        pts = list(exp.lco_points) + _controlled_points(exp, settings.n_windows)
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", RuntimeWarning)
                br = amplitude_branch(AeroelasticModel(params), _lco_amplitude_grid(pts),
                                      harmonics=settings.lco_harmonics)
        except (NoFlutterError, SolverError, ValueError, np.linalg.LinAlgError) as exc:
            ev.failed = ev.failed or f"LCO branch: {exc}"
            lco_feats = []
        else:
            ev.branch = br
        for f in lco_feats:
            branch = f.name.split(".")[1]
            values[f.name] = br.amplitude_at(f.speed_mps, branch, f.signal, near=f.value)
            U_at = br.speed_at(f.value, f.signal)
            # Smooth residuals for fitting: (1) the branch speed at the measured amplitude,
            # in units of 1 % of the speed (the CBC speed uncertainty); (2) the branch's
            # stability there, from the sign of dU/dA (stable when the speed rises with
            # amplitude), as a soft sign against the measured branch.
            amp = br.plunge_amplitude_m if f.signal == "h" else br.pitch_amplitude_rad
            okb = np.isfinite(br.speed_mps)
            if math.isfinite(U_at) and okb.sum() > 2:
                slope = np.gradient(br.speed_mps[okb], amp[okb])
                rel = float(np.interp(f.value, amp[okb], slope)) * f.value / f.speed_mps
                s_model = math.tanh(rel / 0.02)
                r_speed = (U_at - f.speed_mps) / (0.01 * f.speed_mps)
            else:
                s_model, r_speed = 0.0, 50.0
            s_meas = 1.0 if branch == "stable" else -1.0
            proxy[f.name] = (r_speed, STABILITY_WEIGHT * (s_model - s_meas))
    return ev


def residuals(measured: dict[str, Feature], ev: ModelEvaluation, names: list[str],
              use_proxy: bool = True) -> np.ndarray:
    """z-residuals (model - measured) / sigma for ``names`` (fixed order and length)."""
    r = np.empty(len(names))
    extra: list[float] = []
    for j, n in enumerate(names):
        f = measured[n]
        if use_proxy and f.kind == "lco_amplitude":
            r[j], second = ev.proxy.get(n, (PENALTY_Z, PENALTY_Z))
            extra.append(second)
            continue
        v = ev.values.get(n)
        if v is None or not math.isfinite(v):
            if ev.failed:
                r[j] = PENALTY_Z
            elif f.kind in ("amplitude", "even", "odd", "lco_amplitude"):
                r[j] = -f.value / f.sigma  # the model has no oscillation there
            else:
                r[j] = 0.5 * f.scale / f.sigma
        else:
            r[j] = (v - f.value) / f.sigma
    return np.clip(np.concatenate([r, extra]), -PENALTY_Z, PENALTY_Z)


def overall_gap(z: np.ndarray) -> float:
    """The one-number gap: RMS of the feature z-scores (1 ~ agreement within noise)."""
    z = np.asarray(z, dtype=float)
    return float(np.sqrt(np.mean(z * z))) if z.size else math.nan


# --------------------------------------------------------------------------------------
# candidates
@dataclass(frozen=True)
class Candidate:
    """A candidate explanation: one or two effects (or the unsteady model choice).

    keys : ((effect, parameter), ...) fitted, in units of ``scales`` (SI / scale).
    lower, upper : bounds of the scaled parameters.
    """

    name: str
    effects: tuple[str, ...]
    keys: tuple[tuple[str, str], ...]
    scales: tuple[float, ...]
    lower: tuple[float, ...]
    upper: tuple[float, ...]

    @property
    def n_params(self) -> int:
        return len(self.keys)

    def apply(self, base: RigParameters, theta: np.ndarray | None = None) -> RigParameters:
        """The baseline with this candidate at scaled parameters ``theta``."""
        p = base
        if UNSTEADY in self.effects:
            p = p.replace(aero="unsteady")
        theta = np.zeros(0) if theta is None else np.asarray(theta, dtype=float)
        per_effect: dict[str, dict[str, float]] = {}
        for (eff, key), s, th in zip(self.keys, self.scales, theta):
            per_effect.setdefault(eff, {})[key] = float(th * s)
        for eff, kw in per_effect.items():
            p = p.with_effect(eff, **kw)
        return p

    def physical(self, theta: np.ndarray) -> dict[str, dict[str, float]]:
        out: dict[str, dict[str, float]] = {}
        for (eff, key), s, th in zip(self.keys, self.scales, theta):
            out.setdefault(eff, {})[key] = float(th * s)
        return out


def _reference_amplitudes(measured: dict[str, Feature]) -> tuple[float, float]:
    amp = {"h": 0.0, "alpha": 0.0}
    for f in measured.values():
        if f.kind in ("amplitude", "lco_amplitude") and f.signal in amp:
            amp[f.signal] = max(amp[f.signal], f.value)
    return amp["h"] or 0.01, amp["alpha"] or 0.05


def single_candidates(base: RigParameters, measured: dict[str, Feature]) -> list[Candidate]:
    """One candidate per vocabulary effect, with scales from the rig and the data."""
    h_ref, a_ref = _reference_amplitudes(measured)
    w_a = math.sqrt(base.k_a0 / base.I_a)
    w_h = math.sqrt(base.k_h / base.m_T)
    scale = {
        ("pitch_quadratic_stiffness", "k_a1"): 0.1 * base.k_a0 / a_ref,
        ("pitch_cubic_stiffness", "k_a2"): 0.1 * base.k_a0 / a_ref ** 2,
        ("pitch_freeplay", "delta"): 0.1 * a_ref,
        ("pitch_coulomb_friction", "M_f"): 0.01 * base.k_a0 * a_ref,
        ("plunge_cubic_stiffness", "k_h3"): 0.1 * base.k_h / h_ref ** 2,
        ("pitch_damping_error", "dc_a"): max(0.2 * base.c_a, 0.01 * 2 * base.I_a * w_a),
        ("plunge_damping_error", "dc_h"): max(0.2 * base.c_h, 0.01 * 2 * base.m_T * w_h),
        ("pitch_sensor_offset", "offset"): 0.1 * a_ref,
    }
    out = []
    for name, spec in VOCABULARY.items():
        if name in base.effects:
            continue  # already in the model: its value is not the question here
        (key, (_unit, _d, rule)), = spec.params.items()
        s = scale[(name, key)]
        lo, hi = (1e-3, 30.0) if rule == "pos" else (-30.0, 30.0)
        if key == "dc_a":
            lo = max(lo, -0.95 * base.c_a / s)
        if key == "dc_h":
            lo = max(lo, -0.95 * base.c_h / s)
        out.append(Candidate(name, (name,), ((name, key),), (s,), (lo,), (hi,)))
    if base.aero == "quasi-steady":
        out.append(Candidate(UNSTEADY, (UNSTEADY,), (), (), (), ()))
    return out


def pair_candidate(a: Candidate, b: Candidate) -> Candidate:
    return Candidate(f"{a.name}+{b.name}", a.effects + b.effects, a.keys + b.keys, a.scales + b.scales,
                     a.lower + b.lower, a.upper + b.upper)


@dataclass(frozen=True)
class CandidateResult:
    """A fitted (or screened) candidate.

    parameters / uncertainty : {effect: {param: value}} in SI units (1-sigma).
    chi2_train, n_train : training chi^2 and feature count. aic : chi2_train + 2 k.
    gap_train, gap_heldout : overall gaps (-). evidence_ratio : exp(-(AIC - AIC_best) / 2).
    score : linearised chi^2 reduction of the score test. fitted : least squares was run.
    """

    name: str
    effects: tuple[str, ...]
    parameters: dict[str, dict[str, float]]
    uncertainty: dict[str, dict[str, float]]
    chi2_train: float
    n_train: int
    n_params: int
    aic: float
    gap_train: float
    gap_heldout: float = math.nan
    evidence_ratio: float = math.nan
    score: float = math.nan
    fitted: bool = False
    note: str = ""

    def to_dict(self) -> dict[str, Any]:
        return {k: getattr(self, k) for k in (
            "name", "effects", "parameters", "uncertainty", "chi2_train", "n_train", "n_params", "aic",
            "gap_train", "gap_heldout", "evidence_ratio", "score", "fitted", "note")}


# --------------------------------------------------------------------------------------
# results
@dataclass(frozen=True)
class FeatureGap:
    """One feature before and after: measured, baseline and updated model values."""

    name: str
    kind: str
    signal: str
    speed_mps: float
    measured: float
    sigma: float
    before: float
    after: float
    z_before: float
    z_after: float
    heldout: bool

    @property
    def significant_before(self) -> bool:
        return abs(self.z_before) > 3.0

    def to_dict(self) -> dict[str, Any]:
        d = {k: getattr(self, k) for k in ("name", "kind", "signal", "speed_mps", "measured", "sigma",
                                            "before", "after", "z_before", "z_after", "heldout")}
        rel = lambda v: (v - self.measured) / abs(self.measured) if self.measured else math.nan  # noqa: E731
        d["rel_error_before"] = rel(self.before)
        d["rel_error_after"] = rel(self.after)
        d["significant_before"] = self.significant_before
        return d


@dataclass(frozen=True)
class Diagnosis:
    """Outcome of :func:`diagnose` (see the module docstring for definitions)."""

    missing_effect: str
    effects: tuple[str, ...]
    parameters: dict[str, dict[str, float]]
    uncertainty: dict[str, dict[str, float]]
    gap_before: float
    gap_after: float
    gap_train_before: float
    gap_train_after: float
    features: tuple[FeatureGap, ...]
    ranking: tuple[CandidateResult, ...]
    baseline: RigParameters
    updated: RigParameters
    train_speeds: tuple[float, ...]
    holdout_speeds: tuple[float, ...]
    where: tuple[str, ...]
    signatures: dict[str, Any]
    evaluations: dict[str, ModelEvaluation] = field(repr=False, default_factory=dict)
    reason: str = ""

    def to_dict(self) -> dict[str, Any]:
        return {
            "missing_effect": self.missing_effect,
            "effects": list(self.effects),
            "parameters": self.parameters,
            "uncertainty": self.uncertainty,
            "gap_before": self.gap_before,
            "gap_after": self.gap_after,
            "gap_definition": "RMS over held-out features of z = (model - measured) / sigma "
                              "(1 = agreement within measurement noise)",
            "gap_train_before": self.gap_train_before,
            "gap_train_after": self.gap_train_after,
            "train_speeds_mps": list(self.train_speeds),
            "holdout_speeds_mps": list(self.holdout_speeds),
            "where": list(self.where),
            "signatures": self.signatures,
            "features": [f.to_dict() for f in self.features],
            "ranking": [r.to_dict() for r in self.ranking],
            "reason": self.reason,
        }


# --------------------------------------------------------------------------------------
# signatures (physical fingerprints, for the report and the pruning note)
def signatures(exp: MeasuredExperiment, measured: dict[str, Feature],
               ev: ModelEvaluation | None = None) -> dict[str, Any]:
    """Named physical fingerprints of the measured data (and of a model evaluation).

    envelope: per free segment, 'linear' or 'exponential' decay of the pitch envelope
    (better straight-line or log-line fit of the window amplitudes); sustained: segments
    whose pitch amplitude does not decay (LCO) and their speeds; even_odd: mean even and
    odd harmonic ratios of pitch; freq_vs_amplitude: slope of pitch frequency against
    amplitude^2 (Hz/rad^2); mean_pitch: mean pitch offset (rad).
    """
    vals = {n: f.value for n, f in measured.items()} if ev is None else ev.values
    out: dict[str, Any] = {}
    env, sustained = {}, []
    for name in sorted({n.split(".")[0] for n in measured if n.startswith("seg")}):
        amps = [vals.get(f"{name}.alpha.amplitude.w{w}") for w in range(50)]
        amps = [a for a in amps if a is not None and math.isfinite(a)]
        speed = next(f.speed_mps for n, f in measured.items() if n.startswith(name + "."))
        if len(amps) >= 3:
            x = np.arange(len(amps), dtype=float)
            a = np.asarray(amps)
            lin = np.polyfit(x, a, 1, full=True)[1]
            log = np.polyfit(x, np.log(np.maximum(a, 1e-12)), 1, full=True)[1]
            lin_r = float(lin[0]) / max(np.var(a) * a.size, 1e-300) if lin.size else 0.0
            log_r = float(log[0]) / max(np.var(np.log(a)) * a.size, 1e-300) if log.size else 0.0
            env[name] = {"speed_mps": speed, "shape": "linear" if lin_r < log_r else "exponential"}
        if len(amps) >= 2 and amps[-1] >= 0.8 * amps[0]:
            sustained.append(speed)
    out["envelope"] = env
    out["sustained_speeds_mps"] = sustained
    ev_r = [vals[n] for n in measured if ".alpha.even." in n and n in vals]
    od_r = [vals[n] for n in measured if ".alpha.odd." in n and n in vals]
    out["pitch_even_ratio"] = float(np.mean(ev_r)) if ev_r else math.nan
    out["pitch_odd_ratio"] = float(np.mean(od_r)) if od_r else math.nan
    means = [vals[n] for n in measured if ".alpha.mean." in n and n in vals]
    out["mean_pitch_rad"] = float(np.mean(means)) if means else math.nan
    pairs = []
    for n in measured:
        if ".alpha.frequency." in n and n in vals:
            a = vals.get(n.replace("frequency", "amplitude"))
            if a is not None:
                pairs.append((a * a, vals[n]))
    if len(pairs) >= 3:
        x, y = np.array(pairs).T
        out["pitch_freq_vs_amp2_hz_per_rad2"] = float(np.polyfit(x, y, 1)[0]) if np.ptp(x) > 0 else math.nan
    return out


# --------------------------------------------------------------------------------------
# the workflow
def default_holdout(speeds: list[float]) -> tuple[float, ...]:
    """Every other interior speed (m/s): e.g. 5 speeds -> hold out the 2nd and 4th."""
    s = sorted(speeds)
    if len(s) < 3:
        return ()
    return tuple(s[i] for i in range(1, len(s) - 1, 2))


def _split(measured: list[Feature], holdout: tuple[float, ...]) -> tuple[list[str], list[str]]:
    hold = np.asarray(holdout, dtype=float)

    def is_held(f: Feature) -> bool:
        if f.kind in GLOBAL_KINDS:
            return False
        return bool(hold.size and np.min(np.abs(hold - f.speed_mps)) < 1e-3)

    train = [f.name for f in measured if not is_held(f)]
    test = [f.name for f in measured if is_held(f)]
    return train, test


class _Objective:
    """Residuals of a candidate on the training features, with an evaluation cache."""

    def __init__(self, cand: Candidate, base, exp, measured, names, settings):
        self.cand, self.base, self.exp, self.measured = cand, base, exp, measured
        self.names, self.settings = names, settings
        self.cache: dict[tuple, tuple[np.ndarray, ModelEvaluation]] = {}
        self.sub = {n: measured[n] for n in names}

    def evaluate(self, theta) -> tuple[np.ndarray, ModelEvaluation]:
        key = tuple(np.round(np.asarray(theta, dtype=float), 10))
        if key not in self.cache:
            try:
                p = self.cand.apply(self.base, np.asarray(theta, dtype=float))
            except ParameterError as exc:
                ev = ModelEvaluation({}, {}, failed=str(exc))
            else:
                ev = evaluate(p, self.exp, self.sub, self.settings)
            self.cache[key] = (residuals(self.measured, ev, self.names), ev)
        return self.cache[key]

    def __call__(self, theta) -> np.ndarray:
        return self.evaluate(theta)[0]


def _fit_1d(obj: "_Objective", theta0: float, lo: float, hi: float, max_eval: int
            ) -> tuple[np.ndarray, np.ndarray]:
    """Secant Gauss-Newton on one scaled parameter, starting from the score-test points.

    Each iteration costs one replay: the Jacobian is the secant through the two latest
    points (the model's features are close to linear in a small effect's strength).
    Returns (theta, 1-sigma) with the residual-scaled covariance.
    """
    pts = sorted(obj.cache.items(), key=lambda kv: abs(kv[0][0] - theta0) if kv[0] else 0.0)
    hist = [(k[0], v[0]) for k, v in obj.cache.items() if len(k) == 1]
    th = float(np.clip(theta0, lo, hi))
    for _ in range(max_eval):
        r = obj(np.array([th]))
        hist.append((th, r))
        others = [(t, rr) for t, rr in hist if abs(t - th) > 1e-9]
        if not others:
            step_th = th + 0.1 * max(1.0, abs(th))
            others = [(step_th, obj(np.array([step_th])))]
            hist.append(others[-1])
        t_prev, r_prev = min(others, key=lambda x: abs(x[0] - th))
        J = (r - r_prev) / (th - t_prev)
        jj = float(J @ J)
        if jj <= 0:
            break
        new = float(np.clip(th - (J @ r) / jj, lo, hi))
        if abs(new - th) < 2e-3 * max(1.0, abs(th)):
            th = new if float(obj(np.array([new])) @ obj(np.array([new]))) < float(r @ r) else th
            break
        th = new
    best_th, best_r = min(hist + [(th, obj(np.array([th])))], key=lambda x: float(x[1] @ x[1]))
    del pts
    others = [(t, rr) for t, rr in hist if abs(t - best_th) > 1e-9]
    unc = math.nan
    if others:
        t2, r2 = min(others, key=lambda x: abs(x[0] - best_th))
        J = (best_r - r2) / (best_th - t2)
        dof = max(best_r.size - 1, 1)
        s2 = max(1.0, float(best_r @ best_r) / dof)
        unc = math.sqrt(s2 / max(float(J @ J), 1e-300))
    return np.array([best_th]), np.array([unc])


def _grid_starts(obj: "_Objective", grid: np.ndarray, cand: Candidate, n_starts: int = 3) -> list[np.ndarray]:
    """Up to ``n_starts`` starts for a two-parameter fit: the lowest local minima of chi^2
    on grid x grid (within the bounds). A narrow curved valley (k_a1 and k_a2 trade off
    along the branch) can put the single best grid point in the wrong basin."""
    ga = [g for g in grid if cand.lower[0] <= g <= cand.upper[0]]
    gb = [g for g in grid if cand.lower[1] <= g <= cand.upper[1]]
    if not ga or not gb:
        return []
    chi = np.array([[float(obj(np.array([a, b])) @ obj(np.array([a, b]))) for b in gb] for a in ga])
    pad = np.pad(chi, 1, constant_values=np.inf)
    nbrs = np.stack([pad[1 + di:1 + di + chi.shape[0], 1 + dj:1 + dj + chi.shape[1]]
                     for di in (-1, 0, 1) for dj in (-1, 0, 1) if di or dj])
    minima = np.argwhere(chi <= nbrs.min(axis=0))
    minima = sorted(minima.tolist(), key=lambda ij: chi[ij[0], ij[1]])[:n_starts]
    return [np.array([ga[i], gb[j]]) for i, j in minima]


def diagnose(baseline: RigParameters, exp: MeasuredExperiment,
             settings: DiagnoseSettings = DiagnoseSettings(), progress_desc: str | None = None) -> Diagnosis:
    """Run the discrepancy workflow of ``baseline`` against the measured ``exp``."""
    feats = experiment_features(exp, n_windows=settings.n_windows)
    if not feats:
        raise DataError(f"experiment {exp.name!r}: no usable features (segments too short or silent).")
    measured = {f.name: f for f in feats}
    seg_speeds = sorted({round(f.speed_mps, 6) for f in feats if f.kind not in GLOBAL_KINDS})
    holdout = settings.holdout_speeds if settings.holdout_speeds is not None else default_holdout(seg_speeds)
    train_names, test_names = _split(feats, tuple(holdout))
    if not train_names:
        raise DataError("every feature is held out; give fewer holdout speeds.")
    score_names = test_names or train_names  # no held-out speeds: score on training (documented)

    # Baseline on everything.
    ev_base = evaluate(baseline, exp, measured, settings)
    r0 = residuals(measured, ev_base, train_names)
    chi0 = float(r0 @ r0)
    gap_train0 = overall_gap(residuals(measured, ev_base, train_names, use_proxy=False))
    gap_test0 = overall_gap(residuals(measured, ev_base, score_names, use_proxy=False))

    # Score test: one evaluation per candidate at a typical strength.
    cands = single_candidates(baseline, measured)
    objectives: dict[str, _Objective] = {}
    screened: list[tuple[float, Candidate, np.ndarray]] = []
    from aeroelastic_twin.progress import progress

    # Physical signature: finite-amplitude LCOs below the baseline's linear flutter speed
    # cannot come from a linear change (damping, sensor offset, aerodynamic model): a
    # linear model has no isolated limit cycles. Such candidates are pruned.
    U_hopf = ev_base.branch.hopf_speed_mps if ev_base.branch is not None else math.inf
    lco_below = any(f.kind == "lco_amplitude" and f.speed_mps < U_hopf for f in measured.values())
    pruned: dict[str, str] = {}
    if lco_below:
        for c in cands:
            if all(VOCABULARY.get(e) is None or VOCABULARY[e].kind in ("linear_damping", "sensor")
                   for e in c.effects):
                pruned[c.name] = ("pruned by signature: measured LCOs below the linear flutter "
                                  f"speed {U_hopf:.4g} m/s need a nonlinear effect")
    # Replays are costly, harmonic balance is not: without free segments screen on a grid.
    cheap = not any(not s.controlled for s in exp.segments)
    pos = np.geomspace(0.1, 20.0, 12)
    grid = np.concatenate([-pos[::-1], pos])

    for c in progress(cands, progress_desc or "screening candidates"):
        obj = _Objective(c, baseline, exp, measured, train_names, settings)
        if c.n_params:  # theta = 0 is the baseline itself (not so for a model choice)
            obj.cache[tuple([0.0] * c.n_params)] = (r0, ev_base)
        objectives[c.name] = obj
        if c.name in pruned:
            continue
        if c.n_params == 0:
            r = obj(np.zeros(0))
            screened.append((chi0 - float(r @ r), c, np.zeros(0)))
            continue
        if cheap:
            pts = [g for g in grid if c.lower[0] <= g <= c.upper[0]]
            chis = [float(obj(np.array([g])) @ obj(np.array([g]))) for g in pts]
            k = int(np.argmin(chis))
            screened.append((max(chi0 - chis[k], 0.0), c, np.array([pts[k]])))
            continue
        th1 = np.array([1.0])
        r1 = obj(th1)
        if np.max(np.abs(r1)) >= PENALTY_Z:  # too strong: probe gentler
            th1 = np.array([0.2])
            r1 = obj(th1)
        J = (r1 - r0) / th1[0]
        jj = float(J @ J)
        if jj <= 0 or not np.all(np.isfinite(J)):
            screened.append((0.0, c, np.array([max(c.lower[0], 0.0)])))
            continue
        th = float(np.clip(-(J @ r0) / jj, c.lower[0], c.upper[0]))
        # The score is the predicted chi^2 drop at the clipped linear optimum.
        pred = chi0 - float((r0 + J * th) @ (r0 + J * th))
        screened.append((max(pred, 0.0), c, np.array([th])))
    screened.sort(key=lambda x: -x[0])

    results: dict[str, CandidateResult] = {}
    fitted_theta: dict[str, np.ndarray] = {}

    scores = {c.name: sc for sc, c, _ in screened}

    nfev = settings.branch_max_nfev if cheap else settings.max_nfev

    def fit(c: Candidate, x0: np.ndarray, note: str = "") -> None:
        obj = objectives.get(c.name) or _Objective(c, baseline, exp, measured, train_names, settings)
        objectives[c.name] = obj
        if c.n_params == 0:
            r, _ = obj.evaluate(np.zeros(0))
            theta, unc = np.zeros(0), np.zeros(0)
        elif c.n_params == 1:
            theta, unc = _fit_1d(obj, float(x0[0]), c.lower[0], c.upper[0], nfev)
            r, _ = obj.evaluate(theta)
        else:
            # Several starts (local minima of a grid): the best least-squares end wins.
            sol = None
            for x_start in (x0 if isinstance(x0, list) else [x0]):
                x_start = np.clip(x_start, np.array(c.lower) + 1e-9, np.array(c.upper) - 1e-9)
                s_i = least_squares(obj, x_start, bounds=(c.lower, c.upper), diff_step=0.02,
                                    max_nfev=nfev, x_scale=1.0, xtol=1e-3)
                if sol is None or s_i.cost < sol.cost:
                    sol = s_i
            theta = sol.x
            r, _ = obj.evaluate(theta)
            dof = max(len(r) - c.n_params, 1)
            s2 = max(1.0, float(r @ r) / dof)
            unc = np.sqrt(np.maximum(np.diag(np.linalg.pinv(sol.jac.T @ sol.jac)) * s2, 0.0))
        chi = float(r @ r)
        fitted_theta[c.name] = theta
        gap_tr = overall_gap(residuals(measured, obj.evaluate(theta)[1], train_names, use_proxy=False))
        results[c.name] = CandidateResult(
            c.name, c.effects, c.physical(theta),
            {e: {k: float(u * s) for (ee, k), s, u in zip(c.keys, c.scales, unc) if ee == e}
             for e in dict.fromkeys(x[0] for x in c.keys)},
            chi, len(r), c.n_params, chi + 2 * c.n_params, gap_tr, score=scores.get(c.name, math.nan),
            fitted=True, note=note)

    top = [c for score, c, th in screened[: settings.max_candidates] if score > 0]
    for score, c, th in screened:
        if c in top:
            fit(c, th)
    if settings.try_pairs and top:
        pair_list: list[tuple[Candidate, Candidate]] = []
        by_name = {c.name: c for _, c, _ in screened}
        best_single = min((results[c.name] for c in top), key=lambda r: r.aic)
        if best_single.chi2_train > 4.0 * best_single.n_train:  # one effect is not enough
            for i in range(len(top)):
                for j in range(i + 1, len(top)):
                    if top[i].n_params and top[j].n_params:
                        pair_list.append((top[i], top[j]))
        for a, b in PHYSICAL_PAIRS if best_single.chi2_train > 4.0 * best_single.n_train else ():
            if (a in by_name and b in by_name and (by_name[a] in top or by_name[b] in top)
                    and (by_name[a], by_name[b]) not in pair_list):
                pair_list.append((by_name[a], by_name[b]))
        for a, b in pair_list:
            pc = pair_candidate(a, b)
            x0 = np.concatenate([fitted_theta.get(a.name, np.array([0.5])),
                                 fitted_theta.get(b.name, np.array([0.5]))])
            if cheap:  # branches are cheap: start from the best local minima of a grid
                pobj = _Objective(pc, baseline, exp, measured, train_names, settings)
                objectives[pc.name] = pobj
                x0 = _grid_starts(pobj, grid, pc, n_starts=3) or x0
            fit(pc, x0, note="pair")
    # Screened-out singles are listed with their score-test numbers, unfitted.
    for score, c, th in screened:
        if c.name not in results:
            r = objectives[c.name](th if c.n_params else np.zeros(0))
            chi = float(r @ r)
            results[c.name] = CandidateResult(c.name, c.effects, c.physical(th), {}, chi, len(r), c.n_params,
                                              chi + 2 * c.n_params, math.nan, score=score,
                                              note="pruned by the score test")
    for c in cands:
        if c.name in pruned:
            results[c.name] = CandidateResult(c.name, c.effects, {}, {}, math.inf, len(r0), c.n_params,
                                              math.inf, math.nan, note=pruned[c.name])
    baseline_result = CandidateResult(NONE, (), {}, {}, chi0, len(r0), 0, chi0, gap_train0, gap_test0,
                                      note="baseline model")
    # Held-out scores of the fitted candidates.
    all_cands = {c.name: c for c in cands}
    for name, res in list(results.items()):
        if not res.fitted:
            continue
        c = all_cands.get(name) or pair_candidate(*[all_cands[n] for n in name.split("+")])
        p = c.apply(baseline, fitted_theta[name])
        ev = evaluate(p, exp, {n: measured[n] for n in score_names}, settings)
        results[name] = replace(res, gap_heldout=overall_gap(residuals(measured, ev, score_names,
                                                                       use_proxy=False)))
    ranked = sorted(results.values(), key=lambda r: r.aic)
    best_aic = min([r.aic for r in ranked] + [baseline_result.aic])
    ranked = [replace(r, evidence_ratio=math.exp(-0.5 * min(r.aic - best_aic, 1400.0))) for r in ranked]
    baseline_result = replace(baseline_result,
                              evidence_ratio=math.exp(-0.5 * min(baseline_result.aic - best_aic, 1400.0)))
    fitted = [r for r in ranked if r.fitted]

    # Decision.
    winner: CandidateResult | None = None
    reason = ""
    if gap_train0 < settings.none_gap:
        reason = (f"baseline agrees within noise: training gap {gap_train0:.2f} < {settings.none_gap}")
    elif not fitted:
        reason = "no candidate passed the score test"
    else:
        best = fitted[0]
        if best.aic > baseline_result.aic - settings.aic_margin:
            reason = f"best candidate {best.name} lowers AIC by only {baseline_result.aic - best.aic:.1f}"
        elif not (best.gap_heldout <= settings.min_improvement * gap_test0):
            reason = (f"best candidate {best.name} does not halve the held-out gap "
                      f"({best.gap_heldout:.2f} vs {gap_test0:.2f})")
        else:
            winner = best
            reason = (f"{best.name}: AIC {baseline_result.aic - best.aic:.1f} below the baseline; "
                      f"held-out gap {gap_test0:.2f} -> {best.gap_heldout:.2f}")

    if winner is not None and "pitch_quadratic_stiffness" in winner.effects and cheap:
        winner = _quadratic_sign_from_mean(winner, exp, fitted_theta, all_cands)
    if winner is None:
        updated, theta, ev_new = baseline, None, ev_base
        name, effects, params_out, unc_out = NONE, (), {}, {}
    else:
        c = all_cands.get(winner.name) or pair_candidate(*[all_cands[n] for n in winner.name.split("+")])
        theta = fitted_theta[winner.name]
        updated = c.apply(baseline, theta)
        updated = updated.replace(name=f"{baseline.name}+{winner.name}")
        ev_new = evaluate(updated, exp, measured, settings)
        name, effects, params_out, unc_out = winner.name, winner.effects, winner.parameters, winner.uncertainty

    held = set(test_names)
    gaps = []
    for n, f in measured.items():
        b = ev_base.values.get(n, math.nan)
        a = ev_new.values.get(n, math.nan)
        zb = residuals(measured, ev_base, [n], use_proxy=False)[0]
        za = residuals(measured, ev_new, [n], use_proxy=False)[0]
        gaps.append(FeatureGap(n, f.kind, f.signal, f.speed_mps, f.value, f.sigma, b, a, float(zb), float(za),
                               n in held))
    gap_after = overall_gap(np.array([g.z_after for g in gaps if (g.name in set(score_names))]))
    gap_train_after = overall_gap(np.array([g.z_after for g in gaps if g.name in set(train_names)]))
    where = _where(gaps)
    sig = {"measured": signatures(exp, measured), "baseline": signatures(exp, measured, ev_base),
           "updated": signatures(exp, measured, ev_new)}
    if ev_base.branch is not None:
        sig["baseline"]["criticality"] = ev_base.branch.criticality
    if ev_new.branch is not None:
        sig["updated"]["criticality"] = ev_new.branch.criticality
        sig["updated"]["fold_speed_mps"] = ev_new.branch.fold_speed_mps
    return Diagnosis(
        missing_effect=name, effects=tuple(effects), parameters=params_out, uncertainty=unc_out,
        gap_before=gap_test0, gap_after=gap_after, gap_train_before=gap_train0,
        gap_train_after=gap_train_after, features=tuple(gaps),
        ranking=tuple([baseline_result] + ranked), baseline=baseline, updated=updated,
        train_speeds=tuple(s for s in seg_speeds if s not in set(holdout)), holdout_speeds=tuple(holdout),
        where=tuple(where), signatures=sig, evaluations={"baseline": ev_base, "updated": ev_new},
        reason=reason)


def _quadratic_sign_from_mean(res: CandidateResult, exp: MeasuredExperiment,
                              fitted_theta: dict[str, np.ndarray], cands: dict[str, Candidate]
                              ) -> CandidateResult:
    """Choose the sign of k_a1 from the measured drift of mean pitch with amplitude.

    First-harmonic balance is exactly invariant under (k_a1, alpha_0) -> -(k_a1, alpha_0),
    so LCO amplitudes fix |k_a1| only; the static balance alpha_0 = -C k_a1 A^2 / 2 says
    the mean pitch falls with amplitude when k_a1 > 0. The mean is taken relative to
    its average over the records, so an unknown encoder zero does not matter.
    """
    pts = [(s, *_mean_and_amp(s)) for s in exp.segments if s.controlled and s.alpha.size]
    if len(pts) < 3:
        return res
    A2 = np.array([a * a for _, _, a in pts])
    mean = np.array([m for _, m, _ in pts])
    slope = float(np.polyfit(A2, mean, 1)[0]) if np.ptp(A2) > 0 else 0.0
    k1 = res.parameters["pitch_quadratic_stiffness"]["k_a1"]
    if slope == 0.0 or (slope < 0) == (k1 > 0):
        return res
    th = fitted_theta[res.name].copy()
    c = cands.get(res.name) or pair_candidate(*[cands[n] for n in res.name.split("+")])
    for j, key in enumerate(c.keys):
        if key[0] == "pitch_quadratic_stiffness":
            th[j] = -th[j]
    fitted_theta[res.name] = th
    params = {e: dict(v) for e, v in res.parameters.items()}
    params["pitch_quadratic_stiffness"]["k_a1"] = -k1
    return replace(res, parameters=params,
                   note=(res.note + "; " if res.note else "") + "k_a1 sign from the mean-pitch drift")


def _mean_and_amp(seg: MeasuredSegment) -> tuple[float, float]:
    from aeroelastic_twin.discrepancy.features import fit_window

    n = seg.alpha.size
    f = fit_window(seg.t_alpha[: min(n, 4096)], seg.alpha[: min(n, 4096)])
    return float(np.mean(seg.alpha)), f.amplitude


def _where(gaps: list[FeatureGap], limit: int = 12) -> list[str]:
    """Plain-language list of the significant gaps, grouped by feature kind and speed."""
    groups: dict[tuple[str, str, float], list[float]] = {}
    for g in gaps:
        if g.significant_before:
            groups.setdefault((g.kind, g.signal, round(g.speed_mps, 3)), []).append(g.z_before)
    items = sorted(groups.items(), key=lambda kv: -max(abs(z) for z in kv[1]))
    out = []
    for (kind, sig, U), zs in items[:limit]:
        zmax = max(zs, key=abs)
        out.append(f"{kind} of {sig or 'rig'} at {U:g} m/s: {len(zs)} feature(s), worst z = {zmax:+.1f} "
                   f"(model {'above' if zmax > 0 else 'below'} measurement)")
    return out
