"""Rosbag2 storage without private library internals: writing (MCAP to its spec, SQLite3
with the stdlib), metadata.yaml, QoS profiles, and reading what a killed recorder left
(Foxglove's ``mcap`` reader, the stdlib ``sqlite3``).

- ``qos_profiles``: a topic's offered QoS in rosbag2's metadata form (format version 9).
- ``McapStorage`` / ``Sqlite3Storage``: one storage file each, with ``add_topic``,
  ``write``, ``flush`` (the data written so far survives a SIGKILL) and ``close``.
- ``metadata_yaml``: the rosbag2 ``metadata.yaml`` text of a finished bag (with its
  ``custom_data``; the same text goes into the storage file: the MCAP ``rosbag2`` metadata
  record's ``serialized_metadata``, the SQLite3 ``metadata`` table).
- ``scan_mcap`` / ``scan_sqlite3``: every readable message of a storage file with no
  metadata.yaml, or an MCAP file cut short, as (log time ns, topic, type, CDR) records.

Layouts: the MCAP spec (https://mcap.dev/spec, profile ``ros2``) and rosbag2's SQLite3
schema version 4 (Jazzy), as rosbag2 and rosbags write them.
"""
from __future__ import annotations

import sqlite3
import struct
import zlib
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from aeroelastic_twin.interface import QosSpec

#: Deadline, lifespan and lease duration: {0, 0} is RMW_DURATION_UNSPECIFIED, the RMW
#: default that the twin's publishers use (rclpy's default profile).
UNSPECIFIED = {"sec": 0, "nsec": 0}
#: Bytes of the open MCAP chunk before it is written out (about 4 s at the default rates).
CHUNK_BYTES = 1024 * 1024
LIBRARY = "aeroelastic_twin"
MAGIC = b"\x89MCAP0\r\n"


def qos_profiles(spec: QosSpec) -> list[dict[str, Any]]:
    """Offered QoS of one publisher in rosbag2's metadata.yaml form (version 9, Jazzy):
    policy names as lower-case strings, durations as {sec, nsec}."""
    return [{
        "history": spec.history, "depth": int(spec.depth), "reliability": spec.reliability,
        "durability": spec.durability, "deadline": dict(UNSPECIFIED),
        "lifespan": dict(UNSPECIFIED), "liveliness": "automatic",
        "liveliness_lease_duration": dict(UNSPECIFIED),
        "avoid_ros_namespace_conventions": False,
    }]


def qos_text(profiles: list[dict[str, Any]]) -> str:
    """The QoS list as the YAML string rosbag2 stores in MCAP channels and SQLite3 topics."""
    return yaml.safe_dump(profiles, sort_keys=False).strip()


class _Topic:
    """A registered topic: id, name, type, message definition, hash, QoS, message count."""

    def __init__(self, tid: int, name: str, msgtype: str, msgdef: str, digest: str,
                 qos: list[dict[str, Any]]) -> None:
        self.id, self.name, self.msgtype = tid, name, msgtype
        self.msgdef, self.digest, self.qos = msgdef, digest, qos
        self.count = 0
        self.first_ns: int | None = None
        self.last_ns: int | None = None


class _Storage:
    """Common bookkeeping of the two storage files (counts and time span)."""

    suffix = ""

    def __init__(self, folder: Path) -> None:
        self.file = folder / f"{folder.name}{self.suffix}"
        self.topics: dict[str, _Topic] = {}
        self.start_ns: int | None = None
        self.end_ns: int | None = None

    def _register(self, name: str, msgtype: str, msgdef: str, digest: str,
                  qos: list[dict[str, Any]]) -> _Topic:
        topic = _Topic(len(self.topics) + 1, name, msgtype, msgdef, digest, qos)
        self.topics[name] = topic
        return topic

    def _count(self, topic: _Topic, first_ns: int, last_ns: int, n: int) -> None:
        topic.count += n
        topic.first_ns = first_ns if topic.first_ns is None else min(topic.first_ns, first_ns)
        topic.last_ns = last_ns if topic.last_ns is None else max(topic.last_ns, last_ns)
        self.start_ns = first_ns if self.start_ns is None else min(self.start_ns, first_ns)
        self.end_ns = last_ns if self.end_ns is None else max(self.end_ns, last_ns)

    def write_many(self, topic: _Topic, stamps_ns: Iterable[int], datas: Iterable[bytes]) -> None:
        """Write messages of one topic (log times ``stamps_ns``)."""
        stamps = list(stamps_ns)
        self.write_sorted([topic] * len(stamps), stamps, datas)

    def write_sorted(self, topics: list[_Topic], stamps_ns: list[int], datas: Iterable[bytes]) -> None:
        """Write messages of several topics, in the order given (log time order)."""
        for topic, ns, data in zip(topics, stamps_ns, datas):
            self.write(topic, ns, data)

    def write(self, topic: _Topic, ns: int, data: bytes | memoryview) -> None:
        raise NotImplementedError


