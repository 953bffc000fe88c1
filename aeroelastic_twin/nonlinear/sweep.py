"""Bifurcation diagrams by time integration: speed sweeps up and down (paper Figs. 11-12).

Each speed is started from the previous speed's end state plus a small pluck (so a rest
state that has become unstable is disturbed, as tunnel turbulence would), integrated for
``dwell`` seconds, and the last ``window`` seconds are characterised (lco.py). Sweeping
up and then down shows hysteresis where the Hopf bifurcation is subcritical.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from aeroelastic_twin.nonlinear.continuation import BranchPoint
from aeroelastic_twin.nonlinear.integrate import simulate
from aeroelastic_twin.nonlinear.lco import characterize
from aeroelastic_twin.physics.model import AeroelasticModel, H
from aeroelastic_twin.progress import progress


@dataclass(frozen=True)
class SweepResult:
    """Up- and down-sweep LCO amplitudes.

    Attributes
    ----------
    up, down : BranchPoint per speed, in sweep order (``stable`` is True for a settled
        response; amplitudes are 0 where the response decays to rest).
    """

    up: list[BranchPoint]
    down: list[BranchPoint]

    @property
    def points(self) -> list[BranchPoint]:
        return self.up + self.down

    def to_dict(self) -> dict:
        return {"up": [p.to_dict() for p in self.up], "down": [p.to_dict() for p in self.down]}


def _point(model: AeroelasticModel, U: float, Z0: np.ndarray, dwell: float, window: float,
           dt: float | None) -> tuple[BranchPoint, np.ndarray]:
    tr = simulate(model, dwell, Z0, U, dt=dt, output_rate=200.0)
    t_start = tr.t[-1] - window
    ca = characterize(tr.t, tr.alpha, settle_time=t_start)
    chh = characterize(tr.t, tr.h, settle_time=t_start)
    if ca.state == "none":
        # no oscillation left: the response has decayed to rest
        amp_a = amp_h = 0.0
    else:
        amp_a, amp_h = ca.amplitude, chh.amplitude
    point = BranchPoint(float(U), float(amp_h), float(amp_a), ca.frequency_hz,
                        ca.state != "growing", float(chh.rms), float(ca.rms),
                        float(chh.mean), float(ca.mean))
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
    speeds = np.asarray(speeds, dtype=float)
    if speeds.ndim != 1 or speeds.size == 0 or np.any(speeds < 0):
        raise ValueError("speeds must be a non-empty 1-D array of non-negative values in m/s.")
    if not (dwell > 0 and 0 < window <= dwell):
        raise ValueError(f"need dwell = {dwell} s > 0 and 0 < window = {window} s <= dwell.")
    Z = np.array(model.zero_state() if Z0 is None else Z0, dtype=float)
    order = list(speeds) + (list(speeds[::-1][1:]) if both else [])
    up: list[BranchPoint] = []
    down: list[BranchPoint] = []
    for i, U in enumerate(progress(order, "sweep", total=len(order), enabled=progress_bar)):
        Z = Z.copy()
        Z[H] += pluck_m
        point, Z = _point(model, float(U), Z, dwell, window, dt)
        (up if i < speeds.size else down).append(point)
    return SweepResult(up=up, down=down)


