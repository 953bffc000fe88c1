"""Import legacy lab recordings (MAT or CSV) into sessions, driven by a mapping file.

A mapping (YAML) says where each signal is in the file and how to turn it into SI units,
so another lab's recordings need a new mapping, not new code::

    format: mat                 # mat (MATLAB v5/v7, scipy.io) or csv (header row of names)
    time:                       # one of:
      rate_hz: 5000             #   samples at a fixed rate (Hz), first at start_s (default 0)
      # variable: time          #   or a time variable/column (s, times scale)
    airspeed:                   # one of:
      variable: Wind_sped       #   a scalar variable (m/s), or a channel (one value a sample)
      # value: 16.4             #   or a constant (m/s)
    airspeed_rate_hz: 20        # rate of the written tunnel/airspeed samples for a scalar
    channels:                   # signal -> where it is; value_SI = raw * scale + offset
      plunge: {variable: data, row: 0, scale: 0.18}      # m (heave volts * 0.18 m/V)
      pitch:  {variable: data, row: 3}                   # rad
    derive_rates: true          # pitch_rate / plunge_rate by central differences if absent
    metadata: [freq_actual, amplitude]   # scalars kept with the session

Signals: ``pitch`` (rad) -> encoder/pitch position, ``pitch_rate`` (rad/s) -> its velocity,
``plunge`` (m) -> plunge position, ``plunge_rate`` (m/s) -> its velocity, ``accel`` (m/s^2)
-> accelerometer/plunge. No accelerometer is invented: a lab without one gives a session
without that topic. For CSV, ``variable`` is a column name (``row`` unused).
"""
from __future__ import annotations

import csv
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from aeroelastic_twin.errors import ConfigFileError, DataError, ParameterError
from aeroelastic_twin.session.data import SessionData

SIGNAL_NAMES = ("pitch", "pitch_rate", "plunge", "plunge_rate", "accel")
FORMATS = ("mat", "csv")


@dataclass(frozen=True)
class ChannelMap:
    """Where one signal is: variable (MAT name or CSV column), optional row, scale, offset."""

    variable: str
    row: int | None = None
    scale: float = 1.0
    offset: float = 0.0


@dataclass(frozen=True)
class LabMapping:
    """A validated mapping file (see the module docstring for the layout)."""

    format: str
    channels: dict[str, ChannelMap]
    rate_hz: float | None = None
    start_s: float = 0.0
    time_variable: str | None = None
    time_scale: float = 1.0
    airspeed_variable: str | None = None
    airspeed_value: float | None = None
    airspeed_rate_hz: float = 20.0
    derive_rates: bool = True
    metadata: tuple[str, ...] = ()
    name: str = ""


def _num(where: str, value: Any, unit: str, positive: bool = False) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise ParameterError(f"mapping {where} = {value!r}: expected a finite number ({unit})")
    if positive and value <= 0:
        raise ParameterError(f"mapping {where} = {value!r} {unit}: must be positive")
    return float(value)


def mapping_from_dict(d: Mapping[str, Any], name: str = "") -> LabMapping:
    """Validate a mapping given as a dict (the parsed YAML)."""
    if not isinstance(d, Mapping):
        raise ConfigFileError(f"mapping {name}: expected a mapping at the top level")
    unknown = set(d) - {"format", "time", "airspeed", "airspeed_rate_hz", "channels", "derive_rates",
                        "metadata", "description"}
    if unknown:
        raise ParameterError(f"mapping {name}: unknown key(s) {sorted(unknown)}")
    fmt = d.get("format")
    if fmt not in FORMATS:
        raise ParameterError(f"mapping {name}: format = {fmt!r}; expected one of {FORMATS}")
    time = d.get("time")
    if not isinstance(time, Mapping) or not ({"rate_hz"} <= set(time) or {"variable"} <= set(time)):
        raise ParameterError(f"mapping {name}: time must give rate_hz (Hz) or variable (s)")
    rate = _num("time.rate_hz", time["rate_hz"], "Hz", True) if "rate_hz" in time else None
    start = _num("time.start_s", time.get("start_s", 0.0), "s")
    tvar = time.get("variable")
    tscale = _num("time.scale", time.get("scale", 1.0), "s per unit", True)
    air = d.get("airspeed")
    if not isinstance(air, Mapping) or not ("variable" in air or "value" in air):
        raise ParameterError(f"mapping {name}: airspeed must give variable or value (m/s)")
    avalue = _num("airspeed.value", air["value"], "m/s") if "value" in air else None
    chans = d.get("channels")
    if not isinstance(chans, Mapping) or not chans:
        raise ParameterError(f"mapping {name}: channels must map signal names to locations")
    channels: dict[str, ChannelMap] = {}
    for sig, spec in chans.items():
        if sig not in SIGNAL_NAMES:
            raise ParameterError(f"mapping {name}: channel {sig!r}; expected one of {SIGNAL_NAMES}")
        if not isinstance(spec, Mapping) or "variable" not in spec:
            raise ParameterError(f"mapping {name}: channels.{sig} needs a variable")
        row = spec.get("row")
        if row is not None and (isinstance(row, bool) or not isinstance(row, int) or row < 0):
            raise ParameterError(f"mapping {name}: channels.{sig}.row = {row!r}: a row index >= 0")
        channels[sig] = ChannelMap(str(spec["variable"]), row,
                                   _num(f"channels.{sig}.scale", spec.get("scale", 1.0), "SI per unit"),
                                   _num(f"channels.{sig}.offset", spec.get("offset", 0.0), "SI"))
    if "pitch" not in channels and "plunge" not in channels:
        raise ParameterError(f"mapping {name}: needs a pitch or plunge channel")
    meta = d.get("metadata", []) or []
    if not isinstance(meta, list) or not all(isinstance(m, str) for m in meta):
        raise ParameterError(f"mapping {name}: metadata must be a list of variable names")
    return LabMapping(format=fmt, channels=channels, rate_hz=rate, start_s=start, time_variable=tvar,
                    time_scale=tscale, airspeed_variable=air.get("variable"), airspeed_value=avalue,
                    airspeed_rate_hz=_num("airspeed_rate_hz", d.get("airspeed_rate_hz", 20.0), "Hz", True),
                    derive_rates=bool(d.get("derive_rates", True)), metadata=tuple(meta), name=name)


