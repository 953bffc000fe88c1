"""RigSimulator: the streaming rig behind the simulator node (pure core, no ROS).

References: the state-space model of docs/model.md integrated by scipy's solve_ivp at tight
tolerance; the sensor definitions of sensors.py (quantisation 2 pi / counts); the
interface of docs/interfaces.md (encoder 1000 Hz, accelerometer and plunge 500 Hz, airspeed 20 Hz,
stamps k * dt).
"""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from aeroelastic_twin.errors import ParameterError
from aeroelastic_twin.physics.model import ALPHA, H_DOT, H
from aeroelastic_twin.physics.parameters import load_parameters
from aeroelastic_twin.rig.schedule import SpeedSchedule
from aeroelastic_twin.rig.sensors import SensorConfig
from aeroelastic_twin.rig.simulator import RigSimulator, SampleBlock

IDEAL = SensorConfig(accel_noise_std=0.0, plunge_noise_std=0.0, plunge_velocity_noise_std=0.0)


@pytest.fixture(scope="module")
def params():
    return load_parameters("abdelkefi2013.yaml")


def test_stamps_are_exact_and_rates_match_design(params):
    sim = RigSimulator(params, SensorConfig(), SpeedSchedule.constant(9.0, 10.0))
    blocks = [sim.advance(n) for n in (1, 37, 0, 462, 500)]
    b = SampleBlock.concatenate(blocks)
    assert len(b) == 1000
    np.testing.assert_array_equal(b.k, np.arange(1000))
    np.testing.assert_array_equal(b.t, np.arange(1000) / 1000.0)  # exact, from the counter
    np.testing.assert_array_equal(b.accel_k, np.arange(0, 1000, 2))  # 500 Hz
    np.testing.assert_array_equal(b.accel_t, np.arange(0, 1000, 2) / 1000.0)
    np.testing.assert_array_equal(b.airspeed_k, np.arange(0, 1000, 50))  # 20 Hz
    assert b.pitch.shape == b.pitch_rate.shape == (1000,)
    assert b.accel.shape == b.plunge.shape == b.plunge_rate.shape == (500,)
    assert sim.k == 1000 and sim.time_s == 1.0


def test_true_states_match_solve_ivp(params):
    """Pluck h = 10 mm at 9 m/s: the streamed states agree with an adaptive reference."""
    sim = RigSimulator(params, IDEAL, SpeedSchedule.constant(9.0, 5.0), plucks=[(0.0, 0.01)])
    b = sim.run(0.5)
    model = sim.model
    Z0 = model.zero_state()
    Z0[H] = 0.01
    ref = solve_ivp(lambda t, z: model.rhs(z, 9.0), (0.0, 0.5), Z0, t_eval=b.t,
                    rtol=1e-10, atol=1e-13, method="DOP853")
    assert ref.success
    scale = np.max(np.abs(ref.y), axis=1)  # per state, so xbar and h are judged alike
    assert np.max(np.abs(b.Z - ref.y.T) / scale) < 1e-6
    assert b.plucks == (0,)


def test_sensors_quantise_and_measure(params):
    sensors = dataclasses.replace(IDEAL, encoder_counts_per_rev=4096)
    sim = RigSimulator(params, sensors, SpeedSchedule.constant(9.0, 5.0), plucks=[(0.0, 0.01)])
    b = sim.run(0.4)
    q = 2 * np.pi / 4096
    np.testing.assert_allclose(b.pitch / q, np.round(b.pitch / q), atol=1e-9)
    assert np.max(np.abs(b.pitch - b.Z[:, ALPHA])) <= q / 2 + 1e-12
    # encoder rate is the backward difference of quantised positions
    np.testing.assert_allclose(b.pitch_rate[1:], np.diff(b.pitch) * 1000.0, rtol=1e-12)
    # noiseless accelerometer is h'' of the true motion (central difference of h')
    i = b.accel_k[1:-1]
    fd = (b.Z[i + 1, H_DOT] - b.Z[i - 1, H_DOT]) / 2e-3
    np.testing.assert_allclose(b.accel[1:-1], fd, atol=2e-3 * np.max(np.abs(fd)))
    np.testing.assert_array_equal(b.plunge, b.Z[b.accel_k, H])


def test_pitch_sensor_offset_effect_goes_to_the_encoder(params):
    p = params.with_effect("pitch_sensor_offset", offset=0.01)
    sim = RigSimulator(p, IDEAL)
    b = sim.run(0.05)
    assert sim.sensors.pitch_offset == 0.01
    np.testing.assert_allclose(b.pitch, 0.01, atol=np.pi / 65536)
    with pytest.raises(ParameterError, match="pitch_offset"):
        RigSimulator(p, dataclasses.replace(IDEAL, pitch_offset=0.02))


