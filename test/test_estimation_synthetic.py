"""Identification and flutter prediction on synthetic data of the seed rig.

Reference: the model's own eigenvalues (flutter.root_locus) at each speed, and its
linear flutter speed U_f = 10.902 m/s (docs/model.md, paper Table 2: 10.89 < U_f < 10.92).
Data: abdelkefi2013 (nonlinear pitch spring, unsteady aerodynamics), 60 s dwells at
0.5 .. 0.9 U_f, each started by a 2 mm plunge pluck, with Dryden turbulence
(sigma_w = 1 mm/s, a low-turbulence tunnel) and the rig's sensor models. The pluck is
needed: from turbulence alone, 60 s of a mode with damping ratio 0.003 fixes its damping
only to about +/- 20-80 % (measured over 8 seeds, docs/estimation.md).
"""
from __future__ import annotations

import numpy as np
import pytest
from estimation_data import dwell, model_modes, seed_rig

from aeroelastic_twin.estimation.flutter_prediction import predict_flutter, zw_margin
from aeroelastic_twin.estimation.modal_id import ModalIdSettings, identify_modes
from aeroelastic_twin.estimation.online import EstimatorConfig, OnlineEstimator

FRACTIONS = (0.5, 0.6, 0.7, 0.8, 0.9)
RATE = 200.0
DURATION = 60.0


@pytest.fixture(scope="module")
def campaign():
    params, model, U_f = seed_rig()
    speeds = np.array(FRACTIONS) * U_f
    dwells = [dwell(model, u, DURATION, h0=0.002, alpha0=0.0, gust_mps=0.001, rate_hz=RATE, seed=10 + k)
              for k, u in enumerate(speeds)]
    return params, model, U_f, speeds, dwells


@pytest.fixture(scope="module")
def identified(campaign):
    _, model, _, speeds, dwells = campaign
    ref = model_modes(model, speeds)
    settings = ModalIdSettings(block_rows=40, orders=(8, 10, 12, 14, 16, 18, 20))
    out = []
    for k, d in enumerate(dwells):
        # average pairs of samples: 200 Hz -> 100 Hz (a boxcar anti-alias filter)
        y = np.column_stack([d["h"], d["alpha"]])[:-1].reshape(-1, 2, 2).mean(axis=1)
        out.append(identify_modes(y, RATE / 2, settings, reference=ref[k]))
    return ref, out


def test_frequencies_and_damping_within_5_percent(identified):
    ref, est = identified
    for k, e in enumerate(est):
        f_ref = np.abs(ref[k].imag) / (2 * np.pi)
        z_ref = -ref[k].real / np.abs(ref[k])
        np.testing.assert_allclose(e.frequencies_hz, f_ref, rtol=0.05, err_msg=f"speed {FRACTIONS[k]} U_f")
        assert np.all(np.isfinite(e.damping_std)) and np.all(e.damping_std > 0)
        # dampings within 5 %, or within 3 of the identification's own standard deviations
        # where that is wider (the heavily damped pitch-like mode: 0.33 at 0.6 U_f, whose
        # error moves with the noise realisation), and never beyond 10 %
        err = np.abs(e.damping_ratios - z_ref)
        assert np.all(err <= np.maximum(0.05 * z_ref, np.minimum(3 * e.damping_std, 0.10 * z_ref))), \
            (FRACTIONS[k], e.damping_ratios, z_ref, e.damping_std)


def test_predicted_flutter_speed_within_3_percent_with_band(campaign, identified):
    params, _, U_f, speeds, _ = campaign
    _, est = identified
    lam = np.array([e.eigenvalues for e in est])
    pred = predict_flutter(speeds, lam, np.array([e.decay_rate_std for e in est]),
                           np.array([e.frequency_std_hz for e in est]), params.rho,
                           method="damping-extrapolation")
    assert abs(pred.flutter_speed_mps / 10.902 - 1) < 0.03
    assert pred.low_mps <= U_f <= pred.high_mps
    zw = predict_flutter(speeds, lam, np.array([e.decay_rate_std for e in est]),
                         np.array([e.frequency_std_hz for e in est]), params.rho)
    assert zw.low_mps <= U_f <= zw.high_mps


