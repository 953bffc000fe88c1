"""Named physical effects added to the linear rig: the candidate-effect vocabulary.

Each effect is a small record of parameters with units. Restoring and dissipative
effects add generalized forces G(h, h', alpha, alpha') to the left-hand side of the
structural equations (plunge row, pitch row), so the assembly and the integrators never
change when an effect is added. Damping errors change the linear damping matrix (they
are linear, so flutter analysis sees them). Sensor effects act on measurements only.

The name ``unsteady_aerodynamics`` is a model choice (RigParameters.aero), not an entry
here; ``none`` means no effect.
"""
from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from aeroelastic_twin.errors import ParameterError

# Coulomb friction sign(alpha') is smoothed as tanh(alpha'/COULOMB_SMOOTHING_RAD_S)
# so that fixed-step integrators stay accurate; 0.01 rad/s is far below LCO pitch rates.
COULOMB_SMOOTHING_RAD_S = 0.01


@dataclass(frozen=True)
class EffectSpec:
    """One vocabulary entry: its parameters as name -> (unit, description, sign rule)."""

    name: str
    params: dict[str, tuple[str, str, str]]
    kind: str  # "restoring", "dissipative", "linear_damping", "sensor"
    description: str


VOCABULARY: dict[str, EffectSpec] = {
    "pitch_quadratic_stiffness": EffectSpec(
        "pitch_quadratic_stiffness", {"k_a1": ("N m/rad^2", "quadratic pitch stiffness", "any")},
        "restoring", "pitch moment + k_a1 alpha^2"),
    "pitch_cubic_stiffness": EffectSpec(
        "pitch_cubic_stiffness", {"k_a2": ("N m/rad^3", "cubic pitch stiffness", "any")},
        "restoring", "pitch moment + k_a2 alpha^3"),
    "pitch_freeplay": EffectSpec(
        "pitch_freeplay", {"delta": ("rad", "half-width of the free-play gap", "pos")},
        "restoring", "no pitch spring moment for |alpha| < delta; k_a0 (alpha -+ delta) outside"),
    "pitch_coulomb_friction": EffectSpec(
        "pitch_coulomb_friction", {"M_f": ("N m", "dry-friction moment", "pos")},
        "dissipative", "pitch moment + M_f sign(alpha') (smoothed)"),
    "plunge_cubic_stiffness": EffectSpec(
        "plunge_cubic_stiffness", {"k_h3": ("N/m^3", "cubic plunge stiffness", "any")},
        "restoring", "plunge force + k_h3 h^3"),
    "pitch_damping_error": EffectSpec(
        "pitch_damping_error", {"dc_a": ("kg m^2/s", "error in pitch damping", "any")},
        "linear_damping", "c_a -> c_a + dc_a"),
    "plunge_damping_error": EffectSpec(
        "plunge_damping_error", {"dc_h": ("kg/s", "error in plunge damping", "any")},
        "linear_damping", "c_h -> c_h + dc_h"),
    "pitch_sensor_offset": EffectSpec(
        "pitch_sensor_offset", {"offset": ("rad", "constant offset of the pitch encoder", "any")},
        "sensor", "measured alpha = alpha + offset"),
}

# Names a discrepancy search may return besides the vocabulary above.
MODEL_CHOICE_EFFECTS = ("unsteady_aerodynamics",)
ALL_EFFECT_NAMES = tuple(VOCABULARY) + MODEL_CHOICE_EFFECTS