def mapping_path(name: str | Path) -> Path:
    """A mapping file by path, or a shipped one by bare name ('bristol_cbc')."""
    p = Path(name)
    if p.is_file():
        return p
    from aeroelastic_twin.resources import config_path

    stem = p.name if p.suffix else f"{p.name}.yaml"
    return Path(config_path(f"mappings/{stem}"))


def load_mapping(name: str | Path) -> LabMapping:
    """Load and validate a mapping file (path or shipped bare name)."""
    import yaml

    try:
        path = mapping_path(name)
    except FileNotFoundError as exc:
        raise ConfigFileError(f"mapping {name}: not found ({exc})") from exc
    try:
        d = yaml.safe_load(path.read_text())
    except yaml.YAMLError as exc:
        raise ConfigFileError(f"mapping {path}: bad YAML: {exc}") from exc
    return mapping_from_dict(d, name=str(path))


@dataclass(frozen=True)
class ImportedRecording:
    """A lab file as a session plus the metadata scalars the mapping asked for."""

    session: SessionData
    metadata: dict[str, float] = field(default_factory=dict)
    topics: tuple[str, ...] = ()


def _read_source(path: Path, fmt: str) -> dict[str, np.ndarray]:
    if not path.is_file():
        raise FileNotFoundError(f"lab file {path} does not exist")
    if fmt == "mat":
        import scipy.io

        try:
            raw = scipy.io.loadmat(str(path), squeeze_me=False)
        except (ValueError, NotImplementedError, OSError) as exc:
            raise DataError(f"lab file {path}: cannot be read as a MAT file ({exc})") from exc
        return {k: v for k, v in raw.items() if not k.startswith("__")}
    with path.open(newline="") as fh:
        reader = csv.reader(fh)
        try:
            header = [h.strip() for h in next(reader)]
        except StopIteration as exc:
            raise DataError(f"lab file {path}: empty CSV") from exc
        rows = [r for r in reader if r]
    try:
        table = np.array([[float(x) for x in r] for r in rows], dtype=float)
    except ValueError as exc:
        raise DataError(f"lab file {path}: non-numeric CSV value ({exc})") from exc
    if table.ndim != 2 or table.shape[1] != len(header):
        raise DataError(f"lab file {path}: rows do not all have {len(header)} columns")
    return {h: table[:, i] for i, h in enumerate(header)}


def _variable(src: dict[str, np.ndarray], path: Path, name: str) -> np.ndarray:
    if name not in src:
        raise DataError(f"lab file {path}: no variable {name!r}; it has {sorted(src)}")
    return np.asarray(src[name])


def _channel(src: dict[str, np.ndarray], path: Path, sig: str, ch: ChannelMap) -> np.ndarray:
    v = _variable(src, path, ch.variable)
    if v.dtype.kind not in "fiu":
        raise DataError(f"lab file {path}: variable {ch.variable} is not numeric")
    v = np.atleast_2d(v.astype(np.float64)) if v.ndim <= 2 else v
    if ch.row is not None:
        if v.ndim != 2 or ch.row >= v.shape[0]:
            raise DataError(f"lab file {path}: {sig} wants row {ch.row} of {ch.variable} with shape {v.shape}")
        x = v[ch.row]
    else:
        if v.ndim == 2 and min(v.shape) != 1:
            raise DataError(f"lab file {path}: {sig}: variable {ch.variable} has shape {v.shape}; give a row")
        x = v.ravel()
    return x * ch.scale + ch.offset


