"""Confusion table of `diagnose` on sessions of the independent simulator (bench_independent).

The discrepancy workflow was tuned on sessions of the project's own simulator
(test/discrepancy_data.py). This bench diagnoses sessions of bench_independent's second
implementation of MODEL.md (its own integrator, sample clocks, coloured noise, plunge
offset, encoder quantisation) against the prior model of the rig, with

* ``exact``: nothing hidden (the model is right: the answer must be ``none``);
* a changed coefficient of an effect the model has: ``cubic x1.5`` (k_a2), ``quad x1.3``
  (k_a1): the answer must name that effect;
* an effect the model lacks: ``freeplay`` (pitch free-play, half-width ``FREEPLAY_FRACTION``
  of the rig's pluck-response pitch amplitude) and ``friction`` (pitch Coulomb friction);
  the answer must name it;
* with ``--truths new`` (or ``all``): the linear-parameter errors k_a0 x 1.04, k_h x 0.95,
  x_a x 1.15, c_a x 1.6, c_h x 0.6, the circulatory lift slope x 0.92, a 5 mrad pitch-sensor
  offset and a plunge cubic spring (``PLUNGE_CUBIC_FRACTION``); a linear change that moves the
  flutter speed by less than ``FLUTTER_SHIFT_MATTERS`` may read ``none`` (it does not matter).

Kinds: ``lco`` (3 dwells at 1.03-1.09 U_f, plucked 1 s into each dwell, while the rig
oscillates from the second dwell on) and ``below`` (3 dwells at 0.6-0.9 U_f, plucked
decays). Every dwell is plucked (the seed's release or hammer hit, 3-5 mm); no random
forcing (the replay cannot know an unmeasured input). The seed draws everything else
(noise, clocks, encoder, offset; bench_independent.draw_spec). The hidden effects are
added to bench_independent's equations here (``HiddenRig``), not taken from the project's
effect code.

Seeds 0-2 are the tuning seeds (looked at while fixing: 0-1 in the campaign, 2 for the
discontinuity detector); report seeds start at 100 (docs/discrepancy.md has both tables).

    .venv/bin/python bench/bench_discrepancy_independent.py [--seeds 100 101] [--rigs abdelkefi2013.yaml]
        [--kinds lco below] [--truths old|new|all|exact cubic k_h ...] [--max-candidates K]
        [--screen-only] [--json F]

Each row also says where the score test ranked the expected candidate (``screen rank``);
``--screen-only`` runs the score test alone (how many singles must be fitted to reach it).
"""
from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
import warnings
from dataclasses import replace

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import bench_independent as bi  # noqa: E402

from aeroelastic_twin.discrepancy import diagnose as dg  # noqa: E402
from aeroelastic_twin.discrepancy.diagnose import diagnose  # noqa: E402
from aeroelastic_twin.discrepancy.evaluation import DiagnoseSettings  # noqa: E402
from aeroelastic_twin.discrepancy.features import experiment_from_session  # noqa: E402
from aeroelastic_twin.session.data import Signal  # noqa: E402

#: truth label -> (what is changed in the independent equations, the name expected)
TRUTHS = {
    "exact": ({}, "none"),
    "cubic": ({"k_a2_factor": 1.5}, "pitch_cubic_stiffness"),
    "quad": ({"k_a1_factor": 1.3}, "pitch_quadratic_stiffness"),
    "freeplay": ({"freeplay": True}, "pitch_freeplay"),
    "friction": ({"friction": True}, "pitch_coulomb_friction"),
    # linear-parameter errors, a sensor offset and a plunge spring: sizes a lab would care about
    "k_a0": ({"k_a0_factor": 1.04}, "pitch_stiffness_error"),
    "k_h": ({"k_h_factor": 0.95}, "plunge_stiffness_error"),
    "x_a": ({"x_a_factor": 1.15}, "static_imbalance_error"),
    "c_a": ({"c_a_factor": 1.6}, "pitch_damping_error"),
    "c_h": ({"c_h_factor": 0.6}, "plunge_damping_error"),
    "lift": ({"lift_slope_factor": 0.92}, "aerodynamic_lift_slope_error"),
    "offset": ({"pitch_offset_rad": 0.005}, "pitch_sensor_offset"),
    "plunge_cubic": ({"plunge_cubic": True}, "plunge_cubic_stiffness"),
}
#: named groups of truths for --truths (the default is ``old``: the tables of earlier sessions)
GROUPS = {"old": ["exact", "cubic", "quad", "freeplay", "friction"],
          "new": ["k_a0", "k_h", "x_a", "c_a", "c_h", "lift", "offset", "plunge_cubic"]}
