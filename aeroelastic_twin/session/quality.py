"""Invalid samples in measured records: detection, masking and their report (pure numpy).

Real acquisition systems deliver faults that would otherwise go straight into the
amplitudes and frequencies. Each rule below finds one kind and can be turned off
(``QualityRules(spike=False)`` or ``QualityRules.without(["spike"])``):

``nan``    non-finite samples.
``wrap``   (channels declared as angles only) jumps of about 2*pi: the angle is brought
           back within pi of its circular mean. A repair, not a mask.
``stuck``  constant runs (``min_run`` or more equal samples) outside the robust range: the
           range spans the record's central samples (quantiles ``range_quantile`` of the
           samples not in constant runs) widened by ``range_margin`` of that span, and at
           least ``range_k`` robust standard deviations (1.4826 MAD) about the median.
           An encoder reporting its full-scale value or 0 in bursts is this. Inside the
           range, a constant run is stuck when the signal jumps into or out of it by more
           than ``stuck_jump_k`` times its median sample-to-sample change (and 3 counts),
           on ``stuck_inside_min_run`` samples or more: an encoder frozen or reset to 0
           mid-swing.
``rail``   saturation: the record's extreme value is held on more samples than lie in the
           band ``rail_band`` of the spread just inside it (a sine dwells less there than
           at its peak quantum; a clipped one more), on at least ``rail_min_count``, in
           at least 3 separate runs (a rest at the extreme is one run). Counted and
           warned, not masked: the samples are real readings, and the LCO analysis fits
           the cycle to the samples off the rail (estimation.lco_prediction.clipped_amplitude).
``spike``  samples further than ``spike_k`` robust standard deviations of the residual to
           a 5-sample running median from it (and at least ``spike_floor`` of the spread
           and of the range over the 21 samples around it: a fast cycle's curvature);
           then the same limit to an 11-sample running median of the samples left (bursts
           that stand off the cubic through their neighbours, not a cycle's peak).

Masked samples are replaced by a cubic spline through the valid ones where the gap is at
most ``max_fill_s`` long; longer gaps are removed. The rules' detector (``QualityRules``,
``invalid_samples``: stuck, rail, spike) and the fill (``fill_gaps``) live in
estimation.sample_faults, below both this module and the live estimator, which masks its
pitch and plunge with them (``online._Masker``: stuck and spike, the spike limit on the scale
of the record so far, ``RecordScale``); their names are importable from here.
The identification uses the longest stretch without such a gap
(``estimation.dwell_analysis.valid_span``); the LCO analysis the whole window, the cycle
fitted to the valid samples across the holes
(``estimation.dwell_analysis._bridged``, ``lco_prediction.clipped_amplitude``). Counts,
fractions and the time spans of what was masked are reported per channel
(``ChannelQuality``), and so are gaps in the stamps (``stamp_gaps``: samples never
delivered); a clean record yields no warning.
"""
from __future__ import annotations

import math
from collections import deque
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from aeroelastic_twin.errors import ParameterError

# the rules' detector lives below both analyse and the live estimator (one code path); its
# names stay importable from here
from aeroelastic_twin.estimation.lco_prediction import HOLE_SPACINGS  # noqa: F401
from aeroelastic_twin.estimation.sample_faults import (  # noqa: F401
    RULES,
    QualityRules,
    _constant_runs,
    _held_while_moving,
    _quantum,
    _runs,
    _spikes,
    _stuck,
    fill_gaps,
    invalid_samples,
)

#: Name of the sidecar file written into an imported bag folder.
SIDECAR = "quality.yaml"