def _string(text: str) -> bytes:
    raw = text.encode()
    return struct.pack("<I", len(raw)) + raw


def _string_map(items: dict[str, str]) -> bytes:
    body = b"".join(_string(k) + _string(v) for k, v in items.items())
    return struct.pack("<I", len(body)) + body


def _record(opcode: int, body: bytes) -> bytes:
    """One MCAP record: opcode (u8), body length (u64), body."""
    return struct.pack("<BQ", opcode, len(body)) + body


class McapStorage(_Storage):
    """An MCAP file (profile ros2, uncompressed chunks of about 1 MiB), written to the MCAP
    spec in bulk: a chunk's message records are packed in one pass and its message
    indexes computed with numpy, so writing keeps pace with the bulk encoders (the
    ``mcap`` library's Writer adds messages one Python object at a time, several times
    slower). The ``mcap`` library reads what this writes (tested)."""

    suffix = ".mcap"
    _MESSAGE = struct.Struct("<BQHIQQ")  # opcode, length, channel, sequence, log, publish

    def __init__(self, folder: Path) -> None:
        super().__init__(folder)
        self._fh = open(self.file, "xb")
        self._fh.write(MAGIC + _record(0x01, _string("ros2") + _string(LIBRARY)))
        self._defs: list[bytes] = []  # schema and channel records, repeated in the summary
        self._pending: list[tuple[int, int, bytes]] = []  # (channel id, log time ns, data)
        self._pending_bytes = 0
        self._chunk_indexes: list[bytes] = []
        self._meta_indexes: list[bytes] = []
        self._counts: dict[int, int] = {}

    def write_metadata(self, name: str, entries: dict[str, str]) -> None:
        """A metadata record now (indexed in the summary at close): what is written at
        open survives a SIGKILL, which the closing rosbag2 record does not (early_metadata)."""
        rec = _record(0x0C, _string(name) + _string_map(entries))
        self._meta_indexes.append(_record(0x0D, struct.pack("<QQ", self._fh.tell(), len(rec)) + _string(name)))
        self._fh.write(rec)

    def add_topic(self, name: str, msgtype: str, msgdef: str, digest: str,
                  qos: list[dict[str, Any]]) -> _Topic:
        topic = self._register(name, msgtype, msgdef, digest, qos)
        raw = msgdef.encode()
        schema = _record(0x03, struct.pack("<H", topic.id) + _string(msgtype) + _string("ros2msg")
                         + struct.pack("<I", len(raw)) + raw)
        meta = {"offered_qos_profiles": qos_text(qos), "topic_type_hash": digest}
        channel = _record(0x04, struct.pack("<HH", topic.id, topic.id) + _string(name)
                          + _string("cdr") + _string_map(meta))
        self._defs += [schema, channel]
        self._fh.write(schema + channel)
        self._counts[topic.id] = 0
        return topic

    def write(self, topic: _Topic, ns: int, data: bytes | memoryview) -> None:
        self._pending.append((topic.id, ns, data))
        self._pending_bytes += len(data) + 31
        self._count(topic, ns, ns, 1)
        if self._pending_bytes >= CHUNK_BYTES:
            self._write_chunk()

    def write_sorted(self, topics: list[_Topic], stamps_ns: list[int], datas: Iterable[bytes]) -> None:
        ids = np.fromiter((t.id for t in topics), dtype=np.int64, count=len(topics))
        stamps = np.asarray(stamps_ns, dtype=np.int64)
        for t in {t.id: t for t in topics}.values():  # counts and spans in bulk, per topic
            mine = stamps[ids == t.id]
            self._count(t, int(mine.min()), int(mine.max()), int(mine.size))
        pending = self._pending
        for cid, ns, data in zip(ids.tolist(), stamps_ns, datas):
            pending.append((cid, ns, data))
            self._pending_bytes += len(data) + 31
            if self._pending_bytes >= CHUNK_BYTES:
                self._write_chunk()
                pending = self._pending

    def _write_chunk(self) -> None:
        """Write the pending messages as one chunk followed by its message indexes."""
        if not self._pending:
            return
        msgs, self._pending, self._pending_bytes = self._pending, [], 0
        pack, counts = self._MESSAGE.pack, self._counts
        parts = []
        for cid, ns, data in msgs:
            parts.append(pack(0x05, 22 + len(data), cid, counts[cid], ns, ns))
            parts.append(data)
            counts[cid] += 1
        records = b"".join(parts)
        cids = np.fromiter((m[0] for m in msgs), dtype=np.int64, count=len(msgs))
        times = np.fromiter((m[1] for m in msgs), dtype=np.uint64, count=len(msgs))
        sizes = np.fromiter((31 + len(m[2]) for m in msgs), dtype=np.uint64, count=len(msgs))
        offsets = np.concatenate([[0], np.cumsum(sizes)[:-1]]).astype(np.uint64)
        t0, t1 = int(times.min()), int(times.max())
        start = self._fh.tell()
        chunk = _record(0x06, struct.pack("<QQQI", t0, t1, len(records), zlib.crc32(records))
                        + _string("") + struct.pack("<Q", len(records)) + records)
        self._fh.write(chunk)
        index_start = start + len(chunk)
        index_offsets, index_records = {}, []
        pos = index_start
        for cid in np.unique(cids).tolist():
            mine = cids == cid
            pairs = np.empty((int(mine.sum()), 2), dtype="<u8")
            pairs[:, 0], pairs[:, 1] = times[mine], offsets[mine]
            rec = _record(0x07, struct.pack("<HI", cid, pairs.nbytes) + pairs.tobytes())
            index_offsets[cid] = pos
            index_records.append(rec)
            pos += len(rec)
        self._fh.write(b"".join(index_records))
        offsets_map = b"".join(struct.pack("<HQ", c, o) for c, o in index_offsets.items())
        self._chunk_indexes.append(_record(0x08, struct.pack("<QQQQ", t0, t1, start, len(chunk))
                                           + struct.pack("<I", len(offsets_map)) + offsets_map
                                           + struct.pack("<Q", pos - index_start) + _string("")
                                           + struct.pack("<QQ", len(records), len(records))))

    def flush(self) -> None:
        self._write_chunk()
        self._fh.flush()

    def close(self, metadata: str) -> None:
        self._write_chunk()
        fh = self._fh
        # as rosbag2's own MCAP plugin writes it (it also looks up ROS_DISTRO there)
        meta = _record(0x0C, _string("rosbag2") + _string_map({"serialized_metadata": metadata,
                                                               "ROS_DISTRO": "jazzy"}))
        meta_index = _record(0x0D, struct.pack("<QQ", fh.tell(), len(meta)) + _string("rosbag2"))
        fh.write(meta)
        fh.write(_record(0x0F, struct.pack("<I", 0)))  # data end (no data-section CRC)
        summary_start = fh.tell()
        counts = b"".join(struct.pack("<HQ", c, n) for c, n in self._counts.items())
        stats = _record(0x0B, struct.pack("<QHIIIIQQ", sum(self._counts.values()), len(self.topics),
                                          len(self.topics), 0, 1, len(self._chunk_indexes),
                                          self.start_ns or 0, self.end_ns or 0)
                        + struct.pack("<I", len(counts)) + counts)
        fh.write(b"".join(self._defs) + stats + b"".join(self._chunk_indexes)
                 + b"".join(self._meta_indexes) + meta_index)
        fh.write(_record(0x02, struct.pack("<QQI", summary_start, 0, 0)) + MAGIC)
        fh.close()


