"""``aeroelastic-twin simulate``: write a simulated tunnel session straight to a rosbag2.

The rig and its sensors are simulated by ``rig_simulator.RigSimulator`` (the code the
simulator node runs), block by block, faster than real time, and written with the fixed
sensor topics (encoder/pitch, accelerometer/plunge, plunge, tunnel/airspeed; /clock with
``--clock``). Header stamps are the session's start (``--start-time``, default now) plus
the simulation time; log times equal the stamps; frame_id is the live rig's.

Schedule: a YAML file (a list of segments, or a mapping with ``segments:``), each
``{speed: m/s, dwell: s}`` or ``{ramp_to: m/s, duration: s}``; or a shorthand:

- ``steps:8,9,10,11:20``     dwell 20 s at 8, 9, 10 and 11 m/s (instant steps);
- ``steps:8,9,10,11:20:2``   the same with 2 s linear ramps between dwells;
- ``constant:10.5:60``       60 s at 10.5 m/s.
A sweep up and down is a list that comes back down: ``steps:8,10,12,10,8:30:3``.
"""
from __future__ import annotations

import argparse
import math
from pathlib import Path

from aeroelastic_twin.cli import number
from aeroelastic_twin.errors import ConfigFileError, ParameterError, UsageError

#: Simulated seconds per block written (bounds memory on long sessions).


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("simulate", help="simulate a tunnel session into a rosbag2 folder",
                       description=__doc__.split("\n\n", 1)[1] if __doc__ else None,
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--config", required=True, help="rig YAML (path or shipped name)")
    p.add_argument("--schedule", required=True,
                   help="speed schedule: YAML file or shorthand 'steps:8,9,10:20[:ramp]' / "
                        "'constant:U:T' (m/s, s)")
    p.add_argument("--out", required=True, help="bag folder to create (must not exist)")
    p.add_argument("--turbulence", type=number("m/s", ge=0), default=0.0, metavar="SIGMA",
                   help="Dryden vertical gust intensity (m/s, >= 0, default 0)")
    p.add_argument("--turbulence-length", type=number("m", gt=0), default=0.5, metavar="L",
                   help="Dryden length scale (m, > 0, default 0.5)")
    p.add_argument("--seed", type=number(ge=0, integer=True), default=0,
                   help="seed of sensor noise and gust (>= 0)")
    p.add_argument("--pluck", action="append", default=[], metavar="T:H0",
                   help="pluck at time T (s): plunge set to H0 (m), rate 0; repeatable")
    p.add_argument("--pluck-each-dwell", type=number("m"), default=None, metavar="H0",
                   help="pluck with H0 (m) at the start of every constant-speed dwell")
    p.add_argument("--storage", choices=["mcap", "sqlite3"], default="mcap")
    p.add_argument("--clock", action="store_true", help="also write /clock at the encoder rate")
    p.add_argument("--namespace", default="", help="namespace pushed onto the sensor topics")
    p.add_argument("--start-time", type=start_time, default=None, metavar="WHEN",
                   help="real time of the session's start: ISO 8601 (2026-12-15T04:00:00Z; "
                        "UTC unless an offset is given) or seconds since 1970 (default: now)")
    p.add_argument("--json", action="store_true", help="print a JSON summary")
    p.set_defaults(func=run)


def parse_schedule(text: str):
    """A SpeedSchedule from a YAML file path or the shorthand described in the module doc."""
    from aeroelastic_twin.rig.schedule import SpeedSchedule

    path = Path(text)
    if path.suffix in (".yaml", ".yml") or path.is_file():
        import yaml

        if not path.is_file():
            raise FileNotFoundError(f"schedule file {path} does not exist")
        try:
            data = yaml.safe_load(path.read_text(encoding="utf-8"))
        except (yaml.YAMLError, UnicodeDecodeError) as exc:
            raise ConfigFileError(f"--schedule {path}: not a YAML schedule ({exc})") from exc
        if isinstance(data, dict):
            data = data.get("segments", data.get("schedule"))
        return SpeedSchedule.from_segments(data)
    kind, _, rest = text.partition(":")
    parts = rest.split(":")

    def number(field: str, value: str, unit: str) -> float:
        try:
            return float(value)
        except ValueError:
            raise ParameterError(f"schedule {text!r}: {field} {value.strip()!r} is not a number ({unit})") from None

    try:
        if kind == "steps" and len(parts) in (2, 3):
            speeds = [number("speed", u, "m/s") for u in parts[0].split(",") if u.strip()]
            ramp = number("ramp", parts[2], "s") if len(parts) == 3 else 0.0
            return SpeedSchedule.steps(speeds, number("dwell", parts[1], "s"), ramp)
        if kind == "constant" and len(parts) == 2:
            return SpeedSchedule.constant(number("speed", parts[0], "m/s"), number("duration", parts[1], "s"))
    except ParameterError as exc:
        if str(exc).startswith(f"schedule {text!r}"):
            raise
        raise ParameterError(f"schedule {text!r}: {str(exc).removeprefix('schedule: ')}") from None
    raise ParameterError(f"schedule {text!r}: not a YAML file nor 'steps:U1,U2,...:DWELL[:RAMP]' "
                         "or 'constant:U:DURATION' (m/s, s)")


def start_time(text: str) -> int:
    """An argparse ``type``: ISO 8601 time or seconds since 1970 -> ns since 1970 (UTC)."""
    import argparse
    from datetime import datetime, timezone

    try:
        seconds = float(text)
    except ValueError:
        try:
            when = datetime.fromisoformat(text.replace("Z", "+00:00"))
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r}: expected ISO 8601 (e.g. "
                                             "2026-12-15T04:00:00Z) or seconds since 1970") from None
        if when.tzinfo is None:
            when = when.replace(tzinfo=timezone.utc)
        seconds = when.timestamp()
    if not math.isfinite(seconds) or not 0 <= seconds < 2**31:
        raise argparse.ArgumentTypeError(f"{text}: must be between 1970 and 2038 (seconds "
                                         "since 1970 fit a ROS stamp's int32)")
    return int(round(seconds * 1e9))


