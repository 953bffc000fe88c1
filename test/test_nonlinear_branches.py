"""Normal form and continuation against time integration, docs/model.md and the Bristol data README."""
from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from aeroelastic_twin.errors import ParameterError, SolverError
from aeroelastic_twin.nonlinear.continuation import continue_lco, periodic_orbit
from aeroelastic_twin.nonlinear.integrate import simulate
from aeroelastic_twin.nonlinear.lco import characterize
from aeroelastic_twin.nonlinear.normal_form import hopf_normal_form
from aeroelastic_twin.nonlinear.sweep import sweep
from aeroelastic_twin.physics.model import AeroelasticModel
from aeroelastic_twin.physics.parameters import load_parameters


@pytest.fixture(scope="module")
def seed(repo_root):
    return AeroelasticModel(load_parameters(repo_root / "config" / "abdelkefi2013.yaml"))


@pytest.fixture(scope="module")
def bristol(repo_root):
    return AeroelasticModel(load_parameters(repo_root / "config" / "bristol_model1.yaml"))


@pytest.fixture(scope="module")
def seed_nf(seed):
    return hopf_normal_form(seed)


@pytest.fixture(scope="module")
def seed_branch(seed):
    return continue_lco(seed, (9.0, 16.0), points=60)


@pytest.fixture(scope="module")
def bristol_branch(bristol):
    return continue_lco(bristol, (13.0, 20.0), points=100)


def settled_lco(model, U, Z0, T):
    tr = simulate(model, T, Z0, U, dt=2e-3, output_rate=250.0)
    return characterize(tr.t, tr.alpha, settle_time=0.8 * T), characterize(tr.t, tr.h, settle_time=0.8 * T)


def test_seed_supercritical_and_flutter(seed_nf):
    # docs/model.md: U_f = 10.9019 m/s (checked), 2.586 Hz; paper: supercritical (Ne_r < 0)
    assert seed_nf.criticality == "supercritical"
    assert seed_nf.first_lyapunov_coefficient < 0
    assert seed_nf.flutter_speed_mps == pytest.approx(10.90195, abs=1e-4)
    assert seed_nf.flutter_frequency_hz == pytest.approx(2.5856, abs=1e-3)
    # docs/model.md: Re(dlambda/dU) U_f at flutter is about 0.59
    assert seed_nf.mu_slope * seed_nf.flutter_speed_mps == pytest.approx(0.59, abs=0.01)


def test_normal_form_within_3pct_of_time_integration_at_101(seed, seed_nf):
    U = 1.01 * seed_nf.flutter_speed_mps
    pred = seed_nf.predict([U])[0]
    # start on the predicted cycle; the radial decay rate 2 mu ~ 0.012 1/s needs ~400 s
    ca, ch = settled_lco(seed, U, seed_nf.waveform(U)[0], 500.0)
    print(f"1.01 U_f: normal form {pred.pitch_amplitude_rad:.5f} rad, time integration {ca.amplitude:.5f} rad")
    assert pred.pitch_amplitude_rad == pytest.approx(ca.amplitude, rel=0.03)
    assert pred.plunge_amplitude_m == pytest.approx(ch.amplitude, rel=0.03)
    assert pred.pitch_rms_rad == pytest.approx(ca.rms, rel=0.03)
    assert pred.frequency_hz == pytest.approx(ca.frequency_hz, rel=0.002)
    # below U_f, supercritical: no LCO, amplitude 0
    assert seed_nf.predict([0.99 * seed_nf.flutter_speed_mps])[0].pitch_amplitude_rad == 0.0


def test_no_lco_below_a_supercritical_hopf(seed, seed_nf):
    # Reference: linear stability. Below U_f both structural modes have Re < 0, so the rest
    # state is stable, and a supercritical Hopf (paper: Ne_r < 0) has its small LCOs above
    # U_f only. (At U = 0 the aerodynamic lag states sit at 0: they carry no motion.)
    below = [0.0, 0.5, 2.0, 5.0, 10.0, 10.8]
    for U in below:
        lam = np.linalg.eigvals(seed.state_matrix(U))
        assert np.max(lam.real[np.abs(lam.imag) > 1]) < 0
    for p in seed_nf.predict(below):
        assert (p.pitch_amplitude_rad, p.plunge_amplitude_m, p.stable) == (0.0, 0.0, None), p
    assert all(seed_nf.waveform(U) is None for U in below)
    assert seed_nf.predict([11.0])[0].pitch_amplitude_rad > 0.01


def test_subcritical_lcos_only_below_the_hopf(bristol):
    # data README: the Bristol model's Hopf (~17.96 m/s) is subcritical: the small LCOs are
    # the unstable ones below U_f; above it the normal form has none (NaN, rest unstable)
    nf = hopf_normal_form(bristol)
    below, above = nf.predict([0.995 * nf.flutter_speed_mps, 1.005 * nf.flutter_speed_mps])
    assert below.stable is False and below.plunge_amplitude_m > 0
    assert np.isnan(above.plunge_amplitude_m) and above.stable is None


