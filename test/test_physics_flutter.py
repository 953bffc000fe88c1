"""Linear flutter analysis against the seed paper's Table 2 and docs/model.md's checked numbers."""
from __future__ import annotations

import json
import math
import subprocess
import sys

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from aeroelastic_twin.errors import NoFlutterError
from aeroelastic_twin.physics.flutter import characteristic_coefficients, eigenvalues, flutter_speed, root_locus
from aeroelastic_twin.physics.model import AeroelasticModel
from aeroelastic_twin.physics.parameters import RigParameters, load_parameters


def model(config: str, aero: str) -> AeroelasticModel:
    return AeroelasticModel(load_parameters(config).replace(aero=aero))


# (config, aero, U_f m/s, tol, f Hz, tol): paper Table 2 / docs/model.md "Checked numbers" for
# abdelkefi2013; data/bristol-flutter-rig/README.md for bristol_model1.
TABLE = [
    ("abdelkefi2013.yaml", "quasi-steady", 14.35, 0.01, 2.79, 0.01),
    ("abdelkefi2013.yaml", "unsteady", 10.902, 0.002, 2.59, 0.01),
    ("bristol_model1.yaml", "unsteady", 17.96, 0.01, 2.46, 0.01),
]


@pytest.mark.parametrize("config, aero, U_ref, U_tol, f_ref, f_tol", TABLE)
def test_flutter_speed_and_frequency_match_references(config, aero, U_ref, U_tol, f_ref, f_tol):
    r = flutter_speed(model(config, aero))
    assert abs(r.flutter_speed_mps - U_ref) <= U_tol
    assert abs(r.flutter_frequency_hz - f_ref) <= f_tol
    assert r.divergence_speed_mps is None  # a = -0.5: no aerodynamic pitch stiffness, no divergence


def test_unsteady_flutter_speed_is_within_the_measured_band():
    # Paper Table 2: measured onset 10.89 < U_f < 10.92 m/s.
    U_f = flutter_speed(model("abdelkefi2013.yaml", "unsteady")).flutter_speed_mps
    assert 10.89 - 0.02 <= U_f <= 10.92 + 0.02


def test_flutter_speed_is_a_root_to_1e_6():
    m = model("abdelkefi2013.yaml", "unsteady")
    r = flutter_speed(m)

    def growth(u):
        lam = eigenvalues(m, u)
        return np.max(lam.real[np.abs(lam.imag) > 1])

    assert growth(r.flutter_speed_mps - 1e-6) < 0 < growth(r.flutter_speed_mps + 1e-6)
    # docs/model.md: Re(dlambda/dU) * U_f at flutter is about 0.59 for the unsteady model.
    assert r.growth_rate_slope * r.flutter_speed_mps == pytest.approx(0.59, abs=0.01)


def test_damping_ratio_changes_sign_at_flutter_and_modes_are_tracked():
    m = model("abdelkefi2013.yaml", "unsteady")
    speeds = np.linspace(0.1, 14.0, 300)
    locus = root_locus(m, speeds)
    zeta = locus.damping_ratios[:, 0]  # plunge (lower-frequency) mode flutters
    crossing = speeds[np.nonzero(np.diff(np.sign(zeta)))[0]]
    assert crossing.size == 1 and abs(crossing[0] - 10.902) < 0.05
    # Tracking keeps each mode's frequency continuous (no jumps between grid points).
    assert np.max(np.abs(np.diff(locus.frequencies_hz, axis=0))) < 0.05
    # Wind-off frequencies from the structure alone (undamped 2x2 generalised eigenproblem).
    p = m.params
    coupling = p.m_w * p.x_a * p.b - p.a * math.pi * p.rho * p.b**3
    Ms = np.array([[p.m_T + math.pi * p.rho * p.b**2, coupling],
                   [coupling, p.I_a + math.pi * (1 / 8 + p.a**2) * p.rho * p.b**4]])
    w = np.sqrt(np.sort(np.linalg.eigvals(np.linalg.solve(Ms, np.diag([p.k_h, p.k_a0]))).real)) / (2 * math.pi)
    assert locus.natural_frequencies_hz[0] == pytest.approx(w, rel=0.01)


def test_no_flutter_in_range_is_reported():
    with pytest.raises(NoFlutterError, match="no flutter between 0.05 and 5.0 m/s"):
        flutter_speed(model("abdelkefi2013.yaml", "unsteady"), U_max=5.0)


