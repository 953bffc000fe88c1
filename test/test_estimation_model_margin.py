"""The model-based margin's weighting (estimation/model_margin.py, docs/estimation.md
"Model-based margin"): the decay-rate stds the identification gives are relative to the
decay rate it read, so weighting by them leaned the update to the readings that were too
lightly damped, i.e. to a low U_f. The stds are now evaluated at the fitted model's poles.

Truth: the linear flutter speed of the hidden rig (physics.flutter, the eigenvalue crossing
of B(U)); sessions of bench/bench_campaign.py from its TUNING seeds (0-39).
"""
from __future__ import annotations

import importlib.util
import math
from pathlib import Path

import numpy as np
import pytest

from aeroelastic_twin.errors import ParameterError
from aeroelastic_twin.estimation.model_margin import model_margin
from aeroelastic_twin.physics.flutter import flutter_speed, oscillatory_eigenvalues
from aeroelastic_twin.physics.model import AeroelasticModel
from aeroelastic_twin.physics.parameters import load_parameters

_spec = importlib.util.spec_from_file_location(
    "bench_campaign", Path(__file__).resolve().parents[1] / "bench" / "bench_campaign.py")
bench_campaign = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(bench_campaign)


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


# campaign TUNING seeds, bristol_model1: the fused prediction was -3.5 % (5) and -4.2 % (13)
@pytest.mark.parametrize("seed", [5, 13])
def test_campaign_tuning_session_on_the_subcritical_rig_is_not_biased_low(seed):
    row = bench_campaign.run_session(bench_campaign.draw_spec(seed))
    assert row["rig"] == "bristol_model1"
    assert math.isfinite(row["predicted_mps"])
    assert abs(row["error"]) < 0.02
    assert row["covered"]
    assert not row["violation"]


@pytest.mark.parametrize("kw, field", [({"max_std_rescale": 0.5}, "max_std_rescale"),
                                       ({"reweight_passes": -1}, "reweight_passes")])
def test_bad_reweighting_settings_are_a_one_line_error_naming_the_field(kw, field):
    obs = [(8.0, np.array([-0.1 + 15.7j]), np.array([0.01]), np.array([0.01]))]
    with pytest.raises(ParameterError, match=field) as err:
        model_margin(load_parameters("abdelkefi2013.yaml"), obs, **kw)
    assert "\n" not in str(err.value)
