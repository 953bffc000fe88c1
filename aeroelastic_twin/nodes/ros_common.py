"""Shared rclpy helpers of the nodes: QoS, stamps, parameters, command line, spinning.

Edge module (imports rclpy); the core never imports it.

- QoS and topics are plain data in :mod:`aeroelastic_twin.interface`; :func:`qos_profile`
  gives the rclpy profiles.
- Stamps are integer nanoseconds computed from the step counter: sample k at rate r Hz
  is at exactly round(k * 1e9 / r) ns.
- Parameters are declared from :class:`ParamSpec` tables (description, unit, range); a
  value of the wrong type or out of range stops the node with one line naming the
  parameter, the value, the allowed range and the unit.
- :func:`run_node` spins a node until SIGINT or SIGTERM with its own signal handlers (a node
  with ``drain_progress()`` first takes what DDS already delivered: :data:`DRAIN_LIMIT_S`), then
  calls the node's ``close()``, shuts the executor down, destroys the node and shuts rclpy
  down, in that order, the last three within a time limit: exit 0.
"""
from __future__ import annotations

import argparse
import faulthandler
import gc
import math
import os
import signal
import sys
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from fractions import Fraction
from typing import Any

import rclpy
from builtin_interfaces.msg import Time
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor, SetParametersResult
from rclpy.exceptions import InvalidParameterTypeException, InvalidParameterValueException
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.signals import SignalHandlerOptions

from aeroelastic_twin import interface
from aeroelastic_twin.errors import ParameterError
from aeroelastic_twin.interface import CLOCK_TOPIC, DIAGNOSTICS_TOPIC, ESTIMATOR_TOPICS, SENSOR_TOPICS  # noqa: F401

_RELIABILITY = {interface.RELIABLE: ReliabilityPolicy.RELIABLE,
                interface.BEST_EFFORT: ReliabilityPolicy.BEST_EFFORT}
_HISTORY = {interface.KEEP_LAST: HistoryPolicy.KEEP_LAST, interface.KEEP_ALL: HistoryPolicy.KEEP_ALL}
_DURABILITY = {interface.VOLATILE: DurabilityPolicy.VOLATILE,
               interface.TRANSIENT_LOCAL: DurabilityPolicy.TRANSIENT_LOCAL}


def qos_profile(spec: interface.QosSpec) -> QoSProfile:
    """The rclpy QoSProfile of a plain-data QoS of :mod:`aeroelastic_twin.interface`.

    The topic table names above are re-exported from interface for the nodes."""
    return QoSProfile(reliability=_RELIABILITY[spec.reliability], history=_HISTORY[spec.history],
                      depth=spec.depth, durability=_DURABILITY[spec.durability])


#: rclpy forms of interface.DATA_QOS, DATA_SUB_QOS, CONTROL_QOS and ESTIMATE_QOS (see there why).
DATA_QOS = qos_profile(interface.DATA_QOS)
DATA_SUB_QOS = qos_profile(interface.DATA_SUB_QOS)
CONTROL_QOS = qos_profile(interface.CONTROL_QOS)
ESTIMATE_QOS = qos_profile(interface.ESTIMATE_QOS)


