"""Rerun output of the twin (edge module: the only module importing rerun-sdk).

- :func:`blueprint`: the default layout: h, alpha and U over time, flutter margin,
  predicted flutter speed, predicted vs measured LCO amplitude, the model's eigenvalues at
  the current speed (root locus) and the pitch phase portrait.
- :class:`ColumnBatcher`: buffers scalar samples per entity and logs them with
  ``send_columns`` (millions of scalars/s, against ~30 k/s for ``rr.log``). Each call
  makes one chunk, so an entity is sent only when it holds ``chunk_rows`` rows or its
  oldest row waited ``max_latency_s`` (wall): large chunks in a file, a low latency for a
  live viewer (the caller picks the latency).
- Units: every scalar entity carries its unit as a static ``unit`` property
  (``rr.AnyValues``) and in its series name, e.g. ``alpha (rad)``.
- :func:`open_recording`: an explicit ``rr.RecordingStream`` that writes a .rrd file,
  streams to a viewer URL, or serves on an address. ``RecordingStream.serve_grpc`` binds
  every interface (rerun-sdk 0.41 has no address argument), so serving starts the
  ``rerun`` executable with ``--serve-grpc --bind ADDRESS`` and connects to it.

Entity paths and units are listed in docs/interfaces.md. The time line is
``sample_time`` (duration, s): the header stamp of each sample.
"""
from __future__ import annotations

import math
import shutil
import socket
import subprocess
import sys
import time
from collections import defaultdict
from pathlib import Path
from typing import Any

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

TIMELINE = "sample_time"
#: Target chunk size: the 2 MiB that ``rerun rrd stats`` checks against (object-store profile).
CHUNK_BYTES = 2 * 2**20
#: Rows of one scalar chunk: a row is an f64 time and an f64 value, 16 bytes.
CHUNK_ROWS = CHUNK_BYTES // 16

#: Scalar entities: path -> (series name, unit).
SCALARS: dict[str, tuple[str, str]] = {
    "sensors/plunge/h": ("h", "m"),
    "sensors/pitch/alpha": ("alpha", "rad"),
    "sensors/accel/h_ddot": ("h''", "m/s^2"),
    "sensors/airspeed": ("U", "m/s"),
    "estimator/flutter_margin": ("flutter margin", "1"),
    "estimator/flutter_speed/predicted": ("predicted", "m/s"),
    "estimator/flutter_speed/low": ("95% low", "m/s"),
    "estimator/flutter_speed/high": ("95% high", "m/s"),
    "estimator/flutter_speed/model": ("model", "m/s"),
    "estimator/lco/pitch_predicted": ("predicted", "rad"),
    "estimator/lco/pitch_measured": ("measured", "rad"),
}
EIGENVALUES = "model/eigenvalues"
PHASE_PORTRAIT = "sensors/pitch/phase_portrait"


def blueprint() -> rrb.Blueprint:
    """The default view layout."""
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Vertical(
                rrb.TimeSeriesView(name="plunge h (m)", origin="sensors/plunge"),
                rrb.TimeSeriesView(name="pitch alpha (rad)", origin="sensors/pitch",
                                   contents=["+ sensors/pitch/alpha"]),
                rrb.TimeSeriesView(name="airspeed U (m/s)", origin="sensors/airspeed"),
                rrb.TimeSeriesView(name="plunge acceleration h'' (m/s^2)", origin="sensors/accel"),
            ),
            rrb.Vertical(
                rrb.TimeSeriesView(name="flutter margin (1 - q/q_f)", origin="estimator/flutter_margin"),
                rrb.TimeSeriesView(name="flutter speed (m/s)", origin="estimator/flutter_speed"),
                rrb.TimeSeriesView(name="LCO pitch amplitude (rad)", origin="estimator/lco"),
            ),
            rrb.Vertical(
                rrb.Spatial2DView(name="eigenvalues at current U (Re, Im in 1/s)", origin=EIGENVALUES),
                rrb.Spatial2DView(name="pitch phase portrait (alpha rad, alpha' rad/s)",
                                  origin=PHASE_PORTRAIT),
            ),
        ),
        collapse_panels=True,
    )


