"""The live session's report: numbers from the recorded bag and the rig model, the
overview plot, report.md and the printed summary.
"""
from __future__ import annotations

import math
import re
from pathlib import Path

import numpy as np


def _amplitude(x: np.ndarray) -> float:
    """Half the peak-to-peak of x (robust: 0.5-99.5 percentiles)."""
    if x.size < 10:
        return float("nan")
    lo, hi = np.percentile(x, [0.5, 99.5])
    return float(0.5 * (hi - lo))


def _model_truth(params) -> dict:
    """The rig model's linear flutter speed (m/s) and frequency (Hz); NaN if none."""
    from aeroelastic_twin.errors import NoFlutterError
    from aeroelastic_twin.physics.flutter import flutter_speed
    from aeroelastic_twin.physics.model import AeroelasticModel

    try:
        fr = flutter_speed(AeroelasticModel(params))
        return {"actual_flutter_speed_mps": fr.flutter_speed_mps,
                "actual_flutter_frequency_hz": fr.flutter_frequency_hz}
    except NoFlutterError:
        return {"actual_flutter_speed_mps": float("nan")}


def _measured_lco(data, speeds, dwells, times) -> dict:
    """Pitch (rad) and plunge (m) amplitudes over the last dwell's last 10 s (or half
    of the dwell if shorter): the LCO as measured."""
    t_end = times[-1]
    span = min(10.0, 0.5 * dwells[-1])
    sel = data.pitch.t >= t_end - span
    selh = data.plunge.t >= t_end - span
    return {"measured_lco_speed_mps": speeds[-1],
            "measured_lco_pitch_amplitude_rad": _amplitude(data.pitch.values["alpha"][sel]),
            "measured_lco_plunge_amplitude_m": _amplitude(data.plunge.values["h"][selh])}


def _recorded_estimates(bag: Path) -> list:
    """The estimator's outputs as the recorder wrote them, in bag order."""
    from aeroelastic_twin.bags.bagio import iter_raw, typestore
    from aeroelastic_twin.interface import ESTIMATE, estimate_from_message

    ts = typestore()
    return [estimate_from_message(ts.deserialize_cdr(raw, msgtype))
            for topic, msgtype, _, raw in iter_raw(bag) if topic.endswith(ESTIMATE)]


#: Episodes kept per status in the report: the first ones say what went wrong first.
MAX_EPISODES = 8
_NUMBER = re.compile(r"[-+]?\d+(\.\d*)?([eE][-+]?\d+)?")


def diagnostics_digest(bag: Path) -> dict:
    """What the nodes said on /diagnostics, as the recorder wrote it: per status name, the
    messages counted by level, the worst of OK/WARN/ERROR, and the WARN/ERROR/STALE episodes (one
    starts at WARN or above when the level changes or the message says something not said
    since it came, numbers aside; the first MAX_EPISODES kept), with their log time (s) from the bag's first
    message. The ERROR of a limit cycle above flutter is an episode too: the report says
    what the operator saw."""
    from aeroelastic_twin.bags.bagio import iter_raw, typestore
    from aeroelastic_twin.interface import DIAGNOSTICS, LEVEL_NAMES

    ts = typestore()
    out: dict[str, dict] = {}
    last: dict[str, tuple[int, str]] = {}
    t0 = None
    for topic, msgtype, t_ns, raw in iter_raw(bag):
        t0 = t_ns if t0 is None else t0
        if topic != DIAGNOSTICS:
            continue
        for st in ts.deserialize_cdr(raw, msgtype).status:
            code = int(st.level[0] if isinstance(st.level, (bytes, bytearray)) else st.level)
            d = out.setdefault(st.name, {"counts": {}, "worst_code": 0, "episodes": []})
            name = LEVEL_NAMES.get(code, str(code))
            d["counts"][name] = d["counts"].get(name, 0) + 1
            if code <= 2:  # OK < WARN < ERROR; STALE (no fresh input: also at the end) apart
                d["worst_code"] = max(d["worst_code"], code)
            # its clauses, numbers aside: "margin 0.24 < 0.3" is "margin 0.16 < 0.3"
            clauses = {_NUMBER.sub("#", c.strip()) for c in st.message.split(";")}
            was_code, was = last.get(st.name, (0, set()))
            new = code != was_code or not clauses <= was  # a level change, or something new said
            if code > 0 and new and len(d["episodes"]) < MAX_EPISODES:
                d["episodes"].append({"t_s": round((t_ns - t0) * 1e-9, 2), "level": name,
                                      "message": st.message[:300]})
            last[st.name] = (code, clauses | was if code == was_code else clauses)  # said since the level came
    for d in out.values():
        d["worst"] = LEVEL_NAMES.get(d.pop("worst_code"), "?")
    return out