def _rate(t: np.ndarray, x: np.ndarray) -> np.ndarray:
    # Central differences: what a rig's DAQ would compute from positions.
    return np.gradient(x, t) if x.size > 1 else np.zeros_like(x)


def import_recording(path: str | Path, mapping: LabMapping) -> ImportedRecording:
    """Read one lab file into a SessionData using ``mapping`` (SI units, stamps in s)."""
    path = Path(path)
    src = _read_source(path, mapping.format)
    values = {sig: _channel(src, path, sig, ch) for sig, ch in mapping.channels.items()}
    n = {v.size for v in values.values()}
    if len(n) != 1:
        raise DataError(f"lab file {path}: channels have different lengths "
                        f"{ {k: v.size for k, v in values.items()} }")
    (count,) = n
    if count < 2:
        raise DataError(f"lab file {path}: only {count} sample(s)")
    if mapping.rate_hz is not None:
        t = mapping.start_s + np.arange(count) / mapping.rate_hz
    else:
        t = _variable(src, path, str(mapping.time_variable)).astype(np.float64).ravel() * mapping.time_scale
        if t.size != count:
            raise DataError(f"lab file {path}: time {mapping.time_variable} has {t.size} samples, "
                            f"channels {count}")
    for sig, v in values.items():
        bad = np.flatnonzero(~np.isfinite(v))
        if bad.size:
            raise DataError(f"lab file {path}: channel {sig} has {bad.size} non-finite sample(s), "
                            f"first at t = {t[bad[0]]:.6f} s")
    if np.any(np.diff(t) <= 0):
        i = int(np.flatnonzero(np.diff(t) <= 0)[0])
        raise DataError(f"lab file {path}: time does not increase at t = {t[i + 1]:.6f} s")
    # Airspeed: a scalar held over the record, or a channel.
    if mapping.airspeed_value is not None:
        u_scalar: float | None = mapping.airspeed_value
    else:
        u_raw = _variable(src, path, str(mapping.airspeed_variable)).astype(np.float64).ravel()
        u_scalar = float(u_raw[0]) if u_raw.size == 1 else None
    if u_scalar is not None:
        if not (math.isfinite(u_scalar) and u_scalar >= 0):
            raise DataError(f"lab file {path}: airspeed {u_scalar!r} m/s is not a finite speed >= 0")
        ta = np.arange(t[0], t[-1] + 0.5 / mapping.airspeed_rate_hz, 1.0 / mapping.airspeed_rate_hz)
        airspeed = (ta, np.full(ta.size, u_scalar))
    else:
        if u_raw.size != count:
            raise DataError(f"lab file {path}: airspeed channel has {u_raw.size} samples, channels {count}")
        airspeed = (t, u_raw)
    pitch = plunge = accel = None
    if "pitch" in values:
        rate = values.get("pitch_rate")
        if rate is None:
            rate = _rate(t, values["pitch"]) if mapping.derive_rates else np.full(count, np.nan)
        pitch = (t, values["pitch"], rate)
    if "plunge" in values:
        rate = values.get("plunge_rate")
        if rate is None:
            rate = _rate(t, values["plunge"]) if mapping.derive_rates else np.full(count, np.nan)
        plunge = (t, values["plunge"], rate)
    if "accel" in values:
        accel = (t, values["accel"])
    session = SessionData.from_arrays(pitch=pitch, plunge=plunge, accel=accel, airspeed=airspeed,
                                      source=str(path))
    meta: dict[str, float] = {}
    for key in mapping.metadata:
        if key in src:
            v = np.asarray(src[key])
            if v.dtype.kind in "fiu" and v.size == 1:
                meta[key] = float(v.ravel()[0])
    topics = tuple(s.topic for s in session.signals().values() if len(s))
    return ImportedRecording(session, meta, topics)


def join_sessions(sessions: list[SessionData], gap_s: float = 0.0) -> SessionData:
    """Put sessions back to back in time (each starts ``gap_s`` after the previous ends)."""
    if not sessions:
        raise DataError("no session to join")
    out: dict[str, list[list[np.ndarray]]] = {}
    shift = 0.0
    t_end = None
    for s in sessions:
        if t_end is not None:
            shift = t_end + gap_s - s.start_s + _period(s)
        for name, sig in s.signals().items():
            cols = [sig.t + shift, *sig.values.values()]
            out.setdefault(name, [[] for _ in cols])
            for acc, c in zip(out[name], cols):
                acc.append(c)
        t_end = s.end_s + shift
    arrays = {name: tuple(np.concatenate(c) for c in cols) for name, cols in out.items()}
    arrays = {k: (v if v[0].size else None) for k, v in arrays.items()}
    return SessionData.from_arrays(source="+".join(s.source for s in sessions), **arrays)


def _period(s: SessionData) -> float:
    sig = s.pitch if len(s.pitch) > 1 else s.plunge
    return float(np.median(np.diff(sig.t))) if len(sig) > 1 else 0.0
