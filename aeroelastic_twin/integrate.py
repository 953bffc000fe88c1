"""Time integration of the nonlinear model: one speed, a speed schedule, or a batch.

Front door: :func:`simulate`. Speeds may be a number (m/s), an array of speeds (one
trajectory per speed, integrated together as a batch), or a callable U(t) such as a
:class:`~aeroelastic_twin.schedule.SpeedSchedule`. A gust w_g(t) (m/s, upward) may be
added as a callable.
"""
from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from .errors import SolverError
from .model import ALPHA, ALPHA_DOT, H, H_DOT, AeroelasticModel

SpeedInput = float | np.ndarray | Callable[[float], float]


@dataclass(frozen=True)
class Trajectory:
    """Sampled response.

    Attributes
    ----------
    t : (N,) s. Z : (N, n) or (N, batch, n) states. U : (N,) or (N, batch) speeds (m/s).
    state_names : names of the state columns.
    """

    t: np.ndarray
    Z: np.ndarray
    U: np.ndarray
    state_names: tuple[str, ...]

    @property
    def h(self) -> np.ndarray:
        """Plunge (m, positive down)."""
        return self.Z[..., H]

    @property
    def h_dot(self) -> np.ndarray:
        return self.Z[..., H_DOT]

    @property
    def alpha(self) -> np.ndarray:
        """Pitch (rad, nose up)."""
        return self.Z[..., ALPHA]

    @property
    def alpha_dot(self) -> np.ndarray:
        return self.Z[..., ALPHA_DOT]


def _speed_function(U: SpeedInput) -> tuple[Callable[[float], np.ndarray | float], bool]:
    """Return (U(t), is_batch)."""
    if callable(U):
        return U, False
    arr = np.asarray(U, dtype=float)
    if not np.all(np.isfinite(arr)) or np.any(arr < 0):
        raise ValueError(f"speed U = {U!r} m/s must be finite and non-negative.")
    if arr.ndim == 0:
        value = float(arr)
        return (lambda t: value), False
    if arr.ndim != 1:
        raise ValueError("a batch of speeds must be a 1-D array (m/s).")
    return (lambda t: arr), True


def simulate(model: AeroelasticModel, duration: float, Z0: np.ndarray | None = None,
             U: SpeedInput = 0.0, *, dt: float = 5e-4, output_rate: float = 1000.0,
             t0: float = 0.0, gust: Callable[[float], float] | None = None) -> Trajectory:
    """Integrate the model for ``duration`` seconds, sampling at ``output_rate`` Hz.

    Classical fixed-step RK4 with step ``dt`` (s) chosen so that output samples fall on
    steps. ``Z0`` is one state (n,) or, for a batch, (batch, n) or (n,) broadcast.
    """
    if not (np.isfinite(duration) and duration > 0):
        raise ValueError(f"duration = {duration} s must be positive.")
    if not (np.isfinite(output_rate) and output_rate > 0):
        raise ValueError(f"output_rate = {output_rate} Hz must be positive.")
    if not (np.isfinite(dt) and dt > 0):
        raise ValueError(f"dt = {dt} s must be positive.")
    speed, batch = _speed_function(U)
    n = model.n_states
    if Z0 is None:
        Z0 = model.zero_state()
    Z = np.array(Z0, dtype=float)
    if batch:
        nb = np.asarray(speed(t0)).size
        Z = np.broadcast_to(Z, (nb, n)).copy()
    if Z.shape[-1] != n:
        raise ValueError(f"initial state has {Z.shape[-1]} entries; the model has {n} states.")
    out_dt = 1.0 / output_rate
    substeps = max(1, int(np.ceil(out_dt / dt - 1e-9)))
    h = out_dt / substeps
    n_out = int(np.floor(duration * output_rate + 1e-9)) + 1
    t_out = t0 + np.arange(n_out) * out_dt
    Z_out = np.empty((n_out,) + Z.shape)
    U_out = np.empty((n_out,) + np.shape(speed(t0)))
    w = gust if gust is not None else (lambda t: 0.0)

    def f(t: float, Zs: np.ndarray) -> np.ndarray:
        return model.rhs(Zs, speed(t), w(t))

    t = t0
    Z_out[0], U_out[0] = Z, speed(t0)
    for k in range(1, n_out):
        for _ in range(substeps):
            k1 = f(t, Z)
            k2 = f(t + h / 2, Z + h / 2 * k1)
            k3 = f(t + h / 2, Z + h / 2 * k2)
            k4 = f(t + h, Z + h * k3)
            Z = Z + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
            t += h
        t = t0 + k * out_dt  # no drift from summing h
        Z_out[k], U_out[k] = Z, speed(t)
        if not np.all(np.isfinite(Z)):
            raise SolverError(
                f"integration diverged at t = {t:.4f} s (state no longer finite); "
                f"reduce dt = {h:.3g} s or check the parameters."
            )
    return Trajectory(t=t_out, Z=Z_out, U=U_out, state_names=model.state_names)


def step_block(model: AeroelasticModel, Z0: np.ndarray, dt: float, U: np.ndarray,
               w_g: np.ndarray | None = None, substeps: int = 2) -> tuple[np.ndarray, np.ndarray]:
    """Advance one state through len(U) consecutive samples of step ``dt`` (s).

    Speed U[k] (m/s) and gust w_g[k] (m/s) are held over sample interval k (zero-order
    hold, as a sampled tunnel would apply them). Returns (Z, dZ): the states at the end
    of each interval, shape (len(U), n), and their rates (for accelerations such as h'').
    This is the streaming entry point used by the simulator, one block at a time.
    """
    U = np.asarray(U, dtype=float)
    w = np.zeros_like(U) if w_g is None else np.asarray(w_g, dtype=float)
    if U.ndim != 1 or w.shape != U.shape:
        raise ValueError("U and w_g must be 1-D arrays of the same length (one per sample).")
    Z = np.array(Z0, dtype=float)
    h = dt / substeps
    Z_out = np.empty((U.size, model.n_states))
    dZ_out = np.empty_like(Z_out)
    for k in range(U.size):
        u, g = U[k], w[k]
        for _ in range(substeps):
            k1 = model.rhs(Z, u, g)
            k2 = model.rhs(Z + h / 2 * k1, u, g)
            k3 = model.rhs(Z + h / 2 * k2, u, g)
            k4 = model.rhs(Z + h * k3, u, g)
            Z = Z + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        Z_out[k] = Z
        dZ_out[k] = model.rhs(Z, u, g)
    if not np.all(np.isfinite(Z_out)):
        raise SolverError("integration diverged (state no longer finite); check the parameters.")
    return Z_out, dZ_out
