"""Shared rclpy helpers of the nodes: QoS, stamps, parameters, command line, spinning.

Edge module (imports rclpy); the core never imports it.

- QoS: every data topic is RELIABLE / KEEP_LAST / VOLATILE with a deep queue, so that a
  recorder loses nothing at default rates; a best-effort subscriber (e.g. a viewer using
  the sensor-data profile) still receives from these publishers.
- Stamps are integer nanoseconds computed from the step counter: sample k at rate r Hz
  is at exactly round(k * 1e9 / r) ns.
- Parameters are declared from :class:`ParamSpec` tables with descriptors and ranges.
- :func:`run_node` spins a node until SIGINT or SIGTERM (rclpy installs handlers for
  both) and always calls the node's ``close()`` then ``rclpy.try_shutdown()``.
"""
from __future__ import annotations

import argparse
import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from fractions import Fraction
from typing import Any

import rclpy
from builtin_interfaces.msg import Time
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor, SetParametersResult
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

#: Sensor and estimator topics: reliable with a queue of 2 s of encoder samples, so a
#: subscriber that stalls for a moment does not lose samples.
DATA_QOS = QoSProfile(reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST,
                      depth=2000, durability=DurabilityPolicy.VOLATILE)
#: Subscriptions to DATA_QOS topics: a deeper queue (10 s of encoder samples), so that a
#: subscriber busy for a while (an estimator update, a replay faster than real time) loses
#: nothing: a reliable reader with KEEP_LAST drops its oldest unread samples when full.
DATA_SUB_QOS = QoSProfile(reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST,
                          depth=10000, durability=DurabilityPolicy.VOLATILE)
#: Commands (set speed, pluck), /diagnostics and /clock.
CONTROL_QOS = QoSProfile(reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST,
                         depth=10, durability=DurabilityPolicy.VOLATILE)

#: The fixed sensor interface (DESIGN.md): relative topic -> ROS type name.
SENSOR_TOPICS: dict[str, str] = {
    "encoder/pitch": "sensor_msgs/msg/JointState",
    "accelerometer/plunge": "sensor_msgs/msg/Imu",
    "plunge": "sensor_msgs/msg/JointState",
    "tunnel/airspeed": "geometry_msgs/msg/TwistStamped",
}
#: Estimator outputs (docs/interfaces.md).
ESTIMATOR_TOPICS: dict[str, str] = {
    "estimator/flutter_margin": "std_msgs/msg/Float64",
    "estimator/predicted_flutter_speed": "std_msgs/msg/Float64",
    "estimator/state": "std_msgs/msg/Float64MultiArray",
}
DIAGNOSTICS_TOPIC = ("/diagnostics", "diagnostic_msgs/msg/DiagnosticArray")
CLOCK_TOPIC = ("/clock", "rosgraph_msgs/msg/Clock")

#: Layout of ``estimator/state`` (Float64MultiArray data[i]); docs/interfaces.md.
ESTIMATE_LAYOUT: tuple[tuple[str, str], ...] = (
    ("stamp_s", "s"), ("speed_mps", "m/s"),
    ("frequency_1_hz", "Hz"), ("frequency_2_hz", "Hz"),
    ("damping_ratio_1", "1"), ("damping_ratio_2", "1"),
    ("damping_std_1", "1"), ("damping_std_2", "1"),
    ("flutter_margin", "1"), ("predicted_flutter_speed_mps", "m/s"),
    ("predicted_flutter_speed_low_mps", "m/s"), ("predicted_flutter_speed_high_mps", "m/s"),
    ("model_flutter_speed_mps", "m/s"),
    ("lco_predicted_pitch_amplitude_rad", "rad"), ("lco_predicted_plunge_amplitude_m", "m"),
    ("lco_measured_pitch_amplitude_rad", "rad"), ("lco_measured_plunge_amplitude_m", "m"),
    ("lco_onset", "1 if onset detected else 0"), ("level", "0 OK, 1 WARN, 2 ERROR"),
)


def resolve_ros_type(name: str) -> type:
    """The Python message class of a ROS type name such as ``sensor_msgs/msg/Imu``."""
    import importlib

    pkg, _, cls = name.split("/")
    return getattr(importlib.import_module(f"{pkg}.msg"), cls)


# -- stamps -------------------------------------------------------------------------
class SampleClock:
    """Exact nanosecond stamps of sample k at a fixed rate (Hz)."""

    def __init__(self, rate_hz: float):
        frac = Fraction(rate_hz).limit_denominator(10**6)
        if frac <= 0:
            raise ValueError(f"rate = {rate_hz} Hz must be positive.")
        self._num = 10**9 * frac.denominator
        self._den = frac.numerator

    def ns(self, k: int) -> int:
        """round(k * 1e9 / rate) ns, in integers (no float rounding)."""
        return (2 * k * self._num + self._den) // (2 * self._den)


def stamp(msg_stamp: Time, ns: int) -> Time:
    """Write integer nanoseconds into a builtin_interfaces/Time (in place) and return it."""
    msg_stamp.sec, msg_stamp.nanosec = divmod(int(ns), 10**9)
    return msg_stamp


