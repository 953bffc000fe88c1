"""Diagnosis (issue 12): slow-sweep windows' free decays and flutter-mode std calibration,
and the fused prediction with the model update's reweighting off and on.

Sweep sessions are built as test/test_estimation_sweep.py builds its one (the simulate CLI,
abdelkefi2013, 6 m/s then a ramp to 10.4 m/s in 220 s, 3 mm plucks every 20 s, turbulence
0.03 m/s), varying the seed; campaign sessions as bench/bench_campaign.py draws them. Per
usable row: the flutter-mode pole against the true rig's pole at the pole's own speed,
z = (identified - true) Re lambda / std (the row's decay-rate std), whether free decays
were found (the dwell's note). The rows are kept (pickle) so fusion variants re-run without
re-identifying.

    PYTHONPATH=. .venv/bin/python bench/diag_sweep_stds.py sweep 1 2 3 --out DIR
    PYTHONPATH=. .venv/bin/python bench/diag_sweep_stds.py campaign 0 1 2 --out DIR
    PYTHONPATH=. .venv/bin/python bench/diag_sweep_stds.py fuse DIR [--passes 2 --floor 0.1 --cal 0.92]
"""
from __future__ import annotations

import argparse
import math
import os
import pickle
import subprocess
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))


def _sweep_session(seed: int, cache: str):
    from aeroelastic_twin.bags import bagio
    from aeroelastic_twin.physics.parameters import load_parameters

    folder = os.path.join(cache, f"sweep_bag_{seed}")
    if not os.path.isdir(folder):
        os.makedirs(cache, exist_ok=True)
        sched = os.path.join(cache, "sweep.yaml")
        with open(sched, "w") as fh:
            fh.write("segments:\n  - {speed: 6.0, dwell: 10}\n  - {ramp_to: 10.4, duration: 220}\n")
        plucks = [a for t in range(14, 231, 20) for a in ("--pluck", f"{t}:0.003")]
        subprocess.run([sys.executable, "-m", "aeroelastic_twin.cli", "simulate", "--config", "abdelkefi2013.yaml",
                        "--schedule", sched, "--turbulence", "0.03", "--seed", str(seed), *plucks,
                        "--out", folder], check=True, capture_output=True, timeout=600)
    params = load_parameters("abdelkefi2013.yaml")
    return bagio.read_session(folder), params, params  # prior = truth


def _campaign_session(seed: int):
    import bench_campaign as bc

    spec = bc.draw_spec(seed)
    session, prior, _U_f, _speeds = bc.simulate_session(spec)
    _p, truth, _u = bc.hidden_rig(spec)
    return session, prior, truth


def analyse(kind: str, seed: int, out: str) -> dict:
    from aeroelastic_twin.estimation.dwell_analysis import usable_dwells
    from aeroelastic_twin.estimation.fusion import SpeedModes
    from aeroelastic_twin.physics.flutter import flutter_speed
    from aeroelastic_twin.physics.model import AeroelasticModel
    from aeroelastic_twin.session.analysis import AnalysisSettings, analyse_session

    t0 = time.perf_counter()
    session, prior, truth = _sweep_session(seed, out) if kind == "sweep" else _campaign_session(seed)
    res = analyse_session(session, AnalysisSettings(), params=prior, show_progress=False)
    tm = AeroelasticModel(truth)
    U_f = flutter_speed(tm).flutter_speed_mps
    notes = {round(r.segment.speed_mps, 3): (r.note, r.segment.sweep) for r in res.segments}
    by_speed = {}
    for seg, modes in usable_dwells([(r.segment, r.is_lco, r.modes) for r in res.segments]):
        by_speed[round(seg.speed_mps, 3)] = SpeedModes.from_estimate(seg.speed_mps, modes)
    win = []
    for key, r in by_speed.items():
        j = int(np.argmin(-r.eigenvalues.real))
        u = r.pole_speeds([j])[0][0]
        lam_t = np.linalg.eigvals(tm.state_matrix(float(u)))
        lam_t = lam_t[lam_t.imag > 1e-6]
        t = lam_t[int(np.argmin(np.abs(lam_t - r.eigenvalues[j])))]
        note, sweep = notes.get(key, ("", False))
        win.append({"speed": r.speed_mps, "pole_speed": u, "re": r.eigenvalues[j].real, "true_re": t.real,
                    "std": float(r.decay_rate_std[j]), "decay": "free deca" in note, "sweep": sweep,
                    "note": note})
    row = {"kind": kind, "seed": seed, "U_f": U_f, "rows": list(by_speed.values()), "prior": prior,
           "windows": win, "pred": res.fused.flutter_speed_mps, "lo": res.fused.low_mps, "hi": res.fused.high_mps,
           "wall": time.perf_counter() - t0}
    with open(os.path.join(out, f"{kind}_{seed}.pkl"), "wb") as fh:
        pickle.dump(row, fh)
    return row


def fuse(row: dict, passes: int, floor: float, cal: float):
    from aeroelastic_twin.estimation.fusion import FusionSettings, fuse_flutter_predictions
    from aeroelastic_twin.session.analysis import AnalysisSettings

    fs = FusionSettings(seed=0, model_reweight_passes=passes, model_decay_floor_rel=floor, band_calibration=cal)
    f = fuse_flutter_predictions(row["rows"], AnalysisSettings().rho, params=row["prior"], settings=fs)
    return f.flutter_speed_mps, f.low_mps, f.high_mps


