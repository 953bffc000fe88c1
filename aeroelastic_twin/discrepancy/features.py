"""Named features of an experiment, measured or simulated, with noise-aware uncertainty.

An experiment is data (:class:`MeasuredExperiment`): constant-speed segments, each a
sampled pitch and plunge record that starts from a known state (a pluck, or the
measured state), optionally tagged as an LCO held by feedback control (CBC, the
Bristol rig) or as part of an up/down sweep; plus summary values where no time series
exist (flutter speed and frequency, LCO amplitudes per speed, as in the paper's Table 2).

Features are computed identically on measured data and on the model's replay, so any
bias of the estimators cancels. For each segment and signal (``h`` in m, ``alpha`` in
rad) the record is cut into ``n_windows`` equal windows; in each window a truncated
Fourier series at the dominant frequency (harmonics 1..3 plus a mean) is fitted by
least squares. Feature kinds:

``mean`` (m or rad), ``amplitude`` (first-harmonic amplitude, m or rad), ``frequency``
(Hz), ``even`` and ``odd`` (2nd and 3rd harmonic amplitude over the first, -), and per
segment ``damping`` (decay rate of the envelope as a damping ratio, -, from the first
and last valid window) for free responses. Summary kinds: ``flutter_speed`` (m/s),
``flutter_frequency`` (Hz), ``lco_amplitude`` (m or rad) per speed and branch.
Sweep kinds (free segments tagged ``direction`` 'up' and 'down' at nearly the same
speeds, :func:`hysteresis_features`): ``hysteresis_amplitude`` (late first-harmonic
amplitude of the down-sweep record minus the up-sweep one, per speed and signal, m or
rad), ``hysteresis_width`` (m/s, speed span where the down sweep sustains an LCO and
the up sweep does not) and ``lco_lowest_speed`` (m/s, lowest speed of a sustained LCO
among the free records, i.e. how far LCOs reach below the up-sweep onset).

Each :class:`Feature` carries its uncertainty ``sigma`` (same unit), from the fit
residual (sensor noise and turbulence) and a relative floor, so that a difference can
be judged against the noise: z = (model - measured) / sigma.
"""
from __future__ import annotations

import csv
import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from aeroelastic_twin.errors import DataError, ParameterError
from aeroelastic_twin.nonlinear.lco import spectral_frequency

SIGNALS = ("h", "alpha")
SIGNAL_UNITS = {"h": "m", "alpha": "rad"}
BRANCHES = ("stable", "unstable")

# Relative floors of feature uncertainty: what two nominally equal records of a
# turbulent tunnel differ by even with perfect sensors (documented in docs/discrepancy.md).
REL_FLOOR = {"amplitude": 0.01, "mean": 0.005, "frequency": 0.001, "even": 0.005, "odd": 0.005,
             "damping": 0.05, "lco_amplitude": 0.03}
# A window is used only when its first harmonic stands this far above the fit residual.
MIN_SNR = 5.0
#: Kinds that describe the whole experiment, not one speed: never held out by speed.
GLOBAL_KINDS = ("flutter_speed", "flutter_frequency", "hysteresis_width", "lco_lowest_speed")
#: Kinds of :func:`hysteresis_features` (computed from the free sweep records together).
HYSTERESIS_KINDS = ("hysteresis_amplitude", "hysteresis_width", "lco_lowest_speed")
#: A record sustains an LCO when its last valid window keeps this fraction of the first
#: window's pitch amplitude (as the ``sustained`` signature of the report).
SUSTAINED_RATIO = 0.8


# --------------------------------------------------------------------------------------
# experiment as data
@dataclass(frozen=True)
class MeasuredSegment:
    """One constant-speed record.

    Attributes
    ----------
    speed_mps : tunnel speed U (m/s).
    t_alpha, alpha : pitch sample stamps (s, from the segment start) and pitch (rad).
    t_h, h : plunge sample stamps (s) and plunge (m, positive down); may be empty.
    start_state : (h m, h' m/s, alpha rad, alpha' rad/s) at t = 0 as the rig held it,
        or None (then taken from the first samples).
    pluck_h_m : plunge release height (m) applied at t = 0 with everything else at rest,
        or None. Takes precedence over start_state when both are given.
    controlled : True when the record is an LCO held by feedback (control-based
        continuation); such a segment cannot be replayed open loop and is compared with
        the model's LCO branch instead.
    branch : 'stable' or 'unstable' for controlled LCOs (None otherwise).
    direction : 'up' or 'down' for a sweep, or None.
    label : free text (file name, time in session).
    lead_in : (t s, h m, alpha rad) of the measured motion before t = 0 (t < 0, one uniform
        grid), or None: the replay starts the aerodynamic lag states from it (evaluation).
    """

    speed_mps: float
    t_alpha: np.ndarray
    alpha: np.ndarray
    t_h: np.ndarray = field(default_factory=lambda: np.zeros(0))
    h: np.ndarray = field(default_factory=lambda: np.zeros(0))
    start_state: tuple[float, float, float, float] | None = None
    pluck_h_m: float | None = None
    controlled: bool = False
    branch: str | None = None
    direction: str | None = None
    label: str = ""
    lead_in: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None

    def __post_init__(self) -> None:
        if not (isinstance(self.speed_mps, (int, float)) and math.isfinite(self.speed_mps)
                and self.speed_mps >= 0):
            raise ParameterError(f"segment.speed_mps = {self.speed_mps!r} m/s: must be finite and >= 0.")
        for tn, xn in (("t_alpha", "alpha"), ("t_h", "h")):
            t = np.asarray(getattr(self, tn), dtype=float)
            x = np.asarray(getattr(self, xn), dtype=float)
            if t.shape != x.shape or t.ndim != 1:
                raise DataError(f"segment at {self.speed_mps} m/s: {tn} and {xn} must be 1-D arrays of "
                                f"equal length, got {t.shape} and {x.shape}.")
            if t.size and (not np.all(np.isfinite(t)) or np.any(np.diff(t) <= 0)):
                raise DataError(f"segment at {self.speed_mps} m/s: {tn} (s) must be finite and increasing.")
            object.__setattr__(self, tn, t)
            object.__setattr__(self, xn, x)
        if self.alpha.size == 0 and self.h.size == 0:
            raise DataError(f"segment at {self.speed_mps} m/s has neither pitch nor plunge samples.")
        if self.branch is not None and self.branch not in BRANCHES:
            raise ParameterError(f"segment.branch = {self.branch!r}: expected 'stable' or 'unstable'.")
        if self.direction is not None and self.direction not in ("up", "down"):
            raise ParameterError(f"segment.direction = {self.direction!r}: expected 'up' or 'down'.")

    @property
    def duration_s(self) -> float:
        ends = [t[-1] for t in (self.t_alpha, self.t_h) if t.size]
        return float(max(ends))

    def signal(self, name: str) -> tuple[np.ndarray, np.ndarray]:
        """(t s, x) of signal ``h`` (m) or ``alpha`` (rad)."""
        if name == "h":
            return self.t_h, self.h
        if name == "alpha":
            return self.t_alpha, self.alpha
        raise ParameterError(f"signal {name!r}: expected one of {SIGNALS}.")


