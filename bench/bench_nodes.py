"""Benchmark of the live node suite at default rates on this machine.

Runs simulator + estimator + rerun_logger + recorder as separate processes (private
ROS_DOMAIN_ID, localhost discovery) plus a probe in this process, for DURATION s of real
time at 9.5 m/s with a pluck, and prints:

- CPU per node (% of one core, from /proc/<pid>/stat over the run);
- achieved publishing rate: samples received by the probe / samples due (target 100 %);
- recorder loss: samples published - samples in the bag (target 0);
- estimator lag: wall time from the arrival of the encoder sample stamped T to the arrival
  of the estimate stamped T (p50 / p99 / max, target p99 < 100 ms);
- baseline in the same process: the core RigSimulator alone, simulated s per CPU s.

Usage: PYTHONPATH=. python bench/bench_nodes.py [duration_s] [time_factor]
"""
from __future__ import annotations

import collections
import os
import random
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def cpu_seconds(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def baseline_core(seconds: float = 5.0) -> float:
    """Simulated seconds per CPU second of RigSimulator alone (1 kHz, gust on)."""
    from aeroelastic_twin.physics.parameters import load_parameters
    from aeroelastic_twin.rig.schedule import SpeedSchedule
    from aeroelastic_twin.rig.simulator import RigSimulator

    sim = RigSimulator(load_parameters("abdelkefi2013.yaml"), schedule=SpeedSchedule.constant(9.5, 100),
                       turbulence_intensity_mps=0.02, plucks=[(0.0, 0.005)])
    sim.advance(10)  # warm-up (coefficient caches)
    t0 = time.process_time()
    for _ in range(int(seconds * 200)):
        sim.advance(5)  # 5 ms blocks, as the node's timer does
    return seconds / (time.process_time() - t0)


def main() -> None:
    duration = float(sys.argv[1]) if len(sys.argv) > 1 else 30.0
    factor = float(sys.argv[2]) if len(sys.argv) > 2 else 1.0
    env = dict(os.environ, ROS_DOMAIN_ID=str(random.randint(1, 101)),
               ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST", PYTHONPATH=str(ROOT), PYTHONUNBUFFERED="1")
    os.environ.update({k: env[k] for k in ("ROS_DOMAIN_ID", "ROS_AUTOMATIC_DISCOVERY_RANGE")})
    base = baseline_core()
    tmp = Path(tempfile.mkdtemp(prefix="bench_nodes_"))

    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray
    from rclpy.experimental import EventsExecutor
    from sensor_msgs.msg import JointState

    from aeroelastic_twin.bags.bagio import iter_raw
    from aeroelastic_twin.nodes.ros_common import DATA_QOS

    def start(name: str, *params: str) -> subprocess.Popen:
        cmd = [sys.executable, "-m", f"aeroelastic_twin.nodes.{name}", "--ros-args"]
        for p in params:
            cmd += ["-p", p]
        return subprocess.Popen(cmd, env=env, stdout=open(tmp / f"{name}.log", "w"), stderr=subprocess.STDOUT)

    procs = {
        "recorder": start("recorder", f"output:={tmp / 'bag'}"),
        "estimator": start("estimator", "min_dwell_s:=10.0"),
        "rerun_logger": start("rerun_logger", f"output:={tmp / 's.rrd'}"),
    }
    rclpy.init()
    node = rclpy.create_node("bench_probe")
    arrivals: dict[int, float] = {}
    lags: list[float] = []
    counts = collections.Counter()

    def on_pitch(m):
        counts["pitch"] += 1
        arrivals[m.header.stamp.sec * 10**9 + m.header.stamp.nanosec] = time.monotonic()

    def on_state(m):
        counts["state"] += 1
        t_ns = m.header.stamp.sec * 10**9 + m.header.stamp.nanosec  # the estimate's sample time
        if t_ns in arrivals:
            lags.append(time.monotonic() - arrivals[t_ns])

    from aeroelastic_twin.nodes.ros_common import CONTROL_QOS

    def on_diag(m):
        for kv in m.status[0].values if m.status else []:
            if kv.key == "update_ms" and kv.value != "nan":
                diag_ms.append(float(kv.value))

    node.create_subscription(DiagnosticArray, "/diagnostics", on_diag, CONTROL_QOS)
    node.create_subscription(JointState, "encoder/pitch", on_pitch, DATA_QOS)
    node.create_subscription(DiagnosticArray, "estimator/estimate", on_state, DATA_QOS)
    ex = EventsExecutor()
    ex.add_node(node)
    procs["simulator"] = start("simulator", f"stop_after_s:={duration}", "wait_for_subscribers:=3",
                               "schedule.speeds_mps:=[9.5]", "plucks.each_dwell_m:=0.005",
                               f"time_factor:={factor}")
    cpu0 = {}
    t_start = None
    due = int(round(duration * 1000))
    diag_ms: list[float] = []
    deadline = time.monotonic() + duration / factor + 60
    cpu1: dict[str, float] = {}
    t_last = None
    while procs["simulator"].poll() is None and time.monotonic() < deadline:
        ex.spin_once(timeout_sec=0.05)
        if t_start is None and counts["pitch"]:
            t_start = time.monotonic()
            cpu0 = {n: cpu_seconds(p.pid) for n, p in procs.items()}
        elif t_start is not None and counts["pitch"] < due:
            try:  # keep the latest reading: the simulator exits at the end
                cpu1 = {n: cpu_seconds(p.pid) for n, p in procs.items()}
                t_last = time.monotonic()
            except (FileNotFoundError, ProcessLookupError):
                pass
    wall = t_last - t_start
    end = time.monotonic() + 2.0
    while time.monotonic() < end:
        ex.spin_once(timeout_sec=0.05)
    for n in ("estimator", "rerun_logger", "recorder"):
        procs[n].send_signal(signal.SIGINT)
    for p in procs.values():
        p.wait(timeout=30)
    node.destroy_node()
    rclpy.try_shutdown()

    rec = collections.Counter(t for t, _, _, _ in iter_raw(tmp / "bag"))
    published = {"/encoder/pitch": due, "/plunge": due // 2, "/accelerometer/plunge": due // 2,
                 "/tunnel/airspeed": int(round(duration * 20))}
    print(f"live suite, {duration:g} s of tunnel time at time_factor {factor:g} ({wall:.1f} s wall), 2 cores")
    print(f"baseline: RigSimulator alone runs {base:.1f} simulated s per CPU s "
          f"(needs {100 * factor / base:.1f} % of a core at this time factor)")
    for n in ("simulator", "estimator", "rerun_logger", "recorder"):
        if n in cpu1:
            print(f"  CPU {n:13s} {100 * (cpu1[n] - cpu0[n]) / wall:6.1f} % of one core")
    print(f"  achieved publishing rate: {counts['pitch']} / {due} encoder samples received "
          f"= {100 * counts['pitch'] / due:.2f} %")
    loss = {t: published[t] - rec[t] for t in published}
    print(f"  recorder loss (published - recorded): {loss}; total {sum(loss.values())}")
    if lags:
        a = np.array(lags) * 1e3
        print(f"  estimator lag over {a.size} estimates: p50 {np.percentile(a, 50):.1f} ms, "
              f"p99 {np.percentile(a, 99):.1f} ms, max {a.max():.1f} ms")
    if diag_ms:
        d = np.unique(np.array(diag_ms))
        print(f"  estimator core update (OnlineEstimator.update) wall time: p50 {np.percentile(d, 50):.1f} ms, "
              f"max {d.max():.1f} ms")
    print(f"  logs and outputs in {tmp}")


if __name__ == "__main__":
    main()