def _last_finite(cols: dict, name: str, rows_ok: np.ndarray | None = None) -> float:
    """Last finite value of column ``name`` (optionally among ``rows_ok``); NaN if none."""
    col = cols[name]
    ok = np.isfinite(col) if rows_ok is None else np.isfinite(col) & rows_ok
    return float(col[ok][-1]) if ok.any() else float("nan")


def _flutter_before_last_step(cols: dict, estimates: list, speeds) -> dict:
    """Flutter predictions (m/s), each method's and the bifurcation forecast, as
    published from the speeds below the last step, plus their final values."""
    # The flutter prediction that matters is the one made before the last step,
    # from the speeds below flutter only: what the engineer sees before stepping up.
    # (not on the ramp to the last speed: a dwell of the estimator needs 20 s)
    top = speeds[-2] if len(speeds) > 1 else speeds[-1]
    below = cols["speed_mps"] <= top + 0.25
    s = {"predicted_flutter_speed_from_speeds_up_to_mps":
         float(np.nanmax(cols["speed_mps"][below])) if below.any() else float("nan")}
    for key in ("predicted_flutter_speed_mps", "predicted_flutter_speed_low_mps",
                "predicted_flutter_speed_high_mps"):
        s[key] = _last_finite(cols, key, below)
        s["final_" + key] = _last_finite(cols, key)
    s["model_flutter_speed_mps"] = _last_finite(cols, "model_flutter_speed_mps")
    # each method of the fusion and the bifurcation forecast, as the estimator
    # published them from the speeds below flutter (estimation.fusion)
    before = [e for e, ok in zip(estimates, below) if ok] or estimates
    last = before[-1]
    s["flutter_methods"] = [dict(m) for m in getattr(last, "flutter_methods", ())]
    s["bifurcation_forecast"] = {"criticality": getattr(last, "forecast_criticality", "undetermined"),
                                 "confidence": getattr(last, "forecast_confidence", 0.0),
                                 "lco": [dict(r) for r in getattr(last, "forecast_lco", ())]}
    return s


def _lco_estimates(cols: dict) -> dict:
    """The estimator's last LCO amplitudes (rad, m), onset time (s) and flutter margin."""
    onset = cols["lco_onset"] > 0.5
    return {
        "predicted_lco_pitch_amplitude_rad": _last_finite(cols, "lco_predicted_pitch_amplitude_rad"),
        "predicted_lco_plunge_amplitude_m": _last_finite(cols, "lco_predicted_plunge_amplitude_m"),
        "estimator_measured_lco_pitch_amplitude_rad": _last_finite(cols, "lco_measured_pitch_amplitude_rad"),
        "lco_onset_detected_at_s": float(cols["stamp_s"][onset][0]) if onset.any() else float("nan"),
        "last_flutter_margin": float(cols["flutter_margin"][-1]),
    }


def _plot_overview(s: dict, data, cols: dict, out: Path) -> None:
    """session.png (an overview a person reads faster than the table) into s["files"],
    or the reason it failed as s["plot_error"]."""
    try:
        from aeroelastic_twin.viz.plotting import plot_session

        series = {"airspeed": (data.airspeed.t, data.airspeed.values["U"]),
                  "alpha": (data.pitch.t, data.pitch.values["alpha"]),
                  "h": (data.plunge.t, data.plunge.values["h"])}
        png = plot_session(series, cols, s.get("actual_flutter_speed_mps", float("nan")),
                           out / "session.png")
        s["files"]["plot"] = str(png)
    except (KeyError, ValueError) as exc:
        s["plot_error"] = str(exc)


def node_faults(out: Path, codes: dict, faults: list[str]) -> list[str]:
    """The session's faults (``faults``: what the session saw, e.g. a node that exited
    early) and every node that ended with a non-zero code, with its log's last line."""
    found = list(faults)
    for name, code in codes.items():
        if code == 0 or any(f.startswith(f"{name} ") for f in found):
            continue
        log = out / "logs" / f"{name}.log"
        lines = [ln for ln in log.read_text(errors="replace").splitlines() if ln.strip()] if log.exists() else []
        found.append(f"{name} ended with code {code}" + (f"; its log ends: {lines[-1][:200]}" if lines else ""))
    return found


