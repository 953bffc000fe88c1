"""``estimator`` node: live flutter margin and LCO prediction, a shell around
:class:`aeroelastic_twin.estimation.online.OnlineEstimator`.

Samples are buffered per topic and handed to the estimator in sample-time order: at each
boundary T = n * update_period_s, once every sensor stream has delivered its samples up
to T (a stream silent for ``max_wait_s`` of wall time, while the encoder ran on past it
by ``max_wait_s x time_factor`` of sample time, is not waited for), the
samples with stamps <= T are added and ``update(T)`` is called. So the outputs depend on
the samples only, not on when they arrived: a replayed bag gives the live run's outputs.
The core runs in one worker thread fed in that order, so that a slow update (hundreds of
ms under load) does not stop the callbacks: arrival times, and so the freshness of each
input, stay true while the core works; ``backlog_s`` says how far it is behind.
When every input has been silent for ``stale_error_s`` and the backlog is done, the
samples after the last boundary are added, the last dwell is closed
(``OnlineEstimator.finish``) and that final estimate (the answer of ``aeroelastic-twin
analyse`` on the same data) is published before the ``idle`` log line.

Outputs (docs/interfaces.md): ``estimator/estimate`` (diagnostic_msgs/DiagnosticArray,
stamped with T, every Estimate field as a named key/value; interface.estimate_to_message)
and ``/diagnostics`` at every estimate and every ``diagnostics_period_s`` of wall time:
the estimate's level, or WARN / ERROR when an input topic is older than its freshness
deadline (the last estimate is then held and marked stale), with per-topic ages, rejected
samples and queue lag.
"""
from __future__ import annotations

import dataclasses
import math
import queue
import threading
import time
from bisect import bisect_right

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.node import Node

from aeroelastic_twin import interface
from aeroelastic_twin.bags.cdr import CdrLayoutError, FieldReader
from aeroelastic_twin.errors import ParameterError
from aeroelastic_twin.estimation.online import EstimatorConfig, OnlineEstimator
from aeroelastic_twin.interface import ACCEL, ERROR, ESTIMATE, OK, PITCH, PLUNGE, SPEED, STALE, WARN
from aeroelastic_twin.nodes.ros_common import (
    CONTROL_QOS,
    DATA_SUB_QOS,
    ESTIMATE_QOS,
    ParamSpec,
    accept,
    declare,
    guarded_main,
    parse_cli,
    refuse,
    resolve_ros_type,
    run_node,
)
from aeroelastic_twin.physics.parameters import load_parameters
from aeroelastic_twin.session.quality import StreamingChecker

STATUS_NAME = "aeroelastic_twin: flutter margin"
#: Settable while running (the rest of EstimatorConfig is fixed at start).
LIVE = ("warn_margin", "error_margin")