def subscription_qos(name: str) -> QoSProfile:
    """rclpy form of :func:`aeroelastic_twin.interface.subscription_qos`."""
    return qos_profile(interface.subscription_qos(name))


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

    ``limits`` = (low, high): for a number, enforced by rclpy (floating_point_range or
    integer_range) and checked at start-up by :func:`declare`; for a list of numbers, the
    range of each item (checked by :func:`declare`). ``choices``: the allowed strings.
    ``read_only`` parameters can only be set at start-up (params file, --ros-args -p).
    """

    name: str
    default: Any
    description: str
    unit: str = ""
    limits: tuple[float, float] | None = None
    read_only: bool = True
    choices: tuple[str, ...] = ()

    @property
    def is_list(self) -> bool:
        return isinstance(self.default, list)

    def range_text(self) -> str:
        """The allowed values in words, with the unit: 'in [0.05, 20] s', "one of 'mcap', 'sqlite3'"."""
        unit = " (dimensionless)" if self.unit == "1" else (f" {self.unit}" if self.unit else "")
        if self.choices:
            return "one of " + ", ".join(repr(c) for c in self.choices)
        if self.limits is None:
            return "any value" + unit
        lo, hi = self.limits
        return f"{'each ' if self.is_list else ''}in [{lo:g}, {hi:g}]{unit}"

    def descriptor(self) -> ParameterDescriptor:
        text = self.description + (f" ({self.unit})" if self.unit else "")
        d = ParameterDescriptor(description=text, read_only=self.read_only,
                                additional_constraints=self.range_text())
        if self.limits is not None and not self.is_list and not isinstance(self.default, bool):
            lo, hi = self.limits
            if isinstance(self.default, int):
                d.integer_range = [IntegerRange(from_value=int(lo), to_value=int(hi), step=0)]
            else:
                d.floating_point_range = [FloatingPointRange(from_value=float(lo), to_value=float(hi), step=0.0)]
        return d

    def check(self, value: Any) -> None:
        """Raise ParameterError (one line: name, value, allowed range, unit) if ``value`` is out."""
        if self.choices and value not in self.choices:
            raise ParameterError(f"parameter {self.name} = {value!r}: must be {self.range_text()}.")
        if self.limits is None or isinstance(self.default, (bool, str)):
            return
        lo, hi = self.limits
        items = value if self.is_list else [value]
        for x in items:
            if isinstance(x, (int, float)) and not (math.isfinite(x) and lo <= x <= hi):
                raise ParameterError(f"parameter {self.name} = {value!r}: must be "
                                     f"{self.range_text()}.")


def _type_name(default: Any) -> str:
    if isinstance(default, bool):
        return "a boolean (true or false)"
    if isinstance(default, int):
        return "an integer (e.g. 3)"
    if isinstance(default, float):
        return "a floating-point number (e.g. 1.0, with the decimal point)"
    if isinstance(default, str):
        return "a string"
    return "a list of floating-point numbers (e.g. [8.0, 9.0])"


def declare(node: Node, specs: Sequence[ParamSpec]) -> dict[str, Any]:
    """Declare ``specs`` on ``node``; return their current values by name.

    Raises ParameterError with one line (name, value, allowed range and unit) for a value
    of the wrong type or out of range, instead of rclpy's traceback.
    """
    out: dict[str, Any] = {}
    for s in specs:
        given = getattr(node, "_parameter_overrides", {}).get(s.name)
        given_text = repr(given.value) if given is not None else "?"
        try:
            if s.is_list and not s.default:
                # An empty list has no element type: declare as a typed, unset double array.
                p = node.declare_parameter(s.name, Parameter.Type.DOUBLE_ARRAY, s.descriptor())
            else:
                p = node.declare_parameter(s.name, s.default, s.descriptor())
        except InvalidParameterTypeException:
            raise ParameterError(f"parameter {s.name} = {given_text}: expected "
                                 f"{_type_name(s.default)}, {s.range_text()}.") from None
        except InvalidParameterValueException:
            raise ParameterError(f"parameter {s.name} = {given_text}: must be "
                                 f"{s.range_text()}.") from None
        v = p.value
        if v is None:
            v = []
        v = list(v) if isinstance(v, (list, tuple)) or hasattr(v, "tolist") else v
        s.check(v)
        out[s.name] = v
    return out


def refuse(reason: str) -> SetParametersResult:
    return SetParametersResult(successful=False, reason=reason)


def accept() -> SetParametersResult:
    return SetParametersResult(successful=True)


def parameter_help(specs: Sequence[ParamSpec]) -> str:
    """Text listing the parameters, for ``--help``."""
    lines = ["ROS parameters (set with --ros-args -p name:=value or --params-file FILE):"]
    for s in specs:
        unit = f" {s.unit}" if s.unit else ""
        ro = "" if s.read_only else " (settable at run time)"
        lines.append(f"  {s.name} = {s.default!r}{unit}, {s.range_text()}{ro}: {s.description}")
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


class StopFlag:
    """Set by SIGINT or SIGTERM (our handlers); the spin loop polls it."""

    def __init__(self) -> None:
        self.event = threading.Event()
        self.signal: int | None = None

    def install(self) -> dict[int, Any]:
        """Install handlers for SIGINT and SIGTERM; return the previous ones."""
        def handler(signum, _frame):
            self.signal = signum
            self.event.set()
        return {s: signal.signal(s, handler) for s in (signal.SIGINT, signal.SIGTERM)}

    def is_set(self) -> bool:
        return self.event.is_set()


def _spin(node: Node, executor: Any, stop: StopFlag) -> None:
    """spin_once until a signal, the node's ``finished`` future, or rclpy shutdown.

    A node with a ``pace()`` method is called whenever it is due: pace() does its work and
    returns the wall seconds until it wants to run again (the simulator's sample clock).
    """
    finished = getattr(node, "finished", None)
    pace = getattr(node, "pace", None)
    wake = time.monotonic()
    while not stop.is_set() and rclpy.ok() and not (finished is not None and finished.done()):
        timeout = 0.1
        if pace is not None:
            now = time.monotonic()
            if now >= wake:
                wake = now + max(0.0, float(pace()))
            timeout = min(timeout, max(0.0, wake - time.monotonic()))
        executor.spin_once(timeout_sec=timeout)


#: After a stop signal, a node with ``drain_progress()`` (the recorder) goes on taking what
#: DDS has already delivered to it until its progress stands still for DRAIN_QUIET_S, for at
#: most DRAIN_LIMIT_S: a reliable publisher counts those messages as received, so closing
#: without them loses them for good (SIGINT right after a burst the recorder's DDS layer had
#: acknowledged: 3698 of 4000 and 8913 of 9000 recorded, in 2 of 7 runs).
DRAIN_QUIET_S = 0.2
DRAIN_LIMIT_S = 2.0


def _drain(node: Node, executor: Any) -> None:
    progress = getattr(node, "drain_progress", None)
    if progress is None:
        return
    end = time.monotonic() + DRAIN_LIMIT_S
    last, moved = progress(), time.monotonic()
    while time.monotonic() < end and time.monotonic() - moved < DRAIN_QUIET_S and rclpy.ok():
        executor.spin_once(timeout_sec=0.02)
        now = progress()
        if now != last:
            last, moved = now, time.monotonic()


#: Wall seconds a node that ends by itself (simulator, player) waits for its subscribers to
#: acknowledge what it published, before its publishers go. DDS repairs a lost sample when
#: the writer's next heartbeat asks (every 3 s): a subscriber stopped over the end of a run
#: and resumed 1 s later confirmed everything 2-7 s after the end (6 runs), so 15 s.
ACK_LIMIT_S = 15.0


def wait_for_acks(publishers: Sequence[Any], limit_s: float = ACK_LIMIT_S) -> list[str]:
    """Wait until every reliable subscriber acknowledged all data of ``publishers`` (one
    deadline for all); return the topics still unacknowledged. A writer that is destroyed
    first takes with it the samples a slow subscriber has not confirmed: those its DDS
    layer lost (a full queue while the process was descheduled or stopped) can no longer
    be repaired. Returns at once when everything is acknowledged."""
    from rclpy.duration import Duration

    deadline = time.monotonic() + limit_s
    late = []
    for pub in publishers:
        left = max(0.0, deadline - time.monotonic())
        if not pub.wait_for_all_acked(Duration(nanoseconds=int(left * 1e9))):
            late.append(pub.topic_name)
    return late


#: Wall seconds the ROS teardown (executor, node, context) may take after the node's own
#: close() has run. Beyond it the process exits with the node's exit code and one warning
#: line: its output is closed already, so nothing is lost. (A recorder closed its bag and
#: then never exited, once in ~1000 CI runs, with the EventsExecutor.)
TEARDOWN_LIMIT_S = 10.0


#: Fast DDS reads its default participant profile from these (2.x the first, 3.x the second).
FASTDDS_PROFILE_VARS = ("FASTRTPS_DEFAULT_PROFILES_FILE", "FASTDDS_DEFAULT_PROFILES_FILE")


def dds_defaults(env: dict[str, str] | None = None) -> str | None:
    """Point Fast DDS at the shipped participant profile (config/fastdds.xml: a 3 s lease,
    so a reader whose process died stops holding up reliable publishers after 3 s, not 20)
    unless the user set a profile or another RMW. Sets ``env`` (default os.environ) before
    rclpy.init, which creates the participant; returns the profile set, or None."""
    import os

    from aeroelastic_twin.resources import config_dirs

    env = os.environ if env is None else env
    if any(env.get(v) for v in FASTDDS_PROFILE_VARS) or "fastrtps" not in env.get("RMW_IMPLEMENTATION",
                                                                                   "rmw_fastrtps_cpp"):
        return None
    # the shipped folders only: not a fastdds.xml that happens to be in the working folder
    found = next((d / "fastdds.xml" for d in config_dirs() if (d / "fastdds.xml").is_file()), None)
    if found is None:
        return None  # a partial install: Fast DDS's own defaults
    for v in FASTDDS_PROFILE_VARS:
        env[v] = str(found)
    return str(found)


def run_node(make_node: Callable[[], Node], args: Sequence[str] | None, *,
             events_executor: bool = False) -> int:
    """Create a node, spin it until SIGINT/SIGTERM or it finishes, then close cleanly.

    The node may define ``close()`` (called once, before the node is destroyed, also after
    a signal: e.g. a recorder closes its bag there), a ``finished`` attribute (an
    ``rclpy.task.Future`` whose completion stops spinning, e.g. a simulator at the end of its
    run) and ``pace()`` (see :func:`_spin`). Returns the exit code: 0 (also after a signal),
    or the node's ``exit_code`` attribute.

    rclpy's own signal handlers are off: they shut the context down at once, while a
    callback may still be publishing ("publisher's context is invalid"). Ours only set a
    flag. Teardown order: the node's close() (its files are safe from here on), the
    executor's shutdown, destroy_node(), the context; the last three under
    :data:`TEARDOWN_LIMIT_S`.
    """
    stop = StopFlag()
    previous = stop.install()
    dds_defaults()
    rclpy.init(args=list(args) if args is not None else None,
               signal_handler_options=SignalHandlerOptions.NO)
    # The node and its executor are held here only, so that _teardown releases them (their
    # destructors delete DDS entities) under its time limit, not at interpreter exit.
    held: dict[str, Any] = {}
    code = 1  # until the node has run
    try:
        held["node"] = make_node()
        if events_executor:
            from rclpy.experimental import EventsExecutor
            held["executor"] = EventsExecutor()
        else:
            held["executor"] = SingleThreadedExecutor()
        held["executor"].add_node(held["node"])
        try:
            _spin(held["node"], held["executor"], stop)
            if stop.is_set():
                _drain(held["node"], held["executor"])
        except (KeyboardInterrupt, ExternalShutdownException):
            pass
        code = int(getattr(held["node"], "exit_code", 0))
        return code
    finally:
        try:
            close = getattr(held.get("node"), "close", None)
            if close is not None:
                close()
                del close  # a bound method: it holds the node
        finally:
            _teardown(held, code)
            for s, h in previous.items():
                signal.signal(s, h)


def _teardown(held: dict[str, Any], code: int) -> None:
    """Shut the executor down, destroy the node, shut the context down and release them all
    (``held`` is emptied), within TEARDOWN_LIMIT_S.

    A watchdog thread ends the process with ``code`` and one line naming the step that hung
    if the limit passes. It needs the GIL, which rclpy releases while it waits; should a
    step hang holding it, faulthandler dumps every thread's stack and exits (code 1) at
    twice the limit, so the hang is never silent.
    """
    stage = ["executor shutdown"]
    done = threading.Event()

    def watchdog() -> None:
        if not done.wait(TEARDOWN_LIMIT_S):
            print(f"warning: ROS teardown hung in {stage[0]} for {TEARDOWN_LIMIT_S:g} s; exiting "
                  f"with code {code} (the node's output was closed before)", file=sys.stderr, flush=True)
            sys.stdout.flush()
            os._exit(code)

    threading.Thread(target=watchdog, name="teardown-watchdog", daemon=True).start()
    faulthandler.dump_traceback_later(2 * TEARDOWN_LIMIT_S, exit=True)
    try:
        if "executor" in held:
            # Before destroy_node: the executor drops its callbacks on the node's entities,
            # so no DDS listener calls into an entity being destroyed.
            held["executor"].shutdown(timeout_sec=TEARDOWN_LIMIT_S / 2)
        stage[0] = "destroy_node"
        if "node" in held:
            held["node"].destroy_node()
        stage[0] = "rclpy shutdown"
        rclpy.try_shutdown()
        stage[0] = "release"
        held.clear()
        rclpy.get_default_context().destroy()
        gc.collect()
    finally:
        faulthandler.cancel_dump_traceback_later()
        done.set()


def guarded_main(fn: Callable[[], int]) -> int:
    """Run a node main body; turn a start-up error into one line on stderr, exit code 1."""
    import warnings

    from aeroelastic_twin.errors import ConfigFileError, DataError, SolverError

    # A warning is one line of the node's log too (not file:line and the source line).
    warnings.formatwarning = lambda message, category, *_a, **_k: (
        f"warning: {' '.join(str(message).split())}\n")
    try:
        return fn()
    except KeyboardInterrupt:
        return 0
    except (ParameterError, ConfigFileError, DataError, SolverError, FileNotFoundError,
            FileExistsError) as exc:
        print(f"error: {' '.join(str(exc).split())}", file=sys.stderr)
        return 1
