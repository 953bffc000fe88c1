"""Decision by evidence (issue 13): wrong coefficients, linear errors, two effects, controls.

Data: test/discrepancy_data.py flies a truth model through plucked decays at 0.5-0.88
U_f with turbulence and the rig's sensor models; the workflow gets only the baseline.
Thresholds (DiagnoseSettings.none_gap, min_explained) were picked on seeds 3 and 5;
these tests use seeds 11 and 21. A parameter passes when it is within 5 % of the hidden
value or within 3 of its standard errors.
"""
from __future__ import annotations

import discrepancy_data as dd
import pytest

from aeroelastic_twin.discrepancy.candidates import UNEXPLAINED
from aeroelastic_twin.discrepancy.diagnose import diagnose
from aeroelastic_twin.discrepancy.evaluation import DiagnoseSettings
from aeroelastic_twin.discrepancy.features import load_summary
from aeroelastic_twin.physics.parameters import load_parameters

BASE = dd.linear_baseline()
CUBIC = BASE.with_effect("pitch_cubic_stiffness", k_a2=100.0)
LIFT = 1.25  # circulatory lift slope 25 % above 2 pi: 10 % barely shows below flutter


def _lift(p, f):
    c0, c1, c2, c3, c4 = p.indicial
    return p.replace(indicial=(c0 * f, c1 * f, c2, c3 * f, c4))


#: (id, truth, baseline, expected first-step name, {(name, param): true value})
SINGLE = [
    ("wrong_cubic", CUBIC.with_effect("pitch_cubic_stiffness", k_a2=150.0), CUBIC, "pitch_cubic_stiffness",
     {("pitch_cubic_stiffness", "k_a2"): 150.0}),
    ("pitch_stiffness", BASE.replace(k_a0=BASE.k_a0 * 1.08), BASE, "pitch_stiffness_error",
     {("pitch_stiffness_error", "dk_a0"): 0.08 * BASE.k_a0}),
    ("plunge_stiffness", BASE.replace(k_h=BASE.k_h * 0.9), BASE, "plunge_stiffness_error",
     {("plunge_stiffness_error", "dk_h"): -0.1 * BASE.k_h}),
    ("static_imbalance", BASE.replace(x_a=0.45), BASE, "static_imbalance_error",
     {("static_imbalance_error", "dx_a"): -0.05}),
    ("lift_slope", _lift(BASE, LIFT), BASE, "aerodynamic_lift_slope_error",
     {("aerodynamic_lift_slope_error", "d_rel"): LIFT - 1.0}),
]


def _close(d, name: str, key: str, true: float) -> tuple[bool, str]:
    """Within 5 % or 3 standard errors, searching every accepted step."""
    for st in d.steps:
        if name in st.parameters and key in st.parameters[name]:
            got, se = st.parameters[name][key], st.uncertainty.get(name, {}).get(key, 0.0)
            err = got - true
            return abs(err) <= max(0.05 * abs(true), 3 * se), f"{name}.{key} = {got:.5g} +- {se:.2g} vs {true:.5g}"
    return False, f"{name}.{key} not fitted in steps {[s.effect for s in d.steps]}"


@pytest.mark.parametrize("case", SINGLE, ids=[c[0] for c in SINGLE])
def test_single_error_is_named_with_its_value(case):
    _id, truth, base, name, truths = case
    d = diagnose(base, dd.generate(truth, dd.programme_speeds(), duration_s=4.0, seed=11))
    assert d.missing_effect == name, d.reason
    for (n, k), v in truths.items():
        ok, msg = _close(d, n, k, v)
        print(f"\n{_id}: {msg}")
        assert ok, msg
    assert d.score_set == "held-out" and d.gap_after < 1.0


def test_stiffness_error_with_cubic_found_in_turn():
    truth = BASE.replace(k_a0=BASE.k_a0 * 1.08).with_effect("pitch_cubic_stiffness", k_a2=160.0)
    d = diagnose(BASE, dd.generate(truth, dd.programme_speeds(), duration_s=4.0, seed=11))
    names = {e for st in d.steps for e in st.effects}
    assert {"pitch_stiffness_error", "pitch_cubic_stiffness"} <= names, d.reason
    for (n, k), v in {("pitch_cubic_stiffness", "k_a2"): 160.0,
                      ("pitch_stiffness_error", "dk_a0"): 0.08 * BASE.k_a0}.items():
        ok, msg = _close(d, n, k, v)
        print(f"\nk_a0+cubic: {msg}")
        assert ok, msg
    # the staircase falls and the updated model holds every accepted step
    assert all(s.gap_after < s.gap_before for s in d.steps)
    assert "pitch_cubic_stiffness" in d.updated.effects and d.updated.k_a0 != BASE.k_a0


