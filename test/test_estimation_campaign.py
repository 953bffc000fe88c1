"""Flutter prediction on whole simulated sessions: the issue-12 cases, sessions of the
validation campaign (bench/bench_campaign.py), one code path online and offline, and
bad input.

Truth: the linear flutter speed of the simulated rig (physics.flutter, the eigenvalue
crossing of B(U), paper sect. 4): 10.902 m/s for abdelkefi2013 (MODEL.md).
"""
from __future__ import annotations

import importlib.util
import math
from pathlib import Path

import numpy as np
import pytest
from estimation_data import feed_live

from aeroelastic_twin.estimation.fusion import SpeedModes, fuse_flutter_predictions
from aeroelastic_twin.estimation.online import EstimatorConfig, OnlineEstimator
from aeroelastic_twin.physics.flutter import flutter_speed
from aeroelastic_twin.physics.model import AeroelasticModel
from aeroelastic_twin.physics.parameters import load_parameters
from aeroelastic_twin.rig.schedule import SpeedSchedule
from aeroelastic_twin.rig.simulator import RigSimulator
from aeroelastic_twin.session.analysis import analyse_session
from aeroelastic_twin.session.data import SessionData

_spec = importlib.util.spec_from_file_location(
    "bench_campaign", Path(__file__).resolve().parents[1] / "bench" / "bench_campaign.py")
bench_campaign = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(bench_campaign)


def _issue_session(seed: int):
    """The issue's first case: steps 8, 9, 9.5, 10, 10.4 m/s, 40 s each, 2 mm pluck each."""
    params = load_parameters("abdelkefi2013.yaml")
    schedule = SpeedSchedule.steps([8, 9, 9.5, 10, 10.4], 40.0)
    plucks = [(start, 0.002) for _u, start, _e in schedule.dwells()]
    b = RigSimulator(params, schedule=schedule, plucks=plucks, seed=seed).run(schedule.duration)
    return params, b, SessionData.from_arrays(
        pitch=(b.t, b.pitch, b.pitch_rate), plunge=(b.accel_t, b.plunge, b.plunge_rate),
        accel=(b.accel_t, b.accel), airspeed=(b.airspeed_t, b.airspeed))


@pytest.fixture(scope="module")
def issue0():
    """Seed 0 of the issue's case, simulated once for the tests of this module."""
    return _issue_session(0)


@pytest.fixture(scope="module")
def truth():
    return flutter_speed(AeroelasticModel(load_parameters("abdelkefi2013.yaml"))).flutter_speed_mps


@pytest.mark.parametrize("seed", [0, 3])
def test_issue_case_is_within_3_percent_above_the_stable_speeds(seed, truth, issue0):
    _, _, session = issue0 if seed == 0 else _issue_session(seed)
    f = analyse_session(session, show_progress=False).fused  # no config: data-driven only
    assert abs(f.flutter_speed_mps / truth - 1) < 0.03
    assert f.low_mps <= truth <= f.high_mps
    assert f.highest_stable_speed_mps == pytest.approx(10.4, abs=0.01)
    assert f.low_mps >= 10.4 and f.flutter_speed_mps > 10.4  # the constraint
    for m in f.methods:  # each method reported with why it was used or not
        assert m.reason
    zw = f.method("zimmerman-weissenburger")
    assert not zw.used  # the heavily damped pitch mode is not identified consistently


def test_online_estimator_fed_the_session_gives_the_offline_answer(truth, issue0):
    params, b, session = issue0
    analysis = analyse_session(session, params=params, show_progress=False)
    offline = analysis.fused
    est = OnlineEstimator(params, EstimatorConfig(update_period_s=20.0, window_s=60.0))
    final = feed_live(est, b)  # 0.5 s blocks, as the player sends them
    assert final.predicted_flutter_speed_mps == pytest.approx(offline.flutter_speed_mps, rel=0.005)
    assert final.predicted_flutter_speed_low_mps == pytest.approx(offline.low_mps, rel=0.01)
    assert final.predicted_flutter_speed_high_mps == pytest.approx(offline.high_mps, rel=0.01)
    assert abs(final.predicted_flutter_speed_mps / truth - 1) < 0.03
    assert {m["method"] for m in final.flutter_methods if m["used"]} == set(offline.used_methods)
    assert not final.lco_onset
    assert final.forecast_criticality == analysis.forecast.criticality
    # the forecast is in analyse's JSON and the estimate alike
    assert analysis.to_dict()["bifurcation_forecast"]["criticality"] == final.forecast_criticality


