"""Faults on the simulator, recorder and player, run as processes over real DDS (issue 15):
signals at any moment, a hostile peer on the command topics, a simulator stopped with
SIGSTOP, a CPU hog beside it, a pushed namespace with the shipped params file (issue 17).

References: the interface of docs/interfaces.md (sample k stamped k / rate exactly, 1000 /
500 Hz), the simulator's documented /diagnostics keys and levels, and the 204 s schedule of
config/session.yaml (5 dwells of 40 s and 4 ramps of 1 s).
"""
from __future__ import annotations

import random
import signal
import struct
import subprocess
import sys
import time

import numpy as np
import pytest
from test_nodes_live import _env, _log, _start, _stop, _wait, _wait_for_line, _wait_until_drained

pytestmark = [pytest.mark.ros, pytest.mark.slow]

rclpy = pytest.importorskip("rclpy")

#: What each node logs once it is spinning (the signal is sent after it).
READY = {"simulator": "batches every", "recorder": "recording", "player": "replaying"}


def _stamp_ns(raw: bytes) -> int:
    sec, nsec = struct.unpack_from("<iI", raw, 4)  # CDR header, then header.stamp
    return sec * 10**9 + nsec


def _params(name: str, tmp_path, run: int, bag) -> list[str]:
    if name == "simulator":
        return ["stop_after_s:=60.0"]
    if name == "recorder":
        return [f"output:={tmp_path / f'bag_{run}'}"]
    return [f"bag:={bag}"]


@pytest.fixture(scope="module")
def long_bag(tmp_path_factory):
    """A 30 s simulated bag to replay (the offline `simulate` command)."""
    bag = tmp_path_factory.mktemp("faults") / "sim_bag"
    subprocess.run([sys.executable, "-m", "aeroelastic_twin.cli", "simulate", "--config", "abdelkefi2013.yaml",
                    "--schedule", "constant:9.0:30.0", "--out", str(bag)],
                   check=True, capture_output=True, timeout=300)
    return bag


@pytest.mark.parametrize("name", ["simulator", "recorder", "player"])
def test_sigint_and_sigterm_end_the_node_with_code_0_10_of_10(name, ros_env, repo_root, tmp_path, long_bag):
    """10 runs, SIGINT and SIGTERM in turn, at a random moment after the node is up (before
    the fix: RCLError "publisher's context is invalid", exit 1, in 4 of 5 SIGINT runs: 10 runs
    miss that with probability 0.2^5; 20 until session 9, halved for the CI time limit)."""
    env = _env(ros_env, repo_root)
    runs, batch = 10, 5
    results = []
    rng = random.Random()
    for first in range(0, runs, batch):
        procs = []
        for run in range(first, min(first + batch, runs)):
            tag = f"{name}_{run}"
            procs.append((run, tag, _start(name, env, tmp_path, *_params(name, tmp_path, run, long_bag), tag=tag)))
        for run, tag, p in procs:
            _wait_for_line(tmp_path, tag, READY[name], 120)
        for run, tag, p in procs:
            time.sleep(rng.uniform(0.0, 0.5))
            p.send_signal(signal.SIGINT if run % 2 == 0 else signal.SIGTERM)
        for run, tag, p in procs:
            code = _wait(p, 30, tmp_path, tag)
            results.append((run, code, "Traceback" in _log(tmp_path, tag)))
    bad = [(run, code, _log(tmp_path, f"{name}_{run}")[-1500:]) for run, code, tb in results if code != 0 or tb]
    assert not bad, bad
    assert len(results) == runs


_HUNG_TEARDOWN = """
import time
from aeroelastic_twin.nodes import ros_common

class HungExecutor:  # an executor whose shutdown never returns (waits without the GIL)
    def shutdown(self, timeout_sec=None):
        time.sleep(120)

ros_common.TEARDOWN_LIMIT_S = 1.0
ros_common._teardown({"executor": HungExecutor()}, 0)
print("not reached")
"""


def test_a_hung_teardown_ends_the_process_with_its_code_and_one_line(repo_root):
    """The CI failure of session 4: a recorder closed its bag and never exited (30 s). After
    close(), the ROS teardown has TEARDOWN_LIMIT_S; then exit with the node's code (0) and one
    line that names the step that hung."""
    t0 = time.monotonic()
    r = subprocess.run([sys.executable, "-c", _HUNG_TEARDOWN], cwd=repo_root, capture_output=True,
                       text=True, timeout=60)
    elapsed = time.monotonic() - t0
    assert r.returncode == 0, r.stderr
    assert "not reached" not in r.stdout
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and "teardown hung in executor shutdown" in lines[0], r.stderr
    assert elapsed < 30  # the limit (1 s) plus start-up, far below the sleep (120 s)


