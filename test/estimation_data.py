"""Synthetic test data for the estimation tests (shared, generated once per module).

abdelkefi2013 (unsteady aerodynamics, k_a1 = 3.95, k_a2 = 107) at fixed speeds: each
dwell starts from a pluck (plunge displaced by ``h0``), with Dryden turbulence and the
rig's sensor models (encoder quantisation, plunge noise), sampled at ``rate_hz``.
"""
from __future__ import annotations

import numpy as np

from aeroelastic_twin.nonlinear.integrate import simulate
from aeroelastic_twin.physics.flutter import flutter_speed, root_locus
from aeroelastic_twin.physics.model import AeroelasticModel
from aeroelastic_twin.physics.parameters import load_parameters
from aeroelastic_twin.rig.sensors import SensorConfig, SensorSuite
from aeroelastic_twin.rig.turbulence import DrydenGust


def seed_rig():
    params = load_parameters("abdelkefi2013.yaml")
    model = AeroelasticModel(params)
    return params, model, flutter_speed(model).flutter_speed_mps


def dwell(model: AeroelasticModel, speed: float, duration: float, *, h0: float, alpha0: float,
          gust_mps: float, rate_hz: float, seed: int) -> dict:
    """One dwell: sensor stamps (s) and readings of pitch (rad) and plunge (m)."""
    gdt = 1e-3
    n = int(duration / gdt) + 10
    w = DrydenGust(gust_mps, dt=gdt, seed=seed).series(np.full(n, speed)) if gust_mps > 0 else None
    gust = None if w is None else (lambda t: w[min(int(t / gdt + 1e-9), n - 1)])
    tr = simulate(model, duration, model.initial_state(h=h0, alpha=alpha0), speed,
                  output_rate=rate_hz, gust=gust)
    sensors = SensorSuite(SensorConfig(encoder_rate_hz=rate_hz, accelerometer_rate_hz=rate_hz), seed=seed)
    alpha, _ = sensors.encoder(tr.alpha)
    h, _ = sensors.plunge(tr.h, tr.h_dot)
    return {"t": tr.t, "alpha": alpha, "h": h, "alpha_true": tr.alpha, "h_true": tr.h}


def model_modes(model: AeroelasticModel, speeds) -> np.ndarray:
    """The model's two oscillatory eigenvalues (1/s) at each speed, plunge-like first."""
    speeds = np.asarray(speeds, dtype=float)
    return root_locus(model, np.concatenate([[0.05], speeds])).eigenvalues[1:]


def feed_live(est, block, step_s: float = 0.5):
    """Feed a RigSimulator block (pitch, plunge, airspeed) to an OnlineEstimator in
    ``step_s`` blocks, as the player sends them, then close its last dwell; the final
    estimate (the live answer that must equal ``analyse``'s)."""
    b = block
    for t0 in np.arange(0.0, b.t[-1], step_s):
        for t, v, add in ((b.t, b.pitch, est.add_pitch), (b.accel_t, b.plunge, est.add_plunge),
                          (b.airspeed_t, b.airspeed, est.add_speed)):
            sel = (t >= t0) & (t < t0 + step_s)
            add(t[sel], v[sel])
        est.update(t0 + step_s)
    return est.finish(float(b.t[-1]))
