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
    settings = AnalysisSettings()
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
    bad = tmp_path / "bad.csv"
    bad.write_text("time,theta_deg,U\n0,0,9\n0.001,nan,9\n0.002,0,9\n")
    with pytest.raises(DataError, match=r"channel pitch has 1 non-finite sample\(s\), first at t = 0.001000 s"):
        import_recording(bad, m)
    with pytest.raises(DataError, match="no variable 'theta'"):
        import_recording(good, mapping_from_dict({**{"format": "csv", "time": {"rate_hz": 1000},
                                                      "airspeed": {"value": 9}},
                                                  "channels": {"pitch": {"variable": "theta"}}}))
