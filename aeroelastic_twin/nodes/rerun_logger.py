"""``rerun_logger`` node: everything the twin publishes, logged to Rerun.

Headless by default: writes a .rrd file (``output``). ``connect_url`` streams to a viewer
instead (e.g. rerun+http://127.0.0.1:9876/proxy); ``serve`` hosts a gRPC server on
``serve_address`` (default 127.0.0.1; rerun_io explains why the rerun executable is used);
the server ends with the node, and a taken port is an error naming it.
Samples are buffered and logged with send_columns, one chunk per entity at least every
``flush_period_s`` (default: 0.5 s when streaming, 30 s into a file, so that a file holds
large chunks); the phase portrait (last second of pitch, every ``phase_decimation``-th
sample) is logged every 0.5 s and the model's eigenvalues whenever the airspeed changes by
``eigen_speed_step_mps``. The estimate is read from ``estimator/estimate`` by
``interface.estimate_from_message``.
Entities: rerun_io.SCALARS, EIGENVALUES, PHASE_PORTRAIT (docs/interfaces.md).

/diagnostics: status ``aeroelastic_twin: rerun logger`` every ``diagnostics_period_s``:
encoder samples received, rows and chunks logged (a file's rows come in 30 s batches), where
to, malformed messages dropped, the wall age of the newest encoder sample; WARN when the
encoder's samples stopped for ``stale_after_s`` after the first (the recording then has a
gap the viewer shows as a flat line) or messages were dropped since the last status.
"""
from __future__ import annotations

import time
from collections import deque
from pathlib import Path

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import TwistStamped
from rclpy.node import Node
from sensor_msgs.msg import Imu, JointState

from aeroelastic_twin import interface
from aeroelastic_twin.interface import ACCEL, ESTIMATE, PITCH, PLUNGE, SPEED
from aeroelastic_twin.nodes.ros_common import (
    CONTROL_QOS,
    DATA_SUB_QOS,
    ParamSpec,
    declare,
    guarded_main,
    parse_cli,
    run_node,
    stamp_ns,
)
from aeroelastic_twin.physics.flutter import eigenvalues
from aeroelastic_twin.physics.model import AeroelasticModel
from aeroelastic_twin.physics.parameters import load_parameters
from aeroelastic_twin.viz import rerun_io

SPECS: tuple[ParamSpec, ...] = (
    ParamSpec("output", "session.rrd", "recording file written when neither connect_url nor "
              "serve is given (refused if it exists)"),
    ParamSpec("connect_url", "", "stream to this viewer/server URL instead of a file"),
    ParamSpec("serve", False, "host a gRPC server for viewers instead of a file"),
    ParamSpec("serve_address", "127.0.0.1", "address the server binds (0.0.0.0 only if you "
              "mean every interface)"),
    ParamSpec("serve_port", 9876, "TCP port of the gRPC server (refused if taken)", "1", (1, 65535)),
    ParamSpec("rig_config", "abdelkefi2013.yaml", "rig model for the eigenvalue view: a path or a "
              "file name in config/; empty: no eigenvalues"),
    ParamSpec("flush_period_s", 0.0, "log each entity's buffered samples at least this often "
              "(wall time); 0: 0.5 s when streaming, 30 s into a file", "s", (0.0, 3600.0)),
    ParamSpec("phase_decimation", 10, "phase portrait: every n-th encoder sample", "1", (1, 1000)),
    ParamSpec("eigen_speed_step_mps", 0.05, "log eigenvalues when U moved this much", "m/s",
              (0.0, 100.0)),
    ParamSpec("diagnostics_period_s", 1.0, "publish the logger's status on /diagnostics this "
              "often (wall time)", "s", (0.05, 60.0)),
    ParamSpec("stale_after_s", 2.0, "the status turns WARN when no encoder sample came for this "
              "long (wall time) after the first", "s", (0.1, 3600.0)),
)

#: Name of the logger's status on /diagnostics.
DIAG_NAME = "aeroelastic_twin: rerun logger"