def _spin_probe(node, seconds: float, until=None) -> None:
    end = time.monotonic() + seconds
    while time.monotonic() < end and not (until is not None and until()):
        rclpy.spin_once(node, timeout_sec=0.05)


class _SimProbe:
    """Raw pitch stamps with arrival times, and the simulator's /diagnostics statuses."""

    def __init__(self, name: str) -> None:
        from diagnostic_msgs.msg import DiagnosticArray
        from geometry_msgs.msg import TwistStamped
        from sensor_msgs.msg import Imu, JointState

        from aeroelastic_twin.nodes.ros_common import CONTROL_QOS, DATA_SUB_QOS

        self.node = rclpy.create_node(name)
        self.pitch: list[tuple[int, float]] = []
        self.diag: list[tuple[int, dict]] = []
        self.node.create_subscription(JointState, "encoder/pitch", lambda raw: self.pitch.append(
            (_stamp_ns(raw), time.monotonic())), DATA_SUB_QOS, raw=True)
        self.node.create_subscription(DiagnosticArray, "/diagnostics", self._on_diag, CONTROL_QOS)
        # the simulator waits for a subscriber on every sensor topic
        for topic, cls in (("plunge", JointState), ("accelerometer/plunge", Imu), ("tunnel/airspeed", TwistStamped)):
            self.node.create_subscription(cls, topic, lambda raw: None, DATA_SUB_QOS, raw=True)

    def _on_diag(self, msg) -> None:
        for st in msg.status:
            if st.name == "aeroelastic_twin: simulator":
                self.diag.append((st.level[0], {kv.key: kv.value for kv in st.values}))


def test_hostile_commands_are_refused_and_cannot_end_the_simulator(ros_env, repo_root, tmp_path):
    from std_msgs.msg import Float64

    from aeroelastic_twin.nodes.ros_common import CONTROL_QOS

    env = _env(ros_env, repo_root)
    sim = _start("simulator", env, tmp_path, "stop_after_s:=8.0", "wait_for_subscribers:=1",
                 "schedule.speeds_mps:=[9.0]")
    rclpy.init()
    try:
        probe = _SimProbe("hostile_probe")
        speed = probe.node.create_publisher(Float64, "tunnel/set_speed", CONTROL_QOS)
        pluck = probe.node.create_publisher(Float64, "disturbance/pluck", CONTROL_QOS)
        # Volatile commands reach only a matched subscription: wait for the match (the
        # pitch samples prove the other direction only).
        _spin_probe(probe.node, 40, until=lambda: len(probe.pitch) > 500 and speed.get_subscription_count() >= 1
                    and pluck.get_subscription_count() >= 1)
        assert speed.get_subscription_count() >= 1 and pluck.get_subscription_count() >= 1
        # 1e6 m/s ended the node before (overflow); the others are as hostile
        for value in (1e6, float("inf"), -float("inf"), -5.0, 1e308, 51.0):
            speed.publish(Float64(data=value))
            _spin_probe(probe.node, 0.05)
        for value in (5.0, float("nan"), -float("inf"), 1e300):
            pluck.publish(Float64(data=value))
            _spin_probe(probe.node, 0.05)
        speed.publish(Float64(data=9.5))  # a good command is still obeyed
        _spin_probe(probe.node, 40, until=lambda: sim.poll() is not None)
        _spin_probe(probe.node, 30, until=lambda: len(probe.pitch) >= 8000)  # this probe may lag
        probe.node.destroy_node()
    finally:
        rclpy.try_shutdown()
    assert _wait(sim, 10, tmp_path, "simulator") == 0
    log = _log(tmp_path, "simulator")
    assert log.count("tunnel/set_speed refused") == 6, log
    assert log.count("disturbance/pluck refused") == 4, log
    assert "tunnel speed set to 9.5 m/s" in log and "Traceback" not in log
    stamps = np.array([s for s, _ in probe.pitch])
    np.testing.assert_array_equal(stamps, np.arange(8000) * 10**6)  # every sample, to the end