@dataclass(frozen=True)
class LcoPoint:
    """A measured limit cycle from a summary (no time series).

    Attributes
    ----------
    speed_mps : U (m/s). plunge_amplitude_m, pitch_amplitude_rad : amplitudes (m, rad;
    NaN when not given). frequency_hz : LCO frequency (Hz, NaN if not given).
    branch : 'stable' or 'unstable'.
    """

    speed_mps: float
    plunge_amplitude_m: float = math.nan
    pitch_amplitude_rad: float = math.nan
    frequency_hz: float = math.nan
    branch: str = "stable"

    def __post_init__(self) -> None:
        if not math.isfinite(self.speed_mps) or self.speed_mps <= 0:
            raise ParameterError(f"lco.speed_mps = {self.speed_mps!r} m/s: must be positive.")
        if self.branch not in BRANCHES:
            raise ParameterError(f"lco.branch = {self.branch!r}: expected 'stable' or 'unstable'.")


@dataclass(frozen=True)
class MeasuredExperiment:
    """What was measured: segments (time series) and/or summary values.

    Attributes
    ----------
    segments : constant-speed records. lco_points : summary LCOs.
    flutter_speed_mps : measured flutter speed (m/s) or None; flutter_speed_range_mps:
    (low, high) bracket (m/s) or None. flutter_frequency_hz : (Hz) or None.
    name, source : provenance.
    """

    segments: tuple[MeasuredSegment, ...] = ()
    lco_points: tuple[LcoPoint, ...] = ()
    flutter_speed_mps: float | None = None
    flutter_speed_range_mps: tuple[float, float] | None = None
    flutter_frequency_hz: float | None = None
    name: str = "experiment"
    source: str = ""

    def __post_init__(self) -> None:
        object.__setattr__(self, "segments", tuple(self.segments))
        object.__setattr__(self, "lco_points", tuple(self.lco_points))
        if not (self.segments or self.lco_points or self.flutter_speed_mps):
            raise DataError(f"experiment {self.name!r} holds no segments and no summary values.")

    @property
    def speeds(self) -> list[float]:
        """Distinct speeds of segments and LCO points (m/s), sorted."""
        s = {round(seg.speed_mps, 6) for seg in self.segments}
        s |= {round(p.speed_mps, 6) for p in self.lco_points}
        return sorted(s)

    def select(self, speeds: Iterable[float] | None, tol: float = 1e-3) -> "MeasuredExperiment":
        """The experiment restricted to segments/LCO points at ``speeds`` (m/s)."""
        if speeds is None:
            return self
        want = np.asarray(list(speeds), dtype=float)

        def keep(u: float) -> bool:
            return bool(want.size and np.min(np.abs(want - u)) <= tol)

        return replace(self, segments=tuple(s for s in self.segments if keep(s.speed_mps)),
                       lco_points=tuple(p for p in self.lco_points if keep(p.speed_mps)))


# --------------------------------------------------------------------------------------
# features
@dataclass(frozen=True)
class Feature:
    """One named number of an experiment.

    name : unique key, e.g. ``seg02.alpha.amplitude.w1``. kind : feature kind (see module
    docstring). signal : 'h', 'alpha' or ''. speed_mps : where it was measured (m/s).
    value, sigma : the number and its uncertainty (unit of the kind). scale : a natural
    magnitude for relative errors (same unit). window : window index or -1.
    """

    name: str
    kind: str
    signal: str
    speed_mps: float
    value: float
    sigma: float
    scale: float
    window: int = -1
    windows: tuple[int, int] | None = None  # damping: the two windows it compares


@dataclass(frozen=True)
class WindowFit:
    """Harmonic fit of one window: mean, first-harmonic amplitude, frequency (Hz),
    harmonic amplitudes 1..3, residual RMS and number of cycles."""

    mean: float
    amplitude: float
    frequency_hz: float
    harmonics: tuple[float, float, float]
    residual_rms: float
    cycles: float

    @property
    def snr(self) -> float:
        return self.amplitude / max(self.residual_rms, 1e-300)


def _harmonic_design(t: np.ndarray, f: float, n_harm: int = 3, modulated: bool = True) -> np.ndarray:
    """Columns: mean, harmonics 1..n_harm and, if ``modulated``, a first harmonic growing
    linearly in t (t centred on the window) so that a decay within the window leaves no
    residual. The frequency search uses the unmodulated set: a linear-in-t harmonic would
    absorb a small frequency error as a phase drift."""
    w = 2 * np.pi * f * t
    cols = [np.ones_like(t)]
    for k in range(1, n_harm + 1):
        cols += [np.cos(k * w), np.sin(k * w)]
    if modulated:
        cols += [t * np.cos(w), t * np.sin(w)]
    return np.stack(cols, axis=1)


