"""Screening and least-squares fit of the candidates, in parallel worker processes.

A :class:`Problem` holds what every fit needs (experiment, measured features, the
training/scoring split, settings). :func:`screen` runs a linearised score test (one
or two model evaluations per candidate at a typical strength, or a grid when model
evaluations are cheap); :func:`fit` fits a candidate by bounded least squares on the
training features and scores it on the held-out ones. :func:`parallel_map` spreads the
candidates over ``settings.n_jobs`` forked processes (the problem is inherited by the
fork, not pickled); every task returns small, picklable results.
"""
from __future__ import annotations

import math
import multiprocessing
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.optimize import least_squares

from aeroelastic_twin.discrepancy.candidates import LINEAR_KINDS, Candidate, is_plausible
from aeroelastic_twin.discrepancy.evaluation import (
    PENALTY_Z,
    DiagnoseSettings,
    ModelEvaluation,
    evaluate,
    overall_gap,
    residuals,
)
from aeroelastic_twin.discrepancy.features import Feature, MeasuredExperiment
from aeroelastic_twin.discrepancy.results import CandidateResult
from aeroelastic_twin.errors import ParameterError
from aeroelastic_twin.physics.effects import EFFECTS
from aeroelastic_twin.physics.parameters import RigParameters


@dataclass(frozen=True)
class Problem:
    """One diagnosis step's data: what is compared and how it is split.

    train_names, score_names : features fitted and scored (score_names = train_names
    when there are no held-out speeds; ``heldout`` says which).
    cheap : no free segments, so a model evaluation is a harmonic-balance branch (~0.1 s)
    and screening may use a grid.
    """

    base: RigParameters
    exp: MeasuredExperiment
    measured: dict[str, Feature]
    train_names: tuple[str, ...]
    score_names: tuple[str, ...]
    heldout: bool
    settings: DiagnoseSettings

    @property
    def cheap(self) -> bool:
        return not any(not s.controlled for s in self.exp.segments)


class Objective:
    """Training residuals of a candidate, cached by parameter value.

    The cache keeps (fit residuals, plain z-residuals) only, so it can be sent between
    processes.
    """

    def __init__(self, cand: Candidate, problem: Problem, cache: dict | None = None):
        self.cand, self.problem = cand, problem
        self.sub = {n: problem.measured[n] for n in problem.train_names}
        self.cache: dict[tuple, tuple[np.ndarray, np.ndarray]] = dict(cache or {})

    def model(self, theta) -> ModelEvaluation:
        """The model evaluation of the candidate at scaled ``theta`` (uncached)."""
        try:
            p = self.cand.apply(self.problem.base, np.asarray(theta, dtype=float))
        except ParameterError as exc:  # e.g. x_a making I_a too small
            return ModelEvaluation({}, {}, failed=str(exc))
        return evaluate(p, self.problem.exp, self.sub, self.problem.settings)

    def evaluate(self, theta) -> tuple[np.ndarray, np.ndarray]:
        key = tuple(np.round(np.asarray(theta, dtype=float), 10))
        if key not in self.cache:
            ev = self.model(theta)
            names = list(self.problem.train_names)
            self.cache[key] = (residuals(self.problem.measured, ev, names),
                               residuals(self.problem.measured, ev, names, use_proxy=False))
        return self.cache[key]

    def __call__(self, theta) -> np.ndarray:
        return self.evaluate(theta)[0]

    def chi2(self, theta) -> float:
        r = self(theta)
        return float(r @ r)


# --------------------------------------------------------------------------------------
# parallel map over candidates
_SHARED: dict[str, Any] = {}


def _call(task: tuple[Callable, Any]) -> Any:
    fn, item = task
    return fn(_SHARED["problem"], item)


def parallel_map(fn: Callable, problem: Problem, items: Sequence[Any], n_jobs: int) -> list[Any]:
    """[fn(problem, item) for item in items], over up to ``n_jobs`` forked processes."""
    if n_jobs <= 1 or len(items) <= 1 or "fork" not in multiprocessing.get_all_start_methods():
        return [fn(problem, it) for it in items]
    _SHARED["problem"] = problem  # inherited by the forked workers
    try:
        ctx = multiprocessing.get_context("fork")
        with ProcessPoolExecutor(max_workers=min(n_jobs, len(items)), mp_context=ctx) as pool:
            return list(pool.map(_call, [(fn, it) for it in items]))
    finally:
        _SHARED.clear()


