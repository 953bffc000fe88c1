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
    from aeroelastic_twin.jsonable import jsonable
    from aeroelastic_twin.viz.session_report import report_markdown, summarise, text_summary

    summary = summarise(out, params, speeds, dwells, times, args, codes)
    summary["wall_time_s"] = round(time.monotonic() - wall0, 1)
    summary["interrupted"] = interrupted
    (out / "summary.json").write_text(json.dumps(jsonable(summary), indent=2))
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


