"""Modes of one constant-speed dwell: the identification ``analyse`` and the live
estimator share (pure numpy/scipy).

1. output-only SSI-cov (modal_id.identify_modes) on [h, alpha] bin-averaged to
   ``rate_hz`` from ``settle_s`` after the dwell's start; if two modes cannot be found,
   the least-damped one alone (the mode that flutters);
2. every free decay in the dwell (plucks, hammer hits; ``detect_decay_events``: a sudden
   rise of the plunge or pitch envelope, per period of the flutter mode, to above
   ``decay_min_ratio`` * sqrt(2) background stds, anywhere and several per dwell) is
   fitted by damped sinusoids from its release to where it meets the background, the
   next event or its length cap (modal_id.identify_free_decay_checked, which also gives
   the decay's amplitude dependence; stds from re-fits against the measured background);
   the events are combined by inverse variance with a consistency check
   (``combine_events``, Birge ratio) and then with the SSI modes as correlated estimates
   (modal_id.combine_estimates, ``ssi_decay_correlation``), one decay pole per mode
   (``paired_poles``). SSI's jackknife std has a relative floor (``ssi_min_rel_std``) and
   the decay fits' stds are calibrated (``_calibrated``: fallback halves, heavy-pole
   floors) on the tuning seeds (docs/estimation.md, "Free-decay stds: calibrated"). With
   ``decay_tail_ratio`` < 1 a fit starts once the envelope has fallen below that fraction
   of the peak (off by default: see docs/estimation.md, "The low bias on bristol_model1").
   In a sweep window (``decay_ring_test``) a rise that fails the threshold is still an event
   when it passes it against the residual of its own fitted ring (``_ring_score``), and the
   window's decay-rate stds get a calibrated absolute allowance (``with_sweep_allowance``).
3. given the airspeed per sample (``with_free_decay(..., speed=)``) and SSI modes read at
   their window's speed (``at_speeds``), each pole carries the speed it was read at
   (``DwellModes``): a decay's the mean over the samples it was fitted on, a combined
   pole's the same weighted combination of its readings' speeds.
"""
from __future__ import annotations

from dataclasses import dataclass, field, fields, replace

import numpy as np

from aeroelastic_twin.errors import DataError, SolverError
from aeroelastic_twin.estimation.bifurcation_forecast import measure_pluck_decay
from aeroelastic_twin.estimation.modal_id import (
    ModalEstimate,
    ModalIdSettings,
    background_scatter,
    combine_estimates_weighted,
    decay_fit_response,
    half_difference,
    identify_free_decay,
    identify_free_decay_checked,
    identify_modes,
    resample_uniform,
)
from aeroelastic_twin.estimation.mode_shape import combine_readings, decay_shape, ssi_shapes