def parse_plucks(items: list[str]) -> list[tuple[float, float]]:
    out = []
    for item in items:
        try:
            t, h0 = (float(x) for x in item.split(":"))
        except ValueError as exc:
            raise UsageError(f"--pluck {item!r}: expected T:H0 (s:m), e.g. 0:0.01") from exc
        if not (math.isfinite(t) and math.isfinite(h0) and t >= 0):
            raise UsageError(f"--pluck {item}: T must be a finite time >= 0 s and H0 a finite "
                             "plunge (m)")
        out.append((t, h0))
    return out


def run(args: argparse.Namespace) -> int:
    from aeroelastic_twin.cli import print_json
    from aeroelastic_twin.physics.parameters import load_parameters

    params = load_parameters(args.config)
    schedule = parse_schedule(args.schedule)
    plucks = parse_plucks(args.pluck)
    if args.pluck_each_dwell is not None:
        plucks += [(start, args.pluck_each_dwell) for _u, start, _e in schedule.dwells()]
    out = Path(args.out)
    if out.exists():
        raise FileExistsError(f"--out {out} exists already; not writing over it")
    from aeroelastic_twin.bags.simulated import simulate_to_bag

    summary = simulate_to_bag(params, schedule, out, turbulence=args.turbulence,
                              turbulence_length=args.turbulence_length, seed=args.seed,
                              plucks=plucks, storage=args.storage, clock=args.clock,
                              namespace=args.namespace, start_time_ns=args.start_time)
    if args.json:
        print_json(summary)
    else:
        print(f"wrote {summary['messages']} messages ({summary['duration_s']:.1f} s simulated, "
              f"{summary['real_time_factor']:.0f}x real time) to {out}")
    return 0
