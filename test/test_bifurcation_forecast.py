"""The bifurcation forecast (estimation.bifurcation_forecast): the decay fit against an
analytic decay, the decision rule, and whole sessions against the Hopf normal form.

References: dA/dt = -(sigma0 + beta A^2) A is a Bernoulli equation with the closed form
A(t)^2 = sigma0 A0^2 e^{-2 sigma0 t} / (sigma0 + beta A0^2 (1 - e^{-2 sigma0 t}));
the criticality and LCO amplitudes of the rigs are nonlinear.normal_form's
(abdelkefi2013 supercritical, MODEL.md; bristol_model1 subcritical, docs/nonlinear.md).
"""
from __future__ import annotations

import math

import numpy as np
import pytest

from aeroelastic_twin.estimation.bifurcation_forecast import DecayFit, decide, fit_decay, measure_pluck_decay
from aeroelastic_twin.nonlinear.normal_form import hopf_normal_form
from aeroelastic_twin.physics.model import AeroelasticModel
from aeroelastic_twin.physics.parameters import load_parameters
from aeroelastic_twin.rig.schedule import SpeedSchedule
from aeroelastic_twin.rig.simulator import RigSimulator
from aeroelastic_twin.session.analysis import analyse_session
from aeroelastic_twin.session.data import SessionData

RATE = 200.0


def _analytic_decay(beta: float, sigma0=0.1, A0=0.04, f_hz=2.5, T=60.0, noise=2e-5, seed=0):
    """[h, alpha] of a decay obeying sigma(A) = sigma0 + beta A^2 exactly, plus white
    noise (rad) as the background."""
    t = np.arange(0, T, 1 / RATE)
    e = np.exp(-2 * sigma0 * t)
    A = np.sqrt(sigma0 * A0**2 * e / (sigma0 + beta * A0**2 * (1 - e)))
    alpha = A * np.cos(2 * np.pi * f_hz * t) + noise * np.random.default_rng(seed).standard_normal(t.size)
    return np.column_stack([0.2 * alpha, alpha])


@pytest.mark.parametrize("beta", [30.0, -30.0])
def test_decay_fit_recovers_the_amplitude_dependence_of_an_analytic_decay(beta):
    y = _analytic_decay(beta)
    d, why = measure_pluck_decay(y, RATE, 0, np.array([2.5, 7.0]), np.array([0.1, 20.0]))
    assert d is not None, why
    f = fit_decay(d, 9.0)
    assert f.sigma0 == pytest.approx(0.1, rel=0.03)
    assert f.beta == pytest.approx(beta, rel=0.08)
    assert abs(f.beta - beta) < 3 * f.beta_std
    assert f.plunge_per_pitch_m_rad == pytest.approx(0.2, rel=0.01)


def test_a_linear_decay_has_no_amplitude_dependence():
    d, _ = measure_pluck_decay(_analytic_decay(0.0), RATE, 0, np.array([2.5, 7.0]), np.array([0.1, 20.0]))
    f = fit_decay(d, 9.0)
    assert abs(f.beta) < 3 * f.beta_std and abs(f.beta) < 1.0  # 1/(s rad^2); 30 above


def _fit(U, beta, std, sigma0=0.1):
    return DecayFit(U, sigma0, 0.01, beta, std, 0.03, 0.005, 0.2)


def test_decision_needs_significance_and_agreement_between_speeds():
    agree = decide([_fit(9.0, 20.0, 10.0), _fit(9.5, 30.0, 10.0), _fit(10.0, 40.0, 10.0)], 3, 11.0)
    assert agree.criticality == "supercritical" and agree.confidence > 0.99
    assert agree.coefficient_per_s_rad2 == pytest.approx(30.0)  # equal weights: the mean
    # supercritical LCO above U_f: A^2 = -sigma0(U) / beta, sigma0 linear to 0 at U_f
    a = {round(p["speed_mps"] / 11.0, 2): p["pitch_amplitude_rad"] for p in agree.lco}
    assert a[1.05] == pytest.approx(math.sqrt(0.1 * 0.05 * 11.0 / 1.0 / 30.0), rel=1e-6)
    # its 95 % band by the delta method: ln A = (ln sigma0 + ln(...) - ln beta) / 2, with
    # sigma0 10 % and beta (10 / sqrt 3) / 30 relative std, plus the model's 50 % on ln A;
    # with U_f's std (0.2 m/s, top speed 10 of 11 m/s) its weight 1/11 - 1/1 on ln A^2
    half = 1.96 * math.sqrt(0.25 * (0.1**2 + (10 / math.sqrt(3) / 30) ** 2) + 0.5**2)
    p = next(p for p in agree.lco if round(p["speed_mps"] / 11.0, 2) == 1.05)
    assert p["pitch_amplitude_high_rad"] / p["pitch_amplitude_rad"] == pytest.approx(math.exp(half), rel=1e-9)
    assert p["pitch_amplitude_low_rad"] * math.exp(half) == pytest.approx(p["pitch_amplitude_rad"], rel=1e-9)
    with_u = decide([_fit(9.0, 20.0, 10.0), _fit(9.5, 30.0, 10.0), _fit(10.0, 40.0, 10.0)], 3, 11.0,
                    flutter_speed_std_mps=0.2)
    half_u = 1.96 * math.sqrt(0.25 * (0.1**2 + (10 / math.sqrt(3) / 30) ** 2 + (0.2 * (1 / 11 - 1)) ** 2) + 0.5**2)
    p = next(p for p in with_u.lco if round(p["speed_mps"] / 11.0, 2) == 1.05)
    assert p["pitch_amplitude_high_rad"] / p["pitch_amplitude_rad"] == pytest.approx(math.exp(half_u), rel=1e-9)
    flip = decide([_fit(8.5, -60.0, 15.0), _fit(9.0, 50.0, 10.0), _fit(10.0, 60.0, 10.0)], 3, 11.0)
    assert flip.criticality == "undetermined" and "disagree on the sign" in flip.reason
    weak = decide([_fit(9.0, 20.0, 10.0), _fit(10.0, 10.0, 10.0)], 2, 11.0)
    assert weak.criticality == "undetermined" and "within 3 std" in weak.reason
    one = decide([_fit(10.0, 60.0, 10.0), _fit(7.0, 60.0, 10.0)], 2, 11.0)  # 7 m/s < 0.75 U_f
    assert one.criticality == "undetermined" and "decays at 1 speed(s)" in one.reason
    none = decide([], 4, 11.0)
    assert none.criticality == "undetermined" and "no pluck" in none.reason and none.lco == []


