"""The node suite over real DDS: nodes in separate processes, localhost discovery, a random
ROS_DOMAIN_ID per test (conftest.py).

References: the fixed sensor interface of docs/interfaces.md (1000 / 500 / 500 / 20 Hz, stamps
k * dt, Imu orientation_covariance[0] = -1) and issue 5's list of what must be shown.
"""
from __future__ import annotations

import collections
import json
import os
import shutil
import signal
import subprocess
import sys
import time
import warnings
from pathlib import Path

import numpy as np
import pytest

pytestmark = [pytest.mark.ros, pytest.mark.slow]

rclpy = pytest.importorskip("rclpy")


# -- helpers ----------------------------------------------------------------------------
def _env(ros_env: dict[str, str], repo_root: Path) -> dict[str, str]:
    env = dict(ros_env)
    env["PYTHONPATH"] = str(repo_root) + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    env["PYTHONUNBUFFERED"] = "1"
    return env


def _start(name: str, env: dict, log_dir: Path, *params: str, prefix: list[str] | None = None,
           tag: str = "") -> subprocess.Popen:
    cmd = [*(prefix or []), sys.executable, "-m", f"aeroelastic_twin.nodes.{name}", "--ros-args"]
    for p in params:
        cmd += ["-p", p]
    log = open(log_dir / f"{tag or name}.log", "w")
    return subprocess.Popen(cmd, env=env, stdout=log, stderr=subprocess.STDOUT)


def _log(log_dir: Path, name: str) -> str:
    return (log_dir / f"{name}.log").read_text()


def _wait(p: subprocess.Popen, timeout: float, log_dir: Path, name: str) -> int:
    try:
        return p.wait(timeout=timeout)
    except subprocess.TimeoutExpired:
        p.kill()
        p.wait()
        pytest.fail(f"{name} did not finish in {timeout} s:\n{_log(log_dir, name)[-3000:]}")


def _wait_for_idle(log_dir: Path, name: str, timeout: float = 60.0) -> None:
    """Wait for the estimator's 'idle' line: its final estimate (OnlineEstimator.finish)
    is published just before it. (That the recorder has it is _wait_until_drained's.)"""
    deadline = time.monotonic() + timeout
    while "idle: inputs silent" not in _log(log_dir, name):
        if time.monotonic() > deadline:
            pytest.fail(f"{name} never went idle:\n{_log(log_dir, name)[-3000:]}")
        time.sleep(0.1)


def _main_thread_sleeps(pid: int) -> bool | None:
    """True if the process's main thread is asleep (state S), None if it is gone."""
    try:
        stat = Path(f"/proc/{pid}/task/{pid}/stat").read_text()
    except OSError:
        return None
    return stat.rsplit(")", 1)[1].split()[0] == "S"


def _wait_until_drained(p: subprocess.Popen, log_dir: Path, name: str, timeout: float = 60.0,
                        quiet_s: float = 0.3) -> None:
    """Wait until node ``p`` has dispatched what DDS delivered to it: its main thread (the
    executor's; a node spins there) sleeps for ``quiet_s`` at a stretch. Call it once the
    publishers are done: a node with messages still queued is running or waiting to run
    (state R), so on a loaded machine this waits as long as the node needs, where a fixed
    sleep before SIGINT lost the tail (the node stops spinning at the signal)."""
    deadline = time.monotonic() + timeout
    since = None
    while time.monotonic() < deadline:
        asleep = _main_thread_sleeps(p.pid)
        if asleep is None or p.poll() is not None:
            return  # it ended: its exit code and output say the rest
        now = time.monotonic()
        if not asleep:
            since = None
        elif since is None:
            since = now
        elif now - since >= quiet_s:
            return
        time.sleep(0.01)
    pytest.fail(f"{name} was still busy {timeout} s after its input ended:\n{_log(log_dir, name)[-3000:]}")


def _spin_until(spin_once, cond, timeout: float) -> bool:
    """Spin a probe (``spin_once()``) until ``cond()`` or the timeout; return cond()."""
    deadline = time.monotonic() + timeout
    while not cond() and time.monotonic() < deadline:
        spin_once()
    return cond()


def _stop(p: subprocess.Popen, log_dir: Path, name: str, sig: int = signal.SIGINT) -> int:
    if p.poll() is None:
        p.send_signal(sig)
    return _wait(p, 20.0, log_dir, name)