class Sqlite3Storage(_Storage):
    """A rosbag2 SQLite3 file (schema version 4, as rosbag2 Jazzy), one transaction per flush."""

    suffix = ".db3"
    SCHEMA = """
    CREATE TABLE schema(schema_version INTEGER PRIMARY KEY, ros_distro TEXT NOT NULL);
    CREATE TABLE metadata(id INTEGER PRIMARY KEY, metadata_version INTEGER NOT NULL,
                          metadata TEXT NOT NULL);
    CREATE TABLE topics(id INTEGER PRIMARY KEY, name TEXT NOT NULL, type TEXT NOT NULL,
                        serialization_format TEXT NOT NULL, offered_qos_profiles TEXT NOT NULL,
                        type_description_hash TEXT NOT NULL);
    CREATE TABLE message_definitions(id INTEGER PRIMARY KEY, topic_type TEXT NOT NULL,
                                     encoding TEXT NOT NULL,
                                     encoded_message_definition TEXT NOT NULL,
                                     type_description_hash TEXT NOT NULL);
    CREATE TABLE messages(id INTEGER PRIMARY KEY, topic_id INTEGER NOT NULL,
                          timestamp INTEGER NOT NULL, data BLOB NOT NULL);
    CREATE INDEX timestamp_idx ON messages (timestamp ASC);
    INSERT INTO schema(schema_version, ros_distro) VALUES (4, 'jazzy');
    """

    def __init__(self, folder: Path) -> None:
        super().__init__(folder)
        if self.file.exists():
            raise FileExistsError(f"{self.file} exists already; not writing over it")
        # check_same_thread off: a node may create the bag in one thread and write in another
        # (never both at once).
        self._db = sqlite3.connect(self.file, check_same_thread=False)
        self._db.executescript(self.SCHEMA)
        self._db.commit()

    def add_topic(self, name: str, msgtype: str, msgdef: str, digest: str,
                  qos: list[dict[str, Any]]) -> _Topic:
        topic = self._register(name, msgtype, msgdef, digest, qos)
        self._db.execute("INSERT INTO topics VALUES (?, ?, ?, 'cdr', ?, ?)",
                         (topic.id, name, msgtype, qos_text(qos), digest))
        self._db.execute("INSERT INTO message_definitions (topic_type, encoding, "
                         "encoded_message_definition, type_description_hash) VALUES (?, ?, ?, ?)",
                         (msgtype, "ros2msg", msgdef, digest))
        return topic

    def write(self, topic: _Topic, ns: int, data: bytes | memoryview) -> None:
        self._db.execute("INSERT INTO messages (topic_id, timestamp, data) VALUES (?, ?, ?)",
                         (topic.id, ns, bytes(data)))
        self._count(topic, ns, ns, 1)

    def write_sorted(self, topics: list[_Topic], stamps_ns: list[int], datas: Iterable[bytes]) -> None:
        rows = [(t.id, int(ns), bytes(d)) for t, ns, d in zip(topics, stamps_ns, datas)]
        self._db.executemany("INSERT INTO messages (topic_id, timestamp, data) VALUES (?, ?, ?)", rows)
        for t in set(topics):
            mine = [ns for u, ns in zip(topics, stamps_ns) if u is t]
            self._count(t, min(mine), max(mine), len(mine))

    def flush(self) -> None:
        self._db.commit()

    def close(self, metadata: str) -> None:
        self._db.execute("INSERT INTO metadata (metadata_version, metadata) VALUES (9, ?)",
                         (metadata,))
        self._db.commit()
        self._db.close()