def _session(rig: str, fractions, pluck_m: float, turbulence_mps: float, seed: int = 0, effects=None):
    """Steps at the fractions of the rig's U_f, 60 s each, a plunge pluck at each start."""
    params = load_parameters(rig)
    truth = params if effects is None else params.replace(effects=effects)
    nf = hopf_normal_form(AeroelasticModel(truth))
    schedule = SpeedSchedule.steps([round(f * nf.flutter_speed_mps, 2) for f in fractions], 60.0)
    plucks = [(start, pluck_m) for _u, start, _e in schedule.dwells()]
    b = RigSimulator(truth, schedule=schedule, plucks=plucks, turbulence_intensity_mps=turbulence_mps,
                     seed=seed).run(schedule.duration)
    session = SessionData.from_arrays(
        pitch=(b.t, b.pitch, b.pitch_rate), plunge=(b.accel_t, b.plunge, b.plunge_rate),
        accel=(b.accel_t, b.accel), airspeed=(b.airspeed_t, b.airspeed))
    return analyse_session(session, params=params, show_progress=False), nf


def test_forecast_is_right_and_its_lco_near_the_normal_form_where_the_data_can_tell():
    # 8 mm plucks at 0.8-0.95 U_f in a quiet tunnel (0.002 m/s): rings long above the background
    res, nf = _session("abdelkefi2013.yaml", [0.8, 0.9, 0.95], 0.008, 0.002)
    fc = res.forecast
    assert nf.criticality == "supercritical"
    assert fc.criticality == nf.criticality, fc.reason
    a = {round(p["speed_mps"] / res.fused.flutter_speed_mps, 2): p["pitch_amplitude_rad"] for p in fc.lco}
    want = nf.predict([1.02 * nf.flutter_speed_mps, 1.05 * nf.flutter_speed_mps])
    # at the same fraction of each one's U_f; the decays at 0.03-0.045 rad read a smaller
    # beta than the cubic normal form's at U_f, so the forecast lies high (+10 % here)
    assert a[1.02] == pytest.approx(want[0].pitch_amplitude_rad, rel=0.25)
    assert a[1.05] == pytest.approx(want[1].pitch_amplitude_rad, rel=0.25)


def test_subcritical_rig_is_forecast_subcritical_before_flutter():
    res, nf = _session("bristol_model1.yaml", [0.8, 0.9, 0.95], 0.005, 0.002)
    assert nf.criticality == "subcritical"
    assert res.forecast.criticality == "subcritical", res.forecast.reason
    # the unstable cycle below U_f: the normal form's at 0.95 U_f inside the forecast's 95 %
    # band (the decays' beta and sigma0 stds, U_f's and the cubic model's own 50 % on ln A:
    # docs/estimation.md, "Bifurcation forecast"; it reads -30 %); the fits' own part of the
    # band is small here: a relative std on ln A below 0.2
    a = {round(p["speed_mps"] / res.fused.flutter_speed_mps, 2): p for p in res.forecast.lco}
    want = nf.predict([0.95 * nf.flutter_speed_mps])[0].pitch_amplitude_rad
    p = a[0.95]
    assert p["pitch_amplitude_low_rad"] <= want <= p["pitch_amplitude_high_rad"], (p, want)
    assert math.log(p["pitch_amplitude_high_rad"] / p["pitch_amplitude_rad"]) < 1.96 * math.hypot(0.5, 0.2)


def test_forecast_is_undetermined_on_a_rig_without_amplitude_dependence():
    # the same flight on abdelkefi2013 with its springs at 1e-6 of the config's cubic:
    # beta(U_f) ~ 5e-5 1/(s rad^2), so any decision would be a false one
    res, nf = _session("abdelkefi2013.yaml", [0.8, 0.9, 0.95], 0.008, 0.002,
                       effects={"pitch_cubic_stiffness": {"k_a2": 1.07e-4}})
    fc = res.forecast
    assert fc.criticality == "undetermined" and "within 3 std" in fc.reason
    assert fc.lco == []
