"""What the diagnosed data could have shown: the smallest detectable change of every candidate.

For each one-parameter candidate (candidates.single_candidates) the sensitivity of the
training z-residuals to its coefficient, J = dz/dtheta, comes from one replay at a probe
(the score test's own replays when it ran, so a named verdict costs nothing extra). The
fitted coefficient's 1-sigma from the feature sigmas is 1 / sqrt(J.J) (noise only: a
misfit of the baseline, which the fits' max(1, chi^2/dof) would add, says nothing about
what the data can resolve), and the **detectable** change is ``DETECT_SIGMA`` = 3 of
those sigmas, in SI units.

Each candidate also gets the change that **matters** (physical scales, docs/discrepancy.md):

* nonlinear forces (pitch/plunge springs, free-play, friction): the smaller of
  - the change that moves the stable LCO pitch amplitude of the model at
    ``LCO_SPEED_FACTOR`` (1.05) U_f by ``LCO_AMPLITUDE_CHANGE`` (X = 10 %), when the model
    has that LCO (harmonic balance, one branch per candidate, ~50 ms);
  - the change of the pitch (plunge) stiffness at the largest amplitude reached by
    ``STIFFNESS_CHANGE`` (Y = 2 %) of k_a0 (k_h): k_a1 A, k_a2 A^2, k_h3 h^2, free-play
    4 delta / (pi A) (describing function); for friction, an equivalent viscous pitch
    damping 4 M_f / (pi omega_f A) at that amplitude (omega_f the flutter frequency) as
    large as the pitch damping change that moves the flutter speed by F (below);
* linear changes (damping errors, k_a0, k_h, x_a, lift slope): the change that moves the
  flutter speed by ``FLUTTER_SPEED_CHANGE`` (F = 2 %);
* the pitch-sensor offset: ``OFFSET_MATTERS_RAD`` (1 mrad, about the encoder zero tolerance).

An effect is **excluded** when its detectable change is at most the change that matters,
or when the change that matters lies outside the candidate's plausible range (such a
change is not plausible). ``none`` needs every candidate excluded; else the verdict is
``undetermined`` (diagnose.py), naming the effects that are not.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from aeroelastic_twin.discrepancy.candidates import PARAMETER_ERRORS, Candidate, _nominal
from aeroelastic_twin.discrepancy.evaluation import PENALTY_Z, residuals
from aeroelastic_twin.discrepancy.fit import Objective, Problem, parallel_map
from aeroelastic_twin.errors import ParameterError, SolverError
from aeroelastic_twin.nonlinear.continuation import amplitude_branch
from aeroelastic_twin.physics.effects import EFFECTS
from aeroelastic_twin.physics.flutter import flutter_speed
from aeroelastic_twin.physics.model import AeroelasticModel
from aeroelastic_twin.physics.parameters import RigParameters

#: Detectable = this many standard deviations of the fitted coefficient.
DETECT_SIGMA = 3.0
#: X: a change of the stable LCO pitch amplitude at LCO_SPEED_FACTOR x U_f that matters (-).
LCO_AMPLITUDE_CHANGE = 0.10
LCO_SPEED_FACTOR = 1.05
#: Y: a change of the pitch (plunge) stiffness at the largest amplitude reached that matters (-).
STIFFNESS_CHANGE = 0.02
#: F: a change of the flutter speed that matters (-).
FLUTTER_SPEED_CHANGE = 0.02
#: A pitch-sensor offset that matters (rad).
OFFSET_MATTERS_RAD = 1.0e-3
#: First-harmonic pitch amplitudes of the LCO branch used for the X criterion (rad).
_BRANCH_AMPLITUDES = np.geomspace(1e-4, 0.6, 64)


@dataclass(frozen=True)
class Detectability:
    """What the data could have shown about one candidate (SI units of ``param``).

    model_value : the model's present value (0 for a missing effect or an error).
    sigma : 1-sigma of the fitted change from the sensitivity; detectable : DETECT_SIGMA x
    sigma (inf: the features do not depend on it). matters : the change that matters,
    by ``criterion``. plausible : largest plausible |change| (the fit bounds).
    excluded : detectable <= matters, or matters beyond the plausible range.
    relative : detectable / reference (reference: the model's value when it has one,
    else the change that matters).
    """

    name: str
    param: str
    unit: str
    model_value: float
    sigma: float
    detectable: float
    matters: float
    criterion: str
    plausible: float
    excluded: bool
    relative: float
    reference: str
    note: str = ""

    def to_dict(self) -> dict[str, Any]:
        return {k: getattr(self, k) for k in (
            "name", "param", "unit", "model_value", "sigma", "detectable", "matters", "criterion",
            "plausible", "excluded", "relative", "reference", "note")}

    def text(self) -> str:
        """One line: name, detectable vs matters."""
        rel = f" ({100 * self.relative:.0f} % of {self.reference})" if math.isfinite(self.relative) else ""
        verdict = "excluded" if self.excluded else "NOT excluded"
        return (f"{self.name}.{self.param}: detectable {_g(self.detectable)} {self.unit}{rel}; matters "
                f"{_g(self.matters)} {self.unit} ({self.criterion}): {verdict}")


def _g(v: float) -> str:
    return f"{v:.3g}" if math.isfinite(v) else "inf"


@dataclass(frozen=True)
class _Context:
    """Physical scales of the baseline and the data, computed once per diagnosis."""

    U_f: float          # linear flutter speed (m/s), NaN when none
    w_f: float          # flutter frequency (rad/s), NaN when none
    dc_a: float         # pitch damping change that moves U_f by FLUTTER_SPEED_CHANGE (kg m^2/s)
    a_lco: float        # stable LCO pitch amplitude at LCO_SPEED_FACTOR U_f (rad), 0 when none
    a_ref: float        # largest pitch amplitude reached (rad)
    h_ref: float        # largest plunge amplitude reached (m)


def _unit(cand: Candidate) -> str:
    name, key = cand.keys[0]
    if name in PARAMETER_ERRORS:
        return PARAMETER_ERRORS[name].unit
    return EFFECTS[name].params[key].unit


def _model_value(cand: Candidate, base: RigParameters) -> float:
    name, key = cand.keys[0]
    return float(base.effects.get(name, {}).get(key, 0.0)) if name in EFFECTS else 0.0


def _flutter(p: RigParameters, frequency: bool = False):
    """U_f (m/s), or (U_f, omega_f rad/s) with ``frequency``; NaN when there is none."""
    try:
        fr = flutter_speed(AeroelasticModel(p), 0.05, 300.0)
        out = (float(fr.flutter_speed_mps), 2 * math.pi * float(fr.flutter_frequency_hz))
    except (SolverError, ValueError, np.linalg.LinAlgError):
        out = (math.nan, math.nan)
    return out if frequency else out[0]


def _lco_amplitude(p: RigParameters, U_f: float) -> float:
    """Stable first-harmonic pitch amplitude (rad) at LCO_SPEED_FACTOR U_f; 0 if none."""
    if not math.isfinite(U_f) or not any(EFFECTS[e].is_force for e in p.effects):
        return 0.0
    try:
        br = amplitude_branch(AeroelasticModel(p), _BRANCH_AMPLITUDES)
    except (SolverError, ValueError, np.linalg.LinAlgError):
        return 0.0
    return float(br.amplitude_at(LCO_SPEED_FACTOR * U_f, "stable", "alpha"))


def context(base: RigParameters, h_ref: float, a_ref: float) -> _Context:
    U_f, w_f = _flutter(base, frequency=True)
    dc = 0.2 * base.c_a  # a probe of the pitch damping, scaled linearly to a 2 % flutter-speed shift
    dU = abs(_flutter(base.replace(c_a=base.c_a + dc)) - U_f)
    dc_a = FLUTTER_SPEED_CHANGE * U_f / dU * dc if dU > 0 else math.inf
    return _Context(U_f, w_f, dc_a, _lco_amplitude(base, U_f), a_ref, h_ref)


def _probe_size(cand: Candidate) -> float:
    """Scaled probe of the 'matters' criteria: 10 % of a present value, else one fit scale."""
    return 0.1 if cand.family[0] == "present" else 1.0


def matters(cand: Candidate, base: RigParameters, ctx: _Context, probe: float | None = None) -> tuple[float, str]:
    """(change that matters in SI, the criterion in words) for a one-parameter candidate;
    ``probe``: scaled size of the LCO probe (default :func:`_probe_size`)."""
    name, key = cand.keys[0]
    s = cand.scales[0]
    spec = EFFECTS.get(name)
    k_a0, k_h = base.k_a0, base.k_h
    A, H = ctx.a_ref, ctx.h_ref
    if spec is not None and spec.kind == "sensor":
        return OFFSET_MATTERS_RAD, f"{1e3 * OFFSET_MATTERS_RAD:g} mrad"
    if spec is not None and spec.is_force:
        stiff = {"k_a1": (STIFFNESS_CHANGE * k_a0 / A, "pitch"), "k_a2": (STIFFNESS_CHANGE * k_a0 / A ** 2, "pitch"),
                 "k_h3": (STIFFNESS_CHANGE * k_h / H ** 2, "plunge"),
                 "delta": (STIFFNESS_CHANGE * math.pi * A / 4, "pitch"),
                 "gap": (STIFFNESS_CHANGE * math.pi * H / 4, "plunge")}
        if key == "M_f":
            # describing function: M_f sign(alpha') at amplitude A and frequency w is a viscous
            # c_eq = 4 M_f / (pi w A); it matters as much as the pitch damping change that moves
            # U_f by F (a damping error's criterion), at the largest amplitude reached
            out = (ctx.dc_a * math.pi * ctx.w_f * A / 4 if math.isfinite(ctx.w_f) else math.inf,
                   f"equivalent pitch damping at the amplitude reached {1e3 * A:.3g} mrad that moves the "
                   f"flutter speed {100 * FLUTTER_SPEED_CHANGE:g} %")
        else:
            m, which = stiff[key]
            amp = f"{1e3 * A:.3g} mrad" if which == "pitch" else f"{1e3 * H:.3g} mm"
            out = (m, f"{which} stiffness {100 * STIFFNESS_CHANGE:g} % at the amplitude reached {amp}")
        if ctx.a_lco > 0:
            dth = _probe_size(cand) if probe is None else probe
            try:
                a_p = _lco_amplitude(cand.apply(base, np.array([cand.start[0] + dth])), ctx.U_f)
            except ParameterError:
                a_p = ctx.a_lco
            rel = abs(a_p - ctx.a_lco) / ctx.a_lco  # a lost LCO (0) counts as 100 %
            if rel > 0:
                m = LCO_AMPLITUDE_CHANGE / rel * dth * s
                if m < out[0]:
                    out = (m, f"LCO pitch amplitude at {LCO_SPEED_FACTOR:g} U_f ({1e3 * ctx.a_lco:.3g} mrad) "
                              f"{100 * LCO_AMPLITUDE_CHANGE:g} %")
        return out
    # linear changes: through the flutter speed
    if not math.isfinite(ctx.U_f):
        return math.inf, "no flutter speed in the model"
    try:
        p = cand.apply(base, np.array([cand.start[0] + 1.0]))
    except ParameterError:
        return math.inf, "probe outside the valid parameters"
    dU = abs(_flutter(p) - ctx.U_f)
    if not math.isfinite(dU):
        dU = ctx.U_f  # the probe removed the flutter point: a large change
    if dU == 0:
        return math.inf, "the flutter speed does not depend on it"
    return FLUTTER_SPEED_CHANGE * ctx.U_f / dU * s, f"flutter speed {100 * FLUTTER_SPEED_CHANGE:g} % " \
                                                    f"({ctx.U_f:.4g} m/s)"


def _probe(problem: Problem, item: tuple[Candidate, float | None]) -> tuple[float, np.ndarray | None]:
    """(scaled step, plain training residuals) of one probe replay (of the given scaled
    step, default 0.3 of a present value or one fit scale), gentler when it diverges."""
    cand, step = item
    obj = Objective(cand, problem)
    if step is None:
        step = 0.3 if cand.family[0] == "present" else 1.0
    for _ in range(3):
        _, rp = obj.evaluate(np.array([cand.start[0] + step]))
        if np.all(np.isfinite(rp)) and np.max(np.abs(rp)) < PENALTY_Z:
            return step, rp
        step *= 0.2
    return step, None


def _sigma(cand: Candidate, step: float, rp: np.ndarray | None, r0p: np.ndarray) -> tuple[float, float, str]:
    """(1-sigma, detectable change, note) in SI from a probe of scaled ``step``."""
    s = cand.scales[0]
    if rp is None:  # diverged even at a small probe: certainly detectable at that size
        return math.nan, abs(step) * s, "the probe replay diverged"
    J = (rp - r0p) / step
    jj = float(J @ J)
    sigma = s / math.sqrt(jj) if jj > 0 else math.inf
    return sigma, DETECT_SIGMA * sigma, ""


def _close(first: tuple[tuple[float, float, str], tuple[float, str]]) -> bool:
    det, m = first[0][1], first[1][0]
    return bool(math.isfinite(det) and det > 0 and math.isfinite(m) and m > 0 and 1 / 3 < det / m < 3)


def _cached_probe(cand: Candidate, cache: dict) -> tuple[float, np.ndarray] | None:
    """The score test's replay nearest to 'no change' that did not diverge, if any."""
    start = cand.start[0]
    best = None
    for k, (_, rp) in cache.items():
        if len(k) != 1 or abs(k[0] - start) < 1e-9:
            continue
        if not (np.all(np.isfinite(rp)) and np.max(np.abs(rp)) < PENALTY_Z):
            continue
        if best is None or abs(k[0] - start) < abs(best[0]):
            best = (k[0] - start, rp)
    return best


