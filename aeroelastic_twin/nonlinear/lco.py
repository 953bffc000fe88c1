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