def validate_effects(effects: Any) -> dict[str, dict[str, float]]:
    """Check an effects mapping against the vocabulary; return plain float dicts."""
    if effects is None:
        return {}
    if not isinstance(effects, Mapping):
        raise ParameterError(f"effects = {effects!r}: expected a mapping of effect name to parameters.")
    out: dict[str, dict[str, float]] = {}
    for name, params in effects.items():
        if name in MODEL_CHOICE_EFFECTS:
            raise ParameterError(
                f"effects.{name}: this is a model choice; set aerodynamics.model: unsteady instead."
            )
        if name not in VOCABULARY:
            raise ParameterError(
                f"effects.{name}: unknown effect; known: {', '.join(VOCABULARY)}."
            )
        spec = VOCABULARY[name]
        if not isinstance(params, Mapping):
            raise ParameterError(f"effects.{name} = {params!r}: expected a mapping of {list(spec.params)}.")
        unknown = set(params) - set(spec.params)
        missing = set(spec.params) - set(params)
        if unknown or missing:
            want = ", ".join(f"{k} ({u})" for k, (u, _, _) in spec.params.items())
            raise ParameterError(f"effects.{name}: expected exactly {want}; got {sorted(params)}.")
        checked: dict[str, float] = {}
        for key, value in params.items():
            unit, _, rule = spec.params[key]
            field = f"effects.{name}.{key}"
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise ParameterError(f"{field} = {value!r}: expected a number in {unit}.")
            v = float(value)
            if not math.isfinite(v):
                raise ParameterError(f"{field} = {v} {unit}: must be a finite number.")
            if rule == "pos" and v <= 0:
                raise ParameterError(f"{field} = {v} {unit}: must be positive.")
            checked[key] = v
        out[name] = checked
    return out


def linear_damping_delta(effects: Mapping[str, Mapping[str, float]]) -> tuple[float, float]:
    """(dc_h in kg/s, dc_a in kg m^2/s) added to the structural damping."""
    dc_h = effects.get("plunge_damping_error", {}).get("dc_h", 0.0)
    dc_a = effects.get("pitch_damping_error", {}).get("dc_a", 0.0)
    return float(dc_h), float(dc_a)


def pitch_sensor_offset(effects: Mapping[str, Mapping[str, float]]) -> float:
    """Constant pitch-encoder offset (rad)."""
    return float(effects.get("pitch_sensor_offset", {}).get("offset", 0.0))


class StructuralNonlinearity:
    """Generalized nonlinear forces G(h, h', alpha, alpha') = (F_h in N, M_a in N m).

    Built once from the effects mapping plus the linear pitch stiffness (needed by
    free-play); evaluation is vectorised over any array shape.
    """

    def __init__(self, effects: Mapping[str, Mapping[str, float]], k_a0: float):
        self.k_a1 = effects.get("pitch_quadratic_stiffness", {}).get("k_a1", 0.0)
        self.k_a2 = effects.get("pitch_cubic_stiffness", {}).get("k_a2", 0.0)
        self.k_h3 = effects.get("plunge_cubic_stiffness", {}).get("k_h3", 0.0)
        self.freeplay = effects.get("pitch_freeplay", {}).get("delta", 0.0)
        self.M_f = effects.get("pitch_coulomb_friction", {}).get("M_f", 0.0)
        self.k_a0 = k_a0
        self.active = bool(self.k_a1 or self.k_a2 or self.k_h3 or self.freeplay or self.M_f)
        self.polynomial_only = not (self.freeplay or self.M_f)

    def pitch_moment(self, alpha: np.ndarray, alpha_dot: np.ndarray) -> np.ndarray:
        m = (self.k_a1 + self.k_a2 * alpha) * alpha * alpha
        if self.freeplay:
            # spring acts on (alpha -+ delta) outside the gap: subtract k_a0 clip(alpha)
            m = m - self.k_a0 * np.clip(alpha, -self.freeplay, self.freeplay)
        if self.M_f:
            m = m + self.M_f * np.tanh(alpha_dot / COULOMB_SMOOTHING_RAD_S)
        return m

    def plunge_force(self, h: np.ndarray) -> np.ndarray:
        return self.k_h3 * h * h * h

    def __call__(self, h, h_dot, alpha, alpha_dot) -> tuple[np.ndarray, np.ndarray]:
        return self.plunge_force(h), self.pitch_moment(alpha, alpha_dot)
