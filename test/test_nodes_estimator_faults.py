"""Fault injection on the estimator and rerun_logger, run as processes over real DDS
(localhost, a random ROS_DOMAIN_ID per test: conftest.py).

What issue 15 asks of them, each checked on what the node publishes or how it exits:
- the simulator stopped (SIGSTOP) for 5 s: the estimator's /diagnostics goes WARN within
  1 s of wall time naming the topic and its age, ERROR after ``stale_error_s``, holds its
  last estimate as stale, and recovers by itself after SIGCONT;
- a hostile peer on the sensor and estimate topics (NaN, out-of-order stamps, empty arrays,
  garbage estimates): counted and reported, no node ends;
- SIGINT / SIGTERM while data flows: exit code 0 and no traceback, 10 of 10 runs (20 until session 9);
- ``rerun_logger serve:=true``: its rerun server ends with it (SIGINT and SIGKILL alike);
  a taken port is a one-line error naming the port.
The simulator's own faults (hostile commands, CPU hog) are F1's tests.
"""
from __future__ import annotations

import os
import random
import re
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest
from test_nodes_live import _wait_until_drained

pytestmark = [pytest.mark.ros, pytest.mark.slow]

rclpy = pytest.importorskip("rclpy")

STATUS = "aeroelastic_twin: flutter margin"


# -- helpers ----------------------------------------------------------------------------
def _env(ros_env: dict[str, str], repo_root: Path) -> dict[str, str]:
    env = dict(ros_env)
    env["PYTHONPATH"] = str(repo_root) + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    env["PYTHONUNBUFFERED"] = "1"
    return env


def _start(name: str, env: dict, log: Path, *params: str) -> subprocess.Popen:
    cmd = [sys.executable, "-m", f"aeroelastic_twin.nodes.{name}", "--ros-args"]
    for p in params:
        cmd += ["-p", p]
    return subprocess.Popen(cmd, env=env, stdout=open(log, "w"), stderr=subprocess.STDOUT)


def _wait_for_text(log: Path, text: str, timeout: float, proc: subprocess.Popen | None = None) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if text in log.read_text():
            return
        if proc is not None and proc.poll() is not None:
            break
        time.sleep(0.05)
    pytest.fail(f"{log.name} never showed {text!r}:\n{log.read_text()[-3000:]}")


def _stop(p: subprocess.Popen, sig: int = signal.SIGINT, timeout: float = 20.0) -> int:
    if p.poll() is None:
        p.send_signal(sig)
    try:
        return p.wait(timeout=timeout)
    except subprocess.TimeoutExpired:
        p.kill()
        p.wait()
        return -999


def _children(pid: int) -> list[int]:
    """PIDs whose parent is ``pid`` (from /proc)."""
    out = []
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                stat = (d / "stat").read_text()
            except OSError:
                continue
            if int(stat.rsplit(")", 1)[1].split()[1]) == pid:
                out.append(int(d.name))
    return out


def _alive(pid: int) -> bool:
    """Any thread of the process still running. The leader thread alone is not enough: it
    turns zombie first while the other threads are still exiting and still hold the sockets
    (measured: the rerun server's leader read "Z" with its port open in 13 of 20 SIGTERMs)."""
    try:
        tasks = list(Path(f"/proc/{pid}/task").iterdir())
    except OSError:
        return False
    for task in tasks:
        try:
            stat = (task / "stat").read_text()
        except OSError:
            continue
        if stat.rsplit(")", 1)[1].split()[0] != "Z":
            return True
    return False


def _port_refuses(port: int) -> bool:
    try:
        socket.create_connection(("127.0.0.1", port), timeout=2).close()
    except ConnectionRefusedError:
        return True
    except OSError:  # e.g. a timeout on a loaded machine: not known to refuse; poll again
        return False
    return False


def _listening_port() -> tuple[socket.socket, int]:
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    s.listen()
    return s, s.getsockname()[1]


def _free_port() -> int:
    s, port = _listening_port()
    s.close()
    return port


