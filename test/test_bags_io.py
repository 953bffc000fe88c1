"""Bag I/O: bulk CDR codec against rosbags, round trips, and every bad-input case.

Reference for the byte layout: rosbags' own ``serialize_cdr`` / ``deserialize_cdr`` on the
ROS 2 Jazzy typestore (the codec must agree byte for byte).
"""
from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np
import pytest

from aeroelastic_twin.bags import bagio, cdr
from aeroelastic_twin.errors import BagError, DataError
from aeroelastic_twin.session.data import SessionData

TS = bagio.typestore()
T = TS.types


def _session(n: int = 2000, rate: float = 1000.0, t0: float = 5.0) -> SessionData:
    t = t0 + np.arange(n) / rate
    a = 0.02 * np.sin(2 * np.pi * 2.5 * t)
    return SessionData.from_arrays(
        pitch=(t, a, np.gradient(a, t)), plunge=(t[::2], 0.5 * a[::2], a[::2]),
        accel=(t[::2], 3 * a[::2]), airspeed=(t[::50], 10 + 0.0 * t[::50]))


def _jointstate(stamp_ns: int, frame: str, names: list[str], pos: list[float], vel: list[float]):
    sec, nsec = divmod(stamp_ns, 1_000_000_000)
    return T["sensor_msgs/msg/JointState"](
        header=T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](sec=sec, nanosec=nsec),
                                        frame_id=frame),
        name=names, position=np.array(pos, dtype=float), velocity=np.array(vel, dtype=float),
        effort=np.zeros(0))


@pytest.mark.parametrize("frame_id", ["", "r", "rig_base_link"])
def test_bulk_encoding_is_byte_identical_to_rosbags(frame_id: str) -> None:
    rng = np.random.default_rng(1)
    t = 1.5 + np.arange(7) * 1e-3
    pos, vel = rng.normal(size=7), rng.normal(size=7)
    stamps = np.round(t * 1e9).astype(np.int64)
    bulk = bagio.jointstate_cdr(t, "pitch", pos, vel, frame_id=frame_id)
    for k in range(7):
        ref = TS.serialize_cdr(_jointstate(int(stamps[k]), frame_id, ["pitch"], [pos[k]], [vel[k]]),
                               "sensor_msgs/msg/JointState")
        assert bulk[k] == bytes(ref)
    imu = bagio.imu_cdr(t, pos, frame_id=frame_id)
    for k in range(7):
        msg = TS.deserialize_cdr(imu[k], "sensor_msgs/msg/Imu")
        assert msg.linear_acceleration.z == pos[k]
        assert msg.orientation_covariance[0] == -1.0
        assert msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec == stamps[k]
        assert bytes(TS.serialize_cdr(msg, "sensor_msgs/msg/Imu")) == imu[k]
    tw = bagio.twist_stamped_cdr(t, vel)
    clk = bagio.clock_cdr(t)
    for k in range(7):
        m = TS.deserialize_cdr(tw[k], "geometry_msgs/msg/TwistStamped")
        assert m.twist.linear.x == vel[k] and bytes(TS.serialize_cdr(m, "geometry_msgs/msg/TwistStamped")) == tw[k]
        c = TS.deserialize_cdr(clk[k], "rosgraph_msgs/msg/Clock")
        assert c.clock.sec * 10**9 + c.clock.nanosec == stamps[k]


def test_bulk_decoding_matches_rosbags_with_mixed_layouts() -> None:
    """Messages with other frame_ids, several joints (pitch not first) and empty velocity."""
    msgs = [
        _jointstate(10**9 + 1, "", ["pitch"], [0.1], [1.0]),
        _jointstate(10**9 + 2, "abc", ["pitch"], [0.2], [2.0]),
        _jointstate(10**9 + 3, "abd", ["pitch"], [0.3], [3.0]),  # same length, other bytes
        _jointstate(10**9 + 4, "", ["plunge", "pitch"], [9.0, 0.4], [9.0, 4.0]),
        _jointstate(10**9 + 5, "", ["pitch"], [0.5], []),
        _jointstate(10**9 + 6, "", ["pitch"], [0.6], [6.0]),
    ]
    datas = [bytes(TS.serialize_cdr(m, "sensor_msgs/msg/JointState")) for m in msgs]
    batch = cdr.decode_batch(datas, "sensor_msgs/msg/JointState", ["position", "velocity"], joint="pitch")
    decoded = dict(zip(batch.index.tolist(), batch.columns["position"].tolist()))
    for i, m in enumerate(msgs):
        if i in decoded:
            j = list(m.name).index("pitch")
            assert decoded[i] == m.position[j]
    assert 4 in batch.misfits  # no velocity: decoded one by one by the caller
    assert sorted([*batch.index.tolist(), *batch.misfits]) == list(range(6))


@pytest.mark.parametrize("storage", ["mcap", "sqlite3"])
def test_round_trip(tmp_path: Path, storage: str) -> None:
    s = _session()
    bag = tmp_path / "bag"
    count = bagio.write_session(bag, s, storage=storage)
    assert count == s.message_count
    r = bagio.read_session(bag, require=("pitch", "plunge", "accel", "airspeed"))
    for name in ("pitch", "plunge", "accel", "airspeed"):
        a, b = getattr(s, name), getattr(r, name)
        np.testing.assert_allclose(b.t, a.t, rtol=0, atol=1e-9)
        for k in a.values:
            np.testing.assert_array_equal(b[k], a[k])
    raw = list(bagio.iter_raw(bag))
    assert len(raw) == count
    stamps = [ts for _, _, ts, _ in raw]
    assert stamps == sorted(stamps)
    assert {topic for topic, *_ in raw} == {"/encoder/pitch", "/plunge", "/accelerometer/plunge",
                                            "/tunnel/airspeed"}