@dataclass(frozen=True)
class ChannelQuality:
    """What the rules found in one channel.

    Attributes
    ----------
    channel : signal name ('pitch', 'plunge', ...). topic : its topic. unit : of its values.
    samples : samples checked. counts : rule -> samples masked by it (wrap: repaired).
    spans_s : (start, end) times of the masked runs (s), merged when closer than 0.1 s.
    offset_removed : value subtracted from the channel (unit), None if none.
    valid : (samples,) True where the sample is kept.
    gaps_s : (last stamp before, first after) of each gap in the stamps (s): spacings over
        GAP_SPACINGS median spacings, samples the acquisition never delivered.
    """

    channel: str
    topic: str
    unit: str
    samples: int
    counts: dict[str, int]
    spans_s: list[tuple[float, float]]
    offset_removed: float | None = None
    offset_kind: str = ""
    valid: np.ndarray = field(default_factory=lambda: np.zeros(0, bool), repr=False)
    gaps_s: list[tuple[float, float]] = field(default_factory=list)

    @property
    def masked(self) -> int:
        """Samples masked (wrapped ones are repaired, those at a rail kept as read)."""
        return int(sum(v for k, v in self.counts.items() if k not in ("wrap", "rail")))

    @property
    def fraction(self) -> float:
        return self.masked / self.samples if self.samples else 0.0

    def warning(self) -> str | None:
        """One line naming what was found, or None for a clean channel."""
        parts = []
        if self.masked:
            what = ", ".join(f"{k} {v}" for k, v in self.counts.items() if v and k not in ("wrap", "rail"))
            spans = ", ".join(f"{a:.3f}-{b:.3f}" for a, b in self.spans_s[:4])
            more = f" and {len(self.spans_s) - 4} more" if len(self.spans_s) > 4 else ""
            parts.append(f"{self.masked} of {self.samples} samples ({100 * self.fraction:.2f} %) "
                         f"invalid ({what}) at t = {spans}{more} s")
        if self.counts.get("wrap"):
            parts.append(f"{self.counts['wrap']} samples wrapped at 2*pi (unwrapped)")
        if self.gaps_s:
            a, b = max(self.gaps_s, key=lambda g: g[1] - g[0])
            parts.append(f"{len(self.gaps_s)} gaps in the stamps (samples missing; the longest {b - a:.3f} s "
                         f"at t = {a:.3f}-{b:.3f} s); the LCO amplitude is fitted to the samples across them")
        if self.counts.get("rail"):
            parts.append(f"{self.counts['rail']} samples ({100 * self.counts['rail'] / max(self.samples, 1):.2f} %) "
                         "at a rail (clipped; kept as read, LCO amplitudes fitted to the samples off it)")
        return f"{self.topic}: " + "; ".join(parts) if parts else None

    def to_dict(self) -> dict[str, Any]:
        return {"channel": self.channel, "topic": self.topic, "samples": self.samples,
                "masked": self.masked, "fraction": self.fraction,
                "counts": {k: int(v) for k, v in self.counts.items()},
                "spans_s": [[float(a), float(b)] for a, b in self.spans_s],
                "offset_removed": self.offset_removed, "offset_kind": self.offset_kind,
                "gaps_s": [[float(a), float(b)] for a, b in self.gaps_s],
                "unit": self.unit, "warning": self.warning()}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> ChannelQuality:
        return cls(str(d["channel"]), str(d["topic"]), str(d.get("unit", "")), int(d["samples"]),
                   {str(k): int(v) for k, v in dict(d.get("counts", {})).items()},
                   [(float(a), float(b)) for a, b in d.get("spans_s", [])],
                   d.get("offset_removed"), str(d.get("offset_kind", "")),
                   gaps_s=[(float(a), float(b)) for a, b in d.get("gaps_s", [])])


# ---------------------------------------------------------------- the rules


def unwrap_angle(x: np.ndarray) -> tuple[np.ndarray, int]:
    """Angles (rad) brought within pi of their circular mean; returns them and how many moved."""
    finite = np.isfinite(x)
    if not finite.any() or np.all(np.abs(np.diff(x[finite])) <= math.pi):
        return x, 0
    c = math.atan2(np.mean(np.sin(x[finite])), np.mean(np.cos(x[finite])))
    y = x.copy()
    y[finite] = c + np.mod(x[finite] - c + math.pi, 2 * math.pi) - math.pi
    moved = int(np.count_nonzero(np.abs(y[finite] - x[finite]) > 1.0))
    return y, moved


def _rail(x: np.ndarray, valid: np.ndarray, rules: QualityRules) -> np.ndarray:
    """Samples held at the record's extreme value when that is a rail (module docstring;
    estimation.lco_prediction.rail_mask, the test the LCO amplitude fit uses)."""
    from aeroelastic_twin.estimation.sample_faults import rail_mask

    return rail_mask(x, valid, rules.rail_band, rules.rail_min_count)



