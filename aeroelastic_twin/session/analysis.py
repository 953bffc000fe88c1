"""Offline analysis of a recorded session (pure numpy/scipy; plotting is separate).

For each constant-speed segment of a ``SessionData`` (``dwell_segments``: the airspeed's
1 s running median split into runs, adjacent runs at the same speed joined), analysed by
``estimation.dwell_analysis.analyse_dwell`` (the live estimator's split and analysis of
its closed dwells, so that both give the same answer):

1. the first ``settle_s`` seconds are skipped (the transient after a speed change);
2. pitch and plunge are characterised as oscillations (``lco.characterize``: half
   peak-to-peak amplitude, RMS, mean, frequency, growth);
3. a segment is an LCO when the one LCO rule of ``analyse`` and the live estimator
   (``nonlinear.lco.lco_verdict``: amplitude above threshold, steady cycle amplitudes, an
   envelope that does not wander up and down, no decay, no clearly damped identified mode,
   self-excited if shorter than 30 s) says so; otherwise its modes, identified
   output-only by SSI-cov (``modal_id.identify_modes``) on [h, alpha] bin-averaged to
   ``id_rate_hz``, are used;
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
from aeroelastic_twin.estimation.dwell_analysis import DwellAnalysisSettings, model_reference
from aeroelastic_twin.session.data import Segment, SessionData


@dataclass(frozen=True)
class AnalysisSettings(DwellAnalysisSettings):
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
        These five set ``nonlinear.lco.LcoRule`` (``dwell_analysis.lco_rule``); its other
        thresholds (envelope wander, self-excitation) are the rule's defaults, as live.
    free_decay : also fit the free decay after a pluck/hammer hit at a segment's start
        (modal_id.identify_free_decay) and combine it with the SSI modes.
    decay_rate_hz : rate of the decay fit (Hz). decay_min_ratio : a hit is present when the
        plunge in the first 2 s exceeds this multiple of the tail's amplitude (sqrt 2 RMS).
    decay_max_s : longest decay fitted (s).
    sweep_window_s : a stretch between dwells at least this long (a slow sweep) is cut into
        windows of this length (s; 0: off). sweep_max_change : a window is analysed as a
        dwell at its mean speed if its speed changes by at most this fraction of it (-).
    mode_shapes : also read the flutter mode's shape alpha / h at each dwell and fit it in the
        model update (docs/estimation.md "The flutter mode's shape"); off: it needs pitch and
        plunge on one clock (a 1 ms skew moves its phase by one reading's std).
    """

    # the dwell fields and their defaults are DwellAnalysisSettings' (one copy, live and offline)
    prediction_method: str = "zimmerman-weissenburger"
    rho: float = 1.225

    def __post_init__(self) -> None:
        units = {"settle_s": "s", "id_settle_s": "s", "min_segment_s": "s", "speed_tolerance_mps": "m/s",
                 "speed_relative_tolerance": "-", "lco_pitch_threshold_rad": "rad",
                 "lco_plunge_threshold_m": "m", "lco_max_amplitude_cv": "-", "sweep_window_s": "s",
                 "sweep_max_change": "-"}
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
            "direction": s.direction, "sweep": s.sweep, "window_s": list(self.window_s),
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


def _record(session: SessionData):
    """The session's pitch and plunge as the dwell analysis's raw record."""
    from aeroelastic_twin.estimation.dwell_analysis import DwellRecord

    p, h = session.pitch, session.plunge
    return DwellRecord(p.t, p["alpha"] if len(p) else p.t, h.t, h["h"] if len(h) else h.t)


def identification_input(session: SessionData, t0: float, t1: float, rate_hz: float
                         ) -> tuple[np.ndarray, list[str]]:
    """The [h, alpha] record (columns present) bin-averaged to ``rate_hz`` over [t0, t1).

    This is exactly what ``analyse_session`` identifies, and what the live estimator
    identifies (``dwell_analysis.identification_input``: ``dwell_id.dwell_input``, the
    leading run of finite rows: a channel ending a few ms before the other leaves only its
    last bins empty); exposed so that identification can be reproduced from raw arrays.
    """
    from aeroelastic_twin.estimation.dwell_analysis import identification_input as dwell_identification_input

    return dwell_identification_input(_record(session), t0, t1, rate_hz)


def analyse_segment(session: SessionData, seg: Segment, settings: AnalysisSettings,
                    reference: np.ndarray | None = None) -> SegmentResult:
    """Characterise and identify one segment: ``estimation.dwell_analysis.analyse_dwell``,
    the live estimator's analysis of a closed dwell (see the module docstring)."""
    from aeroelastic_twin.estimation.dwell_analysis import DwellAnalysisSettings, analyse_dwell

    r = analyse_dwell(_record(session), seg, DwellAnalysisSettings.of(settings), reference)
    return SegmentResult(seg, r.window_s, r.id_window_s, r.lco, r.is_lco, r.modes, r.note)


def dwell_settings(settings: AnalysisSettings):
    """The estimation.dwell_id settings of these analysis settings (shared with the
    live estimator)."""
    from aeroelastic_twin.estimation.dwell_analysis import DwellAnalysisSettings

    return DwellAnalysisSettings.of(settings).id_settings()