def metadata_yaml(storage: _Storage, storage_id: str, custom_data: dict[str, str] | None = None) -> str:
    """rosbag2 metadata.yaml (version 9) of a closed storage file; ``custom_data`` is
    rosbag2's map of string to string for the writer's own facts (the rig, bagio)."""
    start = storage.start_ns or 0
    duration = max(0, (storage.end_ns or 0) - start)
    count = sum(t.count for t in storage.topics.values())
    def span() -> dict[str, Any]:  # fresh dicts each time: no YAML anchors in the output
        return {"starting_time": {"nanoseconds_since_epoch": start},
                "duration": {"nanoseconds": duration}}

    info = {
        "version": 9,
        "storage_identifier": storage_id,
        **span(),
        "message_count": count,
        "topics_with_message_count": [
            {"topic_metadata": {"name": t.name, "type": t.msgtype, "serialization_format": "cdr",
                                "offered_qos_profiles": t.qos, "type_description_hash": t.digest},
             "message_count": t.count}
            for t in storage.topics.values()],
        "compression_format": "",
        "compression_mode": "",
        "relative_file_paths": [storage.file.name],
        "files": [{"path": storage.file.name, **span(), "message_count": count}],
        "custom_data": dict(custom_data or {}),
        "ros_distro": "jazzy",
    }
    return yaml.safe_dump({"rosbag2_bagfile_information": info}, sort_keys=False)