def with_allowance(row: dict, std_per_s: float) -> dict:
    """``row`` with dwell_id.with_sweep_allowance applied offline to its sweep windows' rows."""
    import dataclasses

    if std_per_s <= 0:
        return row
    rows, wins = [], []
    for r, w in zip(row["rows"], row["windows"]):
        if w["sweep"]:
            d = np.hypot(r.decay_rate_std, std_per_s)
            r = dataclasses.replace(r, decay_rate_std=d, damping_std=d / np.abs(r.eigenvalues),
                                    decay_rate_std_abs=d)  # the whole std absolute, as dwell_id does
            w = dict(w, std=float(np.hypot(w["std"], std_per_s)))
        rows.append(r)
        wins.append(w)
    return dict(row, rows=rows, windows=wins)


def report(rows: list[dict], passes: int, floor: float, cal: float, allowance: float = 0.0) -> None:
    rows = [with_allowance(r, allowance) for r in rows]
    z, zs, ndec, nwin = [], [], 0, 0
    errs, cov = {}, {}
    for row in rows:
        U, lo, hi = fuse(row, passes, floor, cal)
        e = U / row["U_f"] - 1 if math.isfinite(U) else math.nan
        inside = bool(math.isfinite(U) and lo <= row["U_f"] <= hi)
        rig = "sweep" if row["kind"] == "sweep" else ("abdelkefi2013", "bristol_model1")[row["seed"] % 2]
        print(f"{row['kind']} {row['seed']:4d} U_f {row['U_f']:6.3f} pred {U:7.3f} [{lo:7.3f}, {hi:7.3f}] "
              f"err {100 * e:+6.2f} % {'in ' if inside else 'OUT'}  decays in "
              f"{sum(w['decay'] for w in row['windows'])}/{len(row['windows'])} rows")
        errs.setdefault(rig, []).append(e)
        cov.setdefault(rig, []).append(inside)
        for w in row["windows"]:
            zz = (w["re"] - w["true_re"]) / w["std"]
            z.append(zz)
            zs.append((w["sweep"], w["decay"], zz, w["re"] - w["true_re"], w["true_re"]))
            ndec += w["decay"]
            nwin += 1
    for rig, e in errs.items():
        e = np.array(e)
        ok = np.isfinite(e)
        print(f"  {rig}: median |e| {100 * np.median(np.abs(e[ok])):.2f} %  worst {100 * np.max(np.abs(e[ok])):.2f} %"
              f"  covered {sum(c for c, o in zip(cov[rig], ok) if o)} of {ok.sum()}  nulls {(~ok).sum()}")
    z = np.array(z)
    z = z[np.isfinite(z)]
    print(f"  flutter-mode z over {z.size} rows: rms {np.sqrt(np.mean(z ** 2)):.2f} mean {np.mean(z):+.2f} "
          f"|z|>2 {100 * np.mean(np.abs(z) > 2):.0f} %   free decays found in {ndec}/{nwin} rows")
    for name, pick in (("sweep windows", lambda s: s[0]), ("  with a free decay", lambda s: s[0] and s[1]),
                       ("  SSI alone", lambda s: s[0] and not s[1]), ("dwells", lambda s: not s[0]),
                       ("  with a free decay", lambda s: not s[0] and s[1])):
        sel = np.array([s[2] for s in zs if pick(s) and np.isfinite(s[2])])
        err = np.array([s[3] for s in zs if pick(s) and np.isfinite(s[2])])
        if sel.size:
            print(f"    {name}: n {sel.size} rms z {np.sqrt(np.mean(sel ** 2)):.2f} mean z {sel.mean():+.2f}"
                  f" |z|>2 {100 * np.mean(np.abs(sel) > 2):.0f} %  rms err {np.sqrt(np.mean(err ** 2)):.4f} 1/s")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("mode", choices=("sweep", "campaign", "fuse"))
    ap.add_argument("args", nargs="+")
    ap.add_argument("--out", default="/tmp/work9/a/runs")
    ap.add_argument("--passes", type=int, default=0)
    ap.add_argument("--floor", type=float, default=0.2)
    ap.add_argument("--cal", type=float, default=0.92)
    ap.add_argument("--sweep-std", type=float, default=0.0, help="fuse: sweep windows' allowance (1/s)")
    ap.add_argument("--verbose", action="store_true", help="fuse: every row's flutter-mode reading")
    a = ap.parse_args(argv)
    if a.mode == "fuse":
        rows = []
        for d in a.args:
            for f in sorted(os.listdir(d)):
                if f.endswith(".pkl"):
                    with open(os.path.join(d, f), "rb") as fh:
                        rows.append(pickle.load(fh))
        rows.sort(key=lambda r: (r["kind"], r["seed"]))
        report(rows, a.passes, a.floor, a.cal, a.sweep_std)
        if a.verbose:
            for r in rows:
                for w in r["windows"]:
                    print(f"{r['kind']} {r['seed']:4d} U {w['speed']:6.3f} (pole {w['pole_speed']:6.3f}) "
                          f"re {w['re']:+.4f} true {w['true_re']:+.4f} std {w['std']:.4f} "
                          f"z {(w['re'] - w['true_re']) / w['std']:+5.2f} {'decay' if w['decay'] else 'ssi  '} "
                          f"{w['note'][:90]}")
        return 0
    os.makedirs(a.out, exist_ok=True)
    for s in a.args:
        r = analyse(a.mode, int(s), a.out)
        print(f"{a.mode} {s}: {r['pred']:.3f} (U_f {r['U_f']:.3f}) decays in "
              f"{sum(w['decay'] for w in r['windows'])}/{len(r['windows'])} rows, {r['wall']:.0f} s", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