def test_stopped_simulator_drops_what_it_cannot_catch_up_and_says_so(ros_env, repo_root, tmp_path):
    """SIGSTOP for 3 s (max_catchup_s 1 s): after SIGCONT the node publishes the newest 1 s in
    catch-up batches, drops the older 2 s (counted) and reports WARN; stamps stay exact."""
    env = _env(ros_env, repo_root)
    sim = _start("simulator", env, tmp_path, "stop_after_s:=10.0", "wait_for_subscribers:=1",
                 "schedule.speeds_mps:=[9.0]", "max_catchup_s:=1.0", "diagnostics_period_s:=0.25")
    rclpy.init()
    try:
        probe = _SimProbe("stop_probe")
        _spin_probe(probe.node, 40, until=lambda: len(probe.pitch) > 2000)
        sim.send_signal(signal.SIGSTOP)
        _spin_probe(probe.node, 3.0)
        sim.send_signal(signal.SIGCONT)
        _spin_probe(probe.node, 30, until=lambda: sim.poll() is not None)
        # the final status (at stop_after_s) and every sample published before it: this
        # probe may be behind on a loaded machine
        _spin_probe(probe.node, 30, until=lambda: probe.diag and probe.diag[-1][1].get("sim_time_s") == "10.0"
                    and len(probe.pitch) + int(probe.diag[-1][1]["samples_dropped"]) >= 10000)
        probe.node.destroy_node()
    finally:
        rclpy.try_shutdown()
    assert _wait(sim, 10, tmp_path, "simulator") == 0
    stamps = np.array([s for s, _ in probe.pitch]) // 10**6  # sample index k
    dropped = int(probe.diag[-1][1]["samples_dropped"])
    assert 1500 <= dropped <= 2500  # about 3 s stopped - 1 s caught up
    assert stamps.size + dropped == 10000  # every sample either published or counted
    gaps = np.flatnonzero(np.diff(stamps) != 1)
    assert gaps.size == 1 and stamps[gaps[0] + 1] - stamps[gaps[0]] - 1 == dropped  # one clean gap
    assert any(level == 1 and int(v["samples_dropped_window"]) == dropped for level, v in probe.diag)
    assert probe.diag[-1][0] == 0  # back to OK by itself
    assert "samples (" in _log(tmp_path, "simulator") and "dropped" in _log(tmp_path, "simulator")


def test_simulator_holds_real_time_beside_a_cpu_hog(ros_env, repo_root, tmp_path):
    """A busy-loop process beside the simulator (before: 646 of 1000 pitch samples a second,
    gaps up to 18 ms, nothing said): every sample arrives, none dropped, the simulator never
    more than 1 s behind its sample clock by its own account."""
    env = _env(ros_env, repo_root)
    hog = subprocess.Popen([sys.executable, "-c", "while True:\n    pass\n"])
    try:
        sim = _start("simulator", env, tmp_path, "stop_after_s:=8.0", "wait_for_subscribers:=1",
                     "schedule.speeds_mps:=[9.0]")
        rclpy.init()
        try:
            probe = _SimProbe("hog_probe")
            _spin_probe(probe.node, 60, until=lambda: sim.poll() is not None)
            # beside the hog this probe falls behind (see below): take what is queued for it
            _spin_probe(probe.node, 30, until=lambda: len(probe.pitch) >= 8000 and probe.diag
                        and probe.diag[-1][1].get("sim_time_s") == "8.0")
            probe.node.destroy_node()
        finally:
            rclpy.try_shutdown()
    finally:
        hog.kill()
        hog.wait()
    assert _wait(sim, 10, tmp_path, "simulator") == 0
    stamps = np.array([s for s, _ in probe.pitch])
    np.testing.assert_array_equal(stamps, np.arange(8000) * 10**6)
    wall = np.array([w for _, w in probe.pitch])
    # Never ahead of real time. (No upper bound on the probe's span: on a loaded machine it is
    # the probe, a Python subscriber in this process, that falls behind; how far the simulator
    # itself fell behind is its own lag_max_ms below, and its speed is bench_simulator.py's.)
    assert wall[-1] - wall[0] > 7.5
    last = probe.diag[-1][1]
    assert int(last["samples_dropped"]) == 0
    assert float(last["lag_max_ms"]) < 1000.0


def test_params_file_applies_under_a_pushed_namespace(ros_env, repo_root, tmp_path):
    """config/session.yaml keys nodes as /**/simulator, so __ns:=/rig1 keeps the 40 s dwells
    (before: keyed 'simulator', silently dropped, 20 s dwells)."""
    cmd = [sys.executable, "-m", "aeroelastic_twin.nodes.simulator", "--ros-args", "-r", "__ns:=/rig1",
           "--params-file", str(repo_root / "config" / "session.yaml"), "-p", "stop_after_s:=0.2"]
    r = subprocess.run(cmd, capture_output=True, text=True, env=_env(ros_env, repo_root), timeout=120)
    assert r.returncode == 0, r.stderr
    out = r.stdout + r.stderr
    assert "[rig1.simulator]" in out  # the namespace was pushed
    assert "schedule 204 s" in out, out  # 5 x 40 s dwells + 4 x 1 s ramps


