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
        [--rig bristol_model1] [--linear-truth] [--no-turbulence] [--random-rig] [--shapes]

``--rig``, ``--linear-truth``, ``--no-turbulence`` are diagnoses of a bias
(docs/estimation.md, "The low bias on bristol_model1"): one rig's seeds only, the hidden
rig without its nonlinear springs, no turbulence.

``--random-rig`` (seeds from 2000, apart from tuning 0-39 and report 1000-1035): every
threshold was chosen on the two shipped rigs, so each session's rig is instead drawn
around one of them (``draw_rig``): b 0.03-0.3 m, a -0.6..-0.2, x_a 0.1-0.4, the mass
ratio, m_w/m_T, r_a^2 and both damping ratios x0.5-2, the uncoupled frequency ratio 0.5-2,
the stiffnesses scaled so that U_f lands on a target in 5-30 m/s, k_a1/k_a0 +-0-20,
k_a2/k_a0 20-200 (super- and subcritical rigs). Draws without flutter in 5-30 m/s (or
with divergence below 1.5 U_f) are drawn again and counted. The analysis gets the drawn
rig as its prior; the hidden truth differs from it by the same factors, and the schedule,
pluck, noise and turbulence are those of the same seed's shipped-rig session.

``--shapes`` turns on the model update's fit of the flutter mode's shape and its readings
(docs/estimation.md, "The flutter mode's shape"; off by default).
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


# The random rigs' ranges (--random-rig): wide but physical, around both shipped rigs.
RANDOM_B_M = (0.03, 0.3)            # semi-chord, log-uniform (abdelkefi2013 0.0325, bristol 0.15)
RANDOM_A = (-0.6, -0.2)             # elastic axis, semi-chords
RANDOM_X_A = (0.1, 0.4)             # centre of mass behind the elastic axis, semi-chords
RANDOM_FACTOR = (0.5, 2.0)          # log-uniform factor on the mass ratio, m_w/m_T, r_a^2, dampings
RANDOM_FREQ_RATIO = (0.5, 2.0)      # uncoupled omega_h / omega_a, log-uniform
RANDOM_FLUTTER_MPS = (5.0, 30.0)    # the drawn rig's flutter speed must land here
RANDOM_K_A1 = (0.0, 20.0)           # |k_a1| / k_a0 (1/rad), either sign; shipped 4.2 and 13.9
RANDOM_K_A2 = (20.0, 200.0)         # k_a2 / k_a0 (1/rad^2), hardening; shipped 114 and 93


def _loguniform(rng, lo: float, hi: float) -> float:
    return float(np.exp(rng.uniform(np.log(lo), np.log(hi))))


def draw_rig(rng, base_name: str) -> tuple[dict, int]:
    """(rig YAML layout as a dict, number of rejected draws): a rig drawn around a shipped one.

    Geometry is drawn afresh (b, a, x_a); the masses keep the base rig's mass ratio
    m_T / (pi rho b^2), fraction m_w/m_T and radius of gyration r_a^2 = I_a/(m_w b^2), each
    times a factor 0.5-2 (so a larger chord is a heavier wing, not a kite); the dampings keep
    the base rig's damping ratios times 0.5-2; the uncoupled frequency ratio is 0.5-2 and both
    stiffnesses are scaled together so that U_f lands on a target drawn uniformly in
    RANDOM_FLUTTER_MPS (U_f ~ omega_a b at a fixed reduced speed; the dampings follow to
    keep their ratios). The pitch springs k_a1 (either sign), k_a2 (hardening) scale with k_a0, so
    both supercritical and subcritical rigs occur. A draw is rejected (and drawn again) if it
    has no flutter in 5-30 m/s, diverges below 1.5 U_f, or fails the parameter checks.
    """
    from aeroelastic_twin.errors import ParameterError, SolverError
    from aeroelastic_twin.physics.flutter import flutter_speed
    from aeroelastic_twin.physics.model import AeroelasticModel
    from aeroelastic_twin.physics.parameters import load_parameters

    base = load_parameters(base_name)
    mu0 = base.m_T / (math.pi * base.rho * base.b ** 2)
    ra2_0 = base.I_a / (base.m_w * base.b ** 2)
    za0 = base.c_a / (2 * math.sqrt(base.k_a0 * base.I_a))
    zh0 = base.c_h / (2 * math.sqrt(base.k_h * base.m_T))
    fa0 = math.sqrt(base.k_a0 / base.I_a)  # rad/s: the first guess, rescaled below
    lo_f, hi_f = RANDOM_FLUTTER_MPS
    rejected = 0
    while True:
        b = _loguniform(rng, *RANDOM_B_M)
        a = float(rng.uniform(*RANDOM_A))
        x_a = float(rng.uniform(*RANDOM_X_A))
        m_T = mu0 * _loguniform(rng, *RANDOM_FACTOR) * math.pi * base.rho * b ** 2
        m_w = min(0.9, base.m_w / base.m_T * _loguniform(rng, *RANDOM_FACTOR)) * m_T
        ra2 = max(ra2_0 * _loguniform(rng, *RANDOM_FACTOR), 1.2 * x_a ** 2)
        I_a = ra2 * m_w * b ** 2
        za = za0 * _loguniform(rng, *RANDOM_FACTOR)
        zh = zh0 * _loguniform(rng, *RANDOM_FACTOR)
        ratio = _loguniform(rng, *RANDOM_FREQ_RATIO)
        target = float(rng.uniform(lo_f, hi_f))
        k1 = float(rng.uniform(*RANDOM_K_A1)) * float(rng.choice([-1.0, 1.0]))
        # hardening cubic: a softening one has no bounded state (a pluck or a gust sends the
        # pitch past sqrt(k_a0/|k_a2|) and the integration diverges); a large |k_a1| makes the
        # Hopf subcritical (it enters beta squared), a small one leaves it supercritical
        k2 = float(rng.uniform(*RANDOM_K_A2))
        w_a = fa0
        params, U_f = None, math.nan
        try:
            for _ in range(3):  # U_f ~ omega_a: rescale the stiffnesses towards the target
                k_a0, k_h = I_a * w_a ** 2, m_T * (ratio * w_a) ** 2
                params = base.replace(
                    b=b, a=a, x_a=x_a, m_T=m_T, m_w=m_w, I_a=I_a, k_a0=k_a0, k_h=k_h,
                    c_a=2 * za * math.sqrt(k_a0 * I_a), c_h=2 * zh * math.sqrt(k_h * m_T),
                    effects={"pitch_quadratic_stiffness": {"k_a1": k1 * k_a0},
                             "pitch_cubic_stiffness": {"k_a2": k2 * k_a0}},
                    name=f"random_{base.name}")
                res = flutter_speed(AeroelasticModel(params), U_max=200.0)
                U_f = res.flutter_speed_mps
                if res.divergence_speed_mps is not None and res.divergence_speed_mps < 1.5 * U_f:
                    U_f = math.nan
                    break
                if lo_f <= U_f <= hi_f and abs(U_f / target - 1) < 0.1:
                    break
                w_a *= target / U_f
        except (ParameterError, SolverError):  # unphysical draw, no flutter below 200 m/s, unstable at rest
            U_f = math.nan
        if params is not None and lo_f <= U_f <= hi_f:
            return params.to_dict(), rejected
        rejected += 1