def embedded_metadata(path: Path) -> str | None:
    """The metadata.yaml text a closed storage file carries (MCAP: the ``rosbag2`` metadata
    record's ``serialized_metadata``; SQLite3: the ``metadata`` table's last row), None if
    it has none (a file cut short, or one written without it)."""
    if path.suffix == ".db3":
        try:
            db = sqlite3.connect(path)
            try:
                row = db.execute("SELECT metadata FROM metadata ORDER BY id DESC LIMIT 1").fetchone()
            finally:
                db.close()
        except sqlite3.DatabaseError:  # not a rosbag2 file, or one without the table
            return None
        return str(row[0]) if row else None
    from mcap.reader import make_reader

    try:
        with open(path, "rb") as fh:
            for rec in make_reader(fh).iter_metadata():
                if rec.name == "rosbag2" and "serialized_metadata" in rec.metadata:
                    return rec.metadata["serialized_metadata"]
    except Exception:  # noqa: BLE001 - a file cut short has no summary to find the record by
        return None
    return None


def early_metadata(path: Path, name: str) -> dict[str, str]:
    """The entries of the metadata record ``name`` written at the start of an MCAP file
    (McapStorage.write_metadata), read by scanning from its start: also in a file cut
    short. {} when there is none before the first chunk or message."""
    from mcap.records import Chunk, Message, Metadata
    from mcap.stream_reader import StreamReader

    try:
        with open(path, "rb") as fh:
            for rec in StreamReader(fh, record_size_limit=path.stat().st_size).records:
                if isinstance(rec, Metadata) and rec.name == name:
                    return dict(rec.metadata)
                if isinstance(rec, (Chunk, Message)):
                    break
    except Exception:  # noqa: BLE001 - not an MCAP file, or damaged before the record
        pass
    return {}


# ------------------------------------------------------------------------------ salvage
Record = tuple[int, str, str, bytes]  # (log time ns, topic, type, CDR)


def scan_mcap(path: Path) -> tuple[list[Record], bool]:
    """Every message of an MCAP file that can be read, up to where it is cut off.

    Returns (records in file order, complete?): complete means the footer was reached.
    """
    from mcap.records import Channel, Footer, Message, Schema
    from mcap.stream_reader import StreamReader

    schemas: dict[int, str] = {}
    channels: dict[int, tuple[str, str]] = {}
    out: list[Record] = []
    with open(path, "rb") as fh:
        try:
            for rec in StreamReader(fh, record_size_limit=path.stat().st_size).records:
                if isinstance(rec, Message):
                    if rec.channel_id in channels:
                        topic, msgtype = channels[rec.channel_id]
                        out.append((rec.log_time, topic, msgtype, rec.data))
                elif isinstance(rec, Channel):
                    channels[rec.id] = (rec.topic, schemas.get(rec.schema_id, ""))
                elif isinstance(rec, Schema):
                    schemas[rec.id] = rec.name
                elif isinstance(rec, Footer):
                    return out, True
        except Exception:  # noqa: BLE001 - the cut, a damaged record or a bad zstd/lz4 chunk
            pass  # ends the scan: what was read so far is returned
    return out, False


def scan_sqlite3(path: Path) -> list[Record]:
    """Every committed message of a rosbag2 SQLite3 file, in log-time order.

    A recorder killed before it closed the bag leaves the messages of its last committed
    transaction (its last flush); SQLite rolls back the unfinished one when the file is
    opened (the hot journal), so what is returned is consistent.
    """
    try:
        db = sqlite3.connect(path)
        try:
            topics = {tid: (name, msgtype)
                      for tid, name, msgtype in db.execute("SELECT id, name, type FROM topics")}
            rows = db.execute("SELECT topic_id, timestamp, data FROM messages "
                              "ORDER BY timestamp, id").fetchall()
        finally:
            db.close()
    except sqlite3.DatabaseError as exc:
        from aeroelastic_twin.errors import BagError

        raise BagError(f"{path}: not a readable rosbag2 SQLite3 file ({exc})") from exc
    return [(int(ts), *topics[tid], bytes(data)) for tid, ts, data in rows if tid in topics]


def sqlite3_topics(path: Path) -> list[tuple[str, str]]:
    """(topic, type) of every topic registered in a rosbag2 SQLite3 file."""
    db = sqlite3.connect(path)
    try:
        return [(name, t) for name, t in db.execute("SELECT name, type FROM topics ORDER BY id")]
    finally:
        db.close()
