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
      plunge: {variable: data, row: 0, scale: 0.18, offset: mean}  # m (heave V * 0.18 m/V)
      pitch:  {variable: data, row: 3, angle: true}  # rad; an angle may wrap at 2*pi
    derive_rates: true          # pitch_rate / plunge_rate by central differences if absent
    metadata: [freq_actual, amplitude]   # scalars kept with the session
    quality: {spike: false}     # optional: turn rules off / set thresholds (session.quality)

Every key is checked: an unknown one (a typo such as ``scael``) is an error naming it, where
it is and the keys allowed there. Channel keys: variable, row, scale, offset (SI, or
``mean``: the mean of the valid samples is removed and reported), angle (true/false).
Invalid samples (``session.quality``) are masked before rates are derived; the findings are
in ``ImportedRecording.quality`` and ``warnings()``.

Signals: ``pitch`` (rad) -> encoder/pitch position, ``pitch_rate`` (rad/s) -> its velocity,
``plunge`` (m) -> plunge position, ``plunge_rate`` (m/s) -> its velocity, ``accel`` (m/s^2)
-> accelerometer/plunge. No accelerometer is invented: a lab without one gives a session
without that topic. For CSV, ``variable`` is a column name (``row`` unused).
"""
from __future__ import annotations

import csv
import math
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from aeroelastic_twin.errors import ConfigFileError, DataError, ParameterError
from aeroelastic_twin.session.data import SessionData
from aeroelastic_twin.session.quality import ChannelQuality, QualityRules

SIGNAL_NAMES = ("pitch", "pitch_rate", "plunge", "plunge_rate", "accel")
FORMATS = ("mat", "csv")
#: Allowed keys at each level of a mapping file.
TOP_KEYS = ("format", "time", "airspeed", "airspeed_rate_hz", "channels", "derive_rates",
            "metadata", "description", "quality")
TIME_KEYS = ("rate_hz", "start_s", "variable", "scale")
AIRSPEED_KEYS = ("variable", "value", "scale")
CHANNEL_KEYS = ("variable", "row", "scale", "offset", "angle")


@dataclass(frozen=True)
class ChannelMap:
    """Where one signal is: variable (MAT name or CSV column), optional row, scale, offset.

    ``offset`` is added after ``scale`` (SI); ``offset_mean`` subtracts the mean of the
    valid samples instead. ``angle`` declares an angle (rad) that may wrap at 2*pi.
    """

    variable: str
    row: int | None = None
    scale: float = 1.0
    offset: float = 0.0
    offset_mean: bool = False
    angle: bool = False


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
    airspeed_scale: float = 1.0
    quality: QualityRules = field(default_factory=QualityRules)


def _num(where: str, value: Any, unit: str, positive: bool = False) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise ParameterError(f"mapping {where} = {value!r}: expected a finite number ({unit})")
    if positive and value <= 0:
        raise ParameterError(f"mapping {where} = {value!r} {unit}: must be positive")
    return float(value)


def _keys(name: str, where: str, d: Mapping[str, Any], allowed: tuple[str, ...]) -> None:
    """Refuse keys not in ``allowed`` (a typo such as ``scael`` would silently be ignored)."""
    unknown = [str(k) for k in d if k not in allowed]
    if unknown:
        raise ParameterError(f"mapping {name}: unknown key {unknown[0]!r} in {where}; "
                             f"allowed: {', '.join(allowed)}")


def _channel_map(name: str, sig: str, spec: Any) -> ChannelMap:
    where = f"channels.{sig}"
    if not isinstance(spec, Mapping) or "variable" not in spec:
        raise ParameterError(f"mapping {name}: {where} needs a variable")
    _keys(name, where, spec, CHANNEL_KEYS)
    row = spec.get("row")
    if row is not None and (isinstance(row, bool) or not isinstance(row, int) or row < 0):
        raise ParameterError(f"mapping {name}: {where}.row = {row!r}: a row index >= 0")
    offset = spec.get("offset", 0.0)
    mean = offset == "mean"
    angle = spec.get("angle", False)
    if not isinstance(angle, bool):
        raise ParameterError(f"mapping {name}: {where}.angle = {angle!r}: expected true or false")
    return ChannelMap(str(spec["variable"]), row,
                      _num(f"{where}.scale", spec.get("scale", 1.0), "SI per unit"),
                      0.0 if mean else _num(f"{where}.offset", offset, "SI, or 'mean'"), mean, angle)


def _quality(name: str, d: Any) -> QualityRules:
    if d is None:
        return QualityRules()
    if not isinstance(d, Mapping):
        raise ParameterError(f"mapping {name}: quality must map rule names to settings")
    allowed = tuple(QualityRules.__dataclass_fields__)
    _keys(name, "quality", d, allowed)
    try:
        return QualityRules(**d)
    except ParameterError as exc:
        raise ParameterError(f"mapping {name}: {exc}") from exc


def mapping_from_dict(d: Mapping[str, Any], name: str = "") -> LabMapping:
    """Validate a mapping given as a dict (the parsed YAML); unknown keys are errors."""
    if not isinstance(d, Mapping):
        raise ConfigFileError(f"mapping {name}: expected a mapping at the top level")
    _keys(name, "the top level", d, TOP_KEYS)
    fmt = d.get("format")
    if fmt not in FORMATS:
        raise ParameterError(f"mapping {name}: format = {fmt!r}; expected one of {FORMATS}")
    time = d.get("time")
    if not isinstance(time, Mapping) or not ({"rate_hz"} <= set(time) or {"variable"} <= set(time)):
        raise ParameterError(f"mapping {name}: time must give rate_hz (Hz) or variable (s)")
    _keys(name, "time", time, TIME_KEYS)
    rate = _num("time.rate_hz", time["rate_hz"], "Hz", True) if "rate_hz" in time else None
    start = _num("time.start_s", time.get("start_s", 0.0), "s")
    tvar = time.get("variable")
    tscale = _num("time.scale", time.get("scale", 1.0), "s per unit", True)
    air = d.get("airspeed")
    if not isinstance(air, Mapping) or not ("variable" in air or "value" in air):
        raise ParameterError(f"mapping {name}: airspeed must give variable or value (m/s)")
    _keys(name, "airspeed", air, AIRSPEED_KEYS)
    avalue = _num("airspeed.value", air["value"], "m/s") if "value" in air else None
    chans = d.get("channels")
    if not isinstance(chans, Mapping) or not chans:
        raise ParameterError(f"mapping {name}: channels must map signal names to locations")
    channels: dict[str, ChannelMap] = {}
    for sig, spec in chans.items():
        if sig not in SIGNAL_NAMES:
            raise ParameterError(f"mapping {name}: channel {sig!r}; expected one of {SIGNAL_NAMES}")
        channels[sig] = _channel_map(name, sig, spec)
    if "pitch" not in channels and "plunge" not in channels:
        raise ParameterError(f"mapping {name}: needs a pitch or plunge channel")
    meta = d.get("metadata", []) or []
    if not isinstance(meta, list) or not all(isinstance(m, str) for m in meta):
        raise ParameterError(f"mapping {name}: metadata must be a list of variable names")
    return LabMapping(format=fmt, channels=channels, rate_hz=rate, start_s=start, time_variable=tvar,
                      time_scale=tscale, airspeed_variable=air.get("variable"), airspeed_value=avalue,
                      airspeed_rate_hz=_num("airspeed_rate_hz", d.get("airspeed_rate_hz", 20.0), "Hz", True),
                      derive_rates=bool(d.get("derive_rates", True)), metadata=tuple(meta), name=name,
                      airspeed_scale=_num("airspeed.scale", air.get("scale", 1.0), "m/s per unit", True),
                      quality=_quality(name, d.get("quality")))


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
    """A lab file as a session plus the metadata scalars the mapping asked for.

    ``quality`` holds, by topic, what the rules found (and the offset removed);
    ``angles`` the signals declared as angles; ``notes`` other warnings of the import.
    """

    session: SessionData
    metadata: dict[str, float] = field(default_factory=dict)
    topics: tuple[str, ...] = ()
    quality: dict[str, ChannelQuality] = field(default_factory=dict)
    angles: tuple[str, ...] = ()
    notes: tuple[str, ...] = ()

    def warnings(self) -> list[str]:
        """One line per finding: invalid samples, wraps, offsets removed, other notes."""
        from aeroelastic_twin.session.quality import warnings_of

        out = warnings_of(self.quality)
        for topic, q in self.quality.items():
            if q.offset_removed is not None:
                out.append(f"{topic}: offset {q.offset_removed:.6g} {q.unit} removed ({q.offset_kind})")
        return out + list(self.notes)


def _read_source(path: Path, fmt: str) -> dict[str, np.ndarray]:
    if not path.is_file():
        raise DataError(f"lab file {path} does not exist")
    size = path.stat().st_size
    if size == 0:
        raise DataError(f"lab file {path}: empty (0 bytes)")
    if fmt == "mat":
        return _read_mat(path, size)
    return _read_csv(path)


def _read_mat(path: Path, size: int) -> dict[str, np.ndarray]:
    import scipy.io

    try:
        raw = scipy.io.loadmat(str(path), squeeze_me=False)
    except Exception as exc:  # noqa: BLE001 - scipy raises many types on damaged files
        detail = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise DataError(f"lab file {path} ({size} bytes): not a readable MAT file "
                        f"(truncated or another format: {detail})") from exc
    return {k: v for k, v in raw.items() if not k.startswith("__")}


def _read_csv(path: Path) -> dict[str, np.ndarray]:
    try:
        with path.open(newline="") as fh:
            reader = csv.reader(fh)
            header = [h.strip() for h in next(reader, [])]
            rows = [r for r in reader if r]
    except (UnicodeDecodeError, csv.Error) as exc:
        raise DataError(f"lab file {path}: not a text CSV file ({exc})") from exc
    if not header:
        raise DataError(f"lab file {path}: empty CSV")
    short = next((i for i, r in enumerate(rows) if len(r) != len(header)), None)
    if short is not None:
        raise DataError(f"lab file {path}: line {short + 2} has {len(rows[short])} columns, "
                        f"the header {len(header)}")
    try:
        table = np.array([[float(x) for x in r] for r in rows], dtype=float).reshape(len(rows), len(header))
    except ValueError as exc:
        raise DataError(f"lab file {path}: non-numeric CSV value ({exc})") from exc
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
            raise DataError(f"lab file {path}: {sig} wants row {ch.row} of {ch.variable}, which has "
                            f"{v.shape[0]} row(s) (shape {v.shape})")
        x = v[ch.row]
    else:
        if v.ndim == 2 and min(v.shape) != 1:
            raise DataError(f"lab file {path}: {sig}: variable {ch.variable} has shape {v.shape}; give a row")
        x = v.ravel()
    return x * ch.scale + ch.offset


def _rate(t: np.ndarray, x: np.ndarray) -> np.ndarray:
    # Central differences: what a rig's DAQ would compute from positions.
    return np.gradient(x, t) if x.size > 1 else np.zeros_like(x)


def _time(src: dict[str, np.ndarray], path: Path, mapping: LabMapping, count: int
          ) -> tuple[np.ndarray, list[str]]:
    """Sample times (s) of ``count`` samples; a time vector longer than the data is cut."""
    notes: list[str] = []
    if mapping.rate_hz is not None:
        return mapping.start_s + np.arange(count) / mapping.rate_hz, notes
    t = _variable(src, path, str(mapping.time_variable)).astype(np.float64).ravel() * mapping.time_scale
    if t.size < count:
        raise DataError(f"lab file {path}: time {mapping.time_variable} has {t.size} samples, "
                        f"channels {count}")
    if t.size > count:
        notes.append(f"time {mapping.time_variable} has {t.size} samples, channels {count}: "
                     f"the first {count} used")
        t = t[:count]
    if not np.all(np.isfinite(t)):
        raise DataError(f"lab file {path}: time {mapping.time_variable} has non-finite values")
    if np.any(np.diff(t) <= 0):
        i = int(np.flatnonzero(np.diff(t) <= 0)[0])
        raise DataError(f"lab file {path}: time does not increase at t = {t[i + 1]:.6f} s")
    return t, notes


def _airspeed(src: dict[str, np.ndarray], path: Path, mapping: LabMapping, t: np.ndarray
              ) -> tuple[np.ndarray, np.ndarray]:
    """Airspeed samples (s, m/s): a scalar held over the record, or a channel."""
    if mapping.airspeed_value is not None:
        u_scalar: float | None = mapping.airspeed_value
    else:
        u_raw = _variable(src, path, str(mapping.airspeed_variable)).astype(np.float64).ravel()
        u_raw = u_raw * mapping.airspeed_scale
        u_scalar = float(u_raw[0]) if u_raw.size == 1 else None
    if u_scalar is not None:
        if not (math.isfinite(u_scalar) and u_scalar >= 0):
            raise DataError(f"lab file {path}: airspeed {u_scalar!r} m/s is not a finite speed >= 0")
        ta = np.arange(t[0], t[-1] + 0.5 / mapping.airspeed_rate_hz, 1.0 / mapping.airspeed_rate_hz)
        return ta, np.full(ta.size, u_scalar)
    if u_raw.size != t.size:
        raise DataError(f"lab file {path}: airspeed channel has {u_raw.size} samples, channels {t.size}")
    return t, u_raw


def _checked(t: np.ndarray, values: dict[str, np.ndarray], mapping: LabMapping
             ) -> tuple[dict[str, tuple[np.ndarray, ...]], dict[str, ChannelQuality]]:
    """Quality rules and offsets applied to each position channel, rates derived after.

    Returns signal -> (t, position, rate) or (t, accel), and the reports by topic.
    """
    from aeroelastic_twin.session.data import SIGNALS
    from aeroelastic_twin.session.quality import check_channel, fill_gaps

    rules = mapping.quality
    out: dict[str, tuple[np.ndarray, ...]] = {}
    reports: dict[str, ChannelQuality] = {}
    for sig in ("pitch", "plunge", "accel"):
        if sig not in values:
            continue
        ch = mapping.channels[sig]
        topic, units = SIGNALS[sig]
        unit = next(iter(units.values()))
        x, rep = check_channel(t, values[sig], rules, angle=ch.angle, channel=sig, topic=topic, unit=unit)
        x, keep = fill_gaps(t, x, rep.valid, rules.max_fill_s)
        if ch.offset_mean:
            removed = float(np.mean(x[keep]))
            x = x - removed
            rep = replace(rep, offset_removed=removed, offset_kind="mean")
        elif ch.offset:
            rep = replace(rep, offset_removed=-ch.offset, offset_kind="declared")
        reports[topic] = rep
        tk, xk = t[keep], x[keep]
        if sig == "accel":
            out[sig] = (tk, xk)
            continue
        rate = values.get(f"{sig}_rate")
        if rate is not None:
            ok = rep.valid & np.isfinite(rate)
            rate = fill_gaps(t, rate, ok, rules.max_fill_s)[0][keep]
        elif mapping.derive_rates:
            rate = _rate(tk, xk)
        else:
            rate = np.full(tk.size, np.nan)
        out[sig] = (tk, xk, rate)
    return out, reports


def import_recording(path: str | Path, mapping: LabMapping) -> ImportedRecording:
    """Read one lab file into a SessionData using ``mapping`` (SI units, stamps in s).

    Invalid samples are masked by the mapping's quality rules (``session.quality``) and
    reported in ``ImportedRecording.quality``; declared offsets are removed.
    """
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
    t, notes = _time(src, path, mapping, count)
    signals, reports = _checked(t, values, mapping)
    for sig, arrays in signals.items():
        if arrays[0].size < 2:
            raise DataError(f"lab file {path}: channel {sig} has fewer than 2 valid samples")
    session = SessionData.from_arrays(**signals, airspeed=_airspeed(src, path, mapping, t),
                                      source=str(path))
    meta: dict[str, float] = {}
    for key in mapping.metadata:
        if key in src:
            v = np.asarray(src[key])
            if v.dtype.kind in "fiu" and v.size == 1:
                meta[key] = float(v.ravel()[0])
    topics = tuple(s.topic for s in session.signals().values() if len(s))
    angles = tuple(sig for sig, ch in mapping.channels.items() if ch.angle)
    return ImportedRecording(session, meta, topics, reports, angles, tuple(notes))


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