def fit_window(t: np.ndarray, x: np.ndarray, f_min: float = 0.3, f_max: float = 40.0) -> WindowFit:
    """Least-squares fit of mean + 3 harmonics at the refined dominant frequency.

    The spectral peak comes from :func:`aeroelastic_twin.nonlinear.lco.spectral_frequency`; it is
    refined by three parabolic steps on the fit residual, so it is not limited to the FFT
    grid.
    """
    t = np.asarray(t, dtype=float)
    x = np.asarray(x, dtype=float)
    if t.size < 16:
        raise DataError(f"window of {t.size} samples is too short for a harmonic fit (need 16).")
    tc = t - 0.5 * (t[0] + t[-1])  # centred: fitted values are those at mid-window
    T = float(tc[-1] - tc[0])
    f0, _prominence = spectral_frequency(x, 1.0 / float(np.median(np.diff(tc))), f_min)
    if not math.isfinite(f0) or f0 > f_max or f0 < f_min:  # (the peak's interpolation can fall below f_min)
        return WindowFit(float(x.mean()), 0.0, math.nan, (0.0, 0.0, 0.0), float(x.std()), 0.0)

    def rss(f: float) -> float:
        A = _harmonic_design(tc, f, modulated=False)
        c, *_ = np.linalg.lstsq(A, x, rcond=None)
        r = x - A @ c
        return float(r @ r)

    # Parabolic refinements of the residual around the peak (a few lstsq solves).
    f, step = f0, 0.15 / max(T, 1e-9)
    for _ in range(3):
        e = [rss(f - step), rss(f), rss(f + step)]
        den = e[0] - 2 * e[1] + e[2]
        if den > 0:
            f = f + float(np.clip(0.5 * (e[0] - e[2]) / den, -1.0, 1.0)) * step
        step *= 0.25
    if not (f_min <= f <= f_max):
        # a window of a motion lost in the noise (a decay into free-play) refined a 0.5 Hz
        # peak to -0.014 Hz, where the harmonics are a constant: amplitude 7.9e7 rad
        f = f0
    A = _harmonic_design(tc, f)
    c, *_ = np.linalg.lstsq(A, x, rcond=None)
    r = x - A @ c
    harm = tuple(float(math.hypot(c[2 * k - 1], c[2 * k])) for k in (1, 2, 3))
    return WindowFit(mean=float(c[0]), amplitude=harm[0], frequency_hz=f, harmonics=harm,
                     residual_rms=float(np.sqrt(np.mean(r * r))), cycles=f * T)


def _windows(t: np.ndarray, n_windows: int, skip_s: float) -> list[np.ndarray]:
    """Index arrays of ``n_windows`` equal windows after ``skip_s`` seconds."""
    if t.size == 0:
        return []
    start, end = t[0] + skip_s, t[-1]
    edges = np.linspace(start, end, n_windows + 1)
    out = []
    for i in range(n_windows):
        idx = np.nonzero((t >= edges[i]) & (t < edges[i + 1] if i < n_windows - 1 else t <= end))[0]
        out.append(idx)
    return out


def segment_features(seg: MeasuredSegment, index: int, *, n_windows: int = 4,
                     skip_s: float = 0.25, signals: Sequence[str] = SIGNALS, min_snr: float = MIN_SNR,
                     damping_windows: dict[str, tuple[int, int]] | None = None) -> list[Feature]:
    """Windowed features of one free (or controlled) segment, see the module docstring.

    Windows whose first harmonic is below ``min_snr`` times the fit residual give only a
    ``mean`` feature (an amplitude lost in noise carries no frequency or shape); the damping
    is taken between the first and last such window (``Feature.windows``). The model side
    (a noise-free replay) passes ``min_snr=0`` and the measured ``damping_windows`` (signal
    -> window pair), so that every measured feature has a model value defined the same way:
    a window of a growing LCO that the measurement keeps at SNR 5.1 and the replay drops at
    4.9 was a 'missing' frequency at z = 122 (independent bench seed 0, bristol_model1).
    """
    out: list[Feature] = []
    tag = f"seg{index:02d}"
    U = seg.speed_mps
    all_fits = {}
    for sig in signals:
        t, x = seg.signal(sig)
        if t.size >= 64:
            all_fits[sig] = [fit_window(t[i], x[i]) for i in _windows(t, n_windows, skip_s) if i.size >= 16]
    eps = _start_error(seg, all_fits, min_snr)
    for sig in signals:
        t, x = seg.signal(sig)
        fits = all_fits.get(sig)
        if not fits:
            continue
        ref = max(max(f.amplitude for f in fits), 1e-12)
        for w, f in enumerate(fits):
            cyc = max(f.cycles, 1.0)
            noise = f.residual_rms / math.sqrt(cyc)
            base = f"{tag}.{sig}"
            out.append(Feature(f"{base}.mean.w{w}", "mean", sig, U, f.mean,
                               noise + REL_FLOOR["mean"] * ref, ref, w))
            if not f.snr >= min_snr or not math.isfinite(f.frequency_hz):
                continue
            s_amp = noise + REL_FLOOR["amplitude"] * f.amplitude
            # the replay starts from the measured state, noise and all: every amplitude of the
            # replay scales with its error (hypot: independent of the window's own noise)
            s_amp_start = math.hypot(s_amp, eps * f.amplitude)
            out.append(Feature(f"{base}.amplitude.w{w}", "amplitude", sig, U, f.amplitude, s_amp_start, ref, w))
            T = cyc / f.frequency_hz
            s_f = (s_amp / f.amplitude) * math.sqrt(3.0) / (math.pi * T) + REL_FLOOR["frequency"] * f.frequency_hz
            out.append(Feature(f"{base}.frequency.w{w}", "frequency", sig, U, f.frequency_hz, s_f,
                               f.frequency_hz, w))
            for kind, k in (("even", 1), ("odd", 2)):
                ratio = f.harmonics[k] / f.amplitude
                out.append(Feature(f"{base}.{kind}.w{w}", kind, sig, U, ratio,
                                   s_amp / f.amplitude + REL_FLOOR[kind], 1.0, w))
        if not seg.controlled:
            good = [(w, f) for w, f in enumerate(fits) if f.snr >= min_snr and math.isfinite(f.frequency_hz)]
            if damping_windows is not None:
                pair = damping_windows.get(sig)
                good = [] if pair is None or max(pair) >= len(fits) else [(pair[0], fits[pair[0]]),
                                                                           (pair[1], fits[pair[1]])]
            if len(good) >= 2 and good[0][1].amplitude > 0 and good[-1][1].amplitude > 0:
                (w0, f0), (w1, f1) = good[0], good[-1]
                dt = (w1 - w0) * (t[-1] - t[0] - skip_s) / n_windows
                omega = 2 * math.pi * 0.5 * (f0.frequency_hz + f1.frequency_hz)
                zeta = math.log(f0.amplitude / f1.amplitude) / (omega * dt)
                s = (math.hypot(f0.residual_rms / f0.amplitude, f1.residual_rms / f1.amplitude)
                     / (omega * dt) + REL_FLOOR["damping"] * abs(zeta) + 1e-4)
                out.append(Feature(f"{tag}.{sig}.damping", "damping", sig, U, zeta, s,
                                   max(abs(zeta), 1e-3), windows=(w0, w1)))
    return out


