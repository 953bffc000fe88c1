"""The live estimator and ``analyse`` give the same flutter answer on the same session
(issue 12: "one code path, compared in a test").

The session comes from the independent simulator of bench/bench_independent.py (MODEL.md's
equations integrated by DOP853 at rtol 1e-9, hidden c_a, c_h, k_a0, k_h): seed 100's draw
(abdelkefi2013, releases 0.3-4 s into each dwell, ramps of 1.7-9.2 s, AR(1) or 1/f noise,
sensor clocks off by up to 2e-4), shortened to five 20 s dwells. Before the shared split
(estimation.dwell_analysis) the live core cut its dwells where a speed sample left the
dwell's mean by 0.25 m/s, so its dwells started 0.6-0.8 s away from ``analyse``'s and
held ramp samples; its final answer was 11.581 m/s against 11.558 m/s offline (+0.20 %),
and on the full bench the two differed by up to 7.9 % (docs/estimation.md).
"""
from __future__ import annotations

import importlib.util
import math
from pathlib import Path

import numpy as np
import pytest

from aeroelastic_twin.estimation.online import OnlineEstimator
from aeroelastic_twin.session.analysis import analyse_session

_spec = importlib.util.spec_from_file_location(
    "bench_independent", Path(__file__).resolve().parents[1] / "bench" / "bench_independent.py")
bench = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(bench)


@pytest.fixture(scope="module")
def session_both_ways():
    spec = bench.draw_spec(100)
    spec.update(fractions=[0.42, 0.49, 0.6, 0.64, 0.7], dwells_s=[20.0] * 5, glitches=0)
    sim = bench.simulate(spec)
    offline = analyse_session(sim["session"], params=sim["prior"], show_progress=False)
    s = sim["session"]
    est = OnlineEstimator(sim["prior"])
    closed_at = []  # (sample time s, dwells final by then)
    for t0 in np.arange(0.0, s.end_s, 0.5):  # 0.5 s blocks, as the player sends them
        for sig, key, add in ((s.pitch, "alpha", est.add_pitch), (s.plunge, "h", est.add_plunge),
                              (s.accel, "h_ddot", est.add_acceleration), (s.airspeed, "U", est.add_speed)):
            i0, i1 = np.searchsorted(sig.t, [t0, t0 + 0.5])
            add(sig.t[i0:i1], sig[key][i0:i1])
        if est.update(t0 + 0.5) is not None:
            closed_at.append((t0 + 0.5, len(est.dwells)))
    closed_live = list(est.dwells)
    final = est.finish(s.end_s)
    return offline, est, final, closed_at, closed_live


def test_final_live_answer_is_the_offline_answer(session_both_ways):
    offline, _est, final, _, _ = session_both_ways
    f = offline.fused
    assert math.isfinite(f.flutter_speed_mps), f.reason  # the comparison needs a prediction
    # one code path: the same number, not one within a tolerance of it
    assert final.predicted_flutter_speed_mps == pytest.approx(f.flutter_speed_mps, rel=1e-9)
    assert final.predicted_flutter_speed_low_mps == pytest.approx(f.low_mps, rel=1e-9)
    assert final.predicted_flutter_speed_high_mps == pytest.approx(f.high_mps, rel=1e-9)
    assert {m["method"] for m in final.flutter_methods if m["used"]} == set(f.used_methods)
    assert final.highest_stable_speed_mps == pytest.approx(f.highest_stable_speed_mps, rel=1e-12)


def test_each_closed_dwell_is_the_offline_segment(session_both_ways):
    """Every dwell the live core closed during the feed (before ``finish``), and with
    ``finish`` the last one too, has the span and the modes of ``analyse``'s segment; it is
    closed at most 7.5 s after the next dwell starts (that dwell must be 6 s long,
    min_segment_s, and the airspeed's running median needs 0.5 s ahead), plus the 1 s
    update period."""
    offline, est, _final, closed_at, closed_live = session_both_ways
    segs = offline.segments
    assert len(closed_live) == len(segs) - 1  # the last one closes at finish()
    assert len(est.dwells) == len(segs) and all(a is b for a, b in zip(closed_live, est.dwells))
    for d, r in zip(est.dwells, segs):
        assert d.speed_mps == pytest.approx(r.segment.speed_mps, rel=1e-12)
        assert d.start_s == r.segment.start_s and d.end_s == r.segment.end_s
        assert d.direction == r.segment.direction and d.lco == r.is_lco
        assert (d.modes is None) == (r.modes is None)
        if d.modes is not None:
            np.testing.assert_allclose(d.modes.eigenvalues, r.modes.eigenvalues, rtol=1e-12)
            np.testing.assert_allclose(d.modes.decay_rate_std, r.modes.decay_rate_std, rtol=1e-12)
    for k, nxt in enumerate(segs[1:]):
        closed = next(t for t, n in closed_at if n > k)
        assert closed <= nxt.segment.start_s + 6.0 + 0.5 + 1.0  # + the 1 s update period


