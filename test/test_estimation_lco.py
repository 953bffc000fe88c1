"""LCO prediction: normal form of the current model, calibrated on a measured LCO.

Reference: time integration of the nonlinear seed rig (abdelkefi2013, supercritical:
docs/model.md, Ne_r < 0) above U_f, measured through the encoder and plunge sensor models;
amplitudes are half peak-to-peak (lco.characterize). Bristol model 1 is subcritical
with its fold near 14.66 m/s (Bristol data README).
"""
from __future__ import annotations

import numpy as np
import pytest

from aeroelastic_twin.estimation.lco_prediction import LcoPredictor
from aeroelastic_twin.estimation.online import EstimatorConfig, OnlineEstimator
from aeroelastic_twin.nonlinear.integrate import simulate
from aeroelastic_twin.nonlinear.lco import characterize
from aeroelastic_twin.physics.parameters import load_parameters
from aeroelastic_twin.rig.sensors import SensorConfig, SensorSuite

FRACTIONS = (1.03, 1.06, 1.10)
RATE = 200.0


@pytest.fixture(scope="module")
def supercritical():
    params = load_parameters("abdelkefi2013.yaml")
    pred = LcoPredictor(params)
    U = np.array(FRACTIONS) * pred.flutter_speed_mps
    nf = pred.normal_form
    # start on the normal form's cycle so that 60 s settle the amplitude (growth ~0.02 1/s)
    Z0 = np.array([nf.waveform(u)[0] for u in U])
    tr = simulate(pred.model, 120.0, Z0, U, output_rate=RATE)
    sensors = SensorSuite(SensorConfig(encoder_rate_hz=RATE, accelerometer_rate_hz=RATE), seed=3)
    measured = []
    late = tr.t >= 60.0
    for k in range(U.size):
        alpha, _ = sensors.encoder(tr.alpha[late, k])
        h, _ = sensors.plunge(tr.h[late, k], tr.h_dot[late, k])
        measured.append((characterize(tr.t[late], alpha), characterize(tr.t[late], h)))
    return params, pred, U, measured, tr


def test_seed_rig_is_supercritical(supercritical):
    _, pred, _, measured, _ = supercritical
    assert not pred.subcritical
    assert pred.fold_speed_mps == pred.flutter_speed_mps
    assert all(m[0].state == "steady" or abs(m[0].growth_rate) < 1e-3 for m in measured)


def test_calibrated_at_103_predicts_106_and_110_within_10_percent(supercritical):
    _, pred, U, measured, _ = supercritical
    pred.reset_calibration()
    cal = pred.calibrate(float(U[0]), measured[0][0].amplitude, measured[0][1].amplitude)
    assert cal is not None
    for k in (1, 2):
        p = pred.predict(float(U[k]))
        a_meas, h_meas = measured[k][0].amplitude, measured[k][1].amplitude
        assert abs(p.pitch_amplitude_rad / a_meas - 1) < 0.10, (FRACTIONS[k], p.pitch_amplitude_rad, a_meas)
        assert abs(p.plunge_amplitude_m / h_meas - 1) < 0.10, (FRACTIONS[k], p.plunge_amplitude_m, h_meas)
    pred.reset_calibration()
    assert pred.predict(0.9 * pred.flutter_speed_mps).pitch_amplitude_rad == 0.0


def test_online_estimator_detects_onset_and_calibrates(supercritical):
    params, _, U, measured, tr = supercritical
    est = OnlineEstimator(params, EstimatorConfig(window_s=30.0, min_dwell_s=10.0, update_period_s=2.0))
    sensors = SensorSuite(SensorConfig(encoder_rate_hz=RATE, accelerometer_rate_hz=RATE), seed=4)
    sel = (tr.t >= 60.0) & (tr.t < 80.0)
    alpha, _ = sensors.encoder(tr.alpha[sel, 0])
    h, _ = sensors.plunge(tr.h[sel, 0], tr.h_dot[sel, 0])
    t = tr.t[sel]
    events, last = [], None
    for s in range(0, t.size, 200):
        est.add_pitch(t[s:s + 200], alpha[s:s + 200])
        est.add_plunge(t[s:s + 200], h[s:s + 200])
        est.add_speed(t[s:s + 200:10], np.full(20, U[0]))
        e = est.update(float(t[s:s + 200][-1]))
        if e is not None:
            events += e.events
            last = e
    assert "lco_onset" in events
    assert last.lco_onset and last.level == "ERROR"
    assert abs(last.lco_measured_pitch_amplitude_rad / measured[0][0].amplitude - 1) < 0.05
    # calibrated on the measurement: the prediction at the current speed reproduces it
    assert abs(last.lco_predicted_pitch_amplitude_rad / last.lco_measured_pitch_amplitude_rad - 1) < 1e-6


