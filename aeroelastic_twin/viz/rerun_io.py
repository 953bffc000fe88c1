"""Rerun output of the twin (edge module: the only module importing rerun-sdk).

- :func:`blueprint`: the default layout: h, alpha and U over time, flutter margin,
  predicted flutter speed, predicted vs measured LCO amplitude, the model's eigenvalues at
  the current speed (root locus) and the pitch phase portrait.
- :class:`ColumnBatcher`: buffers scalar samples per entity and logs them with
  ``send_columns`` (millions of scalars/s, against ~30 k/s for ``rr.log``).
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
                   application_id: str = "aeroelastic_twin") -> tuple[rr.RecordingStream, subprocess.Popen | None]:
    """A recording stream to a .rrd file (default), a viewer URL, or a local server.

    Returns (stream, server process or None). ``serve_address`` (e.g. 127.0.0.1) starts
    ``rerun --serve-grpc --bind serve_address --port serve_port`` and connects to it; the
    caller terminates the process when done.
    """
    rec = rr.RecordingStream(application_id)
    server = None
    if connect_url:
        rec.connect_grpc(connect_url, default_blueprint=blueprint())
    elif serve_address:
        exe = shutil.which("rerun") or str(Path(sys.executable).with_name("rerun"))
        server = subprocess.Popen([exe, "--serve-grpc", "--bind", serve_address, "--port", str(serve_port)],
                                  stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        time.sleep(0.5)  # let the server bind before connecting
        host = f"[{serve_address}]" if ":" in serve_address else serve_address
        rec.connect_grpc(f"rerun+http://{host}:{serve_port}/proxy", default_blueprint=blueprint())
    else:
        if output is None:
            raise ValueError("give an output .rrd path, a connect_url or a serve_address.")
        rec.save(str(output), default_blueprint=blueprint())
    for path, (name, _unit) in SCALARS.items():
        rec.log(path, rr.SeriesLines(names=name), static=True)
    return rec, server


class ColumnBatcher:
    """Buffers (time s, value) per scalar entity; :meth:`flush` logs them with send_columns."""

    def __init__(self, rec: rr.RecordingStream):
        self.rec = rec
        self._t: dict[str, list[float]] = defaultdict(list)
        self._v: dict[str, list[float]] = defaultdict(list)
        self.rows: dict[str, int] = defaultdict(int)  # rows sent per entity

    def add(self, entity: str, t: float, value: float) -> None:
        self._t[entity].append(t)
        self._v[entity].append(value)

    def pending(self) -> int:
        return sum(len(v) for v in self._t.values())

    def flush(self) -> None:
        for entity in list(self._t):
            t, v = self._t[entity], self._v[entity]
            if not t:
                continue
            self.rec.send_columns(
                entity,
                indexes=[rr.TimeColumn(TIMELINE, duration=np.asarray(t, dtype=np.float64))],
                columns=rr.Scalars.columns(scalars=np.asarray(v, dtype=np.float64)),
            )
            self.rows[entity] += len(t)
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
