"""``recorder`` node: writes the twin's topics to a rosbag2 folder (MCAP or SQLite3).

Raw subscriptions (clean CDR bytes, no deserialisation; docs/architecture.md) on the EventsExecutor,
written with :class:`aeroelastic_twin.bags.bagio.BagWriter`, each topic with its offered QoS
(the interface's) in metadata.yaml, so that ``ros2 bag play`` and our player re-offer it.

Time base (``log_time``): by default the log time of a message stamped with a sample time
(every sensor topic, the estimate, /clock) is its header stamp, so that the bag's time axis
is the sample time, whichever clock the session runs on. Other messages (the Float64
commands; /diagnostics, stamped by each publisher's own clock) get the node clock's time if
``use_sim_time`` is true (it follows /clock), else the newest sample stamp recorded before
them (held until the first sample comes, then written at its stamp): one time base in
every case. ``log_time:=receive``
stamps every message with its receive time on the node clock, as ``ros2 bag record`` does.

Crash safety: every ``flush_period_s`` the pending data is pushed to the file (MCAP: the
open chunk; SQLite3: a commit), so a recorder killed with SIGKILL leaves a bag that
``bagio`` reads up to about the last flush. SIGINT and SIGTERM close the bag cleanly
(metadata.yaml written), after the messages DDS already delivered (``drain_progress``,
ros_common.DRAIN_LIMIT_S). An existing folder is refused.

Rig: ``rig_config`` (the session's rig YAML) goes into the bag's custom_data
(bagio.RIG_KEY) when the bag is closed, so that ``analyse BAG`` runs the model-based margin
without ``--config``. A bag of a killed recorder has no closing metadata, hence no rig.

/diagnostics: status ``aeroelastic_twin: recorder`` every ``diagnostics_period_s``: messages
recorded and the queue lag of the pitch stream (:class:`QueueLag`), WARN past ``lag_warn_s``.
"""
from __future__ import annotations

import time
from datetime import datetime

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.node import Node

from aeroelastic_twin import interface
from aeroelastic_twin.bags.bagio import BagWriter, header_stamp_ns
from aeroelastic_twin.errors import ParameterError
from aeroelastic_twin.interface import ALL_TOPICS
from aeroelastic_twin.nodes.ros_common import (
    CONTROL_QOS,
    ParamSpec,
    declare,
    guarded_main,
    parse_cli,
    resolve_ros_type,
    run_node,
    subscription_qos,
)
from aeroelastic_twin.physics.parameters import load_parameters

#: Topics recorded by default: the sensor interface, /clock, estimator outputs, diagnostics
#: and the tunnel commands (interface.ALL_TOPICS).
DEFAULT_TOPICS: dict[str, str] = {name: t.type for name, t in ALL_TOPICS.items()}
#: Topics whose header stamp is a sample time (sensors, the estimate, /clock): logged at
#: their stamp. The others (commands without a header, /diagnostics, whose publishers stamp
#: it with their own clocks) are logged on the same axis by ``_unstamped_time``.
SAMPLE_STAMPED = (*interface.SENSORS, *interface.ESTIMATOR, interface.CLOCK)