def _wait_for_endpoints(topic: str, publishers: int, subscribers: int, timeout: float) -> None:
    """Wait until the ROS graph shows this many publishers and subscribers on ``topic``."""
    import rclpy

    rclpy.init()
    try:
        node = rclpy.create_node("graph_probe")
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if (node.count_publishers(topic) >= publishers
                    and node.count_subscribers(topic) >= subscribers):
                time.sleep(1.0)  # discovery seen here; give the two endpoints time to match
                return
            rclpy.spin_once(node, timeout_sec=0.1)
        raise AssertionError(f"{topic}: fewer than {publishers} publishers / {subscribers} "
                             f"subscribers after {timeout} s")
    finally:
        rclpy.try_shutdown()


def _wait_for_line(log_dir: Path, name: str, text: str, timeout: float) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if text in _log(log_dir, name):
            return
        time.sleep(0.05)
    pytest.fail(f"{name} never logged {text!r}:\n{_log(log_dir, name)[-3000:]}")


def _bag_counts(path: Path) -> collections.Counter:
    from aeroelastic_twin.bags.bagio import iter_raw

    return collections.Counter(topic for topic, _, _, _ in iter_raw(path))


def _estimates(path: Path) -> dict[str, np.ndarray]:
    """The recorded estimates as numeric columns by field (interface.estimate_columns)."""
    from aeroelastic_twin.bags.bagio import iter_raw, typestore
    from aeroelastic_twin.interface import estimate_columns, estimate_from_message

    ts = typestore()
    est = [estimate_from_message(ts.deserialize_cdr(raw, mt)) for topic, mt, _, raw in iter_raw(path)
           if topic == "/estimator/estimate"]
    return {k: c for k, c in estimate_columns(est).items() if c.dtype == float} if est else {}


SENSOR_COUNTS_PER_S = {"/encoder/pitch": 1000, "/plunge": 500, "/accelerometer/plunge": 500,
                       "/tunnel/airspeed": 20}


# -- isolation: a domain ID per test, machine-wide (conftest.py) --------------------------
_CLAIM_ALL = """
import sys
sys.path.insert(0, sys.argv[1])
import conftest
got = []
try:
    while True:
        got.append(conftest._claim_domain_id())
except RuntimeError as exc:
    print('REFUSED', exc)
print('CLAIMED', ' '.join(str(d) for d, _ in got))
"""