# Report seeds of the campaign (thresholds were chosen on seeds 0-11): the first three.
@pytest.mark.parametrize("seed", [1000, 1001, 1002])
def test_campaign_session_keeps_the_constraint_and_raises_no_false_alarm(seed):
    row = bench_campaign.run_session(bench_campaign.draw_spec(seed))
    assert not row["violation"]
    assert not row["false_onset"]  # every speed flown is below U_f: no LCO exists
    if math.isfinite(row["predicted_mps"]):
        assert row["predicted_mps"] > row["stable_mps"]
    else:
        assert row["reason"]  # a null always says why


def test_one_speed_gives_null_with_a_reason():
    lam = np.array([-0.1 + 15.7j, -15 + 47j])
    row = SpeedModes(9.0, lam, np.full(2, 0.01), np.full(2, 0.01), np.full(2, 0.001), np.ones(2))
    f = fuse_flutter_predictions([row], 1.2)
    assert math.isnan(f.flutter_speed_mps) and "at least 2 distinct speeds" in f.reason


def test_all_nan_channels_give_null_with_a_reason():
    t = np.arange(0, 60, 0.001)
    speed_t = np.arange(0, 60, 0.05)
    U = np.where(speed_t < 30, 8.0, 9.0)
    session = SessionData.from_arrays(pitch=(t, np.full(t.size, np.nan), np.full(t.size, np.nan)),
                                      plunge=(t[::2], np.full(t[::2].size, np.nan), np.full(t[::2].size, np.nan)),
                                      airspeed=(speed_t, U))
    res = analyse_session(session, show_progress=False)
    assert math.isnan(res.predicted_flutter_speed_mps)
    assert "identified modes at 0 speed(s)" in res.fused.reason
    assert res.to_dict()["flutter_prediction"]["flutter_speed_mps"] is None  # null in the JSON


def test_no_decays_forecast_is_undetermined_with_a_reason():
    from aeroelastic_twin.estimation.bifurcation_forecast import forecast_bifurcation

    none = forecast_bifurcation([], math.nan)
    assert none.criticality == "undetermined" and none.confidence == 0.0
    assert "no pluck" in none.reason and none.lco == []


# the forecast's decision rule (sign agreement between speeds, significance) is tested in
# test_bifurcation_forecast.py on the per-dwell decay fits it now uses


def test_truncating_the_band_at_the_stable_speed_does_not_shrink_the_fused_sigma():
    from aeroelastic_twin.estimation.fusion import Z95, MethodResult, _constrain, _fuse

    m = MethodResult("model-based", 11.0, 10.0, 12.0, True, "")  # sigma 1 / Z95 m/s
    cut = _constrain(m, 10.5)  # flown stable at 10.5 m/s: the band starts there
    assert cut.low_mps == 10.5
    f = _fuse([cut], 10.5, [], ())
    assert f.high_mps == pytest.approx(12.0)  # sigma from the band before truncation
    assert f.low_mps == 10.5 and f.flutter_speed_mps == pytest.approx(11.0)
    # before the fix sigma came from 10.5-12.0: the band would have ended at 11.75 m/s
    assert (f.high_mps - f.flutter_speed_mps) / Z95 == pytest.approx(1.0 / Z95)
    # +1 m/s on 11 m/s is 9 % (> FusionSettings.narrow_half_width, 5 %): flagged
    assert not f.narrow_band and any(w.startswith("wide band") for w in f.warnings)


def test_decay_tail_starts_where_the_envelope_has_fallen_to_the_ratio():
    from aeroelastic_twin.estimation.dwell_id import tail_start

    rate, beta, f = 200.0, 0.5, 2.5  # Hz, 1/s, Hz
    t = np.arange(0, 20, 1 / rate)
    x = np.exp(-beta * t) * np.cos(2 * np.pi * f * t)  # peak 1 at sample 0
    period = int(rate / f)
    k = tail_start(x, 1, t.size, 0.5, period, int(3 * rate))
    # analytic: the envelope e^(-beta t) reaches 0.5 at ln 2 / beta = 1.386 s; the running
    # maximum over one period lags it by at most a period (0.4 s)
    assert math.log(2) / beta - 1 / f <= t[k] <= math.log(2) / beta + 1 / f
    assert tail_start(x, 1, t.size, 1.0, period, int(3 * rate)) == 1  # ratio 1: from the peak
    # fewer than min_len samples would remain after the tail's start: fall back to the peak
    assert tail_start(x, 1, int(4 * rate), 0.5, period, int(3 * rate)) == 1
