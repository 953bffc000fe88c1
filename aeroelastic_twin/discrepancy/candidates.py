"""Candidate explanations of a discrepancy, each with its fit scale and plausible range.

Three families, all named by vocabulary words (docs/discrepancy.md):

* a **missing effect**: an entry of physics/effects.py that the model lacks, fitted from
  zero; its scale and plausible range come from the effect's spec
  (``EffectParam.fit_bounds``);
* a **wrong coefficient** of an effect the model already has: the same name, its
  parameter refitted as a multiple of the present value, plausible from 1 % to 10 times
  it (a stiffness or gap that changes sign is not plausible);
* a **linear-parameter error** of the rig (:data:`PARAMETER_ERRORS`): ``pitch_stiffness_error``
  (k_a0), ``plunge_stiffness_error`` (k_h), ``static_imbalance_error`` (x_a) and
  ``aerodynamic_lift_slope_error`` (the circulatory lift slope 2 pi, unsteady model),
  each plausible within +-50 % of the nominal value;

plus the model choice ``unsteady_aerodynamics`` when the baseline is quasi-steady.
A fit is bounded by the plausible range; a fitted parameter that ends on a bound means
the data want an implausible value, so the candidate is not named (:func:`is_plausible`).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from aeroelastic_twin.discrepancy.features import Feature
from aeroelastic_twin.physics.effects import EFFECTS
from aeroelastic_twin.physics.parameters import RigParameters

NONE = "none"
UNEXPLAINED = "unexplained"
#: The model agrees within noise, but the data could not have shown an effect of a size that
#: matters (detectability.py): neither `none` nor a name is supported.
UNDETERMINED = "undetermined"
UNSTEADY = "unsteady_aerodynamics"
#: Pairs always tried when one of their members is among the best singles: the paper's
#: and the Bristol rig's polynomial pitch spring needs both terms.
PHYSICAL_PAIRS = (("pitch_quadratic_stiffness", "pitch_cubic_stiffness"),)
#: Effects whose sign LCO amplitudes cannot show: the model is invariant under
#: (h, alpha, k_a1) -> -(h, alpha, k_a1), so a branch-only grid screens k_a1 > 0 alone
#: and the sign is taken from the mean-pitch drift (diagnose._quadratic_sign_from_mean).
SIGN_SYMMETRIC = ("pitch_quadratic_stiffness",)
#: Kinds of effect that cannot make an isolated limit cycle (linear changes).
LINEAR_KINDS = ("linear_damping", "sensor")
#: Plausible range of a present coefficient, in multiples of its present value.
PRESENT_RANGE = (0.01, 10.0)
#: A fitted parameter within this many fit scales (1 %) of a bound is "on" it: the fit
#: stopped there because the data want a value beyond the plausible range.
BOUND_TOLERANCE = 0.01


@dataclass(frozen=True)
class LinearError:
    """A linear-parameter error: name, parameter, unit, the rig quantity it changes.

    relative_limit : plausible |change| as a fraction of the nominal value (-).
    """

    name: str
    param: str
    unit: str
    field: str
    description: str
    relative_limit: float = 0.5


PARAMETER_ERRORS = {
    e.name: e for e in (
        LinearError("pitch_stiffness_error", "dk_a0", "N m/rad", "k_a0", "k_a0 -> k_a0 + dk_a0"),
        LinearError("plunge_stiffness_error", "dk_h", "N/m", "k_h", "k_h -> k_h + dk_h"),
        LinearError("static_imbalance_error", "dx_a", "-", "x_a",
                       "x_a -> x_a + dx_a (semi-chords)"),
        LinearError("aerodynamic_lift_slope_error", "d_rel", "-", "lift_slope",
                       "circulatory lift slope 2 pi -> 2 pi (1 + d_rel)"),
    )
}
#: Every name a diagnosis may return.
NAMES = (NONE, UNEXPLAINED, UNDETERMINED, UNSTEADY) + tuple(EFFECTS) + tuple(PARAMETER_ERRORS)


def _nominal(base: RigParameters, field: str) -> float:
    if field == "lift_slope":
        return 1.0  # relative change of the lift slope
    if field == "x_a":
        return max(abs(base.x_a), 0.1)  # x_a may be ~0: a tenth of a semi-chord is typical
    return float(getattr(base, field))


def apply_parameter_error(base: RigParameters, name: str, value: float) -> RigParameters:
    """``base`` with linear-parameter error ``name`` of ``value`` (SI) applied."""
    err = PARAMETER_ERRORS[name]
    if err.field == "lift_slope":
        # The circulatory loads scale with 2 pi phi(tau); phi = c0 - c1 e^.. - c3 e^..
        # scaled by (1 + d_rel) scales every circulatory term and none of the apparent mass.
        c0, c1, c2, c3, c4 = base.indicial
        f = 1.0 + value
        return base.replace(indicial=(c0 * f, c1 * f, c2, c3 * f, c4), indicial_name="fitted")
    return base.replace(**{err.field: getattr(base, err.field) + value})


@dataclass(frozen=True)
class Candidate:
    """A candidate explanation: one or two effects, errors or the unsteady model choice.

    keys : ((name, parameter), ...) fitted, in units of ``scales`` (SI / scale).
    lower, upper : plausible range = fit bounds of the scaled parameters.
    start : scaled parameters of "no change" (0 for a new effect, 1 for a present one).
    family : per key, 'effect', 'present' or 'parameter'.
    """

    name: str
    effects: tuple[str, ...]
    keys: tuple[tuple[str, str], ...]
    scales: tuple[float, ...]
    lower: tuple[float, ...]
    upper: tuple[float, ...]
    start: tuple[float, ...] = ()
    family: tuple[str, ...] = ()

    @property
    def n_params(self) -> int:
        return len(self.keys)

    def apply(self, base: RigParameters, theta: np.ndarray | None = None) -> RigParameters:
        """The baseline with this candidate at scaled parameters ``theta``."""
        p = base.replace(aero="unsteady") if UNSTEADY in self.effects else base
        theta = np.zeros(0) if theta is None else np.asarray(theta, dtype=float)
        per_effect: dict[str, dict[str, float]] = {}
        for (name, key), s, th in zip(self.keys, self.scales, theta):
            if name in PARAMETER_ERRORS:
                p = apply_parameter_error(p, name, float(th * s))
            else:
                per_effect.setdefault(name, {})[key] = float(th * s)
        for eff, kw in per_effect.items():
            p = p.with_effect(eff, **kw)
        return p

    def physical(self, theta: np.ndarray) -> dict[str, dict[str, float]]:
        """{name: {parameter: SI value}} at scaled ``theta``."""
        out: dict[str, dict[str, float]] = {}
        for (name, key), s, th in zip(self.keys, self.scales, theta):
            out.setdefault(name, {})[key] = float(th * s)
        return out

    def screening_grid(self) -> list[np.ndarray]:
        """Scaled one-parameter values to screen on when evaluations are cheap."""
        lo, hi = self.lower[0], self.upper[0]
        if self.family[0] == "effect":
            pos = np.geomspace(0.1, 20.0, 12)
            grid = pos if self.keys[0][0] in SIGN_SYMMETRIC else np.concatenate([-pos[::-1], pos])
        elif self.family[0] == "present":
            grid = np.geomspace(lo, hi, 13)
        else:
            grid = np.linspace(lo, hi, 13)
        return [np.array([g]) for g in grid if lo <= g <= hi]


def reference_amplitudes(measured: dict[str, Feature]) -> tuple[float, float]:
    """Largest measured plunge (m) and pitch (rad) amplitudes, for the fit scales."""
    amp = {"h": 0.0, "alpha": 0.0}
    for f in measured.values():
        if f.kind in ("amplitude", "lco_amplitude") and f.signal in amp:
            amp[f.signal] = max(amp[f.signal], f.value)
    return amp["h"] or 0.01, amp["alpha"] or 0.05


def _new_effect(name: str, base: RigParameters, h_ref: float, a_ref: float) -> Candidate:
    (key, spec), = EFFECTS[name].params.items()
    s, lo, hi = spec.fit_bounds(base, h_ref, a_ref)
    return Candidate(name, (name,), ((name, key),), (s,), (lo,), (hi,), (0.0,), ("effect",))


def _present_effect(name: str, base: RigParameters, h_ref: float, a_ref: float) -> Candidate:
    (key, spec), = EFFECTS[name].params.items()
    value = float(base.effects[name][key])
    if value == 0.0:  # a present zero says nothing about the scale: fit as a new effect
        s, lo, hi = spec.fit_bounds(base, h_ref, a_ref)
        return Candidate(name, (name,), ((name, key),), (s,), (lo,), (hi,), (0.0,), ("present",))
    return Candidate(name, (name,), ((name, key),), (value,), (PRESENT_RANGE[0],), (PRESENT_RANGE[1],),
                     (1.0,), ("present",))


def _parameter_error(name: str, base: RigParameters) -> Candidate:
    err = PARAMETER_ERRORS[name]
    s = 0.05 * _nominal(base, err.field)  # steps of 5 % of the nominal value
    lim = err.relative_limit / 0.05
    return Candidate(name, (name,), ((name, err.param),), (s,), (-lim,), (lim,), (0.0,), ("parameter",))


def single_candidates(base: RigParameters, measured: dict[str, Feature]) -> list[Candidate]:
    """Every single candidate for ``base``: new effects, present coefficients, errors."""
    h_ref, a_ref = reference_amplitudes(measured)
    out = []
    for name in EFFECTS:
        make = _present_effect if name in base.effects else _new_effect
        out.append(make(name, base, h_ref, a_ref))
    for name in PARAMETER_ERRORS:
        if name == "aerodynamic_lift_slope_error" and base.aero != "unsteady":
            continue  # the quasi-steady model has no indicial coefficients to scale
        out.append(_parameter_error(name, base))
    if base.aero == "quasi-steady":
        out.append(Candidate(UNSTEADY, (UNSTEADY,), (), (), (), ()))
    return out


def pair_candidate(a: Candidate, b: Candidate) -> Candidate:
    """Two candidates fitted together, named ``a+b``."""
    return Candidate(f"{a.name}+{b.name}", a.effects + b.effects, a.keys + b.keys, a.scales + b.scales,
                     a.lower + b.lower, a.upper + b.upper, a.start + b.start, a.family + b.family)


def candidate_by_name(name: str, singles: dict[str, Candidate]) -> Candidate:
    """A single or pair candidate from its name."""
    if name in singles:
        return singles[name]
    return pair_candidate(*[singles[n] for n in name.split("+")])


def is_plausible(cand: Candidate, theta: np.ndarray) -> tuple[bool, str]:
    """(plausible, why not): every fitted parameter strictly inside its plausible range."""
    for (name, key), lo, hi, th in zip(cand.keys, cand.lower, cand.upper, np.asarray(theta, dtype=float)):
        if not math.isfinite(th) or th <= lo + BOUND_TOLERANCE or th >= hi - BOUND_TOLERANCE:
            return False, (f"{name}.{key} ends on the bound of its plausible range "
                           f"[{lo:.3g}, {hi:.3g}] x {_unit_scale(cand, name, key):.3g}")
    return True, ""


def _unit_scale(cand: Candidate, name: str, key: str) -> float:
    return cand.scales[cand.keys.index((name, key))]
