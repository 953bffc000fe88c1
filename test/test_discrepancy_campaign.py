"""Campaign input (issue 13): several bags, folders of bags and summaries in one call.

References: the Bristol data README (model-1 Hopf speed 17.96 m/s, unstable CBC heave
amplitudes listed in config/bristol_cbc_summary.yaml); the hidden plunge-stiffness error
of the simulated bags (k_h 10 % low, the simulator is the project's rig simulator).
"""
from __future__ import annotations

import json
import shutil
import subprocess
import sys

import pytest

from aeroelastic_twin.bags.campaign import expand, load_campaign
from aeroelastic_twin.discrepancy.bifurcation import hopf_from_unstable_branch, measured_bifurcation
from aeroelastic_twin.errors import DataError
from aeroelastic_twin.physics.parameters import load_parameters, save_parameters

SPEEDS = (5.45, 6.54, 7.63)  # m/s: 0.5, 0.6, 0.7 of the linear abdelkefi2013 flutter speed


def _cli(*args, cwd):
    return subprocess.run([sys.executable, "-m", "aeroelastic_twin.cli", *map(str, args)], capture_output=True,
                          text=True, timeout=600, cwd=cwd)


@pytest.fixture(scope="module")
def campaign_dir(tmp_path_factory, repo_root):
    """Three simulated bags (one plucked decay each) of a rig whose k_h is 10 % low."""
    d = tmp_path_factory.mktemp("campaign")
    base = load_parameters("abdelkefi2013.yaml").replace(effects={}, name="linear")
    save_parameters(base, d / "linear.yaml")
    save_parameters(base.replace(k_h=0.9 * base.k_h, name="truth"), d / "truth.yaml")
    (d / "bags").mkdir()
    for U in SPEEDS:
        res = _cli("simulate", "--config", d / "truth.yaml", "--schedule", f"constant:{U}:5",
                   "--pluck-each-dwell", "0.012", "--seed", "3", "--out", d / "bags" / f"decay_U{U}", cwd=repo_root)
        assert res.returncode == 0, res.stderr
    return d


def test_folder_of_bags_and_summary_expand(campaign_dir, repo_root, tmp_path):
    mixed = tmp_path / "mixed"
    shutil.copytree(campaign_dir / "bags", mixed)
    shutil.copy(repo_root / "config" / "bristol_cbc_summary.yaml", mixed / "summary.yaml")
    files = expand([mixed])
    assert [f.name for f in files] == [f"decay_U{U}" for U in SPEEDS] + ["summary.yaml"]
    with pytest.raises(DataError, match="holds no bags"):
        expand([tmp_path])


def test_cli_diagnose_folder_of_bags_names_plunge_stiffness(campaign_dir, repo_root):
    out = campaign_dir / "report"
    res = _cli("diagnose", "--measured", campaign_dir / "bags", "--model", campaign_dir / "linear.yaml",
               "--out", out, "--json", cwd=repo_root)
    assert res.returncode == 0, res.stderr
    doc = json.loads(res.stdout)
    assert doc["missing_effect"] == "plunge_stiffness_error", doc["reason"]
    k_h = load_parameters("abdelkefi2013.yaml").k_h
    got = doc["steps"][0]["parameters"]["plunge_stiffness_error"]["dk_h"]
    se = doc["steps"][0]["uncertainty"]["plunge_stiffness_error"]["dk_h"]
    print(f"\ncampaign of 3 bags: dk_h = {got:.4g} +- {se:.2g} N/m (true {-0.1 * k_h:.4g})")
    assert abs(got + 0.1 * k_h) <= max(0.05 * 0.1 * k_h, 3 * se)
    assert doc["experiment"]["segments"] == 3
    assert (out / "staircase.png").is_file() and "## Steps" in (out / "report.md").read_text()


def test_cli_analyse_campaign_hopf_from_unstable_branch(repo_root, tmp_path):
    """Bristol CBC summary: A^2 linear in U on the unstable branch reaches 0 near 17.96 m/s."""
    res = _cli("analyse", repo_root / "config" / "bristol_cbc_summary.yaml", "--out", tmp_path / "a", "--json",
               cwd=repo_root)
    assert res.returncode == 0, res.stderr
    doc = json.loads(res.stdout)
    hopf = doc["hopf_from_unstable_branch"]
    print(f"\nBristol Hopf from the unstable branch: {hopf['hopf_speed_mps']:.3f} +- {hopf['sigma_mps']:.2f} m/s")
    assert abs(hopf["hopf_speed_mps"] - 17.96) <= 3 * hopf["sigma_mps"]
    assert hopf["n_points"] == 4 and doc["records"] == 8


def test_hopf_needs_three_unstable_points(repo_root):
    exp = load_campaign([repo_root / "config" / "bristol_cbc_summary.yaml"])
    pts = [p for p in measured_bifurcation(exp) if p.branch == "stable" or p.speed_mps < 15.0]
    with pytest.raises(DataError, match=">= 3 unstable"):
        hopf_from_unstable_branch(pts)
