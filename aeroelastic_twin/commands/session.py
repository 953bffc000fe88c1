"""``aeroelastic-twin session``: a live twin session over real DDS (the README's main job).

Starts the estimator, rerun_logger and recorder nodes, then the simulator, as separate
processes on a private random ROS_DOMAIN_ID with discovery limited to this machine
(ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST), unless --domain-id / --network say otherwise.
The simulator waits until the three others subscribe, runs the speed schedule through
flutter (default: 8, 9, 10, 10.5 m/s, then 1.055 U_f on abdelkefi2013, a pluck at the
start of every dwell) at ``--time-factor`` times real time, and exits; the others are then
stopped with SIGINT. The summary (predicted and actual flutter speed, LCO amplitudes,
files) is printed and written to report.md and summary.json in the output folder
(default ./twin_session_<YYYYmmdd_HHMMSS>/, holding bag/, session.rrd, params/, logs/).
"""
from __future__ import annotations

import argparse
import json
import math
import os
import random
import signal
import subprocess
import sys
import time
from datetime import datetime
from pathlib import Path

import numpy as np

from aeroelastic_twin.errors import ParameterError

#: Default schedule: (speed m/s, dwell s); the last dwell is above flutter.
# 40 s dwells: the estimator identifies from >= 20 s after each pluck; 3 mm plucks keep
# the decays nearly linear (larger ones add amplitude-dependent damping near U_f).
DEFAULT_DWELLS = ((8.0, 40.0), (9.0, 40.0), (10.0, 40.0), (10.5, 40.0), (11.5, 60.0))
NODES = ("estimator", "rerun_logger", "recorder")


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("session", help="run a live twin session (simulator, estimator, "
                       "Rerun logger, recorder) and summarise it",
                       description=__doc__.split("\n\n", 1)[1] if __doc__ else None,
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--output", default=None, help="output folder to create (must not exist)")
    p.add_argument("--config", default="abdelkefi2013.yaml", help="rig YAML (path or shipped name)")
    p.add_argument("--speeds", default=",".join(f"{u:g}" for u, _ in DEFAULT_DWELLS),
                   help="dwell speeds (m/s), comma separated")
    p.add_argument("--dwells", default=",".join(f"{d:g}" for _, d in DEFAULT_DWELLS),
                   help="dwell durations (s): one value for all or one per speed")
    p.add_argument("--ramp", type=float, default=1.0, help="ramp between dwells (s)")
    p.add_argument("--pluck", type=float, default=0.003, help="pluck h0 (m) at every dwell start; 0: none")
    p.add_argument("--turbulence", type=float, default=0.01, help="Dryden gust intensity (m/s)")
    p.add_argument("--seed", type=int, default=0, help="seed of sensor noise and gust")
    p.add_argument("--time-factor", type=float, default=2.0,
                   help="simulated seconds per wall second (default 2; 1 = real time)")
    p.add_argument("--min-dwell", type=float, default=20.0, help="estimator min_dwell_s (s)")
    p.add_argument("--domain-id", type=int, default=None, help="ROS_DOMAIN_ID (default: random 1..101)")
    p.add_argument("--network", action="store_true",
                   help="do not restrict DDS discovery to localhost")
    p.add_argument("--json", action="store_true", help="print the summary as JSON")
    p.set_defaults(func=run)


def _schedule(args) -> tuple[list[float], list[float]]:
    try:
        speeds = [float(x) for x in args.speeds.split(",") if x.strip()]
        dwells = [float(x) for x in args.dwells.split(",") if x.strip()]
    except ValueError as exc:
        raise ParameterError(f"--speeds/--dwells: {exc} (expected comma-separated numbers, m/s and s)") from exc
    if len(dwells) == 1:
        dwells = dwells * len(speeds)
    if not speeds or len(dwells) != len(speeds):
        raise ParameterError(f"--dwells has {len(dwells)} values for {len(speeds)} speeds: give one or one per speed (s).")
    if any(u < 0 for u in speeds) or any(d <= 0 for d in dwells) or args.ramp < 0:
        raise ParameterError("speeds (m/s) must be >= 0, dwells (s) > 0 and --ramp (s) >= 0.")
    if not (0.05 <= args.time_factor <= 20):
        raise ParameterError(f"--time-factor = {args.time_factor}: must be in [0.05, 20].")
    return speeds, dwells


def _times(speeds: list[float], dwells: list[float], ramp: float) -> list[float]:
    """Breakpoint times (s) of dwell-ramp-dwell..., two per dwell."""
    times, t = [], 0.0
    for i, d in enumerate(dwells):
        if i:
            t += ramp
        times += [t, t + d]
        t += d
    return times


def _write_params(path: Path, node: str, values: dict) -> Path:
    import yaml

    path.write_text(yaml.safe_dump({"/**": {"ros__parameters": values}}, sort_keys=False))
    return path


def run(args: argparse.Namespace) -> int:
    from aeroelastic_twin.physics.flutter import flutter_speed
    from aeroelastic_twin.physics.model import AeroelasticModel
    from aeroelastic_twin.physics.parameters import load_parameters
    from aeroelastic_twin.resources import config_path

    speeds, dwells = _schedule(args)
    params = load_parameters(args.config)
    cfg_file = str(config_path(args.config)) if not Path(args.config).is_file() else str(Path(args.config).resolve())
    out = Path(args.output or f"twin_session_{datetime.now():%Y%m%d_%H%M%S}")
    if out.exists():
        raise FileExistsError(f"output folder {out} exists already; not writing over it")
    out.mkdir(parents=True)
    (out / "params").mkdir()
    (out / "logs").mkdir()
    times = _times(speeds, dwells, args.ramp)
    duration = times[-1]
    bp_speeds = [u for u in speeds for _ in (0, 1)]
    files = {
        "simulator": _write_params(out / "params" / "simulator.yaml", "simulator", {
            "rig_config": cfg_file, "time_factor": float(args.time_factor),
            "stop_after_s": float(duration), "wait_for_subscribers": len(NODES),
            "schedule.times_s": times, "schedule.speeds_mps": bp_speeds,
            "plucks.each_dwell_m": float(args.pluck), "turbulence.intensity_mps": float(args.turbulence),
            "seed": int(args.seed)}),
        "estimator": _write_params(out / "params" / "estimator.yaml", "estimator", {
            "rig_config": cfg_file, "min_dwell_s": float(args.min_dwell)}),
        "rerun_logger": _write_params(out / "params" / "rerun_logger.yaml", "rerun_logger", {
            "output": str((out / "session.rrd").resolve()), "rig_config": cfg_file}),
        "recorder": _write_params(out / "params" / "recorder.yaml", "recorder", {
            "output": str((out / "bag").resolve())}),
    }
    env = dict(os.environ)
    env["ROS_DOMAIN_ID"] = str(args.domain_id if args.domain_id is not None else random.randint(1, 101))
    if not args.network:
        env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
        env.pop("ROS_LOCALHOST_ONLY", None)
    # The nodes import this package: make the running copy importable in the children.
    root = str(Path(__file__).resolve().parents[2])
    env["PYTHONPATH"] = root + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    env.setdefault("PYTHONUNBUFFERED", "1")

    procs: dict[str, subprocess.Popen] = {}
    logs = {}

    def start(name: str) -> None:
        logs[name] = open(out / "logs" / f"{name}.log", "w")
        procs[name] = subprocess.Popen(
            [sys.executable, "-m", f"aeroelastic_twin.nodes.{name}", "--ros-args",
             "--params-file", str(files[name])],
            env=env, stdout=logs[name], stderr=subprocess.STDOUT, start_new_session=True)

    wall0 = time.monotonic()
    wall_expected = duration / args.time_factor
    interrupted = False
    try:
        for name in NODES:
            start(name)
        start("simulator")
        print(f"session: ROS_DOMAIN_ID={env['ROS_DOMAIN_ID']}, {duration:g} s of tunnel time at "
              f"{args.time_factor:g}x (about {wall_expected:.0f} s), output {out}/", file=sys.stderr)
        from aeroelastic_twin.progress import progress
        bar = progress(range(int(math.ceil(wall_expected)) + 1), desc="session (wall s)")
        it = iter(bar)
        deadline = wall0 + wall_expected + 120.0
        while procs["simulator"].poll() is None:
            for name in NODES:
                if procs[name].poll() is not None:
                    raise RuntimeError(f"{name} exited early (code {procs[name].returncode}); "
                                       f"see {out / 'logs' / (name + '.log')}")
            if time.monotonic() > deadline:
                raise RuntimeError("the simulator did not finish in time; see logs/simulator.log")
            time.sleep(1.0)
            next(it, None)
        bar.close()
        time.sleep(2.0 / max(args.time_factor, 1.0) + 1.0)  # let the last estimate through
    except KeyboardInterrupt:
        interrupted = True
    finally:
        codes = _stop(procs)
        for f in logs.values():
            f.close()
    sim_code = codes.get("simulator")
    summary = summarise(out, params, speeds, dwells, times, args, codes)
    summary["wall_time_s"] = round(time.monotonic() - wall0, 1)
    summary["interrupted"] = interrupted
    (out / "summary.json").write_text(json.dumps(_clean(summary), indent=2))
    (out / "report.md").write_text(report_markdown(summary))
    if args.json:
        from aeroelastic_twin.cli import print_json
        print_json(summary)
    else:
        print(text_summary(summary))
    if interrupted:
        return 130
    return 0 if sim_code == 0 and all(codes.get(n) == 0 for n in NODES) else 1


def _stop(procs: dict[str, subprocess.Popen]) -> dict[str, int | None]:
    """SIGINT every node still running, wait, SIGKILL stragglers; return exit codes."""
    for p in procs.values():
        if p.poll() is None:
            p.send_signal(signal.SIGINT)
    codes = {}
    deadline = time.monotonic() + 20.0
    for name, p in procs.items():
        try:
            p.wait(timeout=max(0.1, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait()
        codes[name] = p.returncode
    return codes


def _clean(obj):
    from aeroelastic_twin.cli import _jsonable
    return _jsonable(obj)


def _amplitude(x: np.ndarray) -> float:
    """Half the peak-to-peak of x (robust: 0.5-99.5 percentiles)."""
    if x.size < 10:
        return float("nan")
    lo, hi = np.percentile(x, [0.5, 99.5])
    return float(0.5 * (hi - lo))


def summarise(out: Path, params, speeds, dwells, times, args, codes) -> dict:
    """Numbers of the session: truth from the model, estimates from the bag."""
    from aeroelastic_twin.bags.bagio import iter_raw, read_session, typestore
    from aeroelastic_twin.errors import NoFlutterError
    from aeroelastic_twin.physics.flutter import flutter_speed
    from aeroelastic_twin.physics.model import AeroelasticModel
    from aeroelastic_twin.nodes.ros_common import ESTIMATE_LAYOUT

    s: dict = {"output": str(out), "config": params.name, "schedule_speeds_mps": speeds,
               "schedule_dwells_s": dwells, "time_factor": args.time_factor, "exit_codes": codes}
    try:
        fr = flutter_speed(AeroelasticModel(params))
        s["actual_flutter_speed_mps"] = fr.flutter_speed_mps
        s["actual_flutter_frequency_hz"] = fr.flutter_frequency_hz
    except NoFlutterError:
        s["actual_flutter_speed_mps"] = float("nan")
    bag = out / "bag"
    s["files"] = {"bag": str(bag), "rrd": str(out / "session.rrd"), "report": str(out / "report.md"),
                  "summary": str(out / "summary.json"), "logs": str(out / "logs")}
    if not bag.exists():
        s["error"] = "no bag was written"
        return s
    data = read_session(bag, require=(), show_progress=False)
    s["samples"] = {"pitch": int(data.pitch.t.size), "plunge": int(data.plunge.t.size),
                    "accel": int(data.accel.t.size), "airspeed": int(data.airspeed.t.size)}
    # measured LCO at the last dwell: its last 10 s (or half of it if shorter)
    t_end = times[-1]
    span = min(10.0, 0.5 * dwells[-1])
    sel = data.pitch.t >= t_end - span
    s["measured_lco_speed_mps"] = speeds[-1]
    s["measured_lco_pitch_amplitude_rad"] = _amplitude(data.pitch.values["alpha"][sel])
    selh = data.plunge.t >= t_end - span
    s["measured_lco_plunge_amplitude_m"] = _amplitude(data.plunge.values["h"][selh])
    # estimator outputs as recorded
    ts = typestore()
    rows = []
    for topic, msgtype, _, raw in iter_raw(bag):
        if topic.endswith("estimator/state"):
            rows.append(list(ts.deserialize_cdr(raw, msgtype).data))
    s["estimates"] = len(rows)
    if rows:
        names = [n for n, _ in ESTIMATE_LAYOUT]
        arr = np.array([r[:len(names)] for r in rows if len(r) >= len(names)], dtype=float)
        last = {n: float(arr[-1, i]) for i, n in enumerate(names)}

        def last_finite(name: str, rows_ok: np.ndarray | None = None) -> float:
            col = arr[:, names.index(name)]
            ok = np.isfinite(col) if rows_ok is None else np.isfinite(col) & rows_ok
            return float(col[ok][-1]) if ok.any() else float("nan")

        # The flutter prediction that matters is the one made before the last step,
        # from the speeds below flutter only: what the engineer sees before stepping up.
        # (not on the ramp to the last speed: a dwell of the estimator needs 20 s)
        top = speeds[-2] if len(speeds) > 1 else speeds[-1]
        below = arr[:, names.index("speed_mps")] <= top + 0.25
        s["predicted_flutter_speed_from_speeds_up_to_mps"] = (
            float(np.nanmax(arr[below, names.index("speed_mps")])) if below.any() else float("nan"))
        for key in ("predicted_flutter_speed_mps", "predicted_flutter_speed_low_mps",
                    "predicted_flutter_speed_high_mps"):
            s[key] = last_finite(key, below)
            s["final_" + key] = last_finite(key)
        s["model_flutter_speed_mps"] = last_finite("model_flutter_speed_mps")
        s["predicted_lco_pitch_amplitude_rad"] = last_finite("lco_predicted_pitch_amplitude_rad")
        s["predicted_lco_plunge_amplitude_m"] = last_finite("lco_predicted_plunge_amplitude_m")
        s["estimator_measured_lco_pitch_amplitude_rad"] = last_finite("lco_measured_pitch_amplitude_rad")
        onset = arr[:, names.index("lco_onset")] > 0.5
        s["lco_onset_detected_at_s"] = float(arr[onset, 0][0]) if onset.any() else float("nan")
        s["last_flutter_margin"] = last["flutter_margin"]
        try:  # an overview a person reads faster than the table
            from aeroelastic_twin.viz.plotting import plot_session

            series = {"airspeed": (data.airspeed.t, data.airspeed.values["U"]),
                      "alpha": (data.pitch.t, data.pitch.values["alpha"]),
                      "h": (data.plunge.t, data.plunge.values["h"])}
            png = plot_session(series, {n: arr[:, i] for i, n in enumerate(names)},
                               s.get("actual_flutter_speed_mps", float("nan")), out / "session.png")
            s["files"]["plot"] = str(png)
        except (KeyError, ValueError) as exc:
            s["plot_error"] = str(exc)
        s["last_level"] = ("OK", "WARN", "ERROR")[int(last["level"])] if math.isfinite(last["level"]) else "?"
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
    if g("error"):
        lines.append(f"  error: {g('error')}")
    return "\n".join(lines)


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
            + f"## Files\n{files}\n")
