"""Invalid samples, offsets and short records (session.quality, lab_import, analysis).

Each fault is injected into a shipped Bristol model-1 recording (CBC_stable_v16_5.mat,
data/bristol-flutter-rig/README.md: heave volts row 0, pitch rad row 3, 5 kHz) and into a
simulated session (abdelkefi2013 at 11.5 m/s, in its limit cycle, with Dryden turbulence and
the rig's sensor noise). The reference is the same analysis of the clean record: after
masking, LCO amplitude and frequency must stay within 2 % of it, the warning must name the
rule that fired, and with the rules off the fault must move the amplitude by more than
2 % (so that each case tests something). The rule thresholds were chosen on
CBC_stable_v15_6 with injection seed 1 and simulation seed 1; the cases here use another
file and other seeds. Rails (a clipped sensor) are kept as read, and the amplitude is
fitted to the samples off the rail: on the Bristol record and on simulated settled limit
cycles of both rigs (bench_sensor_faults.py), where it must come back within its band of
the clean record's. A gain step and dropouts must be named. A clean record must give no warning:
all nine shipped files and clean simulated sessions (turbulence and noise, below and above
flutter).
"""
from __future__ import annotations

import math
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import scipy.io

from aeroelastic_twin.errors import DataError
from aeroelastic_twin.session.analysis import analyse_session
from aeroelastic_twin.session.data import SessionData
from aeroelastic_twin.session.lab_import import import_recording, load_mapping
from aeroelastic_twin.session.quality import QualityRules, StreamingChecker, check_channel, mask_session

sys.path.insert(0, str(Path(__file__).parent))
from estimation_data import dwell, seed_rig  # noqa: E402

FILE = "CBC_stable_v16_5"
FS = 5000.0  # Hz, the Bristol sample rate (README)
SEED = 11


# ---------------------------------------------------------------- injectors


def bursts(x: np.ndarray, fraction: float, value: float, rng: np.random.Generator,
           rate_hz: float = 5000.0) -> np.ndarray:
    """Runs of 4-40 ms held at ``value`` until ``fraction`` of the record is covered."""
    x = x.copy()
    lo, hi = max(int(0.004 * rate_hz), 3), int(0.04 * rate_hz)
    while np.count_nonzero(x == value) < fraction * x.size:
        n = int(rng.integers(lo, hi))
        i = int(rng.integers(0, x.size - n))
        x[i:i + n] = value
    return x


def held_at(x: np.ndarray, count: int, value: float, rng: np.random.Generator) -> np.ndarray:
    """``count`` runs of 10-40 samples held at ``value``."""
    x = x.copy()
    for _ in range(count):
        n = int(rng.integers(10, 41))
        i = int(rng.integers(1, x.size - n - 1))
        x[i:i + n] = value
    return x


def spikes(x: np.ndarray, count: int, rng: np.random.Generator) -> np.ndarray:
    """Single samples pushed 1-10 peak-to-peak spreads up or down."""
    x = x.copy()
    i = rng.choice(x.size, count, replace=False)
    x[i] += rng.choice([-1.0, 1.0], count) * rng.uniform(1.0, 10.0, count) * np.ptp(x)
    return x


def nan_stretches(x: np.ndarray, rate_hz: float, rng: np.random.Generator) -> np.ndarray:
    """Three 0.3 s stretches and 20 single samples of NaN."""
    x = x.copy()
    n = int(0.3 * rate_hz)
    for _ in range(3):
        i = int(rng.integers(0, x.size - n))
        x[i:i + n] = np.nan
    x[rng.choice(x.size, 20, replace=False)] = np.nan
    return x


def rail(x: np.ndarray, level: float = 0.9) -> np.ndarray:
    """Saturation at ``level`` of the excursion above the median."""
    m = np.median(x)
    return np.minimum(x, m + level * (np.max(x) - m))


# ---------------------------------------------------------------- Bristol


@pytest.fixture(scope="module")
def mat(bristol_dir: Path) -> dict:
    raw = scipy.io.loadmat(str(bristol_dir / "model1" / f"{FILE}.mat"))
    return {k: v for k, v in raw.items() if not k.startswith("__")}


def analyse_data(tmp: Path, mat: dict, data: np.ndarray, rules: QualityRules, mapping=None):
    """Write ``data`` in place of the file's, import it and analyse it: (lco by signal, warnings)."""
    path = tmp / "faulty.mat"
    scipy.io.savemat(str(path), {**mat, "data": data})
    m = replace(mapping or load_mapping("bristol_cbc"), quality=rules)
    rec = import_recording(path, m)
    result = analyse_session(rec.session, quality_rules=rules)
    (seg,) = result.segments
    return seg.lco, rec.warnings() + [n for n in result.notes if n.startswith("data quality")]


@pytest.fixture(scope="module")
def clean(mat: dict, tmp_path_factory: pytest.TempPathFactory) -> dict:
    lco, warnings = analyse_data(tmp_path_factory.mktemp("clean"), mat, mat["data"], QualityRules())
    assert warnings == []
    return lco


def _rel(a: dict, b: dict, sig: str, key: str) -> float:
    return abs(a[sig][key] / b[sig][key] - 1.0)