def test_writer_api_and_namespace(tmp_path: Path) -> None:
    bag = tmp_path / "ns_bag"
    with bagio.BagWriter(bag, namespace="rig1") as w:
        w.add_topic("encoder/pitch")
        for k in range(3):
            w.write("encoder/pitch", 10**9 + k, _jointstate(10**9 + k, "", ["pitch"], [0.1 * k], [0.0]))
        w.write_raw("/clock", 10**9, bagio.clock_cdr(np.array([1.0]))[0])
    assert bagio.bag_topics(bag) == {"/rig1/encoder/pitch": "sensor_msgs/msg/JointState",
                                     "/clock": "rosgraph_msgs/msg/Clock"}
    r = bagio.read_session(bag)  # the unique namespace holding encoder/pitch is found
    np.testing.assert_allclose(r.pitch["alpha"], [0.0, 0.1, 0.2])
    with pytest.raises(FileExistsError, match="exists already"):
        bagio.BagWriter(bag)


def test_missing_folder_and_not_a_bag(tmp_path: Path) -> None:
    with pytest.raises(FileNotFoundError, match="does not exist"):
        bagio.read_session(tmp_path / "nope")
    (tmp_path / "empty").mkdir()
    with pytest.raises(BagError, match="not a rosbag2 folder"):
        bagio.read_session(tmp_path / "empty")


def test_truncated_mcap_reads_what_is_readable(tmp_path: Path) -> None:
    s = _session(n=40000)  # 40 s, several MCAP chunks
    bag = tmp_path / "bag"
    bagio.write_session(bag, s)
    mcap = next(bag.glob("*.mcap"))
    blob = mcap.read_bytes()
    mcap.write_bytes(blob[: len(blob) // 2])
    with pytest.warns(bagio.BagWarning, match=r"truncated.*up to \d+\.\d+ s"):
        r = bagio.read_session(bag)
    assert 0 < len(r.pitch) < len(s.pitch)
    n = len(r.pitch)
    np.testing.assert_array_equal(r.pitch["alpha"], s.pitch["alpha"][:n])
    (bag / "metadata.yaml").unlink()  # a recorder that died never writes metadata.yaml
    with pytest.warns(bagio.BagWarning, match="truncated"):
        r2 = bagio.read_session(bag)
    assert len(r2.pitch) == n


def test_missing_topics_are_named(tmp_path: Path) -> None:
    s = _session()
    only = SessionData.from_arrays(airspeed=(s.airspeed.t, s.airspeed["U"]))
    bag = tmp_path / "bag"
    bagio.write_session(bag, only)
    with pytest.raises(BagError, match=r"lacks the needed topic\(s\) /encoder/pitch.*/tunnel/airspeed"):
        bagio.read_session(bag)


def test_foreign_message_type_on_our_topic(tmp_path: Path) -> None:
    bag = tmp_path / "bag"
    with bagio.BagWriter(bag) as w:
        w.add_topic("encoder/pitch", "std_msgs/msg/Float64")
        w.write("encoder/pitch", 1, T["std_msgs/msg/Float64"](data=0.1))
    with pytest.raises(BagError, match="/encoder/pitch has type std_msgs/msg/Float64, expected "
                                       "sensor_msgs/msg/JointState"):
        bagio.read_session(bag)


def test_nan_and_out_of_order_are_warned_with_topic_and_time(tmp_path: Path) -> None:
    s = _session()
    a = s.pitch["alpha"].copy()
    a[100] = np.nan
    t = s.pitch.t.copy()
    t[500], t[501] = t[501], t[500]
    bag = tmp_path / "bag"
    with bagio.BagWriter(bag) as w:  # receive times in order, header stamps swapped
        w.write_series("encoder/pitch", np.round(s.pitch.t * 1e9),
                       bagio.jointstate_cdr(t, "pitch", a, s.pitch["alpha_dot"]))
    with warnings.catch_warnings(record=True) as got:
        warnings.simplefilter("always")
        r = bagio.read_session(bag)
    text = " | ".join(str(w.message) for w in got)
    assert "topic /encoder/pitch: 1 non-finite alpha sample(s), first at t = 5.100000 s" in text
    assert "topic /encoder/pitch: 1 stamp(s) out of order, first at t = 5.500000 s after t = 5.501000 s" in text
    clean = r.cleaned()
    assert len(clean.pitch) == len(s.pitch) - 1 and np.all(np.diff(clean.pitch.t) > 0)
    with pytest.raises(DataError, match="non-finite"):
        r.validate(strict=True)


def test_cli_error_is_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from aeroelastic_twin.cli import main

    (tmp_path / "empty").mkdir()
    assert main(["analyse", str(tmp_path / "empty")]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "not a rosbag2 folder" in err[0]


def test_flushed_bag_of_a_killed_recorder_is_salvaged(tmp_path: Path) -> None:
    """A writer that flushed and then died (no close: no summary, no metadata.yaml)."""
    s = _session(n=3000)
    bag = tmp_path / "killed"
    w = bagio.BagWriter(bag).open()
    w.write_series("encoder/pitch", np.round(s.pitch.t * 1e9),
                   bagio.jointstate_cdr(s.pitch.t, "pitch", s.pitch["alpha"], s.pitch["alpha_dot"]))
    w.flush()
    w.write_raw("encoder/pitch", 10**12, bagio.jointstate_cdr(np.array([1e3]), "pitch", [0.0], [0.0])[0])
    # no close(): the process is gone; the last message is still in memory
    with pytest.warns(bagio.BagWarning, match="truncated"):
        r = bagio.read_session(bag)
    np.testing.assert_array_equal(r.pitch["alpha"], s.pitch["alpha"])