@pytest.mark.parametrize("U", [-5.0, -1e-9, float("nan"), float("inf")])
def test_normal_form_refuses_non_physical_speeds(seed_nf, U):
    with pytest.raises(ParameterError, match=r"speed .* m/s: .* finite and >= 0"):
        seed_nf.predict([11.0, U])


@pytest.mark.parametrize("ratio", [1.05, 1.25, 1.4])
def test_continuation_within_2pct_of_time_integration(seed, seed_branch, ratio):
    U = ratio * 10.90195
    orbit = periodic_orbit(seed, U, seed_branch)
    ca, ch = settled_lco(seed, U, seed.initial_state(h=0.01), 200.0)
    print(f"{ratio} U_f: continuation {orbit.pitch_amplitude_rad:.5f} rad / {orbit.plunge_amplitude_m:.5f} m, "
          f"time integration {ca.amplitude:.5f} rad / {ch.amplitude:.5f} m")
    assert orbit.stable
    assert orbit.pitch_amplitude_rad == pytest.approx(ca.amplitude, rel=0.02)
    assert orbit.plunge_amplitude_m == pytest.approx(ch.amplitude, rel=0.02)
    assert orbit.pitch_mean_rad == pytest.approx(ca.mean, rel=0.02)
    assert orbit.frequency_hz == pytest.approx(ca.frequency_hz, rel=0.005)


def test_seed_branch_is_stable_and_monotonic(seed_branch):
    a = seed_branch.arrays()
    assert seed_branch.fold_speed_mps is None
    assert np.all(a["stable"][1:])
    assert np.all(np.diff(a["speed_mps"]) > 0) and np.all(np.diff(a["pitch_amplitude_rad"]) > 0)


def test_bristol_subcritical_hopf_and_fold(bristol_branch):
    # data README: Hopf ~17.96 m/s, subcritical, fold near 14.66 m/s
    assert bristol_branch.criticality == "subcritical"
    assert bristol_branch.hopf_speed_mps == pytest.approx(17.96, abs=0.01)
    assert bristol_branch.fold_speed_mps == pytest.approx(14.66, abs=0.1)
    st = bristol_branch.arrays()["stable"]
    # unstable from the Hopf point to the fold, stable after it
    first_stable = int(np.argmax(st[1:])) + 1
    assert not np.any(st[1:first_stable]) and np.all(st[first_stable:])


# data README: heave amplitudes (m) from the authors' CBC summary
CBC = {"stable": {14.9: 0.0196, 15.6: 0.0251, 16.5: 0.0322, 17.3: 0.0448},
       "unstable": {14.9: 0.0158, 15.7: 0.0117, 16.5: 0.0109, 17.2: 0.0078}}


def test_bristol_branch_vs_measured_cbc(bristol, bristol_branch):
    errors = {}
    for branch, table in CBC.items():
        sp = np.array([p.speed_mps for p in bristol_branch.points[1:]])
        st = np.array([p.stable for p in bristol_branch.points[1:]])
        for U, measured in table.items():
            cand = [i for i in range(sp.size) if st[i] == (branch == "stable")]
            guess_i = cand[int(np.argmin(np.abs(sp[cand] - U)))]
            orbit = periodic_orbit(bristol, U, bristol_branch.coefficients[guess_i],
                                   frequency_rad_s=bristol_branch.frequencies_rad_s[guess_i])
            assert orbit.stable == (branch == "stable")
            errors[(branch, U)] = 100 * (orbit.plunge_amplitude_m / measured - 1)
            print(f"{branch:8s} U = {U} m/s: measured {measured:.4f} m, model {orbit.plunge_amplitude_m:.4f} m, "
                  f"error {errors[(branch, U)]:+.1f} %")
    # issue 4: the unstable branch within 15 % at each speed (the stable branch is reported only)
    assert all(abs(e) < 15 for (b, _), e in errors.items() if b == "unstable")


def test_failures_are_clear(seed, seed_nf, repo_root):
    with pytest.raises(SolverError, match="outside the speed range"):
        continue_lco(seed, (12.0, 16.0))
    with pytest.raises(SolverError, match="no small LCO"):
        periodic_orbit(seed, 10.0)
    params = load_parameters(repo_root / "config" / "abdelkefi2013.yaml")
    with pytest.raises(ParameterError, match="pitch_freeplay"):
        hopf_normal_form(AeroelasticModel(params.with_effect("pitch_freeplay", delta=0.01)))
    with pytest.raises(ParameterError, match="Lyapunov"):
        hopf_normal_form(AeroelasticModel(params.without_effect("pitch_quadratic_stiffness")
                                          .without_effect("pitch_cubic_stiffness")))


def run_cli(repo_root, *args):
    env = {"PYTHONPATH": str(repo_root), "PATH": "/usr/bin:/bin"}
    proc = subprocess.run([sys.executable, "-m", "aeroelastic_twin.cli", *args], capture_output=True,
                          text=True, env=env, cwd=repo_root, timeout=120)
    return proc


