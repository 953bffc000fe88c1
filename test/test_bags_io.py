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



def test_field_reader_reads_what_rosbags_deserialises_and_refuses_broken_messages() -> None:
    """cdr.FieldReader (the live estimator's raw subscriptions) against rosbags'
    deserialize_cdr: the same stamp and value for messages of changing shape (frame_id
    length, same-length other bytes, several joints), a one-line CdrLayoutError for a
    truncated message, one without a position and one that is not CDR."""
    reader = cdr.FieldReader("sensor_msgs/msg/JointState", "position")
    msgs = [_jointstate(10**9 + 1, "", ["pitch"], [0.1], [1.0]),
            _jointstate(2 * 10**9 + 7, "abc", ["pitch"], [0.2], [2.0]),
            _jointstate(3 * 10**9 + 9, "abd", ["pitch"], [-0.3], [3.0]),  # same length, other bytes
            _jointstate(4 * 10**9, "", ["pitch", "plunge"], [0.4, 9.0], [4.0, 9.0]),
            _jointstate(5 * 10**9 + 5, "", ["pitch"], [0.5], [5.0])]
    for m in msgs:
        data = bytes(TS.serialize_cdr(m, "sensor_msgs/msg/JointState"))
        ref = TS.deserialize_cdr(data, "sensor_msgs/msg/JointState")
        assert reader.read(data) == (ref.header.stamp.sec * 10**9 + ref.header.stamp.nanosec, ref.position[0])
    imu = bagio.imu_cdr(np.array([1.25, 1.5]), np.array([-9.5, 3.25]), frame_id="aeroelastic_rig")
    accel = cdr.FieldReader("sensor_msgs/msg/Imu", "linear_acceleration.z")
    assert [accel.read(d) for d in imu] == [(1_250_000_000, -9.5), (1_500_000_000, 3.25)]
    tw = bagio.twist_stamped_cdr(np.array([0.05]), np.array([10.5]))
    assert cdr.FieldReader("geometry_msgs/msg/TwistStamped", "twist.linear.x").read(tw[0]) == (50_000_000, 10.5)
    good = bytes(TS.serialize_cdr(msgs[0], "sensor_msgs/msg/JointState"))
    empty = bytes(TS.serialize_cdr(_jointstate(10**9, "", ["pitch"], [], []), "sensor_msgs/msg/JointState"))
    for bad in (good[:-12], empty, b"\x01\x00" + good[2:], b""):
        with pytest.raises(cdr.CdrLayoutError):
            reader.read(bad)
    assert reader.read(good) == (10**9 + 1, 0.1)  # and it reads good messages after them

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
    assert len(err) == 1 and str(tmp_path / "empty") in err[0]  # the path is named


KILLED_WRITER = """
import os, signal, sys
import numpy as np
from aeroelastic_twin.bags import bagio
t = 5.0 + np.arange(3000) / 1000.0
w = bagio.BagWriter(sys.argv[1], storage=sys.argv[2]).open()
w.write_series("encoder/pitch", bagio.stamps_ns(t), bagio.jointstate_cdr(t, "pitch", np.sin(t), np.cos(t)))
w.flush()
t2 = 8.0 + np.arange(500) / 1000.0  # written after the last flush: lost with the process
w.write_series("encoder/pitch", bagio.stamps_ns(t2), bagio.jointstate_cdr(t2, "pitch", np.sin(t2), np.cos(t2)))
os.kill(os.getpid(), signal.SIGKILL)
"""


