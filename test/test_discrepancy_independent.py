"""`diagnose` on sessions of the independent simulator (bench/bench_independent.py).

The sessions come from a second implementation of MODEL.md (its own integrator, sample
clocks off by up to 2e-4, coloured plunge noise, a plunge offset, encoder quantisation),
through bench/bench_discrepancy_independent.py: 3 dwells at 1.03, 1.06, 1.09 U_f, each
plucked or hit 1 s into the dwell, from the second dwell on while the rig already flies
its LCO. Seed 100 is a report seed of that bench (thresholds were chosen on seeds 0-1).

Before the fix the exact model (nothing hidden) read `unexplained` on such sessions: a
hit during an LCO raises the envelope less than 3x and was missed, so the replay started
at the dwell's start and never saw it (model amplitudes 30-40 % low, z up to -35); the
plunge offset was taken from the median of LCO records (1.3 mm off on bristol_model1);
and a window the measurement kept at SNR 5 but the replay did not was a z = 122
'missing' frequency.
"""
from __future__ import annotations

import warnings

import discrepancy_data as dd
import pytest

from aeroelastic_twin.discrepancy.diagnose import diagnose
from aeroelastic_twin.discrepancy.evaluation import DiagnoseSettings
from aeroelastic_twin.discrepancy.features import experiment_from_session

bench = dd.independent_bench()

SEED = 100  # a report seed of the bench


def _diagnose(rig: str, truth: str, dwell_s: float):
    sim, prior, change = bench.simulate_case(SEED, rig, "lco", truth, dwell_s=dwell_s)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the plunge-offset notice
        exp = experiment_from_session(sim["session"])
        return diagnose(prior, exp, DiagnoseSettings(n_jobs=1)), exp


@pytest.mark.parametrize("rig", ["abdelkefi2013.yaml", "bristol_model1.yaml"])
def test_exact_model_on_an_independent_lco_session_is_none(rig):
    """Nothing hidden: the model is right, so the answer must be `none` (training gap
    below none_gap = 0.4; the bench's exact cases read 0.1-0.3). Every dwell starts at its
    pluck or hit (at 1 s into the dwell, 22 s apart), not at the dwell's start."""
    d, exp = _diagnose(rig, "exact", 15.0)
    assert d.missing_effect == "none", d.reason
    assert d.gap_train_before < 0.4
    starts = sorted(float(s.label.split()[-2].split("-")[0]) for s in exp.segments)
    assert starts == pytest.approx([1.0, 18.0, 35.0], abs=0.02)


def test_stronger_cubic_spring_is_named_on_an_independent_lco_session():
    """k_a2 x 1.5 hidden on abdelkefi2013 (107 -> 160.5 N m/rad^3): named, within 5 %."""
    d, _ = _diagnose("abdelkefi2013.yaml", "cubic", 15.0)
    assert d.missing_effect == "pitch_cubic_stiffness", d.reason
    assert d.parameters["pitch_cubic_stiffness"]["k_a2"] == pytest.approx(160.5, rel=0.05)
