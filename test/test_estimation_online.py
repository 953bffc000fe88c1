"""OnlineEstimator: API, settings checks and bad input (NaN, out-of-order stamps,
sensor dropout, time jumps, speed changes). Signals are two damped-sinusoid modes in
noise, enough to exercise the identification without a simulation."""
from __future__ import annotations

import math

import numpy as np
import pytest

from aeroelastic_twin.errors import ParameterError
from aeroelastic_twin.estimation.online import Estimate, EstimatorConfig, OnlineEstimator
from aeroelastic_twin.physics.parameters import load_parameters

FS = 200.0


def signals(t0: float, duration: float, seed: int = 0):
    """Two lightly damped modes (2.5 and 7 Hz) excited by repeated kicks, plus noise."""
    rng = np.random.default_rng(seed)
    t = t0 + np.arange(int(duration * FS)) / FS
    tau = (t - t0) % 10.0
    x1 = np.exp(-0.1 * tau) * np.cos(2 * np.pi * 2.5 * tau)
    x2 = np.exp(-2.0 * tau) * np.cos(2 * np.pi * 7.0 * tau)
    alpha = 0.004 * x1 + 0.003 * x2 + 1e-5 * rng.standard_normal(t.size)
    h = 0.001 * x1 - 0.0002 * x2 + 1e-6 * rng.standard_normal(t.size)
    return t, alpha, h


def feed(est: OnlineEstimator, t, alpha, h, speed, block: float = 1.0):
    out = []
    k0 = 0
    n = int(block * FS)
    while k0 < t.size:
        sl = slice(k0, k0 + n)
        est.add_pitch(t[sl], alpha[sl])
        est.add_plunge(t[sl], h[sl])
        est.add_speed(t[sl][::10], np.full(t[sl][::10].size, speed))
        e = est.update(float(t[sl][-1]))
        if e is not None:
            out.append(e)
        k0 += n
    return out


@pytest.fixture
def estimator():
    return OnlineEstimator(load_parameters("abdelkefi2013.yaml"),
                           EstimatorConfig(window_s=30.0, min_dwell_s=10.0, update_period_s=1.0))


def test_estimate_fields_and_identification(estimator):
    t, a, h = signals(0.0, 25.0)
    out = feed(estimator, t, a, h, speed=5.0)
    e = out[-1]
    assert isinstance(e, Estimate)
    assert e.frequencies_hz.shape == (2,) and e.damping_ratios.shape == (2,) and e.damping_std.shape == (2,)
    np.testing.assert_allclose(e.frequencies_hz, [2.5, 7.0], rtol=0.02)
    assert e.level in ("OK", "WARN", "ERROR") and isinstance(e.message, str)
    assert all(isinstance(v, float) for v in e.values.values())
    assert math.isclose(e.speed_mps, 5.0)
    # fields not known yet are NaN (one speed: no data-driven flutter prediction)
    assert math.isnan(e.predicted_flutter_speed_mps)
    assert math.isclose(e.flutter_margin, 1 - (5.0 / e.model_flutter_speed_mps) ** 2)
    # before min_dwell_s the modes are unknown
    assert np.all(np.isnan(out[0].frequencies_hz))


def test_nan_and_out_of_order_samples_are_dropped_and_reported(estimator):
    t, a, h = signals(0.0, 3.0)
    a = a.copy()
    a[5] = np.nan
    estimator.add_pitch(t, a)
    t2 = t.copy()
    t2[[10, 11]] = t2[[11, 10]]  # a swapped pair
    estimator.add_plunge(t2, h)
    estimator.add_plunge([t[-1] - 0.5], [0.0])  # late sample: behind the newest
    e = estimator.update(float(t[-1]))
    assert "nan_samples:encoder/pitch" in e.events
    assert "out_of_order:plunge" in e.events
    assert "time_jump" not in e.events
    # events are reported once (the next estimate only reports that the data stopped)
    later = estimator.update(float(t[-1]) + 1.5).events
    assert not any(ev.startswith(("nan_samples", "out_of_order")) for ev in later)
    assert "sensor_dropout:encoder/pitch" in later


def test_sensor_dropout_is_reported_and_clears(estimator):
    t, a, h = signals(0.0, 12.0)
    feed(estimator, t[:1000], a[:1000], h[:1000], speed=5.0)  # 5 s of everything
    # the plunge transducer stops; pitch and speed go on
    estimator.add_pitch(t[1000:1400], a[1000:1400])
    estimator.add_speed(t[1000:1400:10], np.full(40, 5.0))
    e = estimator.update(float(t[1399]))
    assert "sensor_dropout:plunge" in e.events
    assert e.level in ("WARN", "ERROR") and "plunge" in e.message
    estimator.add_pitch(t[1400:1800], a[1400:1800])
    estimator.add_speed(t[1400:1800:10], np.full(40, 5.0))
    e2 = estimator.update(float(t[1799]))
    assert "sensor_dropout:plunge" not in e2.events  # reported once per dropout
    assert "plunge" in e2.message


