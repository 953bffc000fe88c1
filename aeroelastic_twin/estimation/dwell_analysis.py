"""Constant-speed dwells of a session and their analysis: the one code path of the offline
``analyse`` and the live estimator's closed dwells (pure numpy/scipy).

1. ``SpeedSegmenter`` splits the airspeed into dwells. It is streaming (samples in any
   blocks; a dwell is reported *final* once no later sample can change it), and
   ``analyse`` feeds it the whole record at once, so both see the same dwells:
   a running median over ``SPEED_MEDIAN_S`` (pitot noise alone would split a dwell),
   runs anchored at their first sample (a sample further than ``speed_tolerance_mps +
   speed_relative_tolerance * U`` from the anchor starts a new run), runs shorter than
   ``min_segment_s`` dropped (ramps), adjacent runs at the same speed joined. A stretch
   between dwells at least ``sweep_window_s`` long (a slow sweep, or a constant speed whose
   pitot noise chops it into short runs) is cut into windows of that length from its start;
   a window whose smoothed speed changes by at most ``sweep_max_change`` of its mean is
   analysed as a dwell at that mean (quasi-steady: over 20 s a 10 % change moves the flutter
   mode's damping less than its identification error).
2. ``analyse_dwell`` characterises and identifies one dwell from the raw pitch and plunge
   samples: LCO characterisation (lco.characterize) from ``settle_s``, SSI from
   ``id_settle_s`` and the free decay from the dwell's start (estimation.dwell_id); each
   pole carries the mean smoothed airspeed over the samples it was read on (the SSI
   window, each decay's own span; ``DwellSpan.speed_over``, dwell_id.DwellModes).
3. ``flutter_rows`` picks the rows the fusion gets: up-sweep dwells with modes, in time
   order, up to the first limit cycle, one per speed (the latest).
"""
from __future__ import annotations

import bisect
import math
from dataclasses import dataclass, field, fields, replace
from typing import Any

import numpy as np

from aeroelastic_twin.errors import DataError

#: Window (s) of the airspeed's running median used for splitting (about the live
#: estimator's current-speed median, EstimatorConfig.speed_window_s).
SPEED_MEDIAN_S = 1.0
#: Airspeed spacings whose median sets the running median's length in samples.
SPEED_SPACING_SAMPLES = 20
#: Adjacent runs at most this far apart (s) at the same speed are one dwell.
MERGE_GAP_S = 1.0


@dataclass(frozen=True)
class DwellAnalysisSettings:
    """Settings of the dwell split and analysis (SI units); the fields of the same name in
    ``session.analysis.AnalysisSettings`` (which documents them) set them offline."""

    settle_s: float = 5.0
    id_settle_s: float = 0.5
    min_segment_s: float = 6.0
    speed_tolerance_mps: float = 0.05
    speed_relative_tolerance: float = 0.002
    id_rate_hz: float = 100.0
    lco_rate_hz: float = 250.0
    block_rows: int = 30
    id_segments: int = 8
    lco_pitch_threshold_rad: float = 0.005
    lco_max_amplitude_cv: float = 0.2
    lco_plunge_threshold_m: float = 0.002
    lco_min_damping: float = 0.002
    lco_max_decay_per_s: float = 0.01
    free_decay: bool = True
    decay_rate_hz: float = 200.0
    decay_min_ratio: float = 4.0
    decay_max_s: float = 30.0
    sweep_window_s: float = 20.0
    sweep_max_change: float = 0.10
    mode_shapes: bool = False

    @classmethod
    def of(cls, settings: Any) -> DwellAnalysisSettings:
        """The dwell settings of any settings object with these fields (AnalysisSettings)."""
        return cls(**{f.name: getattr(settings, f.name) for f in fields(cls)})

    def id_settings(self):
        """The estimation.dwell_id settings of these settings."""
        from aeroelastic_twin.estimation.dwell_id import DwellIdSettings

        return DwellIdSettings(rate_hz=self.id_rate_hz, settle_s=self.id_settle_s,
                               block_rows=self.block_rows, n_segments=self.id_segments,
                               free_decay=self.free_decay, decay_rate_hz=self.decay_rate_hz,
                               decay_min_ratio=self.decay_min_ratio, decay_max_s=self.decay_max_s,
                               # the flutter mode's shape readings (docs/estimation.md "The
                               # flutter mode's shape"): only when the model update fits them
                               **({"decay_shape_skip_s": 0.5, "ssi_shape_min_std": (0.0, 0.01)}
                                  if self.mode_shapes else {}))