def _spans(t: np.ndarray, bad: np.ndarray, merge_s: float = 0.1) -> list[tuple[float, float]]:
    starts, ends = _runs(bad)
    spans: list[tuple[float, float]] = []
    for s, e in zip(starts, ends):
        a, b = float(t[s]), float(t[e - 1])
        if spans and a - spans[-1][1] <= merge_s:
            spans[-1] = (spans[-1][0], b)
        else:
            spans.append((a, b))
    return spans


def check_channel(t: np.ndarray, x: np.ndarray, rules: QualityRules | None = None, *,
                  angle: bool = False, channel: str = "", topic: str = "", unit: str = ""
                  ) -> tuple[np.ndarray, ChannelQuality]:
    """Run the rules on one channel.

    Parameters
    ----------
    t : (N,) sample times (s), increasing. x : (N,) values (any unit; rad when ``angle``).
    rules : QualityRules (defaults if None). angle : the channel is an angle (wrap rule).

    Returns
    -------
    (x, report): x with wrap-around repaired (masked samples left as they are; use
    ``report.valid``), and the ChannelQuality.
    """
    rules = rules or QualityRules()
    t = np.asarray(t, dtype=np.float64)
    x = np.asarray(x, dtype=np.float64)
    counts = {r: 0 for r in rules.enabled() if r != "wrap" or angle}
    finite = np.isfinite(x)
    valid = finite.copy() if rules.nan else np.ones(x.size, bool)
    if rules.nan:
        counts["nan"] = int((~finite).sum())
    work = valid & finite  # the other rules look at finite samples only
    if angle and rules.wrap:
        # full-scale bursts first, so that they are not taken for wrapped angles (not the
        # jump test: a wrapped angle jumps by 2*pi into a real hold)
        hit = _stuck(x, work, rules, inside=False) if rules.stuck else np.zeros(x.size, bool)
        work &= ~hit
        valid &= ~hit
        y, counts["wrap"] = unwrap_angle(np.where(work, x, np.nan))
        x = np.where(work, y, x)
        if rules.stuck:
            counts["stuck"] = int(hit.sum())
    for name, hit in invalid_samples(x, work, rules).items():  # stuck, rail, spike (the live estimator's too)
        counts[name] = counts.get(name, 0) + int(hit.sum())
        if name != "rail":  # a rail's samples are real readings: kept, never filled
            valid &= ~hit
    report = ChannelQuality(channel, topic, unit, int(x.size), counts, _spans(t, ~valid),
                            valid=valid, gaps_s=stamp_gaps(t))
    return x, report


#: A spacing of the stamps over this many median spacings is a gap (samples missing): the
#: holes the LCO analysis bridges, so the same number.
GAP_SPACINGS = HOLE_SPACINGS
#: Gaps longer than this (s) split the identification window (estimation.dwell_analysis
#: valid_span: the longest stretch without one is identified; the LCO analysis bridges them).
MAX_GAP_S = 0.1


def stamp_gaps(t: np.ndarray) -> list[tuple[float, float]]:
    """(before, after) stamps (s) of the gaps in ``t`` (sorted): spacings over GAP_SPACINGS
    median spacings. A dropout leaves no NaN to mask, only the missing stamps; unreported,
    it silently shortened the analysed window (a 0.5 s dropout moved an LCO amplitude 2.7 %,
    bench_sensor_faults.py tuning seed 8) until the LCO analysis bridged such holes."""
    t = np.asarray(t, dtype=np.float64)
    t = t[np.isfinite(t)]
    if t.size < 10:
        return []
    d = np.diff(np.sort(t))
    step = float(np.median(d))
    if step <= 0:
        return []
    idx = np.flatnonzero(d > GAP_SPACINGS * step)
    ts = np.sort(t)
    return [(float(ts[i]), float(ts[i + 1])) for i in idx]


# ---------------------------------------------------------------- sessions

MIN_CYCLES = 3.0


