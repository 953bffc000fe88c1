"""``player`` node: replays a rosbag2 folder onto its topics, at real time or ``rate`` x.

Messages are read with :func:`aeroelastic_twin.bags.bagio.iter_raw` (time order) and published
as the recorded CDR bytes, so header stamps (the sample times) are preserved exactly.
Pacing follows the bag's receive timestamps: a message recorded d seconds after the first
is published d / rate seconds after the start. ``/clock`` is replayed if the bag has it;
otherwise (``publish_clock``) the player publishes /clock from the bag timestamps, so
nodes with ``use_sim_time`` run on the recording's time. Recorded names are published
relative (the leading '/' dropped) so that a namespace can be pushed, except /clock and
/diagnostics. Each topic is offered with the QoS recorded in the bag's metadata.yaml
(``offered_qos_profiles``, as ``ros2 bag play`` does); a topic without one gets the
interface's publisher QoS.
"""
from __future__ import annotations

import time
from pathlib import Path

import yaml
from rclpy.node import Node
from rclpy.task import Future
from rosgraph_msgs.msg import Clock

from aeroelastic_twin.bags.bagio import bag_topics, iter_raw
from aeroelastic_twin.errors import ParameterError
from aeroelastic_twin.interface import QosSpec
from aeroelastic_twin.nodes.ros_common import (
    CONTROL_QOS,
    DATA_QOS,
    ParamSpec,
    declare,
    guarded_main,
    parse_cli,
    qos_profile,
    resolve_ros_type,
    run_node,
    stamp,
    wait_for_acks,
)

GLOBAL_TOPICS = ("/clock", "/diagnostics", "/rosout", "/parameter_events")

SPECS: tuple[ParamSpec, ...] = (
    ParamSpec("bag", "", "rosbag2 folder to replay (required)"),
    ParamSpec("rate", 1.0, "replay speed factor (2 = twice as fast)", "1", (0.01, 100.0)),
    ParamSpec("publish_clock", True, "publish /clock from the bag timestamps when the bag "
              "has no /clock of its own"),
    ParamSpec("wait_for_subscribers", 0, "before starting, wait until every data topic has "
              "this many subscribers", "subscribers", (0, 100)),
    ParamSpec("wait_settle_s", 1.0, "after the subscribers matched, wait this long", "s", (0.0, 60.0)),
    ParamSpec("wait_timeout_s", 30.0, "give up waiting for subscribers after this long (exit 1)",
              "s", (0.0, 3600.0)),
    ParamSpec("timer_period_s", 0.005, "pacing timer period (wall time): the messages due are "
              "published this often", "s", (0.001, 0.1)),
    ParamSpec("topics", [""], "replay only these recorded topics (names as in the bag, "
              "e.g. /encoder/pitch); [''] replays all"),
)

# rosbag2 writes QoS policies as names (Jazzy) or as rmw enum numbers (older bags).
_POLICY_NAMES = {
    "reliability": {1: "reliable", 2: "best_effort"},
    "durability": {1: "transient_local", 2: "volatile"},
    "history": {1: "keep_last", 2: "keep_all"},
}


def recorded_qos(bag: Path) -> dict[str, QosSpec]:
    """Topic -> the first offered QoS profile in the bag's metadata.yaml (where readable)."""
    meta = bag / "metadata.yaml"
    if not meta.is_file():
        return {}
    try:
        info = yaml.safe_load(meta.read_text())["rosbag2_bagfile_information"]
        entries = info["topics_with_message_count"]
    except (yaml.YAMLError, KeyError, TypeError):
        return {}
    out = {}
    for e in entries:
        md = e.get("topic_metadata", {})
        profiles = md.get("offered_qos_profiles") or []
        if isinstance(profiles, str):  # format version <= 8: a YAML string
            profiles = yaml.safe_load(profiles) or []
        spec = _qos_spec(profiles[0]) if profiles else None
        if spec is not None:
            out[md.get("name", "")] = spec
    return out


def _qos_spec(profile: dict) -> QosSpec | None:
    """A QosSpec from one rosbag2 profile dict, or None if a policy is not understood."""
    try:
        names = {}
        for key, table in _POLICY_NAMES.items():
            v = profile[key]
            names[key] = table.get(v) if isinstance(v, int) else str(v).lower()
            if names[key] not in table.values():
                return None
        depth = int(profile.get("depth", 0)) or 10  # 0 with keep_all / system default
        return QosSpec(depth=depth, **names)
    except (KeyError, TypeError, ValueError):
        return None


