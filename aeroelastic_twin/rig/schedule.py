"""Tunnel speed schedules U(t): dwells, steps and ramps, as in the paper's tests.

A schedule is a list of segments, each a dwell at a speed or a linear ramp to a speed::

    - {speed: 8.0, dwell: 20.0}         # hold 8 m/s for 20 s
    - {ramp_to: 9.0, duration: 2.0}     # ramp to 9 m/s over 2 s
    - {speed: 9.0, dwell: 20.0}         # a step (no ramp) is a new dwell

Speeds in m/s, times in s. The schedule holds its last speed after its end.
"""
from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from aeroelastic_twin.errors import ParameterError


@dataclass(frozen=True)
class SpeedSchedule:
    """Piecewise-linear U(t) through breakpoints; equal times make a step.

    Attributes
    ----------
    times : (K,) s, non-decreasing, from 0. speeds : (K,) m/s at those times.
    """

    times: tuple[float, ...]
    speeds: tuple[float, ...]

    def __post_init__(self) -> None:
        t = np.asarray(self.times, dtype=float)
        u = np.asarray(self.speeds, dtype=float)
        if t.size == 0 or t.shape != u.shape:
            raise ParameterError("schedule: need matching, non-empty lists of times (s) and speeds (m/s).")
        if not (np.all(np.isfinite(t)) and np.all(np.isfinite(u))):
            raise ParameterError("schedule: times (s) and speeds (m/s) must be finite.")
        if np.any(np.diff(t) < 0):
            raise ParameterError(f"schedule: times must not decrease, got {list(t)} s.")
        if np.any(u < 0):
            raise ParameterError(f"schedule: speed {u.min()} m/s is negative.")

    @property
    def duration(self) -> float:
        """Time of the last breakpoint (s)."""
        return float(self.times[-1])

    def __call__(self, t):
        """U at time(s) t (m/s); right-continuous at steps."""
        times = np.asarray(self.times)
        speeds = np.asarray(self.speeds)
        t_arr = np.asarray(t, dtype=float)
        # Right-continuous: at a step time take the later breakpoint's speed.
        idx = np.searchsorted(times, t_arr, side="right") - 1
        idx = np.clip(idx, 0, len(times) - 1)
        nxt = np.clip(idx + 1, 0, len(times) - 1)
        span = times[nxt] - times[idx]
        frac = np.where(span > 0, (t_arr - times[idx]) / np.where(span > 0, span, 1.0), 0.0)
        frac = np.clip(frac, 0.0, 1.0)
        u = speeds[idx] + frac * (speeds[nxt] - speeds[idx])
        return float(u) if np.ndim(u) == 0 else u

    def dwells(self, min_duration: float = 0.0) -> list[tuple[float, float, float]]:
        """Constant-speed intervals as (speed m/s, start s, end s)."""
        out = []
        for i in range(len(self.times) - 1):
            if self.speeds[i] == self.speeds[i + 1] and self.times[i + 1] - self.times[i] > min_duration:
                out.append((float(self.speeds[i]), float(self.times[i]), float(self.times[i + 1])))
        return out

    @classmethod
    def constant(cls, speed: float, duration: float) -> "SpeedSchedule":
        return cls((0.0, float(duration)), (float(speed), float(speed)))

    @classmethod
    def steps(cls, speeds: Sequence[float], dwell: float, ramp: float = 0.0) -> "SpeedSchedule":
        """Dwell ``dwell`` s at each speed in turn, with ``ramp`` s linear ramps between."""
        if dwell <= 0 or ramp < 0:
            raise ParameterError(f"schedule: dwell = {dwell} s must be positive and ramp = {ramp} s >= 0.")
        times, out = [], []
        t = 0.0
        for i, u in enumerate(speeds):
            if i > 0:
                t += ramp
            times += [t, t + dwell]
            out += [float(u), float(u)]
            t += dwell
        return cls(tuple(times), tuple(out))

    @classmethod
    def from_segments(cls, segments: Sequence[Mapping]) -> "SpeedSchedule":
        """Build from the YAML segment list described in the module docstring."""
        if not isinstance(segments, Sequence) or isinstance(segments, (str, bytes)) or not segments:
            raise ParameterError("schedule: expected a non-empty list of segments.")
        times: list[float] = []
        speeds: list[float] = []
        t = 0.0
        for i, seg in enumerate(segments):
            where = f"schedule[{i}]"
            if not isinstance(seg, Mapping):
                raise ParameterError(f"{where} = {seg!r}: expected a mapping.")
            keys = set(seg)
            if keys == {"speed", "dwell"}:
                u, d = _num(where, "speed", seg["speed"], "m/s"), _num(where, "dwell", seg["dwell"], "s")
                if d <= 0:
                    raise ParameterError(f"{where}.dwell = {d} s: must be positive.")
                times += [t, t + d]
                speeds += [u, u]
                t += d
            elif keys == {"ramp_to", "duration"}:
                if not speeds:
                    raise ParameterError(f"{where}: a schedule cannot start with a ramp.")
                u, d = _num(where, "ramp_to", seg["ramp_to"], "m/s"), _num(where, "duration", seg["duration"], "s")
                if d <= 0:
                    raise ParameterError(f"{where}.duration = {d} s: must be positive.")
                t += d
                times.append(t)
                speeds.append(u)
            else:
                raise ParameterError(
                    f"{where}: keys {sorted(keys)}; expected {{speed, dwell}} or {{ramp_to, duration}}."
                )
        return cls(tuple(times), tuple(speeds))


def _num(where: str, key: str, value, unit: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not np.isfinite(value):
        raise ParameterError(f"{where}.{key} = {value!r}: expected a finite number in {unit}.")
    if value < 0:
        raise ParameterError(f"{where}.{key} = {value} {unit}: must not be negative.")
    return float(value)
