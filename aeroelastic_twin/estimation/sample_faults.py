"""Invalid samples of a sensor channel: the detector of the data-quality rules.

The rules (session.quality's module docstring and docs/bags.md): ``nan`` and ``wrap`` are
told by the reader; here ``stuck`` (a value held while the signal moves, or a run at a
constant value), ``rail`` (samples at the channel's own extreme: clipping) and ``spike``
(bursts of a few samples far from their neighbours), and :func:`fill_gaps`, the spline fill
of short masked runs. It sits below both users so that they run one detector: ``analyse``
(session.quality.check_channel, on a whole record) and the live estimator
(online._Masker, on a streaming buffer with a few samples of lookahead; its spike limit
also carries the scale of the record so far, :class:`RecordScale`, as a whole record's does).
"""
from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass, fields
from typing import Any

import numpy as np

from aeroelastic_twin.errors import ParameterError


def rail_mask(x: np.ndarray, valid: np.ndarray | None = None, band: float = 0.05,
              min_count: int = 10) -> np.ndarray:
    """Samples held at the record's extreme value when that is a rail (saturation): the
    extreme is held on more samples than lie in the ``band`` (fraction of the spread) just
    inside it (a sine dwells less there than at its peak quantum; a clipped one more), on
    at least ``min_count``, in at least 3 separate runs (a rest at the extreme is one run).
    ``valid`` : samples to consider (default all)."""
    x = np.asarray(x, dtype=np.float64)
    valid = np.isfinite(x) if valid is None else valid & np.isfinite(x)
    out = np.zeros(x.size, bool)
    v = x[valid]
    if v.size < 10:
        return out
    lo, hi = float(v.min()), float(v.max())
    u = np.unique(v)
    quantum = float(np.min(np.diff(u))) if u.size > 1 else 0.0
    width = band * (hi - lo)
    if width < 3.0 * quantum:  # a few counts of motion (a rest): no rail can be told apart
        return out
    for edge, inside in ((hi, (v < hi) & (v >= hi - width)), (lo, (v > lo) & (v <= lo + width))):
        at = valid & (x == edge)
        n_at = int(at.sum())
        runs = int(np.count_nonzero(np.diff(np.r_[0, at.astype(np.int8)]) == 1))
        if n_at >= max(min_count, 1) and n_at > int(inside.sum()) and runs >= 3:
            out |= at
    return out


# ------------------------------------------- invalid samples (session.quality's rules)

#: The rules of session.quality (its module docstring).
RULES = ("nan", "wrap", "stuck", "rail", "spike")


@dataclass(frozen=True)
class QualityRules:
    """Which rules run and their thresholds (session.quality's module docstring; units noted)."""

    nan: bool = True
    wrap: bool = True
    stuck: bool = True
    rail: bool = True
    spike: bool = True
    min_run: int = 3
    range_quantile: float = 0.001
    range_margin: float = 0.5
    range_k: float = 8.0
    rail_min_count: int = 10
    rail_band: float = 0.05
    spike_k: float = 8.0
    spike_floor: float = 0.05
    max_fill_s: float = 0.1
    stuck_jump_k: float = 5.0
    stuck_inside_min_run: int = 10

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            if f.name in RULES:
                if not isinstance(v, bool):
                    raise ParameterError(f"quality.{f.name} = {v!r}: expected true or false")
            elif isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v < 0:
                raise ParameterError(f"quality.{f.name} = {v!r}: expected a finite number >= 0")

    @classmethod
    def without(cls, names: Iterable[str]) -> QualityRules:
        """Default rules with those in ``names`` turned off."""
        names = list(names)
        bad = [n for n in names if n not in RULES]
        if bad:
            raise ParameterError(f"quality rule {bad[0]!r} unknown; rules are {', '.join(RULES)}")
        return cls(**{n: False for n in names})

    @classmethod
    def none(cls) -> QualityRules:
        """Every rule off: the record is taken as it is."""
        return cls.without(RULES)

    def enabled(self) -> list[str]:
        return [r for r in RULES if getattr(self, r)]

    def to_dict(self) -> dict[str, Any]:
        return {f.name: getattr(self, f.name) for f in fields(self)}


