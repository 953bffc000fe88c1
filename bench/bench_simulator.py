"""Benchmark of the simulator node alone: CPU, achieved rates, gaps and lateness, with and
without a CPU hog beside it (issues 15 and 16).

Runs, one after the other, in this process's own ROS domain (localhost discovery):

1. core baseline: RigSimulator alone in this process (simulated s per CPU s, 20 ms blocks);
2. the simulator node of the last commit (git HEAD; an rclpy timer every 5 ms) if git has it;
3. the simulator node of the working tree;
4. the same with HOGS busy-loop processes running beside it (default 1: the second core).

For each node run a probe in this process subscribes to the four sensor topics (raw CDR, so
the probe itself is cheap) and the simulator's /diagnostics, and prints: the simulator's
CPU (% of one core, /proc/<pid>/stat over the run), samples received / due per topic,
missing stamps, the largest wall gap between consecutive pitch arrivals, the lateness of
each pitch sample (arrival - stamp, relative to the earliest; p50 / p99 / max), and the
simulator's own lag and dropped-sample figures from /diagnostics.

Usage: PYTHONPATH=. python bench/bench_simulator.py [duration_s=20] [hogs=1]
Timings on a shared machine are inflated: compare the rows of one run with each other.
"""
from __future__ import annotations

import collections
import os
import random
import struct
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

RATES = {"encoder/pitch": 1000, "plunge": 500, "accelerometer/plunge": 500, "tunnel/airspeed": 20}
HOG = "while True:\n    pass\n"