def short_record_check(results: list, source: str, min_segment_s: float) -> list[str]:
    """Warnings for segments shorter than ``min_segment_s`` (s) analysed whole; raises
    DataError with the reason when none holds ``MIN_CYCLES`` cycles of its oscillation."""
    from aeroelastic_twin.errors import DataError

    notes, best = [], (0.0, math.nan, 0.0)
    for r in results:
        dur = float(r.window_s[1] - r.window_s[0])
        best = best if best[2] >= dur else (best[0], best[1], dur) if best[0] == 0 else best
        freqs = [c.get("frequency_hz", math.nan) for c in r.lco.values()]
        freqs = [f for f in freqs if isinstance(f, float) and math.isfinite(f)]
        f = freqs[0] if freqs else math.nan
        cycles = dur * f if freqs else 0.0
        if cycles > best[0]:
            best = (cycles, f, dur)
        if cycles >= MIN_CYCLES:
            notes.append(f"short record: {dur:.2f} s at {r.segment.speed_mps:.3f} m/s "
                         f"({cycles:.1f} cycles at {f:.3f} Hz) is shorter than {min_segment_s} s; "
                         "analysed whole, without settling")
    if not notes:
        cycles, f, dur = best
        what = (f"{cycles:.1f} cycles at {f:.3f} Hz" if math.isfinite(f)
                else "no oscillation of 3 cycles found in it")
        raise DataError(f"session {source or '(arrays)'}: record too short to analyse: "
                        f"{max(dur, 0.0):.2f} s, {what}; at least {MIN_CYCLES:.0f} cycles are needed")
    return notes


def mask_session(session: Any, rules: QualityRules | None = None, *,
                 angles: Iterable[str] = (), channels: Iterable[str] = ("pitch", "plunge", "accel")
                 ) -> tuple[Any, dict[str, ChannelQuality]]:
    """Apply the rules to the position channels of a SessionData.

    Each topic's first field (alpha, h, h_ddot) is checked; a masked sample is masked in
    every field of that topic, then filled or removed (``fill_gaps``). Returns the new
    SessionData and the reports by topic. ``angles`` are the signal names that are angles.
    """
    from aeroelastic_twin.session.data import SIGNALS, Signal

    rules = rules or QualityRules()
    angles = set(angles)
    reports: dict[str, ChannelQuality] = {}
    new: dict[str, Signal] = {}
    for name in channels:
        sig = getattr(session, name)
        if len(sig) < 10:
            continue
        topic, units = SIGNALS[name]
        key = next(iter(units))
        x, rep = check_channel(sig.t, sig[key], rules, angle=name in angles, channel=name,
                               topic=topic, unit=units[key])
        reports[topic] = rep
        values = dict(sig.values)
        values[key] = x
        if rep.valid.all():
            if rep.counts.get("wrap"):
                new[name] = Signal(sig.topic, sig.t, values)
            continue
        values[key], keep = fill_gaps(sig.t, x, rep.valid, rules.max_fill_s)
        for k, v in values.items():
            ok = rep.valid & np.isfinite(v)
            if k != key and ok.any():  # a rate field that was not recorded stays NaN
                values[k] = fill_gaps(sig.t, v, ok, rules.max_fill_s)[0]
        new[name] = Signal(sig.topic, sig.t[keep], {k: v[keep] for k, v in values.items()})
    return replace(session, **new), reports


def warnings_of(reports: Mapping[str, ChannelQuality]) -> list[str]:
    """The one-line warnings of the channels that had findings."""
    return [w for w in (r.warning() for r in reports.values()) if w]


# ---------------------------------------------------------------- sidecar with a bag


def write_sidecar(bag: str | Path, reports: Mapping[str, ChannelQuality], rules: QualityRules,
                  angles: Iterable[str] = (), source: str = "") -> Path:
    """Store the import's quality report next to the bag's data (``<bag>/quality.yaml``)."""
    import yaml

    path = Path(bag) / SIDECAR
    doc = {"source": source, "rules": rules.to_dict(), "angles": sorted(angles),
           "topics": {k: r.to_dict() for k, r in reports.items()}}
    path.write_text(yaml.safe_dump(doc, sort_keys=False))
    return path