def test_bristol_subcritical_warning_down_to_the_fold():
    params = load_parameters("bristol_model1.yaml")
    pred = LcoPredictor(params)
    assert pred.subcritical


    assert pred.fold_speed_mps < pred.flutter_speed_mps
    est = OnlineEstimator(params)
    t = np.arange(0, 2.0, 0.05)
    est.add_speed(t, np.full(t.size, 0.5 * (pred.fold_speed_mps + pred.flutter_speed_mps)))
    e = est.update(2.0)
    assert e.level == "WARN" and "fold" in e.message


def _feed(est, t, alpha, h, U, block=200):
    last = None
    for s in range(0, t.size, block):
        est.add_pitch(t[s:s + block], alpha[s:s + block])
        est.add_plunge(t[s:s + block], h[s:s + block])
        est.add_speed(t[s:s + block:10], np.full(t[s:s + block:10].size, U))
        last = est.update(float(t[s:s + block][-1])) or last
    return last


def test_a_cycle_still_growing_does_not_calibrate_but_a_steady_one_does(supercritical):
    """The live session's regression: calibrated on an LCO still growing towards its limit
    (1.2 %/s, as at 1.055 U_f in the first 20 s), the prediction came out 30 % low and
    stayed so when onset later flickered. Only a steady cycle calibrates
    (EstimatorConfig.lco_calibration_max_growth_per_s); meanwhile the prediction is the
    model's normal form."""
    params, pred, U, _, _ = supercritical
    est = OnlineEstimator(params, EstimatorConfig(window_s=30.0, min_dwell_s=10.0, update_period_s=2.0))
    rng = np.random.default_rng(7)
    t = np.arange(0.0, 60.0, 1.0 / RATE)
    amp = 0.012 * np.exp(0.012 * np.minimum(t, 30.0))  # grows for 30 s, then steady
    f = 2.0
    alpha = amp * np.sin(2 * np.pi * f * t) + 1e-4 * rng.standard_normal(t.size)
    h = 0.2 * amp * np.sin(2 * np.pi * f * t + 1.0) + 1e-5 * rng.standard_normal(t.size)
    pred.reset_calibration()
    raw = pred.predict(float(U[0])).pitch_amplitude_rad
    growing = _feed(est, t[t < 30.0], alpha[t < 30.0], h[t < 30.0], U[0])
    assert growing.lco_onset  # a growing cycle is an LCO alarm ...
    assert growing.lco_predicted_pitch_amplitude_rad == pytest.approx(raw, rel=1e-9)  # ... not a calibration
    assert growing.lco_measured_pitch_amplitude_rad < 0.8 * raw
    steady = _feed(est, t[t >= 30.0], alpha[t >= 30.0], h[t >= 30.0], U[0])
    assert steady.lco_onset
    assert steady.lco_predicted_pitch_amplitude_rad == pytest.approx(steady.lco_measured_pitch_amplitude_rad, rel=1e-6)
    assert steady.lco_measured_pitch_amplitude_rad == pytest.approx(0.012 * np.exp(0.36), rel=0.03)


