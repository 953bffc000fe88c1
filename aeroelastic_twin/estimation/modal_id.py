"""Output-only modal identification: covariance-driven stochastic subspace identification.

Method: covariance-driven SSI (SSI-cov), B. Peeters and G. De Roeck, "Reference-based
stochastic subspace identification for output-only modal analysis", Mechanical Systems
and Signal Processing 13(6):855-878, 1999. The output covariances R_k = E[y_{t+k} y_t^T]
(k >= 1) of a linear system are R_k = C A^(k-1) G, for turbulence-excited (stationary)
response and equally for a free decay (the sum over a decaying record has the same
form), so one algorithm serves both a pluck and tunnel turbulence:

1. block Toeplitz matrix T of R_1 .. R_(2i-1), SVD T = U S V^T;
2. observability matrix O = U_n S_n^(1/2) for model order n; C = first block row of O,
   A = pinv(O_up) O_down (shift invariance);
3. eigenvalues mu of A give continuous-time poles lambda = ln(mu) / dt (1/s), with
   frequency |Im lambda| / 2 pi (Hz) and damping ratio -Re lambda / |lambda|.

Physical poles are separated from noise poles with a stabilisation check over several
model orders (or, when the caller knows roughly where the modes are, by nearest
reference eigenvalue). Uncertainty is the delete-one-segment jackknife of the whole
estimate (B. Efron, "The jackknife, the bootstrap and other resampling plans", SIAM 1982):
the record is cut into segments, covariance sums are kept per segment, and the
identification is repeated with each segment left out.

The aeroelastic modes identified here are the two oscillatory poles of B(U) (plunge-
and pitch-like); the real aerodynamic lag poles are ignored by construction.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import scipy.linalg

from aeroelastic_twin.errors import DataError, ParameterError


@dataclass(frozen=True)
class ModalIdSettings:
    """Settings of the SSI-cov identification.

    Attributes
    ----------
    block_rows : i, number of block rows of the Toeplitz matrix (lags 1 .. 2i-1 used).
    orders : model orders (state dimension) tried in the stabilisation check.
    n_modes : oscillatory modes reported (2 for the pitch-plunge section).
    f_min_hz, f_max_hz : frequency band of admissible poles (Hz); f_max_hz None = 0.45 fs.
    max_damping : admissible damping ratios are in (-max_damping, max_damping).
    n_segments : segments of the jackknife uncertainty estimate (>= 3; 0 disables it).
    skip_lags : the Toeplitz matrix starts at lag 1 + skip_lags (R_k = C A^(k-1) G holds at
        every lag, so the modes are unchanged). A coloured input's short correlation shows
        in the short lags; skipping them did not reduce the flutter mode's bias under
        Dryden gusts (docs/estimation.md "SSI under turbulence"), so 0.
    """

    block_rows: int = 30
    orders: tuple[int, ...] = (8, 10, 12, 14, 16)
    n_modes: int = 2
    f_min_hz: float = 0.3
    f_max_hz: float | None = None
    max_damping: float = 0.8
    n_segments: int = 8
    skip_lags: int = 0

    def __post_init__(self) -> None:
        if not isinstance(self.block_rows, int) or self.block_rows < 2:
            raise ParameterError(f"block_rows = {self.block_rows!r}: must be an integer >= 2.")
        if len(self.orders) == 0 or any((not isinstance(n, int)) or n < 2 for n in self.orders):
            raise ParameterError(f"orders = {self.orders!r}: must be integers >= 2 (states).")
        if not isinstance(self.n_modes, int) or self.n_modes < 1:
            raise ParameterError(f"n_modes = {self.n_modes!r}: must be a positive integer.")
        if min(self.orders) < 2 * self.n_modes:
            raise ParameterError(f"orders = {self.orders!r}: each must be >= 2 n_modes = "
                                 f"{2 * self.n_modes} states.")
        if not (np.isfinite(self.f_min_hz) and self.f_min_hz >= 0):
            raise ParameterError(f"f_min_hz = {self.f_min_hz!r} Hz: must be finite and >= 0.")
        if self.f_max_hz is not None and not (np.isfinite(self.f_max_hz)
                                              and self.f_max_hz > self.f_min_hz):
            raise ParameterError(f"f_max_hz = {self.f_max_hz!r} Hz: must exceed f_min_hz.")
        if not (0 < self.max_damping <= 1):
            raise ParameterError(f"max_damping = {self.max_damping!r}: must be in (0, 1].")
        if not isinstance(self.n_segments, int) or (self.n_segments != 0 and self.n_segments < 3):
            raise ParameterError(f"n_segments = {self.n_segments!r}: must be 0 or an integer >= 3.")
        if isinstance(self.skip_lags, bool) or not isinstance(self.skip_lags, int) or self.skip_lags < 0:
            raise ParameterError(f"skip_lags = {self.skip_lags!r} samples: must be an integer >= 0.")


@dataclass(frozen=True)
class ModalEstimate:
    """Identified oscillatory modes, ordered by frequency (lower first).

    Attributes
    ----------
    eigenvalues : (n_modes,) complex continuous-time poles (1/s), Im > 0.
    frequencies_hz : damped frequencies |Im lambda| / 2 pi (Hz).
    damping_ratios : -Re lambda / |lambda| (-); negative means growing.
    frequency_std_hz, damping_std : jackknife standard deviations (NaN if not computed).
    decay_rate_std : standard deviation of -Re lambda (1/s).
    mode_shapes : (n_outputs, n_modes) complex, output-normalised (largest entry 1).
    stability : (n_modes,) fraction of the orders in which each mode was found.
    sample_rate_hz : rate of the analysed samples (Hz). duration_s : record length (s).
    """

    eigenvalues: np.ndarray
    frequencies_hz: np.ndarray
    damping_ratios: np.ndarray
    frequency_std_hz: np.ndarray
    damping_std: np.ndarray
    decay_rate_std: np.ndarray
    mode_shapes: np.ndarray
    stability: np.ndarray
    sample_rate_hz: float
    duration_s: float
    method: str = "ssi-cov"
    jackknife_eigenvalues: np.ndarray = field(default_factory=lambda: np.empty((0, 0), complex))
    #: free decays only: decay rate (1/s) and frequency (Hz) of the least-damped mode
    #: fitted on the early (larger) and late (smaller amplitude) halves of the decay,
    #: with that mode's pitch and plunge amplitudes at each half's middle (rad, m).
    amplitude_dependence: tuple = ()
    #: the pluck's flutter-mode pitch envelope (bifurcation_forecast.PluckDecay) or None
    pluck_decay: object = None
    #: dwell identification: per mode a mode_shape.ShapeReading (alpha / h from the dwell's
    #: free decays, else from SSI: dwell_id.identify_ssi, with_free_decay) or None
    shape_readings: tuple = ()
    #: SSI only: (l,) std of each channel the record was scaled by (units of the channel)
    #: and (segments, l, n_modes) the jackknife's mode shapes (NaN where a segment failed),
    #: so that shapes can be read in the channels' units with a spread
    channel_scale: np.ndarray = field(default_factory=lambda: np.zeros(0))
    jackknife_shapes: np.ndarray = field(default_factory=lambda: np.empty((0, 0, 0), complex))

    @property
    def decay_rates(self) -> np.ndarray:
        """-Re lambda (1/s), positive when the mode decays."""
        return -self.eigenvalues.real

    def to_dict(self) -> dict:
        return {
            "method": self.method,
            "frequencies_hz": self.frequencies_hz.tolist(),
            "damping_ratios": self.damping_ratios.tolist(),
            "frequency_std_hz": self.frequency_std_hz.tolist(),
            "damping_std": self.damping_std.tolist(),
            "eigenvalues_per_s": [[complex(v).real, complex(v).imag] for v in self.eigenvalues],
            "stability": self.stability.tolist(),
            "sample_rate_hz": self.sample_rate_hz,
            "duration_s": self.duration_s,
        }


# -- covariances ----------------------------------------------------------------------
def covariance_sums(y: np.ndarray, max_lag: int, n_segments: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """Per-segment sums S[s, k] = sum_{t in segment s} y_{t+k} y_t^T, k = 0 .. max_lag.

    ``y`` is (N, l), zero-mean. Only start indices t < N - max_lag are used, the same
    set for every lag: then the sums are exactly C A^k G for a free decay as well as for
    stationary response (a lag-dependent count, as in the usual unbiased estimator,
    would bend a decay's covariance and bias its damping by about 1/record length).
    Segment s owns a contiguous part of the start indices (t + k may run into the next
    segment), so summing over segments gives the full-record sum. Returns
    (S (n_seg, max_lag+1, l, l), counts (n_seg,)).
    """
    N, n_out = y.shape
    n_start = N - max_lag
    edges = np.linspace(0, n_start, n_segments + 1).astype(int)
    # lagged[t, p, k] = y_p[t + k]: a view, no copy
    lagged = np.lib.stride_tricks.sliding_window_view(y, max_lag + 1, axis=0)
    S = np.empty((n_segments, max_lag + 1, n_out, n_out))
    for s in range(n_segments):
        a, b = edges[s], edges[s + 1]
        S[s] = np.einsum("tpk,tq->kpq", lagged[a:b], y[a:b], optimize=True)
    return S, np.diff(edges).astype(float)


def _toeplitz(R: np.ndarray, i: int, skip: int = 0) -> np.ndarray:
    """Block Toeplitz of R_(1+skip)..R_(2i-1+skip): block (r, c) = R_(i + r - c + skip)."""
    n_out = R.shape[1]  # outputs per block
    T = np.empty((i * n_out, i * n_out))
    for r in range(i):
        for c in range(i):
            T[r * n_out:(r + 1) * n_out, c * n_out:(c + 1) * n_out] = R[i + r - c + skip]
    return T


def _poles_all_orders(R: np.ndarray, i: int, orders: tuple[int, ...], dt: float, skip: int = 0):
    """Continuous poles and output mode shapes for every order, from one SVD."""
    n_out = R.shape[1]  # outputs per block
    T = _toeplitz(R, i, skip)
    # gesvd: much faster than numpy's gesdd on small matrices when BLAS threads compete
    U, s, Vt = scipy.linalg.svd(T, full_matrices=False, lapack_driver="gesvd", check_finite=False)
    out = []
    for n in orders:
        n = min(n, i * n_out - n_out)
        obs = U[:, :n] * np.sqrt(s[:n])
        A = np.linalg.lstsq(obs[:-n_out], obs[n_out:], rcond=None)[0]
        C = obs[:n_out]
        # the last block column of the controllability factor S^1/2 V^T is G (T = O Ctrl)
        G = (np.sqrt(s[:n])[:, None] * Vt[:n])[:, -n_out:]
        mu, psi = np.linalg.eig(A)
        with np.errstate(divide="ignore", invalid="ignore"):
            lam = np.log(mu.astype(complex)) / dt
        shapes = C @ psi
        try:
            gm = np.linalg.solve(psi, G)
        except np.linalg.LinAlgError:
            gm = np.linalg.lstsq(psi, G, rcond=None)[0]
        # modal contribution to R_1 = sum_j (C psi_j)(psi^-1 G)_j: how much of the
        # measured response a pole explains (noise and harmonic poles explain little)
        contribution = np.linalg.norm(shapes, axis=0) * np.linalg.norm(gm, axis=1)
        out.append((lam, shapes, contribution))
    return out


def _admissible(lam: np.ndarray, f_min: float, f_max: float, max_zeta: float) -> np.ndarray:
    f = lam.imag / (2 * np.pi)
    zeta = -lam.real / np.abs(lam)
    return np.isfinite(lam) & (f > f_min) & (f < f_max) & (np.abs(zeta) < max_zeta)


def _is_harmonic(lam: np.ndarray, base: np.ndarray, tol: float = 0.02) -> bool:
    """True if pole ``lam`` sits at 2 or 3 times the frequency of ``base`` (within tol):
    a harmonic of a nonlinear response (quadratic/cubic spring), not a mode."""
    f, f0 = abs(lam.imag), abs(base.imag)
    return bool(any(abs(f - k * f0) < tol * k * f0 for k in (2, 3)))


def _log_distance(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Relative pole distance |a - b| / |b| (dimensionless), broadcast."""
    return np.abs(a - b) / np.abs(b)


def _select(pole_sets, settings: ModalIdSettings, f_max: float,
            reference: np.ndarray | None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Pick n_modes physical poles: median over orders of the matched poles.

    Returns (eigenvalues, shapes, stability fraction), eigenvalues sorted by frequency.
    """
    cand, contrib = [], []
    for lam, shapes, c in pole_sets:
        ok = _admissible(lam, settings.f_min_hz, f_max, settings.max_damping)
        cand.append((lam[ok], shapes[:, ok]))
        contrib.append(c[ok])
    n_orders = len(cand)
    if reference is not None:
        anchors = np.asarray(reference, dtype=complex)
    else:
        # Stabilisation: poles of the highest order that recur (within 2 % in pole
        # distance) at most other orders are physical; rank by recurrence, then by
        # modal contribution (lightly damped tones of the sensors or harmonics of the
        # nonlinear response recur too, but explain little of the response).
        top = cand[-1][0]
        if top.size == 0:
            raise DataError("no admissible oscillatory poles found: record too short or no response.")
        score = np.zeros(top.size)
        for lam_o, _ in cand:
            if lam_o.size:
                score += (_log_distance(lam_o[None, :], top[:, None]).min(axis=1) < 0.02)
        order = np.lexsort((-contrib[-1], -np.minimum(score, 0.6 * n_orders)))
        anchors = []
        for k in order:  # skip near-duplicates and harmonics of an anchor already taken
            if all(_log_distance(top[k], a) > 0.05 and not _is_harmonic(top[k], a) for a in anchors):
                anchors.append(top[k])
            if len(anchors) == settings.n_modes:
                break
        anchors = np.array(anchors, dtype=complex)
    picked = np.full((n_orders, anchors.size), np.nan + 0j)
    shapes = np.full((pole_sets[0][1].shape[0], anchors.size), np.nan + 0j)
    tol = 0.3 if reference is not None else 0.05  # relative pole distance of a match
    for o, (lam_o, sh_o) in enumerate(cand):
        if lam_o.size == 0:
            continue
        d = _log_distance(lam_o[None, :], anchors[:, None])  # (anchor, pole)
        for a in range(anchors.size):
            j = int(np.argmin(d[a]))
            if d[a, j] < tol:
                picked[o, a] = lam_o[j]
                shapes[:, a] = sh_o[:, j]  # the highest order found wins
    found = np.isfinite(picked)
    stability = found.mean(axis=0)
    if np.any(stability == 0):
        raise DataError("a mode was not found at any model order: record too short, "
                        "too noisy, or the mode is not excited.")
    lam = np.array([np.median(picked[found[:, a], a].real) + 1j * np.median(picked[found[:, a], a].imag)
                    for a in range(anchors.size)])
    order = np.argsort(lam.imag)
    shapes = shapes[:, order]
    if shapes.size:
        mags = np.where(np.isfinite(shapes), np.abs(shapes), -1.0)
        shapes = shapes / shapes[np.argmax(mags, axis=0), np.arange(shapes.shape[1])]
    return lam[order], shapes, stability[order]


def identify_modes(y: np.ndarray, sample_rate_hz: float, settings: ModalIdSettings | None = None,
                   reference: np.ndarray | None = None) -> ModalEstimate:
    """Identify the oscillatory modes of an output-only record by SSI-cov.

    Parameters
    ----------
    y : (N,) or (N, l) outputs (any units; each channel is centred and scaled to unit
        variance first), uniformly sampled, no NaN.
    sample_rate_hz : sampling rate of ``y`` (Hz).
    settings : ModalIdSettings; defaults if None.
    reference : optional (n_modes,) complex poles (1/s), e.g. the model's eigenvalues at
        the current speed, used only to pick which identified poles are the modes.

    Returns
    -------
    ModalEstimate, with jackknife standard deviations when settings.n_segments >= 3.
    """
    settings = settings or ModalIdSettings()
    y = np.asarray(y, dtype=float)
    if y.ndim == 1:
        y = y[:, None]
    if y.ndim != 2 or y.shape[0] < 8 * settings.block_rows + settings.skip_lags:
        raise DataError(f"record of shape {y.shape}: need at least {8 * settings.block_rows + settings.skip_lags} "
                        f"samples of (N, channels) for block_rows = {settings.block_rows}.")
    if not np.all(np.isfinite(y)):
        raise DataError("record contains NaN or infinite samples; drop them first.")
    if not (np.isfinite(sample_rate_hz) and sample_rate_hz > 0):
        raise ParameterError(f"sample_rate_hz = {sample_rate_hz!r} Hz: must be positive.")
    if reference is not None and np.size(reference) != settings.n_modes:
        raise ParameterError(f"reference has {np.size(reference)} poles; n_modes = {settings.n_modes}.")
    y = y - y.mean(axis=0)
    std = y.std(axis=0)
    if np.any(std == 0):
        raise DataError("a channel is constant: no response to identify.")
    y = y / std
    dt = 1.0 / sample_rate_hz
    f_max = settings.f_max_hz if settings.f_max_hz is not None else 0.45 * sample_rate_hz
    i = settings.block_rows
    n_seg = max(settings.n_segments, 1)
    skip = settings.skip_lags
    S, counts = covariance_sums(y, 2 * i + skip, n_seg)
    total = S.sum(axis=0)
    cnt = counts.sum()
    R = total / cnt
    lam, shapes, stability = _select(_poles_all_orders(R, i, settings.orders, dt, skip), settings, f_max,
                                     reference)
    nan = np.full(lam.size, np.nan)
    f_std, z_std, s_std = nan.copy(), nan.copy(), nan.copy()
    jack = np.empty((0, lam.size), complex)
    jack_shapes = np.empty((0, y.shape[1], lam.size), complex)
    if settings.n_segments >= 3:
        jack = np.full((n_seg, lam.size), np.nan + 0j)
        jack_shapes = np.full((n_seg, y.shape[1], lam.size), np.nan + 0j)
        for s in range(n_seg):
            R_s = (total - S[s]) / (cnt - counts[s])
            try:
                lam_s, shapes_s, _ = _select(_poles_all_orders(R_s, i, settings.orders, dt, skip), settings,
                                             f_max, lam)
            except DataError:
                continue
            jack[s] = lam_s
            jack_shapes[s] = shapes_s
        ok = np.all(np.isfinite(jack), axis=1)
        if ok.sum() >= 3:
            J = jack[ok]
            n = J.shape[0]
            fz = np.abs(J.imag) / (2 * np.pi)
            zz = -J.real / np.abs(J)
            f_std = np.sqrt((n - 1) / n * ((fz - fz.mean(0)) ** 2).sum(0))
            z_std = np.sqrt((n - 1) / n * ((zz - zz.mean(0)) ** 2).sum(0))
            s_std = np.sqrt((n - 1) / n * ((J.real - J.real.mean(0)) ** 2).sum(0))
    return ModalEstimate(
        eigenvalues=lam,
        frequencies_hz=np.abs(lam.imag) / (2 * np.pi),
        damping_ratios=-lam.real / np.abs(lam),
        frequency_std_hz=f_std,
        damping_std=z_std,
        decay_rate_std=s_std,
        mode_shapes=shapes,
        stability=stability,
        sample_rate_hz=float(sample_rate_hz),
        duration_s=y.shape[0] / sample_rate_hz,
        jackknife_eigenvalues=jack,
        channel_scale=std,
        jackknife_shapes=jack_shapes,
    )


def resample_uniform(t: np.ndarray, x: np.ndarray, t0: float, rate_hz: float, n: int) -> np.ndarray:
    """Bin-average samples (t, x) onto n bins of width 1/rate_hz starting at t0.

    Averaging is a boxcar anti-alias filter (an FIR filter: it adds no poles, so the
    identified modes are unchanged). Empty bins are filled by linear interpolation;
    bins beyond the data hold NaN.
    """
    t = np.asarray(t, dtype=float)
    x = np.asarray(x, dtype=float)
    k = np.floor((t - t0) * rate_hz).astype(np.int64)
    ok = (k >= 0) & (k < n) & np.isfinite(x)
    k, xs = k[ok], x[ok]
    num = np.bincount(k, weights=xs, minlength=n)
    den = np.bincount(k, minlength=n).astype(float)
    out = np.full(n, np.nan)
    have = den > 0
    out[have] = num[have] / den[have]
    if have.sum() >= 2 and not have.all():
        idx = np.arange(n)
        first, last = idx[have][0], idx[have][-1]
        inner = (~have) & (idx > first) & (idx < last)
        out[inner] = np.interp(idx[inner], idx[have], out[have])
    return out


# -- free decays -------------------------------------------------------------------------
def _decay_basis(t: np.ndarray, lam: np.ndarray) -> np.ndarray:
    """Columns e^{Re lam t} cos(Im lam t), e^{Re lam t} sin(...) per pole, and a constant."""
    cols = [np.ones_like(t)]
    for l_ in lam:
        e = np.exp(l_.real * t)
        cols += [e * np.cos(l_.imag * t), e * np.sin(l_.imag * t)]
    return np.column_stack(cols)


def _residual_autocorrelation(r: np.ndarray, n_channels: int, max_lag: int) -> np.ndarray:
    """Autocorrelation rho_0..rho_max_lag (-) of the fit's residuals, averaged over the
    channels (``r`` holds them one after another); by FFT, zero-padded (no wrap-around)."""
    R = r.reshape(n_channels, -1)
    R = R - R.mean(axis=1, keepdims=True)
    n = R.shape[1]
    spec = np.fft.rfft(R, 2 * n, axis=1)
    acov = np.fft.irfft(np.abs(spec) ** 2, 2 * n, axis=1)[:, : max_lag + 1]
    var = acov[:, :1]
    ok = var[:, 0] > 0
    if not ok.any():
        return np.r_[1.0, np.zeros(max_lag)]
    return (acov[ok] / var[ok]).mean(axis=0)


def _spectral_inflation(r: np.ndarray, n_channels: int, omegas: np.ndarray, dt: float) -> np.ndarray:
    """Per pole: the residuals' power spectral density at the pole's frequency over that
    of white noise of the same variance (-, at least 1).

    The Gauss-Newton covariance assumes white residuals. A damped sinusoid fitted in
    coloured residuals (the turbulence-driven response after a pluck is narrow-band,
    at the mode's own frequency) has its parameter variances scaled by S(omega) / S_white
    instead, the residuals' normalised PSD at omega (a regression on a sinusoid sees the
    noise through its spectrum there). Estimated by 1 + 2 sum_k w_k rho_k cos(omega k dt)
    with a Bartlett lag window w_k over a quarter of the record.
    """
    n = r.size // n_channels
    m = max(n // 4, 1)
    rho = _residual_autocorrelation(r, n_channels, m)
    k = np.arange(1, m + 1)
    w = 1.0 - k / (m + 1.0)
    f = 1.0 + 2.0 * np.cos(np.outer(np.abs(omegas), k * dt)) @ (w * rho[1:])
    return np.maximum(f, 1.0)


def _free_decay_input(y: np.ndarray, initial: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The outputs as (N, l) floats and the starting poles (1/s); DataError when unusable."""
    y = np.asarray(y, dtype=float)
    if y.ndim == 1:
        y = y[:, None]
    lam0 = np.atleast_1d(np.asarray(initial, dtype=complex))
    if y.shape[0] < 50 or not np.all(np.isfinite(y)):
        raise DataError(f"free decay of shape {y.shape}: need >= 50 finite samples.")
    if lam0.size == 0 or not np.all(np.isfinite(lam0)) or np.any(lam0.real >= 0) or np.any(lam0.imag <= 0):
        raise DataError("free decay: starting poles must be finite, decaying, with Im > 0.")
    return y, lam0


def _poles_of(p: np.ndarray) -> np.ndarray:
    """Poles (1/s) from the fit's unknowns (log decay rate, frequency rad/s) per pole."""
    # decay rates kept within e^-12 .. e^8 1/s: the trial steps must not overflow
    return -np.exp(np.clip(p[0::2], -12.0, 8.0)) + 1j * p[1::2]


def _fit_decay_poles(t: np.ndarray, y: np.ndarray, lam0: np.ndarray):
    """Variable-projection Levenberg-Marquardt fit of the poles to the scaled outputs."""
    from scipy.optimize import least_squares

    def residuals(p: np.ndarray) -> np.ndarray:
        B = _decay_basis(t, _poles_of(p))
        coef = np.linalg.lstsq(B, y, rcond=None)[0]
        return (B @ coef - y).ravel(order="F")

    p0 = np.column_stack([np.log(-lam0.real), lam0.imag]).ravel()
    try:
        return least_squares(residuals, p0, method="lm", x_scale=np.abs(p0) + 1e-3)
    except (ValueError, np.linalg.LinAlgError) as exc:
        raise DataError(f"free-decay fit failed: {exc}") from exc


def _pole_std(sol, lam: np.ndarray, n_samples: int, n_channels: int, dt: float):
    """Standard deviations of the decay rates (1/s), frequencies (Hz) and damping
    ratios (-) from the Gauss-Newton covariance, scaled by the residual variance and, per
    pole, by the residuals' spectral density at its frequency (_spectral_inflation)."""
    r = sol.fun
    dof = max(r.size - sol.x.size - n_channels * (1 + 2 * lam.size), 1)
    s2 = float(r @ r) / dof
    g = np.sqrt(np.repeat(_spectral_inflation(r, n_channels, lam.imag, dt), 2))
    try:
        cov = np.linalg.inv(sol.jac.T @ sol.jac) * s2 * np.outer(g, g)
    except np.linalg.LinAlgError as exc:
        raise DataError(f"free-decay fit: singular Jacobian ({exc})") from exc
    sd = np.sqrt(np.abs(np.diag(cov)))
    sig_logsig, sig_w = sd[0::2], sd[1::2]
    decay_std = np.abs(lam.real) * sig_logsig
    f_std = sig_w / (2 * np.pi)
    # zeta = sigma / |lambda|: first-order propagation, sigma and omega independent
    mag = np.abs(lam)
    z_std = np.hypot(decay_std * lam.imag**2 / mag**3, sig_w * lam.real * lam.imag / mag**3)
    return decay_std, f_std, z_std


def _decay_mode_shapes(t: np.ndarray, y: np.ndarray, lam: np.ndarray, scale: np.ndarray) -> np.ndarray:
    """(l, k) complex mode shapes in the outputs' units: the amplitudes a - i b."""
    B = _decay_basis(t, lam)
    coef = np.linalg.lstsq(B, y, rcond=None)[0]
    return np.array([[coef[1 + 2 * k, c] - 1j * coef[2 + 2 * k, c] for k in range(lam.size)]
                     for c in range(y.shape[1])]) * scale[:, None]


def identify_free_decay(y: np.ndarray, sample_rate_hz: float, initial: np.ndarray) -> ModalEstimate:
    """Modes of a free decay (after a pluck or hammer hit) by a damped-sinusoid fit.

    Every channel of ``y`` (N, l) is modelled as a constant plus, per pole lambda_k,
    e^{Re lambda_k t} (a cos(Im lambda_k t) + b sin(Im lambda_k t)); the poles are
    shared by the channels, the amplitudes are solved linearly inside the nonlinear fit
    of the poles (variable projection, G. H. Golub and V. Pereyra, SIAM J. Numer. Anal.
    10:413, 1973). Unlike output-only SSI on a whole dwell, this sees a heavily damped
    mode during the fraction of a second it rings after the hit.

    Parameters
    ----------
    y : (N, l) outputs from the release on (any units; each channel scaled to unit RMS).
    sample_rate_hz : rate of ``y`` (Hz).
    initial : (k,) starting poles (1/s, Im > 0), e.g. from SSI or the model.

    Returns
    -------
    ModalEstimate (method 'free-decay'); standard deviations from the Gauss-Newton
    covariance, scaled by the residual variance and by the residuals' correlation.
    """
    y, lam0 = _free_decay_input(y, initial)
    scale = y.std(axis=0)
    if np.any(scale == 0):
        raise DataError("free decay: a channel is constant.")
    y = y / scale
    t = np.arange(y.shape[0]) / sample_rate_hz
    sol = _fit_decay_poles(t, y, lam0)
    lam = _poles_of(sol.x)
    decay_std, f_std, z_std = _pole_std(sol, lam, y.shape[0], y.shape[1], 1.0 / sample_rate_hz)
    ok = np.isfinite(lam) & (lam.real < 0) & (lam.imag > 0)
    if not np.all(ok) or not sol.success:
        raise DataError("free-decay fit did not converge to decaying oscillatory poles.")
    order = np.argsort(lam.imag)
    shapes = _decay_mode_shapes(t, y, lam, scale)
    return ModalEstimate(
        eigenvalues=lam[order], frequencies_hz=lam.imag[order] / (2 * np.pi),
        damping_ratios=(-lam.real / np.abs(lam))[order], frequency_std_hz=f_std[order],
        damping_std=z_std[order], decay_rate_std=decay_std[order], mode_shapes=shapes[:, order],
        stability=np.ones(lam.size), sample_rate_hz=float(sample_rate_hz),
        duration_s=y.shape[0] / sample_rate_hz, method="free-decay")


def decay_fit_response(y: np.ndarray, sample_rate_hz: float, lam: np.ndarray) -> np.ndarray:
    """The least-squares fit to ``y`` (N, l) of a constant plus damped sinusoids at the
    poles ``lam`` (1/s) from its first sample, per channel (units of y)."""
    y = np.asarray(y, dtype=float).reshape(len(y), -1)
    B = _decay_basis(np.arange(y.shape[0]) / sample_rate_hz, np.atleast_1d(np.asarray(lam, complex)))
    return B @ np.linalg.lstsq(B, y, rcond=None)[0]


def _correlated_mean(xa: float, sa: float, xb: float, sb: float, rho: float) -> tuple[float, float, float]:
    """Minimum-variance mean of two estimates with stds sa, sb and error correlation rho
    (-), its std and the weight of a in it; the smaller-std estimate alone where rho makes a
    weight negative (rho >= the ratio of the stds: the other adds nothing)."""
    cov = rho * sa * sb
    den = sa**2 + sb**2 - 2 * cov
    wa, wb = sb**2 - cov, sa**2 - cov
    if wa <= 0 or wb <= 0 or den <= 0:
        return (xa, sa, 1.0) if sa <= sb else (xb, sb, 0.0)
    return (wa * xa + wb * xb) / den, float(np.sqrt(sa**2 * sb**2 * (1 - rho**2) / den)), float(wa / den)


def combine_estimates(a: ModalEstimate, b: ModalEstimate, max_sigma: float = 3.0,
                      correlation: float = 0.0) -> ModalEstimate:
    """Inverse-variance combination of two estimates of the same modes, mode by mode.

    A mode of ``b`` is matched to the nearest of ``a`` (relative pole distance < 0.3);
    where the two disagree by more than ``max_sigma`` combined standard deviations the
    one with the smaller std is kept alone. Unmatched modes of ``a`` are kept as they are.
    ``correlation`` (-, in [0, 1)): the correlation of the two estimates' errors (SSI and
    a free decay of the same record see the same background); 0 is independent.
    """
    return combine_estimates_weighted(a, b, max_sigma, correlation)[0]


def combine_estimates_weighted(a: ModalEstimate, b: ModalEstimate, max_sigma: float = 3.0,
                               correlation: float = 0.0) -> tuple[ModalEstimate, np.ndarray, np.ndarray]:
    """:func:`combine_estimates`, and per mode of the result the weight of ``a``'s decay
    rate in it (1: a alone, 0: b alone) and the index of the pole of ``b`` combined into it
    (-1: none), so that a quantity carried by the readings (their speed) is combined alike."""
    if not (0.0 <= correlation < 1.0):
        raise ParameterError(f"correlation = {correlation!r}: must be in [0, 1).")
    lam, dstd, fstd, zstd = (np.array(x, dtype=v) for x, v in
                             ((a.eigenvalues, complex), (a.decay_rate_std, float),
                              (a.frequency_std_hz, float), (a.damping_std, float)))
    methods = [a.method] * lam.size
    weight_a, source_b = np.ones(lam.size), np.full(lam.size, -1)
    for k in range(b.eigenvalues.size):
        lb = b.eigenvalues[k]
        d = np.abs(lam - lb) / np.abs(lb)
        j = int(np.argmin(d))
        if d[j] > 0.3:
            continue
        sa, sb = dstd[j], b.decay_rate_std[k]
        fa, fb = fstd[j], b.frequency_std_hz[k]
        if not (np.isfinite(sa) and sa > 0 and np.isfinite(fa) and fa > 0):
            sa, fa = np.inf, np.inf
        if not (np.isfinite(sb) and sb > 0 and np.isfinite(fb) and fb > 0):
            continue
        sa0 = sa if np.isfinite(sa) else 0.0
        # the difference of correlated estimates scatters less than the hypot of their stds
        agree = abs(lam[j].real - lb.real) <= max_sigma * np.sqrt(
            max(sa0**2 + sb**2 - 2 * correlation * sa0 * sb, 0.0))
        if not agree or not np.isfinite(sa):
            keep_b = sb < sa
            if keep_b:
                lam[j], dstd[j], fstd[j], zstd[j] = lb, sb, fb, b.damping_std[k]
                methods[j] = b.method
                weight_a[j], source_b[j] = 0.0, k
            continue
        re, dstd[j], weight_a[j] = _correlated_mean(lam[j].real, sa, lb.real, sb, correlation)
        source_b[j] = k
        im, w_std, _w = _correlated_mean(lam[j].imag, 2 * np.pi * fa, lb.imag, 2 * np.pi * fb, correlation)
        lam[j] = re + 1j * im
        fstd[j] = w_std / (2 * np.pi)
        zstd[j] = dstd[j] / abs(lam[j])
        methods[j] = f"{a.method}+{b.method}"
    return ModalEstimate(
        eigenvalues=lam, frequencies_hz=lam.imag / (2 * np.pi), damping_ratios=-lam.real / np.abs(lam),
        frequency_std_hz=fstd, damping_std=zstd, decay_rate_std=dstd, mode_shapes=a.mode_shapes,
        stability=a.stability, sample_rate_hz=a.sample_rate_hz, duration_s=a.duration_s,
        method=",".join(methods), jackknife_eigenvalues=a.jackknife_eigenvalues), weight_a, source_b


def _fit_half(y: np.ndarray, sample_rate_hz: float, lam: np.ndarray, k: int) -> ModalEstimate:
    """identify_free_decay of a half decay from all poles ``lam``, else from pole k alone:
    a heavily damped mode has died out before the late half (its pole is then singular)."""
    try:
        return identify_free_decay(y, sample_rate_hz, lam)
    except DataError:
        if lam.size < 2:
            raise
        return identify_free_decay(y, sample_rate_hz, lam[k:k + 1])


def identify_free_decay_checked(y: np.ndarray, sample_rate_hz: float, initial: np.ndarray,
                                amplitude_scale: np.ndarray | None = None,
                                half_fallback: bool = False) -> ModalEstimate:
    """:func:`identify_free_decay` with a model-form check: the decay is also fitted on its
    early and late halves (least-damped pole only). A linear mode decays at one rate at
    every amplitude; a nonlinear rig does not (the amplitude dependence that forecasts
    the bifurcation), so the difference of the halves is added to the standard
    deviations (half of it, in quadrature) and reported in ``amplitude_dependence``.

    ``amplitude_scale`` (l,) converts each channel of ``y`` to its unit (e.g. ones for
    rad and m); the half amplitudes are of the least-damped mode in those units.

    A half whose fit from all poles fails (the heavily damped mode has died out before the
    late half: its pole is singular) gives the whole decay an infinite std, unless
    ``half_fallback``: that half is then fitted from the least-damped pole alone
    (``_fit_half``), so the allowance still comes from the halves that the data support.
    """
    from dataclasses import replace as _replace

    full = identify_free_decay(y, sample_rate_hz, initial)
    y = np.asarray(y, dtype=float)
    y = y[:, None] if y.ndim == 1 else y
    k = int(np.argmin(full.decay_rates))
    lam_k = full.eigenvalues[k]
    n = y.shape[0] // 2
    halves = []
    for part in (y[:n], y[n:]):
        # all poles again: a single pole fitted to two beating modes would read the
        # beating as an amplitude-dependent decay
        try:
            h = (_fit_half(part, sample_rate_hz, full.eigenvalues, k) if half_fallback
                 else identify_free_decay(part, sample_rate_hz, full.eigenvalues))
        except DataError:
            return _replace(full, decay_rate_std=np.full(full.eigenvalues.size, np.inf),
                            damping_std=np.full(full.eigenvalues.size, np.inf))
        j = int(np.argmin(np.abs(h.eigenvalues - lam_k)))
        amp = np.abs(h.mode_shapes[:, j]) * np.exp(h.eigenvalues[j].real * 0.25 * part.shape[0] / sample_rate_hz)
        if amplitude_scale is not None:
            amp = amp * np.asarray(amplitude_scale, dtype=float)
        halves.append((float(h.decay_rates[j]), float(h.frequencies_hz[j]), amp.tolist(),
                       float(h.decay_rate_std[j])))
    d_f = abs(halves[0][1] - halves[1][1])
    lam = full.eigenvalues.copy()
    dstd = full.decay_rate_std.copy()
    fstd = full.frequency_std_hz.copy()
    # decay rate at zero amplitude, beta(a) = beta0 + c a^2 through the two halves (a: the
    # largest channel's relative amplitude); the linear mode is the small-amplitude limit
    a1 = max(halves[0][2]) if halves[0][2] else 0.0
    a2 = max(halves[1][2]) if halves[1][2] else 0.0
    (b1, _, _, s1), (b2, _, _, s2) = halves
    if a1 > a2 > 0 and a1**2 - a2**2 > 0:
        r = a2**2 / (a1**2 - a2**2)
        beta0 = b2 - (b1 - b2) * r
        s0 = float(np.hypot(s2 * (1 + r), s1 * r))
        lam[k] = complex(-beta0, lam_k.imag) if beta0 > 0 else lam[k]
        dstd[k] = np.hypot(s0, abs(beta0 - full.decay_rates[k]) * 0.5) if beta0 > 0 else \
            np.hypot(dstd[k], 0.5 * abs(b1 - b2))
    else:
        dstd[k] = np.hypot(dstd[k], 0.5 * abs(b1 - b2))
    fstd[k] = np.hypot(fstd[k], 0.5 * d_f)
    zstd = full.damping_std.copy()
    zstd[k] = dstd[k] / abs(lam[k])
    return _replace(full, eigenvalues=lam, damping_ratios=-lam.real / np.abs(lam),
                    decay_rate_std=dstd, frequency_std_hz=fstd, damping_std=zstd,
                    amplitude_dependence=tuple(halves))


def background_injection_std(fit: ModalEstimate, y: np.ndarray, background: np.ndarray,
                             sample_rate_hz: float, n_draws: int = 6) -> tuple[np.ndarray, np.ndarray]:
    """Std of a free-decay fit's decay rates (1/s) and frequencies (Hz) against the
    measured background response, by re-fitting synthetic decays.

    A pluck under turbulence is the free decay plus the stationary forced response, which
    is narrow-band at the mode's own frequency: the fit absorbs part of it, so neither
    its residuals nor the Gauss-Newton covariance show how far it moves the poles. Here
    the fitted (noise-free) decay of ``y`` (N, l) has ``n_draws`` windows of the measured
    stationary response ``background`` (M, l) added (evenly spaced circular offsets, mean
    removed), each is re-fitted from the fitted poles, and the rms deviation of the
    re-fitted poles from the fitted ones is returned (inf where fewer than half the
    re-fits converge).
    """
    b_std, f_std, _ = background_scatter(fit, y, background, sample_rate_hz, n_draws)
    return b_std, f_std


def background_scatter(fit: ModalEstimate, y: np.ndarray, background: np.ndarray,
                       sample_rate_hz: float, n_draws: int = 6) -> tuple[np.ndarray, np.ndarray, float]:
    """:func:`background_injection_std` and, from the same re-fits, the rms difference of
    the least-damped pole's decay rate between the early and late halves (1/s; NaN if
    fewer than 2 re-fits gave both halves). The synthetic decay is linear, so that is the
    difference the background alone makes: the null of identify_free_decay_checked's
    amplitude dependence."""
    y = np.asarray(y, dtype=float).reshape(len(y), -1)
    bg = np.asarray(background, dtype=float).reshape(len(background), -1)
    lam = np.asarray(fit.eigenvalues, dtype=complex)
    bad = np.full(lam.size, np.inf)
    if bg.shape[0] < 50 or bg.shape[1] != y.shape[1] or not np.all(np.isfinite(bg)):
        return bad, bad.copy(), math.nan
    t = np.arange(y.shape[0]) / sample_rate_hz
    B = _decay_basis(t, lam)
    clean = B @ np.linalg.lstsq(B, y, rcond=None)[0]
    bg = bg - bg.mean(axis=0)
    idx = np.arange(y.shape[0])
    k_min = int(np.argmin(-lam.real))
    d_beta, d_f, d_half = [], [], []
    for k in range(n_draws):
        noisy = clean + bg[(idx + k * bg.shape[0] // n_draws) % bg.shape[0]]
        try:
            re = identify_free_decay(noisy, sample_rate_hz, lam)
        except DataError:
            continue
        j = [int(np.argmin(np.abs(re.eigenvalues - v))) for v in lam]
        d_beta.append(re.decay_rates[j] + lam.real)
        d_f.append(re.frequencies_hz[j] - lam.imag / (2 * np.pi))
        d_half.extend(half_difference(noisy, sample_rate_hz, re.eigenvalues, j[k_min]))
    if len(d_beta) < max(n_draws // 2, 2):
        return bad, bad.copy(), math.nan
    half = float(np.sqrt(np.mean(np.square(d_half)))) if len(d_half) >= 2 else math.nan
    return (np.sqrt(np.mean(np.square(d_beta), axis=0)), np.sqrt(np.mean(np.square(d_f), axis=0)), half)


def half_difference(y: np.ndarray, sample_rate_hz: float, lam: np.ndarray, k: int) -> list[float]:
    """[early-half minus late-half decay rate of pole k] (1/s), or [] if a half fails."""
    n = y.shape[0] // 2
    rates = []
    for part in (y[:n], y[n:]):
        try:
            h = _fit_half(part, sample_rate_hz, lam, k)
        except DataError:
            return []
        rates.append(float(h.decay_rates[int(np.argmin(np.abs(h.eigenvalues - lam[k])))]))
    return [rates[0] - rates[1]]