#: EstimatorConfig fields -> (description, unit, range) of their ROS parameters.
_CONFIG_DOC: dict[str, tuple[str, str, tuple[float, float] | None]] = {
    "window_s": ("longest analysis window of a dwell", "s", (1.0, 3600.0)),
    "update_period_s": ("sample time between estimates", "s", (0.05, 60.0)),
    "min_dwell_s": ("shortest dwell before modes are identified", "s", (0.5, 3600.0)),
    "warn_margin": ("flutter margin 1 - q/q_f below which the level is WARN", "1", (-1.0, 1.0)),
    "error_margin": ("flutter margin 1 - q/q_f below which the level is ERROR", "1", (-1.0, 1.0)),
    "dropout_timeout_s": ("a topic silent this long in sample time is a dropout event", "s",
                          (0.001, 60.0)),
    "speed_tolerance_mps": ("a speed this far from the dwell's mean starts a new dwell", "m/s",
                            (0.001, 100.0)),
    "time_jump_s": ("a stamp this far behind the newest is a time jump (reset)", "s", (0.001, 1e6)),
    "speed_window_s": ("the current speed is the median over this span", "s", (0.001, 60.0)),
    "analysis_rate_hz": ("rate the samples are averaged to before identification", "Hz",
                         (1.0, 10000.0)),
    "block_rows": ("SSI-cov block rows (Hankel matrix depth)", "1", (2, 1000)),
    "model_orders": ("SSI-cov model orders tried (stabilisation diagram), even numbers", "1", (2, 400)),
    "n_segments": ("segments of the jackknife damping std", "1", (2, 100)),
    "use_acceleration": ("also use the accelerometer as an output channel", "", None),
    "model_update": ("refit c_a and c_h of the model after each finished dwell", "", None),
    "flutter_predictor": ("flutter prediction method ('auto': the narrower validated band)", "", None),
    "lco_window_s": ("recent span used to measure the oscillation amplitude", "s", (0.1, 3600.0)),
    "lco_min_pitch_amplitude_rad": ("smallest pitch amplitude counted as an LCO", "rad", (1e-9, 10.0)),
    "lco_max_envelope_cv": ("largest envelope std/mean of a periodic oscillation", "1", (1e-6, 10.0)),
    "lco_max_growth_rate_per_s": ("fastest RMS decay of a self-sustained oscillation", "1/s",
                                  (1e-9, 100.0)),
    "lco_min_damping": ("an oscillation whose least-damped mode has a damping ratio above this "
                        "(and above 1.5 std) is a stable mode's random response, not an LCO", "1", (0.0, 1.0)),
    "final_identification": ("analyse each finished dwell as analyse does (estimation.dwell_analysis)", "", None),
    "lco_calibration_max_growth_per_s": ("calibrate the normal form on the measured LCO only when its "
                                         "RMS changes slower than this (a steady cycle)", "1/s", (1e-9, 100.0)),
    "lco_min_growth_rate_per_s": ("an oscillation whose RMS grows faster than this is self-excited "
                                  "(LCO onset)", "1/s", (1e-9, 100.0)),
    "lco_max_damping": ("one not growing is an LCO only if the dwell's least-damped identified mode "
                        "has a damping ratio at most this", "1", (0.0, 0.999)),
}
#: String parameters and their allowed values.
_CHOICES = {"flutter_predictor": ("auto", "zimmerman-weissenburger", "damping-extrapolation")}


def _config_specs() -> tuple[ParamSpec, ...]:
    """One ROS parameter per EstimatorConfig field, same name and default."""
    out = []
    for f in dataclasses.fields(EstimatorConfig):
        default = list(f.default) if isinstance(f.default, tuple) else f.default
        text, unit, limits = _CONFIG_DOC.get(f.name, (f"EstimatorConfig.{f.name} (docs/estimation.md)",
                                                       "", None))
        out.append(ParamSpec(f.name, default, text, unit, limits, read_only=f.name not in LIVE,
                             choices=_CHOICES.get(f.name, ())))
    return tuple(out)


SPECS: tuple[ParamSpec, ...] = (
    ParamSpec("rig_config", "abdelkefi2013.yaml", "rig model for the model-based margin and "
              "the LCO prediction: a path or a file name in config/; empty: data only"),
    # 3 s: after a stall of this node (SIGSTOP, swap), Fast DDS repairs a reliable stream's
    # lost packets only at the writer's next heartbeat, seconds later (1 s was too short).
    ParamSpec("max_wait_s", 3.0, "an update does not wait for a stream that has been silent "
              "this long (wall time) while the encoder ran on as long (x time_factor, sample time), so a "
              "dead sensor cannot stall the estimator", "s", (0.0, 60.0)),
    ParamSpec("diagnostics_period_s", 0.25, "republish /diagnostics this often (wall time)",
              "s", (0.01, 0.5)),
    ParamSpec("time_factor", 1.0, "simulated seconds per wall second of the data source "
              "(scales the freshness deadlines)", "1", (0.01, 100.0)),
    ParamSpec("stale_periods", 5.0, "an input topic is stale (WARN) after this many of its "
              "sample periods without data, scaled by 1/time_factor", "1", (1.0, 1e6)),
    ParamSpec("stale_min_s", 0.5, "shortest freshness deadline (wall time): DDS and the "
              "executor deliver in bursts of a few ms", "s", (0.0, 10.0)),
    ParamSpec("stale_error_s", 3.0, "an input topic silent this long (wall time) is ERROR",
              "s", (0.1, 3600.0)),
) + _config_specs()