def test_offline_analysis_takes_a_ring_down_near_flutter_for_no_lco():
    """The README session's schedule (abdelkefi2013, U_f = 10.90 m/s, MODEL.md; 3 mm plucks,
    0.01 m/s turbulence, seed 0): at 10.5 m/s (0.963 U_f) the pluck's ring-down settles into
    a steady-looking turbulence-driven response (about 0.015 -> 0.007 rad in the dwell) that
    passed the amplitude tests; `analyse` called it an LCO (onset 10.5 m/s) where the live
    estimator, and the physics, do not. The pitch RMS decay over the window now rules it
    out; the LCO at 11.5 m/s is still found."""
    from aeroelastic_twin.rig.schedule import SpeedSchedule
    from aeroelastic_twin.rig.simulator import RigSimulator
    from aeroelastic_twin.session.analysis import analyse_session
    from aeroelastic_twin.session.data import SessionData

    params = load_parameters("abdelkefi2013.yaml")
    schedule = SpeedSchedule.steps([8.0, 9.0, 10.0, 10.5, 11.5], 40.0, 1.0)
    plucks = [(start, 0.003) for _u, start, _e in schedule.dwells()]
    sim = RigSimulator(params, SensorConfig(), schedule, turbulence_intensity_mps=0.01, plucks=plucks, seed=0)
    b = sim.run(float(schedule.duration))
    session = SessionData.from_arrays(pitch=(b.t, b.pitch, b.pitch_rate), plunge=(b.accel_t, b.plunge, b.plunge_rate),
                                      accel=(b.accel_t, b.accel), airspeed=(b.airspeed_t, b.airspeed))
    res = analyse_session(session, params=params, show_progress=False)
    by_speed = {round(r.segment.speed_mps, 1): r for r in res.segments}
    assert not by_speed[10.5].is_lco, by_speed[10.5].note
    assert by_speed[11.5].is_lco and res.lco_onset_speed_mps == pytest.approx(11.5, abs=0.05)
    assert res.fused.low_mps > 10.5 - 1e-9  # flown stable at 10.5: the band lies above it


def test_live_amplitude_of_a_clipped_pitch_is_fitted_to_the_samples_off_the_rail():
    """The live estimator's measured amplitude (``_measured_amplitudes``, last 8 s) of a
    pitch encoder clipped at 0.7 of the cycle's amplitude: before, the amplitude read from
    the clipped samples (0.0692 rad, 0.71 of the clean 0.0970 rad, flagged only by the
    node's at_rail count); now the fit of ``analyse`` (lco_prediction.clipped_amplitude) to the samples off
    the rail, within 3 % of the clean record's live amplitude, and the message says it was
    reconstructed. Reference: the same estimator fed the unclipped record. bristol_model1 at
    1.06 U_f on its large cycle (RigSimulator, 40 s settling then 30 s fed; gust 0.01 m/s)."""
    from aeroelastic_twin.physics.model import ALPHA
    from aeroelastic_twin.rig.schedule import SpeedSchedule
    from aeroelastic_twin.rig.simulator import RigSimulator

    params = load_parameters("bristol_model1.yaml")
    pred = LcoPredictor(params)
    U = round(1.06 * pred.flutter_speed_mps, 2)
    Z0 = pred.model.zero_state()
    Z0[ALPHA] = 0.1
    sim = RigSimulator(params, schedule=SpeedSchedule.constant(U, 70.0), turbulence_intensity_mps=0.01,
                       seed=5, initial_state=Z0)
    sim.run(40.0)
    b = sim.run(30.0)

    def live(alpha):
        est = OnlineEstimator(params, EstimatorConfig(update_period_s=5.0))
        last = None
        for t0 in np.arange(b.t[0], b.t[-1], 0.5):
            for t, v, add in ((b.t, alpha, est.add_pitch), (b.accel_t, b.plunge, est.add_plunge),
                              (b.airspeed_t, b.airspeed, est.add_speed)):
                sel = (t >= t0) & (t < t0 + 0.5)
                add(t[sel], v[sel])
            last = est.update(float(t0 + 0.5)) or last
        return last

    clean = live(b.pitch)
    A, m = clean.lco_measured_pitch_amplitude_rad, float(np.mean(b.pitch))
    assert A > 0.05 and "clipped" not in clean.message
    clipped = live(np.clip(b.pitch, m - 0.7 * A, m + 0.7 * A))
    assert clipped.lco_measured_pitch_amplitude_rad == pytest.approx(A, rel=0.03)
    assert "pitch clipped (at a rail)" in clipped.message and "reconstructed" in clipped.message
