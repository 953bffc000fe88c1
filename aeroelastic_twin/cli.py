"""The ``aeroelastic-twin`` command: one program, a subcommand per offline job.

Each subcommand lives in its own module under ``aeroelastic_twin/commands/`` and
defines ``register(subparsers)``, adding a parser whose default ``func(args) -> int``
runs it. Modules are discovered, so adding a command touches no other file.
Every subcommand accepts ``--json`` where it reports results, ``--debug`` (show the
traceback of a failure) and, where it writes files, ``--force`` (write over them).

Failures are one line on stderr naming the argument or input and its value: exit code 2
for a bad argument (argparse errors, ``UsageError``), 1 for unusable data or a failed
computation, 130 on Ctrl-C, 141 when the reader of stdout went away (``--json | head``).
"""
from __future__ import annotations

import argparse
import importlib
import json
import math
import os
import pkgutil
import sys
import traceback
import warnings
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any

from aeroelastic_twin.errors import UsageError
from aeroelastic_twin.jsonable import jsonable

from . import __version__, commands

PROG = "aeroelastic-twin"
#: Options that name files or folders a command writes: those commands get ``--force``.
OUTPUT_OPTIONS = ("--out", "--output", "--plot", "--csv", "--rrd")
#: Commands whose output is a bag or session folder: always refused when it exists
#: (deleting a recording is left to the user), so they get no ``--force``.
REFUSE_ONLY = ("simulate", "import-mat", "session")
EXIT_DATA, EXIT_USAGE, EXIT_INTERRUPT, EXIT_PIPE = 1, 2, 130, 141


class OneLineParser(argparse.ArgumentParser):
    """An ArgumentParser whose errors are one line on stderr (no usage block), exit code 2."""

    def error(self, message: str) -> None:  # type: ignore[override]
        self.exit(EXIT_USAGE, f"{self.prog}: error: {one_line(message)} (see --help)\n")


# ------------------------------------------------------------ argument types and checks
def number(unit: str = "", *, gt: float | None = None, ge: float | None = None,
           le: float | None = None, integer: bool = False) -> Callable[[str], float]:
    """An argparse ``type``: a finite number (optionally an integer) within bounds.

    The error names the value, the bound and ``unit``, e.g.
    ``argument --dwell: 0 s: must be a finite number > 0 s``.
    """
    kind = "an integer" if integer else "a finite number"
    bound = f" > {gt:g}" if gt is not None else f" >= {ge:g}" if ge is not None else ""
    bound += f"{' and' if bound else ''} <= {le:g}" if le is not None else ""
    need = f"must be {kind}{bound}{' ' + unit if unit and bound else ''}"

    def parse(text: str) -> float:
        try:
            value = int(text) if integer else float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r}: {need}") from None
        if not math.isfinite(value) or (gt is not None and not value > gt) \
                or (ge is not None and not value >= ge) or (le is not None and not value <= le):
            raise argparse.ArgumentTypeError(f"{text}{' ' + unit if unit else ''}: {need}")
        return value

    parse.__name__ = "integer" if integer else "number"
    return parse


#: Speeds (m/s) must be positive: the twin has no meaning at or below zero airspeed.
speed = number("m/s", gt=0)


def speed_range(option: str, lo: float, hi: float) -> tuple[float, float]:
    """Check a (LO, HI) speed range in m/s; raises ``UsageError`` naming ``option``."""
    if not lo < hi:
        raise UsageError(f"{option} {lo:g} {hi:g} m/s: LO must be below HI")
    return lo, hi


def output_file(path: str | Path, option: str, force: bool = False) -> Path:
    """A file the command will write: refuse an existing one unless ``force``; its folder
    must exist and the path must not be a folder."""
    p = Path(path)
    if p.is_dir():
        raise IsADirectoryError(f"{option} {p} is a folder, not a file")
    if p.exists() and not force:
        raise FileExistsError(f"{option} {p} exists already; add --force to write over it")
    if not p.parent.is_dir():
        raise FileNotFoundError(f"{option} {p}: folder {p.parent} does not exist")
    return p


def output_dir(path: str | Path, option: str, names: Iterable[str] = (),
               force: bool = False) -> Path:
    """A folder the command writes ``names`` into: it must not be a file, and none of
    ``names`` may exist in it unless ``force``. The folder is created."""
    p = Path(path)
    if p.exists() and not p.is_dir():
        raise NotADirectoryError(f"{option} {p} is a file, not a folder")
    taken = [n for n in names if (p / n).exists()]
    if taken and not force:
        raise FileExistsError(f"{option} {p} already holds {', '.join(taken)}; add --force "
                              "to write over them")
    p.mkdir(parents=True, exist_ok=True)
    return p


