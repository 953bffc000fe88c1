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
"""
from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from aeroelastic_twin.errors import NoFlutterError, ParameterError, SolverError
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
