"""Bias of output-only SSI-cov under tunnel turbulence, against the model's eigenvalues.

Linear rigs (bristol_model1, abdelkefi2013 with their effects removed) are simulated by
the rig simulator (rig/simulator.py, the campaign's sensors with a random noise factor
0.5-3x, Dryden gust 0.05-0.1 m/s) at fixed fractions of U_f, turbulence only (``--pluck``
adds a 1-6 mm plunge pluck at the start, as the campaign's dwells). Each record is cut and
averaged as ``analyse`` does (dwell_id.dwell_input, 0.5 s settle, 100 Hz) and identified
by modal_id.identify_modes with the model's poles as reference and the dwell's std floor
(dwell_id._floored). The gust's length scale sets its colour: L = 0.5 m is the rig's
(corner U / (2 pi L) ~ 3 Hz, at the modes), 0.01 m is white to ~150 Hz, 2 m a corner
below the modes.

Printed per rig, mode, length scale and SSI variant: mean decay-rate error (1/s), its
inverse-variance weighted mean +- std and that z, the rms of the per-record z-scores
(the reported std's calibration; 1 is right), the rms relative decay-rate error and the
mean frequency error (%). Truth: physics.flutter.eigenvalues of the simulated rig.

``--exact`` replaces the rig simulator by the linear model itself with the gust filter as
states, discretised exactly, no sensors (L = 0: a white gust): the identification alone.

Tuning seeds 0-9 (``--exact``: 0-39), report seeds 100-109 (100-139) (``--first-seed 100``).
Records are cached in ``--cache`` (npz), so variants cost only the identification. Findings
in docs/estimation.md, "SSI under turbulence".

    .venv/bin/python bench/bench_ssi_turbulence.py [--seeds 10] [--first-seed 0] [--duration 60]
        [--lengths 0.5,0.01,2] [--fractions 0.5,0.7,0.9] [--variants default,...] [--pluck]
        [--exact] [--per-fraction] [--rigs bristol_model1]
"""
from __future__ import annotations

import argparse
import dataclasses
import functools
import math
import os
import sys
import time

import numpy as np

RIGS = ("bristol_model1", "abdelkefi2013")

#: SSI variants: name -> ModalIdSettings overrides (block_rows is the dwell's, 30, unless given)
VARIANTS: dict[str, dict] = {
    "default": {},
    "i60": {"block_rows": 60},
    "i15": {"block_rows": 15},
    "orders6-10": {"orders": (6, 8, 10)},
    "orders16-30": {"orders": (16, 20, 24, 30)},
    "orders8-30": {"orders": (8, 12, 16, 20, 24, 30)},
    "i60_orders16-40": {"block_rows": 60, "orders": (16, 20, 24, 30, 40)},
    "skip5": {"skip_lags": 5},
    "skip15": {"skip_lags": 15},
}


def spec_of(rig: str, fraction: float, length_m: float, seed: int, duration_s: float, pluck: bool) -> dict:
    """A record's description: the random parts drawn from the seed (all SI)."""
    rng = np.random.default_rng([seed, RIGS.index(rig), int(round(100 * fraction))])
    return {"rig": rig, "fraction": fraction, "length_m": length_m, "seed": seed,
            "duration_s": duration_s, "turbulence_mps": float(rng.uniform(0.05, 0.1)),
            "noise_factor": float(rng.uniform(0.5, 3.0)),
            "pluck_m": float(rng.uniform(0.001, 0.006)) if pluck else 0.0}


@functools.lru_cache(maxsize=None)
def rig_model(rig: str):
    """(params without effects, model, U_f m/s) of a rig config."""
    from aeroelastic_twin.physics.flutter import flutter_speed
    from aeroelastic_twin.physics.model import AeroelasticModel
    from aeroelastic_twin.physics.parameters import load_parameters

    p = load_parameters(f"{rig}.yaml").replace(effects={})
    m = AeroelasticModel(p)
    return p, m, flutter_speed(m).flutter_speed_mps