@dataclass(frozen=True)
class DwellIdSettings:
    """Settings of the dwell identification (SI units).

    Attributes
    ----------
    rate_hz : SSI input rate (Hz). settle_s : skipped after the dwell's start (s).
    block_rows, n_segments : SSI-cov Toeplitz block rows and jackknife segments.
    free_decay : fit the free decays after hits anywhere in the dwell.
    decay_rate_hz : rate of the decay fit (Hz). decay_min_ratio : hit detection ratio: an
        event's envelope exceeds this times sqrt(2) background stds (-).
    decay_max_s : longest decay fitted (s).
    decay_tail_ratio : the decay fit starts once the envelope has fallen below this
        fraction of the hit's peak (-; 1 fits from the peak). A rig with nonlinear
        springs decays at an amplitude-dependent rate; the small-amplitude tail gives
        the linear mode's damping, which the model update and the damping
        extrapolation need.
    decay_tail_min_s : shortest tail fitted (s); a shorter one falls back to the peak.
    decay_background_draws : re-fits of the decay with windows of the dwell's stationary
        response (its last third, or the longest stretch between events) added
        (modal_id.background_scatter); the fit's stds are raised to their spread (0: off).
        The turbulence-driven response is narrow-band at the mode's frequency, so the
        Gauss-Newton std alone was 4x too small on the campaign.
    decay_rise_ratio : an event's envelope rises to at least this many times that of the
        two periods before it (-); a stationary narrow-band response varies slower.
    decay_end_ratio : a decay ends where its envelope has fallen to this many times the
        background's median envelope (-; 0: only at the next event or the length cap).
    decay_min_s : shortest decay fitted (s); a hit followed by another sooner is skipped.
    decay_linear_sigma : a decay whose early and late halves
        differ by at most this many times the rms difference the background alone makes (-)
        is fitted as linear, with the linear fit's own stds (no amplitude allowance), if that
        many times it is below the decay rate (else the test has no power); 0: off (2 made
        both report benches worse, docs/estimation.md "Free decays").
    ssi_min_rel_std : floor of the SSI decay-rate std, as a fraction of the decay rate (-;
        0: the jackknife alone). 0.08: the smallest floor with no SSI flutter-mode |z| above
        3 on the tuning seeds (campaign 0-39, independent 130-149; the jackknife alone: 7.8).
    ssi_decay_correlation : correlation of the errors of SSI and of the free decays of the
        same dwell, used when combining them (-; modal_id.combine_estimates). 0.4: the
        correlation of their flutter-mode z-scores on campaign tuning seeds 0-39 (0.40,
        46 dwells; independent 130-149: 0.52, 19).
    decay_half_fallback : a decay whose half fit from all poles fails (the heavily damped
        mode has died out before the late half) has that half fitted from the
        least-damped pole alone (modal_id.identify_free_decay_checked) instead of an
        infinite std: 57 of 103 flutter-mode fits on campaign tuning seeds 0-39.
    decay_fallback_std_factor : such a decay's stds are multiplied by this (-): the rms of
        their flutter-mode z-scores on the tuning seeds (1.42 campaign, 1.22 independent).
    decay_heavy_min_rel_std : floors of the decay-rate and frequency stds of a decay fit's
        poles other than the least-damped one, as fractions of the decay rate and the
        frequency (-). The heavily damped mode rings for a few cycles after the release,
        where the fit also absorbs the release's non-modal transient: its decay rate was
        16-36 % and its frequency up to 12 % off (rms) on the tuning seeds, with stds of
        2-4 % and 1-2 % on the independent simulator (z rms 4.5, campaign tuning 1.2).
    decay_zero_amplitude : report the least-damped pole's decay rate extrapolated to zero
        amplitude through the decay's two halves (modal_id.identify_free_decay_checked)
        instead of the linear fit of the whole decay. False is the calibrated choice (the
        extrapolation reads the late half near the background and, near flutter where a
        decay shows few e-foldings, amplifies its noise; its error was ~3x the linear fit's
        on campaign tuning seeds 0-39 while its std is the linear fit's: z-scores of std 1.6
        against 0.7) but True stays the default: with False independent report seed 111
        became null (the flutter mode's damping std check), the median 2.52 -> 2.88 %
        (docs/estimation.md "Free-decay stds near flutter").
    decay_ring_test : a jump of the envelope (the rise test passed) below the threshold is
        still an event when it passes the threshold against the residual of its own
        fitted ring (``detect_decay_events``' ring_pole, ``_ring_score``). On for sweep
        windows only (dwell_analysis.analyse_dwell): there the previous pluck rings through
        the window's last third, and decays were found in 24 of 90 windows of sweep
        seeds 1-9 (82 with it). On the constant dwells of campaign tuning seeds 0-39 it
        found decays in 149 of 209 rows instead of 103, and both medians were worse
        (abdelkefi2013 1.71 -> 1.82 %, bristol_model1 2.12 -> 2.37 %): off there.
    sweep_decay_std_per_s : added in quadrature to a sweep window's decay-rate stds, which
        are then absolute (1/s; ``with_sweep_allowance``, applied by
        dwell_analysis.analyse_dwell; 0: off): 0.015, calibrated on tuning sweep seeds 11-19
        (docs/estimation.md "Slow sweeps").
    decay_shape_skip_s : each mode's shape alpha / h is read from every decay from this
        long after its release (s; mode_shape.decay_shape: abdelkefi2013's pitch-like mode,
        decaying at 16-18 1/s, has fallen to 1e-4 by 0.5 s); negative: not read. A mode
        no decay reads keeps the SSI reading.
    ssi_shape_min_std : floors (ln|r| -, phase rad) of the SSI shape's jackknife stds
        (mode_shape.ssi_shapes), in quadrature; a negative first entry: not read.
    """

    rate_hz: float = 100.0
    settle_s: float = 0.5
    block_rows: int = 30
    n_segments: int = 8
    free_decay: bool = True
    decay_rate_hz: float = 200.0
    decay_min_ratio: float = 4.0
    decay_max_s: float = 30.0
    decay_tail_ratio: float = 1.0
    decay_tail_min_s: float = 3.0
    decay_background_draws: int = 6
    decay_rise_ratio: float = 2.0
    decay_end_ratio: float = 0.0
    decay_min_s: float = 1.5
    decay_linear_sigma: float = 0.0
    decay_zero_amplitude: bool = True
    ssi_min_rel_std: float = 0.08
    ssi_decay_correlation: float = 0.4
    decay_half_fallback: bool = True
    decay_fallback_std_factor: float = 1.4
    decay_heavy_min_rel_std: tuple[float, float] = (0.25, 0.08)
    decay_ring_test: bool = False
    sweep_decay_std_per_s: float = 0.015
    decay_shape_skip_s: float = -1.0
    ssi_shape_min_std: tuple[float, float] = (-1.0, 0.01)


def dwell_input(t_h: np.ndarray, h: np.ndarray, t_a: np.ndarray, alpha: np.ndarray,
                t0: float, t1: float, rate_hz: float) -> np.ndarray:
    """[h, alpha] (columns with data) bin-averaged to rate_hz over [t0, t1); the leading
    run of finite rows. Times in s, h in m, alpha in rad."""
    n = int(np.floor((t1 - t0) * rate_hz))
    cols = []
    for t, x in ((t_h, h), (t_a, alpha)):
        t = np.asarray(t, dtype=float)
        sel = (t >= t0) & (t < t1)
        if sel.sum() >= 2:
            cols.append(resample_uniform(t[sel], np.asarray(x, dtype=float)[sel], t0, rate_hz, n))
    if not cols or n <= 0:
        return np.zeros((0, len(cols)))
    y = np.column_stack(cols)
    ok = np.all(np.isfinite(y), axis=1)
    if not ok.all():
        y = y[: int(np.argmin(ok))] if ok[0] else y[:0]
    return y


def identify_ssi(y: np.ndarray, s: DwellIdSettings, reference: np.ndarray | None
                 ) -> tuple[ModalEstimate | None, str]:
    """SSI modes of ``y`` (N, l) at s.rate_hz, or None and why."""
    mset = ModalIdSettings(block_rows=s.block_rows, n_segments=s.n_segments, f_max_hz=0.4 * s.rate_hz)
    if y.shape[0] < 8 * s.block_rows:
        return None, f"window {y.shape[0] / s.rate_hz:.1f} s too short for identification at {s.rate_hz} Hz"
    try:
        modes = _floored(identify_modes(y, s.rate_hz, mset, reference=reference), s)
        if s.ssi_shape_min_std[0] >= 0:
            modes = replace(modes, shape_readings=ssi_shapes(modes, y, s.ssi_shape_min_std))
        return modes, ""
    except (DataError, SolverError, np.linalg.LinAlgError) as exc:
        # A heavily damped second mode may not be excited: keep the least-damped one.
        try:
            ref1 = None if reference is None else reference[np.argmin(-reference.real)][None]
            return (_floored(identify_modes(y, s.rate_hz, replace(mset, n_modes=1), reference=ref1), s),
                    f"one mode identified ({exc})")
        except (DataError, SolverError, np.linalg.LinAlgError) as exc1:
            return None, f"identification failed: {exc1}"


