"""Model side of the discrepancy workflow: replay the measured experiment, evaluate features.

:func:`evaluate` gives the model's value of every measured feature: free segments are
replayed open loop (one batch integration from each segment's pluck or measured start
state, no turbulence), controlled or summary LCOs are compared with the model's LCO
branch by harmonic balance, and a summary flutter point with the flutter solver.
:func:`residuals` turns them into z = (model - measured) / sigma; :func:`overall_gap` is
their RMS (about 1 when the model agrees within noise).
"""
from __future__ import annotations

import math
import warnings
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from aeroelastic_twin.discrepancy.features import (
    HYSTERESIS_KINDS,
    Feature,
    MeasuredExperiment,
    MeasuredSegment,
    controlled_lco_points,
    hysteresis_features,
    segment_features,
)
from aeroelastic_twin.errors import DataError, NoFlutterError, ParameterError, SolverError
from aeroelastic_twin.nonlinear.continuation import AmplitudeBranch, amplitude_branch
from aeroelastic_twin.nonlinear.integrate import simulate
from aeroelastic_twin.physics.effects import EFFECTS, pitch_sensor_offset
from aeroelastic_twin.physics.flutter import flutter_speed
from aeroelastic_twin.physics.model import ALPHA, AeroelasticModel
from aeroelastic_twin.physics.parameters import RigParameters

PENALTY_Z = 1.0e3  # residual of a feature the model cannot produce (diverged replay)
STABILITY_WEIGHT = 5.0  # z units per unit mismatch of the soft stability sign of an LCO


