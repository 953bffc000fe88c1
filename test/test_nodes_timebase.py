"""One time base and recorded QoS (issue 17), over real DDS.

- A live session on simulated time (time_factor 2, /clock, recorder with use_sim_time):
  read back with Foxglove's `mcap` reader (independent of our bag code), the log time of
  every sensor message equals its header stamp, the rates on the log-time axis are the
  interface's 1000 / 500 / 500 / 20 Hz, a command (unstamped Float64) is logged inside the
  session's time span, and metadata.yaml lists a non-empty offered_qos_profiles per topic.
- The player offers each topic with the QoS recorded in the bag (as ros2 bag play does).
"""
from __future__ import annotations

import collections
import struct
import time

import numpy as np
import pytest
import yaml
from test_nodes_live import _env, _start, _stop, _wait, _wait_for_line, _wait_until_drained

pytestmark = [pytest.mark.ros, pytest.mark.slow]

rclpy = pytest.importorskip("rclpy")

RATES = {"/encoder/pitch": 1000, "/plunge": 500, "/accelerometer/plunge": 500, "/tunnel/airspeed": 20}


def _stamp_ns(data: bytes) -> int:
    sec, nsec = struct.unpack_from("<iI", data, 4)
    return sec * 10**9 + nsec


def test_recorded_log_time_is_the_header_stamp_on_simulated_time(ros_env, repo_root, tmp_path):
    from mcap.reader import make_reader
    from std_msgs.msg import Float64

    from aeroelastic_twin.nodes.ros_common import CONTROL_QOS

    env = _env(ros_env, repo_root)
    bag = tmp_path / "bag"
    rec = _start("recorder", env, tmp_path, f"output:={bag}", "use_sim_time:=true", "flush_period_s:=0.5")
    _wait_for_line(tmp_path, "recorder", "recording", 120)
    sim = _start("simulator", env, tmp_path, "stop_after_s:=6.0", "wait_for_subscribers:=1", "time_factor:=2.0",
                 "schedule.speeds_mps:=[9.0]")
    rclpy.init()
    try:
        node = rclpy.create_node("command_probe")
        pub = node.create_publisher(Float64, "tunnel/set_speed", CONTROL_QOS)
        _wait_for_line(tmp_path, "simulator", "starting", 120)
        # a volatile command reaches only matched subscriptions: the recorder's and the
        # simulator's (a message published before the match is lost)
        deadline = time.monotonic() + 30
        while pub.get_subscription_count() < 2 and time.monotonic() < deadline:
            rclpy.spin_once(node, timeout_sec=0.05)
        assert pub.get_subscription_count() >= 2, "tunnel/set_speed: recorder and simulator never matched"
        pub.publish(Float64(data=9.5))
        rclpy.spin_once(node, timeout_sec=0.2)
        node.destroy_node()
    finally:
        rclpy.try_shutdown()
    assert _wait(sim, 60, tmp_path, "simulator") == 0
    _wait_until_drained(rec, tmp_path, "recorder")  # every sample recorded before SIGINT
    assert _stop(rec, tmp_path, "recorder") == 0

    log_times, stamps = collections.defaultdict(list), collections.defaultdict(list)
    with open(next(bag.glob("*.mcap")), "rb") as f:
        for _, channel, message in make_reader(f).iter_messages():
            log_times[channel.topic].append(message.log_time)
            if channel.topic in RATES:
                stamps[channel.topic].append(_stamp_ns(message.data))
    for topic, rate in RATES.items():
        lt = np.array(log_times[topic], dtype=np.int64)
        assert lt.size == 6 * rate, (topic, lt.size)
        np.testing.assert_array_equal(lt, np.array(stamps[topic], dtype=np.int64))  # log time = stamp
        span_s = (lt[-1] - lt[0]) * 1e-9
        assert (lt.size - 1) / span_s == pytest.approx(rate, rel=1e-9)  # rate on the log-time axis
    commands = np.array(log_times["/tunnel/set_speed"], dtype=np.int64)
    assert commands.size >= 1
    pitch = np.array(log_times["/encoder/pitch"])
    assert np.all((commands >= pitch[0]) & (commands <= pitch[-1]))  # same time base (sim time)
    meta = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    for entry in meta["topics_with_message_count"]:
        md = entry["topic_metadata"]
        assert md["offered_qos_profiles"], md["name"]  # rosbag2: an empty list is invalid
    pitch_qos = next(e["topic_metadata"]["offered_qos_profiles"][0] for e in meta["topics_with_message_count"]
                     if e["topic_metadata"]["name"] == "/encoder/pitch")
    assert pitch_qos["reliability"] == "reliable" and pitch_qos["depth"] == 5000


def test_player_offers_the_recorded_qos(ros_env, repo_root, tmp_path):
    from rclpy.qos import ReliabilityPolicy

    from aeroelastic_twin.bags.bagio import BagWriter, jointstate_cdr
    from aeroelastic_twin.interface import QosSpec

    bag = tmp_path / "qos_bag"
    t = np.arange(3000) * 1e-3
    with BagWriter(bag) as w:
        w.add_topic("/encoder/pitch", "sensor_msgs/msg/JointState", QosSpec(depth=7, reliability="best_effort"))
        w.add_topic("/plunge", "sensor_msgs/msg/JointState")  # the interface's: reliable, 5000
        w.write_series("/encoder/pitch", np.round(t * 1e9).astype(np.int64),
                       jointstate_cdr(t, "pitch", np.zeros(t.size), np.zeros(t.size)))
        w.write_series("/plunge", np.round(t[::2] * 1e9).astype(np.int64),
                       jointstate_cdr(t[::2], "plunge", np.zeros(t.size // 2), np.zeros(t.size // 2)))
    # A 3 s bag at a tenth of real time: the player is there until this probe has seen it
    # (at rate 1 it could end before discovery on a loaded machine); then SIGINT.
    play = _start("player", _env(ros_env, repo_root), tmp_path, f"bag:={bag}", "rate:=0.1")
    rclpy.init()
    try:
        node = rclpy.create_node("qos_probe")
        deadline = time.monotonic() + 30
        info = {}
        while time.monotonic() < deadline and len(info) < 2 and play.poll() is None:
            rclpy.spin_once(node, timeout_sec=0.1)
            for topic in ("/encoder/pitch", "/plunge"):
                pubs = node.get_publishers_info_by_topic(topic)
                if pubs:
                    info[topic] = pubs[0].qos_profile
        node.destroy_node()
    finally:
        rclpy.try_shutdown()
    assert _stop(play, tmp_path, "player") == 0
    assert info.keys() == {"/encoder/pitch", "/plunge"}, f"player's publishers not seen: {info}"
    assert info["/encoder/pitch"].reliability == ReliabilityPolicy.BEST_EFFORT
    assert info["/plunge"].reliability == ReliabilityPolicy.RELIABLE