def _start_error(seg: MeasuredSegment, fits: dict[str, list[WindowFit]], min_snr: float) -> float:
    """Relative error (-) of a measured start state, which the replay inherits: the sensor
    noise (first window's fit residual) over the first window's amplitude, h and alpha in
    quadrature; 0 for a pluck given exactly or a controlled record.

    A 5 ms mean of AR(1) plunge noise (7e-5 m, phi 0.9-0.995) barely averages: after a
    3.4 mm release the replay of the exact model started 2-3 % high and read amplitudes 3-5 %
    off at z up to 4 (independent bench seed 101), against the 1 % amplitude floor."""
    if seg.controlled or seg.pluck_h_m is not None or seg.start_state is None:
        return 0.0
    terms = [f[0].residual_rms / f[0].amplitude for f in fits.values()
             if f and f[0].amplitude > 0 and f[0].snr >= max(min_snr, MIN_SNR)]
    return float(math.sqrt(sum(x * x for x in terms)))


def _late_amplitude(seg: MeasuredSegment, sig: str, n_windows: int, skip_s: float
                    ) -> tuple[float, float, bool] | None:
    """(late first-harmonic amplitude, its sigma, sustained) of one signal of a record.

    Late = the last of ``n_windows`` windows. A silent window (no spectral peak) counts
    as amplitude 0 with the residual as sigma. Sustained: the last window is above the
    noise (MIN_SNR) and keeps SUSTAINED_RATIO of the first window's amplitude.
    """
    t, x = seg.signal(sig)
    if t.size < 64:
        return None
    wins = [i for i in _windows(t, n_windows, skip_s) if i.size >= 16]
    if not wins:
        return None
    first, last = fit_window(t[wins[0]], x[wins[0]]), fit_window(t[wins[-1]], x[wins[-1]])
    amp = last.amplitude if math.isfinite(last.frequency_hz) else 0.0
    sigma = (last.residual_rms / math.sqrt(max(last.cycles, 1.0)) + REL_FLOOR["amplitude"] * amp)
    sustained = (last.snr >= MIN_SNR and math.isfinite(last.frequency_hz)
                 and amp >= SUSTAINED_RATIO * first.amplitude)
    return amp, max(sigma, 1e-12), bool(sustained)


def _speed_cells(speeds: Sequence[float]) -> np.ndarray:
    """Width (m/s) each sorted speed stands for: half the gaps to its neighbours on both
    sides (an end speed takes its one neighbour's gap on both sides)."""
    u = np.asarray(sorted(speeds), dtype=float)
    if u.size == 1:
        return np.array([max(0.05 * u[0], 0.1)])
    gaps = np.diff(u)
    left = np.concatenate([[gaps[0]], gaps])
    right = np.concatenate([gaps, [gaps[-1]]])
    return 0.5 * (left + right)


def hysteresis_features(exp: MeasuredExperiment, *, n_windows: int = 4, skip_s: float = 0.25,
                        speed_tol_mps: float = 0.1) -> list[Feature]:
    """Up/down hysteresis of the free records (see the module docstring).

    Pairs each free 'down' record with the free 'up' record closest in speed (within
    ``speed_tol_mps``, m/s). Per pair and signal: ``hyst.<sig>.amplitude_difference.U<speed>``
    = late amplitude down - up (m or rad), sigma the two late-window sigmas in quadrature
    plus 1 % of the largest late amplitude of that signal. Scalars:
    ``hysteresis_width`` (m/s) = sum of the speed cells (:func:`_speed_cells`) of the
    pairs whose down record sustains a pitch LCO while the up record does not, sigma half
    the mean cell (the speed resolution of the sweep); ``lco_lowest_speed`` (m/s) = lowest
    speed of any free record sustaining a pitch LCO, or the highest free speed plus one
    cell when none does, sigma half the mean cell. Empty without an up/down pair.
    Deterministic in the records, so measured data and model replays give the same names.
    """
    free = [s for s in exp.segments if not s.controlled]
    ups = [s for s in free if s.direction == "up"]
    downs = [s for s in free if s.direction == "down"]
    pairs: list[tuple[float, MeasuredSegment, MeasuredSegment]] = []
    for d in downs:
        if not ups:
            break
        u = min(ups, key=lambda s: abs(s.speed_mps - d.speed_mps))
        if abs(u.speed_mps - d.speed_mps) <= speed_tol_mps:
            pairs.append((0.5 * (u.speed_mps + d.speed_mps), u, d))
    if not pairs:
        return []
    pairs.sort(key=lambda p: p[0])
    late = {id(s): {sig: _late_amplitude(s, sig, n_windows, skip_s) for sig in SIGNALS} for s in free}
    out: list[Feature] = []
    for sig in SIGNALS:
        vals = [v[sig][0] for v in late.values() if v[sig] is not None]
        ref = max(max(vals, default=0.0), 1e-12)
        for U, up, dn in pairs:
            a_u, a_d = late[id(up)][sig], late[id(dn)][sig]
            if a_u is None or a_d is None:
                continue
            out.append(Feature(f"hyst.{sig}.amplitude_difference.U{U:.3f}", "hysteresis_amplitude", sig, U,
                               a_d[0] - a_u[0], math.hypot(a_d[1], a_u[1]) + REL_FLOOR["amplitude"] * ref,
                               ref))

    def sustained(s: MeasuredSegment) -> bool | None:
        v = late[id(s)]["alpha"] or late[id(s)]["h"]
        return None if v is None else v[2]

    pair_speeds = [U for U, _, _ in pairs]
    cells = _speed_cells(pair_speeds)
    res = 0.5 * float(np.mean(cells))
    width = sum(c for c, (_, up, dn) in zip(cells, pairs) if sustained(dn) and sustained(up) is False)
    span = float(pair_speeds[-1] - pair_speeds[0] + np.mean(cells))
    U_mid = float(np.mean(pair_speeds))
    out.append(Feature("hysteresis_width", "hysteresis_width", "", U_mid, float(width), res, span))
    free_speeds = sorted({s.speed_mps for s in free})
    cell_all = 0.5 * float(np.mean(_speed_cells(free_speeds)))
    lco_speeds = [s.speed_mps for s in free if sustained(s)]
    lowest = min(lco_speeds) if lco_speeds else free_speeds[-1] + 2 * cell_all
    out.append(Feature("lco_lowest_speed", "lco_lowest_speed", "", float(lowest), float(lowest), cell_all,
                       float(free_speeds[-1])))
    return out


