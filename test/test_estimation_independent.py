"""The analysis on sessions of the independent simulator (bench/bench_independent.py).

That simulator is written from ../shared/docs/MODEL.md without the project's rig or
integrator (its U_f matches physics.flutter and MODEL.md's Table 2 numbers: checked here
too). Its sensors run on their own clocks, so the plunge channel may end a few ms before
the pitch channel: the last segment's last identification bin is then empty, which used to
make ``identification_input`` return no rows at all ("window 0.0 s too short") and the
last, most informative speed of the session was lost (bench seed 4: the 0.89 U_f dwell).
"""
from __future__ import annotations

import importlib.util
import math
from pathlib import Path

import numpy as np
import pytest

from aeroelastic_twin.physics.parameters import load_parameters
from aeroelastic_twin.session.analysis import analyse_session, identification_input
from aeroelastic_twin.session.data import SessionData

_spec = importlib.util.spec_from_file_location(
    "bench_independent", Path(__file__).resolve().parents[1] / "bench" / "bench_independent.py")
bench = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(bench)


def test_independent_model_matches_table2_and_physics_flutter():
    """MODEL.md's checked numbers (paper Table 2): unsteady 10.9019 m/s, 2.586 Hz;
    quasi-steady 14.3548 m/s, 2.787 Hz; and physics.flutter within 0.1 %."""
    from aeroelastic_twin.physics.flutter import flutter_speed
    from aeroelastic_twin.physics.model import AeroelasticModel

    params = load_parameters("abdelkefi2013.yaml")
    p = bench.rig_dict(params)
    U, f = bench.IndependentRig(p, "unsteady").flutter_speed()
    assert U == pytest.approx(10.9019, abs=2e-4) and f == pytest.approx(2.586, abs=1e-3)
    U_qs, f_qs = bench.IndependentRig(p, "quasi-steady").flutter_speed()
    assert U_qs == pytest.approx(14.3548, abs=2e-4) and f_qs == pytest.approx(2.787, abs=1e-3)
    bristol = load_parameters("bristol_model1.yaml")
    U_b, _ = bench.IndependentRig(bench.rig_dict(bristol)).flutter_speed()
    assert U_b == pytest.approx(flutter_speed(AeroelasticModel(bristol)).flutter_speed_mps, rel=1e-3)


def test_identification_input_keeps_record_when_one_channel_ends_early():
    """Plunge (500 Hz) ending 15 ms before pitch (1 kHz): all but the last bin are kept."""
    t_a = np.arange(0, 20.0, 1e-3)
    t_h = np.arange(0, 20.0 - 15e-3, 2e-3)
    session = SessionData.from_arrays(pitch=(t_a, 1e-3 * np.sin(15 * t_a), np.zeros(t_a.size)),
                                      plunge=(t_h, 1e-3 * np.cos(15 * t_h), np.zeros(t_h.size)),
                                      airspeed=(np.arange(0, 20, 0.05), np.full(400, 5.0)))
    y, names = identification_input(session, 10.0, 20.0, 100.0)
    assert names == ["h", "alpha"]
    assert y.shape == (999, 2)  # the 1000th bin (19.99-20.00 s) has no plunge sample
    assert np.all(np.isfinite(y))


def _forced_session_spec() -> dict:
    """A short session of seed 4's kind: abdelkefi2013, random plunge forcing only (no
    pluck), AR(1) sensor noise, 8192-count encoder, the plunge clock 2e-4 fast."""
    spec = bench.draw_spec(4)
    spec.update(fractions=[0.6, 0.85], dwells_s=[40.0, 40.0], ramps_s=[3.0, 3.0], glitches=0,
                clock_error={"pitch": 0.0, "plunge": 2e-4, "airspeed": 0.0})
    return spec


@pytest.fixture(scope="module")
def forced_session():
    spec = _forced_session_spec()
    sim = bench.simulate(spec)
    s = sim["session"]
    # the recording stops the plunge channels 30 ms before the encoder, as a recorder
    # closing topic by topic does
    keep = s.plunge.t < s.pitch.t[-1] - 0.03
    cut = SessionData.from_arrays(pitch=(s.pitch.t, s.pitch["alpha"], s.pitch["alpha_dot"]),
                                  plunge=(s.plunge.t[keep], s.plunge["h"][keep], s.plunge["h_dot"][keep]),
                                  accel=(s.accel.t[keep], s.accel["h_ddot"][keep]),
                                  airspeed=(s.airspeed.t, s.airspeed["U"]), source=s.source)
    return spec, sim, analyse_session(cut, params=sim["prior"], show_progress=False)


