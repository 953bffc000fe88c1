"""Modes of one constant-speed dwell: the identification ``analyse`` and the live
estimator share (pure numpy/scipy).

1. output-only SSI-cov (modal_id.identify_modes) on [h, alpha] bin-averaged to
   ``rate_hz`` from ``settle_s`` after the dwell's start; if two modes cannot be found,
   the least-damped one alone (the mode that flutters);
2. if the dwell starts with a pluck or hammer hit (the plunge in the first 2 s exceeds
   ``decay_min_ratio`` times the amplitude of the dwell's last third), the free decay
   is fitted by damped sinusoids (modal_id.identify_free_decay_checked, which also
   gives the decay's amplitude dependence) and combined with the SSI modes by inverse
   variance (modal_id.combine_estimates). With ``decay_tail_ratio`` < 1 the fit starts
   once the envelope has fallen below that fraction of the peak (off by default: see
   docs/estimation.md, "The low bias on bristol_model1").
"""
from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from aeroelastic_twin.errors import DataError, SolverError
from aeroelastic_twin.estimation.bifurcation_forecast import measure_pluck_decay
from aeroelastic_twin.estimation.modal_id import (
    ModalEstimate,
    ModalIdSettings,
    background_injection_std,
    combine_estimates,
    identify_free_decay_checked,
    identify_modes,
    resample_uniform,
)


@dataclass(frozen=True)
class DwellIdSettings:
    """Settings of the dwell identification (SI units).

    Attributes
    ----------
    rate_hz : SSI input rate (Hz). settle_s : skipped after the dwell's start (s).
    block_rows, n_segments : SSI-cov Toeplitz block rows and jackknife segments.
    free_decay : fit the free decay after a hit at the dwell's start.
    decay_rate_hz : rate of the decay fit (Hz). decay_min_ratio : hit detection ratio (-).
    decay_max_s : longest decay fitted (s).
    decay_tail_ratio : the decay fit starts once the envelope has fallen below this
        fraction of the hit's peak (-; 1 fits from the peak). A rig with nonlinear
        springs decays at an amplitude-dependent rate; the small-amplitude tail gives
        the linear mode's damping, which the model update and the damping
        extrapolation need.
    decay_tail_min_s : shortest tail fitted (s); a shorter one falls back to the peak.
    decay_background_draws : re-fits of the decay with windows of the dwell's stationary
        last third added (modal_id.background_injection_std); the fit's stds are raised to
        their spread (0: off). The turbulence-driven response is narrow-band at the mode's
        frequency, so the Gauss-Newton std alone was 4x too small on the campaign.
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
        return identify_modes(y, s.rate_hz, mset, reference=reference), ""
    except (DataError, SolverError, np.linalg.LinAlgError) as exc:
        # A heavily damped second mode may not be excited: keep the least-damped one.
        try:
            ref1 = None if reference is None else reference[np.argmin(-reference.real)][None]
            return (identify_modes(y, s.rate_hz, replace(mset, n_modes=1), reference=ref1),
                    f"one mode identified ({exc})")
        except (DataError, SolverError, np.linalg.LinAlgError) as exc1:
            return None, f"identification failed: {exc1}"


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
                         n_draws: int) -> ModalEstimate:
    """``fit`` with its decay-rate and frequency stds raised to those of re-fits against the
    measured background (modal_id.background_injection_std); unchanged when n_draws is 0."""
    if n_draws <= 0:
        return fit
    b_std, f_std = background_injection_std(fit, part, background, rate, n_draws)
    dstd = np.maximum(fit.decay_rate_std, b_std)
    fstd = np.maximum(fit.frequency_std_hz, f_std)
    lam = fit.eigenvalues
    return replace(fit, decay_rate_std=dstd, frequency_std_hz=fstd, damping_std=dstd / np.abs(lam))


def with_free_decay(y: np.ndarray, s: DwellIdSettings, modes: ModalEstimate,
                    reference: np.ndarray | None) -> tuple[ModalEstimate, str]:
    """``modes`` combined with the free-decay fit of ``y`` ([h, alpha] at s.decay_rate_hz
    from the dwell's start) when it starts with a hit; and a note."""
    rate = s.decay_rate_hz
    if y.shape[0] < 4 * rate or y.shape[1] < 1:
        return modes, ""
    h = y[:, 0]
    tail = h[-y.shape[0] // 3:]
    head = np.abs(h[: int(2 * rate)] - tail.mean())
    if head.max() < s.decay_min_ratio * np.sqrt(2) * tail.std():
        return modes, ""  # no hit: nothing rings above the stationary response
    k0 = int(np.argmax(head)) + 1
    # the forecast's envelope, whether or not the damped-sinusoid fit below converges
    pluck, _ = measure_pluck_decay(y, rate, k0, modes.frequencies_hz, modes.decay_rates)
    modes = replace(modes, pluck_decay=pluck)
    rates = modes.decay_rates
    beta = float(np.min(rates[rates > 0])) if np.any(rates > 0) else 0.1
    n = int(min(y.shape[0] - k0, rate * min(max(4.0 / beta, 3.0), s.decay_max_s)))
    k1 = tail_start(h - tail.mean(), k0, k0 + n, s.decay_tail_ratio,
                    _period_samples(modes, rate), int(s.decay_tail_min_s * rate))
    part = y[k1:k0 + n]
    n = part.shape[0]
    starts = [modes.eigenvalues]
    if reference is not None and reference.size > 1 and modes.eigenvalues.size:
        starts.insert(0, np.array([modes.eigenvalues[np.argmin(rates)], reference[1]]))
    last = ""
    for init in starts:
        init = np.array([complex(-max(abs(v.real), 1e-3), abs(v.imag)) for v in np.atleast_1d(init)])
        for lam0 in (init, init[np.argsort(-init.real)][:1]):
            try:
                fit = identify_free_decay_checked(part, rate, lam0)
            except DataError as exc:
                last = str(exc)
                continue
            fit = _with_background_std(fit, part, y[-y.shape[0] // 3:], rate, s.decay_background_draws)
            combined = replace(combine_estimates(modes, fit), amplitude_dependence=fit.amplitude_dependence,
                               pluck_decay=pluck)
            return combined, f"free decay fitted over {n / rate:.1f} s"
    return modes, f"free-decay fit failed: {last}"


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


def clearly_damped(modes: ModalEstimate, min_damping: float) -> bool:
    """The least-damped identified mode decays: damping ratio above ``min_damping`` (-)
    and above 1.5 standard deviations (a limit cycle identifies as ~0 with a tiny std).
    Tells the turbulence-driven response of a stable mode from an LCO."""
    if modes.damping_ratios.size == 0:
        return False
    j = int(np.argmin(modes.damping_ratios))
    z, zs = float(modes.damping_ratios[j]), float(modes.damping_std[j])
    return z > min_damping and (not np.isfinite(zs) or z > 1.5 * zs)