SPECS: tuple[ParamSpec, ...] = (
    ParamSpec("output", "", "bag folder to create (refused if it exists); "
              "empty: ./bag_<YYYYmmdd_HHMMSS>"),
    ParamSpec("storage", "mcap", "storage plugin of the bag (rosbag2 storage_identifier)",
              choices=("mcap", "sqlite3")),
    ParamSpec("rig_config", "", "rig the session runs (a path or a file name in config/), stored "
              "in the bag's custom_data so that analyse uses its model; empty: none stored"),
    ParamSpec("flush_period_s", 1.0, "push pending data to disk this often (bounds the loss "
              "of a SIGKILL)", "s", (0.05, 60.0)),
    ParamSpec("log_time", "header", "log time of stamped messages: their header stamp (one "
              "time base with the samples) or their receive time on the node clock",
              choices=("header", "receive")),
    ParamSpec("topics", list(DEFAULT_TOPICS), "topics to record, each one of the interface's "
              "(relative names are resolved in the node's namespace)"),
    ParamSpec("diagnostics_period_s", 1.0, "publish the recorder's status on /diagnostics this "
              "often (wall time)", "s", (0.05, 60.0)),
    ParamSpec("lag_warn_s", 0.5, "the status turns WARN when pitch samples reach the recorder "
              "this much later than the earliest-delivered one did", "s", (0.001, 60.0)),
)
#: Unstamped messages held at most before the first sample (then written on the node clock).
EARLY_LIMIT = 10_000
#: Name of the recorder's status on /diagnostics.
DIAG_NAME = "aeroelastic_twin: recorder"


class QueueLag:
    """Delivery lag of a stamped stream: arrival (wall) - stamp, relative to its minimum.

    The earliest-delivered sample sets the reference, so the figure is how much later than
    that one a sample reached the recorder (its queue and executor delay), in wall s.
    """

    def __init__(self) -> None:
        self.base: float | None = None
        self.window_s = 0.0
        self.max_s = 0.0

    def saw(self, stamp_ns: int) -> None:
        d = time.monotonic() - stamp_ns * 1e-9
        if self.base is None or d < self.base:
            self.base = d
        lag = d - self.base
        if lag > self.window_s:
            self.window_s = lag
            self.max_s = max(self.max_s, lag)


