"""Sensor-fault campaign: LCO amplitudes from faulty sensors, flagged or not, and how wrong.

Each session is one dwell of 50 s (after 40 s of settling, not recorded) at 1.02-1.10 U_f
of abdelkefi2013 (supercritical; started on the normal form's cycle) or bristol_model1
(subcritical; started at 0.1 rad, onto its large cycle), simulated by the project's rig
simulator (rig.simulator.RigSimulator, the simulator node's code: 1 kHz encoder, 500 Hz
plunge, 20 Hz airspeed, Dryden gust 0.01 m/s).
One fault is injected into one recorded channel (pitch or plunge, drawn):

``clip``      saturation at 40-95 % of the clean amplitude about the mean (one side in 30 %)
``spikes``    10-60 bursts of 1-5 samples, 2-20 amplitudes off
``stuck``     10-40 runs of 20-200 ms held at their first value
``nan``       10-40 runs of 5-300 ms of NaN
``dropout``   10-40 runs of 10-500 ms of samples missing
``quantise``  a coarse sensor: 5-40 counts per amplitude
``gain_step`` the gain changes by 5-20 % (up or down) at 30-70 % of the dwell
``offset_step`` the zero moves by 10-50 % of the amplitude at 30-70 % of the dwell
``jitter``    stamps off by N(0, 50-500 us) (values at the true instants)

Both the clean and the faulty session are analysed by ``analyse_session`` (the code of
``aeroelastic-twin analyse``). Printed per fault class: sessions, flagged (a data-quality
warning on the hit topic, and which rule), the amplitude error of the hit channel against
the clean record's (median and worst |error|) and against the truth (the simulator's states,
lco.characterize over the same window), the band coverage of a reconstructed (clipped)
amplitude (clean amplitude within 1.96 std), nulls; then each session.

``--live`` feeds the clean and the faulty session instead to the live estimator core
(estimation.online.OnlineEstimator, through the node's glitch filter, in 0.5 s blocks as
bench_independent.run_online) and prints per fault class: estimates with a NaN measured
amplitude of the hit channel while the clean session's estimate is in LCO, the LCO-onset
delay against the clean session, the amplitude error against the clean session's estimate
at the same stamp (median / worst, in LCO), estimates warning of a gain step (faulty /
clean sessions), the samples the core masked in the clean sessions (none expected), and for
spikes and stuck runs the hit channel's samples not passed on as read live against those
``analyse``'s rules mask on the whole faulty record (session.quality.check_channel). (The
core masks stuck runs and spikes itself with ``analyse``'s rules, online._Masker, the spike
limit on the record's scale so far; the glitch filter only refuses values far out of range.)
"Before" is online.py as committed (git HEAD) on the faulty session; its clean session is
the working tree's (the same where the working tree masks nothing in it).

Seeds 0-35 are the tuning seeds (thresholds of the clipped-amplitude fit and of the
gain-step check were chosen on them); 100-171 the report seeds (``--report``).

    .venv/bin/python bench/bench_sensor_faults.py [--report] [--live] [--seeds A B] [--fault F] [--json F]
"""
from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # as the nodes run (nodes/__init__.py): small matrices

import numpy as np  # noqa: E402

RIGS = ("abdelkefi2013.yaml", "bristol_model1.yaml")
FAULTS = ("clip", "spikes", "stuck", "nan", "dropout", "quantise", "gain_step", "offset_step", "jitter")
DWELL_S = 50.0
#: Simulated before the recorded dwell (s), the cycle settling.
SETTLE_S = 40.0
TUNING = (0, 36)
REPORT = (100, 172)
#: Change of an amplitude that matters when the answer has no band of its own: the
#: tolerance of the data-quality tests (test_session_quality.py).
MATTERS = 0.02


