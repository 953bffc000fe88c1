"""Rosbag2 input and output (edge module: the only core-side module importing rosbags).

- ``TOPICS``: the fixed sensor topics (DESIGN.md) and their message types.
- ``BagWriter``: write a rosbag2 folder (MCAP or SQLite3), raw CDR or rosbags messages,
  plus bulk serialisation of our fixed-layout messages without rclpy (``jointstate_cdr``,
  ``imu_cdr``, ``twist_stamped_cdr``, ``clock_cdr``, ``diagnostic_array_cdr``).
- ``iter_raw``: every message in time order (for the player).
- ``read_session``: decode the sensor topics in bulk into a ``SessionData``.

Bags are read with rosbags' Reader; a folder whose MCAP file was cut short (a recorder that
died, a copy that stopped) is salvaged by scanning its records up to the cut, with a warning
that names the time of the last message read. Problems are raised as ``BagError`` (or
warned with ``BagWarning``) naming the folder, topic and time.
"""
from __future__ import annotations

import struct
import warnings
from collections.abc import Iterator, Sequence
from functools import lru_cache
from pathlib import Path
from types import TracebackType
from typing import Any

import numpy as np

from aeroelastic_twin.bags import cdr
from aeroelastic_twin.errors import BagError, DataError
from aeroelastic_twin.session.data import SIGNALS, SessionData, Signal

#: Fixed sensor topics (relative names, pushed into a namespace) -> message type.
TOPICS: dict[str, str] = {
    "encoder/pitch": "sensor_msgs/msg/JointState",
    "accelerometer/plunge": "sensor_msgs/msg/Imu",
    "plunge": "sensor_msgs/msg/JointState",
    "tunnel/airspeed": "geometry_msgs/msg/TwistStamped",
    "/clock": "rosgraph_msgs/msg/Clock",
    "/diagnostics": "diagnostic_msgs/msg/DiagnosticArray",
}

#: Joint names used on the JointState topics.
JOINT_NAMES = {"encoder/pitch": "pitch", "plunge": "plunge"}

STORAGES = ("mcap", "sqlite3")

#: Messages decoded per batch (bounds memory on hour-long bags).
BATCH = 200_000


class BagWarning(UserWarning):
    """A recoverable problem in a bag (truncation, NaN samples, stamps out of order)."""


@lru_cache(maxsize=1)
def typestore() -> Any:
    """The rosbags typestore of ROS 2 Jazzy (explicit, never a global default)."""
    from rosbags.typesys import Stores, get_typestore

    return get_typestore(Stores.ROS2_JAZZY)


def resolve_topic(topic: str, namespace: str = "") -> str:
    """Fully qualified name of a relative topic pushed into ``namespace`` ('/ns/encoder/pitch')."""
    if topic.startswith("/"):
        return topic
    ns = namespace.strip("/")
    return f"/{ns}/{topic}" if ns else f"/{topic}"


