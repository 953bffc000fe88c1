"""The CLI never shows a traceback: every bad argument or input is one line on stderr that
names the argument and the value, exit code 2 for a usage error and 1 for a data error
(aeroelastic_twin/cli.py; issue 15). Outputs are never written over without --force.

The table runs in-process through ``main()`` (one interpreter start for all of it); a few
rows, the broken pipe and ``--debug`` run as real subprocesses, where a traceback would
reach the terminal.
"""
from __future__ import annotations

import os
import re
import subprocess
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest

from aeroelastic_twin.bags import bagio
from aeroelastic_twin.cli import main
from aeroelastic_twin.resources import config_path
from aeroelastic_twin.session.data import SessionData

ROOT = Path(__file__).resolve().parents[1]
CFG = "abdelkefi2013.yaml"


@pytest.fixture(scope="module")
def inputs(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Bad inputs on disk: a config with k_h = 1e308, random bytes named .yaml, a 0-byte
    .mat, a plain file, a folder, an existing plot."""
    d = tmp_path_factory.mktemp("bad_inputs")
    text = config_path(CFG).read_text()
    huge, n = re.subn(r"(?m)^(\s*k_h:\s*)\S+", r"\g<1>1.0e+308", text)
    assert n == 1, "the shipped config must have one k_h line"
    (d / "huge_kh.yaml").write_text(huge)
    (d / "random.yaml").write_bytes(bytes(range(128, 256)) * 3)  # never valid UTF-8
    (d / "empty.mat").write_bytes(b"")
    (d / "empty.yaml").write_text("")
    (d / "a_file").write_text("not a folder\n")
    (d / "a_folder").mkdir()
    (d / "plots").mkdir()
    (d / "plots" / "root_locus.png").write_bytes(b"an earlier plot")
    (d / "branch.csv").write_text("an earlier branch\n")
    (d / "existing_bag").mkdir()
    t = np.arange(2000) / 1000.0
    bagio.write_session(d / "good_bag", SessionData.from_arrays(
        pitch=(t, 0.01 * np.sin(t), 0.01 * np.cos(t)), airspeed=(t[::50], np.full(40, 9.0))))
    return d


# (id, argv with {d} = the inputs folder, exit code, text the one stderr line must hold)
CASES = [
    ("range-reversed", "flutter --config {cfg} --speed-range 20 5", 2, "--speed-range 20 5 m/s: LO must be below HI"),
    ("range-nan", "flutter --config {cfg} --speed-range nan 20",
     2, "argument --speed-range: nan m/s: must be a finite number > 0"),
    ("range-zero", "flutter --config {cfg} --speed-range 0 20", 2, "argument --speed-range: 0 m/s"),
    ("range-word", "flutter --config {cfg} --speed-range fast 20", 2, "argument --speed-range: 'fast'"),
    ("range-one", "flutter --config {cfg} --speed-range 5", 2, "argument --speed-range: expected 2 arguments"),
    ("huge-k_h", "flutter --config {d}/huge_kh.yaml", 1, "huge_kh.yaml: the eigenvalue solve failed"),
    ("nf-huge-k_h", "normal-form --config {d}/huge_kh.yaml", 1, "--config {d}/huge_kh.yaml: numerical failure"),
    ("bif-huge-k_h", "bifurcation --config {d}/huge_kh.yaml --speed-range 5 20", 1,
     "--config {d}/huge_kh.yaml: numerical failure"),
    ("config-missing", "flutter --config {d}/nope.yaml", 1, "nope.yaml' not found"),
    ("config-bytes", "flutter --config {d}/random.yaml", 1, "cannot read config file {d}/random.yaml"),
    ("config-empty", "flutter --config {d}/empty.yaml", 1, "empty.yaml: expected a mapping"),
    ("config-folder", "flutter --config {d}/a_folder", 1, "cannot read config file {d}/a_folder"),
    ("plot-is-file", "flutter --config {cfg} --plot {d}/a_file", 1, "--plot {d}/a_file is a file, not a folder"),
    ("plot-exists", "flutter --config {cfg} --plot {d}/plots", 1, "already holds root_locus.png; add --force"),
    ("unknown-option", "flutter --config {cfg} --bogus", 2, "unrecognized arguments: --bogus"),
    ("nf-speed-nan", "normal-form --config {cfg} --speeds nan",
     2, "argument --speeds: nan m/s: must be a finite number > 0"),
    ("nf-speed-neg", "normal-form --config {cfg} --speeds -5 0 2", 2, "argument --speeds: -5 m/s"),
    ("bif-harmonics", "bifurcation --config {cfg} --speed-range 5 20 --harmonics 0",
     2, "argument --harmonics: 0: must be an integer >= 1"),
    ("bif-dwell", "bifurcation --config {cfg} --speed-range 5 20 --method sweep --dwell 0",
     2, "argument --dwell: 0 s: must be a finite number > 0 s"),
    ("bif-points", "bifurcation --config {cfg} --speed-range 5 20 --points 2",
     2, "argument --points: 2: must be an integer >= 3"),
    ("bif-range", "bifurcation --config {cfg} --speed-range 20 20",
     2, "--speed-range 20 20 m/s: LO must be below HI"),
    ("bif-csv-exists", "bifurcation --config {cfg} --speed-range 5 20 --csv {d}/branch.csv",
     1, "--csv {d}/branch.csv exists already; add --force"),
    ("bif-measured-bytes", "bifurcation --config {cfg} --speed-range 5 20 --measured {d}/random.yaml",
     1, "--measured {d}/random.yaml: not a text file"),
    ("analyse-out-file", "analyse {d}/good_bag --out {d}/a_file", 1, "--out {d}/a_file is a file, not a folder"),
    ("analyse-no-bag", "analyse {d}/a_folder", 1, "{d}/a_folder"),
    ("analyse-missing", "analyse {d}/nothing_here", 1, "{d}/nothing_here"),
    ("diagnose-bytes", "diagnose --measured {d}/random.yaml --model {cfg} --out {d}/report",
     1, "--measured {d}/random.yaml: not a text summary"),
    ("diagnose-out-file", "diagnose --measured {d}/random.yaml --model {cfg} --out {d}/a_file",
     1, "--out {d}/a_file is a file, not a folder"),
    ("import-empty-mat", "import-mat {d}/empty.mat --mapping bristol_cbc --out {d}/imported", 1, "{d}/empty.mat"),
    ("sim-turbulence", "simulate --config {cfg} --schedule constant:9:5 --out {d}/b --turbulence -1",
     2, "argument --turbulence: -1 m/s: must be a finite number >= 0"),
    ("sim-start-time", "simulate --config {cfg} --schedule constant:9:5 --out {d}/b --start-time yesterday",
     2, "argument --start-time: 'yesterday'"),
    ("sim-pluck", "simulate --config {cfg} --schedule constant:9:5 --out {d}/b --pluck 1",
     2, "--pluck '1': expected T:H0"),
    ("sim-schedule-nan", "simulate --config {cfg} --schedule constant:nan:10 --out {d}/b",
     1, "schedule 'constant:nan:10'"),
    ("sim-schedule-bytes", "simulate --config {cfg} --schedule {d}/random.yaml --out {d}/b",
     1, "--schedule {d}/random.yaml: not a YAML schedule"),
    ("sim-out-exists", "simulate --config {cfg} --schedule constant:9:5 --out {d}/existing_bag",
     1, "existing_bag exists already"),
    # session: refused before any node starts (a node refusing it would fail the session a minute later)
    ("session-pluck", "session --pluck -1 --output {d}/s", 1, "--pluck = -1.0 m: must be in [-0.1, 0.1] m"),
    ("session-turbulence", "session --turbulence nan --output {d}/s", 1, "--turbulence = nan m/s"),
    ("session-domain", "session --domain-id 300 --output {d}/s", 1, "--domain-id = 300: must be in [0, 232]"),
    ("session-dwell", "session --min-dwell 0 --output {d}/s", 1, "--min-dwell = 0.0 s"),
]


def _argv(template: str, d: Path) -> list[str]:
    return template.format(d=d, cfg=CFG).split()


@pytest.mark.parametrize("case, template, code, text", CASES, ids=[c[0] for c in CASES])
def test_bad_input_is_one_line(inputs: Path, capsys: pytest.CaptureFixture[str], case: str,
                               template: str, code: int, text: str) -> None:
    with warnings.catch_warnings(record=True) as escaped:
        warnings.simplefilter("always")
        rc = main(_argv(template, inputs))
    assert not escaped, [str(w.message) for w in escaped]  # would be more lines on stderr
    captured = capsys.readouterr()
    lines = captured.err.splitlines()
    assert rc == code, captured.err
    assert len(lines) == 1, captured.err
    assert text.format(d=inputs) in lines[0]
    assert lines[0].startswith("aeroelastic-twin")
    assert "Traceback" not in captured.err + captured.out


def test_nothing_is_written_over_and_force_writes(inputs: Path, tmp_path: Path) -> None:
    """The refusals above left the earlier files as they were; --force writes them."""
    assert (inputs / "plots" / "root_locus.png").read_bytes() == b"an earlier plot"
    assert (inputs / "branch.csv").read_text() == "an earlier branch\n"
    assert not (inputs / "report").exists() and not (inputs / "imported").exists()
    assert not (inputs / "s").exists()  # the refused sessions created no output folder
    out = tmp_path / "plots"
    assert main(["flutter", "--config", CFG, "--plot", str(out)]) == 0
    first = (out / "root_locus.png").stat().st_mtime_ns
    assert main(["flutter", "--config", CFG, "--plot", str(out)]) == 1
    assert (out / "root_locus.png").stat().st_mtime_ns == first
    assert main(["flutter", "--config", CFG, "--plot", str(out), "--force"]) == 0


def _run(argv: list[str], **kw) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    return subprocess.run([sys.executable, "-m", "aeroelastic_twin.cli", *argv], env=env,
                          capture_output=True, text=True, timeout=120, **kw)


SUBPROCESS_CASES = ["range-reversed", "huge-k_h", "diagnose-bytes", "import-empty-mat", "unknown-option"]


def test_bad_inputs_in_a_real_process(inputs: Path) -> None:
    """The same one line from a real process: nothing else reaches the terminal."""
    table = {c[0]: c for c in CASES}
    for case in SUBPROCESS_CASES:
        _id, template, code, text = table[case]
        proc = _run(_argv(template, inputs))
        assert proc.returncode == code, (case, proc.stderr)
        assert proc.stderr.splitlines() == [proc.stderr.strip()] and proc.stderr.strip(), (case, proc.stderr)
        assert text.format(d=inputs) in proc.stderr and "Traceback" not in proc.stderr, case


def test_debug_shows_the_traceback(inputs: Path) -> None:
    proc = _run(["--debug", *_argv(CASES[0][1], inputs)])
    assert proc.returncode == 2
    assert "Traceback (most recent call last)" in proc.stderr
    assert proc.stderr.strip().splitlines()[-1].endswith("LO must be below HI")
    sub = _run([*_argv(CASES[0][1], inputs), "--debug"])  # after the subcommand, too
    assert "Traceback" in sub.stderr and sub.returncode == 2


def test_json_into_a_closed_pipe_is_quiet() -> None:
    """``--json | head``: the reader is gone before the output is written; no
    BrokenPipeError, exit code 141 (128 + SIGPIPE, as a Unix filter reports it)."""
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    read, write = os.pipe()
    os.close(read)  # no reader at all: the first write fails with EPIPE
    try:
        proc = subprocess.run([sys.executable, "-m", "aeroelastic_twin.cli", "flutter", "--config",
                               CFG, "--json"], env=env, stdout=write, stderr=subprocess.PIPE,
                              text=True, timeout=120)
    finally:
        os.close(write)
    assert proc.returncode == 141, proc.stderr
    assert proc.stderr == ""
