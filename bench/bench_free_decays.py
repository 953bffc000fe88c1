"""Free decays found and fitted per dwell on the independent sessions of bench_independent.

For each session (bench_independent.draw_spec / simulate: plucks 0.3-4 s into a dwell, as
releases or hammer hits, glitch bursts, random forcing), ``analyse_session`` is run and,
per analysed dwell, this prints:

- how many plucks the bench simulated in the dwell and how many free decays
  ``estimation.dwell_id.detect_decay_events`` found there (a found event matches a
  simulated pluck when it starts within 0.5 s after it); found events matching no pluck
  are false detections (the detection is skipped when the code under test has none);
- the flutter mode's (the hidden rig's least-damped pole at the dwell's speed, from this
  bench's independent model) identified decay rate against the truth, as |error| and as
  z = error / std, and whether a free decay entered it (method contains 'free-decay');
- and bench_independent's table of the fused predictions of the same sessions.

Run it on the code before a change with PYTHONPATH pointing at a copy of that code.

    .venv/bin/python bench/bench_free_decays.py [--sessions 20] [--first-seed 100] [--workers 2]
"""
from __future__ import annotations

import argparse
import math
import os
import sys
from multiprocessing import Pool

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import bench_independent as bi  # noqa: E402


def true_flutter_pole(spec: dict, U: float) -> complex:
    """The hidden rig's least-damped oscillatory pole at U (m/s), 1/s."""
    _prior, truth = bi.hidden_truth(spec)
    lam = np.linalg.eigvals(bi.IndependentRig(bi.rig_dict(truth)).matrix(U))
    osc = lam[lam.imag > 1.0]
    return complex(osc[np.argmax(osc.real)])


def plucks_of(spec: dict, dwells: list) -> list[float]:
    """Times (s) of the plucks the bench simulated (as bench_independent.simulate)."""
    return [round(start + spec["pluck_delay_s"][k], 3) for k, (_U, start, _e) in enumerate(dwells)
            if spec["pluck_on"][k]]


def found_events(session, seg, modes) -> list[float] | None:
    """Start times (s) of the free decays dwell_id finds in the segment, as analyse feeds it
    (the quality-masked session), or None when the code has no detection."""
    from aeroelastic_twin.estimation import dwell_id
    from aeroelastic_twin.session.analysis import AnalysisSettings, dwell_settings, identification_input
    from aeroelastic_twin.session.quality import session_quality

    if not hasattr(dwell_id, "detect_decay_events") or modes is None:
        return None
    s = dwell_settings(AnalysisSettings())
    clean = session_quality(session)[0].cleaned()
    y, _ = identification_input(clean, seg.start_s, seg.end_s, s.decay_rate_hz)
    rates = modes.decay_rates
    beta = float(np.min(rates[rates > 0])) if np.any(rates > 0) else 0.1
    n_cap = int(s.decay_rate_hz * min(max(4.0 / beta, 3.0), s.decay_max_s))
    period = dwell_id._period_samples(modes, s.decay_rate_hz)
    events = dwell_id.detect_decay_events(y, s.decay_rate_hz, period, s, n_cap)
    return [seg.start_s + e.start / s.decay_rate_hz for e in events]


def run(seed: int) -> tuple[list[dict], dict]:
    """One row per analysed (upward, non-LCO) dwell of one session, and the session's
    outcome row as bench_independent prints it."""
    from aeroelastic_twin.session.analysis import analyse_session

    spec = bi.draw_spec(seed)
    sim = bi.simulate(spec)
    res = analyse_session(sim["session"], params=sim["prior"], show_progress=False)
    plucks = plucks_of(spec, sim["dwells"])
    rows = []
    for r in res.segments:
        seg = r.segment
        if r.is_lco or seg.direction != "up" or seg.speed_mps > sim["U_f"]:
            continue
        inside = [t for t in plucks if seg.start_s - 0.5 <= t < seg.end_s]
        found = found_events(sim["session"], seg, r.modes)
        row = {"seed": seed, "rig": spec["rig"].split(".")[0], "fraction": seg.speed_mps / sim["U_f"],
               "plucks": len(inside), "found": None, "matched": None, "false": None,
               "err": math.nan, "z": math.nan, "decay": False}
        if found is not None:
            hit = [t for t in inside if any(0 <= f - t <= 0.5 for f in found)]
            row.update(found=len(found), matched=len(hit),
                       false=sum(not any(0 <= f - t <= 0.5 for t in inside) for f in found))
        if r.modes is not None and r.modes.eigenvalues.size:
            lam = true_flutter_pole(spec, seg.speed_mps)
            j = int(np.argmin(np.abs(r.modes.eigenvalues - lam)))
            e = r.modes.decay_rates[j] - (-lam.real)
            row.update(err=abs(e) / -lam.real, z=e / r.modes.decay_rate_std[j],
                       decay="free-decay" in r.modes.method.split(",")[j])
        rows.append(row)
    head = {"seed": seed, "rig": spec["rig"].split(".")[0], "kind": spec["kind"],
            "excitation": spec["excitation"], "glitches": spec["glitches"], "exception": "",
            "true_mps": sim["U_f"], "top_fraction": max(d["fraction"] for d in sim["dwell_truth"])}
    head.update(bi.outcome(res, sim))
    return rows, head


def summary(rows: list[dict]) -> str:
    """Totals: plucks found, false detections, flutter-mode decay-rate errors."""
    n_p = sum(r["plucks"] for r in rows)
    have = [r for r in rows if r["found"] is not None]
    lines = []
    if have:
        lines.append(f"plucks simulated {n_p}, found {sum(r['matched'] for r in have)}, "
                     f"false detections {sum(r['false'] for r in have)} in {len(rows)} dwells")
    for name, sel in (("all dwells", rows), (">= 0.85 U_f", [r for r in rows if r["fraction"] >= 0.85])):
        err = np.array([r["err"] for r in sel if math.isfinite(r["err"])])
        z = np.array([r["z"] for r in sel if math.isfinite(r["z"])])
        if err.size:
            lines.append(f"{name:12s}: flutter-mode decay rate |error| median {100 * np.median(err):.1f} % "
                         f"90th pct {100 * np.quantile(err, 0.9):.1f} %, rms z {np.sqrt(np.mean(z**2)):.2f}, "
                         f"|z|<2 {np.mean(np.abs(z) < 2):.0%}, free decay used in "
                         f"{sum(r['decay'] for r in sel)}/{len(sel)} (n {err.size})")
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--sessions", type=int, default=20)
    ap.add_argument("--first-seed", type=int, default=100)
    ap.add_argument("--workers", type=int, default=1)
    args = ap.parse_args(argv)
    seeds = range(args.first_seed, args.first_seed + args.sessions)
    if args.workers > 1:
        with Pool(args.workers) as pool:
            per = pool.map(run, seeds, chunksize=1)
    else:
        per = [run(s) for s in seeds]
    rows = [r for p, _ in per for r in p]
    for r in rows:
        print(f"seed {r['seed']:4d} {r['rig']:14s} {r['fraction']:.2f} U_f plucks {r['plucks']} "
              f"found {r['found']} matched {r['matched']} false {r['false']} "
              f"decay-rate err {100 * r['err']:6.1f} % z {r['z']:+6.2f} free decay {r['decay']}")
    print(summary(rows))
    print(bi.table([h for _, h in per]))
    return 0


if __name__ == "__main__":
    sys.exit(main())