# --------------------------------------------------------------------------- writing
class BagWriter:
    """Write a new rosbag2 folder (rosbag2 format version 9).

    Parameters
    ----------
    path : folder to create; an existing path is refused (nothing is written over).
    storage : 'mcap' (default) or 'sqlite3'.
    namespace : pushed in front of relative topic names given to ``add_topic``/``write``.

    Use as a context manager; on an exception the bag is closed with what was written.
    """

    def __init__(self, path: str | Path, *, storage: str = "mcap", namespace: str = "") -> None:
        from rosbags.rosbag2 import StoragePlugin

        self.path = Path(path)
        if storage not in STORAGES:
            raise BagError(f"storage = {storage!r}: must be one of {', '.join(STORAGES)}")
        if self.path.exists():
            raise FileExistsError(f"bag folder {self.path} exists already; not writing over it")
        self.storage = storage
        self.namespace = namespace
        self._plugin = StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3
        self._writer: Any = None
        self._connections: dict[str, Any] = {}
        self._types: dict[str, str] = {}
        self.message_count = 0

    def open(self) -> BagWriter:
        from rosbags.rosbag2 import Writer, WriterError

        if not self.path.parent.is_dir():
            raise FileNotFoundError(f"cannot create bag {self.path}: folder {self.path.parent} does not exist")
        try:
            self._writer = Writer(self.path, version=9, storage_plugin=self._plugin)
            self._writer.open()
        except WriterError as exc:
            raise FileExistsError(f"bag folder {self.path}: {exc}") from exc
        return self

    def __enter__(self) -> BagWriter:
        return self.open()

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()

    def close(self) -> None:
        if self._writer is not None:
            writer, self._writer = self._writer, None
            writer.close()

    def flush(self) -> None:
        """Push buffered messages to disk (closes the open MCAP chunk / commits SQLite3), so
        a process killed later leaves a bag that ``read_session`` salvages up to here."""
        storage = getattr(self._writer, "storage", None)
        if storage is None:
            return
        chunk = getattr(storage, "chunk", None)
        if chunk is not None and hasattr(storage, "close_chunk"):
            if chunk.bio.tell():
                storage.close_chunk()
            storage.bio.flush()
        elif hasattr(storage, "conn"):
            storage.conn.commit()

    def add_topic(self, topic: str, msgtype: str | None = None) -> str:
        """Register a topic (type defaults to the fixed one of ``TOPICS``); returns its full name."""
        if self._writer is None:
            raise BagError(f"bag {self.path} is not open")
        if msgtype is None:
            if topic not in TOPICS:
                raise BagError(f"topic {topic}: give its message type (not one of the fixed topics)")
            msgtype = TOPICS[topic]
        name = resolve_topic(topic, self.namespace)
        if name in self._connections:
            if self._types[name] != msgtype:
                raise BagError(f"topic {name} already added with type {self._types[name]}, not {msgtype}")
            return name
        if msgtype not in typestore().types:
            raise BagError(f"topic {name}: unknown message type {msgtype}")
        self._connections[name] = self._writer.add_connection(name, msgtype, typestore=typestore())
        self._types[name] = msgtype
        return name

    def _connection(self, topic: str) -> Any:
        name = resolve_topic(topic, self.namespace)
        if name not in self._connections:
            self.add_topic(topic)
        return self._connections[name]

    def write_raw(self, topic: str, timestamp_ns: int, data: bytes | memoryview) -> None:
        """Write one serialised (CDR) message with receive time ``timestamp_ns`` (ns)."""
        if self._writer is None:
            raise BagError(f"bag {self.path} is not open")
        self._writer.write(self._connection(topic), int(timestamp_ns), data)
        self.message_count += 1

    def write(self, topic: str, timestamp_ns: int, msg: object) -> None:
        """Serialise a rosbags message object and write it."""
        conn = self._connection(topic)
        self.write_raw(topic, timestamp_ns, typestore().serialize_cdr(msg, conn.msgtype))

    def write_series(self, topic: str, timestamps_ns: np.ndarray, datas: Sequence[bytes],
                     msgtype: str | None = None) -> None:
        """Write many serialised messages of one topic."""
        self.add_topic(topic, msgtype)
        conn = self._connection(topic)
        write = self._writer.write
        for ts, data in zip(np.asarray(timestamps_ns, dtype=np.int64).tolist(), datas):
            write(conn, ts, data)
        self.message_count += len(datas)

    def write_interleaved(self, series: dict[str, tuple[np.ndarray, Sequence[bytes]]]) -> None:
        """Write several topics' messages merged in time order (as a recorder would)."""
        topics = list(series)
        for topic in topics:
            self.add_topic(topic)
        conns = [self._connection(t) for t in topics]
        stamps = np.concatenate([np.asarray(series[t][0], dtype=np.int64) for t in topics])
        which = np.concatenate([np.full(len(series[t][1]), k) for k, t in enumerate(topics)])
        local = np.concatenate([np.arange(len(series[t][1])) for t in topics])
        order = np.argsort(stamps, kind="stable")
        datas = [series[t][1] for t in topics]
        write = self._writer.write
        for ts, k, i in zip(stamps[order].tolist(), which[order].tolist(), local[order].tolist()):
            write(conns[k], ts, datas[k][i])
        self.message_count += int(order.size)


