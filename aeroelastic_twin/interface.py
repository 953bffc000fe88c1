"""The sensor/estimator interface, owned here once: topics, types, joints, QoS, levels,
and the Estimate <-> message conversion (docs/interfaces.md).

Pure Python (no rclpy, no message packages at import time): the core, ``bags/`` and the
nodes all read it. QoS is plain data; ``nodes/ros_common.py`` turns it into rclpy
``QoSProfile`` objects. The estimate travels as a ``diagnostic_msgs/msg/DiagnosticArray``
whose one status carries every field of the ``Estimate`` dataclass as a key/value pair
(numbers written with ``repr``, so they round-trip exactly; a nested container such as a
list of dicts holding lists and None is one key whose value is JSON text); the conversion
walks the dataclass fields, so a field added to ``Estimate`` is carried without editing
this module.
"""
from __future__ import annotations

import dataclasses
import json
import math
import types
import typing
from dataclasses import dataclass, field
from typing import Any

# -- QoS as plain data --------------------------------------------------------------
RELIABLE, BEST_EFFORT = "reliable", "best_effort"
KEEP_LAST, KEEP_ALL = "keep_last", "keep_all"
VOLATILE, TRANSIENT_LOCAL = "volatile", "transient_local"


@dataclass(frozen=True)
class QosSpec:
    """A QoS profile as data: policy names (strings above) and the history depth."""

    depth: int
    reliability: str = RELIABLE
    history: str = KEEP_LAST
    durability: str = VOLATILE


#: Sensor publishers: reliable, 5 s of encoder samples queued, so a subscriber that stalls
#: for a moment loses nothing. 5 s, not 2: after a stall, DDS repairs the reliable stream
#: only at the writer's next heartbeat, and the history must outlast stall + repair (a
#: 1.5 s SIGSTOP of the recorder lost 1 sample of 8000 with 2 s).
DATA_QOS = QosSpec(depth=5000)
#: Subscriptions to DATA_QOS topics: 10 s of encoder samples, so that a subscriber busy
#: for a while (an estimator update, a replay faster than real time) loses nothing.
DATA_SUB_QOS = QosSpec(depth=10000)
#: Commands (set speed, pluck), /diagnostics and /clock.
CONTROL_QOS = QosSpec(depth=10)
#: The estimate topic, publisher and subscriptions: transient local, so that a recorder or
#: viewer whose subscription matches after the first estimates (DDS discovery between two
#: processes finishes at its own pace) still receives them, as does one started late.
ESTIMATE_QOS = QosSpec(depth=2000, durability=TRANSIENT_LOCAL)
ESTIMATE_SUB_QOS = QosSpec(depth=10000, durability=TRANSIENT_LOCAL)


# -- topics -------------------------------------------------------------------------
@dataclass(frozen=True)
class Topic:
    """One topic of the interface.

    Attributes
    ----------
    name : relative names are pushed into the node's namespace; '/...' are global.
    type : ROS type name, e.g. 'sensor_msgs/msg/JointState'.
    qos : the publisher's QoS.
    units : value fields carried -> unit (SI), for sensors.
    joint : joint name of a JointState topic, '' otherwise.
    """

    name: str
    type: str
    qos: QosSpec = DATA_QOS
    units: dict[str, str] = field(default_factory=dict)
    joint: str = ""


PITCH, PLUNGE, ACCEL, SPEED = "encoder/pitch", "plunge", "accelerometer/plunge", "tunnel/airspeed"
SET_SPEED, PLUCK = "tunnel/set_speed", "disturbance/pluck"
ESTIMATE = "estimator/estimate"
DIAGNOSTICS, CLOCK = "/diagnostics", "/clock"

JOINT_STATE = "sensor_msgs/msg/JointState"
IMU = "sensor_msgs/msg/Imu"
TWIST_STAMPED = "geometry_msgs/msg/TwistStamped"
FLOAT64 = "std_msgs/msg/Float64"
DIAGNOSTIC_ARRAY = "diagnostic_msgs/msg/DiagnosticArray"
CLOCK_TYPE = "rosgraph_msgs/msg/Clock"

