"""Security by default: the Rerun server the logger can host binds only the address given.

docs/architecture.md: rr.serve_grpc binds all interfaces, so rerun_io starts the `rerun` executable
with --bind. This checks, from the kernel's socket table, that the listening socket is on
127.0.0.1 and not on 0.0.0.0 / ::, and that the stream connects and logs through it.
"""
from __future__ import annotations

import random
import socket
import time
from pathlib import Path

import numpy as np
import pytest

from aeroelastic_twin.viz import rerun_io


def _listening(port: int) -> set[str]:
    """Local addresses (hex, as in /proc/net/tcp*) listening on ``port``."""
    found = set()
    for table in ("/proc/net/tcp", "/proc/net/tcp6"):
        path = Path(table)
        if not path.exists():
            continue
        for line in path.read_text().splitlines()[1:]:
            fields = line.split()
            addr, hexport = fields[1].rsplit(":", 1)
            if int(hexport, 16) == port and fields[3] == "0A":  # 0A = LISTEN
                found.add(addr)
    return found


def _free_port() -> int:
    for _ in range(50):
        port = random.randint(20000, 60000)
        with socket.socket() as s:
            try:
                s.bind(("127.0.0.1", port))
                return port
            except OSError:
                continue
    raise RuntimeError("no free port")


def _listening_tcp(port: int) -> bool:
    try:
        socket.create_connection(("127.0.0.1", port), timeout=0.2).close()
        return True
    except OSError:
        return False


def test_served_recording_listens_on_loopback_only():
    port = _free_port()
    rec, server = rerun_io.open_recording(serve_address="127.0.0.1", serve_port=port)
    assert server is not None
    try:
        deadline = time.monotonic() + 20
        while not _listening(port) and time.monotonic() < deadline:
            time.sleep(0.2)
        addrs = _listening(port)
        assert addrs, f"no server listening on port {port}"
        assert addrs <= {"0100007F"}, f"server on port {port} listens on {addrs}, not only 127.0.0.1"
        # the stream works through it
        import rerun as rr

        rec.send_columns("probe/alpha", indexes=[rr.TimeColumn("t", duration=np.arange(10) * 1e-3)],
                         columns=rr.Scalars.columns(scalars=np.linspace(0, 1, 10)))
        rec.flush()
        assert server.poll() is None  # the server is still running
    finally:
        rec.disconnect()
        server.terminate()
        server.wait(timeout=10)


# -- streaming mode against a headless server that saves what it receives -------------------------
def test_streamed_recording_equals_the_file_recording(ros_env, repo_root, tmp_path):
    """Two rerun_logger nodes see the same 6 s simulator run over DDS: one writes a file,
    one streams (connect_url) to ``rerun --save`` on 127.0.0.1. The saved stream holds the
    same scalar series, sample for sample, with the same unit properties."""
    import os
    import signal
    import subprocess
    import sys

    pytest.importorskip("rclpy")
    env = dict(ros_env, PYTHONUNBUFFERED="1")
    env["PYTHONPATH"] = str(repo_root) + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    port = _free_port()
    received, written = tmp_path / "received.rrd", tmp_path / "file.rrd"
    server = subprocess.Popen([rerun_io._rerun_executable(), "--save", str(received), "--bind", "127.0.0.1",
                               "--port", str(port)], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)

    def node(name: str, tag: str, *params: str) -> subprocess.Popen:
        cmd = [sys.executable, "-m", f"aeroelastic_twin.nodes.{name}", "--ros-args"]
        for p in params:
            cmd += ["-p", p]
        return subprocess.Popen(cmd, env=env, stdout=open(tmp_path / f"{tag}.log", "w"), stderr=subprocess.STDOUT)

    try:
        deadline = time.monotonic() + 30
        while not _listening_tcp(port) and time.monotonic() < deadline:
            time.sleep(0.1)
        assert _listening_tcp(port), f"rerun --save server not listening on {port} after 30 s"
        loggers = [node("rerun_logger", "file", f"output:={written}"),
                   node("rerun_logger", "stream", f"connect_url:=rerun+http://127.0.0.1:{port}/proxy")]
        sim = node("simulator", "sim", "stop_after_s:=6.0", "wait_for_subscribers:=2", "wait_timeout_s:=120.0",
                   "schedule.speeds_mps:=[9.0]")
        assert sim.wait(timeout=180) == 0, (tmp_path / "sim.log").read_text()
        from test_nodes_live import _wait_until_drained

        for p, tag in zip(loggers, ("file", "stream")):
            _wait_until_drained(p, tmp_path, tag)  # every sample taken before SIGINT
        for p in loggers:
            p.send_signal(signal.SIGINT)
        assert [p.wait(timeout=30) for p in loggers] == [0, 0]
    finally:
        server.send_signal(signal.SIGINT)  # the server closes the file it saves
        server.wait(timeout=30)
    a, b = rerun_io.read_scalars(written), rerun_io.read_scalars(received)
    assert a.keys() == b.keys() and "sensors/pitch/alpha" in a
    assert a["sensors/pitch/alpha"][0].size == 6000  # 6 s at 1 kHz (docs/interfaces.md)
    for entity in a:
        np.testing.assert_array_equal(a[entity][0], b[entity][0], err_msg=entity)
        np.testing.assert_array_equal(a[entity][1], b[entity][1], err_msg=entity)
    units = rerun_io.unit_properties(received)
    assert units == rerun_io.unit_properties(written)
    assert units["sensors/pitch/alpha"] == "rad" and units["sensors/airspeed"] == "m/s"


def test_file_recording_holds_large_chunks(tmp_path):
    """One scalar chunk per entity per flush: 20 s of 1 kHz samples logged as a node does
    (a flush every 0.5 s of wall time, but a 30 s latency for files) give one chunk each."""
    from rerun.chunk import RrdReader

    rec, _ = rerun_io.open_recording(tmp_path / "s.rrd", latency_s=30.0)
    batch = rerun_io.ColumnBatcher(rec, max_latency_s=30.0)
    t = np.arange(20000) * 1e-3
    for k in range(40):  # 40 timer ticks of 0.5 s
        for ti in t[k * 500:(k + 1) * 500]:
            batch.add("sensors/pitch/alpha", ti, np.sin(ti))
            if int(round(ti * 1e3)) % 2 == 0:
                batch.add("sensors/plunge/h", ti, np.cos(ti))
        batch.flush(force=False)
    batch.flush(force=True)
    rec.flush()
    rec.disconnect()
    chunks = [c for c in RrdReader(str(tmp_path / "s.rrd")).stream()
              if not c.is_static and c.entity_path.startswith("/sensors")]
    assert {c.entity_path: c.num_rows for c in chunks} == {"/sensors/pitch/alpha": 20000, "/sensors/plunge/h": 10000}
    assert batch.chunks == 2