class RecorderNode(Node):
    """Records raw CDR of the chosen topics; closes the bag in :meth:`close`."""

    def __init__(self) -> None:
        super().__init__("recorder")
        v = declare(self, SPECS)
        output = v["output"] or f"bag_{datetime.now():%Y%m%d_%H%M%S}"
        topics = [str(t) for t in v["topics"]]
        unknown = [t for t in topics if t not in DEFAULT_TOPICS]
        if unknown:
            raise ParameterError(f"parameter topics = {unknown}: not known topics; each must be "
                                 f"one of {list(DEFAULT_TOPICS)}.")
        # loaded (and checked) before the bag is created: a bad rig leaves no empty folder
        rig = load_parameters(v["rig_config"]) if v["rig_config"] else None
        self.bag = BagWriter(output, storage=str(v["storage"]), rig=rig)
        self.bag.open()
        self.counts: dict[str, int] = {}
        self._closed = False
        self._header_time = v["log_time"] == "header"
        self._newest = [-1]  # newest header stamp written (ns), shared by the callbacks
        self._sim_time = bool(self.get_parameter("use_sim_time").value)
        self._early: list[tuple[str, bytes]] = []  # unstamped messages before the first sample
        self.lag = QueueLag()
        self._lag_warn_s = float(v["lag_warn_s"])
        self._pub_diag = self.create_publisher(DiagnosticArray, interface.DIAGNOSTICS, CONTROL_QOS)
        for rel in topics:
            msgtype = DEFAULT_TOPICS[rel]
            self.create_subscription(resolve_ros_type(msgtype), rel, self._writer_for(rel, msgtype),
                                     subscription_qos(rel), raw=True)
        self.create_timer(float(v["flush_period_s"]), self._flush)
        self.create_timer(float(v["diagnostics_period_s"]), self._publish_diagnostics)
        self.get_logger().info(f"recording {len(topics)} topics to {output} ({v['storage']}, "
                               f"log time = {v['log_time']})")

    def _writer_for(self, rel: str, msgtype: str):
        # Full name in the bag = the name this subscription resolved to (namespace pushed).
        full = self.resolve_topic_name(rel)
        self.bag.add_topic(full, msgtype, ALL_TOPICS[rel].qos)
        self.counts[full] = 0
        write = self.bag.write_raw
        counts = self.counts
        if rel == interface.PITCH:  # the densest stream measures the queue lag
            raw_write, saw = write, self.lag.saw

            def write(name: str, t_ns: int, data: bytes) -> None:
                saw(header_stamp_ns(data))
                raw_write(name, t_ns, data)
        if not self._header_time:
            now = self.get_clock().now

            def on_message(data: bytes) -> None:
                write(full, now().nanoseconds, data)
                counts[full] += 1
        elif rel not in SAMPLE_STAMPED:
            early = self._early

            def on_message(data: bytes) -> None:
                counts[full] += 1
                if self._newest[0] < 0 and not self._sim_time and len(early) < EARLY_LIMIT:
                    early.append((full, bytes(data)))  # no sample time yet: held (_release_early)
                    return
                write(full, self._unstamped_time(), data)
        else:
            newest = self._newest

            def on_message(data: bytes) -> None:
                t = header_stamp_ns(data)
                if self._early:
                    self._release_early(t)
                write(full, t, data)
                counts[full] += 1
                if t > newest[0]:
                    newest[0] = t
        return on_message

    def _release_early(self, t_ns: int) -> None:
        """Write the unstamped messages held before the first sample at ``t_ns`` (its stamp),
        in arrival order: the node clock's wall time there put 10 /diagnostics of a live
        session 57 years after its samples (sample time starts at 0), and the bag's
        duration with them."""
        held, self._early[:] = list(self._early), []
        for full, data in held:
            self.bag.write_raw(full, t_ns, data)

    def _unstamped_time(self) -> int:
        """Log time (ns) of a message without a header in 'header' mode: the node clock with
        use_sim_time (it follows /clock), else the newest stamp recorded so far, so that
        the bag keeps one time base (messages before any stamped one are held until it
        comes, up to EARLY_LIMIT; the node clock only when none ever came)."""
        if self._sim_time or self._newest[0] < 0:
            return self.get_clock().now().nanoseconds
        return self._newest[0]

    def _publish_diagnostics(self) -> None:
        lag = self.lag
        late = lag.window_s > self._lag_warn_s
        level = DiagnosticStatus.WARN if late else DiagnosticStatus.OK
        message = (f"late: pitch samples reach the recorder {lag.window_s:.2f} s late" if late
                   else "recording")
        values = {"messages_recorded": str(sum(self.counts.values())),
                  "queue_lag_ms": repr(lag.window_s * 1e3), "queue_lag_max_ms": repr(lag.max_s * 1e3),
                  "bag": str(self.bag.path)}
        st = DiagnosticStatus(level=level, name=DIAG_NAME, hardware_id=interface.HARDWARE_ID, message=message,
                              values=[KeyValue(key=k, value=v) for k, v in values.items()])
        msg = DiagnosticArray(status=[st])
        t = self._unstamped_time()  # on the bag's time axis, since the bag records it too
        msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(t, 1_000_000_000)
        msg.header.frame_id = interface.FRAME_ID
        self._pub_diag.publish(msg)
        lag.window_s = 0.0

    def drain_progress(self) -> int:
        """Messages recorded so far: after SIGINT, run_node spins on while this grows."""
        return sum(self.counts.values())

    def _flush(self) -> None:
        if not self._closed:
            self.bag.flush()

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        if self._early:  # no sample ever came: wall time (the node clock: not sim time) is all there is
            now = time.time_ns()
            for full, data in self._early:
                self.bag.write_raw(full, now, data)
        self.bag.close()
        total = sum(self.counts.values())
        detail = ", ".join(f"{t}: {n}" for t, n in self.counts.items() if n)
        # print, not the logger: after a signal the ROS context may be gone.
        print(f"[recorder] closed {self.bag.path}: {total} messages ({detail})", flush=True)


def main(args: list[str] | None = None) -> int:
    argv = parse_cli(args, "recorder", __doc__.split("\n\n")[0], SPECS)
    return guarded_main(lambda: run_node(RecorderNode, argv, events_executor=True))


if __name__ == "__main__":
    raise SystemExit(main())