def test_a_domain_id_claimed_by_a_test_is_not_handed_to_another_run(ros_domain_id, repo_root):
    """Another pytest run on this machine (another engineer's, a CI job) claims every domain
    ID it can get: it gets each free one once, never this test's; then it is refused. Before,
    each run drew its IDs alone, so two concurrent runs shared a domain 1 time in 101 per
    test pair, each seeing the other's topics (LOCALHOST discovery)."""
    r = subprocess.run([sys.executable, "-c", _CLAIM_ALL, str(repo_root / "test")], capture_output=True,
                       text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    claimed = [int(x) for x in r.stdout.split("CLAIMED")[1].split()]
    assert ros_domain_id not in claimed and len(set(claimed)) == len(claimed)
    assert set(claimed) <= set(range(1, 102))
    # all the others but those that other runs hold now (one each, while a test runs)
    assert len(claimed) >= 90, claimed
    assert "REFUSED" in r.stdout


# -- the rate test (10 s of real time) ---------------------------------------------------
def test_sensor_topics_arrive_at_their_rates_with_exact_stamps(ros_env, repo_root, tmp_path):
    from geometry_msgs.msg import TwistStamped
    from rclpy.experimental import EventsExecutor
    from sensor_msgs.msg import Imu, JointState

    from aeroelastic_twin.nodes.ros_common import DATA_SUB_QOS
    from aeroelastic_twin.rig.schedule import SpeedSchedule

    times, speeds = [0.0, 4.0, 6.0, 10.0], [8.0, 8.0, 9.0, 9.0]
    rclpy.init()
    try:
        node = rclpy.create_node("rate_probe")
        got = collections.defaultdict(list)  # topic -> (stamp ns, value, wall s)

        def keep(topic, value):
            return lambda m: got[topic].append((m.header.stamp.sec * 10**9 + m.header.stamp.nanosec,
                                                value(m), time.monotonic()))
        node.create_subscription(JointState, "encoder/pitch",
                                 keep("pitch", lambda m: (list(m.name), m.position[0])), DATA_SUB_QOS)
        node.create_subscription(JointState, "plunge", keep("plunge", lambda m: m.position[0]), DATA_SUB_QOS)
        # REP 145: -1 in element 0 of the covariances of what is not measured
        node.create_subscription(Imu, "accelerometer/plunge", keep("accel", lambda m: (
            m.orientation_covariance[0], m.angular_velocity_covariance[0], m.header.frame_id)), DATA_SUB_QOS)
        node.create_subscription(TwistStamped, "tunnel/airspeed",
                                 keep("speed", lambda m: m.twist.linear.x), DATA_SUB_QOS)
        ex = EventsExecutor()
        ex.add_node(node)
        sim = _start("simulator", _env(ros_env, repo_root), tmp_path, "stop_after_s:=10.0",
                     "wait_for_subscribers:=1", f"schedule.times_s:={times}", f"schedule.speeds_mps:={speeds}",
                     "turbulence.intensity_mps:=0.05")
        deadline = time.monotonic() + 40
        while sim.poll() is None and time.monotonic() < deadline:
            ex.spin_once(timeout_sec=0.05)
        assert _wait(sim, 5, tmp_path, "simulator") == 0, _log(tmp_path, "simulator")
        # This probe (Python callbacks) may be seconds behind on a loaded machine: take
        # what is queued for it until every topic is complete (the counts are asserted below).
        want = {"pitch": 10000, "plunge": 5000, "accel": 5000, "speed": 200}
        _spin_until(lambda: ex.spin_once(timeout_sec=0.05),
                    lambda: all(len(got[k]) >= n for k, n in want.items()), 30)
        node.destroy_node()
    finally:
        rclpy.try_shutdown()
    log = _log(tmp_path, "simulator")
    assert "20200 messages published" in log
    for topic, rate in (("pitch", 1000), ("plunge", 500), ("accel", 500), ("speed", 20)):
        stamps = np.array([s for s, _, _ in got[topic]], dtype=np.int64)
        n = 10 * rate
        assert stamps.size == n, f"{topic}: {stamps.size} samples, expected {n}"
        # no gap in the step counter, stamps exactly k * dt (integer ns)
        np.testing.assert_array_equal(stamps, np.arange(n, dtype=np.int64) * (10**9 // rate))
    wall = np.array([w for _, _, w in got["pitch"]])
    assert 9.0 < wall[-1] - wall[0] < 11.5  # paced at real time
    assert all(v[0] == ["pitch"] for _, v, _ in got["pitch"][:10])
    assert all(v == (-1.0, -1.0, "aeroelastic_rig") for _, v, _ in got["accel"])
    t_speed = np.array([s for s, _, _ in got["speed"]]) * 1e-9
    u = np.array([v for _, v, _ in got["speed"]])
    np.testing.assert_allclose(u, SpeedSchedule(tuple(times), tuple(speeds))(t_speed), atol=0.005 + 1e-9)


# -- recorder, estimator, player: published = recorded, replay = live --------------------
def test_recorder_keeps_every_sample_and_replay_reproduces_the_estimator(ros_env, repo_root, tmp_path):
    env = _env(ros_env, repo_root)
    est_params = ("min_dwell_s:=2.0", "window_s:=4.0", "lco_window_s:=2.0")
    bag1, bag2 = tmp_path / "live_bag", tmp_path / "replay_bag"
    rec = _start("recorder", env, tmp_path, f"output:={bag1}", "flush_period_s:=0.5")
    est = _start("estimator", env, tmp_path, *est_params)
    # as for the replay below: the recorder must have matched the estimator's output before
    # the first sample, or it misses the first (volatile) estimate (seen: 5 of 6 recorded)
    _wait_for_endpoints("/estimator/estimate", publishers=1, subscribers=1, timeout=20)
    sim = _start("simulator", env, tmp_path, "stop_after_s:=6.0", "wait_for_subscribers:=2",
                 "schedule.speeds_mps:=[9.5]", "plucks.each_dwell_m:=0.005")

    # while it runs: a bad live parameter update is refused with a reason
    rclpy.init()
    try:
        from rcl_interfaces.msg import Parameter as ParamMsg
        from rcl_interfaces.msg import ParameterType, ParameterValue
        from rcl_interfaces.srv import SetParameters

        node = rclpy.create_node("param_probe")
        cli = node.create_client(SetParameters, "/estimator/set_parameters")
        assert cli.wait_for_service(timeout_sec=20)

        def set_param(name, value):
            req = SetParameters.Request(parameters=[ParamMsg(name=name, value=ParameterValue(
                type=ParameterType.PARAMETER_DOUBLE, double_value=value))])
            fut = cli.call_async(req)
            rclpy.spin_until_future_complete(node, fut, timeout_sec=10)
            return fut.result().results[0]
        bad = set_param("error_margin", 0.5)  # above warn_margin = 0.3
        assert not bad.successful and "error_margin" in bad.reason and "warn_margin" in bad.reason
        out_of_range = set_param("warn_margin", 5.0)  # outside the declared [-1, 1]
        assert not out_of_range.successful
        assert set_param("warn_margin", 0.35).successful
        node.destroy_node()
    finally:
        rclpy.try_shutdown()

    assert _wait(sim, 40, tmp_path, "simulator") == 0
    _wait_for_idle(tmp_path, "estimator")
    assert _stop(est, tmp_path, "estimator") == 0
    _wait_until_drained(rec, tmp_path, "recorder")  # the final estimate recorded
    assert _stop(rec, tmp_path, "recorder") == 0
    counts = _bag_counts(bag1)  # opens with rosbags after SIGINT
    for topic, rate in SENSOR_COUNTS_PER_S.items():
        assert counts[topic] == 6 * rate, (topic, counts)
    assert "12120 messages published" in _log(tmp_path, "simulator")
    live = _estimates(bag1)
    assert live["stamp_s"].size >= 4 and np.isfinite(live["frequencies_hz[0]"]).any()  # identified
    # the last estimate is the final one (OnlineEstimator.finish): at the last encoder
    # sample (6 s at 1 kHz from t = 0: 5.999 s), not at an update boundary
    assert live["stamp_s"][-1] == pytest.approx(5.999, abs=1e-9) and live["stamp_s"][-2] == 5.0

    # replay the sensor topics at twice real time into a fresh estimator
    rec2 = _start("recorder", env, tmp_path, f"output:={bag2}", "topics:=['estimator/estimate']", tag="recorder2")
    est2 = _start("estimator", env, tmp_path, *est_params, tag="estimator2")
    # Estimates are volatile: recorder2 must have matched estimator2's output before the
    # replay starts, or it misses the first ones (the player only waits for estimator2).
    _wait_for_endpoints("/estimator/estimate", publishers=1, subscribers=1, timeout=20)
    play = _start("player", env, tmp_path, f"bag:={bag1}", "rate:=2.0", "wait_for_subscribers:=1",
                  "topics:=['/encoder/pitch','/plunge','/accelerometer/plunge','/tunnel/airspeed']")
    assert _wait(play, 40, tmp_path, "player") == 0, _log(tmp_path, "player")
    _wait_for_idle(tmp_path, "estimator2")
    assert _stop(est2, tmp_path, "estimator2") == 0
    _wait_until_drained(rec2, tmp_path, "recorder2")
    assert _stop(rec2, tmp_path, "recorder2") == 0
    replay = _estimates(bag2)
    assert replay.keys() == live.keys()
    for key in live:
        np.testing.assert_allclose(replay[key], live[key], rtol=1e-9, atol=1e-12, equal_nan=True, err_msg=key)


# -- SIGKILL: the bag is readable up to about the last second ------------------------------
def test_killed_recorder_leaves_a_readable_bag(ros_env, repo_root, tmp_path):
    from aeroelastic_twin.bags.bagio import read_session

    env = _env(ros_env, repo_root)
    bag = tmp_path / "bag"
    rec = _start("recorder", env, tmp_path, f"output:={bag}", "flush_period_s:=0.5")
    sim = _start("simulator", env, tmp_path, "stop_after_s:=30.0", "wait_for_subscribers:=1",
                 "wait_timeout_s:=120.0")
    _wait_for_line(tmp_path, "simulator", "starting", 120)
    time.sleep(4.0)
    rec.kill()  # SIGKILL: no chance to close the bag
    rec.wait()
    sim_time_at_kill = 4.0
    _stop(sim, tmp_path, "simulator")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the truncated file is reported as a BagWarning
        data = read_session(bag, require=("pitch",), show_progress=False)
    t = data.pitch.t
    assert t[-1] > sim_time_at_kill - 1.5, f"only {t[-1]:.2f} s of {sim_time_at_kill} s survived"
    np.testing.assert_allclose(np.diff(t), 1e-3, atol=1e-9)  # contiguous up to the cut


# -- the .rrd of the Rerun logger ---------------------------------------------------------
def test_rerun_logger_writes_expected_entities(ros_env, repo_root, tmp_path):
    import rerun.chunk as rc

    env = _env(ros_env, repo_root)
    rrd = tmp_path / "s.rrd"
    log = _start("rerun_logger", env, tmp_path, f"output:={rrd}")
    # the logger's own /diagnostics status, heard by a probe: OK while the samples come, WARN
    # once the encoder has been silent for stale_after_s (2 s) after the simulator's end
    probe = subprocess.Popen([sys.executable, "-c", DIAG_PROBE, "150"], env=env, stdout=subprocess.PIPE,
                             stderr=subprocess.STDOUT, text=True)
    sim = _start("simulator", env, tmp_path, "stop_after_s:=3.0", "wait_for_subscribers:=1", "wait_timeout_s:=120.0",
                 "schedule.times_s:=[0.0, 3.0]", "schedule.speeds_mps:=[8.0, 9.0]")
    assert _wait(sim, 150, tmp_path, "simulator") == 0
    heard, _ = probe.communicate(timeout=160)
    statuses = json.loads(heard.strip().splitlines()[-1])
    oks = [st for st in statuses if st[0] == 0 and st[2] > 0]
    assert oks and "logging to" in oks[0][1], statuses
    assert statuses[-1][0] == 1 and statuses[-1][1].startswith("no encoder/pitch samples for "), statuses
    _wait_until_drained(log, tmp_path, "rerun_logger")  # every sample taken before SIGINT
    assert _stop(log, tmp_path, "rerun_logger") == 0
    rows: collections.Counter = collections.Counter()
    for ch in rc.RrdReader(rrd).store().stream().to_chunks():
        if not ch.is_static:
            rows[str(ch.entity_path)] += ch.num_rows
    assert rows["/sensors/pitch/alpha"] == 3000
    assert rows["/sensors/plunge/h"] == rows["/sensors/accel/h_ddot"] == 1500
    assert rows["/sensors/airspeed"] == 60
    # eigenvalues logged as U ramps 8 -> 9 m/s in steps of 0.05 m/s: about 20 frames
    assert 15 <= rows["/model/eigenvalues"] <= 25
    assert rows["/sensors/pitch/phase_portrait"] >= 3


DIAG_PROBE = """
import json, sys, time, rclpy
from diagnostic_msgs.msg import DiagnosticArray
from aeroelastic_twin.nodes.ros_common import CONTROL_QOS
rclpy.init()
n = rclpy.create_node('diag_probe')
seen = []
def on(m):
    for st in m.status:
        if st.name == 'aeroelastic_twin: rerun logger':
            rows = int(next((kv.value for kv in st.values if kv.key == 'encoder_samples'), '0'))
            seen.append((st.level[0], st.message, rows))
n.create_subscription(DiagnosticArray, '/diagnostics', on, CONTROL_QOS)
end = time.monotonic() + float(sys.argv[1])
while time.monotonic() < end and not (any(s[2] > 0 for s in seen) and seen[-1][0] == 1):
    rclpy.spin_once(n, timeout_sec=0.1)
print(json.dumps(seen), flush=True)
"""


# -- two hosts: network namespaces joined by a veth pair ----------------------------------
def _sh(*cmd: str) -> None:
    subprocess.run(cmd, check=True, capture_output=True, text=True, timeout=20)


@pytest.fixture
def two_hosts():
    if os.geteuid() != 0 or shutil.which("ip") is None:
        pytest.skip("needs root and iproute2's `ip` to create network namespaces")
    tag = f"{os.getpid() % 10000}"
    a, b = f"twinA{tag}", f"twinB{tag}"
    try:
        _sh("ip", "netns", "add", a)
        _sh("ip", "netns", "add", b)
        _sh("ip", "link", "add", f"va{tag}", "type", "veth", "peer", "name", f"vb{tag}")
        _sh("ip", "link", "set", f"va{tag}", "netns", a)
        _sh("ip", "link", "set", f"vb{tag}", "netns", b)
        for ns, dev, ip in ((a, f"va{tag}", "10.231.7.1/24"), (b, f"vb{tag}", "10.231.7.2/24")):
            _sh("ip", "-n", ns, "addr", "add", ip, "dev", dev)
            _sh("ip", "-n", ns, "link", "set", dev, "up", "multicast", "on")
            _sh("ip", "-n", ns, "link", "set", "lo", "up")
            _sh("ip", "-n", ns, "route", "add", "224.0.0.0/4", "dev", dev)  # DDS discovery
        yield a, b
    finally:
        for ns in (a, b):
            subprocess.run(["ip", "netns", "del", ns], capture_output=True, timeout=20)


PROBE = """
import sys, time, rclpy
from diagnostic_msgs.msg import DiagnosticArray
from sensor_msgs.msg import JointState
from aeroelastic_twin.nodes.ros_common import DATA_QOS
rclpy.init()
n = rclpy.create_node('probe_b')
c = {'pitch': 0, 'state': 0}
n.create_subscription(JointState, 'encoder/pitch', lambda m: c.__setitem__('pitch', c['pitch'] + 1), DATA_QOS)
n.create_subscription(DiagnosticArray, 'estimator/estimate', lambda m: c.__setitem__('state', c['state'] + 1), DATA_QOS)
from sensor_msgs.msg import Imu
from geometry_msgs.msg import TwistStamped
# subscribe to every sensor topic, so that the simulator waits for this probe too
n.create_subscription(JointState, 'plunge', lambda m: None, DATA_QOS)
n.create_subscription(Imu, 'accelerometer/plunge', lambda m: None, DATA_QOS)
n.create_subscription(TwistStamped, 'tunnel/airspeed', lambda m: None, DATA_QOS)
# until every encoder sample and 3 estimates are in (a fixed window ended too early when
# start-up and discovery were slow), or the deadline (argv[1] s)
end = time.monotonic() + float(sys.argv[1])
while time.monotonic() < end and not (c['pitch'] >= 5000 and c['state'] >= 3):
    rclpy.spin_once(n, timeout_sec=0.1)
print('COUNTS', c['pitch'], c['state'], flush=True)
"""


def test_two_hosts_discover_each_other_over_a_veth_pair(two_hosts, ros_env, repo_root, tmp_path):
    a, b = two_hosts
    env = _env(ros_env, repo_root)
    # Across hosts: subnet discovery (multicast) and UDP only (no shared memory shortcut).
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "SUBNET"
    env["FASTDDS_BUILTIN_TRANSPORTS"] = "UDPv4"
    est = _start("estimator", env, tmp_path, "min_dwell_s:=2.0", "window_s:=4.0", "lco_window_s:=2.0",
                 prefix=["ip", "netns", "exec", b])
    probe_log = open(tmp_path / "probe.log", "w")
    probe = subprocess.Popen(["ip", "netns", "exec", b, sys.executable, "-c", PROBE, "90"], env=env,
                             stdout=probe_log, stderr=subprocess.STDOUT)
    sim = _start("simulator", env, tmp_path, "stop_after_s:=5.0", "wait_for_subscribers:=2", "wait_timeout_s:=120.0",
                 "schedule.speeds_mps:=[9.5]", "plucks.each_dwell_m:=0.005", prefix=["ip", "netns", "exec", a])
    assert _wait(sim, 150, tmp_path, "simulator") == 0, _log(tmp_path, "simulator")
    probe.wait(timeout=90)
    _stop(est, tmp_path, "estimator")
    line = [ln for ln in (tmp_path / "probe.log").read_text().splitlines() if ln.startswith("COUNTS")]
    assert line, (tmp_path / "probe.log").read_text()
    pitch, states = (int(x) for x in line[0].split()[1:])
    assert pitch == 5000  # every encoder sample crossed from host A to host B
    assert states >= 3  # and the estimator on host B computed from them