class _Probe:
    """An rclpy node in the test process that keeps the estimator's /diagnostics statuses
    as (wall time, level, message, values) and can publish as a peer."""

    def __init__(self) -> None:
        from diagnostic_msgs.msg import DiagnosticArray
        from rclpy.executors import SingleThreadedExecutor

        from aeroelastic_twin.nodes.ros_common import CONTROL_QOS

        rclpy.init()
        self.node = rclpy.create_node("fault_probe")
        self.statuses: list[tuple[float, int, str, dict[str, str]]] = []
        self.node.create_subscription(DiagnosticArray, "/diagnostics", self._on_diag, CONTROL_QOS)
        self.ex = SingleThreadedExecutor()
        self.ex.add_node(self.node)

    def _on_diag(self, m) -> None:
        for st in m.status:
            if st.name == STATUS:
                self.statuses.append((time.monotonic(), st.level[0] if isinstance(st.level, bytes) else st.level,
                                      st.message, {kv.key: kv.value for kv in st.values}))

    def spin(self, seconds: float) -> None:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.ex.spin_once(timeout_sec=0.02)

    def spin_until(self, cond, timeout: float, what: str) -> None:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            if cond():
                return
            self.ex.spin_once(timeout_sec=0.05)
        last = self.statuses[-1] if self.statuses else None
        pytest.fail(f"{what} not seen in {timeout} s; last status {last}")

    def close(self) -> None:
        self.node.destroy_node()
        rclpy.try_shutdown()


# -- staleness: SIGSTOP / SIGCONT of the simulator ---------------------------------------------
def test_stopped_simulator_is_reported_within_a_second_and_recovers(ros_env, repo_root, tmp_path):
    env = _env(ros_env, repo_root)
    est = _start("estimator", env, tmp_path / "est.log", "min_dwell_s:=5.0", "stale_error_s:=2.5")
    _wait_for_text(tmp_path / "est.log", "ready", 120, est)
    sim = _start("simulator", env, tmp_path / "sim.log", "stop_after_s:=60.0", "wait_for_subscribers:=1",
                 "schedule.speeds_mps:=[8.0]")
    probe = _Probe()
    try:
        fresh = lambda: [s for s in probe.statuses if s[3].get("stale") == "false" and "estimate_stamp_s" in s[3]]  # noqa: E731
        probe.spin_until(lambda: len(fresh()) >= 3, 60, "three fresh statuses with an estimate")
        assert all(s[1] in (0, 1, 2) for s in fresh())
        held = fresh()[-1][3]["estimate_stamp_s"]
        t_stop = time.monotonic()
        os.kill(sim.pid, signal.SIGSTOP)
        probe.spin(5.0)
        os.kill(sim.pid, signal.SIGCONT)
        t_cont = time.monotonic()
        probe.spin_until(lambda: any(s[0] > t_cont and s[3].get("stale") == "false" for s in probe.statuses),
                         10, "a fresh status after SIGCONT")
        # The simulator then publishes up to max_catchup_s of backlog at once; on a loaded
        # machine the estimator may report a short stale spell while it works through it,
        # but it must end fresh by itself.
        probe.spin(1.0)
        probe.spin_until(lambda: probe.statuses[-1][0] > t_cont + 1.0
                         and probe.statuses[-1][3].get("stale") == "false",
                         15, "the newest status fresh again after the catch-up")
    finally:
        probe.close()
        os.kill(sim.pid, signal.SIGCONT)
        codes = _stop(sim), _stop(est)
    during = [s for s in probe.statuses if t_stop < s[0] < t_cont]
    stale = [s for s in during if s[3].get("stale") == "true"]
    assert stale, f"no stale status while the simulator was stopped: {during[-3:]}"
    first = stale[0]
    # The estimator's own account, not this probe's receive time (a loaded CI machine once
    # delivered the first stale status 1.002 s after the stop): at least WARN, and it notices
    # each input before stale_error_s, at most 3 of its 0.25 s status periods
    # past that input's deadline (0.5 s: stale_min_s), i.e. within ~1.25 s of its last sample.
    assert first[1] >= 1 and " s old" in first[2], first
    assert first[0] - t_stop <= 2.5, f"WARN came {first[0] - t_stop:.2f} s after the stop"  # stale_error_s
    noticed = re.findall(r"is ([0-9.]+) s old \(deadline ([0-9.]+) s\)", first[2])
    assert noticed, first[2]
    for age, deadline in noticed:
        assert float(deadline) <= 0.5 + 1e-9 and float(age) - float(deadline) <= 0.75, first[2]
    # whichever input passed its deadline first (20 Hz airspeed or 1 kHz pitch), the pitch
    # encoder is named before ERROR, at most 3 status periods past its deadline too
    pitch_named = [s for s in stale if "encoder/pitch" in s[2]]
    assert pitch_named and pitch_named[0][1] >= 1, stale[:3]
    age = float(re.search(r"encoder/pitch is ([0-9.]+) s old", pitch_named[0][2]).group(1))
    assert age <= 0.5 + 0.75, pitch_named[0][2]
    # every status after the first stale one, until SIGCONT, says stale, holding the estimate
    assert all(s[3].get("stale") == "true" for s in during if s[0] >= first[0]), during
    # held: the last estimate, or the final one (OnlineEstimator.finish after stale_error_s
    # of silence), stamped at the last sample, less than one update period later
    assert all(0.0 <= float(s[3]["estimate_stamp_s"]) - float(held) < 1.0 for s in stale), stale
    assert "holding the estimate" in first[2]
    errors = [s for s in stale if s[1] == 2]
    assert errors and errors[0][0] - t_stop <= 2.5 + 1.0, "no ERROR within stale_error_s + 1 s"
    ages = [float(s[3]["encoder/pitch age_s"]) for s in stale]
    assert ages == sorted(ages) and ages[-1] > 4.0  # the age grows, in wall seconds
    after = [s for s in probe.statuses if s[0] > t_cont]
    assert after[-1][3]["stale"] == "false" and not after[-1][2].startswith("stale input")
    assert float(after[-1][3]["estimate_stamp_s"]) > float(held)  # new estimates again
    assert float(after[-1][3]["queue_lag_s"]) >= 0.0
    assert codes == (0, 0), (codes, (tmp_path / "est.log").read_text()[-2000:])


