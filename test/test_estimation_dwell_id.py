"""Free decays anywhere in a dwell (estimation.dwell_id): found where they are, fitted,
combined, against the linear model's eigenvalues.

The records: the quasi-steady seed rig (config/abdelkefi2013_quasi_steady.yaml, linear
part only: Z' = B(U) Z) at 10 m/s (0.70 of its 14.35 m/s U_f), whose plunge-like mode
(the one that flutters) has the pole -0.213 + 16.15i 1/s. Background: the same linear
system driven by white gusts (exact discretisation, scipy.linalg.expm), the stationary
turbulence response, plus white sensor noise. Plucks: the free response from a release
(h = 3 mm, h' = 0) or a hammer hit (h' = 0.05 m/s), integrated by scipy solve_ivp
(DOP853, rtol 1e-10) and added at their instant (the system is linear: superposition).
One test flies 0.9 U_f (12.92 m/s), where the pole is -0.117 + 16.97i 1/s.
"""
from __future__ import annotations

import sys

import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.linalg import expm

from aeroelastic_twin.estimation.dwell_id import (
    DwellIdSettings,
    combine_events,
    detect_decay_events,
    fit_decay_events,
    identify_dwell,
    identify_ssi,
    paired_poles,
)
from aeroelastic_twin.estimation.modal_id import ModalEstimate, combine_estimates
from aeroelastic_twin.physics.flutter import flutter_speed
from aeroelastic_twin.physics.model import ALPHA, H_DOT, AeroelasticModel, H
from aeroelastic_twin.physics.parameters import load_parameters

U, RATE = 10.0, 200.0
#: the linearity test on (dwell_id.DwellIdSettings.decay_linear_sigma; see docs/estimation.md
#: "Free decays" for the default): without it, a decay whose heavily damped mode has died
#: before the late half is dropped by identify_free_decay_checked
SETTINGS = DwellIdSettings(decay_linear_sigma=2.0)


@pytest.fixture(scope="module")
def model():
    return AeroelasticModel(load_parameters("abdelkefi2013_quasi_steady.yaml"))


def _poles(model) -> np.ndarray:
    """The model's two oscillatory poles at U (1/s), flutter mode (least damped) first."""
    lam = np.linalg.eigvals(model.state_matrix(U))
    lam = lam[lam.imag > 0]
    return lam[np.argsort(-lam.real)]


def _background(model, n: int, rng, gust_std: float = 0.02) -> np.ndarray:
    """[h, alpha] (n, 2) of the linear rig driven by white gusts (m/s rms per sample)."""
    B, e = model.state_matrix(U), model.gust_input(U)
    Phi = expm(B / RATE)
    g = np.linalg.solve(B, (Phi - np.eye(B.shape[0])) @ e)  # zero-order-hold gust column
    Z = np.zeros(B.shape[0])
    out = np.empty((n + 2000, 2))
    w = gust_std * rng.standard_normal(out.shape[0])
    for k in range(out.shape[0]):
        Z = Phi @ Z + g * w[k]
        out[k] = Z[H], Z[ALPHA]
    out = out[2000:]  # past the start-up transient
    return out + rng.standard_normal(out.shape) * np.array([2e-5, 2e-5])


def _free_response(model, Z0: np.ndarray, n: int) -> np.ndarray:
    """[h, alpha] (n, 2) of the linear free decay from Z0, by solve_ivp at tight tolerance."""
    B = model.state_matrix(U)
    t = np.arange(n) / RATE
    sol = solve_ivp(lambda _t, z: B @ z, (0, t[-1]), Z0, method="DOP853", t_eval=t, rtol=1e-10, atol=1e-14)
    return sol.y[[H, ALPHA]].T


def _record(model, hits: list[tuple[float, np.ndarray]], duration: float, seed: int) -> np.ndarray:
    """Background plus the free response of each (time s, initial state) hit."""
    n = int(duration * RATE)
    y = _background(model, n, np.random.default_rng(seed))
    for t_hit, Z0 in hits:
        k = int(t_hit * RATE)
        y[k:] += _free_response(model, Z0, n - k)
    return y