@pytest.mark.parametrize("seed", [11, 21])
def test_negative_control_gives_none(seed):
    d = diagnose(BASE, dd.generate(BASE, dd.programme_speeds(), duration_s=4.0, seed=seed))
    assert d.missing_effect == "none", d.reason
    assert d.steps == () and d.updated == BASE


def test_wrong_rig_is_unexplained():
    """Abdelkefi rig measured, Bristol model 1 given: no plausible candidate explains it."""
    bristol = load_parameters("bristol_model1.yaml").replace(effects={}, name="bristol_linear")
    d = diagnose(bristol, dd.generate(BASE, dd.programme_speeds(), duration_s=4.0, seed=11))
    assert d.missing_effect == UNEXPLAINED, d.reason
    assert d.steps == () and d.updated == bristol and d.parameters == {}
    assert d.where, "the disagreeing features are listed"
    assert d.gap_before > 10


def test_no_heldout_speeds_scores_are_labelled_training():
    truth = BASE.replace(k_a0=BASE.k_a0 * 1.08)
    exp = dd.generate(truth, dd.programme_speeds(), duration_s=4.0, seed=11)
    d = diagnose(BASE, exp, DiagnoseSettings(holdout_speeds=(), max_steps=1))
    assert d.holdout_speeds == () and d.score_set == "training"
    doc = d.to_dict()
    assert "training" in doc["gap_definition"] and "held-out" not in doc["gap_definition"]
    assert "held-out" not in d.reason
    assert all(r.gap_heldout != r.gap_heldout for r in d.ranking)  # NaN: none was held out


def test_bristol_summary_points_are_read(repo_root):
    """config/bristol_cbc_summary.yaml: 8 LCOs, 4 per branch (data README)."""
    exp = load_summary(repo_root / "config" / "bristol_cbc_summary.yaml")
    assert len(exp.lco_points) == 8
    assert sorted({p.branch for p in exp.lco_points}) == ["stable", "unstable"]


def test_freeplay_with_plunge_cubic_both_named():
    truth = BASE.with_effect("pitch_freeplay", delta=0.01).with_effect("plunge_cubic_stiffness", k_h3=1.2e6)
    d = diagnose(BASE, dd.generate(truth, dd.programme_speeds(), duration_s=4.0, seed=11))
    names = {e for st in d.steps for e in st.effects}
    assert {"pitch_freeplay", "plunge_cubic_stiffness"} <= names, d.reason
    for (n, k), v in {("pitch_freeplay", "delta"): 0.01, ("plunge_cubic_stiffness", "k_h3"): 1.2e6}.items():
        ok, msg = _close(d, n, k, v)
        print(f"\nfreeplay+plunge cubic: {msg}")
        assert ok, msg


def test_controlled_lco_campaign_both_branches_names_pitch_spring():
    """Short CBC-like records (3 s, 4 speeds x 2 branches) of Bristol model 1 with the
    authors' spring (751.6, 5006.7) against model 1 without it (data README)."""
    truth = load_parameters("bristol_model1.yaml")
    exp = dd.controlled_lco_records(truth, (15.0, 15.8, 16.6, 17.4), seed=11)
    assert {s.branch for s in exp.segments} == {"stable", "unstable"}
    d = diagnose(load_parameters("bristol_model1_linear.yaml"), exp, DiagnoseSettings(max_steps=1))
    assert set(d.effects) == {"pitch_quadratic_stiffness", "pitch_cubic_stiffness"}, d.reason
    for (n, k), v in {("pitch_quadratic_stiffness", "k_a1"): 751.6, ("pitch_cubic_stiffness", "k_a2"): 5006.7}.items():
        ok, msg = _close(d, n, k, v)
        print(f"\ncontrolled LCO campaign: {msg}")
        assert ok, msg