# ------------------------------------------------------------- bulk message building
def _header(stamp_ns: int = 0, frame_id: str = "") -> Any:
    t = typestore().types
    sec, nsec = divmod(int(stamp_ns), 1_000_000_000)
    return t["std_msgs/msg/Header"](stamp=t["builtin_interfaces/msg/Time"](sec=sec, nanosec=nsec),
                                    frame_id=frame_id)


@lru_cache(maxsize=32)
def _template(msgtype: str, frame_id: str = "", name: str = "") -> bytes:
    """One message serialised by rosbags, used as the byte template for bulk encoding."""
    t = typestore().types
    z = np.zeros(1)
    if msgtype == "sensor_msgs/msg/JointState":
        msg = t[msgtype](header=_header(0, frame_id), name=[name], position=z, velocity=z.copy(),
                         effort=np.zeros(0))
    elif msgtype == "sensor_msgs/msg/Imu":
        v3, q = t["geometry_msgs/msg/Vector3"], t["geometry_msgs/msg/Quaternion"]
        cov = np.zeros(9)
        cov_o = cov.copy()
        cov_o[0] = -1.0  # REP 145: no orientation estimate
        msg = t[msgtype](header=_header(0, frame_id), orientation=q(x=0.0, y=0.0, z=0.0, w=1.0),
                         orientation_covariance=cov_o, angular_velocity=v3(x=0.0, y=0.0, z=0.0),
                         angular_velocity_covariance=cov.copy(),
                         linear_acceleration=v3(x=0.0, y=0.0, z=0.0),
                         linear_acceleration_covariance=cov.copy())
    elif msgtype == "geometry_msgs/msg/TwistStamped":
        v3 = t["geometry_msgs/msg/Vector3"]
        msg = t[msgtype](header=_header(0, frame_id), twist=t["geometry_msgs/msg/Twist"](
            linear=v3(x=0.0, y=0.0, z=0.0), angular=v3(x=0.0, y=0.0, z=0.0)))
    elif msgtype == "rosgraph_msgs/msg/Clock":
        msg = t[msgtype](clock=t["builtin_interfaces/msg/Time"](sec=0, nanosec=0))
    else:
        raise BagError(f"no bulk template for {msgtype}")
    return bytes(typestore().serialize_cdr(msg, msgtype))


def _stamps_ns(t_s: np.ndarray) -> np.ndarray:
    return np.round(np.asarray(t_s, dtype=np.float64) * 1e9).astype(np.int64)


def jointstate_cdr(t_s: np.ndarray, name: str, position: np.ndarray, velocity: np.ndarray,
                   frame_id: str = "") -> list[bytes]:
    """JointState messages with one joint ``name``; stamps t_s (s), position, velocity (SI)."""
    return cdr.encode_batch(_template("sensor_msgs/msg/JointState", frame_id, name),
                            "sensor_msgs/msg/JointState", _stamps_ns(t_s),
                            {"position[0]": position, "velocity[0]": velocity})


def imu_cdr(t_s: np.ndarray, accel_z: np.ndarray, frame_id: str = "") -> list[bytes]:
    """Imu messages with linear_acceleration.z = accel_z (m/s^2), no orientation (cov[0] = -1)."""
    return cdr.encode_batch(_template("sensor_msgs/msg/Imu", frame_id), "sensor_msgs/msg/Imu",
                            _stamps_ns(t_s), {"linear_acceleration.z": accel_z})


def twist_stamped_cdr(t_s: np.ndarray, linear_x: np.ndarray, frame_id: str = "") -> list[bytes]:
    """TwistStamped messages with twist.linear.x = linear_x (m/s)."""
    return cdr.encode_batch(_template("geometry_msgs/msg/TwistStamped", frame_id),
                            "geometry_msgs/msg/TwistStamped", _stamps_ns(t_s),
                            {"twist.linear.x": linear_x})


def clock_cdr(t_s: np.ndarray) -> list[bytes]:
    """Clock messages at times t_s (s)."""
    return cdr.encode_batch(_template("rosgraph_msgs/msg/Clock"), "rosgraph_msgs/msg/Clock",
                            _stamps_ns(t_s), {})


