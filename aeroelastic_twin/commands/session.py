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
        raise ParameterError(f"--dwells has {len(dwells)} values for {len(speeds)} speeds: "
                             "give one or one per speed (s).")
    if any(u < 0 for u in speeds) or any(d <= 0 for d in dwells) or args.ramp < 0:
        raise ParameterError("speeds (m/s) must be >= 0, dwells (s) > 0 and --ramp (s) >= 0.")
    if not (0.05 <= args.time_factor <= 20):
        raise ParameterError(f"--time-factor = {args.time_factor}: must be in [0.05, 20].")
    return speeds, dwells


# The nodes' parameter ranges (nodes/simulator.py, nodes/estimator.py) and ROS 2's domain
# ids, checked here so that a bad option is an error at once, not a failed session later.
ARG_LIMITS = {"pluck": (-0.1, 0.1, "m"), "turbulence": (0.0, 5.0, "m/s"), "seed": (0, 2**31 - 1, ""),
              "min_dwell": (0.5, 3600.0, "s"), "domain_id": (0, 232, "")}


def _check_args(args) -> None:
    for name, (lo, hi, unit) in ARG_LIMITS.items():
        value = getattr(args, name)
        if value is not None and not (math.isfinite(value) and lo <= value <= hi):
            raise ParameterError(f"--{name.replace('_', '-')} = {value}{' ' + unit if unit else ''}: "
                                 f"must be in [{lo}, {hi}]{' ' + unit if unit else ''}.")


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


def _rig_config_file(config: str) -> str:
    """Absolute path of the rig YAML the nodes load: a file given, else the shipped one."""
    from aeroelastic_twin.resources import config_path

    return str(config_path(config)) if not Path(config).is_file() else str(Path(config).resolve())


def _new_output(output: str | None) -> Path:
    """Create the output folder (with params/ and logs/); refuse to write over one."""
    out = Path(output or f"twin_session_{datetime.now():%Y%m%d_%H%M%S}")
    if out.exists():
        raise FileExistsError(f"output folder {out} exists already; not writing over it")
    out.mkdir(parents=True)
    (out / "params").mkdir()
    (out / "logs").mkdir()
    return out


def _write_node_params(out: Path, args, cfg_file: str, speeds: list[float],
                       times: list[float]) -> dict[str, Path]:
    """Write each node's ROS parameter file under out/params; their paths by node."""
    bp_speeds = [u for u in speeds for _ in (0, 1)]
    params_dir = out / "params"
    return {
        "simulator": _write_params(params_dir / "simulator.yaml", "simulator", {
            "rig_config": cfg_file, "time_factor": float(args.time_factor),
            "stop_after_s": float(times[-1]), "wait_for_subscribers": len(NODES),
            "schedule.times_s": times, "schedule.speeds_mps": bp_speeds,
            "plucks.each_dwell_m": float(args.pluck), "turbulence.intensity_mps": float(args.turbulence),
            "seed": int(args.seed)}),
        "estimator": _write_params(params_dir / "estimator.yaml", "estimator", {
            "rig_config": cfg_file, "min_dwell_s": float(args.min_dwell),
            "time_factor": float(args.time_factor)}),  # scales its freshness deadlines
        "rerun_logger": _write_params(params_dir / "rerun_logger.yaml", "rerun_logger", {
            "output": str((out / "session.rrd").resolve()), "rig_config": cfg_file}),
        "recorder": _write_params(params_dir / "recorder.yaml", "recorder", {
            "output": str((out / "bag").resolve()), "rig_config": cfg_file}),
    }


def _node_environment(args) -> dict[str, str]:
    """The nodes' environment: their DDS domain and discovery range, this package importable."""
    env = dict(os.environ)
    env["ROS_DOMAIN_ID"] = str(args.domain_id if args.domain_id is not None else random.randint(1, 101))
    if not args.network:
        env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
        env.pop("ROS_LOCALHOST_ONLY", None)
    # The nodes import this package: make the running copy importable in the children.
    root = str(Path(__file__).resolve().parents[2])
    env["PYTHONPATH"] = root + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    env.setdefault("PYTHONUNBUFFERED", "1")
    return env


def _start_node(name: str, out: Path, params_file: Path, env: dict[str, str]):
    """Start one node in its own process session, output to out/logs/<name>.log.

    Returns (process, open log file).
    """
    log = open(out / "logs" / f"{name}.log", "w")
    try:
        proc = subprocess.Popen(
            [sys.executable, "-m", f"aeroelastic_twin.nodes.{name}", "--ros-args",
             "--params-file", str(params_file)],
            env=env, stdout=log, stderr=subprocess.STDOUT, start_new_session=True)
    except BaseException:
        log.close()  # the caller only closes the logs of nodes that started
        raise
    return proc, log