BRISTOL_FAULTS = {
    # name: (injector on the data array, signal hit, word expected in the warning)
    "pitch full-scale 1 %": (lambda d, r: _row(d, 3, bursts(d[3], 0.01, 2 * np.pi, r)), "alpha", "stuck"),
    "pitch full-scale 15 %": (lambda d, r: _row(d, 3, bursts(d[3], 0.15, 2 * np.pi, r)), "alpha", "stuck"),
    "heave at 0 V 5 %": (lambda d, r: _row(d, 0, bursts(d[0], 0.05, 0.0, r)), "h", "stuck"),
    "heave at 0 V 15 %": (lambda d, r: _row(d, 0, bursts(d[0], 0.15, 0.0, r)), "h", "stuck"),
    "pitch wrap at 2 pi": (lambda d, r: _row(d, 3, np.mod(d[3] - np.median(d[3]), 2 * np.pi)), "alpha",
                           "wrapped at 2*pi"),
    "heave spikes": (lambda d, r: _row(d, 0, spikes(d[0], 1000, r)), "h", "spike"),
    "pitch spikes": (lambda d, r: _row(d, 3, spikes(d[3], 1000, r)), "alpha", "spike"),
    "heave rail": (lambda d, r: _row(d, 0, rail(d[0])), "h", "rail"),
    "pitch rail": (lambda d, r: _row(d, 3, rail(d[3])), "alpha", "rail"),
}


def _row(d: np.ndarray, i: int, x: np.ndarray) -> np.ndarray:
    d = d.copy()
    d[i] = x
    return d


@pytest.mark.parametrize("fault", list(BRISTOL_FAULTS))
def test_bristol_fault_masked(fault: str, mat: dict, clean: dict, tmp_path: Path) -> None:
    inject, sig, word = BRISTOL_FAULTS[fault]
    data = inject(mat["data"], np.random.default_rng(SEED))
    lco, warnings = analyse_data(tmp_path, mat, data, QualityRules())
    assert _rel(lco, clean, sig, "amplitude") < 0.02, (fault, lco[sig]["amplitude"], clean[sig]["amplitude"])
    assert _rel(lco, clean, sig, "frequency_hz") < 0.02, fault
    topic = "encoder/pitch" if sig == "alpha" else "plunge"
    assert any(topic in w and word in w for w in warnings), warnings
    before, _ = analyse_data(tmp_path, mat, data, QualityRules.none())
    # the fault matters unmasked: the amplitude read from the samples as they are (where
    # the LCO analysis sees a rail, a full-scale burst's too, it fits the samples off it,
    # which needs no rule: 'amplitude_read' is the reading)
    read = "amplitude_read" if "amplitude_read" in before[sig] else "amplitude"
    assert abs(before[sig][read] / clean[sig]["amplitude"] - 1) > 0.02, fault


def test_bristol_nan_stretches(mat: dict, clean: dict, tmp_path: Path) -> None:
    # Before: the importer refused the file. Now: masked, and the analysis keeps the
    # longest stretch without a gap (a 0.3 s gap is not bridged).
    d = mat["data"].copy()
    rng = np.random.default_rng(SEED)
    d[0], d[3] = nan_stretches(d[0], FS, rng), nan_stretches(d[3], FS, rng)
    lco, warnings = analyse_data(tmp_path, mat, d, QualityRules())
    for sig in ("alpha", "h"):
        assert _rel(lco, clean, sig, "amplitude") < 0.02
        assert _rel(lco, clean, sig, "frequency_hz") < 0.02
    assert any("encoder/pitch" in w and "nan" in w for w in warnings)
    assert any(w.startswith("plunge") and "nan" in w for w in warnings)


def test_bristol_declared_offsets(mat: dict, clean: dict, tmp_path: Path) -> None:
    # Heave is read in volts about ~3.37 V and the encoder zero is ~0.70 rad off rest:
    # 'offset: mean' removes them; amplitudes and frequencies do not move.
    m = load_mapping("bristol_cbc")
    chans = {"plunge": replace(m.channels["plunge"], offset_mean=True),
             "pitch": replace(m.channels["pitch"], offset=-0.7)}
    lco, warnings = analyse_data(tmp_path, mat, mat["data"], QualityRules(), replace(m, channels=chans))
    heave_mean = 0.18 * float(np.mean(mat["data"][0]))
    (line,) = [w for w in warnings if w.startswith("plunge: offset")]
    assert float(line.split()[2]) == pytest.approx(heave_mean, rel=1e-5) and line.endswith("m removed (mean)")
    assert any("encoder/pitch: offset 0.7 rad removed (declared)" in w for w in warnings)
    assert abs(lco["h"]["mean"]) < 1e-3 * heave_mean
    assert lco["alpha"]["mean"] == pytest.approx(clean["alpha"]["mean"] - 0.7, abs=1e-9)
    for sig in ("alpha", "h"):
        assert _rel(lco, clean, sig, "amplitude") < 1e-6
        assert _rel(lco, clean, sig, "frequency_hz") < 1e-6


