"""Validation campaign of the flutter prediction on random simulated sessions.

Each session is drawn at random (see ``draw_spec``): the rig (abdelkefi2013 or
bristol_model1), a *hidden* truth whose c_a, c_h (log-normal, 20 %) and k_a0, k_h (3 %)
differ from the config the analysis is given as its prior, 4-6 speeds between 0.45 and
0.92 of the true U_f, dwells of 30-90 s with a 1-6 mm plunge pluck at the start of each,
Dryden turbulence 0-0.1 m/s and plunge/accelerometer noise 0.5-3x the default. The
session is simulated by the rig simulator (the code of the simulator node) and analysed
by ``analyse_session`` (the code of ``aeroelastic-twin analyse``) with the config as
prior model. Truth: the linear flutter speed of the hidden rig (physics.flutter).

Printed per rig: median and worst |error| of the fused prediction, the 95 % band's
coverage (of the non-null predictions), null predictions, constraint violations
(prediction or band at or below the highest speed flown stable), false LCO-onset alarms
(an onset reported though every
speed flown is below U_f), the forecast's criticality hits among the sessions where it is
not ``undetermined`` (truth: the hidden rig's normal form; abdelkefi2013 is
supercritical, bristol_model1 subcritical), the number and worst |error| of the
predictions with a ``narrow_band`` (fusion.FusionSettings.narrow_half_width), and the
methods used.

Thresholds of the fusion were chosen on the tuning seeds (``--tune``: seeds 0-11) and
are reported on the others (default: seeds 1000-1035); ``--tune --sessions 40`` runs
tuning seeds 0-39 (the fused band's calibration factor, the damping extrapolation's band
factor and the free-decay background std were chosen there: docs/estimation.md, "Which
identified quantity is wrong").

    .venv/bin/python bench/bench_campaign.py [--sessions N] [--first-seed S] [--workers 2] [--tune] [--json F]
        [--rig bristol_model1] [--linear-truth] [--no-turbulence]

The last three are diagnoses of a bias (docs/estimation.md, "The low bias on
bristol_model1"): one rig's seeds only, the hidden rig without its nonlinear springs,
no turbulence.
"""
from __future__ import annotations

import argparse
import json
import math
import sys
import time
from multiprocessing import Pool

import numpy as np

RIGS = ("abdelkefi2013.yaml", "bristol_model1.yaml")


def draw_spec(seed: int) -> dict:
    """A random session description (all SI): rig, hidden parameter factors, schedule."""
    rng = np.random.default_rng(seed)
    n = int(rng.integers(4, 7))
    lo, hi = rng.uniform(0.45, 0.6), rng.uniform(0.8, 0.92)
    fractions = np.linspace(lo, hi, n)
    return {
        "seed": int(seed),
        "rig": RIGS[seed % 2],
        "factors": {"c_a": float(np.exp(rng.normal(0, 0.2))), "c_h": float(np.exp(rng.normal(0, 0.2))),
                    "k_a0": float(np.exp(rng.normal(0, 0.03))), "k_h": float(np.exp(rng.normal(0, 0.03)))},
        "fractions": fractions.tolist(),
        "dwell_s": float(rng.uniform(30, 90)),
        "pluck_m": float(rng.uniform(0.001, 0.006)),
        "turbulence_mps": float(rng.uniform(0.0, 0.1)),
        "noise_factor": float(rng.uniform(0.5, 3.0)),
    }


def hidden_rig(spec: dict):
    """(prior params, true params, true U_f m/s) of a spec."""
    from aeroelastic_twin.physics.flutter import flutter_speed
    from aeroelastic_twin.physics.model import AeroelasticModel
    from aeroelastic_twin.physics.parameters import load_parameters

    prior = load_parameters(spec["rig"])
    truth = prior.replace(**{k: getattr(prior, k) * f for k, f in spec["factors"].items()})
    if spec.get("linear_truth"):  # diagnosis: the hidden rig without its nonlinear springs
        truth = truth.replace(effects={})
    if spec.get("effects") is not None:  # bench_forecast: hidden nonlinear springs
        truth = truth.replace(effects=spec["effects"])
    return prior, truth, flutter_speed(AeroelasticModel(truth)).flutter_speed_mps