def test_divergence_is_found_when_the_elastic_axis_is_aft():
    # Elastic axis behind the quarter chord (a > -1/2): aerodynamic moment destabilises
    # statically. Quasi-steady: k_a0 = 2 pi (1/2 + a) rho b^2 U_D^2 (docs/model.md K1[1,1]).
    p = load_parameters("abdelkefi2013.yaml").replace(a=0.2, aero="quasi-steady")
    r_div = flutter_speed(AeroelasticModel(p), U_max=200.0, n_grid=400).divergence_speed_mps
    U_D = math.sqrt(p.k_a0 / (2 * math.pi * (0.5 + p.a) * p.rho * p.b**2))
    assert r_div == pytest.approx(U_D, rel=1e-6)


# -- property tests ---------------------------------------------------------------------
def model_md_matrices(p: RigParameters, U: float):
    """docs/model.md's assembled M1, D1, K1 transcribed literally (unsteady, e = c0 - c1 - c3)."""
    pi, rho, b, a = math.pi, p.rho, p.b, p.a
    c0, c1, c2, c3, c4 = p.indicial
    e = c0 - c1 - c3
    M1 = [[p.m_T + pi * rho * b**2, p.m_w * p.x_a * b - a * pi * rho * b**3, 0],
          [p.m_w * p.x_a * b - a * pi * rho * b**3, p.I_a + pi * (1 / 8 + a**2) * rho * b**4, 0],
          [0, 0, 1]]
    D1 = [[p.c_h + 2 * pi * rho * b * U * e, (1 + e * (1 - 2 * a)) * pi * rho * b**2 * U,
           2 * pi * rho * U**2 * b * (c1 * c2 + c3 * c4)],
          [-2 * pi * (a + 0.5) * rho * b**2 * e * U, p.c_a + (0.5 - a) * (1 - e * (1 + 2 * a)) * pi * rho * b**3 * U,
           -2 * pi * rho * b**2 * U**2 * (a + 0.5) * (c1 * c2 + c3 * c4)],
          [-1 / b, a - 0.5, (c2 + c4) * U / b]]
    K1 = [[p.k_h, 2 * pi * rho * b * U**2 * e, 2 * pi * rho * U**3 * c2 * c4 * (c1 + c3)],
          [0, p.k_a0 - 2 * pi * (0.5 + a) * rho * e * b**2 * U**2,
           -2 * pi * rho * b * U**3 * (a + 0.5) * c2 * c4 * (c1 + c3)],
          [0, -U / b, c2 * c4 * U**2 / b**2]]
    return np.array(M1), np.array(D1), np.array(K1)


positive = st.floats(0.01, 10.0)


@st.composite
def rig(draw):
    """Physical rigs: wing mass within the plunging mass, inertia above its point-mass part."""
    m_T = draw(positive)
    m_w = m_T * draw(st.floats(0.05, 1.0))
    b, x_a = draw(st.floats(0.01, 0.5)), draw(st.floats(-1, 1))
    return {"b": b, "a": draw(st.floats(-0.9, 0.9)), "rho": draw(st.floats(0.5, 1.5)),
            "m_w": m_w, "m_T": m_T, "I_a": m_w * (x_a * b) ** 2 + draw(st.floats(1e-4, 1.0)),
            "c_a": draw(st.floats(0, 1)), "c_h": draw(st.floats(0, 20)), "k_a0": draw(positive),
            "k_h": draw(st.floats(10, 5000)), "x_a": x_a}


@settings(max_examples=60, deadline=None)
@given(rig(), st.floats(0.0, 40.0))
def test_assembled_matrices_equal_model_md_term_by_term(values, U):
    p = RigParameters(**values, aero="unsteady")
    got = AeroelasticModel(p).matrices(U)
    for mine, ref in zip(got, model_md_matrices(p, U)):
        np.testing.assert_allclose(mine, ref, rtol=1e-12, atol=1e-12 * np.abs(ref).max())
    # The quasi-steady model is the top-left block with e = 1 (docs/model.md, paper eq. 9-11).
    qs = AeroelasticModel(p.replace(aero="quasi-steady")).matrices(U)
    assert qs[1][0, 1] == pytest.approx(2 * (1 - p.a) * math.pi * p.rho * p.b**2 * U, rel=1e-12, abs=1e-15)
    assert qs[1][1, 1] == pytest.approx(p.c_a + p.a * (2 * p.a - 1) * math.pi * p.rho * p.b**3 * U,
                                        rel=1e-12, abs=1e-15)


