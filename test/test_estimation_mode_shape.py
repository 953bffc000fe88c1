"""The flutter mode's shape alpha / h as a reading for the model update
(estimation/mode_shape.py, model_margin ``shapes``; docs/estimation.md "The flutter mode's
shape"). On abdelkefi2013 the flutter mode's poles pin k_h and one combination of c_a and
k_a0; its shape pins the rest.

Truths: the linear model's eigenvector (physics.model state matrix), a numerical
integration of the one-degree-of-freedom pitch oscillator (scipy DOP853), and the hidden
rig's linear flutter speed (physics.flutter) of a campaign tuning session.
"""
from __future__ import annotations

import importlib.util
import math
from pathlib import Path

import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.linalg import expm

from aeroelastic_twin.errors import ParameterError
from aeroelastic_twin.estimation.mode_shape import ShapeReading, decay_shape, model_shape, pitch_stiffness_shift
from aeroelastic_twin.estimation.model_margin import model_margin
from aeroelastic_twin.physics.flutter import flutter_speed, oscillatory_eigenvalues
from aeroelastic_twin.physics.model import ALPHA, AeroelasticModel, H
from aeroelastic_twin.physics.parameters import load_parameters


def _poles(M, U):
    lam = oscillatory_eigenvalues(np.linalg.eigvals(M.state_matrix(U)))[0]
    return lam[np.argsort(np.abs(lam.imag))]

def _hidden_rig_readings(pitch_delay_s: float):
    """abdelkefi2013 without springs as prior; the hidden rig (c_a x 1.35, k_a0 x 0.97,
    k_h x 0.98), its U_f, its exact flutter-mode poles at 0.5-0.85 U_f with typical stds,
    and that mode's exact alpha / h with the pitch samples ``pitch_delay_s`` late."""
    prior = load_parameters("abdelkefi2013.yaml").replace(effects={})
    truth = prior.replace(c_a=prior.c_a * 1.35, k_a0=prior.k_a0 * 0.97, k_h=prior.k_h * 0.98)
    Mt = AeroelasticModel(truth)
    U_f = flutter_speed(Mt).flutter_speed_mps
    obs, shapes = [], []
    for U in np.linspace(0.5, 0.85, 5) * U_f:
        lam = _poles(Mt, U)[:1]
        obs.append((U, lam, 0.3 * np.abs(lam.real), 0.002 * np.abs(lam.imag)))
        r = model_shape(Mt, U, lam[0])[0] * np.exp(-1j * lam[0].imag * pitch_delay_s)
        shapes.append((U, complex(lam[0]), ShapeReading(r, 0.005, 0.005, 0.0)))
    return prior, U_f, obs, shapes



def _pluck(M, U, h0=0.003, rate=200.0, seconds=20.0):
    """Exact free response [h, alpha] of the linear model released from h = h0 at rest."""
    A = M.state_matrix(U)
    z = np.zeros(A.shape[0])
    z[H] = h0
    P = expm(A / rate)
    out = np.empty((int(seconds * rate), 2))
    for k in range(out.shape[0]):
        out[k] = z[[H, ALPHA]]
        z = P @ z
    return out


def test_a_decay_reads_the_models_eigenvector_with_honest_stds():
    """A release of the linear abdelkefi2013 model at 7 m/s (aerodynamic lag states
    included): without noise the reading is the eigenvector's alpha / h to 1e-5; with white
    sensor noise (20 um, 0.1 mrad) its stds, from re-fits with windows of a noise record,
    give z-scores of rms 0.7-1.3 over 40 draws (measured 0.96 and 0.97)."""
    M = AeroelasticModel(load_parameters("abdelkefi2013.yaml").replace(effects={}))
    U, rate = 7.0, 200.0
    y = _pluck(M, U)
    lam = _poles(M, U)
    r_true, _ = model_shape(M, U, lam[0])
    rng = np.random.default_rng(1)
    sd = np.array([2e-5, 1e-4])
    exact = decay_shape(y, rate, lam, 0, rng.normal(size=(4000, 2)) * sd)
    assert abs(exact.ratio / r_true - 1) < 1e-5
    zl, zp = [], []
    for s in range(40):
        g = decay_shape(y + rng.normal(size=y.shape) * sd, rate, lam, 0, rng.normal(size=(4000, 2)) * sd)
        zl.append(math.log(abs(g.ratio / r_true)) / g.log_std)
        zp.append(float(np.angle(g.ratio / r_true)) / g.phase_std)
    for z in (zl, zp):
        assert 0.7 < math.sqrt(np.mean(np.square(z))) < 1.3


