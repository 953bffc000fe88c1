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


LINEAR_TRUTHS = {"k_a0": "k_a0", "k_h": "k_h", "x_a": "x_a", "c_a": "c_a", "c_h": "c_h", "lift": None}


@pytest.mark.parametrize("rig", ["abdelkefi2013.yaml", "bristol_model1.yaml"])
@pytest.mark.parametrize("truth", sorted(LINEAR_TRUTHS))
def test_hidden_linear_truths_move_the_flutter_speed_as_the_project_model_says(rig, truth):
    """The bench's linear truths are written in its own equations (HiddenRig); their linear
    flutter speed must be physics.flutter's with the same parameter changed, within 0.1 %
    (the bench_independent self-check's tolerance for the unchanged rigs)."""
    from aeroelastic_twin.physics.flutter import flutter_speed
    from aeroelastic_twin.physics.model import AeroelasticModel
    from aeroelastic_twin.physics.parameters import load_parameters

    prior = load_parameters(rig)
    (key, factor), = bench.TRUTHS[truth][0].items()
    if LINEAR_TRUTHS[truth] is None:  # the circulatory lift slope: Jones's c0, c1, c3 scale
        c0, c1, c2, c3, c4 = prior.indicial
        changed = prior.replace(indicial=(c0 * factor, c1 * factor, c2, c3 * factor, c4), indicial_name="fitted")
    else:
        field = LINEAR_TRUTHS[truth]
        changed = prior.replace(**{field: getattr(prior, field) * factor})
    theirs = flutter_speed(AeroelasticModel(changed)).flutter_speed_mps
    bench.HiddenRig.change = {key: factor}
    try:
        mine = bench.HiddenRig(bench.bi.rig_dict(prior), prior.aero).flutter_speed()[0]
    finally:
        bench.HiddenRig.change = {}
    assert mine == pytest.approx(theirs, rel=1e-3)
    assert abs(theirs / flutter_speed(AeroelasticModel(prior)).flutter_speed_mps - 1) > 1e-3  # it changed


@pytest.mark.parametrize("rig", ["abdelkefi2013.yaml", "bristol_model1.yaml"])
def test_hidden_plunge_cubic_spring_is_the_vocabulary_effect(rig):
    """The bench's plunge cubic spring (HiddenRig, k_h3 h^3 restoring) gives the accelerations
    of physics.model with the vocabulary's plunge_cubic_stiffness at a displaced state at rest
    (U = 0: no aerodynamic lag state to map between the two state vectors)."""
    import numpy as np

    from aeroelastic_twin.physics.model import ALPHA_DOT, H_DOT, AeroelasticModel
    from aeroelastic_twin.physics.parameters import load_parameters

    prior = load_parameters(rig)
    k_h3 = bench.PLUNGE_CUBIC_FRACTION * prior.k_h / bench.PLUNGE_SCALE_M[rig] ** 2
    h, alpha = 2 * bench.PLUNGE_SCALE_M[rig], 0.02
    bench.HiddenRig.change = {"k_h3": k_h3}
    try:
        rig_ = bench.HiddenRig(bench.bi.rig_dict(prior), prior.aero)
    finally:
        bench.HiddenRig.change = {}
    Z = np.zeros(2 * rig_.n)
    Z[0], Z[1] = h, alpha
    mine = rig_.rhs(Z, 0.0, 0.0)[rig_.n:rig_.n + 2]
    model = AeroelasticModel(prior.with_effect("plunge_cubic_stiffness", k_h3=k_h3))
    theirs = model.rhs(model.initial_state(h=h, alpha=alpha), 0.0)[[H_DOT, ALPHA_DOT]]
    assert mine == pytest.approx(theirs, rel=1e-9)
    linear = AeroelasticModel(prior)
    assert not np.allclose(theirs, linear.rhs(linear.initial_state(h=h, alpha=alpha), 0.0)[[H_DOT, ALPHA_DOT]],
                           rtol=1e-3)


def test_plunge_stiffness_error_below_flutter_is_named_not_a_damping_error():
    """bristol_model1 with k_h x 0.95 hidden (3529.4 -> 3352.9 N/m: U_f +5.7 %), plucked decays
    at 0.55-0.92 U_f (tuning seed 2 of the bench, 20 s dwells; report seeds 100-101 were named
    right before too). Near mode coalescence the features curve in k_h: the score test's secant
    from +5 % predicted half the change (-94 N/m), the candidate was never fitted and
    `pitch_damping_error` (+93 % of c_a, held-out gap 0.62) was named. The probe on the other
    side and the parabola through the three replays find it (held-out gap 2.68 -> 0.14)."""
    sim, prior, change = bench.simulate_case(2, "bristol_model1.yaml", "below", "k_h")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the plunge-offset notice
        d = diagnose(prior, experiment_from_session(sim["session"]), DiagnoseSettings(n_jobs=1))
    assert d.missing_effect == "plunge_stiffness_error", d.reason
    assert d.parameters["plunge_stiffness_error"]["dk_h"] == pytest.approx(-0.05 * prior.k_h, rel=0.05)


def test_static_imbalance_error_in_an_lco_is_named_when_it_ranks_fifth_in_the_score_test():
    """bristol_model1 with x_a x 1.15 hidden (x_a 0.24 -> 0.276 semi-chords: U_f -4.8 %), the
    LCO dwells at 1.03-1.09 U_f (tuning seed 0 of the bench, 20 s dwells). The score test's
    predictions put static_imbalance_error 5th (k_a0's and k_h's parabolas predict more of the
    drop than a fit of them gives); with the 3 best fitted a pair of stiffness errors or
    free-play + k_h was named (docs/discrepancy.md, tuning seeds 0-2). Fitting the best 5 and
    pairing the best 3 fits names it, and its fitted dx_a is the hidden change within 5 %."""
    sim, prior, change = bench.simulate_case(0, "bristol_model1.yaml", "lco", "x_a")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the plunge-offset notice
        d = diagnose(prior, experiment_from_session(sim["session"]), DiagnoseSettings(n_jobs=1))
    assert d.missing_effect == "static_imbalance_error", d.reason
    assert d.parameters["static_imbalance_error"]["dx_a"] == pytest.approx(0.15 * prior.x_a, rel=0.05)
