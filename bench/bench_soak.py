"""Soak of the live suite: simulator + estimator + rerun_logger + recorder for 10 minutes.

Runs the four nodes as processes (private ROS_DOMAIN_ID, localhost discovery) at real time
on a schedule that stays below flutter (8, 9, 10, 9 m/s ... in 60 s dwells, a pluck at
each), with a probe in this process, and prints:

- samples lost: due (duration x rate) - recorded in the bag, per sensor topic, and the
  samples the simulator itself dropped (its log); target 0;
- estimator lag: arrival of the estimate stamped T - arrival of the encoder sample
  stamped T (p50 / p99 / max), and the estimator's own ``queue_lag_s`` / ``backlog_s``
  from /diagnostics (p99 / max);
- /diagnostics levels seen (a stale WARN/ERROR during a healthy run is a false alarm);
- memory (RSS) of each node at the end of the first minute and at the end, and the ratio
  end / first minute (the baseline is the same run's first minute; target flat, ~1.0);
- the same lag figures for the first and the last minute, so drift shows as a ratio.

Usage: PYTHONPATH=. python bench/bench_soak.py [duration_s=600]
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
NODES = ("estimator", "rerun_logger", "recorder")
RATES = {"/encoder/pitch": 1000, "/plunge": 500, "/accelerometer/plunge": 500, "/tunnel/airspeed": 20}


def rss_mb(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    return float("nan")


def start(name: str, env: dict, tmp: Path, *params: str) -> subprocess.Popen:
    cmd = [sys.executable, "-m", f"aeroelastic_twin.nodes.{name}", "--ros-args"]
    for p in params:
        cmd += ["-p", p]
    return subprocess.Popen(cmd, env=env, stdout=open(tmp / f"{name}.log", "w"), stderr=subprocess.STDOUT)


def pct(x: list[float], q: float) -> float:
    return float(np.percentile(x, q)) if x else float("nan")


class Probe:
    """Arrival times of encoder samples and estimates, and the estimator's diagnostics."""

    def __init__(self) -> None:
        import rclpy
        from diagnostic_msgs.msg import DiagnosticArray
        from rclpy.experimental import EventsExecutor
        from sensor_msgs.msg import JointState

        from aeroelastic_twin import interface
        from aeroelastic_twin.nodes.ros_common import CONTROL_QOS, DATA_SUB_QOS

        rclpy.init()
        self.node = rclpy.create_node("soak_probe")
        self.pitch_arrival: dict[int, float] = {}
        self.lags: list[tuple[float, float]] = []  # (wall, lag s)
        self.diag: list[tuple[float, int, dict[str, str]]] = []
        self.node.create_subscription(JointState, interface.PITCH, self._on_pitch, DATA_SUB_QOS)
        self.node.create_subscription(DiagnosticArray, interface.ESTIMATE, self._on_estimate, DATA_SUB_QOS)
        self.node.create_subscription(DiagnosticArray, interface.DIAGNOSTICS, self._on_diag, CONTROL_QOS)
        self.ex = EventsExecutor()
        self.ex.add_node(self.node)

    def _on_pitch(self, m) -> None:
        self.pitch_arrival[m.header.stamp.sec * 10**9 + m.header.stamp.nanosec] = time.monotonic()

    def _on_estimate(self, m) -> None:
        t = m.header.stamp.sec * 10**9 + m.header.stamp.nanosec
        if t in self.pitch_arrival:
            self.lags.append((time.monotonic(), time.monotonic() - self.pitch_arrival[t]))
        # keep only the last minute of sample arrivals (memory of the probe itself)
        if len(self.pitch_arrival) > 120_000:
            for k in sorted(self.pitch_arrival)[:60_000]:
                del self.pitch_arrival[k]

    def _on_diag(self, m) -> None:
        for st in m.status:
            if st.name == "aeroelastic_twin: flutter margin":
                level = st.level[0] if isinstance(st.level, bytes) else int(st.level)
                self.diag.append((time.monotonic(), level, {kv.key: kv.value for kv in st.values}))

    def spin(self, seconds: float) -> None:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.ex.spin_once(timeout_sec=0.05)


