"""The discrepancy workflow: where model and measurement disagree, which effect is missing.

Steps (docs/discrepancy.md):

1. Features (features.py) of the measurement; speeds are split into training and
   held-out (every other interior speed by default).
2. The model's features (evaluation.py); the gap of each feature is
   z = (model - measured) / sigma and the overall **gap** is RMS(z): about 1 when the
   model agrees within noise.
3. Candidates (candidates.py): missing effects, wrong coefficients of present effects,
   linear-parameter errors, the unsteady model choice; a score test prunes them, the
   best are fitted on the training speeds (fit.py, in parallel processes), pairs when
   one is not enough.
4. Decision by evidence: the named candidate is the one of lowest AIC among those that
   (a) lower AIC by at least ``aic_margin`` below the baseline, (b) lower the held-out
   gap (when there are held-out speeds), and (c) have plausible parameters. ``none``
   when the baseline agrees within noise (training gap < ``none_gap``) and every effect
   of a size that matters would have shown in these data (detectability.py), else
   ``undetermined`` naming the effects the data cannot exclude; ``unexplained`` when it
   does not agree and no candidate passes.
5. Sequential discovery: the named candidate is added and the residual is diagnosed
   again, up to ``max_steps`` steps or until the gap reaches the noise.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from aeroelastic_twin.discrepancy.candidates import (
    LINEAR_KINDS,
    NONE,
    PARAMETER_ERRORS,
    PHYSICAL_PAIRS,
    UNDETERMINED,
    UNEXPLAINED,
    UNSTEADY,
    Candidate,
    candidate_by_name,
    pair_candidate,
    single_candidates,
)
from aeroelastic_twin.discrepancy.detectability import Detectability, assess, undetermined_reason
from aeroelastic_twin.discrepancy.evaluation import (
    DiagnoseSettings,
    ModelEvaluation,
    evaluate,
    overall_gap,
    residuals,
)
from aeroelastic_twin.discrepancy.features import (
    GLOBAL_KINDS,
    Feature,
    MeasuredExperiment,
    MeasuredSegment,
    experiment_features,
    fit_window,
)
from aeroelastic_twin.discrepancy.fit import (
    Problem,
    Screened,
    fit,
    grid_minima,
    grid_row,
    pair_grids,
    parallel_map,
    screen,
)
from aeroelastic_twin.discrepancy.results import (
    CandidateResult,
    Diagnosis,
    FeatureGap,
    Step,
    signatures,
    where_text,
)
from aeroelastic_twin.errors import DataError
from aeroelastic_twin.physics.effects import EFFECTS
from aeroelastic_twin.physics.parameters import RigParameters

#: Fitted singles paired when one effect is not enough (the best by AIC; a pair costs a
#: bounded least-squares fit of two parameters, several times a single's replays).
PAIR_POOL = 3
#: Singles fitted when the score test is a grid over the plausible range (no replays).
GRID_CANDIDATES = 3


def default_holdout(speeds: list[float]) -> tuple[float, ...]:
    """Every other interior speed (m/s): e.g. 5 speeds -> hold out the 2nd and 4th."""
    s = sorted(speeds)
    if len(s) < 3:
        return ()
    return tuple(s[i] for i in range(1, len(s) - 1, 2))


def split_features(measured: list[Feature], holdout: tuple[float, ...]) -> tuple[list[str], list[str]]:
    """(training names, held-out names): features at a held-out speed are held out."""
    hold = np.asarray(holdout, dtype=float)

    def is_held(f: Feature) -> bool:
        if f.kind in GLOBAL_KINDS:
            return False
        return bool(hold.size and np.min(np.abs(hold - f.speed_mps)) < 1e-3)

    return [f.name for f in measured if not is_held(f)], [f.name for f in measured if is_held(f)]


@dataclass(frozen=True)
class StepOutcome:
    """One pass of the search on one baseline: ranking, winner (or None) and why."""

    base: RigParameters
    ev_base: ModelEvaluation
    baseline_result: CandidateResult
    ranking: tuple[CandidateResult, ...]
    gap_train: float
    gap_score: float
    winner: CandidateResult | None
    verdict: str  # the winner's name, NONE or UNEXPLAINED
    reason: str
    updated: RigParameters
    ev_updated: ModelEvaluation
    detectability: tuple[Detectability, ...] = ()


# --------------------------------------------------------------------------------------
# the workflow
def diagnose(baseline: RigParameters, exp: MeasuredExperiment,
             settings: DiagnoseSettings = DiagnoseSettings(), progress_desc: str | None = None) -> Diagnosis:
    """Run the discrepancy workflow of ``baseline`` against the measured ``exp``.

    ``progress_desc`` is kept for callers; the candidate fits run in worker processes.
    """
    problem, holdout, speeds = _problem(baseline, exp, settings)
    first = search(problem)
    outcomes = [first]
    while outcomes[-1].winner is not None and len(outcomes) < settings.max_steps:
        last = outcomes[-1]
        if _agrees(last.ev_updated, problem):
            break  # the residual reached the noise
        outcomes.append(search(replace(problem, base=last.updated), last.ev_updated, detect=False))
    return _assemble(problem, outcomes, holdout, speeds)


def _problem(baseline: RigParameters, exp: MeasuredExperiment, settings: DiagnoseSettings
             ) -> tuple[Problem, tuple[float, ...], list[float]]:
    feats = experiment_features(exp, n_windows=settings.n_windows)
    if not feats:
        raise DataError(f"experiment {exp.name!r}: no usable features (segments too short or silent).")
    speeds = sorted({round(f.speed_mps, 6) for f in feats if f.kind not in GLOBAL_KINDS})
    holdout = tuple(settings.holdout_speeds if settings.holdout_speeds is not None else default_holdout(speeds))
    train, test = split_features(feats, holdout)
    if not train:
        raise DataError("every feature is held out; give fewer holdout speeds.")
    problem = Problem(baseline, exp, {f.name: f for f in feats}, tuple(train), tuple(test or train),
                      bool(test), settings)
    return problem, holdout, speeds


def _agrees(ev: ModelEvaluation, problem: Problem) -> bool:
    z = residuals(problem.measured, ev, list(problem.train_names), use_proxy=False)
    return overall_gap(z) < problem.settings.none_gap


def search(problem: Problem, ev_base: ModelEvaluation | None = None, detect: bool = True) -> StepOutcome:
    """Screen, fit and decide on one baseline (``problem.base``); with ``detect``, also what
    the data could have shown of every candidate (detectability.py), which turns a `none`
    into `undetermined` when an effect of a size that matters would not have shown."""
    s = problem.settings
    if ev_base is None:
        ev_base = evaluate(problem.base, problem.exp, problem.measured, s)
    train = list(problem.train_names)
    r0 = residuals(problem.measured, ev_base, train)
    r0p = residuals(problem.measured, ev_base, train, use_proxy=False)
    chi0 = float(r0 @ r0)
    gap_train = overall_gap(r0p)
    gap_score = overall_gap(residuals(problem.measured, ev_base, list(problem.score_names), use_proxy=False))
    base_res = CandidateResult(NONE, (), {}, {}, chi0, len(r0), 0, chi0, gap_train,
                               gap_score if problem.heldout else math.nan, note="baseline model")
    cands = single_candidates(problem.base, problem.measured)
    if gap_train < s.none_gap:
        out = StepOutcome(problem.base, ev_base, base_res, (), gap_train, gap_score, None, NONE,
                          f"baseline agrees within noise: training gap {gap_train:.2f} < {s.none_gap}",
                          problem.base, ev_base)
        return _with_detectability(out, problem, cands, {}) if detect else out
    screened, pruned = screen_all(problem, ev_base, cands, r0, r0p)
    results = _fit_best(problem, screened, chi0)
    ranking = _ranking(results, screened, pruned, chi0, len(r0), base_res)
    out = _decide(problem, ev_base, ranking[0], ranking[1:], gap_train, gap_score, cands)
    return _with_detectability(out, problem, cands, {x.cand.name: x.cache for x in screened}) if detect else out


def screen_all(problem: Problem, ev_base: ModelEvaluation, cands: list[Candidate], r0: np.ndarray,
               r0p: np.ndarray) -> tuple[list[Screened], dict[str, str]]:
    """(the score test's outcomes, best predicted drop first; the candidates pruned by
    signature, with the reason)."""
    pruned = _pruned_by_signature(problem.base, cands, ev_base, problem.measured)
    screened = parallel_map(screen, problem, [(c, r0, r0p) for c in cands if c.name not in pruned],
                            problem.settings.n_jobs)
    screened.sort(key=lambda x: -x.score)
    return screened, pruned


def _with_detectability(out: StepOutcome, problem: Problem, cands: list[Candidate], caches: dict) -> StepOutcome:
    """The outcome with the detectability of every candidate; `none` becomes `undetermined`
    when an effect of a size that matters would not have shown in these data (the weak
    pitch springs below flutter of bench_discrepancy_independent: 3-5 mm plucks reach
    0.1-12 mrad, where k_a2 x 1.5 changes no feature beyond 3 sigma)."""
    det = assess(problem, out.ev_base, cands, caches)
    out = replace(out, detectability=det)
    missing = [d for d in det if not d.excluded]
    if out.verdict != NONE or not missing:
        return out
    return replace(out, verdict=UNDETERMINED,
                   reason=f"undetermined: {out.reason}; but {undetermined_reason(missing)}")


def _is_linear(name: str) -> bool:
    """True for a candidate that keeps a linear model linear."""
    return (name in PARAMETER_ERRORS or name == UNSTEADY
            or (name in EFFECTS and EFFECTS[name].kind in LINEAR_KINDS))


def _pruned_by_signature(base: RigParameters, cands: list[Candidate], ev_base: ModelEvaluation,
                         measured: dict[str, Feature]) -> dict[str, str]:
    """Candidates ruled out by a physical signature, with the reason.

    Finite-amplitude LCOs below the baseline's linear flutter speed cannot come from a
    linear change (damping, sensor offset, any linear-parameter error) of a linear model:
    a linear model has no isolated limit cycles. Linear damping and sensor changes cannot
    make them in any model.
    """
    U_hopf = ev_base.branch.hopf_speed_mps if ev_base.branch is not None else math.inf
    if not any(f.kind == "lco_amplitude" and f.speed_mps < U_hopf for f in measured.values()):
        return {}
    linear_base = not any(EFFECTS[e].is_force for e in base.effects)
    out = {}
    for c in cands:
        kinds_linear = all(e in EFFECTS and EFFECTS[e].kind in LINEAR_KINDS for e in c.effects)
        if kinds_linear or (linear_base and all(_is_linear(e) for e in c.effects)):
            out[c.name] = ("pruned by signature: measured LCOs below the linear flutter speed "
                           f"{U_hopf:.4g} m/s need a nonlinear effect")
    return out


def _fit_best(problem: Problem, screened: list[Screened], chi0: float) -> dict[str, tuple[CandidateResult, np.ndarray]]:
    """Fit the best singles of the score test, then pairs of the best fitted singles when
    one effect is not enough."""
    s = problem.settings
    # A grid over the plausible range (branch-only problems) finds each single's minimum, so
    # its ranking needs no more fits; the score test of replays only predicts it.
    k = min(s.max_candidates, GRID_CANDIDATES) if problem.cheap else s.max_candidates
    top = [x for x in screened[:k] if x.score > 0]
    out = {}
    for res, theta in parallel_map(fit, problem, [(x.cand, x.theta, x.cache, x.score, "") for x in top],
                                   s.n_jobs):
        out[res.name] = (res, theta)
    if not (s.try_pairs and out):
        return out
    best = min((r for r, _ in out.values()), key=lambda r: r.aic)
    if best.gap_train <= s.none_gap:  # one effect is enough
        return out
    items = []
    # Pairs of the best fitted singles (by AIC, not by the score test's prediction: the fits
    # say which singles explain most); their number grows as the square, so the pool stays
    # at PAIR_POOL. Branch-only pair fits start from a grid (~600 branch solves each): two.
    by_fit = sorted(top, key=lambda x: out[x.cand.name][0].aic)
    pool = [x.cand for x in top[:2]] if problem.cheap else [x.cand for x in by_fit[:PAIR_POOL]]
    for a, b in _pairs(pool, {x.cand.name: x.cand for x in screened}):
        pc = pair_candidate(a, b)
        if problem.cheap:  # one fit per grid start, each its own task
            starts, cache = _pair_grid_starts(problem, pc)
            items += [(pc, [x0], cache, math.nan, "pair") for x0 in starts]
            continue
        x0 = np.concatenate([out.get(a.name, (None, np.array(a.start) + 0.5))[1],
                             out.get(b.name, (None, np.array(b.start) + 0.5))[1]])
        items.append((pc, x0, {}, math.nan, "pair"))
    for res, theta in parallel_map(fit, problem, items, s.n_jobs):
        if res.name not in out or res.chi2_train < out[res.name][0].chi2_train:
            out[res.name] = (res, theta)  # the best start of a pair wins
    return out


def _pair_grid_starts(problem: Problem, pc: Candidate) -> tuple[list[np.ndarray], dict]:
    """Grid starts of a pair, its rows evaluated in parallel; with the residuals cached."""
    ga, gb = pair_grids(pc)
    rows = parallel_map(grid_row, problem, [(pc, a, gb) for a in ga], problem.settings.n_jobs)
    cache: dict = {}
    for _, c in rows:
        cache.update(c)
    chi = np.array([r for r, _ in rows])
    return grid_minima(chi, ga, gb), cache


def _pairs(top: list[Candidate], by_name: dict[str, Candidate]) -> list[tuple[Candidate, Candidate]]:
    """Pairs of the fitted singles, and the physical pairs with a member among them."""
    out = [(top[i], top[j]) for i in range(len(top)) for j in range(i + 1, len(top))
           if top[i].n_params and top[j].n_params]
    names = {c.name for c in top}
    for a, b in PHYSICAL_PAIRS:
        if a in by_name and b in by_name and (a in names or b in names):
            pair = (by_name[a], by_name[b])
            if pair not in out and pair[::-1] not in out:
                out.append(pair)
    return out


def _ranking(results: dict, screened: list[Screened], pruned: dict[str, str], chi0: float, n: int,
             base_res: CandidateResult) -> list[CandidateResult]:
    """[baseline] + every candidate by AIC: fitted, screened out (predicted chi^2), pruned."""
    rows = [r for r, _ in results.values()]
    for x in screened:
        if x.cand.name not in results:
            chi = chi0 - x.score  # the score test's predicted chi^2 (no extra model run)
            rows.append(CandidateResult(x.cand.name, x.cand.effects, x.cand.physical(x.theta), {}, chi, n,
                                        x.cand.n_params, chi + 2 * x.cand.n_params, math.nan, score=x.score,
                                        note="pruned by the score test"))
    rows += [CandidateResult(name, (name,), {}, {}, math.inf, n, 1, math.inf, math.nan, note=why)
             for name, why in pruned.items()]
    best = min([r.aic for r in rows] + [base_res.aic])
    ev = lambda r: replace(r, evidence_ratio=math.exp(-0.5 * min(r.aic - best, 1400.0)))  # noqa: E731
    return [ev(base_res)] + sorted((ev(r) for r in rows), key=lambda r: r.aic)


def _decide(problem: Problem, ev_base: ModelEvaluation, base_res: CandidateResult,
            ranked: list[CandidateResult], gap_train: float, gap_score: float, cands: list[Candidate]
            ) -> StepOutcome:
    """Name the best candidate the evidence supports, or ``unexplained``."""
    margin = problem.settings.aic_margin
    label = "held-out" if problem.heldout else "training"
    passing, refused = [], []
    for r in (x for x in ranked if x.fitted):
        why = _refusal(r, base_res, gap_score, problem, margin)
        (refused if why else passing).append((r, why))
    ranking = (base_res, *ranked)
    if not passing:
        why = refused[0][1] if refused else "no candidate passed the score test"
        z_all = residuals(problem.measured, ev_base, list(problem.measured), use_proxy=False)
        if gap_train < 1.0 and z_all.size and float(np.max(np.abs(z_all))) < 3.0:
            # above none_gap but within the sigmas everywhere (RMS z < 1, no feature beyond
            # 3 sigma): nothing disagrees beyond noise, so 'unexplained' would be false
            # (bench_discrepancy_independent: exact models read 0.04-0.34, a hidden effect too
            # weak to decide on 0.52 with its best candidate short of the AIC margin)
            return StepOutcome(problem.base, ev_base, base_res, ranking, gap_train, gap_score, None, NONE,
                               f"model agrees within noise: training gap {gap_train:.2f} < 1 and no feature "
                               f"beyond 3 sigma (largest |z| {float(np.max(np.abs(z_all))):.1f}); not decisive: "
                               f"{why}", problem.base, ev_base)
        return StepOutcome(problem.base, ev_base, base_res, ranking, gap_train, gap_score, None, UNEXPLAINED,
                           f"model disagrees beyond noise (training gap {gap_train:.2f}) and no plausible "
                           f"candidate explains it: {why}", problem.base, ev_base)
    win = min((r for r, _ in passing), key=lambda r: r.aic)
    singles = {c.name: c for c in cands}
    cand = candidate_by_name(win.name, singles)
    theta = _theta_of(win, cand)
    if "pitch_quadratic_stiffness" in win.effects and problem.cheap:
        win, theta = _quadratic_sign_from_mean(win, theta, cand, problem.exp)
    updated = cand.apply(problem.base, theta).replace(name=f"{problem.base.name}+{win.name}")
    ev_new = evaluate(updated, problem.exp, problem.measured, problem.settings)
    gap_after = overall_gap(residuals(problem.measured, ev_new, list(problem.score_names), use_proxy=False))
    if problem.heldout and gap_score < 1.0 < gap_train:  # nothing held out to explain: say the training share
        share = (f"held-out within noise; {100 * explained_fraction(gap_train, win.gap_train):.0f} % of the "
                 f"training excess explained (gap {gap_train:.2f} -> {win.gap_train:.2f})")
    elif math.isfinite(frac := explained_fraction(gap_score, gap_after)):
        share = f"{100 * frac:.0f} % of the excess above noise explained"
    else:  # the scored gap was within noise already: no excess to share out
        share = f"the {label} gap was within noise before (< 1)"
    reason = (f"{win.name}: AIC {base_res.aic - win.aic:.1f} below the baseline (evidence ratio "
              f"e^{0.5 * (base_res.aic - win.aic):.0f}); {label} gap {gap_score:.2f} -> {gap_after:.2f}, {share}")
    return StepOutcome(problem.base, ev_base, base_res, ranking, gap_train, gap_score, win, win.name, reason,
                       updated, ev_new)


def _refusal(r: CandidateResult, base: CandidateResult, gap_score: float, problem: Problem,
             margin: float) -> str:
    """Why candidate ``r`` may not be named ('' when it may)."""
    if not r.plausible:
        return f"{r.name} is implausible ({r.note})"
    if r.aic > base.aic - margin:
        return f"{r.name} lowers AIC by only {base.aic - r.aic:.1f} (< {margin})"
    after = r.gap_heldout if problem.heldout else r.gap_train
    label = "held-out" if problem.heldout else "training"
    if problem.heldout and gap_score < 1.0 < base.gap_train:
        # The held-out speeds agree within noise while the training ones do not (an effect
        # seen only at some speeds: dry friction or free-play while an LCO grows through
        # small amplitudes, not in the settled LCO held out; bench_discrepancy_independent
        # seed 0): there is nothing held out to explain, so the candidate must keep the
        # held-out speeds within noise and explain the training excess.
        if not after < 1.0:
            return f"{r.name} pushes the held-out gap beyond noise ({gap_score:.2f} -> {after:.2f})"
        share = explained_fraction(base.gap_train, r.gap_train)
        if share < problem.settings.min_explained:
            return (f"{r.name} explains only {100 * share:.0f} % of the training excess above noise "
                    f"(gap {base.gap_train:.2f} -> {r.gap_train:.2f}; < {100 * problem.settings.min_explained:.0f} %)")
        return ""
    if problem.heldout and not after < gap_score:
        return f"{r.name} does not lower the held-out gap ({after:.2f} vs {gap_score:.2f})"
    share = explained_fraction(gap_score, after)
    if share < problem.settings.min_explained:
        return (f"{r.name} explains only {100 * share:.0f} % of the {label} excess above noise "
                f"(gap {gap_score:.2f} -> {after:.2f}; < {100 * problem.settings.min_explained:.0f} %)")
    return ""


def _theta_of(res: CandidateResult, cand: Candidate) -> np.ndarray:
    """Scaled parameters of a fitted result (inverse of Candidate.physical)."""
    return np.array([res.parameters[name][key] / s for (name, key), s in zip(cand.keys, cand.scales)])


def explained_fraction(gap_before: float, gap_after: float) -> float:
    """Fraction of the chi^2 excess above noise (gap 1) removed: (b^2 - a^2) / (b^2 - 1)."""
    excess = gap_before ** 2 - 1.0
    if not (math.isfinite(excess) and excess > 0 and math.isfinite(gap_after)):
        return math.nan
    return float(np.clip((gap_before ** 2 - gap_after ** 2) / excess, 0.0, 1.0))


def _quadratic_sign_from_mean(res: CandidateResult, theta: np.ndarray, cand: Candidate,
                              exp: MeasuredExperiment) -> tuple[CandidateResult, np.ndarray]:
    """Choose the sign of k_a1 from the measured drift of mean pitch with amplitude.

    First-harmonic balance is exactly invariant under (k_a1, alpha_0) -> -(k_a1, alpha_0),
    so LCO amplitudes fix |k_a1| only; the static balance alpha_0 = -C k_a1 A^2 / 2 says
    the mean pitch falls with amplitude when k_a1 > 0. The mean is taken relative to
    its average over the records, so an unknown encoder zero does not matter.
    """
    pts = [_mean_and_amp(s) for s in exp.segments if s.controlled and s.alpha.size]
    if len(pts) < 3:
        return res, theta
    A2 = np.array([a * a for _, a in pts])
    mean = np.array([m for m, _ in pts])
    slope = float(np.polyfit(A2, mean, 1)[0]) if np.ptp(A2) > 0 else 0.0
    k1 = res.parameters["pitch_quadratic_stiffness"]["k_a1"]
    if slope == 0.0 or (slope < 0) == (k1 > 0):
        return res, theta
    theta = theta.copy()
    for j, key in enumerate(cand.keys):
        if key[0] == "pitch_quadratic_stiffness":
            theta[j] = -theta[j]
    params = {e: dict(v) for e, v in res.parameters.items()}
    params["pitch_quadratic_stiffness"]["k_a1"] = -k1
    note = (res.note + "; " if res.note else "") + "k_a1 sign from the mean-pitch drift"
    return replace(res, parameters=params, note=note), theta


def _mean_and_amp(seg: MeasuredSegment) -> tuple[float, float]:
    n = min(seg.alpha.size, 4096)
    return float(np.mean(seg.alpha)), fit_window(seg.t_alpha[:n], seg.alpha[:n]).amplitude


# --------------------------------------------------------------------------------------
# assembling the diagnosis
def _assemble(problem: Problem, outcomes: list[StepOutcome], holdout: tuple[float, ...],
              speeds: list[float]) -> Diagnosis:
    first = outcomes[0]
    accepted = [o for o in outcomes if o.winner is not None]
    steps = tuple(_step_record(o, problem) for o in accepted)
    final = accepted[-1] if accepted else first
    ev_base, ev_new = first.ev_base, final.ev_updated
    gaps = _feature_gaps(problem, ev_base, ev_new)
    score = set(problem.score_names)
    train = set(problem.train_names)
    w = first.winner
    reason = first.reason
    for i, o in enumerate(outcomes[1:], start=2):
        reason += f"\nstep {i}: {o.reason}" if o.winner else f"\nstopped before step {i}: {o.reason}"
    updated = final.updated
    return Diagnosis(
        missing_effect=first.verdict, effects=w.effects if w else (), parameters=w.parameters if w else {},
        uncertainty=w.uncertainty if w else {}, gap_before=first.gap_score,
        gap_after=overall_gap(np.array([g.z_after for g in gaps if g.name in score])),
        gap_train_before=first.gap_train,
        gap_train_after=overall_gap(np.array([g.z_after for g in gaps if g.name in train])),
        features=tuple(gaps), ranking=first.ranking or (first.baseline_result,), baseline=first.base,
        updated=updated, train_speeds=tuple(s for s in speeds if s not in set(holdout)),
        holdout_speeds=holdout if problem.heldout else (), where=tuple(where_text(gaps)),
        signatures=_signatures(problem, ev_base, ev_new), evaluations={"baseline": ev_base, "updated": ev_new},
        reason=reason, steps=steps, score_set="held-out" if problem.heldout else "training",
        detectability=first.detectability)


def _step_record(o: StepOutcome, problem: Problem) -> Step:
    w = o.winner
    after = overall_gap(residuals(problem.measured, o.ev_updated, list(problem.score_names), use_proxy=False))
    return Step(w.name, w.effects, w.parameters, w.uncertainty, o.gap_score, after,
                explained_fraction(o.gap_score, after), o.baseline_result.aic - w.aic, o.reason)


def _feature_gaps(problem: Problem, ev_base: ModelEvaluation, ev_new: ModelEvaluation) -> list[FeatureGap]:
    held = set(problem.score_names) if problem.heldout else set()
    out = []
    for n, f in problem.measured.items():
        zb = residuals(problem.measured, ev_base, [n], use_proxy=False)[0]
        za = residuals(problem.measured, ev_new, [n], use_proxy=False)[0]
        out.append(FeatureGap(n, f.kind, f.signal, f.speed_mps, f.value, f.sigma, ev_base.values.get(n, math.nan),
                              ev_new.values.get(n, math.nan), float(zb), float(za), n in held))
    return out


def _signatures(problem: Problem, ev_base: ModelEvaluation, ev_new: ModelEvaluation) -> dict:
    exp, measured = problem.exp, problem.measured
    sig = {"measured": signatures(exp, measured), "baseline": signatures(exp, measured, ev_base),
           "updated": signatures(exp, measured, ev_new)}
    if ev_base.branch is not None:
        sig["baseline"]["criticality"] = ev_base.branch.criticality
    if ev_new.branch is not None:
        sig["updated"]["criticality"] = ev_new.branch.criticality
        sig["updated"]["fold_speed_mps"] = ev_new.branch.fold_speed_mps
    return sig