def _floored(modes: ModalEstimate, s: DwellIdSettings) -> ModalEstimate:
    """SSI modes with their decay-rate std at least s.ssi_min_rel_std of the decay rate.

    The jackknife over covariance segments sees only the scatter between segments; on a
    record dominated by a free decay every segment holds the same decay and the same
    narrow-band background, so it can be 100x smaller than the error (independent tuning
    seed 131: 0.094 +/- 0.0004 1/s for a true 0.090)."""
    if s.ssi_min_rel_std <= 0:
        return modes
    dstd = np.maximum(modes.decay_rate_std, s.ssi_min_rel_std * np.abs(modes.decay_rates))
    return replace(modes, decay_rate_std=dstd, damping_std=dstd / np.abs(modes.eigenvalues))


def _period_samples(modes: ModalEstimate, rate_hz: float) -> int:
    """Samples in one period of the least-damped identified mode (at least 2)."""
    f = modes.frequencies_hz
    rates = modes.decay_rates
    f0 = float(f[np.argmin(rates)]) if f.size and np.all(np.isfinite(f)) else 1.0
    return max(int(rate_hz / max(f0, 0.1)), 2)


def tail_start(x: np.ndarray, k0: int, k_end: int, ratio: float, period: int, min_len: int) -> int:
    """First sample in [k0, k_end) where the envelope of ``x`` (the maximum of |x| over the
    next ``period`` samples) has fallen below ``ratio`` times the peak |x[k0-1]| (-); k0
    when ratio >= 1, when it never falls that far, or when fewer than ``min_len``
    samples would remain."""
    if ratio >= 1.0 or k_end - k0 <= min_len:
        return k0
    a = np.abs(x[k0:k_end])
    peak = float(np.abs(x[max(k0 - 1, 0)]))
    # envelope: max over the next period, so a zero crossing does not end the decay early
    n = a.size - period + 1
    if n <= 0:
        return k0
    env = np.lib.stride_tricks.sliding_window_view(a, period).max(axis=1)
    below = np.flatnonzero(env < ratio * peak)
    if below.size == 0 or below[0] > k_end - k0 - min_len:
        return k0
    return k0 + int(below[0])


def _with_background_std(fit: ModalEstimate, part: np.ndarray, background: np.ndarray, rate: float,
                         s: DwellIdSettings) -> ModalEstimate:
    """``fit`` (identify_free_decay_checked) with its decay-rate and frequency stds raised
    to those of re-fits against the measured background (modal_id.background_scatter;
    not when s.decay_background_draws is 0), and, unless s.decay_zero_amplitude, the
    poles of the linear fit of the whole decay in place of the zero-amplitude
    extrapolation (``_linear_poles``).

    The same re-fits give the early/late difference of the decay rate that the background
    alone makes. When the measured one is within s.decay_linear_sigma of it, the decay
    is linear as far as the data tell, and the linear fit of the whole decay is kept with
    its own stds, without the allowance for an amplitude dependence (the zero-amplitude
    extrapolation reads the late half near the background: on a linear synthetic decay
    it had a 10x larger std)."""
    if s.decay_background_draws <= 0 and s.decay_zero_amplitude:
        return fit
    lin = identify_free_decay(part, rate, fit.eigenvalues)
    if s.decay_background_draws <= 0:
        return _linear_poles(fit, lin, fit.decay_rate_std, fit.frequency_std_hz)
    b_std, f_std, half_rms = background_scatter(lin, part, background, rate, s.decay_background_draws)
    # halves as background_scatter fits them (the least-damped pole alone where the other
    # mode has died out before the late half, which identify_free_decay_checked cannot)
    measured = (half_difference(part, rate, lin.eigenvalues, int(np.argmin(lin.decay_rates)))
                if s.decay_linear_sigma > 0 else [])
    limit = s.decay_linear_sigma * half_rms
    # linear only where the test could tell: it would see the decay rate halve or double
    if measured and np.isfinite(limit) and abs(measured[0]) <= limit < float(np.min(lin.decay_rates)):
        fit = replace(lin, amplitude_dependence=fit.amplitude_dependence)
    dstd = np.maximum(fit.decay_rate_std, b_std)
    fstd = np.maximum(fit.frequency_std_hz, f_std)
    if not s.decay_zero_amplitude:
        return _linear_poles(fit, lin, dstd, fstd)
    lam = fit.eigenvalues
    return replace(fit, decay_rate_std=dstd, frequency_std_hz=fstd, damping_std=dstd / np.abs(lam))


def _linear_poles(fit: ModalEstimate, lin: ModalEstimate, dstd: np.ndarray, fstd: np.ndarray) -> ModalEstimate:
    """``fit`` with the poles of ``lin`` (the linear fit of the same decay) and the stds
    ``dstd`` (1/s) and ``fstd`` (Hz); ``fit`` itself if the two fits found other poles.

    The std of fit's least-damped pole already holds the amplitude allowance (half the
    change the zero-amplitude extrapolation makes) and the background injection measures
    the linear fit's scatter: it is the std of the linear estimate. Reporting the
    extrapolated value with it made the free decays overconfident, most near flutter."""
    if lin.eigenvalues.size != fit.eigenvalues.size or np.any(
            np.abs(lin.eigenvalues - fit.eigenvalues) > 0.3 * np.abs(fit.eigenvalues)):
        lam = fit.eigenvalues
        return replace(fit, decay_rate_std=dstd, frequency_std_hz=fstd, damping_std=dstd / np.abs(lam))
    lam = lin.eigenvalues
    return replace(fit, eigenvalues=lam, frequencies_hz=lam.imag / (2 * np.pi), damping_ratios=-lam.real / np.abs(lam),
                   mode_shapes=lin.mode_shapes, decay_rate_std=dstd, frequency_std_hz=fstd,
                   damping_std=dstd / np.abs(lam))


