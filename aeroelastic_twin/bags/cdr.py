"""Bulk CDR codec for the fixed-layout sensor messages, in numpy (no ROS, no rosbags).

A ROS 2 message of a fixed layout (one JointState joint, an Imu, a TwistStamped, a Clock)
serialises to the same bytes apart from its numeric payload, as long as its strings
(frame_id, joint names) keep their lengths. So a batch of messages is decoded by walking
ONE message to find the byte offsets of its fields (``walk``), checking that every other
message of the batch has the same length and the same structural bytes (encapsulation,
string lengths, string bytes, sequence counts), and slicing the numeric columns out of a
2-D ``uint8`` array: millions of messages per second instead of ~110 k/s for one
deserialisation per message. Messages that do not fit the template are returned as
"misfits" for the caller to decode one by one (``bagio`` uses rosbags for them).

Encoding uses the same walk on a template serialised once (by ``bagio`` with rosbags), then
overwrites the numeric columns, so the bytes equal per-message serialisation exactly.

Only little-endian plain CDR (encapsulation ``00 01``) takes the fast path.
"""
from __future__ import annotations

import struct
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

#: Message types with a walker here.
FIXED_LAYOUT_TYPES = (
    "sensor_msgs/msg/JointState",
    "sensor_msgs/msg/Imu",
    "geometry_msgs/msg/TwistStamped",
    "rosgraph_msgs/msg/Clock",
)


_STAMP = struct.Struct("<iI")  # builtin_interfaces/Time: sec, nanosec
_F64 = struct.Struct("<d")


class CdrLayoutError(ValueError):
    """A message's bytes do not follow the layout expected for its type."""


@dataclass
class Layout:
    """Where the fields of one serialised message live.

    Attributes
    ----------
    size : total length in bytes (including the 4-byte encapsulation header).
    scalars : field name -> (byte offset, numpy dtype string) of each numeric field.
    structural : (start, stop) byte ranges that must be identical in every message of the
        batch (encapsulation, string lengths and bytes, sequence counts).
    names : joint names (JointState), else empty.
    """

    size: int
    scalars: dict[str, tuple[int, str]] = field(default_factory=dict)
    structural: list[tuple[int, int]] = field(default_factory=list)
    names: list[str] = field(default_factory=list)

    def structural_columns(self) -> np.ndarray:
        if not self.structural:
            return np.zeros(0, dtype=np.intp)
        return np.concatenate([np.arange(a, b) for a, b in self.structural])


class _Walker:
    """Reads one little-endian CDR message, recording field offsets (alignment from byte 4)."""

    def __init__(self, data: bytes | memoryview) -> None:
        self.data = bytes(data)
        if len(self.data) < 4:
            raise CdrLayoutError(f"message of {len(self.data)} bytes is shorter than a CDR header")
        if self.data[0:2] != b"\x00\x01":
            raise CdrLayoutError(f"encapsulation {self.data[0:2].hex()} is not little-endian CDR (0001)")
        self.pos = 4
        self.layout = Layout(size=len(self.data), structural=[(0, 4)])

    def _need(self, n: int) -> None:
        if self.pos + n > len(self.data):
            raise CdrLayoutError(f"message ends at byte {len(self.data)}, field needs bytes "
                                 f"{self.pos}..{self.pos + n}")

    def align(self, n: int) -> None:
        self.pos += (-(self.pos - 4)) % n

    def u32(self, structural: bool = True) -> int:
        self.align(4)
        self._need(4)
        v = int.from_bytes(self.data[self.pos:self.pos + 4], "little")
        if structural:
            self.layout.structural.append((self.pos, self.pos + 4))
        self.pos += 4
        return v

    def scalar(self, name: str, dtype: str) -> None:
        size = np.dtype(dtype).itemsize
        self.align(size)
        self._need(size)
        self.layout.scalars[name] = (self.pos, dtype)
        self.pos += size

    def skip_f64(self, count: int) -> None:
        self.align(8)
        self._need(8 * count)
        self.pos += 8 * count

    def string(self) -> str:
        start = self.pos
        n = self.u32()
        self._need(n)
        raw = self.data[self.pos:self.pos + n]
        self.layout.structural.append((self.pos, self.pos + n))
        self.pos += n
        if n == 0 or raw[-1:] != b"\x00":
            raise CdrLayoutError(f"string at byte {start} is not NUL-terminated")
        return raw[:-1].decode("utf-8", errors="replace")

    def time(self, prefix: str) -> None:
        self.scalar(f"{prefix}sec", "<i4")
        self.scalar(f"{prefix}nanosec", "<u4")

    def header(self) -> None:
        self.time("stamp.")
        self.string()  # frame_id

    def vector3(self, prefix: str) -> None:
        for axis in "xyz":
            self.scalar(f"{prefix}.{axis}", "<f8")

    def f64_sequence(self, prefix: str) -> int:
        n = self.u32()
        for i in range(n):
            self.scalar(f"{prefix}[{i}]", "<f8")
        return n

    def finish(self) -> Layout:
        # Trailing bytes beyond the last field are allowed only as CDR padding (< 8).
        if len(self.data) - self.pos >= 8 or self.pos > len(self.data):
            raise CdrLayoutError(f"message has {len(self.data)} bytes but its fields end at {self.pos}")
        return self.layout


