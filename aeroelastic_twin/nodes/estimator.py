"""``estimator`` node: live flutter margin and LCO prediction, a shell around
:class:`aeroelastic_twin.estimation.online.OnlineEstimator`.

Samples are buffered per topic and handed to the estimator in sample-time order: at each
boundary T = n * update_period_s, once every sensor stream has delivered its samples up
to T (a stream silent for ``max_wait_s`` of wall time is not waited for), the
samples with stamps <= T are added and ``update(T)`` is called. So the outputs depend on
the samples only, not on when they arrived: a replayed bag gives the live run's outputs.

Outputs (stamp = T, the newest sample time processed; docs/interfaces.md):
``estimator/flutter_margin``, ``estimator/predicted_flutter_speed`` (std_msgs/Float64),
``estimator/state`` (std_msgs/Float64MultiArray, layout ``ros_common.ESTIMATE_LAYOUT``),
``/diagnostics`` (diagnostic_msgs/DiagnosticArray) at every estimate and every
``diagnostics_period_s`` of wall time.
"""
from __future__ import annotations

import dataclasses
import math
import time
from bisect import bisect_right

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import TwistStamped
from rclpy.node import Node
from sensor_msgs.msg import Imu, JointState
from std_msgs.msg import Float64, Float64MultiArray, MultiArrayDimension

from aeroelastic_twin.errors import ParameterError
from aeroelastic_twin.estimation.online import EstimatorConfig, OnlineEstimator
from aeroelastic_twin.nodes.ros_common import (
    CONTROL_QOS,
    DATA_QOS,
    DATA_SUB_QOS,
    ParamSpec,
    accept,
    declare,
    guarded_main,
    parse_cli,
    refuse,
    run_node,
    stamp,
    stamp_ns,
)
from aeroelastic_twin.physics.parameters import load_parameters

LEVEL_CODES = {"OK": DiagnosticStatus.OK, "WARN": DiagnosticStatus.WARN,
               "ERROR": DiagnosticStatus.ERROR}
#: Settable while running (the rest of EstimatorConfig is fixed at start).
LIVE = ("warn_margin", "error_margin")


def _config_specs() -> tuple[ParamSpec, ...]:
    """One ROS parameter per EstimatorConfig field, same name and default."""
    doc = {"warn_margin": "flutter margin below which /diagnostics is WARN",
           "error_margin": "flutter margin below which /diagnostics is ERROR"}
    out = []
    for f in dataclasses.fields(EstimatorConfig):
        default = f.default
        if isinstance(default, tuple):
            default = list(default)
        limits = (-1.0, 1.0) if f.name in LIVE else None
        out.append(ParamSpec(f.name, default, doc.get(f.name, f"EstimatorConfig.{f.name} "
                                                               "(see aeroelastic_twin/online.py)"),
                             "1" if f.name in LIVE else "", limits, read_only=f.name not in LIVE))
    return tuple(out)


SPECS: tuple[ParamSpec, ...] = (
    ParamSpec("rig_config", "abdelkefi2013.yaml", "rig model for the model-based margin and "
              "the LCO prediction: a path or a file name in config/; empty: data only"),
    ParamSpec("max_wait_s", 1.0, "an update does not wait for a stream that has been silent "
              "this long (wall time), so a dead sensor cannot stall the estimator", "s", (0.0, 60.0)),
    ParamSpec("diagnostics_period_s", 0.25, "republish /diagnostics this often (wall time)",
              "s", (0.01, 0.5)),
) + _config_specs()