def simulate_session(spec: dict):
    """(SessionData, prior params, true U_f, speeds flown m/s) of a spec."""
    import dataclasses

    from aeroelastic_twin.rig.schedule import SpeedSchedule
    from aeroelastic_twin.rig.sensors import SensorConfig
    from aeroelastic_twin.rig.simulator import RigSimulator
    from aeroelastic_twin.session.data import SessionData

    prior, truth, U_f = hidden_rig(spec)
    speeds = [round(f * U_f, 2) for f in spec["fractions"]]
    schedule = SpeedSchedule.steps(speeds, spec["dwell_s"], 0.0)
    base = SensorConfig()
    sensors = dataclasses.replace(base, plunge_noise_std=base.plunge_noise_std * spec["noise_factor"],
                                  accel_noise_std=base.accel_noise_std * spec["noise_factor"])
    plucks = [(start, spec["pluck_m"]) for _u, start, _e in schedule.dwells()]
    sim = RigSimulator(truth, sensors, schedule, turbulence_intensity_mps=spec["turbulence_mps"],
                       plucks=plucks, seed=spec["seed"])
    b = sim.run(float(schedule.duration))
    session = SessionData.from_arrays(pitch=(b.t, b.pitch, b.pitch_rate),
                                      plunge=(b.accel_t, b.plunge, b.plunge_rate),
                                      accel=(b.accel_t, b.accel), airspeed=(b.airspeed_t, b.airspeed),
                                      source=f"campaign seed {spec['seed']}")
    return session, prior, U_f, speeds


def true_criticality(spec: dict) -> str:
    """Criticality of the hidden rig's Hopf (nonlinear.normal_form, first Lyapunov
    coefficient): the truth of the forecast."""
    from aeroelastic_twin.nonlinear.normal_form import hopf_normal_form
    from aeroelastic_twin.physics.model import AeroelasticModel

    _prior, truth, U_f = hidden_rig(spec)
    if not truth.effects:
        return "none"  # a linear rig has no LCO: no criticality to forecast
    return hopf_normal_form(AeroelasticModel(truth), U_f).criticality


def run_session(spec: dict) -> dict:
    """Simulate and analyse one session; the outcome row."""
    from aeroelastic_twin.session.analysis import analyse_session

    t0 = time.perf_counter()
    session, prior, U_f, speeds = simulate_session(spec)
    res = analyse_session(session, params=prior, show_progress=False)
    f = res.fused
    U, lo, hi, U_s = f.flutter_speed_mps, f.low_mps, f.high_mps, f.highest_stable_speed_mps
    row = {"seed": spec["seed"], "rig": spec["rig"].split(".")[0], "true_mps": U_f,
           "predicted_mps": U, "low_mps": lo, "high_mps": hi, "stable_mps": U_s,
           "top_fraction": max(speeds) / U_f, "used": list(f.used_methods), "reason": f.reason,
           "methods": {m.method: m.flutter_speed_mps for m in f.methods},
           "onset_mps": res.lco_onset_speed_mps, "narrow_band": f.narrow_band,
           "wall_s": time.perf_counter() - t0}
    row["forecast"] = res.forecast.criticality if res.forecast is not None else "undetermined"
    row["forecast_per_speed"] = list(res.forecast.per_speed) if res.forecast is not None else []
    row["forecast_confidence"] = res.forecast.confidence if res.forecast is not None else 0.0
    row["true_criticality"] = true_criticality(spec)
    row["error"] = U / U_f - 1 if math.isfinite(U) else math.nan
    row["covered"] = bool(math.isfinite(U) and lo <= U_f <= hi)
    row["violation"] = bool(math.isfinite(U) and math.isfinite(U_s) and (U <= U_s or lo < U_s))
    row["false_onset"] = bool(math.isfinite(res.lco_onset_speed_mps))  # every speed < U_f
    row["calm_warned"] = any("flown without a limit cycle" in w for w in f.warnings)
    return row