def diagnostic_array_cdr(t_s: float, statuses: Sequence[dict[str, Any]]) -> bytes:
    """One DiagnosticArray: statuses are dicts {level 0..3, name, message, hardware_id, values}."""
    t = typestore().types
    kv = t["diagnostic_msgs/msg/KeyValue"]
    status = t["diagnostic_msgs/msg/DiagnosticStatus"]
    items = [status(level=int(s.get("level", 0)), name=str(s.get("name", "")),
                    message=str(s.get("message", "")), hardware_id=str(s.get("hardware_id", "")),
                    values=[kv(key=str(k), value=str(v)) for k, v in dict(s.get("values", {})).items()])
             for s in statuses]
    msg = t["diagnostic_msgs/msg/DiagnosticArray"](header=_header(int(_stamps_ns(t_s))), status=items)
    return bytes(typestore().serialize_cdr(msg, "diagnostic_msgs/msg/DiagnosticArray"))


def write_session(path: str | Path, session: SessionData, *, storage: str = "mcap",
                  namespace: str = "", clock: bool = False) -> int:
    """Write the sensor signals of ``session`` to a new bag; returns the message count.

    Receive timestamps equal the header stamps. Empty signals give no topic.
    """
    series: dict[str, tuple[np.ndarray, list[bytes]]] = {}
    if len(session.pitch):
        s = session.pitch
        series["encoder/pitch"] = (_stamps_ns(s.t), jointstate_cdr(s.t, "pitch", s["alpha"], s["alpha_dot"]))
    if len(session.accel):
        s = session.accel
        series["accelerometer/plunge"] = (_stamps_ns(s.t), imu_cdr(s.t, s["h_ddot"]))
    if len(session.plunge):
        s = session.plunge
        series["plunge"] = (_stamps_ns(s.t), jointstate_cdr(s.t, "plunge", s["h"], s["h_dot"]))
    if len(session.airspeed):
        s = session.airspeed
        series["tunnel/airspeed"] = (_stamps_ns(s.t), twist_stamped_cdr(s.t, s["U"]))
    if clock and len(session.pitch):
        series["/clock"] = (_stamps_ns(session.pitch.t), clock_cdr(session.pitch.t))
    if not series:
        raise DataError("session has no samples to write")
    with BagWriter(path, storage=storage, namespace=namespace) as bag:
        bag.write_interleaved(series)
        return bag.message_count


