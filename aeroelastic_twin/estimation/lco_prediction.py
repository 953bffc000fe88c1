"""LCO prediction for the online estimator: the current model's Hopf normal form,
a subcritical warning down to the fold speed, and calibration on measured amplitudes.

- Amplitudes (half peak-to-peak) and mean offsets of pitch and plunge at any speed come
  from :func:`aeroelastic_twin.nonlinear.normal_form.hopf_normal_form` (centre-manifold reduction,
  Kuznetsov, Elements of Applied Bifurcation Theory, 3rd ed., sect. 3.5), evaluated
  locally at each speed.
- For a subcritical rig (first Lyapunov coefficient > 0) the normal form has no stable
  small LCO; large LCOs exist down to the fold of the branch, found here by
  harmonic-balance continuation (:mod:`aeroelastic_twin.nonlinear.continuation`). Between the fold and
  U_f a disturbance can throw the rig onto the large LCO: the estimator warns.
- After LCO onset, :meth:`LcoPredictor.calibrate` takes the measured amplitudes at one
  speed and scales the normal-form amplitudes by measured / predicted, one factor per
  signal (equivalent to correcting the cubic coefficient Re c1, the part of the normal
  form least well known from a model, while keeping the growth rate mu(U) of the linear
  model); later predictions use the calibrated factors.
- The measured amplitudes that calibrate it, from faulty sensors: a clipped signal's cycle
  fitted to its samples off the rail (:func:`clipped_amplitude`), and a step of one sensor's
  gain named (:func:`mark_gain_step`); used by ``analyse`` and the live estimator alike.
  The samples they are fitted to are first masked by :mod:`sample_faults` (the same
  detector offline and live).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

from aeroelastic_twin.errors import NoFlutterError, ParameterError, SolverError
from aeroelastic_twin.estimation.sample_faults import rail_mask  # noqa: F401 - the rail of clipped_amplitude's callers
from aeroelastic_twin.nonlinear.normal_form import LcoPrediction, hopf_normal_form
from aeroelastic_twin.physics.model import AeroelasticModel
from aeroelastic_twin.physics.parameters import RigParameters


@dataclass(frozen=True)
class Calibration:
    """Amplitude factors measured / normal form (-), and the speed they came from (m/s)."""

    speed_mps: float
    pitch_factor: float
    plunge_factor: float


class LcoPredictor:
    """Normal-form LCO prediction of one model, optionally calibrated on measurements.

    Parameters
    ----------
    params : the rig model (smooth polynomial effects only, as the normal form needs).

    Attributes
    ----------
    normal_form : the NormalForm at the model's flutter speed.
    subcritical : True for a subcritical Hopf bifurcation.
    fold_speed_mps : lowest speed of the LCO branch (m/s): the fold for a subcritical
        rig (describing function), U_f for a supercritical one.
    calibration : Calibration or None.
    """

    def __init__(self, params: RigParameters):
        self.params = params
        self.model = AeroelasticModel(params)
        try:
            self.normal_form = hopf_normal_form(self.model)
        except NoFlutterError as exc:
            raise SolverError(f"no LCO prediction: {exc}") from exc
        self.flutter_speed_mps = self.normal_form.flutter_speed_mps
        self.subcritical = self.normal_form.criticality == "subcritical"
        self.fold_speed_mps = self.flutter_speed_mps
        if self.subcritical:
            self.fold_speed_mps = self._fold_speed()
        self.calibration: Calibration | None = None

    def _fold_speed(self) -> float:
        """Fold of the LCO branch by harmonic-balance continuation (about 1 s).

        Falls back to the amplitude-parametrised harmonic-balance branch
        (continuation.amplitude_branch, 4 harmonics: its lowest speed) when the arclength
        continuation cannot proceed.
        """
        from aeroelastic_twin.nonlinear.continuation import amplitude_branch, continue_lco

        U_f = self.flutter_speed_mps
        try:
            branch = continue_lco(self.model, speed_range=(0.3 * U_f, 1.2 * U_f), points=120)
            if branch.fold_speed_mps is not None:
                return float(branch.fold_speed_mps)
        except (NoFlutterError, SolverError, ParameterError):
            pass
        try:
            approx = amplitude_branch(self.model, np.geomspace(1e-4, 0.5, 160))
        except (NoFlutterError, SolverError, ParameterError, ValueError):
            return math.nan
        U = approx.speed_mps[np.isfinite(approx.speed_mps)]
        return float(U.min()) if U.size else math.nan

    def reset_calibration(self) -> None:
        self.calibration = None

    def predict(self, speed_mps: float) -> LcoPrediction:
        """LCO at one speed (m/s), calibrated if a calibration exists.

        Amplitudes are 0 below a supercritical U_f; NaN where the normal form has no
        small stable cycle (above a subcritical U_f: the response jumps to a large LCO).
        """
        pred = self.normal_form.predict([float(speed_mps)])[0]
        c = self.calibration
        if c is None:
            return pred
        return replace(
            pred,
            pitch_amplitude_rad=pred.pitch_amplitude_rad * c.pitch_factor,
            pitch_rms_rad=pred.pitch_rms_rad * c.pitch_factor,
            pitch_mean_rad=pred.pitch_mean_rad * c.pitch_factor ** 2,
            plunge_amplitude_m=pred.plunge_amplitude_m * c.plunge_factor,
            plunge_rms_m=pred.plunge_rms_m * c.plunge_factor,
            plunge_mean_m=pred.plunge_mean_m * c.plunge_factor ** 2,
        )

    def predict_many(self, speeds_mps) -> list[LcoPrediction]:
        return [self.predict(u) for u in np.atleast_1d(np.asarray(speeds_mps, dtype=float))]

    def calibrate(self, speed_mps: float, pitch_amplitude_rad: float,
                  plunge_amplitude_m: float | None = None) -> Calibration | None:
        """Calibrate on measured LCO amplitudes (half peak-to-peak) at one speed (m/s).

        Only a speed where the uncalibrated normal form has a cycle can calibrate; the
        plunge factor defaults to the pitch factor when no plunge amplitude is given.
        Returns the Calibration, or None (and keeps the previous one) when impossible.
        """
        for name, v in (("speed_mps", speed_mps), ("pitch_amplitude_rad", pitch_amplitude_rad)):
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ParameterError(f"calibrate: {name} = {v!r} must be a positive finite number.")
        raw = self.normal_form.predict([float(speed_mps)])[0]
        if not (raw.pitch_amplitude_rad > 0):
            return None
        kp = pitch_amplitude_rad / raw.pitch_amplitude_rad
        kh = kp
        if plunge_amplitude_m is not None and math.isfinite(plunge_amplitude_m) \
                and plunge_amplitude_m > 0 and raw.plunge_amplitude_m > 0:
            kh = plunge_amplitude_m / raw.plunge_amplitude_m
        self.calibration = Calibration(float(speed_mps), float(kp), float(kh))
        return self.calibration


# -- amplitudes of clipped records ----------------------------------------------------
# A sensor at its rail (saturated) reads its limit on every cycle's peak, so an amplitude
# read from the samples is a lower bound. The cycle is periodic, so the samples off the
# rail determine it: a least-squares Fourier fit to them alone, block by block, gives the
# peaks the sensor did not see. The same function serves ``analyse`` (dwell_analysis) and
# the live estimator (online.py).

#: Fewest samples off the rail, as a fraction of the window's, for a reconstruction: with
#: less, the gaps hold most of each cycle and the harmonics trade against the peak
#: (tuning seeds 0-7 of bench/bench_sensor_faults.py: with 19-30 % left the pitch erred up
#: to 8.7 %; docs/estimation.md "LCO amplitudes from faulty sensors").
MIN_VALID_FRACTION = 0.4
#: Largest RMS residual of the fit to the valid samples over the fitted amplitude: above,
#: the waveform is not periodic enough for its peaks to be inferred from its flanks (the
#: clipped cycles of the tuning seeds: 0.002-0.07).
MAX_RESIDUAL_RATIO = 0.1
#: Most harmonics fitted besides the mean. The rigs' pitch cycles hold 7-12 % of a second
#: and 3-5 % of a third harmonic, the plunge almost none: the number is chosen per record
#: (``clipped_amplitude``), since too few bias the peak and too many swing in the gaps.
MAX_HARMONICS = 6
#: Fraction of the valid samples, those nearest the rail (farthest from the block's mid
#: range), held out to choose the number of harmonics: the fit must extrapolate toward the
#: rail, and those are the samples that test it.
HOLDOUT_FRACTION = 0.2
#: Relative floor of the std: the fit's half range and lco.characterize's per-cycle peaks
#: differ by 0.0-0.4 % on unclipped records; with it 245 of 246 clipped records of the
#: tuning seeds 0-11 hold the clean amplitude within 1.96 std (without: 206).
STD_FLOOR = 0.005
#: Cycles per fitted block: the phase and amplitude of a turbulence-modulated cycle
#: wander over tens of cycles, so each block gets its own coefficients.
BLOCK_CYCLES = 4
#: A spacing of the stamps over this many median spacings is a hole (samples missing: a
#: dropout, or a masked run too long to fill, removed); session.quality.GAP_SPACINGS is it.
#: Clock jitter of 0.5 ms on a 1 kHz encoder stays under 3 (bench_sensor_faults.py).
HOLE_SPACINGS = 5.0


@dataclass(frozen=True)
class ClippedAmplitude:
    """The amplitude of a clipped oscillation from its samples off the rail.

    amplitude : half peak-to-peak of the fitted cycle, mean over the blocks (the signal's
        unit); NaN when it cannot be told (``reason``). std : its standard deviation (the
        block amplitudes' spread over sqrt(blocks)). read : the amplitude read from all
        samples (a lower bound). valid_fraction : of the window's samples, those off the
        rail. residual_ratio : RMS residual of the fit over the amplitude. blocks : fitted.
        harmonics : the number fitted besides the mean.
    """

    amplitude: float
    std: float
    read: float
    valid_fraction: float
    residual_ratio: float
    blocks: int
    reason: str = ""
    harmonics: int = 0
    #: what made samples invalid ("rail", or e.g. "masked" for NaN/stuck runs and dropouts)
    cause: str = "rail"
    frequency_hz: float = math.nan
    #: (start s, end s, coefficients) of each fitted block (``predict``)
    fitted: tuple = field(default=(), repr=False, compare=False)

    def predict(self, tq: np.ndarray) -> np.ndarray:
        """The fitted cycle at stamps ``tq`` (s): each from its block (the nearest for stamps
        outside all); NaN without a fit."""
        tq = np.asarray(tq, dtype=np.float64)
        if not self.fitted:
            return np.full(tq.size, math.nan)
        starts = np.array([a for a, _e, _c in self.fitted])
        k = np.clip(np.searchsorted(starts, tq, side="right") - 1, 0, len(self.fitted) - 1)
        out = np.empty(tq.size)
        for j, (a, _e, coef) in enumerate(self.fitted):
            sel = k == j
            if sel.any():
                out[sel] = _design(2 * np.pi * self.frequency_hz * (tq[sel] - a), self.harmonics) @ coef
        return out

    def note(self, name: str, unit: str) -> str:
        """One line for the warnings: reconstructed (from what) or null (why)."""
        if self.cause != "rail":
            lost = f"{100 * (1 - self.valid_fraction):.0f} % of the window's samples {self.cause}"
            if math.isfinite(self.amplitude):
                return (f"{name}: {lost}: amplitude {self.amplitude:.4g} +- {self.std:.2g} {unit} from a harmonic fit "
                        f"to the {100 * self.valid_fraction:.0f} % valid samples across the whole window "
                        f"(those {100 * (1 - self.valid_fraction):.0f} % reconstructed by the fit)")
            return f"{name}: {lost}: amplitude null: {self.reason}"
        if math.isfinite(self.amplitude):
            return (f"{name} clipped (at a rail): amplitude {self.amplitude:.4g} +- {self.std:.2g} {unit} "
                    f"reconstructed by a harmonic fit to the {100 * self.valid_fraction:.0f} % of the samples "
                    f"off the rail (read from all samples: {self.read:.4g} {unit}, a lower bound)")
        return (f"{name} clipped (at a rail): amplitude null: {self.reason} (read from all samples: "
                f"{self.read:.4g} {unit}, a lower bound)")

    def to_dict(self) -> dict:
        return {"amplitude": self.amplitude, "amplitude_std": self.std, "amplitude_read": self.read,
                "reconstructed_fraction": self.valid_fraction, "fit_residual_ratio": self.residual_ratio,
                "fit_blocks": self.blocks, "fit_harmonics": self.harmonics, "clipped_reason": self.reason}


def _cycle_half_range(coef: np.ndarray, n: int) -> float:
    """Half peak-to-peak of sum_k a_k cos(k phi) + b_k sin(k phi), k = 1..n, over a cycle."""
    phi = np.linspace(0.0, 2 * np.pi, 720, endpoint=False)
    y = sum(coef[2 * k - 1] * np.cos(k * phi) + coef[2 * k] * np.sin(k * phi) for k in range(1, n + 1))
    return 0.5 * float(np.max(y) - np.min(y))


def _design(w: np.ndarray, n: int) -> np.ndarray:
    A = np.empty((w.size, 2 * n + 1))
    A[:, 0] = 1.0
    for k in range(1, n + 1):
        A[:, 2 * k - 1], A[:, 2 * k] = np.cos(k * w), np.sin(k * w)
    return A


def clipped_amplitude(t: np.ndarray, x: np.ndarray, valid: np.ndarray, frequency_hz: float, *,
                      read: float = math.nan, harmonics: int | None = None, cause: str = "rail",
                      window_s: tuple[float, float] | None = None) -> ClippedAmplitude:
    """Amplitude of a periodic oscillation x(t) from its ``valid`` samples only (module
    section above): samples at a rail, or any other mask (``cause`` names it, e.g. NaN or
    stuck runs and dropouts: then the missing stamps count as invalid too, and the fit
    bridges them, so a long masked run neither cuts the window nor biases the amplitude).
    window_s : (start, end) s the samples should cover (default their own first and last):
    samples missing at its ends count as invalid too.

    t : (N,) stamps (s, increasing; need not be uniform). x : (N,) signal. valid : (N,)
    True off the rail. frequency_hz : the cycle's fundamental (Hz; the mean crossings, which
    lie off the rail, give it). read : the amplitude read from all samples (reported).
    harmonics : fitted besides the mean; None chooses 1..MAX_HARMONICS by hold-out: each
    block is fitted without its HOLDOUT_FRACTION of valid samples nearest the rail, and the
    number that predicts those best (summed over blocks) wins.
    Blocks of BLOCK_CYCLES cycles are fitted at that frequency (own mean, phase and
    amplitude each); the answer is their mean half peak-to-peak. Its std combines the
    blocks' spread over sqrt(blocks) and the change to the runner-up number of harmonics
    (the fit's model error, which the spread does not see).
    """
    t = np.asarray(t, dtype=np.float64)
    x = np.asarray(x, dtype=np.float64)
    valid = np.asarray(valid, bool) & np.isfinite(x)
    step = float(np.median(np.diff(t))) if t.size > 2 else 0.0
    # samples the window should hold (missing stamps: dropouts, removed runs) count as invalid
    cover = (t[-1] - t[0]) if window_s is None or not t.size else max(window_s[1] - window_s[0], t[-1] - t[0])
    expected = max(x.size, int(round(cover / step)) + 1) if step > 0 else x.size
    frac = float(np.count_nonzero(valid) / expected) if x.size else 0.0
    what = "off the rail" if cause == "rail" else "valid"

    def null(reason: str, ratio: float = math.nan, blocks: int = 0) -> ClippedAmplitude:
        return ClippedAmplitude(math.nan, math.nan, read, frac, ratio, blocks, reason, cause=cause)

    if not (math.isfinite(frequency_hz) and frequency_hz > 0) or t.size < 16:
        return null("no cycle frequency to fit")
    if frac < MIN_VALID_FRACTION:
        return null(f"only {100 * frac:.0f} % of the samples are {what} (at least "
                    f"{100 * MIN_VALID_FRACTION:.0f} % needed to fit the cycle)")
    span = float(t[-1] - t[0])
    # blocks of BLOCK_CYCLES cycles; a short window (a cycle that settled late) still gets
    # two blocks of 2 cycles or more, so that their spread gives a std
    n_blocks = max(int(span * frequency_hz // BLOCK_CYCLES), 2)
    if span * frequency_hz < 2 * n_blocks:
        return null(f"the window ({span:.2f} s) holds fewer than 4 cycles")
    width = span / n_blocks
    orders = [harmonics] if harmonics is not None else list(range(1, MAX_HARMONICS + 1))
    amps: dict[int, list[float]] = {n: [] for n in orders}
    held = dict.fromkeys(orders, 0.0)
    res2, wsum = dict.fromkeys(orders, 0.0), 0
    coefs: dict[int, list] = {n: [] for n in orders}
    for b in range(n_blocks):
        a, e = t[0] + b * width, t[0] + (b + 1) * width
        inside = (t >= a) & ((t < e) if b < n_blocks - 1 else (t <= e))
        sel = valid & inside
        if np.count_nonzero(sel) < 4 * (2 * max(orders) + 1):
            continue
        if step > 0 and np.count_nonzero(inside) < MIN_VALID_FRACTION * width / step:
            continue  # a block mostly missing (a long run removed): its neighbours carry the cycle
        w = 2 * np.pi * frequency_hz * (t[sel] - a)
        xs = x[sel]
        mid = 0.5 * (float(np.max(xs)) + float(np.min(xs)))
        out = np.abs(xs - mid) >= np.quantile(np.abs(xs - mid), 1.0 - HOLDOUT_FRACTION)
        for n in orders:
            A = _design(w, n)
            coef, *_ = np.linalg.lstsq(A, xs, rcond=None)
            r = xs - A @ coef
            amps[n].append(_cycle_half_range(coef, n))
            coefs[n].append((a, e, coef))
            res2[n] += float(r @ r)
            if len(orders) > 1:
                inner, *_ = np.linalg.lstsq(A[~out], xs[~out], rcond=None)
                held[n] += float(np.sum((xs[out] - A[out] @ inner) ** 2))
        wsum += xs.size
    if not wsum or (cause != "rail" and len(next(iter(amps.values()))) < 2):
        return null(f"fewer than 2 blocks of {BLOCK_CYCLES} cycles hold enough samples {what}")
    ranked = sorted(orders, key=lambda n: held[n])
    best = ranked[0]
    amp = float(np.mean(amps[best]))
    ratio = math.sqrt(res2[best] / wsum) / amp if amp > 0 else math.inf
    blocks = len(amps[best])
    spread = float(np.std(amps[best], ddof=1) / math.sqrt(blocks)) if blocks >= 2 else math.nan
    model = abs(float(np.mean(amps[ranked[1]])) - amp) if len(ranked) > 1 else 0.0
    if not ratio <= MAX_RESIDUAL_RATIO:
        return null(f"the fit's residual is {100 * ratio:.0f} % of the amplitude (at most "
                    f"{100 * MAX_RESIDUAL_RATIO:.0f} %): the waveform is not periodic", ratio, blocks)
    std = math.hypot(spread, model, STD_FLOOR * amp)
    return ClippedAmplitude(amp, std, read, frac, ratio, blocks, harmonics=best, cause=cause,
                            frequency_hz=float(frequency_hz), fitted=tuple(coefs[best]))


# -- a step in one sensor's gain -------------------------------------------------------
#: Cycles on each side of a candidate step (medians: one odd cycle does not make a step).
STEP_CYCLES = 6
#: Smallest step of the pitch/plunge cycle-amplitude ratio called a sensor's gain change
#: (relative): the clean records of the fault campaign's tuning seeds (0-35) reach at most
#: 1.2 % (turbulence), their gain steps of 8-14 % all 8.8 % or more (bench_sensor_faults.py).
MIN_GAIN_STEP = 0.03


def amplitude_ratio_step(t_a: np.ndarray, amp_a: np.ndarray, t_b: np.ndarray, amp_b: np.ndarray
                         ) -> tuple[float, float, float, float]:
    """The largest step in the ratio of two signals' cycle amplitudes (cycle mid-times s,
    amplitudes): (relative step of the ratio, its time s, the step of a alone, of b alone),
    NaNs when too few cycles. A limit cycle's pitch and plunge grow, decay and wander
    together (one mode shape), so their ratio holds still while the cycle changes; a step
    of the ratio is a sensor changing its gain. Steps compare the medians of STEP_CYCLES
    cycles after and before each cycle."""
    nan = (math.nan,) * 4
    ok_a, ok_b = amp_a > 0, amp_b > 0
    t_a, la = t_a[ok_a], np.log(amp_a[ok_a])
    t_b, lb = t_b[ok_b], np.log(amp_b[ok_b])
    k = STEP_CYCLES
    if t_a.size < 2 * k + 1 or t_b.size < 2:
        return nan
    inside = (t_a >= t_b[0]) & (t_a <= t_b[-1])
    t_a, la = t_a[inside], la[inside]
    if t_a.size < 2 * k + 1:
        return nan
    lbi = np.interp(t_a, t_b, lb)
    r = la - lbi

    def jump(y: np.ndarray, i: int) -> float:
        return float(np.median(y[i:i + k]) - np.median(y[i - k:i]))

    steps = np.array([jump(r, i) for i in range(k, r.size - k + 1)])
    j = int(np.argmax(np.abs(steps)))
    i = j + k
    return (math.expm1(steps[j]), float(0.5 * (t_a[i - 1] + t_a[i])), math.expm1(jump(la, i)),
            math.expm1(jump(lbi, i)))


@dataclass(frozen=True)
class GainStep:
    """A step of the pitch/plunge cycle-amplitude ratio of MIN_GAIN_STEP or more: ``key``
    ('alpha' or 'h') is the signal whose own cycle amplitude stepped (its sensor's gain
    changed, likely), ``own`` and ``other`` the relative steps of that signal and of the
    other, ``ratio`` the ratio's step (all relative), at ``time_s`` (s)."""

    key: str
    own: float
    other: float
    ratio: float
    time_s: float

    @property
    def names(self) -> tuple[str, str]:
        return ("pitch", "plunge") if self.key == "alpha" else ("plunge", "pitch")

    def note(self) -> str:
        """The line of ``analyse`` (a characterisation's 'step_note')."""
        name, other = self.names
        return (f"{name}: its cycle amplitude steps by {100 * self.own:+.1f} % at t = {self.time_s:.1f} s while the "
                f"{other}'s moves {100 * self.other:+.1f} % (the cycle's pitch and plunge change together): "
                f"a change of the {name} sensor's gain? its amplitude is not that of the cycle alone")

    def live_note(self) -> str:
        """The live estimator's warning (the same finding, worded for /diagnostics)."""
        name, other = self.names
        return (f"pitch/plunge amplitude ratio stepped by {100 * self.ratio:+.1f} % at t = {self.time_s:.1f} s: "
                f"a gain change of one sensor? the {name}'s own cycle amplitude stepped {100 * self.own:+.1f} %, "
                f"the {other}'s {100 * self.other:+.1f} %; amplitudes not corrected")


