"""Limit-cycle characterisation of a time series, simulated or measured.

:func:`characterize` finds the oscillation's fundamental frequency, splits the record
into cycles at mean crossings, detects where the cycle amplitude has settled, and
reports, over a whole number of settled cycles: peak amplitude (half peak-to-peak,
averaged over cycles), RMS about the mean, mean offset, frequency, harmonic content
(amplitudes of harmonics 0..5 from a least-squares Fourier fit) and the growth rate of
the cycle amplitude (positive: growing, negative: decaying). It is robust to DC offset
and to measurement noise: cycle boundaries come from a zero-phase band-limited copy of
the signal, and peaks are taken from a copy low-passed above the fifth harmonic when
the record is noisy.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from scipy.signal import butter, sosfiltfilt

from aeroelastic_twin.errors import DataError

N_HARMONICS = 5


@dataclass(frozen=True)
class LcoCharacter:
    """Characterisation of one oscillating signal (units of the signal, s, Hz).

    Attributes
    ----------
    amplitude : half peak-to-peak, averaged over the analysed cycles.
    rms : RMS about the mean. mean : mean offset. frequency_hz : fundamental (Hz).
    harmonics : amplitudes of harmonics 0..5 (0 is the mean; k >= 1 is the k-th
        Fourier amplitude). even_odd_ratio : sqrt(sum even k>=2 ^2 / sum odd ^2).
    growth_rate : d ln(cycle amplitude)/dt over the analysed window (1/s).
    state : 'steady', 'growing', 'decaying' or 'none' (no oscillation found).
    steady : True when the cycle amplitude settled before the end of the record.
    settle_time : start of the analysed window (s). n_cycles : cycles analysed.
    cycle_amplitudes : per-cycle half peak-to-peak over the whole record.
    cycle_times : mid-times of those cycles (s). noise_rms : residual of the fit.
    """

    amplitude: float
    rms: float
    mean: float
    frequency_hz: float
    harmonics: tuple[float, ...]
    even_odd_ratio: float
    growth_rate: float
    state: str
    steady: bool
    settle_time: float
    n_cycles: int
    cycle_amplitudes: np.ndarray = field(repr=False)
    cycle_times: np.ndarray = field(repr=False)
    noise_rms: float = 0.0

    def to_dict(self) -> dict:
        return {
            "amplitude": self.amplitude, "rms": self.rms, "mean": self.mean,
            "frequency_hz": self.frequency_hz, "harmonics": list(self.harmonics),
            "even_odd_ratio": self.even_odd_ratio, "growth_rate_per_s": self.growth_rate,
            "state": self.state, "steady": self.steady, "settle_time_s": self.settle_time,
            "n_cycles": self.n_cycles, "noise_rms": self.noise_rms,
        }


def _check(t: np.ndarray, x: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    t = np.asarray(t, dtype=float)
    x = np.asarray(x, dtype=float)
    if t.ndim != 1 or x.shape != t.shape:
        raise DataError(f"t and x must be 1-D arrays of equal length; got {t.shape} and {x.shape}.")
    if t.size < 16:
        raise DataError(f"need at least 16 samples to characterise an oscillation; got {t.size}.")
    if not (np.all(np.isfinite(t)) and np.all(np.isfinite(x))):
        raise DataError("t and x must be finite (no NaN or inf samples).")
    d = np.diff(t)
    fs = 1.0 / float(np.median(d))
    if np.any(d <= 0) or np.max(np.abs(d * fs - 1.0)) > 0.01:
        raise DataError("t must be uniformly sampled and increasing (spacing varies by more than 1%).")
    return t, x, fs


def spectral_frequency(x: np.ndarray, fs: float, f_min: float = 0.0) -> tuple[float, float]:
    """Frequency (Hz) of the largest spectral peak above ``f_min``, refined by parabolic
    interpolation of the log magnitude of a Hann-windowed, 4x zero-padded FFT; and the
    peak's prominence (peak over median magnitude)."""
    y = (x - np.mean(x)) * np.hanning(x.size)
    nfft = 1 << int(np.ceil(np.log2(4 * x.size)))
    mag = np.abs(np.fft.rfft(y, nfft))
    freqs = np.fft.rfftfreq(nfft, 1.0 / fs)
    lo = max(1, int(np.searchsorted(freqs, max(f_min, 2.0 * fs / x.size))))
    if lo >= mag.size - 1:
        return float("nan"), 0.0
    k = lo + int(np.argmax(mag[lo:-1]))
    a, b, c = np.log(mag[k - 1:k + 2] + 1e-300)
    denom = a - 2 * b + c
    shift = 0.5 * (a - c) / denom if denom < 0 else 0.0
    prominence = float(mag[k] / (np.median(mag[lo:]) + 1e-300))
    return float((k + shift) * fs / nfft), prominence