@pytest.mark.parametrize("storage", ["mcap", "sqlite3"])
def test_bag_of_a_writer_killed_by_sigkill_is_salvaged(tmp_path: Path, storage: str) -> None:
    """A writer that flushed, wrote on, and was killed (SIGKILL: no metadata.yaml, no MCAP
    summary, an uncommitted SQLite3 transaction): exactly the flushed messages are read,
    and the warning names the file, the count, the last time and what was lost."""
    import os
    import signal
    import subprocess
    import sys

    bag = tmp_path / "killed"
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[1])}
    proc = subprocess.run([sys.executable, "-c", KILLED_WRITER, str(bag), storage], env=env,
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == -signal.SIGKILL, proc.stderr
    assert not (bag / "metadata.yaml").exists()
    suffix = ".mcap" if storage == "mcap" else ".db3"
    with pytest.warns(bagio.BagWarning, match=rf"killed{suffix} .*read 3000 messages up to "
                                              r"7\.999000 s \(log time\); lost: "):
        r = bagio.read_session(bag)
    t = 5.0 + np.arange(3000) / 1000.0
    np.testing.assert_allclose(r.pitch.t, t, rtol=0, atol=1e-9)
    np.testing.assert_array_equal(r.pitch["alpha"], np.sin(t))


def test_metadata_has_qos_per_topic_in_rosbag2_form(tmp_path: Path) -> None:
    """offered_qos_profiles: non-empty on every topic, in rosbag2's v9 form (a list of
    policies by name), the interface's depth, and parsed back by rosbags' Reader."""
    import yaml
    from rosbags.rosbag2 import Reader

    from aeroelastic_twin.interface import ALL_TOPICS

    bag = tmp_path / "qos"
    bagio.write_session(bag, _session(), clock=True)
    info = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert info["version"] == 9
    topics = {t["topic_metadata"]["name"]: t["topic_metadata"] for t in info["topics_with_message_count"]}
    assert set(topics) == {"/encoder/pitch", "/plunge", "/accelerometer/plunge", "/tunnel/airspeed", "/clock"}
    for name, meta in topics.items():
        (qos,) = meta["offered_qos_profiles"]
        assert qos["depth"] == ALL_TOPICS[name.lstrip("/") if name != "/clock" else name].qos.depth
        assert qos["history"] == "keep_last" and qos["reliability"] == "reliable"
        assert qos["durability"] == "volatile" and qos["liveliness"] == "automatic"
        assert meta["type_description_hash"].startswith("RIHS01_")
    with Reader(bag) as reader:
        assert all(len(c.ext.offered_qos_profiles) == 1 for c in reader.connections)
        assert reader.message_count == info["message_count"]


def test_mcap_file_is_read_by_the_mcap_library(tmp_path: Path) -> None:
    """Our MCAP writer (bags/storage.py, written to the MCAP spec) against Foxglove's reader:
    CRCs valid, statistics equal to what was written, the channel QoS equals metadata.yaml's,
    messages equal the CDR we wrote, and the rosbag2 metadata record is indexed."""
    import yaml
    from mcap.reader import make_reader
    from mcap.stream_reader import StreamReader

    s = _session(n=20000)  # 20 s: several chunks
    bag = tmp_path / "spec"
    count = bagio.write_session(bag, s)
    path = next(bag.glob("*.mcap"))
    with open(path, "rb") as fh:
        assert sum(1 for _ in StreamReader(fh, validate_crcs=True).records) > count
    info = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    qos = {t["topic_metadata"]["name"]: t["topic_metadata"]["offered_qos_profiles"]
           for t in info["topics_with_message_count"]}
    with open(path, "rb") as fh:
        reader = make_reader(fh, validate_crcs=True)
        summary = reader.get_summary()
        assert summary.statistics.message_count == count and len(summary.chunk_indexes) > 1
        for channel in summary.channels.values():
            assert yaml.safe_load(channel.metadata["offered_qos_profiles"]) == qos[channel.topic]
            assert summary.schemas[channel.schema_id].encoding == "ros2msg"
        pitch = [m.data for _s, ch, m in reader.iter_messages() if ch.topic == "/encoder/pitch"]
        assert [m.name for m in reader.iter_metadata()] == ["rosbag2"]
    t0 = s.start_time_ns
    assert pitch == bagio.jointstate_cdr(s.pitch.t, "pitch", s.pitch["alpha"], s.pitch["alpha_dot"],
                                         bagio.FRAME_ID, t0)


def test_chunks_overlapping_in_log_time_read_in_stamp_order(tmp_path: Path) -> None:
    """A recorder writes in arrival order with log time = header stamp; a late message (an
    estimate stamped with its sample time, published a second later) opens a chunk with an
    earlier log time than the previous chunk's first sensor sample. MCAP allows this (readers
    order by log time); seen in a live session bag: pitch stamps 46.6 s read before 36.6 s."""
    n = 3000
    t_ns = 10_000_000_000 + np.arange(n, dtype=np.int64) * 1_000_000
    pitch = [bagio.jointstate_cdr(np.array([t * 1e-9]), "pitch", np.array([1e-3 * k]),
                                  np.array([0.0]))[0] for k, t in enumerate(t_ns)]
    out = tmp_path / "overlap"
    with bagio.BagWriter(out) as bag:
        bag.write_series("encoder/pitch", t_ns[:1500], pitch[:1500])
        bag.flush()  # chunk 1: pitch 10.0-11.5 s
        late = bagio.jointstate_cdr(np.array([9.0]), "plunge", np.array([0.0]), np.array([0.0]))[0]
        bag.write_raw("plunge", 9_000_000_000, late)  # chunk 2 opens at 9.0 s
        bag.write_series("encoder/pitch", t_ns[1500:], pitch[1500:])
    from mcap.reader import make_reader

    with open(next(out.glob("*.mcap")), "rb") as fh:
        starts = [c.message_start_time for c in make_reader(fh).get_summary().chunk_indexes]
    assert len(starts) == 2 and starts[1] < starts[0]  # the case: chunks out of log-time order
    with warnings.catch_warnings():
        warnings.simplefilter("error", bagio.BagWarning)  # no "stamps out of order"
        s = bagio.read_session(out, require=("pitch",), show_progress=False)
    np.testing.assert_array_equal(np.round(s.pitch.t * 1e3).astype(int), 10_000 + np.arange(n))
    np.testing.assert_allclose(s.pitch.values["alpha"], 1e-3 * np.arange(n))
