"""A slow sweep instead of dwells: the flutter prediction from quasi-steady windows.

Session: the project's simulator (``aeroelastic-twin simulate``) on abdelkefi2013, 10 s at
6 m/s then a ramp to 10.4 m/s in 220 s (0.02 m/s per s, 0.4 m/s per 20 s window), 3 mm
plunge plucks every 20 s, Dryden turbulence 0.03 m/s, seed 1. Reference: the config's
linear flutter speed (physics.flutter, 10.90 m/s; docs/model.md). Before the sweep windows
(estimation.dwell_analysis) the ramp held no run of min_segment_s and the answer was null
("identified modes at 1 speed"). Seeds 1-9 of this schedule: -3.1 .. +4.3 %, the truth
inside the band in 9 of 9 (docs/estimation.md "Slow sweeps"); seed 1 is the +4.3 %. With the
ring test of the free decays and the sweep windows' std allowance (issue 12, session 9):
-2.2 .. +4.3 %, 9 of 9.
"""
from __future__ import annotations

import math
import subprocess
import sys

import numpy as np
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


def test_the_sweep_windows_find_their_plucks_and_their_stds_cover_the_rigs_poles(sweep_analysis):
    """Each sweep window's flutter mode against the rig's (physics.flutter eigenvalues of the
    config, the simulated rig, at the pole's own speed: DwellModes.pole_speeds_mps), z =
    (identified - true) Re lambda / std. The old detector found the window's pluck in 2 of
    the 10 windows (its first-pass background, the last third, is the pluck's own ring:
    dwell_id.DwellIdSettings.decay_ring_test), now 9; the old stds gave rms z 1.70 and
    max |z| 3.03 (seed 1 is the hardest of 1-9: over their 90 windows 1.32, now 1.04), with
    the sweep allowance (sweep_decay_std_per_s, calibrated on sweep seeds 11-19) 1.39 and
    2.17, and the stds are absolute (the model update's reweighting leaves them as they are)."""
    from aeroelastic_twin.physics.flutter import eigenvalues

    result, params = sweep_analysis
    model = AeroelasticModel(params)
    z, found = [], 0
    for r in result.segments:
        if not r.segment.sweep or r.modes is None:
            continue
        found += "free decay" in r.note
        m = r.modes
        j = int(np.argmax(m.eigenvalues.real))
        lam = np.asarray(eigenvalues(model, float(m.pole_speeds_mps[j])))
        true = lam[np.argmin(np.abs(lam - m.eigenvalues[j]))]
        z.append((m.eigenvalues[j].real - true.real) / m.decay_rate_std[j])
        assert m.decay_rate_std_abs[j] == m.decay_rate_std[j]
    assert len(z) == 10 and found >= 8
    assert np.sqrt(np.mean(np.square(z))) < 1.5 and np.max(np.abs(z)) < 2.5


# -- each reading at its own speed (issue 12, session 8) ------------------------------------
def _bristol_ramp():
    """bristol_model1 from 9.0 m/s (0.5 U_f) ramped to 12.6 m/s in 90 s (0.8 m/s per 20 s
    window), turbulence 0.03 m/s, a 4 mm pluck 1 s into its first sweep window (11.65 s)."""
    from aeroelastic_twin.rig.schedule import SpeedSchedule
    from aeroelastic_twin.rig.simulator import RigSimulator
    from aeroelastic_twin.session.data import SessionData

    params = load_parameters("bristol_model1.yaml")
    sched = SpeedSchedule.from_segments([{"speed": 9.0, "dwell": 10}, {"ramp_to": 12.6, "duration": 90}])
    b = RigSimulator(params, schedule=sched, turbulence_intensity_mps=0.03, plucks=[(12.65, 0.004)],
                     seed=3).run(float(sched.duration))
    return SessionData.from_arrays(pitch=(b.t, b.pitch, b.pitch_rate), plunge=(b.accel_t, b.plunge, b.plunge_rate),
                                   accel=(b.accel_t, b.accel), airspeed=(b.airspeed_t, b.airspeed)), params


def test_an_early_pluck_in_a_sweep_window_is_read_at_the_speed_of_its_own_samples():
    """The flutter mode (0.62 1/s) decays in ~7 s, so a pluck 1 s into a 20 s window is read
    over its first third, 0.2 m/s below the window's mean speed. Reference: the smoothed
    airspeed over the samples the decay was fitted on (the fit's span, its note). Where the
    free decay is the reading (the SSI's std unknown: combine_estimates keeps the decay), the
    pole carries that speed; with the SSI's own std, the combination's speed lies between the
    two readings'. Old code: every pole at the window's mean speed (no pole speeds)."""
    import dataclasses
    import re

    from aeroelastic_twin.estimation.dwell_analysis import DwellAnalysisSettings, DwellRecord, identification_input
    from aeroelastic_twin.estimation.dwell_id import at_speeds, identify_ssi, with_free_decay
    from aeroelastic_twin.estimation.fusion import SpeedModes
    from aeroelastic_twin.session.analysis import dwell_segments

    session, params = _bristol_ramp()
    span = next(s for s in dwell_segments(session, AnalysisSettings()) if s.sweep)
    assert span.start_s == pytest.approx(11.65, abs=0.1) and span.end_s - span.start_s == pytest.approx(20.0)
    settings = DwellAnalysisSettings.of(AnalysisSettings())
    p, h = session.pitch, session.plunge
    dset, rec = settings.id_settings(), DwellRecord(p.t, p["alpha"], h.t, h["h"])
    y_id, _ = identification_input(rec, span.start_s + settings.id_settle_s, span.end_s, settings.id_rate_hz)
    ssi, _ = identify_ssi(y_id, dset, None)
    u_ssi, sd_ssi = span.speed_over(span.start_s + settings.id_settle_s, span.end_s)
    y, _ = identification_input(rec, span.start_s, span.end_s, settings.decay_rate_hz)
    speed = span.speed_at(span.start_s + (np.arange(y.shape[0]) + 0.5) / settings.decay_rate_hz)
    n = ssi.eigenvalues.size
    results = {}
    for case, base in (("decay alone", dataclasses.replace(ssi, decay_rate_std=np.full(n, np.inf))),
                       ("combined", ssi)):
        modes, note = with_free_decay(y, dset, at_speeds(base, np.full(n, u_ssi), np.full(n, sd_ssi)), None,
                                      speed=speed)
        a, b = (float(x) for x in re.search(r"fitted over ([\d.]+)-([\d.]+) s", note).groups())
        results[case] = (modes, span.speed_over(span.start_s + a, span.start_s + b)[0])
    modes, u_decay = results["decay alone"]
    j = int(np.argmin(modes.decay_rates))  # the flutter mode
    assert u_decay < span.speed_mps - 0.15  # the early third of a rising window
    assert modes.pole_speeds_mps[j] == pytest.approx(u_decay, abs=0.01)
    row = SpeedModes.from_estimate(span.speed_mps, modes)
    assert row.speed_mps == span.speed_mps and row.pole_speeds([j])[0][0] == pytest.approx(u_decay, abs=0.01)
    modes, _ = results["combined"]
    assert u_decay - 1e-6 <= modes.pole_speeds_mps[j] <= u_ssi + 1e-6
