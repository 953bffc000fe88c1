"""Results of the discrepancy workflow: candidate results, steps, the diagnosis.

A :class:`Diagnosis` holds the first step's answer (``missing_effect``, for scripts),
every accepted step of the sequential discovery (``steps``), the per-feature gaps of
the baseline and of the final updated model, and the ranking of the first step's
candidates. Gaps are labelled by the set they were scored on: ``held-out`` when there
were held-out speeds, else ``training`` (docs/discrepancy.md).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from aeroelastic_twin.discrepancy.evaluation import ModelEvaluation
from aeroelastic_twin.discrepancy.features import Feature, MeasuredExperiment
from aeroelastic_twin.physics.parameters import RigParameters


@dataclass(frozen=True)
class CandidateResult:
    """A fitted (or screened) candidate.

    parameters / uncertainty : {name: {param: value}} in SI units (1-sigma).
    chi2_train, n_train : training chi^2 and residual count. aic : chi2_train + 2 k.
    gap_train, gap_heldout : overall gaps (-); gap_heldout is NaN without held-out speeds.
    evidence_ratio : exp(-(AIC - AIC_best) / 2). score : linearised chi^2 reduction of
    the score test. fitted : least squares was run. plausible : every fitted parameter
    inside its plausible range (candidates.is_plausible).
    """

    name: str
    effects: tuple[str, ...]
    parameters: dict[str, dict[str, float]]
    uncertainty: dict[str, dict[str, float]]
    chi2_train: float
    n_train: int
    n_params: int
    aic: float
    gap_train: float
    gap_heldout: float = math.nan
    evidence_ratio: float = math.nan
    score: float = math.nan
    fitted: bool = False
    plausible: bool = True
    note: str = ""

    def to_dict(self) -> dict[str, Any]:
        return {k: getattr(self, k) for k in (
            "name", "effects", "parameters", "uncertainty", "chi2_train", "n_train", "n_params", "aic",
            "gap_train", "gap_heldout", "evidence_ratio", "score", "fitted", "plausible", "note")}


@dataclass(frozen=True)
class Step:
    """One accepted step of the sequential discovery.

    effect : the candidate's name; parameters / uncertainty : SI (1-sigma).
    gap_before, gap_after : overall gap on the scoring set before and after the step (-).
    explained : fraction of the excess chi^2 above noise the step removed, (g_b^2 - g_a^2)
    / (g_b^2 - 1), in [0, 1] (-). delta_aic : AIC drop versus the step's baseline (-).
    """

    effect: str
    effects: tuple[str, ...]
    parameters: dict[str, dict[str, float]]
    uncertainty: dict[str, dict[str, float]]
    gap_before: float
    gap_after: float
    explained: float
    delta_aic: float
    reason: str

    def to_dict(self) -> dict[str, Any]:
        return {k: getattr(self, k) for k in ("effect", "effects", "parameters", "uncertainty", "gap_before",
                                              "gap_after", "explained", "delta_aic", "reason")}


@dataclass(frozen=True)
class FeatureGap:
    """One feature before and after: measured, baseline and updated model values."""

    name: str
    kind: str
    signal: str
    speed_mps: float
    measured: float
    sigma: float
    before: float
    after: float
    z_before: float
    z_after: float
    heldout: bool

    @property
    def significant_before(self) -> bool:
        return abs(self.z_before) > 3.0

    def to_dict(self) -> dict[str, Any]:
        d = {k: getattr(self, k) for k in ("name", "kind", "signal", "speed_mps", "measured", "sigma",
                                            "before", "after", "z_before", "z_after", "heldout")}
        rel = lambda v: (v - self.measured) / abs(self.measured) if self.measured else math.nan  # noqa: E731
        d["rel_error_before"] = rel(self.before)
        d["rel_error_after"] = rel(self.after)
        d["significant_before"] = self.significant_before
        return d


@dataclass(frozen=True)
class Diagnosis:
    """Outcome of :func:`aeroelastic_twin.discrepancy.diagnose.diagnose`.

    missing_effect : first step's name, ``none`` (agrees within noise, and every effect of a
    size that matters would have shown), ``undetermined`` (agrees within noise, but some
    would not: ``detectability``) or ``unexplained`` (disagrees beyond noise, no plausible
    candidate). detectability : per one-parameter candidate, the smallest change the data
    would have revealed and the change that matters (detectability.Detectability). effects / parameters / uncertainty :
    of the first step. gap_before / gap_after : scoring-set gap of the baseline and the
    final updated model; score_set : 'held-out' or 'training'. steps : every accepted step.
    updated : the baseline with every accepted step.
    """

    missing_effect: str
    effects: tuple[str, ...]
    parameters: dict[str, dict[str, float]]
    uncertainty: dict[str, dict[str, float]]
    gap_before: float
    gap_after: float
    gap_train_before: float
    gap_train_after: float
    features: tuple[FeatureGap, ...]
    ranking: tuple[CandidateResult, ...]
    baseline: RigParameters
    updated: RigParameters
    train_speeds: tuple[float, ...]
    holdout_speeds: tuple[float, ...]
    where: tuple[str, ...]
    signatures: dict[str, Any]
    evaluations: dict[str, ModelEvaluation] = field(repr=False, default_factory=dict)
    reason: str = ""
    steps: tuple[Step, ...] = ()
    score_set: str = "held-out"
    detectability: tuple[Any, ...] = ()  # detectability.Detectability per candidate (first step)

    def to_dict(self) -> dict[str, Any]:
        return {
            "missing_effect": self.missing_effect,
            "effects": list(self.effects),
            "parameters": self.parameters,
            "uncertainty": self.uncertainty,
            "steps": [s.to_dict() for s in self.steps],
            "score_set": self.score_set,
            "gap_before": self.gap_before,
            "gap_after": self.gap_after,
            "gap_definition": f"RMS over {self.score_set} features of z = (model - measured) / sigma "
                              "(1 = agreement within measurement noise)",
            "gap_train_before": self.gap_train_before,
            "gap_train_after": self.gap_train_after,
            "train_speeds_mps": list(self.train_speeds),
            "holdout_speeds_mps": list(self.holdout_speeds),
            "where": list(self.where),
            "signatures": self.signatures,
            "features": [f.to_dict() for f in self.features],
            "ranking": [r.to_dict() for r in self.ranking],
            "reason": self.reason,
            "detectability": [d.to_dict() for d in self.detectability],
            "not_excluded": [d.name for d in self.detectability if not d.excluded],
        }


# ----------------------------------------------------------------------------------
# signatures (physical fingerprints, for the report and the pruning note)
def signatures(exp: MeasuredExperiment, measured: dict[str, Feature],
               ev: ModelEvaluation | None = None) -> dict[str, Any]:
    """Named physical fingerprints of the measured data (and of a model evaluation).

    envelope: per free segment, 'linear' or 'exponential' decay of the pitch envelope
    (better straight-line or log-line fit of the window amplitudes); sustained: segments
    whose pitch amplitude does not decay (LCO) and their speeds; even_odd: mean even and
    odd harmonic ratios of pitch; freq_vs_amplitude: slope of pitch frequency against
    amplitude^2 (Hz/rad^2); mean_pitch: mean pitch offset (rad).
    """
    vals = {n: f.value for n, f in measured.items()} if ev is None else ev.values
    out: dict[str, Any] = {}
    env, sustained = {}, []
    for name in sorted({n.split(".")[0] for n in measured if n.startswith("seg")}):
        amps = [vals.get(f"{name}.alpha.amplitude.w{w}") for w in range(50)]
        amps = [a for a in amps if a is not None and math.isfinite(a)]
        speed = next(f.speed_mps for n, f in measured.items() if n.startswith(name + "."))
        if len(amps) >= 3:
            x = np.arange(len(amps), dtype=float)
            a = np.asarray(amps)
            lin = np.polyfit(x, a, 1, full=True)[1]
            log = np.polyfit(x, np.log(np.maximum(a, 1e-12)), 1, full=True)[1]
            lin_r = float(lin[0]) / max(np.var(a) * a.size, 1e-300) if lin.size else 0.0
            log_r = float(log[0]) / max(np.var(np.log(a)) * a.size, 1e-300) if log.size else 0.0
            env[name] = {"speed_mps": speed, "shape": "linear" if lin_r < log_r else "exponential"}
        if len(amps) >= 2 and amps[-1] >= 0.8 * amps[0]:
            sustained.append(speed)
    out["envelope"] = env
    out["sustained_speeds_mps"] = sustained
    ev_r = [vals[n] for n in measured if ".alpha.even." in n and n in vals]
    od_r = [vals[n] for n in measured if ".alpha.odd." in n and n in vals]
    out["pitch_even_ratio"] = float(np.mean(ev_r)) if ev_r else math.nan
    out["pitch_odd_ratio"] = float(np.mean(od_r)) if od_r else math.nan
    means = [vals[n] for n in measured if ".alpha.mean." in n and n in vals]
    out["mean_pitch_rad"] = float(np.mean(means)) if means else math.nan
    pairs = []
    for n in measured:
        if ".alpha.frequency." in n and n in vals:
            a = vals.get(n.replace("frequency", "amplitude"))
            if a is not None:
                pairs.append((a * a, vals[n]))
    if len(pairs) >= 3:
        x, y = np.array(pairs).T
        out["pitch_freq_vs_amp2_hz_per_rad2"] = float(np.polyfit(x, y, 1)[0]) if np.ptp(x) > 0 else math.nan
    return out


def where_text(gaps: list[FeatureGap], limit: int = 12) -> list[str]:
    """Plain-language list of the significant gaps, grouped by feature kind and speed."""
    groups: dict[tuple[str, str, float], list[float]] = {}
    for g in gaps:
        if g.significant_before:
            groups.setdefault((g.kind, g.signal, round(g.speed_mps, 3)), []).append(g.z_before)
    items = sorted(groups.items(), key=lambda kv: -max(abs(z) for z in kv[1]))
    out = []
    for (kind, sig, U), zs in items[:limit]:
        zmax = max(zs, key=abs)
        out.append(f"{kind} of {sig or 'rig'} at {U:g} m/s: {len(zs)} feature(s), worst z = {zmax:+.1f} "
                   f"(model {'above' if zmax > 0 else 'below'} measurement)")
    return out


def detectability_table(det: tuple[Any, ...] | list[Any]) -> list[str]:
    """Markdown rows of the detectability of every candidate (detectability.Detectability):
    the smallest change the data would have revealed, the change that matters, and whether
    the candidate is excluded; the ones not excluded first (they decide `undetermined`)."""
    if not det:
        return ["- not assessed (a named step or no one-parameter candidate)"]

    def g(v: float) -> str:
        return f"{v:.3g}" if isinstance(v, (int, float)) and math.isfinite(v) else "-"

    rows = ["| candidate | parameter | model value | detectable (3 sigma) | matters | criterion | excluded |",
            "|---|---|---|---|---|---|---|"]
    for d in sorted(det, key=lambda d: (d.excluded, d.name)):
        rows.append(f"| {d.name} | {d.param} ({d.unit}) | {g(d.model_value)} | {g(d.detectable)} | {g(d.matters)} | "
                    f"{d.criterion} | {'yes' if d.excluded else '**no**'} |")
    return rows