def test_bristol_short_records(mat: dict, tmp_path: Path) -> None:
    # 2 s of the 2.4 Hz LCO (~4.9 cycles) is analysed with a warning; the reference is the
    # clean analysis of the 10 s the cut comes from (the LCO amplitude drifts along the file).
    ref, _ = analyse_data(tmp_path, mat, mat["data"][:, 40000:90000], QualityRules())
    lco, warnings = analyse_data(tmp_path, mat, mat["data"][:, 50000:60000], QualityRules())
    for sig in ("alpha", "h"):
        assert _rel(lco, ref, sig, "amplitude") < 0.02
        assert _rel(lco, ref, sig, "frequency_hz") < 0.02
        assert lco[sig]["mean"] == pytest.approx(ref[sig]["mean"], rel=0.01)
    assert any("short record: 2.00 s" in w and "cycles" in w for w in warnings), warnings
    with pytest.raises(DataError, match=r"record too short to analyse: 1.00 s.*at least 3 cycles"):
        analyse_data(tmp_path, mat, mat["data"][:, 50000:55000], QualityRules())


def test_no_false_alarm_on_shipped_data(bristol_dir: Path) -> None:
    files = sorted((bristol_dir / "model1").glob("*.mat"))
    assert len(files) == 9
    for f in files:
        mapping = load_mapping("bristol_decay" if f.stem == "Measured_data" else "bristol_cbc")
        rec = import_recording(f, mapping)
        assert rec.warnings() == [], f.name


# ---------------------------------------------------------------- simulated sessions


@pytest.fixture(scope="module")
def sim() -> dict:
    _, model, _ = seed_rig()
    return dwell(model, 11.5, 30.0, h0=0.0, alpha0=0.03, gust_mps=0.1, rate_hz=500.0, seed=3)


def sim_lco(t: np.ndarray, alpha: np.ndarray, h: np.ndarray, rules: QualityRules,
            angles: tuple[str, ...] = ()) -> tuple[dict, list[str]]:
    session = SessionData.from_arrays(pitch=(t, alpha, np.gradient(alpha, t)), plunge=(t, h, np.gradient(h, t)),
                                      airspeed=(t[::25], np.full(t[::25].size, 11.5)))
    masked, reports = mask_session(session, rules, angles=angles)
    result = analyse_session(masked, quality_rules=QualityRules.none())
    (seg,) = result.segments
    return seg.lco, [r.warning() for r in reports.values() if r.warning()]


SIM_FAULTS = {
    "pitch full-scale 10 %": (lambda a, h, r: (bursts(a, 0.10, 2 * np.pi, r, 500.0), h), "alpha", "stuck"),
    "plunge at 0.5 m 5 %": (lambda a, h, r: (a, bursts(h, 0.05, 0.5, r, 500.0)), "h", "stuck"),
    "pitch wrap at 2 pi": (lambda a, h, r: (np.mod(a, 2 * np.pi), h), "alpha", "wrapped at 2*pi"),
    "pitch spikes": (lambda a, h, r: (spikes(a, 100, r), h), "alpha", "spike"),
}


@pytest.mark.parametrize("fault", list(SIM_FAULTS))
def test_simulated_fault_masked(fault: str, sim: dict) -> None:
    inject, sig, word = SIM_FAULTS[fault]
    t = sim["t"]
    ref, clean_warnings = sim_lco(t, sim["alpha"], sim["h"], QualityRules(), ("pitch",))
    assert clean_warnings == []
    alpha, h = inject(sim["alpha"], sim["h"], np.random.default_rng(SEED))
    lco, warnings = sim_lco(t, alpha, h, QualityRules(), ("pitch",))
    assert _rel(lco, ref, sig, "amplitude") < 0.02, (fault, lco[sig]["amplitude"], ref[sig]["amplitude"])
    assert _rel(lco, ref, sig, "frequency_hz") < 0.02, fault
    assert any(word in w for w in warnings), warnings
    before, _ = sim_lco(t, alpha, h, QualityRules.none())
    assert not _rel(before, ref, sig, "amplitude") < 0.02, fault


@pytest.mark.parametrize("speed, seed", [(10.0, 4), (11.5, 5), (9.0, 6)])
def test_no_false_alarm_on_clean_simulations(speed: float, seed: int) -> None:
    _, model, _ = seed_rig()
    d = dwell(model, speed, 30.0, h0=0.003, alpha0=0.0, gust_mps=0.2, rate_hz=1000.0, seed=seed)
    for key, angle in (("alpha", True), ("h", False)):
        _, rep = check_channel(d["t"], d[key], angle=angle)
        assert rep.warning() is None, (speed, key, rep.counts)


# A stiff small rig unlike the shipped ones (bench_campaign --random-rig seed 2008's drawn
# rig, rounded, linear): uncoupled 14.8 / 15.1 Hz, U_f 24.39 m/s (physics.flutter).
STIFF_RIG = dict(b=0.0336, a=-0.404, rho=1.204, m_w=1.086, m_T=4.723, I_a=6.088e-4, c_a=0.0332,
                 c_h=0.0496, k_a0=5.454, k_h=41039.0, x_a=0.344, span=0.6)