def _estimate_warnings(estimates: list) -> list[dict]:
    """Each distinct operator warning of the estimates, with the first stamp (s) it came."""
    seen: dict[str, float] = {}
    for e in estimates:
        for w in e.warnings:
            seen.setdefault(w, e.stamp_s)
    return [{"t_s": round(t, 2), "warning": w} for w, t in list(seen.items())[:MAX_EPISODES]]


def summarise(out: Path, params, speeds, dwells, times, args, codes, faults: list[str] = ()) -> dict:
    """Numbers of the session: truth from the model, estimates from the bag, and its faults
    (``faults``: what the session itself saw; node_faults adds the exit codes)."""
    from aeroelastic_twin.bags.bagio import read_session
    from aeroelastic_twin.interface import estimate_columns

    s: dict = {"output": str(out), "config": params.name, "schedule_speeds_mps": speeds,
               "schedule_dwells_s": dwells, "time_factor": args.time_factor, "exit_codes": codes,
               "faults": node_faults(out, codes, list(faults))}
    s.update(_model_truth(params))
    bag = out / "bag"
    s["files"] = {"bag": str(bag), "rrd": str(out / "session.rrd"), "report": str(out / "report.md"),
                  "summary": str(out / "summary.json"), "logs": str(out / "logs")}
    if not bag.exists():
        s["error"] = "no bag was written"
        return s
    s["diagnostics"] = diagnostics_digest(bag)
    data = read_session(bag, require=(), show_progress=False)
    s["samples"] = {"pitch": int(data.pitch.t.size), "plunge": int(data.plunge.t.size),
                    "accel": int(data.accel.t.size), "airspeed": int(data.airspeed.t.size)}
    s.update(_measured_lco(data, speeds, dwells, times))
    estimates = _recorded_estimates(bag)
    s["estimates"] = len(estimates)
    if estimates:
        cols = estimate_columns(estimates)
        s.update(_flutter_before_last_step(cols, estimates, speeds))
        s.update(_lco_estimates(cols))
        _plot_overview(s, data, cols, out)
        s["last_level"] = estimates[-1].level
        s["estimate_warnings"] = _estimate_warnings(estimates)
    return s


def _fmt(x, unit: str, digits: int = 4) -> str:
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "n/a"
    return f"{x:.{digits}g} {unit}"


def text_summary(s: dict) -> str:
    g = s.get
    lines = [
        f"twin session on {g('config')} ({g('wall_time_s')} s wall, time factor {g('time_factor'):g})",
        f"  flutter speed: predicted {_fmt(g('predicted_flutter_speed_mps'), 'm/s')} "
        f"(95% {_fmt(g('predicted_flutter_speed_low_mps'), '')}- {_fmt(g('predicted_flutter_speed_high_mps'), 'm/s')}) "
        f"from speeds up to {_fmt(g('predicted_flutter_speed_from_speeds_up_to_mps'), 'm/s')}, "
        f"actual (rig model) {_fmt(g('actual_flutter_speed_mps'), 'm/s')}",
        f"  LCO at {_fmt(g('measured_lco_speed_mps'), 'm/s')}: pitch predicted "
        f"{_fmt(g('predicted_lco_pitch_amplitude_rad'), 'rad', 3)}, measured "
        f"{_fmt(g('measured_lco_pitch_amplitude_rad'), 'rad', 3)}; plunge predicted "
        f"{_fmt(g('predicted_lco_plunge_amplitude_m'), 'm', 3)}, measured "
        f"{_fmt(g('measured_lco_plunge_amplitude_m'), 'm', 3)}",
        f"  LCO onset detected at t = {_fmt(g('lco_onset_detected_at_s'), 's')}; "
        f"{g('estimates', 0)} estimates, samples {g('samples')}",
        "  files: " + ", ".join(f"{k} {v}" for k, v in (g("files") or {}).items()),
    ]
    for m in g("flutter_methods") or []:
        lines.insert(-1, f"    {m.get('method')}: {_fmt(m.get('flutter_speed_mps'), 'm/s')} "
                         f"({'used' if m.get('used') else 'not used'}: {m.get('reason', '')})")
    fc = g("bifurcation_forecast")
    if fc:
        lines.insert(-1, f"  bifurcation forecast: {fc.get('criticality')} "
                         f"(confidence {fc.get('confidence', 0.0):.2f})")
    for f in g("faults") or []:
        lines.append(f"  FAULT: {f}")
    for name, d in (g("diagnostics") or {}).items():  # the first episode at the worst level
        first = next((e for e in d["episodes"] if e["level"] == d["worst"]), None)
        lines.append(f"  /diagnostics {name}: worst {d['worst']}"
                     + (f", first at {first['t_s']:g} s: {first['message'][:120]}" if first else ""))
    if g("error"):
        lines.append(f"  error: {g('error')}")
    return "\n".join(lines)