def summary_features(exp: MeasuredExperiment) -> list[Feature]:
    """Features of the summary values (flutter point, LCO amplitudes per speed)."""
    out: list[Feature] = []
    if exp.flutter_speed_mps:
        U = float(exp.flutter_speed_mps)
        lo, hi = exp.flutter_speed_range_mps or (U * 0.995, U * 1.005)
        out.append(Feature("flutter_speed", "flutter_speed", "", U, U, max(0.5 * (hi - lo), 1e-6), U))
        if exp.flutter_frequency_hz:
            f = float(exp.flutter_frequency_hz)
            out.append(Feature("flutter_frequency", "flutter_frequency", "", U, f, 0.01 * f, f))
    out.extend(lco_point_features(exp.lco_points))
    return out


def lco_point_features(points: Sequence[LcoPoint]) -> list[Feature]:
    """LCO amplitude features of summary points, one per signal given."""
    out: list[Feature] = []
    ref = {"h": max([p.plunge_amplitude_m for p in points if math.isfinite(p.plunge_amplitude_m)] or [1.0]),
           "alpha": max([p.pitch_amplitude_rad for p in points if math.isfinite(p.pitch_amplitude_rad)] or [1.0])}
    for i, p in enumerate(points):
        for sig, v in (("h", p.plunge_amplitude_m), ("alpha", p.pitch_amplitude_rad)):
            if math.isfinite(v):
                out.append(Feature(f"lco{i:02d}.{p.branch}.{sig}.amplitude", "lco_amplitude", sig,
                                   p.speed_mps, v, REL_FLOOR["lco_amplitude"] * max(v, 0.05 * ref[sig]),
                                   ref[sig]))
    return out


def controlled_lco_points(exp: MeasuredExperiment, n_windows: int = 4) -> list[LcoPoint]:
    """LCO points from controlled (CBC) segments: mean first-harmonic amplitudes, frequency."""
    pts = []
    for seg in exp.segments:
        if not seg.controlled:
            continue
        amp = {}
        freq = math.nan
        for sig in SIGNALS:
            t, x = seg.signal(sig)
            if t.size < 64:
                amp[sig] = math.nan
                continue
            fits = [fit_window(t[i], x[i]) for i in _windows(t, n_windows, 0.0) if i.size >= 16]
            amp[sig] = float(np.mean([f.amplitude for f in fits]))
            if sig == "alpha" or not math.isfinite(freq):
                freq = float(np.mean([f.frequency_hz for f in fits]))
        pts.append(LcoPoint(seg.speed_mps, amp["h"], amp["alpha"], freq, seg.branch or "stable"))
    return pts


def experiment_features(exp: MeasuredExperiment, *, n_windows: int = 4) -> list[Feature]:
    """All features: windowed features of free segments, up/down hysteresis of free
    sweeps (when both directions exist), then summary and CBC LCOs."""
    out: list[Feature] = []
    for i, seg in enumerate(exp.segments):
        if not seg.controlled:
            out.extend(segment_features(seg, i, n_windows=n_windows))
    out.extend(hysteresis_features(exp, n_windows=n_windows))
    out.extend(summary_features(exp))
    cbc = controlled_lco_points(exp, n_windows)
    if cbc:
        feats = lco_point_features(cbc)
        out.extend(replace(f, name="cbc" + f.name[3:]) for f in feats)
    return out


# --------------------------------------------------------------------------------------
# summary files
def _opt_float(d: dict, key: str) -> float:
    v = d.get(key)
    return math.nan if v is None or v == "" else float(v)