def cpu_seconds(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def core_baseline(seconds: float = 5.0) -> float:
    """Simulated seconds per CPU second of RigSimulator alone (1 kHz, gust on, 20 ms blocks)."""
    from aeroelastic_twin.physics.parameters import load_parameters
    from aeroelastic_twin.rig.schedule import SpeedSchedule
    from aeroelastic_twin.rig.simulator import RigSimulator

    sim = RigSimulator(load_parameters("abdelkefi2013.yaml"), schedule=SpeedSchedule.constant(9.5, 1e4),
                       turbulence_intensity_mps=0.02, plucks=[(0.0, 0.005)])
    sim.advance(40)
    t0 = time.process_time()
    for _ in range(int(seconds * 50)):
        sim.advance(20)
    return seconds / (time.process_time() - t0)


def head_simulator(tmp: Path) -> Path | None:
    """The simulator node of git HEAD as a script beside this tree, or None without git."""
    try:
        text = subprocess.run(["git", "-C", str(ROOT), "show", "HEAD:aeroelastic_twin/nodes/simulator.py"],
                              capture_output=True, text=True, check=True, timeout=30).stdout
    except (OSError, subprocess.SubprocessError):
        return None
    path = tmp / "simulator_head.py"
    path.write_text(text)
    return path


def stamp_ns(raw: bytes) -> int:
    # CDR: 4-byte encapsulation header, then header.stamp (int32 sec, uint32 nanosec).
    sec, nsec = struct.unpack_from("<iI", raw, 4)
    return sec * 10**9 + nsec


class Probe:
    """Subscribes (raw) to the sensor topics and /diagnostics; keeps stamps and arrivals."""

    def __init__(self) -> None:
        import rclpy
        from diagnostic_msgs.msg import DiagnosticArray
        from geometry_msgs.msg import TwistStamped
        from rclpy.experimental import EventsExecutor
        from sensor_msgs.msg import Imu, JointState

        from aeroelastic_twin.nodes.ros_common import CONTROL_QOS, DATA_SUB_QOS

        self.node = rclpy.create_node(f"bench_probe_{random.randint(0, 10**6)}")
        types = {"encoder/pitch": JointState, "plunge": JointState, "accelerometer/plunge": Imu,
                 "tunnel/airspeed": TwistStamped}
        self.got: dict[str, list[tuple[int, float]]] = collections.defaultdict(list)
        for topic, cls in types.items():
            self.node.create_subscription(cls, topic, self._keeper(topic), DATA_SUB_QOS, raw=True)
        self.diag: list[dict[str, str]] = []
        self.node.create_subscription(DiagnosticArray, "/diagnostics", self._on_diag, CONTROL_QOS)
        self.ex = EventsExecutor()
        self.ex.add_node(self.node)

    def _keeper(self, topic: str):
        lst = self.got[topic]
        return lambda raw: lst.append((stamp_ns(raw), time.monotonic()))

    def _on_diag(self, msg) -> None:
        for st in msg.status:
            if st.name == "aeroelastic_twin: simulator":
                self.diag.append({kv.key: kv.value for kv in st.values} | {"_level": st.level[0]})

    def spin(self, seconds: float) -> None:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.ex.spin_once(timeout_sec=0.05)

    def close(self) -> None:
        self.ex.shutdown()
        self.node.destroy_node()


def run_node(script: list[str], env: dict, duration: float, hogs: int, log: Path) -> dict:
    """One simulator run with a probe; returns its figures."""
    probe = Probe()
    cmd = [sys.executable, *script, "--ros-args", "-p", f"stop_after_s:={duration}",
           "-p", "wait_for_subscribers:=1", "-p", "schedule.speeds_mps:=[9.5]",
           "-p", "plucks.each_dwell_m:=0.005"]
    hog_procs = [subprocess.Popen([sys.executable, "-c", HOG]) for _ in range(hogs)]
    sim = subprocess.Popen(cmd, env=env, stdout=open(log, "w"), stderr=subprocess.STDOUT)
    cpu0 = wall0 = None
    cpu1 = wall1 = None
    deadline = time.monotonic() + duration + 90
    try:
        while sim.poll() is None and time.monotonic() < deadline:
            probe.spin(0.1)
            n = len(probe.got["encoder/pitch"])
            try:
                if cpu0 is None and n:
                    cpu0, wall0 = cpu_seconds(sim.pid), time.monotonic()
                elif cpu0 is not None and n < duration * 1000:
                    cpu1, wall1 = cpu_seconds(sim.pid), time.monotonic()
            except (FileNotFoundError, ProcessLookupError):
                pass
        probe.spin(1.0)  # drain
    finally:
        for h in hog_procs:
            h.kill()
            h.wait()
        if sim.poll() is None:
            sim.kill()
        sim.wait()
    out = {"rc": sim.returncode, "cpu_pct": 100 * (cpu1 - cpu0) / (wall1 - wall0) if cpu1 else float("nan")}
    for topic, rate in RATES.items():
        stamps = np.array([s for s, _ in probe.got[topic]], dtype=np.int64)
        due = int(round(duration * rate))
        out[topic] = (stamps.size, due, due - np.unique(stamps).size)
    pitch = np.array(probe.got["encoder/pitch"], dtype=float)
    if pitch.size:
        arrive, st = pitch[:, 1], pitch[:, 0] * 1e-9
        late = (arrive - st) - np.min(arrive - st)
        out["gap_ms"] = 1e3 * float(np.max(np.diff(arrive))) if arrive.size > 1 else float("nan")
        out["late_ms"] = tuple(1e3 * np.percentile(late, q) for q in (50, 99, 100))
    out["diag"] = probe.diag[-1] if probe.diag else {}
    probe.close()
    return out


def report(name: str, r: dict) -> None:
    rates = ", ".join(f"{t} {r[t][0]}/{r[t][1]} ({100 * r[t][0] / r[t][1]:.1f} %, "
                      f"{r[t][2]} missing)" for t in RATES)
    print(f"{name}: exit {r['rc']}, simulator CPU {r['cpu_pct']:.1f} % of one core")
    print(f"    received/due: {rates}")
    if "late_ms" in r:
        p50, p99, mx = r["late_ms"]
        print(f"    pitch arrival: largest gap {r['gap_ms']:.1f} ms; lateness p50 {p50:.1f} / p99 "
              f"{p99:.1f} / max {mx:.1f} ms")
    d = r["diag"]
    if d:
        print(f"    /diagnostics: level {d['_level']}, lag_max_ms {float(d['lag_max_ms']):.1f}, "
              f"samples_dropped {d['samples_dropped']}, cpu_percent (last window) "
              f"{float(d['cpu_percent']):.1f}")


def main() -> None:
    import rclpy

    duration = float(sys.argv[1]) if len(sys.argv) > 1 else 20.0
    hogs = int(sys.argv[2]) if len(sys.argv) > 2 else 1
    env = dict(os.environ, ROS_DOMAIN_ID=str(random.randint(1, 101)), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST",
               PYTHONPATH=str(ROOT), PYTHONUNBUFFERED="1")
    os.environ.update({k: env[k] for k in ("ROS_DOMAIN_ID", "ROS_AUTOMATIC_DISCOVERY_RANGE")})
    tmp = Path(tempfile.mkdtemp(prefix="bench_simulator_"))
    base = core_baseline()
    print(f"simulator bench: {duration:g} s at 9.5 m/s, 1000 + 500 Hz, {os.cpu_count()} cores; logs in {tmp}")
    print(f"core baseline: RigSimulator alone runs {base:.1f} simulated s per CPU s "
          f"({100 / base:.1f} % of a core at real time)")
    rclpy.init()
    try:
        head = head_simulator(tmp)
        runs = []
        if head is not None:
            runs.append(("git HEAD node, no hog", [str(head)], 0))
        runs.append(("this node, no hog", ["-m", "aeroelastic_twin.nodes.simulator"], 0))
        if head is not None and hogs:
            runs.append((f"git HEAD node, {hogs} hog(s)", [str(head)], hogs))
        if hogs:
            runs.append((f"this node, {hogs} hog(s)", ["-m", "aeroelastic_twin.nodes.simulator"], hogs))
        results = {}
        for i, (name, script, n_hogs) in enumerate(runs):
            results[name] = run_node(script, env, duration, n_hogs, tmp / f"run{i}.log")
            report(name, results[name])
        new, old = results.get("this node, no hog"), results.get("git HEAD node, no hog")
        if new and old:
            print(f"CPU ratio this / HEAD (no hog): {new['cpu_pct'] / old['cpu_pct']:.2f}")
    finally:
        rclpy.try_shutdown()


if __name__ == "__main__":
    main()
