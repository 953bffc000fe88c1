"""The one LCO rule (nonlinear.lco.lco_verdict) of ``analyse`` and the live estimator, on
sessions of the independent simulator (bench/bench_independent.py, written from
../shared/docs/MODEL.md without the project's rig or integrator).

Issue 12's false alarm: the narrow-band random response of a lightly damped flutter mode
below U_f has an envelope that is steady over a few seconds, so the amplitude, envelope-CV
and RMS-trend tests took it for a limit cycle (bench seed 122, abdelkefi2013 forced and
plucked up to 0.90 U_f, true zeta 0.0027: live ``lco_onset`` at t = 136.5 s). Over the
dwell's record that envelope wanders up and down, while a limit cycle's goes one way to its
limit (nonlinear.lco.envelope_wander).
"""
from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np
import pytest

from aeroelastic_twin.nonlinear.lco import LcoEvidence, LcoRule, envelope_wander, lco_verdict
from aeroelastic_twin.session.analysis import analyse_session

_spec = importlib.util.spec_from_file_location(
    "bench_independent", Path(__file__).resolve().parents[1] / "bench" / "bench_independent.py")
bench = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(bench)


def _live_onsets(sim: dict, step_s: float = 0.5) -> list[float]:
    """Times (s) of the live estimator's estimates with lco_onset, fed in 0.5 s blocks."""
    from aeroelastic_twin.estimation.online import OnlineEstimator

    s = sim["session"]
    est = OnlineEstimator(sim["prior"])
    onsets = []
    for t0 in np.arange(0.0, s.end_s, step_s):
        for sig, key, add in ((s.pitch, "alpha", est.add_pitch), (s.plunge, "h", est.add_plunge),
                              (s.airspeed, "U", est.add_speed)):
            i0, i1 = np.searchsorted(sig.t, [t0, t0 + step_s])
            add(sig.t[i0:i1], sig[key][i0:i1])
        e = est.update(t0 + step_s)
        if e is not None and e.lco_onset:
            onsets.append(float(t0))
    return onsets


def test_envelope_wander_of_a_cycle_and_of_narrow_band_noise():
    """A cycle growing onto its limit (tanh envelope) does not wander; the response of a
    mode with zeta 0.0027 at 2.6 Hz (seed 122's flutter mode) to white noise, over 60 s
    (2.5 envelope correlation times 1/(zeta omega)), wanders by more than the rule allows."""
    fs, f, zeta = 200.0, 2.6, 0.0027
    t = np.arange(0.0, 60.0, 1.0 / fs)
    cycle = 0.02 * np.tanh(t / 20.0 + 0.1) * np.sin(2 * np.pi * f * t)
    assert envelope_wander(t, cycle) < 0.01
    from scipy.signal import cont2discrete, lfilter

    w = 2 * np.pi * f
    b, a, _ = cont2discrete(([w**2], [1.0, 2 * zeta * w, w**2]), 1.0 / fs)
    wanders = []
    for seed in range(4):
        x = lfilter(b.ravel(), a, np.random.default_rng(seed).standard_normal(t.size + 40000))[-t.size:]
        wanders.append(envelope_wander(t, x))
    assert min(wanders) > LcoRule().max_wander, wanders


def test_verdict_names_the_failed_test():
    ok = LcoEvidence(pitch_amplitude_rad=0.02, plunge_amplitude_m=0.004, envelope_cv=0.05, decay_per_s=0.0,
                     growth_per_s=0.02, wander=0.01, record_s=40.0, least_damping=-0.0005, least_damping_std=0.0002)
    assert lco_verdict(ok, LcoRule()) == (True, "LCO")
    from dataclasses import replace

    assert "wanders" in lco_verdict(replace(ok, wander=0.5), LcoRule())[1]
    assert "decaying" in lco_verdict(replace(ok, decay_per_s=-0.02), LcoRule())[1]
    assert "stable mode" in lco_verdict(replace(ok, least_damping=0.004), LcoRule())[1]
    assert not lco_verdict(replace(ok, wander=float("nan")), LcoRule())[0]  # not measured: no LCO


@pytest.mark.slow
def test_forced_lightly_damped_mode_is_no_lco_live_or_offline():
    """Bench seed 122 (abdelkefi2013, forcing and plucks, 0.44 / 0.88 / 0.90 U_f; no LCO
    exists below U_f: supercritical Hopf, MODEL.md). Old rule: live onset at 136.5 s."""
    sim = bench.simulate(bench.draw_spec(122))
    assert not any(d["lco"] for d in sim["dwell_truth"]) and max(d["fraction"] for d in sim["dwell_truth"]) < 0.91
    assert _live_onsets(sim) == []
    res = analyse_session(sim["session"], params=sim["prior"], show_progress=False)
    assert not any(r.is_lco for r in res.segments)
    top = res.segments[-1]
    assert top.lco["alpha"]["amplitude"] >= 0.005  # as large as an LCO for the amplitude test
    assert "wanders" in top.note, top.note  # rejected by the envelope, not by a marginal decay


@pytest.mark.slow
def test_supercritical_lco_above_flutter_is_detected_live_and_offline():
    """The last two dwells of bench seed 3 (abdelkefi2013, 0.88 then 1.09 U_f, plucks and
    forcing): the cycle at 1.09 U_f is an LCO for both, its amplitude within 5 % of the
    noise-free truth (bench dwell_truth: half peak-to-peak over the dwell's last 10 s)."""
    spec = bench.draw_spec(3)
    assert spec["rig"] == "abdelkefi2013.yaml" and spec["kind"] == "lco"
    for key in ("fractions", "dwells_s", "ramps_s", "pluck_m", "pluck_on", "pluck_delay_s"):
        spec[key] = spec[key][-2:]
    sim = bench.simulate(spec)
    truth = sim["dwell_truth"]
    assert [d["lco"] for d in truth] == [False, True]
    onsets = _live_onsets(sim)
    _U, start, end = sim["dwells"][1]
    assert onsets and all(start <= t <= end for t in onsets)
    res = analyse_session(sim["session"], params=sim["prior"], show_progress=False)
    assert [r.is_lco for r in res.segments] == [False, True]
    amp = res.segments[1].lco["alpha"]["amplitude"]
    assert amp == pytest.approx(truth[1]["pitch_amp_rad"], rel=0.05)