def _crossings(t: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Times of upward zero crossings of y (linear interpolation)."""
    i = np.nonzero((y[:-1] < 0) & (y[1:] >= 0))[0]
    return t[i] - y[i] * (t[i + 1] - t[i]) / (y[i + 1] - y[i])


def _lowpass(x: np.ndarray, fs: float, fc: float) -> np.ndarray:
    if fc >= 0.45 * fs:
        return x
    sos = butter(4, fc / (0.5 * fs), output="sos")
    return sosfiltfilt(sos, x)


def _bandpass(x: np.ndarray, fs: float, f0: float) -> np.ndarray | None:
    """Zero-phase band-pass around f0, or None when f0 leaves no band below Nyquist."""
    lo, hi = 0.5 * f0 / (0.5 * fs), min(1.6 * f0 / (0.5 * fs), 0.95)
    if not (0.0 < lo < hi < 1.0):
        return None
    sos = butter(2, [lo, hi], btype="band", output="sos")
    return sosfiltfilt(sos, x - np.mean(x))


def _peak(seg: np.ndarray, sign: float) -> float:
    """Extreme of a segment refined by a parabola through the extreme sample."""
    s = sign * seg
    k = int(np.argmax(s))
    if 0 < k < seg.size - 1:
        a, b, c = s[k - 1:k + 2]
        denom = a - 2 * b + c
        if denom < 0:
            return sign * float(b - 0.125 * (a - c) ** 2 / denom)
    return float(seg[k])


def harmonic_fit(t: np.ndarray, x: np.ndarray, f0: float, n: int = N_HARMONICS) -> tuple[np.ndarray, float]:
    """Least-squares Fourier fit at f0: (amplitudes of harmonics 0..n, residual RMS)."""
    w = 2 * np.pi * f0 * (t - t[0])
    cols = [np.ones_like(t)]
    for k in range(1, n + 1):
        cols += [np.cos(k * w), np.sin(k * w)]
    A = np.stack(cols, axis=1)
    coef, *_ = np.linalg.lstsq(A, x, rcond=None)
    amps = [abs(coef[0])] + [float(np.hypot(coef[2 * k - 1], coef[2 * k])) for k in range(1, n + 1)]
    resid = x - A @ coef
    return np.array(amps), float(np.sqrt(np.mean(resid ** 2)))


def _refine_frequency(t: np.ndarray, x: np.ndarray, f0: float, iterations: int = 3) -> float:
    """Gauss-Newton on the frequency of a least-squares Fourier fit (noise-robust: uses
    every sample, not only the crossings)."""
    f = f0
    tt = t - t[0]
    for _ in range(iterations):
        w = 2 * np.pi * f * tt
        cols = [np.ones_like(t)]
        for k in range(1, N_HARMONICS + 1):
            cols += [np.cos(k * w), np.sin(k * w)]
        A = np.stack(cols, axis=1)
        coef, *_ = np.linalg.lstsq(A, x, rcond=None)
        # derivative of the fit with respect to f at fixed coefficients
        d = np.zeros_like(t)
        for k in range(1, N_HARMONICS + 1):
            d += 2 * np.pi * k * tt * (-coef[2 * k - 1] * np.sin(k * w) + coef[2 * k] * np.cos(k * w))
        r = x - A @ coef
        den = float(d @ d)
        if den <= 0:
            break
        step = float(d @ r) / den
        if abs(step) > 0.01 * f:
            break
        f += step
    return f


def characterize(t: np.ndarray, x: np.ndarray, settle_time: float | None = None, *,
                 tolerance: float = 0.01, f_min: float = 0.0) -> LcoCharacter:
    """Characterise the oscillation in x(t).

    Parameters
    ----------
    t : (N,) uniformly sampled times (s). x : (N,) signal (any unit; DC offset allowed).
    settle_time : analyse only t >= settle_time (s). Default: detected, as the start of
        the last run of cycles whose amplitudes all lie within ``tolerance`` (relative)
        of the final amplitude; if the amplitude never settles, the last quarter of the
        record is analysed and ``steady`` is False.
    tolerance : relative amplitude band for steady-state detection (-).
    f_min : ignore spectral content below this frequency (Hz), e.g. drift.

    Returns
    -------
    LcoCharacter. With no detectable oscillation (fewer than two cycles, or a flat
    signal) the amplitudes are 0, the frequency NaN and ``state`` is 'none'.
    """
    t, x, fs = _check(t, x)
    if settle_time is not None and not np.isfinite(settle_time):
        raise DataError(f"settle_time = {settle_time} s must be finite.")
    none = _no_oscillation(t, x)
    spread = float(np.max(x) - np.min(x))
    f0, prominence = spectral_frequency(x, fs, f_min)
    if spread <= 1e-14 * max(1.0, float(np.max(np.abs(x)))) or not np.isfinite(f0):
        return none
    yb = _bandpass(x, fs, f0)
    if yb is None:  # the strongest line sits at Nyquist: nothing periodic is resolved
        return none
    tc = _crossings(t, yb)
    if tc.size < 3:
        return none
    cyc_amp = _cycle_amplitudes(t, x, fs, f0, tc)
    cyc_mid = 0.5 * (tc[:-1] + tc[1:])
    first, steady, t_start = _settled_cycles(cyc_amp, tc, t, settle_time, tolerance)
    last = cyc_amp.size  # cycles first..last-1 analysed
    if last - first < 1:
        return none
    n_cyc = last - first
    i0, i1 = int(np.searchsorted(t, tc[first])), int(np.searchsorted(t, tc[last]))
    seg_t, seg_x = t[i0:i1], x[i0:i1]
    # mean and RMS over whole cycles
    mean = float(np.mean(seg_x))
    rms = float(np.sqrt(np.mean((seg_x - mean) ** 2)))
    frequency = _refine_frequency(seg_t, seg_x, n_cyc / float(tc[last] - tc[first]))
    harmonics, noise = harmonic_fit(seg_t, seg_x, frequency, N_HARMONICS)
    harmonics[0] = abs(mean)
    even = float(np.sqrt(np.sum(harmonics[2::2] ** 2)))
    odd = float(np.sqrt(np.sum(harmonics[1::2] ** 2)))
    growth = _growth_rate(cyc_mid[first:last], cyc_amp[first:last])
    state = _trend(growth * float(tc[last] - tc[first]), prominence, harmonics[1], noise)
    return LcoCharacter(
        amplitude=float(np.mean(cyc_amp[first:last])), rms=rms, mean=mean, frequency_hz=float(frequency),
        harmonics=tuple(float(a) for a in harmonics), even_odd_ratio=even / odd if odd > 0 else float("nan"),
        growth_rate=growth, state=state, steady=bool(steady), settle_time=t_start,
        n_cycles=int(n_cyc), cycle_amplitudes=cyc_amp, cycle_times=cyc_mid, noise_rms=noise,
    )


def rms_growth_rate(t: np.ndarray, x: np.ndarray, min_half: int = 16) -> float:
    """Growth rate (1/s) of the RMS of ``x`` (each half about its own mean) from the first to
    the second half of the samples: ln(rms2 / rms1) / (half the span of ``t``). NaN with
    fewer than ``min_half`` samples a half or a flat half. A limit cycle gives ~0, a decay
    < 0 (the LCO rule of the live estimator and of ``analyse``)."""
    half = x.size // 2
    if half < min_half or t[-1] <= t[0]:
        return float("nan")
    a, b = float(np.std(x[:half])), float(np.std(x[half:]))
    return float(np.log(b / a) / (0.5 * (t[-1] - t[0]))) if a > 0 and b > 0 else float("nan")


def _no_oscillation(t: np.ndarray, x: np.ndarray) -> LcoCharacter:
    """The answer for a record with no detectable oscillation: amplitude 0, frequency NaN."""
    return LcoCharacter(0.0, float(np.std(x)), float(np.mean(x)), float("nan"),
                        (abs(float(np.mean(x))),) + (0.0,) * N_HARMONICS, float("nan"), 0.0,
                        "none", False, float(t[0]), 0, np.empty(0), np.empty(0), float(np.std(x)))


def _cycle_amplitudes(t: np.ndarray, x: np.ndarray, fs: float, f0: float, tc: np.ndarray) -> np.ndarray:
    """Half peak-to-peak of each cycle between successive crossing times tc (s).

    Peaks come from the raw signal if it is clean, else from a copy low-passed above the
    fifth harmonic (noise would bias raw extremes outward).
    """
    amps_all, noise = harmonic_fit(t, x, f0, N_HARMONICS)
    xp = _lowpass(x, fs, (N_HARMONICS + 1.5) * f0) if noise > 1e-3 * max(amps_all[1], 1e-300) else x
    idx = np.searchsorted(t, tc)
    return np.array([0.5 * (_peak(xp[i0:i1], 1.0) - _peak(xp[i0:i1], -1.0))
                     for i0, i1 in zip(idx[:-1], idx[1:])])


def _settled_cycles(cyc_amp: np.ndarray, tc: np.ndarray, t: np.ndarray, settle_time: float | None,
                    tolerance: float) -> tuple[int, bool, float]:
    """(first cycle analysed, whether the amplitude settled, start of the window in s).

    Given ``settle_time`` (s), the first cycle after it. Otherwise the start of the last
    run of cycles within ``tolerance`` of the final amplitude (at least 3 cycles), or,
    when the amplitude never settles, the last quarter of the record.
    """
    if settle_time is not None:
        t_start = max(float(settle_time), float(t[0]))
        return int(np.searchsorted(tc, t_start)), True, t_start
    ref = float(np.median(cyc_amp[-min(5, cyc_amp.size):]))
    outside = np.nonzero(np.abs(cyc_amp - ref) > tolerance * max(ref, 1e-300))[0]
    first = int(outside[-1]) + 1 if outside.size else 0
    if cyc_amp.size - first >= 3:
        return first, True, float(tc[first])
    first = int(np.searchsorted(tc, t[0] + 0.75 * (t[-1] - t[0])))
    first = min(first, max(cyc_amp.size - 2, 0))
    return first, False, float(tc[first])


def _growth_rate(mid_times: np.ndarray, amplitudes: np.ndarray) -> float:
    """Slope of ln(cycle amplitude) over the analysed cycles (1/s); 0 with fewer than 3."""
    if amplitudes.size >= 3 and np.all(amplitudes > 0):
        return float(np.polyfit(mid_times, np.log(amplitudes), 1)[0])
    return 0.0


def _trend(change: float, prominence: float, first_harmonic: float, noise: float) -> str:
    """'none' for a weak line in noise, else 'growing' / 'decaying' when the amplitude
    changes by more than 5 % (``change`` = growth rate * window) over the window, else 'steady'."""
    if prominence < 5.0 and first_harmonic < 3 * noise:
        return "none"
    if change > 0.05:
        return "growing"
    if change < -0.05:
        return "decaying"
    return "steady"


# ---------------------------------------------------------------- the LCO rule
@dataclass(frozen=True)
class LcoRule:
    """Thresholds of the one LCO rule of ``analyse`` and the live estimator (SI units).

    Attributes
    ----------
    min_pitch_amplitude_rad, min_plunge_amplitude_m : an LCO has a pitch (rad) or plunge (m)
        amplitude at least this.
    max_envelope_cv : largest envelope std/mean (-) of a periodic oscillation over the recent
        window; random response has about 0.52 (Rayleigh) over long records.
    max_decay_per_s : an oscillation whose RMS falls faster than this (1/s) is dying out.
    max_wander : largest envelope wander (-, :func:`envelope_wander`) of a limit cycle over
        the record: a cycle's envelope goes one way, to its limit; the narrow-band random
        response of a lightly damped mode wanders up and down.
    min_damping : a least-damped identified mode above this damping ratio (-) and above 1.5
        std is a stable mode's random response, not a cycle.
    min_growth_per_s, max_damping : self-excitation, asked of a record shorter than
        ``min_record_s``: the RMS grows faster than ``min_growth_per_s`` (1/s), or the
        least-damped mode identifies at a damping ratio of at most ``max_damping`` (-); a
        plucked stable mode does neither.
    min_record_s : a record at least this long (s) shows a stable mode's slow decay by
        itself (``max_decay_per_s``, ``max_wander``); a shorter one must be self-excited.
    """

    min_pitch_amplitude_rad: float = 0.01
    min_plunge_amplitude_m: float = 0.002
    max_envelope_cv: float = 0.2
    max_decay_per_s: float = 0.01
    max_wander: float = 0.15
    min_damping: float = 0.002
    min_growth_per_s: float = 0.005
    max_damping: float = 0.0004
    min_record_s: float = 30.0


@dataclass(frozen=True)
class LcoEvidence:
    """What the rule looks at (SI units; NaN where not measured).

    Attributes
    ----------
    pitch_amplitude_rad, plunge_amplitude_m : measured amplitudes (half peak-to-peak).
    envelope_cv : envelope std/mean over the recent window (-).
    decay_per_s : RMS growth rate over the record (1/s, :func:`rms_growth_rate`).
    growth_per_s : recent RMS growth rate (1/s) for the self-excitation test.
    wander : :func:`envelope_wander` over the record (-). record_s : its length (s).
    least_damping, least_damping_std : damping ratio and std of the least-damped
        identified mode (-); NaN without identified modes.
    """

    pitch_amplitude_rad: float
    plunge_amplitude_m: float
    envelope_cv: float
    decay_per_s: float
    growth_per_s: float
    wander: float
    record_s: float
    least_damping: float = float("nan")
    least_damping_std: float = float("nan")


def envelope_wander(t: np.ndarray, x: np.ndarray, block_s: float = 2.0) -> float:
    """How far the envelope of x(t) goes both up and down over the record (-).

    The envelope (Hilbert, of x band-passed around its spectral peak, after a 5-sample
    median filter against stuck samples) is averaged over ``block_s`` blocks (s; the first
    and last blocks, which carry filter edges, are dropped); the wander is the smaller of
    its largest fall and its largest rise, over the median block. A limit cycle's envelope
    goes one way (growing or decaying onto the cycle, then steady): about 0 plus the
    turbulence's ripple. The narrow-band random response of a lightly damped mode wanders
    up and down once the record spans its envelope's correlation time 1/(zeta omega).
    NaN with fewer than 3 blocks or no oscillation.
    """
    from scipy.signal import hilbert, medfilt

    t, x, fs = _check(t, x)
    x = medfilt(x - np.median(x), 5)
    f0, _ = spectral_frequency(x, fs)
    yb = _bandpass(x, fs, f0) if np.isfinite(f0) else None
    n = int(round(block_s * fs))
    if yb is None or n < 1 or yb.size // n < 5:
        return float("nan")
    env = np.abs(hilbert(yb))[: (yb.size // n) * n].reshape(-1, n).mean(axis=1)[1:-1]
    fall = float(np.max(np.maximum.accumulate(env) - env))
    rise = float(np.max(env - np.minimum.accumulate(env)))
    mid = float(np.median(env))
    return min(fall, rise) / mid if mid > 0 else float("nan")


def lco_verdict(ev: LcoEvidence, rule: LcoRule) -> tuple[bool, str]:
    """Whether ``ev`` shows a limit cycle, and why not (the one rule of ``analyse`` and
    the live estimator). A NaN measure fails its test: what is not measured is no LCO;
    except the wander, which a record of under 5 blocks cannot show: such a short record
    must be self-excited instead (the last test)."""
    if not (ev.pitch_amplitude_rad >= rule.min_pitch_amplitude_rad
            or ev.plunge_amplitude_m >= rule.min_plunge_amplitude_m):
        return False, "amplitude below the LCO threshold"
    if not ev.envelope_cv <= rule.max_envelope_cv:
        return False, f"envelope varies (cv {ev.envelope_cv:.2f}): random response, not an LCO"
    if ev.wander > rule.max_wander or (math.isnan(ev.wander) and ev.record_s >= rule.min_record_s):
        return False, (f"envelope wanders up and down ({ev.wander:.2f}): narrow-band random "
                       "response of a lightly damped mode, not an LCO")
    if not ev.decay_per_s >= -rule.max_decay_per_s:
        return False, f"decaying response (pitch RMS {ev.decay_per_s:+.3f} 1/s), not an LCO"
    z, zs = ev.least_damping, ev.least_damping_std
    if np.isfinite(z) and z > rule.min_damping and (not np.isfinite(zs) or z > 1.5 * zs):
        return False, f"random response of a stable mode (identified damping {z:.4f}), not an LCO"
    if ev.record_s < rule.min_record_s and not (ev.growth_per_s >= rule.min_growth_per_s
                                                 or z <= rule.max_damping):
        return False, "not self-excited (neither growing nor identified at zero damping), not an LCO"
    return True, "LCO"


def record_measures(t: np.ndarray, x: np.ndarray) -> tuple[float, float, float]:
    """(RMS growth rate 1/s, envelope wander -, length s) of a uniformly sampled record: the
    record-wide measures of the LCO rule, the same for ``analyse`` and the live estimator."""
    if t.size < 32 or t[-1] - t[0] <= 0:
        return float("nan"), float("nan"), 0.0
    return rms_growth_rate(t, x), envelope_wander(t, x), float(t[-1] - t[0])


def segment_evidence(characters: dict, t: np.ndarray, alpha: np.ndarray, rule: LcoRule,
                     least_damping: float = float("nan"),
                     least_damping_std: float = float("nan")) -> LcoEvidence:
    """The evidence of a whole analysed segment (``analyse``): ``characters`` maps 'alpha'
    and 'h' to ``LcoCharacter.to_dict()`` plus 'cycle_amplitude_cv' over the segment's
    window; ``t``, ``alpha`` are the window's pitch samples (s, rad, uniform). A signal's
    amplitude counts when it is 'steady' or 'growing'; its cycle-amplitude spread is the
    envelope CV, and its cycle-amplitude growth rate the growth."""
    amp, cv, growth = {"alpha": 0.0, "h": 0.0}, float("nan"), float("nan")
    limits = {"alpha": rule.min_pitch_amplitude_rad, "h": rule.min_plunge_amplitude_m}
    for key in ("alpha", "h"):
        d = characters.get(key) or {}
        if d.get("state") not in ("steady", "growing"):
            continue
        amp[key] = float(d.get("amplitude", 0.0))
        spread = float(d.get("cycle_amplitude_cv", float("nan")))
        if amp[key] >= limits[key] and not spread >= cv:  # the steadier signal above its limit
            cv, growth = spread, float(d.get("growth_rate_per_s", float("nan")))
    decay, wander, span = record_measures(t, alpha)
    return LcoEvidence(pitch_amplitude_rad=amp["alpha"], plunge_amplitude_m=amp["h"], envelope_cv=cv,
                       decay_per_s=decay, growth_per_s=growth, wander=wander, record_s=span,
                       least_damping=least_damping, least_damping_std=least_damping_std)