#: The rig's sensor streams, in the order the estimator reads them.
SENSORS: dict[str, Topic] = {
    PITCH: Topic(PITCH, JOINT_STATE, units={"alpha": "rad", "alpha_dot": "rad/s"}, joint="pitch"),
    PLUNGE: Topic(PLUNGE, JOINT_STATE, units={"h": "m", "h_dot": "m/s"}, joint="plunge"),
    ACCEL: Topic(ACCEL, IMU, units={"h_ddot": "m/s^2"}),
    SPEED: Topic(SPEED, TWIST_STAMPED, units={"U": "m/s"}),
}
#: Commands to the rig (std_msgs/Float64; m/s and m).
COMMANDS: dict[str, Topic] = {
    SET_SPEED: Topic(SET_SPEED, FLOAT64, CONTROL_QOS, {"U": "m/s"}),
    PLUCK: Topic(PLUCK, FLOAT64, CONTROL_QOS, {"h0": "m"}),
}
#: Estimator outputs: one stamped, self-describing estimate (see estimate_to_message).
ESTIMATOR: dict[str, Topic] = {ESTIMATE: Topic(ESTIMATE, DIAGNOSTIC_ARRAY, ESTIMATE_QOS)}
GLOBAL: dict[str, Topic] = {
    DIAGNOSTICS: Topic(DIAGNOSTICS, DIAGNOSTIC_ARRAY, CONTROL_QOS),
    CLOCK: Topic(CLOCK, CLOCK_TYPE, CONTROL_QOS),
}



def subscription_qos(name: str) -> QosSpec:
    """The QoS a subscription to topic ``name`` (relative, as in ALL_TOPICS) asks for:
    the estimate's own, deep history for the other data topics, CONTROL_QOS for the rest."""
    if name == ESTIMATE:
        return ESTIMATE_SUB_QOS
    return DATA_SUB_QOS if ALL_TOPICS.get(name, SENSORS[PITCH]).qos == DATA_QOS else CONTROL_QOS


#: Topic name -> ROS type name (what the recorder and the bag readers need).
SENSOR_TOPICS: dict[str, str] = {n: t.type for n, t in SENSORS.items()}
ESTIMATOR_TOPICS: dict[str, str] = {n: t.type for n, t in ESTIMATOR.items()}
ALL_TOPICS: dict[str, Topic] = {**SENSORS, **COMMANDS, **ESTIMATOR, **GLOBAL}
#: Joint names used on the JointState topics.
JOINT_NAMES: dict[str, str] = {n: t.joint for n, t in SENSORS.items() if t.joint}
DIAGNOSTICS_TOPIC = (DIAGNOSTICS, DIAGNOSTIC_ARRAY)
CLOCK_TOPIC = (CLOCK, CLOCK_TYPE)

#: The one frame every stamped message of the rig carries.
FRAME_ID = "aeroelastic_rig"
#: DiagnosticStatus.hardware_id of the twin's statuses.
HARDWARE_ID = "aeroelastic_rig"


# -- levels -------------------------------------------------------------------------
OK, WARN, ERROR, STALE = "OK", "WARN", "ERROR", "STALE"
#: Level names, mildest first (as the estimator reports them).
LEVELS = (OK, WARN, ERROR)
#: Level name -> diagnostic_msgs/DiagnosticStatus level byte (REP 107 values).
LEVEL_CODES: dict[str, int] = {OK: 0, WARN: 1, ERROR: 2, STALE: 3}
LEVEL_NAMES: dict[int, str] = {v: k for k, v in LEVEL_CODES.items()}


def level_code(name: str) -> int:
    """DiagnosticStatus level byte of a level name; an unknown name counts as ERROR."""
    return LEVEL_CODES.get(name, LEVEL_CODES[ERROR])


def worst(*names: str) -> str:
    """The most severe of OK/WARN/ERROR levels (STALE is not ranked here)."""
    return max(names, key=lambda n: LEVELS.index(n) if n in LEVELS else len(LEVELS))


# -- Estimate <-> flat key/value fields -------------------------------------------------
# Keys: a field's name; 'name[i]' for the items of an array or tuple, 'name.key' for the
# entries of a dict or the fields of a nested dataclass. Values are strings. A container
# holding containers or None (and no dataclass) is kept whole under its own name as JSON
# text instead (NaN and Infinity as Python's json writes them), so lists inside dicts and
# None values round-trip; a container's bare name is never a flat key otherwise.
def estimate_to_fields(estimate: Any) -> dict[str, str]:
    """Every field of an Estimate (any dataclass) as flat string key/value pairs."""
    out: dict[str, str] = {}
    for f in dataclasses.fields(estimate):
        _flatten(f.name, getattr(estimate, f.name), out)
    return out