def analyse_session(session: SessionData, settings: AnalysisSettings | None = None, *,
                    params: Any = None, show_progress: bool | None = None,
                    quality_rules: Any = None, rig_note: str = "") -> SessionAnalysis:
    """Analyse a whole session (see the module docstring).

    Parameters
    ----------
    session : the recorded signals (pitch required; plunge and airspeed used when present).
    settings : AnalysisSettings (defaults if None); ``rho`` is taken from ``params`` if given.
    params : RigParameters of a model: its eigenvalues guide mode selection and its flutter
        speed, root locus and LCO branch are reported next to the measurement.
    quality_rules : session.quality.QualityRules masking invalid samples (defaults if None).
    rig_note : where ``params`` came from, or why there are none (fusion's ``rig_note``).
    """
    from aeroelastic_twin.progress import progress
    from aeroelastic_twin.session.quality import lco_reconstruction_notes, session_quality, short_record_check

    settings = settings or AnalysisSettings()
    if params is not None:
        settings = replace(settings, rho=float(params.rho))
    session.require("pitch", "airspeed")
    reports: dict[str, Any] = {}
    masked, data_quality, quality_notes = session_quality(session, quality_rules, reports_out=reports)
    clean = masked.cleaned()
    segs = dwell_segments(clean, settings)
    seg_settings = settings
    if not segs:  # a short record: analysed whole (no settling) if it holds >= 3 cycles
        segs = dwell_segments(clean, replace(settings, min_segment_s=0.5))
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
        ref = model_reference(model, seg.speed_mps)
        results.append(analyse_segment(clean, seg, seg_settings, reference=ref))
    if seg_settings is not settings:
        quality_notes = quality_notes + short_record_check(results, session.source, settings.min_segment_s)
    quality_notes = quality_notes + lco_reconstruction_notes(results, session, reports)
    predictions, notes, fused = _predictions(results, settings, params, rig_note)
    forecast = _forecast(results, fused)
    onset, bracket, lowest_down = _onset(results)
    model_info = model_summary(params, results) if params is not None else {}
    return SessionAnalysis(results, predictions, fused.flutter_speed_mps, onset, bracket, lowest_down,
                           settings, session.source, model_info,
                           tuple(notes) + tuple(session.notes) + tuple(f"data quality: {w}" for w in quality_notes),
                           fused, data_quality, forecast)


def dwell_segments(session: SessionData, settings: AnalysisSettings) -> list[Segment]:
    """The session's constant-speed segments: ``estimation.dwell_analysis.split_dwells`` of
    its airspeed (the live estimator's split, fed the whole record at once).

    A 1 s running median of the airspeed is split (pitot noise of 0.012 m/s rms at 10 m/s
    alone cut a 60 s dwell into four parts and dropped 7 s of it:
    test_estimation_independent), and adjacent runs at the same speed are joined (a dwell
    reached by a ramp starts its run on the ramp's tail, and airspeed noise later moved a
    sample past that anchor's tolerance: bench_independent seed 107, a 68 s dwell at
    19.06 m/s split at 26 s, the LCO amplitude read on the first part).
    """
    from aeroelastic_twin.estimation.dwell_analysis import DwellAnalysisSettings, split_dwells

    session.require("airspeed")
    a = session.airspeed.cleaned()
    return split_dwells(a.t, a["U"], session.end_s, DwellAnalysisSettings.of(settings))


def _forecast(results: list[SegmentResult], fused: Any) -> Any:
    """Bifurcation forecast from the up-sweep segments below onset and the highest stable
    speed: the estimator's rows (bifurcation_forecast.forecast_rows)."""
    from aeroelastic_twin.estimation.bifurcation_forecast import forecast_bifurcation, forecast_rows

    stable = fused.highest_stable_speed_mps if fused is not None else math.nan
    rows = forecast_rows([(r.segment.speed_mps, r.modes, r.is_lco) for r in results], stable)
    if fused is None:
        return forecast_bifurcation(rows, math.nan)
    return forecast_bifurcation(rows, fused.flutter_speed_mps, flutter_speed_std_mps=fused.std_mps)


def _predictions(results: list[SegmentResult], settings: AnalysisSettings, params: Any = None,
                 rig_note: str = "") -> tuple[list[dict[str, Any]], list[str], Any]:
    """Fused flutter predictions after each new up-sweep speed (subcritical segments only).

    Each is ``fusion.fuse_flutter_predictions`` of the modes identified so far, the code
    path the live estimator uses. Returns (history of dicts, notes, final FusedPrediction
    or None).
    """
    from aeroelastic_twin.estimation.dwell_analysis import calm_speeds, usable_dwells
    from aeroelastic_twin.estimation.fusion import FusionSettings, SpeedModes, fuse_flutter_predictions

    notes: list[str] = []
    dwells = [(r.segment, r.is_lco, r.modes) for r in results]
    usable = usable_dwells(dwells)  # the live rows too
    fs = FusionSettings(seed=0, model_shapes=settings.mode_shapes)
    out: list[dict[str, Any]] = []
    fused = None
    by_speed: dict[float, SpeedModes] = {}
    for k, (seg, modes) in enumerate(usable):
        by_speed[round(seg.speed_mps, 3)] = SpeedModes.from_estimate(seg.speed_mps, modes)
        if len(by_speed) < 2 and k < len(usable) - 1:
            continue
        calm = calm_speeds([d for d in dwells if d[0].end_s <= seg.end_s])
        fused = fuse_flutter_predictions(list(by_speed.values()), settings.rho, params=params, settings=fs,
                                         calm_speeds_mps=calm, rig_note=rig_note)
        d = fused.to_dict()
        d["after_speed_mps"] = float(seg.speed_mps)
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
        ref = model_reference(model, U)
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