def assess(problem: Problem, ev_base, cands: list[Candidate], caches: dict[str, dict] | None = None
           ) -> tuple[Detectability, ...]:
    """Detectability of every one-parameter candidate on ``problem``'s training features."""
    from aeroelastic_twin.discrepancy.candidates import reference_amplitudes

    train = list(problem.train_names)
    r0p = residuals(problem.measured, ev_base, train, use_proxy=False)
    cands = [c for c in cands if c.n_params == 1]
    caches = caches or {}
    probes: dict[str, tuple[float, np.ndarray | None]] = {}
    todo = []
    for c in cands:
        hit = _cached_probe(c, caches.get(c.name, {}))
        if hit is None:
            todo.append(c)
        else:
            probes[c.name] = hit
    for c, res in zip(todo, parallel_map(_probe, problem, [(c, None) for c in todo], problem.settings.n_jobs)):
        probes[c.name] = res
    h_ref, a_ref = reference_amplitudes(problem.measured)
    ctx = context(problem.base, h_ref, a_ref)
    first = {c.name: (_sigma(c, *probes[c.name], r0p), matters(c, problem.base, ctx)) for c in cands}
    # Nonlinear effects (friction saturates, springs stiffen) are not linear over a whole fit
    # scale: where the verdict is close (detectable within 3x of what matters), the secant is
    # taken again from "no change" to the estimated detectable change, and the LCO probe at
    # the estimated change that matters.
    close = [c for c in cands if _close(first[c.name])]
    items = [(c, math.copysign(first[c.name][0][1] / c.scales[0], probes[c.name][0])) for c in close]
    for (c, step), res in zip(items, parallel_map(_probe, problem, items, problem.settings.n_jobs)):
        m = matters(c, problem.base, ctx, probe=first[c.name][1][0] / c.scales[0])
        first[c.name] = (_sigma(c, *res, r0p), m if m[0] < math.inf else first[c.name][1])
    out = []
    for c in cands:
        s = c.scales[0]
        (sigma, det, note), (m, crit) = first[c.name]
        lo, hi = (c.lower[0] - c.start[0]) * s, (c.upper[0] - c.start[0]) * s
        plaus = max(abs(lo), abs(hi))
        excluded = bool(det <= m or m >= plaus)
        value = _model_value(c, problem.base)
        if c.keys[0][0] in PARAMETER_ERRORS:
            field = PARAMETER_ERRORS[c.keys[0][0]].field
            ref_v, ref = _nominal(problem.base, field), f"nominal {field}"
        elif value:
            ref_v, ref = abs(value), "the model's value"
        else:
            ref_v, ref = m, "the change that matters"
        rel = det / ref_v if ref_v and math.isfinite(ref_v) else math.nan
        out.append(Detectability(c.keys[0][0], c.keys[0][1], _unit(c), value, sigma, det, m, crit, plaus,
                                 excluded, rel, ref, note))
    return tuple(out)


def experiment_hint(missing: list[Detectability]) -> str:
    """The experiment that would tell, for the effects not excluded."""
    nonlinear = [d for d in missing if d.name in EFFECTS and EFFECTS[d.name].is_force]
    hints = []
    if nonlinear:
        hints.append("larger plucks (pitch amplitudes near the model's LCO) or dwells above the flutter "
                     "speed (an LCO)")
    if len(nonlinear) < len(missing):
        hints.append("dwells closer to the flutter speed or longer records")
    return " or ".join(hints)


def undetermined_reason(missing: list[Detectability]) -> str:
    """One line: which effects the data cannot exclude, and what would tell."""
    names = "; ".join(f"{d.name} (detectable {_g(d.detectable)} {d.unit}, matters {_g(d.matters)}: "
                      f"{d.criterion})" for d in missing)
    return f"the data cannot exclude {names}; would tell: {experiment_hint(missing)}"
