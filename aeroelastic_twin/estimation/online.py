"""Online flutter-margin and LCO estimator: sensor samples in, an Estimate out.

Pure numpy/scipy (no ROS): the estimator node feeds it the sensor topics' samples with
their header stamps and publishes what :meth:`OnlineEstimator.update` returns.

What it does, each ``update_period_s`` of sample time:

- keeps the pitch, plunge, plunge-acceleration and airspeed samples of the current
  *dwell* (constant tunnel speed), at most ``window_s`` seconds; a speed change or a
  stamp going back in time (new session, replay) resets the windows;
- identifies the two aeroelastic modes from the window (modal_id: SSI-cov with a
  jackknife standard deviation) once the dwell is ``min_dwell_s`` long;
- splits the airspeed into dwells and analyses each dwell once it is final with
  estimation.dwell_analysis, the code path of ``analyse`` (same split, same samples, same
  LCO characterisation, SSI and free-decay fit, same rows), and predicts the flutter speed
  from them with estimation.fusion (checked methods, fused, above the highest stable
  speed); until a dwell is final, its live window's modes stand in for it;
  :meth:`OnlineEstimator.finish` closes the record, and its answer is ``analyse``'s;
- forecasts the Hopf's criticality from the pluck decays (bifurcation_forecast);
- gives the model-based flutter speed of the current model (updated from the identified
  modes by model_update when ``model_update`` is on), and the LCO amplitude the normal
  form predicts (lco_prediction), calibrated on the measured amplitude after onset;
- masks the pitch's and plunge's stuck runs and spikes with the rules of ``analyse``
  (LIVE_MASK_RULES; ``_Masker``: sample_faults.invalid_samples and fill_gaps, a delay of
  MASK_LOOKAHEAD samples, the spike limit on the record's scale so far), the long masked
  runs left as holes that the LCO fit bridges;
- flags LCO onset, sensor dropout, NaN, out-of-order and masked samples, speed changes and
  time jumps as events, and sets a level OK / WARN / ERROR from the flutter margin.

Flutter margin (dimensionless): the Zimmerman-Weissenburger margin expressed as the
fraction of dynamic pressure left, 1 - q / q_f, where q_f is the root of the fitted ZW
margin F(q) (or, before two dwells are identified, of the model). 1 at wind-off, 0 at
flutter, negative beyond.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from scipy.signal import hilbert  # imported here, not on first use: it takes ~1 s

from aeroelastic_twin.errors import DataError, NoFlutterError, ParameterError, SolverError
from aeroelastic_twin.estimation.dwell_analysis import (
    DwellAnalysisSettings,
    DwellRecord,
    DwellSpan,
    SpeedSegmenter,
    analyse_dwell,
    calm_speeds,
    flutter_rows,
    model_reference,
)
from aeroelastic_twin.estimation.flutter_prediction import zw_margin
from aeroelastic_twin.estimation.modal_id import ModalEstimate, ModalIdSettings, identify_modes, resample_uniform
from aeroelastic_twin.interface import ACCEL, ERROR, OK, PITCH, PLUNGE, SPEED, WARN
from aeroelastic_twin.nonlinear.lco import characterize, spectral_frequency
from aeroelastic_twin.physics.flutter import flutter_speed
from aeroelastic_twin.physics.model import AeroelasticModel
from aeroelastic_twin.physics.parameters import RigParameters

#: Rate (Hz) the recent pitch and plunge are resampled to for the LCO amplitude.
LCO_ANALYSIS_RATE_HZ = 200.0
#: Start (s) of a dwell left out of its LCO record (the speed step's and a pluck's fast transients).
LCO_RECORD_SKIP_S = 2.0

TOPICS = (PITCH, PLUNGE, ACCEL, SPEED)
NAN = float("nan")


@dataclass(frozen=True)
class EstimatorConfig:
    """Settings of the online estimator (SI units, sample time).

    Attributes
    ----------
    window_s : longest analysis window (s). update_period_s : time between estimates (s).
    min_dwell_s : shortest dwell (s) before modes are identified.
    warn_margin, error_margin : flutter-margin levels (dimensionless, 1 - q/q_f) below
        which the level is WARN / ERROR (error_margin < warn_margin).
    dropout_timeout_s : a topic silent this long (s) is reported as a dropout.
    speed_tolerance_mps : a speed sample further than this from the dwell's mean speed
        (m/s) starts a new dwell. time_jump_s : a stamp this far (s) behind the newest
        one is a time jump (reset); a smaller step back is an out-of-order sample.
    speed_window_s : the current speed is the median of the last speed_window_s (s).
    analysis_rate_hz : rate (Hz) the samples are averaged to before identification.
    block_rows, model_orders, n_segments : SSI-cov settings (modal_id.ModalIdSettings).
    use_acceleration : also use the accelerometer as an output channel.
    model_update : after each finished dwell, refit c_a and c_h of the model to the
        modes identified so far (model_update.update_model); the model-based flutter
        speed and the LCO prediction then use the updated model.
    flutter_predictor : kept for compatibility (validated, otherwise unused): the
        prediction is the fusion of every method that passes its checks
        (estimation.fusion, the code path of ``analyse``).
    lco_window_s : recent span (s) used to measure the oscillation amplitude.
    lco_min_pitch_amplitude_rad : smallest pitch amplitude (rad) counted as an LCO.
    lco_max_envelope_cv : an oscillation whose envelope varies less than this
        (std/mean) is periodic (an LCO); random response has about 0.52 (Rayleigh).
    lco_min_damping : ... and whose least-damped identified mode does not clearly decay
        (damping ratio above this and above 1.5 std: the random response of a stable
        mode, as in ``analyse``).
    final_identification : analyse each final dwell with estimation.dwell_analysis (the
        split and analysis of ``analyse``); the live window's SSI is used meanwhile. Off:
        a dwell keeps its live window's last modes.
    lco_max_growth_rate_per_s : ... and whose RMS decays slower than this from the
        previous lco_window_s to the last (1/s) is self-sustained; one decaying faster is
        a disturbance dying out (a pluck near U_f decays at about 0.02 1/s).
    lco_min_growth_rate_per_s : an oscillation whose RMS grows faster than this (1/s) from
        the previous lco_window_s to the last is self-excited (a stable mode's plucked
        response never grows: at 0.96 U_f it grew at most -0.001 1/s in 10 sessions, an
        LCO's start at 1.055 U_f at +0.018 1/s or more).
    lco_max_damping : ... or, one not growing that fast, is sustained only if the
        least-damped mode identified in the current dwell has a damping ratio at most this
        (-): a limit cycle identifies at about 0 (-0.0014 to +0.0002), the plucked flutter
        mode at 0.96 U_f at +0.0008 to +0.0026.
    lco_calibration_max_growth_per_s : the normal form is calibrated on the measured
        amplitude only once the LCO is steady: its RMS changes by less than this (1/s)
        from the previous lco_window_s to the last, and no input dropped out. A cycle
        still growing towards its limit (about 0.01 1/s for the first 20 s at 1.055 U_f)
        would calibrate it low, and that calibration would stay if onset then flickered.
    """

    window_s: float = 60.0
    update_period_s: float = 1.0
    min_dwell_s: float = 20.0
    warn_margin: float = 0.3
    error_margin: float = 0.1
    dropout_timeout_s: float = 0.5
    speed_tolerance_mps: float = 0.25
    time_jump_s: float = 1.0
    speed_window_s: float = 1.0
    analysis_rate_hz: float = 100.0
    block_rows: int = 40
    model_orders: tuple[int, ...] = (8, 10, 12, 14, 16, 18, 20)
    n_segments: int = 4
    use_acceleration: bool = False
    model_update: bool = False
    flutter_predictor: str = "auto"
    lco_window_s: float = 8.0
    lco_min_pitch_amplitude_rad: float = 0.01
    lco_max_envelope_cv: float = 0.2
    lco_max_growth_rate_per_s: float = 0.01
    lco_min_damping: float = 0.002
    final_identification: bool = True
    lco_calibration_max_growth_per_s: float = 0.005
    lco_min_growth_rate_per_s: float = 0.005
    lco_max_damping: float = 0.0004

    def __post_init__(self) -> None:
        positive = {"window_s": "s", "update_period_s": "s", "min_dwell_s": "s",
                    "dropout_timeout_s": "s", "speed_tolerance_mps": "m/s", "time_jump_s": "s",
                    "speed_window_s": "s", "analysis_rate_hz": "Hz", "lco_window_s": "s",
                    "lco_min_pitch_amplitude_rad": "rad", "lco_max_envelope_cv": "-",
                    "lco_max_growth_rate_per_s": "1/s", "lco_calibration_max_growth_per_s": "1/s",
                    "lco_min_growth_rate_per_s": "1/s"}
        for key, unit in positive.items():
            v = getattr(self, key)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v <= 0:
                raise ParameterError(f"estimator.{key} = {v!r} {unit}: must be a finite positive number.")
        for key in ("warn_margin", "error_margin"):
            v = getattr(self, key)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise ParameterError(f"estimator.{key} = {v!r} (dimensionless): must be a finite number.")
        if not self.error_margin < self.warn_margin:
            raise ParameterError(f"estimator.error_margin = {self.error_margin} must be below "
                                 f"warn_margin = {self.warn_margin} (dimensionless).")
        v = self.lco_max_damping
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or not 0 <= v < 1:
            raise ParameterError(f"estimator.lco_max_damping = {v!r} (damping ratio): must be in [0, 1).")
        if self.min_dwell_s > self.window_s:
            raise ParameterError(f"estimator.min_dwell_s = {self.min_dwell_s} s must not exceed "
                                 f"window_s = {self.window_s} s.")
        if self.lco_window_s > self.window_s:
            raise ParameterError(f"estimator.lco_window_s = {self.lco_window_s} s must not exceed "
                                 f"window_s = {self.window_s} s.")
        if self.flutter_predictor not in ("auto", "zimmerman-weissenburger", "damping-extrapolation"):
            raise ParameterError(f"estimator.flutter_predictor = {self.flutter_predictor!r}: use 'auto', "
                                 "'zimmerman-weissenburger' or 'damping-extrapolation'.")
        # the SSI settings are checked by ModalIdSettings itself
        self.modal_settings()

    def fusion_settings(self):
        """Settings of the shared fusion (estimation.fusion), seed 0 like ``analyse``."""
        from aeroelastic_twin.estimation.fusion import FusionSettings

        return FusionSettings(seed=0)

    def modal_settings(self) -> ModalIdSettings:
        return ModalIdSettings(block_rows=self.block_rows, orders=tuple(self.model_orders),
                               n_segments=self.n_segments)


@dataclass(frozen=True)
class Estimate:
    """One output of the estimator; unknown numbers are NaN.

    Attributes
    ----------
    stamp_s : sample time of the estimate (s). speed_mps : current tunnel speed (m/s).
    frequencies_hz (2,) : identified mode frequencies (Hz), plunge-like first.
    damping_ratios (2,), damping_std (2,) : identified damping ratios and their std (-).
    flutter_margin : 1 - q/q_f (dimensionless), see the module docstring.
    predicted_flutter_speed_mps, ..._low_mps, ..._high_mps : data-driven U_f and its 95 %
        band (m/s). model_flutter_speed_mps : the current model's linear U_f (m/s).
    lco_predicted_pitch_amplitude_rad, lco_predicted_plunge_amplitude_m : normal-form
        LCO amplitude at the current speed (rad, m); 0 below a supercritical U_f.
    lco_measured_pitch_amplitude_rad, lco_measured_plunge_amplitude_m : measured
        oscillation amplitude over the last lco_window_s (rad, m).
    lco_onset : a self-excited periodic oscillation is present (growing, or sustained with
        the identified flutter mode at about zero damping: OnlineEstimator._lco_onset).
    level : 'OK' | 'WARN' | 'ERROR'. message : one line for the operator.
    events : what happened since the previous estimate (see module docstring).
    values : key numbers for /diagnostics (floats, SI units, names carry the unit).
    """

    stamp_s: float
    speed_mps: float
    frequencies_hz: np.ndarray
    damping_ratios: np.ndarray
    damping_std: np.ndarray
    flutter_margin: float
    predicted_flutter_speed_mps: float
    predicted_flutter_speed_low_mps: float
    predicted_flutter_speed_high_mps: float
    model_flutter_speed_mps: float
    lco_predicted_pitch_amplitude_rad: float
    lco_predicted_plunge_amplitude_m: float
    lco_measured_pitch_amplitude_rad: float
    lco_measured_plunge_amplitude_m: float
    lco_onset: bool
    level: str
    message: str
    events: tuple[str, ...]
    values: dict[str, float] = field(default_factory=dict)
    #: the fusion (estimation.fusion, the code path of ``analyse`` too): every method as
    #: a dict (method, flutter_speed_mps, flutter_speed_low_mps, flutter_speed_high_mps,
    #: used, reason); the highest speed flown stable (m/s), which the prediction and its
    #: band lie above; the headline's reason when it is NaN.
    flutter_methods: tuple[dict, ...] = ()
    highest_stable_speed_mps: float = NAN
    prediction_reason: str = ""
    #: bifurcation forecast (estimation.bifurcation_forecast): 'supercritical',
    #: 'subcritical' or 'undetermined', its confidence (0-1), and the forecast LCO
    #: branch as dicts (speed_mps, pitch_amplitude_rad, plunge_amplitude_m).
    forecast_criticality: str = "undetermined"
    forecast_confidence: float = 0.0
    forecast_lco: tuple[dict, ...] = ()
    #: operator warnings (methods that disagree, failed sub-steps, ...).
    warnings: tuple[str, ...] = ()


@dataclass(frozen=True)
class DwellResult:
    """One closed dwell: speed (m/s), span (s), modes (None if not identified), whether a
    limit cycle was measured, 'up' or 'down' (dwell_analysis.DwellSpan), and a note."""

    speed_mps: float
    start_s: float
    end_s: float
    modes: ModalEstimate | None
    lco: bool = False
    direction: str = "up"
    note: str = ""


class _Channel:
    """Sample buffer of one topic: accepted samples in stamp order."""

    def __init__(self, topic: str):
        self.topic = topic
        self.t = np.empty(0)
        self.v = np.empty(0)
        self._chunks_t: list[np.ndarray] = []
        self._chunks_v: list[np.ndarray] = []
        self.last_stamp = -np.inf  # newest accepted stamp (s), kept across resets
        self.dropped_out = False

    def append(self, t: np.ndarray, v: np.ndarray) -> None:
        if t.size:
            self._chunks_t.append(t)
            self._chunks_v.append(v)
            self.last_stamp = max(self.last_stamp, float(t[-1]))  # a masked topic's: set on receipt
            self.dropped_out = False

    def consolidate(self, keep_from: float) -> None:
        if self._chunks_t:
            self.t = np.concatenate([self.t] + self._chunks_t)
            self.v = np.concatenate([self.v] + self._chunks_v)
            self._chunks_t.clear()
            self._chunks_v.clear()
        if self.t.size and self.t[0] < keep_from:
            k = int(np.searchsorted(self.t, keep_from))
            self.t, self.v = self.t[k:], self.v[k:]

    def clear(self) -> None:
        self.t, self.v = np.empty(0), np.empty(0)
        self._chunks_t.clear()
        self._chunks_v.clear()

    @property
    def seen(self) -> bool:
        return np.isfinite(self.last_stamp)


#: Seconds of decided samples the detector sees before the newest (its robust range and
#: spread span a cycle or more of the slowest LCO), and samples it waits for past a sample
#: before deciding it (the 11-sample burst median and the neighbour after a burst).
MASK_CONTEXT_S = 2.0
MASK_LOOKAHEAD = 16
#: A constant run reaching the newest sample is held back until the signal leaves it (a
#: sensor stuck mid-swing is told by its exit jump), for at most this long (s).
MASK_MAX_HOLD_S = 0.5
#: The rules the live detector applies (not ``rail``: its samples are kept as read anyway).
#: The spike limit is a fraction of the robust range and spread of the samples the rule
#: sees; on 2 s windows alone a quiet stretch masked 12 of 60539 clean plunge samples that
#: ``analyse`` keeps (bench_independent seed 100, test_estimation_live_offline), so the live
#: limit carries the record's scale as well (sample_faults.RecordScale: the larger of the two).
LIVE_MASK_RULES = ("stuck", "spike")


class _Masker:
    """The LIVE_MASK_RULES of ``analyse`` on a live position channel, and its repair:
    sample_faults.invalid_samples (session.quality.check_channel's detector), then
    sample_faults.fill_gaps (mask_session's): a masked run of at most ``max_fill_s`` is
    spline-filled, a longer one dropped (a hole, bridged by the LCO fit: ``_bridge``).
    Samples wait here until MASK_LOOKAHEAD newer ones came (and, in a constant run or a
    masked run at the end, until it ends); each :meth:`release` runs the rules on the
    waiting samples with MASK_CONTEXT_S of decided ones before, so the cost per sample does
    not grow with the estimator's windows. The spike limit also sees the scale of every
    sample decided valid since the session started (``RecordScale``), as ``analyse``'s
    sees the whole record's."""

    def __init__(self) -> None:
        from aeroelastic_twin.estimation.sample_faults import QualityRules, RecordScale

        # only the live rules run: the others' hits would be thrown away on every update
        self.rules = QualityRules.without(n for n in ("stuck", "rail", "spike") if n not in LIVE_MASK_RULES)
        self.record = RecordScale()
        self.reset()

    def reset(self) -> None:
        # decided samples (raw values, valid by the rules): the rules' context
        self._ct, self._cv, self._cok = np.empty(0), np.empty(0), np.empty(0, bool)
        self.record.reset()
        self._pt: list[np.ndarray] = []  # waiting
        self._pv: list[np.ndarray] = []
        self.masked = {name: 0 for name in LIVE_MASK_RULES}

    def push(self, t: np.ndarray, v: np.ndarray) -> None:
        self._pt.append(t)
        self._pv.append(v)

    def release(self, final: bool = False) -> tuple[np.ndarray, np.ndarray, int]:
        """(stamps, values) of the samples decided, oldest first (masked ones filled or left
        out), and how many were masked; ``final``: decide every waiting sample."""
        from aeroelastic_twin.estimation.sample_faults import fill_gaps, invalid_samples, spike_residual

        if not self._pt:
            return np.empty(0), np.empty(0), 0
        nc = self._ct.size
        t = np.concatenate([self._ct, *self._pt])
        x = np.concatenate([self._cv, *self._pv])
        ok = np.concatenate([self._cok, np.ones(t.size - nc, bool)])
        n = t.size
        hits = invalid_samples(x, ok, self.rules, self.record.scale)
        bad = np.zeros(n, bool)
        for name in LIVE_MASK_RULES:
            bad |= hits.get(name, bad)
        cut = n
        if not final:
            cut = n - MASK_LOOKAHEAD
            moved = np.flatnonzero(x[1:] != x[:-1])
            s = int(moved[-1]) + 1 if moved.size else 0  # a constant run at the end: its exit not seen yet
            if n - s >= self.rules.min_run and t[-1] - t[s] < MASK_MAX_HOLD_S:
                cut = min(cut, s)
            while 0 < cut < n and bad[cut - 1] and bad[cut] and t[-1] - t[cut - 1] < MASK_MAX_HOLD_S:
                cut -= 1  # a masked run is filled or dropped by its whole length: wait for its end
        cut = max(cut, nc)
        for name in LIVE_MASK_RULES:
            if name in hits:
                self.masked[name] += int(hits[name][nc:cut].sum())
        ok[nc:] &= ~bad[nc:]  # decided up to cut; the waiting ones as the rules see them now
        if self.rules.spike:  # the newly decided valid samples join the record's scale
            idx = np.flatnonzero(ok)
            r = spike_residual(x[idx])
            new = (idx >= nc) & (idx < cut)
            self.record.add(x[idx[new]], r[new])
        filled, keep = fill_gaps(t, x, ok, self.rules.max_fill_s)
        rel = np.arange(nc, cut)
        rel = rel[keep[nc:cut]]
        out_t, out_v, masked = t[rel], filled[rel], int((~ok[nc:cut]).sum())
        ctx = np.arange(cut)
        if cut:
            ctx = ctx[t[:cut] >= t[cut - 1] - MASK_CONTEXT_S]
        self._ct, self._cv, self._cok = t[ctx], x[ctx], ok[ctx]
        self._pt, self._pv = ([t[cut:]], [x[cut:]]) if cut < n else ([], [])
        return out_t, out_v, masked


class OnlineEstimator:
    """Live flutter margin, modal parameters and LCO prediction from sensor samples.

    Parameters
    ----------
    params : the rig model (for the model-based margin, the LCO normal form and to pick
        the identified poles); None for a purely data-driven estimator.
    config : EstimatorConfig; defaults if None.

    The ``add_*`` methods take arrays of sample stamps (s) and values; NaN samples and
    stamps not after the newest one are dropped and reported as events, never raised.
    """

    def __init__(self, params: RigParameters | None, config: EstimatorConfig | None = None):
        self.config = config or EstimatorConfig()
        self.params = params
        self._channels = {topic: _Channel(topic) for topic in TOPICS}
        # pitch and plunge pass the offline stuck/spike rules before they reach the windows
        self._maskers = {topic: _Masker() for topic in (PITCH, PLUNGE)}
        self._events: list[str] = []
        self._lco = None
        self._initial_params = params
        # the prior model picks the closed dwells' poles, as in ``analyse``
        self._prior_model = AeroelasticModel(params) if params is not None else None
        self._set_model(params)
        self._reset_session()

    # -- model ---------------------------------------------------------------------
    def _set_model(self, params: RigParameters | None) -> None:
        self.params = params
        self.model = AeroelasticModel(params) if params is not None else None
        self.model_flutter_speed_mps = NAN
        if self.model is not None:
            try:
                self.model_flutter_speed_mps = flutter_speed(self.model).flutter_speed_mps
            except (NoFlutterError, SolverError):
                self.model_flutter_speed_mps = NAN
        self._lco = None
        self.lco_unavailable = ""
        if params is not None:
            try:
                from aeroelastic_twin.estimation.lco_prediction import LcoPredictor
                self._lco = LcoPredictor(params)
            except Exception as exc:  # noqa: BLE001 - optional, but say why it is off
                self._lco = None
                self.lco_unavailable = f"LCO prediction disabled: {type(exc).__name__}: {exc}"

    def _reset_session(self) -> None:
        """Forget everything measured (a new session or a replay)."""
        if self.config.model_update and self.params is not self._initial_params:
            self._set_model(self._initial_params)
        for ch in self._channels.values():
            ch.clear()
            ch.last_stamp = -np.inf
            ch.dropped_out = False
        for m in self._maskers.values():
            m.reset()
        self.dwells: list[DwellResult] = []  # final dwells, analysed as ``analyse`` does
        self._pending: list[DwellResult] = []  # dwells closed live, not final yet
        self._finished = None  # (dwells closed by finish(), live rows before it)
        self._segmenter = SpeedSegmenter(self._dwell_settings)
        # raw pitch and plunge since the end of the last final dwell (dwell_analysis input)
        self._dwell_record = {topic: _Channel(topic) for topic in (PITCH, PLUNGE)}
        self._record_from = -np.inf
        self._dwell_start = NAN
        self._dwell_speed_sum = 0.0
        self._dwell_speed_n = 0
        self._last_update = NAN
        self._newest = -np.inf
        self._current: ModalEstimate | None = None
        self._predictions: dict = {}
        self._model_cache = None
        self._in_lco = False
        self._cycle_log = {}
        self._pitch_fill = (np.empty(0), np.empty(0))
        if self._lco is not None and hasattr(self._lco, "reset_calibration"):
            self._lco.reset_calibration()

    @property
    def _dwell_settings(self) -> DwellAnalysisSettings:
        # the defaults of ``analyse`` at this estimator's analysis rate
        return DwellAnalysisSettings(id_rate_hz=self.config.analysis_rate_hz)

    def _reset_windows(self, start: float) -> None:
        for topic in (PITCH, PLUNGE, ACCEL):
            self._channels[topic].consolidate(start)
        self._current = None
        self._cycle_log: dict[int, tuple[np.ndarray, np.ndarray]] = {}  # channel -> cycles (gain-step check)
        self._pitch_fill = (np.empty(0), np.empty(0))  # pitch fitted in the holes (s, rad)

    def _event(self, name: str) -> None:
        if name not in self._events:
            self._events.append(name)

    # -- input ---------------------------------------------------------------------
    def add_pitch(self, t: np.ndarray, alpha: np.ndarray) -> None:
        """Pitch encoder samples: stamps (s), alpha (rad)."""
        self._add(PITCH, t, alpha)

    def add_plunge(self, t: np.ndarray, h: np.ndarray) -> None:
        """Plunge samples: stamps (s), h (m, positive down)."""
        self._add(PLUNGE, t, h)

    def add_acceleration(self, t: np.ndarray, h_ddot: np.ndarray) -> None:
        """Plunge accelerometer samples: stamps (s), h'' (m/s^2)."""
        self._add(ACCEL, t, h_ddot)

    def add_speed(self, t: np.ndarray, U: np.ndarray) -> None:
        """Airspeed samples: stamps (s), U (m/s)."""
        self._add(SPEED, t, U)

    def _add(self, topic: str, t, v) -> None:
        t = np.atleast_1d(np.asarray(t, dtype=float)).ravel()
        v = np.atleast_1d(np.asarray(v, dtype=float)).ravel()
        if t.size != v.size:
            n = min(t.size, v.size)
            self._event(f"size_mismatch:{topic}")
            t, v = t[:n], v[:n]
        good = np.isfinite(t) & np.isfinite(v)
        if not good.all():
            self._event(f"nan_samples:{topic}")
            t, v = t[good], v[good]
        ch = self._channels[topic]
        while t.size:
            # newest stamp before each sample (this topic only: topics arrive independently)
            prev = np.maximum.accumulate(np.concatenate(([ch.last_stamp], t[:-1])))
            jump = np.nonzero(t < prev - self.config.time_jump_s)[0]
            stop = int(jump[0]) if jump.size else t.size
            head_t, head_v, head_prev = t[:stop], v[:stop], prev[:stop]
            ok = head_t > head_prev
            if not ok.all():
                self._event(f"out_of_order:{topic}")
            self._accept(topic, head_t[ok], head_v[ok])
            if not jump.size:
                break
            self._event("time_jump")
            self._reset_session()
            t, v = t[stop:], v[stop:]

    def _accept(self, topic: str, t: np.ndarray, v: np.ndarray) -> None:
        if t.size == 0:
            return
        ch = self._channels[topic]
        self._newest = max(self._newest, float(t[-1]))
        self._resume()
        if topic in self._maskers:  # to the windows once the detector has decided (``_release``)
            ch.last_stamp, ch.dropped_out = max(ch.last_stamp, float(t[-1])), False
            self._maskers[topic].push(t, v)
            return
        if topic != SPEED:
            ch.append(t, v)
            return
        self._segmenter.add(t, v)
        # Speed: split the block where it leaves the current dwell's band.
        tol = self.config.speed_tolerance_mps
        start = 0
        for k in range(t.size):
            if self._dwell_speed_n == 0:
                self._dwell_start = float(t[k]) if not np.isfinite(self._dwell_start) else self._dwell_start
            else:
                mean = self._dwell_speed_sum / self._dwell_speed_n
                if abs(v[k] - mean) > tol:
                    ch.append(t[start:k], v[start:k])
                    self._finish_dwell(float(t[k]))
                    start = k
            self._dwell_speed_sum += float(v[k])
            self._dwell_speed_n += 1
        ch.append(t[start:], v[start:])

    def _release(self, final: bool = False) -> None:
        """Hand the pitch and plunge samples the detector has decided (``_Masker``) to the
        windows and the dwell record; masked samples filled or left out (event
        ``masked_samples:<topic>``)."""
        for topic, m in self._maskers.items():
            t, v, masked = m.release(final)
            if masked:
                self._event(f"masked_samples:{topic}")
            if t.size:
                self._channels[topic].append(t, v)
                self._dwell_record[topic].append(t, v)

    def _finish_dwell(self, stamp: float) -> None:
        """The live dwell ended at ``stamp`` (s): keep its window's modes until the dwell is
        final (or for good without final_identification), and start a new dwell."""
        if np.isfinite(self._dwell_start) and self._current is not None:
            speed = self._dwell_speed_sum / self._dwell_speed_n
            top = self.dwells[-1].speed_mps if self.dwells else -np.inf
            live = DwellResult(speed, self._dwell_start, stamp, self._current, lco=self._in_lco,
                               direction="up" if speed >= top else "down")
            if self.config.final_identification:
                self._pending.append(live)
            else:
                self.dwells.append(live)
                self._after_new_dwells()
        self._event("speed_change")
        self._dwell_start = stamp
        self._dwell_speed_sum = 0.0
        self._dwell_speed_n = 0
        self._reset_windows(stamp)

    def _close_final_dwells(self, segmenter: SpeedSegmenter, end_s: float) -> list[DwellResult]:
        """The dwells ``segmenter`` has made final since the last one analysed, analysed
        as ``analyse`` does (dwell_analysis.analyse_dwell on the same raw samples)."""
        if not self.config.final_identification:
            return []
        out = []
        for span, final in segmenter.dwells(end_s)[len(self.dwells):]:
            if not final:
                break
            out.append(self._analyse_dwell(span))
        return out

    def _analyse_dwell(self, span: DwellSpan) -> DwellResult:
        pitch, plunge = self._dwell_record[PITCH], self._dwell_record[PLUNGE]
        for ch in (pitch, plunge):
            ch.consolidate(self._record_from)
        rec = DwellRecord(pitch.t, pitch.v, plunge.t, plunge.v)
        r = analyse_dwell(rec, span, self._dwell_settings, model_reference(self._prior_model, span.speed_mps))
        if r.modes is None and r.note and not r.is_lco:
            self._event("dwell_identification_failed")
        return DwellResult(span.speed_mps, span.start_s, span.end_s, r.modes, r.is_lco, span.direction, r.note)

    def _add_final_dwells(self, now: float) -> None:
        """Append the dwells that became final; forget the samples and live rows before them."""
        new = self._close_final_dwells(self._segmenter, now)
        if not new:
            return
        self.dwells.extend(new)
        self._record_from = self.dwells[-1].end_s
        self._pending = [p for p in self._pending if p.start_s >= self._record_from]
        self._after_new_dwells()

    def _after_new_dwells(self) -> None:
        if self.config.model_update and self._initial_params is not None:
            self._update_model()

    def finish(self, now_s: float) -> Estimate:
        """The final estimate at the end of the record (s): every dwell split and analysed
        as ``analyse`` does, the live windows left out; the answer of ``analyse`` on the
        same samples. Samples may follow (a resumed input): the dwells closed here only
        because the record ended are then open again (``_resume``)."""
        now = float(now_s)
        self._resume()
        self._release(final=True)
        tail = self._close_final_dwells(self._segmenter.closed_copy(), now)
        self._finished = (len(tail), self._pending)
        self.dwells = self.dwells + tail
        self._pending = []
        self._current = None
        self._last_update = NAN
        return self._estimate(now, self.dwells[-1].speed_mps if self.dwells else NAN, None, [], [])

    def _resume(self) -> None:
        """Input after ``finish``: reopen the dwells it closed, restore their live rows."""
        if self._finished is not None:
            n_tail, pending = self._finished
            self.dwells = self.dwells[:len(self.dwells) - n_tail]
            self._pending = pending
            self._finished = None

    def _update_model(self) -> None:
        from aeroelastic_twin.estimation.model_update import ModeObservation, update_model

        obs = [ModeObservation(d.speed_mps, d.modes.eigenvalues, d.modes.decay_rate_std,
                               2 * np.pi * d.modes.frequency_std_hz) for d in self.dwells if d.modes is not None]
        try:
            result = update_model(self._initial_params, obs, ("c_a", "c_h"))
        except (DataError, ParameterError, SolverError):
            self._event("model_update_failed")
            return
        self._set_model(result.params)
        self._event("model_updated")

    # -- estimation ----------------------------------------------------------------
    @property
    def dwell_speed_mps(self) -> float:
        return self._dwell_speed_sum / self._dwell_speed_n if self._dwell_speed_n else NAN

    def current_speed(self) -> float:
        """Median of the last speed_window_s of airspeed samples (m/s), NaN if none."""
        ch = self._channels[SPEED]
        ch.consolidate(-np.inf)
        if ch.t.size == 0:
            return NAN
        recent = ch.v[ch.t >= ch.t[-1] - self.config.speed_window_s]
        return float(np.median(recent))

    def update(self, now_s: float) -> Estimate | None:
        """Estimate at sample time ``now_s`` (s), or None when not yet due.

        Call it as often as convenient; it computes at most once per update_period_s.
        """
        cfg = self.config
        now = float(now_s)
        if not math.isfinite(now):
            return None
        if np.isfinite(self._last_update) and now < self._last_update - cfg.time_jump_s:
            self._event("time_jump")
            self._reset_session()
        if np.isfinite(self._last_update) and now - self._last_update < cfg.update_period_s:
            return None
        self._last_update = now
        dropouts = []
        for topic, ch in self._channels.items():
            if ch.seen and now - ch.last_stamp > cfg.dropout_timeout_s:
                if not ch.dropped_out:
                    self._event(f"sensor_dropout:{topic}")
                ch.dropped_out = True
                dropouts.append(topic)
        keep_from = now - cfg.window_s
        if np.isfinite(self._dwell_start):
            keep_from = max(keep_from, self._dwell_start)
        self._release()
        for topic in (PITCH, PLUNGE, ACCEL):
            self._channels[topic].consolidate(keep_from)
        self._add_final_dwells(now)
        for ch in self._dwell_record.values():
            ch.consolidate(self._record_from)
        speed = self.current_speed()
        notes: list[str] = []
        modes = self._identify(now, speed, notes)
        if modes is not None:
            self._current = modes
        return self._estimate(now, speed, modes, dropouts, notes)

    def _window(self, now: float):
        """Uniform (N, l) samples of the analysis window, or None."""
        cfg = self.config
        pitch, plunge = self._channels[PITCH], self._channels[PLUNGE]
        if pitch.t.size == 0:
            return None
        start = max(pitch.t[0], now - cfg.window_s)
        if np.isfinite(self._dwell_start):
            start = max(start, self._dwell_start)
        end = min(now, pitch.t[-1])
        n = int(np.floor((end - start) * cfg.analysis_rate_hz))
        if n / cfg.analysis_rate_hz < cfg.min_dwell_s:
            return None
        cols = [resample_uniform(pitch.t, pitch.v, start, cfg.analysis_rate_hz, n)]
        for ch in ([plunge] + ([self._channels[ACCEL]] if cfg.use_acceleration else [])):
            if ch.t.size and ch.t[-1] - ch.t[0] >= cfg.min_dwell_s:
                cols.append(resample_uniform(ch.t, ch.v, start, cfg.analysis_rate_hz, n))
        y = np.column_stack(cols)
        good = np.all(np.isfinite(y), axis=1)
        if good.sum() < cfg.min_dwell_s * cfg.analysis_rate_hz:
            return None
        first, last = np.argmax(good), good.size - np.argmax(good[::-1])
        y = y[first:last]
        if not np.all(np.isfinite(y)):
            return None
        return y

    def _reference(self, speed: float) -> np.ndarray | None:
        # lower frequency first, as analyse's reference (sort_complex would order by Re:
        # the heavily damped mode first, and the decay fit would start from two flutter poles)
        return model_reference(self.model, speed)

    @property
    def _modal_settings(self) -> ModalIdSettings:
        # derived on use: the node may replace self.config while running
        return self.config.modal_settings()

    def _identify(self, now: float, speed: float, notes: list[str]) -> ModalEstimate | None:
        y = self._window(now)
        if y is None:
            return None
        try:
            ref = self._reference(speed)
            if y.shape[1] < 2 and ref is None:
                notes.append("one channel only")
            try:
                return identify_modes(y, self.config.analysis_rate_hz, self._modal_settings, reference=ref)
            except DataError:
                if ref is None:
                    raise
                # the model is too far from the rig to pick the poles: stabilisation alone
                notes.append("modes far from the model's")
                return identify_modes(y, self.config.analysis_rate_hz, self._modal_settings)
        except (DataError, ParameterError, np.linalg.LinAlgError) as exc:
            notes.append(f"identification failed: {exc}")
            return None

    def _prediction(self, speed: float, modes: ModalEstimate | None):
        """The fusion of the final dwells' rows (dwell_analysis.flutter_rows, the rows of
        ``analyse``) and, mid-session, the live rows of dwells not final yet and of the
        current window; (FusedPrediction or None, the rows)."""
        from aeroelastic_twin.estimation.fusion import SpeedModes, fuse_flutter_predictions

        final = flutter_rows([(d, d.lco, d.modes) for d in self.dwells])
        rows = list(final)
        live = [(p.speed_mps, p.modes) for p in self._pending if not p.lco]
        if modes is not None and np.isfinite(speed) and not self._in_lco:
            live.append((speed, modes))
        if not any(d.lco for d in self.dwells):  # past onset the linear modes are not the margin's
            for u, m in live:  # a live row replaces the row at about its speed
                rows = [r for r in rows if abs(r.speed_mps - u) > self.config.speed_tolerance_mps]
                rows.append(SpeedModes.from_estimate(u, m))
        if self._initial_params is None:
            return None, rows
        calm = calm_speeds([(d, d.lco, d.modes) for d in self.dwells])
        fused = fuse_flutter_predictions(rows, self._initial_params.rho, params=self._initial_params,
                                         settings=self.config.fusion_settings(),
                                         model_based=self._model_based_of(final), calm_speeds_mps=calm)
        self._predictions = {m.method: m for m in fused.methods}
        return fused, rows

    def _model_based_of(self, rows: list):
        """The model-based margin of the final dwells' rows, recomputed only when they
        change (it costs about ten flutter solutions; the live rows are left to the
        data-driven methods until their dwell is final)."""
        from aeroelastic_twin.estimation.fusion import model_based_method

        if not rows:
            return None
        key = tuple((r.speed_mps, r.eigenvalues.tobytes(), r.decay_rate_std.tobytes()) for r in rows)
        if self._model_cache is None or self._model_cache[0] != key:
            self._model_cache = (key, model_based_method(rows, self._initial_params, self.config.fusion_settings()))
        return self._model_cache[1]

    def _pred_speed(self, method: str) -> float:
        p = self._predictions.get(method)
        return p.flutter_speed_mps if p is not None and p.used else NAN

    def _measured_amplitudes(self) -> tuple[float, float, float, float]:
        """Oscillation over the last lco_window_s: (pitch amplitude rad, plunge amplitude m,
        pitch envelope CV, pitch amplitude growth rate 1/s).

        Amplitudes are half peak-to-peak per cycle (lco.characterize) once the pitch
        oscillation exceeds the LCO threshold, else sqrt(2) x RMS (a sinusoid's amplitude).
        A channel at its rail (clipped) gets the amplitude fitted to its samples off the rail
        (lco_prediction.clipped_amplitude, as ``analyse``), NaN when that cannot be told; one
        with holes in its stamps (dropouts, NaN samples dropped: ``_bridge``) the same fit to
        its valid samples across the holes, which then fills them for the envelope and the
        cycles. The amplitudes read (lower bounds) go to ``_amplitude_read``, the fitted
        amplitudes' stds to ``_amplitude_std``, the notes to ``_amplitude_notes``, the holes'
        to ``_hole_notes``; the cycles to ``_cycle_log`` (the live gain-step check).
        """
        from aeroelastic_twin.estimation.lco_prediction import clipped_amplitude, rail_mask

        cfg = self.config
        amps, cv, growth = [NAN, NAN], NAN, NAN
        self._amplitude_read, self._amplitude_std = [NAN, NAN], [NAN, NAN]
        self._amplitude_notes, self._hole_notes = [], []
        for j, topic in enumerate((PITCH, PLUNGE)):
            ch = self._channels[topic]
            if ch.t.size < 32 or ch.t[-1] - ch.t[0] < cfg.lco_window_s:
                continue
            name = ("pitch", "rad") if j == 0 else ("plunge", "m")
            sel = ch.t >= ch.t[-1] - cfg.lco_window_s
            t, x = ch.t[sel], ch.v[sel]
            clipped = rail_mask(x)  # the raw samples: a rail is exact only in them
            bridge = self._bridge(t, x, clipped, float(ch.t[-1] - cfg.lco_window_s), name)
            if bridge is not None:  # holes: the record filled by the fit to its valid samples
                t, x, fit = bridge
                self._amplitude_read[j], self._amplitude_std[j] = fit.read, fit.std
            x = x - x.mean()
            amps[j] = float(np.sqrt(2.0) * x.std())
            if j == 0:
                env = np.abs(hilbert(x))
                inner = env[env.size // 10: env.size - env.size // 10]
                if inner.size and inner.mean() > 0:
                    cv = float(inner.std() / inner.mean())
            if j == 0 and ch.t[-1] - ch.t[0] >= 2 * cfg.lco_window_s:
                # Growth of the RMS from the previous window to this one: a lightly
                # damped decay near U_f is told from a steady cycle by this, more
                # robustly than by a fit within one window. (The previous window's own
                # samples: holes drop samples, not their spread.)
                prev = (ch.t >= ch.t[-1] - 2 * cfg.lco_window_s) & ~sel
                rms_prev = float(np.std(ch.v[prev]))
                if rms_prev > 0 and x.std() > 0:
                    growth = float(np.log(x.std() / rms_prev) / cfg.lco_window_s)
            if amps[0] >= cfg.lco_min_pitch_amplitude_rad:
                try:
                    # characterize wants uniform samples; 200 Hz resolves the cycle's
                    # first harmonics and costs a fifth of the 1 kHz encoder rate
                    n = min(t.size, int((t[-1] - t[0]) * LCO_ANALYSIS_RATE_HZ) + 1)
                    tu = np.linspace(t[0], t[-1], n)
                    c = characterize(tu, np.interp(tu, t, x), settle_time=float(t[0]))
                    if c.state == "none":
                        continue
                    if bridge is None or math.isfinite(fit.amplitude):  # not cycles bridged linearly: too small
                        self._log_cycles(j, c)
                    if clipped.any():
                        self._cycle_log = {}  # a clipped cycle's amplitudes hold still: no gain-step check
                    if bridge is not None:
                        amps[j] = fit.amplitude  # NaN (with the reason) when the fit cannot tell
                        self._amplitude_notes.append(fit.note(*name))
                        continue
                    amps[j] = self._amplitude_read[j] = float(c.amplitude)
                    if clipped.any():  # t, x: the window as sampled, mean removed
                        fit = clipped_amplitude(t, x, ~clipped, c.frequency_hz, read=amps[j])
                        amps[j], self._amplitude_std[j] = fit.amplitude, fit.std
                        self._amplitude_notes.append(fit.note(*name))
                except DataError:
                    pass
        return amps[0], amps[1], cv, growth

    def _bridge(self, t: np.ndarray, x: np.ndarray, rail: np.ndarray, start: float, name: tuple[str, str]):
        """A window (stamps s from ``start``, raw values, samples at a rail) with holes (spacings over
        lco_prediction.HOLE_SPACINGS medians, or missing from ``start``: dropouts, NaN
        samples dropped, a masked run removed) as (uniform stamps at the median spacing,
        values with the holes filled by the fit, the ClippedAmplitude of the fit); None
        without holes. The fit is ``analyse``'s (dwell_analysis._bridged):
        lco_prediction.clipped_amplitude of the valid samples (not at a rail) across the whole
        window, at the frequency of dwell_analysis._block_frequency (the frequency read from
        the linearly bridged record or from its longest clear stretch, refined within 3 %).
        The holes are named in ``_hole_notes``; the filled pitch is kept for the dwell's
        record (``_pitch_fill``). A fit that cannot tell leaves the holes bridged linearly."""
        from aeroelastic_twin.estimation.dwell_analysis import _MISSING, _block_frequency
        from aeroelastic_twin.estimation.lco_prediction import HOLE_SPACINGS, clipped_amplitude

        d = np.diff(t)
        step = float(np.median(d))
        holes = np.flatnonzero(d > HOLE_SPACINGS * step)
        lost_start = t[0] - start > HOLE_SPACINGS * step
        if not holes.size and not lost_start:
            return None
        spans = [(float(t[i]), float(t[i + 1])) for i in holes] + ([(start, float(t[0]))] if lost_start else [])
        w = max(spans, key=lambda ab: ab[1] - ab[0])
        self._hole_notes.append(f"{name[0]}: {len(spans)} hole(s) in the last {self.config.lco_window_s:g} s of "
                                f"samples, longest {w[1] - w[0]:.2f} s at t = {w[0]:.2f}-{w[1]:.2f} s")
        tu = t[0] + step * np.arange(int(round((t[-1] - t[0]) / step)) + 1)
        xu = np.interp(tu, t, x)
        miss = np.zeros(tu.size, bool)
        for i in holes:
            miss |= (tu > t[i] + 0.5 * step) & (tu < t[i + 1] - 0.5 * step)
        # the first frequency: the spectral peaks (lco.spectral_frequency, characterize's
        # first step) of the linearly bridged record and of its longest clear stretch, at
        # about the rate characterize is run at; the better block fit of the two wins
        rate = min(LCO_ANALYSIS_RATE_HZ, 1.0 / step)
        sub = max(int(round(1.0 / (step * rate))), 1)
        ts, xs, ms = tu[::sub], xu[::sub], miss[::sub]
        firsts = [spectral_frequency(xs, 1.0 / (step * sub))[0]]
        cuts = np.r_[0, holes + 1, t.size]
        k = int(np.argmax(np.diff(cuts)))
        if t[cuts[k + 1] - 1] - t[cuts[k]] >= 2.0:
            seg = slice(cuts[k], cuts[k + 1])
            tl = np.linspace(t[seg][0], t[seg][-1], int((t[seg][-1] - t[seg][0]) * rate) + 1)
            firsts.append(spectral_frequency(np.interp(tl, t[seg], x[seg]), rate)[0])
        firsts = [f for f in firsts if math.isfinite(f) and f > 0]
        if len(firsts) == 2 and abs(firsts[1] / firsts[0] - 1) < 0.005:
            firsts = firsts[:1]  # the same start for the scan: once
        if not firsts:
            return tu, xu, self._with_read(clipped_amplitude(t, x, np.ones(t.size, bool), math.nan,
                                                             cause=_MISSING), ts, xs)
        f0 = min((_block_frequency(ts[~ms], xs[~ms], f) for f in firsts), key=lambda fc: fc[1])[0]
        # the fit to every k-th raw sample (about LCO_ANALYSIS_RATE_HZ): a fifth of the cost
        # at 1 kHz, the same cycle (its harmonics lie far below that rate)
        k = max(int(round(1.0 / (step * LCO_ANALYSIS_RATE_HZ))), 1)
        fit = clipped_amplitude(t[::k], x[::k], ~rail[::k], f0, cause=_MISSING, window_s=(start, float(t[-1])))
        if not math.isfinite(fit.amplitude):
            return tu, xu, self._with_read(fit, ts, xs)
        xu[miss] = fit.predict(tu[miss])
        if name[0] == "pitch":
            self._keep_pitch_fill(tu[miss], xu[miss], float(t[0]), float(t[-1]))
        return tu, xu, fit

    @staticmethod
    def _with_read(fit, ts: np.ndarray, xs: np.ndarray):
        """A null fit with the amplitude read from the linearly bridged record (uniform ``ts``,
        ``xs``): a lower bound, which the LCO decision then uses (as ``analyse`` does)."""
        from dataclasses import replace

        try:
            return replace(fit, read=float(characterize(ts, xs - xs.mean()).amplitude))
        except DataError:
            return fit

    def _keep_pitch_fill(self, tf: np.ndarray, xf: np.ndarray, a: float, b: float) -> None:
        """Fitted pitch in the holes of [a, b] (s), replacing the fill of an earlier window there:
        the dwell's record (``_pitch_record``) is then bridged by the fit, as ``analyse``'s is."""
        ft, fx = self._pitch_fill
        keep = ((ft < a) | (ft > b)) & (ft >= b - self.config.window_s)
        self._pitch_fill = (np.concatenate([ft[keep], tf]), np.concatenate([fx[keep], xf]))

    def _log_cycles(self, j: int, c) -> None:
        """Append the cycles (mid-times s, half peak-to-peak) of the window's characterisation
        ``c`` newer than the log's last to channel ``j``'s log (the last window_s of them)."""
        mids, amps = c.cycle_times, c.cycle_amplitudes
        old_t, old_a = self._cycle_log.get(j, (np.empty(0), np.empty(0)))
        if old_t.size:
            new = mids > old_t[-1] + 0.5 / c.frequency_hz
            mids, amps = mids[new], amps[new]
        t_all, a_all = np.concatenate([old_t, mids]), np.concatenate([old_a, amps])
        keep = t_all >= t_all[-1] - self.config.window_s if t_all.size else np.zeros(0, bool)
        self._cycle_log[j] = (t_all[keep], a_all[keep])

    def _gain_step(self):
        """The live gain-step check: lco_prediction.gain_step (``analyse``'s rule: the
        pitch/plunge cycle-amplitude ratio steps by MIN_GAIN_STEP or more) on the logged
        cycles of the dwell (up to window_s, none from a clipped window); None without."""
        from aeroelastic_twin.estimation.lco_prediction import gain_step

        if 0 not in self._cycle_log or 1 not in self._cycle_log:
            return None
        return gain_step({"alpha": self._cycle_log[0], "h": self._cycle_log[1]})

    def _lco_onset(self, amplitude: float, cv: float, growth: float,
                   modes: ModalEstimate | None) -> bool:
        """The LCO rule of ``analyse`` (nonlinear.lco.lco_verdict) on the live pitch: the
        recent ``amplitude`` (rad) and envelope ``cv`` (-) of the last lco_window_s, the RMS
        ``growth`` (1/s) from the window before, the dwell's record (its decay and envelope
        wander, ``_pitch_record``) and the least-damped mode of ``modes`` (else of the last
        identification).

        A plucked mode near U_f decays so slowly that its RMS over two 8 s windows can look
        steady (live session, 0.96 U_f: -0.001 1/s), and the forced response of a lightly
        damped mode has an envelope steady over 8 s (independent bench seed 122, 0.90 U_f):
        the record's decay and wander tell them from a cycle, and while the record is short,
        only growth or zero identified damping count.
        """
        from aeroelastic_twin.nonlinear.lco import LcoEvidence, lco_verdict

        cfg = self.config
        modes = modes if modes is not None else self._current  # a failed update keeps the last
        z = zs = NAN
        if modes is not None and modes.damping_ratios.size:
            j = int(np.argmin(modes.damping_ratios))
            z, zs = float(modes.damping_ratios[j]), float(modes.damping_std[j])
        trend, wander, span = NAN, NAN, 0.0
        if np.isfinite(amplitude) and amplitude >= cfg.lco_min_pitch_amplitude_rad:
            trend, wander, span = self._pitch_record()  # a Hilbert transform: candidates only
        recent = self._pitch_trend()
        # decay: the worse of window-to-window and record; NaN while growth is (first 16 s)
        ev = LcoEvidence(pitch_amplitude_rad=amplitude, plunge_amplitude_m=NAN, envelope_cv=cv,
                         decay_per_s=min(growth, trend), wander=wander, record_s=span,
                         growth_per_s=growth if recent >= -cfg.lco_max_growth_rate_per_s else NAN,
                         least_damping=z, least_damping_std=zs)
        return lco_verdict(ev, self.lco_rule())[0]

    def lco_rule(self):
        """The nonlinear.lco.LcoRule of this estimator's settings (the rule of ``analyse``)."""
        from aeroelastic_twin.nonlinear.lco import LcoRule

        cfg = self.config
        return LcoRule(min_pitch_amplitude_rad=cfg.lco_min_pitch_amplitude_rad, max_envelope_cv=cfg.lco_max_envelope_cv,
                       max_decay_per_s=cfg.lco_max_growth_rate_per_s, min_damping=cfg.lco_min_damping,
                       min_growth_per_s=cfg.lco_min_growth_rate_per_s, max_damping=cfg.lco_max_damping)

    def _pitch_trend(self) -> float:
        """Growth rate (1/s) of the pitch RMS from the first to the second half of the last
        lco_window_s; NaN without data.

        The window-to-window growth alone mistakes a pluck a few seconds into a dwell for
        growth (the previous window holds the quiet response before it): independent
        bench seed 102, a 3 mm pluck 3.3 s into a 0.54 U_f dwell, growth +0.14 1/s and
        lco_onset raised; within the window that decay falls (a real onset does not).
        """
        from aeroelastic_twin.nonlinear.lco import rms_growth_rate

        ch = self._channels[PITCH]
        if not ch.t.size:
            return NAN
        recent = ch.t >= ch.t[-1] - self.config.lco_window_s
        return rms_growth_rate(ch.t[recent], ch.v[recent])

    def _pitch_record(self) -> tuple[float, float, float]:
        """nonlinear.lco.record_measures (RMS growth rate 1/s, envelope wander -, length s)
        of the dwell's pitch so far (up to window_s) from LCO_RECORD_SKIP_S after its
        start, at LCO_ANALYSIS_RATE_HZ, its holes filled by the fit where one was made
        (``_pitch_fill``); NaNs and 0 s when too short."""
        from aeroelastic_twin.nonlinear.lco import record_measures

        ch = self._channels[PITCH]
        keep = ch.t >= ch.t[0] + LCO_RECORD_SKIP_S if ch.t.size else np.zeros(0, bool)
        t, x = ch.t[keep], ch.v[keep]
        ft, fx = self._pitch_fill
        fill = (ft > t[0]) & (ft < t[-1]) if t.size else np.zeros(ft.size, bool)
        if fill.any():  # holes bridged by the fit to the valid samples (``_bridge``), as ``analyse`` does
            order = np.argsort(np.concatenate([t, ft[fill]]), kind="stable")
            t, x = np.concatenate([t, ft[fill]])[order], np.concatenate([x, fx[fill]])[order]
        if t.size < 32 or t[-1] - t[0] < 2.0:
            return NAN, NAN, 0.0
        tu = np.linspace(t[0], t[-1], int((t[-1] - t[0]) * LCO_ANALYSIS_RATE_HZ) + 1)
        try:
            return record_measures(tu, np.interp(tu, t, x))
        except DataError:
            return NAN, NAN, 0.0

    def _estimate(self, now: float, speed: float, modes: ModalEstimate | None,
                  dropouts: list[str], notes: list[str]) -> Estimate:
        """One estimate: flutter prediction, margin, LCO state, level, then the record."""
        pred, rows = self._prediction(speed, modes)
        forecast = self._forecast(pred)
        warnings = list(pred.warnings) if pred is not None else []
        if self.lco_unavailable:
            warnings.append(self.lco_unavailable)
        U_pred = pred.flutter_speed_mps if pred is not None else NAN
        margin = self._flutter_margin(speed, U_pred)
        lco = self._lco_state(speed, modes, dropouts, notes)
        if lco["gain_step"] is not None:
            warnings.append(lco["gain_step"].live_note())
        level, reasons = self._level(margin, lco, modes, forecast, speed, dropouts)
        if pred is not None and pred.flutter_speed_mps < pred.highest_calm_speed_mps:
            # the fusion's warning, on /diagnostics too: the session contradicts the headline
            level = WARN if level == OK else level
            reasons.append(f"prediction {pred.flutter_speed_mps:.2f} m/s below "
                           f"{pred.highest_calm_speed_mps:.2f} m/s flown without LCO")
        reasons += notes
        if not reasons:
            reasons.append("identifying" if modes is None else "nominal")
        values = self._values(now, speed, modes, pred, rows, margin, lco)
        events = tuple(self._events)
        self._events = []
        return self._record(now, speed, modes, pred, forecast, margin, lco, level,
                            "; ".join(reasons), events, values, warnings)

    def _flutter_margin(self, speed: float, U_pred: float) -> float:
        """1 - (U/U_f)^2 (dimensionless) against the predicted, else the model's, U_f."""
        U_ref = U_pred if np.isfinite(U_pred) else self.model_flutter_speed_mps
        return 1.0 - (speed / U_ref) ** 2 if np.isfinite(speed) and np.isfinite(U_ref) else NAN

    def _lco_state(self, speed: float, modes: ModalEstimate | None, dropouts: list[str],
                   notes: list[str]) -> dict:
        """Measured oscillation, onset (and its event), and the normal form's prediction at
        ``speed`` (m/s), calibrated on a steady measured cycle."""
        cfg = self.config
        a_meas, h_meas, cv, growth = self._measured_amplitudes()
        notes.extend(self._amplitude_notes)
        # a clipped pitch whose amplitude is null: the amplitude read (a lower bound) decides
        onset = self._lco_onset(a_meas if np.isfinite(a_meas) else self._amplitude_read[0], cv, growth, modes)
        a_pred, h_pred, fold = NAN, NAN, NAN
        subcritical = False
        if self._lco is not None and np.isfinite(speed):
            try:
                if onset and not dropouts and abs(growth) <= cfg.lco_calibration_max_growth_per_s \
                        and np.isfinite(a_meas):
                    self._lco.calibrate(speed, a_meas, h_meas)  # a steady cycle only
                lp = self._lco.predict(speed)
                a_pred, h_pred = lp.pitch_amplitude_rad, lp.plunge_amplitude_m
                subcritical = bool(self._lco.subcritical)
                fold = float(self._lco.fold_speed_mps)
            except Exception as exc:  # noqa: BLE001 - report, do not stop the estimator
                notes.append(f"LCO prediction failed: {exc}")
        if onset and not self._in_lco:
            self._event("lco_onset")
        self._in_lco = onset
        # a step of one sensor's gain, told as ``analyse`` tells it, on a cycle (not on a
        # pluck's two modes decaying at their own rates, whose ratio moves)
        step = self._gain_step() if onset else None
        if step is not None:
            self._event("gain_step")
        return {"a_meas": a_meas, "h_meas": h_meas, "cv": cv, "growth": growth, "onset": onset,
                "a_pred": a_pred, "h_pred": h_pred, "fold": fold, "subcritical": subcritical,
                "a_std": self._amplitude_std[0], "h_std": self._amplitude_std[1],
                "holes": list(self._hole_notes), "gain_step": step}

    def _level(self, margin: float, lco: dict, modes: ModalEstimate | None, forecast,
               speed: float, dropouts: list[str]) -> tuple[str, list[str]]:
        """OK / WARN / ERROR and the reasons, most severe condition first."""
        cfg = self.config
        level, reasons = OK, []
        if np.isfinite(margin) and margin < cfg.error_margin:
            level = ERROR
            reasons.append(f"flutter margin {margin:.2f} < {cfg.error_margin}")
        elif np.isfinite(margin) and margin < cfg.warn_margin:
            level = WARN
            reasons.append(f"flutter margin {margin:.2f} < {cfg.warn_margin}")
        if lco["onset"]:
            level = ERROR
            reasons.append(f"LCO, pitch amplitude {lco['a_meas']:.4f} rad")
        if modes is not None and np.any(modes.damping_ratios < 0):
            level = ERROR
            reasons.append("a mode has negative damping")
        if forecast is not None and forecast.criticality == "subcritical":
            level = WARN if level == OK else level
            reasons.append(f"bifurcation forecast: subcritical (confidence {forecast.confidence:.2f}): "
                           "an LCO may appear before the flutter speed")
        fold = lco["fold"]
        if lco["subcritical"] and np.isfinite(fold) and np.isfinite(speed) and speed >= fold:
            level = WARN if level == OK else level
            reasons.append(f"subcritical rig above the fold speed {fold:.2f} m/s: LCO possible")
        if dropouts and level == OK:
            level = WARN
        if dropouts:
            reasons.append("no data from " + ", ".join(dropouts))
        if lco["holes"]:  # samples missing in the LCO window: the amplitude is the fit's (its note)
            level = WARN if level == OK else level
            reasons.extend(lco["holes"])
        if lco["gain_step"] is not None:
            level = WARN if level == OK else level
            reasons.append(lco["gain_step"].live_note())
        return level, reasons

    def _values(self, now: float, speed: float, modes: ModalEstimate | None, pred, rows: list,
                margin: float, lco: dict) -> dict[str, float]:
        """The key numbers for /diagnostics (SI units in the names)."""
        nan2 = np.full(2, np.nan)
        freqs = modes.frequencies_hz if modes is not None else nan2
        zetas = modes.damping_ratios if modes is not None else nan2
        zstd = modes.damping_std if modes is not None else nan2
        values = {
            "speed_mps": speed,
            "dwell_s": now - self._dwell_start if np.isfinite(self._dwell_start) else NAN,
            "flutter_margin": margin,
            "zw_margin_per_s4": float(zw_margin(modes.eigenvalues)) if modes is not None else NAN,
            "predicted_flutter_speed_mps": pred.flutter_speed_mps if pred is not None else NAN,
            "predicted_flutter_speed_low_mps": pred.low_mps if pred is not None else NAN,
            "predicted_flutter_speed_high_mps": pred.high_mps if pred is not None else NAN,
            "model_flutter_speed_mps": self.model_flutter_speed_mps,
            "frequency_1_hz": float(freqs[0]), "frequency_2_hz": float(freqs[1]),
            "damping_ratio_1": float(zetas[0]), "damping_ratio_2": float(zetas[1]),
            "damping_std_1": float(zstd[0]), "damping_std_2": float(zstd[1]),
            "identified_speeds": float(len(rows)),
            "lco_measured_pitch_amplitude_rad": lco["a_meas"],
            "lco_measured_plunge_amplitude_m": lco["h_meas"],
            "lco_measured_pitch_amplitude_std_rad": lco["a_std"],
            "lco_measured_plunge_amplitude_std_m": lco["h_std"],
            "amplitude_ratio_step": lco["gain_step"].ratio if lco["gain_step"] is not None else NAN,
            "amplitude_ratio_step_time_s": lco["gain_step"].time_s if lco["gain_step"] is not None else NAN,
            "lco_predicted_pitch_amplitude_rad": lco["a_pred"],
            "lco_predicted_plunge_amplitude_m": lco["h_pred"],
            "pitch_envelope_cv": lco["cv"],
            "pitch_amplitude_growth_rate_per_s": lco["growth"],
            "fold_speed_mps": lco["fold"],
            "zw_flutter_speed_mps": self._pred_speed("zimmerman-weissenburger"),
            "damping_extrapolation_flutter_speed_mps": self._pred_speed("damping-extrapolation"),
            "model_based_flutter_speed_mps": self._pred_speed("model-based"),
            "highest_stable_speed_mps": pred.highest_stable_speed_mps if pred is not None else NAN,
        }
        return {k: float(v) for k, v in values.items()}

    def _record(self, now: float, speed: float, modes: ModalEstimate | None, pred, forecast,
                margin: float, lco: dict, level: str, message: str, events: tuple[str, ...],
                values: dict[str, float], warnings: list[str]) -> Estimate:
        """The Estimate of these results (NaN / defaults where unknown)."""
        nan2 = np.full(2, np.nan)
        return Estimate(
            stamp_s=now, speed_mps=speed,
            frequencies_hz=np.array(modes.frequencies_hz if modes is not None else nan2, dtype=float),
            damping_ratios=np.array(modes.damping_ratios if modes is not None else nan2, dtype=float),
            damping_std=np.array(modes.damping_std if modes is not None else nan2, dtype=float),
            flutter_margin=margin,
            predicted_flutter_speed_mps=pred.flutter_speed_mps if pred is not None else NAN,
            predicted_flutter_speed_low_mps=pred.low_mps if pred is not None else NAN,
            predicted_flutter_speed_high_mps=pred.high_mps if pred is not None else NAN,
            model_flutter_speed_mps=self.model_flutter_speed_mps,
            lco_predicted_pitch_amplitude_rad=lco["a_pred"], lco_predicted_plunge_amplitude_m=lco["h_pred"],
            lco_measured_pitch_amplitude_rad=lco["a_meas"], lco_measured_plunge_amplitude_m=lco["h_meas"],
            lco_onset=lco["onset"], level=level, message=message, events=events, values=values,
            flutter_methods=tuple(m.to_dict() for m in pred.methods) if pred is not None else (),
            highest_stable_speed_mps=pred.highest_stable_speed_mps if pred is not None else NAN,
            prediction_reason=pred.reason if pred is not None else "no model: no prediction",
            forecast_criticality=forecast.criticality if forecast is not None else "undetermined",
            forecast_confidence=forecast.confidence if forecast is not None else 0.0,
            forecast_lco=tuple(forecast.lco) if forecast is not None else (),
            warnings=tuple(warnings),
        )

    def _forecast(self, pred):
        """Bifurcation forecast from the finished dwells' free decays (or None), on the
        rows ``analyse`` uses (bifurcation_forecast.forecast_rows)."""
        from aeroelastic_twin.estimation.bifurcation_forecast import forecast_bifurcation, forecast_rows

        stable = pred.highest_stable_speed_mps if pred is not None else NAN
        rows = forecast_rows([(d.speed_mps, d.modes, d.lco) for d in self.dwells], stable)
        U_f = pred.flutter_speed_mps if pred is not None else NAN
        try:
            return forecast_bifurcation(rows, U_f, flutter_speed_std_mps=pred.std_mps if pred is not None else NAN)
        except (DataError, ParameterError) as exc:
            self._event("forecast_failed")
            self._forecast_note = str(exc)
            return None
