"""One flutter prediction from several methods, each checked, fused, and constrained.

This is the single code path of the headline flutter speed: ``analyse`` (offline) and
the live estimator both call :func:`fuse_flutter_predictions` with the modes identified
at each speed flown.

Steps
-----
1. *Mode tracking.* Identified poles are linked across speeds by frequency (a link may
   change the frequency by at most ``max_frequency_jump``, relative). The flutter-mode
   track is the longest track, ties broken by the lowest damping at the highest speed.
2. *Quality checks* per point: the damping std must not exceed
   ``max_damping_std_abs + max_damping_std_rel |zeta|`` and the pole must have been found
   in at least ``min_stability`` of the model orders. Points failing are dropped, and
   the reason is kept.
3. *Methods*: damping extrapolation of the flutter-mode track
   (flutter_prediction.predict_flutter); Zimmerman-Weissenburger when a second track
   passes the checks at the same speeds; the model-based margin (model_margin) when a
   rig model is given. A method is used only if its band is bounded and at most
   ``max_band_rel`` of its estimate wide, its estimate finite and above the highest
   stable speed flown.
4. *Fusion*: inverse-variance mean of the used methods, sigma_i = (high - low) / 3.92;
   the fused sigma is widened by the Birge ratio of the methods about the mean (they
   share data, so disagreement means model-form error, not luck).
5. *Constraint*: the rig was measured stable (the flutter mode decaying by more than
   ``stable_decay_sigmas`` of its decay-rate std) at the highest stable speed U_s, so the
   flutter speed lies above it: a method whose estimate is at or below U_s is
   not used, and bands are truncated below at U_s.
6. *Calm speeds*: a headline below a speed flown without a limit cycle (modes identified,
   decay not measured beyond its std, so no constraint) gets a warning: past its flutter
   speed a rig grows into an LCO, so the session contradicts it.

No usable method gives a NaN headline with a stated reason, never a number.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Sequence

import numpy as np

from aeroelastic_twin.errors import DataError, ParameterError, SolverError
from aeroelastic_twin.estimation.flutter_prediction import predict_flutter

NAN = float("nan")
Z95 = 1.959963984540054  # two-sided 95 % quantile of the standard normal


@dataclass(frozen=True)
class FusionSettings:
    """Thresholds of the quality checks (dimensionless unless stated).

    Attributes
    ----------
    max_frequency_jump : largest relative frequency change between adjacent speeds of
        one tracked mode.
    max_damping_std_abs, max_damping_std_rel : a point's damping std must be at most
        abs + rel |zeta|.
    min_stability : least fraction of SSI model orders in which the pole was found.
    min_speeds : least number of speeds a method needs.
    extrapolation_rel_std : model-form allowance of the damping extrapolation: 1-sigma
        error as a fraction of the extrapolated distance U_f - U_max (the fitted
        polynomial's form is a guess beyond the data); added in quadrature to the band.
        The distance is to the band's top, hi - U_max (see _widen).
    extrapolation_band_factor : factor on the Monte Carlo half-widths of the damping
        extrapolation and ZW (-), a calibration on tuning seeds 0-39: the damping
        extrapolation was used (band bounded, narrower than max_band_rel) in 4 sessions,
        3 of them 9-15 % low with the truth outside a band 1/3 as wide as the error: the
        method is used when noise makes the damping trend look steep, so its band is too
        narrow exactly then. With 3 it is used only where it held (seed 3, -1.8 %).
    max_band_rel : a method whose 95 % band is wider than this fraction of its estimate
        is not used (the model-based margin's own check uses the same 30 %): on tuning
        seeds 0-39 the damping extrapolation used with a 38 % band was 13 % low.
    model_based : also compute the model-based margin when a model is given.
    model_decay_floor_per_s, model_decay_floor_rel : floor of the decay-rate std in the
        model update, abs (1/s) + rel |Re lambda|: the model-form allowance (a nonlinear
        rig's damping at finite amplitude is not the linear model's).
    model_reweight_passes : model_margin's ``reweight_passes`` (stds re-evaluated at the
        fitted model's poles). 0, with the 20 % floor: with 2 passes and a 10 % floor the
        campaign report median fell 1.93 -> 1.39 % (the low bias of bristol_model1 from
        readings too lightly damped weighing most), but a slow sweep (test_estimation_sweep:
        abdelkefi2013, 6 -> 10.4 m/s, prior = truth) went from +4.1 % to +10.3 % with the
        truth outside its band. Session 8 gave each pole the speed it was read at
        (SpeedModes.pole_speeds_mps): the sweep still reads +10.3 % (12.020 m/s, 12.022
        before), so the speed was not the cause; sweep seeds 1-9 read +1.5 .. +10.3 % (median
        4.6 %) with it, -2.8 .. +4.1 % (1.8 %) without. The sweep windows' flutter-mode stds
        are too small (rms z 1.28 over 99 windows) and their errors absolute, not relative
        (the same with the springs removed), while the reweighting scales a reading's std by
        |Re lambda_model| / |Re lambda|: near flutter it trusts readings more damped than the
        model (docs/estimation.md "Why the reweighting is off"). Session 9 made the sweep
        windows' stds honest and absolute (dwell_id.with_sweep_allowance, kept unscaled by
        the reweighting): sweep seeds 1-9 with it +1.7 % median, but seed 1 +6.6 % (truth in
        its band); campaign tuning seeds 0-39 worst better (11.68 -> 8.28 %, 5.56 -> 4.34 %)
        but bristol_model1's coverage 19 -> 18 of 20 and abdelkefi2013 4 -> 7 nulls: still 0.
    n_draws : Monte Carlo draws of the data-driven bands. seed : their seed.
    band_calibration : factor on the fused sigma: the 95th percentile of
        |U_true - U_fused| / sigma over 1.96 on the tuning seeds 0-39 of
        bench/bench_campaign.py (report seeds 1000+ are not used for it). 1.99 / 1.96
        before the free-decay stds were made honest (issue 12, third pass), 1.66 / 1.96
        after, so 0.85; re-derived with session 6's identification stds (SSI floor,
        correlated combination, fallback halves: docs/estimation.md) 1.79 / 1.96, so 0.92
        (the same rule on independent tuning seeds 130-149: 1.21 / 1.96); re-derived with the
        model update's weights at the model's poles and its 10 % floor: 1.57 / 1.96, i.e.
        0.80 (independent tuning 1.22 / 1.96, hidden-structure tuning seeds 130-143 0.83)
        with model_reweight_passes 2; 0.92 kept, with the reweighting off (model_reweight_passes).
        Re-checked in session 8 (rows with their poles' speeds): 0.915 off, 0.801 on.
    narrow_half_width : the headline has a ``narrow_band`` when its upper 95 % half-width
        is at most this fraction of U_f; wider gets a 'wide band' warning. On tuning
        seeds 0-39 the 11 sessions at or under 5 % had |error| <= 4.1 %: not a guarantee.
    stable_decay_sigmas : a speed counts as flown stable (the constraint U_s) when the
        flutter mode's identified decay rate exceeds this many of its stds (-).
    model_shapes : the model update also fits the tracked mode's shape alpha / h read at
        each dwell (SpeedModes.shape_readings: free decays, else SSI; model_margin
        ``shapes``). Off: its phase needs the pitch and plunge samples on one clock. On the
        campaign's tuning seeds 0-39 (one clock) abdelkefi2013 went from 1.71 / 11.68 % /
        15 of 16 / 4 nulls to 0.48 / 1.48 % / 20 of 20 / 0 (median / worst / coverage /
        nulls); on bench_independent, whose pitch and plunge clocks run off by up to 2e-4
        each with nominal stamps, tuning seeds 130, 132 and 136 read +11.0, -7.0 and +32.8 %
        with the truth outside (130 with the clocks' errors set to 0: +1.2 %, inside):
        docs/estimation.md "The flutter mode's shape".
    model_shape_floors : floors of the shape's stds, (ln|alpha / h| -, phase rad), added in
        quadrature: model form (model_margin ``shape_floors``).
    model_shape_correction_rel : model_margin ``shape_correction_rel`` (-).
    model_shape_timing_std_s : model_margin ``shape_timing_std_s``: the timing error between
        the pitch and plunge samples allowed for (s).
    """

    max_frequency_jump: float = 0.08
    max_damping_std_abs: float = 0.002
    max_damping_std_rel: float = 0.5
    min_stability: float = 0.5
    min_speeds: int = 2
    extrapolation_rel_std: float = 0.1
    extrapolation_band_factor: float = 3.0
    model_based: bool = True
    model_decay_floor_per_s: float = 0.01
    model_decay_floor_rel: float = 0.2
    model_reweight_passes: int = 0
    max_band_rel: float = 0.3
    n_draws: int = 1000
    seed: int = 0
    band_calibration: float = 0.92
    narrow_half_width: float = 0.05
    stable_decay_sigmas: float = 2.0
    model_shapes: bool = False
    model_shape_floors: tuple[float, float] = (0.005, 0.005)
    model_shape_correction_rel: float = 0.3
    model_shape_timing_std_s: float = 0.0


@dataclass(frozen=True)
class SpeedModes:
    """Modes identified at one speed.

    Attributes
    ----------
    speed_mps : tunnel speed (m/s), the dwell's mean. eigenvalues : (k,) poles (1/s, Im > 0).
    decay_rate_std : (k,) std of -Re lambda (1/s). frequency_std_hz : (k,) (Hz).
    damping_std : (k,) std of the damping ratio (-). stability : (k,) fraction of orders.
    pole_speeds_mps : (k,) the speed each pole was read at (m/s; the mean over its
        readings' samples, dwell_id.DwellModes; NaN or missing: ``speed_mps``).
    pole_speed_std_mps : (k,) the airspeed's spread over those samples (m/s; 0 if missing).
    decay_rate_std_abs : (k,) the part of decay_rate_std that does not scale with the decay
        rate (1/s; 0 if missing: dwell_id.DwellModes), kept as it is by the model update's
        reweighting.
    shape_readings : per pole a mode_shape.ShapeReading (alpha / h from the dwell's free
        decays, else from SSI) or None; () without.
    The tracking, checks, data-driven methods and the constraint use ``speed_mps``; the
    model update evaluates each pole's model eigenvalue at its own speed.
    """

    speed_mps: float
    eigenvalues: np.ndarray
    decay_rate_std: np.ndarray
    frequency_std_hz: np.ndarray
    damping_std: np.ndarray
    stability: np.ndarray
    pole_speeds_mps: np.ndarray | None = None
    pole_speed_std_mps: np.ndarray | None = None
    decay_rate_std_abs: np.ndarray | None = None
    shape_readings: tuple = ()

    @classmethod
    def from_estimate(cls, speed_mps: float, modes: Any) -> "SpeedModes":
        """From a modal_id.ModalEstimate identified at ``speed_mps`` (m/s); a
        dwell_id.DwellModes gives its poles' own speeds."""
        n = np.asarray(modes.eigenvalues).size
        nan = np.full(n, np.nan)
        return cls(float(speed_mps), np.asarray(modes.eigenvalues, complex),
                   np.asarray(getattr(modes, "decay_rate_std", nan), float),
                   np.asarray(getattr(modes, "frequency_std_hz", nan), float),
                   np.asarray(getattr(modes, "damping_std", nan), float),
                   np.asarray(getattr(modes, "stability", np.ones(n)), float),
                   getattr(modes, "pole_speeds_mps", None), getattr(modes, "pole_speed_std_mps", None),
                   getattr(modes, "decay_rate_std_abs", None),
                   tuple(getattr(modes, "shape_readings", ()) or ()))

    def pole_speeds(self, ks: Sequence[int]) -> tuple[np.ndarray, np.ndarray]:
        """Speeds (m/s) and speed spreads (m/s) of poles ``ks``: their own, else the row's and 0."""
        u = np.full(len(ks), float(self.speed_mps))
        sd = np.zeros(len(ks))
        for n, k in enumerate(ks):
            if self.pole_speeds_mps is not None and len(self.pole_speeds_mps) > k \
                    and math.isfinite(self.pole_speeds_mps[k]):
                u[n] = float(self.pole_speeds_mps[k])
            if self.pole_speed_std_mps is not None and len(self.pole_speed_std_mps) > k \
                    and math.isfinite(self.pole_speed_std_mps[k]):
                sd[n] = float(self.pole_speed_std_mps[k])
        return u, sd


@dataclass(frozen=True)
class MethodResult:
    """One method's flutter speed (m/s) with its 95 % band, and whether it was fused."""

    method: str
    flutter_speed_mps: float = NAN
    low_mps: float = NAN
    high_mps: float = NAN
    used: bool = False
    reason: str = ""
    speeds_mps: tuple[float, ...] = ()
    extra: dict[str, Any] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        return {"method": self.method, "flutter_speed_mps": _num(self.flutter_speed_mps),
                "flutter_speed_low_mps": _num(self.low_mps),
                "flutter_speed_high_mps": _num(self.high_mps), "used": self.used,
                "reason": self.reason, "speeds_mps": list(self.speeds_mps), **self.extra}


@dataclass(frozen=True)
class FusedPrediction:
    """The headline flutter speed (m/s) with its 95 % band, and every method's result.

    ``flutter_speed_mps`` is NaN when no method passed; ``reason`` then says why.
    ``highest_stable_speed_mps`` is the constraint U_s (m/s). ``warnings`` are for the
    operator (e.g. methods that disagree).
    """

    flutter_speed_mps: float
    low_mps: float
    high_mps: float
    methods: tuple[MethodResult, ...]
    highest_stable_speed_mps: float
    reason: str = ""
    warnings: tuple[str, ...] = ()
    flutter_mode_track: tuple[dict[str, float], ...] = ()
    narrow_band: bool = False
    highest_calm_speed_mps: float = NAN

    @property
    def used_methods(self) -> tuple[str, ...]:
        return tuple(m.method for m in self.methods if m.used)

    @property
    def std_mps(self) -> float:
        """The headline's std (m/s) as its 95 % band implies (half width / 1.96; an asymmetric
        band by its wider side); NaN without a finite band."""
        half = max(self.flutter_speed_mps - self.low_mps, self.high_mps - self.flutter_speed_mps)
        return half / 1.96 if math.isfinite(half) else math.nan

    def method(self, name: str) -> MethodResult | None:
        return next((m for m in self.methods if m.method == name), None)

    def to_dict(self) -> dict[str, Any]:
        return {"flutter_speed_mps": _num(self.flutter_speed_mps),
                "flutter_speed_low_mps": _num(self.low_mps),
                "flutter_speed_high_mps": _num(self.high_mps),
                "used_methods": list(self.used_methods),
                "highest_stable_speed_mps": _num(self.highest_stable_speed_mps),
                "highest_calm_speed_mps": _num(self.highest_calm_speed_mps),
                "reason": self.reason, "warnings": list(self.warnings),
                "narrow_band": self.narrow_band,
                "methods": [m.to_dict() for m in self.methods],
                "flutter_mode_track": list(self.flutter_mode_track)}


def _num(x: float) -> float | None:
    return float(x) if x is not None and math.isfinite(x) else None


# -- tracking and checks -------------------------------------------------------------
def _tracks(rows: Sequence[SpeedModes], max_jump: float) -> list[dict[int, int]]:
    """Link poles across speeds by frequency: each track maps row index -> pole index."""
    tracks: list[dict[int, int]] = []
    for i, r in enumerate(rows):
        f = np.abs(r.eigenvalues.imag)
        taken: set[int] = set()
        for j in np.argsort(f):
            if not np.isfinite(r.eigenvalues[j]):
                continue
            best, best_d = None, max_jump
            for t_idx, tr in enumerate(tracks):
                if t_idx in taken or i in tr:
                    continue
                last = max(tr)
                f_last = abs(rows[last].eigenvalues[tr[last]].imag)
                d = abs(f[j] - f_last) / f_last
                if d <= best_d:
                    best, best_d = t_idx, d
            if best is None:
                tracks.append({i: int(j)})
                taken.add(len(tracks) - 1)
            else:
                tracks[best][i] = int(j)
                taken.add(best)
    return tracks


def _measured_decaying(r: SpeedModes, j: int, s: FusionSettings) -> bool:
    """Pole j of row r decays by more than ``stable_decay_sigmas`` of its decay-rate std."""
    std = r.decay_rate_std[j] if r.decay_rate_std.size > j else NAN
    return bool(-r.eigenvalues[j].real > s.stable_decay_sigmas * (std if math.isfinite(std) else 0.0))


def _point_ok(r: SpeedModes, j: int, s: FusionSettings) -> str:
    """'' when pole j of row r passes the checks, else the reason."""
    lam = r.eigenvalues[j]
    zeta = -lam.real / abs(lam)
    zs = r.damping_std[j] if r.damping_std.size > j else NAN
    if math.isfinite(zs) and zs > s.max_damping_std_abs + s.max_damping_std_rel * abs(zeta):
        return (f"damping std {zs:.4f} at {r.speed_mps:.2f} m/s exceeds "
                f"{s.max_damping_std_abs} + {s.max_damping_std_rel} |zeta| (zeta {zeta:.4f})")
    st = r.stability[j] if r.stability.size > j else 1.0
    if math.isfinite(st) and st < s.min_stability:
        return f"found in {st:.0%} of the model orders at {r.speed_mps:.2f} m/s (< {s.min_stability:.0%})"
    return ""


def _track_key(rows: Sequence[SpeedModes], tr: dict[int, int]) -> tuple[int, float]:
    last = max(tr)
    lam = rows[last].eigenvalues[tr[last]]
    return (len(tr), lam.real / abs(lam))  # more speeds, then lower damping (higher Re)


# -- the fusion ------------------------------------------------------------------------
def fuse_flutter_predictions(rows: Sequence[SpeedModes], rho: float, *, params: Any = None,
                             settings: FusionSettings | None = None,
                             stable_speeds_mps: Sequence[float] | None = None,
                             model_based: MethodResult | None = None,
                             calm_speeds_mps: Sequence[float] | None = None,
                             rig_note: str = "") -> FusedPrediction:
    """Checked, fused, constrained flutter speed from modes identified at several speeds.

    Parameters
    ----------
    rows : modes per speed (one row per distinct speed, any order).
    rho : air density (kg/m^3).
    params : RigParameters of the prior model (enables the model-based margin).
    settings : FusionSettings (defaults if None).
    stable_speeds_mps : speeds measured stable without identified modes (m/s), added to
        the constraint.
    model_based : a model-based result computed before (the live estimator computes it
        once per finished dwell: it costs ~10 flutter solutions); used instead of
        recomputing it, checks and constraint applied as to the others.
    calm_speeds_mps : speeds flown without a limit cycle (m/s, dwell_analysis.calm_speeds):
        a headline below the highest of them gets a warning (not the constraint: there the
        flutter mode's decay need not have been measured).
    rig_note : where ``params`` came from (e.g. "from the bag (abdelkefi2013)") or, without
        them, why there is no model; added to the model-based method's reason.

    Returns
    -------
    FusedPrediction (NaN headline with a reason when nothing passes).
    """
    s = settings or FusionSettings()
    if not (isinstance(rho, (int, float)) and math.isfinite(rho) and rho > 0):
        raise ParameterError(f"rho = {rho!r} kg/m^3: must be positive.")
    rows = sorted([r for r in rows if math.isfinite(r.speed_mps) and r.eigenvalues.size],
                  key=lambda r: r.speed_mps)
    extra_stable = [float(u) for u in (stable_speeds_mps or []) if math.isfinite(u)]
    if len({round(r.speed_mps, 3) for r in rows}) < s.min_speeds:
        U_s = max(extra_stable + [r.speed_mps for r in rows], default=NAN)
        why = (f"identified modes at {len(rows)} speed(s); flutter prediction needs at least "
               f"{s.min_speeds} distinct speeds")
        return FusedPrediction(NAN, NAN, NAN, (), U_s, reason=why)
    tracks = _tracks(rows, s.max_frequency_jump)
    tracks.sort(key=lambda tr: _track_key(rows, tr), reverse=True)
    flutter_tr = tracks[0]
    # the rig was stable where the flutter mode was seen decaying, beyond its std: an
    # LCO growing at 1.002 U_f identifies as decaying by a fraction of its std (bench_independent
    # seed 107: the band was cut at 9.908 m/s above the true 9.888)
    stable = [rows[i].speed_mps for i, j in flutter_tr.items() if _measured_decaying(rows[i], j, s)]
    U_s = max(stable + extra_stable, default=NAN)
    methods: list[MethodResult] = []
    notes: list[str] = []
    # flutter-mode points that pass the checks
    good = {}
    for i, j in sorted(flutter_tr.items()):
        why = _point_ok(rows[i], j, s)
        if why:
            notes.append(f"flutter mode: {why}")
        else:
            good[i] = j
    track_info = tuple({"speed_mps": rows[i].speed_mps,
                        "frequency_hz": abs(rows[i].eigenvalues[j].imag) / (2 * math.pi),
                        "damping_ratio": float(-rows[i].eigenvalues[j].real / abs(rows[i].eigenvalues[j])),
                        "passed": i in good} for i, j in sorted(flutter_tr.items()))
    methods.append(_damping_extrapolation(rows, good, rho, s, notes))
    methods.append(_zimmerman_weissenburger(rows, good, tracks[1:], rho, s))
    if model_based is not None:
        methods.append(model_based)
    elif params is not None and s.model_based:
        methods.append(model_based_method(rows, params, s))
    elif s.model_based:  # said, so that a user who left out the rig knows what is missing
        methods.append(MethodResult("model-based", reason=f"no rig model: {rig_note}" if rig_note
                                    else "no rig model given (analyse --config RIG.yaml)"))
    methods = [_constrain(m, U_s, s.max_band_rel) for m in methods]
    if rig_note and params is not None:
        from dataclasses import replace

        methods = [replace(m, reason=f"{m.reason}; rig model {rig_note}") if m.method == "model-based"
                   else m for m in methods]
    fused = _fuse(methods, U_s, notes, track_info, s.band_calibration, s.narrow_half_width)
    return _calm_checked(fused, calm_speeds_mps)


def _calm_checked(fused: FusedPrediction, calm_speeds_mps: Sequence[float] | None) -> FusedPrediction:
    """``fused`` with the highest calm speed and, when the headline lies below it, a warning."""
    from dataclasses import replace

    U_c = max((float(u) for u in (calm_speeds_mps or []) if math.isfinite(u)), default=NAN)
    warnings = list(fused.warnings)
    U = fused.flutter_speed_mps
    if math.isfinite(U) and math.isfinite(U_c) and U < U_c:
        warnings.append(f"prediction {U:.2f} m/s is below {U_c:.2f} m/s, flown without a limit cycle: "
                        f"the flutter speed is likely above it (the flutter mode's decay there was not "
                        f"measured beyond its std, so it is no constraint)")
    return replace(fused, warnings=tuple(warnings), highest_calm_speed_mps=U_c)


def _damping_extrapolation(rows, good: dict[int, int], rho: float, s: FusionSettings,
                           notes: list[str]) -> MethodResult:
    name = "damping-extrapolation"
    U = np.array([rows[i].speed_mps for i in good])
    if np.unique(np.round(U, 3)).size < s.min_speeds:
        why = "; ".join(notes[-2:]) if notes else "flutter mode not tracked"
        return MethodResult(name, reason=f"flutter mode passes the checks at {U.size} speed(s) "
                                         f"(< {s.min_speeds}): {why}")
    lam = np.array([[rows[i].eigenvalues[j]] * 2 for i, j in good.items()])
    sd = np.array([[_nz(rows[i].decay_rate_std, j)] * 2 for i, j in good.items()])
    fd = np.array([[_nz(rows[i].frequency_std_hz, j)] * 2 for i, j in good.items()])
    try:
        p = predict_flutter(U, lam, sd, fd, rho, method=name, n_draws=s.n_draws, seed=s.seed)
    except (DataError, ParameterError, np.linalg.LinAlgError) as exc:
        return MethodResult(name, reason=f"fit failed: {exc}", speeds_mps=tuple(U))
    lo, hi = _widen(p.flutter_speed_mps, p.low_mps, p.high_mps, float(U.max()), s.extrapolation_rel_std,
                    s.extrapolation_band_factor)
    return MethodResult(name, p.flutter_speed_mps, lo, hi, True, "",
                        tuple(U.tolist()), {"failed_fraction": p.failed_fraction,
                                            "birge_ratio": p.birge_ratio})


def _widen(U_f: float, lo: float, hi: float, U_max: float, rel: float, factor: float = 1.0
           ) -> tuple[float, float]:
    """Band (lo, hi) m/s widened in quadrature by rel x (hi - U_max), the extrapolation's
    reach to the band's top: not to the estimate, which is near U_max exactly when noise
    made the damping trend look steep (then the allowance vanished and the method was
    used with too narrow a band: tuning seeds 24, 27, 39, 9-15 % low). The Monte Carlo
    half-widths are first multiplied by ``factor`` (-, a calibration)."""
    if not (math.isfinite(U_f) and math.isfinite(lo) and math.isfinite(hi)):
        return lo, hi
    lo, hi = U_f - factor * (U_f - lo), U_f + factor * (hi - U_f)
    extra = Z95 * rel * max(hi - U_max, 0.0)
    return U_f - math.hypot(U_f - lo, extra), U_f + math.hypot(hi - U_f, extra)


def _second_track(rows, good: dict[int, int], others, s: FusionSettings) -> tuple[dict[int, int], str]:
    """The other mode at the speeds of ``good``, passing the checks, or a reason."""
    for tr in others:
        common = [i for i in good if i in tr]
        if len(common) >= s.min_speeds and len(common) == len(good):
            bad = [_point_ok(rows[i], tr[i], s) for i in common]
            bad = [b for b in bad if b]
            if bad:
                return {}, f"second mode fails the checks: {bad[0]}"
            return {i: tr[i] for i in common}, ""
    return {}, ("second mode not identified consistently at every speed (frequency jumps > "
                f"{s.max_frequency_jump:.0%} or missing)")


def _zimmerman_weissenburger(rows, good, others, rho: float, s: FusionSettings) -> MethodResult:
    name = "zimmerman-weissenburger"
    if len(good) < s.min_speeds:
        return MethodResult(name, reason="flutter mode did not pass the checks at enough speeds")
    second, why = _second_track(rows, good, others, s)
    if not second:
        return MethodResult(name, reason=why)
    idx = sorted(good)
    U = np.array([rows[i].speed_mps for i in idx])
    lam = np.array([[rows[i].eigenvalues[good[i]], rows[i].eigenvalues[second[i]]] for i in idx])
    sd = np.array([[_nz(rows[i].decay_rate_std, good[i]), _nz(rows[i].decay_rate_std, second[i])] for i in idx])
    fd = np.array([[_nz(rows[i].frequency_std_hz, good[i]), _nz(rows[i].frequency_std_hz, second[i])]
                   for i in idx])
    try:
        p = predict_flutter(U, lam, sd, fd, rho, method=name, n_draws=s.n_draws, seed=s.seed)
    except (DataError, ParameterError, np.linalg.LinAlgError) as exc:
        return MethodResult(name, reason=f"fit failed: {exc}", speeds_mps=tuple(U))
    lo, hi = _widen(p.flutter_speed_mps, p.low_mps, p.high_mps, float(U.max()), s.extrapolation_rel_std,
                    s.extrapolation_band_factor)
    return MethodResult(name, p.flutter_speed_mps, lo, hi, True, "", tuple(U.tolist()),
                        {"failed_fraction": p.failed_fraction, "birge_ratio": p.birge_ratio})


def model_based_method(rows: Sequence[SpeedModes], params: Any, settings: FusionSettings | None = None
                       ) -> MethodResult:
    """The model-based margin of ``rows`` alone (tracking and checks as in the fusion),
    before the constraint; for callers that cache it."""
    s = settings or FusionSettings()
    rows = sorted([r for r in rows if math.isfinite(r.speed_mps) and r.eigenvalues.size],
                  key=lambda r: r.speed_mps)
    if not rows:
        return MethodResult("model-based", reason="no identified modes")
    tracks = _tracks(rows, s.max_frequency_jump)
    tracks.sort(key=lambda tr: _track_key(rows, tr), reverse=True)
    good = {i: j for i, j in sorted(tracks[0].items()) if not _point_ok(rows[i], j, s)}
    return _model_based(rows, good, tracks[1:], params, s)


def _model_based(rows, good, others, params, s: FusionSettings) -> MethodResult:
    from aeroelastic_twin.estimation.model_margin import model_margin

    name = "model-based"
    obs, shapes = [], []
    second, _ = _second_track(rows, good, others, s) if len(good) >= s.min_speeds else ({}, "")
    for i, j in good.items():
        r = rows[i]
        ks = [j] + ([second[i]] if i in second else [])
        # each pole at the speed it was read at (a sweep window's pluck comes early: below the mean)
        absolute = np.zeros(len(ks)) if r.decay_rate_std_abs is None else np.nan_to_num(
            _arr(np.asarray(r.decay_rate_std_abs, float), ks))
        obs.append((r.speed_mps, r.eigenvalues[ks], _arr(r.decay_rate_std, ks),
                    2 * np.pi * _arr(r.frequency_std_hz, ks), *r.pole_speeds(ks), absolute))
        g = r.shape_readings[j] if s.model_shapes and len(r.shape_readings) > j else None
        if g is not None:  # the tracked mode's shape read at that dwell, at that pole's speed
            shapes.append((float(r.pole_speeds([j])[0][0]), complex(r.eigenvalues[j]), g))
    if not obs:
        return MethodResult(name, reason="no well-identified mode to update the model from")
    try:
        mm = model_margin(params, obs, decay_floor_per_s=s.model_decay_floor_per_s,
                          decay_floor_rel=s.model_decay_floor_rel, reweight_passes=s.model_reweight_passes,
                          shapes=shapes, shape_floors=s.model_shape_floors,
                          shape_correction_rel=s.model_shape_correction_rel,
                          shape_timing_std_s=s.model_shape_timing_std_s)
    except (DataError, ParameterError, SolverError) as exc:
        return MethodResult(name, reason=f"model update failed: {exc}")
    reason = mm.check_failure()
    return MethodResult(name, mm.flutter_speed_mps, mm.low_mps, mm.high_mps, not reason, reason,
                        tuple(float(o[0]) for o in obs), {"model_update": mm.to_dict()})


def _nz(a: np.ndarray, j: int) -> float:
    v = float(a[j]) if a.size > j else NAN
    return v if math.isfinite(v) else 0.0


def _arr(a: np.ndarray, ks: list[int]) -> np.ndarray:
    return np.array([a[k] if a.size > k else np.nan for k in ks], dtype=float)


def _constrain(m: MethodResult, U_s: float, max_band_rel: float = math.inf) -> MethodResult:
    """Apply the bounded-band rule, the band-width limit (``max_band_rel`` of the
    estimate, -) and the stable-speed constraint to one method."""
    from dataclasses import replace

    if not m.used:
        return m
    if not math.isfinite(m.flutter_speed_mps):
        return replace(m, used=False, reason="no flutter speed ahead of the data (fit has no root)")
    if not (math.isfinite(m.low_mps) and math.isfinite(m.high_mps)):
        return replace(m, used=False, reason="95 % band unbounded (too many Monte Carlo draws "
                                              "predict no flutter)")
    width = (m.high_mps - m.low_mps) / m.flutter_speed_mps
    if width > max_band_rel:
        return replace(m, used=False, reason=f"95 % band {width:.0%} of the estimate wide "
                                              f"(> {max_band_rel:.0%}): the data constrain U_f weakly")
    if math.isfinite(U_s) and m.flutter_speed_mps <= U_s:
        return replace(m, used=False, reason=f"estimate {m.flutter_speed_mps:.2f} m/s is not above "
                                              f"the highest speed flown stable, {U_s:.2f} m/s")
    if math.isfinite(U_s) and m.low_mps < U_s:
        # the fusion weighs by the band before truncation: cutting it must not shrink sigma
        m = replace(m, low_mps=U_s, extra={**m.extra, "untruncated_low_mps": m.low_mps})
    return replace(m, reason=m.reason or "passed the checks")


def _sigma(m: MethodResult) -> float:
    """1-sigma (m/s) of a method from its 95 % band before the stable-speed truncation."""
    low = m.extra.get("untruncated_low_mps", m.low_mps)
    return max((m.high_mps - low) / (2 * Z95), 1e-3 * m.flutter_speed_mps)


def _fuse(methods: list[MethodResult], U_s: float, notes: list[str],
          track_info: tuple, band_calibration: float = 1.0,
          narrow_half_width: float = 0.05) -> FusedPrediction:
    used = [m for m in methods if m.used]
    warnings = list(dict.fromkeys(notes))
    if not used:
        why = "no method passed its checks: " + "; ".join(f"{m.method}: {m.reason}" for m in methods)
        return FusedPrediction(NAN, NAN, NAN, tuple(methods), U_s, why, tuple(warnings), track_info)
    x = np.array([m.flutter_speed_mps for m in used])
    sig = np.array([_sigma(m) for m in used])
    w = 1.0 / sig**2
    mean = float(np.sum(w * x) / np.sum(w))
    sd = float(np.sqrt(1.0 / np.sum(w)))
    if x.size > 1:
        birge = math.sqrt(float(np.sum(w * (x - mean) ** 2)) / (x.size - 1))
        if birge > 1:
            sd *= birge
        if birge > 3:
            warnings.append("methods disagree beyond their bands: " + ", ".join(
                f"{m.method} {m.flutter_speed_mps:.2f} m/s" for m in used))
    sd *= band_calibration
    lo, hi = mean - Z95 * sd, mean + Z95 * sd
    if math.isfinite(U_s):
        lo = max(lo, U_s)
    half = (hi - mean) / mean
    narrow = half <= narrow_half_width
    if not narrow:
        warnings.append(f"wide band: the 95 % band reaches {100 * half:.1f} % above the estimate "
                        f"(> {100 * narrow_half_width:.0f} %): the data constrain U_f weakly")
    return FusedPrediction(mean, lo, hi, tuple(methods), U_s, "", tuple(warnings), track_info, narrow)
