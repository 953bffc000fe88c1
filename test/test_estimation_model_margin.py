"""The model-based margin's weighting (estimation/model_margin.py, docs/estimation.md
"Model-based margin"): the decay-rate stds the identification gives are relative to the
decay rate it read, so weighting by them leaned the update to the readings that were too
lightly damped, i.e. to a low U_f. ``reweight_passes`` evaluates them at the fitted
model's poles (off in the fusion for now: FusionSettings.model_reweight_passes).

Truth: the linear flutter speed of the rig (physics.flutter, the eigenvalue crossing of B(U)).
"""
from __future__ import annotations

import numpy as np
import pytest

from aeroelastic_twin.errors import ParameterError
from aeroelastic_twin.estimation.model_margin import model_margin
from aeroelastic_twin.physics.flutter import flutter_speed, oscillatory_eigenvalues
from aeroelastic_twin.physics.model import AeroelasticModel
from aeroelastic_twin.physics.parameters import load_parameters


def test_relative_decay_rate_errors_do_not_bias_the_updated_flutter_speed():
    """Readings with 25 % lognormal decay-rate errors and stds of 25 % of the value read (the
    form of the identification's stds): over 24 draws the updated U_f is unbiased to 1 %
    (the old weighting: -2.0 %; the prior alone: -3.8 %)."""
    prior = load_parameters("bristol_model1.yaml")
    truth = prior.replace(c_a=prior.c_a * 1.15, c_h=prior.c_h * 1.15, effects={})
    U_f = flutter_speed(AeroelasticModel(truth)).flutter_speed_mps
    speeds = np.linspace(0.5, 0.9, 5) * U_f
    poles = [oscillatory_eigenvalues(np.linalg.eigvals(AeroelasticModel(truth).state_matrix(U)))[0]
             for U in speeds]
    rng = np.random.default_rng(2)
    errors = []
    for _ in range(24):
        obs = []
        for U, lam in zip(speeds, poles):
            re = lam.real * np.exp(0.25 * rng.standard_normal(2))
            obs.append((U, re + 1j * lam.imag, 0.25 * np.abs(re), 0.002 * np.abs(lam.imag)))
        m = model_margin(prior, obs, decay_floor_per_s=0.01, decay_floor_rel=0.1)
        errors.append(m.flutter_speed_mps / U_f - 1)
    assert abs(np.mean(errors)) < 0.01


@pytest.mark.parametrize("kw, field", [({"max_std_rescale": 0.5}, "max_std_rescale"),
                                       ({"reweight_passes": -1}, "reweight_passes")])
def test_bad_reweighting_settings_are_a_one_line_error_naming_the_field(kw, field):
    obs = [(8.0, np.array([-0.1 + 15.7j]), np.array([0.01]), np.array([0.01]))]
    with pytest.raises(ParameterError, match=field) as err:
        model_margin(load_parameters("abdelkefi2013.yaml"), obs, **kw)
    assert "\n" not in str(err.value)


def test_a_negative_absolute_std_is_a_one_line_error_with_its_value_and_unit():
    obs = [(8.0, np.array([-0.1 + 15.7j]), np.array([0.01]), np.array([0.01]), [8.0], [0.0], [-0.02])]
    with pytest.raises(ParameterError, match=r"absolute decay-rate stds \[-0.02\] 1/s") as err:
        model_margin(load_parameters("abdelkefi2013.yaml"), obs)
    assert "\n" not in str(err.value)


def _bristol_poles(M, U: float) -> np.ndarray:
    return oscillatory_eigenvalues(np.linalg.eigvals(M.state_matrix(U)))[0]


