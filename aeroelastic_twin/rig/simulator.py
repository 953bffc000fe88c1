"""The rig as its sensors see it: a streaming, sample-by-sample simulator (no ROS).

:class:`RigSimulator` integrates the nonlinear model one encoder sample at a time and
returns what the rig's data acquisition would: encoder pitch and rate at the encoder
rate, accelerometer h'' and plunge h, h' at the accelerometer rate, and the tunnel speed
at the airspeed rate (20 Hz). Sample k is at t = k / encoder_rate exactly (from the step
counter, never from a clock), so a consumer can check for gaps and timing.

It is used by the simulator node (one block per timer tick) and by offline tools
(``run(duration)``), so both produce the same data for the same seed.

Disturbances: a tunnel speed schedule with a live override (``set_speed``), plunge
"plucks" (h = h0, h' = 0 at a sample, as the paper's experiments release the wing), and a
Dryden vertical gust. Speed and gust are held over each sample interval (zero-order hold).
"""
from __future__ import annotations

import bisect
import dataclasses
import math
from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np

from aeroelastic_twin.errors import ParameterError
from aeroelastic_twin.nonlinear.integrate import step_block
from aeroelastic_twin.physics.effects import pitch_sensor_offset
from aeroelastic_twin.physics.model import ALPHA, H_DOT, AeroelasticModel, H
from aeroelastic_twin.physics.parameters import RigParameters
from aeroelastic_twin.rig.schedule import SpeedSchedule
from aeroelastic_twin.rig.sensors import SensorConfig, SensorSuite
from aeroelastic_twin.rig.turbulence import DrydenGust

#: Rate of the tunnel-speed samples (Hz).
AIRSPEED_RATE_HZ = 20.0

#: The tunnel speed is applied in steps of this size (m/s), as a speed controller's
#: resolution: the streaming integrator prepares its coefficients once per distinct speed
#: (about 0.1 ms each, cached), so a ramp costs a few percent of a core
#: (bench/bench_nonlinear.py ramp).
SPEED_QUANTUM_MPS = 0.01

#: The gust filter is re-discretised only when the speed moves by this much (m/s); its
#: spectrum changes imperceptibly over 0.05 m/s, and re-discretising every sample of a ramp
#: would cost about 0.8 ms per sample.
GUST_SPEED_QUANTUM_MPS = 0.05


@dataclass(frozen=True)
class SampleBlock:
    """Consecutive samples of the rig's sensors (SI units).

    Attributes
    ----------
    k : (N,) int64 encoder step indices; t : (N,) s, exactly k / encoder_rate.
    pitch, pitch_rate : (N,) measured encoder pitch (rad) and pitch rate (rad/s).
    accel_k, accel_t : (M,) step indices and stamps (s) of the accelerometer samples
        (every ``accel_decimation``-th encoder sample, k divisible by it).
    accel : (M,) measured plunge acceleration h'' (m/s^2, positive down).
    plunge, plunge_rate : (M,) measured plunge h (m) and h' (m/s).
    airspeed_k, airspeed_t : (K,) step indices and stamps (s) of the airspeed samples.
    airspeed : (K,) tunnel speed U (m/s).
    Z : (N, n) true states at the encoder samples; U : (N,) true speed (m/s);
    w_g : (N,) gust (m/s, upward) held over the interval after each sample.
    plucks : step indices at which a pluck was applied (before the sample was taken).
    """

    k: np.ndarray
    t: np.ndarray
    pitch: np.ndarray
    pitch_rate: np.ndarray
    accel_k: np.ndarray
    accel_t: np.ndarray
    accel: np.ndarray
    plunge: np.ndarray
    plunge_rate: np.ndarray
    airspeed_k: np.ndarray
    airspeed_t: np.ndarray
    airspeed: np.ndarray
    Z: np.ndarray
    U: np.ndarray
    w_g: np.ndarray
    plucks: tuple[int, ...] = ()

    def __len__(self) -> int:
        return int(self.k.size)

    @staticmethod
    def concatenate(blocks: Iterable[SampleBlock]) -> SampleBlock:
        """Join consecutive blocks into one."""
        blocks = list(blocks)
        if not blocks:
            raise ValueError("concatenate needs at least one block.")
        fields = {}
        for f in dataclasses.fields(SampleBlock):
            if f.name == "plucks":
                fields[f.name] = tuple(k for b in blocks for k in b.plucks)
            else:
                fields[f.name] = np.concatenate([getattr(b, f.name) for b in blocks])
        return SampleBlock(**fields)


