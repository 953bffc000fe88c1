"""A recorded tunnel session as plain arrays, and its split into constant-speed segments.

Pure numpy: ``bagio.read_session`` fills a ``SessionData`` from a rosbag2 folder, the lab
importer and the offline analysis use it without any ROS or rosbags import.
Times are header stamps in seconds (the sample time, not the time a message was recorded).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from aeroelastic_twin.errors import DataError
from aeroelastic_twin.estimation.dwell_analysis import DwellSpan
from aeroelastic_twin.interface import ACCEL, PITCH, PLUNGE, SENSORS, SPEED

#: Signals of a session: name -> (topic it comes from, value fields with their units).
SIGNALS: dict[str, tuple[str, dict[str, str]]] = {
    name: (topic, dict(SENSORS[topic].units))
    for name, topic in (("pitch", PITCH), ("plunge", PLUNGE), ("accel", ACCEL), ("airspeed", SPEED))
}


@dataclass(frozen=True)
class Signal:
    """Samples of one sensor topic: stamps ``t`` (s) and named value arrays of the same length."""

    topic: str
    t: np.ndarray
    values: dict[str, np.ndarray]

    def __post_init__(self) -> None:
        t = np.asarray(self.t, dtype=np.float64).ravel()
        object.__setattr__(self, "t", t)
        vals = {}
        for k, v in self.values.items():
            v = np.asarray(v, dtype=np.float64).ravel()
            if v.shape != t.shape:
                raise DataError(f"topic {self.topic}: field {k} has {v.size} samples but there are "
                                f"{t.size} stamps.")
            vals[k] = v
        object.__setattr__(self, "values", vals)

    def __len__(self) -> int:
        return int(self.t.size)

    def __getitem__(self, key: str) -> np.ndarray:
        return self.values[key]

    @classmethod
    def empty(cls, topic: str, fields: list[str]) -> Signal:
        return cls(topic, np.zeros(0), {f: np.zeros(0) for f in fields})

    def window(self, t0: float, t1: float) -> Signal:
        """Samples with t0 <= t < t1 (s); assumes sorted stamps."""
        i0, i1 = np.searchsorted(self.t, [t0, t1], side="left")
        return Signal(self.topic, self.t[i0:i1], {k: v[i0:i1] for k, v in self.values.items()})

    def problems(self) -> list[str]:
        """NaN samples and stamps out of order, each named by topic and time (s)."""
        out = []
        for k, v in self.values.items():
            bad = np.flatnonzero(~np.isfinite(v))
            if bad.size:
                out.append(f"topic {self.topic}: {bad.size} non-finite {k} sample(s), first at "
                           f"t = {self.t[bad[0]]:.6f} s")
        if not np.all(np.isfinite(self.t)):
            out.append(f"topic {self.topic}: non-finite header stamps")
        back = np.flatnonzero(np.diff(self.t) < 0)
        if back.size:
            i = back[0]
            out.append(f"topic {self.topic}: {back.size} stamp(s) out of order, first at "
                       f"t = {self.t[i + 1]:.6f} s after t = {self.t[i]:.6f} s")
        return out

    def cleaned(self) -> Signal:
        """Sorted by stamp (stable), non-finite samples dropped."""
        keep = np.isfinite(self.t)
        for v in self.values.values():
            keep &= np.isfinite(v)
        t = self.t[keep]
        order = np.argsort(t, kind="stable")
        return Signal(self.topic, t[order], {k: v[keep][order] for k, v in self.values.items()})


#: A constant-speed part of a session (speed_mps, start_s, end_s, direction 'up'/'down',
#: index): the dwell of estimation.dwell_analysis, one type for the offline and live splits.
Segment = DwellSpan


@dataclass(frozen=True)
class SessionData:
    """All sensor signals of one session (SI units, header stamps in s).

    Attributes
    ----------
    pitch : encoder/pitch, fields alpha (rad), alpha_dot (rad/s).
    plunge : plunge, fields h (m), h_dot (m/s).
    accel : accelerometer/plunge, field h_ddot (m/s^2).
    airspeed : tunnel/airspeed, field U (m/s).
    extra : further decoded topics (e.g. estimator outputs), topic -> Signal.
    source : where the data came from (bag path). notes : warnings raised while reading.
    start_time_ns : the epoch of t = 0 (ns since 1970-01-01 UTC; 0 when the stamps are
        simulation time from 0): a bag stamped in real time is read as t = stamp - this.
    """

    pitch: Signal
    plunge: Signal
    accel: Signal
    airspeed: Signal
    extra: dict[str, Signal] = field(default_factory=dict)
    source: str = ""
    notes: tuple[str, ...] = ()
    start_time_ns: int = 0

    @classmethod
    def from_arrays(cls, *, pitch: tuple | None = None, plunge: tuple | None = None,
                    accel: tuple | None = None, airspeed: tuple | None = None,
                    source: str = "") -> SessionData:
        """Build from tuples of arrays: pitch (t, alpha, alpha_dot), plunge (t, h, h_dot),
        accel (t, h_ddot), airspeed (t, U); a missing signal is empty."""
        given = {"pitch": pitch, "plunge": plunge, "accel": accel, "airspeed": airspeed}
        signals = {}
        for name, (topic, fields) in SIGNALS.items():
            arrays = given[name]
            names = list(fields)
            if arrays is None:
                signals[name] = Signal.empty(topic, names)
            else:
                if len(arrays) != 1 + len(names):
                    raise DataError(f"{name}: expected (t, {', '.join(names)}), got {len(arrays)} arrays")
                signals[name] = Signal(topic, arrays[0], dict(zip(names, arrays[1:])))
        return cls(source=source, **signals)

    def signals(self) -> dict[str, Signal]:
        return {"pitch": self.pitch, "plunge": self.plunge, "accel": self.accel,
                "airspeed": self.airspeed}

    @property
    def message_count(self) -> int:
        return sum(len(s) for s in self.signals().values()) + sum(len(s) for s in self.extra.values())

    @property
    def start_s(self) -> float:
        starts = [s.t[0] for s in self.signals().values() if len(s)]
        return float(min(starts)) if starts else math.nan

    @property
    def end_s(self) -> float:
        ends = [s.t[-1] for s in self.signals().values() if len(s)]
        return float(max(ends)) if ends else math.nan

    def problems(self) -> list[str]:
        """Every NaN sample run and out-of-order stamp run, naming topic and time."""
        out: list[str] = []
        for s in (*self.signals().values(), *self.extra.values()):
            out.extend(s.problems())
        return out

    def validate(self, *, strict: bool = False) -> list[str]:
        """Check the signals; return the problems found, or raise DataError if ``strict``."""
        found = self.problems()
        if strict and found:
            raise DataError("; ".join(found))
        return found

    def cleaned(self) -> SessionData:
        """A copy with each signal sorted by stamp and non-finite samples dropped."""
        return SessionData(
            pitch=self.pitch.cleaned(), plunge=self.plunge.cleaned(), accel=self.accel.cleaned(),
            airspeed=self.airspeed.cleaned(), extra={k: v.cleaned() for k, v in self.extra.items()},
            source=self.source, notes=self.notes, start_time_ns=self.start_time_ns,
        )

    def require(self, *names: str) -> None:
        """Raise DataError naming the topics of the signals in ``names`` that have no samples."""
        missing = [SIGNALS[n][0] for n in names if len(getattr(self, n)) == 0]
        if missing:
            raise DataError(f"session {self.source or '(arrays)'} has no samples on topic(s) "
                            f"{', '.join(missing)}")

    def speed_at(self, t: np.ndarray | float) -> np.ndarray:
        """Airspeed (m/s) at times t (s): the latest airspeed sample (zero-order hold)."""
        self.require("airspeed")
        a = self.airspeed
        i = np.clip(np.searchsorted(a.t, t, side="right") - 1, 0, len(a) - 1)
        return a["U"][i]

    def segments(self, *, tolerance_mps: float = 0.05, relative_tolerance: float = 0.005,
                 min_duration_s: float = 2.0) -> list[Segment]:
        """Split the session into constant-speed segments.

        A segment is a run of airspeed samples that stay within ``tolerance_mps +
        relative_tolerance * U`` of the run's first sample (m/s) and lasts at least
        ``min_duration_s`` (s); ramps break into short runs and are dropped. A segment ends at
        the next airspeed sample (or at the session end). A kept run that starts where the
        previous segment ends, at a speed within the same tolerance of it, extends it (one
        noisy airspeed sample would otherwise cut a dwell in two, and discrepancy's replay of
        the second part would start mid-oscillation with no pluck: independent bench seed 2).
        Direction is 'up' or 'down' by the change of speed from the previous segment.
        """
        if tolerance_mps < 0 or relative_tolerance < 0:
            raise DataError(f"segment tolerance {tolerance_mps} m/s (+{relative_tolerance} U) "
                            "must be non-negative")
        self.require("airspeed")
        a = self.airspeed.cleaned()
        t, u = a.t, a["U"]
        session_end = self.end_s
        # Run boundaries: walk once, anchor at the first sample of each run.
        starts = [0]
        anchor = u[0]
        for i in range(1, u.size):
            if abs(u[i] - anchor) > tolerance_mps + relative_tolerance * abs(anchor):
                starts.append(i)
                anchor = u[i]
        starts.append(u.size)
        out: list[Segment] = []
        previous = None
        for i0, i1 in zip(starts[:-1], starts[1:]):
            start = float(t[i0])
            end = float(t[i1]) if i1 < u.size else float(max(session_end, t[-1]))
            if end - start < min_duration_s:
                continue
            speed = float(np.mean(u[i0:i1]))
            last = out[-1] if out else None
            if (last is not None and abs(start - last.end_s) < 1e-6
                    and abs(speed - last.speed_mps) <= tolerance_mps + relative_tolerance * last.speed_mps):
                w0, w1 = last.end_s - last.start_s, end - start
                previous = (w0 * last.speed_mps + w1 * speed) / (w0 + w1)
                out[-1] = Segment(previous, last.start_s, end, last.direction, last.index)
                continue
            if previous is None:
                direction = "up"
            else:
                direction = "up" if speed >= previous else "down"
            out.append(Segment(speed, start, end, direction, len(out)))
            previous = speed
        return out