GROUPS["all"] = GROUPS["old"] + GROUPS["new"]
#: the plunge cubic spring: k_h3 h^2 = PLUNGE_CUBIC_FRACTION x k_h at the plunge amplitude of the
#: prior model's LCO at 1.06 U_f (abdelkefi2013 6.0 mm, bristol_model1 38 mm; abdelkefi2013's pitch
#: cubic spring is 10 % of k_a0 at its 31 mrad there). A scale of 4 mm on both rigs made bristol_model1's
#: spring 4.5 x k_h in its LCO, beyond the candidate's plausible range.
PLUNGE_CUBIC_FRACTION = 0.1
PLUNGE_SCALE_M = {"abdelkefi2013.yaml": 0.006, "bristol_model1.yaml": 0.038}
#: free-play half-width as a fraction of a typical pitch amplitude of the rig's plucks
#: (abdelkefi2013 ~0.02 rad, bristol_model1 ~0.01 rad), and the friction moment as a fraction of k_a0 times it.
FREEPLAY_FRACTION = 0.2
FRICTION_FRACTION = 0.01
PITCH_SCALE_RAD = {"abdelkefi2013.yaml": 0.02, "bristol_model1.yaml": 0.01}
#: smoothing of sign(alpha') in the friction moment (rad/s), far below the pitch rates
FRICTION_SMOOTHING = 0.01


class HiddenRig(bi.IndependentRig):
    """bench_independent's equations plus the hidden changes of ``HiddenRig.change``:
    factors on k_a1, k_a2, k_a0, k_h, x_a, c_a, c_h; a factor on the circulatory lift slope
    (Jones's c0, c1, c3: the circulatory and lag loads scale, the apparent mass does not);
    pitch free-play (no spring moment inside +-delta: the linear spring acts on alpha -+ delta
    outside); pitch Coulomb friction M_f tanh(alpha'/eps); a plunge cubic spring k_h3 h^3."""

    change: dict = {}

    def __init__(self, p: dict, aero: str = "unsteady"):
        p = dict(p)
        for key in ("k_a1", "k_a2", "k_a0", "k_h", "x_a", "c_a", "c_h"):
            p[key] *= self.change.get(f"{key}_factor", 1.0)
        self.lift_slope_factor = float(self.change.get("lift_slope_factor", 1.0))
        super().__init__(p, aero)
        self.delta = float(self.change.get("delta", 0.0))
        self.M_f = float(self.change.get("M_f", 0.0))
        self.k_h3 = float(self.change.get("k_h3", 0.0))

    def _structure_and_aero(self):
        # bench_independent reads its module's JONES when it assembles the matrices
        c0, c1, c2, c3, c4 = bi.JONES
        f = self.lift_slope_factor
        saved, bi.JONES = bi.JONES, (c0 * f, c1 * f, c2, c3 * f, c4)
        try:
            return super()._structure_and_aero()
        finally:
            bi.JONES = saved

    def _moment(self, Z: np.ndarray) -> np.ndarray:
        a, ad = Z[1], Z[self.n + 1]
        m = self.p["k_a1"] * a**2 + self.p["k_a2"] * a**3
        if self.delta > 0:
            m = m - self.p["k_a0"] * np.clip(a, -self.delta, self.delta)
        if self.M_f > 0:
            m = m + self.M_f * np.tanh(ad / FRICTION_SMOOTHING)
        return m

    def _loads(self, Z: np.ndarray, force) -> np.ndarray:
        """Accelerations of the nonlinear and hidden loads and the plunge force."""
        acc = np.multiply.outer(self.spring_column, self._moment(Z)) + np.multiply.outer(self.force_column, force)
        if self.k_h3:  # a restoring plunge force k_h3 h^3 (force_column is a force of 1 N down)
            acc = acc - np.multiply.outer(self.force_column, self.k_h3 * Z[0]**3)
        return acc

    def rhs(self, Z, U, force):
        dZ = self.matrix(U) @ Z
        dZ[self.n:] += self._loads(Z, force)
        return dZ

    def rhs_many(self, Z, U, force):
        dZ = sum(U**k * (A @ Z) for k, A in enumerate(self.A))
        dZ[self.n:] += self._loads(Z, force)
        return dZ


