"""``rerun_logger`` node: everything the twin publishes, logged to Rerun.

Headless by default: writes a .rrd file (``output``). ``connect_url`` streams to a viewer
instead (e.g. rerun+http://127.0.0.1:9876/proxy); ``serve`` hosts a gRPC server on
``serve_address`` (default 127.0.0.1; rerun_io explains why the rerun executable is used).
Samples are buffered and logged with send_columns every ``flush_period_s``; the phase
portrait (last second of pitch, every ``phase_decimation``-th sample) is logged at each
flush and the model's eigenvalues whenever the airspeed changes by ``eigen_speed_step_mps``.
Entities: rerun_io.SCALARS, EIGENVALUES, PHASE_PORTRAIT (docs/interfaces.md).
"""
from __future__ import annotations

from collections import deque

import numpy as np
from geometry_msgs.msg import TwistStamped
from rclpy.node import Node
from sensor_msgs.msg import Imu, JointState
from std_msgs.msg import Float64MultiArray

from aeroelastic_twin.nodes.ros_common import (
    DATA_SUB_QOS,
    ESTIMATE_LAYOUT,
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
    ParamSpec("serve_port", 9876, "gRPC port of the server", "", (1, 65535)),
    ParamSpec("rig_config", "abdelkefi2013.yaml", "rig model for the eigenvalue view"),
    ParamSpec("flush_period_s", 0.5, "log buffered samples this often", "s", (0.01, 10.0)),
    ParamSpec("phase_decimation", 10, "phase portrait: every n-th encoder sample", "", (1, 1000)),
    ParamSpec("eigen_speed_step_mps", 0.05, "log eigenvalues when U moved this much", "m/s",
              (0.0, 100.0)),
)

_IDX = {name: i for i, (name, _) in enumerate(ESTIMATE_LAYOUT)}
#: estimator/state fields -> entity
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
        from pathlib import Path
        out = None
        if not v["connect_url"] and not v["serve"]:
            out = Path(v["output"])
            if out.exists():
                raise FileExistsError(f"output {out} exists already; not writing over it")
        self.rec, self._server = rerun_io.open_recording(
            out, connect_url=v["connect_url"],
            serve_address=v["serve_address"] if v["serve"] else "", serve_port=int(v["serve_port"]))
        self.batch = rerun_io.ColumnBatcher(self.rec)
        self.model = AeroelasticModel(load_parameters(v["rig_config"])) if v["rig_config"] else None
        self._phase = deque(maxlen=max(1, int(1000 / int(v["phase_decimation"]))))
        self._phase_n = 0
        self._dec = int(v["phase_decimation"])
        self._eig_step = float(v["eigen_speed_step_mps"])
        self._eig_U: float | None = None
        self._last_t = 0.0
        self.points_frames = {rerun_io.EIGENVALUES: 0, rerun_io.PHASE_PORTRAIT: 0}
        self.create_subscription(JointState, "encoder/pitch", self._on_pitch, DATA_SUB_QOS)
        self.create_subscription(JointState, "plunge", self._on_plunge, DATA_SUB_QOS)
        self.create_subscription(Imu, "accelerometer/plunge", self._on_accel, DATA_SUB_QOS)
        self.create_subscription(TwistStamped, "tunnel/airspeed", self._on_speed, DATA_SUB_QOS)
        self.create_subscription(Float64MultiArray, "estimator/state", self._on_estimate, DATA_SUB_QOS)
        self.create_timer(float(v["flush_period_s"]), self._flush)
        self._closed = False
        self.get_logger().info(f"logging to {out or v['connect_url'] or v['serve_address']}")

    def _on_pitch(self, m: JointState) -> None:
        t = stamp_ns(m.header.stamp) * 1e-9
        self.batch.add("sensors/pitch/alpha", t, m.position[0])
        self._phase_n += 1
        if self._phase_n % self._dec == 0:
            self._phase.append((m.position[0], m.velocity[0]))
        self._last_t = t

    def _on_plunge(self, m: JointState) -> None:
        self.batch.add("sensors/plunge/h", stamp_ns(m.header.stamp) * 1e-9, m.position[0])

    def _on_accel(self, m: Imu) -> None:
        self.batch.add("sensors/accel/h_ddot", stamp_ns(m.header.stamp) * 1e-9, m.linear_acceleration.z)

    def _on_speed(self, m: TwistStamped) -> None:
        t = stamp_ns(m.header.stamp) * 1e-9
        U = m.twist.linear.x
        self.batch.add("sensors/airspeed", t, U)
        if self.model is not None and (self._eig_U is None or abs(U - self._eig_U) >= self._eig_step):
            self._eig_U = U
            lam = eigenvalues(self.model, U)
            rerun_io.log_points(self.rec, rerun_io.EIGENVALUES, t, np.column_stack([lam.real, lam.imag]))
            self.points_frames[rerun_io.EIGENVALUES] += 1

    def _on_estimate(self, m: Float64MultiArray) -> None:
        d = m.data
        if len(d) < len(ESTIMATE_LAYOUT):
            return
        t = d[_IDX["stamp_s"]]
        for name, entity in _ESTIMATE_ENTITIES.items():
            x = d[_IDX[name]]
            if np.isfinite(x):
                self.batch.add(entity, t, x)

    def _flush(self) -> None:
        if self._closed:
            return
        self.batch.flush()
        if self._phase:
            rerun_io.log_points(self.rec, rerun_io.PHASE_PORTRAIT, self._last_t, np.array(self._phase))
            self.points_frames[rerun_io.PHASE_PORTRAIT] += 1

    def close(self) -> None:
        if self._closed:
            return
        self._flush()
        self._closed = True
        self.rec.flush()
        self.rec.disconnect()
        if self._server is not None:
            self._server.terminate()
            self._server.wait(timeout=5)
        rows = ", ".join(f"{k}: {n}" for k, n in self.batch.rows.items())
        print(f"[rerun_logger] closed: rows {rows}", flush=True)


def main(args: list[str] | None = None) -> int:
    argv = parse_cli(args, "rerun_logger", __doc__.split("\n\n")[0], SPECS)
    return guarded_main(lambda: run_node(RerunLoggerNode, argv, events_executor=True))


if __name__ == "__main__":
    raise SystemExit(main())