def _faults_markdown(s: dict) -> str:
    """The report's section on faults, /diagnostics and the estimator's warnings."""
    g = s.get
    faults = "\n".join(f"- **{f}**" for f in g("faults") or []) or "- none: every node ended with code 0"
    diag = []
    for name, d in (g("diagnostics") or {}).items():
        counts = ", ".join(f"{k} {v}" for k, v in d["counts"].items())
        diag.append(f"| {name} | {d['worst']} | {counts} |")
        diag += [f"| | {e['level']} at {e['t_s']:g} s | {e['message']} |" for e in d["episodes"]]
    table = ("| status | level | messages |\n|---|---|---|\n" + "\n".join(diag)) if diag else \
        "No /diagnostics were recorded."
    warns = "\n".join(f"- {w['t_s']:g} s: {w['warning']}" for w in g("estimate_warnings") or []) or "- none"
    return (f"## Faults and warnings\n\nNode faults:\n{faults}\n\n/diagnostics as recorded (log time "
            f"from the bag's first message; the first {MAX_EPISODES} episodes at WARN or above per "
            f"status):\n\n{table}\n\nThe estimator's warnings (first stamp):\n{warns}\n\n")


def report_markdown(s: dict) -> str:
    g = s.get
    rows = [
        ("flutter speed, predicted from speeds below flutter (m/s)", g("predicted_flutter_speed_mps")),
        ("flutter speed, 95% low (m/s)", g("predicted_flutter_speed_low_mps")),
        ("flutter speed, 95% high (m/s)", g("predicted_flutter_speed_high_mps")),
        ("... predicted from speeds up to (m/s)", g("predicted_flutter_speed_from_speeds_up_to_mps")),
        ("flutter speed, final prediction incl. the last dwell (m/s)", g("final_predicted_flutter_speed_mps")),
        ("flutter speed, estimator's model (m/s)", g("model_flutter_speed_mps")),
        ("flutter speed, actual: simulated rig (m/s)", g("actual_flutter_speed_mps")),
        ("LCO speed (m/s)", g("measured_lco_speed_mps")),
        ("LCO pitch amplitude, predicted (rad)", g("predicted_lco_pitch_amplitude_rad")),
        ("LCO pitch amplitude, measured (rad)", g("measured_lco_pitch_amplitude_rad")),
        ("LCO plunge amplitude, predicted (m)", g("predicted_lco_plunge_amplitude_m")),
        ("LCO plunge amplitude, measured (m)", g("measured_lco_plunge_amplitude_m")),
        ("LCO onset detected at (s)", g("lco_onset_detected_at_s")),
    ]
    body = "\n".join(f"| {k} | {_fmt(v, '', 5).strip()} |" for k, v in rows)
    files = "\n".join(f"- {k}: `{v}`" for k, v in (g("files") or {}).items())
    return (f"# Twin session report\n\nRig config `{g('config')}`; schedule speeds "
            f"{g('schedule_speeds_mps')} m/s, dwells {g('schedule_dwells_s')} s; time factor "
            f"{g('time_factor')}; wall time {g('wall_time_s')} s; node exit codes {g('exit_codes')}.\n\n"
            f"| quantity | value |\n|---|---|\n{body}\n\nMeasured amplitudes: half the "
            f"0.5-99.5 percentile range of the last 10 s of the final dwell. Samples recorded: "
            f"{g('samples')}; estimates recorded: {g('estimates')}.\n\n"
            + ("![session overview](session.png)\n\n" if (g("files") or {}).get("plot") else "")
            + _faults_markdown(s)
            + f"## Files\n{files}\n")