def _watch_until_simulator_ends(procs: dict[str, subprocess.Popen], out: Path,
                                wall_expected: float, deadline: float) -> list[str]:
    """Tick a progress bar each wall second until the simulator exits or the monotonic
    ``deadline`` (s) passes. A node that exits early is said at once and the session goes
    on (the others still record, estimate, log: nothing else is lost); returns the faults."""
    from aeroelastic_twin.progress import progress
    bar = progress(range(int(math.ceil(wall_expected)) + 1), desc="session (wall s)")
    it = iter(bar)
    faults: list[str] = []
    gone: set[str] = set()
    start = time.monotonic()
    while procs["simulator"].poll() is None:
        for name in NODES:
            if name not in gone and procs[name].poll() is not None:
                gone.add(name)
                faults.append(f"{name} exited early (code {procs[name].returncode}, "
                              f"{time.monotonic() - start:.0f} s wall into the session); "
                              f"see {out / 'logs' / (name + '.log')}")
                print(f"session: {faults[-1]}; going on without it", file=sys.stderr)
        if time.monotonic() > deadline:
            faults.append("simulator did not finish in time; see logs/simulator.log")
            print(f"session: {faults[-1]}", file=sys.stderr)
            break
        time.sleep(1.0)
        next(it, None)
    bar.close()
    return faults


def _run_nodes(out: Path, files: dict[str, Path], env: dict[str, str], duration: float,
               time_factor: float, wall0: float) -> tuple[dict[str, int | None], bool, list[str]]:
    """Run the session: the listening nodes first, then the simulator; stop them all.

    Returns the exit codes by node, whether Ctrl-C interrupted the session, and the faults
    seen while it ran (nodes that exited early, a simulator that overran).
    """
    procs: dict[str, subprocess.Popen] = {}
    logs = {}
    wall_expected = duration / time_factor
    interrupted = False
    faults: list[str] = []
    try:
        for name in (*NODES, "simulator"):
            procs[name], logs[name] = _start_node(name, out, files[name], env)
        print(f"session: ROS_DOMAIN_ID={env['ROS_DOMAIN_ID']}, {duration:g} s of tunnel time at "
              f"{time_factor:g}x (about {wall_expected:.0f} s), output {out}/", file=sys.stderr)
        faults = _watch_until_simulator_ends(procs, out, wall_expected, wall0 + wall_expected + 120.0)
        if procs["estimator"].poll() is None:
            _wait_for_estimator(out / "logs" / "estimator.log", procs["estimator"], timeout_s=60.0)
    except KeyboardInterrupt:
        interrupted = True
    finally:
        codes = _stop(procs)
        for f in logs.values():
            f.close()
    return codes, interrupted, faults


def _write_summary(summary: dict, out: Path, as_json: bool) -> None:
    """summary.json and report.md in ``out``; the summary printed as JSON or text."""
    from aeroelastic_twin.jsonable import jsonable
    from aeroelastic_twin.viz.session_report import report_markdown, text_summary

    (out / "summary.json").write_text(json.dumps(jsonable(summary), indent=2))
    (out / "report.md").write_text(report_markdown(summary))
    if as_json:
        from aeroelastic_twin.cli import print_json
        print_json(summary)
    else:
        print(text_summary(summary))


def run(args: argparse.Namespace) -> int:
    from aeroelastic_twin.physics.parameters import load_parameters
    from aeroelastic_twin.viz.session_report import summarise

    speeds, dwells = _schedule(args)
    _check_args(args)
    params = load_parameters(args.config)
    cfg_file = _rig_config_file(args.config)
    out = _new_output(args.output)
    times = _times(speeds, dwells, args.ramp)
    files = _write_node_params(out, args, cfg_file, speeds, times)
    env = _node_environment(args)
    wall0 = time.monotonic()
    codes, interrupted, faults = _run_nodes(out, files, env, times[-1], args.time_factor, wall0)
    summary = summarise(out, params, speeds, dwells, times, args, codes, faults)
    summary["wall_time_s"] = round(time.monotonic() - wall0, 1)
    summary["interrupted"] = interrupted
    _write_summary(summary, out, args.json)
    if interrupted:
        return 130
    return 0 if not summary["faults"] else 1


def _wait_for_estimator(log: Path, proc: subprocess.Popen, timeout_s: float, seen: int = 0) -> bool:
    """Wait until the estimator logs that it is idle (its inputs went silent and its final
    estimate is out): under load its core can be seconds behind the data. True if seen.
    ``seen``: idle lines to ignore (none by default: the estimator logs one only after all
    its inputs stopped, which can come before the simulator's exit is noticed here)."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline and proc.poll() is None:
        time.sleep(0.25)
        if log.read_text().count("idle: inputs silent") > seen:
            return True
    print(f"session: the estimator did not finish its backlog in {timeout_s:g} s; stopping it",
          file=sys.stderr)
    return False


def _stop(procs: dict[str, subprocess.Popen], timeout_s: float = 20.0) -> dict[str, int | None]:
    """End every node: the simulator first (no new data), then SIGINT to the others, wait
    up to ``timeout_s``, SIGKILL the process group of a straggler (its children too: each
    node runs in its own session). Returns the exit codes by node name."""
    order = sorted(procs, key=lambda n: n != "simulator")
    for name in order:
        if procs[name].poll() is None:
            procs[name].send_signal(signal.SIGINT)
        if name == "simulator":
            _wait(procs[name], 5.0)
    codes = {}
    deadline = time.monotonic() + timeout_s
    for name in order:
        p = procs[name]
        if _wait(p, max(0.1, deadline - time.monotonic())) is None:
            print(f"session: {name} did not stop in {timeout_s:g} s after SIGINT; killing it",
                  file=sys.stderr)
            try:
                os.killpg(p.pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
            p.wait()
        codes[name] = p.returncode
    return {n: codes[n] for n in procs}


def _wait(p: subprocess.Popen, timeout_s: float) -> int | None:
    """Exit code of ``p`` once it ended within timeout_s, else None."""
    try:
        return p.wait(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        return None