@pytest.fixture(scope="module")
def stiff_pluck() -> dict:
    """A 6 mm plunge pluck of STIFF_RIG at 0.8 U_f, 12 s, as the rig simulator records it
    (1 kHz encoder, 500 Hz plunge and accelerometer, default noise, no gusts)."""
    from aeroelastic_twin.physics.flutter import flutter_speed
    from aeroelastic_twin.physics.model import AeroelasticModel
    from aeroelastic_twin.physics.parameters import RigParameters
    from aeroelastic_twin.rig.schedule import SpeedSchedule
    from aeroelastic_twin.rig.sensors import SensorConfig
    from aeroelastic_twin.rig.simulator import RigSimulator

    params = RigParameters(**STIFF_RIG)
    U_f = flutter_speed(AeroelasticModel(params)).flutter_speed_mps
    assert U_f == pytest.approx(24.39, abs=0.05)
    schedule = SpeedSchedule.steps([round(0.8 * U_f, 2)], 12.0, 0.0)
    b = RigSimulator(params, SensorConfig(), schedule, plucks=[(0.0, 0.006)], seed=2008).run(12.0)
    return {"pitch": (b.t, b.pitch), "accel": (b.accel_t, b.accel)}


def test_no_false_spikes_on_a_stiff_rigs_pluck(stiff_pluck: dict) -> None:
    """The curvature of a 15 Hz pluck at 1 kHz / 500 Hz is no spike. Before the spike limit
    allowed for it (the local range; the burst's standoff from the cubic through its
    neighbours) the peaks of the pluck's first 0.6 s were masked: 62 accelerometer samples
    here; on that campaign seed (noisier, gusts) pitch and accelerometer on every pluck."""
    for key, angle in (("pitch", True), ("accel", False)):
        t, x = stiff_pluck[key]
        _, rep = check_channel(t, x, angle=angle)
        assert rep.counts.get("spike", 0) == 0, (key, rep.counts, rep.spans_s[:3])


@pytest.mark.parametrize("f_hz", [15.0, 20.0, 25.0])
def test_no_false_spikes_on_a_fast_clean_cycle(f_hz: float) -> None:
    """A clean steady cycle at 15-25 Hz sampled at 500 Hz (the plunge and accelerometer
    rate): the 11-sample burst median cut every peak by more than 5 % of the spread, and 702,
    1600, 2500 of the 5000 samples were masked (14-50 %: a 15 Hz limit cycle's plunge
    amplitude called a reconstruction)."""
    t = np.arange(5000) / 500.0
    x = 0.01 * np.sin(2 * np.pi * f_hz * t) + 2e-5 * np.random.default_rng(SEED).standard_normal(t.size)
    _, rep = check_channel(t, x)
    assert rep.counts["spike"] == 0, rep.counts
    # 15 % of the amplitude out of two peaks: still masked (a 5-sample median does not see
    # a spike smaller than one sample's step on a steep flank, nor one pointing into a
    # fast peak: as before)
    i, j = 1000 + int(np.argmax(x[1000:1100])), 2500 + int(np.argmax(x[2500:2600]))
    x[[i, j]] += 0.0015
    _, rep = check_channel(t, x)
    assert rep.counts["spike"] == 2 and not rep.valid[i] and not rep.valid[j], rep.counts


def test_spikes_in_a_stiff_rigs_pluck_still_masked(stiff_pluck: dict) -> None:
    """A single sample and a 3-sample burst off by 20 % of the pluck's pitch amplitude, at
    its peaks in the first 0.5 s, are still masked (and nothing else)."""
    t, x = stiff_pluck["pitch"]
    x = x.copy()
    first = np.flatnonzero(t < 0.5)
    peaks = first[np.argsort(-np.abs(x[first]))]
    i, j = int(peaks[0]), int(next(p for p in peaks if abs(p - peaks[0]) > 20))
    amp = float(np.max(np.abs(x[first])))
    x[i] += 0.2 * amp * np.sign(x[i])
    x[j:j + 3] += 0.2 * amp * np.sign(x[j])
    mask, rep = check_channel(t, x, angle=True)
    assert rep.counts["spike"] == 4, rep.counts


# ---------------------------------------------------------------- rules and the live checker


def test_each_rule_can_be_turned_off() -> None:
    t = np.arange(5000) / 1000.0
    x = 0.01 * np.sin(2 * np.pi * 3 * t)
    x[100:110] = 2 * np.pi
    x[2000] = 0.5
    x[3000:3010] = np.nan
    _, on = check_channel(t, x, topic="encoder/pitch")
    assert on.counts == {"nan": 10, "stuck": 10, "rail": 0, "spike": 1}
    assert on.spans_s[0] == pytest.approx((0.100, 0.109))
    _, no_stuck = check_channel(t, x, QualityRules.without(["stuck"]))
    assert no_stuck.counts == {"nan": 10, "rail": 0, "spike": 1}  # the burst is kept
    _, off = check_channel(t, x, QualityRules.without(["stuck", "rail", "spike"]), topic="encoder/pitch")
    assert off.counts == {"nan": 10} and off.warning() == (
        "encoder/pitch: 10 of 5000 samples (0.20 %) invalid (nan 10) at t = 3.000-3.009 s")
    with pytest.raises(ValueError, match="quality rule 'spikes' unknown; rules are nan, wrap"):
        QualityRules.without(["spikes"])


def test_streaming_checker_counts() -> None:
    chk = StreamingChecker(min_width=0.05)
    x = 0.01 * np.sin(2 * np.pi * 3 * np.arange(3000) / 1000.0)
    x[[1000, 1500]] = math.nan
    x[2000:2005] = 2 * np.pi
    ok = [chk.accept(float(v)) for v in x]
    assert chk.counts == {"nan": 2, "range": 5}
    assert sum(ok) == 3000 - 7
    assert chk.status()["rejected"] == "7"