def test_stopped_recorder_reports_its_queue_lag_and_loses_nothing(ros_env, repo_root, tmp_path):
    """SIGSTOP the recorder for 1.5 s: the pitch samples wait (a stopped process receives
    nothing; the reliable publishers keep the last 5 s, DATA_QOS), so after SIGCONT its status
    reports a queue lag of about 1.5 s (WARN), and the bag has every sample. (Stopped for
    longer than the publishers' 5 s, the oldest samples are lost.)"""
    from diagnostic_msgs.msg import DiagnosticArray

    from aeroelastic_twin.bags.bagio import read_session
    from aeroelastic_twin.nodes.ros_common import CONTROL_QOS

    env = _env(ros_env, repo_root)
    bag = tmp_path / "bag"
    rec = _start("recorder", env, tmp_path, f"output:={bag}", "diagnostics_period_s:=0.25")
    _wait_for_line(tmp_path, "recorder", "recording", 120)
    sim = _start("simulator", env, tmp_path, "stop_after_s:=8.0", "wait_for_subscribers:=1",
                 "schedule.speeds_mps:=[9.0]")
    statuses = []
    rclpy.init()
    try:
        node = rclpy.create_node("recorder_diag_probe")
        node.create_subscription(DiagnosticArray, "/diagnostics", lambda m: statuses.extend(
            (st.level[0], {kv.key: kv.value for kv in st.values}) for st in m.status
            if st.name == "aeroelastic_twin: recorder"), CONTROL_QOS)
        _wait_for_line(tmp_path, "simulator", "starting", 120)
        # 2 s of data flowing, and this probe matched (it hears the recorder's statuses):
        # else the WARN right after SIGCONT can come before the match
        t_flow = time.monotonic() + 2.0
        _spin_probe(node, 60, until=lambda: statuses and time.monotonic() >= t_flow)
        assert statuses, "no recorder status on /diagnostics"
        rec.send_signal(signal.SIGSTOP)
        time.sleep(1.5)
        rec.send_signal(signal.SIGCONT)
        _spin_probe(node, 30, until=lambda: sim.poll() is not None)
        _wait_until_drained(rec, tmp_path, "recorder")  # every sample recorded before SIGINT
        n = len(statuses)
        _spin_probe(node, 10, until=lambda: len(statuses) >= n + 2)  # two statuses of the drained recorder
        node.destroy_node()
    finally:
        rclpy.try_shutdown()
    assert _wait(sim, 10, tmp_path, "simulator") == 0
    assert _stop(rec, tmp_path, "recorder") == 0
    late = [float(v["queue_lag_ms"]) for level, v in statuses if level == 1]
    assert late and 1000.0 <= max(late) <= 3500.0, statuses
    assert statuses[-1][0] == 0  # recovered by itself
    t = read_session(bag, show_progress=False).pitch.t
    assert t.size == 8000  # nothing lost while stopped


_COUNTING_SUBSCRIBER = """
import sys, time, rclpy
from geometry_msgs.msg import TwistStamped
from sensor_msgs.msg import Imu, JointState
from aeroelastic_twin.nodes.ros_common import DATA_SUB_QOS
rclpy.init()
n = rclpy.create_node('counting_subscriber')
c = {'n': 0, 'last': time.monotonic()}
def on_pitch(m):
    c['n'] += 1
    c['last'] = time.monotonic()
n.create_subscription(JointState, 'encoder/pitch', on_pitch, DATA_SUB_QOS, raw=True)
for topic, cls in (('plunge', JointState), ('accelerometer/plunge', Imu), ('tunnel/airspeed', TwistStamped)):
    n.create_subscription(cls, topic, lambda m: None, DATA_SUB_QOS, raw=True)
print('subscribed', flush=True)
# until every sample is in, or none came for argv[2] s after the first (the rest is lost)
want, quiet = int(sys.argv[1]), float(sys.argv[2])
while c['n'] < want and not (c['n'] and time.monotonic() - c['last'] > quiet):
    rclpy.spin_once(n, timeout_sec=0.1)
print('COUNT', c['n'], flush=True)
"""