def estimate_from_fields(fields: dict[str, str], cls: type | None = None) -> Any:
    """Rebuild an Estimate (or ``cls``) from :func:`estimate_to_fields` pairs.

    A field missing from ``fields`` (a message from an older estimator) takes its
    default, or NaN / '' / False / empty for a field without one.
    """
    if cls is None:
        from aeroelastic_twin.estimation.online import Estimate as cls
    return _build(cls, "", fields)


def _flatten(key: str, value: Any, out: dict[str, str]) -> None:
    if value is None:
        return
    if _is_container(value) and _needs_json(value):
        out[key] = json.dumps(value, default=_json_default)
    elif dataclasses.is_dataclass(value) and not isinstance(value, type):
        for f in dataclasses.fields(value):
            _flatten(f"{key}.{f.name}", getattr(value, f.name), out)
    elif isinstance(value, dict):
        for k, v in value.items():
            _flatten(f"{key}.{k}", v, out)
    elif isinstance(value, (list, tuple)) or hasattr(value, "tolist") and getattr(value, "ndim", 0):
        for i, v in enumerate(value.tolist() if hasattr(value, "tolist") else value):
            _flatten(f"{key}[{i}]", v, out)
    else:
        out[key] = _scalar_text(value)


def _is_container(value: Any) -> bool:
    return isinstance(value, (dict, list, tuple)) or (hasattr(value, "tolist") and getattr(value, "ndim", 0) > 0)


def _needs_json(value: Any) -> bool:
    """True for a container that flat keys cannot carry exactly: one holding a container
    or None (e.g. ``flutter_methods``: dicts with a ``speeds_mps`` list and None values),
    and no dataclass (those are flattened field by field)."""
    items = list(value.values()) if isinstance(value, dict) else list(value)
    if any(dataclasses.is_dataclass(v) for v in items):
        return False
    return any(v is None or _is_container(v) for v in items)


def _json_default(value: Any) -> Any:
    if hasattr(value, "tolist"):  # numpy scalar or array
        return value.tolist()
    raise TypeError(f"estimate field value {value!r} of type {type(value).__name__} is not JSON-encodable")


def _scalar_text(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):
        return value
    if hasattr(value, "item"):  # numpy scalar
        value = value.item()
    if isinstance(value, int):
        return str(value)
    return repr(float(value))


def _build(cls: type, prefix: str, fields: dict[str, str]) -> Any:
    hints = typing.get_type_hints(cls)
    kwargs = {}
    for f in dataclasses.fields(cls):
        key = prefix + f.name
        if not _present(key, fields):
            kwargs[f.name] = _missing(f, hints[f.name])
        else:
            kwargs[f.name] = _parse(hints[f.name], key, fields)
    return cls(**kwargs)


def _present(key: str, fields: dict[str, str]) -> bool:
    return key in fields or any(k.startswith((key + "[", key + ".")) for k in fields)


def _missing(f: dataclasses.Field, hint: Any) -> Any:
    if f.default is not dataclasses.MISSING:
        return f.default
    if f.default_factory is not dataclasses.MISSING:
        return f.default_factory()
    return _parse(hint, "\0", {})


def _parse(hint: Any, key: str, fields: dict[str, str]) -> Any:
    origin, args = typing.get_origin(hint) or hint, typing.get_args(hint)
    if origin in (typing.Union, types.UnionType):  # X | None
        if not _present(key, fields):
            return None
        return _parse(next(a for a in args if a is not type(None)), key, fields)
    if dataclasses.is_dataclass(hint):
        return _build(hint, key + ".", fields)
    if key in fields and (origin in (dict, tuple, list) or _is_ndarray(hint)):
        return _from_json(hint, origin, fields[key])
    if origin is dict:
        item = args[1] if len(args) == 2 else Any
        return {k: _parse(item, f"{key}.{k}", fields) for k in _children(key + ".", fields)}
    if origin in (tuple, list) or _is_ndarray(hint):
        n = len(_children(key + "[", fields))
        item = args[0] if args and args[0] is not Ellipsis else (float if _is_ndarray(hint) else Any)
        items = [_parse(item, f"{key}[{i}]", fields) for i in range(n)]
        if _is_ndarray(hint):
            import numpy as np
            return np.array(items, dtype=float)
        return tuple(items) if origin is tuple else items
    return _parse_scalar(hint, fields.get(key))


