"""Amplitude-parametrised harmonic-balance branch (continuation.amplitude_branch).

References: the Bristol data README (bristol_model1 subcritical, fold near 14.66 m/s,
Hopf 17.96 m/s) and the arclength continuation of the same module at 10 harmonics
(continue_lco), which is checked against time integration in test_nonlinear_branches.py.
"""
from __future__ import annotations

import numpy as np
import pytest

from aeroelastic_twin.nonlinear.continuation import amplitude_branch, continue_lco
from aeroelastic_twin.physics.model import ALPHA, AeroelasticModel, H
from aeroelastic_twin.physics.parameters import load_parameters


def _first_harmonic(branch, state):
    c = branch.coefficients
    return np.hypot(c[:, 1, state], c[:, 2, state])


@pytest.fixture(scope="module")
def bristol():
    return AeroelasticModel(load_parameters("bristol_model1.yaml"))


def test_bristol_fold_and_criticality(bristol):
    """README: subcritical, fold near 14.66 m/s; H = 4 matches arclength H = 10."""
    br = amplitude_branch(bristol, np.linspace(0.002, 0.12, 60), harmonics=4)
    ref = continue_lco(bristol, speed_range=(0.3 * 17.96, 1.2 * 17.96), points=120)
    assert br.criticality == "subcritical"
    assert abs(br.hopf_speed_mps - 17.96) < 0.01
    assert abs(br.fold_speed_mps - 14.66) < 0.01
    assert abs(br.fold_speed_mps - ref.fold_speed_mps) < 0.01
    # Between fold and Hopf: one unstable (small) and one stable (large) LCO per speed.
    for U in (16.0, 16.5):
        small, large = br.amplitude_at(U, "unstable", "alpha"), br.amplitude_at(U, "stable", "alpha")
        assert 0 < small < large


def test_branch_matches_arclength_continuation(bristol):
    """Speed and plunge amplitude at equal first-harmonic pitch amplitude, H = 4 vs H = 10."""
    ref = continue_lco(bristol, speed_range=(0.3 * 17.96, 1.2 * 17.96), points=120)
    a_ref = _first_harmonic(ref, ALPHA)
    h_ref = _first_harmonic(ref, H)
    U_ref = np.array([p.speed_mps for p in ref.points[1:]])
    stable_ref = np.array([p.stable for p in ref.points[1:]])
    sel = (a_ref > 0.01) & (a_ref < 0.09)
    assert sel.sum() > 10
    br = amplitude_branch(bristol, a_ref[sel], harmonics=4)
    assert np.all(np.isfinite(br.speed_mps))
    np.testing.assert_allclose(br.speed_mps, U_ref[sel], rtol=2e-3)
    np.testing.assert_allclose(br.plunge_amplitude_m, h_ref[sel], rtol=5e-3)
    # dU/dA stability agrees with Floquet multipliers away from the fold.
    far = np.abs(br.speed_mps - br.fold_speed_mps) > 0.1
    assert np.array_equal(br.stable[far], stable_ref[sel][far])


def test_plunge_cubic_effect_is_represented():
    """A hardening plunge spring on linear abdelkefi2013: same branch as continue_lco (H = 10)."""
    p = load_parameters("abdelkefi2013.yaml").replace(effects={}).with_effect(
        "plunge_cubic_stiffness", k_h3=1.2e6)
    m = AeroelasticModel(p)
    ref = continue_lco(m, speed_range=(8.0, 14.0), points=40, harmonics=10)
    a_ref = _first_harmonic(ref, ALPHA)
    U_ref = np.array([pt.speed_mps for pt in ref.points[1:]])
    sel = a_ref > 0.005
    br = amplitude_branch(m, a_ref[sel], harmonics=4)
    assert br.criticality == ref.criticality == "subcritical"  # a hardening plunge spring destabilises here
    np.testing.assert_allclose(br.speed_mps, U_ref[sel], rtol=2e-3)
    # Without the plunge spring the linear rig has no finite LCO speed change at all.
    lin = amplitude_branch(AeroelasticModel(p.without_effect("plunge_cubic_stiffness")), [0.01, 0.02])
    np.testing.assert_allclose(lin.speed_mps, lin.hopf_speed_mps, rtol=1e-6)


def test_rejects_bad_amplitudes(bristol):
    with pytest.raises(ValueError, match="pitch_amplitudes"):
        amplitude_branch(bristol, [0.01])
    with pytest.raises(ValueError, match="pitch_amplitudes"):
        amplitude_branch(bristol, [0.01, -0.02])
