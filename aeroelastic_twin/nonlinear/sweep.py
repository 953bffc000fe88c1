"""Bifurcation diagrams by time integration: speed sweeps up and down (paper Figs. 11-12).

Each speed is started from the previous speed's end state plus a small pluck (so a rest
state that has become unstable is disturbed, as tunnel turbulence would), integrated for
``dwell`` seconds, and the last ``window`` seconds are characterised (lco.py). Sweeping
up and then down shows hysteresis where the Hopf bifurcation is subcritical.

A point is an LCO only when its amplitude is sustained over the second half of the dwell
(:func:`classify_response`); a transient that still decays or grows is labelled so and
gets no amplitude (docs/nonlinear.md, "Sweeps").
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from aeroelastic_twin.errors import ParameterError
from aeroelastic_twin.nonlinear.continuation import BranchPoint
from aeroelastic_twin.nonlinear.integrate import simulate
from aeroelastic_twin.nonlinear.lco import LcoCharacter, characterize
from aeroelastic_twin.physics.model import AeroelasticModel, H
from aeroelastic_twin.progress import progress

#: A point is an LCO only when its cycle amplitude changes by less than this fraction
#: over the judged span (|d ln A/dt| * span): a decaying transient is not a cycle.
SUSTAIN_TOLERANCE = 0.05
#: Below this fraction of the pluck (plunge amplitude) a response counts as at rest.
REST_FRACTION = 0.01


@dataclass(frozen=True)
class SweepResult:
    """Up- and down-sweep LCO amplitudes.

    Attributes
    ----------
    up, down : BranchPoint per speed, in sweep order. ``response`` says what the end of
        the dwell showed: 'lco' (amplitude sustained; ``stable`` True), 'rest' (no
        oscillation left, or less than REST_FRACTION of the pluck: amplitudes 0), or
        'decaying' / 'growing' (still changing at the end of the dwell, so not an LCO
        and no amplitude: NaN; a longer dwell settles it).
    """

    up: list[BranchPoint]
    down: list[BranchPoint]

    @property
    def points(self) -> list[BranchPoint]:
        return self.up + self.down

    def to_dict(self) -> dict:
        return {"up": [p.to_dict() for p in self.up], "down": [p.to_dict() for p in self.down]}


def classify_response(character: LcoCharacter, span_s: float) -> str:
    """'lco', 'decaying', 'growing' or 'rest' from a characterisation of a dwell's end.

    ``span_s`` (s) is the time over which the amplitude must hold: an LCO's cycle
    amplitude changes by less than SUSTAIN_TOLERANCE (relative) over it, i.e.
    |growth_rate| * span_s <= SUSTAIN_TOLERANCE.
    """
    if character.state == "none" or character.n_cycles < 3:
        return "rest"
    change = character.growth_rate * span_s
    if change < -SUSTAIN_TOLERANCE:
        return "decaying"
    if change > SUSTAIN_TOLERANCE:
        return "growing"
    return "lco"


def _point(model: AeroelasticModel, U: float, Z0: np.ndarray, dwell: float, window: float,
           dt: float | None, pluck_m: float) -> tuple[BranchPoint, np.ndarray]:
    """Integrate one dwell at U (m/s) and describe its last ``window`` seconds."""
    tr = simulate(model, dwell, Z0, U, dt=dt, output_rate=200.0)
    # judge the trend over the second half of the dwell (at least the window): a slow
    # transient near U_f changes little within one short window
    span = max(window, 0.5 * dwell)
    response = classify_response(characterize(tr.t, tr.alpha, settle_time=tr.t[-1] - span), span)
    t_start = tr.t[-1] - window
    ca = characterize(tr.t, tr.alpha, settle_time=t_start)
    chh = characterize(tr.t, tr.h, settle_time=t_start)
    if response == "decaying" and chh.amplitude < REST_FRACTION * pluck_m:
        response = "rest"
    amp_a, amp_h, rms_a, rms_h = ca.amplitude, chh.amplitude, ca.rms, chh.rms
    if response != "lco":
        fill = 0.0 if response == "rest" else float("nan")
        amp_a = amp_h = rms_a = rms_h = fill
    point = BranchPoint(float(U), float(amp_h), float(amp_a), ca.frequency_hz,
                        response == "lco", float(rms_h), float(rms_a),
                        float(chh.mean), float(ca.mean), response=response)
    return point, tr.Z[-1]


def sweep(model: AeroelasticModel, speeds, *, dwell: float = 60.0, window: float = 10.0,
          pluck_m: float = 1e-3, Z0: np.ndarray | None = None, both: bool = True,
          dt: float | None = 2e-3, progress_bar: bool | None = None) -> SweepResult:
    """Sweep the speeds (m/s) upward (in the given order) and then back down.

    Parameters
    ----------
    dwell : s at each speed. window : last part of each dwell analysed (s).
    pluck_m : plunge displacement (m) added to the state at the start of each speed.
    Z0 : state at the first speed (default rest). both : also sweep back down.
    dt : integration step (s); 2 ms keeps amplitudes accurate to ~1e-6.
    """
    speeds = _checked_speeds(speeds)
    if not (np.isfinite(dwell) and dwell > 0 and 0 < window <= dwell):
        raise ParameterError(f"dwell = {dwell} s, window = {window} s: need dwell > 0 and 0 < window <= dwell.")
    Z = np.array(model.zero_state() if Z0 is None else Z0, dtype=float)
    order = list(speeds) + (list(speeds[::-1][1:]) if both else [])
    up: list[BranchPoint] = []
    down: list[BranchPoint] = []
    for i, U in enumerate(progress(order, "sweep", total=len(order), enabled=progress_bar)):
        Z = Z.copy()
        Z[H] += pluck_m
        point, Z = _point(model, float(U), Z, dwell, window, dt, pluck_m)
        (up if i < speeds.size else down).append(point)
    return SweepResult(up=up, down=down)


def _checked_speeds(speeds) -> np.ndarray:
    """Speeds (m/s) as a 1-D array, or ParameterError naming the first bad value."""
    arr = np.atleast_1d(np.asarray(speeds, dtype=float))
    if arr.ndim != 1 or arr.size == 0:
        raise ParameterError(f"speeds: need a non-empty list of speeds in m/s, got shape {arr.shape}.")
    bad = arr[~(np.isfinite(arr) & (arr >= 0))]
    if bad.size:
        raise ParameterError(f"speed {bad[0]:g} m/s: sweep speeds must be finite and >= 0.")
    return arr