def case_spec(seed: int, rig: str, kind: str, dwell_s: float = 20.0) -> dict:
    """The seed's session with a plucked 3-dwell schedule of ``kind`` on ``rig`` (dwells of
    ``dwell_s``)."""
    spec = bi.draw_spec(seed)
    rng = np.random.default_rng(55_000 + seed)
    if kind == "lco":
        fr = [1.03, 1.06, 1.09]
        delay = [1.0] * 3
    else:
        fr = sorted(float(f) for f in rng.uniform([0.55, 0.7, 0.82], [0.65, 0.8, 0.92]))
        delay = [float(d) for d in rng.uniform(0.5, 3.0, 3)]
    spec.update(rig=rig, kind=kind, fractions=fr, dwells_s=[float(dwell_s)] * 3, ramps_s=[2.0] * 3,
                excitation="plucks", pluck_on=[True] * 3, pluck_m=[float(x) for x in rng.uniform(0.003, 0.005, 3)],
                pluck_delay_s=delay, glitches=0, forcing_m=0.0,
                factors={"c_a": 1.0, "c_h": 1.0, "k_a0": 1.0, "k_h": 1.0})
    return spec


def simulate_case(seed: int, rig: str, kind: str, truth: str, dwell_s: float = 20.0):
    """(bench_independent.simulate's result, prior RigParameters, the hidden change) of one
    case: the independent equations with the hidden change."""
    spec = case_spec(seed, rig, kind, dwell_s)
    change = dict(TRUTHS[truth][0])
    prior, _ = bi.hidden_truth(spec)
    scale = PITCH_SCALE_RAD[rig]
    if change.pop("freeplay", False):
        change["delta"] = FREEPLAY_FRACTION * scale
    if change.pop("friction", False):
        change["M_f"] = FRICTION_FRACTION * prior.k_a0 * scale
    if change.pop("plunge_cubic", False):
        change["k_h3"] = PLUNGE_CUBIC_FRACTION * prior.k_h / PLUNGE_SCALE_M[rig] ** 2
    HiddenRig.change = change
    orig = bi.IndependentRig
    bi.IndependentRig = HiddenRig
    try:
        sim = bi.simulate(spec)
    finally:
        bi.IndependentRig = orig
        HiddenRig.change = {}
    offset = float(change.get("pitch_offset_rad", 0.0))
    if offset:  # an encoder zero error: every pitch reading is off by the same angle
        pitch = sim["session"].pitch
        values = dict(pitch.values, alpha=pitch["alpha"] + offset)
        sim["session"] = replace(sim["session"], pitch=Signal(pitch.topic, pitch.t, values))
    return sim, prior, change


def outcome_class(named: str, expected: str) -> str:
    """'none', 'undetermined', 'unexplained', 'right' (the expected effect alone or in a pair)
    or 'other'. Worst to best for a hidden effect: 'other' (a wrong name) and 'none' (a false
    all-clear), then 'undetermined' / 'unexplained' (honest), then 'right'."""
    if named in ("none", "undetermined", "unexplained"):
        return named
    return "right" if expected in named.split("+") else "other"


#: linear truth -> (the named candidate's parameter, its true value in SI from the prior and the change)
TRUE_VALUE = {
    "k_a0": ("pitch_stiffness_error.dk_a0", lambda p, c: (c["k_a0_factor"] - 1) * p.k_a0),
    "k_h": ("plunge_stiffness_error.dk_h", lambda p, c: (c["k_h_factor"] - 1) * p.k_h),
    "x_a": ("static_imbalance_error.dx_a", lambda p, c: (c["x_a_factor"] - 1) * p.x_a),
    "c_a": ("pitch_damping_error.dc_a", lambda p, c: (c["c_a_factor"] - 1) * p.c_a),
    "c_h": ("plunge_damping_error.dc_h", lambda p, c: (c["c_h_factor"] - 1) * p.c_h),
    "lift": ("aerodynamic_lift_slope_error.d_rel", lambda p, c: c["lift_slope_factor"] - 1),
    "offset": ("pitch_sensor_offset.offset", lambda p, c: c["pitch_offset_rad"]),
    "plunge_cubic": ("plunge_cubic_stiffness.k_h3", lambda p, c: c["k_h3"]),
}
#: A linear change matters when it moves the rig's flutter speed by this much (the
#: detectability rule's F, docs/discrepancy.md); a smaller one may honestly read `none`.
FLUTTER_SHIFT_MATTERS = 0.02


def flutter_shift(prior, change: dict) -> float:
    """Relative change of the independent equations' linear flutter speed by ``change``."""
    HiddenRig.change = change
    try:
        hidden = HiddenRig(bi.rig_dict(prior), prior.aero).flutter_speed()[0]
    finally:
        HiddenRig.change = {}
    return hidden / bi.IndependentRig(bi.rig_dict(prior), prior.aero).flutter_speed()[0] - 1