#: Live glitch filters per position topic (session/quality.py): half-width floors 0.5 rad, 0.1 m.
GLITCH_FILTERS = {PITCH: lambda: StreamingChecker(min_width=0.5, angle=True),
                  PLUNGE: lambda: StreamingChecker(min_width=0.1)}


#: Work item marker of the end of input (see EstimatorNode._finish).
_FINISH = "finish"
# No sample of any stream for this long (wall s): this node or its source was stalled, and
# the silence of a single stream counts only from when input resumed.
RESUME_GAP_S = 0.5


class _Buffer:
    """Samples of one stream in stamp order, handed out up to a time; counts what it refused."""

    def __init__(self, checker: StreamingChecker | None = None) -> None:
        self.checker = checker  # glitch filter (session/quality.py): values far outside the range
        self.t: list[float] = []
        self.v: list[float] = []
        self.latest = -math.inf
        self.period = math.inf  # last stamp spacing seen (s)
        self.nominal_period = math.inf  # smallest spacing seen: the stream's sample period (s)
        self.arrival = -math.inf  # wall time of the last sample (monotonic s)
        self.rejected = {"nan": 0, "out_of_order": 0, "malformed": 0, "range": 0}

    def add(self, t: float, v: float) -> bool:
        """Keep a sample; refuse (and count) a NaN value or a stamp not after the newest."""
        self.arrival = time.monotonic()
        if not (math.isfinite(v) and math.isfinite(t)):
            self.rejected["nan"] += 1
            return False
        if t <= self.latest:
            self.rejected["out_of_order"] += 1
            return False
        if self.checker is not None:
            v = self.checker.take(v)  # an angle that wrapped at 2*pi comes back repaired
            if not math.isfinite(v):
                self.rejected["range"] += 1  # e.g. an encoder stuck at full scale
                return False
        if math.isfinite(self.latest):
            self.period = t - self.latest
            self.nominal_period = min(self.nominal_period, self.period)
        self.latest = t
        self.t.append(t)
        self.v.append(v)
        return True

    def ready(self, T: float) -> bool:
        """All samples with stamp <= T are here (the next one is due after T)."""
        return self.latest + self.period > T + 1e-9 or self.latest >= T

    def take(self, T: float) -> tuple[np.ndarray, np.ndarray]:
        i = bisect_right(self.t, T + 1e-12)
        t, v = np.array(self.t[:i]), np.array(self.v[:i])
        del self.t[:i], self.v[:i]
        return t, v

    def clear(self) -> None:
        self.t.clear()
        self.v.clear()
        self.latest, self.period = -math.inf, math.inf


class _Lag:
    """Queue lag of a stream: how much later than its earliest-delivered sample a sample is
    handled, in wall s (arrival - stamp / time_factor, minus the smallest such offset)."""

    def __init__(self, time_factor: float) -> None:
        self.tf = time_factor
        self.base = math.inf
        self.worst = 0.0  # largest lag since the last report (s)

    def sample(self, t: float) -> None:
        offset = time.monotonic() - t / self.tf
        self.base = min(self.base, offset)
        self.worst = max(self.worst, offset - self.base)

    def report(self) -> float:
        worst, self.worst = self.worst, 0.0
        return worst

    def reset(self) -> None:
        self.base = math.inf