def load_summary(path: str | Path) -> MeasuredExperiment:
    """Read a measured summary (YAML or CSV).

    YAML layout (units in the key names)::

        name: abdelkefi2013_table2
        flutter_speed_mps: 10.905          # or give the bracket below
        flutter_speed_range_mps: [10.89, 10.92]
        flutter_frequency_hz: 2.63
        lco:                               # optional (also read as lco_points or points)
          - {speed_mps: 14.9, plunge_amplitude_m: 0.0196, branch: stable}

    CSV: columns speed_mps, plunge_amplitude_m, pitch_amplitude_rad, frequency_hz, branch
    (one LCO per row; missing cells allowed).
    """
    p = Path(path)
    if not p.is_file():
        raise FileNotFoundError(f"measured summary {p} not found.")
    if p.suffix.lower() == ".csv":
        with p.open(newline="") as fh:
            rows = list(csv.DictReader(fh))
        if not rows or "speed_mps" not in rows[0]:
            raise DataError(f"{p}: expected a CSV with a speed_mps column.")
        pts = tuple(LcoPoint(float(r["speed_mps"]), _opt_float(r, "plunge_amplitude_m"),
                             _opt_float(r, "pitch_amplitude_rad"), _opt_float(r, "frequency_hz"),
                             (r.get("branch") or "stable").strip()) for r in rows)
        return MeasuredExperiment(lco_points=pts, name=p.stem, source=str(p))
    try:
        data: Any = yaml.safe_load(p.read_text())
    except yaml.YAMLError as exc:
        raise DataError(f"{p}: not valid YAML: {exc}") from exc
    if not isinstance(data, dict):
        raise DataError(f"{p}: expected a mapping at the top level.")
    rng = data.get("flutter_speed_range_mps")
    U = data.get("flutter_speed_mps")
    if rng is not None:
        if not (isinstance(rng, (list, tuple)) and len(rng) == 2 and float(rng[0]) <= float(rng[1])):
            raise DataError(f"{p}: flutter_speed_range_mps = {rng!r}: expected [low, high] in m/s.")
        rng = (float(rng[0]), float(rng[1]))
        if U is None:
            U = 0.5 * (rng[0] + rng[1])
    keys = [k for k in ("lco", "lco_points", "points") if data.get(k)]
    if len(keys) > 1:
        raise DataError(f"{p}: LCO points given under both {keys[0]!r} and {keys[1]!r}; use one key, 'lco'.")
    lco = data[keys[0]] if keys else []
    if not isinstance(lco, list):
        raise DataError(f"{p}: {keys[0]} = {lco!r}: expected a list of mappings with speed_mps (m/s).")
    pts = []
    for i, item in enumerate(lco):
        if not isinstance(item, dict) or "speed_mps" not in item:
            raise DataError(f"{p}: lco[{i}] = {item!r}: expected a mapping with speed_mps (m/s).")
        pts.append(LcoPoint(float(item["speed_mps"]), _opt_float(item, "plunge_amplitude_m"),
                            _opt_float(item, "pitch_amplitude_rad"), _opt_float(item, "frequency_hz"),
                            str(item.get("branch", "stable"))))
    return MeasuredExperiment(
        lco_points=tuple(pts), flutter_speed_mps=None if U is None else float(U),
        flutter_speed_range_mps=rng,
        flutter_frequency_hz=None if data.get("flutter_frequency_hz") is None
        else float(data["flutter_frequency_hz"]),
        name=str(data.get("name", p.stem)), source=str(p))


# --------------------------------------------------------------------------------------
# recorded sessions (SessionData from bagio.read_session or the lab importer)
def experiment_from_session(session: Any, *, controlled: bool | None = None, branch: str | None = None,
                            min_duration_s: float = 2.0, name: str | None = None) -> MeasuredExperiment:
    """Constant-speed segments of a recorded session as a MeasuredExperiment.

    ``session`` is a :class:`aeroelastic_twin.session.data.SessionData`. Touching runs at
    one speed are one dwell (``SessionData.segments``). A free segment starts at its last pluck or
    hit (``last_excitation``) and from the measured state there (h, h' from the plunge topic
    and alpha, alpha' from the encoder, averaged over the first 5 ms) and keeps the 3 s of
    motion before it (``lead_in``: the replay's lag states), with the plunge transducer's
    zero offset removed (``_about_rest``, from the session's quiet stretches when it has
    them). (Rates from
    quadratics fitted over 20 ms of the positions were tried: on two independent-bench
    sessions they made the diagnosis worse, a null case named a false coefficient change.)
    ``controlled`` marks LCOs held by control-based continuation; None guesses it from the source name ('cbc' in it),
    and ``branch`` None takes 'unstable' or 'stable' from the name likewise.
    """
    from aeroelastic_twin.session.quality import session_quality

    s = session_quality(session)[0].cleaned()  # invalid samples masked (session.quality)
    src = str(getattr(s, "source", "") or "")
    low = Path(src).name.lower() if src else ""
    if controlled is None:
        controlled = "cbc" in low
    if branch is None and controlled:
        branch = "unstable" if "unstable" in low else "stable"
    segs = []
    for seg in s.segments(min_duration_s=min_duration_s):
        start_s = seg.start_s
        p = s.pitch.window(start_s, seg.end_s)
        h = s.plunge.window(start_s, seg.end_s)
        if len(p) < 64 and len(h) < 64:
            continue
        if not controlled:
            # the model replays a free response: from the last pluck or hit in the segment
            ref = h if len(h) >= 64 else p
            key = "h" if ref is h else "alpha"
            rate = ref.values.get(key + "_dot")
            start_s = last_excitation(ref.t, ref[key], start_s + 0.5, rate=rate, jumps_after_s=start_s,
                                      latest_s=seg.end_s - min_duration_s)
            if start_s > seg.start_s and seg.end_s - start_s >= min_duration_s:
                p, h = s.pitch.window(start_s, seg.end_s), s.plunge.window(start_s, seg.end_s)
            else:
                start_s = seg.start_s

        def first(sig: Any, key: str) -> float:
            if len(sig) == 0:
                return 0.0
            sel = sig.t <= sig.t[0] + 0.005
            return float(np.mean(sig[key][sel]))

        start = (first(h, "h"), first(h, "h_dot"), first(p, "alpha"), first(p, "alpha_dot"))
        segs.append(MeasuredSegment(
            seg.speed_mps, p.t - start_s, p["alpha"], h.t - start_s, h["h"],
            start_state=None if controlled else start, controlled=bool(controlled),
            branch=branch if controlled else None, direction=seg.direction,
            label=f"{Path(src).name or 'session'} {start_s:.1f}-{seg.end_s:.1f} s",
            lead_in=None if controlled else _lead_in(s, start_s)))
    if not segs:
        raise DataError(f"session {src or '(arrays)'}: no constant-speed segment of at least "
                        f"{min_duration_s} s with pitch or plunge samples.")
    segs = _about_rest(segs, src or "session", None if controlled else _quiet_rest(s.plunge["h"], s.plunge.t))
    return MeasuredExperiment(segments=tuple(segs), name=name or (Path(src).name or "session"), source=src)