def simulate(spec: dict, cache: str | None) -> tuple[np.ndarray, float, np.ndarray]:
    """(y_id [h, alpha] at 100 Hz, speed m/s, true oscillatory poles (2,) 1/s) of a record."""
    from aeroelastic_twin.estimation.dwell_id import dwell_input
    from aeroelastic_twin.physics.flutter import eigenvalues
    from aeroelastic_twin.rig.schedule import SpeedSchedule
    from aeroelastic_twin.rig.sensors import SensorConfig
    from aeroelastic_twin.rig.simulator import RigSimulator

    p, m, U_f = rig_model(spec["rig"])
    U = round(spec["fraction"] * U_f, 2)
    lam = np.asarray(eigenvalues(m, U))
    osc = lam[lam.imag > 1e-6]
    truth = osc[np.argsort(osc.imag)][:2]
    key = "{rig}_{fraction:.2f}_{length_m:g}_{seed}_{duration_s:g}_{pluck_m:.4f}".format(**spec)
    path = os.path.join(cache, key + ".npz") if cache else None
    if path and os.path.exists(path):
        return np.load(path)["y"], U, truth
    base = SensorConfig()
    sensors = dataclasses.replace(base, plunge_noise_std=base.plunge_noise_std * spec["noise_factor"],
                                  accel_noise_std=base.accel_noise_std * spec["noise_factor"])
    plucks = [(0.0, spec["pluck_m"])] if spec["pluck_m"] > 0 else []
    sim = RigSimulator(p, sensors, SpeedSchedule.steps([U], spec["duration_s"], 0.0),
                       turbulence_intensity_mps=spec["turbulence_mps"], turbulence_length_m=spec["length_m"],
                       plucks=plucks, seed=spec["seed"])
    b = sim.run(spec["duration_s"])
    y = dwell_input(b.accel_t, b.plunge, b.t, b.pitch, 0.5, spec["duration_s"], 100.0)
    if path:
        os.makedirs(cache, exist_ok=True)
        np.savez(path, y=y)
    return y, U, truth


def simulate_exact(spec: dict) -> tuple[np.ndarray, float, np.ndarray]:
    """As :func:`simulate`, but the linear model itself (physics.model.state_matrix, gust_input)
    with the gust filter as extra states (Dryden, T = L/U; L = 0: white), discretised
    exactly at 100 Hz (Van Loan), no sensors: [h, alpha] only, the stationary response."""
    import scipy.linalg

    from aeroelastic_twin.physics.model import ALPHA, H

    _p, m, U_f = rig_model(spec["rig"])
    U = round(spec["fraction"] * U_f, 2)
    A, e = m.state_matrix(U), m.gust_input(U)
    lam = np.linalg.eigvals(A)
    osc = lam[lam.imag > 1e-6]
    truth = osc[np.argsort(osc.imag)][:2]
    n = A.shape[0]
    if spec["length_m"] > 0:
        T = spec["length_m"] / U
        Aa = np.zeros((n + 2, n + 2))
        Aa[:n, :n] = A
        Aa[:n, n:] = np.outer(e, [1.0, math.sqrt(3.0) * T])  # H(s) = (1 + sqrt3 T s) / (1 + T s)^2
        Aa[n:, n:] = [[0.0, 1.0], [-1.0 / T**2, -2.0 / T]]
        Ba = np.r_[np.zeros(n + 1), 1.0 / T**2]
    else:
        Aa, Ba = A, e
    na, dt = Aa.shape[0], 0.01
    M = np.zeros((2 * na, 2 * na))
    M[:na, :na], M[:na, na:], M[na:, na:] = -Aa, np.outer(Ba, Ba), Aa.T
    E = scipy.linalg.expm(M * dt)
    Ad, Qd = E[na:, na:].T, E[na:, na:].T @ E[:na, na:]
    w, V = np.linalg.eigh(0.5 * (Qd + Qd.T))
    rng = np.random.default_rng([spec["seed"], RIGS.index(spec["rig"]), 7])
    n_skip, N = 2000, int(round(spec["duration_s"] / dt))  # 20 s of start-up dropped
    drive = rng.standard_normal((N + n_skip, na)) @ (V * np.sqrt(np.maximum(w, 0.0))).T
    X = np.empty((N + n_skip, na))
    x = np.zeros(na)
    for k in range(N + n_skip):
        x = Ad @ x + drive[k]
        X[k] = x
    return X[n_skip:][:, [H, ALPHA]], U, truth


def identify(y: np.ndarray, truth: np.ndarray, overrides: dict):
    """identify_modes as dwell_id.identify_ssi calls it (block rows 30, f_max 40 Hz, floor)."""
    from aeroelastic_twin.estimation.dwell_id import DwellIdSettings, _floored
    from aeroelastic_twin.estimation.modal_id import ModalIdSettings, identify_modes

    s = DwellIdSettings()
    kw = {"block_rows": s.block_rows, "n_segments": s.n_segments, "f_max_hz": 0.4 * s.rate_hz, **overrides}
    return _floored(identify_modes(y, s.rate_hz, ModalIdSettings(**kw), reference=truth), s)