# --------------------------------------------------------------------------------------
# screening
@dataclass(frozen=True)
class Screened:
    """Score-test outcome: predicted chi^2 drop, the linear optimum, cached residuals."""

    cand: Candidate
    score: float
    theta: np.ndarray
    cache: dict


def screen(problem: Problem, item: tuple[Candidate, np.ndarray, np.ndarray]) -> Screened:
    """Score test of one candidate; ``item`` = (candidate, r0, r0_plain) of the baseline."""
    cand, r0, r0p = item
    obj = Objective(cand, problem)
    chi0 = float(r0 @ r0)
    if cand.n_params == 0:
        return Screened(cand, chi0 - obj.chi2(np.zeros(0)), np.zeros(0), obj.cache)
    start = np.array(cand.start)
    obj.cache[tuple(np.round(start, 10))] = (r0, r0p)  # "no change" is the baseline itself
    if problem.cheap:
        grid = cand.screening_grid()
        chis = [obj.chi2(g) for g in grid]
        k = int(np.argmin(chis))
        return Screened(cand, max(chi0 - chis[k], 0.0), grid[k], obj.cache)
    best = Screened(cand, 0.0, start, obj.cache)
    # A missing effect is probed at its fit scale and at a tenth of it: a saturating effect
    # (dry friction: a moment of 0.1 of the scale already halves a growing LCO's amplitude,
    # bench_discrepancy_independent seed 0) is linear only near zero, and the secant from the
    # scale predicted no drop, so the right effect was screened out.
    for step in (_probe_step(cand), 0.1) if cand.family[0] == "effect" else (_probe_step(cand),):
        lin = _linear_optimum(obj, cand, start, r0, step)
        if lin is None:
            continue
        theta, J = lin
        # The score is the predicted chi^2 drop at the clipped linear optimum (no extra replay).
        r = r0 + J * float(theta[0] - start[0])
        if chi0 - float(r @ r) > best.score:
            best = Screened(cand, chi0 - float(r @ r), theta, obj.cache)
    if _two_sided(cand):
        # A linear-parameter error is signed and the features are curved in it near mode
        # coalescence: on bristol_model1 below flutter k_h x 0.95 moves U_f by 5.7 %, and the
        # secant from +5 % predicted half the change and a chi^2 drop below three other
        # candidates, so it was never fitted (bench_discrepancy_independent tuning seeds 0-2:
        # pitch_damping_error named). The other side is probed too, and a parabola through
        # the three replays gives the predicted optimum. The damping errors and the sensor
        # offset are linear changes too: probed from the positive side only, c_h x 0.6 (a
        # negative dc_h) was predicted a quarter of its drop and screened out behind k_a0's
        # parabola on bristol_model1 `lco`.
        quad = _quadratic_optimum(obj, cand, start, r0, _probe_step(cand))
        if quad is not None and chi0 - quad[1] > best.score:
            best = Screened(cand, chi0 - quad[1], quad[0], obj.cache)
    return best


def _two_sided(cand: Candidate) -> bool:
    """True for a signed linear change: a linear-parameter error, a damping error, the
    pitch-sensor offset (probed on both sides of "no change" in the score test)."""
    if cand.n_params != 1 or cand.lower[0] >= cand.start[0]:
        return False
    if cand.family[0] == "parameter":
        return True
    name = cand.keys[0][0]
    return cand.family[0] == "effect" and name in EFFECTS and EFFECTS[name].kind in LINEAR_KINDS


def _quadratic_optimum(obj: Objective, cand: Candidate, start: np.ndarray, r0: np.ndarray, step: float
                       ) -> tuple[np.ndarray, float] | None:
    """(optimum, predicted chi^2) of the residuals modelled as a parabola in the scaled
    parameter through "no change" and probes at +``step`` and -``step`` (nearer when the
    plausible range ends closer: a damping error may not make the damping negative;
    None: a probe diverged)."""
    x0 = float(start[0])
    up, dn = step, min(step, 0.9 * (x0 - cand.lower[0]))
    rp, rm = obj(start + up), obj(start - dn)
    if max(np.max(np.abs(rp)), np.max(np.abs(rm))) >= PENALTY_Z or not np.all(np.isfinite(rp + rm)):
        return None
    # r(x) = r0 + a x + b x^2 through (-dn, rm), (0, r0), (up, rp)
    b = ((rp - r0) / up + (rm - r0) / dn) / (up + dn)
    a = (rp - r0) / up - b * up
    # within twice the probed span only: a parabola is not trusted far beyond its points
    lo, hi = max(cand.lower[0], x0 - 2 * dn), min(cand.upper[0], x0 + 2 * up)
    d = np.linspace(lo, hi, 161) - x0
    chi = [float(np.sum((r0 + a * x + b * x * x) ** 2)) for x in d]
    k = int(np.argmin(chi))
    return np.array([x0 + d[k]]), chi[k]


