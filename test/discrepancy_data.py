"""Test-data generator for the discrepancy workflow: measured sessions from a hidden truth.

A truth model (the baseline plus one hidden effect) is flown through a test programme
like a tunnel engineer's: plucked free decays at several constant speeds below flutter
(h = h0, everything else at rest), with Dryden turbulence in the tunnel and the rig's
sensor models (quantised encoder with any pitch-sensor offset, noisy plunge transducer,
aeroelastic_twin.rig.sensors). Only the sampled measurements, the speeds and the pluck
heights go into the MeasuredExperiment; the workflow is given the baseline alone.

Also builds experiments from the Bristol rig's CBC MAT files (time series of LCOs held
by control-based continuation, both branches).
"""
from __future__ import annotations

import re
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from aeroelastic_twin.discrepancy.features import MeasuredExperiment, MeasuredSegment
from aeroelastic_twin.nonlinear.integrate import simulate
from aeroelastic_twin.physics.effects import pitch_sensor_offset
from aeroelastic_twin.physics.model import AeroelasticModel
from aeroelastic_twin.physics.parameters import RigParameters, load_parameters
from aeroelastic_twin.rig.sensors import SensorConfig, SensorSuite
from aeroelastic_twin.rig.turbulence import DrydenGust

#: Seed-rig baseline of the hidden-effect tests: abdelkefi2013 (unsteady) with a linear
#: structure; its flutter speed is 10.902 m/s (docs/model.md).
BASELINE_UF_MPS = 10.90195


def linear_baseline() -> RigParameters:
    return load_parameters("abdelkefi2013.yaml").replace(effects={}, name="abdelkefi2013_linear")


#: Hidden effects, two strengths each: (effect, {param: weak}, {param: strong}). Strengths
#: are chosen to be visible above the turbulence and sensor noise of the programme below
#: (pitch amplitude about 0.05-0.075 rad after a 10-15 mm pluck).
HIDDEN = {
    "pitch_quadratic_stiffness": ("k_a1", 1.5, 2.5),
    "pitch_cubic_stiffness": ("k_a2", 60.0, 160.0),
    "pitch_freeplay": ("delta", 0.004, 0.01),
    "pitch_coulomb_friction": ("M_f", 4e-3, 1e-2),
    "plunge_cubic_stiffness": ("k_h3", 4e5, 1.2e6),
    "pitch_damping_error": ("dc_a", 0.003, 0.008),
    "plunge_damping_error": ("dc_h", 0.25, 0.8),
    "pitch_sensor_offset": ("offset", 0.004, 0.015),
}

#: Test programme: speeds as fractions of the baseline flutter speed.
SPEED_FRACTIONS = (0.5, 0.6, 0.7, 0.8, 0.88)


def programme_speeds() -> list[float]:
    return [round(f * BASELINE_UF_MPS, 3) for f in SPEED_FRACTIONS]


def generate(truth: RigParameters, speeds: Sequence[float], *, duration_s: float = 6.0,
             pluck_h_m: float = 0.012, turbulence_mps: float = 0.005,
             sensors: SensorConfig | None = None, seed: int = 0, dt_s: float = 1e-3,
             name: str = "synthetic") -> MeasuredExperiment:
    """Measured experiment of ``truth``: one plucked decay per speed (m/s)."""
    speeds = np.asarray(speeds, dtype=float)
    cfg = sensors or SensorConfig()
    cfg = SensorConfig(**{**cfg.__dict__, "pitch_offset": pitch_sensor_offset(truth.effects)})
    model = AeroelasticModel(truth)
    segments = []
    dec = cfg.accel_decimation
    for i, u in enumerate(speeds):
        # One trajectory per speed, each with its own turbulence record.
        n_steps = int(round(duration_s / dt_s)) + 2
        w = (DrydenGust(turbulence_mps, dt=dt_s, seed=seed + 101 * i).series(np.full(n_steps, u))
             if turbulence_mps > 0 else None)

        def gust(t: float, w=w) -> float:
            return float(w[min(int(t / dt_s + 1e-9), n_steps - 1)])

        traj = simulate(model, duration_s, model.initial_state(h=pluck_h_m), U=float(u), dt=dt_s,
                        output_rate=cfg.encoder_rate_hz, gust=gust if w is not None else None)
        suite = SensorSuite(cfg, seed=seed + 7 + i)
        alpha_m, _ = suite.encoder(traj.alpha)
        h_m, _ = suite.plunge(traj.h[::dec], traj.h_dot[::dec])
        segments.append(MeasuredSegment(float(u), traj.t.copy(), alpha_m, traj.t[::dec].copy(), h_m,
                                        pluck_h_m=pluck_h_m, label=f"{name} U={u:.3f} m/s"))
    return MeasuredExperiment(segments=tuple(segments), name=name, source="test/discrepancy_data.py")