def _split_in_blocks(seg, t, U, end_s: float, rng, largest: int):
    """Feed ``seg`` the airspeed in random blocks of 1..largest samples, checking that a
    dwell once final never changes; (final dwells by index, the dwells to ``end_s`` (s)
    after close())."""
    k, seen = 0, {}
    while k < t.size:
        n = int(rng.integers(1, largest))
        seg.add(t[k:k + n], U[k:k + n])
        k += n
        for d, final in seg.dwells(float(t[min(k, t.size) - 1])):
            if final:
                assert seen.setdefault(d.index, d) == d  # final means final
    seg.close()
    return seen, [d for d, _ in seg.dwells(end_s)]


def test_speed_split_is_the_same_in_any_blocks():
    """The streaming split fed in random blocks gives the dwells of the whole record, and a
    dwell it calls final never changes afterwards. Airspeed at 20 Hz with 0.012 m/s noise (a
    pitot's): 8, 9, 9.03 (a step inside the tolerance: one dwell) and 10 m/s, ramps of 0-4 s."""
    from aeroelastic_twin.estimation.dwell_analysis import DwellAnalysisSettings, SpeedSegmenter, split_dwells

    rng = np.random.default_rng(5)
    t = np.arange(0.0, 160.0, 0.05) + 2e-4 * rng.standard_normal(3200)
    corners = ([0, 40, 44, 80, 80.05, 110, 110.05, 160], [8.0, 8.0, 9.0, 9.0, 9.03, 9.03, 10.0, 10.0])
    U = np.interp(t, *corners) + 0.012 * rng.standard_normal(t.size)
    s = DwellAnalysisSettings()
    whole = split_dwells(t, U, 160.0, s)
    assert [round(d.speed_mps, 1) for d in whole] == [8.0, 9.0, 10.0]  # 9 and 9.03 joined
    seen, closed = _split_in_blocks(SpeedSegmenter(s), t, U, 160.0, rng, 40)
    assert set(seen) == {0, 1}  # the last dwell is final only once the record ends
    assert closed == whole


def test_a_slow_sweep_is_cut_into_windows_the_same_in_any_blocks():
    """A 90 s ramp 8 -> 9.2 m/s (1.5 % per 20 s window) between two dwells: before, no run of
    it lasted min_segment_s (6 s) and the whole sweep was dropped. Now 4 windows of 20 s from
    its start, each at its mean speed (the ramp's value at the window's middle, to the
    pitot noise), flagged ``sweep``, between the dwells; the streaming split gives the same,
    and a final window never changes. A 20 s fast ramp (8 -> 12 m/s, 40 % in a window) gives
    none."""
    from aeroelastic_twin.estimation.dwell_analysis import DwellAnalysisSettings, SpeedSegmenter, split_dwells

    rng = np.random.default_rng(11)
    t = np.arange(0.0, 200.0, 0.05)
    corners = ([0, 40, 130, 200], [8.0, 8.0, 9.2, 9.2])
    U = np.interp(t, *corners) + 0.012 * rng.standard_normal(t.size)
    s = DwellAnalysisSettings()
    whole = split_dwells(t, U, 200.0, s)
    sweep = [d for d in whole if d.sweep]
    assert [d.sweep for d in whole] == [False, True, True, True, True, False]
    assert all(d.direction == "up" for d in whole)
    assert [d.index for d in whole] == list(range(6))
    for d in sweep:
        assert d.end_s - d.start_s == pytest.approx(s.sweep_window_s)
        assert 40.0 <= d.start_s and d.end_s <= 130.0
        middle = np.interp(0.5 * (d.start_s + d.end_s), *corners)
        assert d.speed_mps == pytest.approx(middle, abs=0.02)
    seen, closed = _split_in_blocks(SpeedSegmenter(s), t, U, 200.0, rng, 60)
    assert set(seen) == set(range(5))
    assert closed == whole

    fast = np.interp(t, [0, 40, 60, 200], [8.0, 8.0, 12.0, 12.0]) + 0.012 * rng.standard_normal(t.size)
    assert not any(d.sweep for d in split_dwells(t, fast, 200.0, s))