@dataclass(frozen=True)
class DwellModes(ModalEstimate):
    """A dwell's modes with the airspeed each pole was read at (``at_speeds``).

    Attributes (besides ModalEstimate's)
    ----------
    pole_speeds_mps : (n_modes,) mean airspeed over the samples of the pole's readings (the
        SSI window, each free decay's own span), combined with the weights that combined
        the readings (m/s). On a sweep window a pluck's decay is read below the window's
        mean speed when the pluck comes early.
    pole_speed_std_mps : (n_modes,) spread (std) of the airspeed over those samples (m/s).
    decay_rate_std_abs : (n_modes,) the part of decay_rate_std (in quadrature) that does
        not scale with the decay rate (1/s; empty: none), e.g. a sweep window's
        calibrated allowance (``with_sweep_allowance``); the model update keeps it as it is
        when it re-evaluates the relative part at the model's poles.
    """

    pole_speeds_mps: np.ndarray = field(default_factory=lambda: np.zeros(0))
    pole_speed_std_mps: np.ndarray = field(default_factory=lambda: np.zeros(0))
    decay_rate_std_abs: np.ndarray = field(default_factory=lambda: np.zeros(0))

    def to_dict(self) -> dict:
        return {**super().to_dict(), "pole_speeds_mps": self.pole_speeds_mps.tolist(),
                "pole_speed_std_mps": self.pole_speed_std_mps.tolist(),
                "decay_rate_std_abs": self.decay_rate_std_abs.tolist()}


def with_sweep_allowance(modes: DwellModes, std_per_s: float) -> DwellModes:
    """A sweep window's modes with ``std_per_s`` (1/s) added in quadrature to every decay-rate
    std (and the damping std with it), the whole std marked absolute (``decay_rate_std_abs``).

    Why (docs/estimation.md "Slow sweeps"): a sweep window holds one pluck's ring over the
    previous one's and no stretch of stationary response to measure the background on.
    On tuning sweep seeds 11-19 the flutter mode's decay-rate errors were absolute (rms
    0.023-0.032 1/s in every third of the decay rates, corr(|error|, |Re lambda|) -0.01)
    and 1.22 of its stds (rms z; 9 % beyond 2); 0.015 1/s is the smallest allowance (steps
    of 0.005) with rms z <= 1 and at most 5 % beyond 2 (0.92, 3 %)."""
    if std_per_s <= 0:
        return modes
    dstd = np.hypot(modes.decay_rate_std, std_per_s)
    return replace(modes, decay_rate_std=dstd, damping_std=dstd / np.abs(modes.eigenvalues),
                   decay_rate_std_abs=dstd)


def at_speeds(modes: ModalEstimate, speeds_mps: np.ndarray, std_mps: np.ndarray) -> DwellModes:
    """``modes`` as DwellModes read at ``speeds_mps`` (n_modes,) with spreads ``std_mps`` (m/s)."""
    base = {f.name: getattr(modes, f.name) for f in fields(ModalEstimate)}
    return DwellModes(**base, pole_speeds_mps=np.asarray(speeds_mps, float),
                      pole_speed_std_mps=np.asarray(std_mps, float))


def _mixture(w: np.ndarray, u: np.ndarray, sd: np.ndarray) -> tuple[float, float]:
    """Weighted mean (m/s) of the readings' speeds ``u`` with weights ``w`` (>= 0, the
    weights their poles were combined with) and the spread of the pooled samples: each
    reading's own spread ``sd`` and the scatter of the means (m/s)."""
    w = np.asarray(w, float) / np.sum(w)
    mean = float(np.sum(w * u))
    return mean, float(np.sqrt(np.sum(w * (np.asarray(sd) ** 2 + (np.asarray(u) - mean) ** 2))))