def test_last_segment_identified_with_early_ending_plunge(forced_session):
    """The last dwell (0.85 U_f) is identified: its flutter-mode frequency within 1 % of the
    independent model's eigenvalue (MODEL.md equations), damping within 0.004."""
    spec, sim, res = forced_session
    last = res.segments[-1]
    assert last.modes is not None, last.note
    _prior, truth = bench.hidden_truth(spec)
    lam = np.linalg.eigvals(bench.IndependentRig(bench.rig_dict(truth)).matrix(last.segment.speed_mps))
    lam = lam[lam.imag > 1e-6]
    flutter_mode = lam[np.argmax(lam.real)]
    f_true = flutter_mode.imag / (2 * math.pi)
    zeta_true = -flutter_mode.real / abs(flutter_mode)
    j = int(np.argmin(np.abs(last.modes.frequencies_hz - f_true)))
    assert last.modes.frequencies_hz[j] == pytest.approx(f_true, rel=0.01)
    assert abs(last.modes.damping_ratios[j] - zeta_true) < 0.004


def _ramped_session(seed: int = 2) -> SessionData:
    """8 m/s for 40 s, a 4.3 s ramp, 10 m/s for 60 s; airspeed at 20 Hz with 0.012 m/s
    noise (a pitot's), pitch and plunge a lightly damped 2.5 Hz response with sensor noise.
    With seed 2 the segmenter alone cut the 10 m/s dwell into 3 parts (44.3-48.75 s and
    102.4-105 s lost); seed 0 into 3 (52.6-54.7 s lost)."""
    rng = np.random.default_rng(seed)
    t_u = np.arange(0, 105.0, 0.05)
    U = np.interp(t_u, [0, 40, 44.3, 105], [8.0, 8.0, 10.0, 10.0]) + 0.012 * rng.standard_normal(t_u.size)
    t = np.arange(0, 105.0, 1e-3)
    x = np.sin(2 * np.pi * 2.5 * t) * np.exp(-0.1 * (t % 44.3)) * 2e-3
    return SessionData.from_arrays(pitch=(t, 5 * x + 1e-5 * rng.standard_normal(t.size), np.zeros(t.size)),
                                   plunge=(t[::2], x[::2] + 1e-5 * rng.standard_normal(t[::2].size),
                                           np.zeros(t[::2].size)),
                                   airspeed=(t_u, U), source="ramped")


@pytest.mark.parametrize("seed", [0, 2])
def test_dwell_reached_by_ramp_with_noisy_airspeed_is_one_segment(seed):
    """Each dwell is one segment covering the dwell (from the ramp's end +- 1 s to the
    session's end), both 'up'."""
    res = analyse_session(_ramped_session(seed), show_progress=False)
    segs = [r.segment for r in res.segments]
    assert [round(s.speed_mps, 1) for s in segs] == [8.0, 10.0]
    assert [s.direction for s in segs] == ["up", "up"]
    assert segs[1].start_s == pytest.approx(44.3, abs=1.0)
    assert segs[1].end_s == pytest.approx(105.0, abs=0.06)


def test_live_no_false_onset_from_a_pluck_inside_the_dwell():
    """A 3 mm pluck 3.3 s into a dwell at 0.54 U_f of abdelkefi2013 (supercritical:
    MODEL.md's normal form, no LCO below U_f) with random plunge forcing: the live
    estimator must not raise lco_onset. Before, the RMS growth from the window before the
    pluck to the one after it (+0.14 1/s) raised it at 74.5-76.5 s (bench seed 102)."""
    from aeroelastic_twin.estimation.online import OnlineEstimator

    sim = bench.simulate(bench.draw_spec(102))  # 0.47, 0.54, 0.79 U_f; forcing and plucks
    assert not any(d["lco"] for d in sim["dwell_truth"])
    s = sim["session"]
    est = OnlineEstimator(sim["prior"])
    onsets = []
    for t0 in np.arange(0.0, sim["dwells"][1][2], 0.5):  # up to the end of the 0.54 U_f dwell
        for sig, key, add in ((s.pitch, "alpha", est.add_pitch), (s.plunge, "h", est.add_plunge),
                              (s.airspeed, "U", est.add_speed)):
            i0, i1 = np.searchsorted(sig.t, [t0, t0 + 0.5])
            add(sig.t[i0:i1], sig[key][i0:i1])
        e = est.update(t0 + 0.5)
        if e is not None and e.lco_onset:
            onsets.append(float(t0))
    assert onsets == []
