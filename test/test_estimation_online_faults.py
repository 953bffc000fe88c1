"""The live estimator (OnlineEstimator) on a limit cycle read by faulty sensors: samples
missing (a dropout), a sensor stuck mid-swing, spike bursts and a step of one sensor's
gain. Reference throughout: the same estimator fed the fault-free record of the same
simulation (bristol_model1 at 1.06 U_f on its large cycle, RigSimulator, 40 s settling
then 28 s fed in 0.5 s blocks as the node feeds it; gust 0.01 m/s, seed 5: the record of
test_estimation_lco's live clipped test). docs/estimation.md "LCO amplitudes from faulty sensors" (live)."""
from __future__ import annotations

import math

import numpy as np
import pytest

from aeroelastic_twin.estimation.lco_prediction import LcoPredictor
from aeroelastic_twin.estimation.online import EstimatorConfig, OnlineEstimator
from aeroelastic_twin.physics.parameters import load_parameters

FED_S = 28.0
#: Where the faults start in the fed record (s after its first sample): after the LCO onset.
FAULT_AT_S = 20.0


@pytest.fixture(scope="module")
def rig():
    from aeroelastic_twin.physics.model import ALPHA
    from aeroelastic_twin.rig.schedule import SpeedSchedule
    from aeroelastic_twin.rig.simulator import RigSimulator

    params = load_parameters("bristol_model1.yaml")
    pred = LcoPredictor(params)
    U = round(1.06 * pred.flutter_speed_mps, 2)
    Z0 = pred.model.zero_state()
    Z0[ALPHA] = 0.1
    sim = RigSimulator(params, schedule=SpeedSchedule.constant(U, 40.0 + FED_S), turbulence_intensity_mps=0.01,
                       seed=5, initial_state=Z0)
    sim.run(40.0)
    return params, sim.run(FED_S)


def live(params, b, pitch=None, plunge=None, est=None) -> list:
    """Estimates of the record ``b`` with the pitch / plunge (stamps, values) replaced
    (by ``est``, a new OnlineEstimator if None)."""
    pitch = pitch or (b.t, b.pitch)
    plunge = plunge or (b.accel_t, b.plunge)
    est, out = est or OnlineEstimator(params, EstimatorConfig()), []
    for t0 in np.arange(b.t[0], b.t[-1], 0.5):
        feeds = ((pitch, est.add_pitch), (plunge, est.add_plunge), ((b.airspeed_t, b.airspeed), est.add_speed))
        for (t, v), add in feeds:
            sel = (t >= t0) & (t < t0 + 0.5)
            add(t[sel], v[sel])
        e = est.update(float(t0 + 0.5))
        if e is not None:
            out.append(e)
    return out


@pytest.fixture(scope="module")
def clean(rig):
    return live(*rig)


def test_a_live_lco_keeps_its_amplitude_across_a_1_s_dropout(rig, clean):
    """Pitch samples missing for 1 s in a steady LCO. Before, every estimate whose last two
    lco_window_s held the hole had no measured amplitude (NaN), and with it the LCO onset
    went off for those 8 s. Now the cycle is fitted to the valid samples across the hole
    (lco_prediction.clipped_amplitude, as ``analyse``): the amplitude stays within 1.96 of
    its std of the clean record's, the onset stays, and the message names the hole (WARN at
    least; ERROR here, for the LCO)."""
    params, b = rig
    a, e = b.t[0] + FAULT_AT_S, b.t[0] + FAULT_AT_S + 1.0
    keep = (b.t < a) | (b.t >= e)
    faulty = live(params, b, pitch=(b.t[keep], b.pitch[keep]))
    ref = {round(x.stamp_s, 3): x for x in clean}
    hit = [x for x in faulty if e + 0.5 <= x.stamp_s <= a + 8.0]  # the hole in the last 8 s, samples after it
    assert len(hit) >= 5
    for x in hit:
        c = ref[round(x.stamp_s, 3)]
        assert c.lco_onset and x.lco_onset
        amp, std = x.lco_measured_pitch_amplitude_rad, x.values["lco_measured_pitch_amplitude_std_rad"]
        assert math.isfinite(amp) and 0 < std < 0.02 * amp
        assert abs(amp - c.lco_measured_pitch_amplitude_rad) <= 1.96 * std
        assert x.level in ("WARN", "ERROR")
        assert f"pitch: 1 hole(s) in the last 8 s of samples, longest 1.00 s at t = {a:.2f}-" in x.message
        assert "valid samples across the whole window" in x.message
    # the plunge, not hit, is read as before
    for x in hit:
        c = ref[round(x.stamp_s, 3)]
        assert x.lco_measured_plunge_amplitude_m == pytest.approx(c.lco_measured_plunge_amplitude_m)