class RigSimulator:
    """Streaming simulation of the rig and its sensors.

    Parameters
    ----------
    params : RigParameters
        The rig and its effects. A ``pitch_sensor_offset`` effect sets the encoder offset.
    sensors : SensorConfig
        Sensor rates, resolution, noise and bias. The encoder rate must be an integer
        multiple of 20 Hz (the airspeed rate).
    schedule : SpeedSchedule, optional
        Tunnel speed U(t) (m/s). Without one the speed is 0 until :meth:`set_speed`.
    turbulence_intensity_mps : float
        Standard deviation of the Dryden vertical gust (m/s); 0 for still air.
    turbulence_length_m : float
        Dryden length scale (m).
    plucks : iterable of (time_s, h0_m)
        Scheduled plucks: at the first sample at or after time_s, h = h0 (m), h' = 0.
    seed : int
        Seed of the sensor noise and the gust (same seed, same output).
    initial_state : array, optional
        State Z at t = 0 (model state order); default at rest.
    """

    def __init__(self, params: RigParameters, sensors: SensorConfig | None = None,
                 schedule: SpeedSchedule | None = None, *, turbulence_intensity_mps: float = 0.0,
                 turbulence_length_m: float = 0.5, plucks: Iterable[tuple[float, float]] = (),
                 seed: int = 0, initial_state: np.ndarray | None = None):
        sensors = SensorConfig() if sensors is None else sensors
        offset = pitch_sensor_offset(params.effects)
        if offset != 0.0:
            if sensors.pitch_offset not in (0.0, offset):
                raise ParameterError(
                    f"sensors.pitch_offset = {sensors.pitch_offset} rad conflicts with the "
                    f"pitch_sensor_offset effect (offset = {offset} rad); give it once."
                )
            sensors = dataclasses.replace(sensors, pitch_offset=offset)
        ratio = sensors.encoder_rate_hz / AIRSPEED_RATE_HZ
        if abs(ratio - round(ratio)) > 1e-9:
            raise ParameterError(
                f"sensors.encoder_rate_hz = {sensors.encoder_rate_hz} Hz must be an integer "
                f"multiple of the airspeed rate {AIRSPEED_RATE_HZ} Hz."
            )
        if schedule is not None and not isinstance(schedule, SpeedSchedule):
            raise ParameterError(f"schedule = {schedule!r}: expected a SpeedSchedule or None.")
        self.params = params
        self.sensors = sensors
        self.schedule = schedule
        self.model = AeroelasticModel(params)
        self.rate = float(sensors.encoder_rate_hz)
        self.dt = 1.0 / self.rate
        self.accel_decimation = sensors.accel_decimation
        self.airspeed_decimation = int(round(ratio))
        seeds = np.random.SeedSequence(int(seed)).spawn(2)
        self._suite = SensorSuite(sensors, seed=seeds[0])
        self._gust = DrydenGust(turbulence_intensity_mps, turbulence_length_m, self.dt, seed=seeds[1])
        self._gust_on = turbulence_intensity_mps > 0.0
        self._gust_speed: float | None = None
        self._plucks: list[tuple[int, float]] = []
        for item in plucks:
            self._add_scheduled_pluck(item)
        self._requested_pluck: float | None = None
        self._override: float | None = None
        if initial_state is None:
            self._Z = self.model.zero_state()
        else:
            Z0 = np.array(initial_state, dtype=float)
            if Z0.shape != (self.model.n_states,) or not np.all(np.isfinite(Z0)):
                raise ParameterError(
                    f"initial_state: expected {self.model.n_states} finite numbers "
                    f"({', '.join(self.model.state_names)}), got {initial_state!r}."
                )
            self._Z = Z0
        self._k = 0

    # -- live controls ------------------------------------------------------------
    @property
    def k(self) -> int:
        """Index of the next sample to be produced."""
        return self._k

    @property
    def time_s(self) -> float:
        """Time of the next sample (s)."""
        return self._k / self.rate

    @property
    def state(self) -> np.ndarray:
        """True state at the next sample (copy)."""
        return self._Z.copy()

    @property
    def speed_override(self) -> float | None:
        """The live speed (m/s) set by :meth:`set_speed`, or None when following the schedule."""
        return self._override

    def set_speed(self, speed_mps: float | None) -> None:
        """Hold the tunnel at ``speed_mps`` (m/s) from the next sample; None resumes the schedule."""
        if speed_mps is None:
            self._override = None
            return
        v = float(speed_mps)
        if not math.isfinite(v) or v < 0:
            raise ParameterError(f"speed = {speed_mps!r} m/s: must be a finite non-negative number.")
        self._override = v

    def reset_state(self) -> None:
        """Put the rig at rest (state zero) from the next sample; the counter continues."""
        self._Z = self.model.zero_state()

    def pluck(self, h0_m: float) -> None:
        """Request a pluck: at the next sample, h = h0 (m) and h' = 0."""
        v = float(h0_m)
        if not math.isfinite(v) or abs(v) > 1.0:
            raise ParameterError(f"pluck h0 = {h0_m!r} m: must be finite and within +-1 m.")
        self._requested_pluck = v

    def _add_scheduled_pluck(self, item: tuple[float, float]) -> None:
        try:
            t_s, h0 = (float(x) for x in item)
        except (TypeError, ValueError) as exc:
            raise ParameterError(f"plucks: entry {item!r} must be (time s, h0 m).") from exc
        if not (math.isfinite(t_s) and t_s >= 0 and math.isfinite(h0) and abs(h0) <= 1.0):
            raise ParameterError(f"plucks: entry ({t_s} s, {h0} m) needs time >= 0 s and |h0| <= 1 m.")
        k = int(math.ceil(t_s / self.dt - 1e-9))
        self._plucks.append((k, h0))
        self._plucks.sort()

    def speeds(self, k: np.ndarray) -> np.ndarray:
        """Tunnel speed (m/s) at step indices k as applied: the live override or a dwell
        speed of the schedule exactly, speeds on a ramp rounded to SPEED_QUANTUM_MPS."""
        k = np.asarray(k)
        if self._override is not None:
            return np.full(k.shape, float(self._override))
        if self.schedule is None:
            return np.zeros(k.shape)
        dwell = self._dwell_speed(k)
        if dwell is not None:
            return np.full(k.shape, dwell)
        U = np.asarray(self.schedule(k / self.rate), dtype=float).reshape(k.shape)
        on_ramp = ~np.isin(U, np.asarray(self.schedule.speeds, dtype=float))
        return np.where(on_ramp, np.round(U / SPEED_QUANTUM_MPS) * SPEED_QUANTUM_MPS, U)

    def _dwell_speed(self, k: np.ndarray) -> float | None:
        """The speed (m/s) if all of k lies inside one dwell of the schedule, else None."""
        if k.size == 0:
            return None
        times, speeds = self.schedule.times, self.schedule.speeds
        t0, t1 = float(k.min()) / self.rate, float(k.max()) / self.rate
        i = bisect.bisect_right(times, t0) - 1
        if i < 0:
            return None
        if i == len(times) - 1:
            return float(speeds[-1])  # after the end: the last speed holds
        if t1 < times[i + 1] and speeds[i] == speeds[i + 1]:
            return float(speeds[i])
        return None

    # -- stepping -----------------------------------------------------------------
    def advance(self, n_samples: int) -> SampleBlock:
        """Produce the next ``n_samples`` encoder samples (and the slower sensors' ones)."""
        n = int(n_samples)
        if n < 0:
            raise ParameterError(f"n_samples = {n_samples!r}: must be non-negative.")
        k0 = self._k
        ks = np.arange(k0, k0 + n, dtype=np.int64)
        U = self.speeds(ks)
        w = self._gust_series(U)
        Z = np.empty((n, self.model.n_states))
        applied: list[int] = []
        # Split the block where plucks land: a pluck replaces the state at its sample.
        cuts = self._pluck_cuts(k0, n)
        start = 0
        for cut, h0 in cuts + [(n, None)]:
            if cut > start:
                self._integrate(Z, U, w, start, cut)
            if h0 is not None:
                self._Z = self._Z.copy()
                self._Z[H], self._Z[H_DOT] = h0, 0.0
                applied.append(k0 + cut)
            start = cut
        self._k = k0 + n
        return self._measure(ks, Z, U, w, tuple(applied))

    def run(self, duration_s: float) -> SampleBlock:
        """Produce round(duration_s * encoder_rate) samples (duration in s)."""
        if not (math.isfinite(duration_s) and duration_s >= 0):
            raise ParameterError(f"duration = {duration_s!r} s: must be finite and non-negative.")
        return self.advance(int(round(duration_s * self.sensors.encoder_rate_hz)))

    def _pluck_cuts(self, k0: int, n: int) -> list[tuple[int, float]]:
        """(offset in block, h0) of plucks to apply in samples k0..k0+n-1, consumed."""
        cuts: list[tuple[int, float]] = []
        if n == 0:
            return cuts
        if self._requested_pluck is not None:
            cuts.append((0, self._requested_pluck))
            self._requested_pluck = None
        while self._plucks and self._plucks[0][0] < k0 + n:
            k, h0 = self._plucks.pop(0)
            cuts.append((max(k - k0, 0), h0))  # a missed past pluck is applied now
        cuts.sort(key=lambda c: c[0])
        return cuts

    def _integrate(self, Z: np.ndarray, U: np.ndarray, w: np.ndarray, i0: int, i1: int) -> None:
        """Fill Z[i0:i1] (states at those samples) and move the state to sample i1."""
        Z[i0] = self._Z
        Z_end, _ = step_block(self.model, self._Z, self.dt, U[i0:i1], w[i0:i1])
        Z[i0 + 1:i1] = Z_end[:-1]
        self._Z = Z_end[-1]

    def _gust_series(self, U: np.ndarray) -> np.ndarray:
        if not self._gust_on:
            return np.zeros(U.shape)
        q = GUST_SPEED_QUANTUM_MPS
        if self._gust_speed is not None and U.size and np.all(np.abs(U - self._gust_speed) < q):
            return self._gust.block(self._gust_speed, U.size)  # one filter speed: the common case
        w = np.empty(U.shape)
        for i, u in enumerate(U):
            if self._gust_speed is None or abs(u - self._gust_speed) >= q:
                self._gust_speed = round(float(u) / q) * q
            w[i] = self._gust.step(self._gust_speed)
        return w

    def _measure(self, ks: np.ndarray, Z: np.ndarray, U: np.ndarray, w: np.ndarray,
                 plucks: tuple[int, ...]) -> SampleBlock:
        pitch, pitch_rate = (self._suite.encoder(Z[:, ALPHA]) if ks.size
                             else (np.empty(0), np.empty(0)))
        ia = np.flatnonzero(ks % self.accel_decimation == 0)
        if ia.size:
            rates = self.model.rhs(Z[ia], U[ia], w[ia])
            accel = self._suite.accelerometer(rates[:, H_DOT])
            plunge, plunge_rate = self._suite.plunge(Z[ia, H], Z[ia, H_DOT])
        else:
            accel = plunge = plunge_rate = np.empty(0)
        iu = np.flatnonzero(ks % self.airspeed_decimation == 0)
        return SampleBlock(
            k=ks, t=ks / self.rate, pitch=pitch, pitch_rate=pitch_rate,
            accel_k=ks[ia], accel_t=ks[ia] / self.rate, accel=accel, plunge=plunge,
            plunge_rate=plunge_rate, airspeed_k=ks[iu], airspeed_t=ks[iu] / self.rate,
            airspeed=U[iu].copy(), Z=Z, U=U, w_g=w, plucks=plucks,
        )