class EstimatorNode(Node):
    """Feeds the core estimator in sample-time order and publishes its estimates."""

    def __init__(self) -> None:
        super().__init__("estimator")
        v = declare(self, SPECS)
        fields = {f.name for f in dataclasses.fields(EstimatorConfig)}
        cfg = {k: (tuple(x) if isinstance(x, list) else x) for k, x in v.items() if k in fields}
        self.config = EstimatorConfig(**cfg)
        params = load_parameters(v["rig_config"]) if v["rig_config"] else None
        self.period = float(self.config.update_period_s)
        # The core skips an update less than update_period_s after the last; boundaries
        # n * period computed in floating point may fall short of that by an ulp.
        core_cfg = dataclasses.replace(self.config, update_period_s=self.period * (1 - 1e-6))
        self.est = OnlineEstimator(params, core_cfg)
        self.max_wait = float(v["max_wait_s"])
        self.time_factor = float(v["time_factor"])
        self.stale_periods, self.stale_min = float(v["stale_periods"]), float(v["stale_min_s"])
        self.stale_error = float(v["stale_error_s"])
        # Position channels get a glitch filter; its width exceeds any real motion from rest.
        self.buffers = {topic: _Buffer(GLITCH_FILTERS[topic]() if topic in GLITCH_FILTERS else None)
                        for topic in interface.SENSORS}
        self._adders = {PITCH: self.est.add_pitch, PLUNGE: self.est.add_plunge,
                        ACCEL: self.est.add_acceleration, SPEED: self.est.add_speed}
        self.lag = _Lag(self.time_factor)
        self._masked_seen: dict[tuple[str, str], int] = {}
        self._first_arrival = math.inf  # wall time (monotonic s) of the first sample of any stream
        self._first_stamp = math.inf  # its stamp (sample s)
        self._last_any = -math.inf  # wall time of the newest sample of any stream
        self._resumed = -math.inf  # wall time input resumed after a gap of every stream
        self.next_T: float | None = None
        self.last_estimate = None
        self.estimates = 0
        self.failures = 0
        self.update_ms = float("nan")  # wall time of the last core update (ms)
        self._started = time.monotonic()
        self.queued = self.done = 0  # boundaries handed to / done by the core
        self.done_T = -math.inf  # the newest boundary done (s)
        self._work: queue.Queue = queue.Queue()
        self._busy = False
        self._idle_logged = False
        self._closed = False
        self._worker = threading.Thread(target=self._work_loop, name="estimator-core", daemon=True)
        self.pub_estimate = self.create_publisher(DiagnosticArray, ESTIMATE, ESTIMATE_QOS)
        self.pub_diag = self.create_publisher(DiagnosticArray, interface.DIAGNOSTICS, CONTROL_QOS)
        self.add_on_set_parameters_callback(self._on_set_parameters)
        self.create_timer(float(v["diagnostics_period_s"]), self._on_timer)
        self._worker.start()
        self._subscribe()
        self.get_logger().info(f"ready: estimates every {self.period:g} s of sample time on "
                               f"{ESTIMATE}, freshness deadlines x{self.stale_periods:g} periods "
                               f"(>= {self.stale_min:g} s wall), ERROR after {self.stale_error:g} s")

    def _subscribe(self) -> None:
        """One raw subscription per sensor topic: the stamp and the one value the estimator
        uses are read straight from the CDR bytes (bags.cdr.FieldReader), at a fraction of
        the cost of deserialising each 1 kHz message into Python objects."""
        for topic, field in {PITCH: "position", PLUNGE: "position", ACCEL: "linear_acceleration.z",
                             SPEED: "twist.linear.x"}.items():
            msgtype = interface.SENSORS[topic].type
            self.create_subscription(resolve_ros_type(msgtype), topic,
                                     self._reader(topic, FieldReader(msgtype, field)), DATA_SUB_QOS, raw=True)

    def _reader(self, topic: str, reader: FieldReader):
        def callback(data: bytes) -> None:
            try:
                t_ns, value = reader.read(data)
            except CdrLayoutError:  # a hostile or broken publisher
                self.buffers[topic].rejected["malformed"] += 1
                return
            self._on_sample(topic, t_ns * 1e-9, value)
        return callback

    # -- parameters -----------------------------------------------------------------
    def _on_set_parameters(self, changes):
        updates = {p.name: p.value for p in changes if p.name in LIVE}
        if not updates:
            return accept()
        try:
            new = dataclasses.replace(self.config, **updates)
        except ParameterError as exc:
            return refuse(str(exc))
        self.config = new
        self.est.config = dataclasses.replace(self.est.config, **updates)
        return accept()

    # -- data -----------------------------------------------------------------------
    def _on_sample(self, topic: str, t: float, value: float) -> None:
        buf = self.buffers[topic]
        arrived = time.monotonic()
        if arrived - self._last_any > RESUME_GAP_S:
            self._resumed = arrived  # this node (or the whole source) was stalled
        self._last_any = arrived
        if self._first_arrival == math.inf:
            self._first_arrival, self._first_stamp = time.monotonic(), t
        if t < buf.latest - self.config.time_jump_s:
            # A new session or a replay from the start: begin again on the new time base.
            for b in self.buffers.values():
                b.clear()
            self.next_T = None
            self.lag.reset()
            self._first_arrival, self._first_stamp = time.monotonic(), t
        if not buf.add(t, value):
            return
        if topic == PITCH:
            self.lag.sample(t)
            if self.next_T is None:
                self.next_T = (math.floor(t / self.period) + 1) * self.period
        if self.next_T is not None and self.buffers[PITCH].latest >= self.next_T:
            self._maybe_update()

    def _waited_for(self, b: _Buffer, T: float, now: float) -> bool:
        """Stream ``b`` has all its samples up to T, or it has gone silent: no sample for
        max_wait_s of wall time AND the encoder has run max_wait_s x time_factor of sample
        time past it (a stream that has sent nothing yet counts from the first sample of
        any stream: DDS may deliver one topic's first messages after another's). The
        sample-time half matters when this node itself was stalled (a busy machine, a long
        update holding the GIL): then every stream looks silent by the wall clock, but the
        messages are queued and arrive in step with the encoder's once it runs again. The
        wall silence counts from when input resumed after a gap of every stream: after
        a stall, DDS repairs the packets lost in the socket buffer a stream at a time, and
        a low-rate stream's repair can come a second or more after the encoder's."""
        if b.ready(T):
            return True
        since = max(b.arrival if b.latest > -math.inf else self._first_arrival, self._resumed)
        ahead = self.buffers[PITCH].latest - (b.latest if b.latest > -math.inf else self._first_stamp)
        return now - since > self.max_wait and ahead > self.max_wait * self.time_factor

    def _maybe_update(self) -> None:
        enc = self.buffers[PITCH]
        now = time.monotonic()
        while self.next_T is not None and enc.latest >= self.next_T:
            T = self.next_T
            if not all(self._waited_for(b, T, now) for b in self.buffers.values()):
                return  # wait for the slower streams (they arrive in their own order)
            self._work.put((T, {topic: b.take(T) for topic, b in self.buffers.items()}))
            self.queued += 1
            self.next_T = T + self.period

    def _work_loop(self) -> None:
        """The worker thread: core updates in boundary order, until None is queued."""
        while (item := self._work.get()) is not None:
            if item[0] == _FINISH:
                self._finish(*item[1:])
                continue
            self._busy = True
            try:
                self._update(*item)
            except Exception as exc:  # noqa: BLE001 - the worker must outlive any one update
                self.failures += 1
                self.get_logger().error(f"t = {item[0]:.2f} s: {type(exc).__name__}: {exc}")
            finally:
                self.done_T, self.done = item[0], self.done + 1
                self._busy = False

    def _update(self, T: float, samples: dict[str, tuple[np.ndarray, np.ndarray]]) -> None:
        for topic, (t, v) in samples.items():
            if t.size:
                self._adders[topic](t, v)
        t0 = time.perf_counter()
        try:
            estimate = self.est.update(T)
        except Exception as exc:  # a failed estimate must not take the node down
            self.failures += 1
            self.get_logger().error(f"t = {T:.2f} s: estimator update failed: {type(exc).__name__}: {exc}")
            return
        self.update_ms = 1e3 * (time.perf_counter() - t0)
        if estimate is not None and not self._closed:
            try:
                self._publish(estimate, T)
            except Exception:  # noqa: BLE001 - the context went down under us (SIGINT)
                if not self._closed:
                    raise

    def _finish(self, end: float, samples: dict[str, tuple[np.ndarray, np.ndarray]]) -> None:
        """End of input (worker thread): hand the core the samples after the last boundary,
        close the last dwell (OnlineEstimator.finish: the answer of ``analyse``), publish
        that final estimate, then log ``idle`` (the session runner waits for that line)."""
        self._busy = True
        try:
            for topic, (t, v) in samples.items():
                if t.size:
                    self._adders[topic](t, v)
            if math.isfinite(end) and not self._closed:
                self._publish(self.est.finish(end), end)
        except Exception as exc:  # noqa: BLE001 - the idle line must still come
            self.failures += 1
            self.get_logger().error(f"t = {end:.2f} s: final estimate failed: {type(exc).__name__}: {exc}")
        finally:
            self._busy = False
        self.done_T = max(self.done_T, end)
        self.get_logger().info(f"idle: inputs silent, {self.estimates} estimates published, "
                               f"up to t = {self.done_T:.3f} s")

    # -- outputs --------------------------------------------------------------------
    def _publish(self, e, T: float) -> None:
        self.last_estimate = e
        self.estimates += 1
        self.pub_estimate.publish(interface.estimate_to_message(e))
        self._publish_diagnostics()
        for ev in e.events:
            self.get_logger().info(f"t = {T:.2f} s: event {ev}")

    def backlog_s(self) -> float:
        """Sample time handed to the core and not processed yet (s)."""
        return (self.queued - self.done) * self.period

    def deadline_s(self, buf: _Buffer) -> float:
        """Wall seconds without data after which a stream is stale."""
        return max(self.stale_min, self.stale_periods * buf.nominal_period / self.time_factor)

    def freshness(self) -> tuple[str, list[str], dict[str, float]]:
        """Level from the input ages (OK / WARN / ERROR, STALE before any data), the stale
        topics described for the operator, and each topic's age (wall s)."""
        now = time.monotonic()
        if all(b.arrival == -math.inf for b in self.buffers.values()):
            return STALE, ["waiting for sensor data"], {}
        level, notes, ages = OK, [], {}
        for topic, b in self.buffers.items():
            since = b.arrival if b.arrival > -math.inf else self._started
            age = ages[topic] = now - since
            deadline = self.deadline_s(b) if math.isfinite(b.nominal_period) else self.stale_min
            if age > self.stale_error:
                level = ERROR
            elif age > deadline:
                level = interface.worst(level, WARN)
            else:
                continue
            notes.append(f"{topic} is {age:.2f} s old (deadline {deadline:.2f} s)")
        return level, notes, ages

    def _status(self) -> DiagnosticStatus:
        fresh, notes, ages = self.freshness()
        e = self.last_estimate
        st = DiagnosticStatus(name=STATUS_NAME, hardware_id=interface.HARDWARE_ID)
        if fresh == STALE or (e is None and fresh == OK):
            st.level = bytes([interface.level_code(STALE)])
            st.message = notes[0] if notes else "waiting for the first estimate"
        elif fresh != OK:
            held = f"; holding the estimate of t = {e.stamp_s:.2f} s" if e is not None else ""
            worst = interface.worst(fresh, e.level) if e is not None else fresh
            st.level = bytes([interface.level_code(worst)])
            st.message = "stale input: " + ", ".join(notes) + held
        else:
            st.level = bytes([interface.level_code(e.level)])
            st.message = e.message or e.level
        masked = self._newly_masked()
        if masked:  # invalid samples since the last status: say so, at least WARN
            st.level = bytes([max(st.level[0], interface.level_code(WARN))])
            st.message += "; invalid samples masked: " + ", ".join(masked)
        clipped = [f"{topic} ({b.checker.at_rail} of the last {b.checker.recent} samples)"
                   for topic, b in self.buffers.items() if b.checker is not None and b.checker.at_rail]
        if clipped:  # a sensor at its rail: its LCO amplitude is fitted to the samples off it
            st.level = bytes([max(st.level[0], interface.level_code(WARN))])
            st.message += ("; at its rail (clipped): " + ", ".join(clipped)
                           + ": the LCO amplitude is fitted to the samples off the rail (null when too few)")
        st.values = self._status_values(e, fresh != OK, ages)
        return st

    def _newly_masked(self) -> list[str]:
        """'topic: n kind' for each count of refused samples that grew since the last call."""
        notes = []
        for topic, b in self.buffers.items():
            for kind, n in b.rejected.items():
                seen = self._masked_seen.get((topic, kind), 0)
                if n > seen:
                    notes.append(f"{topic}: {n - seen} {kind.replace('_', '-')}")
                self._masked_seen[(topic, kind)] = n
        return notes

    def _status_values(self, e, stale: bool, ages: dict[str, float]) -> list[KeyValue]:
        keys: dict[str, float | str] = {}
        if e is not None:
            for k in ("flutter_margin", "speed_mps", "predicted_flutter_speed_mps",
                      "predicted_flutter_speed_low_mps", "predicted_flutter_speed_high_mps",
                      "model_flutter_speed_mps", "lco_predicted_pitch_amplitude_rad",
                      "lco_measured_pitch_amplitude_rad"):
                keys[k] = getattr(e, k)
            keys["estimate_stamp_s"] = e.stamp_s
            keys["lco_onset"] = str(bool(e.lco_onset)).lower()
            if e.events:
                keys["events"] = ",".join(e.events)
        keys["stale"] = str(bool(stale)).lower()
        keys.update(warn_margin=self.config.warn_margin, error_margin=self.config.error_margin,
                    update_ms=self.update_ms, queue_lag_s=self.lag.report(), backlog_s=self.backlog_s(),
                    estimates=self.estimates, update_failures=self.failures)
        for topic, b in self.buffers.items():
            if topic in ages:
                keys[f"{topic} age_s"] = ages[topic]
            for kind, n in b.rejected.items():
                keys[f"{topic} {kind}_samples"] = n
            if b.checker is not None and b.checker.angle:
                keys[f"{topic} unwrapped_samples"] = b.checker.wrapped  # repaired, not refused
            if b.checker is not None:
                keys[f"{topic} at_rail_samples"] = b.checker.at_rail  # kept; clipped readings
        return [KeyValue(key=k, value=x if isinstance(x, str) else f"{float(x):.6g}")
                for k, x in keys.items()]

    def _publish_diagnostics(self) -> None:
        if self._closed:
            return
        msg = DiagnosticArray(status=[self._status()])
        # stamped now (the node's clock: wall, or /clock with use_sim_time), not with the
        # last estimate's time, so a stale status does not look old itself
        msg.header.stamp = self.get_clock().now().to_msg()
        msg.header.frame_id = interface.FRAME_ID
        self.pub_diag.publish(msg)

    def _on_timer(self) -> None:
        self._publish_diagnostics()
        self._log_when_idle()

    def _log_when_idle(self) -> None:
        """Once per silence of every input, when the backlog is done: queue the final
        estimate (:meth:`_finish`, which then logs ``idle``). A single stream dropping
        out, or a short stall, is not the end of the input: the dwell stays open."""
        fresh, _, _ = self.freshness()
        if fresh == OK:
            self._idle_logged = False
        elif (fresh != STALE and not self._idle_logged and self._all_silent()
              and not self._busy and self._work.empty()):
            self._idle_logged = True
            end = max(b.latest for b in self.buffers.values())
            self._work.put((_FINISH, end, {topic: b.take(math.inf) for topic, b in self.buffers.items()}))

    def _all_silent(self) -> bool:
        """Every stream that has sent data has been silent for ``stale_error_s`` (wall s):
        the end of the input, not a stall of a loaded machine (that would close a dwell
        in its middle)."""
        now = time.monotonic()
        seen = [b for b in self.buffers.values() if b.arrival > -math.inf]
        return bool(seen) and all(now - b.arrival > self.stale_error for b in seen)

    def close(self) -> None:
        """Stop the worker (an update in progress may finish within 5 s, then it is left)."""
        self._closed = True
        try:  # the backlog is dropped: nothing can publish it now
            while True:
                self._work.get_nowait()
        except queue.Empty:
            pass
        self._work.put(None)
        self._worker.join(timeout=5.0)


def main(args: list[str] | None = None) -> int:
    argv = parse_cli(args, "estimator", __doc__.split("\n\n")[0], SPECS)
    return guarded_main(lambda: run_node(EstimatorNode, argv, events_executor=True))


if __name__ == "__main__":
    raise SystemExit(main())