def draw_spec(seed: int, random_rig: bool = False) -> dict:
    """A random session description (all SI): rig, hidden parameter factors, schedule.
    With ``random_rig`` the rig is drawn around the shipped one (draw_rig) and carried in
    ``spec["rig_params"]``: the analysis gets it as its prior, the hidden truth differs by
    the same factors as for a shipped rig."""
    rng = np.random.default_rng(seed)
    n = int(rng.integers(4, 7))
    lo, hi = rng.uniform(0.45, 0.6), rng.uniform(0.8, 0.92)
    fractions = np.linspace(lo, hi, n)
    spec = {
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
    if random_rig:  # its own stream (seed, 1): the schedule, noise, pluck are the shipped seed's
        spec["rig_params"], spec["rejected_rigs"] = draw_rig(np.random.default_rng([seed, 1]), spec["rig"])
    return spec


def hidden_rig(spec: dict):
    """(prior params, true params, true U_f m/s) of a spec."""
    from aeroelastic_twin.physics.flutter import flutter_speed
    from aeroelastic_twin.physics.model import AeroelasticModel
    from aeroelastic_twin.physics.parameters import load_parameters, parameters_from_dict

    prior = (parameters_from_dict(spec["rig_params"], source="random rig") if spec.get("rig_params")
             else load_parameters(spec["rig"]))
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
    from aeroelastic_twin.session.analysis import AnalysisSettings, analyse_session

    t0 = time.perf_counter()
    session, prior, U_f, speeds = simulate_session(spec)
    # --shapes: the flutter mode's shape read and fitted by the model update (off by default)
    settings = AnalysisSettings(mode_shapes=bool(spec.get("model_shapes")))
    res = analyse_session(session, settings, params=prior, show_progress=False)
    f = res.fused
    U, lo, hi, U_s = f.flutter_speed_mps, f.low_mps, f.high_mps, f.highest_stable_speed_mps
    label = spec["rig"].split(".")[0]
    row = {"seed": spec["seed"], "rig": f"random~{label[:7]}" if spec.get("rig_params") else label, "true_mps": U_f,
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
    if spec.get("rig_params"):  # the drawn rig in --json: save_parameters of it reruns analyse --config
        row["rig_params"] = spec["rig_params"]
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
    ap.add_argument("--random-rig", action="store_true",
                    help="rigs drawn around the shipped ones (draw_rig); seeds from 2000")
    ap.add_argument("--shapes", action="store_true",
                    help="the model update also fits the flutter mode's shape (FusionSettings.model_shapes)")
    args = ap.parse_args(argv)
    # tuning seeds 0-11 (0..n-1 with --sessions n); report seeds from 1000
    n = args.sessions or (12 if args.tune else 36)
    first = args.first_seed if args.first_seed is not None else (
        0 if args.tune else 2000 if args.random_rig else 1000)
    seeds = range(first, first + n)
    specs = [draw_spec(s, random_rig=args.random_rig) for s in seeds]
    if args.random_rig:
        print(f"random rigs: {sum(sp['rejected_rigs'] for sp in specs)} draws rejected (no flutter in "
              f"{RANDOM_FLUTTER_MPS[0]:g}-{RANDOM_FLUTTER_MPS[1]:g} m/s or divergence below 1.5 U_f) "
              f"for {len(specs)} kept")
    specs = [dict(sp, linear_truth=args.linear_truth, model_shapes=args.shapes,
                  turbulence_mps=0.0 if args.no_turbulence else sp["turbulence_mps"])
             for sp in specs if args.rig is None or sp["rig"].startswith(args.rig)]
    t0 = time.perf_counter()
    rows = []
    with Pool(args.workers) as pool:  # each row printed as it comes (in seed order)
        for r in pool.imap(run_session, specs, chunksize=1):
            rows.append(r)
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
