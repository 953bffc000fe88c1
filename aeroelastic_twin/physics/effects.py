"""Named physical effects added to the linear rig: one spec per effect, read by every consumer.

``EFFECTS`` (alias ``VOCABULARY``) maps an effect name to its :class:`EffectSpec`. The
spec is the only place an effect is described; the model, the compiled integrator kernel,
config validation and the discrepancy workflow all read it, so adding an effect is one
entry here plus its tests.

Spec API
--------
``EffectSpec``
    ``name``, ``kind``, ``description``, ``params`` (dict name -> :class:`EffectParam`),
    ``row`` (0: plunge equation, 1: pitch equation, None for sensor effects),
    ``force`` (numpy), ``kernel`` (scalar expression string), ``smooth``.

    * kind ``"restoring"`` / ``"dissipative"``: a generalized force G on the left-hand
      side of equation ``row`` (plunge force F_h in N or pitch moment M_a in N m).
      ``force(h, h_dot, alpha, alpha_dot, rig, **params)`` evaluates it on arrays, where
      ``rig`` is a :class:`LinearRig` (k_h in N/m, k_a0 in N m/rad). ``kernel`` is the
      same force as ONE Python expression in ``h, h_dot, alpha, alpha_dot, k_h, k_a0``, the
      effect's parameter names and ``min, max, abs, tanh``; the integrator compiles it.
      ``smooth`` is False for forces that are not analytic at rest (the Hopf normal form
      refuses those).
    * kind ``"linear_damping"``: the single parameter is added to the structural damping
      of equation ``row`` (flutter analysis sees it).
    * kind ``"sensor"``: acts on measurements only (the pitch encoder offset).

``EffectParam``
    ``name``, ``unit``, ``description``; validation bounds ``lower``/``upper`` (SI, with
    ``open_lower`` for strict positivity); ``default``: the value at which the effect does
    nothing (the compiled kernel runs every effect, inactive ones at their default);
    for the discrepancy workflow ``fit_scale(rig, h_ref, a_ref)`` (a typical SI magnitude
    from the rig and the measured amplitudes h_ref in m, a_ref in rad) and ``fit_range``
    (plausible range in multiples of that scale). ``fit_bounds(rig, h_ref, a_ref)``
    returns (scale, lo, hi) with the range also kept inside the validation bounds and, for
    damping errors, above -95 % of the rig's damping.

The name ``unsteady_aerodynamics`` is a model choice (RigParameters.aero), not an entry
here; ``none`` means no effect.
"""
from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from aeroelastic_twin.errors import ParameterError

# Coulomb friction sign(alpha') is smoothed as tanh(alpha'/COULOMB_SMOOTHING_RAD_S)
# so that fixed-step integrators stay accurate; 0.01 rad/s is far below LCO pitch rates.
COULOMB_SMOOTHING_RAD_S = 0.01

#: Rows of the generalized force: plunge equation, pitch equation.
PLUNGE_ROW, PITCH_ROW = 0, 1
#: Variables a kernel expression may use besides its own parameters.
KERNEL_VARIABLES = ("h", "h_dot", "alpha", "alpha_dot", "k_h", "k_a0")


@dataclass(frozen=True)
class LinearRig:
    """The linear stiffnesses some effects need: k_h (N/m), k_a0 (N m/rad)."""

    k_h: float
    k_a0: float


@dataclass(frozen=True)
class EffectParam:
    """One parameter of an effect: unit, validation bounds, neutral value, fit scale."""

    name: str
    unit: str
    description: str
    fit_scale: Callable[[Any, float, float], float]
    lower: float = -math.inf
    upper: float = math.inf
    open_lower: bool = False
    default: float = 0.0
    fit_range: tuple[float, float] = (-30.0, 30.0)
    damping_of: str | None = None   # "c_a"/"c_h": keep c + value > 0 in fits

    def check(self, field_name: str, value: Any) -> float:
        """The value as float, or ParameterError naming the field, value and unit."""
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ParameterError(f"{field_name} = {value!r}: expected a number in {self.unit}.")
        v = float(value)
        if not math.isfinite(v):
            raise ParameterError(f"{field_name} = {v} {self.unit}: must be a finite number.")
        if v < self.lower or (self.open_lower and v == self.lower) or v > self.upper:
            if self.open_lower and self.lower == 0.0 and self.upper == math.inf:
                raise ParameterError(f"{field_name} = {v} {self.unit}: must be positive.")
            lo = "(" if self.open_lower else "["
            raise ParameterError(f"{field_name} = {v} {self.unit}: must lie in "
                                 f"{lo}{self.lower}, {self.upper}] {self.unit}.")
        return v

    def fit_bounds(self, rig: Any, h_ref: float, a_ref: float) -> tuple[float, float, float]:
        """(scale in SI, lo, hi in multiples of scale) for a least-squares fit."""
        s = float(self.fit_scale(rig, h_ref, a_ref))
        lo, hi = self.fit_range
        if self.lower > -math.inf:
            lo = max(lo, self.lower / s)
        if self.damping_of is not None:
            lo = max(lo, -0.95 * getattr(rig, self.damping_of) / s)
        return s, lo, hi


