"""The player replays a bag written offline by `aeroelastic-twin simulate` (no /clock in
it) onto the sensor topics and publishes /clock from the bag's timestamps."""
from __future__ import annotations

import subprocess
import sys
import time

import numpy as np
import pytest
from test_nodes_live import _env, _start, _wait


@pytest.mark.ros
def test_player_publishes_sensor_topics_and_its_own_clock(ros_env, repo_root, tmp_path):
    import rclpy
    from rosgraph_msgs.msg import Clock
    from sensor_msgs.msg import JointState

    from aeroelastic_twin.nodes.ros_common import CONTROL_QOS, DATA_SUB_QOS

    bag = tmp_path / "sim_bag"
    subprocess.run([sys.executable, "-m", "aeroelastic_twin.cli", "simulate", "--config", "abdelkefi2013.yaml",
                    "--schedule", "constant:9.0:2.0", "--out", str(bag), "--pluck", "0:0.002"],
                   check=True, capture_output=True, env=ros_env, timeout=120)
    env = _env(ros_env, repo_root)
    rclpy.init()
    try:
        node = rclpy.create_node("player_probe")
        clocks, stamps = [], []
        node.create_subscription(Clock, "/clock", lambda m: clocks.append(
            m.clock.sec * 10**9 + m.clock.nanosec), CONTROL_QOS)
        node.create_subscription(JointState, "encoder/pitch", lambda m: stamps.append(
            m.header.stamp.sec * 10**9 + m.header.stamp.nanosec), DATA_SUB_QOS)
        play = _start("player", env, tmp_path, f"bag:={bag}", "rate:=1.0", "wait_for_subscribers:=1",
                      "topics:=['/encoder/pitch']")
        deadline = time.monotonic() + 60
        while play.poll() is None and time.monotonic() < deadline:
            rclpy.spin_once(node, timeout_sec=0.05)
        assert _wait(play, 5, tmp_path, "player") == 0
        # Drain what is queued for this probe (spin_once takes one message; on a loaded
        # machine it can be hundreds behind): until every encoder sample of the bag is in.
        deadline = time.monotonic() + 30
        while len(stamps) < 2000 and time.monotonic() < deadline:
            rclpy.spin_once(node, timeout_sec=0.05)
    finally:
        rclpy.try_shutdown()
    # every encoder sample of the 2 s bag (k = 0..1999), in order, stamped start + k / 1000 s
    from aeroelastic_twin.bags.bagio import read_session

    data = read_session(bag, show_progress=False)
    start = int(data.start_time_ns)  # simulated bags start at a real epoch (issue 17)
    recorded = start + np.round(data.pitch.t * 1e9).astype(np.int64)
    assert recorded.size == 2000 and len(stamps) == recorded.size
    np.testing.assert_array_equal(np.array(stamps, dtype=np.int64), recorded)
    np.testing.assert_array_equal(np.diff(stamps), 10**6)
    # the player's own /clock: bag time, never going back, inside the bag's span
    c = np.array(clocks, dtype=np.int64)
    assert c.size >= 10
    assert np.all(np.diff(c) >= 0)
    assert c.min() >= start and c.max() <= start + 2 * 10**9