def last_excitation(t: np.ndarray, x: np.ndarray, after_s: float, rise: float = 3.0,
                    rate: np.ndarray | None = None, jumps_after_s: float | None = None,
                    latest_s: float = math.inf) -> float:
    """Start (s) of the free response after the last pluck or hit later than ``after_s``:
    the peak right after the last half-period bin whose peak |x - median| exceeds ``rise``
    times the largest of the 4 bins before it (a release jumps there at once, a hammer hit
    within a quarter period; half periods of the record's dominant frequency), or the sample
    after the last step 10 times the 99.5th percentile of the steps (a release while the rig
    oscillates), or the first sample after the last discontinuity (:func:`discontinuities`:
    a jump of x or of its slope, or of ``rate`` (the measured x', when given), later than
    ``jumps_after_s`` (default ``after_s``) and not after ``latest_s``: a pluck or hit during
    an LCO that neither raises the envelope 3x nor steps far); ``t[0]`` when there is none."""
    if t.size < 64:
        return float(t[0]) if t.size else math.nan
    y = np.abs(x - np.median(x))
    fs = 1.0 / float(np.median(np.diff(t)))
    f, _ = spectral_frequency(x - np.median(x), fs, f_min=0.2)
    if not (math.isfinite(f) and f > 0):
        return float(t[0])
    edges = np.arange(t[0], t[-1], 0.5 / f)
    k = np.searchsorted(t, edges)
    peaks = np.array([y[a:b].max() if b > a else 0.0 for a, b in zip(k[:-1], k[1:])])
    events = [j for j in range(4, peaks.size)
              if edges[j] > after_s and peaks[j] > rise * max(peaks[j - 4:j].max(), 1e-300)]
    start = float(t[0])
    if events:
        a, b = k[events[-1]], k[min(events[-1] + 3, k.size - 1)]
        start = float(t[a + int(np.argmax(y[a:b]))])
    # a release during an oscillation does not raise the envelope, but the record jumps:
    # a step far beyond what the motion makes in one sample
    step = np.abs(np.diff(x))
    jumps = np.flatnonzero((step > 10.0 * float(np.percentile(step, 99.5))) & (t[1:] > after_s))
    if jumps.size and t[jumps[-1] + 1] > start:
        start = float(t[jumps[-1] + 1])
    found = discontinuities(t, x, f, rate)
    found = found[(found > (after_s if jumps_after_s is None else jumps_after_s)) & (found <= latest_s)]
    if found.size:
        # the same event seen by the envelope rule up to ~3/4 period later (at the peak
        # after a hit): start at the jump, where the state is known best (lag states of the
        # motion before, the rates just after)
        same = found[(found <= start) & (found >= start - 0.75 / f)]
        if found[-1] > start:
            start = float(found[-1])
        elif same.size:
            start = float(same[0])
    return start


#: A discontinuity stands this many robust standard deviations above the record's own
#: scatter of the statistic (tuning seeds 0-2 of bench_discrepancy_independent: plucks and
#: hits score 8-370, smooth motion and noise at most 5.5).
JUMP_SCORE = 8.0