def open_recording(output: str | Path | None = None, *, connect_url: str = "",
                   serve_address: str = "", serve_port: int = 9876,
                   application_id: str = "aeroelastic_twin", latency_s: float = 0.2,
                   recording_id: str | None = None) -> tuple[rr.RecordingStream, subprocess.Popen | None]:
    """A recording stream to a .rrd file (default), a viewer URL, or a local server.

    Returns (stream, server process or None). ``serve_address`` (e.g. 127.0.0.1) starts
    ``rerun --serve-grpc --bind serve_address --port serve_port`` and connects to it; the
    caller ends it with :func:`stop_server`. ``latency_s`` (wall s): how long the SDK may
    hold rows logged with ``rr.log`` before sending them as one chunk (points frames).
    """
    batching = rr.ChunkBatcherConfig(flush_tick=float(latency_s), flush_num_bytes=CHUNK_BYTES)
    rec = rr.RecordingStream(application_id, recording_id=recording_id, batcher_config=batching)
    server = None
    if connect_url:
        rec.connect_grpc(connect_url, default_blueprint=blueprint())
    elif serve_address:
        server = start_server(serve_address, serve_port)
        host = f"[{serve_address}]" if ":" in serve_address else serve_address
        rec.connect_grpc(f"rerun+http://{host}:{serve_port}/proxy", default_blueprint=blueprint())
    else:
        if output is None:
            raise ValueError("give an output .rrd path, a connect_url or a serve_address.")
        rec.save(str(output), default_blueprint=blueprint())
    for path, (name, unit) in SCALARS.items():
        rec.log(path, rr.SeriesLines(names=f"{name} ({unit})"), rr.AnyValues(unit=unit), static=True)
    return rec, server


def _port_free(address: str, port: int) -> bool:
    family = socket.AF_INET6 if ":" in address else socket.AF_INET
    with socket.socket(family, socket.SOCK_STREAM) as sock:
        # as a server binds: a port left in TIME_WAIT is free, one with a listener is not
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            sock.bind((address, port))
        except OSError:
            return False
    return True


def _listening(address: str, port: int) -> bool:
    try:
        with socket.create_connection((address, port), timeout=0.2):
            return True
    except OSError:
        return False


def _die_with_parent() -> None:
    """In the child before exec: SIGTERM when the parent dies, even by SIGKILL (Linux)."""
    import ctypes
    import signal

    PR_SET_PDEATHSIG = 1
    ctypes.CDLL(None, use_errno=True).prctl(PR_SET_PDEATHSIG, int(signal.SIGTERM))


def _rerun_executable() -> str:
    """The rerun binary itself: ``bin/rerun`` of a pip install is a Python wrapper that
    starts the binary as its child, so ending the wrapper would leave the server running."""
    try:
        import rerun_cli

        exe = Path(rerun_cli.__file__).with_name("rerun")
        if exe.is_file():
            return str(exe)
    except ImportError:
        pass
    return shutil.which("rerun") or str(Path(sys.executable).with_name("rerun"))


def start_server(address: str, port: int, timeout_s: float = 20.0) -> subprocess.Popen:
    """Start ``rerun --serve-grpc`` on address:port and wait until it listens.

    The server dies with this process (PR_SET_PDEATHSIG) and is ended by :func:`stop_server`.
    Raises ParameterError naming the port if it is taken or the server does not come up.
    """
    from aeroelastic_twin.errors import ParameterError

    if not _port_free(address, port):
        raise ParameterError(f"serve_port = {port}: port {address}:{port} is already in use; "
                             "choose another serve_port")
    server = subprocess.Popen([_rerun_executable(), "--serve-grpc", "--bind", address, "--port", str(port)],
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                              preexec_fn=_die_with_parent if sys.platform == "linux" else None)
    deadline = time.monotonic() + timeout_s
    while not _listening(address, port):
        if server.poll() is not None or time.monotonic() > deadline:
            stop_server(server)
            raise ParameterError(f"serve_port = {port}: the rerun server did not start on "
                                 f"{address}:{port} (exit code {server.returncode})")
        time.sleep(0.05)
    return server