def test_streaming_checker_keeps_a_pluck_from_rest() -> None:
    # 1 s at rest (2e-5 m noise, the rig's plunge sensor) then a 3 mm pluck: real motion,
    # not a glitch, as long as min_width exceeds it
    rng = np.random.default_rng(SEED)
    t = np.arange(3000) / 500.0
    h = 2e-5 * rng.standard_normal(t.size) + np.where(t > 1.0, 0.003 * np.exp(-(t - 1.0)) *
                                                      np.cos(2 * np.pi * 2.0 * (t - 1.0)), 0.0)
    chk = StreamingChecker(min_width=0.1)
    assert all(chk.accept(float(v)) for v in h) and chk.rejected == 0
    assert not chk.accept(0.5) and chk.counts["range"] == 1  # a plunge sensor at full scale


def test_streaming_checker_unwraps_an_angle_and_refuses_a_stuck_full_scale() -> None:
    """An encoder reporting [0, 2*pi): every negative swing of a 0.03 rad LCO wraps to about
    6.25 rad. The live checker of an angle brings those samples back (the offline ``wrap``
    rule), so none is lost, held wrapped peaks included. A burst at full scale (2*pi: no
    wrapped reading reaches it) is refused; one count below it reads as -1 count."""
    t = np.arange(4000) / 1000.0
    q = 2 * np.pi / 65536  # a 16-bit absolute encoder
    true = np.round(0.03 * np.sin(2 * np.pi * 2.5 * t) / q) * q
    raw = np.mod(true, 2 * np.pi)
    raw[3000:3010] = 2 * np.pi
    raw[3500:3510] = 2 * np.pi - q
    chk = StreamingChecker(min_width=0.5, angle=True)
    kept = np.array([chk.take(float(v)) for v in raw])
    ok = np.isfinite(kept)
    wrapped = raw > 1.0
    wrapped[3000:3010] = False  # refused
    assert chk.wrapped == int(wrapped.sum()) > 1900
    expected = true.copy()
    expected[3500:3510] = -q
    assert np.allclose(kept[ok], expected[ok], atol=1e-12)
    assert chk.counts["range"] == 10 and ok.sum() == 4000 - 10
    assert chk.status()["unwrapped"] == str(chk.wrapped)
    plain = StreamingChecker(min_width=0.5)  # not an angle: wrapped samples are out of range
    assert sum(np.isfinite(plain.take(float(v))) for v in raw) < 2600


def test_a_bag_pitch_is_an_angle_without_an_import_sidecar(sim: dict) -> None:
    """The pitch encoder's position is an angle by the sensor interface: a session that did
    not come through import-mat (a live bag, a simulated one) gets the wrap rule too (it
    read an LCO amplitude of 3.56 rad where the motion was 0.029 rad)."""
    from aeroelastic_twin.session.quality import session_quality

    t = sim["t"]
    session = SessionData.from_arrays(pitch=(t, np.mod(sim["alpha"], 2 * np.pi), np.gradient(sim["alpha"], t)),
                                      plunge=(t, sim["h"], np.gradient(sim["h"], t)))
    masked, quality, warnings = session_quality(session)
    assert np.allclose(masked.pitch["alpha"], sim["alpha"], atol=1e-9)
    assert any("wrapped at 2*pi" in w for w in warnings), warnings


def test_pitch_reset_to_rest_mid_swing_is_masked(sim: dict) -> None:
    """An encoder that reads 0 (its rest) for 20-80 ms, 40 times in 30 s: the value lies
    inside the signal's range, so the range test cannot see it; the jump out of the run
    (tens of counts where the signal moves a few a sample) does. Without the rule the
    pitch RMS is 5 % low; with it within 2 % of the clean record's."""
    t = sim["t"]
    ref, _ = sim_lco(t, sim["alpha"], sim["h"], QualityRules(), ("pitch",))
    alpha = held_at(sim["alpha"], 40, 0.0, np.random.default_rng(SEED))
    lco, warnings = sim_lco(t, alpha, sim["h"], QualityRules(), ("pitch",))
    before, _ = sim_lco(t, alpha, sim["h"], QualityRules.none())
    assert _rel(lco, ref, "alpha", "rms") < 0.02 and _rel(lco, ref, "alpha", "amplitude") < 0.02
    assert _rel(before, ref, "alpha", "rms") > 0.03
    assert any("stuck" in w for w in warnings), warnings


def test_spikes_beside_quantised_holds_mask_only_the_spikes() -> None:
    """A 16384-count encoder on a 2 mrad, 2.5 Hz motion holds each count for several
    samples at 1 kHz; 200 spikes of 0.3 rad. Before: a spike beside a hold was taken for a
    jump into a stuck run and 15 % of such a record was masked as stuck (a simulated
    session, docs/bags.md); now exactly the spikes are masked."""
    rng = np.random.default_rng(SEED)
    t = np.arange(0.0, 60.0, 1e-3)
    q = 2 * np.pi / 16384
    x = q * np.round((0.002 * np.sin(2 * np.pi * 2.5 * t) + 2e-4 * rng.standard_normal(t.size)) / q)
    k = rng.choice(t.size, 200, replace=False)
    x[k] += rng.choice([-1.0, 1.0], 200) * 0.3
    _, rep = check_channel(t, x, angle=True)
    assert rep.counts.get("stuck", 0) == 0, rep.counts
    assert rep.counts["spike"] == 200 and set(np.flatnonzero(~rep.valid)) == set(k)