def _probe_step(cand: Candidate) -> float:
    return 0.3 if cand.family[0] == "present" else 1.0


def _linear_optimum(obj: Objective, cand: Candidate, start: np.ndarray, r0: np.ndarray, step: float
                    ) -> tuple[np.ndarray, np.ndarray] | None:
    """(clipped optimum, Jacobian) of the residuals linearised by one probe of ``step``
    (scaled units; None: no effect)."""
    r1 = obj(start + step)
    if np.max(np.abs(r1)) >= PENALTY_Z:  # too strong: probe gentler
        step *= 0.2
        r1 = obj(start + step)
    J = (r1 - r0) / step
    jj = float(J @ J)
    if jj <= 0 or not np.all(np.isfinite(J)):
        return None
    return np.clip(start - (J @ r0) / jj, cand.lower[0], cand.upper[0]), J


# --------------------------------------------------------------------------------------
# fit
def fit(problem: Problem, item: tuple[Candidate, Any, dict, float, str]) -> tuple[CandidateResult, np.ndarray]:
    """Bounded least squares of one candidate from its start(s); held-out score.

    ``item`` = (candidate, start or list of starts, cached residuals, screening score,
    note). Returns the result and the fitted scaled parameters.
    """
    cand, x0, cache, score, note = item
    obj = Objective(cand, problem, cache)
    nfev = problem.settings.branch_max_nfev if problem.cheap else problem.settings.max_nfev
    if cand.n_params == 0:
        theta, unc = np.zeros(0), np.zeros(0)
    elif cand.n_params == 1:
        theta, unc = _fit_1d(obj, float(np.ravel(x0)[0]), cand.lower[0], cand.upper[0], nfev)
    else:
        theta, unc = _fit_nd(obj, cand, x0 if isinstance(x0, list) else [x0], nfev)
    r, r_plain = obj.evaluate(theta)
    chi = float(r @ r)
    ok, why = is_plausible(cand, theta) if cand.n_params else (True, "")
    gap_heldout = math.nan
    if problem.heldout:
        gap_heldout = _heldout_gap(cand, problem, theta)
    unc_si = {}
    for (name, key), s, u in zip(cand.keys, cand.scales, unc):
        unc_si.setdefault(name, {})[key] = float(abs(u * s))
    notes = "; ".join(x for x in (note, why) if x)
    res = CandidateResult(cand.name, cand.effects, cand.physical(theta), unc_si, chi, len(r), cand.n_params,
                          chi + 2 * cand.n_params, overall_gap(r_plain), gap_heldout, score=score,
                          fitted=True, plausible=ok, note=notes)
    return res, theta


def _heldout_gap(cand: Candidate, problem: Problem, theta: np.ndarray) -> float:
    names = list(problem.score_names)
    try:
        p = cand.apply(problem.base, theta)
    except ParameterError:
        return math.inf
    ev = evaluate(p, problem.exp, {n: problem.measured[n] for n in names}, problem.settings)
    return overall_gap(residuals(problem.measured, ev, names, use_proxy=False))


def _fit_nd(obj: Objective, cand: Candidate, starts: list[np.ndarray], nfev: int
            ) -> tuple[np.ndarray, np.ndarray]:
    """Several least-squares starts; the best end wins. Returns (theta, 1-sigma)."""
    lo, hi = np.array(cand.lower), np.array(cand.upper)
    sol = None
    for x_start in starts:
        x_start = np.clip(np.asarray(x_start, dtype=float), lo + 1e-9, hi - 1e-9)
        s_i = least_squares(obj, x_start, bounds=(lo, hi), diff_step=0.02, max_nfev=nfev, x_scale=1.0,
                            xtol=1e-3)
        if sol is None or s_i.cost < sol.cost:
            sol = s_i
    r = obj(sol.x)
    s2 = max(1.0, float(r @ r) / max(len(r) - cand.n_params, 1))
    unc = np.sqrt(np.maximum(np.diag(np.linalg.pinv(sol.jac.T @ sol.jac)) * s2, 0.0))
    return sol.x, unc