def table(rows: list[dict]) -> str:
    lines = [f"{'rig':16s} {'n':>3s} {'median|e|':>9s} {'worst|e|':>8s} {'coverage':>8s} "
             f"{'nulls':>5s} {'viol.':>5s} {'false onset':>11s} {'forecast hits':>13s} "
             f"{'narrow band: n, worst|e|':>24s} {'calm warned':>11s}  methods used"]
    for rig in sorted({r["rig"] for r in rows}) + ["all"]:
        sel = [r for r in rows if rig in ("all", r["rig"])]
        err = np.array([abs(r["error"]) for r in sel if math.isfinite(r["error"])])
        used: dict[str, int] = {}
        for r in sel:
            for m in r["used"]:
                used[m] = used.get(m, 0) + 1
        med = f"{100 * np.median(err):.2f} %" if err.size else "-"
        worst = f"{100 * err.max():.2f} %" if err.size else "-"
        # coverage of the predictions made (a null is an honest 'cannot tell', counted apart)
        made = [r for r in sel if math.isfinite(r["error"])]
        cov = f"{100 * np.mean([r['covered'] for r in made]):.0f} %" if made else "-"
        decided = [r for r in sel if r.get("forecast", "undetermined") != "undetermined"]
        hits = f"{sum(r['forecast'] == r['true_criticality'] for r in decided)}/{len(decided)}"
        sure = [abs(r["error"]) for r in made if r.get("narrow_band")]
        sure_txt = f"{len(sure)}, {100 * max(sure):.2f} %" if sure else "0, -"
        lines.append(f"{rig:16s} {len(sel):3d} {med:>9s} {worst:>8s} {cov:>8s} "
                     f"{sum(not math.isfinite(r['error']) for r in sel):5d} "
                     f"{sum(r['violation'] for r in sel):5d} {sum(r['false_onset'] for r in sel):11d} "
                     f"{hits:>13s} {sure_txt:>24s} {sum(r.get('calm_warned', False) for r in sel):11d}  "
                     + ", ".join(f"{k} {v}" for k, v in sorted(used.items())))
    return "\n".join(lines)


def finish(rows: list[dict], table_text: str, t0: float, workers: int, json_path: str | None) -> None:
    """Print a campaign's table and wall time; write its rows as JSON if asked (the end of
    every campaign bench: this one, bench_forecast.py, bench_independent.py)."""
    print(table_text)
    print(f"{len(rows)} sessions in {time.perf_counter() - t0:.0f} s wall ({workers} worker(s))")
    if json_path:
        with open(json_path, "w") as fh:
            json.dump(rows, fh, indent=1, default=float)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--sessions", type=int, default=None, help="36 report / 12 tuning seeds")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--tune", action="store_true", help="the tuning seeds 0-11 instead")
    ap.add_argument("--first-seed", type=int, help="seeds from this one (tuning 0-39, report 1000-1035)")
    ap.add_argument("--json", help="write the rows here")
    ap.add_argument("--rig", choices=[r.split(".")[0] for r in RIGS], help="only this rig's seeds")
    ap.add_argument("--linear-truth", action="store_true",
                    help="diagnosis: simulate the hidden rig without its nonlinear springs")
    ap.add_argument("--no-turbulence", action="store_true", help="diagnosis: turbulence 0 m/s")
    args = ap.parse_args(argv)
    # tuning seeds 0-11 (0..n-1 with --sessions n); report seeds from 1000
    n = args.sessions or (12 if args.tune else 36)
    first = args.first_seed if args.first_seed is not None else (0 if args.tune else 1000)
    seeds = range(first, first + n)
    specs = [draw_spec(s) for s in seeds]
    specs = [dict(sp, linear_truth=args.linear_truth,
                  turbulence_mps=0.0 if args.no_turbulence else sp["turbulence_mps"])
             for sp in specs if args.rig is None or sp["rig"].startswith(args.rig)]
    t0 = time.perf_counter()
    with Pool(args.workers) as pool:
        rows = pool.map(run_session, specs, chunksize=1)
    for r in rows:
        print(f"seed {r['seed']:5d} {r['rig']:15s} U_f {r['true_mps']:6.3f} top {r['top_fraction']:.2f} "
              f"pred {r['predicted_mps']:7.3f} [{r['low_mps']:7.3f}, {r['high_mps']:7.3f}] "
              f"err {100 * r['error']:+6.2f} % {'in ' if r['covered'] else 'OUT'} "
              f"{'+'.join(r['used']) or r['reason'][:60]}  forecast {r['forecast']} "
              f"(truth {r['true_criticality']})  "
              + " ".join(f"{k[:5]} {v:.3f}" for k, v in r["methods"].items()), flush=True)
    finish(rows, table(rows), t0, args.workers, args.json)
    return 0


if __name__ == "__main__":
    sys.exit(main())