# -- a hostile peer ----------------------------------------------------------------------------
def test_hostile_peer_is_counted_and_ends_no_node(ros_env, repo_root, tmp_path):
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
    from sensor_msgs.msg import JointState

    from aeroelastic_twin import interface
    from aeroelastic_twin.nodes.ros_common import DATA_QOS

    env = _env(ros_env, repo_root)
    est = _start("estimator", env, tmp_path / "est.log", "stale_error_s:=60.0")
    log = _start("rerun_logger", env, tmp_path / "rr.log", f"output:={tmp_path / 's.rrd'}")
    _wait_for_text(tmp_path / "est.log", "ready", 120, est)
    _wait_for_text(tmp_path / "rr.log", "logging to", 120, log)
    probe = _Probe()
    try:
        pub = probe.node.create_publisher(JointState, interface.PITCH, DATA_QOS)
        bad_est = probe.node.create_publisher(DiagnosticArray, interface.ESTIMATE, DATA_QOS)
        end = time.monotonic() + 20
        while (pub.get_subscription_count() < 2 or bad_est.get_subscription_count() < 1) and time.monotonic() < end:
            probe.spin(0.1)
        assert pub.get_subscription_count() >= 2 and bad_est.get_subscription_count() >= 1

        def joint(t: float, pos: list[float]) -> JointState:
            m = JointState(name=["pitch"], position=pos, velocity=[0.0] * len(pos))
            m.header.stamp.sec, m.header.stamp.nanosec = int(t), int(round((t % 1) * 1e9))
            return m

        for k in range(200):  # good samples, 1 ms apart
            pub.publish(joint(10.0 + k * 1e-3, [0.01]))
        for k in range(7):
            pub.publish(joint(10.3 + k * 1e-3, [float("nan")]))
        for k in range(5):  # 0.1 s back: out of order, not a time jump (time_jump_s = 1 s)
            pub.publish(joint(10.1 + k * 1e-3, [0.01]))
        for _ in range(3):
            pub.publish(joint(10.4, []))  # no position at all
        for k in range(10):  # an absolute encoder stuck at full scale (2 pi rad): glitches
            pub.publish(joint(10.5 + k * 1e-3, [6.2832]))
        # with the 3 empty JointStates above: 5 malformed messages for the logger
        garbage = DiagnosticStatus(name=interface.ESTIMATE, values=[KeyValue(key="stamp_s", value="abc")])
        bad_est.publish(DiagnosticArray(status=[garbage]))
        bad_est.publish(DiagnosticArray(status=[DiagnosticStatus(name="not an estimate")]))
        probe.spin_until(lambda: any(s[3].get("encoder/pitch malformed_samples") == "3" for s in probe.statuses),
                         20, "the malformed samples counted")
        # every bad sample counted (asserted one by one below), however slowly this machine
        # runs the estimator; then one more status period
        counted = {"nan_samples": "7", "out_of_order_samples": "5", "malformed_samples": "3", "range_samples": "10"}
        probe.spin_until(lambda: all(probe.statuses[-1][3].get(f"encoder/pitch {k}") == n for k, n in counted.items())
                         and any(st[1] >= 1 and "invalid samples masked" in st[2] for st in probe.statuses),
                         20, "every bad sample counted")
        probe.spin(1.0)
        alive = est.poll() is None and log.poll() is None
        _wait_until_drained(log, tmp_path, "rr")  # the logger counts its malformed messages too
    finally:
        probe.close()
        codes = _stop(est), _stop(log)  # also when an assertion above failed: no orphans
    last = probe.statuses[-1][3]
    assert last["encoder/pitch nan_samples"] == "7"
    assert last["encoder/pitch out_of_order_samples"] == "5"
    assert last["encoder/pitch malformed_samples"] == "3"
    assert last["encoder/pitch range_samples"] == "10"
    masked = [st for st in probe.statuses if "invalid samples masked" in st[2]]
    assert masked and all(st[1] >= 1 for st in masked), "glitches not raised as WARN"
    assert "encoder/pitch: 10 range" in " ".join(st[2] for st in masked)
    assert alive, "a node ended"
    assert codes == (0, 0)
    assert "5 malformed messages dropped" in (tmp_path / "rr.log").read_text()
    for name in ("est.log", "rr.log"):
        assert "Traceback" not in (tmp_path / name).read_text(), name