# --------------------------------------------------------------------------- reading
class _Bag:
    """An opened bag: connections (topic, msgtype) and a raw message iterator."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.connections: list[tuple[str, str]] = []
        self.message_count = 0
        self.salvaged = False
        self._reader: Any = None
        self._records: list[tuple[int, str, str, bytes]] | None = None
        self._open()

    def _open(self) -> None:
        from rosbags.rosbag2 import Reader
        from rosbags.rosbag2.errors import ReaderError

        p = self.path
        if not p.exists():
            raise FileNotFoundError(f"bag {p} does not exist")
        if p.is_dir() and not (p / "metadata.yaml").exists() and not list(p.glob("*.mcap")) \
                and not list(p.glob("*.db3")):
            raise BagError(f"bag {p}: folder has no metadata.yaml and no .mcap/.db3 file; not a rosbag2 folder")
        try:
            if p.is_dir() and not (p / "metadata.yaml").exists():
                raise ReaderError("metadata.yaml missing")
            reader = Reader(p)
            reader.open()
        except (ReaderError, FileNotFoundError, KeyError, ValueError, OSError) as exc:
            mcaps = sorted(p.glob("*.mcap")) if p.is_dir() else ([p] if p.suffix == ".mcap" else [])
            if not mcaps:
                raise BagError(f"bag {p} cannot be read: {exc}") from exc
            self._salvage(mcaps, str(exc))
            return
        self._reader = reader
        self.connections = [(c.topic, c.msgtype) for c in reader.connections]
        self.message_count = reader.message_count

    def _salvage(self, files: list[Path], reason: str) -> None:
        records: list[tuple[int, str, str, bytes]] = []
        conns: dict[tuple[str, str], None] = {}
        for f in files:
            got, complete = _scan_mcap(f)
            for rec in got:
                conns[(rec[1], rec[2])] = None
            records.extend(got)
            if not complete:
                last = max((r[0] for r in got), default=None)
                when = f"{last * 1e-9:.6f} s (receive time)" if last is not None else "the start"
                warnings.warn(f"bag {self.path}: {f.name} is truncated ({reason}); read "
                              f"{len(got)} messages up to {when}", BagWarning, stacklevel=3)
        if not records and not conns:
            raise BagError(f"bag {self.path} cannot be read ({reason}) and holds no readable message")
        records.sort(key=lambda r: r[0])
        self._records = records
        self.connections = list(conns)
        self.message_count = len(records)
        self.salvaged = True

    def topics(self) -> dict[str, str]:
        out: dict[str, str] = {}
        for topic, msgtype in self.connections:
            out.setdefault(topic, msgtype)
        return out

    def messages(self, topics: set[str] | None = None) -> Iterator[tuple[str, str, int, bytes]]:
        if self._records is not None:
            for ts, topic, msgtype, data in self._records:
                if topics is None or topic in topics:
                    yield topic, msgtype, ts, data
            return
        from rosbags.rosbag2.errors import ReaderError

        conns = [c for c in self._reader.connections if topics is None or c.topic in topics]
        if not conns:
            return
        last = None
        try:
            for conn, ts, data in self._reader.messages(connections=conns):
                last = ts
                yield conn.topic, conn.msgtype, ts, data
        except (ReaderError, OSError, ValueError, KeyError, struct.error) as exc:
            when = f"{last * 1e-9:.6f} s (receive time)" if last is not None else "the start"
            warnings.warn(f"bag {self.path}: reading stopped after {when}: {exc}", BagWarning,
                          stacklevel=3)

    def close(self) -> None:
        if self._reader is not None:
            self._reader.close()
            self._reader = None


def _scan_mcap(path: Path) -> tuple[list[tuple[int, str, str, bytes]], bool]:
    """Read the messages of an MCAP file record by record, up to where it is cut off.

    Returns (records (log_time ns, topic, msgtype, data), complete?).
    """
    from rosbags.rosbag2.storage_mcap import decompress

    blob = path.read_bytes()
    if blob[:8] != b"\x89MCAP0\r\n":
        return [], False
    schemas: dict[int, str] = {}
    channels: dict[int, tuple[str, str]] = {}
    out: list[tuple[int, str, str, bytes]] = []

    def string(buf: bytes, pos: int) -> tuple[str, int]:
        (n,) = struct.unpack_from("<I", buf, pos)
        return buf[pos + 4:pos + 4 + n].decode("utf-8", "replace"), pos + 4 + n

    def scan(buf: bytes, pos: int, end: int, top: bool) -> bool:
        while pos < end:
            if pos + 9 > end:
                return False
            op = buf[pos]
            (size,) = struct.unpack_from("<Q", buf, pos + 1)
            body = pos + 9
            if body + size > end:
                return False
            if op == 0x03:
                (sid,) = struct.unpack_from("<H", buf, body)
                schemas[sid], _ = string(buf, body + 2)
            elif op == 0x04:
                cid, sid = struct.unpack_from("<HH", buf, body)
                topic, _ = string(buf, body + 4)
                channels[cid] = (topic, schemas.get(sid, ""))
            elif op == 0x05:
                cid, _seq, log_time = struct.unpack_from("<HIQ", buf, body)
                if cid in channels:
                    topic, msgtype = channels[cid]
                    out.append((log_time, topic, msgtype, buf[body + 22:body + size]))
            elif op == 0x06 and top:
                _s, _e, usize, crc = struct.unpack_from("<QQQI", buf, body)
                comp, p = string(buf, body + 28)
                (csize,) = struct.unpack_from("<Q", buf, p)
                try:
                    inner = decompress(buf[p + 8:p + 8 + csize], comp, usize, crc) if comp else \
                        buf[p + 8:p + 8 + csize]
                except Exception:  # noqa: BLE001 - a damaged chunk ends the salvage
                    return False
                scan(bytes(inner), 0, len(inner), False)
            elif op == 0x02 and top:
                return True  # footer: the file is complete
            pos = body + size
        return not top

    complete = scan(blob, 8, len(blob), True)
    return out, complete


def _mcap_files(bag: _Bag) -> list[Path]:
    """The MCAP files of a bag that the chunk-level fast path can read ([] = use the reader)."""
    if bag._reader is None or bag.salvaged or not bag.path.is_dir():
        return []
    if bag._reader.compression_mode not in (None, "", "none"):
        return []
    return sorted(bag.path.glob("*.mcap"))


def _gather(data: np.ndarray, offsets: np.ndarray, size: int) -> np.ndarray:
    """Payloads of ``size`` bytes of the message records starting at ``offsets``."""
    # Row gather on a sliding-window view copies each payload contiguously (fast).
    if size == 0:
        return np.zeros((offsets.size, 0), dtype=np.uint8)
    return np.lib.stride_tricks.sliding_window_view(data, size)[offsets + 31]


def _mcap_rows(files: list[Path], topics: set[str]
               ) -> Iterator[tuple[str, list[tuple[np.ndarray, np.ndarray]]]]:
    """Yield (topic, groups) per chunk and channel, in receive-time order: each group is
    (positions in the chunk's message sequence, (n, length) uint8 payload rows), gathered
    with numpy through the MCAP message indexes (no per-message Python work)."""
    from rosbags.rosbag2.storage_mcap import McapReader, decompress

    for f in files:
        reader = McapReader(f)
        reader.open()
        try:
            wanted = {cid: ch.topic for cid, ch in reader.channels.items() if ch.topic in topics}
            if not reader.chunks:
                raise BagError(f"{f}: MCAP file without chunks")
            bio = reader.bio
            for chunk in reader.chunks:
                cids = [c for c in chunk.message_index_offsets if c in wanted]
                if not cids:
                    continue
                bio.seek(chunk.chunk_start_offset + 9 + 24)
                (crc,) = struct.unpack("<I", bio.read(4))
                bio.seek(chunk.chunk_start_offset + 9 + 40 + len(chunk.compression))
                raw = bio.read(chunk.compressed_size)
                if chunk.compression:
                    raw = decompress(raw, chunk.compression, chunk.uncompressed_size, crc)
                data = np.frombuffer(raw, dtype=np.uint8)
                for cid in cids:
                    bio.seek(chunk.message_index_offsets[cid])
                    head = bio.read(15)
                    if len(head) < 15 or head[0] != 0x07:
                        raise BagError(f"{f}: bad message index at byte {chunk.message_index_offsets[cid]}")
                    (nbytes,) = struct.unpack_from("<I", head, 11)
                    index = np.frombuffer(bio.read(nbytes), dtype=[("t", "<u8"), ("off", "<u8")])
                    order = np.lexsort((index["off"], index["t"]))
                    off = index["off"][order].astype(np.int64)
                    if off.size == 0:
                        continue
                    if off.max() + 31 > data.size:
                        raise BagError(f"{f}: message index points outside its chunk")
                    length = data[(off + 1)[:, None] + np.arange(8)].copy().view("<u8").ravel().astype(np.int64) - 22
                    if np.all(length == length[0]):
                        yield wanted[cid], [(np.arange(off.size), _gather(data, off, int(length[0])))]
                    else:  # strings of varying length: one group per length, order kept
                        yield wanted[cid], [(pos, _gather(data, off[pos], int(length[pos[0]])))
                                            for pos in (np.flatnonzero(length == n)
                                                        for n in np.unique(length))]
        finally:
            reader.close()


def bag_topics(path: str | Path) -> dict[str, str]:
    """Topics of a bag with their message types."""
    bag = _Bag(path)
    try:
        return bag.topics()
    finally:
        bag.close()


def iter_raw(path: str | Path) -> Iterator[tuple[str, str, int, bytes]]:
    """Yield (topic, msgtype, timestamp_ns, cdr_bytes) of every message, in time order."""
    bag = _Bag(path)
    try:
        yield from bag.messages()
    finally:
        bag.close()


def _find_namespace(topics: dict[str, str], namespace: str) -> str:
    """The namespace to read: the one given, else the one holding encoder/pitch if unique."""
    if namespace or resolve_topic("encoder/pitch") in topics:
        return namespace
    found = sorted({t[: -len("/encoder/pitch")] for t in topics if t.endswith("/encoder/pitch")})
    if len(found) == 1:
        return found[0]
    return namespace


def read_session(path: str | Path, *, namespace: str = "", require: Sequence[str] = ("pitch",),
                 show_progress: bool | None = None) -> SessionData:
    """Read the sensor topics of a bag into a ``SessionData`` (bulk CDR decoding).

    Parameters
    ----------
    path : rosbag2 folder (or a single .mcap/.db3 file).
    namespace : namespace the sensor topics were pushed into ('' = root; when '' and the
        root has no encoder/pitch, a unique namespace holding one is used).
    require : signals that must be present ('pitch', 'plunge', 'accel', 'airspeed');
        their absence raises BagError naming the topics.
    show_progress : progress bar on stderr (default: when stderr is a terminal).

    Warnings (``BagWarning``) name topic and time for NaN samples, stamps out of order and
    truncated files; the returned arrays keep the samples as stored (see
    ``SessionData.cleaned``).
    """
    from aeroelastic_twin.progress import progress

    bag = _Bag(path)
    try:
        topics = bag.topics()
        ns = _find_namespace(topics, namespace)
        wanted: dict[str, tuple[str, str]] = {}  # full topic -> (signal name, relative topic)
        for name, (rel, _fields) in SIGNALS.items():
            wanted[resolve_topic(rel, ns)] = (name, rel)
        for full, (name, rel) in list(wanted.items()):
            if full in topics and topics[full] != TOPICS[rel]:
                msg = (f"bag {bag.path}: topic {full} has type {topics[full]}, expected "
                       f"{TOPICS[rel]}")
                if name in require:
                    raise BagError(msg)
                warnings.warn(msg + "; ignored", BagWarning, stacklevel=2)
                del wanted[full]
        missing = [resolve_topic(SIGNALS[n][0], ns) for n in require
                   if resolve_topic(SIGNALS[n][0], ns) not in wanted
                   or resolve_topic(SIGNALS[n][0], ns) not in topics]
        if missing:
            have = ", ".join(f"{t} ({m})" for t, m in sorted(topics.items())) or "none"
            raise BagError(f"bag {bag.path} lacks the needed topic(s) {', '.join(missing)}; "
                           f"it has: {have}")
        decoders = {full: _Decoder(full, rel, name) for full, (name, rel) in wanted.items()
                    if full in topics}
        files = _mcap_files(bag)
        if files:
            for topic, groups in progress(_mcap_rows(files, set(decoders)), "reading bag (chunks)",
                                        enabled=show_progress):
                decoders[topic].add_groups(groups)
        else:
            it = bag.messages(set(decoders))
            total = None
            if not bag.salvaged and bag._reader is not None:
                total = sum(c.msgcount for c in bag._reader.connections if c.topic in decoders) or None
            for topic, _msgtype, _ts, data in progress(it, "reading bag", total=total,
                                                       enabled=show_progress):
                dec = decoders[topic]
                dec.pending.append(data)
                if len(dec.pending) >= BATCH:
                    dec.flush()
        signals: dict[str, Signal] = {}
        for full, dec in decoders.items():
            dec.flush()
            signals[dec.signal] = dec.result()
    finally:
        bag.close()
    for name, (rel, fields) in SIGNALS.items():
        signals.setdefault(name, Signal.empty(resolve_topic(rel, ns), list(fields)))
    session = SessionData(source=str(path), **signals)
    problems = session.problems()
    for p in problems:
        warnings.warn(f"bag {path}: {p}", BagWarning, stacklevel=2)
    empty = [resolve_topic(SIGNALS[n][0], ns) for n in require if len(signals[n]) == 0]
    if empty:
        raise BagError(f"bag {path}: no readable message on topic(s) {', '.join(empty)}")
    return SessionData(source=str(path), notes=tuple(problems), **signals)


class _Decoder:
    """Accumulates one topic's raw messages and decodes them batch by batch."""

    FIELDS = {
        "pitch": ("sensor_msgs/msg/JointState", {"alpha": "position", "alpha_dot": "velocity"}),
        "plunge": ("sensor_msgs/msg/JointState", {"h": "position", "h_dot": "velocity"}),
        "accel": ("sensor_msgs/msg/Imu", {"h_ddot": "linear_acceleration.z"}),
        "airspeed": ("geometry_msgs/msg/TwistStamped", {"U": "twist.linear.x"}),
    }

    def __init__(self, topic: str, rel: str, signal: str) -> None:
        self.topic, self.rel, self.signal = topic, rel, signal
        self.msgtype, self.fields = self.FIELDS[signal]
        self.joint = JOINT_NAMES.get(rel)
        self.pending: list[bytes] = []
        self.t: list[np.ndarray] = []
        self.cols: dict[str, list[np.ndarray]] = {k: [] for k in self.fields}
        self.bad = 0

    def add_groups(self, groups: list[tuple[np.ndarray, np.ndarray]]) -> None:
        """Decode messages given as groups of (positions, equal-length uint8 rows)."""
        src = list(self.fields.values())
        parts = []
        for pos, rows in groups:
            b = cdr.decode_rows(rows, self.msgtype, src, joint=self.joint)
            parts.append(cdr.DecodedBatch(pos[b.index], b.columns, [int(pos[i]) for i in b.misfits]))
        batch = cdr._merge(parts, src) if len(parts) > 1 else parts[0]
        where = {int(p): (rows, k) for pos, rows in groups for k, p in enumerate(pos)} \
            if batch.misfits else {}
        n = sum(len(pos) for pos, _ in groups)
        self._store(batch, n, lambda i: where[i][0][where[i][1]].tobytes())

    def flush(self) -> None:
        if not self.pending:
            return
        datas, self.pending = self.pending, []
        batch = cdr.decode_batch(datas, self.msgtype, list(self.fields.values()), joint=self.joint)
        self._store(batch, len(datas), datas.__getitem__)

    def _store(self, batch: cdr.DecodedBatch, n: int, raw: Any) -> None:
        t = np.empty(n)
        cols = {k: np.empty(n) for k in self.fields}
        t[batch.index] = batch.columns["stamp"]
        for k, s in self.fields.items():
            cols[k][batch.index] = batch.columns[s]
        keep = np.ones(n, dtype=bool)
        for i in batch.misfits:
            try:
                t[i], vals = self._slow(raw(i))
                for k in self.fields:
                    cols[k][i] = vals[k]
            except Exception as exc:  # noqa: BLE001 - a foreign or broken message is reported
                keep[i] = False
                self.bad += 1
                if self.bad <= 3:
                    warnings.warn(f"topic {self.topic}: message {i} of a batch cannot be decoded as "
                                  f"{self.msgtype} ({exc}); skipped", BagWarning, stacklevel=4)
        self.t.append(t[keep])
        for k in self.fields:
            self.cols[k].append(cols[k][keep])

    def _slow(self, data: bytes) -> tuple[float, dict[str, float]]:
        msg = typestore().deserialize_cdr(data, self.msgtype)
        stamp = msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9
        if self.msgtype == "sensor_msgs/msg/JointState":
            names = list(msg.name)
            j = names.index(self.joint) if self.joint in names else 0
            if len(msg.position) <= j:
                raise DataError(f"JointState without position for joint {self.joint}")
            vel = msg.velocity[j] if len(msg.velocity) > j else np.nan
            vals = dict(zip(self.fields, (msg.position[j], vel)))
        elif self.msgtype == "sensor_msgs/msg/Imu":
            vals = {"h_ddot": msg.linear_acceleration.z}
        else:
            vals = {"U": msg.twist.linear.x}
        return stamp, vals

    def result(self) -> Signal:
        t = np.concatenate(self.t) if self.t else np.zeros(0)
        return Signal(self.topic, t, {k: (np.concatenate(v) if v else np.zeros(0))
                                      for k, v in self.cols.items()})