def summary(rows: list[dict]) -> str:
    """One line per (rig, mode, L, variant)."""
    out = [f"{'rig':15s} {'mode':7s} {'L m':>5s} {'variant':18s} {'n':>3s} {'mean err +- sem':>16s} "
           f"{'median':>7s} {'log mean +- sem':>15s} {'wmean +- std':>17s} {'z':>6s} {'mean z':>6s} "
           f"{'rms z':>6s} {'rms rel':>8s} "
           f"{'f err':>7s} {'true':>6s}"]
    keys = sorted({(r["rig"], r["mode"], r["length_m"], r["variant"]) for r in rows},
                  key=lambda k: (k[0], k[1], -k[2] if k[2] == 0.5 else k[2], list(VARIANTS).index(k[3])))
    for rig, mode, L, var in keys:
        sel = [r for r in rows if (r["rig"], r["mode"], r["length_m"], r["variant"]) == (rig, mode, L, var)]
        ok = [r for r in sel if math.isfinite(r["err"])]
        if not ok:
            out.append(f"{rig:15s} {mode:7s} {L:5g} {var:18s} {len(sel):3d}  (not identified)")
            continue
        e = np.array([r["err"] for r in ok])
        s = np.array([r["std"] for r in ok])
        w = 1 / s**2
        wm, ws = float((w * e).sum() / w.sum()), float(1 / np.sqrt(w.sum()))
        z = e / s
        rel = np.array([r["err"] / r["true"] for r in ok])
        fe = np.array([r["f_err"] for r in ok])
        sem = float(e.std(ddof=1) / np.sqrt(e.size)) if e.size > 1 else math.nan
        # log of identified / true decay rate: the errors are skewed (a long upper tail)
        lg = np.log(np.maximum(1 + e / np.array([r["true"] for r in ok]), 1e-3))
        lsem = float(lg.std(ddof=1) / np.sqrt(lg.size)) if lg.size > 1 else math.nan
        out.append(f"{rig:15s} {mode:7s} {L:5g} {var:18s} {len(ok):3d} {e.mean():+7.3f} +- {sem:5.3f} "
                   f"{np.median(e):+7.3f} {100 * lg.mean():+6.1f} +- {100 * lsem:4.1f}% "
                   f"{wm:+8.3f} +- {ws:6.3f} {wm / ws:+6.1f} {z.mean():+6.2f} "
                   f"{np.sqrt(np.mean(z**2)):6.2f} "
                   f"{100 * np.sqrt(np.mean(rel**2)):7.1f}% {100 * fe.mean():+6.2f}% "
                   f"{np.mean([r['true'] for r in ok]):6.3f}")
    return "\n".join(out)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seeds", type=int, default=10)
    ap.add_argument("--first-seed", type=int, default=0, help="tuning 0-9, report 100-109")
    ap.add_argument("--duration", type=float, default=60.0, help="record length (s)")
    ap.add_argument("--lengths", default="0.5,0.01,2", help="gust length scales L (m)")
    ap.add_argument("--fractions", default="0.5,0.7,0.9", help="speeds as fractions of U_f")
    ap.add_argument("--rigs", default=",".join(RIGS))
    ap.add_argument("--variants", default=",".join(VARIANTS))
    ap.add_argument("--pluck", action="store_true", help="a 1-6 mm pluck at each record's start")
    ap.add_argument("--exact", action="store_true",
                    help="the linear model discretised exactly, no sensors (L = 0: white gust)")
    ap.add_argument("--per-fraction", action="store_true", help="one table per speed fraction")
    ap.add_argument("--cache", default="/tmp/bench_ssi_turbulence_cache", help="record cache ('' none)")
    args = ap.parse_args(argv)
    variants = args.variants.split(",")
    for v in variants:
        if v not in VARIANTS:
            print(f"--variants: unknown variant {v!r} (known: {', '.join(VARIANTS)})", file=sys.stderr)
            return 2
    lengths = [float(x) for x in args.lengths.split(",")]
    fractions = [float(x) for x in args.fractions.split(",")]
    t0 = time.perf_counter()
    rows = []
    for rig in args.rigs.split(","):
        for frac in fractions:
            for L in lengths:
                for seed in range(args.first_seed, args.first_seed + args.seeds):
                    spec = spec_of(rig, frac, L, seed, args.duration, args.pluck)
                    y, _U, truth = simulate_exact(spec) if args.exact else simulate(spec, args.cache or None)
                    for var in variants:
                        try:
                            est = identify(y, truth, VARIANTS[var])
                            lam, std = est.eigenvalues, est.decay_rate_std
                        except Exception:  # noqa: BLE001 - a failed identification is a row too
                            lam, std = np.full(2, np.nan + 0j), np.full(2, np.nan)
                        flutter = int(np.argmax(truth.real))
                        for k in range(2):
                            name = "flutter" if k == flutter else "other"
                            rows.append({"rig": rig, "mode": name, "length_m": L, "variant": var,
                                         "fraction": frac, "seed": seed, "true": -truth[k].real,
                                         "err": -lam[k].real + truth[k].real, "std": std[k],
                                         "f_err": lam[k].imag / truth[k].imag - 1})
    groups = [(None, rows)] if not args.per_fraction else [(f, [r for r in rows if r["fraction"] == f])
                                                          for f in fractions]
    for f, sel in groups:
        if f is not None:
            print(f"-- {f:.2f} U_f")
        print(summary(sel))
    print(f"seeds {args.first_seed}-{args.first_seed + args.seeds - 1}, {args.duration:g} s records"
          f"{', pluck' if args.pluck else ''}{', exact linear model' if args.exact else ''}; "
          f"{time.perf_counter() - t0:.0f} s wall")
    return 0


if __name__ == "__main__":
    sys.exit(main())