def draw(seed: int) -> dict:
    rng = np.random.default_rng(seed)
    spec = {"seed": seed, "rig": RIGS[seed % 2], "fraction": float(rng.uniform(1.02, 1.10)),
            "fault": FAULTS[(seed // 2) % len(FAULTS)], "channel": "pitch" if rng.random() < 0.5 else "plunge"}
    f = spec["fault"]
    if f == "clip":
        spec["level"] = float(rng.uniform(0.4, 0.95))
        spec["one_sided"] = bool(rng.random() < 0.3)
    elif f == "spikes":
        spec["bursts"], spec["size"] = int(rng.integers(10, 61)), float(rng.uniform(2, 20))
    elif f in ("stuck", "nan", "dropout"):
        spec["runs"] = int(rng.integers(10, 41))
        spec["run_s"] = {"stuck": (0.02, 0.2), "nan": (0.005, 0.3), "dropout": (0.01, 0.5)}[f]
    elif f == "quantise":
        spec["counts"] = float(rng.uniform(5, 40))
    elif f == "gain_step":
        spec["gain"] = float(rng.choice([-1, 1]) * rng.uniform(0.05, 0.2))
        spec["at"] = float(rng.uniform(0.3, 0.7))
    elif f == "offset_step":
        spec["offset"] = float(rng.choice([-1, 1]) * rng.uniform(0.1, 0.5))
        spec["at"] = float(rng.uniform(0.3, 0.7))
    elif f == "jitter":
        spec["jitter_s"] = float(rng.uniform(50e-6, 500e-6))
    return spec


def simulate(spec: dict):
    """(SampleBlock, speed m/s) of the spec's dwell."""
    from aeroelastic_twin.estimation.lco_prediction import LcoPredictor
    from aeroelastic_twin.physics.model import ALPHA
    from aeroelastic_twin.physics.parameters import load_parameters
    from aeroelastic_twin.rig.schedule import SpeedSchedule
    from aeroelastic_twin.rig.simulator import RigSimulator

    params = load_parameters(spec["rig"])
    pred = LcoPredictor(params)
    U = round(spec["fraction"] * pred.flutter_speed_mps, 2)
    wave = pred.normal_form.waveform(U)
    if wave is not None:
        Z0 = wave[0]
    else:  # subcritical: no small cycle above U_f; a large start lands on the large one
        Z0 = pred.model.zero_state()
        Z0[ALPHA] = 0.1
    sim = RigSimulator(params, schedule=SpeedSchedule.constant(U, SETTLE_S + DWELL_S), turbulence_intensity_mps=0.01,
                       seed=spec["seed"], initial_state=Z0)
    sim.run(SETTLE_S)  # the normal form's cycle is a few % off the true one: let it settle
    return sim.run(DWELL_S), U


def arrays(b) -> dict:
    return {"pitch": [b.t.copy(), b.pitch.copy(), b.pitch_rate.copy()],
            "plunge": [b.accel_t.copy(), b.plunge.copy(), b.plunge_rate.copy()],
            "accel": [b.accel_t.copy(), b.accel.copy()], "airspeed": [b.airspeed_t.copy(), b.airspeed.copy()]}


def session_of(a: dict, source: str):
    from aeroelastic_twin.session.data import SessionData

    return SessionData.from_arrays(pitch=tuple(a["pitch"]), plunge=tuple(a["plunge"]), accel=tuple(a["accel"]),
                                   airspeed=tuple(a["airspeed"]), source=source)


def _runs(n: int, fs: float, count: int, length_s: tuple, rng) -> list[tuple[int, int]]:
    out = []
    for _ in range(count):
        m = max(int(rng.uniform(*length_s) * fs), 1)
        i = int(rng.integers(1, n - m - 1))
        out.append((i, i + m))
    return out


def inject(a: dict, spec: dict, amplitude: float, mean: float) -> dict:
    """The spec's fault on its channel; ``amplitude`` and ``mean`` of the clean channel."""
    rng = np.random.default_rng(10_000 + spec["seed"])
    a = {k: [v.copy() for v in vs] for k, vs in a.items()}
    t, x = a[spec["channel"]][0], a[spec["channel"]][1]
    fs = 1.0 / float(np.median(np.diff(t)))
    f = spec["fault"]
    if f == "clip":
        hi = mean + spec["level"] * amplitude
        lo = -np.inf if spec["one_sided"] else mean - spec["level"] * amplitude
        x[:] = np.clip(x, lo, hi)
    elif f == "spikes":
        for i, j in _runs(x.size, fs, spec["bursts"], (1 / fs, 5 / fs), rng):
            x[i:j] += rng.choice([-1, 1]) * spec["size"] * amplitude
    elif f == "stuck":
        for i, j in _runs(x.size, fs, spec["runs"], spec["run_s"], rng):
            x[i:j] = x[i]
    elif f == "nan":
        for i, j in _runs(x.size, fs, spec["runs"], spec["run_s"], rng):
            x[i:j] = np.nan
    elif f == "dropout":
        keep = np.ones(x.size, bool)
        for i, j in _runs(x.size, fs, spec["runs"], spec["run_s"], rng):
            keep[i:j] = False
        a[spec["channel"]] = [v[keep] for v in a[spec["channel"]]]
    elif f == "quantise":
        q = amplitude / spec["counts"]
        x[:] = q * np.round(x / q)
    elif f == "gain_step":
        x[t >= t[0] + spec["at"] * DWELL_S] *= 1.0 + spec["gain"]
    elif f == "offset_step":
        x[t >= t[0] + spec["at"] * DWELL_S] += spec["offset"] * amplitude
    elif f == "jitter":
        t += rng.normal(0.0, spec["jitter_s"], t.size)
    return a


def _segment(res):
    return max(res.segments, key=lambda r: r.segment.duration_s) if res.segments else None


def run(spec: dict) -> dict:
    from aeroelastic_twin.nonlinear.lco import characterize
    from aeroelastic_twin.physics.model import ALPHA, H
    from aeroelastic_twin.session.analysis import analyse_session

    t0 = time.perf_counter()
    b, U = simulate(spec)
    clean_a = arrays(b)
    clean = analyse_session(session_of(clean_a, f"faults seed {spec['seed']} clean"), show_progress=False)
    seg = _segment(clean)
    key = "alpha" if spec["channel"] == "pitch" else "h"
    c = seg.lco[key]
    faulty_a = inject(clean_a, spec, float(c["amplitude"]), float(c["mean"]))
    row = dict(spec, speed_mps=U, clean_is_lco=seg.is_lco,
               clean_warnings=[n for n in clean.notes if n.startswith("data quality")])
    try:
        res = analyse_session(session_of(faulty_a, f"faults seed {spec['seed']}"), show_progress=False)
    except Exception as exc:  # noqa: BLE001 - a refused session is an outcome
        row.update(error=f"{type(exc).__name__}: {exc}", wall_s=time.perf_counter() - t0)
        return row
    fseg = _segment(res)
    w0, w1 = seg.window_s
    sel = (b.t >= w0) & (b.t < w1)
    topic = "encoder/pitch" if key == "alpha" else "plunge"
    counts = (res.data_quality.get(topic, {}).get("analysis") or {}).get("counts", {})
    warnings = [n for n in res.notes if n.startswith("data quality")]
    hit_warnings = [w for w in warnings if topic in w or ("pitch" if key == "alpha" else "plunge") in w]
    for k, col in (("alpha", ALPHA), ("h", H)):
        truth = characterize(b.t[sel], b.Z[sel, col]).amplitude
        fd = fseg.lco.get(k, {}) if fseg is not None else {}
        row[k] = {"clean": float(seg.lco[k]["amplitude"]), "faulty": float(fd.get("amplitude", math.nan)),
                  "truth": float(truth), "std": float(fd.get("amplitude_std", math.nan)),
                  "read": float(fd.get("amplitude_read", math.nan)),
                  "valid_fraction": float(fd.get("reconstructed_fraction", math.nan))}
    row.update(is_lco=bool(fseg.is_lco) if fseg is not None else False,
               rules=sorted(r for r, n in counts.items() if n), warnings=hit_warnings,
               flagged=bool(hit_warnings), wall_s=time.perf_counter() - t0)
    return row


def _err(d: dict, ref: str) -> float:
    return d["faulty"] / d[ref] - 1.0 if d[ref] > 0 else math.nan


def summary(rows: list[dict]) -> str:
    lines = ["| fault | sessions | flagged (rules) | LCO kept | hit channel error vs clean: median / worst | "
             "vs truth: worst | clean vs truth: worst | reconstructed: covered / of | null | clean warned |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for f in FAULTS:
        rs = [r for r in rows if r["fault"] == f and "error" not in r]
        if not rs:
            continue
        hit = [r["alpha" if r["channel"] == "pitch" else "h"] for r in rs]
        e = np.abs([_err(d, "clean") for d in hit])
        et = np.abs([_err(d, "truth") for d in hit])
        ec = np.abs([d["clean"] / d["truth"] - 1 for d in hit])
        rules = sorted({x for r in rs for x in r["rules"]})
        rec = [d for d in hit if math.isfinite(d["std"])]
        cov = sum(abs(d["faulty"] - d["clean"]) <= 1.96 * d["std"] for d in rec)
        nulls = sum(not math.isfinite(d["faulty"]) for d in hit)
        fin = e[np.isfinite(e)]
        lines.append(f"| {f} | {len(rs)} | {sum(r['flagged'] for r in rs)} ({', '.join(rules) or '-'}) | "
                     f"{sum(r['is_lco'] for r in rs)}/{sum(r['clean_is_lco'] for r in rs)} | "
                     + (f"{100 * np.median(fin):.1f} % / {100 * np.max(fin):.1f} % | "
                        f"{100 * np.nanmax(et):.1f} % | " if fin.size else "- | - | ")
                     + f"{100 * np.max(ec):.1f} % | {cov} / {len(rec)} | {nulls} | "
                     f"{sum(bool(r['clean_warnings']) for r in rs)} |")
    return "\n".join(lines)


def detail(r: dict) -> str:
    if "error" in r:
        return f"{r['seed']:4d} {r['fault']:<11} {r['channel']:<6} ERROR {r['error']}"
    d = r["alpha" if r["channel"] == "pitch" else "h"]
    extra = {k: r[k] for k in ("level", "gain", "offset", "counts", "jitter_s", "runs", "bursts") if k in r}
    band = f" +- {1.96 * d['std'] / d['clean'] * 100:4.1f} %" if math.isfinite(d["std"]) else ""
    return (f"{r['seed']:4d} {r['rig'][:9]:<9} {r['fraction']:.3f} {r['fault']:<11} {r['channel']:<6} "
            f"{json.dumps(extra):<28} lco {int(r['is_lco'])}/{int(r['clean_is_lco'])} "
            f"err {100 * _err(d, 'clean'):+6.1f} %{band} (truth {100 * _err(d, 'truth'):+6.1f} %) "
            f"rules {','.join(r['rules']) or '-'}; {r['warnings'][-1][:150] if r['warnings'] else 'no warning'}")


def head_online():
    """estimation/online.py as committed (git HEAD), loaded beside the working tree's: the
    "before" of ``--live --head`` and of bench_estimator_intake's cost ratio, in one process."""
    import pathlib
    import subprocess
    import types

    name = "aeroelastic_twin.estimation._online_head"
    if name in sys.modules:
        return sys.modules[name]
    root = pathlib.Path(__file__).resolve().parents[1]
    src = subprocess.run(["git", "-C", str(root), "show", "HEAD:aeroelastic_twin/estimation/online.py"],
                         check=True, capture_output=True, text=True).stdout
    mod = types.ModuleType(name)
    sys.modules[name] = mod  # dataclasses look their module up
    exec(compile(src, "online.py@HEAD", "exec"), mod.__dict__)
    return mod


def live_estimates(params, a: dict, head: bool = False, masks: dict | None = None) -> list:
    """(stamp s, onset, pitch amplitude rad, plunge amplitude m, message) of each estimate of
    the live core fed the session ``a`` as the node would (its glitch filter, 0.5 s blocks).
    ``masks``: filled with, per channel, the samples the live masker masked by rule and the
    stamps of the raw samples it did not pass on as read (masked: filled or dropped, or
    refused by the glitch filter), up to the last sample it decided."""
    from aeroelastic_twin.estimation.online import OnlineEstimator
    from aeroelastic_twin.session.quality import StreamingChecker

    def glitch_filtered(t, x, min_width, angle=False):  # nodes/estimator.GLITCH_FILTERS (bench_independent's)
        checker = StreamingChecker(min_width=min_width, angle=angle)
        y = np.array([checker.take(v) for v in x.tolist()])
        return t[np.isfinite(y)], y[np.isfinite(y)]

    est = (head_online().OnlineEstimator if head else OnlineEstimator)(params)
    pitch = glitch_filtered(a["pitch"][0], a["pitch"][1], 0.5, angle=True)
    plunge = glitch_filtered(a["plunge"][0], a["plunge"][1], 0.1)
    feeds = ((*pitch, est.add_pitch), (*plunge, est.add_plunge), (*a["airspeed"], est.add_speed))
    out = []
    t_first = min(f[0][0] for f in feeds)
    for t0 in np.arange(t_first, max(f[0][-1] for f in feeds), 0.5):
        for t, v, add in feeds:
            i0, i1 = np.searchsorted(t, [t0, t0 + 0.5])
            add(t[i0:i1], v[i0:i1])
        e = est.update(float(t0 + 0.5))
        if e is not None:
            out.append((e.stamp_s, bool(e.lco_onset), e.lco_measured_pitch_amplitude_rad,
                        e.lco_measured_plunge_amplitude_m, e.message))
    if masks is not None and hasattr(est, "_dwell_record"):
        for name, topic in (("pitch", "encoder/pitch"), ("plunge", "plunge")):
            rec = est._dwell_record[topic]
            rec.consolidate(-np.inf)  # one dwell: every sample released so far
            t, x = a[name][0], a[name][1]
            upto = t <= rec.t[-1] if rec.t.size else np.zeros(t.size, bool)
            k = np.searchsorted(rec.t, t[upto])
            k = np.minimum(k, rec.t.size - 1)
            as_read = (rec.t[k] == t[upto]) & (rec.v[k] == x[upto])
            masks[name] = {"rules": dict(est._maskers[topic].masked), "removed": t[upto][~as_read],
                           "decided_to_s": float(rec.t[-1]) if rec.t.size else -np.inf}
    return out


def run_live(spec: dict) -> dict:
    """The live core on the clean and the faulty session of ``spec`` (``--live``): 'clean',
    'faulty' by the working tree's online.py, 'head' (the same two) by git HEAD's (before)."""
    from aeroelastic_twin.physics.parameters import load_parameters
    from aeroelastic_twin.session.analysis import analyse_session

    t0 = time.perf_counter()
    b, U = simulate(spec)
    clean_a = arrays(b)
    amplitude = mean = math.nan  # these faults do not scale with the clean amplitude: no analyse needed
    if spec["fault"] not in ("stuck", "nan", "dropout", "gain_step", "jitter"):
        clean = analyse_session(session_of(clean_a, f"faults seed {spec['seed']} clean"), show_progress=False)
        c = _segment(clean).lco["alpha" if spec["channel"] == "pitch" else "h"]
        amplitude, mean = float(c["amplitude"]), float(c["mean"])
    faulty_a = inject(clean_a, spec, amplitude, mean)
    params = load_parameters(spec["rig"])
    mc, mf = {}, {}
    row = dict(spec, speed_mps=U, clean=live_estimates(params, clean_a, masks=mc),
               faulty=live_estimates(params, faulty_a, masks=mf))
    # masked live on the clean session (should be none), and the hit channel's masked
    # samples live against those ``analyse``'s rules mask on the whole faulty record
    row["clean_masked"] = sum(n for m in mc.values() for n in m["rules"].values())
    row["faulty_masked"] = {k: m["rules"] for k, m in mf.items()}
    if spec["fault"] in ("spikes", "stuck"):
        from aeroelastic_twin.session.quality import check_channel

        ch = spec["channel"]
        t, x = faulty_a[ch][0], faulty_a[ch][1]
        rep = check_channel(t, x, angle=ch == "pitch")[1]
        upto = t <= mf[ch]["decided_to_s"]
        off = set(np.round(t[upto & ~rep.valid], 6))
        on = set(np.round(mf[ch]["removed"], 6))
        row["vs_offline"] = {"offline": len(off), "live": len(on), "live_only": len(on - off),
                             "offline_only": len(off - on)}
    # HEAD's estimates of the clean session are the working tree's where the working tree masks
    # nothing in it (clean_masked 0: no hole, no masked sample; the bench prints the count):
    # only the faulty session is run again (any fault may now be masked live, spikes too)
    row["head"] = dict(spec, clean=[e[:4] + ("",) for e in row["clean"]],
                       faulty=live_estimates(params, faulty_a, True))
    row["wall_s"] = time.perf_counter() - t0
    return row


def live_figures(r: dict) -> dict:
    """NaN amplitudes in LCO, onset delay (s), amplitude errors and gain-step warnings of a --live row."""
    j = 2 if r["channel"] == "pitch" else 3
    clean, faulty = r["clean"], r["faulty"]
    on_c = next((e[0] for e in clean if e[1]), math.nan)
    on_f = next((e[0] for e in faulty if e[1]), math.nan)
    by_stamp = {round(e[0], 3): e for e in faulty}
    in_lco = [(e, by_stamp.get(round(e[0], 3))) for e in clean if e[1]]
    nan = sum(f is None or not math.isfinite(f[j]) for _e, f in in_lco)
    err = [f[j] / e[j] - 1 for e, f in in_lco if f is not None and math.isfinite(f[j]) and e[j] > 0]
    step = "amplitude ratio stepped"
    return {"in_lco": len(in_lco), "nan": nan, "onset_clean_s": on_c, "delay_s": on_f - on_c,
            "lost": bool(math.isfinite(on_c) and not math.isfinite(on_f)),
            "err_median": float(np.median(np.abs(err))) if err else math.nan,
            "err_worst": float(err[int(np.argmax(np.abs(err)))]) if err else math.nan,
            "step_faulty": sum(step in f[4] for f in faulty), "step_clean": sum(step in e[4] for e in clean),
            "step_first_s": next((f[0] for f in faulty if step in f[4]), math.nan),
            "clean_masked": r.get("clean_masked", 0), "vs_offline": r.get("vs_offline")}


def live_detail(r: dict) -> str:
    g = live_figures(r)
    extra = {k: r[k] for k in ("level", "gain", "at", "runs", "bursts") if k in r}
    return (f"{r['seed']:4d} {r['rig'][:9]:<9} {r['fraction']:.3f} {r['fault']:<11} {r['channel']:<6} "
            f"{json.dumps(extra):<34} in LCO {g['in_lco']:3d}, NaN {g['nan']:3d}, onset clean "
            f"{g['onset_clean_s']:6.1f} s delay {g['delay_s']:+5.1f} s, err median {100 * g['err_median']:5.2f} % "
            f"worst {100 * g['err_worst']:+6.2f} %, gain-step WARN {g['step_faulty']} (clean {g['step_clean']}, "
            f"first {g['step_first_s']:.1f} s), clean masked {g['clean_masked']}"
            + (f", masked live / offline {v['live']} / {v['offline']} (live only {v['live_only']}, offline only "
               f"{v['offline_only']})" if (v := g["vs_offline"]) else ""))


def live_summary(rows: list[dict]) -> str:
    lines = ["| fault | sessions | estimates in LCO (clean) | NaN amplitude (hit channel) | "
             "onset delay: median / worst | onset lost | error vs clean: median / worst | "
             "gain-step WARN: sessions faulty / clean | clean samples masked | "
             "hit channel masked live / offline (live only, offline only) |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for f in FAULTS:
        gs = [live_figures(r) for r in rows if r["fault"] == f]
        if not gs:
            continue
        d = np.array([g["delay_s"] for g in gs], float)
        d = d[np.isfinite(d)]
        worst = [g["err_worst"] for g in gs if math.isfinite(g["err_worst"])]
        w = worst[int(np.argmax(np.abs(worst)))] if worst else math.nan
        med = np.nanmedian([g["err_median"] for g in gs])
        vs = [g["vs_offline"] for g in gs if g["vs_offline"]]
        cmp = (f"{sum(v['live'] for v in vs)} / {sum(v['offline'] for v in vs)} ({sum(v['live_only'] for v in vs)}, "
               f"{sum(v['offline_only'] for v in vs)})" if vs else "-")
        lines.append(f"| {f} | {len(gs)} | {sum(g['in_lco'] for g in gs)} | {sum(g['nan'] for g in gs)} | "
                     + (f"{np.median(d):+.1f} / {d[np.argmax(np.abs(d))]:+.1f} s | " if d.size else "- | ")
                     + f"{sum(g['lost'] for g in gs)} | {100 * med:.2f} % / {100 * w:+.2f} % | "
                     f"{sum(g['step_faulty'] > 0 for g in gs)} / {sum(g['step_clean'] > 0 for g in gs)} | "
                     f"{sum(g['clean_masked'] for g in gs)} | {cmp} |")
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--report", action="store_true", help="the report seeds (default: tuning seeds)")
    ap.add_argument("--seeds", type=int, nargs=2, metavar=("FIRST", "END"), help="seeds FIRST..END-1")
    ap.add_argument("--fault", choices=FAULTS, nargs="+", help="only these fault classes")
    ap.add_argument("--live", action="store_true", help="the live estimator core instead of analyse")
    ap.add_argument("--json", help="write the rows to this file")
    args = ap.parse_args(argv)
    first, end = args.seeds or (REPORT if args.report else TUNING)
    specs = [draw(s) for s in range(first, end)]
    specs = [s for s in specs if args.fault is None or s["fault"] in args.fault]
    rows, t0 = [], time.perf_counter()
    for spec in specs:
        r = run_live(spec) if args.live else run(spec)
        rows.append(r)
        if args.live:
            print("before", live_detail(r["head"]), "\nafter ", live_detail(r), flush=True)
        else:
            print(detail(r), flush=True)
    print(f"\nseeds {first}-{end - 1} ({'report' if args.report else 'tuning' if not args.seeds else 'chosen'}), "
          f"{len(rows)} sessions, {time.perf_counter() - t0:.0f} s\n")
    if args.live:
        print("before (online.py at git HEAD):\n" + live_summary([r["head"] for r in rows]))
        print("\nafter (working tree):\n" + live_summary(rows))
    else:
        print(summary(rows))
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(rows, fh, indent=1, default=float)
    return 0


if __name__ == "__main__":
    sys.exit(main())