def main() -> None:
    duration = float(sys.argv[1]) if len(sys.argv) > 1 else 600.0
    env = dict(os.environ, ROS_DOMAIN_ID=str(random.randint(1, 101)),
               ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST", PYTHONPATH=str(ROOT), PYTHONUNBUFFERED="1")
    os.environ.update({k: env[k] for k in ("ROS_DOMAIN_ID", "ROS_AUTOMATIC_DISCOVERY_RANGE")})
    tmp = Path(tempfile.mkdtemp(prefix="bench_soak_"))
    dwells = int(np.ceil(duration / 60.0))
    speeds = [(8.0, 9.0, 10.0, 9.0)[k % 4] for k in range(dwells)]
    procs = {"estimator": start("estimator", env, tmp, "min_dwell_s:=20.0"),
             "rerun_logger": start("rerun_logger", env, tmp, f"output:={tmp / 'soak.rrd'}"),
             "recorder": start("recorder", env, tmp, f"output:={tmp / 'bag'}")}
    probe = Probe()
    procs["simulator"] = start("simulator", env, tmp, f"stop_after_s:={duration}", "wait_for_subscribers:=3",
                               f"schedule.speeds_mps:={speeds}", "schedule.dwell_s:=60.0",
                               "plucks.each_dwell_m:=0.003")
    wall0 = None
    mem: dict[str, list[tuple[float, float]]] = collections.defaultdict(list)
    last_mem = 0.0
    while procs["simulator"].poll() is None:
        probe.spin(1.0)
        if wall0 is None and "starting" in (tmp / "simulator.log").read_text():
            wall0 = time.monotonic()
        if wall0 is not None and time.monotonic() - last_mem >= 10.0:
            last_mem = time.monotonic()
            for name, p in procs.items():
                if p.poll() is None:
                    mem[name].append((last_mem - wall0, rss_mb(p.pid)))
    probe.spin(10.0)  # let the estimator finish its backlog
    for name in NODES:
        procs[name].send_signal(signal.SIGINT)
    codes = {name: p.wait(timeout=60) for name, p in procs.items()}
    probe.node.destroy_node()

    from aeroelastic_twin.bags.bagio import iter_raw

    counts = collections.Counter(topic for topic, _, _, _ in iter_raw(tmp / "bag"))
    sim_log = (tmp / "simulator.log").read_text()
    dropped = [ln for ln in sim_log.splitlines() if "samples dropped" in ln]
    wall0 = wall0 or time.monotonic()

    print(f"soak: {duration:g} s at real time, schedule {speeds} m/s x 60 s, output {tmp}")
    print(f"exit codes: {codes}")
    for topic, rate in RATES.items():
        due = int(round(duration * rate))
        print(f"  {topic:24s} due {due:8d}  recorded {counts[topic]:8d}  lost {due - counts[topic]:6d}")
    print(f"  simulator: {dropped[-1].split(']: ')[-1] if dropped else 'no drop report'}")
    lags = [lag for _, lag in probe.lags]
    first = [lag for w, lag in probe.lags if w - wall0 < 60]
    last = [lag for w, lag in probe.lags if w - wall0 > duration - 60]
    worst = max(lags, default=float("nan"))
    print(f"estimate lag (s): p50 {pct(lags, 50):.3f}  p99 {pct(lags, 99):.3f}  max {worst:.3f}  "
          f"({len(lags)} estimates)")
    print(f"  first minute p99 {pct(first, 99):.3f}, last minute p99 {pct(last, 99):.3f}, "
          f"ratio {pct(last, 99) / pct(first, 99):.2f}")
    for key in ("queue_lag_s", "backlog_s", "update_ms"):
        xs = [float(d[key]) for _, _, d in probe.diag if key in d and d[key] != "nan"]
        worst = max(xs, default=float("nan"))
        print(f"  estimator {key}: p50 {pct(xs, 50):.3g}  p99 {pct(xs, 99):.3g}  max {worst:.3g}")
    running = [(lv, d) for w, lv, d in probe.diag if w < wall0 + duration]  # not the silence after
    levels = collections.Counter(lv for lv, _ in running)
    stale = sum(1 for _, d in running if d.get("stale") == "true" and "estimate_stamp_s" in d)
    print(f"/diagnostics levels while data flowed {dict(levels)} (0 OK 1 WARN 2 ERROR 3 STALE); "
          f"stale statuses after the first estimate: {stale} of {len(running)}")
    for name, series in mem.items():
        m1 = [m for t, m in series if t <= 60]
        if series and m1:
            print(f"  RSS {name:12s} at 1 min {m1[-1]:7.1f} MB, at end {series[-1][1]:7.1f} MB, "
                  f"ratio {series[-1][1] / m1[-1]:.3f}")


if __name__ == "__main__":
    main()