def test_cli_normal_form_json(repo_root):
    proc = run_cli(repo_root, "normal-form", "--config", "config/abdelkefi2013.yaml", "--speeds", "11.0", "12.0",
                   "--json")
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout)
    assert out["criticality"] == "supercritical"
    assert out["flutter_speed_mps"] == pytest.approx(10.90195, abs=1e-4)
    keys = {"speed_mps", "pitch_amplitude_rad", "pitch_rms_rad", "plunge_amplitude_m", "plunge_rms_m",
            "pitch_mean_rad", "plunge_mean_m", "frequency_hz"}
    assert len(out["lco"]) == 2 and keys <= set(out["lco"][0])


def test_cli_bifurcation_continuation(repo_root, tmp_path):
    png, csv = tmp_path / "b.png", tmp_path / "b.csv"
    proc = run_cli(repo_root, "bifurcation", "--config", "config/bristol_model1.yaml", "--method", "continuation",
                   "--speed-range", "13", "19", "--points", "60", "--json", "--csv", str(csv), "--plot", str(png),
                   "--measured", "config/bristol_cbc_summary.yaml")
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout)
    assert out["criticality"] == "subcritical" and out["fold_speed_mps"] == pytest.approx(14.66, abs=0.1)
    assert {"speed_mps", "plunge_amplitude_m", "pitch_amplitude_rad", "frequency_hz", "stable"} <= set(out["branch"][0])
    assert png.stat().st_size > 1000 and csv.read_text().startswith("speed_mps,")
    assert len(out["measured_comparison"]) == 8


def test_cli_bifurcation_sweep_and_errors(repo_root, seed, seed_branch):
    proc = run_cli(repo_root, "bifurcation", "--config", "config/abdelkefi2013.yaml", "--method", "sweep",
                   "--speed-range", "10", "13", "--points", "3", "--dwell", "60", "--json")
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout)
    assert out["fold_speed_mps"] is None and len(out["branch"]) == 5
    top = [p for p in out["branch"] if p["speed_mps"] == 13.0][0]
    # the settled cycle at 13 m/s is the continued periodic orbit
    assert top["response"] == "lco" and top["stable"]
    assert top["pitch_amplitude_rad"] == pytest.approx(periodic_orbit(seed, 13.0, seed_branch).pitch_amplitude_rad,
                                                       rel=0.02)
    # 10 m/s is below U_f = 10.90 m/s: the plucked response decays, it is no LCO
    for p in out["branch"]:
        if p["speed_mps"] == 10.0:
            assert p["response"] in ("decaying", "rest") and not p["stable"], p
    bad = run_cli(repo_root, "bifurcation", "--config", "config/abdelkefi2013.yaml",
                  "--speed-range", "12", "16")
    assert bad.returncode == 1 and "outside the speed range" in bad.stderr


def test_cli_normal_form_refuses_non_positive_speeds(repo_root):
    proc = run_cli(repo_root, "normal-form", "--config", "config/abdelkefi2013.yaml", "--speeds", "-5", "0", "2")
    assert proc.returncode != 0 and proc.stdout == ""
    assert "Traceback" not in proc.stderr and len(proc.stderr.strip().splitlines()) == 1
    assert "-5 m/s" in proc.stderr and "> 0" in proc.stderr, proc.stderr


def test_sweep_below_flutter_labels_no_lco(seed):
    # Reference: below U_f = 10.90 m/s (paper Table 2; all eigenvalues Re < 0) the seed rig
    # has no LCO. A 20 s dwell is too short for the plucked transient near U_f to die out:
    # it must be reported as decaying, not as a stable cycle.
    res = sweep(seed, [8.0, 10.0, 10.5, 10.8], dwell=20.0, window=10.0)
    for p in res.points:
        assert p.response in ("decaying", "rest") and not p.stable, p
        assert p.pitch_amplitude_rad == 0.0 or np.isnan(p.pitch_amplitude_rad)


def test_sweep_shows_the_bristol_hysteresis(bristol, bristol_branch):
    # SUSTAIN_TOLERANCE was chosen on the seed rig; here it is checked on the Bristol model,
    # whose subcritical branch folds at 14.66 m/s (data README): the down sweep keeps the
    # stable LCO to 15 m/s, the up sweep has none below the Hopf (17.96 m/s).
    res = sweep(bristol, [13.0, 15.0, 17.0, 19.0], dwell=60.0, window=10.0)
    assert [p.response for p in res.up[:3]] == ["rest"] * 3
    assert res.up[3].response == "lco"
    down = {p.speed_mps: p for p in res.down}
    for U in (15.0, 17.0):
        ref = stable_orbit(bristol, bristol_branch, U)
        assert down[U].response == "lco" and down[U].stable
        assert down[U].plunge_amplitude_m == pytest.approx(ref.plunge_amplitude_m, rel=0.02)
    assert down[13.0].response == "rest"


def stable_orbit(model, branch, U):
    """The continued stable periodic orbit at U (m/s), started from the nearest stable point."""
    sp = np.array([p.speed_mps for p in branch.points[1:]])
    cand = [i for i, p in enumerate(branch.points[1:]) if p.stable]
    i = cand[int(np.argmin(np.abs(sp[cand] - U)))]
    return periodic_orbit(model, U, branch.coefficients[i], frequency_rad_s=branch.frequencies_rad_s[i])