def walk(data: bytes | memoryview, msgtype: str) -> Layout:
    """Find the field offsets of one serialised message of a fixed-layout type.

    Raises
    ------
    CdrLayoutError
        If the bytes are not a little-endian CDR message of ``msgtype``.
    """
    w = _Walker(data)
    if msgtype == "sensor_msgs/msg/JointState":
        w.header()
        n = w.u32()
        w.layout.names = [w.string() for _ in range(n)]
        for seq in ("position", "velocity", "effort"):
            w.f64_sequence(seq)
    elif msgtype == "sensor_msgs/msg/Imu":
        w.header()
        for q in "xyzw":
            w.scalar(f"orientation.{q}", "<f8")
        w.scalar("orientation_covariance[0]", "<f8")
        w.skip_f64(8)
        w.vector3("angular_velocity")
        w.skip_f64(9)
        w.vector3("linear_acceleration")
        w.skip_f64(9)
    elif msgtype == "geometry_msgs/msg/TwistStamped":
        w.header()
        w.vector3("twist.linear")
        w.vector3("twist.angular")
    elif msgtype == "rosgraph_msgs/msg/Clock":
        w.time("clock.")
    else:
        raise CdrLayoutError(f"no fixed-layout walker for message type {msgtype}")
    return w.finish()


@dataclass
class DecodedBatch:
    """Columns decoded from a batch of messages.

    Attributes
    ----------
    index : positions (in the input batch) of the decoded messages.
    columns : field name -> values (float64) for those messages; ``stamp`` is the header
        stamp in seconds (``clock`` for Clock), ``stamp_ns`` the same in int64 ns.
    names : joint names of each template group, in order of ``index`` groups (JointState).
    misfits : positions of messages that fit no template (decode them one by one).
    """

    index: np.ndarray
    columns: dict[str, np.ndarray]
    misfits: list[int]


def decode_batch(datas: Sequence[bytes], msgtype: str, wanted: Sequence[str],
                 joint: str | None = None) -> DecodedBatch:
    """Decode the numeric fields ``wanted`` of many messages of one type at once.

    Parameters
    ----------
    datas : serialised messages (CDR bytes) of type ``msgtype``.
    wanted : field names as in ``walk`` (e.g. ``"linear_acceleration.z"``) or, for
        JointState, ``"position"`` / ``"velocity"`` (of joint ``joint``, else the first).
    joint : JointState joint to pick by name; messages without it are misfits.

    Returns
    -------
    DecodedBatch with a ``stamp`` column (s) and one column per wanted field.
    """
    n = len(datas)
    if n == 0:
        return _empty(wanted)
    lengths = np.fromiter(map(len, datas), dtype=np.int64, count=n)
    parts: list[DecodedBatch] = []
    for length in np.unique(lengths):
        members = np.flatnonzero(lengths == length)
        chosen = datas if len(members) == n else [datas[i] for i in members]
        rows = np.frombuffer(b"".join(chosen), dtype=np.uint8).reshape(len(members), int(length))
        part = decode_rows(rows, msgtype, wanted, joint)
        parts.append(DecodedBatch(members[part.index], part.columns,
                                  [int(members[i]) for i in part.misfits]))
    return _merge(parts, wanted)


