"""The ``aeroelastic-twin`` command: one program, a subcommand per offline job.

Each subcommand lives in its own module under ``aeroelastic_twin/commands/`` and
defines ``register(subparsers)``, adding a parser whose default ``func(args) -> int``
runs it. Modules are discovered, so adding a command touches no other file.
Every subcommand accepts ``--json`` where it reports results.
"""
from __future__ import annotations

import argparse
import importlib
import json
import pkgutil
import sys
from typing import Any

from aeroelastic_twin.errors import ConfigFileError, DataError, ParameterError, SolverError
from aeroelastic_twin.jsonable import jsonable

from . import __version__, commands


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="aeroelastic-twin",
        description="Digital twin of a pitch-plunge aeroelastic wind-tunnel rig: offline tools.",
    )
    parser.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for info in sorted(pkgutil.iter_modules(commands.__path__), key=lambda m: m.name):
        if info.name.startswith("_"):
            continue
        module = importlib.import_module(f"{commands.__name__}.{info.name}")
        module.register(sub)
    return parser


def print_json(data: Any) -> None:
    """Print ``data`` as JSON (NaN becomes null, numpy scalars become numbers)."""
    print(json.dumps(jsonable(data), indent=2))


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    try:
        return int(args.func(args) or 0)
    except (ParameterError, ConfigFileError, DataError, SolverError, FileNotFoundError,
            FileExistsError) as exc:
        # Expected failures: one clear sentence, no traceback.
        print(f"aeroelastic-twin {args.command}: error: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print(f"aeroelastic-twin {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