def read_sidecar(bag: str | Path) -> dict[str, Any] | None:
    """The quality report stored with an imported bag, or None if it has none."""
    import yaml

    path = Path(bag) / SIDECAR
    if not path.is_file():
        return None
    doc = yaml.safe_load(path.read_text()) or {}
    return doc if isinstance(doc, dict) else None


def session_quality(session: Any, rules: QualityRules | None = None, *,
                    reports_out: dict[str, ChannelQuality] | None = None
                    ) -> tuple[Any, dict[str, dict[str, Any]], list[str]]:
    """What every analysis calls: the import report of the bag (if any) merged with the
    rules run on the samples read, the masked session, and the warnings.

    Returns (masked session, data_quality by topic, warnings); the ChannelQuality of each
    checked channel (by channel name) go into ``reports_out`` if given.
    """
    stored = read_sidecar(session.source) if session.source else None
    # The pitch encoder's position is an angle by the sensor interface (rad), wherever the
    # session came from; an import may declare more.
    angles = {"pitch", *(stored.get("angles", []) if stored else [])}
    masked, reports = mask_session(session, rules, angles=angles)
    quality: dict[str, dict[str, Any]] = {}
    warnings: list[str] = []
    for topic, d in (stored or {}).get("topics", {}).items():
        quality[topic] = {"import": d}
        if d.get("warning"):
            warnings.append(f"at import: {d['warning']}")
        if d.get("offset_removed") is not None:
            warnings.append(f"at import: {topic}: offset {d['offset_removed']:.6g} {d.get('unit', '')} "
                            f"removed ({d.get('offset_kind') or 'declared'})")
    for topic, rep in reports.items():
        quality.setdefault(topic, {})["analysis"] = rep.to_dict()
        if rep.warning():
            warnings.append(rep.warning())
        if reports_out is not None:
            reports_out[rep.channel] = rep
    return masked, quality, warnings


#: An LCO amplitude read from a window in which more than this fraction of a channel's
#: samples were masked (and filled) is called a reconstruction (a few spikes, 0.2 %, are not;
#: a held encoder's runs are). Samples at a rail are not filled: they are kept as read and
#: the amplitude is fitted to the others (estimation.lco_prediction.clipped_amplitude).
RECONSTRUCTED_FRACTION = 0.02


def lco_reconstruction_notes(results: list, session: Any, reports: Mapping[str, ChannelQuality]) -> list[str]:
    """The warnings of amplitudes that are not plain readings: for every segment whose
    pitch or plunge was clipped or had holes (``_lco_characters``: the amplitude fitted to the
    samples off the rail or across the holes, or null and why), and for every LCO segment whose window had more than
    RECONSTRUCTED_FRACTION of a channel's samples masked and filled."""
    out = []
    for r in results:
        t0, t1 = r.window_s
        where = f"{'LCO' if r.is_lco else 'segment'} at {r.segment.speed_mps:.2f} m/s ({t0:.1f}-{t1:.1f} s)"
        for name, key, unit in (("pitch", "alpha", "rad"), ("plunge", "h", "m")):
            d = r.lco.get(key) or {}
            for note in ("clipped_note", "masked_note", "step_note"):
                if d.get(note):
                    out.append(f"{where}: {d[note]}")
            rep = reports.get(name)
            if not r.is_lco or rep is None or not rep.masked or rep.valid.size != len(getattr(session, name)):
                continue
            t = getattr(session, name).t  # as checked: rep.valid is aligned with it (any order)
            inside = (t >= t0) & (t < t1)
            frac = float(np.mean(~rep.valid[inside])) if inside.any() else 0.0
            if frac <= RECONSTRUCTED_FRACTION:
                continue
            amp = float(d.get("amplitude", float("nan")))
            out.append(f"{where}: {100 * frac:.0f} % of the {name} samples in its window were invalid and "
                       f"filled; its {name} amplitude {amp:.4g} {unit} is a reconstruction, not a measurement")
    return out


# ---------------------------------------------------------------- live


