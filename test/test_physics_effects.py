"""The effects registry: every consumer's view of an effect agrees with its one spec."""
from __future__ import annotations

import math

import numpy as np
import pytest

from aeroelastic_twin.errors import ParameterError
from aeroelastic_twin.physics import effects as fx
from aeroelastic_twin.physics.model import AeroelasticModel
from aeroelastic_twin.physics.parameters import load_parameters

FORCE_EFFECTS = [n for n, s in fx.EFFECTS.items() if s.is_force]
# A value of each parameter that is active at the states sampled below (SI units).
ACTIVE = {"k_a1": 3.95, "k_a2": 107.0, "delta": 0.01, "M_f": 2e-3, "k_h3": 1e6, "gap": 2e-3}


def kernel_function():
    namespace = {"tanh": math.tanh}
    exec(fx.kernel_source(), namespace)
    return namespace["forces"]


@pytest.mark.parametrize("name", FORCE_EFFECTS)
def test_kernel_expression_equals_numpy_force(name):
    """The compiled kernel's expression and the model's numpy force are the same force."""
    spec = fx.EFFECTS[name]
    values = {k: ACTIVE[k] for k in spec.params}
    rig = fx.LinearRig(k_h=895.1, k_a0=0.942)
    nl = fx.StructuralNonlinearity({name: values}, rig.k_a0, rig.k_h)
    forces = kernel_function()
    rng = np.random.default_rng(11)
    states = rng.normal(scale=[0.005, 0.05, 0.03, 0.5], size=(200, 4))
    numpy_rows = np.stack(nl(*states.T), axis=1)
    kernel_rows = np.array([forces(*z, rig.k_h, rig.k_a0, nl.kernel_parameters) for z in states])
    np.testing.assert_allclose(kernel_rows, numpy_rows, rtol=1e-13, atol=1e-15)
    assert np.any(numpy_rows[:, spec.row] != 0) and np.all(numpy_rows[:, 1 - spec.row] == 0)


def test_inactive_effects_exert_no_force():
    """The kernel runs every effect; at their defaults they must contribute exactly zero."""
    P = fx.StructuralNonlinearity({}, 0.942, 895.1).kernel_parameters
    rng = np.random.default_rng(5)
    forces = kernel_function()
    for z in rng.normal(scale=[0.01, 0.1, 0.05, 1.0], size=(50, 4)):
        assert forces(*z, 895.1, 0.942, P) == (0.0, 0.0)


def test_plunge_freeplay_is_a_spring_with_a_gap():
    """k_h h + G(h) is zero inside the gap and k_h (h -+ gap) outside (the effect's definition)."""
    k_h, gap = 895.1, 2e-3
    nl = fx.StructuralNonlinearity({"plunge_freeplay": {"gap": gap}}, 0.942, k_h)
    h = np.array([-5e-3, -gap, -1e-3, 0.0, 1.5e-3, gap, 4e-3])
    spring = k_h * h + nl.plunge_force(h)
    expected = k_h * np.sign(h) * np.maximum(np.abs(h) - gap, 0.0)
    np.testing.assert_allclose(spring, expected, atol=1e-12)
    assert nl.non_smooth_effects == ("plunge_freeplay",)


def test_model_reads_linear_damping_and_sensor_effects_from_the_spec():
    p = load_parameters("abdelkefi2013.yaml").replace(effects={})
    q = p.with_effect("pitch_damping_error", dc_a=0.002).with_effect("plunge_damping_error", dc_h=0.3)
    _, Ds, _ = AeroelasticModel(q).structural_matrices()
    assert Ds[0, 0] == pytest.approx(p.c_h + 0.3) and Ds[1, 1] == pytest.approx(p.c_a + 0.002)
    assert fx.pitch_sensor_offset({"pitch_sensor_offset": {"offset": 0.004}}) == 0.004


def test_fit_bounds_reproduce_the_discrepancy_scales():
    """The scales the discrepancy workflow used before the registry held them (issue 11)."""
    rig = load_parameters("abdelkefi2013.yaml")
    h_ref, a_ref = 0.01, 0.05
    w_a = math.sqrt(rig.k_a0 / rig.I_a)
    expected = {
        "k_a1": (0.1 * rig.k_a0 / a_ref, -30.0), "k_a2": (0.1 * rig.k_a0 / a_ref ** 2, -30.0),
        "delta": (0.1 * a_ref, 1e-3), "M_f": (0.01 * rig.k_a0 * a_ref, 1e-3),
        "k_h3": (0.1 * rig.k_h / h_ref ** 2, -30.0), "gap": (0.1 * h_ref, 1e-3),
        "offset": (0.1 * a_ref, -30.0),
    }
    for spec in fx.EFFECTS.values():
        for key, param in spec.params.items():
            s, lo, hi = param.fit_bounds(rig, h_ref, a_ref)
            if key in expected:
                assert (s, lo, hi) == pytest.approx((*expected[key], 30.0)), key
    s, lo, _ = fx.EFFECTS["pitch_damping_error"].params["dc_a"].fit_bounds(rig, h_ref, a_ref)
    assert s == pytest.approx(max(0.2 * rig.c_a, 0.02 * rig.I_a * w_a))
    assert lo == pytest.approx(max(-30.0, -0.95 * rig.c_a / s))


@pytest.mark.parametrize("value, words", [
    (-1e-3, ["effects.plunge_freeplay.gap", "-0.001 m", "positive"]),
    ("wide", ["effects.plunge_freeplay.gap", "'wide'", "m"]),
    (float("inf"), ["effects.plunge_freeplay.gap", "finite"]),
])
def test_bad_plunge_freeplay_is_refused_in_one_line(value, words):
    with pytest.raises(ParameterError) as info:
        fx.validate_effects({"plunge_freeplay": {"gap": value}})
    message = str(info.value)
    assert "\n" not in message and all(w in message for w in words), message
