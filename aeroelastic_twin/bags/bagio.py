"""Rosbag2 input and output (edge module, with bags/storage.py the only core-side code
importing rosbags and mcap).

- ``TOPICS``: the fixed sensor topics (docs/interfaces.md) and their message types.
- ``BagWriter``: write a rosbag2 folder (MCAP or SQLite3, bags/storage.py) with each topic's
  offered QoS, raw CDR or rosbags messages, plus bulk serialisation of our fixed-layout
  messages without rclpy (``jointstate_cdr``, ``imu_cdr``, ``twist_stamped_cdr``,
  ``clock_cdr``, ``diagnostic_array_cdr``); ``header_stamp_ns`` for log time = stamp.
- ``iter_raw``: every message in log-time order (for the player).
- ``read_session``: decode the sensor topics in bulk into a ``SessionData``.
- ``bag_rig``: the rig parameters a bag was made with (``custom_data``, ``RIG_KEY``), so that
  ``analyse`` runs the model-based margin without ``--config``.

Complete bags are read with rosbags' Reader, MCAP payloads in bulk through the ``mcap``
library (summary, chunks). A folder without metadata.yaml or whose MCAP file was cut short
(a recorder killed by SIGKILL, a copy that stopped) is salvaged from its .mcap or .db3
files, with a warning naming what was read, up to which time, and what was lost. Problems
are raised as ``BagError`` (or warned with ``BagWarning``) naming the folder, topic and time.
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
from aeroelastic_twin.bags.storage import (
    McapStorage,
    Sqlite3Storage,
    early_metadata,
    embedded_metadata,
    metadata_yaml,
    qos_profiles,
    scan_mcap,
    scan_sqlite3,
    sqlite3_topics,
)
from aeroelastic_twin.errors import BagError, DataError
from aeroelastic_twin.interface import (
    ACCEL,
    ALL_TOPICS,
    CLOCK_TOPIC,
    DIAGNOSTICS_TOPIC,
    FRAME_ID,
    JOINT_NAMES,
    PITCH,
    PLUNGE,
    SENSOR_TOPICS,
    SPEED,
    QosSpec,
)
from aeroelastic_twin.session.data import SIGNALS, SessionData, Signal

#: Fixed sensor topics (relative names, pushed into a namespace) -> message type.
TOPICS: dict[str, str] = {**SENSOR_TOPICS, CLOCK_TOPIC[0]: CLOCK_TOPIC[1],
                           DIAGNOSTICS_TOPIC[0]: DIAGNOSTICS_TOPIC[1]}

STORAGES = ("mcap", "sqlite3")

#: Messages decoded per batch (bounds memory on hour-long bags).
BATCH = 200_000

#: custom_data keys (metadata.yaml, rosbag2 format 9: a map of string to string) of the rig a
#: bag was made with: its full parameter set as YAML (physics.parameters layout) and its name.
RIG_KEY = "aeroelastic_twin.rig"
RIG_NAME_KEY = "aeroelastic_twin.rig_name"
#: Name of the MCAP metadata record holding the same entries, written when the bag opens.
EARLY_METADATA = "aeroelastic_twin"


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
def topic_qos(name: str) -> QosSpec:
    """The offered QoS of a topic: the interface's (by relative name, any namespace), else
    rclpy's default profile (keep last 10, reliable, volatile)."""
    for rel, topic in ALL_TOPICS.items():
        if name == rel or (not rel.startswith("/") and name.endswith("/" + rel)):
            return topic.qos
    return QosSpec(depth=10)


def header_stamp_ns(data: bytes | memoryview) -> int:
    """The header stamp (ns) of a serialised stamped message (Header first, or a Clock):
    the log time that makes a bag's time base equal to its messages' stamps."""
    if len(data) < 12:
        raise BagError(f"message of {len(data)} bytes has no header stamp")
    order = "<" if data[1] == 1 else ">"  # CDR encapsulation: 0x0001 little, 0x0000 big endian
    sec, nsec = struct.unpack_from(order + "iI", data, 4)
    return sec * 1_000_000_000 + nsec


@lru_cache(maxsize=64)
def _msgdef(msgtype: str) -> tuple[str, str]:
    """(ros2msg definition text, RIHS01 type hash) of a message type, as rosbag2 stores them."""
    store = typestore()
    return store.generate_msgdef(msgtype, ros_version=2)[0], store.hash_rihs01(msgtype)


