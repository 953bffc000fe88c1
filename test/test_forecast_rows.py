"""The bifurcation forecast's rows: one selection (bifurcation_forecast.forecast_rows)
and one identification in ``analyse`` and the live estimator.

Reference: abdelkefi2013 has a supercritical Hopf at 10.90 m/s (MODEL.md: Ne_r < 0,
supercritical; paper sect. 5). A live session of it once forecast 'subcritical'
(confidence 1.00) while ``analyse`` of its bag said 'undetermined': the estimator's
model poles were ordered by real part, so its free-decay fit started from two poles at
the flutter mode and read their beating as an amplitude-dependent decay.
"""
from __future__ import annotations

import math

import numpy as np
import pytest
from estimation_data import feed_live

from aeroelastic_twin.estimation.bifurcation_forecast import fit_decay, forecast_rows
from aeroelastic_twin.estimation.online import EstimatorConfig, OnlineEstimator
from aeroelastic_twin.physics.parameters import load_parameters
from aeroelastic_twin.rig.schedule import SpeedSchedule
from aeroelastic_twin.rig.simulator import RigSimulator
from aeroelastic_twin.session.analysis import analyse_session
from aeroelastic_twin.session.data import SessionData


def test_rows_are_the_up_sweep_below_the_highest_stable_speed_before_any_lco():
    m = object()  # the modes are passed through untouched
    dwells = [(8.0, m, False), (9.0, None, False), (10.0, m, False), (10.5, m, False),
              (9.5, m, False), (11.5, m, True), (10.0, m, False)]
    rows = forecast_rows(dwells, highest_stable_speed_mps=10.0)
    # 9.0: no modes; 10.5: above the highest stable speed; 9.5: on the way down;
    # 11.5 in LCO and everything after it
    assert [u for u, _ in rows] == [8.0, 10.0]
    assert forecast_rows(dwells, math.nan) == []  # nothing measured stable: no row


@pytest.fixture(scope="module")
def plucked_session():
    """abdelkefi2013 at 8 and 9 m/s (0.73 and 0.83 U_f), 40 s each, a 3 mm plunge pluck at
    each dwell's start and Dryden turbulence of 0.01 m/s, as in the README session."""
    params = load_parameters("abdelkefi2013.yaml")
    schedule = SpeedSchedule.steps([8.0, 9.0], 40.0)
    plucks = [(start, 0.003) for _u, start, _e in schedule.dwells()]
    b = RigSimulator(params, schedule=schedule, plucks=plucks, turbulence_intensity_mps=0.01,
                     seed=0).run(schedule.duration)
    session = SessionData.from_arrays(
        pitch=(b.t, b.pitch, b.pitch_rate), plunge=(b.accel_t, b.plunge, b.plunge_rate),
        accel=(b.accel_t, b.accel), airspeed=(b.airspeed_t, b.airspeed))
    return params, b, session


def test_live_and_offline_forecast_agree_and_do_not_call_a_supercritical_rig_subcritical(plucked_session):
    params, b, session = plucked_session
    offline = analyse_session(session, params=params, show_progress=False)
    est = OnlineEstimator(params, EstimatorConfig(update_period_s=20.0))
    final = feed_live(est, b)  # 0.5 s blocks, as the player sends them
    # the same pluck envelope per dwell (one measurement, dwell_id.with_free_decay), so
    # the same decay fits and the same forecast
    live = [d.modes.pluck_decay for d in est.dwells]
    off = [r.modes.pluck_decay for r in offline.segments]
    assert [d is None for d in live] == [d is None for d in off]
    assert any(d is not None for d in off)  # 3 mm plucks ring above the background
    for a, b in zip(live, off):
        if a is not None:
            n = min(a.t_s.size, b.t_s.size)
            assert np.allclose(a.amplitude_rad[:n], b.amplitude_rad[:n], rtol=0.02)
    assert final.forecast_criticality == offline.forecast.criticality
    assert final.forecast_criticality != "subcritical"  # the rig is supercritical (MODEL.md)
    for a, b in zip(live, off):
        if a is not None and fit_decay(b, 8.0) is not None:
            fa, fb = fit_decay(a, 8.0), fit_decay(b, 8.0)
            assert fa.beta == pytest.approx(fb.beta, abs=0.2 * fb.beta_std)