@settings(max_examples=60, deadline=None)
@given(rig(), st.sampled_from(["quasi-steady", "unsteady"]))
def test_undamped_rig_at_rest_has_imaginary_eigenvalues(values, aero):
    values = dict(values, c_a=0.0, c_h=0.0)
    m = AeroelasticModel(RigParameters(**values, aero=aero))
    lam = eigenvalues(m, 0.0)
    assert np.max(np.abs(lam.real)) <= 1e-8 * max(1.0, np.max(np.abs(lam)))


@settings(max_examples=30, deadline=None)
@given(rig(), st.floats(0.0, 30.0))
def test_state_matrix_polynomial_equals_direct_assembly(values, U):
    m = AeroelasticModel(RigParameters(**values, aero="unsteady"))
    direct = m._state_matrix_direct(U)
    np.testing.assert_allclose(m.state_matrix(U), direct, rtol=1e-9, atol=1e-9 * np.abs(direct).max())


def test_flutter_cli_json(tmp_path):
    out = subprocess.run([sys.executable, "-m", "aeroelastic_twin.cli", "flutter", "--config",
                          "abdelkefi2013.yaml", "--aero", "both", "--json", "--plot", str(tmp_path)],
                         capture_output=True, text=True, check=True)
    doc = json.loads(out.stdout)
    by_aero = {r["aero"]: r for r in doc["results"]}
    assert by_aero["quasi-steady"]["flutter_speed_mps"] == pytest.approx(14.3548, abs=1e-3)
    assert by_aero["unsteady"]["flutter_frequency_hz"] == pytest.approx(2.586, abs=1e-3)
    assert by_aero["unsteady"]["divergence_speed_mps"] is None
    for name in ("root_locus.png", "damping.png"):
        assert (tmp_path / name).stat().st_size > 10_000


def test_flutter_cli_bad_config_is_one_clear_line(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("rig: {b: -1}\n")
    out = subprocess.run([sys.executable, "-m", "aeroelastic_twin.cli", "flutter", "--config", str(bad)],
                         capture_output=True, text=True)
    assert out.returncode == 1
    assert "Traceback" not in out.stderr and "missing rig key" in out.stderr


# -- the fast flutter solve against independent references --------------------------------
@settings(max_examples=25, deadline=None)
@given(rig(), st.sampled_from(["quasi-steady", "unsteady"]), st.floats(0.0, 40.0))
def test_characteristic_polynomial_equals_numpy_poly(values, aero, U):
    """det(s I - B(U)) from the second-order form equals np.poly of B (eigenvalue based)."""
    m = AeroelasticModel(RigParameters(**values, aero=aero))
    got = characteristic_coefficients(m, np.array([U]))[0]
    ref = np.poly(m.state_matrix(U)).real
    # np.poly goes through the eigenvalues, so the reference carries their rounding: up to
    # 2e-9 relative per coefficient was seen (hypothesis, rho 1, b 0.0117); a wrong term is O(1).
    np.testing.assert_allclose(got, ref, rtol=1e-7, atol=1e-9 * np.max(np.abs(ref)))


@pytest.mark.parametrize("config, aero", [(c, a) for c, a, *_ in TABLE])
def test_newton_flutter_speed_equals_brent_on_eigenvalues(config, aero):
    """Newton on the tracked eigenvalue vs scipy brentq on the growth rate (xtol 1e-12),
    and the analytic slope vs a central difference of the growth rate."""
    from scipy.optimize import brentq

    from aeroelastic_twin.physics.flutter import max_growth_rate
    m = model(config, aero)
    r = flutter_speed(m)
    U_ref = brentq(lambda u: max_growth_rate(m, u), r.flutter_speed_mps - 0.3,
                   r.flutter_speed_mps + 0.3, xtol=1e-12, rtol=4 * np.finfo(float).eps)
    assert abs(r.flutter_speed_mps - U_ref) < 1e-9
    du = 1e-4 * U_ref
    slope = (max_growth_rate(m, U_ref + du) - max_growth_rate(m, U_ref - du)) / (2 * du)
    assert r.growth_rate_slope == pytest.approx(slope, rel=1e-6)
    assert abs(r.flutter_eigenvalue.real) < 1e-8