def _fit_1d(obj: Objective, theta0: float, lo: float, hi: float, max_eval: int
            ) -> tuple[np.ndarray, np.ndarray]:
    """Secant Gauss-Newton on one scaled parameter, starting from the score-test points.

    Each iteration costs one model evaluation: the Jacobian is the secant through the
    nearest earlier point (features are close to linear in a small effect's strength).
    Returns (theta, 1-sigma) with the residual-scaled covariance.
    """
    hist = [(k[0], v[0]) for k, v in obj.cache.items() if len(k) == 1]
    th = float(np.clip(theta0, lo, hi))
    for _ in range(max_eval):
        r = obj(np.array([th]))
        hist.append((th, r))
        others = [(t, rr) for t, rr in hist if abs(t - th) > 1e-9]
        if not others:
            step_th = th + 0.1 * max(1.0, abs(th))
            others = [(step_th, obj(np.array([step_th])))]
            hist.append(others[-1])
        t_prev, r_prev = min(others, key=lambda x: abs(x[0] - th))
        J = (r - r_prev) / (th - t_prev)
        jj = float(J @ J)
        if jj <= 0:
            break
        new = float(np.clip(th - (J @ r) / jj, lo, hi))
        if abs(new - th) < 2e-3 * max(1.0, abs(th)):
            th = new if obj.chi2(np.array([new])) < float(r @ r) else th
            break
        th = new
    best_th, best_r = min(hist + [(th, obj(np.array([th])))], key=lambda x: float(x[1] @ x[1]))
    return np.array([best_th]), np.array([_secant_sigma(hist, best_th, best_r)])


def _secant_sigma(hist: list, best_th: float, best_r: np.ndarray) -> float:
    """1-sigma of a one-parameter fit from the secant Jacobian at the optimum."""
    others = [(t, rr) for t, rr in hist if abs(t - best_th) > 1e-9]
    if not others:
        return math.nan
    t2, r2 = min(others, key=lambda x: abs(x[0] - best_th))
    J = (best_r - r2) / (best_th - t2)
    s2 = max(1.0, float(best_r @ best_r) / max(best_r.size - 1, 1))
    return math.sqrt(s2 / max(float(J @ J), 1e-300))


def pair_grids(cand: Candidate) -> tuple[list[float], list[float]]:
    """The two members' screening grids (scaled) of a two-parameter candidate."""
    def part(k: int) -> Candidate:
        return Candidate(cand.name, cand.effects, cand.keys[k:k + 1], cand.scales[k:k + 1], cand.lower[k:k + 1],
                         cand.upper[k:k + 1], cand.start[k:k + 1], cand.family[k:k + 1])

    return [float(g[0]) for g in part(0).screening_grid()], [float(g[0]) for g in part(1).screening_grid()]


def grid_row(problem: Problem, item: tuple[Candidate, float, list[float]]) -> tuple[list[float], dict]:
    """chi^2 of a pair along one row of its grid: (chi^2 list, cached residuals)."""
    cand, a, gb = item
    obj = Objective(cand, problem)
    return [obj.chi2(np.array([a, b])) for b in gb], obj.cache


def grid_minima(chi: np.ndarray, ga: list[float], gb: list[float], n_starts: int = 3) -> list[np.ndarray]:
    """Up to ``n_starts`` starts for a two-parameter fit: the lowest local minima of chi^2
    on the grid. A narrow curved valley (k_a1 and k_a2 trade off along the branch) can put
    the single best grid point in the wrong basin."""
    pad = np.pad(chi, 1, constant_values=np.inf)
    nbrs = np.stack([pad[1 + di:1 + di + chi.shape[0], 1 + dj:1 + dj + chi.shape[1]]
                     for di in (-1, 0, 1) for dj in (-1, 0, 1) if di or dj])
    minima = np.argwhere(chi <= nbrs.min(axis=0))
    minima = sorted(minima.tolist(), key=lambda ij: chi[ij[0], ij[1]])[:n_starts]
    return [np.array([ga[i], gb[j]]) for i, j in minima]