def decode_rows(rows: np.ndarray, msgtype: str, wanted: Sequence[str],
                joint: str | None = None) -> DecodedBatch:
    """As ``decode_batch`` for messages of equal length stacked as rows of a uint8 array."""
    parts: list[DecodedBatch] = []
    misfits: list[int] = []
    remaining = np.arange(rows.shape[0])
    while remaining.size:
        first = remaining[0]
        try:
            layout = walk(rows[first].tobytes(), msgtype)
            fields = _resolve_fields(layout, msgtype, wanted, joint)
        except CdrLayoutError:
            misfits.append(int(first))
            remaining = remaining[1:]
            continue
        cols = layout.structural_columns()
        same = (rows[remaining][:, cols] == rows[first, cols]).all(axis=1)
        take = remaining[same]
        block = rows[take]
        columns = {"stamp": _stamp(block, layout, msgtype), "stamp_ns": _stamp_ns(block, layout, msgtype)}
        for name, (off, dtype) in fields.items():
            columns[name] = _column(block, off, dtype).astype(np.float64)
        parts.append(DecodedBatch(take, columns, []))
        remaining = remaining[~same]
    out = _merge(parts, wanted)
    out.misfits = sorted(misfits)
    return out


def _empty(wanted: Sequence[str]) -> DecodedBatch:
    return DecodedBatch(np.zeros(0, dtype=np.intp),
                        {"stamp_ns": np.zeros(0, dtype=np.int64),
                         **{k: np.zeros(0) for k in ("stamp", *wanted)}}, [])


def _merge(parts: list[DecodedBatch], wanted: Sequence[str]) -> DecodedBatch:
    if not parts:
        return _empty(wanted)
    if len(parts) == 1 and not parts[0].misfits:
        return parts[0]
    index = np.concatenate([p.index for p in parts])
    order = np.argsort(index, kind="stable")
    columns = {k: np.concatenate([p.columns[k] for p in parts])[order] for k in parts[0].columns}
    misfits = sorted(i for p in parts for i in p.misfits)
    return DecodedBatch(index[order], columns, misfits)


def _resolve_fields(layout: Layout, msgtype: str, wanted: Sequence[str],
                    joint: str | None) -> dict[str, tuple[int, str]]:
    out: dict[str, tuple[int, str]] = {}
    for name in wanted:
        key = name
        if msgtype == "sensor_msgs/msg/JointState" and name in ("position", "velocity"):
            if joint is not None and joint in layout.names:
                j = layout.names.index(joint)
            elif joint is None or not layout.names:
                j = 0
            else:
                raise CdrLayoutError(f"joint {joint!r} not in {layout.names}")
            key = f"{name}[{j}]"
        if key not in layout.scalars:
            raise CdrLayoutError(f"field {key} missing")
        out[name] = layout.scalars[key]
    return out


def _column(block: np.ndarray, offset: int, dtype: str) -> np.ndarray:
    size = np.dtype(dtype).itemsize
    return np.ascontiguousarray(block[:, offset:offset + size]).view(dtype).ravel()


def _stamp(block: np.ndarray, layout: Layout, msgtype: str) -> np.ndarray:
    prefix = "clock." if msgtype == "rosgraph_msgs/msg/Clock" else "stamp."
    sec = _column(block, *layout.scalars[prefix + "sec"]).astype(np.float64)
    nsec = _column(block, *layout.scalars[prefix + "nanosec"]).astype(np.float64)
    return sec + nsec * 1e-9


