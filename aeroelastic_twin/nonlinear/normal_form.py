"""Hopf normal form at the flutter point: criticality and small-LCO amplitudes.

Centre-manifold reduction of Z' = B(U) Z + N(Z) at the flutter speed U_f (any state
count: 4 quasi-steady or 6 unsteady), with the speed as unfolding parameter. With
A = B(U_f), A q = i w q, p^H A = i w p^H, p^H q = 1 and N(Z) = B2(Z, Z)/2 +
C3(Z, Z, Z)/6 + ..., the reduced equation on the centre manifold is

    z' = lambda(U) z + c1 |z|^2 z,   Z = z q + conj(z q) + h11 |z|^2 + (h20 z^2 + cc)/2 + ...

    c1  = 1/2 p^H [ C3(q, q, qbar) - 2 B2(q, A^-1 B2(q, qbar))
                    + B2(qbar, (2 i w - A)^-1 B2(q, q)) ]
    h11 = -A^-1 B2(q, qbar),   h20 = (2 i w - A)^-1 B2(q, q)

(Kuznetsov, Elements of Applied Bifurcation Theory, 3rd ed., sect. 3.5 and 5.4).
First Lyapunov coefficient l1 = Re c1 / w: negative -> supercritical. With mu(U) = Re
lambda(U) (1/s), the LCO radius is rho^2 = -mu / Re c1, its frequency
w(U) + Im c1 rho^2, and the physical waveform of each state follows from the expansion
above (first harmonic 2 rho |q_j|, mean rho^2 h11_j, second harmonic rho^2 |h20_j|).

Quantities that do not depend on how q is scaled (``amplitude_coefficients``, ...) are
what can be compared with the paper's beta_r, Ne_r, A_h, A_alpha, h_s, alpha_s; see
docs/nonlinear.md.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from aeroelastic_twin.errors import ParameterError
from aeroelastic_twin.physics.flutter import flutter_speed
from aeroelastic_twin.physics.model import ALPHA, AeroelasticModel, H


@dataclass(frozen=True)
class LcoPrediction:
    """LCO at one speed (m/s): amplitudes (half peak-to-peak), RMS about the mean, mean
    offsets, frequency (Hz), and whether the cycle is stable. Amplitudes are 0 where the
    rest state is stable and no small LCO exists, NaN where the normal form has no
    small-amplitude answer (beyond a subcritical Hopf)."""

    speed_mps: float
    pitch_amplitude_rad: float
    pitch_rms_rad: float
    plunge_amplitude_m: float
    plunge_rms_m: float
    pitch_mean_rad: float
    plunge_mean_m: float
    frequency_hz: float
    stable: bool | None = None

    def to_dict(self) -> dict:
        return dict(self.__dict__)


@dataclass(frozen=True)
class NormalForm:
    """Hopf normal form of one model at its flutter speed.

    Attributes
    ----------
    flutter_speed_mps : U_f (m/s). omega : flutter frequency (rad/s).
    mu_slope : d Re(lambda)/dU at U_f (1/s per m/s). omega_slope : d Im(lambda)/dU.
    c1 : cubic normal-form coefficient (1/s per |z|^2, for p^H q = 1).
    first_lyapunov_coefficient : l1 = Re c1 / omega. criticality : 'supercritical' or
    'subcritical'. q, h11, h20 : eigenvector and second-order centre-manifold vectors.
    amplitude_coefficients : {state: 4 |q_j|^2 / |Re c1|}, so that the first-harmonic
        amplitude is sqrt(coefficient * |mu|) (unit^2 s).
    offset_coefficients : {state: h11_j / |Re c1|}, mean offset = coefficient * |mu|.
    frequency_shift : -Im c1 / Re c1, so w_LCO = w(U) + frequency_shift * mu (-).
    """

    model: AeroelasticModel
    flutter_speed_mps: float
    omega: float
    mu_slope: float
    omega_slope: float
    c1: complex
    q: np.ndarray
    h11: np.ndarray
    h20: np.ndarray

    @property
    def flutter_frequency_hz(self) -> float:
        return self.omega / (2 * np.pi)

    @property
    def first_lyapunov_coefficient(self) -> float:
        return float(self.c1.real / self.omega)

    @property
    def criticality(self) -> str:
        return "supercritical" if self.c1.real < 0 else "subcritical"

    @property
    def amplitude_coefficients(self) -> dict[str, float]:
        names = self.model.state_names
        return {names[j]: float(4 * abs(self.q[j]) ** 2 / abs(self.c1.real)) for j in range(len(names))}

    @property
    def offset_coefficients(self) -> dict[str, float]:
        names = self.model.state_names
        return {names[j]: float(self.h11[j].real / abs(self.c1.real)) for j in range(len(names))}

    @property
    def frequency_shift(self) -> float:
        return float(-self.c1.imag / self.c1.real)

    def growth_rate(self, U: float) -> tuple[float, float]:
        """(mu, w): real and imaginary parts (1/s, rad/s) of the flutter-mode eigenvalue at U."""
        lam = np.linalg.eigvals(self.model.state_matrix(float(U)))
        k = int(np.argmin(np.abs(lam - 1j * self.omega)))
        return float(lam[k].real), float(abs(lam[k].imag))

    def waveform(self, U: float, n: int = 256, local: bool = True) -> np.ndarray | None:
        """One LCO period of the state predicted at U (m/s), shape (n, n_states), or None.

        ``local`` evaluates the eigenvectors and c1 at U itself (parameter-dependent
        normal form, more accurate away from U_f); else the U_f values are used with
        the exact growth rate mu(U). None where the normal form has no LCO: on the
        wrong side of U_f for its criticality (a supercritical Hopf has none below U_f,
        a subcritical one none above), or where the local c1 has lost the sign it has
        at U_f (too far from U_f for the expansion to hold).
        """
        mu, _ = self.growth_rate(_checked_speed(U))
        if not self.has_lco(mu):
            return None
        if local:
            lam, q, _, h11, h20, c1 = _reduce(self.model, U, self.omega)
            mu = lam.real
            if np.sign(c1.real) != np.sign(self.c1.real):
                return None
        else:
            q, h11, h20, c1 = self.q, self.h11, self.h20, self.c1
        rho2 = -mu / c1.real
        if not rho2 > 0:
            return None
        rho = np.sqrt(rho2)
        th = 2 * np.pi * np.arange(n) / n
        e1 = np.exp(1j * th)[:, None]
        return (2 * rho * (q[None, :] * e1).real + rho2 * h11.real[None, :]
                + rho2 * (h20[None, :] * e1 ** 2).real)

    def has_lco(self, mu: float) -> bool:
        """Whether a small LCO exists at growth rate mu (1/s) of the flutter mode.

        The cycle radius squared is -mu / Re c1 at U_f: positive only above U_f
        (mu > 0) for a supercritical Hopf and only below it (mu < 0) for a subcritical.
        """
        return bool(-mu / self.c1.real > 0)

    def predict(self, speeds, local: bool = True) -> list[LcoPrediction]:
        """Predicted LCO at each speed (m/s); ``local`` as in :meth:`waveform`."""
        out = []
        for U in np.atleast_1d(np.asarray(speeds, dtype=float)):
            U = _checked_speed(U)
            mu, w = self.growth_rate(U)
            Z = self.waveform(U, local=local)
            if Z is None:
                rest_stable = mu < 0
                fill = 0.0 if rest_stable else float("nan")
                out.append(LcoPrediction(float(U), fill, fill, fill, fill, fill, fill,
                                         float("nan"), None))
                continue
            c1 = _reduce(self.model, U, self.omega)[5] if local else self.c1
            rho2 = -mu / c1.real
            mean = Z.mean(axis=0)
            amp = 0.5 * (Z.max(axis=0) - Z.min(axis=0))
            rms = np.sqrt(((Z - mean) ** 2).mean(axis=0))
            freq = (w + c1.imag * rho2) / (2 * np.pi)
            out.append(LcoPrediction(
                speed_mps=float(U), pitch_amplitude_rad=float(amp[ALPHA]),
                pitch_rms_rad=float(rms[ALPHA]), plunge_amplitude_m=float(amp[H]),
                plunge_rms_m=float(rms[H]), pitch_mean_rad=float(mean[ALPHA]),
                plunge_mean_m=float(mean[H]), frequency_hz=float(freq),
                stable=bool(c1.real < 0),
            ))
        return out

    def to_dict(self) -> dict:
        return {
            "flutter_speed_mps": self.flutter_speed_mps,
            "flutter_frequency_hz": self.flutter_frequency_hz,
            "criticality": self.criticality,
            "first_lyapunov_coefficient": self.first_lyapunov_coefficient,
            "c1": [self.c1.real, self.c1.imag],
            "mu_slope_per_m": self.mu_slope,
            "mu_slope_times_flutter_speed_per_s": self.mu_slope * self.flutter_speed_mps,
            "omega_slope_rad_per_m": self.omega_slope,
            "amplitude_coefficients": self.amplitude_coefficients,
            "offset_coefficients": self.offset_coefficients,
            "frequency_shift": self.frequency_shift,
        }


def _checked_speed(U: float) -> float:
    """U as a float, or ParameterError unless it is a finite speed >= 0 (m/s).

    0 (wind-off, e.g. the live estimator before the tunnel starts) is a physical speed;
    the command line asks for > 0.
    """
    U = float(U)
    if not (np.isfinite(U) and U >= 0):
        raise ParameterError(f"speed {U:g} m/s: a normal-form speed must be finite and >= 0")
    return U


def _force_columns(model: AeroelasticModel) -> tuple[np.ndarray, np.ndarray]:
    """Rates per unit plunge force (N) and per unit pitch moment (N m), (n,) each."""
    n = model.n_states
    vel = np.arange(1, n, 2)
    gF, gM = np.zeros(n), np.zeros(n)
    gF[vel] = -model.mass_inverse[:, 0]
    gM[vel] = -model.mass_inverse[:, 1]
    return gF, gM


def _reduce(model: AeroelasticModel, U: float, omega_hint: float | None):
    """Eigenpair of the flutter mode at speed U and the normal-form terms there.

    Returns (lambda, q, pl, h11, h20, c1) with <p, x> = pl @ x and <p, q> = 1. Away from
    U_f the same formulas hold with i w -> lambda(U) (the parameter-dependent normal
    form): h11 = (2 Re lambda - A)^-1 B2(q, qbar), h20 = (2 lambda - A)^-1 B2(q, q).
    """
    nl = model.nonlinearity
    A = model.state_matrix(float(U))
    lam, V = np.linalg.eig(A)
    if omega_hint is None:
        # the flutter pair: the eigenvalue with positive frequency closest to the axis
        k = int(np.argmin(np.where(lam.imag > 1e-9, np.abs(lam.real), np.inf)))
    else:
        k = int(np.argmin(np.abs(lam - 1j * omega_hint)))
    q = V[:, k]
    # scale q so its pitch entry is real-positive (only for readability of q itself)
    q = q * (abs(q[ALPHA]) / q[ALPHA]) if abs(q[ALPHA]) > 0 else q
    lt, U_left = np.linalg.eig(A.T)
    kl = int(np.argmin(np.abs(lt - lam[k])))
    pl = U_left[:, kl] / (U_left[:, kl] @ q)
    gF, gM = _force_columns(model)

    def B2(x: np.ndarray, y: np.ndarray) -> np.ndarray:
        # second derivative of N: pitch k_a1 alpha^2 (plunge force has no quadratic term)
        return gM * (2.0 * nl.k_a1 * x[ALPHA] * y[ALPHA])

    def C3(x: np.ndarray, y: np.ndarray, z: np.ndarray) -> np.ndarray:
        return (gM * (6.0 * nl.k_a2 * x[ALPHA] * y[ALPHA] * z[ALPHA])
                + gF * (6.0 * nl.k_h3 * x[H] * y[H] * z[H]))

    n = model.n_states
    qb = q.conj()
    h11 = np.linalg.solve(2.0 * lam[k].real * np.eye(n) - A, B2(q, qb))
    h20 = np.linalg.solve(2.0 * lam[k] * np.eye(n) - A, B2(q, q))
    c1 = complex(0.5 * (pl @ (C3(q, q, qb) + 2.0 * B2(q, h11) + B2(qb, h20))))
    if not np.isfinite(c1) or c1.real == 0.0:
        raise ParameterError(
            f"the first Lyapunov coefficient at U = {U:.4g} m/s is zero or undefined (no "
            "cubic or quadratic pitch/plunge stiffness): the normal form cannot set an LCO "
            "amplitude."
        )
    return complex(lam[k]), q, pl, h11.real, h20, c1


def hopf_normal_form(model: AeroelasticModel, flutter_speed_mps: float | None = None,
                     U_min: float = 0.05, U_max: float = 100.0) -> NormalForm:
    """Hopf normal form at the model's flutter speed (found in [U_min, U_max] m/s).

    Only smooth polynomial effects enter (pitch_quadratic_stiffness,
    pitch_cubic_stiffness, plunge_cubic_stiffness); free-play and Coulomb friction are
    non-smooth at the rest state and raise ParameterError.
    """
    nl = model.nonlinearity
    if nl.non_smooth_effects:
        which = nl.non_smooth_effects[0]
        raise ParameterError(
            f"effects.{which}: the Hopf normal form needs forces that are smooth at the rest "
            "state; use time integration or continuation for this effect."
        )
    U_f = float(flutter_speed_mps) if flutter_speed_mps is not None else \
        flutter_speed(model, U_min, U_max).flutter_speed_mps
    lam, q, pl, h11, h20, c1 = _reduce(model, U_f, None)
    omega = float(lam.imag)
    du = 1e-4 * max(U_f, 1.0)
    dB = (model.state_matrix(U_f + du) - model.state_matrix(U_f - du)) / (2 * du)
    dlam = complex(pl @ dB @ q)
    return NormalForm(model=model, flutter_speed_mps=U_f, omega=omega, mu_slope=dlam.real,
                      omega_slope=dlam.imag, c1=complex(c1), q=q, h11=h11.real, h20=h20)