def test_a_live_gain_step_of_one_sensor_is_named_and_a_clean_lco_raises_no_warning(rig, clean):
    """The pitch sensor's gain steps by +10 % in a steady LCO: the live estimator warns with
    the rule of ``analyse`` (lco_prediction.gain_step: the pitch/plunge cycle-amplitude ratio
    steps by 3 % or more; clean records of the fault campaign's tuning seeds at most 1.2 %),
    names the pitch and the step (10 % injected) and its time; the clean record raises no
    such warning. Before, the live estimator had no gain-step check."""
    params, b = rig
    at = b.t[0] + FAULT_AT_S
    g = np.where(b.t >= at, 1.10 * b.pitch, b.pitch)
    faulty = live(params, b, pitch=(b.t, g))
    warned = [x for x in faulty if "pitch/plunge amplitude ratio stepped by" in x.message]
    assert warned and warned[0].stamp_s <= at + 3.0
    last = faulty[-1]
    assert "pitch/plunge amplitude ratio stepped by" in last.message
    assert "the pitch's own cycle amplitude" in last.message
    assert last.values["amplitude_ratio_step"] == pytest.approx(0.10, abs=0.015)
    assert abs(last.values["amplitude_ratio_step_time_s"] - at) < 1.0
    assert any("gain change of one sensor" in w for w in last.warnings)
    assert any("gain_step" in x.events for x in faulty)
    for x in clean:
        assert "amplitude ratio stepped" not in x.message and "gain_step" not in x.events
        assert math.isnan(x.values["amplitude_ratio_step"])
        assert not any("gain change" in w for w in x.warnings)


def held(t: np.ndarray, x: np.ndarray, n: int, hold_s: float, seed: int) -> np.ndarray:
    """``x`` with ``n`` runs of ``hold_s`` where the sensor holds its last reading (stuck
    mid-swing), after FAULT_AT_S (bench_sensor_faults.inject's ``stuck``)."""
    rng = np.random.default_rng(seed)
    y = x.copy()
    lo, m = int(np.searchsorted(t, t[0] + FAULT_AT_S)), int(round(hold_s / np.median(np.diff(t))))
    for i in np.sort(rng.choice(np.arange(lo, t.size - m - 1, 3 * m), n, replace=False)):
        y[i:i + m] = y[i]
    return y


def test_a_live_lco_with_a_stuck_pitch_keeps_its_pitch_amplitude(rig, clean):
    """6 runs of 0.3 s in which the encoder holds its reading mid-swing, in a steady LCO.
    The live core masks them with ``analyse``'s stuck rule (sample_faults.invalid_samples,
    via online._Masker) and bridges them with the fit to the valid samples (online._bridge),
    so the pitch amplitude stays within 2 % of the clean record's (the tolerance of the
    data-quality tests, test_session_quality.py), with the event masked_samples:encoder/pitch.
    Before, the held samples entered the cycles as read."""
    params, b = rig
    faulty = live(params, b, pitch=(b.t, held(b.t, b.pitch, 6, 0.3, 3)))
    ref = {round(x.stamp_s, 3): x for x in clean}
    hit = [x for x in faulty if x.stamp_s >= b.t[0] + FAULT_AT_S + 2.0]
    assert len(hit) >= 5
    assert any("masked_samples:encoder/pitch" in x.events for x in faulty)
    for x in hit:
        c = ref[round(x.stamp_s, 3)]
        assert c.lco_onset and x.lco_onset
        assert x.lco_measured_pitch_amplitude_rad == pytest.approx(c.lco_measured_pitch_amplitude_rad, rel=0.02)


def _not_passed_as_read(est, topic: str, t: np.ndarray, x: np.ndarray) -> tuple[set, float]:
    """Stamps of the raw samples (t, x) the live masker did not pass on as read (filled or
    dropped), up to the last sample it decided (one dwell: its record holds them all)."""
    rec = est._dwell_record[topic]
    rec.consolidate(-np.inf)
    upto = t <= rec.t[-1]
    k = np.minimum(np.searchsorted(rec.t, t[upto]), rec.t.size - 1)
    as_read = (rec.t[k] == t[upto]) & (rec.v[k] == x[upto])
    return set(t[upto][~as_read].tolist()), float(rec.t[-1])