def stop_server(server: subprocess.Popen | None, timeout_s: float = 5.0) -> None:
    """End a server from :func:`start_server`: SIGTERM, then SIGKILL after timeout_s."""
    if server is None or server.poll() is not None:
        return
    server.terminate()
    try:
        server.wait(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        server.kill()
        server.wait()


class ColumnBatcher:
    """Buffers (time s, value) per scalar entity; :meth:`flush` logs them with send_columns.

    Parameters
    ----------
    rec : the stream to log to.
    chunk_rows : send an entity once it holds this many rows (one chunk each).
    max_latency_s : ... or once its oldest buffered row has waited this long (wall s).
    """

    def __init__(self, rec: rr.RecordingStream, chunk_rows: int = CHUNK_ROWS, max_latency_s: float = 0.5):
        self.rec = rec
        self.chunk_rows = int(chunk_rows)
        self.max_latency_s = float(max_latency_s)
        self._t: dict[str, list[float]] = defaultdict(list)
        self._v: dict[str, list[float]] = defaultdict(list)
        self._since: dict[str, float] = {}  # wall time of the oldest buffered row
        self.rows: dict[str, int] = defaultdict(int)  # rows sent per entity
        self.chunks = 0  # send_columns calls made

    def add(self, entity: str, t: float, value: float) -> None:
        if not self._t[entity]:
            self._since[entity] = time.monotonic()
        self._t[entity].append(t)
        self._v[entity].append(value)

    def pending(self) -> int:
        return sum(len(v) for v in self._t.values())

    def flush(self, force: bool = True) -> None:
        """Send the buffered rows: all (``force``), or those of the entities that are due."""
        now = time.monotonic()
        for entity in list(self._t):
            t, v = self._t[entity], self._v[entity]
            if not t:
                continue
            if not force and len(t) < self.chunk_rows and now - self._since[entity] < self.max_latency_s:
                continue
            self.rec.send_columns(
                entity,
                indexes=[rr.TimeColumn(TIMELINE, duration=np.asarray(t, dtype=np.float64))],
                columns=rr.Scalars.columns(scalars=np.asarray(v, dtype=np.float64)),
            )
            self.rows[entity] += len(t)
            self.chunks += 1
            t.clear()
            v.clear()


def log_points(rec: rr.RecordingStream, entity: str, t: float, xy: np.ndarray,
               radius: float = 0.0) -> None:
    """One frame of 2-D points (eigenvalues, phase portrait) at sample time t (s)."""
    rec.set_time(TIMELINE, duration=float(t))
    xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
    kw = {"radii": [-2.0]} if radius == 0.0 else {"radii": [radius]}  # negative: UI points
    rec.log(entity, rr.Points2D(xy, **kw))


def write_analysis_rrd(session: Any, result: Any, path: Path) -> Path:
    """Log the signals (send_columns) and per-segment results to a Rerun .rrd file."""
    import rerun as rr

    rec = rr.RecordingStream("aeroelastic_twin_analyse")
    rec.save(str(path))
    for name, sig in session.signals().items():
        for key, values in sig.values.items():
            if len(sig) == 0:
                continue
            rec.send_columns(f"session/{name}/{key}", indexes=[rr.TimeColumn("time", duration=sig.t)],
                             columns=rr.Scalars.columns(scalars=values))
    for r in result.segments:
        rec.set_time("time", duration=r.segment.start_s)
        a = r.lco.get("alpha", {})
        if a.get("amplitude") is not None:
            rec.log("analysis/pitch_amplitude_rad", rr.Scalars(float(a["amplitude"])))
        if r.modes is not None:
            for j, (f, z) in enumerate(zip(r.modes.frequencies_hz, r.modes.damping_ratios)):
                rec.log(f"analysis/mode{j + 1}/frequency_hz", rr.Scalars(float(f)))
                rec.log(f"analysis/mode{j + 1}/damping", rr.Scalars(float(z)))
        rec.log("analysis/speed_mps", rr.Scalars(float(r.segment.speed_mps)))
    if math.isfinite(result.predicted_flutter_speed_mps):
        rec.log("analysis/predicted_flutter_speed_mps",
                rr.TextDocument(f"{result.predicted_flutter_speed_mps:.4f} m/s"), static=True)
    rec.flush()
    return path


def read_scalars(path: str | Path) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """The scalar series of a .rrd recording: entity -> (sample_time s, values), sorted by
    time (for tests and comparisons; reads with rerun's public ``rerun.chunk.RrdReader``)."""
    import pyarrow.compute as pc
    from rerun.chunk import RrdReader

    parts: dict[str, list[tuple[np.ndarray, np.ndarray]]] = defaultdict(list)
    for chunk in RrdReader(str(path)).stream():
        if chunk.is_static or TIMELINE not in chunk.timeline_names:
            continue
        batch = chunk.to_record_batch()
        if "Scalars:scalars" not in batch.schema.names:
            continue
        t = batch.column(TIMELINE).cast("int64").to_numpy() * 1e-9
        v = pc.list_flatten(batch.column("Scalars:scalars")).to_numpy()
        parts[chunk.entity_path.lstrip("/")].append((t, v))
    out = {}
    for entity, chunks in parts.items():
        t = np.concatenate([c[0] for c in chunks])
        v = np.concatenate([c[1] for c in chunks])
        order = np.argsort(t, kind="stable")
        out[entity] = (t[order], v[order])
    return out


def unit_properties(path: str | Path) -> dict[str, str]:
    """Entity -> its static ``unit`` property in a .rrd recording."""
    from rerun.chunk import RrdReader

    out = {}
    for chunk in RrdReader(str(path)).stream():
        if chunk.is_static:
            batch = chunk.to_record_batch()
            for name in batch.schema.names:
                if name.endswith("unit"):
                    col = batch.column(name).to_pylist()
                    value = col[0][0] if col and isinstance(col[0], list) else col[0]
                    out[chunk.entity_path.lstrip("/")] = value
    return out