def screen_rank(named_scores: list[tuple[str, float]], expected: str) -> int | None:
    """1-based rank of ``expected`` among the score test's singles (best predicted drop
    first), None when it was not screened (pruned, or no screening ran)."""
    order = [n for n, _ in sorted(named_scores, key=lambda x: -x[1])]
    return order.index(expected) + 1 if expected in order else None


def run_screen(seed: int, rig: str, kind: str, truth: str, jobs: int = 1) -> dict:
    """The score test alone (no fits): where the expected candidate ranks, for choosing how
    many singles to fit (``DiagnoseSettings.max_candidates``)."""
    t0 = time.perf_counter()
    sim, prior, change = simulate_case(seed, rig, kind, truth)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        exp = experiment_from_session(sim["session"])
        problem, _, _ = dg._problem(prior, exp, DiagnoseSettings(n_jobs=jobs))
        ev = dg.evaluate(problem.base, exp, problem.measured, problem.settings)
        train = list(problem.train_names)
        r0, r0p = dg.residuals(problem.measured, ev, train), dg.residuals(problem.measured, ev, train, use_proxy=False)
        screened, _ = dg.screen_all(problem, ev, dg.single_candidates(problem.base, problem.measured), r0, r0p)
    scores = [(x.cand.name, x.score) for x in screened if x.score > 0]
    expected = TRUTHS[truth][1]
    return {"seed": seed, "rig": rig.split(".")[0], "kind": kind, "truth": truth,
            "gap_train": dg.overall_gap(r0p), "rank": screen_rank(scores, expected),
            "top": [f"{n} {sc:.0f}" for n, sc in sorted(scores, key=lambda x: -x[1])[:8]],
            "chi0": float(r0 @ r0), "wall_s": time.perf_counter() - t0}


def run_case(seed: int, rig: str, kind: str, truth: str, jobs: int = 1, max_candidates: int | None = None) -> dict:
    t0 = time.perf_counter()
    sim, prior, change = simulate_case(seed, rig, kind, truth)
    settings = DiagnoseSettings(n_jobs=jobs)
    if max_candidates is not None:
        settings = replace(settings, max_candidates=max_candidates)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the plunge-offset notice
        exp = experiment_from_session(sim["session"])
        d = diagnose(prior, exp, settings)
    expected = TRUTHS[truth][1]
    # where the score test put the expected candidate (None: not screened, e.g. `none` at once)
    scores = [(r.name, r.score) for r in d.ranking
              if "+" not in r.name and r.name != "none" and math.isfinite(r.score) and r.score > 0]
    got = outcome_class(d.missing_effect, expected)
    # a linear change that moves the flutter speed less than F does not matter (abdelkefi2013's
    # plunge damping is 0.011 kg/s: c_h x 0.6 moves U_f by -0.1 %): `none` is right there too
    shift = flutter_shift(prior, change) if truth in TRUE_VALUE and truth not in ("offset", "plunge_cubic") else 0.0
    matters = truth not in TRUE_VALUE or truth in ("offset", "plunge_cubic") or abs(shift) >= FLUTTER_SHIFT_MATTERS
    ok = got == "none" if expected == "none" else (got == "right" or (not matters and got == "none"))
    # not false: no false all-clear (`none` with an effect hidden) and no wrong name; for the exact
    # model `undetermined` is honest when the data could not have shown an effect that matters
    if expected == "none":
        honest = got in ("none", "undetermined")
    else:  # a change that does not matter may read `none`; a wrong name is false either way
        honest = got != "other" if not matters else got in ("right", "undetermined", "unexplained")
    params = {f"{e}.{k}": round(v, 6) for e, ps in d.parameters.items() for k, v in ps.items()}
    true_error = math.nan
    if truth in TRUE_VALUE and TRUE_VALUE[truth][0] in params:
        key, value = TRUE_VALUE[truth]
        true_error = params[key] / value(prior, change) - 1
    return {"seed": seed, "rig": rig.split(".")[0], "kind": kind, "truth": truth, "hidden": change,
            "named": d.missing_effect, "class": got, "ok": bool(ok), "honest": bool(honest),
            "screen_rank": screen_rank(scores, expected),
            "flutter_shift": shift, "matters": bool(matters), "parameter_error": true_error,
            "gap_train": d.gap_train_before,
            "gap_before": d.gap_before, "gap_after": d.gap_after, "parameters": params,
            "reason": d.reason.splitlines()[0][:400], "segments": len(exp.segments),
            "not_excluded": [x.name for x in d.detectability if not x.excluded],
            "detectability": [x.to_dict() for x in d.detectability],
            "wall_s": time.perf_counter() - t0}


