"""Rig parameters: shipped configs load, bad values are refused with clear messages."""
from __future__ import annotations

import math

import pytest
import yaml

from aeroelastic_twin.errors import ConfigFileError, ParameterError
from aeroelastic_twin.physics.parameters import load_parameters, parameters_from_dict, save_parameters


def base_dict() -> dict:
    return yaml.safe_load(open(load_parameters.__globals__["Path"](__file__).parent.parent
                               / "config" / "abdelkefi2013.yaml"))


def test_shipped_configs_hold_the_papers_values():
    # Seed paper Table 1 and data/bristol-flutter-rig/README.md.
    p = load_parameters("abdelkefi2013.yaml")
    assert (p.b, p.a, p.m_T, p.I_a, p.k_h, p.k_a0) == (0.0325, -0.5, 3.836, 0.0004438, 895.10, 0.942)
    assert p.effects["pitch_quadratic_stiffness"]["k_a1"] == 3.95
    assert p.effects["pitch_cubic_stiffness"]["k_a2"] == 107.0
    q = load_parameters("bristol_model1.yaml")
    assert (q.b, q.m_T, q.I_a, q.k_a0, q.x_a) == (0.15, 16.9, 0.1724, 54.1162, 0.24)
    assert q.effects["pitch_cubic_stiffness"]["k_a2"] == 5006.7


def test_round_trip_through_yaml(tmp_path):
    p = load_parameters("abdelkefi2013.yaml")
    path = save_parameters(p, tmp_path / "copy.yaml")
    assert load_parameters(path) == p
    with pytest.raises(FileExistsError):
        save_parameters(p, path)


@pytest.mark.parametrize(
    "section, key, value, words",
    [
        ("rig", "m_T", -3.8, ["rig.m_T", "-3.8", "kg", "positive"]),
        ("rig", "I_a", 0.0, ["rig.I_a", "kg m^2", "positive"]),
        ("rig", "b", 0.0, ["rig.b", " m", "positive"]),
        ("rig", "k_h", float("nan"), ["rig.k_h", "nan", "N/m", "finite"]),
        ("rig", "c_a", -0.01, ["rig.c_a", "kg m^2/s", "negative"]),
        ("rig", "a", 1.0, ["rig.a", "1.0", "|a| < 1"]),
        ("rig", "a", -1.2, ["rig.a", "-1.2"]),
        ("rig", "k_a0", "stiff", ["rig.k_a0", "'stiff'", "N m/rad", "str"]),
        ("rig", "x_a", True, ["rig.x_a", "True"]),
        ("rig", "mass", 1.0, ["unknown rig key", "mass"]),
        ("rig", "m_w", 5.0, ["rig.m_w", "5.0 kg", "rig.m_T"]),
        ("rig", "I_a", 1e-5, ["rig.I_a", "1e-05 kg m^2", "point-mass"]),
        ("aerodynamics", "model", "vortex-lattice", ["aerodynamics.model", "vortex-lattice"]),
        ("aerodynamics", "indicial", "sears2", ["aerodynamics.indicial", "sears2"]),
        ("effects", "pitch_freeplay", {"delta": -0.01}, ["effects.pitch_freeplay.delta", "rad", "positive"]),
        ("effects", "pitch_backlash", {"delta": 0.01}, ["effects.pitch_backlash", "unknown effect"]),
        ("effects", "pitch_cubic_stiffness", {"k_a3": 1.0}, ["pitch_cubic_stiffness", "k_a2 (N m/rad^3)"]),
    ],
)
def test_bad_values_are_refused_naming_key_value_and_unit(section, key, value, words):
    d = base_dict()
    d.setdefault(section, {})[key] = value
    with pytest.raises(ParameterError) as info:
        parameters_from_dict(d, source="test.yaml")
    message = str(info.value)
    for w in words:
        assert w in message, (w, message)


def test_missing_key_and_bad_yaml(tmp_path):
    d = base_dict()
    del d["rig"]["k_h"]
    with pytest.raises(ParameterError, match=r"missing rig key\(s\): k_h \(N/m\)"):
        parameters_from_dict(d)
    bad = tmp_path / "bad.yaml"
    bad.write_text("rig: {b: 0.03, a: [\n")
    with pytest.raises(ConfigFileError, match="not valid YAML"):
        load_parameters(bad)
    with pytest.raises(ConfigFileError, match="not found"):
        load_parameters(tmp_path / "nope.yaml")
    # YAML tags that would construct Python objects are refused (safe_load).
    evil = tmp_path / "evil.yaml"
    evil.write_text("!!python/object/apply:os.system ['true']\n")
    with pytest.raises(ConfigFileError):
        load_parameters(evil)


def test_replace_is_validated_and_effects_are_frozen_copies():
    p = load_parameters("abdelkefi2013.yaml")
    with pytest.raises(ParameterError, match="rig.rho"):
        p.replace(rho=-1.0)
    q = p.with_effect("pitch_freeplay", delta=0.01)
    assert "pitch_freeplay" not in p.effects and q.effects["pitch_freeplay"] == {"delta": 0.01}
    assert math.isclose(q.without_effect("pitch_freeplay").k_a0, p.k_a0)