def test_zw_margin_is_zero_at_model_flutter(campaign):
    _, model, U_f, _, _ = campaign
    lam = model_modes(model, [0.5 * U_f, U_f])
    F = zw_margin(lam)
    assert F[0] > 0
    assert abs(F[1]) < 1e-9 * F[0]


def test_online_estimator_over_the_campaign(campaign, identified):
    params, _, U_f, speeds, dwells = campaign
    est = OnlineEstimator(params, EstimatorConfig(update_period_s=10.0, min_dwell_s=20.0))
    last = []
    e = None
    t_off = 0.0
    for k, d in enumerate(dwells):
        t = d["t"] + t_off
        for s in range(0, int(DURATION), 5):
            sel = (d["t"] >= s) & (d["t"] < s + 5)
            est.add_pitch(t[sel], d["alpha"][sel])
            est.add_plunge(t[sel], d["h"][sel])
            ts = np.arange(s, s + 5, 0.05) + t_off
            est.add_speed(ts, np.full(ts.size, speeds[k]))
            e = est.update(float(t[sel][-1])) or e
        last.append(e)
        t_off += DURATION + 1.0 / RATE
    final = last[-1]
    assert final.level in ("WARN", "ERROR")  # 0.9 U_f: margin 1 - 0.81 = 0.19 < 0.3
    assert abs(final.predicted_flutter_speed_mps / 10.902 - 1) < 0.03
    assert final.predicted_flutter_speed_low_mps <= U_f <= final.predicted_flutter_speed_high_mps
    assert abs(final.model_flutter_speed_mps - 10.90195) < 1e-3
    assert last[0].level == "OK" and not last[0].lco_onset
    ref, _ = identified
    for k, e_on in enumerate(last):  # a shorter window than the offline test's 60 s
        np.testing.assert_allclose(e_on.frequencies_hz, np.abs(ref[k].imag) / (2 * np.pi), rtol=0.05)


def _narrow_band(beta: float, omega: float, std: float, n: int, rate: float, rng) -> np.ndarray:
    """Stationary AR(2) response of one mode (pole -beta + i omega, 1/s) to white noise,
    scaled to ``std``: the turbulence-driven response at the mode's own frequency."""
    r, dt = np.exp(-beta / rate), 1.0 / rate
    a1, a2 = 2 * r * np.cos(omega * dt), -r * r
    e = rng.standard_normal(n + 4000)
    x = np.zeros_like(e)
    for k in range(2, e.size):
        x[k] = a1 * x[k - 1] + a2 * x[k - 2] + e[k]
    x = x[4000:]  # past the start-up transient
    return x / x.std() * std


def test_free_decay_std_covers_the_scatter_under_narrow_band_background():
    """A pluck (amplitude 5) of a mode with beta = 0.1 1/s at 2.5 Hz (the seed rig's flutter
    mode near 0.6 U_f) in the mode's own stationary response (std 0.8, the campaign's
    ratio): over 24 realisations the Gauss-Newton std understates the actual scatter of
    the fitted decay rate about 4x, the background-injection std (6 draws) by less than
    2x. Statistic: median |error / std|, 0.674 for an exact Gaussian std (robust to the
    heavy tail of a 6-draw std). Measured on seeds 7-12: Gauss-Newton 2.3-3.7,
    background injection 0.80-1.15."""
    from aeroelastic_twin.estimation.modal_id import background_injection_std, identify_free_decay

    beta, omega, rate = 0.1, 2 * np.pi * 2.5, 200.0
    t = np.arange(int(10 * rate)) / rate
    rng = np.random.default_rng(7)
    z_gn, z_bg = [], []
    for _ in range(24):
        y = 5.0 * np.exp(-beta * t) * np.cos(omega * t) + _narrow_band(beta, omega, 0.8, t.size, rate, rng)
        fit = identify_free_decay(y[:, None], rate, np.array([complex(-beta, omega)]))
        b_std, _ = background_injection_std(fit, y[:, None],
                                            _narrow_band(beta, omega, 0.8, int(60 * rate), rate, rng)[:, None], rate)
        err = fit.decay_rates[0] - beta
        z_gn.append(err / fit.decay_rate_std[0])
        z_bg.append(err / b_std[0])
    assert np.median(np.abs(z_gn)) > 1.8  # the fit absorbs the background at omega
    assert 0.4 < np.median(np.abs(z_bg)) < 1.3