@dataclass(frozen=True)
class DiagnoseSettings:
    """Settings of :func:`diagnose`.

    n_windows : windows per segment (-). output_rate_hz : replay sampling (Hz).
    dt_s : replay integration step (s), None = 2.5 ms, or 1 ms with friction or free-play.
    holdout_speeds : speeds held out for scoring (m/s); None = every other interior speed.
    max_candidates : singles fitted after the score test (-; the score test only predicts
    a fit's drop, and the right candidate ranked 4th-5th on tuning sessions; 3 when the
    score test is a grid over the plausible range). try_pairs : also fit pairs (of the
    best 3 fitted singles).
    none_gap : training gap below which the model agrees within noise (-; picked on the
    negative controls of seeds 3 and 5, whose training gaps are 0.11-0.29: the relative
    floors of the feature sigmas make agreement read below 1).
    min_explained : least fraction of the excess chi^2 above noise a named candidate must
    remove on the scoring set (-): less is compensation, not explanation (the wrong-rig
    control of the tests explains about 17 %).
    aic_margin : minimum AIC drop versus the baseline for decisive evidence (-; 10 is an
    evidence ratio of e^5 ~ 150). max_steps : sequential discovery steps (-).
    n_jobs : worker processes for the candidate fits (-; 1 = in this process).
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
    max_candidates: int = 5
    try_pairs: bool = True
    none_gap: float = 0.4
    min_explained: float = 0.5
    aic_margin: float = 10.0
    max_steps: int = 3
    n_jobs: int = 2
    max_nfev: int = 6
    branch_max_nfev: int = 30
    lco_harmonics: int = 4

    def __post_init__(self) -> None:
        if not (isinstance(self.n_windows, int) and 1 <= self.n_windows <= 50):
            raise ParameterError(f"n_windows = {self.n_windows!r}: expected an integer in 1..50.")
        for key, unit in (("output_rate_hz", "Hz"), ("none_gap", "-"), ("aic_margin", "-"),
                          ("min_explained", "-")):
            v = getattr(self, key)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ParameterError(f"{key} = {v!r} {unit}: must be a positive number.")
        if self.dt_s is not None and not (math.isfinite(self.dt_s) and 0 < self.dt_s <= 0.01):
            raise ParameterError(f"dt_s = {self.dt_s!r} s: must be in (0, 0.01].")
        if self.max_candidates < 1 or self.max_nfev < 2 or self.branch_max_nfev < 2:
            raise ParameterError(f"max_candidates = {self.max_candidates}, max_nfev = {self.max_nfev}, "
                                 f"branch_max_nfev = {self.branch_max_nfev}: need >= 1, >= 2 and >= 2.")
        for key in ("max_steps", "n_jobs"):
            v = getattr(self, key)
            if not (isinstance(v, int) and 1 <= v <= 16):
                raise ParameterError(f"{key} = {v!r}: expected an integer in 1..16.")
        if not (isinstance(self.lco_harmonics, int) and 1 <= self.lco_harmonics <= 16):
            raise ParameterError(f"lco_harmonics = {self.lco_harmonics!r}: expected an integer in 1..16.")


# --------------------------------------------------------------------------------------
# replay
def replay_step(params: RigParameters, settings: DiagnoseSettings) -> float:
    """Integration step (s) for a replay of ``params``: finer for non-smooth effects."""
    if settings.dt_s is not None:
        return settings.dt_s
    rough = any(not EFFECTS[e].smooth for e in params.effects)  # kinks need the finer step
    return 1e-3 if rough else 2.5e-3


def _start_state(model: AeroelasticModel, seg: MeasuredSegment, offset: float) -> np.ndarray:
    if seg.pluck_h_m is not None:
        return model.initial_state(h=seg.pluck_h_m)
    if seg.start_state is not None:
        h, hd, a, ad = seg.start_state
        Z = model.initial_state(h=h, h_dot=hd, alpha=a - offset, alpha_dot=ad)
        if model.unsteady and seg.lead_in is not None:
            Z[4:6] = lag_states(model, seg.speed_mps, seg.lead_in[0], seg.lead_in[1], seg.lead_in[2] - offset)
        return Z

    def first(t: np.ndarray, x: np.ndarray) -> tuple[float, float]:
        if t.size < 3:
            return 0.0, 0.0
        n = min(t.size - 1, max(2, int(np.searchsorted(t, t[0] + 0.01))))
        slope = np.polyfit(t[:n + 1] - t[0], x[:n + 1], 1)
        return float(slope[1]), float(slope[0])

    h, hd = first(seg.t_h, seg.h)
    a, ad = first(seg.t_alpha, seg.alpha)
    return model.initial_state(h=h, h_dot=hd, alpha=a - offset, alpha_dot=ad)


def lag_states(model: AeroelasticModel, U: float, t: np.ndarray, h: np.ndarray, alpha: np.ndarray
               ) -> tuple[float, float]:
    """(xbar, xbar') at the end of a measured motion h(t) (m), alpha(t) (rad) on a uniform
    grid t (s), at speed U (m/s): the model's lag equation (row 2 of M1 p'' + D1 p' + K1 p = 0)
    driven by the motion, from rest at t[0].

    A replay started in mid-oscillation with the lag states at rest (after a pluck or hit
    during an LCO) began with the wrong circulation: on bristol_model1 with k_a1 x 1.3 the
    true model then fell onto the other LCO (2.47 Hz for the measured 2.15 Hz, z = 98;
    bench_discrepancy_independent seed 0). With y = xbar' - g, g = -(D20 h + D21 alpha)/m,
    the motion enters without derivatives (y' = -(D22 (y + g) + K20 h + K21 alpha + K22 xbar)/m),
    and a zero-order hold of the exact exponential steps it.
    """
    _, D1, K1 = model.matrices(U)
    m = 1.0  # M1[2, 2]: the lag row has unit mass and no coupling mass (aerodynamics.py)
    A = np.array([[0.0, 1.0], [-K1[2, 2] / m, -D1[2, 2] / m]])
    B = np.array([[1.0, 0.0, 0.0], [-D1[2, 2] / m, -K1[2, 0] / m, -K1[2, 1] / m]])
    g = -(D1[2, 0] * h + D1[2, 1] * alpha) / m
    u = np.stack([g, h, alpha], axis=1)
    dt = float(t[1] - t[0]) if t.size > 1 else 0.0
    if dt <= 0:
        return 0.0, 0.0
    from scipy.linalg import expm

    E = expm(np.block([[A, B], [np.zeros((3, 5))]]) * dt)  # [x; u]' = [A B; 0 0] [x; u]
    Phi, Gam = E[:2, :2], E[:2, 2:]
    x = np.array([0.0, -g[0]])  # xbar = xbar' = 0
    for k in range(u.shape[0] - 1):
        x = Phi @ x + Gam @ u[k]
    return float(x[0]), float(x[1] + g[-1])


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
    ev = ModelEvaluation({}, {})
    _replay_features(ev, params, exp, measured, settings)
    if "flutter_speed" in measured:
        _flutter_features(ev, params, measured["flutter_speed"].value)
    lco_feats = [f for f in measured.values() if f.kind == "lco_amplitude"]
    if lco_feats:
        _lco_features(ev, params, exp, lco_feats, settings)
    return ev


def _replay_features(ev: ModelEvaluation, params: RigParameters, exp: MeasuredExperiment,
                     measured: dict[str, Feature], settings: DiagnoseSettings) -> None:
    """Windowed (and hysteresis) features of the free segments' replay, into ``ev``."""
    wanted_segments = {n.split(".")[0] for n in measured if n.startswith("seg")}
    # Hysteresis features compare the free sweep records together: replay them all.
    want_hyst = any(f.kind in HYSTERESIS_KINDS for f in measured.values())
    idx = [i for i, s in enumerate(exp.segments)
           if not s.controlled and (want_hyst or f"seg{i:02d}" in wanted_segments)]
    if not idx:
        return
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            rep = replay(params, [exp.segments[i] for i in idx], settings)
        ev.replayed = rep
        for i, seg in zip(idx, rep):
            tag = f"seg{i:02d}"
            if tag in wanted_segments:
                # noise-free replay: no SNR gate, damping over the measured window pair
                pairs = {sig: measured[f"{tag}.{sig}.damping"].windows for sig in ("h", "alpha")
                         if f"{tag}.{sig}.damping" in measured}
                ev.values.update((f.name, f.value) for f in segment_features(
                    seg, i, n_windows=settings.n_windows, min_snr=0.0, damping_windows=pairs))
        if want_hyst:
            feats = hysteresis_features(replace(exp, segments=tuple(rep)), n_windows=settings.n_windows)
            ev.values.update((f.name, f.value) for f in feats)
    except (SolverError, DataError, FloatingPointError, np.linalg.LinAlgError) as exc:
        ev.failed = f"replay failed: {exc}"


def _flutter_features(ev: ModelEvaluation, params: RigParameters, U_measured: float) -> None:
    """The model's flutter speed and frequency, searched from 0.1 to 5 x the measured one."""
    try:
        fr = flutter_speed(AeroelasticModel(params), 0.1 * U_measured, 5.0 * U_measured)
    except (NoFlutterError, SolverError) as exc:
        ev.failed = ev.failed or f"flutter: {exc}"
        return
    ev.flutter = fr
    ev.values["flutter_speed"] = fr.flutter_speed_mps
    ev.values["flutter_frequency"] = fr.flutter_frequency_hz


def _lco_features(ev: ModelEvaluation, params: RigParameters, exp: MeasuredExperiment, lco_feats: list[Feature],
                  settings: DiagnoseSettings) -> None:
    """LCO amplitudes of the model's branch (harmonic balance) and their smooth proxies."""
    pts = list(exp.lco_points) + _controlled_points(exp, settings.n_windows)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            br = amplitude_branch(AeroelasticModel(params), _lco_amplitude_grid(pts),
                                  harmonics=settings.lco_harmonics)
    except (NoFlutterError, SolverError, ValueError, np.linalg.LinAlgError) as exc:
        ev.failed = ev.failed or f"LCO branch: {exc}"
        return
    ev.branch = br
    for f in lco_feats:
        branch = f.name.split(".")[1]
        ev.values[f.name] = br.amplitude_at(f.speed_mps, branch, f.signal, near=f.value)
        ev.proxy[f.name] = _lco_proxy(br, f, branch)


def _lco_proxy(br: AmplitudeBranch, f: Feature, branch: str) -> tuple[float, float]:
    """Smooth residuals of an LCO feature for fitting (z units).

    (1) the branch speed at the measured amplitude, in units of 1 % of the speed (the CBC
    speed uncertainty); (2) the branch's stability there, from the sign of dU/dA (stable
    when the speed rises with amplitude), as a soft sign against the measured branch.
    """
    U_at = br.speed_at(f.value, f.signal)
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
    return r_speed, STABILITY_WEIGHT * (s_model - s_meas)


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