def confusion(rows: list[dict]) -> str:
    cols = ("none", "right", "other", "undetermined", "unexplained")
    lines = [f"{'truth':12s} {'expected':28s} " + " ".join(f"{c:>12s}" for c in cols)
             + f" {'correct':>8s} {'not false':>9s}"]
    for truth in TRUTHS:
        sel = [r for r in rows if r["truth"] == truth]
        if not sel:
            continue
        counts = [sum(r["class"] == c for r in sel) for c in cols]
        lines.append(f"{truth:12s} {TRUTHS[truth][1]:28s} " + " ".join(f"{n:12d}" for n in counts)
                     + f" {sum(r['ok'] for r in sel):5d}/{len(sel):<2d} {sum(r['honest'] for r in sel):6d}/{len(sel)}")
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seeds", type=int, nargs="+", default=[100, 101], help="report seeds from 100; 0-2 tuning")
    ap.add_argument("--rigs", nargs="+", default=list(bi.RIGS))
    ap.add_argument("--kinds", nargs="+", default=["lco", "below"], choices=["lco", "below"])
    ap.add_argument("--truths", nargs="+", default=["old"], choices=list(TRUTHS) + list(GROUPS),
                    help="truth labels or groups: old (default, the earlier tables), new, all")
    ap.add_argument("--jobs", type=int, default=1, help="worker processes of each diagnosis")
    ap.add_argument("--max-candidates", type=int, help="singles fitted after the score test (default: the "
                    "DiagnoseSettings value)")
    ap.add_argument("--screen-only", action="store_true", help="the score test alone: the expected candidate's rank")
    ap.add_argument("--json", help="write the rows here")
    args = ap.parse_args(argv)
    args.truths = list(dict.fromkeys(t for name in args.truths for t in GROUPS.get(name, [name])))
    if args.max_candidates is not None and not 1 <= args.max_candidates <= 30:
        ap.error(f"--max-candidates = {args.max_candidates}: expected an integer in 1..30")
    if args.screen_only:
        return screen_main(args)
    rows = []
    t0 = time.perf_counter()
    for seed in args.seeds:
        for rig in args.rigs:
            for kind in args.kinds:
                for truth in args.truths:
                    r = run_case(seed, rig, kind, truth, args.jobs, args.max_candidates)
                    rows.append(r)
                    print(f"seed {seed:4d} {r['rig']:14s} {kind:5s} {truth:9s} -> {r['named']:48s} "
                          f"{'ok ' if r['ok'] else 'BAD'} gap train {r['gap_train']:6.2f} score "
                          f"{r['gap_before']:6.2f} -> {r['gap_after']:6.2f} {r['parameters']} "
                          + (f"(error {100 * r['parameter_error']:+.1f} %) " if math.isfinite(r["parameter_error"])
                             else "")
                          + (f"(does not matter: U_f moves {100 * r['flutter_shift']:+.2f} %) " if not r["matters"]
                             else "") +
                          f"({r['wall_s']:.0f} s) screen rank {r['screen_rank']} "
                          f"not excluded {r['not_excluded']} | {r['reason'][:110]}",
                          flush=True)
    print(f"\n{len(rows)} diagnoses in {time.perf_counter() - t0:.0f} s; seeds {args.seeds}")
    print(confusion(rows))
    for kind in args.kinds:
        sel = [r for r in rows if r["kind"] == kind]
        if sel:
            print(f"\nkind {kind}:\n{confusion(sel)}")
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(rows, fh, indent=1, default=lambda x: None if isinstance(x, float) and math.isnan(x) else x)
    return 0


def screen_main(args) -> int:
    """--screen-only: the expected candidate's rank in the score test, per case and overall."""
    rows = []
    for seed in args.seeds:
        for rig in args.rigs:
            for kind in args.kinds:
                for truth in args.truths:
                    if TRUTHS[truth][1] == "none":
                        continue
                    r = run_screen(seed, rig, kind, truth, args.jobs)
                    rows.append(r)
                    print(f"seed {seed:4d} {r['rig']:14s} {kind:5s} {truth:12s} rank {str(r['rank']):>4s} gap train "
                          f"{r['gap_train']:6.2f} chi0 {r['chi0']:9.0f} ({r['wall_s']:.0f} s) {r['top']}", flush=True)
    ranks = [r["rank"] for r in rows if r["gap_train"] >= DiagnoseSettings().none_gap]
    for k in range(1, 11):
        print(f"expected candidate within the top {k:2d}: {sum(x is not None and x <= k for x in ranks)}/{len(ranks)}")
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(rows, fh, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
