"""Import of the Bristol rig's MAT files into bags, then analysis of the bags.

References: data/bristol-flutter-rig/README.md (heave = volts * 0.18 m/V; the
authors' heave amplitudes amplitude*0.18 per file; 5 kHz; Measured_data.mat free decay at
16.4 m/s) and each CBC file's freq_actual scalar (the LCO frequency).

The README's amplitudes are the CBC control-target amplitudes, not the recorded response:
measured directly on the raw MAT arrays (lco.characterize, half peak-to-peak) the stable
branch's heave response differs from them by -3.5 % .. +1.8 %, and the unstable branch's
(held by feedback) by -31 % .. +25 %. So the stable branch is held to 4 % of the README,
every file to 0.5 % of the raw-array characterisation (the import itself adds no error),
and every frequency to 3 % of freq_actual.
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import scipy.io

from aeroelastic_twin.bags import bagio
from aeroelastic_twin.cli import main
from aeroelastic_twin.errors import DataError, ParameterError
from aeroelastic_twin.nonlinear.lco import characterize
from aeroelastic_twin.session.lab_import import import_recording, load_mapping, mapping_from_dict

# (file stem, README heave amplitude m)
CBC = [("CBC_stable_v14_9", 0.0196), ("CBC_stable_v15_6", 0.0251), ("CBC_stable_v16_5", 0.0322),
       ("CBC_stable_v17_3", 0.0448), ("CBC_unstable_v17_2", 0.0078), ("CBC_unstable_v16_5", 0.0109),
       ("CBC_unstable_v15_6", 0.0117), ("CBC_unstable_v14_9", 0.0158)]


@pytest.fixture(scope="module")
def cbc(bristol_dir: Path, tmp_path_factory: pytest.TempPathFactory) -> dict:
    base = tmp_path_factory.mktemp("cbc")
    files = [str(bristol_dir / "model1" / f"{stem}.mat") for stem, _ in CBC]
    assert main(["import-mat", *files, "--mapping", "bristol_cbc", "--join",
                 "--out", str(base / "cbc")]) == 0
    assert main(["analyse", str(base / "cbc"), "--out", str(base / "out"), "--no-plots"]) == 0
    return {"json": json.loads((base / "out" / "analysis.json").read_text()), "files": files,
            "bag": base / "cbc"}


def test_cbc_bag_topics(cbc: dict) -> None:
    # the rig has no accelerometer: none is invented
    assert bagio.bag_topics(cbc["bag"]) == {"/encoder/pitch": "sensor_msgs/msg/JointState",
                                            "/plunge": "sensor_msgs/msg/JointState",
                                            "/tunnel/airspeed": "geometry_msgs/msg/TwistStamped"}


def test_cbc_lco_amplitudes_and_frequencies(cbc: dict) -> None:
    segs = cbc["json"]["segments"]
    assert len(segs) == len(CBC)
    for seg, (stem, readme_amp), path in zip(segs, CBC, cbc["files"]):
        mat = scipy.io.loadmat(path)
        assert seg["speed_mps"] == pytest.approx(float(mat["Wind_sped"].item()), abs=1e-9)
        assert seg["is_lco"], stem
        h = seg["lco"]["h"]
        assert h["frequency_hz"] == pytest.approx(float(mat["freq_actual"].item()), rel=0.03), stem
        # the same characterisation on the raw arrays, over the same window
        t = np.arange(mat["data"].shape[1]) / 5000.0
        t0 = seg["window_s"][0] - seg["start_s"]
        keep = t >= t0
        raw = characterize(t[keep], 0.18 * mat["data"][0][keep])
        assert h["amplitude"] == pytest.approx(raw.amplitude, rel=0.005), stem
        if "unstable" not in stem:
            assert h["amplitude"] == pytest.approx(readme_amp, rel=0.04), stem
    directions = [s["direction"] for s in segs]
    assert directions == ["up"] * 4 + ["down"] * 4  # stable branch up, unstable down: kept apart


def test_free_decay_modes_equal_direct_identification(bristol_dir: Path, tmp_path: Path) -> None:
    from aeroelastic_twin.estimation.modal_id import ModalIdSettings, identify_modes, resample_uniform
    from aeroelastic_twin.session.analysis import AnalysisSettings, analyse_session, identification_input

    path = bristol_dir / "model1" / "Measured_data.mat"
    rec = import_recording(path, load_mapping("bristol_decay"))
    assert rec.metadata["Wind_sped"] == pytest.approx(16.4)
    bag = tmp_path / "decay"
    assert main(["import-mat", str(path), "--mapping", "bristol_decay", "--out", str(bag)]) == 0
    # SSI on both sides: this checks that the import adds no error, not the free-decay
    # fit that the analysis combines with SSI by default
    settings = AnalysisSettings(free_decay=False)
    via_bag = analyse_session(bagio.read_session(bag), settings)
    (seg,) = via_bag.segments
    assert seg.modes is not None and not seg.is_lco
    # direct: the raw arrays of the MAT file, same window and preprocessing
    mat = scipy.io.loadmat(str(path))
    fs = float(mat["fs"].item())
    t = np.arange(mat["data"].shape[1]) / fs
    pitch, heave = mat["data"][0], mat["data"][1] * float(mat["sen"].item())
    t0, t1 = seg.id_window_s
    n = int(np.floor((t1 - t0) * settings.id_rate_hz))
    y = np.column_stack([resample_uniform(t, heave, t0, settings.id_rate_hz, n),
                         resample_uniform(t, pitch, t0, settings.id_rate_hz, n)])
    y = y[np.all(np.isfinite(y), axis=1)]
    direct = identify_modes(y, settings.id_rate_hz,
                            ModalIdSettings(block_rows=settings.block_rows,
                                            n_segments=settings.id_segments,
                                            f_max_hz=0.4 * settings.id_rate_hz))
    # stamps are stored in integer ns, so a few samples fall in the neighbouring 10 ms bin:
    # the estimates agree far inside their own jackknife uncertainty
    np.testing.assert_allclose(seg.modes.frequencies_hz, direct.frequencies_hz, rtol=1e-4)
    np.testing.assert_allclose(seg.modes.damping_ratios, direct.damping_ratios, rtol=1e-2)
    assert np.all(np.abs(seg.modes.frequencies_hz - direct.frequencies_hz) < 0.1 * direct.frequency_std_hz)
    y_bag, names = identification_input(bagio.read_session(bag), t0, t1, settings.id_rate_hz)
    assert names == ["h", "alpha"] and y_bag.shape == y.shape


@pytest.mark.parametrize("patch, message", [
    ({"format": "xls"}, "format"),
    ({"channels": {"pitch": {"variable": "data", "row": -1}}}, "row"),
    ({"channels": {"wing": {"variable": "data"}}}, "channel 'wing'"),
    ({"time": {}}, "rate_hz"),
    ({"airspeed": {}}, "airspeed"),
])
def test_bad_mapping(patch: dict, message: str) -> None:
    base = {"format": "mat", "time": {"rate_hz": 5000}, "airspeed": {"value": 10.0},
            "channels": {"pitch": {"variable": "data", "row": 0}}}
    base.update(patch)
    with pytest.raises(ParameterError, match=message):
        mapping_from_dict(base)


def test_csv_import_and_bad_data(tmp_path: Path) -> None:
    t = np.arange(4000) / 1000.0
    alpha = 0.01 * np.sin(2 * np.pi * 3 * t)
    good = tmp_path / "lab.csv"
    good.write_text("time,theta_deg,U\n" + "\n".join(f"{a},{b},{c}" for a, b, c in
                                                    zip(t, np.degrees(alpha), np.full(t.size, 9.0))))
    m = mapping_from_dict({"format": "csv", "time": {"variable": "time"}, "airspeed": {"variable": "U"},
                           "channels": {"pitch": {"variable": "theta_deg", "scale": float(np.pi / 180)}}})
    rec = import_recording(good, m)
    np.testing.assert_allclose(rec.session.pitch["alpha"], alpha, atol=1e-12)
    assert rec.topics == ("encoder/pitch", "tunnel/airspeed")
    # a NaN sample is masked (filled from its neighbours) and reported with its time
    rows = [f"{a},{b},9" for a, b in zip(t, np.degrees(alpha))]
    rows[1000] = "1.0,nan,9"
    nan_csv = tmp_path / "nan.csv"
    nan_csv.write_text("time,theta_deg,U\n" + "\n".join(rows))
    rec = import_recording(nan_csv, m)
    assert rec.warnings() == ["encoder/pitch: 1 of 4000 samples (0.03 %) invalid (nan 1) at t = 1.000-1.000 s"]
    np.testing.assert_allclose(rec.session.pitch["alpha"], alpha, atol=1e-9)
    with pytest.raises(DataError, match="no variable 'theta'"):
        import_recording(good, mapping_from_dict({**{"format": "csv", "time": {"rate_hz": 1000},
                                                      "airspeed": {"value": 9}},
                                                  "channels": {"pitch": {"variable": "theta"}}}))


BASE = {"format": "mat", "time": {"rate_hz": 5000}, "airspeed": {"value": 10.0},
        "channels": {"pitch": {"variable": "data", "row": 0}}}


@pytest.mark.parametrize("patch, message", [
    ({"channels": {"plunge": {"variable": "data", "row": 0, "scael": 0.18}}},
     "unknown key 'scael' in channels.plunge; allowed: variable, row, scale, offset, angle"),
    ({"time": {"rate_hz": 5000, "rate": 1}}, "unknown key 'rate' in time; allowed: rate_hz, start_s"),
    ({"airspeed": {"value": 10.0, "units": "m/s"}}, "unknown key 'units' in airspeed; allowed: variable"),
    ({"chanels": {}}, "unknown key 'chanels' in the top level; allowed: format, time"),
    ({"quality": {"spikes": False}}, "unknown key 'spikes' in quality; allowed: nan, wrap"),
    ({"channels": {"pitch": {"variable": "data", "offset": "median"}}}, "offset = 'median'.*or 'mean'"),
])
def test_strict_mapping(patch: dict, message: str) -> None:
    with pytest.raises(ParameterError, match=message):
        mapping_from_dict({**BASE, **patch})


def test_unreadable_files_are_one_line_errors(bristol_dir: Path, tmp_path: Path) -> None:
    good = (bristol_dir / "model1" / "CBC_stable_v14_9.mat").read_bytes()
    cases = {"empty.mat": b"", "hundred.mat": good[:100], "truncated.mat": good[: len(good) // 2],
             "text.mat": b"time,alpha\n0,1\n" * 20}
    mapping = load_mapping("bristol_cbc")
    for name, content in cases.items():
        (tmp_path / name).write_bytes(content)
        with pytest.raises(DataError) as err:
            import_recording(tmp_path / name, mapping)
        assert name in str(err.value) and "\n" not in str(err.value), str(err.value)
    assert "empty (0 bytes)" in _error(tmp_path / "empty.mat", mapping)
    assert "not a readable MAT file" in _error(tmp_path / "truncated.mat", mapping)
    # a variable or row the file does not have
    cbc = bristol_dir / "model1" / "CBC_stable_v14_9.mat"
    bad_row = mapping_from_dict({**BASE, "channels": {"pitch": {"variable": "data", "row": 7}}})
    assert "pitch wants row 7 of data, which has 5 row(s)" in _error(cbc, bad_row)
    bad_var = mapping_from_dict({**BASE, "channels": {"pitch": {"variable": "theta"}}})
    assert "no variable 'theta'" in _error(cbc, bad_var)


def _error(path: Path, mapping) -> str:
    with pytest.raises(DataError) as err:
        import_recording(path, mapping)
    return str(err.value)


def test_multi_file_import_table_and_quality_in_analysis(bristol_dir: Path, tmp_path: Path,
                                                         capsys: pytest.CaptureFixture) -> None:
    # two shipped files by glob plus a copy with a glitching encoder: one bag each, a table
    # row each, quality.yaml in each bag, and analyse --json reports it as data_quality
    mat = scipy.io.loadmat(str(bristol_dir / "model1" / "CBC_stable_v14_9.mat"))
    data = mat["data"].copy()
    data[3, 20000:20100] = 2 * np.pi  # encoder full scale for 20 ms
    scipy.io.savemat(str(tmp_path / "glitch.mat"),
                     {**{k: v for k, v in mat.items() if not k.startswith("__")}, "data": data})
    pattern = str(bristol_dir / "model1" / "CBC_stable_v1[45]*.mat")
    out = tmp_path / "bags"
    assert main(["import-mat", pattern, str(tmp_path / "glitch.mat"), "--mapping", "bristol_cbc",
                 "--out", str(out)]) == 0
    printed = capsys.readouterr()
    lines = printed.out.strip().splitlines()
    assert lines[0].split() == ["bag", "messages", "encoder/pitch", "masked", "plunge", "masked", "findings"]
    assert [ln.split()[0] for ln in lines[1:]] == ["CBC_stable_v14_9", "CBC_stable_v15_6", "glitch"]
    assert lines[1].endswith("clean") and lines[3].split()[-1] == "pitch:stuck=100"
    assert "glitch: encoder/pitch: 100 of 100000 samples (0.10 %) invalid (stuck 100) at t = 4.000-4.020 s" \
        in printed.err
    assert sorted(p.name for p in (out / "glitch").iterdir()) == ["glitch.mcap", "metadata.yaml", "quality.yaml"]
    assert main(["analyse", str(out / "glitch"), "--json", "--no-plots", "--out", str(tmp_path / "a")]) == 0
    payload = json.loads(capsys.readouterr().out)
    q = payload["data_quality"]["encoder/pitch"]
    assert q["import"]["counts"]["stuck"] == 100 and q["import"]["spans_s"] == [[4.0, 4.0198]]
    assert q["analysis"]["masked"] == 0  # the bag holds the masked record
    assert any("at import: encoder/pitch: 100 of 100000" in n for n in payload["notes"])


def test_multi_file_csv_import(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    # CSV with the same mapping layout: one bag per file; a NaN stretch is reported
    t = np.arange(6000) / 1000.0
    for name, speed in (("run_a", 9.0), ("run_b", 9.5)):
        alpha = 0.01 * np.sin(2 * np.pi * 3 * t)
        if name == "run_b":
            alpha[2000:2300] = np.nan
        (tmp_path / f"{name}.csv").write_text("time,theta,U\n" + "\n".join(
            f"{a},{b},{speed}" for a, b in zip(t, alpha)))
    (tmp_path / "map.yaml").write_text("format: csv\ntime: {variable: time}\nairspeed: {variable: U}\n"
                                       "channels:\n  pitch: {variable: theta, angle: true}\n")
    assert main(["import-mat", str(tmp_path / "run_*.csv"), "--mapping", str(tmp_path / "map.yaml"),
                 "--out", str(tmp_path / "bags")]) == 0
    out = capsys.readouterr()
    rows = out.out.strip().splitlines()[1:]
    assert [r.split()[0] for r in rows] == ["run_a", "run_b"]
    assert rows[0].endswith("clean") and rows[1].split()[2:] == ["5.00", "%", "pitch:nan=300"]
    assert "run_b: encoder/pitch: 300 of 6000 samples (5.00 %) invalid (nan 300) at t = 2.000-2.299 s" in out.err
    s = bagio.read_session(tmp_path / "bags" / "run_b")
    assert len(s.pitch) == 5700 and s.pitch.t[2000] == pytest.approx(2.3)