def test_a_live_lco_with_spike_bursts_on_the_pitch_masks_what_analyse_masks(rig, clean):
    """40 bursts of 1-5 samples, 1.5-3 cycle amplitudes off (bench_sensor_faults' spikes,
    smaller: within what the node's range filter passes), on the pitch of a steady LCO from
    the record's start. The live spike rule, its limit on the scale of the record so far
    (sample_faults.RecordScale), masks exactly the samples ``analyse``'s rules mask on the
    whole record (session.quality.check_channel), and the pitch amplitude of every estimate
    is within 0.5 % of the clean record's (the clean record masks nothing). Before, spikes
    were not masked live (LIVE_MASK_RULES was stuck only) and entered the cycles as read."""
    from aeroelastic_twin.interface import PITCH
    from aeroelastic_twin.session.quality import check_channel

    params, b = rig
    rng = np.random.default_rng(7)
    amplitude = 0.5 * float(np.ptp(b.pitch))
    x = b.pitch.copy()
    for i in rng.choice(np.arange(20, b.t.size - 20), 40, replace=False):
        x[i:i + int(rng.integers(1, 6))] += rng.choice([-1, 1]) * rng.uniform(1.5, 3.0) * amplitude
    est = OnlineEstimator(params, EstimatorConfig())
    faulty = live(params, b, pitch=(b.t, x), est=est)
    removed, upto = _not_passed_as_read(est, PITCH, b.t, x)
    offline = check_channel(b.t, x, angle=True)[1]
    assert offline.counts["spike"] > 40 and offline.counts.get("stuck", 0) == 0
    assert removed == set(b.t[(b.t <= upto) & ~offline.valid].tolist())
    assert est._maskers[PITCH].masked["spike"] == len(removed)
    assert any("masked_samples:encoder/pitch" in e.events for e in faulty)
    ref = {round(e.stamp_s, 3): e for e in clean}
    hit = [e for e in faulty if ref[round(e.stamp_s, 3)].lco_onset]
    assert len(hit) >= 5
    for e in hit:
        c = ref[round(e.stamp_s, 3)]
        assert e.lco_onset
        assert e.lco_measured_pitch_amplitude_rad == pytest.approx(c.lco_measured_pitch_amplitude_rad, rel=0.005)


def test_clean_records_have_nothing_masked_live(rig, monkeypatch):
    """Nothing masked live on clean records: this limit cycle (both channels) and the clean
    coloured plunge noise of bench_independent seed 100's draw (test_estimation_live_offline's
    session), where the spike rule on the 2 s windows alone masked 12 of 60539 samples that
    ``analyse`` keeps (checked here by taking the record's scale away)."""
    import importlib.util
    from pathlib import Path

    from aeroelastic_twin.estimation import online, sample_faults
    from aeroelastic_twin.interface import PITCH, PLUNGE

    params, b = rig
    est = OnlineEstimator(params, EstimatorConfig())
    live(params, b, est=est)
    for topic in (PITCH, PLUNGE):
        assert est._maskers[topic].masked == {"stuck": 0, "spike": 0}

    spec = importlib.util.spec_from_file_location(
        "bench_independent", Path(__file__).resolve().parents[1] / "bench" / "bench_independent.py")
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)
    draw = bench.draw_spec(100)
    draw.update(fractions=[0.42, 0.49, 0.6, 0.64, 0.7], dwells_s=[20.0] * 5, glitches=0)
    s = bench.simulate(draw)["session"]

    def masked(sig, key) -> int:
        m = online._Masker()
        for t0 in np.arange(0.0, s.end_s, 0.5):  # 0.5 s blocks, as the player sends them
            i0, i1 = np.searchsorted(sig.t, [t0, t0 + 0.5])
            m.push(sig.t[i0:i1], sig[key][i0:i1])
            m.release()
        m.release(final=True)
        return sum(m.masked.values())

    assert masked(s.pitch, "alpha") == 0 and masked(s.plunge, "h") == 0
    monkeypatch.setattr(sample_faults.RecordScale, "scale", property(lambda self: None))
    assert masked(s.plunge, "h") > 0  # the windows alone
