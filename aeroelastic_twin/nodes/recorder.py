"""``recorder`` node: writes the twin's topics to a rosbag2 folder (MCAP or SQLite3).

Raw subscriptions (clean CDR bytes, no deserialisation; DESIGN.md) on the EventsExecutor,
written with :class:`aeroelastic_twin.bags.bagio.BagWriter` (rosbags). Each message is stamped
with its receive time on the node's clock (ROS time: wall time, or /clock with
``use_sim_time``), as ``ros2 bag record`` does; the sample time stays in the header.

Crash safety: every ``flush_period_s`` the pending data is pushed to the file (MCAP: the
open chunk is closed and written; SQLite3: the transaction is committed), so a recorder
killed with SIGKILL leaves a bag that ``bagio`` reads up to about the last flush. SIGINT
and SIGTERM close the bag cleanly (metadata.yaml written). An existing folder is refused.
"""
from __future__ import annotations

import time
from datetime import datetime
from typing import Any

from rclpy.node import Node

from aeroelastic_twin.bags.bagio import BagWriter
from aeroelastic_twin.nodes.ros_common import (
    CLOCK_TOPIC,
    DATA_SUB_QOS,
    DIAGNOSTICS_TOPIC,
    ESTIMATOR_TOPICS,
    SENSOR_TOPICS,
    ParamSpec,
    declare,
    guarded_main,
    parse_cli,
    resolve_ros_type,
    run_node,
)

#: Topics recorded by default: the sensor interface, /clock, estimator outputs, diagnostics
#: and the tunnel commands.
DEFAULT_TOPICS: dict[str, str] = {
    **SENSOR_TOPICS,
    CLOCK_TOPIC[0]: CLOCK_TOPIC[1],
    **ESTIMATOR_TOPICS,
    DIAGNOSTICS_TOPIC[0]: DIAGNOSTICS_TOPIC[1],
    "tunnel/set_speed": "std_msgs/msg/Float64",
    "disturbance/pluck": "std_msgs/msg/Float64",
}

SPECS: tuple[ParamSpec, ...] = (
    ParamSpec("output", "", "bag folder to create (refused if it exists); "
              "empty: ./bag_<YYYYmmdd_HHMMSS>"),
    ParamSpec("storage", "mcap", "storage plugin: mcap or sqlite3"),
    ParamSpec("flush_period_s", 1.0, "push pending data to disk this often (bounds the loss "
              "of a SIGKILL)", "s", (0.05, 60.0)),
    ParamSpec("topics", list(DEFAULT_TOPICS), "topics to record (relative names are "
              "resolved in the node's namespace); each must be one of the known topics"),
)


def flush_bag(bag: BagWriter) -> None:
    """Push what ``bag`` holds in memory to its file, so a killed process loses little.

    rosbags keeps an MCAP chunk (up to 1 MiB, about 4 s at default rates) in memory and
    commits SQLite3 only at close; this writes the open chunk / commits the transaction.
    It reaches into rosbags' storage objects (rosbags 0.11), checked attribute by attribute.
    """
    writer: Any = getattr(bag, "_writer", None)
    storage = getattr(writer, "storage", None)
    if storage is None:
        return
    chunk = getattr(storage, "chunk", None)
    if chunk is not None and hasattr(storage, "close_chunk"):  # MCAP
        if chunk.bio.tell():
            storage.close_chunk()
        storage.bio.flush()
    elif hasattr(storage, "conn"):  # SQLite3
        storage.conn.commit()


class RecorderNode(Node):
    """Records raw CDR of the chosen topics; closes the bag in :meth:`close`."""

    def __init__(self) -> None:
        super().__init__("recorder")
        v = declare(self, SPECS)
        output = v["output"] or f"bag_{datetime.now():%Y%m%d_%H%M%S}"
        topics = [str(t) for t in v["topics"]]
        unknown = [t for t in topics if t not in DEFAULT_TOPICS]
        if unknown:
            from aeroelastic_twin.errors import ParameterError
            raise ParameterError(f"topics: {unknown} are not known topics; known: {list(DEFAULT_TOPICS)}.")
        self.bag = BagWriter(output, storage=str(v["storage"]))
        self.bag.open()
        self.counts: dict[str, int] = {}
        self._closed = False
        now = self.get_clock().now
        for rel in topics:
            msgtype = DEFAULT_TOPICS[rel]
            sub_name = rel
            self.create_subscription(resolve_ros_type(msgtype), sub_name, self._writer_for(rel, msgtype, now),
                                     DATA_SUB_QOS, raw=True)
        self._t_last_flush = time.monotonic()
        self.create_timer(float(v["flush_period_s"]), self._flush)
        self.get_logger().info(f"recording {len(topics)} topics to {output} ({v['storage']})")

    def _writer_for(self, rel: str, msgtype: str, now):
        # Full name in the bag = the name this subscription resolved to (namespace pushed).
        full = self.resolve_topic_name(rel)
        self.bag.add_topic(full, msgtype)
        self.counts[full] = 0
        write = self.bag.write_raw
        counts = self.counts

        def on_message(data: bytes) -> None:
            write(full, now().nanoseconds, data)
            counts[full] += 1
        return on_message

    def _flush(self) -> None:
        if not self._closed:
            flush_bag(self.bag)

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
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