def _jump_statistic(x: np.ndarray, w: int, period: int) -> tuple[np.ndarray, np.ndarray]:
    """Level and slope jumps at each sample i (the first after a jump): a quadratic fitted to
    the ``w`` samples before i extrapolated to i, against one fitted to the ``w`` samples from
    i; each over its local robust scale (1.4826 x the largest median |jump| of the 5 blocks
    of ``period`` samples around i), so a smooth motion (whose third derivative leaves a
    bias growing with the amplitude: a growing LCO) and coloured noise set their own scale
    and a jump (2w samples wide) does not set its own."""
    n = x.size
    out = []
    kernels = []
    for tau in (np.arange(-w, 0, dtype=float), np.arange(0, w, dtype=float)):
        A = np.stack([np.ones_like(tau), tau, tau * tau], axis=1)
        kernels.append(np.linalg.pinv(A))
    X = np.lib.stride_tricks.sliding_window_view(x, w)
    for row in (0, 1):
        left, right = X @ kernels[0][row], X @ kernels[1][row]
        J = np.zeros(n)
        J[w:n - w + 1] = right[w:] - left[:n - 2 * w + 1]
        a = np.abs(J)
        nb = max(1, n // period)
        med = np.array([np.median(a[k * period:(k + 1) * period if k < nb - 1 else n]) for k in range(nb)])
        pad = np.concatenate([[med[0]] * 2, med, [med[-1]] * 2])
        local = np.max(np.lib.stride_tricks.sliding_window_view(pad, 5), axis=1)
        scale = 1.4826 * np.repeat(local, [period] * (nb - 1) + [n - period * (nb - 1)])
        out.append(a / np.maximum(scale, 1e-300))
    return out[0], out[1]


def discontinuities(t: np.ndarray, x: np.ndarray, f_hz: float, rate: np.ndarray | None = None) -> np.ndarray:
    """Times (s, sorted) of the first samples after jumps of x, of its slope, or of ``rate``
    (x' as measured, when it moves): a release resets x and x', a hammer hit steps x'.
    The fits span a twentieth of the period of ``f_hz`` (at least 8 samples), where the
    motion is a quadratic to well below the noise; a jump is a local maximum of the largest
    score above JUMP_SCORE."""
    fs = 1.0 / float(np.median(np.diff(t)))
    period = max(1, int(round(fs / f_hz)))
    w = max(8, int(round(period / 20.0)))
    if x.size < 6 * w or x.size < 2 * period:
        return np.zeros(0)
    score = np.maximum(*_jump_statistic(x, w, period))
    by_rate = np.zeros(x.size, dtype=bool)
    if rate is not None and rate.size == x.size and np.ptp(rate) > 0:
        rs = _jump_statistic(rate, w, period)[0]
        by_rate = rs > score
        score = np.maximum(score, rs)
    peaks = []
    for i in np.flatnonzero(score > JUMP_SCORE):
        if peaks and i - peaks[-1] <= 2 * w:
            if score[i] > score[peaks[-1]]:
                peaks[-1] = i
            continue
        peaks.append(i)
    # the score peaks within a few samples of the jump (a fit with the first sample after it
    # at its end extrapolates wildly): the jump is where the two one-sided quadratics fit best,
    # in the signal that shows it (a hit steps the rate; x only bends)
    return np.array([t[_change_point(rate if by_rate[i] else x, i, w)] for i in peaks])


def _change_point(x: np.ndarray, i: int, w: int) -> int:
    """The sample c less than w from i that minimises the residuals of quadratics fitted to
    the w samples before c and the w samples from c (at c = i +- w neither window would
    straddle the jump either: they are not candidates)."""
    tau = np.arange(w, dtype=float)
    A = np.stack([np.ones_like(tau), tau, tau * tau], axis=1)
    proj = np.eye(w) - A @ np.linalg.pinv(A)  # residual maker of a quadratic fit

    def sse(c: int) -> float:
        a, b = x[c - w:c], x[c:c + w]
        return float(np.sum((proj @ a) ** 2) + np.sum((proj @ b) ** 2))

    cands = [c for c in range(i - w + 1, i + w) if c - w >= 0 and c + w <= x.size]
    return min(cands, key=sse) if cands else i


def _late_rest(x: np.ndarray) -> float | None:
    """The value a free record settles to (median of its last third), or None when it does
    not settle (its last third moves more than half as much as its first: an LCO)."""
    if x.size < 30:
        return None
    first, last = x[: x.size // 3], x[-(x.size // 3):]
    rest = float(np.median(last))
    spread_late = float(np.percentile(np.abs(last - rest), 95))
    spread_early = float(np.max(np.abs(first - rest)))
    return rest if spread_late < 0.5 * spread_early else None


#: Measured motion kept before a free segment's start (s): the aerodynamic lag states it
#: drives forget their own start within it (slowest pole c2 U / b: 1.8-15 1/s on the rigs).
LEAD_IN_S = 3.0


def _lead_in(s: Any, start_s: float, rate_hz: float = 500.0) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """(t s < 0, h m, alpha rad) of the motion before ``start_s`` on a uniform grid of
    ``rate_hz`` (the plunge and pitch records interpolated), or None without 0.2 s of both."""
    p = s.pitch.window(start_s - LEAD_IN_S, start_s)
    h = s.plunge.window(start_s - LEAD_IN_S, start_s)
    if len(p) < 16 or len(h) < 16:
        return None
    t0 = max(float(p.t[0]), float(h.t[0]))
    t1 = min(float(p.t[-1]), float(h.t[-1]))
    if t1 - t0 < 0.2:
        return None
    grid = np.arange(t1, t0, -1.0 / rate_hz)[::-1]
    return grid - start_s, np.interp(grid, h.t, h["h"]), np.interp(grid, p.t, p["alpha"])


def _quiet_rest(h: np.ndarray, t: np.ndarray, block_s: float = 0.5) -> float | None:
    """The plunge reading at rest from the quiet stretches of the whole session (m), or None.

    Blocks of ``block_s`` whose standard deviation is within 2x the quietest block's are at
    rest (sensor noise only), if the session moves at least 20x more somewhere: e.g. the rig
    at rest before its first pluck. Their median is the transducer's zero at every speed
    (the model's equilibrium is h = 0). An LCO session never settles, and the median of its
    records is off by the LCO's own mean plunge (bristol_model1 with its quadratic spring:
    1.3 mm), which started every replay off by as much (independent bench seed 0)."""
    if t.size < 64:
        return None
    fs = 1.0 / float(np.median(np.diff(t)))
    n = int(block_s * fs)
    if n < 16 or t.size < 4 * n:
        return None
    blocks = h[: (h.size // n) * n].reshape(-1, n)
    sd = blocks.std(axis=1)
    quiet = sd <= 2.0 * sd.min()
    if not sd.max() > 20.0 * sd.min():
        return None
    return float(np.median(blocks[quiet]))


def _about_rest(segs: list[MeasuredSegment], src: str, quiet_rest: float | None = None) -> list[MeasuredSegment]:
    """Free segments with the plunge transducer's zero offset removed (the model's
    equilibrium is h = 0 at every speed: a symmetric section, no static load). The offset is
    the median rest value of the segments that settle; without one, the median of every free
    record (an LCO oscillates about its equilibrium, whose plunge shift is a fraction of a
    percent of its amplitude). A plunge transducer read 2.6 mm off (independent bench) made
    every replay start 2.6 mm from rest and the mean features disagree by 14 sigma. The
    pitch is left as it is: its offset is an effect of the vocabulary
    (``pitch_sensor_offset``) that the diagnosis must be able to name."""
    import warnings

    free = [g for g in segs if not g.controlled and g.h.size]
    if not free:
        return segs
    rests = [r for g in free if (r := _late_rest(g.h)) is not None]
    if quiet_rest is not None:
        offset, how = quiet_rest, "the session's quiet stretches at rest"
    elif rests:
        offset, how = float(np.median(rests)), "rest of the settled records"
    else:
        offset, how = float(np.median(np.concatenate([g.h for g in free]))), "median: no record settles"
    motion = max(float(np.std(g.h)) for g in free)
    if not abs(offset) > 0.02 * motion:  # nothing that matters (or no motion to compare with)
        return segs
    warnings.warn(f"{src}: plunge offset {offset:.4g} m removed from the free records ({how})", stacklevel=2)
    return [g if g.controlled or not g.h.size else
            replace(g, h=g.h - offset, start_state=None if g.start_state is None else
                    (g.start_state[0] - offset, *g.start_state[1:]),
                    lead_in=None if g.lead_in is None else (g.lead_in[0], g.lead_in[1] - offset, g.lead_in[2]))
            for g in segs]


def merge_experiments(parts: Sequence[MeasuredExperiment], name: str | None = None) -> MeasuredExperiment:
    """One experiment from several (segments and LCO points concatenated; the first
    flutter point given wins)."""
    if not parts:
        raise DataError("no measured data given.")
    if len(parts) == 1:
        return parts[0]
    fl = next((p for p in parts if p.flutter_speed_mps), None)
    return MeasuredExperiment(
        segments=tuple(s for p in parts for s in p.segments),
        lco_points=tuple(q for p in parts for q in p.lco_points),
        flutter_speed_mps=fl.flutter_speed_mps if fl else None,
        flutter_speed_range_mps=fl.flutter_speed_range_mps if fl else None,
        flutter_frequency_hz=fl.flutter_frequency_hz if fl else None,
        name=name or "+".join(p.name for p in parts), source="; ".join(p.source for p in parts))
