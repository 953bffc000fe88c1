"""Discrepancy workflow (issue 8): hidden effects named, negative control, paper, Bristol.

Data: test/discrepancy_data.py flies a truth model (linear abdelkefi2013 plus one hidden
effect) through plucked decays at 0.5-0.88 U_f with turbulence and the rig's sensor
models; the workflow gets only the baseline. References: docs/model.md and the paper's
Table 2 (Abdelkefi et al. 2013) for the flutter point; the Bristol data README for the
CBC sessions and the authors' k_alpha2 = 751.6, k_alpha3 = 5006.7.
"""
from __future__ import annotations

import json
import subprocess
import sys

import discrepancy_data as dd
import pytest

from aeroelastic_twin.discrepancy.diagnose import diagnose
from aeroelastic_twin.discrepancy.features import load_summary
from aeroelastic_twin.physics.parameters import load_parameters

CASES = [(eff, v) for eff, (_k, weak, strong) in dd.HIDDEN.items() for v in (weak, strong)]


@pytest.fixture(scope="module")
def baseline():
    return dd.linear_baseline()


@pytest.mark.parametrize("effect,value", CASES, ids=[f"{e}-{v:g}" for e, v in CASES])
def test_hidden_effect_is_named_and_fixed(baseline, effect, value):
    key = dd.HIDDEN[effect][0]
    exp = dd.generate(dd.hidden_truth(effect, value), dd.programme_speeds(), seed=3)
    d = diagnose(baseline, exp)
    assert d.missing_effect == effect, d.reason
    got = d.parameters[effect][key]
    assert abs(got - value) <= 0.15 * abs(value), f"{key} = {got} vs hidden {value}"
    assert d.holdout_speeds, "held-out speeds must exist for this programme"
    assert d.gap_after <= 0.3 * d.gap_before, (d.gap_before, d.gap_after)
    assert effect in d.updated.effects


def test_negative_control_gives_none(baseline):
    """Baseline truth with turbulence and sensor noise: nothing beats the noise."""
    exp = dd.generate(baseline, dd.programme_speeds(), seed=11)
    d = diagnose(baseline, exp)
    assert d.missing_effect == "none", d.reason
    assert d.parameters == {}
    assert d.updated == baseline


def test_paper_quasi_steady_vs_table2_names_unsteady(repo_root):
    """Paper Table 2: flutter 10.89-10.92 m/s, 2.63 Hz; quasi-steady model 14.35 m/s."""
    qs = load_parameters("abdelkefi2013.yaml").replace(aero="quasi-steady", name="abdelkefi2013_qs")
    exp = load_summary(repo_root / "config" / "abdelkefi2013_table2.yaml")
    d = diagnose(qs, exp)
    assert d.missing_effect == "unsteady_aerodynamics", d.reason
    assert d.updated.aero == "unsteady"
    fs = next(g for g in d.features if g.name == "flutter_speed")
    rel_before = abs(fs.before - fs.measured) / fs.measured
    rel_after = abs(fs.after - fs.measured) / fs.measured
    assert 0.30 < rel_before < 0.34  # about 32 %
    assert rel_after < 0.01


def test_bristol_linear_model_vs_cbc_names_pitch_stiffness(bristol_dir):
    """Bristol CBC LCOs (both branches) against linear model 1 (k_alpha2 = k_alpha3 = 0)."""
    exp = dd.bristol_cbc_experiment(bristol_dir / "model1")
    lin = load_parameters("bristol_model1.yaml").replace(effects={}, name="bristol_model1_linear")
    d = diagnose(lin, exp)
    assert set(d.effects) == {"pitch_quadratic_stiffness", "pitch_cubic_stiffness"}, d.reason
    assert d.signatures["updated"]["criticality"] == "subcritical"
    assert d.gap_after < 0.6 * d.gap_before
    k1 = d.parameters["pitch_quadratic_stiffness"]["k_a1"]
    k2 = d.parameters["pitch_cubic_stiffness"]["k_a2"]
    print(f"\nBristol fitted k_alpha2 = {k1:.1f} (authors 751.6), k_alpha3 = {k2:.1f} (authors 5006.7); "
          f"fold {d.signatures['updated'].get('fold_speed_mps')} m/s (README 14.66); "
          f"LCO gap {d.gap_before:.2f} -> {d.gap_after:.2f}")
    assert k1 > 0 and k2 > 0


def test_cli_diagnose_summary_writes_report(tmp_path, repo_root):
    qs = tmp_path / "qs.yaml"
    from aeroelastic_twin.physics.parameters import save_parameters

    save_parameters(load_parameters("abdelkefi2013.yaml").replace(aero="quasi-steady"), qs)
    out = tmp_path / "report"
    cmd = [sys.executable, "-m", "aeroelastic_twin.cli", "diagnose", "--measured",
           str(repo_root / "config" / "abdelkefi2013_table2.yaml"), "--model", str(qs), "--out", str(out),
           "--json"]
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=120, cwd=repo_root)
    assert res.returncode == 0, res.stderr
    doc = json.loads(res.stdout)
    for key in ("missing_effect", "parameters", "gap_before", "gap_after", "features", "ranking",
                "updated_model"):
        assert key in doc
    assert doc["missing_effect"] == "unsteady_aerodynamics"
    assert load_parameters(doc["updated_model"]).aero == "unsteady"
    assert (out / "report.md").is_file() and (out / "diagnosis.json").is_file()
    # Refuses to write over the report.
    res2 = subprocess.run(cmd, capture_output=True, text=True, timeout=120, cwd=repo_root)
    assert res2.returncode == 1 and "not empty" in res2.stderr
