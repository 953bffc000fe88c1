"""Sensor models of the rig: pitch encoder, plunge accelerometer and plunge transducer.

Shared by the simulator node and the offline ``simulate`` command, so a simulated bag
has the same sensor effects whichever path wrote it.
- Encoder: position quantised to 2 pi / counts_per_rev, plus any pitch-sensor offset;
  velocity is the backward difference of quantised positions (what a rig computes).
- Accelerometer: h'' + bias + white noise.
- Plunge transducer: h + white noise; its velocity h' + white noise.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from aeroelastic_twin.errors import ParameterError


@dataclass(frozen=True)
class SensorConfig:
    """Sensor settings (SI units); zero noise and bias give ideal sensors.

    Attributes
    ----------
    encoder_rate_hz : pitch encoder rate (Hz). accelerometer_rate_hz : accelerometer and
    plunge rate (Hz). encoder_counts_per_rev : encoder resolution (counts per revolution).
    accel_noise_std : accelerometer white noise (m/s^2). accel_bias : bias (m/s^2).
    plunge_noise_std : plunge position noise (m). plunge_velocity_noise_std : (m/s).
    pitch_offset : encoder offset (rad), the `pitch_sensor_offset` effect.
    """

    encoder_rate_hz: float = 1000.0
    accelerometer_rate_hz: float = 500.0
    encoder_counts_per_rev: int = 65536
    accel_noise_std: float = 0.02
    accel_bias: float = 0.0
    plunge_noise_std: float = 2e-5
    plunge_velocity_noise_std: float = 1e-3
    pitch_offset: float = 0.0

    def __post_init__(self) -> None:
        checks = {
            "encoder_rate_hz": ("Hz", True), "accelerometer_rate_hz": ("Hz", True),
            "accel_noise_std": ("m/s^2", False), "plunge_noise_std": ("m", False),
            "plunge_velocity_noise_std": ("m/s", False),
        }
        for key, (unit, strict) in checks.items():
            v = getattr(self, key)
            if not isinstance(v, (int, float)) or not math.isfinite(v) or v < 0 or (strict and v == 0):
                raise ParameterError(f"sensors.{key} = {v!r} {unit}: must be a finite "
                                     f"{'positive' if strict else 'non-negative'} number.")
        for key in ("accel_bias", "pitch_offset"):
            v = getattr(self, key)
            if not isinstance(v, (int, float)) or not math.isfinite(v):
                raise ParameterError(f"sensors.{key} = {v!r}: must be a finite number.")
        c = self.encoder_counts_per_rev
        if isinstance(c, bool) or not isinstance(c, int) or c < 1:
            raise ParameterError(f"sensors.encoder_counts_per_rev = {c!r} counts/rev: must be a positive integer.")
        ratio = self.encoder_rate_hz / self.accelerometer_rate_hz
        if abs(ratio - round(ratio)) > 1e-9:
            raise ParameterError(
                f"sensors: encoder_rate_hz = {self.encoder_rate_hz} Hz must be an integer multiple "
                f"of accelerometer_rate_hz = {self.accelerometer_rate_hz} Hz."
            )

    @property
    def encoder_resolution_rad(self) -> float:
        return 2 * math.pi / self.encoder_counts_per_rev

    @property
    def accel_decimation(self) -> int:
        """Encoder samples per accelerometer sample."""
        return int(round(self.encoder_rate_hz / self.accelerometer_rate_hz))


class SensorSuite:
    """Stateful sensor models (the encoder differentiator keeps its last reading)."""

    def __init__(self, config: SensorConfig, seed: int | np.random.SeedSequence | None = 0):
        self.config = config
        # One generator per noisy sensor, each drawn sample by sample in time order, so the
        # data do not depend on the batch sizes a caller advances by (a live node's batches
        # follow the wall clock): same seed, same data.
        root = seed if isinstance(seed, np.random.SeedSequence) else np.random.SeedSequence(seed)
        accel_seed, plunge_seed = root.spawn(2)
        self._rng_accel = np.random.default_rng(accel_seed)
        self._rng_plunge = np.random.default_rng(plunge_seed)
        self._last_alpha: float | None = None

    def encoder(self, alpha: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Measured pitch (rad) and pitch rate (rad/s) for consecutive encoder samples."""
        q = self.config.encoder_resolution_rad
        alpha = np.atleast_1d(np.asarray(alpha, dtype=float)) + self.config.pitch_offset
        pos = np.round(alpha / q) * q
        prev = np.concatenate(([pos[0] if self._last_alpha is None else self._last_alpha], pos[:-1]))
        vel = (pos - prev) * self.config.encoder_rate_hz
        self._last_alpha = float(pos[-1])
        return pos, vel

    def accelerometer(self, h_ddot: np.ndarray) -> np.ndarray:
        """Measured plunge acceleration (m/s^2)."""
        h_ddot = np.atleast_1d(np.asarray(h_ddot, dtype=float))
        c = self.config
        return h_ddot + c.accel_bias + c.accel_noise_std * self._rng_accel.standard_normal(h_ddot.shape)

    def plunge(self, h: np.ndarray, h_dot: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Measured plunge (m) and plunge rate (m/s)."""
        h = np.atleast_1d(np.asarray(h, dtype=float))
        h_dot = np.atleast_1d(np.asarray(h_dot, dtype=float))
        c = self.config
        z = self._rng_plunge.standard_normal((h.size, 2))  # (h, h_dot) noise of each sample in turn
        return (h + c.plunge_noise_std * z[:, 0].reshape(h.shape),
                h_dot + c.plunge_velocity_noise_std * z[:, 1].reshape(h_dot.shape))
