"""Validation campaign of the bifurcation forecast on rigs with hidden nonlinear springs.

Each session is bench_campaign's (``draw_spec``: rig, hidden c_a, c_h, k_a0, k_h,
schedule, pluck, turbulence, noise) with the truth's pitch springs drawn at random
(``draw_springs``): a target beta(U_f) = -Re c1 / (4 |q_alpha|^2) (the decay rate's
amplitude coefficient, 1/(s rad^2)), log-uniform in 0.3-3 times the config's and of
either sign, realised as a hardening cubic (with or without a quadratic, supercritical),
a softening cubic, or a quadratic outweighing a hardening cubic (subcritical). The
analysis (``analyse_session``, the code of ``aeroelastic-twin analyse``) is given the
config as its prior model, springs included, so the model cannot give the answer.
Truth: the hidden rig's Hopf normal form (nonlinear.normal_form) at its U_f.

Half of the sessions (``near``: seeds with (seed // 2) % 2 == 1) are flown where the data
can tell: up to 0.93-0.97 U_f, 4-12 mm plucks, dwells of 60-90 s, turbulence <= 0.03 m/s.

Printed: per session the forecast, the truth and each dwell's beta +/- std against the
truth's local normal-form beta(U) (``--diag``); then per group the criticality hits among
the decided, the number decided, and the LCO pitch-amplitude error against the truth's
normal form at 1.02 and 1.05 U_f (supercritical; at 0.95 U_f for the unstable cycle of a
subcritical rig), each at the same fraction of its own U_f (predicted and true).

Thresholds of bifurcation_forecast.ForecastSettings were chosen on the tuning seeds
(``--tune``: 0-23) and reported on seeds 1000-1035 (default); the rule of two near speeds
came after that report, so the fresh seeds 2000-2035 (``--first-seed 2000``) report it.
``--null`` (springs at 1e-6) tells how often the forecast decides on a rig with beta ~ 0.

    .venv/bin/python bench/bench_forecast.py [--sessions N] [--workers 2] [--tune | --first-seed S]
        [--null] [--diag] [--json F]
"""
from __future__ import annotations

import argparse
import math
import os
import sys
import time
from multiprocessing import Pool

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from bench_campaign import draw_spec, finish, hidden_rig, simulate_session  # noqa: E402

#: the configs' beta(U_f) magnitudes (1/(s rad^2)): abdelkefi2013 +30, bristol_model1 -268
CONFIG_BETA = {"abdelkefi2013.yaml": 30.0, "bristol_model1.yaml": 268.0}
LCO_FRACTIONS = {"supercritical": (1.02, 1.05), "subcritical": (0.95,)}


def _unit_betas(spec: dict) -> tuple[float, float]:
    """(d beta / d k_a2, d beta / d k_a1^2) at the hidden rig's U_f: beta is linear in
    k_a2 and in k_a1^2 (normal_form's c1), so two unit springs give both."""
    from aeroelastic_twin.nonlinear.normal_form import hopf_normal_form
    from aeroelastic_twin.physics.model import ALPHA, AeroelasticModel

    _prior, truth, U_f = hidden_rig(dict(spec, effects=None))
    out = []
    for eff in ({"pitch_cubic_stiffness": {"k_a2": 1.0}},
                {"pitch_quadratic_stiffness": {"k_a1": 1.0}, "pitch_cubic_stiffness": {"k_a2": 0.0}}):
        nf = hopf_normal_form(AeroelasticModel(truth.replace(effects=eff)), U_f)
        out.append(-nf.c1.real / (4 * abs(nf.q[ALPHA]) ** 2))
    return out[0], out[1]


def draw_springs(spec: dict) -> tuple[dict, str]:
    """(effects, kind) of the hidden rig: a random beta(U_f) realised by pitch springs."""
    rng = np.random.default_rng(spec["seed"] + 7919)
    per_k_a2, per_k_a1sq = _unit_betas(spec)
    sign = np.sign(rng.uniform(-1, 1))
    beta = float(sign * CONFIG_BETA[spec["rig"]] * np.exp(rng.uniform(math.log(0.3), math.log(3))))
    if beta > 0 and rng.uniform() < 0.5:
        return {"pitch_cubic_stiffness": {"k_a2": beta / per_k_a2}}, "hardening cubic"
    if beta > 0:  # a quadratic taking back a fraction r of the cubic's beta
        r = rng.uniform(0.2, 0.8)
        k_a2 = beta / per_k_a2 / (1 - r)
        k_a1 = math.sqrt(r * per_k_a2 * k_a2 / -per_k_a1sq)
        return {"pitch_quadratic_stiffness": {"k_a1": k_a1}, "pitch_cubic_stiffness": {"k_a2": k_a2}}, \
            "quadratic + hardening cubic"
    if rng.uniform() < 0.5:
        return {"pitch_cubic_stiffness": {"k_a2": beta / per_k_a2}}, "softening cubic"
    k_a2 = CONFIG_BETA[spec["rig"]] * rng.uniform(0.5, 2.0) / per_k_a2  # hardening cubic
    k_a1 = math.sqrt((per_k_a2 * k_a2 - beta) / -per_k_a1sq)  # quadratic outweighs it
    return {"pitch_quadratic_stiffness": {"k_a1": k_a1}, "pitch_cubic_stiffness": {"k_a2": k_a2}}, \
        "quadratic > hardening cubic"