def settled_lco(rig: str, fraction: float, seed: int, duration_s: float = 30.0):
    """A RigSimulator block of ``duration_s`` at ``fraction`` of U_f in the rig's limit
    cycle (abdelkefi2013: from the normal form's cycle; bristol_model1: from 0.1 rad onto
    its large cycle), after 40 s of settling (bench_sensor_faults.simulate); gust 0.01 m/s."""
    from aeroelastic_twin.estimation.lco_prediction import LcoPredictor
    from aeroelastic_twin.physics.model import ALPHA
    from aeroelastic_twin.physics.parameters import load_parameters
    from aeroelastic_twin.rig.schedule import SpeedSchedule
    from aeroelastic_twin.rig.simulator import RigSimulator

    params = load_parameters(rig)
    pred = LcoPredictor(params)
    U = round(fraction * pred.flutter_speed_mps, 2)
    wave = pred.normal_form.waveform(U)
    Z0 = wave[0] if wave is not None else pred.model.zero_state()
    if wave is None:
        Z0[ALPHA] = 0.1
    sim = RigSimulator(params, schedule=SpeedSchedule.constant(U, 40.0 + duration_s),
                       turbulence_intensity_mps=0.01, seed=seed, initial_state=Z0)
    sim.run(40.0)
    return sim.run(duration_s)


def block_session(b, pitch=None, plunge=None, plunge_t=None) -> SessionData:
    pitch = b.pitch if pitch is None else pitch
    plunge = b.plunge if plunge is None else plunge
    keep = slice(None) if plunge_t is None else plunge_t
    return SessionData.from_arrays(pitch=(b.t, pitch, b.pitch_rate),
                                   plunge=(b.accel_t[keep], plunge[keep], b.plunge_rate[keep]),
                                   airspeed=(b.airspeed_t, b.airspeed))


def test_spike_bursts_are_masked_whole() -> None:
    """Bursts of 3-5 adjacent glitched samples hold a 5-sample running median, so before
    only their edges (or nothing) were masked: bench_sensor_faults.py report seed 129, 46
    bursts on the pitch, flagged but the LCO amplitude 15 % high. The second pass (an
    11-sample median, bursts between neighbours that agree) masks them whole; a clean
    2.5 Hz cycle, with a dropout's jump in it, has nothing masked."""
    rng = np.random.default_rng(SEED)
    t = np.arange(0.0, 30.0, 1e-3)
    x = 0.03 * np.sin(2 * np.pi * 2.5 * t) + 1e-4 * rng.standard_normal(t.size)
    bad = np.zeros(t.size, bool)
    y = x.copy()
    for i in rng.choice(np.arange(100, t.size - 100, 500), 40, replace=False):
        n = int(rng.integers(3, 6))
        y[i:i + n] += rng.choice([-1.0, 1.0]) * 0.3
        bad[i:i + n] = True
    _, rep = check_channel(t, y)
    assert set(np.flatnonzero(~rep.valid)) == set(np.flatnonzero(bad)), rep.counts
    keep = (t < 10.0) | (t > 10.3)  # samples missing: the cycle jumps across the gap
    _, rep = check_channel(t[keep], x[keep])
    assert rep.valid.all() and len(rep.gaps_s) == 1, rep.counts


def test_a_clipped_limit_cycle_amplitude_is_fitted_to_the_samples_off_the_rail() -> None:
    """bristol_model1 at 1.06 U_f in its large cycle (0.097 rad, a 12 % second harmonic), the
    pitch clipped at 0.7 of its amplitude about the mean (half of each cycle at the rail):
    before, the rail was masked and spline-filled and the amplitude came out 4.4 % low,
    called a reconstruction; clipped at 0.45 the gaps (over 0.1 s) were dropped, the window
    shrank to 0.07 s and the LCO was lost. Now it is the harmonic fit to the samples off the
    rail (estimation.lco_prediction.clipped_amplitude): -0.3 %, within its 1.96 std (1 %) of
    the clean record's, with a note saying so; clipped at 0.45 (a third of the samples left)
    it is null with the reason, and the LCO is still found.
    Reference: the same analysis of the unclipped record (bench_sensor_faults.py: the fit's
    thresholds were chosen on its tuning seeds 0-11, this is seed 5)."""
    b = settled_lco("bristol_model1.yaml", 1.06, seed=5)
    clean = analyse_session(block_session(b), show_progress=False)
    (ref,) = clean.segments
    A, m = ref.lco["alpha"]["amplitude"], ref.lco["alpha"]["mean"]
    assert not [n for n in clean.notes if "clipped" in n or "rail" in n]

    def clipped(level: float):
        res = analyse_session(block_session(b, pitch=np.clip(b.pitch, m - level * A, m + level * A)),
                              show_progress=False)
        (seg,) = res.segments
        return seg, [n for n in res.notes if "pitch clipped (at a rail)" in n]

    seg, notes = clipped(0.7)
    a = seg.lco["alpha"]
    assert seg.is_lco
    assert abs(a["amplitude"] - A) <= 1.96 * a["amplitude_std"], (a["amplitude"], a["amplitude_std"], A)
    assert a["amplitude_std"] < 0.02 * A and a["amplitude_read"] < 0.75 * A
    assert len(notes) == 1 and "reconstructed by a harmonic fit" in notes[0] and "% of the samples" in notes[0], notes
    seg, notes = clipped(0.45)
    assert seg.is_lco and math.isnan(seg.lco["alpha"]["amplitude"])
    assert len(notes) == 1 and "amplitude null: only" in notes[0], notes


