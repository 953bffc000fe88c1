"""Offline analysis of a recorded session (pure numpy/scipy; plotting is separate).

For each constant-speed segment of a ``SessionData`` (``SessionData.segments`` of the
airspeed's 1 s running median, adjacent segments at the same speed joined:
``smoothed_airspeed``, ``merge_split_dwells``):

1. the first ``settle_s`` seconds are skipped (the transient after a speed change);
2. pitch and plunge are characterised as oscillations (``lco.characterize``: half
   peak-to-peak amplitude, RMS, mean, frequency, growth);
3. a segment is an LCO when a signal's amplitude exceeds its threshold and it is not
   decaying; otherwise its modes are identified output-only by SSI-cov
   (``modal_id.identify_modes``) on [h, alpha] bin-averaged to ``id_rate_hz``;
4. as the speed rises (up-sweep segments without LCO, in time order) the flutter speed is
   predicted from the identified modes (``fusion.fuse_flutter_predictions``, the live
   estimator's code path), once per new speed;
5. the LCO onset speed is the first up-sweep segment speed showing an LCO; up and down
   sweeps are kept apart (the down sweep may keep an LCO below onset: hysteresis).

The result is a ``SessionAnalysis`` (``to_dict`` gives the JSON of ``analyse``).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from aeroelastic_twin.errors import DataError, ParameterError, SolverError
from aeroelastic_twin.session.data import Segment, SessionData, Signal


@dataclass(frozen=True)
class AnalysisSettings:
    """Settings of the session analysis (SI units).

    Attributes
    ----------
    settle_s : time skipped at the start of each segment before LCO characterisation (s).
    id_settle_s : time skipped before modal identification (s); short, because the free
        response after a speed step or pluck is what identification uses.
    min_segment_s : shortest segment analysed (s), after the split (before settle).
    speed_tolerance_mps, speed_relative_tolerance : airspeed band of one segment (m/s, -).
    id_rate_hz : rate the signals are bin-averaged to before identification (Hz).
    lco_rate_hz : faster signals are bin-averaged to this rate before LCO characterisation
        (Hz; 250 Hz keeps the 5th harmonic of a 3 Hz LCO within 0.5 %, and is 4-20x faster).
    block_rows : SSI-cov Toeplitz block rows. id_segments : jackknife segments.
    lco_pitch_threshold_rad, lco_plunge_threshold_m : amplitude above which a sustained
        oscillation is an LCO (rad, m).
    lco_max_amplitude_cv : largest spread (std/mean) of the cycle amplitudes of an LCO (-);
        turbulence-driven random response (Rayleigh envelope, ~0.5) and decays exceed it.
    prediction_method : kept for compatibility; the headline is the fusion of all methods
        (estimation.fusion), whatever this says.
    rho : air density for dynamic pressure (kg/m^3); from the config when given.
    lco_min_damping : a candidate LCO whose least-damped identified mode has a damping
        ratio above this (and above 1.5 std) is the random response of a stable mode (-).
    lco_max_decay_per_s : a candidate LCO whose pitch RMS falls faster than this (1/s) from
        the first to the second half of the analysed window is a decaying response (the
        live estimator's ``lco_max_growth_rate_per_s``, same value: one rule live and offline).
    free_decay : also fit the free decay after a pluck/hammer hit at a segment's start
        (modal_id.identify_free_decay) and combine it with the SSI modes.
    decay_rate_hz : rate of the decay fit (Hz). decay_min_ratio : a hit is present when the
        plunge in the first 2 s exceeds this multiple of the tail's amplitude (sqrt 2 RMS).
    decay_max_s : longest decay fitted (s).
    """

    settle_s: float = 5.0
    id_settle_s: float = 0.5
    min_segment_s: float = 6.0
    speed_tolerance_mps: float = 0.05
    speed_relative_tolerance: float = 0.002
    id_rate_hz: float = 100.0
    lco_rate_hz: float = 250.0
    block_rows: int = 30
    id_segments: int = 8
    lco_pitch_threshold_rad: float = 0.005
    lco_max_amplitude_cv: float = 0.2
    lco_plunge_threshold_m: float = 0.002
    prediction_method: str = "zimmerman-weissenburger"
    rho: float = 1.225
    lco_min_damping: float = 0.002
    lco_max_decay_per_s: float = 0.01
    free_decay: bool = True
    decay_rate_hz: float = 200.0
    decay_min_ratio: float = 4.0
    decay_max_s: float = 30.0

    def __post_init__(self) -> None:
        units = {"settle_s": "s", "id_settle_s": "s", "min_segment_s": "s", "speed_tolerance_mps": "m/s",
                 "speed_relative_tolerance": "-", "lco_pitch_threshold_rad": "rad",
                 "lco_plunge_threshold_m": "m", "lco_max_amplitude_cv": "-"}
        for key, unit in units.items():
            v = getattr(self, key)
            if not isinstance(v, (int, float)) or not math.isfinite(v) or v < 0:
                raise ParameterError(f"analysis.{key} = {v!r} {unit}: must be a finite number >= 0")
        for key, unit in {"id_rate_hz": "Hz", "lco_rate_hz": "Hz", "rho": "kg/m^3"}.items():
            v = getattr(self, key)
            if not isinstance(v, (int, float)) or not math.isfinite(v) or v <= 0:
                raise ParameterError(f"analysis.{key} = {v!r} {unit}: must be positive")
        if self.prediction_method not in ("zimmerman-weissenburger", "damping-extrapolation"):
            raise ParameterError(f"analysis.prediction_method = {self.prediction_method!r}: use "
                                 "'zimmerman-weissenburger' or 'damping-extrapolation'")
        if not isinstance(self.block_rows, int) or self.block_rows < 2:
            raise ParameterError(f"analysis.block_rows = {self.block_rows!r}: an integer >= 2")


@dataclass(frozen=True)
class SegmentResult:
    """Analysis of one constant-speed segment.

    Attributes
    ----------
    segment : the Segment (speed m/s, start/end s, direction).
    window_s : (start, end) of the LCO window (s). id_window_s : that of identification (s).
    lco : signal name ('alpha', 'h') -> lco.LcoCharacter dict (amplitude in rad or m).
    is_lco : True when a sustained oscillation above threshold is present.
    modes : modal_id.ModalEstimate or None (LCO segments, too short, or failed).
    note : why modes are missing, if they are.
    """

    segment: Segment
    window_s: tuple[float, float]
    id_window_s: tuple[float, float]
    lco: dict[str, dict[str, Any]]
    is_lco: bool
    modes: Any = None
    note: str = ""

    def to_dict(self) -> dict[str, Any]:
        s = self.segment
        return {
            "index": s.index, "speed_mps": s.speed_mps, "start_s": s.start_s, "end_s": s.end_s,
            "direction": s.direction, "window_s": list(self.window_s),
            "id_window_s": list(self.id_window_s), "is_lco": self.is_lco,
            "modes": self.modes.to_dict() if self.modes is not None else None,
            "lco": self.lco, "note": self.note,
        }


@dataclass(frozen=True)
class SessionAnalysis:
    """Everything ``analyse`` reports about a session (see ``to_dict`` for the JSON)."""

    segments: list[SegmentResult]
    predictions: list[dict[str, Any]]
    predicted_flutter_speed_mps: float
    lco_onset_speed_mps: float
    lco_onset_bracket_mps: tuple[float, float]
    lco_lowest_down_speed_mps: float
    settings: AnalysisSettings
    source: str = ""
    model: dict[str, Any] = field(default_factory=dict)
    notes: tuple[str, ...] = ()
    fused: Any = None  # fusion.FusedPrediction of all up-sweep speeds below onset
    data_quality: dict[str, Any] = field(default_factory=dict)  # topic -> quality.session_quality
    forecast: Any = None  # bifurcation_forecast.BifurcationForecast

    def to_dict(self) -> dict[str, Any]:
        f = self.fused.to_dict() if self.fused is not None else {}
        return {
            "source": self.source,
            "segments": [s.to_dict() for s in self.segments],
            "predicted_flutter_speed_mps": self.predicted_flutter_speed_mps,
            "predicted_flutter_speed_low_mps": f.get("flutter_speed_low_mps"),
            "predicted_flutter_speed_high_mps": f.get("flutter_speed_high_mps"),
            "flutter_prediction": f,
            "bifurcation_forecast": self.forecast.to_dict() if self.forecast is not None else None,
            "flutter_predictions": self.predictions,
            "lco_onset_speed_mps": self.lco_onset_speed_mps,
            "lco_onset_bracket_mps": list(self.lco_onset_bracket_mps),
            "lco_lowest_down_sweep_speed_mps": self.lco_lowest_down_speed_mps,
            "bifurcation": bifurcation_table(self),
            "model": self.model,
            "settings": {k: getattr(self.settings, k) for k in self.settings.__dataclass_fields__},
            "notes": list(self.notes),
            "data_quality": self.data_quality,
        }


def bifurcation_table(result: SessionAnalysis) -> list[dict[str, Any]]:
    """Measured bifurcation diagram: one row per segment (speed, sweep, amplitudes...)."""
    rows = []
    for r in result.segments:
        row: dict[str, Any] = {"speed_mps": r.segment.speed_mps, "direction": r.segment.direction,
                               "is_lco": r.is_lco}
        for sig, unit in (("alpha", "rad"), ("h", "m")):
            c = r.lco.get(sig)
            for key in ("amplitude", "rms", "mean", "frequency_hz"):
                suffix = "" if key == "frequency_hz" else f"_{unit}"
                row[f"{sig}_{key}{suffix}"] = c[key] if c else math.nan
        rows.append(row)
    return rows


def _window(session: SessionData, seg: Segment, settle: float) -> tuple[float, float]:
    t0 = seg.start_s + min(settle, 0.5 * seg.duration_s)
    return t0, seg.end_s


def identification_input(session: SessionData, t0: float, t1: float, rate_hz: float
                         ) -> tuple[np.ndarray, list[str]]:
    """The [h, alpha] record (columns present) bin-averaged to ``rate_hz`` over [t0, t1).

    This is exactly what ``analyse_session`` identifies, and what the live estimator
    identifies (``dwell_id.dwell_input``, the leading run of finite rows: a channel ending
    a few ms before the other leaves only its last bins empty); exposed so that
    identification can be reproduced from raw arrays.
    """
    from aeroelastic_twin.estimation.dwell_id import dwell_input

    names = [name for sig, name in ((session.plunge, "h"), (session.pitch, "alpha"))
             if len(sig) and len(sig.window(t0, t1)) >= 2]
    if not names:
        return np.zeros((0, 0)), names
    y = dwell_input(session.plunge.t, session.plunge["h"], session.pitch.t, session.pitch["alpha"],
                    t0, t1, rate_hz)
    return y, names


def analyse_segment(session: SessionData, seg: Segment, settings: AnalysisSettings,
                    reference: np.ndarray | None = None) -> SegmentResult:
    """Characterise and identify one segment (see the module docstring)."""
    from aeroelastic_twin.estimation.dwell_id import identify_ssi, with_free_decay
    from aeroelastic_twin.nonlinear.lco import characterize
    from aeroelastic_twin.session.quality import valid_window

    t0, t1 = valid_window(session, *_window(session, seg, settings.settle_s))  # skip long gaps
    lco: dict[str, dict[str, Any]] = {}
    is_lco = False
    thresholds = {"alpha": settings.lco_pitch_threshold_rad, "h": settings.lco_plunge_threshold_m}
    for sig, key in ((session.pitch, "alpha"), (session.plunge, "h")):
        if not len(sig):
            continue
        w = sig.window(t0, t1)
        if len(w) < 16:
            continue
        tw, xw = _decimated(w.t, w[key], settings.lco_rate_hz)
        try:
            c = characterize(tw, xw)
        except DataError as exc:
            lco[key] = {"state": "none", "note": str(exc)}
            continue
        d = c.to_dict()
        # spread of the cycle amplitudes over the analysed (settled) cycles only
        amps = c.cycle_amplitudes[c.cycle_times >= c.settle_time]
        d["cycle_amplitude_cv"] = (float(np.std(amps) / np.mean(amps))
                                   if amps.size >= 2 and np.mean(amps) > 0 else math.nan)  # 2: short records
        lco[key] = d
        sustained = d["cycle_amplitude_cv"] <= settings.lco_max_amplitude_cv
        if c.state in ("steady", "growing") and sustained and c.amplitude >= thresholds[key]:
            is_lco = True
    modes, note = None, ""
    id_window = valid_window(session, *_window(session, seg, settings.id_settle_s))
    # identified in LCO candidates too: a clearly damped mode rules the LCO out
    dset = dwell_settings(settings)
    y, _names = identification_input(session, *id_window, settings.id_rate_hz)
    modes, note = identify_ssi(y, dset, reference)
    decay = _rms_trend_per_s(session, t0, t1)
    if is_lco and decay < -settings.lco_max_decay_per_s:
        # A pluck's ring-down near flutter can settle into a steady-looking, turbulence-driven
        # response within the dwell (the README session at 0.963 U_f: 0.015 -> 0.007 rad),
        # which the amplitude tests alone take for a limit cycle; a limit cycle does not decay.
        is_lco = False
        note = f"decaying response (pitch RMS {decay:+.3f} 1/s over the window), not an LCO"
    if is_lco and modes is not None and _clearly_damped(modes, settings.lco_min_damping):
        # A lightly damped stable mode driven by turbulence has a slowly varying
        # envelope that can pass the amplitude-spread test over a short window; its
        # identified damping is what tells it from a limit cycle (damping ~ 0).
        is_lco = False
        note = "random response of a stable mode (identified damping > 0), not an LCO"
    if is_lco:
        modes, note = None, "LCO: modes not identified"
    if modes is not None and settings.free_decay:
        y_decay, names = identification_input(session, seg.start_s, seg.end_s, settings.decay_rate_hz)
        if "h" in names:
            modes, why = with_free_decay(y_decay, dset, modes, reference)
            note = "; ".join(x for x in (note, why) if x)
    return SegmentResult(seg, (t0, t1), id_window, lco, is_lco, modes, note)


def dwell_settings(settings: AnalysisSettings):
    """The estimation.dwell_id settings of these analysis settings (shared with the
    live estimator)."""
    from aeroelastic_twin.estimation.dwell_id import DwellIdSettings

    return DwellIdSettings(rate_hz=settings.id_rate_hz, settle_s=settings.id_settle_s,
                           block_rows=settings.block_rows, n_segments=settings.id_segments,
                           free_decay=settings.free_decay, decay_rate_hz=settings.decay_rate_hz,
                           decay_min_ratio=settings.decay_min_ratio, decay_max_s=settings.decay_max_s)


def _rms_trend_per_s(session: SessionData, t0: float, t1: float) -> float:
    """Growth rate (1/s) of the pitch RMS over [t0, t1) (nonlinear.lco.rms_growth_rate, the
    live estimator's measure); NaN without pitch data."""
    from aeroelastic_twin.nonlinear.lco import rms_growth_rate

    if not len(session.pitch):
        return math.nan
    w = session.pitch.window(t0, t1)
    return rms_growth_rate(w.t, w["alpha"]) if len(w) else math.nan


def _clearly_damped(modes: Any, min_damping: float) -> bool:
    from aeroelastic_twin.estimation.dwell_id import clearly_damped

    return clearly_damped(modes, min_damping)


def _decimated(t: np.ndarray, x: np.ndarray, rate_hz: float) -> tuple[np.ndarray, np.ndarray]:
    """(t, x) bin-averaged to ``rate_hz`` (stamps at bin centres) if they are much faster."""
    from aeroelastic_twin.estimation.modal_id import resample_uniform

    native = (t.size - 1) / (t[-1] - t[0]) if t.size > 1 and t[-1] > t[0] else 0.0
    if native < 1.5 * rate_hz:
        return t, x
    n = int(np.floor((t[-1] - t[0]) * rate_hz))
    y = resample_uniform(t, x, float(t[0]), rate_hz, n)
    tc = t[0] + (np.arange(n) + 0.5) / rate_hz
    ok = np.isfinite(y)
    return tc[ok], y[ok]


def _model_reference(model: Any, speed: float) -> np.ndarray | None:
    """The model's two oscillatory eigenvalues (Im > 0) at ``speed``, lower frequency first."""
    from aeroelastic_twin.physics.flutter import eigenvalues

    lam = np.asarray(eigenvalues(model, speed))
    osc = lam[lam.imag > 1e-6]
    if osc.size < 2:
        return None
    return osc[np.argsort(osc.imag)][:2]


def analyse_session(session: SessionData, settings: AnalysisSettings | None = None, *,
                    params: Any = None, show_progress: bool | None = None,
                    quality_rules: Any = None) -> SessionAnalysis:
    """Analyse a whole session (see the module docstring).

    Parameters
    ----------
    session : the recorded signals (pitch required; plunge and airspeed used when present).
    settings : AnalysisSettings (defaults if None); ``rho`` is taken from ``params`` if given.
    params : RigParameters of a model: its eigenvalues guide mode selection and its flutter
        speed, root locus and LCO branch are reported next to the measurement.
    quality_rules : session.quality.QualityRules masking invalid samples (defaults if None).
    """
    from aeroelastic_twin.progress import progress
    from aeroelastic_twin.session.quality import session_quality, short_record_check

    settings = settings or AnalysisSettings()
    if params is not None:
        settings = replace(settings, rho=float(params.rho))
    session.require("pitch", "airspeed")
    masked, data_quality, quality_notes = session_quality(session, quality_rules)
    clean = masked.cleaned()
    steady = smoothed_airspeed(clean)
    segs = merge_split_dwells(steady.segments(tolerance_mps=settings.speed_tolerance_mps,
                                              relative_tolerance=settings.speed_relative_tolerance,
                                              min_duration_s=settings.min_segment_s), settings)
    seg_settings = settings
    if not segs:  # a short record: analysed whole (no settling) if it holds >= 3 cycles
        segs = steady.segments(tolerance_mps=settings.speed_tolerance_mps,
                               relative_tolerance=settings.speed_relative_tolerance, min_duration_s=0.5)
        seg_settings = replace(settings, settle_s=0.0, id_settle_s=0.0)
        if not segs:
            raise DataError(f"session {session.source or '(arrays)'}: no constant-speed segment of at "
                            f"least {settings.min_segment_s} s (nor of 0.5 s for a short record)")
    model = None
    if params is not None:
        from aeroelastic_twin.physics.model import AeroelasticModel

        model = AeroelasticModel(params)
    results = []
    for seg in progress(segs, "analysing segments", total=len(segs), enabled=show_progress):
        ref = _model_reference(model, seg.speed_mps) if model is not None else None
        results.append(analyse_segment(clean, seg, seg_settings, reference=ref))
    if seg_settings is not settings:
        quality_notes = quality_notes + short_record_check(results, session.source, settings.min_segment_s)
    predictions, notes, fused = _predictions(results, settings, params)
    forecast = _forecast(results, fused)
    onset, bracket, lowest_down = _onset(results)
    model_info = model_summary(params, results) if params is not None else {}
    return SessionAnalysis(results, predictions, fused.flutter_speed_mps, onset, bracket, lowest_down,
                           settings, session.source, model_info,
                           tuple(notes) + tuple(session.notes) + tuple(f"data quality: {w}" for w in quality_notes),
                           fused, data_quality, forecast)


def smoothed_airspeed(session: SessionData, window_s: float = 1.0) -> SessionData:
    """The session with its airspeed replaced by a running median over ``window_s`` (s),
    for splitting into segments only.

    The segmenter compares each airspeed sample with its run's first one, so a pitot's
    noise alone splits a dwell: 0.012 m/s rms at 10 m/s (0.12 %) cut a 60 s dwell into
    four parts and dropped 7 s of it (test_estimation_independent). The median over 1 s
    (about what the live estimator's speed is, ``EstimatorConfig.speed_window_s``) cuts
    that noise about five-fold and keeps steps and ramps.
    """
    from scipy.ndimage import median_filter

    a = session.airspeed
    if len(a) < 3:
        return session
    dt = float(np.median(np.diff(a.t))) if len(a) > 1 else 0.0
    k = int(round(window_s / dt)) if dt > 0 else 1
    k += 1 - k % 2  # odd: a centred window
    if k < 3:
        return session
    u = median_filter(a["U"], size=k, mode="nearest")
    return replace(session, airspeed=Signal(a.topic, a.t, {**a.values, "U": u}))


def merge_split_dwells(segs: list[Segment], settings: AnalysisSettings, max_gap_s: float = 1.0
                       ) -> list[Segment]:
    """Adjacent segments (at most ``max_gap_s`` apart, s) whose speeds differ by less than
    the segment tolerance (m/s), as one segment; directions and indices renumbered.

    ``SessionData.segments`` anchors a run at its first airspeed sample; a dwell reached
    by a ramp starts its run on the ramp's tail, and airspeed noise later moves a sample
    past that anchor's tolerance: the dwell splits in two (bench_independent seed 107: a
    68 s dwell at 19.06 m/s split at 26 s, the LCO amplitude read on the first part).
    """
    merged: list[Segment] = []
    for seg in segs:
        last = merged[-1] if merged else None
        tol = settings.speed_tolerance_mps + settings.speed_relative_tolerance * seg.speed_mps
        if last is not None and seg.start_s - last.end_s <= max_gap_s and abs(seg.speed_mps - last.speed_mps) <= tol:
            w0, w1 = last.duration_s, seg.duration_s
            speed = (w0 * last.speed_mps + w1 * seg.speed_mps) / (w0 + w1)
            merged[-1] = Segment(speed, last.start_s, seg.end_s, last.direction, last.index)
        else:
            merged.append(seg)
    out: list[Segment] = []
    for k, seg in enumerate(merged):
        direction = "up" if k == 0 or seg.speed_mps >= out[-1].speed_mps else "down"
        out.append(Segment(seg.speed_mps, seg.start_s, seg.end_s, direction, k))
    return out


def _forecast(results: list[SegmentResult], fused: Any) -> Any:
    """Bifurcation forecast from the up-sweep segments below onset and the highest stable
    speed: the estimator's rows (bifurcation_forecast.forecast_rows)."""
    from aeroelastic_twin.estimation.bifurcation_forecast import forecast_bifurcation, forecast_rows

    stable = fused.highest_stable_speed_mps if fused is not None else math.nan
    rows = forecast_rows([(r.segment.speed_mps, r.modes, r.is_lco) for r in results], stable)
    return forecast_bifurcation(rows, fused.flutter_speed_mps if fused is not None else math.nan)


def _predictions(results: list[SegmentResult], settings: AnalysisSettings, params: Any = None
                 ) -> tuple[list[dict[str, Any]], list[str], Any]:
    """Fused flutter predictions after each new up-sweep speed (subcritical segments only).

    Each is ``fusion.fuse_flutter_predictions`` of the modes identified so far, the code
    path the live estimator uses. Returns (history of dicts, notes, final FusedPrediction
    or None).
    """
    from aeroelastic_twin.estimation.fusion import FusionSettings, SpeedModes, fuse_flutter_predictions

    notes: list[str] = []
    usable = []
    for r in results:
        if r.segment.direction != "up":
            continue
        if r.is_lco:
            break  # past onset the linear modes are no longer what the margin describes
        m = r.modes
        if m is None or m.eigenvalues.size < 1 or not np.all(np.isfinite(m.eigenvalues)):
            continue
        usable.append(r)
    fs = FusionSettings(seed=0)
    out: list[dict[str, Any]] = []
    fused = None
    by_speed: dict[float, SpeedModes] = {}
    for k, r in enumerate(usable):
        by_speed[round(r.segment.speed_mps, 3)] = SpeedModes.from_estimate(r.segment.speed_mps, r.modes)
        if len(by_speed) < 2 and k < len(usable) - 1:
            continue
        fused = fuse_flutter_predictions(list(by_speed.values()), settings.rho, params=params, settings=fs)
        d = fused.to_dict()
        d["after_speed_mps"] = float(r.segment.speed_mps)
        d["n_speeds"] = len(by_speed)
        out.append(d)
    if fused is None:
        fused = fuse_flutter_predictions([], settings.rho, settings=fs)
    if fused.reason:
        notes.append(f"flutter prediction: {fused.reason}")
    return out, notes, fused


def _onset(results: list[SegmentResult]) -> tuple[float, tuple[float, float], float]:
    """LCO onset on the up sweep (speed, bracket) and lowest down-sweep speed with an LCO."""
    onset, below = math.nan, math.nan
    for r in results:
        if r.segment.direction != "up":
            continue
        if r.is_lco:
            onset = r.segment.speed_mps
            break
        below = r.segment.speed_mps if math.isnan(below) else max(below, r.segment.speed_mps)
    down = [r.segment.speed_mps for r in results if r.segment.direction == "down" and r.is_lco]
    return onset, (below, onset), (min(down) if down else math.nan)


def model_summary(params: Any, results: list[SegmentResult]) -> dict[str, Any]:
    """The model's flutter speed and frequency, and its modes at the segment speeds."""
    from aeroelastic_twin.errors import NoFlutterError
    from aeroelastic_twin.physics.flutter import flutter_speed
    from aeroelastic_twin.physics.model import AeroelasticModel

    model = AeroelasticModel(params)
    out: dict[str, Any] = {"name": getattr(params, "name", "")}
    speeds = [r.segment.speed_mps for r in results]
    try:
        fr = flutter_speed(model, 0.1, max(3.0 * max(speeds), 1.0))
        out["flutter_speed_mps"] = fr.flutter_speed_mps
        out["flutter_frequency_hz"] = fr.flutter_frequency_hz
    except (NoFlutterError, SolverError) as exc:
        out["flutter_speed_mps"] = math.nan
        out["note"] = str(exc)
    modes = []
    for U in speeds:
        ref = _model_reference(model, U)
        if ref is None:
            modes.append(None)
            continue
        modes.append({"speed_mps": U, "frequencies_hz": (np.abs(ref.imag) / (2 * np.pi)).tolist(),
                      "damping_ratios": (-ref.real / np.abs(ref)).tolist()})
    out["modes_at_segments"] = modes
    return out


CSV_COLUMNS = ("index", "direction", "speed_mps", "start_s", "end_s", "is_lco",
               "alpha_amplitude_rad", "alpha_rms_rad", "alpha_mean_rad", "alpha_frequency_hz",
               "h_amplitude_m", "h_rms_m", "h_mean_m", "h_frequency_hz",
               "mode1_frequency_hz", "mode1_damping", "mode2_frequency_hz", "mode2_damping")


def csv_rows(result: SessionAnalysis) -> list[list[Any]]:
    """Rows of the segment table (columns ``CSV_COLUMNS``)."""
    rows = []
    for r, b in zip(result.segments, bifurcation_table(result)):
        s = r.segment
        f = list(r.modes.frequencies_hz) if r.modes is not None else []
        z = list(r.modes.damping_ratios) if r.modes is not None else []
        f += [math.nan] * (2 - len(f))
        z += [math.nan] * (2 - len(z))
        rows.append([s.index, s.direction, s.speed_mps, s.start_s, s.end_s, int(r.is_lco),
                     b["alpha_amplitude_rad"], b["alpha_rms_rad"], b["alpha_mean_rad"],
                     b["alpha_frequency_hz"], b["h_amplitude_m"], b["h_rms_m"], b["h_mean_m"],
                     b["h_frequency_hz"], f[0], z[0], f[1], z[1]])
    return rows