@dataclass(frozen=True)
class EffectSpec:
    """One effect: parameters, where it acts, its force (numpy and kernel expression)."""

    name: str
    kind: str  # "restoring", "dissipative", "linear_damping", "sensor"
    description: str
    params: dict[str, EffectParam]
    row: int | None = None
    force: Callable[..., np.ndarray] | None = None
    kernel: str | None = None
    smooth: bool = True

    @property
    def is_force(self) -> bool:
        """True for effects that add a generalized force (restoring or dissipative)."""
        return self.kind in ("restoring", "dissipative")


def _param(name, unit, description, fit_scale, positive=False, **kw) -> EffectParam:
    if positive:
        kw.setdefault("lower", 0.0)
        kw.setdefault("open_lower", True)
        kw.setdefault("fit_range", (1e-3, 30.0))
    return EffectParam(name, unit, description, fit_scale, **kw)


def _entries(*specs: EffectSpec) -> dict[str, EffectSpec]:
    return {s.name: s for s in specs}


# Fit scales: about a tenth of the linear spring force (moment) at the measured amplitude.
EFFECTS: dict[str, EffectSpec] = _entries(
    EffectSpec(
        "pitch_quadratic_stiffness", "restoring", "pitch moment + k_a1 alpha^2",
        {"k_a1": _param("k_a1", "N m/rad^2", "quadratic pitch stiffness",
                        lambda r, h, a: 0.1 * r.k_a0 / a)},
        PITCH_ROW, lambda h, hd, a, ad, rig, k_a1: k_a1 * a * a, "k_a1*alpha*alpha"),
    EffectSpec(
        "pitch_cubic_stiffness", "restoring", "pitch moment + k_a2 alpha^3",
        {"k_a2": _param("k_a2", "N m/rad^3", "cubic pitch stiffness",
                        lambda r, h, a: 0.1 * r.k_a0 / a ** 2)},
        PITCH_ROW, lambda h, hd, a, ad, rig, k_a2: k_a2 * a * a * a, "k_a2*alpha*alpha*alpha"),
    EffectSpec(
        "pitch_freeplay", "restoring",
        "no pitch spring moment for |alpha| < delta; k_a0 (alpha -+ delta) outside",
        {"delta": _param("delta", "rad", "half-width of the free-play gap",
                         lambda r, h, a: 0.1 * a, positive=True)},
        # the linear spring acts on (alpha -+ delta) outside the gap: subtract k_a0 clip(alpha)
        PITCH_ROW, lambda h, hd, a, ad, rig, delta: -rig.k_a0 * np.clip(a, -delta, delta),
        "-k_a0*max(-delta, min(delta, alpha))", smooth=False),
    EffectSpec(
        "pitch_coulomb_friction", "dissipative", "pitch moment + M_f sign(alpha') (smoothed)",
        {"M_f": _param("M_f", "N m", "dry-friction moment",
                       lambda r, h, a: 0.01 * r.k_a0 * a, positive=True)},
        PITCH_ROW, lambda h, hd, a, ad, rig, M_f: M_f * np.tanh(ad / COULOMB_SMOOTHING_RAD_S),
        f"M_f*tanh(alpha_dot*{1.0 / COULOMB_SMOOTHING_RAD_S!r})", smooth=False),
    EffectSpec(
        "plunge_cubic_stiffness", "restoring", "plunge force + k_h3 h^3",
        {"k_h3": _param("k_h3", "N/m^3", "cubic plunge stiffness",
                        lambda r, h, a: 0.1 * r.k_h / h ** 2)},
        PLUNGE_ROW, lambda h, hd, a, ad, rig, k_h3: k_h3 * h * h * h, "k_h3*h*h*h"),
    EffectSpec(
        "plunge_freeplay", "restoring",
        "no plunge spring force for |h| < gap; k_h (h -+ gap) outside",
        {"gap": _param("gap", "m", "half-width of the plunge free-play gap",
                       lambda r, h, a: 0.1 * h, positive=True)},
        PLUNGE_ROW, lambda h, hd, a, ad, rig, gap: -rig.k_h * np.clip(h, -gap, gap),
        "-k_h*max(-gap, min(gap, h))", smooth=False),
    EffectSpec(
        "pitch_damping_error", "linear_damping", "c_a -> c_a + dc_a",
        {"dc_a": _param("dc_a", "kg m^2/s", "error in pitch damping",
                        lambda r, h, a: max(0.2 * r.c_a, 0.02 * r.I_a * math.sqrt(r.k_a0 / r.I_a)),
                        damping_of="c_a")},
        PITCH_ROW),
    EffectSpec(
        "plunge_damping_error", "linear_damping", "c_h -> c_h + dc_h",
        {"dc_h": _param("dc_h", "kg/s", "error in plunge damping",
                        lambda r, h, a: max(0.2 * r.c_h, 0.02 * r.m_T * math.sqrt(r.k_h / r.m_T)),
                        damping_of="c_h")},
        PLUNGE_ROW),
    EffectSpec(
        "pitch_sensor_offset", "sensor", "measured alpha = alpha + offset",
        {"offset": _param("offset", "rad", "constant offset of the pitch encoder",
                          lambda r, h, a: 0.1 * a)},
        PITCH_ROW),
)



