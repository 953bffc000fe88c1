"""A slow sweep instead of dwells: the flutter prediction from quasi-steady windows.

Session: the project's simulator (``aeroelastic-twin simulate``) on abdelkefi2013, 10 s at
6 m/s then a ramp to 10.4 m/s in 220 s (0.02 m/s per s, 0.4 m/s per 20 s window), 3 mm
plunge plucks every 20 s, Dryden turbulence 0.03 m/s, seed 1. Reference: the config's
linear flutter speed (physics.flutter, 10.90 m/s; docs/model.md). Before the sweep windows
(estimation.dwell_analysis) the ramp held no run of min_segment_s and the answer was null
("identified modes at 1 speed"). Seeds 1-9 of this schedule: -3.1 .. +4.3 %, the truth
inside the band in 9 of 9 (docs/estimation.md "Slow sweeps"); seed 1 is the +4.3 %.
"""
from __future__ import annotations

import math
import subprocess
import sys

import pytest

from aeroelastic_twin.bags import bagio
from aeroelastic_twin.physics.flutter import flutter_speed
from aeroelastic_twin.physics.model import AeroelasticModel
from aeroelastic_twin.physics.parameters import load_parameters
from aeroelastic_twin.session.analysis import AnalysisSettings, analyse_session


@pytest.fixture(scope="module")
def sweep_analysis(tmp_path_factory):
    folder = tmp_path_factory.mktemp("sweep")
    (folder / "sweep.yaml").write_text("segments:\n  - {speed: 6.0, dwell: 10}\n"
                                       "  - {ramp_to: 10.4, duration: 220}\n")
    plucks = [a for t in range(14, 231, 20) for a in ("--pluck", f"{t}:0.003")]
    subprocess.run([sys.executable, "-m", "aeroelastic_twin.cli", "simulate", "--config", "abdelkefi2013.yaml",
                    "--schedule", str(folder / "sweep.yaml"), "--turbulence", "0.03", "--seed", "1", *plucks,
                    "--out", str(folder / "bag")], check=True, capture_output=True, timeout=300)
    params = load_parameters("abdelkefi2013.yaml")
    return analyse_session(bagio.read_session(folder / "bag"), AnalysisSettings(), params=params,
                           show_progress=False), params


def test_a_slow_sweep_predicts_flutter_with_the_truth_in_the_band(sweep_analysis):
    result, params = sweep_analysis
    truth = flutter_speed(AeroelasticModel(params)).flutter_speed_mps
    assert truth == pytest.approx(10.90, abs=0.01)
    windows = [r.segment for r in result.segments if r.segment.sweep]
    assert len(windows) == 10 and all(w.end_s - w.start_s == pytest.approx(20.0) for w in windows)
    fp = result.to_dict()["flutter_prediction"]
    assert fp["flutter_speed_mps"] is not None, fp["reason"]
    assert abs(fp["flutter_speed_mps"] / truth - 1) < 0.05
    assert fp["flutter_speed_low_mps"] <= truth <= fp["flutter_speed_high_mps"]
    assert fp["flutter_speed_low_mps"] > fp["highest_stable_speed_mps"]  # above every speed flown stable
    assert not math.isfinite(result.lco_onset_speed_mps)  # the sweep ends at 0.95 U_f: no LCO
