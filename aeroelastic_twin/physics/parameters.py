"""Rig parameters: a frozen, validated record loaded from YAML.

The YAML layout (see config/abdelkefi2013.yaml)::

    name: abdelkefi2013
    description: free text
    rig:            # linear structure and flow, SI units (table below)
      b: 0.0325
      ...
    aerodynamics:
      model: unsteady          # or quasi-steady
      indicial: jones          # a name from aerodynamics.INDICIAL, or c0..c4 given below
      c: [1.0, 0.165, 0.0455, 0.335, 0.3]   # optional explicit coefficients
    effects:        # named physical effects added to the linear rig (effects.py)
      pitch_quadratic_stiffness: {k_a1: 3.95}
      pitch_cubic_stiffness: {k_a2: 107.0}

Every value is checked once, here, with a message that names the key, the value
and the unit.
"""
from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from aeroelastic_twin.errors import ConfigFileError, ParameterError

# key -> (unit, description, rule); rule: "pos" > 0, "nonneg" >= 0, "any" finite
RIG_FIELDS: dict[str, tuple[str, str, str]] = {
    "b": ("m", "semi-chord", "pos"),
    "a": ("-", "elastic-axis position behind mid-chord, in semi-chords", "any"),
    "rho": ("kg/m^3", "air density", "pos"),
    "m_w": ("kg", "wing mass", "pos"),
    "m_T": ("kg", "total plunging mass", "pos"),
    "I_a": ("kg m^2", "pitch inertia about the elastic axis", "pos"),
    "c_a": ("kg m^2/s", "pitch structural damping", "nonneg"),
    "c_h": ("kg/s", "plunge structural damping", "nonneg"),
    "k_a0": ("N m/rad", "linear pitch stiffness", "pos"),
    "k_h": ("N/m", "plunge stiffness", "pos"),
    "x_a": ("-", "centre of mass behind the elastic axis, in semi-chords", "any"),
    "span": ("m", "wing span", "pos"),
}

AERO_MODELS = ("quasi-steady", "unsteady")