def _check_registry() -> None:
    """Fail at import if an entry is incomplete (a programming error, not user input)."""
    for name, spec in EFFECTS.items():
        assert spec.params and all(k == p.name for k, p in spec.params.items()), name
        assert not set(spec.params) & set(KERNEL_VARIABLES), name
        if spec.is_force or spec.kind in ("linear_damping", "sensor"):
            assert spec.row in (PLUNGE_ROW, PITCH_ROW), name
        if spec.is_force:
            assert spec.force is not None and spec.kernel, name
        else:
            assert len(spec.params) == 1, name


_check_registry()

#: The historical name of the registry.
VOCABULARY = EFFECTS
#: Effects that add a generalized force, in registry order (the kernel's parameter order).
FORCE_EFFECTS: tuple[str, ...] = tuple(n for n, s in EFFECTS.items() if s.is_force)

# Names a discrepancy search may return besides the vocabulary above.
MODEL_CHOICE_EFFECTS = ("unsteady_aerodynamics",)
ALL_EFFECT_NAMES = tuple(EFFECTS) + MODEL_CHOICE_EFFECTS


def validate_effects(effects: Any) -> dict[str, dict[str, float]]:
    """Check an effects mapping against the registry; return plain float dicts."""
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
        if name not in EFFECTS:
            raise ParameterError(f"effects.{name}: unknown effect; known: {', '.join(EFFECTS)}.")
        spec = EFFECTS[name]
        if not isinstance(params, Mapping):
            raise ParameterError(f"effects.{name} = {params!r}: expected a mapping of {list(spec.params)}.")
        if set(params) != set(spec.params):
            want = ", ".join(f"{k} ({p.unit})" for k, p in spec.params.items())
            raise ParameterError(f"effects.{name}: expected exactly {want}; got {sorted(params)}.")
        out[name] = {k: spec.params[k].check(f"effects.{name}.{k}", v) for k, v in params.items()}
    return out


def _single_value(effects: Mapping[str, Mapping[str, float]], kind: str, row: int) -> float:
    """Sum of the single parameters of the given effects of ``kind`` acting on ``row``."""
    total = 0.0
    for name, values in effects.items():
        spec = EFFECTS.get(name)
        if spec is not None and spec.kind == kind and spec.row == row:
            total += sum(float(v) for v in values.values())
    return total


def linear_damping_delta(effects: Mapping[str, Mapping[str, float]]) -> tuple[float, float]:
    """(dc_h in kg/s, dc_a in kg m^2/s) added to the structural damping."""
    return (_single_value(effects, "linear_damping", PLUNGE_ROW),
            _single_value(effects, "linear_damping", PITCH_ROW))


def pitch_sensor_offset(effects: Mapping[str, Mapping[str, float]]) -> float:
    """Constant pitch-encoder offset (rad)."""
    return _single_value(effects, "sensor", PITCH_ROW)