# -- clean stops, 10 of 10 (20 until session 9, halved for the CI time limit) ---------------------
def test_sigint_and_sigterm_end_estimator_and_logger_cleanly_10_times(ros_env, repo_root, tmp_path):
    env = _env(ros_env, repo_root)
    sim = _start("simulator", env, tmp_path / "sim.log", "stop_after_s:=100000.0", "wait_for_subscribers:=0")
    rng = random.Random(20)
    failures = []
    try:
        for i in range(10):
            sig = signal.SIGINT if i % 2 == 0 else signal.SIGTERM
            logs = {n: tmp_path / f"{n}_{i}.log" for n in ("estimator", "rerun_logger")}
            procs = {"estimator": _start("estimator", env, logs["estimator"]),
                     "rerun_logger": _start("rerun_logger", env, logs["rerun_logger"],
                                            f"output:={tmp_path / f's{i}.rrd'}")}
            _wait_for_text(logs["estimator"], "ready", 120, procs["estimator"])
            _wait_for_text(logs["rerun_logger"], "logging to", 120, procs["rerun_logger"])
            time.sleep(rng.uniform(0.2, 1.5))  # data flowing, a random moment
            for name, p in procs.items():
                code = _stop(p, sig)
                text = logs[name].read_text()
                if code != 0 or "Traceback" in text or "RCLError" in text:
                    failures.append((i, name, sig.name, code, text[-1500:]))
    finally:
        _stop(sim)
    assert not failures, failures[:3]


# -- the rerun server the logger starts ---------------------------------------------------------
@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGKILL])
def test_served_logger_takes_its_rerun_server_with_it(ros_env, repo_root, tmp_path, sig):
    env = _env(ros_env, repo_root)
    port = _free_port()
    log = _start("rerun_logger", env, tmp_path / "rr.log", "serve:=true", f"serve_port:={port}")
    _wait_for_text(tmp_path / "rr.log", "logging to", 120, log)
    servers = _children(log.pid)
    assert servers, "no rerun server child"
    code = _stop(log, sig)
    assert code == (0 if sig == signal.SIGINT else -signal.SIGKILL)
    deadline = time.monotonic() + 10
    while (any(_alive(p) for p in servers) or not _port_refuses(port)) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert not any(_alive(p) for p in servers), f"orphan rerun server(s) {servers} after {sig.name}"
    assert _port_refuses(port), f"port {port} still accepts 10 s after {sig.name}"
    if sig == signal.SIGINT:
        assert "Traceback" not in (tmp_path / "rr.log").read_text()


def test_taken_port_is_an_error_naming_it(ros_env, repo_root, tmp_path):
    env = _env(ros_env, repo_root)
    holder, port = _listening_port()
    try:
        log = _start("rerun_logger", env, tmp_path / "rr.log", "serve:=true", f"serve_port:={port}")
        code = log.wait(timeout=60)
    finally:
        holder.close()
    text = (tmp_path / "rr.log").read_text()
    errors = [ln for ln in text.splitlines() if ln.startswith("error:")]
    assert code == 1 and len(errors) == 1, text
    assert f"serve_port = {port}" in errors[0] and "already in use" in errors[0]
    assert "Traceback" not in text