class BagWriter:
    """Write a new rosbag2 folder (format version 9), readable by ros2 bag, rosbags and the
    ``mcap`` tools.

    Parameters
    ----------
    path : folder to create; an existing path is refused (nothing is written over).
    storage : 'mcap' (default; Foxglove's ``mcap`` writer) or 'sqlite3' (stdlib sqlite3).
    namespace : pushed in front of relative topic names given to ``add_topic``/``write``.
    rig : RigParameters the session was made with, stored in ``custom_data`` (``RIG_KEY``,
        read back by ``bag_rig``); None stores none.

    Log times are whatever the caller gives (ns since the epoch of its clock): the receive
    time for a recorder, or the header stamp (``header_stamp_ns``) for one time base.
    Each topic's offered QoS goes into metadata.yaml (and the storage file) in rosbag2's
    form. ``flush`` puts everything written so far on disk; a process killed later leaves
    a bag that ``read_session`` salvages up to the last flush. Use as a context manager; on
    an exception the bag is closed with what was written.
    """

    def __init__(self, path: str | Path, *, storage: str = "mcap", namespace: str = "",
                 rig: Any = None) -> None:
        self.path = Path(path)
        if storage not in STORAGES:
            raise BagError(f"storage = {storage!r}: must be one of {', '.join(STORAGES)}")
        if self.path.exists():
            raise FileExistsError(f"bag folder {self.path} exists already; not writing over it")
        self.storage = storage
        self.namespace = namespace
        self.custom_data = rig_custom_data(rig) if rig is not None else {}
        self._store: McapStorage | Sqlite3Storage | None = None
        self._topics: dict[str, Any] = {}
        self.message_count = 0

    def open(self) -> BagWriter:
        if not self.path.parent.is_dir():
            raise FileNotFoundError(f"cannot create bag {self.path}: folder {self.path.parent} does not exist")
        try:
            self.path.mkdir()
        except FileExistsError as exc:
            raise FileExistsError(f"bag folder {self.path} exists already; not writing over it") from exc
        self._store = McapStorage(self.path) if self.storage == "mcap" else Sqlite3Storage(self.path)
        if self.custom_data and isinstance(self._store, McapStorage):
            # at once, so that the bag of a killed recorder still carries its rig
            self._store.write_metadata(EARLY_METADATA, self.custom_data)
        return self

    def __enter__(self) -> BagWriter:
        return self.open()

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()

    def close(self) -> None:
        """Finish the storage file and write metadata.yaml."""
        if self._store is not None:
            store, self._store = self._store, None
            text = metadata_yaml(store, self.storage, self.custom_data)
            store.close(text)
            (self.path / "metadata.yaml").write_text(text)

    def flush(self) -> None:
        """Push buffered messages to disk (MCAP: the open chunk; SQLite3: a commit)."""
        if self._store is not None:
            self._store.flush()

    def add_topic(self, topic: str, msgtype: str | None = None,
                  qos: QosSpec | list[dict[str, Any]] | None = None) -> str:
        """Register a topic (type defaults to the fixed one of ``TOPICS``; QoS to the
        interface's, see ``topic_qos``); returns its full name."""
        if self._store is None:
            raise BagError(f"bag {self.path} is not open")
        if msgtype is None:
            if topic not in TOPICS:
                raise BagError(f"topic {topic}: give its message type (not one of the fixed topics)")
            msgtype = TOPICS[topic]
        name = resolve_topic(topic, self.namespace)
        if name in self._topics:
            if self._topics[name].msgtype != msgtype:
                raise BagError(f"topic {name} already added with type "
                               f"{self._topics[name].msgtype}, not {msgtype}")
            return name
        if msgtype not in typestore().types:
            raise BagError(f"topic {name}: unknown message type {msgtype}")
        if qos is None:
            qos = topic_qos(name)
        profiles = qos_profiles(qos) if isinstance(qos, QosSpec) else list(qos)
        if not profiles:
            raise BagError(f"topic {name}: offered_qos_profiles must not be empty")
        self._topics[name] = self._store.add_topic(name, msgtype, *_msgdef(msgtype), profiles)
        return name

    def _topic(self, topic: str, msgtype: str | None = None) -> Any:
        name = resolve_topic(topic, self.namespace)
        if name not in self._topics:
            self.add_topic(topic, msgtype)
        return self._topics[name]

    def write_raw(self, topic: str, timestamp_ns: int, data: bytes | memoryview) -> None:
        """Write one serialised (CDR) message with log time ``timestamp_ns`` (ns)."""
        if self._store is None:
            raise BagError(f"bag {self.path} is not open")
        self._store.write(self._topic(topic), int(timestamp_ns), data)
        self.message_count += 1

    def write(self, topic: str, timestamp_ns: int, msg: object) -> None:
        """Serialise a rosbags message object and write it."""
        t = self._topic(topic)
        self.write_raw(topic, timestamp_ns, typestore().serialize_cdr(msg, t.msgtype))

    def write_series(self, topic: str, timestamps_ns: np.ndarray, datas: Sequence[bytes],
                     msgtype: str | None = None) -> None:
        """Write many serialised messages of one topic."""
        if self._store is None:
            raise BagError(f"bag {self.path} is not open")
        self._store.write_many(self._topic(topic, msgtype),
                               np.asarray(timestamps_ns, dtype=np.int64).tolist(), datas)
        self.message_count += len(datas)

    def write_interleaved(self, series: dict[str, tuple[np.ndarray, Sequence[bytes]]]) -> None:
        """Write several topics' messages merged in time order (as a recorder would)."""
        if self._store is None:
            raise BagError(f"bag {self.path} is not open")
        topics = [self._topic(t) for t in series]
        stamps = np.concatenate([np.asarray(s[0], dtype=np.int64) for s in series.values()])
        which = np.concatenate([np.full(len(s[1]), k) for k, s in enumerate(series.values())])
        local = np.concatenate([np.arange(len(s[1])) for s in series.values()])
        order = np.argsort(stamps, kind="stable")
        datas = [s[1] for s in series.values()]
        ks = which[order].tolist()
        self._store.write_sorted([topics[k] for k in ks], stamps[order].tolist(),
                                 [datas[k][i] for k, i in zip(ks, local[order].tolist())])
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
        unknown = cov.copy()
        unknown[0] = -1.0  # REP 145: this quantity is not measured
        msg = t[msgtype](header=_header(0, frame_id), orientation=q(x=0.0, y=0.0, z=0.0, w=1.0),
                         orientation_covariance=unknown, angular_velocity=v3(x=0.0, y=0.0, z=0.0),
                         angular_velocity_covariance=unknown.copy(),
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


def stamps_ns(t_s: np.ndarray, t0_ns: int = 0) -> np.ndarray:
    """Integer stamps (ns): ``t0_ns`` plus times ``t_s`` (s) rounded to the nanosecond."""
    return int(t0_ns) + np.round(np.asarray(t_s, dtype=np.float64) * 1e9).astype(np.int64)


def jointstate_cdr(t_s: np.ndarray, name: str, position: np.ndarray, velocity: np.ndarray,
                   frame_id: str = "", t0_ns: int = 0) -> list[bytes]:
    """JointState messages with one joint ``name``; stamps t0_ns + t_s (s), position,
    velocity (SI)."""
    return cdr.encode_batch(_template("sensor_msgs/msg/JointState", frame_id, name),
                            "sensor_msgs/msg/JointState", stamps_ns(t_s, t0_ns),
                            {"position[0]": position, "velocity[0]": velocity})


def imu_cdr(t_s: np.ndarray, accel_z: np.ndarray, frame_id: str = "", t0_ns: int = 0) -> list[bytes]:
    """Imu messages with linear_acceleration.z = accel_z (m/s^2); orientation and angular
    velocity are not measured (REP 145: their covariance[0] = -1)."""
    return cdr.encode_batch(_template("sensor_msgs/msg/Imu", frame_id), "sensor_msgs/msg/Imu",
                            stamps_ns(t_s, t0_ns), {"linear_acceleration.z": accel_z})


def twist_stamped_cdr(t_s: np.ndarray, linear_x: np.ndarray, frame_id: str = "",
                      t0_ns: int = 0) -> list[bytes]:
    """TwistStamped messages with twist.linear.x = linear_x (m/s)."""
    return cdr.encode_batch(_template("geometry_msgs/msg/TwistStamped", frame_id),
                            "geometry_msgs/msg/TwistStamped", stamps_ns(t_s, t0_ns),
                            {"twist.linear.x": linear_x})


def clock_cdr(t_s: np.ndarray, t0_ns: int = 0) -> list[bytes]:
    """Clock messages at times t0_ns + t_s (s)."""
    return cdr.encode_batch(_template("rosgraph_msgs/msg/Clock"), "rosgraph_msgs/msg/Clock",
                            stamps_ns(t_s, t0_ns), {})


def diagnostic_array_cdr(t_s: float, statuses: Sequence[dict[str, Any]]) -> bytes:
    """One DiagnosticArray: statuses are dicts {level 0..3, name, message, hardware_id, values}."""
    t = typestore().types
    kv = t["diagnostic_msgs/msg/KeyValue"]
    status = t["diagnostic_msgs/msg/DiagnosticStatus"]
    items = [status(level=int(s.get("level", 0)), name=str(s.get("name", "")),
                    message=str(s.get("message", "")), hardware_id=str(s.get("hardware_id", "")),
                    values=[kv(key=str(k), value=str(v)) for k, v in dict(s.get("values", {})).items()])
             for s in statuses]
    msg = t["diagnostic_msgs/msg/DiagnosticArray"](header=_header(int(stamps_ns(t_s))), status=items)
    return bytes(typestore().serialize_cdr(msg, "diagnostic_msgs/msg/DiagnosticArray"))


def write_session(path: str | Path, session: SessionData, *, storage: str = "mcap",
                  namespace: str = "", clock: bool = False, frame_id: str = FRAME_ID,
                  rig: Any = None) -> int:
    """Write the sensor signals of ``session`` to a new bag; returns the message count.

    Header stamps are ``session.start_time_ns`` + t; log times equal them. Empty signals
    give no topic. ``rig``: the RigParameters the session was made with (stored, see
    ``BagWriter``), None when unknown (a lab import).
    """
    t0 = int(session.start_time_ns)
    series: dict[str, tuple[np.ndarray, list[bytes]]] = {}
    if len(session.pitch):
        s = session.pitch
        series[PITCH] = (stamps_ns(s.t, t0), jointstate_cdr(
            s.t, JOINT_NAMES[PITCH], s["alpha"], s["alpha_dot"], frame_id, t0))
    if len(session.accel):
        s = session.accel
        series[ACCEL] = (stamps_ns(s.t, t0), imu_cdr(s.t, s["h_ddot"], frame_id, t0))
    if len(session.plunge):
        s = session.plunge
        series[PLUNGE] = (stamps_ns(s.t, t0), jointstate_cdr(s.t, JOINT_NAMES[PLUNGE], s["h"], s["h_dot"],
                                                             frame_id, t0))
    if len(session.airspeed):
        s = session.airspeed
        series[SPEED] = (stamps_ns(s.t, t0), twist_stamped_cdr(s.t, s["U"], frame_id, t0))
    if clock and len(session.pitch):
        series["/clock"] = (stamps_ns(session.pitch.t, t0), clock_cdr(session.pitch.t, t0))
    if not series:
        raise DataError("session has no samples to write")
    with BagWriter(path, storage=storage, namespace=namespace, rig=rig) as bag:
        bag.write_interleaved(series)
        return bag.message_count


# ------------------------------------------------------------------------ the bag's rig
def rig_custom_data(params: Any) -> dict[str, str]:
    """The custom_data entries that carry ``params`` (RigParameters): YAML text, name."""
    import yaml

    return {RIG_KEY: yaml.safe_dump(params.to_dict(), sort_keys=False), RIG_NAME_KEY: str(params.name)}


def _one_line(text: str) -> str:
    return " ".join(str(text).split())


def bag_custom_data(path: str | Path) -> dict[str, Any]:
    """A bag's custom_data: from metadata.yaml, else (no metadata.yaml, or a single storage
    file) from the metadata its closed storage file carries; {} when none is found."""
    import yaml

    p = Path(path)
    meta = p / "metadata.yaml" if p.is_dir() else None
    if meta is not None and meta.is_file():
        texts = [meta.read_text(encoding="utf-8", errors="replace")]
    else:
        files = sorted([*p.glob("*.mcap"), *p.glob("*.db3")]) if p.is_dir() else [p]
        texts = [t for t in map(embedded_metadata, files) if t]
    for text in texts:
        try:
            doc = yaml.safe_load(text)
        except yaml.YAMLError:
            continue  # rosbags reports an unreadable metadata.yaml when the bag is read
        info = doc.get("rosbag2_bagfile_information") if isinstance(doc, dict) else None
        custom = info.get("custom_data") if isinstance(info, dict) else None
        if isinstance(custom, dict):
            return custom
    if meta is None or not meta.is_file():  # a killed recorder's MCAP: the record written at open
        for f in sorted(p.glob("*.mcap")) if p.is_dir() else ([p] if p.suffix == ".mcap" else []):
            early = early_metadata(f, EARLY_METADATA)
            if early:
                return early
    return {}


def bag_rig(path: str | Path) -> tuple[Any, str]:
    """The RigParameters a bag was made with (custom_data ``RIG_KEY``), and a reason.

    Returns (params, "") when the bag carries a readable rig; (None, "") when it carries
    none (ros2 bag record, a lab import); (None, one-line reason naming the field, the
    value and its unit) when the entry is there but unreadable: not YAML, not a mapping,
    or a parameter that fails the rig's checks (NaN, negative, missing). Never raises for
    the entry's content: the caller goes on without the model.
    """
    import yaml

    from aeroelastic_twin.errors import ConfigFileError, ParameterError
    from aeroelastic_twin.physics.parameters import parameters_from_dict

    custom = bag_custom_data(path)
    if RIG_KEY not in custom:
        return None, ""
    text, name = custom[RIG_KEY], custom.get(RIG_NAME_KEY, "")
    where = f"bag {path}: custom_data {RIG_KEY}" + (f" ({name})" if name else "")
    if not isinstance(text, str):
        return None, f"{where} = {text!r}: expected the rig YAML as a string, got {type(text).__name__}"
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        return None, _one_line(f"{where}: not valid YAML: {exc}")
    try:
        return parameters_from_dict(data, source=where), ""
    except (ConfigFileError, ParameterError, TypeError, ValueError) as exc:
        return None, _one_line(f"{where}: {exc}" if where not in str(exc) else str(exc))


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
            self._salvage(p, str(exc), exc)
            return
        self._reader = reader
        self.connections = [(c.topic, c.msgtype) for c in reader.connections]
        self.message_count = reader.message_count

    def _salvage(self, p: Path, reason: str, exc: Exception) -> None:
        """Read the storage files directly (no metadata.yaml, or a file cut short): a
        recorder killed by SIGKILL leaves such a bag. A warning states what was lost."""
        def files(suffix: str) -> list[Path]:
            return sorted(p.glob(f"*{suffix}")) if p.is_dir() else ([p] if p.suffix == suffix else [])

        mcaps, dbs = files(".mcap"), files(".db3")
        if not mcaps and not dbs:
            raise BagError(f"bag {p} cannot be read: {exc}") from exc
        records: list[tuple[int, str, str, bytes]] = []
        conns: dict[tuple[str, str], None] = {}
        for f in mcaps:
            got, complete = scan_mcap(f)
            conns.update(dict.fromkeys((r[1], r[2]) for r in got))
            records.extend(got)
            if complete:
                warnings.warn(f"bag {self.path}: {f.name} read without metadata.yaml ({reason}); "
                              f"read {_span(got)}; the file is complete, nothing lost",
                              BagWarning, stacklevel=3)
            else:
                warnings.warn(f"bag {self.path}: {f.name} is truncated ({reason}); read "
                              f"{_span(got)}; lost: what followed the cut (the data since the "
                              "writer's last flush)", BagWarning, stacklevel=3)
        for f in dbs:
            got = scan_sqlite3(f)
            conns.update(dict.fromkeys(sqlite3_topics(f)))
            records.extend(got)
            warnings.warn(f"bag {self.path}: {f.name} read without metadata.yaml ({reason}); "
                          f"read {_span(got)}; lost: any messages after the writer's last "
                          "commit (its last flush)", BagWarning, stacklevel=3)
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
            when = f"{last * 1e-9:.6f} s (log time)" if last is not None else "the start"
            warnings.warn(f"bag {self.path}: reading stopped after {when}: {exc}", BagWarning,
                          stacklevel=3)

    def close(self) -> None:
        if self._reader is not None:
            self._reader.close()
            self._reader = None


def _span(records: list[tuple[int, str, str, bytes]]) -> str:
    """'N messages up to T s (log time)' of salvaged records."""
    if not records:
        return "no message"
    last = max(r[0] for r in records)
    return f"{len(records)} messages up to {last * 1e-9:.6f} s (log time)"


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


def _chunk_bytes(fh: Any, index: Any) -> np.ndarray:
    """The uncompressed records of the chunk that ``index`` (an MCAP ChunkIndex) points at."""
    from mcap.data_stream import ReadDataStream
    from mcap.records import Chunk
    from mcap.stream_reader import get_chunk_data_stream

    fh.seek(index.chunk_start_offset + 9)  # past the record's opcode (1) and length (8)
    chunk = Chunk.read(ReadDataStream(fh))
    stream, size = get_chunk_data_stream(chunk, validate_crc=False)
    return np.frombuffer(stream.read(size), dtype=np.uint8)


def _message_index(fh: Any, offset: int, f: Path) -> tuple[np.ndarray, int]:
    """Offsets in its chunk of one channel's messages, in log-time order, and the first log
    time (ns), from the Message Index record at ``offset`` (MCAP spec: opcode 0x07, channel
    id, then (time, offset) u64 pairs), read with numpy in one go."""
    fh.seek(offset)
    head = fh.read(15)
    if len(head) < 15 or head[0] != 0x07:
        raise BagError(f"{f}: bad message index at byte {offset}")
    (nbytes,) = struct.unpack_from("<I", head, 11)
    index = np.frombuffer(fh.read(nbytes), dtype=[("t", "<u8"), ("off", "<u8")])
    order = np.lexsort((index["off"], index["t"]))
    first = int(index["t"][order[0]]) if order.size else 0
    return index["off"][order].astype(np.int64), first


def _mcap_rows(files: list[Path], topics: set[str]
               ) -> Iterator[tuple[str, list[tuple[np.ndarray, np.ndarray]], int]]:
    """Yield (topic, groups, first log time ns) per chunk and channel: each group is
    (positions in the chunk's message sequence, (n, length) uint8 payload rows), gathered
    with numpy through the MCAP message indexes (no per-message Python work). The summary
    (channels, chunk indexes) and the chunks are read with the ``mcap`` library."""
    from mcap.reader import make_reader

    for f in files:
        with open(f, "rb") as fh:
            summary = make_reader(fh).get_summary()
            if summary is None or not summary.chunk_indexes:
                raise BagError(f"{f}: MCAP file without a summary or chunks")
            wanted = {cid: ch.topic for cid, ch in summary.channels.items() if ch.topic in topics}
            for chunk in sorted(summary.chunk_indexes, key=lambda c: c.message_start_time):
                cids = [c for c in chunk.message_index_offsets if c in wanted]
                if not cids:
                    continue
                data = _chunk_bytes(fh, chunk)
                for cid in cids:
                    off, first = _message_index(fh, chunk.message_index_offsets[cid], f)
                    if off.size == 0:
                        continue
                    if off.max() + 31 > data.size:
                        raise BagError(f"{f}: message index points outside its chunk")
                    # Message record: opcode, u64 length, then 22 bytes of ids and times.
                    length = data[(off + 1)[:, None] + np.arange(8)].copy().view("<u8").ravel() \
                        .astype(np.int64) - 22
                    if np.all(length == length[0]):
                        yield wanted[cid], [(np.arange(off.size), _gather(data, off, int(length[0])))], first
                    else:  # strings of varying length: one group per length, order kept
                        yield wanted[cid], [(pos, _gather(data, off[pos], int(length[pos[0]])))
                                            for pos in (np.flatnonzero(length == n)
                                                        for n in np.unique(length))], first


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
    if namespace or resolve_topic(PITCH) in topics:
        return namespace
    found = sorted({t[: -len("/" + PITCH)] for t in topics if t.endswith("/" + PITCH)})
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
            for topic, groups, first in progress(_mcap_rows(files, set(decoders)), "reading bag (chunks)",
                                                 enabled=show_progress):
                decoders[topic].add_groups(groups, first)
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
        for dec in decoders.values():
            dec.flush()
        origin = time_origin_ns([dec.first_ns() for dec in decoders.values()])
        for dec in decoders.values():
            signals[dec.signal] = dec.result(origin)
    finally:
        bag.close()
    for name, (rel, fields) in SIGNALS.items():
        signals.setdefault(name, Signal.empty(resolve_topic(rel, ns), list(fields)))
    session = SessionData(source=str(path), start_time_ns=origin, **signals)
    problems = session.problems()
    for p in problems:
        warnings.warn(f"bag {path}: {p}", BagWarning, stacklevel=2)
    empty = [resolve_topic(SIGNALS[n][0], ns) for n in require if len(signals[n]) == 0]
    if empty:
        raise BagError(f"bag {path}: no readable message on topic(s) {', '.join(empty)}")
    return SessionData(source=str(path), notes=tuple(problems), start_time_ns=origin, **signals)


#: Stamps from this on (ns; 1973-03-03) are taken as wall-clock (epoch) time, not
#: simulation time from 0, which no session of the rig lasts as long as.
EPOCH_STAMPS_NS = 100_000_000 * 1_000_000_000


def time_origin_ns(firsts: Sequence[int | None]) -> int:
    """t = 0 of a session read from a bag (ns): the whole second at or before its first
    stamp when the stamps are wall-clock time (``EPOCH_STAMPS_NS`` on), else 0, so that
    simulation-time stamps read unchanged."""
    known = [f for f in firsts if f is not None]
    if not known or min(known) < EPOCH_STAMPS_NS:
        return 0
    return min(known) // 1_000_000_000 * 1_000_000_000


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
        self.t_ns: list[np.ndarray] = []
        self.cols: dict[str, list[np.ndarray]] = {k: [] for k in self.fields}
        # Log time of each stored piece's first message: chunks of an MCAP file may overlap in
        # log time (a late message, e.g. an estimate stamped with its sample time, opens a
        # chunk early), so pieces are put in log-time order at the end.
        self.piece_ns: list[int] = []
        self.bad = 0

    def add_groups(self, groups: list[tuple[np.ndarray, np.ndarray]], first_ns: int) -> None:
        """Decode messages given as groups of (positions, equal-length uint8 rows), the first
        of them logged at ``first_ns``."""
        src = list(self.fields.values())
        parts = []
        for pos, rows in groups:
            b = cdr.decode_rows(rows, self.msgtype, src, joint=self.joint)
            parts.append(cdr.DecodedBatch(pos[b.index], b.columns, [int(pos[i]) for i in b.misfits]))
        batch = cdr._merge(parts, src) if len(parts) > 1 else parts[0]
        where = {int(p): (rows, k) for pos, rows in groups for k, p in enumerate(pos)} \
            if batch.misfits else {}
        n = sum(len(pos) for pos, _ in groups)
        self._store(batch, n, lambda i: where[i][0][where[i][1]].tobytes(), first_ns)

    def flush(self) -> None:
        if not self.pending:
            return
        datas, self.pending = self.pending, []
        batch = cdr.decode_batch(datas, self.msgtype, list(self.fields.values()), joint=self.joint)
        # the reader yields in log-time order: pieces keep their arrival order
        self._store(batch, len(datas), datas.__getitem__, self.piece_ns[-1] if self.piece_ns else 0)

    def _store(self, batch: cdr.DecodedBatch, n: int, raw: Any, first_ns: int) -> None:
        t = np.empty(n, dtype=np.int64)
        cols = {k: np.empty(n) for k in self.fields}
        t[batch.index] = batch.columns["stamp_ns"]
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
        self.t_ns.append(t[keep])
        self.piece_ns.append(first_ns)
        for k in self.fields:
            self.cols[k].append(cols[k][keep])

    def _slow(self, data: bytes) -> tuple[int, dict[str, float]]:
        msg = typestore().deserialize_cdr(data, self.msgtype)
        stamp = int(msg.header.stamp.sec) * 1_000_000_000 + int(msg.header.stamp.nanosec)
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

    def first_ns(self) -> int | None:
        """The earliest stamp decoded (ns), None if none."""
        firsts = [int(t.min()) for t in self.t_ns if t.size]
        return min(firsts) if firsts else None

    def result(self, origin_ns: int = 0) -> Signal:
        """The decoded samples, times in s after ``origin_ns`` (exact integer subtraction)."""
        order = np.argsort(np.asarray(self.piece_ns, dtype=np.int64), kind="stable")
        t = (np.concatenate([self.t_ns[i] for i in order]) - origin_ns) * 1e-9 if self.t_ns else np.zeros(0)
        return Signal(self.topic, t, {k: (np.concatenate([v[i] for i in order]) if v else np.zeros(0))
                                      for k, v in self.cols.items()})