# --------------------------------------------------------------------------- parser
def build_parser() -> argparse.ArgumentParser:
    parser = OneLineParser(
        prog=PROG,
        description="Digital twin of a pitch-plunge aeroelastic wind-tunnel rig: offline tools.",
    )
    parser.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    parser.add_argument("--debug", action="store_true", help="show the traceback of a failure")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for info in sorted(pkgutil.iter_modules(commands.__path__), key=lambda m: m.name):
        if info.name.startswith("_"):
            continue
        module = importlib.import_module(f"{commands.__name__}.{info.name}")
        module.register(sub)
    for p in set(sub.choices.values()):
        _add_common_options(p)
    return parser


def _add_common_options(p: argparse.ArgumentParser) -> None:
    have = {s for a in p._actions for s in a.option_strings}
    if "--debug" not in have:  # SUPPRESS: an unset sub-option must not reset the top-level one
        p.add_argument("--debug", action="store_true", default=argparse.SUPPRESS,
                       help="show the traceback of a failure")
    if "--force" not in have and have.intersection(OUTPUT_OPTIONS) \
            and p.prog.split()[-1] not in REFUSE_ONLY:
        p.add_argument("--force", action="store_true", help="write over existing output files")


def print_json(data: Any) -> None:
    """Print ``data`` as JSON (NaN becomes null, numpy scalars become numbers)."""
    print(json.dumps(jsonable(data), indent=2))


# ----------------------------------------------------------------------------- errors
def one_line(text: object) -> str:
    """``text`` with its whitespace (newlines included) collapsed to single spaces."""
    return " ".join(str(text).split())


def describe(exc: BaseException, args: argparse.Namespace | None = None) -> str:
    """A one-line account of a failure, naming what failed (and, for a numerical failure,
    the rig config it was computed from)."""
    import numpy as np

    from aeroelastic_twin.errors import DataError, ParameterError, SolverError

    if isinstance(exc, (ParameterError, DataError, SolverError)):
        return one_line(exc)
    if isinstance(exc, OSError) and exc.filename is not None and exc.strerror:
        return one_line(f"{exc.filename}: {exc.strerror}")
    if isinstance(exc, (FileNotFoundError, FileExistsError, IsADirectoryError,
                        NotADirectoryError, PermissionError)):
        return one_line(exc)
    if isinstance(exc, UnicodeDecodeError):
        return f"input is not UTF-8 text (byte {exc.object[exc.start]:#04x} at offset {exc.start})"
    if isinstance(exc, np.linalg.LinAlgError):
        config = getattr(args, "config", None) or getattr(args, "model", None)
        where = f"--config {config}: " if config else ""
        return (f"{where}numerical failure ({one_line(exc)}); check that the inputs are "
                "physical (finite, not extreme)")
    return (f"internal error ({type(exc).__name__}: {one_line(exc)}); rerun with --debug for "
            "the traceback")


def _warning_lines(command: str, caught: list[warnings.WarningMessage]) -> None:
    """Print each distinct warning once, one line each."""
    seen: set[str] = set()
    for w in caught:
        text = one_line(w.message)
        if text not in seen:
            seen.add(text)
            print(f"{PROG} {command}: warning: {text}", file=sys.stderr)


def _silence_stdout() -> None:
    """Point stdout at /dev/null so the interpreter's final flush cannot raise again."""
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
    except (OSError, ValueError):
        pass


def main(argv: list[str] | None = None) -> int:
    """Run the command line ``argv`` (default ``sys.argv[1:]``); returns the exit code."""
    argv = list(sys.argv[1:] if argv is None else argv)
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:  # --help, --version, or a usage error already printed
        return exc.code if isinstance(exc.code, int) else EXIT_USAGE
    if not getattr(args, "func", None):
        parser.print_help()
        return EXIT_USAGE
    command = f"{PROG} {args.command}"
    debug = bool(getattr(args, "debug", False))
    caught: list[warnings.WarningMessage] = []
    try:
        with warnings.catch_warnings(record=not debug) as got:
            caught = got if got is not None else []
            code = int(args.func(args) or 0)
            sys.stdout.flush()
        _warning_lines(args.command, caught)
        return code
    except BrokenPipeError:
        _silence_stdout()
        return EXIT_PIPE
    except KeyboardInterrupt:
        print(f"{command}: interrupted", file=sys.stderr)
        return EXIT_INTERRUPT
    except Exception as exc:  # noqa: BLE001 - every failure is one line (a traceback with --debug)
        if debug:
            traceback.print_exc()
        # Warnings that led up to the failure (an overflow, say) go into its one line.
        before = sorted({one_line(w.message) for w in caught})
        after = f" (after warning: {'; '.join(before)})" if before else ""
        print(f"{command}: error: {describe(exc, args)}{after}", file=sys.stderr)
        return EXIT_USAGE if isinstance(exc, UsageError) else EXIT_DATA


if __name__ == "__main__":
    sys.exit(main())