def test_each_pole_is_evaluated_at_the_speed_it_was_read_at():
    """Readings that are the rig's exact poles 4 % below their rows' speeds (a decay read early
    in a rising sweep window): with their own speeds the update returns the rig's own flutter
    speed (physics.flutter, the prior is the rig) to 0.1 %; carried at the rows' speeds (the
    old rows) it read +2.6 %. Old code: a row had no pole speeds (the 6-tuple did not unpack)."""
    prior = load_parameters("bristol_model1.yaml")
    M = AeroelasticModel(prior)
    U_f = flutter_speed(M).flutter_speed_mps
    own, carried = [], []
    for U in np.linspace(0.55, 0.9, 5) * U_f:
        lam = _bristol_poles(M, 0.96 * U)
        sr, si = 0.1 * np.abs(lam.real), 0.002 * np.abs(lam.imag)
        own.append((U, lam, sr, si, np.full(2, 0.96 * U), np.zeros(2)))
        carried.append((U, lam, sr, si))
    assert model_margin(prior, own, decay_floor_rel=0.1).flutter_speed_mps / U_f - 1 == pytest.approx(0, abs=1e-3)
    assert model_margin(prior, carried, decay_floor_rel=0.1).flutter_speed_mps / U_f - 1 > 0.015


def test_the_speed_spread_of_a_reading_enters_its_std():
    """Poles read at speeds scattered by 0.4 m/s (std) about the speed they are carried at,
    with identification stds of 1 % (floors off): with the spread stated, |d lambda / dU| x
    0.4 m/s joins each std and chi^2/dof is near its expectation for honest stds, 1 (32 dof;
    measured 0.31-0.97, mean 0.64: slightly conservative); without it, 8-69 (6 draws,
    bristol_model1, prior = rig)."""
    prior = load_parameters("bristol_model1.yaml")
    M = AeroelasticModel(prior)
    U_f = flutter_speed(M).flutter_speed_mps
    rng = np.random.default_rng(5)
    chi2 = {True: [], False: []}
    for _ in range(6):
        obs = []
        for U in np.linspace(0.5, 0.9, 9) * U_f:
            e = 0.4 * rng.standard_normal(2)
            lam = np.array([_bristol_poles(M, U + e[k])[k] for k in range(2)])
            obs.append((U, lam, 0.01 * np.abs(lam.real), 0.0005 * np.abs(lam.imag), np.full(2, U), np.full(2, 0.4)))
        for stated in (True, False):
            m = model_margin(prior, obs if stated else [o[:5] for o in obs], decay_floor_per_s=1e-4,
                             decay_floor_rel=0.0, imag_floor_rel=0.0, reweight_passes=0)
            chi2[stated].append(m.chi2_per_dof)
    assert 0.5 < np.mean(chi2[True]) < 1.5
    assert min(chi2[False]) > 5


def test_an_absolute_decay_rate_std_is_not_rescaled_by_the_reweighting():
    """Readings of abdelkefi2013's poles (springs off, prior c_a 20 % high) with absolute
    errors drawn with stds 0.03 and 0.5 1/s (the flutter mode's are about absolute on sweep
    windows, docs/estimation.md "Slow sweeps"), floors off, those stds stated as their
    absolute part (the 7th entry): after 2 reweighting passes chi^2/dof is near its
    expectation for honest stds, 1 (1.03, as with no pass). Stated without it (the old
    observations) the passes rescale them by |Re lambda_m| / |Re lambda|: 6.4."""
    truth = load_parameters("abdelkefi2013.yaml").replace(effects={})
    prior = truth.replace(c_a=truth.c_a * 1.2)
    M = AeroelasticModel(truth)
    rng = np.random.default_rng(3)
    obs = []
    for U in np.linspace(0.55, 0.9, 8) * flutter_speed(M).flutter_speed_mps:
        lam = oscillatory_eigenvalues(np.linalg.eigvals(M.state_matrix(U)))[0]
        sd = np.array([0.03, 0.5])
        obs.append((U, lam + sd * rng.standard_normal(2), sd, 0.002 * np.abs(lam.imag), np.full(2, U), np.zeros(2), sd))
    kw = {"decay_floor_per_s": 0.0, "decay_floor_rel": 0.0, "reweight_passes": 2}
    assert 0.5 < model_margin(prior, obs, **kw).chi2_per_dof < 1.5
    assert model_margin(prior, [o[:6] for o in obs], **kw).chi2_per_dof > 3