class _Buffer:
    """Samples of one stream in arrival (= stamp) order, handed out up to a time."""

    def __init__(self) -> None:
        self.t: list[float] = []
        self.v: list[float] = []
        self.latest = -math.inf
        self.period = math.inf  # last stamp spacing seen (s)
        self.arrival = -math.inf  # wall time of the last sample (monotonic s)

    def add(self, t: float, v: float) -> None:
        self.arrival = time.monotonic()
        if t > self.latest and math.isfinite(self.latest):
            self.period = t - self.latest
        elif t < self.latest:
            self.period = math.inf
        self.latest = t
        self.t.append(t)
        self.v.append(v)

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
        self.buffers = {"encoder/pitch": _Buffer(), "plunge": _Buffer(),
                        "accelerometer/plunge": _Buffer(), "tunnel/airspeed": _Buffer()}
        self._adders = {"encoder/pitch": self.est.add_pitch, "plunge": self.est.add_plunge,
                        "accelerometer/plunge": self.est.add_acceleration,
                        "tunnel/airspeed": self.est.add_speed}
        self.next_T: float | None = None
        self.last_estimate = None
        self.estimates = 0
        self.failures = 0
        self.update_ms = float("nan")  # wall time of the last core update (ms)

        b = self.buffers
        self.create_subscription(JointState, "encoder/pitch",
                                 lambda m: self._on_sample("encoder/pitch", m.header.stamp, m.position[0]),
                                 DATA_SUB_QOS)
        self.create_subscription(JointState, "plunge",
                                 lambda m: self._on_sample("plunge", m.header.stamp, m.position[0]), DATA_SUB_QOS)
        self.create_subscription(Imu, "accelerometer/plunge",
                                 lambda m: self._on_sample("accelerometer/plunge", m.header.stamp,
                                                           m.linear_acceleration.z), DATA_SUB_QOS)
        self.create_subscription(TwistStamped, "tunnel/airspeed",
                                 lambda m: self._on_sample("tunnel/airspeed", m.header.stamp,
                                                           m.twist.linear.x), DATA_SUB_QOS)
        del b
        self.pub_margin = self.create_publisher(Float64, "estimator/flutter_margin", DATA_QOS)
        self.pub_speed = self.create_publisher(Float64, "estimator/predicted_flutter_speed", DATA_QOS)
        self.pub_state = self.create_publisher(Float64MultiArray, "estimator/state", DATA_QOS)
        self.pub_diag = self.create_publisher(DiagnosticArray, "/diagnostics", CONTROL_QOS)
        self.add_on_set_parameters_callback(self._on_set_parameters)
        self.create_timer(float(v["diagnostics_period_s"]), self._publish_diagnostics)
        self._status = self._waiting_status()
        self._stamp_ns = 0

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
    def _on_sample(self, topic: str, st, value: float) -> None:
        t = stamp_ns(st) * 1e-9
        buf = self.buffers[topic]
        if t < buf.latest - self.config.time_jump_s:
            # A new session or a replay from the start: begin again on the new time base.
            for b in self.buffers.values():
                b.clear()
            self.next_T = None
        buf.add(t, float(value))
        if topic == "encoder/pitch" and self.next_T is None:
            self.next_T = (math.floor(t / self.period) + 1) * self.period
        if self.next_T is not None and self.buffers["encoder/pitch"].latest >= self.next_T:
            self._maybe_update()

    def _maybe_update(self) -> None:
        enc = self.buffers["encoder/pitch"]
        now = time.monotonic()
        while self.next_T is not None and enc.latest >= self.next_T:
            T = self.next_T
            if not all(b.ready(T) or now - b.arrival > self.max_wait
                       for b in self.buffers.values() if b.latest > -math.inf):
                return  # wait for the slower streams (they arrive in their own order)
            for topic, b in self.buffers.items():
                t, v = b.take(T)
                if t.size:
                    self._adders[topic](t, v)
            self.next_T = T + self.period
            t0 = time.perf_counter()
            try:
                estimate = self.est.update(T)
            except Exception as exc:  # a failed estimate must not take the node down
                self.failures += 1
                self.get_logger().error(f"t = {T:.2f} s: estimator update failed: "
                                        f"{type(exc).__name__}: {exc}")
                continue
            self.update_ms = 1e3 * (time.perf_counter() - t0)
            if estimate is not None:
                self._publish(estimate, T)

    # -- outputs --------------------------------------------------------------------
    def _publish(self, e, T: float) -> None:
        self.last_estimate = e
        self.estimates += 1
        self._stamp_ns = int(round(T * 1e9))
        self.pub_margin.publish(Float64(data=float(e.flutter_margin)))
        self.pub_speed.publish(Float64(data=float(e.predicted_flutter_speed_mps)))
        level = {"OK": 0.0, "WARN": 1.0, "ERROR": 2.0}.get(e.level, 2.0)
        row = [e.stamp_s, e.speed_mps, *np.asarray(e.frequencies_hz, float).tolist(),
               *np.asarray(e.damping_ratios, float).tolist(), *np.asarray(e.damping_std, float).tolist(),
               e.flutter_margin, e.predicted_flutter_speed_mps, e.predicted_flutter_speed_low_mps,
               e.predicted_flutter_speed_high_mps, e.model_flutter_speed_mps,
               e.lco_predicted_pitch_amplitude_rad, e.lco_predicted_plunge_amplitude_m,
               e.lco_measured_pitch_amplitude_rad, e.lco_measured_plunge_amplitude_m,
               1.0 if e.lco_onset else 0.0, level]
        msg = Float64MultiArray(data=[float(x) for x in row])
        msg.layout.dim = [MultiArrayDimension(label="estimate", size=len(row), stride=len(row))]
        self.pub_state.publish(msg)
        self._status = self._estimate_status(e)
        self._publish_diagnostics()
        for ev in e.events:
            self.get_logger().info(f"t = {T:.2f} s: event {ev}")

    def _estimate_status(self, e) -> DiagnosticStatus:
        st = DiagnosticStatus(name="aeroelastic_twin: flutter margin", hardware_id="aeroelastic_rig")
        st.level = LEVEL_CODES.get(e.level, DiagnosticStatus.ERROR)
        st.message = e.message or e.level
        keys = {"flutter_margin": e.flutter_margin, "speed_mps": e.speed_mps,
                "predicted_flutter_speed_mps": e.predicted_flutter_speed_mps,
                "predicted_flutter_speed_low_mps": e.predicted_flutter_speed_low_mps,
                "predicted_flutter_speed_high_mps": e.predicted_flutter_speed_high_mps,
                "model_flutter_speed_mps": e.model_flutter_speed_mps,
                "lco_predicted_pitch_amplitude_rad": e.lco_predicted_pitch_amplitude_rad,
                "lco_measured_pitch_amplitude_rad": e.lco_measured_pitch_amplitude_rad,
                "warn_margin": self.config.warn_margin, "error_margin": self.config.error_margin,
                "update_ms": self.update_ms}
        st.values = [KeyValue(key=k, value=f"{float(x):.6g}") for k, x in keys.items()]
        st.values.append(KeyValue(key="lco_onset", value=str(bool(e.lco_onset)).lower()))
        if e.events:
            st.values.append(KeyValue(key="events", value=",".join(e.events)))
        return st

    def _waiting_status(self) -> DiagnosticStatus:
        return DiagnosticStatus(level=DiagnosticStatus.STALE, name="aeroelastic_twin: flutter margin",
                                hardware_id="aeroelastic_rig", message="waiting for sensor data")

    def _publish_diagnostics(self) -> None:
        msg = DiagnosticArray(status=[self._status])
        stamp(msg.header.stamp, self._stamp_ns)
        self.pub_diag.publish(msg)


def main(args: list[str] | None = None) -> int:
    argv = parse_cli(args, "estimator", __doc__.split("\n\n")[0], SPECS)
    return guarded_main(lambda: run_node(EstimatorNode, argv, events_executor=True))


if __name__ == "__main__":
    raise SystemExit(main())