def test_speed_change_resets_windows_and_keeps_dwell(estimator):
    t, a, h = signals(0.0, 15.0)
    feed(estimator, t, a, h, speed=5.0)
    t2, a2, h2 = signals(15.0, 15.0, seed=1)
    out = feed(estimator, t2, a2, h2, speed=6.0)
    events = [ev for e in out for ev in e.events]
    assert "speed_change" in events
    assert len(estimator.dwells) == 1 and math.isclose(estimator.dwells[0].speed_mps, 5.0)
    # the new dwell starts over: the first estimates after the change have no modes yet
    assert np.all(np.isnan(out[0].frequencies_hz))
    assert np.all(np.isfinite(out[-1].frequencies_hz))
    # two identified speeds: a data-driven prediction exists
    assert out[-1].values["identified_speeds"] == 2.0


def test_time_jump_back_resets_the_session(estimator):
    t, a, h = signals(100.0, 15.0)
    feed(estimator, t, a, h, speed=5.0)
    assert estimator.update(200.0) is not None
    t2, a2, h2 = signals(0.0, 3.0)  # a replay starts at 0 s
    out = feed(estimator, t2, a2, h2, speed=5.0)
    assert "time_jump" in out[0].events
    assert estimator.dwells == []
    assert np.all(np.isnan(out[-1].frequencies_hz))


def test_not_due_returns_none(estimator):
    t, a, h = signals(0.0, 2.0)
    estimator.add_pitch(t, a)
    assert estimator.update(1.0) is not None
    assert estimator.update(1.5) is None
    assert estimator.update(2.0) is not None


def test_without_model():
    est = OnlineEstimator(None, EstimatorConfig(window_s=30.0, min_dwell_s=10.0))
    t, a, h = signals(0.0, 15.0)
    e = feed(est, t, a, h, speed=5.0)[-1]
    assert math.isnan(e.model_flutter_speed_mps)
    np.testing.assert_allclose(e.frequencies_hz, [2.5, 7.0], rtol=0.02)


@pytest.mark.parametrize("kw, field", [
    ({"window_s": 0.0}, "window_s"),
    ({"update_period_s": -1.0}, "update_period_s"),
    ({"min_dwell_s": 100.0}, "min_dwell_s"),
    ({"warn_margin": 0.1, "error_margin": 0.2}, "error_margin"),
    ({"dropout_timeout_s": float("nan")}, "dropout_timeout_s"),
    ({"speed_tolerance_mps": 0.0}, "speed_tolerance_mps"),
    ({"block_rows": 1}, "block_rows"),
    ({"flutter_predictor": "guess"}, "flutter_predictor"),
    ({"lco_min_growth_rate_per_s": -0.01}, "lco_min_growth_rate_per_s"),
    ({"lco_max_damping": 1.5}, "lco_max_damping"),
])
def test_config_rejects_bad_settings(kw, field):
    with pytest.raises(ParameterError, match=field):
        EstimatorConfig(**kw)


def _dwell_estimates(speed_mps: float, duration_s: float, seed: int):
    """Estimates of one simulated dwell of the seed rig (abdelkefi2013, U_f = 10.90 m/s):
    3 mm plunge pluck at its start and 0.01 m/s Dryden gust, as in the live session."""
    from aeroelastic_twin.rig.schedule import SpeedSchedule
    from aeroelastic_twin.rig.simulator import RigSimulator

    params = load_parameters("abdelkefi2013.yaml")
    b = RigSimulator(params, schedule=SpeedSchedule.steps([speed_mps], duration_s), plucks=[(0.0, 0.003)],
                     turbulence_intensity_mps=0.01, seed=seed).run(duration_s)
    est, out = OnlineEstimator(params), []
    for t0 in np.arange(0.0, duration_s, 0.5):  # 0.5 s blocks, as the node receives them
        for t, v, add in ((b.t, b.pitch, est.add_pitch), (b.accel_t, b.plunge, est.add_plunge),
                          (b.airspeed_t, b.airspeed, est.add_speed)):
            sel = (t >= t0) & (t < t0 + 0.5)
            add(t[sel], v[sel])
        e = est.update(t0 + 0.5)
        if e is not None:
            out.append(e)
    return out


def test_plucked_mode_below_flutter_is_no_lco_but_the_cycle_above_is():
    """The live session's false alarm (seed 1, 'LCO onset at t = 139 s' in the 10.5 m/s
    dwell, 0.963 U_f, where no LCO exists: MODEL.md, supercritical Hopf at 10.90 m/s): the
    3 mm pluck of the lightly damped flutter mode decayed so slowly that its RMS looked
    steady and the old rule (RMS decaying slower than 0.01 1/s) fired; with this seed it
    fired in 7 of the dwell's estimates. Above U_f (11.5 m/s) the growing cycle must
    still be reported."""
    below = _dwell_estimates(10.5, 40.0, seed=1)
    assert np.nanmax([e.lco_measured_pitch_amplitude_rad for e in below]) >= 0.01  # as large as an LCO
    assert not any(e.lco_onset for e in below)
    assert not any("lco_onset" in e.events for e in below)
    above = _dwell_estimates(11.5, 30.0, seed=1)
    assert any("lco_onset" in e.events for e in above)
    assert above[-1].lco_onset and above[-1].level == "ERROR"