def _from_json(hint: Any, origin: Any, text: str) -> Any:
    """A container written as JSON by _flatten: its outer type as the hint says (JSON has
    lists only); what is inside comes back as JSON gives it (lists, dicts, None)."""
    value = json.loads(text)
    if _is_ndarray(hint):
        import numpy as np
        return np.array(value, dtype=float)
    return tuple(value) if origin is tuple else value


def _children(prefix: str, fields: dict[str, str]) -> list[str]:
    """Distinct first components below ``prefix`` ('a' of 'prefix' + 'a.b' or 'a]'), in order."""
    out: dict[str, None] = {}
    for k in fields:
        if k.startswith(prefix):
            rest = k[len(prefix):]
            out[rest.split("]")[0] if prefix.endswith("[") else rest.split(".")[0].split("[")[0]] = None
    return list(out)


def _is_ndarray(hint: Any) -> bool:
    return getattr(hint, "__name__", "") == "ndarray" or getattr(typing.get_origin(hint), "__name__", "") == "ndarray"


def _parse_scalar(hint: Any, text: str | None) -> Any:
    if hint is bool:
        return text == "true"
    if hint is str:
        return text or ""
    if hint is int:
        return int(text) if text is not None else 0
    if hint is float or text is None:
        return float(text) if text is not None else math.nan
    try:  # Any, Literal, ...: a number if it reads as one, else the text
        return float(text)
    except ValueError:
        return {"true": True, "false": False}.get(text, text)


# -- Estimate <-> diagnostic_msgs/DiagnosticArray ---------------------------------------
def estimate_to_message(estimate: Any, msg_types: Any = None) -> Any:
    """A stamped DiagnosticArray holding ``estimate`` (one status named ESTIMATE).

    ``header.stamp`` is the estimate's sample time (``stamp_s``), ``header.frame_id``
    FRAME_ID; the status has the estimate's level and message and one KeyValue per field.
    ``msg_types``: a module with DiagnosticArray, DiagnosticStatus and KeyValue (default
    ``diagnostic_msgs.msg``, imported here, on use, so this module stays ROS-free).
    """
    if msg_types is None:
        import diagnostic_msgs.msg as msg_types
    status = msg_types.DiagnosticStatus(
        level=bytes([level_code(estimate.level)]), name=ESTIMATE, hardware_id=HARDWARE_ID,
        message=estimate.message or estimate.level,
        values=[msg_types.KeyValue(key=k, value=v) for k, v in estimate_to_fields(estimate).items()])
    msg = msg_types.DiagnosticArray(status=[status])
    msg.header.frame_id = FRAME_ID
    sec, nanosec = divmod(int(round(float(estimate.stamp_s) * 1e9)), 10**9)
    msg.header.stamp.sec, msg.header.stamp.nanosec = sec, nanosec
    return msg


def estimate_from_message(msg: Any, cls: type | None = None) -> Any:
    """The Estimate in a DiagnosticArray from :func:`estimate_to_message`.

    Works on rclpy messages and on rosbags-deserialised ones alike (attribute access only).
    Raises ValueError if the message holds no status named ESTIMATE.
    """
    for status in msg.status:
        if status.name == ESTIMATE:
            return estimate_from_fields({kv.key: kv.value for kv in status.values}, cls)
    raise ValueError(f"message on {ESTIMATE} holds no status named {ESTIMATE!r}")


def estimate_columns(estimates: list[Any]) -> dict[str, Any]:
    """Estimates as columns: flat key (see estimate_to_fields) -> numpy array, one row per
    estimate. Numbers and booleans (1.0 / 0.0) give float arrays (NaN where an estimate
    lacks the key), text gives object arrays; ``level`` is also given as ``level_code``."""
    import numpy as np

    rows = [estimate_to_fields(e) for e in estimates]
    keys = list(dict.fromkeys(k for r in rows for k in r))
    out: dict[str, Any] = {}
    for k in keys:
        texts = [r.get(k) for r in rows]
        try:
            out[k] = np.array([_number(x) for x in texts], dtype=float)
        except ValueError:
            out[k] = np.array(["" if x is None else x for x in texts], dtype=object)
    if "level" in out:
        out["level_code"] = np.array([level_code(x) for x in out["level"]], dtype=float)
    return out


def _number(text: str | None) -> float:
    if text is None:
        return math.nan
    return {"true": 1.0, "false": 0.0}[text] if text in ("true", "false") else float(text)