def hidden_truth(effect: str, value: float) -> RigParameters:
    key = HIDDEN[effect][0]
    return linear_baseline().with_effect(effect, **{key: value})


def bristol_cbc_experiment(folder: Path, step: int = 5) -> MeasuredExperiment:
    """Controlled LCO segments from the Bristol CBC MAT files (heave volts x 0.18 -> m).

    ``step`` decimates the 5 kHz records (features need far less than 5 kHz).
    """
    from scipy.io import loadmat

    segs = []
    for f in sorted(Path(folder).glob("CBC_*_v*.mat")):
        m = re.match(r"CBC_(stable|unstable)_v(\d+)_(\d+)\.mat", f.name)
        if not m:
            continue
        d = loadmat(f, squeeze_me=True)
        data = np.asarray(d["data"], dtype=float)
        t = np.asarray(d["time"], dtype=float).ravel()
        t = t - t[0]
        segs.append(MeasuredSegment(float(d["Wind_sped"]), t[::step], data[3, ::step], t[::step],
                                    0.18 * data[0, ::step], controlled=True, branch=m.group(1),
                                    label=f.name))
    return MeasuredExperiment(segments=tuple(segs), name="bristol_cbc", source=str(folder))


def controlled_lco_records(truth: RigParameters, speeds: Sequence[float], *, duration_s: float = 3.0,
                           rate_hz: float = 500.0, noise_rad: float = 2e-4, noise_m: float = 2e-5,
                           seed: int = 0) -> MeasuredExperiment:
    """Short controlled (CBC-like) LCO records of ``truth`` on both branches at ``speeds``.

    An unstable LCO cannot be flown open loop, and the project has no CBC controller
    model, so each record is the truth's harmonic-balance orbit (first harmonic, mean;
    continuation.amplitude_branch with H = 6) sampled at ``rate_hz`` with white sensor
    noise (rad, m). A speed without an orbit on a branch gives no record there.
    """
    from aeroelastic_twin.nonlinear.continuation import amplitude_branch

    br = amplitude_branch(AeroelasticModel(truth), np.linspace(0.002, 0.3, 120), harmonics=6)
    rng = np.random.default_rng(seed)
    t = np.arange(0.0, duration_s, 1.0 / rate_hz)
    segs = []
    for u in speeds:
        for branch in ("stable", "unstable"):
            a = br.amplitude_at(u, branch, "alpha")
            if not a > 0:
                continue
            k = int(np.nanargmin(np.abs(br.pitch_amplitude_rad - a)))
            h, f, mean = br.plunge_amplitude_m[k] * a / br.pitch_amplitude_rad[k], br.frequency_hz[k], \
                br.pitch_mean_rad[k]
            w = 2 * np.pi * f * t
            alpha = mean + a * np.cos(w) + noise_rad * rng.standard_normal(t.size)
            plunge = h * np.cos(w + 1.0) + noise_m * rng.standard_normal(t.size)
            segs.append(MeasuredSegment(float(u), t, alpha, t, plunge, controlled=True, branch=branch,
                                        label=f"synthetic CBC {branch} U={u:g}"))
    return MeasuredExperiment(segments=tuple(segs), name="synthetic_cbc", source="test/discrepancy_data.py")


def independent_bench():
    """bench/bench_discrepancy_independent.py as a module (bench/ is not a package; the
    bench imports bench_independent, so bench/ goes on sys.path)."""
    import importlib.util
    import sys

    folder = Path(__file__).resolve().parents[1] / "bench"
    if str(folder) not in sys.path:
        sys.path.insert(0, str(folder))
    spec = importlib.util.spec_from_file_location("bench_discrepancy_independent",
                                                  folder / "bench_discrepancy_independent.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module
