"""Security by default: the Rerun server the logger can host binds only the address given.

DESIGN.md: rr.serve_grpc binds all interfaces, so rerun_io starts the `rerun` executable
with --bind. This checks, from the kernel's socket table, that the listening socket is on
127.0.0.1 and not on 0.0.0.0 / ::, and that the stream connects and logs through it.
"""
from __future__ import annotations

import random
import socket
import time
from pathlib import Path

import numpy as np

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