def stamp_ns(t: Time) -> int:
    """Integer nanoseconds of a builtin_interfaces/Time."""
    return int(t.sec) * 10**9 + int(t.nanosec)


# -- parameters ---------------------------------------------------------------------
@dataclass(frozen=True)
class ParamSpec:
    """One ROS parameter: name, default (its type is the parameter's), doc, unit, range.

    ``limits`` = (low, high) is enforced by rclpy (floating_point_range or integer_range).
    ``read_only`` parameters can only be set at start-up (params file, --ros-args -p).
    """

    name: str
    default: Any
    description: str
    unit: str = ""
    limits: tuple[float, float] | None = None
    read_only: bool = True

    def descriptor(self) -> ParameterDescriptor:
        text = self.description + (f" ({self.unit})" if self.unit else "")
        d = ParameterDescriptor(description=text, read_only=self.read_only)
        if self.limits is not None:
            lo, hi = self.limits
            if isinstance(self.default, bool):
                pass
            elif isinstance(self.default, int):
                d.integer_range = [IntegerRange(from_value=int(lo), to_value=int(hi), step=0)]
            else:
                d.floating_point_range = [FloatingPointRange(from_value=float(lo), to_value=float(hi), step=0.0)]
        return d


def declare(node: Node, specs: Sequence[ParamSpec]) -> dict[str, Any]:
    """Declare ``specs`` on ``node``; return their current values by name."""
    out: dict[str, Any] = {}
    for s in specs:
        if isinstance(s.default, list) and not s.default:
            # An empty list has no element type: declare as a typed, unset double array.
            p = node.declare_parameter(s.name, Parameter.Type.DOUBLE_ARRAY, s.descriptor())
            out[s.name] = list(p.value) if p.value is not None else []
        else:
            p = node.declare_parameter(s.name, s.default, s.descriptor())
            v = p.value
            out[s.name] = list(v) if isinstance(v, (list, tuple)) or hasattr(v, "tolist") else v
    return out


def refuse(reason: str) -> SetParametersResult:
    return SetParametersResult(successful=False, reason=reason)


def accept() -> SetParametersResult:
    return SetParametersResult(successful=True)


def parameter_help(specs: Sequence[ParamSpec]) -> str:
    """Text listing the parameters, for ``--help``."""
    lines = ["ROS parameters (set with --ros-args -p name:=value or --params-file FILE):"]
    for s in specs:
        rng = f" [{s.limits[0]}, {s.limits[1]}]" if s.limits else ""
        unit = f" {s.unit}" if s.unit else ""
        ro = "" if s.read_only else " (settable at run time)"
        lines.append(f"  {s.name} = {s.default!r}{unit}{rng}{ro}: {s.description}")
    return "\n".join(lines)


# -- command line and spinning ------------------------------------------------------
def parse_cli(args: Sequence[str] | None, prog: str, description: str,
              specs: Sequence[ParamSpec] = ()) -> list[str]:
    """Handle ``--help`` (exits 0) without starting ROS; return the full argument list."""
    argv = list(sys.argv if args is None else args)
    non_ros = rclpy.utilities.remove_ros_args(argv)[1:]
    parser = argparse.ArgumentParser(
        prog=prog, description=description, epilog=parameter_help(specs),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.parse_args(non_ros)
    return argv


def run_node(make_node: Callable[[], Node], args: Sequence[str] | None, *,
             events_executor: bool = False) -> int:
    """Create a node, spin it until SIGINT/SIGTERM or it finishes, then close cleanly.

    The node may define ``close()`` (called once, before the node is destroyed, also after
    a signal: e.g. a recorder closes its bag there) and a ``finished`` attribute, an
    ``rclpy.task.Future`` whose completion stops spinning (e.g. a simulator at the end of
    its run). Returns the exit code: 0, or the node's ``exit_code`` attribute.
    """
    rclpy.init(args=list(args) if args is not None else None)
    node: Node | None = None
    try:
        node = make_node()
        if events_executor:
            from rclpy.experimental import EventsExecutor
            executor = EventsExecutor()
        else:
            executor = SingleThreadedExecutor()
        executor.add_node(node)
        finished = getattr(node, "finished", None)
        try:
            # spin_once in a loop, not spin(): EventsExecutor.spin() of Jazzy's rclpy 7.1
            # ignores SIGINT/SIGTERM (measured here), spin_once returns to Python.
            while rclpy.ok() and not (finished is not None and finished.done()):
                executor.spin_once(timeout_sec=0.1)
        except (KeyboardInterrupt, ExternalShutdownException):
            pass
        return int(getattr(node, "exit_code", 0))
    finally:
        if node is not None:
            close = getattr(node, "close", None)
            try:
                if close is not None:
                    close()
            finally:
                node.destroy_node()
        rclpy.try_shutdown()


def guarded_main(fn: Callable[[], int]) -> int:
    """Run a node main body; turn a start-up error into one line on stderr, exit code 1."""
    from aeroelastic_twin.errors import ConfigFileError, DataError, ParameterError, SolverError

    try:
        return fn()
    except KeyboardInterrupt:
        return 0
    except (ParameterError, ConfigFileError, DataError, SolverError, FileNotFoundError,
            FileExistsError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