class PlayerNode(Node):
    """Publishes a bag's messages at their recorded spacing divided by ``rate``."""

    def __init__(self) -> None:
        super().__init__("player")
        v = declare(self, SPECS)
        if not v["bag"]:
            raise ParameterError("bag: give the rosbag2 folder to replay (-p bag:=PATH).")
        path = Path(v["bag"])
        topics = bag_topics(path)
        chosen = [t for t in v["topics"] if t]
        if chosen:
            missing = sorted(set(chosen) - set(topics))
            if missing:
                raise ParameterError(f"topics: {missing} are not in bag {path} (it has {sorted(topics)}).")
            topics = {t: topics[t] for t in chosen}
        self.rate = float(v["rate"])
        self._pubs = {}
        self.qos = recorded_qos(path)
        for name, msgtype in topics.items():
            pub_name = name if name in GLOBAL_TOPICS else name.lstrip("/")
            qos = CONTROL_QOS if name in GLOBAL_TOPICS else DATA_QOS
            if name in self.qos:
                qos = qos_profile(self.qos[name])
            self._pubs[name] = self.create_publisher(resolve_ros_type(msgtype), pub_name, qos)
        self._own_clock = bool(v["publish_clock"]) and "/clock" not in topics
        self._pub_clock = self.create_publisher(Clock, "/clock", CONTROL_QOS) if self._own_clock else None
        self._m_clock = Clock()
        # only the replayed topics pace the replay (a topic left out may sit on another axis)
        self._messages = (m for m in iter_raw(path) if m[0] in self._pubs)
        self._pending = next(self._messages, None)
        self._t0_bag = self._pending[2] if self._pending else 0
        self.published = 0
        self.finished = Future()
        self.exit_code = 0
        self._wait_for = int(v["wait_for_subscribers"])
        self._settle = float(v["wait_settle_s"])
        self._deadline = time.monotonic() + float(v["wait_timeout_s"])
        self._matched_at: float | None = None
        self._t0_wall: float | None = None if self._wait_for else time.monotonic()
        self.create_timer(float(v["timer_period_s"]), self._tick)
        self.get_logger().info(f"replaying {path} ({len(topics)} topics) at rate {self.rate:g}")

    def _tick(self) -> None:
        if self.finished.done():
            return
        now = time.monotonic()
        if self._t0_wall is None:
            data = [p for n, p in self._pubs.items() if n not in GLOBAL_TOPICS]
            if self._matched_at is None and all(p.get_subscription_count() >= self._wait_for for p in data):
                self._matched_at = now
            if self._matched_at is not None and now >= self._matched_at + self._settle:
                self._t0_wall = now
            elif self._matched_at is None and now > self._deadline:
                self.get_logger().error("too few subscribers after wait_timeout_s; giving up")
                self.exit_code = 1
                self.finished.set_result(False)
                return
            else:
                return
        horizon = self._t0_bag + int((now - self._t0_wall) * self.rate * 1e9)
        last_ts = None
        while self._pending is not None and self._pending[2] <= horizon:
            topic, _, ts, data = self._pending
            pub = self._pubs.get(topic)
            if pub is not None:
                pub.publish(data)
                self.published += 1
            last_ts = ts
            self._pending = next(self._messages, None)
        if self._own_clock and last_ts is not None:
            stamp(self._m_clock.clock, last_ts)
            self._pub_clock.publish(self._m_clock)
        if self._pending is None:
            self.get_logger().info(f"replay finished: {self.published} messages")
            self.finished.set_result(True)

    def close(self) -> None:
        """At the end of the bag (not after a signal): the subscribers confirm every message
        before the publishers go (as the simulator: ros_common.wait_for_acks)."""
        if not (self.finished.done() and self.finished.result()):
            return
        late = wait_for_acks(list(self._pubs.values()))
        if late:
            self.get_logger().warning(f"{', '.join(late)}: not every message acknowledged by the "
                                      f"subscribers at the end; a slow one may miss the last messages")


def main(args: list[str] | None = None) -> int:
    argv = parse_cli(args, "player", __doc__.split("\n\n")[0], SPECS)
    return guarded_main(lambda: run_node(PlayerNode, argv, events_executor=True))


if __name__ == "__main__":
    raise SystemExit(main())
