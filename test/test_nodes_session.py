"""The README's main job end to end: `aeroelastic-twin session` starts the four nodes as
separate processes over real DDS, flies a short schedule through flutter and writes a
bag, a .rrd, a report with its plot and a JSON summary."""
from __future__ import annotations

import collections
import json
import subprocess
import sys

import pytest


@pytest.mark.slow
@pytest.mark.ros
def test_short_session_writes_bag_rrd_report_and_summary(ros_env, ros_domain_id, tmp_path):
    out = tmp_path / "session"
    # 10 m/s then 11.5 m/s (1.055 U_f): 22 s dwells at twice real time, about 25 s wall.
    # On this test's claimed domain (conftest): the session's own random pick could be the
    # domain of a test that another run on this machine has going.
    proc = subprocess.run([sys.executable, "-m", "aeroelastic_twin.cli", "session", "--output", str(out),
                           "--speeds", "10,11.5", "--dwells", "22", "--json", "--domain-id", str(ros_domain_id)],
                          capture_output=True, text=True, env=ros_env, timeout=240)
    assert proc.returncode == 0, proc.stderr[-3000:]
    s = json.loads(proc.stdout)
    assert all(code == 0 for code in s["exit_codes"].values()), s["exit_codes"]
    # truth from the model: docs/model.md's checked unsteady flutter speed
    assert s["actual_flutter_speed_mps"] == pytest.approx(10.9019, abs=1e-3)
    # every sample of 45 s of tunnel time (two 22 s dwells and a 1 s ramp) was recorded
    assert s["samples"] == {"pitch": 45000, "plunge": 22500, "accel": 22500, "airspeed": 900}
    assert s["estimates"] >= 40
    # one time base: the /diagnostics that came before the first sample were logged at the
    # node's wall clock, 57 years after the samples (stamps start at 0): the bag's duration
    # was 1.8e18 ns; now they are held and written at the first sample's stamp
    import yaml

    info = yaml.safe_load((out / "bag" / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert info["starting_time"]["nanoseconds_since_epoch"] == 0
    assert 44.9e9 <= info["duration"]["nanoseconds"] <= 45.1e9
    # above U_f the rig oscillates towards its LCO: at 1.055 U_f its amplitude lies between
    # docs/model.md's checked 0.0189 rad (1.02 U_f) and 0.0594 rad (1.25 U_f); after 22 s it may
    # still be growing, so only the upper bound is firm
    assert 0.01 < s["measured_lco_pitch_amplitude_rad"] < 0.0594
    for key in ("bag", "rrd", "report", "summary", "plot"):
        assert (out / s["files"][key].split("/")[-1]).exists(), key
    # the recorder stored the session's rig in the bag (custom_data), for analyse without --config
    from aeroelastic_twin.bags.bagio import bag_rig
    from aeroelastic_twin.physics.parameters import load_parameters

    assert bag_rig(out / "bag") == (load_parameters("abdelkefi2013.yaml"), "")
    assert "![session overview](session.png)" in (out / "report.md").read_text()
    assert (out / "session.png").stat().st_size > 20_000
    assert s["last_level"] in ("OK", "WARN", "ERROR")  # read back from estimator/estimate
    # what the nodes said on /diagnostics, read back from the bag: above U_f the estimator
    # raised ERROR (LCO) or at least WARN (margin), and a clean session has no node fault
    assert s["faults"] == []
    assert s["diagnostics"]["aeroelastic_twin: flutter margin"]["worst"] in ("WARN", "ERROR")
    assert "aeroelastic_twin: simulator" in s["diagnostics"]
    # the Rerun logger reports too: OK while the samples come (its WARN, if any, is the
    # silence after the simulator's end)
    logger = s["diagnostics"]["aeroelastic_twin: rerun logger"]
    assert logger["counts"].get("OK", 0) >= 10
    assert all("no encoder/pitch samples" in e["message"] for e in logger["episodes"])
    assert "- none: every node ended with code 0" in (out / "report.md").read_text()
    # large chunks (issue 17: 2,375 chunks before): one per scalar entity for a file
    # written in less than its 30 s flush latency, plus the one at close at most
    from rerun.chunk import RrdReader

    chunks = collections.Counter(c.entity_path for c in RrdReader(str(out / "session.rrd")).stream()
                                 if not c.is_static and c.entity_path.startswith(("/sensors/pitch/alpha",
                                                                                  "/sensors/plunge/h")))
    assert chunks and max(chunks.values()) <= 2, chunks


def _node_pid(module: str, marker: str) -> int | None:
    """PID of the process running ``python -m module`` whose command line holds ``marker``."""
    from pathlib import Path

    for proc in Path("/proc").iterdir():
        try:
            cmd = (proc / "cmdline").read_bytes().split(b"\0")
        except OSError:
            continue
        if module.encode() in cmd and any(marker.encode() in c for c in cmd):
            return int(proc.name)
    return None


@pytest.mark.slow
@pytest.mark.ros
def test_a_node_that_dies_mid_session_is_reported_and_nothing_else_is_lost(ros_env, ros_domain_id, tmp_path):
    """A fault of the live suite: the Rerun logger is killed 8 s into the session. Before,
    the session stopped every node at once with a one-line error and wrote no report (the
    bag ended there). Now it goes on: the bag holds every sample, the report and summary
    name the fault, and the exit code is 1."""
    import os
    import signal
    import time

    out = tmp_path / "session"
    proc = subprocess.Popen([sys.executable, "-m", "aeroelastic_twin.cli", "session", "--output", str(out),
                             "--speeds", "10,11.5", "--dwells", "22", "--json",
                             "--domain-id", str(ros_domain_id)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=ros_env)
    try:
        deadline = time.monotonic() + 60
        sim_log = out / "logs" / "simulator.log"
        while time.monotonic() < deadline and not (sim_log.exists() and "matched" in sim_log.read_text()):
            time.sleep(0.5)
        time.sleep(8.0)
        pid = _node_pid("aeroelastic_twin.nodes.rerun_logger", str(out))
        assert pid is not None, "the rerun_logger process was not found"
        os.kill(pid, signal.SIGKILL)
        stdout, stderr = proc.communicate(timeout=240)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 1, stderr[-3000:]
    assert "rerun_logger exited early" in stderr and "going on without it" in stderr
    s = json.loads(stdout)
    assert any(f.startswith("rerun_logger exited early (code -9") for f in s["faults"]), s["faults"]
    assert s["exit_codes"]["simulator"] == 0 and s["exit_codes"]["recorder"] == 0
    # nothing else lost: every sample of the 45 s, the estimates, the report with the fault
    assert s["samples"] == {"pitch": 45000, "plunge": 22500, "accel": 22500, "airspeed": 900}
    assert s["estimates"] >= 40
    report = (out / "report.md").read_text()
    assert "## Faults and warnings" in report and "**rerun_logger exited early (code -9" in report