def test_a_gain_step_of_one_sensor_is_named() -> None:
    """The fault campaign's unflagged class (bench_sensor_faults.py tuning seeds 12, 13, 30,
    31): a sensor whose gain changes mid-dwell moved the LCO amplitude by its step (8-14 %)
    without a word, since ``characterize`` reads the cycles after the step as the settled
    cycle. The pitch/plunge ratio of the cycle amplitudes steps where a real cycle's does
    not (one mode shape): abdelkefi2013 at 1.05 U_f, pitch gain +8 % at 15 s of 30 s, is
    named (the pitch, about +8 %); the clean record and a plunge offset step are not."""
    b = settled_lco("abdelkefi2013.yaml", 1.05, seed=7)

    def step_notes(session):
        return [n for n in analyse_session(session, show_progress=False).notes if "cycle amplitude steps" in n]

    gain = np.where(b.t >= b.t[0] + 15.0, 1.08, 1.0)
    (note,) = step_notes(block_session(b, pitch=b.pitch * gain))
    assert "pitch: its cycle amplitude steps by +" in note and "pitch sensor's gain" in note, note
    assert 6.0 < float(note.split("steps by ")[1].split(" %")[0]) < 10.0, note
    assert step_notes(block_session(b)) == []
    offset = np.where(b.accel_t >= b.accel_t[0] + 15.0, 0.002, 0.0)
    assert step_notes(block_session(b, plunge=b.plunge + offset)) == []


def test_dropouts_are_reported() -> None:
    """Samples that never arrived leave no NaN to mask, only missing stamps; the analysis
    keeps the longest stretch without a gap over 0.1 s, so before, 0.01-0.76 s dropouts
    moved the LCO amplitude by up to 2.7 % in silence (bench_sensor_faults.py tuning seeds
    8, 26). Now the channel's warning names the gaps; jitter of 0.5 ms on the 1 kHz stamps
    (values unmoved) is none."""
    b = settled_lco("abdelkefi2013.yaml", 1.05, seed=7, duration_s=20.0)
    keep = np.ones(b.accel_t.size, bool)
    for start in (2.0, 7.5, 13.0):
        keep[(b.accel_t >= b.accel_t[0] + start) & (b.accel_t < b.accel_t[0] + start + 0.3)] = False
    res = analyse_session(block_session(b, plunge_t=keep), show_progress=False)
    (w,) = [n for n in res.notes if "gaps in the stamps" in n]
    assert w.startswith("data quality: plunge: 3 gaps in the stamps") and "the longest 0.30" in w, w
    jittered = replace(block_session(b), pitch=replace(block_session(b).pitch, t=b.t + np.random.default_rng(SEED)
                                                        .normal(0.0, 5e-4, b.t.size)))
    assert not [n for n in analyse_session(jittered, show_progress=False).notes if "gaps" in n]


def test_streaming_checker_tells_a_clipped_limit_cycle() -> None:
    """Live, a pitch clipped at 0.7 of a 0.03 rad, 2.5 Hz limit cycle (a 16384-count encoder
    at 1 kHz): the samples are kept (they are real readings) and counted ``at_rail`` in the
    last window, so the estimator can say the amplitude is a lower bound; the unclipped
    cycle, a rest and a plucked decay count none (the offline rail rule's thresholds)."""
    rng = np.random.default_rng(SEED)
    t = np.arange(0.0, 20.0, 1e-3)
    q = 2 * np.pi / 16384
    cycle = 0.03 * np.sin(2 * np.pi * 2.5 * t) + 1e-4 * rng.standard_normal(t.size)
    decay = 0.03 * np.exp(-0.3 * t) * np.sin(2 * np.pi * 2.5 * t)
    cases = {"clipped": np.clip(cycle, -0.021, 0.021), "cycle": cycle, "rest": np.zeros(t.size), "decay": decay}
    counts = {}
    for name, x in cases.items():
        chk = StreamingChecker(min_width=0.5, angle=True)
        kept = np.array([chk.take(v) for v in q * np.round(x / q)])
        assert np.isfinite(kept).all(), name
        counts[name] = chk.at_rail
        assert chk.status()["at_rail"] == str(chk.at_rail)
    assert counts["clipped"] > 0.2 * 2000, counts  # ~47 % of a cycle is above 0.7 of its peak
    assert counts["cycle"] == counts["rest"] == counts["decay"] == 0, counts


