"""Round trip: ``simulate`` a sweep through flutter into a bag, then ``analyse`` it.

References: the model's linear flutter speed (flutter.flutter_speed; docs/model.md checked
U_f = 10.9019 m/s for abdelkefi2013, unsteady) and docs/model.md's time-integration LCO at
U/U_f = 1.25: pitch amplitude 0.0594 rad, plunge amplitude 13.4 mm.
"""
from __future__ import annotations

import json
from pathlib import Path

import pytest

from aeroelastic_twin.cli import main

U_F = 10.9019
SPEEDS = [8.0, 9.0, 9.5, 10.0, 10.4, 11.5, 12.5, 1.25 * U_F]


@pytest.fixture(scope="module")
def analysed(tmp_path_factory: pytest.TempPathFactory) -> dict:
    base = tmp_path_factory.mktemp("roundtrip")
    bag = base / "sweep"
    sched = "steps:" + ",".join(f"{u:.4f}" for u in SPEEDS) + ":40"
    # small plucks at every dwell: free decays for identification (paper's rig practice)
    assert main(["simulate", "--config", "abdelkefi2013.yaml", "--schedule", sched,
                 "--pluck-each-dwell", "0.002", "--out", str(bag), "--seed", "3"]) == 0
    out = base / "analysis"
    assert main(["analyse", str(bag), "--config", "abdelkefi2013.yaml", "--out", str(out),
                 "--rrd", str(base / "a.rrd")]) == 0
    return {"json": json.loads((out / "analysis.json").read_text()), "out": out, "base": base}


def test_flutter_speed_recovered_within_3_percent(analysed: dict) -> None:
    d = analysed["json"]
    assert d["model"]["flutter_speed_mps"] == pytest.approx(U_F, rel=1e-4)
    assert d["predicted_flutter_speed_mps"] == pytest.approx(U_F, rel=0.03)
    low, high = d["lco_onset_bracket_mps"]
    assert low < U_F < high and d["lco_onset_speed_mps"] == pytest.approx(11.5)


def test_lco_amplitude_within_5_percent_of_model(analysed: dict) -> None:
    seg = analysed["json"]["segments"][-1]
    assert seg["speed_mps"] == pytest.approx(1.25 * U_F, rel=1e-5) and seg["is_lco"]
    assert seg["lco"]["alpha"]["amplitude"] == pytest.approx(0.0594, rel=0.05)
    assert seg["lco"]["h"]["amplitude"] == pytest.approx(0.0134, rel=0.05)
    assert seg["lco"]["alpha"]["frequency_hz"] == pytest.approx(2.63, rel=0.03)


def test_outputs_written(analysed: dict) -> None:
    d = analysed["json"]
    assert [s["speed_mps"] for s in d["segments"]] == pytest.approx(SPEEDS, rel=1e-5)
    for s in d["segments"]:
        assert {"speed_mps", "start_s", "end_s", "modes", "lco"} <= set(s)
        assert s["is_lco"] == (s["speed_mps"] > U_F)
    out: Path = analysed["out"]
    for name in ("analysis.json", "segments.csv", "modes.png", "bifurcation.png"):
        assert (out / name).stat().st_size > 0
    assert len((out / "segments.csv").read_text().splitlines()) == len(SPEEDS) + 1
    from rerun.chunk import RrdReader  # noqa: F401 - the .rrd must at least exist and be non-empty

    assert (analysed["base"] / "a.rrd").stat().st_size > 0


def test_refuses_to_write_over(analysed: dict, capsys: pytest.CaptureFixture[str]) -> None:
    base: Path = analysed["base"]
    assert main(["simulate", "--config", "abdelkefi2013.yaml", "--schedule", "constant:9:5",
                 "--out", str(base / "sweep")]) == 1
    assert "exists already" in capsys.readouterr().err
    assert main(["analyse", str(base / "sweep"), "--out", str(analysed["out"])]) == 1
    assert "add --force to write over it" in capsys.readouterr().err


@pytest.mark.parametrize("text, message", [
    ("steps:8,9:0", "dwell"), ("ramp:1:2", "not a YAML file"),
    ("steps:a,b:3", "speed 'a' is not a number (m/s)"), ("steps:8,9:x", "dwell 'x' is not a number (s)"),
])
def test_bad_schedule(tmp_path: Path, capsys: pytest.CaptureFixture[str], text: str, message: str) -> None:
    assert main(["simulate", "--config", "abdelkefi2013.yaml", "--schedule", text,
                 "--out", str(tmp_path / "b")]) == 1
    assert message in capsys.readouterr().err
    assert not (tmp_path / "b").exists()


def test_simulated_bag_time_base_seen_by_the_mcap_reader(tmp_path: Path) -> None:
    """One time base (docs/bags.md), checked with Foxglove's ``mcap`` reader, which shares no
    code with ours: every log time equals its message's header stamp, the session starts at
    the given real time, frame_id is the live rig's, and the rates are 1000/500/20 Hz
    (the sensor rates of docs/interfaces.md)."""
    import struct
    from collections import defaultdict
    from datetime import datetime, timezone

    from mcap.reader import make_reader

    from aeroelastic_twin.bags import bagio
    from aeroelastic_twin.interface import FRAME_ID

    bag = tmp_path / "epoch"
    start = "2026-12-15T04:00:00Z"
    assert main(["simulate", "--config", "abdelkefi2013.yaml", "--schedule", "constant:9:4",
                 "--out", str(bag), "--start-time", start, "--clock"]) == 0
    t0 = int(datetime(2026, 12, 15, 4, tzinfo=timezone.utc).timestamp()) * 10**9
    log: dict[str, list[int]] = defaultdict(list)
    frames: set[str] = set()
    with open(next(bag.glob("*.mcap")), "rb") as fh:
        for _schema, channel, msg in make_reader(fh).iter_messages():
            sec, nsec = struct.unpack_from("<iI", msg.data, 4)  # CDR header, then the stamp
            assert msg.log_time == sec * 10**9 + nsec == msg.publish_time
            log[channel.topic].append(msg.log_time)
            if channel.topic != "/clock":
                (n,) = struct.unpack_from("<I", msg.data, 12)
                frames.add(msg.data[16:16 + n - 1].decode())
    assert frames == {FRAME_ID}
    assert min(min(v) for v in log.values()) == t0
    rates = {topic: (len(v) - 1) / ((max(v) - min(v)) * 1e-9) for topic, v in log.items()}
    assert rates == pytest.approx({"/encoder/pitch": 1000.0, "/clock": 1000.0, "/plunge": 500.0,
                                   "/accelerometer/plunge": 500.0, "/tunnel/airspeed": 20.0},
                                  rel=1e-9)
    session = bagio.read_session(bag)
    assert session.start_time_ns == t0 and session.pitch.t[0] == 0.0
    assert session.pitch.t[-1] == pytest.approx(4.0 - 1e-3, abs=1e-12)