def _check_number(key: str, value: Any, unit: str, rule: str) -> float:
    """Return ``value`` as float or raise ParameterError naming key, value and unit."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ParameterError(
            f"{key} = {value!r}: expected a number in {unit}, got {type(value).__name__}."
        )
    v = float(value)
    if not math.isfinite(v):
        raise ParameterError(f"{key} = {v} {unit}: must be a finite number.")
    if rule == "pos" and v <= 0.0:
        raise ParameterError(f"{key} = {v} {unit}: must be positive.")
    if rule == "nonneg" and v < 0.0:
        raise ParameterError(f"{key} = {v} {unit}: must not be negative.")
    return v


@dataclass(frozen=True)
class RigParameters:
    """Linear rig, aerodynamic model choice and named effects (SI units).

    Attributes
    ----------
    b : semi-chord (m). a : elastic axis behind mid-chord (semi-chords, |a| < 1).
    rho : air density (kg/m^3). m_w : wing mass (kg). m_T : total plunging mass (kg).
    I_a : pitch inertia (kg m^2). c_a : pitch damping (kg m^2/s). c_h : plunge damping (kg/s).
    k_a0 : linear pitch stiffness (N m/rad). k_h : plunge stiffness (N/m).
    x_a : centre of mass behind the elastic axis (semi-chords). span : span (m).
    aero : "quasi-steady" or "unsteady". indicial : Wagner-function coefficients c0..c4.
    effects : mapping effect name -> {parameter: value}, see effects.py.
    """

    b: float
    a: float
    rho: float
    m_w: float
    m_T: float
    I_a: float
    c_a: float
    c_h: float
    k_a0: float
    k_h: float
    x_a: float
    span: float = 1.0
    aero: str = "unsteady"
    indicial_name: str = "jones"
    indicial: tuple[float, float, float, float, float] = (1.0, 0.165, 0.0455, 0.335, 0.3)
    effects: Mapping[str, Mapping[str, float]] = field(default_factory=dict)
    name: str = "unnamed"

    def __post_init__(self) -> None:
        for key, (unit, _desc, rule) in RIG_FIELDS.items():
            object.__setattr__(self, key, _check_number(f"rig.{key}", getattr(self, key), unit, rule))
        if abs(self.a) >= 1.0:
            raise ParameterError(
                f"rig.a = {self.a} semi-chords: the elastic axis must lie on the chord, |a| < 1."
            )
        if self.m_w > self.m_T:
            raise ParameterError(
                f"rig.m_w = {self.m_w} kg exceeds rig.m_T = {self.m_T} kg: the wing is part of "
                "the plunging mass."
            )
        static = self.m_w * (self.x_a * self.b) ** 2
        if self.I_a < static:
            raise ParameterError(
                f"rig.I_a = {self.I_a} kg m^2 is below m_w (x_a b)^2 = {static:.6g} kg m^2: "
                "the inertia about the elastic axis cannot be less than its point-mass part."
            )
        if self.aero not in AERO_MODELS:
            raise ParameterError(
                f"aerodynamics.model = {self.aero!r}: expected one of {', '.join(AERO_MODELS)}."
            )
        if len(self.indicial) != 5:
            raise ParameterError(
                f"aerodynamics.c = {list(self.indicial)!r}: expected five coefficients c0..c4."
            )
        coeffs = tuple(
            _check_number(f"aerodynamics.c[{i}]", c, "-", "nonneg" if i else "pos")
            for i, c in enumerate(self.indicial)
        )
        if coeffs[2] <= 0 or coeffs[4] <= 0:
            raise ParameterError(
                f"aerodynamics.c = {list(coeffs)}: the lag rates c2 and c4 must be positive."
            )
        object.__setattr__(self, "indicial", coeffs)
        # Effects are validated by effects.py (it owns the vocabulary); import here
        # late to avoid a cycle.
        from aeroelastic_twin.physics.effects import validate_effects

        object.__setattr__(self, "effects", validate_effects(self.effects))

    # -- convenience -------------------------------------------------------------------
    def replace(self, **changes: Any) -> "RigParameters":
        """Return a copy with fields changed (validated again)."""
        return dataclasses.replace(self, **changes)

    def with_effect(self, name: str, **params: float) -> "RigParameters":
        """Return a copy with effect ``name`` set to ``params`` (replacing any old one)."""
        effects = {k: dict(v) for k, v in self.effects.items()}
        effects[name] = dict(params)
        return self.replace(effects=effects)

    def without_effect(self, name: str) -> "RigParameters":
        effects = {k: dict(v) for k, v in self.effects.items() if k != name}
        return self.replace(effects=effects)

    def to_dict(self) -> dict[str, Any]:
        """The YAML layout of this record (inverse of :func:`parameters_from_dict`)."""
        return {
            "name": self.name,
            "rig": {k: getattr(self, k) for k in RIG_FIELDS},
            "aerodynamics": {
                "model": self.aero,
                "indicial": self.indicial_name,
                "c": list(self.indicial),
            },
            "effects": {k: dict(v) for k, v in self.effects.items()},
        }


def parameters_from_dict(data: Any, source: str = "configuration") -> RigParameters:
    """Build RigParameters from the YAML layout; unknown or missing keys are refused."""
    from aeroelastic_twin.physics.aerodynamics import INDICIAL

    if not isinstance(data, Mapping):
        raise ConfigFileError(f"{source}: expected a mapping at the top level, got {type(data).__name__}.")
    allowed_top = {"name", "description", "rig", "aerodynamics", "effects"}
    unknown = set(data) - allowed_top
    if unknown:
        raise ConfigFileError(
            f"{source}: unknown top-level key(s) {sorted(unknown)}; allowed: {sorted(allowed_top)}."
        )
    rig = data.get("rig")
    if not isinstance(rig, Mapping):
        raise ConfigFileError(f"{source}: missing 'rig' mapping with keys {list(RIG_FIELDS)}.")
    unknown = set(rig) - set(RIG_FIELDS)
    if unknown:
        raise ParameterError(
            f"{source}: unknown rig key(s) {sorted(unknown)}; allowed: {list(RIG_FIELDS)}."
        )
    missing = [k for k in RIG_FIELDS if k not in rig and k != "span"]
    if missing:
        units = ", ".join(f"{k} ({RIG_FIELDS[k][0]})" for k in missing)
        raise ParameterError(f"{source}: missing rig key(s): {units}.")
    aero = data.get("aerodynamics", {}) or {}
    if not isinstance(aero, Mapping):
        raise ConfigFileError(f"{source}: 'aerodynamics' must be a mapping.")
    unknown = set(aero) - {"model", "indicial", "c"}
    if unknown:
        raise ParameterError(
            f"{source}: unknown aerodynamics key(s) {sorted(unknown)}; allowed: model, indicial, c."
        )
    indicial_name = aero.get("indicial", "jones")
    if "c" in aero:
        coeffs = aero["c"]
        if not isinstance(coeffs, (list, tuple)):
            raise ParameterError(f"aerodynamics.c = {coeffs!r}: expected a list of five numbers.")
        coeffs = tuple(coeffs)
    else:
        if indicial_name not in INDICIAL:
            raise ParameterError(
                f"aerodynamics.indicial = {indicial_name!r}: unknown; known: {sorted(INDICIAL)}."
            )
        coeffs = INDICIAL[indicial_name]
    effects = data.get("effects", {}) or {}
    if not isinstance(effects, Mapping):
        raise ConfigFileError(f"{source}: 'effects' must be a mapping of effect name to parameters.")
    name = data.get("name", Path(source).stem if source != "configuration" else "unnamed")
    return RigParameters(
        **{k: rig[k] for k in rig},
        aero=aero.get("model", "unsteady"),
        indicial_name=str(indicial_name),
        indicial=coeffs,
        effects=effects,
        name=str(name),
    )


def load_parameters(path: str | Path) -> RigParameters:
    """Read a rig YAML file (safe_load) into RigParameters.

    A bare file name such as ``abdelkefi2013.yaml`` is looked up in the shipped configs.
    """
    p = Path(path)
    if not p.exists():
        try:
            from aeroelastic_twin.resources import config_path

            p = config_path(str(path))
        except ImportError as exc:
            raise ConfigFileError(f"config file {str(path)!r} not found: {exc}") from exc
        except FileNotFoundError as exc:  # its message names the file and every place looked
            raise ConfigFileError(str(exc)) from exc
    try:
        text = p.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:  # a folder, no permission, binary bytes
        raise ConfigFileError(f"cannot read config file {p}: {exc}") from exc
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise ConfigFileError(f"{p}: not valid YAML: {exc}") from exc
    return parameters_from_dict(data, source=str(p))


def save_parameters(params: RigParameters, path: str | Path, *, overwrite: bool = False) -> Path:
    """Write ``params`` as YAML; refuses to overwrite unless asked."""
    p = Path(path)
    if p.exists() and not overwrite:
        raise FileExistsError(f"{p} exists; refusing to overwrite it.")
    p.write_text(yaml.safe_dump(params.to_dict(), sort_keys=False))
    return p
