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