class StreamingChecker:
    """Sample-by-sample checks for a live channel (the estimator's incoming samples).

    Rejects non-finite samples, and samples outside median +- max(``range_k`` robust standard
    deviations, ``min_width``) of the last ``window`` accepted ones once ``warmup`` have set
    it. ``min_width`` (the channel's unit) must exceed any real motion from rest (a pluck,
    the limit cycle): e.g. 0.5 rad for pitch, 0.1 m for plunge. Counts per rule for
    /diagnostics. ``angle``: the channel is an angle (rad); :meth:`take` brings a sample
    that wrapped at 2*pi back within pi of the recent median (the offline ``wrap`` rule).
    ``at_rail``: samples of the last window held at its extreme value by a rail (the offline
    ``rail`` rule, re-run with the range): kept, since they are real readings; an
    amplitude read from them is a lower bound (a clipped sensor), so the estimator fits the
    cycle to the samples off the rail (``OnlineEstimator._measured_amplitudes``).
    """

    def __init__(self, *, min_width: float, range_k: float = 12.0, warmup: int = 200,
                 window: int = 2000, angle: bool = False) -> None:
        if not (isinstance(min_width, (int, float)) and math.isfinite(min_width) and min_width > 0):
            raise ParameterError(f"quality.min_width = {min_width!r}: expected a positive number "
                                 "(the channel's unit)")
        self.range_k, self.min_width, self.warmup, self.window = range_k, min_width, warmup, window
        self._buf: deque[float] = deque(maxlen=window)
        self._accepted = 0
        self._lo, self._hi = -math.inf, math.inf
        self.counts = {"nan": 0, "range": 0}
        self.total = 0
        self.angle, self.wrapped = angle, 0
        self._ref = math.nan  # the angle's reference: first sample, then the recent median
        self.at_rail = 0
        self._rules = QualityRules()

    def take(self, x: float) -> float:
        """The sample to keep: ``x``, or for an angle ``x`` brought within pi of the
        reference (it wrapped at 2*pi); NaN if refused (counted)."""
        if self.angle and math.isfinite(x):
            if not math.isfinite(self._ref):
                self._ref = x
            y = self._ref + math.remainder(x - self._ref, 2 * math.pi)
            if abs(y - x) > 1.0:
                # a wrapped reading lies in (-2 pi, 2 pi): 2 pi or beyond is a full-scale
                # glitch. (One count below full scale is also -1 count: held at rest or at a
                # wrapped peak, so it is brought back like any wrapped sample.)
                if abs(x) >= 2 * math.pi:
                    self.total += 1
                    self.counts["range"] += 1
                    return math.nan
                self.wrapped += 1
                x = y
        return x if self.accept(x) else math.nan

    def accept(self, x: float) -> bool:
        """True if ``x`` is a valid sample (and it joins the range estimate)."""
        self.total += 1
        if not math.isfinite(x):
            self.counts["nan"] += 1
            return False
        if not (self._lo <= x <= self._hi):
            self.counts["range"] += 1
            return False
        self._buf.append(x)  # a deque of at most `window` samples
        self._accepted += 1
        # The range is refreshed every 50 accepted samples (a median of the window costs
        # ~0.1 ms: once a sample would be more than the 1 kHz encoder's budget).
        if len(self._buf) >= self.warmup and self._accepted % 50 == 0:
            b = np.asarray(self._buf)
            med = float(np.median(b))
            half = max(self.range_k * 1.4826 * float(np.median(np.abs(b - med))), self.min_width)
            self._lo, self._hi = med - half, med + half
            self._ref = med
            if self._accepted % 500 == 0:  # ~0.14 ms a run (bench_estimator_intake: 2.5 us a sample in all)
                self.at_rail = int(_rail(b, np.ones(b.size, bool), self._rules).sum())
        return True

    @property
    def rejected(self) -> int:
        return sum(self.counts.values())

    @property
    def recent(self) -> int:
        """Accepted samples in the window (what ``at_rail`` counts in)."""
        return len(self._buf)

    def status(self) -> dict[str, str]:
        """Key/value pairs for a diagnostic_msgs KeyValue list."""
        out = {"samples": str(self.total), "rejected": str(self.rejected),
               **{f"rejected_{k}": str(v) for k, v in self.counts.items()}}
        if self.angle:
            out["unwrapped"] = str(self.wrapped)
        out["at_rail"] = str(self.at_rail)
        return out