def test_schedule_followed_and_live_override(params):
    sched = SpeedSchedule.from_segments([{"speed": 8.0, "dwell": 0.2}, {"ramp_to": 9.0, "duration": 0.2}])
    sim = RigSimulator(params, IDEAL, sched)
    b = sim.run(0.5)
    # applied in steps of SPEED_QUANTUM_MPS = 0.01 m/s
    np.testing.assert_allclose(b.airspeed, sched(b.airspeed_t), rtol=0, atol=0.005 + 1e-12)
    np.testing.assert_allclose(b.U, sched(b.t), rtol=0, atol=0.005 + 1e-12)
    sim.set_speed(10.5)
    b2 = sim.run(0.1)
    np.testing.assert_allclose(b2.U, 10.5, rtol=1e-15)
    np.testing.assert_allclose(b2.airspeed, 10.5, rtol=1e-15)
    sim.set_speed(None)  # back to the schedule (which holds its last speed, 9 m/s)
    np.testing.assert_allclose(sim.run(0.1).U, 9.0, rtol=1e-15)
    assert RigSimulator(params, IDEAL).run(0.01).U.max() == 0.0  # no schedule: still air


def test_plucks_scheduled_and_requested(params):
    sim = RigSimulator(params, IDEAL, SpeedSchedule.constant(8.0, 5.0), plucks=[(0.1234, 0.005)])
    b = sim.run(0.2)
    k = int(np.ceil(0.1234 * 1000))
    assert b.plucks == (k,)
    assert b.Z[k, H] == 0.005 and b.Z[k, H_DOT] == 0.0
    assert np.all(b.Z[:k, H] == 0.0)  # at rest before (no gust)
    sim.pluck(-0.003)
    b2 = sim.advance(10)
    assert b2.plucks == (200,)
    assert b2.Z[0, H] == -0.003 and b2.Z[0, H_DOT] == 0.0


def test_same_seed_same_output_and_block_independence(params):
    kw = dict(turbulence_intensity_mps=0.2, plucks=[(0.05, 0.01)], seed=7)
    sched = SpeedSchedule.constant(10.0, 1.0)
    a = RigSimulator(params, SensorConfig(), sched, **kw).run(0.3)
    b = RigSimulator(params, SensorConfig(), sched, **kw).run(0.3)
    for f in dataclasses.fields(SampleBlock):
        np.testing.assert_array_equal(getattr(a, f.name), getattr(b, f.name), err_msg=f.name)
    c = RigSimulator(params, SensorConfig(), sched, **{**kw, "seed": 8}).run(0.3)
    assert not np.array_equal(a.accel, c.accel) and not np.array_equal(a.w_g, c.w_g)
    # Splitting into blocks does not change the physics (gust drawn per sample).
    sim = RigSimulator(params, SensorConfig(), sched, **kw)
    d = SampleBlock.concatenate([sim.advance(n) for n in (13, 100, 187)])
    np.testing.assert_array_equal(d.w_g, a.w_g)
    np.testing.assert_allclose(d.Z, a.Z, rtol=0, atol=1e-15)
    np.testing.assert_array_equal(d.pitch, a.pitch)


def test_gust_intensity_is_what_was_asked(params):
    sim = RigSimulator(params, IDEAL, SpeedSchedule.constant(10.0, 5.0),
                       turbulence_intensity_mps=0.3, seed=1)
    w = sim._gust_series(np.full(20000, 10.0))  # the gust alone: cheap, no integration
    assert abs(np.std(w) / 0.3 - 1.0) < 0.1  # Dryden sigma_w (turbulence.py), 20 s sample


@pytest.mark.parametrize("kwargs, match", [
    ({"sensors": SensorConfig(encoder_rate_hz=1010.0, accelerometer_rate_hz=505.0)}, "airspeed rate"),
    ({"plucks": [(-1.0, 0.01)]}, "plucks"),
    ({"plucks": [(1.0, 5.0)]}, "plucks"),
    ({"plucks": [(1.0,)]}, "plucks"),
    ({"initial_state": [0.0, 0.0]}, "initial_state"),
    ({"turbulence_intensity_mps": -1.0}, "intensity"),
])
def test_bad_settings_are_refused(params, kwargs, match):
    with pytest.raises(ParameterError, match=match):
        RigSimulator(params, **kwargs)


def test_bad_live_requests_are_refused(params):
    sim = RigSimulator(params)
    with pytest.raises(ParameterError, match="m/s"):
        sim.set_speed(-1.0)
    with pytest.raises(ParameterError, match="h0"):
        sim.pluck(float("nan"))
