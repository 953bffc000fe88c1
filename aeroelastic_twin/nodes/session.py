"""``session`` executable: ``aeroelastic-twin session`` as a ``ros2 run`` target.

Starts the simulator, estimator, rerun_logger and recorder as separate processes, runs a
speed schedule through flutter and summarises it (see aeroelastic_twin/commands/session.py).
"""
from __future__ import annotations

import sys


def main(args: list[str] | None = None) -> int:
    from aeroelastic_twin.cli import main as cli_main

    argv = list(sys.argv[1:] if args is None else args)
    if "--ros-args" in argv:  # ros2 run may append ROS arguments; the session has none
        argv = argv[:argv.index("--ros-args")]
    return cli_main(["session", *argv])


if __name__ == "__main__":
    raise SystemExit(main())