#: Estimate fields -> entity
_ESTIMATE_ENTITIES = {
    "flutter_margin": "estimator/flutter_margin",
    "predicted_flutter_speed_mps": "estimator/flutter_speed/predicted",
    "predicted_flutter_speed_low_mps": "estimator/flutter_speed/low",
    "predicted_flutter_speed_high_mps": "estimator/flutter_speed/high",
    "model_flutter_speed_mps": "estimator/flutter_speed/model",
    "lco_predicted_pitch_amplitude_rad": "estimator/lco/pitch_predicted",
    "lco_measured_pitch_amplitude_rad": "estimator/lco/pitch_measured",
}


class RerunLoggerNode(Node):
    """Subscribes to the sensor and estimator topics and logs them in column batches."""

    def __init__(self) -> None:
        super().__init__("rerun_logger")
        v = declare(self, SPECS)
        out = None
        if not v["connect_url"] and not v["serve"]:
            out = Path(v["output"])
            if out.exists():
                raise FileExistsError(f"output {out} exists already; not writing over it")
        latency = float(v["flush_period_s"]) or (30.0 if out is not None else 0.5)
        self._closed = True  # until the recording is open: close() has nothing to do
        self.rec, self._server = rerun_io.open_recording(
            out, connect_url=v["connect_url"], serve_address=v["serve_address"] if v["serve"] else "",
            serve_port=int(v["serve_port"]), latency_s=latency)
        self._closed = False
        self.batch = rerun_io.ColumnBatcher(self.rec, max_latency_s=latency)
        self.model = AeroelasticModel(load_parameters(v["rig_config"])) if v["rig_config"] else None
        self._phase = deque(maxlen=max(1, int(1000 / int(v["phase_decimation"]))))
        self._phase_n = 0
        self._dec = int(v["phase_decimation"])
        self._eig_step = float(v["eigen_speed_step_mps"])
        self._eig_U: float | None = None
        self._last_t = 0.0
        self.rejected = 0  # malformed messages dropped
        self.points_frames = {rerun_io.EIGENVALUES: 0, rerun_io.PHASE_PORTRAIT: 0}
        for msg_type, topic, callback in ((JointState, PITCH, self._on_pitch),
                                          (JointState, PLUNGE, self._on_plunge),
                                          (Imu, ACCEL, self._on_accel),
                                          (TwistStamped, SPEED, self._on_speed),
                                          (DiagnosticArray, ESTIMATE, self._on_estimate)):
            # VOLATILE on every topic, the estimate too: a viewer takes any publisher's live
            # stream (a TRANSIENT_LOCAL subscription would not match a volatile one).
            self.create_subscription(msg_type, topic, self._guard(callback), DATA_SUB_QOS)
        self.create_timer(0.5, self._flush)
        self._target = str(out or v["connect_url"] or f"{v['serve_address']}:{v['serve_port']}")
        self._stale_after = float(v["stale_after_s"])
        self._pitch_arrival: float | None = None  # monotonic wall time of the newest encoder sample
        self.pitch_received = 0
        self._rejected_seen = 0
        self._pub_diag = self.create_publisher(DiagnosticArray, interface.DIAGNOSTICS, CONTROL_QOS)
        self.create_timer(float(v["diagnostics_period_s"]), self._publish_diagnostics)
        self.get_logger().info(f"logging to {self._target}")

    def _guard(self, callback):
        """A malformed message from any peer is counted and dropped, never fatal."""
        def guarded(msg) -> None:
            try:
                callback(msg)
            except (IndexError, TypeError, ValueError, AttributeError):
                self.rejected += 1
        return guarded

    def _on_pitch(self, m: JointState) -> None:
        t = stamp_ns(m.header.stamp) * 1e-9
        self.batch.add("sensors/pitch/alpha", t, m.position[0])
        self._phase_n += 1
        if self._phase_n % self._dec == 0:
            self._phase.append((m.position[0], m.velocity[0]))
        self._last_t = t
        self._pitch_arrival = time.monotonic()
        self.pitch_received += 1

    def _on_plunge(self, m: JointState) -> None:
        self.batch.add("sensors/plunge/h", stamp_ns(m.header.stamp) * 1e-9, m.position[0])

    def _on_accel(self, m: Imu) -> None:
        self.batch.add("sensors/accel/h_ddot", stamp_ns(m.header.stamp) * 1e-9, m.linear_acceleration.z)

    def _on_speed(self, m: TwistStamped) -> None:
        t = stamp_ns(m.header.stamp) * 1e-9
        U = m.twist.linear.x
        self.batch.add("sensors/airspeed", t, U)
        if (self.model is not None and np.isfinite(U)
                and (self._eig_U is None or abs(U - self._eig_U) >= self._eig_step)):
            self._eig_U = U
            lam = eigenvalues(self.model, U)
            rerun_io.log_points(self.rec, rerun_io.EIGENVALUES, t, np.column_stack([lam.real, lam.imag]))
            self.points_frames[rerun_io.EIGENVALUES] += 1

    def _on_estimate(self, m: DiagnosticArray) -> None:
        e = interface.estimate_from_message(m)
        for name, entity in _ESTIMATE_ENTITIES.items():
            x = float(getattr(e, name))
            if np.isfinite(x):
                self.batch.add(entity, e.stamp_s, x)

    def status(self) -> tuple[int, str, dict[str, str]]:
        """(DiagnosticStatus level, message, values) of the logger now."""
        age = time.monotonic() - self._pitch_arrival if self._pitch_arrival is not None else float("nan")
        rows = sum(self.batch.rows.values())
        values = {"output": self._target, "encoder_samples": str(self.pitch_received), "rows_logged": str(rows),
                  "scalar_chunks": str(self.batch.chunks), "malformed_dropped": str(self.rejected),
                  "encoder_age_s": f"{age:.3g}"}
        notes = []
        if age > self._stale_after:
            notes.append(f"no encoder/pitch samples for {age:.1f} s (the recording has a gap)")
        if self.rejected > self._rejected_seen:
            notes.append(f"{self.rejected - self._rejected_seen} malformed messages dropped")
        self._rejected_seen = self.rejected
        level = DiagnosticStatus.WARN if notes else DiagnosticStatus.OK
        return level, "; ".join(notes) or (f"logging to {self._target}: {self.pitch_received} encoder samples "
                                           f"received, {rows} rows logged"), values

    def _publish_diagnostics(self) -> None:
        if self._closed:
            return
        level, message, values = self.status()
        st = DiagnosticStatus(level=level, name=DIAG_NAME, hardware_id=interface.HARDWARE_ID, message=message,
                              values=[KeyValue(key=k, value=v) for k, v in values.items()])
        msg = DiagnosticArray(status=[st])
        msg.header.stamp = self.get_clock().now().to_msg()
        msg.header.frame_id = interface.FRAME_ID
        self._pub_diag.publish(msg)

    def _flush(self, force: bool = False) -> None:
        if self._closed:
            return
        self.batch.flush(force)
        if self._phase:
            rerun_io.log_points(self.rec, rerun_io.PHASE_PORTRAIT, self._last_t, np.array(self._phase))
            self.points_frames[rerun_io.PHASE_PORTRAIT] += 1

    def close(self) -> None:
        if self._closed:
            return
        try:
            self._flush(force=True)
            self.rec.flush()
            self.rec.disconnect()
        finally:
            self._closed = True
            rerun_io.stop_server(self._server)
        rows = ", ".join(f"{k}: {n}" for k, n in self.batch.rows.items())
        print(f"[rerun_logger] closed: {self.batch.chunks} scalar chunks, rows {rows}, "
              f"{self.rejected} malformed messages dropped", flush=True)


def main(args: list[str] | None = None) -> int:
    argv = parse_cli(args, "rerun_logger", __doc__.split("\n\n")[0], SPECS)
    return guarded_main(lambda: run_node(RerunLoggerNode, argv, events_executor=True))


if __name__ == "__main__":
    raise SystemExit(main())