def _combined_speeds(ssi: DwellModes, weight_ssi: np.ndarray, source: np.ndarray,
                     decay_speeds: tuple[np.ndarray, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """Per mode of the combination of ``ssi`` and the decay poles
    (modal_id.combine_estimates_weighted: the SSI reading's weight per mode and the decay
    pole combined into it, -1 none): the speed (m/s) and spread of its pole, the readings'
    speeds (``decay_speeds``: per decay pole) mixed with the same weights."""
    u, sd = np.array(ssi.pole_speeds_mps, float), np.array(ssi.pole_speed_std_mps, float)
    for j, k in enumerate(source):
        if k >= 0:
            w = float(weight_ssi[j])
            u[j], sd[j] = _mixture(np.array([w, 1.0 - w]), np.array([u[j], decay_speeds[0][k]]),
                                   np.array([sd[j], decay_speeds[1][k]]))
    return u, sd


@dataclass(frozen=True)
class DecayEvent:
    """One free decay found in a dwell (samples of the decay-rate record).

    Attributes
    ----------
    start : first sample fitted (the one after the release's peak).
    end : one past the last sample fitted (background met, next event, or length cap).
    peak_ratio : the event's largest envelope over the background's std (-).
    """

    start: int
    end: int
    peak_ratio: float


#: 80th percentile of |sin| over a period: the block envelope's scale to the amplitude
_Q80_SINE = float(np.sin(0.8 * np.pi / 2))
#: median of a Rayleigh envelope in units of the underlying Gaussian std
_RAYLEIGH_MEDIAN = float(np.sqrt(2 * np.log(2)))


def block_envelope(x: np.ndarray, period: int) -> np.ndarray:
    """Envelope of ``x`` per block of ``period`` samples: the 80th percentile of |x| over
    the block, scaled to a sinusoid's amplitude (units of x). The percentile, not the
    maximum, so a burst of stuck samples or a spike shorter than a fifth of a period
    leaves it unchanged."""
    nb = x.size // period
    if nb == 0:
        return np.zeros(0)
    a = np.abs(x[: nb * period]).reshape(nb, period)
    return np.quantile(a, 0.8, axis=1) / _Q80_SINE


def _scores(y: np.ndarray, period: int, outside: np.ndarray | None) -> np.ndarray:
    """(channels, blocks): each channel's block envelope over its background std (-).
    The background std is the median block envelope (of the blocks ``outside`` events,
    if given) over the Rayleigh median: the stationary response is narrow-band."""
    out = []
    for c in range(y.shape[1]):
        x = y[:, c] - np.median(y[:, c])
        env = block_envelope(x, period)
        ref = env[outside] if outside is not None and outside.sum() >= 5 else env
        sigma = float(np.median(ref)) / _RAYLEIGH_MEDIAN
        out.append(env / sigma if sigma > 0 else np.zeros_like(env))
    return np.array(out)


def _rises(score: np.ndarray, threshold: float, rise: float, ringing=None) -> list[int]:
    """Blocks where the envelope jumps: above ``threshold`` and ``rise`` times the higher
    of the two blocks before (the background's median before the record), at least
    three blocks after the previous rise (a hit mid-block raises the next block too).
    The higher, not the lower: two modes beating in one decay dip and rise again.
    ``ringing(b)``, if given, may admit a jump below ``threshold`` (``_ring_score``)."""
    found: list[int] = []
    for b in range(score.size):
        if found and b < found[-1] + 3:
            continue
        before = score[max(b - 2, 0):b]
        floor = float(before.max()) if before.size else _RAYLEIGH_MEDIAN
        if score[b] >= rise * floor and (score[b] > threshold or (ringing is not None and ringing(b))):
            found.append(b)
    return found


def _ring_score(y: np.ndarray, b: int, rate_hz: float, period: int, pole: complex, n_cap: int) -> float:
    """Envelope of blocks b, b+1 of ``y`` ([h, alpha] at rate_hz) over the std of what is
    left once a ring from ``pole`` (1/s, the least-damped identified mode; refitted) is
    fitted from block b+1 on, over at most ``n_cap`` samples (-; the largest over the
    channels; 0 when the fit fails or the span is under 8 periods).

    On a slow sweep plucked every window the flutter mode rings through the whole window,
    so the window's last third (the first-pass background) is mostly the ring itself: on
    sweep seed 1 (test_estimation_sweep.py) 8 of its 10 plucks peaked at 2.3-5.2 against it,
    below the threshold 5.7, though each rose 2-4x within a period; against the residual of
    the fitted ring they score 7-19. A stationary response that happens to jump is no decay: the fit
    leaves most of it, and its score stays near what the background gives it."""
    k0 = (b + 1) * period
    part = y[k0:k0 + n_cap] - np.median(y, axis=0)
    if part.shape[0] < 8 * period or not (pole.real < 0 < pole.imag):
        return 0.0
    try:
        fit = identify_free_decay(part, rate_hz, np.array([pole]))
    except DataError:
        return 0.0
    rest = part - decay_fit_response(part, rate_hz, fit.eigenvalues)
    out = 0.0
    for c in range(y.shape[1]):
        sigma = float(np.median(block_envelope(rest[:, c], period))) / _RAYLEIGH_MEDIAN
        peak = block_envelope(y[:, c] - np.median(y[:, c]), period)[b:b + 2]
        if sigma > 0 and peak.size:
            out = max(out, float(peak.max()) / sigma)
    return out


def detect_decay_events(y: np.ndarray, rate_hz: float, period: int, s: DwellIdSettings,
                        n_cap: int, ring_pole: complex | None = None) -> list[DecayEvent]:
    """Every free decay in ``y`` ([h, alpha] at rate_hz): a sudden rise of the envelope
    (per ``period`` samples, ``block_envelope``) to above s.decay_min_ratio * sqrt(2)
    background stds, anywhere in the dwell. Each runs from the sample after its peak to
    where its envelope falls to s.decay_end_ratio times the background's median
    envelope (0: not used), the next event's rise, or ``n_cap`` samples, whichever comes
    first; events shorter than s.decay_min_s are dropped. With ``ring_pole`` (1/s, the
    least-damped identified mode) a jump that fails the threshold is still an event when it
    passes it against the residual of its own fitted ring (``_ring_score``: the background
    of a sweep window is the previous ring)."""
    threshold = s.decay_min_ratio * np.sqrt(2)
    # first pass: the background of the dwell's last third (a lightly damped pluck at the
    # start rings through most of the dwell, and the whole record's median is mostly that
    # decay: 8 mm at 0.9 U_f scored 5.0 < 5.7); the second measures it away from the events
    nb = y.shape[0] // period
    outside = np.arange(nb) >= nb - nb // 3
    ring: dict[int, float] = {}  # a jump's ring score does not depend on the background

    def ringing(b: int) -> bool:
        if b not in ring:
            ring[b] = _ring_score(y, b, rate_hz, period, ring_pole, n_cap)
        return ring[b] > threshold

    for _pass in range(2):
        per_channel = _scores(y, period, outside)
        score = per_channel.max(axis=0)
        rises = _rises(score, threshold, s.decay_rise_ratio, None if ring_pole is None else ringing)
        outside = np.ones(score.size, bool)
        for b in rises:
            below = np.flatnonzero(score[b:] < 2 * _RAYLEIGH_MEDIAN)
            outside[max(b - 1, 0): b + (int(below[0]) if below.size else score.size)] = False
    events = []
    for i, b in enumerate(rises):
        # the release: the peak of the channel that rose, in the blocks around the rise
        x = y[:, int(np.argmax(per_channel[:, b]))]
        lo, hi = max(b - 1, 0) * period, min((b + 2) * period, y.shape[0])
        k0 = lo + int(np.argmax(np.abs(x[lo:hi] - np.median(x)))) + 1
        k1 = min(k0 + n_cap, y.shape[0])
        if i + 1 < len(rises):
            k1 = min(k1, (rises[i + 1] - 1) * period)
        if s.decay_end_ratio > 0:
            b0 = k0 // period + 1
            met = np.flatnonzero(score[b0:] <= s.decay_end_ratio * _RAYLEIGH_MEDIAN)
            if met.size:
                k1 = min(k1, (b0 + int(met[0]) + 1) * period)
        if k1 - k0 >= s.decay_min_s * rate_hz:
            events.append(DecayEvent(k0, k1, float(score[b:b + 2].max())))
    return events


def _background(y: np.ndarray, events: list[DecayEvent], period: int) -> np.ndarray:
    """The dwell's stationary response: its last third if no event reaches into it, else
    the longest stretch between events (from two periods before each release), or the
    last third again when that is shorter than a fifth of the dwell."""
    n = y.shape[0]
    free = np.ones(n, bool)
    for e in events:
        free[max(e.start - 2 * period, 0):e.end] = False
    if free[-n // 3:].all():
        return y[-n // 3:]
    edges = np.flatnonzero(np.diff(np.concatenate(([0], free.astype(np.int8), [0]))))
    runs = edges.reshape(-1, 2)
    if runs.size == 0 or np.max(runs[:, 1] - runs[:, 0]) < n // 5:
        return y[-n // 3:]
    a, b = runs[int(np.argmax(runs[:, 1] - runs[:, 0]))]
    return y[a:b]


def _fit_event(part: np.ndarray, s: DwellIdSettings, modes: ModalEstimate, reference: np.ndarray | None,
               background: np.ndarray) -> tuple[ModalEstimate | None, str]:
    """The variable-projection fit of one decay (from the SSI poles, then the model's for
    the heavily damped mode; both modes, then the least-damped alone), its stds raised
    by the background injection; or None and why."""
    rate = s.decay_rate_hz
    rates = modes.decay_rates
    starts = [modes.eigenvalues]
    if reference is not None and reference.size > 1 and modes.eigenvalues.size:
        starts.insert(0, np.array([modes.eigenvalues[np.argmin(rates)], reference[1]]))
    last = ""
    for init in starts:
        init = np.array([complex(-max(abs(v.real), 1e-3), abs(v.imag)) for v in np.atleast_1d(init)])
        for lam0 in (init, init[np.argsort(-init.real)][:1]):
            try:
                fit = identify_free_decay_checked(part, rate, lam0)
                fallback = s.decay_half_fallback and not np.all(np.isfinite(fit.decay_rate_std))
                if fallback:  # a half's two-pole fit failed: that half from the least-damped pole
                    fit = identify_free_decay_checked(part, rate, lam0, half_fallback=True)
                # its linear re-fit can fail where the checked fit did not (a sweep window
                # of seed 4 in docs/estimation.md "Slow sweeps" ended the whole analysis)
                return _calibrated(_with_background_std(fit, part, background, rate, s), fallback, s), ""
            except DataError as exc:
                last = str(exc)
    return None, last


def _calibrated(fit: ModalEstimate, fallback: bool, s: DwellIdSettings) -> ModalEstimate:
    """A decay fit's stds as calibrated on the tuning seeds (docs/estimation.md, "Free-decay
    stds: calibrated"): times s.decay_fallback_std_factor when a half was fitted from the
    least-damped pole alone, and the floors s.decay_heavy_min_rel_std on its other poles."""
    dstd, fstd = fit.decay_rate_std, fit.frequency_std_hz
    if fallback:
        dstd, fstd = dstd * s.decay_fallback_std_factor, fstd * s.decay_fallback_std_factor
    if fit.eigenvalues.size > 1:
        other = np.arange(fit.eigenvalues.size) != int(np.argmin(fit.decay_rates))
        rb, rf = s.decay_heavy_min_rel_std
        dstd = np.where(other, np.maximum(dstd, rb * np.abs(fit.decay_rates)), dstd)
        fstd = np.where(other, np.maximum(fstd, rf * fit.frequencies_hz), fstd)
    return replace(fit, decay_rate_std=dstd, frequency_std_hz=fstd, damping_std=dstd / np.abs(fit.eigenvalues))


def combine_events(fits: list[ModalEstimate], modes: ModalEstimate) -> tuple[ModalEstimate, float]:
    """The events' poles combined by inverse variance per mode of ``modes`` (matched as
    modal_id.combine_estimates does: relative pole distance < 0.3), and the largest
    Birge ratio sqrt(chi2 / dof) of the events about their mean (-; 1 with one event).

    Consistency check: where the events scatter more than their stds say (Birge ratio
    above 1), the combined std is multiplied by that ratio. A mode no event saw keeps
    the pole of ``modes`` with an infinite std (combine_estimates then ignores it)."""
    est, worst, _speeds = _combine_events(fits, modes, None)
    return est, worst


def _combine_events(fits: list[ModalEstimate], modes: ModalEstimate,
                    speeds: list[tuple[float, float]] | None
                    ) -> tuple[ModalEstimate, float, tuple[np.ndarray, np.ndarray]]:
    """``combine_events``, and per mode the speed (m/s) and spread of the combined pole from
    the events' ``speeds`` ((mean, std) per fit, m/s; NaN without), with the same weights."""
    lam = np.array(modes.eigenvalues, dtype=complex)
    dstd = np.full(lam.size, np.inf)
    fstd = np.full(lam.size, np.inf)
    u_out, sd_out = np.full(lam.size, np.nan), np.full(lam.size, np.nan)
    worst = 1.0
    for j in range(lam.size):
        re, wr, im, wi, us = [], [], [], [], []
        for i, f in enumerate(fits):
            d = np.abs(f.eigenvalues - lam[j]) / abs(lam[j])
            k = int(np.argmin(d))
            sb, fb = f.decay_rate_std[k], f.frequency_std_hz[k]
            if d[k] > 0.3 or not (np.isfinite(sb) and sb > 0 and np.isfinite(fb) and fb > 0):
                continue
            if _nearest(modes.eigenvalues, f.eigenvalues[k]) != j:
                continue  # that pole belongs to another mode (close modes: one pole, one mode)
            re.append(f.eigenvalues[k].real)
            wr.append(sb**-2)
            im.append(f.eigenvalues[k].imag)
            wi.append((2 * np.pi * fb) ** -2)
            us.append(speeds[i] if speeds is not None else (np.nan, np.nan))
        if not re:
            continue
        m_re, s_re, b_re = _weighted_mean(np.array(re), np.array(wr))
        m_im, s_im, b_im = _weighted_mean(np.array(im), np.array(wi))
        lam[j] = complex(m_re, m_im)
        dstd[j], fstd[j] = s_re, s_im / (2 * np.pi)
        worst = max(worst, b_re)
        u, sd = np.array(us, float).T
        u_out[j], sd_out[j] = _mixture(np.array(wr), u, sd)  # the decay rates' weights: what the speed moves
    est = replace(modes, eigenvalues=lam, frequencies_hz=lam.imag / (2 * np.pi),
                  damping_ratios=-lam.real / np.abs(lam), decay_rate_std=dstd, frequency_std_hz=fstd,
                  damping_std=dstd / np.abs(lam), method="free-decay", amplitude_dependence=(),
                  pluck_decay=None)
    if isinstance(est, DwellModes):  # modes carried the SSI's speeds: these are the events'
        est = replace(est, pole_speeds_mps=u_out, pole_speed_std_mps=sd_out)
    return est, worst, (u_out, sd_out)


def _nearest(poles: np.ndarray, lam: complex) -> int:
    """Index of the pole of ``poles`` nearest to ``lam`` by relative distance (as
    modal_id.combine_estimates matches)."""
    return int(np.argmin(np.abs(np.asarray(poles) - lam) / abs(lam)))


def paired_poles(decay: ModalEstimate, modes: ModalEstimate) -> ModalEstimate:
    """``decay`` with infinite stds on every pole that is not the mutual nearest of one
    pole of ``modes`` (each mode's nearest decay pole, and that pole's nearest mode), so
    modal_id.combine_estimates, which matches each decay pole to its nearest mode and
    skips poles with an infinite std, combines at most one decay pole into each mode.

    Why: bristol_model1's two modes are 12 % apart in frequency; a decay fit whose
    second pole is not the heavily damped mode (e.g. -0.18 + 16.0i 1/s where the truth
    is -2.8 + 17.1i) lay nearer the flutter mode than the pitch-like one, and both decay
    poles were combined into the flutter mode, counting the data twice (campaign report
    seed 1019 at 0.77 U_f: std 0.036 1/s from 0.121 and 0.102, z -6; 3 of 103 fits on
    tuning seeds 0-39)."""
    lam = np.asarray(decay.eigenvalues)
    keep = np.zeros(lam.size, bool)
    for j, mode in enumerate(np.asarray(modes.eigenvalues)):
        if lam.size:
            k = _nearest(lam, mode)
            keep[k] |= _nearest(modes.eigenvalues, lam[k]) == j
    if keep.all():
        return decay
    inf = np.where(keep, 1.0, np.inf)
    return replace(decay, decay_rate_std=decay.decay_rate_std * inf, frequency_std_hz=decay.frequency_std_hz * inf,
                   damping_std=decay.damping_std * inf)


def _weighted_mean(x: np.ndarray, w: np.ndarray) -> tuple[float, float, float]:
    """Inverse-variance mean of x (weights w = 1/std^2), its std scaled by the Birge
    ratio when the values scatter more than their stds, and that ratio (-)."""
    mean = float(np.sum(w * x) / np.sum(w))
    std = float(1 / np.sqrt(np.sum(w)))
    birge = float(np.sqrt(np.sum(w * (x - mean) ** 2) / (x.size - 1))) if x.size > 1 else 1.0
    return mean, std * max(birge, 1.0), birge


def fit_decay_events(y: np.ndarray, s: DwellIdSettings, modes: ModalEstimate, reference: np.ndarray | None
                     ) -> tuple[list[DecayEvent], list[ModalEstimate | None], str]:
    """The free decays of ``y`` ([h, alpha] at s.decay_rate_hz over the dwell;
    ``detect_decay_events``), each fitted over its own span (``_fit_event``: None where
    the fit failed), and the last failure's reason."""
    rate = s.decay_rate_hz
    if y.shape[0] < 4 * rate or y.shape[1] < 1:
        return [], [], ""
    rates = modes.decay_rates
    beta = float(np.min(rates[rates > 0])) if np.any(rates > 0) else 0.1
    n_cap = int(rate * min(max(4.0 / beta, 3.0), s.decay_max_s))
    period = _period_samples(modes, rate)
    events = detect_decay_events(y, rate, period, s, n_cap,
                                 ring_pole=_least_damped(modes) if s.decay_ring_test else None)
    background = _background(y, events, period)
    fits, last = [], ""
    for e in events:
        fit, why = _fit_event(y[_fitted_start(y, e, s, period):e.end], s, modes, reference, background)
        fits.append(fit)
        last = why or last
    return events, fits, last


def _least_damped(modes: ModalEstimate) -> complex | None:
    """The least-damped decaying pole of ``modes`` (1/s), None if none decays."""
    lam = np.asarray(modes.eigenvalues, complex)
    ok = np.isfinite(lam) & (lam.real < 0) & (lam.imag > 0)
    return complex(lam[ok][np.argmax(lam[ok].real)]) if ok.any() else None


def _fitted_start(y: np.ndarray, e: DecayEvent, s: DwellIdSettings, period: int) -> int:
    """First sample of event ``e`` the fit uses (``tail_start``; e.start unless s.decay_tail_ratio < 1)."""
    return tail_start(y[:, 0] - np.median(y[:, 0]), e.start, e.end, s.decay_tail_ratio, period,
                      int(s.decay_tail_min_s * s.decay_rate_hz))


def _shape_readings(y: np.ndarray, s: DwellIdSettings, events: list[DecayEvent], poles: np.ndarray,
                    background: np.ndarray, ssi: tuple) -> tuple:
    """Per pole of ``poles``: its shape alpha / h from every event of ``y`` ([h, alpha] at
    s.decay_rate_hz), the poles held fixed (mode_shape.decay_shape), combined over the
    events (mode_shape.combine_readings). Where no event gives one, and for every pole
    when ``y`` has no pitch and plunge pair or s.decay_shape_skip_s is negative (off), the
    SSI reading ``ssi`` (per pole, identify_ssi; None without) is kept."""
    if y.shape[1] != 2 or s.decay_shape_skip_s < 0:
        return tuple(ssi)
    out = []
    for k in range(np.size(poles)):
        got = []
        for e in events:
            try:
                got.append(decay_shape(y[e.start:e.end], s.decay_rate_hz, poles, k, background,
                                       skip_s=s.decay_shape_skip_s))
            except DataError:
                continue
        g = combine_readings(got)
        out.append(g if g is not None or k >= len(ssi) else ssi[k])  # SSI's reads the same mode
    return tuple(out)


def with_free_decay(y: np.ndarray, s: DwellIdSettings, modes: ModalEstimate,
                    reference: np.ndarray | None, speed: np.ndarray | None = None) -> tuple[ModalEstimate, str]:
    """``modes`` combined with the free decays found anywhere in ``y`` ([h, alpha] at
    s.decay_rate_hz over the dwell), and a note.

    Every event is fitted by damped sinusoids over its own span (``fit_decay_events``),
    the events are combined by inverse variance with a consistency check
    (``combine_events``), and the result with the SSI modes (modal_id.combine_estimates).
    The largest event gives the forecast's pluck envelope and the amplitude dependence.

    ``speed`` (m/s, one per row of ``y``) and ``modes`` a DwellModes (the SSI reading's
    speeds): the result is a DwellModes whose poles carry the speed they were read at, each
    event's the mean over the rows it was fitted on, combined as the poles were."""
    rate = s.decay_rate_hz
    events, fits, last = fit_decay_events(y, s, modes, reference)
    if not events:
        return modes, ""  # no hit: nothing rings above the stationary response
    big = max(range(len(events)), key=lambda i: events[i].peak_ratio)
    # the forecast's envelope, whether or not the damped-sinusoid fits converged
    stop = events[big + 1].start - _period_samples(modes, rate) if big + 1 < len(events) else y.shape[0]
    pluck, _ = measure_pluck_decay(y[:stop], rate, events[big].start, modes.frequencies_hz, modes.decay_rates)
    fitted = [i for i, f in enumerate(fits) if f is not None]
    if not fitted:
        return replace(modes, pluck_decay=pluck), f"free-decay fit failed ({len(events)} events): {last}"
    main = fits[big] if fits[big] is not None else fits[fitted[0]]
    # each event's speed: the mean (and spread) of the airspeed over the rows it was fitted on
    tracked = speed is not None and isinstance(modes, DwellModes) and len(speed) == y.shape[0]
    ev_speeds = None
    if tracked:
        period = _period_samples(modes, rate)
        fitted_rows = [speed[_fitted_start(y, events[i], s, period):events[i].end] for i in fitted]
        ev_speeds = [(float(np.mean(u)), float(np.std(u))) if u.size else (np.nan, np.nan) for u in fitted_rows]
    if len(fitted) == 1:
        decay, birge = fits[fitted[0]], 1.0
        n = decay.eigenvalues.size
        decay_speeds = (np.full(n, ev_speeds[0][0]), np.full(n, ev_speeds[0][1])) if tracked else None
    else:
        decay, birge, decay_speeds = _combine_events([fits[i] for i in fitted], modes, ev_speeds)
    combined, weight_ssi, source = combine_estimates_weighted(modes, paired_poles(decay, modes),
                                                              correlation=s.ssi_decay_correlation)
    combined = replace(combined, amplitude_dependence=main.amplitude_dependence, pluck_decay=pluck,
                       shape_readings=_shape_readings(y, s, events, combined.eigenvalues,
                                                      _background(y, events, _period_samples(modes, rate)),
                                                      tuple(modes.shape_readings)))
    if tracked:
        combined = at_speeds(combined, *_combined_speeds(modes, weight_ssi, source, decay_speeds))
    spans = ", ".join(f"{events[i].start / rate:.1f}-{events[i].end / rate:.1f} s" for i in fitted)
    note = f"free decay fitted over {spans}" if len(fitted) == 1 else \
        f"{len(fitted)} free decays fitted ({spans}; Birge ratio {birge:.2f})"
    return combined, note


def identify_dwell(y_id: np.ndarray, y_decay: np.ndarray | None, settings: DwellIdSettings | None = None,
                   reference: np.ndarray | None = None) -> tuple[ModalEstimate | None, str]:
    """Modes of one dwell (see the module docstring) and a note.

    Parameters
    ----------
    y_id : [h, alpha] at settings.rate_hz from settle_s after the dwell's start.
    y_decay : [h, alpha] at settings.decay_rate_hz from the dwell's start, or None.
    reference : the model's two poles at the dwell's speed (1/s), to pick the modes.
    """
    s = settings or DwellIdSettings()
    modes, note = identify_ssi(y_id, s, reference)
    if modes is not None and s.free_decay and y_decay is not None:
        modes, why = with_free_decay(y_decay, s, modes, reference)
        note = "; ".join(x for x in (note, why) if x)
    return modes, note