def test_simulator_at_its_end_waits_for_a_stopped_subscriber_to_confirm_every_sample(ros_env, repo_root, tmp_path):
    """A subscriber stopped (SIGSTOP) over the last second of the run and resumed 1 s after
    its end gets every sample (4000 of 4000 at 1 kHz): the simulator waits for its
    subscribers' acknowledgements (ros_common.wait_for_acks, up to ACK_LIMIT_S). Before, it
    exited at stop_after_s and destroyed its writers, and the samples that had not fit the
    stopped subscriber's DDS queue could no longer be repaired: 2990, 3013 and 3000 of 4000
    arrived (3 of 3 runs). The CI-class failure it explains: a stalled estimator's last
    5 encoder samples never came ("up to t = 15.994 s", under load)."""
    env = _env(ros_env, repo_root)
    log = open(tmp_path / "sub.log", "w")
    sub = subprocess.Popen([sys.executable, "-c", _COUNTING_SUBSCRIBER, "4000", "15"], env=env, stdout=log,
                           stderr=subprocess.STDOUT)
    _wait_for_line(tmp_path, "sub", "subscribed", 120)
    sim = _start("simulator", env, tmp_path, "stop_after_s:=4.0", "wait_for_subscribers:=1",
                 "schedule.speeds_mps:=[9.0]")
    try:
        _wait_for_line(tmp_path, "simulator", "starting", 120)
        time.sleep(3.0)  # about 3 s of the 4 s run: the stop covers its end
        sub.send_signal(signal.SIGSTOP)
        time.sleep(2.0)
        sub.send_signal(signal.SIGCONT)
        assert _wait(sim, 30, tmp_path, "simulator") == 0
        assert sub.wait(timeout=120) == 0
    finally:
        sub.send_signal(signal.SIGCONT)
    out = _log(tmp_path, "sub")
    counts = [ln for ln in out.splitlines() if ln.startswith("COUNT")]
    assert counts == ["COUNT 4000"], out[-2000:] + _log(tmp_path, "simulator")[-2000:]


def test_recorder_stopped_by_a_signal_records_what_was_delivered_before_it(ros_env, repo_root, tmp_path):
    """A burst of 9000 pitch messages, every one acknowledged by the recorder's DDS layer
    (wait_for_all_acked), then SIGINT at once: the bag holds all 4000 (after a signal the
    recorder takes what DDS delivered before it closes: ros_common.run_node's drain).
    Before, it stopped spinning at the signal and closed the bag without those it had not
    dispatched yet, although the reliable publisher counted them as received: 3698 of 4000
    and 8913 of 9000 recorded in 2 of 7 runs (in the others the acknowledgement came after
    the recorder had dispatched them all, so this shows the race only sometimes)."""
    from rclpy.duration import Duration
    from rclpy.qos import QoSProfile
    from sensor_msgs.msg import JointState

    from aeroelastic_twin.bags.bagio import iter_raw
    from aeroelastic_twin.nodes.ros_common import DATA_QOS

    env = _env(ros_env, repo_root)
    bag = tmp_path / "bag"
    rec = _start("recorder", env, tmp_path, f"output:={bag}", "topics:=['encoder/pitch']")
    _wait_for_line(tmp_path, "recorder", "recording", 120)
    n = 9000  # under the recorder's queue of 10000 (DATA_SUB_QOS)
    rclpy.init()
    try:
        node = rclpy.create_node("burst_probe")
        pub = node.create_publisher(JointState, "encoder/pitch", QoSProfile(
            reliability=DATA_QOS.reliability, durability=DATA_QOS.durability, depth=n))
        _spin_probe(node, 60, until=lambda: pub.get_subscription_count() >= 1)
        assert pub.get_subscription_count() >= 1, "the recorder never matched"
        _spin_probe(node, 1.0)  # the recorder's side of the match completes a moment later
        m = JointState(name=["pitch"], position=[0.0], velocity=[0.0])
        for k in range(n):
            m.header.stamp.sec, m.header.stamp.nanosec = divmod(k * 10**6, 10**9)
            pub.publish(m)
        acked = pub.wait_for_all_acked(Duration(seconds=30))
        rec.send_signal(signal.SIGINT)
        code = _wait(rec, 60, tmp_path, "recorder")
        node.destroy_node()
    finally:
        rclpy.try_shutdown()
    assert acked, "the recorder's DDS layer never acknowledged the burst"
    assert code == 0, _log(tmp_path, "recorder")
    stamps = [_stamp_ns(raw) for topic, _, _, raw in iter_raw(bag) if topic == "/encoder/pitch"]
    assert stamps == [k * 10**6 for k in range(n)], (len(stamps), _log(tmp_path, "recorder")[-1500:])