def _stamp_ns(block: np.ndarray, layout: Layout, msgtype: str) -> np.ndarray:
    """Header stamps in integer ns (exact, also for stamps at a real epoch)."""
    prefix = "clock." if msgtype == "rosgraph_msgs/msg/Clock" else "stamp."
    sec = _column(block, *layout.scalars[prefix + "sec"]).astype(np.int64)
    nsec = _column(block, *layout.scalars[prefix + "nanosec"]).astype(np.int64)
    return sec * 1_000_000_000 + nsec


def encode_batch(template: bytes | memoryview, msgtype: str, stamps_ns: np.ndarray,
                 values: dict[str, np.ndarray]) -> list[bytes]:
    """Serialise many messages by filling a template's numeric fields.

    Parameters
    ----------
    template : one message of ``msgtype`` serialised by rosbags (any numeric values; its
        strings and sequence lengths are kept).
    stamps_ns : header stamps (ns since the epoch of the session clock), int64.
    values : field name (as in ``walk``, e.g. ``"position[0]"``) -> values per message.

    Returns
    -------
    list of ``bytes``, one message each, byte-identical to per-message serialisation.
    """
    layout = walk(template, msgtype)
    stamps_ns = np.asarray(stamps_ns, dtype=np.int64)
    n = stamps_ns.size
    rows = np.tile(np.frombuffer(bytes(template), dtype=np.uint8), (n, 1))
    prefix = "clock." if msgtype == "rosgraph_msgs/msg/Clock" else "stamp."
    sec, nsec = np.divmod(stamps_ns, 1_000_000_000)
    columns = {prefix + "sec": sec, prefix + "nanosec": nsec, **values}
    for name, vals in columns.items():
        if name not in layout.scalars:
            raise CdrLayoutError(f"{msgtype} template has no field {name}")
        off, dtype = layout.scalars[name]
        arr = np.ascontiguousarray(np.broadcast_to(np.asarray(vals).astype(dtype), (n,)))
        size = np.dtype(dtype).itemsize
        rows[:, off:off + size] = arr.view(np.uint8).reshape(n, size)
    big = rows.tobytes()
    size = layout.size
    return [big[i:i + size] for i in range(0, n * size, size)]


class FieldReader:
    """Header stamp and one numeric field of single messages of one fixed-layout type.

    For a live subscriber (``raw=True``) that needs two numbers of each message: the layout
    is walked once per message shape and reused while a message's structural bytes match
    (the same check as ``decode_rows``), so a message costs two ``struct`` reads instead of
    a full deserialisation into Python objects.

    Parameters
    ----------
    msgtype : one of FIXED_LAYOUT_TYPES.
    field : a field name as in ``decode_batch`` (e.g. ``"position"``, ``"twist.linear.x"``).
    joint : JointState joint to read (default: the first).
    """

    def __init__(self, msgtype: str, field: str, joint: str | None = None) -> None:
        self.msgtype, self.field, self.joint = msgtype, field, joint
        self._shape: tuple[int, list[tuple[int, int]], bytes] | None = None  # size, ranges, bytes
        self._offsets = (0, 0)  # (stamp offset, value offset)

    def read(self, data: bytes | memoryview) -> tuple[int, float]:
        """(stamp ns, value) of one serialised message.

        Raises
        ------
        CdrLayoutError
            If the bytes are not a message of this type carrying the field.
        """
        data = bytes(data)
        if not self._fits(data):
            layout = walk(data, self.msgtype)
            value_off = _resolve_fields(layout, self.msgtype, [self.field], self.joint)[self.field][0]
            self._shape = (layout.size, layout.structural, data)
            self._offsets = (layout.scalars["stamp.sec"][0], value_off)
        stamp_off, value_off = self._offsets
        sec, nsec = _STAMP.unpack_from(data, stamp_off)
        return sec * 1_000_000_000 + nsec, _F64.unpack_from(data, value_off)[0]

    def _fits(self, data: bytes) -> bool:
        if self._shape is None or len(data) != self._shape[0]:
            return False
        template = self._shape[2]
        return all(data[a:b] == template[a:b] for a, b in self._shape[1])