def draw_forecast_spec(seed: int, null: bool = False) -> dict:
    """bench_campaign's spec with hidden springs; the ``near`` group flown closer to U_f
    with larger plucks and less turbulence."""
    spec = draw_spec(seed)
    rng = np.random.default_rng(seed + 104729)
    spec["group"] = "near" if (seed // 2) % 2 else "campaign"
    if spec["group"] == "near":
        n = len(spec["fractions"])
        spec.update(fractions=np.linspace(rng.uniform(0.6, 0.7), rng.uniform(0.93, 0.97), n).tolist(),
                    pluck_m=float(rng.uniform(0.004, 0.012)), dwell_s=float(rng.uniform(60, 90)),
                    turbulence_mps=float(rng.uniform(0.0, 0.03)))
    spec["effects"], spec["spring_kind"] = draw_springs(spec)
    if null:  # diagnosis: beta ~ 0, so every decided forecast is a false one
        spec["effects"] = {"pitch_cubic_stiffness": {"k_a2": 1e-6 * spec["effects"]["pitch_cubic_stiffness"]["k_a2"]}}
        spec["spring_kind"] = "null (beta ~ 0)"
    return spec


def truth_of(spec: dict, speeds) -> dict:
    """The hidden rig's criticality, beta(U_f), local beta(U) at the flown speeds and
    normal-form LCO pitch amplitudes (rad) at LCO_FRACTIONS of U_f."""
    from aeroelastic_twin.nonlinear.normal_form import hopf_normal_form
    from aeroelastic_twin.physics.model import ALPHA, AeroelasticModel

    _prior, truth, U_f = hidden_rig(spec)
    model = AeroelasticModel(truth)
    nf = hopf_normal_form(model, U_f)

    def beta(n):
        return -n.c1.real / (4 * abs(n.q[ALPHA]) ** 2)

    fr = LCO_FRACTIONS[nf.criticality]
    lco = {f: p.pitch_amplitude_rad for f, p in zip(fr, nf.predict([f * U_f for f in fr]))}
    return {"criticality": nf.criticality, "beta_f": beta(nf), "U_f": U_f, "lco": lco,
            "beta_local": [beta(hopf_normal_form(model, u)) for u in speeds]}


def run_session(spec: dict) -> dict:
    """Simulate and analyse one session; the outcome row."""
    from aeroelastic_twin.errors import SolverError
    from aeroelastic_twin.session.analysis import analyse_session

    t0 = time.perf_counter()
    row = {"seed": spec["seed"], "rig": spec["rig"].split(".")[0], "group": spec["group"],
           "kind": spec["spring_kind"], "pluck_mm": 1e3 * spec["pluck_m"],
           "turbulence_mps": spec["turbulence_mps"], "top_fraction": max(spec["fractions"])}
    U_f = hidden_rig(spec)[2]
    speeds = [round(f * U_f, 2) for f in spec["fractions"]]  # as simulate_session flies them
    truth = truth_of(spec, speeds)
    row.update(true_criticality=truth["criticality"], true_beta=truth["beta_f"], true_mps=U_f)
    try:
        session, prior, U_f, speeds = simulate_session(spec)
    except SolverError as exc:  # a softening spring past its barrier: no LCO to land on
        row.update(forecast="diverged", reason=str(exc))
        return row
    res = analyse_session(session, params=prior, show_progress=False)
    fc = res.forecast
    U_pred = res.fused.flutter_speed_mps
    local = dict(zip(speeds, truth["beta_local"]))
    row.update(forecast=fc.criticality, confidence=fc.confidence, reason=fc.reason,
               beta=fc.coefficient_per_s_rad2, beta_std=fc.coefficient_std, predicted_mps=U_pred,
               per_speed=[(u, b, s, local[min(local, key=lambda v: abs(v - u))]) for u, b, s in fc.per_speed],
               lco_error={}, wall_s=time.perf_counter() - t0)
    for f, a_true in truth["lco"].items():
        got = [p for p in fc.lco if abs(p["speed_mps"] / U_pred - f) < 1e-6]
        if got and math.isfinite(a_true) and a_true > 0:
            row["lco_error"][f] = got[0]["pitch_amplitude_rad"] / a_true - 1
            hi = got[0].get("pitch_amplitude_high_rad")
            row.setdefault("lco_ln_error", {})[f] = math.log(got[0]["pitch_amplitude_rad"] / a_true)
            row.setdefault("lco_ln_half", {})[f] = (math.log(hi / got[0]["pitch_amplitude_rad"])
                                                     if hi is not None else math.inf)
            row.setdefault("lco_in_band", {})[f] = bool(got[0]["pitch_amplitude_low_rad"] <= a_true
                                                        <= (hi if hi is not None else math.inf))
    return row


def table(rows: list[dict]) -> str:
    lines = [f"{'group':9s} {'rig':15s} {'n':>3s} {'diverged':>8s} {'decided':>7s} {'hits':>5s} "
             f"{'hit rate':>8s}   LCO pitch amplitude error (median |e|, worst |e|, n) by U/U_f"]
    groups = sorted({r["group"] for r in rows}) + ["all"]
    rigs = sorted({r["rig"] for r in rows}) + ["all"]
    for g in groups:
        for rig in rigs:
            sel = [r for r in rows if g in ("all", r["group"]) and rig in ("all", r["rig"])]
            dec = [r for r in sel if r["forecast"] in ("supercritical", "subcritical")]
            hits = sum(r["forecast"] == r["true_criticality"] for r in dec)
            rate = f"{100 * hits / len(dec):.0f} %" if dec else "-"
            errs: dict[float, list[float]] = {}
            cover: dict[float, list[bool]] = {}
            for r in dec:
                if r["forecast"] == r["true_criticality"]:
                    for f, e in r.get("lco_error", {}).items():
                        errs.setdefault(float(f), []).append(abs(e))
                        cover.setdefault(float(f), []).append(r.get("lco_in_band", {}).get(f, False))
            lco = "; ".join(f"{f:.2f}: {100 * np.median(e):.0f} %, {100 * max(e):.0f} %, {len(e)}, "
                            f"{sum(cover[f])} in band" for f, e in sorted(errs.items()))
            lines.append(f"{g:9s} {rig:15s} {len(sel):3d} {sum(r['forecast'] == 'diverged' for r in sel):8d} "
                         f"{len(dec):7d} {hits:5d} {rate:>8s}   {lco or '-'}")
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--sessions", type=int, default=None, help="36 report / 24 tuning seeds")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--tune", action="store_true", help="the tuning seeds 0-23 instead")
    ap.add_argument("--first-seed", type=int, default=1000, help="first report seed (1000; 2000: the fresh set)")
    ap.add_argument("--diag", action="store_true", help="print each dwell's beta against the truth's")
    ap.add_argument("--json", help="write the rows here")
    ap.add_argument("--null", action="store_true",
                    help="diagnosis: springs 1e-6 of the drawn (beta ~ 0): every decision is false")
    args = ap.parse_args(argv)
    n = args.sessions or (24 if args.tune else 36)
    seeds = range(n) if args.tune else range(args.first_seed, args.first_seed + n)
    t0 = time.perf_counter()
    specs = [draw_forecast_spec(s, args.null) for s in seeds]
    with Pool(args.workers) as pool:
        rows = pool.map(run_session, specs, chunksize=1)
    for r in rows:
        print(f"seed {r['seed']:5d} {r['rig']:15s} {r['group']:8s} {r['kind']:28s} top {r['top_fraction']:.2f} "
              f"pluck {r['pluck_mm']:4.1f} mm turb {r['turbulence_mps']:.3f}  truth {r['true_criticality']:13s} "
              f"beta_f {r['true_beta']:8.1f}  forecast {r['forecast']:13s} "
              + (f"{r.get('beta', math.nan):8.3g} +/- {r.get('beta_std', math.nan):.2g}" if 'beta' in r else "")
              + ("  " + r.get("reason", "")[:90] if r["forecast"] in ("undetermined", "diverged") else ""),
              flush=True)
        if args.diag:
            for u, b, s, bt in r.get("per_speed", []):
                print(f"      U {u:6.2f} ({u / r['true_mps']:.2f} U_f) beta {b:9.3g} +/- {s:8.2g}  "
                      f"truth {bt:8.3g}  z {(b - bt) / s:+5.1f}")
    finish(rows, table(rows), t0, args.workers, args.json)
    return 0


if __name__ == "__main__":
    sys.exit(main())