@dataclass(frozen=True)
class DwellSpan:
    """One dwell: mean (smoothed) airspeed (m/s), start and end (s), 'up' or 'down' (the
    speed rose or fell from the previous dwell; 'up' for the first), position (0, 1, ...),
    and whether it is a window of a slow sweep rather than a constant speed.

    ``airspeed_t`` (s) and ``airspeed_mps`` (m/s): the smoothed airspeed over the dwell
    (``SpeedSegmenter`` fills them; empty otherwise), so that each reading of the dwell
    carries the speed it was measured at (``speed_over``)."""

    speed_mps: float
    start_s: float
    end_s: float
    direction: str
    index: int
    sweep: bool = False
    airspeed_t: np.ndarray = field(default_factory=lambda: np.zeros(0), compare=False, repr=False)
    airspeed_mps: np.ndarray = field(default_factory=lambda: np.zeros(0), compare=False, repr=False)

    @property
    def duration_s(self) -> float:
        return self.end_s - self.start_s

    def speed_at(self, t: np.ndarray) -> np.ndarray:
        """The smoothed airspeed (m/s) at stamps ``t`` (s); the dwell's speed without samples."""
        t = np.asarray(t, dtype=float)
        if self.airspeed_t.size < 2:
            return np.full(t.shape, self.speed_mps)
        return np.interp(t, self.airspeed_t, self.airspeed_mps)

    def speed_over(self, t0: float, t1: float) -> tuple[float, float]:
        """Mean and std (m/s) of the smoothed airspeed over [t0, t1) (s): the speed a reading
        fitted there was measured at, and its spread. The dwell's speed and 0 without samples."""
        t, u = self.airspeed_t, self.airspeed_mps
        i0, i1 = np.searchsorted(t, [t0, t1])
        if i1 - i0 < 1:
            return (float(np.interp(0.5 * (t0 + t1), t, u)), 0.0) if t.size >= 2 else (self.speed_mps, 0.0)
        return float(np.mean(u[i0:i1])), float(np.std(u[i0:i1]))


# ---------------------------------------------------------------- the split


@dataclass
class _Run:
    """Airspeed samples [i0, i1) of one run; i1 None while it is open; its speed (m/s)."""

    i0: int
    i1: int | None
    start_s: float
    end_s: float
    speed_mps: float