def kernel_parameter_layout() -> tuple[tuple[str, str], ...]:
    """(effect, parameter) pairs in the order of the kernel's parameter vector."""
    return tuple((e, k) for e in FORCE_EFFECTS for k in EFFECTS[e].params)


class StructuralNonlinearity:
    """Generalized nonlinear forces G(h, h', alpha, alpha') = (F_h in N, M_a in N m).

    Built once from the effects mapping and the linear stiffnesses (free-play needs
    them); evaluation is vectorised over any array shape. Every force comes from the
    registry's ``EffectSpec.force``.
    """

    def __init__(self, effects: Mapping[str, Mapping[str, float]], k_a0: float, k_h: float = 0.0):
        self.effects = {n: dict(v) for n, v in effects.items()}
        self.rig = LinearRig(k_h=float(k_h), k_a0=float(k_a0))
        self.k_a0 = float(k_a0)
        self._terms = [(EFFECTS[n], v) for n, v in self.effects.items() if EFFECTS[n].is_force]
        self.rows = tuple(sorted({s.row for s, _ in self._terms}))
        self.active = bool(self._terms)
        self.non_smooth_effects = tuple(s.name for s, _ in self._terms if not s.smooth)
        self.polynomial_only = not self.non_smooth_effects
        # the kernel's parameter vector: every force effect, absent ones at their default
        self.kernel_parameters = np.array(
            [self.effects.get(e, {}).get(k, EFFECTS[e].params[k].default)
             for e, k in kernel_parameter_layout()], dtype=float)

    def value(self, effect: str, param: str) -> float:
        """A parameter's value, or its neutral default when the effect is absent."""
        return float(self.effects.get(effect, {}).get(param, EFFECTS[effect].params[param].default))

    # Named accessors kept for the normal form and continuation (smooth polynomial terms).
    k_a1 = property(lambda self: self.value("pitch_quadratic_stiffness", "k_a1"))
    k_a2 = property(lambda self: self.value("pitch_cubic_stiffness", "k_a2"))
    k_h3 = property(lambda self: self.value("plunge_cubic_stiffness", "k_h3"))
    freeplay = property(lambda self: self.value("pitch_freeplay", "delta"))
    M_f = property(lambda self: self.value("pitch_coulomb_friction", "M_f"))

    def row_force(self, row: int, h, h_dot, alpha, alpha_dot) -> np.ndarray:
        """Sum of the effects' forces on equation ``row`` (N or N m)."""
        out = np.zeros(np.broadcast(h, h_dot, alpha, alpha_dot).shape)
        for spec, values in self._terms:
            if spec.row == row:
                out = out + spec.force(h, h_dot, alpha, alpha_dot, self.rig, **values)
        return out

    def pitch_moment(self, alpha: np.ndarray, alpha_dot: np.ndarray, h=0.0, h_dot=0.0) -> np.ndarray:
        return self.row_force(PITCH_ROW, h, h_dot, alpha, alpha_dot)

    def plunge_force(self, h: np.ndarray, h_dot=0.0, alpha=0.0, alpha_dot=0.0) -> np.ndarray:
        return self.row_force(PLUNGE_ROW, h, h_dot, alpha, alpha_dot)

    def __call__(self, h, h_dot, alpha, alpha_dot) -> tuple[np.ndarray, np.ndarray]:
        return (self.row_force(PLUNGE_ROW, h, h_dot, alpha, alpha_dot),
                self.row_force(PITCH_ROW, h, h_dot, alpha, alpha_dot))


def kernel_source() -> str:
    """Source of ``forces(h, h_dot, alpha, alpha_dot, k_h, k_a0, P) -> (F_h, M_a)``.

    Every force effect's kernel expression, with its parameters read from the vector P
    in :func:`kernel_parameter_layout` order; the integrator compiles it. An effect whose
    parameters all sit at their neutral defaults is skipped (saves e.g. the tanh).
    """
    lines = ["def forces(h, h_dot, alpha, alpha_dot, k_h, k_a0, P):",
             "    F0 = 0.0", "    F1 = 0.0"]
    index = 0
    for name in FORCE_EFFECTS:
        spec = EFFECTS[name]
        active = []
        for key, param in spec.params.items():
            lines.append(f"    {key} = P[{index}]")
            active.append(f"{key} != {param.default!r}")
            index += 1
        lines.append(f"    if {' or '.join(active)}:  # {name}")
        lines.append(f"        F{spec.row} += {spec.kernel}")
    lines.append("    return F0, F1")
    return "\n".join(lines)