def _release(model, h0: float) -> np.ndarray:
    Z = model.zero_state()
    Z[H] = h0
    return Z


def _hammer(model, v0: float) -> np.ndarray:
    Z = model.zero_state()
    Z[H_DOT] = v0
    return Z


def _reference(model) -> np.ndarray:
    lam = _poles(model)
    return lam[np.argsort(lam.imag)]  # analyse's order: lower frequency first


def _ssi_input(y: np.ndarray, s: DwellIdSettings) -> np.ndarray:
    """SSI's input: 100 Hz bin averages of the 200 Hz record from settle_s."""
    return y[: y.shape[0] // 2 * 2].reshape(-1, 2, 2).mean(axis=1)[int(s.settle_s * s.rate_hz):]


def _identify(model, y: np.ndarray):
    """identify_dwell as analyse and the live estimator call it: SSI at 100 Hz from 0.5 s,
    free decays at 200 Hz from the start."""
    s = SETTINGS
    return identify_dwell(_ssi_input(y, s), y, s, _reference(model))


def _ssi(model, y: np.ndarray):
    s = SETTINGS
    return identify_ssi(_ssi_input(y, s), s, _reference(model))[0]


def _flutter_mode(modes, lam):
    j = int(np.argmin(np.abs(modes.eigenvalues - lam)))
    methods = modes.method.split(",")  # per mode, or one name for a single fit
    return modes.decay_rates[j], modes.decay_rate_std[j], methods[min(j, len(methods) - 1)]


@pytest.mark.parametrize("seed", [3, 4])
def test_pluck_five_seconds_into_a_dwell_gives_the_models_decay_rate(model, seed):
    """A 3 mm release 5 s into a 40 s record (the old rule looked only at the first 2 s
    and fell back to SSI alone): the decay is found and fitted, and the flutter mode's
    decay rate lies within 2 of its stds of the model's eigenvalue, with a std below 10 %
    of the rate (SSI alone over 40 s: about 30 %, docs/estimation.md)."""
    lam = _poles(model)[0]
    y = _record(model, [(5.0, _release(model, 3e-3))], 40.0, seed)
    modes, note = _identify(model, y)
    beta, std, method = _flutter_mode(modes, lam)
    assert "free-decay" in method, note
    assert std < 0.1 * -lam.real
    assert abs(beta + lam.real) < 2 * std, (beta, -lam.real, std)


@pytest.mark.parametrize("seed", [5, 6])
def test_two_hits_in_one_record_are_both_found_and_combined(model, seed):
    """A 5 mm release at 5 s and a 0.08 m/s hammer hit at 27 s in a 50 s record (larger than
    the single pluck's, so that the linearity test has power: with 3 mm and 0.05 m/s its
    limit sits at the decay rate on seed 5): two events starting at
    the hits (within a period of the 2.57 Hz mode), the first ending before the second;
    the two fits combined by inverse variance give the flutter mode's decay rate within
    2 of their std of the model's, with a smaller std than either hit alone; and the
    dwell's modes use them (a smaller std than SSI alone).

    On seeds 5-16 the combined events' z = (identified - model) / std had an rms of 1.3;
    SSI of the same record, with which identify_dwell combines them, is not independent
    of them (same background), so the final estimate is not tested against its std."""
    lam = _poles(model)[0]
    y = _record(model, [(5.0, _release(model, 5e-3)), (27.0, _hammer(model, 0.08))], 50.0, seed=seed)
    s = SETTINGS
    period = int(RATE * 2 * np.pi / lam.imag)
    events = detect_decay_events(y, RATE, period, s, n_cap=int(19 * RATE))
    assert len(events) == 2
    assert [abs(e.start / RATE - t) < period / RATE for e, t in zip(events, (5.0, 27.0))] == [True, True]
    assert events[0].end <= events[1].start
    modes, note = _identify(model, y)
    assert "2 free decays" in note and "free-decay" in modes.method.split(",")[0], note
    ssi = _ssi(model, y)
    events, fits, _ = fit_decay_events(y, s, ssi, _reference(model))
    both, birge = combine_events(fits, ssi)
    beta, std, _ = _flutter_mode(both, lam)
    assert abs(beta + lam.real) < 2 * std, (beta, -lam.real, std)
    assert std < min(_flutter_mode(f, lam)[1] for f in fits)
    assert _flutter_mode(modes, lam)[1] < _flutter_mode(ssi, lam)[1]


def _assert_decay_rate_within_2_std(model, y, lam, s, max_rel_std):
    """The first free decay's flutter-mode decay rate: a finite std below max_rel_std of the
    model's, and within 2 of its stds of the model's eigenvalue lam."""
    ssi = identify_ssi(_ssi_input(y, s), s, _reference(model))[0]
    _events, fits, why = fit_decay_events(y, s, ssi, _reference(model))
    assert fits and fits[0] is not None, why
    beta, std, _ = _flutter_mode(fits[0], lam)
    assert np.isfinite(std) and std < max_rel_std * -lam.real
    assert abs(beta + lam.real) < 2 * std, (beta, -lam.real, std)


def test_stationary_response_with_spikes_and_stuck_bursts_has_no_event(model):
    """No hit: the stationary response with 4 bursts of 6 stuck full-scale samples on
    pitch and 4 single plunge spikes of 20x its std (as session.quality would leave them
    unmasked online) gives no event."""
    y = _record(model, [], 60.0, seed=6)
    rng = np.random.default_rng(0)
    for k in rng.integers(1000, y.shape[0] - 10, 4):
        y[k:k + 6, 1] = np.pi
    for k in rng.integers(1000, y.shape[0] - 10, 4):
        y[k, 0] += 20 * y[:, 0].std()
    period = int(RATE / 2.57)
    assert detect_decay_events(y, RATE, period, SETTINGS, n_cap=int(19 * RATE)) == []
    # nor with the ring test: a jump of the stationary response leaves most of it after a ring fit
    lam = _poles(model)[0]
    assert detect_decay_events(y, RATE, period, SETTINGS, n_cap=int(19 * RATE), ring_pole=lam) == []


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_a_pluck_over_the_previous_ring_is_found_as_in_a_sweep_window(model, seed, monkeypatch):
    """A sweep window plucked every 20 s (test_estimation_sweep.py): at 0.95 U_f (pole
    -0.066 + 17.23i 1/s) the 20 s from 20 s of a record with 3 mm releases at 0.7 and 20.7 s.
    The window opens on the first ring's tail and the second rings through it, so its last
    third (the first-pass background) is mostly that ring: the old detector found no event
    on seeds 0-7. Against the residual of its fitted ring (dwell_id._ring_score) the pluck
    is one event, at its release, and identify_dwell fits it. (Its fit's stds there come
    from re-fits against that ringing last third: 0.055 1/s or none, for errors of
    0.003-0.010 1/s; the sweep windows' stds are calibrated apart: test_estimation_sweep.py.)"""
    speed = 0.95 * flutter_speed(model).flutter_speed_mps
    monkeypatch.setattr(sys.modules[__name__], "U", speed)
    lam = _poles(model)[0]
    y = _record(model, [(0.7, _release(model, 3e-3)), (20.7, _release(model, 3e-3))], 40.0, seed)[int(20 * RATE):]
    period = int(RATE * 2 * np.pi / lam.imag)
    events = detect_decay_events(y, RATE, period, DwellIdSettings(), int(19 * RATE), ring_pole=lam)
    assert len(events) == 1 and abs(events[0].start / RATE - 0.7) < period / RATE
    s = DwellIdSettings(decay_ring_test=True)  # as dwell_analysis sets it for sweep windows
    assert "free decay fitted over 0.7" in identify_dwell(_ssi_input(y, s), y, s, _reference(model))[1]
    assert "free decay" not in _identify(model, y)[1]  # constant dwells: the ring test is off


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_near_flutter_free_decay_std_covers_the_linear_decay_rate(model, seed, monkeypatch):
    """A 3 mm release 2 s into a 40 s record at 0.9 U_f (physics.flutter), in its own
    gust-driven background, fitted with analyse's settings (no linearity test) but the
    linear value (decay_zero_amplitude False, not the default: docs/estimation.md): the
    flutter mode's decay rate lies within 2 of its stds of the model's eigenvalue.

    The decay shows ~3.5 e-foldings in its 30 s cap. The old code reported the decay rate
    extrapolated to zero amplitude through the two halves with the linear fit's std:
    z = -2.5, -2.9, -0.5 on seeds 1-3 (the linear fit: -0.6, -1.7, +0.1). Seeds 0 and 4-7
    give no finite std (identify_free_decay_checked: a half's two-pole fit is singular)
    and are not used."""
    speed = 0.9 * flutter_speed(model).flutter_speed_mps
    monkeypatch.setattr(sys.modules[__name__], "U", speed)
    lam = _poles(model)[0]
    y = _background(model, int(40 * RATE), np.random.default_rng(seed))
    y[int(2 * RATE):] += _free_response(model, _release(model, 3e-3), y.shape[0] - int(2 * RATE))
    _assert_decay_rate_within_2_std(model, y, lam, DwellIdSettings(decay_zero_amplitude=False), 0.3)


def _estimate(lam: np.ndarray, decay_std: np.ndarray, method: str) -> ModalEstimate:
    lam = np.asarray(lam, dtype=complex)
    decay_std = np.asarray(decay_std, dtype=float)
    return ModalEstimate(eigenvalues=lam, frequencies_hz=lam.imag / (2 * np.pi), damping_ratios=-lam.real / np.abs(lam),
                         frequency_std_hz=np.full(lam.size, 0.01), damping_std=decay_std / np.abs(lam),
                         decay_rate_std=decay_std, mode_shapes=np.ones((2, lam.size), complex),
                         stability=np.ones(lam.size), sample_rate_hz=200.0, duration_s=36.0, method=method)


def test_close_modes_one_decay_pole_per_mode():
    """bench_campaign seed 1019 (bristol_model1, 0.77 U_f, 2.4 and 2.7 Hz modes): SSI gave
    -0.463 +/- 0.121 and -3.656 +/- 0.858 1/s, the pluck's fit -0.143 +/- 0.102 and a second
    pole -0.175 +/- 0.041 (not the pitch-like mode: the hidden rig's poles are
    -0.417 + 15.084i and -2.774 + 17.113i, bench_campaign.hidden_rig). Both decay poles are
    nearer the flutter mode; combined twice, it read 0.197 +/- 0.036 1/s (z -6). Paired one
    to one, the flutter mode combines SSI with the first decay pole alone (inverse-variance
    std 0.078 1/s) and lies within 2 stds of the truth; the pitch-like mode stays SSI's."""
    ssi = _estimate([-0.463 + 15.120j, -3.656 + 16.850j], [0.121, 0.858], "ssi-cov")
    decay = _estimate([-0.143 + 14.881j, -0.175 + 16.047j], [0.102, 0.041], "free-decay")
    both = combine_estimates(ssi, paired_poles(decay, ssi))
    std = both.decay_rate_std
    assert std[0] == pytest.approx(1 / np.hypot(1 / 0.121, 1 / 0.102), rel=1e-9)
    assert abs(both.decay_rates[0] - 0.417) < 2 * std[0]
    assert both.eigenvalues[1] == ssi.eigenvalues[1] and std[1] == 0.858


def _plucked(model, frac: float, h0: float, seed: int, monkeypatch):
    """A release of h0 (m) 2 s into a 40 s record at frac U_f in its own gust background,
    and the flutter mode's model pole there (1/s)."""
    speed = frac * flutter_speed(model).flutter_speed_mps
    monkeypatch.setattr(sys.modules[__name__], "U", speed)
    y = _background(model, int(40 * RATE), np.random.default_rng(seed))
    y[int(2 * RATE):] += _free_response(model, _release(model, h0), y.shape[0] - int(2 * RATE))
    return y, _poles(model)[0]


@pytest.mark.parametrize("seed", [1, 7])
def test_ssi_std_of_a_pluck_dominated_record_covers_the_models_decay_rate(model, seed, monkeypatch):
    """A 5 mm release at 0.75 U_f: the record is mostly the decay, every jackknife segment
    holds the same decay and background, and the jackknife std of the flutter mode's decay
    rate was 1.1 and 2.7 % of it (0.0022 and 0.0054 1/s for 0.200 1/s) with z = -2.2 and
    +3.1 on seeds 1 and 7; the dwell's combined estimate z = -2.3 and +3.3. With the floor
    (DwellIdSettings.ssi_min_rel_std, calibrated on the campaign and independent tuning
    seeds: docs/estimation.md) SSI and the combined estimate lie within 2 of their stds of
    the model's eigenvalue (on seeds 0-7: |z| <= 1.0 and <= 1.3)."""
    y, lam = _plucked(model, 0.75, 5e-3, seed, monkeypatch)
    s = DwellIdSettings()
    ssi = identify_ssi(_ssi_input(y, s), s, _reference(model))[0]
    beta, std, _ = _flutter_mode(ssi, lam)
    assert abs(beta + lam.real) < 2 * std, (beta, -lam.real, std)
    modes, note = identify_dwell(_ssi_input(y, s), y, s, _reference(model))
    beta, std, method = _flutter_mode(modes, lam)
    assert "free-decay" in method, note
    assert abs(beta + lam.real) < 2 * std, (beta, -lam.real, std)


@pytest.mark.parametrize("seed", [0, 4, 5, 6, 7])
def test_decay_whose_heavy_mode_dies_early_keeps_a_finite_std(model, seed, monkeypatch):
    """A 3 mm release at 0.9 U_f: the heavily damped mode (zeta 0.38) has died out before
    the decay's late half, whose two-pole fit is then singular; on these seeds the old
    identify_free_decay_checked gave the whole decay an infinite std (not used: 57 of 103
    flutter-mode fits on campaign tuning seeds 0-39). With the late half fitted from the
    least-damped pole alone (DwellIdSettings.decay_half_fallback) and its stds times the
    factor calibrated on the tuning seeds (decay_fallback_std_factor, docs/estimation.md)
    the std is finite and the decay rate lies within 2 of its stds of the model's
    eigenvalue (without the factor z = +1.6, +0.9, -0.2, +0.1, -2.6 on these seeds)."""
    y, lam = _plucked(model, 0.9, 3e-3, seed, monkeypatch)
    _assert_decay_rate_within_2_std(model, y, lam, DwellIdSettings(), 0.5)


def test_correlated_estimates_are_combined_with_their_correlation():
    """Two estimates of one decay rate with errors of stds 0.01 and 0.02 1/s and correlation
    0.4 (the correlation of SSI's and the free decay's z-scores of the same dwells on
    campaign tuning seeds 0-39: docs/estimation.md), 20000 Monte Carlo pairs: the std that
    combine_estimates reports is the scatter of its combined values (within 3 %). Combined
    as independent (the old code) it reported 0.0089 1/s where its combination scatters by
    0.0103 (the correlated optimum: 0.0099), and a correlation above the std ratio
    (0.6 > 0.5) keeps the better estimate alone."""
    rng = np.random.default_rng(0)
    true = -0.2 + 16.0j
    sa, sb = 0.01, 0.02
    for rho in (0.4, 0.6):
        e = rng.multivariate_normal([0, 0], [[sa**2, rho * sa * sb], [rho * sa * sb, sb**2]], 20000)
        got, std = [], None
        for ea, eb in e[:2000]:
            a = _estimate([true + ea], [sa], "ssi-cov")
            b = _estimate([true + eb], [sb], "free-decay")
            c = combine_estimates(a, b, max_sigma=np.inf, correlation=rho)
            got.append(c.decay_rates[0] + true.real)
            std = c.decay_rate_std[0]
        w = (sb**2 - rho * sa * sb) / (sa**2 + sb**2 - 2 * rho * sa * sb)
        scatter = np.std(w * e[:, 0] + (1 - w) * e[:, 1]) if w < 1 else np.std(e[:, 0])
        assert np.std(got) == pytest.approx(scatter, rel=0.05)
        assert std == pytest.approx(scatter, rel=0.03)
        if rho > sa / sb:
            assert std == sa and np.allclose(got, -e[:2000, 0])