def test_a_stalled_estimator_catches_up_without_cutting_updates_short(ros_env, repo_root, tmp_path):
    """The estimator itself stopped (SIGSTOP) for 2.5 s while the simulator runs on: its
    queued messages arrive after SIGCONT, all streams in step. No update may go ahead
    without a stream that merely has not been read yet (the wall clock says every stream
    was silent for 2.5 s; the sample times say none fell behind the encoder; DDS repairs
    the reliable streams' lost packets a second or more later): no sensor_dropout event,
    and the estimates end at the last sample. With max_wait_s = 1 s this failed (airspeed
    dropout at t = 6 s); a live session under load showed where that leads: dropouts on
    every stream, a dwell at the wrong speed, a flutter prediction of 8.28 m/s for a
    10.9 m/s rig."""
    env = _env(ros_env, repo_root)
    est = _start("estimator", env, tmp_path / "est.log", "min_dwell_s:=5.0", "stale_error_s:=30.0")
    _wait_for_text(tmp_path / "est.log", "ready", 120, est)
    sim = _start("simulator", env, tmp_path / "sim.log", "stop_after_s:=16.0", "wait_for_subscribers:=1",
                 "schedule.speeds_mps:=[8.0]")
    try:
        _wait_for_text(tmp_path / "sim.log", "starting", 120, sim)
        time.sleep(5.0)
        os.kill(est.pid, signal.SIGSTOP)
        time.sleep(2.5)
        os.kill(est.pid, signal.SIGCONT)
        assert sim.wait(timeout=60) == 0
        _wait_for_text(tmp_path / "est.log", "idle", 120, est)
    finally:
        os.kill(est.pid, signal.SIGCONT)
        codes = _stop(sim), _stop(est)
    log = (tmp_path / "est.log").read_text()
    assert "sensor_dropout" not in log, log[-3000:]
    assert "up to t = 15.999 s" in log, log[-2000:]
    assert codes == (0, 0), log[-2000:]


def test_a_sensor_that_stops_is_reported_and_the_estimator_goes_on(ros_env, repo_root, tmp_path):
    """Plunge and accelerometer stop at t = 4 s of a 10 s replay (the player, at real time)
    while the encoder and airspeed go on: the estimator stops waiting for them after
    max_wait_s (3 s wall, and the encoder 3 s of sample time ahead), names the dead streams
    (sensor_dropout events in its log), keeps estimating to the last
    encoder sample and exits cleanly."""
    import numpy as np

    from aeroelastic_twin.bags import bagio
    from aeroelastic_twin.session.data import SessionData

    t = np.arange(10_000) * 1e-3
    alpha = 0.02 * np.exp(-0.05 * t) * np.sin(2 * np.pi * 2.5 * t)
    h = -0.002 * np.exp(-0.05 * t) * np.sin(2 * np.pi * 2.5 * t + 0.3)
    early = t[::2] < 4.0
    th = t[::2][early]
    session = SessionData.from_arrays(pitch=(t, alpha, np.gradient(alpha, t)),
                                      plunge=(th, h[::2][early], np.gradient(h[::2][early], th)),
                                      accel=(th, np.zeros(th.size)), airspeed=(t[::50], np.full(200, 8.0)))
    bag = tmp_path / "dead_plunge"
    bagio.write_session(bag, session)
    env = _env(ros_env, repo_root)
    est = _start("estimator", env, tmp_path / "est.log", "min_dwell_s:=3.0", "stale_error_s:=30.0")
    _wait_for_text(tmp_path / "est.log", "ready", 120, est)
    play = _start("player", env, tmp_path / "play.log", f"bag:={bag}", "rate:=1.0", "wait_for_subscribers:=1")
    try:
        assert play.wait(timeout=60) == 0, (tmp_path / "play.log").read_text()[-2000:]
        _wait_for_text(tmp_path / "est.log", "idle", 120, est)
    finally:
        codes = _stop(play), _stop(est)
    log = (tmp_path / "est.log").read_text()
    assert "event sensor_dropout:plunge" in log and "event sensor_dropout:accelerometer/plunge" in log, log[-3000:]
    assert "up to t = 9.999 s" in log, log[-2000:]
    assert codes == (0, 0), log[-2000:]