@pytest.mark.parametrize("rig, amplitude", [("abdelkefi2013.yaml", 0.02), ("bristol_model1.yaml", 0.01)])
def test_the_springs_stiffness_shift_matches_a_numerical_oscillation(rig, amplitude):
    """I alpha'' + k_a0 alpha + k_a1 alpha^2 + k_a2 alpha^3 = 0 released from rest at the
    given amplitude, integrated numerically: its period gives the equivalent stiffness
    I (2 pi / T)^2, whose shift from k_a0 pitch_stiffness_shift gives to 5 % of the shift
    (measured: abdelkefi2013 +3.0 % of k_a0 at 20.6 mrad, formula 1.4 % low; bristol_model1
    -1.0 % at 10.5 mrad, 1.7 % high; the describing function of the cubic alone,
    3/4 k_a2 A^2, is 19 % high / of the wrong sign)."""
    p = load_parameters(rig)
    k1 = p.effects["pitch_quadratic_stiffness"]["k_a1"]
    k2 = p.effects["pitch_cubic_stiffness"]["k_a2"]

    def rhs(_t, x):
        return [x[1], -(p.k_a0 * x[0] + k1 * x[0] ** 2 + k2 * x[0] ** 3) / p.I_a]

    T0 = 2 * math.pi * math.sqrt(p.I_a / p.k_a0)
    sol = solve_ivp(rhs, (0, 40 * T0), [amplitude, 0.0], method="DOP853", rtol=1e-11, atol=1e-14,
                    dense_output=True)
    t = np.linspace(0, 40 * T0, 400001)
    a = sol.sol(t)[1]
    up = t[1:][(a[:-1] < 0) & (a[1:] >= 0)]  # upward zero crossings of the rate
    T = (up[-1] - up[0]) / (up.size - 1)
    measured = p.I_a * (2 * math.pi / T) ** 2 - p.k_a0
    # the oscillation's amplitude about its mean, as the formula's A (the quadratic spring shifts the mean)
    x = sol.sol(t)[0]
    A = 0.5 * (x.max() - x.min())
    assert pitch_stiffness_shift(p, A ** 2) == pytest.approx(measured, rel=0.05)


def test_the_flutter_mode_shape_pins_what_its_poles_do_not():
    """A hidden abdelkefi2013 rig with c_a x 1.35, k_a0 x 0.97, k_h x 0.98 (linear springs; the
    prior's U_f is +12.7 % off), and its exact flutter-mode poles at 0.5-0.85 U_f with the
    identification's typical stds (30 % of the decay rate, 0.2 % of the frequency): the
    update from the poles alone is 3 % or more off (measured +5.4 %: the poles fix k_h and
    one combination of c_a and k_a0). With the same mode's exact alpha / h at those speeds
    (stds 0.5 %, 5 mrad) it is within 0.5 % (measured +0.03 %) and the band covers the truth.
    Old code: model_margin had no ``shapes``."""
    prior, U_f, obs, shapes = _hidden_rig_readings(0.0)
    alone = model_margin(prior, obs, decay_floor_rel=0.2, reweight_passes=0)
    both = model_margin(prior, obs, decay_floor_rel=0.2, reweight_passes=0, shapes=shapes)
    assert abs(alone.flutter_speed_mps / U_f - 1) > 0.03
    assert abs(both.flutter_speed_mps / U_f - 1) < 0.005
    assert both.low_mps <= U_f <= both.high_mps
    assert both.n_shapes_observed == 5


@pytest.mark.parametrize("kw, field", [({"shape_floors": (-0.1, 0.0)}, "shape_floors"),
                                       ({"shape_correction_rel": math.nan}, "shape_correction_rel"),
                                       ({"shape_timing_std_s": -1.0}, "shape_timing_std_s")])
def test_bad_shape_settings_are_a_one_line_error_naming_the_field(kw, field):
    obs = [(8.0, np.array([-0.1 + 15.7j]), np.array([0.01]), np.array([0.01]))]
    with pytest.raises(ParameterError, match=field) as err:
        model_margin(load_parameters("abdelkefi2013.yaml"), obs, **kw)
    assert "\n" not in str(err.value)


def _bench_campaign():
    spec = importlib.util.spec_from_file_location(
        "bench_campaign", Path(__file__).resolve().parents[1] / "bench" / "bench_campaign.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_campaign_tuning_session_without_a_free_decay_reading_is_pinned_by_the_shape():
    """Campaign tuning seed 6 (abdelkefi2013, hidden c_a x 0.97, k_a0 x 1.04, k_h x 1.02; 1.3 mm
    plucks under 0.085 m/s turbulence: no dwell gave a free-decay shape reading): the fused
    prediction is -11.7 % with the truth outside its band without the shape readings
    (FusionSettings.model_shapes off, the default); with them, the flutter mode's shape read
    by SSI at each dwell brings it within 2 % and inside its band (measured -0.9 %, band
    11.02-11.62 m/s for 11.42)."""
    bc = _bench_campaign()
    off = bc.run_session(bc.draw_spec(6))
    on = bc.run_session(dict(bc.draw_spec(6), model_shapes=True))
    assert abs(off["error"]) > 0.1 and not off["covered"]
    assert abs(on["error"]) < 0.02
    assert on["covered"]


def test_a_timing_error_between_the_channels_is_allowed_for():
    """The exact shapes of the rig of test_the_flutter_mode_shape_pins_what_its_poles_do_not
    with the pitch samples 10 ms late (the phase of alpha / h moved by |Im lambda| x 10 ms,
    0.16 rad): stated as on one clock the update is pulled 3 % or more off with the truth
    outside its band (measured -14.7 %, and chi^2/dof 0.51: the fit does not show it); with
    shape_timing_std_s = 10 ms the band covers it (-2.7 %, 8.58-10.26 m/s for 9.68)."""
    prior, U_f, obs, shapes = _hidden_rig_readings(0.01)
    stated = model_margin(prior, obs, decay_floor_rel=0.2, reweight_passes=0, shapes=shapes)
    allowed = model_margin(prior, obs, decay_floor_rel=0.2, reweight_passes=0, shapes=shapes,
                           shape_timing_std_s=0.01)
    assert abs(stated.flutter_speed_mps / U_f - 1) > 0.03
    assert not stated.low_mps <= U_f <= stated.high_mps
    assert allowed.low_mps <= U_f <= allowed.high_mps