def test_a_limit_cycle_amplitude_is_fitted_across_long_masked_runs() -> None:
    """Long NaN or stuck runs are masked, and those over 0.1 s removed; before, the analysis
    kept only the longest stretch without such a gap, so 20-30 % of a record lost in runs
    lost the LCO or moved its amplitude (bench_sensor_faults.py report seeds 112: LCO lost;
    150, 168: -6.6, -7.3 %). Now the cycle is fitted to the valid samples across the whole
    window (the rail's block fit, estimation.lco_prediction.clipped_amplitude, with the holes
    counted invalid), the holes are filled by that fit for the LCO decision, and the note
    names the fraction reconstructed. abdelkefi2013 at 1.05 U_f (40 s): the pitch NaN for
    0.5 s of every 2 s (25 %), the plunge held over 17-26 s (26 % of the window): the LCO
    stays, each amplitude within 2 % and its 1.96 std of the clean record's (the tolerance of
    this file). With 70 % of the pitch NaN the pitch amplitude is null with the reason.
    Reference: the same analysis of the clean record (the fit's thresholds were chosen on
    the campaign's tuning seeds 0-35)."""
    b = settled_lco("abdelkefi2013.yaml", 1.05, seed=7, duration_s=40.0)  # a window over min_record_s
    clean = analyse_session(block_session(b), show_progress=False)
    (ref,) = clean.segments
    assert ref.is_lco
    t = b.t - b.t[0]
    pitch = b.pitch.copy()
    pitch[(t % 2.0 >= 1.0) & (t % 2.0 < 1.5)] = np.nan  # 0.5 s of every 2 s
    tp = b.accel_t - b.accel_t[0]
    plunge = b.plunge.copy()
    held = (tp >= 17.0) & (tp < 26.0)
    plunge[held] = plunge[np.argmax(held)]
    res = analyse_session(block_session(b, pitch=pitch, plunge=plunge), show_progress=False)
    (seg,) = res.segments
    assert seg.is_lco, seg.note
    for key, name in (("alpha", "pitch"), ("h", "plunge")):
        d, A = seg.lco[key], ref.lco[key]["amplitude"]
        err = abs(d["amplitude"] - A)
        assert err <= 0.02 * A, (key, d["amplitude"], A)
        assert err <= 1.96 * d["amplitude_std"], (key, d["amplitude"], d["amplitude_std"], A)
        (note,) = [n for n in res.notes if f"{name}: " in n and "reconstructed by the fit" in n]
        lost = float(note.split(f"{name}: ")[1].split(" %")[0])
        assert 18.0 <= lost <= 30.0, note
    pitch = b.pitch.copy()
    pitch[(t >= 3.0) & (t < 31.0)] = np.nan
    res = analyse_session(block_session(b, pitch=pitch), show_progress=False)
    (seg,) = res.segments
    assert math.isnan(seg.lco["alpha"]["amplitude"])
    assert [n for n in res.notes if "pitch: " in n and "amplitude null: only" in n], res.notes


def test_the_live_spike_scale_is_the_whole_record_s() -> None:
    """sample_faults.RecordScale (the live spike limit's record scale, online._Masker) fed
    20 min of a 1 kHz pitch in 1 s blocks, a cycle growing tenfold (0.01 -> 0.1 rad) in
    noise: it holds a bounded subsample (at most its cap) and its spread (1-99 % quantiles)
    and residual std are those of the whole record (numpy on all 1.2 M samples) within
    1 % and 2 %."""
    from aeroelastic_twin.estimation.sample_faults import RecordScale, spike_residual, spike_scale

    rng = np.random.default_rng(SEED)
    t = np.arange(0.0, 1200.0, 1e-3)
    x = (0.01 + 0.09 * t / t[-1]) * np.sin(2 * np.pi * 4.0 * t) + 2e-4 * rng.standard_normal(t.size)
    r = spike_residual(x)
    whole = spike_scale(x, r)
    rec = RecordScale()
    for k in range(0, t.size, 1000):
        rec.add(x[k:k + 1000], r[k:k + 1000])
    assert rec._v.size <= rec.cap
    assert rec.scale.spread == pytest.approx(whole.spread, rel=0.01)
    assert rec.scale.sigma == pytest.approx(whole.sigma, rel=0.02)


def test_pluck_decays_below_flutter_are_not_called_a_gain_step() -> None:
    """A pluck's two modes decay at their own rates, so the pitch/plunge amplitude ratio of a
    decaying response moves by itself: on a clean slow sweep with 3 mm plucks every 20 s
    (test_estimation_sweep.py's session) all 11 windows were named a sensor gain change.
    Clean dwells below flutter, a 4 mm pluck each (abdelkefi2013 at 0.6 and 0.8 U_f): no
    gain-step note; the gain step in a limit cycle is still named (test above)."""
    from aeroelastic_twin.physics.flutter import flutter_speed
    from aeroelastic_twin.physics.model import AeroelasticModel
    from aeroelastic_twin.physics.parameters import load_parameters
    from aeroelastic_twin.rig.schedule import SpeedSchedule
    from aeroelastic_twin.rig.simulator import RigSimulator

    params = load_parameters("abdelkefi2013.yaml")
    U_f = flutter_speed(AeroelasticModel(params)).flutter_speed_mps
    speeds = [round(0.6 * U_f, 2), round(0.8 * U_f, 2)]
    sim = RigSimulator(params, schedule=SpeedSchedule.steps(speeds, 30.0), turbulence_intensity_mps=0.02,
                       plucks=[(8.0, 0.004), (38.0, 0.004)], seed=3)
    b = sim.run(60.0)
    result = analyse_session(block_session(b), show_progress=False)
    assert len(result.segments) == 2 and not any(r.is_lco for r in result.segments)
    assert [n for n in result.notes if "cycle amplitude steps" in n] == []