def _runs(mask: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Start and end (exclusive) indices of the True runs of ``mask``."""
    d = np.diff(np.r_[0, mask.astype(np.int8), 0])
    return np.flatnonzero(d == 1), np.flatnonzero(d == -1)


def _constant_runs(x: np.ndarray, min_run: int) -> np.ndarray:
    """True on samples inside runs of at least ``min_run`` equal values."""
    same = np.r_[False, x[1:] == x[:-1]]  # equal to the previous sample
    starts, ends = _runs(same)
    long = ends - starts + 1 >= min_run
    # +1 at each long run's first sample (s - 1), -1 after its last: cumsum marks the runs
    edges = np.zeros(x.size + 1, np.int64)
    np.add.at(edges, starts[long] - 1, 1)
    np.add.at(edges, ends[long], -1)
    return np.cumsum(edges[:-1]) > 0



def _quantum(v: np.ndarray) -> float:
    """Smallest step between distinct values (an ADC or encoder's resolution; 0 if constant)."""
    u = np.unique(v)
    return float(np.min(np.diff(u))) if u.size > 1 else 0.0


def _stuck(x: np.ndarray, valid: np.ndarray, rules: QualityRules, inside: bool = True) -> np.ndarray:
    """Samples in constant runs outside the robust range, and (``inside``) those inside it
    that the signal jumps into or out of (see the module docstring)."""
    runs = _constant_runs(x, rules.min_run) & valid
    if not runs.any():
        return runs
    free = x[valid & ~runs]
    if free.size < 10:
        return np.zeros(x.size, bool)
    lo, hi = np.quantile(free, [rules.range_quantile, 1 - rules.range_quantile])
    med = float(np.median(free))
    sigma = 1.4826 * float(np.median(np.abs(free - med)))
    # a record at rest flickers by a count or two: never narrower than 10 counts
    width = max(rules.range_margin * (hi - lo), 10.0 * _quantum(free))
    lo, hi = min(lo - width, med - rules.range_k * sigma), max(hi + width, med + rules.range_k * sigma)
    out = runs & ((x < lo) | (x > hi))
    if not inside:
        return out
    ok = valid & (x >= lo) & (x <= hi)
    return out | _held_while_moving(x, runs & ok, ok, rules)


def _held_while_moving(x: np.ndarray, runs: np.ndarray, ok: np.ndarray, rules: QualityRules) -> np.ndarray:
    """Constant runs inside the range that the signal enters or leaves by a jump: a sensor
    frozen (or reset to 0) mid-swing resumes far from where it stopped, while a real hold (a
    quantised peak, a rest) is left by a count or two. ``ok``: the valid samples inside the
    range; a jump is measured to the nearest of them within 3 samples of the run (a glitch
    beside a rest is not a jump of the rest)."""
    out = np.zeros(x.size, bool)
    starts, ends = _runs(runs)
    # a hold that ends in a quantised peak's hold (another value) is one stretch of the mask:
    # split it where the value changes, or the jump between them is never seen (a pitch held
    # 0.16 s at -1.1 A jumped 2 A into a 3-sample hold, unmasked: bench_sensor_faults seed 22)
    cut = np.flatnonzero(runs[1:] & runs[:-1] & (x[1:] != x[:-1])) + 1
    if cut.size:
        starts, ends = np.sort(np.r_[starts, cut]), np.sort(np.r_[ends, cut])
    long = ends - starts >= rules.stuck_inside_min_run
    if not long.any():
        return out
    pair = ok[1:] & ok[:-1]
    d = np.abs(np.diff(x))[pair]
    moving = d[d > 0]  # an encoder's counts: the step of the motion, not its holds
    if moving.size < 10:
        return out
    limit = max(rules.stuck_jump_k * float(np.median(moving)), 3.0 * _quantum(x[ok]))
    idx = np.flatnonzero(ok)

    def lone(j: int, other: int) -> bool:
        # a neighbour that itself jumped from its other side is a glitch (a spike beside a
        # hold: 200 spikes in a quantised record had 15 % of it masked as stuck)
        return 0 <= other < x.size and ok[other] and abs(x[j] - x[other]) > limit

    for a, b in zip(starts[long], ends[long]):  # the run is x[a:b]
        k = int(np.searchsorted(idx, a))
        before = idx[k - 1] if k > 0 and a - idx[k - 1] <= 3 else None
        k = int(np.searchsorted(idx, b))
        after = idx[k] if k < idx.size and idx[k] - (b - 1) <= 3 else None
        step_in = abs(x[a] - x[before]) if before is not None and not lone(before, before - 1) else 0.0
        step_out = abs(x[after] - x[b - 1]) if after is not None and not lone(after, after + 1) else 0.0
        if max(step_in, step_out) > limit:
            out[a:b] = True
    return out



@dataclass(frozen=True)
class SpikeScale:
    """The record-wide terms of the spike limit: the robust std of the residual to the
    5-sample running median (1.4826 MAD) and the spread between the 1 % and 99 % quantiles
    of the values (units of the channel)."""

    sigma: float
    spread: float


def spike_residual(v: np.ndarray) -> np.ndarray:
    """``v`` minus its 5-sample running median: what the spike rule measures."""
    from scipy.ndimage import median_filter

    return v - median_filter(v, size=5, mode="nearest")


def spike_scale(v: np.ndarray, r: np.ndarray) -> SpikeScale:
    """SpikeScale of values ``v`` and their residuals ``r`` (spike_residual)."""
    lo, hi = np.quantile(v, [0.01, 0.99])
    return SpikeScale(1.4826 * float(np.median(np.abs(r - np.median(r)))), float(hi - lo))


class RecordScale:
    """A streaming SpikeScale of everything a live channel has decided valid so far: a
    uniform subsample of the record (every ``step``-th sample; when it exceeds ``cap``
    every other one is dropped and the step doubles), so the cost per update stays bounded
    over an hour of 1 kHz samples while the quantiles are those of the whole record so far
    (the live spike limit must carry the record's range, as ``analyse``'s does: a 2 s
    window of a quiet stretch spans far less)."""

    def __init__(self, cap: int = 8192) -> None:
        self.cap = cap
        self.reset()

    def reset(self) -> None:
        self._v, self._r = np.empty(0), np.empty(0)
        self._step, self._seen = 1, 0
        self._scale: SpikeScale | None = None

    def add(self, v: np.ndarray, r: np.ndarray) -> None:
        """Values newly decided valid, oldest first, with their residuals (spike_residual)."""
        if not v.size:
            return
        take = (self._seen + np.arange(v.size)) % self._step == 0
        self._seen += v.size
        self._v, self._r = np.r_[self._v, v[take]], np.r_[self._r, r[take]]
        while self._v.size > self.cap:
            self._v, self._r, self._step = self._v[::2], self._r[::2], 2 * self._step
        self._scale = None

    @property
    def scale(self) -> SpikeScale | None:
        """The record's SpikeScale so far; None before 10 samples."""
        if self._scale is None and self._v.size >= 10:
            self._scale = spike_scale(self._v, self._r)
        return self._scale


#: Half-width (samples) of the local range in the spike limit (``_spikes``); at most the
#: live masker's lookahead (online.MASK_LOOKAHEAD, 16), so live and offline see the same range.
SPIKE_LOCAL = 10


def _spikes(x: np.ndarray, valid: np.ndarray, rules: QualityRules, record: SpikeScale | None = None) -> np.ndarray:
    """Single samples far from the running median of their valid neighbours. ``record``: the
    scale of the whole record so far (the live detector, whose ``x`` is a short window): the
    limit is then the larger of the window's and the record's."""
    from scipy.ndimage import maximum_filter1d, median_filter, minimum_filter1d

    out = np.zeros(x.size, bool)
    idx = np.flatnonzero(valid)
    if idx.size < 10:
        return out
    v = x[idx]
    r = spike_residual(v)
    own = spike_scale(v, r)
    sigma, spread = own.sigma, own.spread
    if record is not None:
        sigma, spread = max(sigma, record.sigma), max(spread, record.spread)
    floor = max(rules.spike_k * sigma, rules.spike_floor * spread, 4.0 * _quantum(v))
    # A smooth cycle's own curvature leaves a residual of A (w dt)^2 / 2 at its peaks: a
    # 10-15 Hz pluck at 1 kHz / 500 Hz, in a record quiet otherwise (small sigma and spread),
    # passed the record-wide limit and its first 0.3-0.7 s were masked (bench_campaign
    # --random-rig seeds 2007, 2008, 2016; the shipped rigs' 2-7 Hz leave 4-16x less). The
    # range over +-SPIKE_LOCAL samples is about SPIKE_LOCAL^2 such residuals (2 A once it
    # holds half a cycle), so spike_floor of it allows for the curvature up to fs/f ~ 14,
    # while a spike's own height is in its window: it is still told when it exceeds
    # spike_floor of that (as in a limit cycle).
    w = 2 * SPIKE_LOCAL + 1
    local = maximum_filter1d(v, w, mode="nearest") - minimum_filter1d(v, w, mode="nearest")
    limit = np.maximum(floor, rules.spike_floor * local)
    if not np.any(limit > 0):
        return out
    out[idx[np.abs(r) > limit]] = True
    # a burst of 3-5 glitched samples holds the 5-sample median: an 11-sample median of the
    # samples left sees past it (bench_sensor_faults.py: bursts of 1-5 samples left the LCO
    # amplitude up to 15 % off, flagged but unmasked)
    kept = np.abs(r) <= limit
    keep, limit = idx[kept], limit[kept]
    if keep.size >= 11:
        r2 = x[keep] - median_filter(x[keep], size=11, mode="nearest")
        starts, ends = _runs(np.abs(r2) > limit)
        for a, b in zip(starts, ends):
            # a burst: at most 5 adjacent samples, between adjacent valid neighbours that
            # agree (the signal comes back); a step, a gap or a rail's edge does not
            if b - a > 5 or a == 0 or b >= keep.size or keep[b] - keep[a - 1] != b - a + 1:
                continue
            # agree once the cycle's own motion across the burst is allowed for, at the slope
            # just outside it: a 500 Hz plunge moves more than the limit in 4 samples, and its
            # bursts of 3-4 samples were kept (bench_sensor_faults tuning seed 21: 38 of 83).
            # (Not the running median's motion: it jumps across a gap in the stamps too.)
            slope = 0.0
            lim = limit[a - 1:b + 1].min()
            both = a >= 2 and b + 1 < keep.size and keep[a - 1] - keep[a - 2] == 1 and keep[b + 1] - keep[b] == 1
            if both:
                slope = 0.5 * ((x[keep[a - 1]] - x[keep[a - 2]]) + (x[keep[b + 1]] - x[keep[b]]))
            if abs(x[keep[b]] - x[keep[a - 1]] - slope * (b - a + 1)) > lim:
                continue
            if both and _standoff(x, keep[a - 2], b - a) <= lim:
                # the 11-sample median cuts a smooth cycle's peak by ~4.5 A (w dt)^2: at 15 Hz
                # and 500 Hz that passed the limit and the peaks of every pluck were masked
                # (bench_campaign --random-rig seeds 2008, 2016); a burst stands off the smooth
                # curve through its neighbours, a peak does not
                continue
            out[keep[a:b]] = True
    return out


def _standoff(x: np.ndarray, i0: int, n: int) -> float:
    """Largest |x| distance of the ``n`` samples from i0 + 2 on to the cubic through the two
    samples each side of them (x[i0], x[i0 + 1] and x[i0 + n + 2], x[i0 + n + 3]). A
    cycle stays within ~6 A (w dt)^4 of it: 0.4 % of A at fs/f = 40, 6 % at 20 (a 25 Hz
    cycle at 500 Hz), under the limit there (5 % of the local range, ~2 A)."""
    k = np.array([0, 1, n + 2, n + 3])
    c = np.polyfit(k, x[i0 + k], 3)
    return float(np.max(np.abs(x[i0 + 2:i0 + 2 + n] - np.polyval(c, np.arange(2, n + 2)))))


def invalid_samples(x: np.ndarray, valid: np.ndarray, rules: QualityRules,
                    record: SpikeScale | None = None) -> dict[str, np.ndarray]:
    """The enabled rules ``stuck``, ``rail``, ``spike`` in that order on the finite samples
    ``valid`` of ``x``, each on the samples the ones before left: rule -> (N,) True where it
    hit. A rail's samples are real readings (kept by the caller); stuck and spike samples
    are invalid. The detector of session.quality.check_channel and of the live estimator
    (which passes ``record``, the spike scale of its record so far: ``_spikes``)."""
    work = valid & np.isfinite(x)
    out = {}
    for name in ("stuck", "rail", "spike"):
        if not getattr(rules, name):
            continue
        if name == "stuck":
            hit = _stuck(x, work, rules)
        elif name == "rail":
            hit = rail_mask(x, work, rules.rail_band, rules.rail_min_count)
        else:
            hit = _spikes(x, work, rules, record)
        out[name] = hit
        work = work & ~hit
    return out


def fill_gaps(t: np.ndarray, x: np.ndarray, valid: np.ndarray, max_fill_s: float
              ) -> tuple[np.ndarray, np.ndarray]:
    """Replace invalid samples by a cubic spline through the valid ones in gaps of at most
    ``max_fill_s`` (s); returns (x filled, keep) where ``keep`` drops the longer gaps."""
    from scipy.interpolate import CubicSpline

    x = np.asarray(x, dtype=np.float64).copy()
    keep = valid.copy()
    if valid.all() or valid.sum() < 4:
        return x, keep
    starts, ends = _runs(~valid)
    short = np.zeros(x.size, bool)
    for s, e in zip(starts, ends):
        inner = s > 0 and e < x.size
        if inner and t[e] - t[s - 1] <= max_fill_s:
            short[s:e] = True
    if short.any():
        x[short] = CubicSpline(t[valid], x[valid])(t[short])
        keep |= short
    return x, keep