class SpeedSegmenter:
    """Streaming split of an airspeed record into dwells (module docstring, step 1).

    Parameters
    ----------
    settings : DwellAnalysisSettings (speed_tolerance_mps, speed_relative_tolerance,
        min_segment_s are used).

    ``add(t, U)`` takes stamps (s, increasing) and speeds (m/s); ``dwells(end_s)`` gives
    the dwells so far with a flag each: final (no later sample can change it). After
    ``close()`` every dwell is final. Memory: all airspeed samples (16 bytes each: 1.2 MB
    per hour at 20 Hz).
    """

    def __init__(self, settings: DwellAnalysisSettings):
        self.settings = settings
        self._t: list[float] = []
        self._u: list[float] = []
        self._smooth: list[float] = []  # final values of the running median
        self._half = None  # half length of the running median (samples), once known
        self._starts: list[int] = []  # first sample of each run
        self._anchor = math.nan
        self._closed = False
        self._profiles: dict[tuple[int, int], tuple[np.ndarray, np.ndarray]] = {}

    def add(self, t: np.ndarray, U: np.ndarray) -> None:
        if self._closed:
            raise DataError("speed segmenter: samples after close()")
        self._t.extend(float(x) for x in np.asarray(t, dtype=float).ravel())
        self._u.extend(float(x) for x in np.asarray(U, dtype=float).ravel())
        self._advance(final=False)

    def close(self) -> None:
        """End of the record: the last samples' median uses the last value beyond it."""
        if not self._closed:
            self._advance(final=True)
            self._closed = True

    def _median_half(self, final: bool) -> int | None:
        if self._half is None and (len(self._t) > SPEED_SPACING_SAMPLES or (final and len(self._t) >= 3)):
            dt = float(np.median(np.diff(self._t[:SPEED_SPACING_SAMPLES + 1])))
            k = int(round(SPEED_MEDIAN_S / dt)) if dt > 0 else 1
            k += 1 - k % 2  # odd: a centred window
            self._half = k // 2 if k >= 3 else 0
        return self._half

    def _advance(self, final: bool) -> None:
        """Median the samples whose window is complete (all at the end) and walk them."""
        half = self._median_half(final)
        n = len(self._u)
        if half is None or n == 0:
            return
        done = len(self._smooth)
        upto = n if final else n - half
        if upto <= done:
            return
        # samples done - half .. n-1, with 'nearest' edges (first and last values repeated)
        left = np.full(max(half - done, 0), self._u[0])
        right = np.full(half if final else 0, self._u[-1])
        padded = np.concatenate((left, self._u[max(done - half, 0):], right))
        win = np.lib.stride_tricks.sliding_window_view(padded, 2 * half + 1)[:upto - done]
        new = np.median(win, axis=1)
        s = self.settings
        for i, v in enumerate(new.tolist(), start=done):
            if not self._starts:
                self._starts.append(i)
                self._anchor = v
            elif abs(v - self._anchor) > s.speed_tolerance_mps + s.speed_relative_tolerance * abs(self._anchor):
                self._starts.append(i)
                self._anchor = v
        self._smooth.extend(new.tolist())

    def _runs(self, end_s: float) -> list[_Run]:
        """The runs of at least min_segment_s (s); the last one open unless closed."""
        out = []
        t, sm = self._t, self._smooth
        bounds = self._starts + [len(sm)]
        for k, (i0, i1) in enumerate(zip(bounds[:-1], bounds[1:])):
            last = k == len(bounds) - 2
            end = max(end_s, t[-1]) if last else t[i1]
            if end - t[i0] < self.settings.min_segment_s:
                continue
            out.append(_Run(i0, None if last and not self._closed else i1, t[i0], end,
                            float(np.mean(sm[i0:i1]))))
        return out

    def _cannot_join(self, run: _Run, speed: float, end: float) -> bool:
        """The dwell at ``speed`` (m/s) ending at ``end`` (s) stays apart from the next
        kept ``run`` whatever comes: the run is closed (its speed is fixed), starts too
        late, or its anchor is too far for its mean ever to join (every sample of a run
        lies within the tolerance of its anchor)."""
        if run.i1 is not None or run.start_s - end > MERGE_GAP_S:
            return True
        s = self.settings
        anchor = self._smooth[run.i0]
        reach = s.speed_tolerance_mps + s.speed_relative_tolerance * abs(anchor)
        largest = abs(anchor) + reach
        return abs(anchor - speed) > reach + s.speed_tolerance_mps + s.speed_relative_tolerance * largest

    def closed_copy(self) -> SpeedSegmenter:
        """A closed copy (the record ended here); this one goes on taking samples."""
        other = SpeedSegmenter(self.settings)
        other._t, other._u, other._smooth = list(self._t), list(self._u), list(self._smooth)
        other._half, other._starts, other._anchor = self._half, list(self._starts), self._anchor
        other.close()
        return other

    def _sweep_windows(self, a: float, b: float, fixed_until: float
                       ) -> list[tuple[float, float, float, bool, bool]]:
        """Windows (speed, start, end, final, True) of the stretch [a, b) (s) between dwells:
        pieces of sweep_window_s from ``a`` whose smoothed speed changes by at most
        sweep_max_change of its mean, with at least half the expected airspeed samples. A
        window is final once it ends at or before ``fixed_until`` (s): no run that can
        still become a dwell starts before it."""
        s = self.settings
        width = s.sweep_window_s
        if width <= 0 or b - a < width:
            return []
        n = len(self._smooth)
        spacing = float(np.median(np.diff(self._t[:min(n, SPEED_SPACING_SAMPLES + 1)]))) if n > 1 else math.inf
        # the stretch's samples only: the live core asks at every update, the record grows
        lo, hi = bisect.bisect_left(self._t, a, 0, n), bisect.bisect_left(self._t, b, 0, n)
        t, sm = np.asarray(self._t[lo:hi]), np.asarray(self._smooth[lo:hi])
        out = []
        for k in range(int((b - a) // width)):
            w0, w1 = a + k * width, a + (k + 1) * width
            i0, i1 = np.searchsorted(t, [w0, w1])
            if i1 - i0 < 0.5 * width / spacing:
                continue  # an airspeed gap, not a sweep
            v = sm[i0:i1]
            mean = float(np.mean(v))
            if float(np.max(v) - np.min(v)) > s.sweep_max_change * abs(mean):
                continue  # too fast a change to be one speed
            out.append((mean, w0, w1, self._closed or w1 <= fixed_until, True))
        return out

    def dwells(self, end_s: float) -> list[tuple[DwellSpan, bool]]:
        """The dwells up to ``end_s`` (s, the record's end) and whether each is final."""
        if not self._smooth:
            return []
        s = self.settings
        groups: list[list[_Run]] = []
        spans: list[tuple[float, float, float]] = []  # speed, start, end of each group
        for run in self._runs(end_s):
            if spans:
                speed, start, end = spans[-1]
                tol = s.speed_tolerance_mps + s.speed_relative_tolerance * run.speed_mps
                if run.start_s - end <= MERGE_GAP_S and abs(run.speed_mps - speed) <= tol:
                    w0, w1 = end - start, run.end_s - run.start_s
                    spans[-1] = ((w0 * speed + w1 * run.speed_mps) / (w0 + w1), start, run.end_s)
                    groups[-1].append(run)
                    continue
            spans.append((run.speed_mps, run.start_s, run.end_s))
            groups.append([run])
        marked = []  # (speed, start, end, final, sweep) of the dwells and sweep windows in time order
        record_end = max(end_s, self._t[-1])
        latest_start = self._t[self._starts[-1]]  # the open run (it may still become a dwell)
        previous_end = self._t[0]
        for k, (speed, start, end) in enumerate(spans):
            marked += self._sweep_windows(previous_end, start, latest_start)
            if self._closed:
                final = True
            elif k + 1 < len(groups):
                final = self._cannot_join(groups[k + 1][0], speed, end)
            else:
                final = False
            marked.append((speed, start, end, final, False))
            previous_end = end
        marked += self._sweep_windows(previous_end, record_end, latest_start)
        out = []
        n = len(self._smooth)
        for k, (speed, start, end, final, sweep) in enumerate(marked):
            direction = "up" if k == 0 or speed >= marked[k - 1][0] else "down"
            profile = self._profile(start, end, n) if final else ()  # a dwell is analysed once final
            out.append((DwellSpan(speed, start, end, direction, k, sweep, *profile), final))
        return out

    def _profile(self, start: float, end: float, n: int) -> tuple[np.ndarray, np.ndarray]:
        """Stamps (s) and smoothed speeds (m/s) over [start, end) (s), cached: the live core
        asks for the dwells at every update, and a final dwell's samples no longer change."""
        i0, i1 = bisect.bisect_left(self._t, start, 0, n), bisect.bisect_left(self._t, end, 0, n)
        key = (i0, i1)
        if key not in self._profiles:
            self._profiles[key] = (np.asarray(self._t[i0:i1]), np.asarray(self._smooth[i0:i1]))
        return self._profiles[key]


def split_dwells(t: np.ndarray, U: np.ndarray, end_s: float, settings: DwellAnalysisSettings
                 ) -> list[DwellSpan]:
    """The dwells of a whole airspeed record (stamps s, speeds m/s) ending at ``end_s``."""
    seg = SpeedSegmenter(settings)
    seg.add(t, U)
    seg.close()
    return [d for d, _final in seg.dwells(end_s)]


# ---------------------------------------------------------------- one dwell


@dataclass(frozen=True)
class DwellRecord:
    """Raw samples covering a dwell: pitch stamps (s) and alpha (rad), plunge stamps (s)
    and h (m), each sorted and finite."""

    t_alpha: np.ndarray
    alpha: np.ndarray
    t_h: np.ndarray
    h: np.ndarray

    def channels(self):
        return (("alpha", self.t_alpha, self.alpha), ("h", self.t_h, self.h))


@dataclass(frozen=True)
class DwellAnalysis:
    """What ``analyse_dwell`` found: LCO window and identification window (s), the LCO
    characterisation per signal ('alpha', 'h'), whether it is an LCO, the modes (or None)
    and a note."""

    window_s: tuple[float, float]
    id_window_s: tuple[float, float]
    lco: dict[str, dict[str, Any]]
    is_lco: bool
    modes: Any = None
    note: str = ""


def valid_span(t: np.ndarray, t0: float, t1: float, max_gap_s: float) -> tuple[float, float]:
    """The longest part of [t0, t1) (s) whose samples ``t`` have no gap over ``max_gap_s``."""
    i0, i1 = np.searchsorted(t, [t0, t1])
    w = t[i0:i1]
    if w.size < 2:
        return t0, t1
    dt = np.diff(w)
    limit = max(max_gap_s, 3.0 * float(np.median(dt)))
    cuts = np.flatnonzero(dt > limit)
    if not cuts.size:
        return t0, t1
    bounds = np.r_[0, cuts + 1, w.size]
    k = int(np.argmax(np.diff(bounds)))
    a, b = bounds[k], bounds[k + 1]
    start = t0 if a == 0 else float(w[a])
    end = t1 if b == w.size else float(w[b - 1]) + float(np.median(dt))
    return start, end


def _valid_window(rec: DwellRecord, t0: float, t1: float, max_gap_s: float = 0.1) -> tuple[float, float]:
    """[t0, t1) narrowed to the longest stretch where neither pitch nor plunge has a gap
    over ``max_gap_s`` (s), e.g. where a long NaN run was removed."""
    for _name, t, _x in rec.channels():
        if t.size > 1:
            t0, t1 = valid_span(t, t0, t1, max_gap_s)
    return t0, t1


def _settled(span: DwellSpan, settle_s: float) -> tuple[float, float]:
    return span.start_s + min(settle_s, 0.5 * span.duration_s), span.end_s


def _window(t: np.ndarray, x: np.ndarray, t0: float, t1: float) -> tuple[np.ndarray, np.ndarray]:
    """Samples with t0 <= t < t1 (s)."""
    i0, i1 = np.searchsorted(t, [t0, t1], side="left")
    return t[i0:i1], x[i0:i1]


def identification_input(rec: DwellRecord, t0: float, t1: float, rate_hz: float
                         ) -> tuple[np.ndarray, list[str]]:
    """The [h, alpha] record (columns with at least 2 samples in [t0, t1)) bin-averaged to
    ``rate_hz`` (dwell_id.dwell_input), and the names of its columns."""
    from aeroelastic_twin.estimation.dwell_id import dwell_input

    names = [name for name, t, x in reversed(rec.channels()) if _window(t, x, t0, t1)[0].size >= 2]
    if not names:
        return np.zeros((0, 0)), names
    return dwell_input(rec.t_h, rec.h, rec.t_alpha, rec.alpha, t0, t1, rate_hz), names


def _decimated(t: np.ndarray, x: np.ndarray, rate_hz: float) -> tuple[np.ndarray, np.ndarray]:
    """(t, x) bin-averaged to ``rate_hz`` (stamps at bin centres) if they are much faster."""
    from aeroelastic_twin.estimation.modal_id import resample_uniform

    native = (t.size - 1) / (t[-1] - t[0]) if t.size > 1 and t[-1] > t[0] else 0.0
    if native < 1.5 * rate_hz:
        return t, x
    n = int(np.floor((t[-1] - t[0]) * rate_hz))
    y = resample_uniform(t, x, float(t[0]), rate_hz, n)
    tc = t[0] + (np.arange(n) + 0.5) / rate_hz
    ok = np.isfinite(y)
    return tc[ok], y[ok]


#: What the fit names for samples missing from a window (removed NaN or stuck runs, dropouts).
_MISSING = "missing (masked runs removed or dropped out)"


def _block_frequency(t: np.ndarray, x: np.ndarray, f0: float, span: float = 0.03, n: int = 61
                     ) -> tuple[float, float]:
    """The frequency (Hz) within ``span`` (relative) of ``f0`` whose fit of 3 harmonics, in
    blocks of BLOCK_CYCLES cycles with their own phases, leaves the least residual on the
    samples (t s, x; holes allowed), and that residual: a frequency read across linearly
    bridged holes is off by up to several % (40 dropouts, report seed 152: 7 %), which over a
    block turns the phase enough to bias the peaks."""
    from aeroelastic_twin.estimation.lco_prediction import BLOCK_CYCLES

    width = BLOCK_CYCLES / f0
    edges = t[0] + width * np.arange(int((t[-1] - t[0]) // width) + 1)
    idx = np.clip(np.searchsorted(edges, t, side="right") - 1, 0, None)
    best, cost = f0, math.inf
    for f in f0 * (1.0 + np.linspace(-span, span, n)):
        total = 0.0
        for b in np.unique(idx):
            sel = idx == b
            if np.count_nonzero(sel) < 40:
                continue
            w = 2 * np.pi * f * (t[sel] - edges[b])
            A = np.column_stack([np.ones(w.size)] + [g(k * w) for k in (1, 2, 3) for g in (np.cos, np.sin)])
            r = x[sel] - A @ np.linalg.lstsq(A, x[sel], rcond=None)[0]
            total += float(r @ r)
        if total < cost:
            best, cost = float(f), total
    return best, cost


def _bridged(tr: np.ndarray, xr: np.ndarray, rail: np.ndarray, s: DwellAnalysisSettings,
             window: tuple[float, float]):
    """One channel's raw window (stamps s, values) as (t, x, LcoCharacter, fit): at
    lco_rate_hz, uniform. A window with holes in its stamps (masked runs removed, dropouts:
    spacings over lco_prediction.HOLE_SPACINGS medians) is kept whole: the cycle is fitted to the
    valid samples (lco_prediction.clipped_amplitude, as for a rail), the holes are filled by
    that fit for ``characterize`` (state, frequency, cycle spread), and the fit is the
    amplitude; samples missing at the ends of ``window`` (s) count as lost. ``fit`` is None
    without holes. Raises DataError as characterize does."""
    from aeroelastic_twin.estimation.lco_prediction import BLOCK_CYCLES, HOLE_SPACINGS, clipped_amplitude
    from aeroelastic_twin.nonlinear.lco import characterize

    tw, xw = _decimated(tr, xr, s.lco_rate_hz)
    d = np.diff(tr)
    holes = np.flatnonzero(d > HOLE_SPACINGS * np.median(d)) if tr.size > 2 else np.zeros(0, int)
    lost_ends = tr.size > 2 and max(tr[0] - window[0], window[1] - tr[-1]) > HOLE_SPACINGS * float(np.median(d))
    if not holes.size and not lost_ends:
        return tw, xw, characterize(tw, xw), None
    dt = float(np.median(np.diff(tw)))
    tu = tw[0] + dt * np.arange(int(round((tw[-1] - tw[0]) / dt)) + 1)
    xu = np.interp(tu, tw, xw)
    # grid points whose bin lies wholly in a hole of the raw stamps (bin averaging bridges
    # them by interpolation): the fit fills those
    miss = np.zeros(tu.size, bool)
    for i in holes:
        miss |= (tu - 0.5 * dt >= tr[i]) & (tu + 0.5 * dt <= tr[i + 1])
    c = characterize(tu, xu)  # bridged by interpolation: a first frequency only
    if c.state == "none":
        return tu, xu, c, None
    # the first frequency from the bridged record and from its longest stretch clear of
    # holes: the better fit of the two scans wins
    cuts = np.r_[0, holes + 1, tr.size]
    k = int(np.argmax(np.diff(cuts)))
    firsts = [c.frequency_hz]
    try:
        longest = characterize(*_decimated(tr[cuts[k]:cuts[k + 1]], xr[cuts[k]:cuts[k + 1]], s.lco_rate_hz))
        if math.isfinite(longest.frequency_hz):
            firsts.append(longest.frequency_hz)
    except DataError:
        pass  # too short a stretch: the bridged frequency alone
    f0 = min((_block_frequency(tu[~miss], xu[~miss], f) for f in firsts), key=lambda fc: fc[1])[0]
    # the whole window fitted first (the settling of a linearly bridged record is not to be
    # trusted: its bridged cycles look small), the holes filled by it, the record then
    # characterised, and the amplitude fitted over its settled cycles (as a whole record's)
    whole = clipped_amplitude(tr, xr, ~rail, f0, read=c.amplitude, cause=_MISSING, window_s=window)
    if not math.isfinite(whole.amplitude):
        return tu, xu, c, whole
    xu[miss] = whole.predict(tu[miss])
    c = characterize(tu, xu)
    # settled as characterize tells it (the last run of cycles within 1 % of the final
    # amplitude), on the cycles clear of the holes only: a filled cycle is the fit's, and
    # one off by a % would end the run there
    half = 0.5 / c.frequency_hz
    mids = c.cycle_times
    clear = np.ones(mids.size, bool)
    for i in holes:
        clear &= (mids + half < tr[i]) | (mids - half > tr[i + 1])
    amps = np.where(clear, c.cycle_amplitudes, np.nan)
    if np.count_nonzero(clear) >= 5:
        ref = float(np.median(amps[clear][-5:]))
        outside = np.flatnonzero(np.abs(amps - ref) > 0.01 * ref)  # NaN: not outside
        first = int(outside[-1]) + 1 if outside.size else 0
        if np.count_nonzero(clear[first:]) >= 3:
            c = characterize(tu, xu, settle_time=float(mids[first] - half))
    # the amplitude over the settled cycles: fitted to their valid samples, over at least
    # 2 blocks (a wandering cycle settles on its last 3 cycles only: the blocks reach back);
    # settled cycles all clear of the holes are read as they are (as in a whole record),
    # with the fit's std
    start = min(c.settle_time, tr[-1] - 2 * BLOCK_CYCLES / c.frequency_hz)
    after = tr >= start
    fit = clipped_amplitude(tr[after], xr[after], ~rail[after], c.frequency_hz, read=c.amplitude, cause=_MISSING)
    settled = mids >= c.settle_time
    if math.isfinite(fit.amplitude) and np.all(clear[settled]):
        fit = replace(fit, amplitude=c.amplitude, std=math.hypot(fit.std, fit.amplitude - c.amplitude))
    return tu, xu, c, replace(fit, valid_fraction=whole.valid_fraction)  # the note names the whole window's


def _lco_characters(rec: DwellRecord, t0: float, t1: float, s: DwellAnalysisSettings
                    ) -> tuple[dict[str, dict[str, Any]], bool]:
    """Pitch and plunge over [t0, t1) (s) as oscillations (lco.characterize), and whether
    one is a sustained oscillation above its threshold (an LCO candidate).

    A signal at its rail (lco_prediction.rail_mask on the raw samples) gets the amplitude
    fitted to its samples off the rail (``clipped_amplitude``: 'amplitude', NaN when it
    cannot be told, 'amplitude_std', 'amplitude_read', 'clipped_note'); one with holes in
    its stamps (long masked runs removed, dropouts) the amplitude fitted to its valid samples
    across the whole window (``_bridged``; 'masked_note'); a step of one sensor's gain
    (``mark_gain_step``) a 'step_note'."""
    from aeroelastic_twin.estimation.lco_prediction import clipped_amplitude, mark_gain_step, rail_mask

    lco: dict[str, dict[str, Any]] = {}
    found = {}  # key -> (raw stamps, raw values, LcoCharacter, rail mask)
    for key, t, x in rec.channels():
        tr, xr = _window(t, x, t0, t1)  # the raw samples: a rail is exact only in them
        if tr.size < 16:
            continue
        rail = rail_mask(xr)
        try:
            _tw, _xw, c, bridge = _bridged(tr, xr, rail, s, (t0, t1))
        except DataError as exc:
            lco[key] = {"state": "none", "note": str(exc)}
            continue
        d = c.to_dict()
        # spread of the cycle amplitudes over the analysed (settled) cycles only
        amps = c.cycle_amplitudes[c.cycle_times >= c.settle_time]
        d["cycle_amplitude_cv"] = (float(np.std(amps) / np.mean(amps))
                                   if amps.size >= 2 and np.mean(amps) > 0 else math.nan)  # 2: short records
        name = ("pitch", "rad") if key == "alpha" else ("plunge", "m")
        if bridge is not None:
            d.update(bridge.to_dict())
            d["masked_note"] = bridge.note(*name)
        lco[key] = d
        found[key] = (tr, xr, c, rail)
    for key, (tr, xr, c, rail) in found.items():
        if rail.any() and c.state != "none" and "masked_note" not in lco[key]:
            # a sensor at its rail: the amplitude read is a lower bound; the cycle fitted to
            # the samples off the rail (from the settled cycles on) is the measurement
            after = tr >= c.settle_time
            fit = clipped_amplitude(tr[after], xr[after], ~rail[after], c.frequency_hz, read=c.amplitude)
            lco[key].update(fit.to_dict())
            lco[key]["clipped_note"] = fit.note(*(("pitch", "rad") if key == "alpha" else ("plunge", "m")))
    is_lco = False
    thresholds = {"alpha": s.lco_pitch_threshold_rad, "h": s.lco_plunge_threshold_m}
    for key, (_tr, _xr, c, _rail) in found.items():
        d = lco[key]
        sustained = d["cycle_amplitude_cv"] <= s.lco_max_amplitude_cv
        # clipped or masked: the fitted amplitude, or when null the amplitude read
        amp = d["amplitude"] if math.isfinite(d["amplitude"]) else c.amplitude
        if c.state in ("steady", "growing") and sustained and amp >= thresholds[key]:
            is_lco = True
    if is_lco and len(found) == 2 and not any(rail.any() for *_, rail in found.values()):
        # a step of one sensor's gain (not told on a clipped signal: its cycle amplitudes
        # hold still at the rail while the other's follow the cycle). Only in a limit cycle
        # (one mode shape; the live check runs after onset alike): a pluck's two modes decay
        # at their own rates, so the ratio of a decaying response moves by itself (a slow
        # sweep with plucks named all 11 clean windows a gain change)
        mark_gain_step(lco, {k: (c.cycle_times, c.cycle_amplitudes) for k, (_tr, _xr, c, _r) in found.items()})
    return lco, is_lco


def lco_rule(s: DwellAnalysisSettings):
    """The nonlinear.lco.LcoRule of these settings (the live estimator's rule)."""
    from aeroelastic_twin.nonlinear.lco import LcoRule

    return LcoRule(min_pitch_amplitude_rad=s.lco_pitch_threshold_rad, min_plunge_amplitude_m=s.lco_plunge_threshold_m,
                   max_envelope_cv=s.lco_max_amplitude_cv, max_decay_per_s=s.lco_max_decay_per_s,
                   min_damping=s.lco_min_damping)


def _lco_decision(rec: DwellRecord, t0: float, t1: float, lco: dict, modes: Any,
                  s: DwellAnalysisSettings) -> tuple[bool, str]:
    """nonlinear.lco.lco_verdict of the window [t0, t1) (s): its characterisations ``lco``,
    its pitch (bin-averaged to lco_rate_hz) and the least-damped identified mode."""
    from aeroelastic_twin.nonlinear.lco import lco_verdict, segment_evidence

    z = zs = math.nan
    if modes is not None and modes.damping_ratios.size:
        j = int(np.argmin(modes.damping_ratios))
        z, zs = float(modes.damping_ratios[j]), float(modes.damping_std[j])
    t, x = _window(rec.t_alpha, rec.alpha, t0, t1)
    if t.size >= 16:
        try:  # a pitch with holes: the record measures on it bridged by the fit (_bridged)
            from aeroelastic_twin.estimation.lco_prediction import rail_mask

            t, x = _bridged(t, x, rail_mask(x), s, (t0, t1))[:2]
        except DataError:
            t, x = _decimated(t, x, s.lco_rate_hz)
    rule = lco_rule(s)
    # a clipped signal whose reconstruction is null (too much clipped) is judged on the
    # amplitude read, a lower bound (as it was made a candidate)
    read = {k: {**d, "amplitude": d["amplitude_read"]} if "amplitude_read" in d and not math.isfinite(d["amplitude"])
            else d for k, d in lco.items()}
    return lco_verdict(segment_evidence(read, t, x, rule, z, zs), rule)


def analyse_dwell(rec: DwellRecord, span: DwellSpan, settings: DwellAnalysisSettings,
                  reference: np.ndarray | None = None) -> DwellAnalysis:
    """Characterise and identify one dwell (module docstring, step 2).

    Parameters
    ----------
    rec : raw samples covering [span.start_s, span.end_s).
    span : the dwell (SpeedSegmenter). settings : DwellAnalysisSettings.
    reference : the model's two poles at the dwell's speed (1/s, ``model_reference``).
    """
    from aeroelastic_twin.estimation.dwell_id import at_speeds, identify_ssi, with_free_decay, with_sweep_allowance

    s = settings
    t0, t1 = _settled(span, s.settle_s)  # kept whole: holes are bridged by _lco_characters
    lco, is_lco = _lco_characters(rec, t0, t1, s)
    id_window = _valid_window(rec, *_settled(span, s.id_settle_s))
    # identified in LCO candidates too: a clearly damped mode rules the LCO out
    dset = s.id_settings()
    y, _names = identification_input(rec, *id_window, s.id_rate_hz)
    modes, note = identify_ssi(y, dset, reference)
    if is_lco:  # a candidate: the one LCO rule of analyse and the live estimator decides
        is_lco, why = _lco_decision(rec, t0, t1, lco, modes, s)
        note = note if is_lco else why
    if is_lco and span.sweep:
        # On a sweep the random response of the flutter mode grows steadily as its damping
        # falls (a ramp to 0.92 U_f passed every test of the rule): not told apart from an
        # LCO's onset there, so neither claimed nor used as a stable speed.
        is_lco, modes = False, None
        note = ("sweep window: a growing oscillation (a limit cycle, or the random response "
                "rising toward flutter; not told apart on a sweep): not used")
    if is_lco:
        modes, note = None, "LCO: modes not identified"
    if modes is not None:
        # the SSI reading's speed: the mean over its window (on a sweep not the window's mean
        # when the id window is shorter; on a dwell the same to pitot noise)
        u, u_std = span.speed_over(*id_window)
        modes = at_speeds(modes, np.full(modes.eigenvalues.size, u), np.full(modes.eigenvalues.size, u_std))
    if modes is not None and s.free_decay:
        y_decay, names = identification_input(rec, span.start_s, span.end_s, s.decay_rate_hz)
        if "h" in names:
            # each free decay's speed: the airspeed at the bin centres of the rows it is fitted on
            speed = span.speed_at(span.start_s + (np.arange(y_decay.shape[0]) + 0.5) / s.decay_rate_hz)
            try:
                # a sweep window's background is the previous pluck's ring: the ring test
                dwin = replace(dset, decay_ring_test=True) if span.sweep else dset
                modes, why = with_free_decay(y_decay, dwin, modes, reference, speed=speed)
            except DataError as exc:  # the free decays add to the SSI modes; their failure keeps them
                why = f"free decays not used: {exc}"
            note = "; ".join(x for x in (note, why) if x)
    if modes is not None and span.sweep:
        modes = with_sweep_allowance(modes, dset.sweep_decay_std_per_s)
    return DwellAnalysis((t0, t1), id_window, lco, is_lco, modes, note)


def model_reference(model: Any, speed: float) -> np.ndarray | None:
    """The model's two oscillatory eigenvalues (Im > 0, 1/s) at ``speed`` (m/s), lower
    frequency first; None without a model or when it has fewer."""
    from aeroelastic_twin.physics.flutter import eigenvalues

    if model is None or not math.isfinite(speed):
        return None
    lam = np.asarray(eigenvalues(model, speed))
    osc = lam[lam.imag > 1e-6]
    if osc.size < 2:
        return None
    return osc[np.argsort(osc.imag)][:2]


# ---------------------------------------------------------------- rows of the fusion


def usable_dwells(dwells: list[tuple[DwellSpan, bool, Any]]) -> list[tuple[DwellSpan, Any]]:
    """The (span, modes) the flutter prediction may use, from (span, is_lco, modes) in time
    order: up-sweep dwells with finite identified modes, up to the first limit cycle (past
    onset the linear modes are no longer what the margin describes)."""
    out = []
    for span, is_lco, modes in dwells:
        if span.direction != "up":
            continue
        if is_lco:
            break
        if modes is None or modes.eigenvalues.size < 1 or not np.all(np.isfinite(modes.eigenvalues)):
            continue
        out.append((span, modes))
    return out


def calm_speeds(dwells: list[tuple[DwellSpan, bool, Any]]) -> list[float]:
    """Speeds (m/s) of the up-sweep dwells flown without a limit cycle and with modes
    identified (data to tell by), up to the first limit cycle, from (span, is_lco, modes) in
    time order, whatever the flutter mode's damping read: past its flutter speed a rig grows
    into an LCO, so a prediction below one of them contradicts the session (the fusion warns;
    the constraint takes only decays measured beyond their std, as a dwell just above U_f may
    not have grown yet)."""
    out = []
    for span, is_lco, modes in dwells:
        if is_lco:
            break
        if span.direction == "up" and modes is not None:
            out.append(float(span.speed_mps))
    return out


def flutter_rows(dwells: list[tuple[DwellSpan, bool, Any]]) -> list:
    """The fusion's rows (fusion.SpeedModes) of ``usable_dwells``: one per speed rounded to
    1 mm/s, the latest dwell at a speed winning."""
    from aeroelastic_twin.estimation.fusion import SpeedModes

    by_speed: dict[float, Any] = {}
    for span, modes in usable_dwells(dwells):
        by_speed[round(span.speed_mps, 3)] = SpeedModes.from_estimate(span.speed_mps, modes)
    return list(by_speed.values())