def gain_step(cycles: dict) -> GainStep | None:
    """The step of one sensor's gain in ``cycles`` ('alpha', 'h' -> (cycle mid-times s,
    amplitudes)): the pitch/plunge cycle-amplitude ratio steps by MIN_GAIN_STEP or more
    (``amplitude_ratio_step``), and the signal is the one whose own cycle amplitude stepped;
    None without such a step (or with too few cycles). The rule of ``analyse`` and of the
    live estimator."""
    step, at, own_a, own_h = amplitude_ratio_step(*cycles["alpha"], *cycles["h"])
    if not abs(step) >= MIN_GAIN_STEP:
        return None
    if abs(own_a) >= abs(own_h):
        return GainStep("alpha", own_a, own_h, step, at)
    return GainStep("h", own_h, own_a, step, at)


def mark_gain_step(lco: dict, cycles: dict) -> None:
    """Note, in the characterisation (``lco``: 'alpha', 'h' -> dict) of the signal whose
    sensor changed its gain, the step (``gain_step`` of ``cycles``: key -> (cycle mid-times
    s, amplitudes)): 'gain_step', 'gain_step_time_s', 'step_note'."""
    g = gain_step(cycles)
    if g is None:
        return
    lco[g.key]["gain_step"], lco[g.key]["gain_step_time_s"] = g.own, g.time_s
    lco[g.key]["step_note"] = g.note()
