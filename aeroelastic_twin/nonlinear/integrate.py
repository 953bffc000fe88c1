"""Time integration of the nonlinear model: one speed, a speed schedule, or a batch.

Front door: :func:`simulate`. Speeds may be a number (m/s), an array of speeds (one
trajectory per speed, integrated together as a batch), or a callable U(t) such as a
:class:`~aeroelastic_twin.rig.schedule.SpeedSchedule`. A gust w_g(t) (m/s, upward) may be
added as a callable. :func:`step_block` is the streaming entry point of the simulator.

Method
------
The model has a Lur'e structure, Z' = B(U) Z + G f(Z) + e(U) w_g, where f holds at most
two scalar generalised forces (plunge force F_h in N, pitch moment M_a in N m; effects.py)
acting through the constant mass inverse. The integrator is an *exponential Adams
predictor-corrector* (PECE):

* the linear part is exact: E = expm(h B(U)), cached per speed and step;
* the scalar forcing u(t) = [f(Z(t)), w_g(t)] is replaced over each step by the
  polynomial through its past samples (predictor, order ``order``) and then through the
  predicted end value and the past samples (corrector, order ``order + 1``); the
  convolution integrals of those polynomials with e^{B(h - s)} are computed once, exactly,
  from one augmented matrix exponential (phi-functions);
* the method starts itself with a Picard (fixed-point) iteration over its first
  ``order`` steps, so no lower-order start spoils the accuracy.

A single trajectory is advanced by a small generated loop over Python floats (a few
microseconds per step); a batch of speeds by numpy arrays along a leading axis.
Accuracy for the smooth polynomial effects is about 1e-7 relative on a 20 s LCO at the
default 1 ms step; non-smooth effects (free-play clip, steep tanh friction) make the
forcing non-polynomial over a step, so the error there is O(h^2) near the kinks and the
step is reduced automatically for friction (see docs/nonlinear.md).
"""
from __future__ import annotations

import math
import weakref
from collections import OrderedDict
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from scipy.linalg import expm

from aeroelastic_twin.errors import SolverError
from aeroelastic_twin.physics.effects import COULOMB_SMOOTHING_RAD_S
from aeroelastic_twin.physics.model import ALPHA, ALPHA_DOT, H_DOT, AeroelasticModel, H

SpeedInput = float | np.ndarray | Callable[[float], float]

#: Predictor order (number of past forcing samples); the corrector has one more.
DEFAULT_ORDER = 5
#: Largest internal step (s) used when ``dt`` is not given.
DEFAULT_MAX_STEP = 1e-3
#: Speeds passed to step_block are rounded to this resolution (m/s) so that a slowly
#: ramping tunnel reuses cached step coefficients (far below airspeed-probe accuracy).
STREAM_SPEED_RESOLUTION = 1e-3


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
        """Plunge rate (m/s)."""
        return self.Z[..., H_DOT]

    @property
    def alpha(self) -> np.ndarray:
        """Pitch (rad, nose up)."""
        return self.Z[..., ALPHA]

    @property
    def alpha_dot(self) -> np.ndarray:
        """Pitch rate (rad/s)."""
        return self.Z[..., ALPHA_DOT]


# ---------------------------------------------------------------------------------
# Forcing channels and exact polynomial-convolution weights
# ---------------------------------------------------------------------------------
@dataclass(frozen=True)
class _Channels:
    """The scalar forcing channels of one model: force channels, then optionally gust."""

    force_rows: tuple[int, ...]     # 0: plunge force, 1: pitch moment (rows of M1)
    gust: bool

    @property
    def r(self) -> int:
        return len(self.force_rows) + int(self.gust)


def _channels(model: AeroelasticModel, gust: bool) -> _Channels:
    nl = model.nonlinearity
    rows = []
    if nl.k_h3:
        rows.append(0)
    if nl.k_a1 or nl.k_a2 or nl.freeplay or nl.M_f:
        rows.append(1)
    return _Channels(tuple(rows), bool(gust))


def _input_matrix(model: AeroelasticModel, ch: _Channels, U: np.ndarray) -> np.ndarray:
    """Columns of the forcing channels, shape U.shape + (n, r)."""
    U = np.asarray(U, dtype=float)
    n = model.n_states
    G = np.zeros(U.shape + (n, ch.r))
    vel = np.arange(1, n, 2)
    Minv = model.mass_inverse
    for c, row in enumerate(ch.force_rows):
        # generalized forces sit on the left-hand side: rate = -M1^-1 G
        G[..., vel, c] = -Minv[:, row]
    if ch.gust:
        G[..., :, ch.r - 1] = model.gust_input(U)
    return G


def _forces(model: AeroelasticModel, ch: _Channels, Z: np.ndarray) -> np.ndarray:
    """Force-channel values f(Z), shape Z.shape[:-1] + (n_force,)."""
    nl = model.nonlinearity
    out = np.empty(Z.shape[:-1] + (len(ch.force_rows),))
    for c, row in enumerate(ch.force_rows):
        if row == 0:
            out[..., c] = nl.plunge_force(Z[..., H])
        else:
            out[..., c] = nl.pitch_moment(Z[..., ALPHA], Z[..., ALPHA_DOT])
    return out


def expm_small(A: np.ndarray) -> np.ndarray:
    """Batched exponential of small matrices (..., m, m): scaling and squaring with a
    degree-12 Taylor polynomial (truncation below 3e-14 after scaling to norm <= 1/2).
    One numpy call per term for the whole batch, unlike scipy's per-matrix loop."""
    norm = float(np.max(np.sum(np.abs(A), axis=-1))) if A.size else 0.0
    s = max(0, int(np.ceil(np.log2(norm / 0.5)))) if norm > 0.5 else 0
    X = A / (2.0 ** s)
    m = A.shape[-1]
    term = np.broadcast_to(np.eye(m), A.shape).copy()
    out = term.copy()
    for k in range(1, 13):
        term = term @ X / k
        out = out + term
    for _ in range(s):
        out = out @ out
    return out


def polynomial_convolution_weights(B: np.ndarray, G: np.ndarray, tau: float,
                                   nodes: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Exact step coefficients for Z' = B Z + G u(t) with u a polynomial in time.

    Parameters
    ----------
    B : (..., n, n) state matrix (1/s). G : (..., n, r) input columns.
    tau : step length (s). nodes : (K,) times (s, relative to the step start) at which
        u is sampled; u is the degree K-1 Lagrange polynomial through those samples.

    Returns
    -------
    E : (..., n, n) = expm(tau B). W : (..., K, n, r) with
        Z(tau) = E Z(0) + sum_i W[i] u(nodes[i]).

    Notes
    -----
    With sigma = s / tau, int_0^tau e^{B(tau-s)} G sigma^m ds = m! tau phi_{m+1}(tau B) G;
    all tau phi_j(tau B) G come from one exponential of the augmented matrix
    [[tau B, tau G, 0..], [0, 0, I, 0..], ..., [0 .. 0]] (top block row).
    """
    B = np.asarray(B, dtype=float)
    G = np.asarray(G, dtype=float)
    nodes = np.asarray(nodes, dtype=float)
    n, r = G.shape[-2:]
    K = nodes.size
    N = n + K * r
    A = np.zeros(B.shape[:-2] + (N, N))
    A[..., :n, :n] = tau * B
    A[..., :n, n:n + r] = tau * G
    for j in range(K - 1):
        A[..., n + j * r:n + (j + 1) * r, n + (j + 1) * r:n + (j + 2) * r] = np.eye(r)
    X = expm_small(A) if A.ndim > 2 else expm(A)
    E = X[..., :n, :n]
    blocks = np.stack([X[..., :n, n + j * r:n + (j + 1) * r] for j in range(K)], axis=-3)
    # Lagrange basis in sigma: l_i(sigma) = sum_m C[m, i] sigma^m
    C = np.linalg.inv(np.vander(nodes / tau, K, increasing=True))
    fact = np.array([math.factorial(m) for m in range(K)], dtype=float)
    W = np.einsum("mi,m,...mnr->...inr", C, fact, blocks)
    return E, W


@dataclass(frozen=True)
class _StepCoefficients:
    """Coefficients of one step of the PECE scheme at one (or a batch of) speed(s)."""

    E: np.ndarray    # (..., n, n)
    Wp: np.ndarray   # (..., p, n, r): predictor, samples at 0, -h, ..., -(p-1)h
    Wc: np.ndarray   # (..., p+1, n, r): corrector, samples at h, 0, ..., -(p-1)h
    Es: np.ndarray   # (..., p, n, n): start block, expm(j h B), j = 1..p
    Ws: np.ndarray   # (..., p, p+1, n, r): start block weights, samples at 0, h, ..., p h


def _step_coefficients(model: AeroelasticModel, ch: _Channels, U, h: float,
                       order: int, start: bool = True) -> _StepCoefficients:
    U = np.asarray(U, dtype=float)
    B = model.state_matrices(U)
    G = _input_matrix(model, ch, U)
    p = order
    E, Wp = polynomial_convolution_weights(B, G, h, -h * np.arange(p))
    _, Wc = polynomial_convolution_weights(B, G, h, h * np.arange(1, -p, -1))
    if not start:
        return _StepCoefficients(E, Wp, Wc, np.empty(0), np.empty(0))
    start_nodes = h * np.arange(p + 1)
    Es, Ws = [], []
    for j in range(1, p + 1):
        Ej, Wj = polynomial_convolution_weights(B, G, j * h, start_nodes)
        Es.append(Ej)
        Ws.append(Wj)
    return _StepCoefficients(E, Wp, Wc, np.stack(Es, axis=-3), np.stack(Ws, axis=-4))


# Per-model cache of step coefficients: (channels, speed, h, order) -> coefficients.
_CACHE: "weakref.WeakKeyDictionary[AeroelasticModel, OrderedDict]" = weakref.WeakKeyDictionary()
_CACHE_SIZE = 512


def _cached_coefficients(model: AeroelasticModel, ch: _Channels, U: float, h: float,
                         order: int) -> _StepCoefficients:
    cache = _CACHE.setdefault(model, OrderedDict())
    key = (ch, float(U), float(h), int(order))
    hit = cache.get(key)
    if hit is not None:
        cache.move_to_end(key)
        return hit
    coeffs = _step_coefficients(model, ch, float(U), h, order)
    cache[key] = coeffs
    if len(cache) > _CACHE_SIZE:
        cache.popitem(last=False)
    return coeffs


# ---------------------------------------------------------------------------------
# Start: Picard iteration over the first p steps
# ---------------------------------------------------------------------------------
def _start(model: AeroelasticModel, ch: _Channels, co: _StepCoefficients, Z0: np.ndarray,
           g: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
    """States Z_1..Z_p (p, ..., n) and forcing samples u_0..u_p (p+1, ..., r).

    Solves Z_j = E(jh) Z_0 + sum_i W_j,i u_i, u_i = f(Z_i) by fixed-point iteration;
    the map contracts because the nonlinear stiffness times (p h)^2 is small.
    ``g`` holds gust samples at 0, h, ..., p h (shape (p+1,)) or None.
    """
    p = co.Es.shape[-3]
    nf = len(ch.force_rows)
    batch = Z0.shape[:-1]
    u = np.zeros((p + 1,) + batch + (ch.r,))
    if ch.gust:
        u[..., nf] = g.reshape((p + 1,) + (1,) * len(batch))
    if nf:
        u[..., :nf] = _forces(model, ch, Z0)[None]
    # linear part of every start state, once
    lin = np.einsum("...jnm,...m->j...n", co.Es, Z0)
    Zs = lin
    for _ in range(200):
        Zs = lin + np.einsum("...jinr,i...r->j...n", co.Ws, u)
        if not nf:
            break
        u_new = _forces(model, ch, Zs)
        change = float(np.max(np.abs(u_new - u[1:, ..., :nf]))) if u_new.size else 0.0
        u[1:, ..., :nf] = u_new
        if not np.isfinite(change):
            break
        if change <= 1e-15 * (1.0 + float(np.max(np.abs(u_new)))):
            Zs = lin + np.einsum("...jinr,i...r->j...n", co.Ws, u)
            break
    else:
        raise SolverError(
            "the start iteration of the exponential Adams scheme did not converge in 200 "
            "sweeps; reduce dt."
        )
    if not np.all(np.isfinite(Zs)):
        raise SolverError("integration diverged during the first steps (state no longer finite); "
                          "reduce dt or check the parameters.")
    return Zs, u


# ---------------------------------------------------------------------------------
# Scalar kernel: generated loop over Python floats (one trajectory)
# ---------------------------------------------------------------------------------
_KERNELS: dict[tuple, Callable] = {}


def _force_expressions(model: AeroelasticModel, ch: _Channels) -> list[str]:
    """Python-float expressions of the force channels in terms of h_, a_, ad_."""
    nl = model.nonlinearity
    exprs = []
    for row in ch.force_rows:
        if row == 0:
            exprs.append(f"{nl.k_h3!r}*h_*h_*h_")
        else:
            e = f"({nl.k_a1!r} + {nl.k_a2!r}*a_)*a_*a_"
            if nl.freeplay:
                d = nl.freeplay
                e += f" - {nl.k_a0!r}*({d!r} if a_ > {d!r} else ({-d!r} if a_ < {-d!r} else a_))"
            if nl.M_f:
                e += f" + {nl.M_f!r}*_tanh(ad_*{1.0 / COULOMB_SMOOTHING_RAD_S!r})"
            exprs.append(e)
    return exprs


def _kernel(model: AeroelasticModel, ch: _Channels, n: int, p: int) -> Callable:
    exprs = _force_expressions(model, ch)
    key = (n, p, ch, tuple(exprs))
    fn = _KERNELS.get(key)
    if fn is not None:
        return fn
    r, nf = ch.r, len(exprs)
    needs = {H: "h_", ALPHA: "a_", ALPHA_DOT: "ad_"}
    used = [i for i, name in needs.items() if any(name in e for e in exprs)]
    E = [f"e{i}_{j}" for i in range(n) for j in range(n)]
    Wp = [f"p{c}_{j}_{i}" for j in range(p) for i in range(n) for c in range(r)]
    Wc = [f"c{c}_{j}_{i}" for j in range(p + 1) for i in range(n) for c in range(r)]
    z = [f"z{i}" for i in range(n)]
    L = ["def kernel(zin, hist, cf, nsteps, g, out):",
         f"    ({', '.join(E + Wp + Wc)},) = cf",
         f"    ({', '.join(z)},) = zin"]
    for c in range(r):
        L.append(f"    ({', '.join(f'u{c}_{j}' for j in range(p))},) = hist[{c}]")
    L.append("    app = out.append")
    L.append("    for k in range(nsteps):")
    for i in range(n):
        L.append(f"        y{i} = " + " + ".join(f"e{i}_{j}*z{j}" for j in range(n)))
    for i in used:
        terms = [f"p{c}_{j}_{i}*u{c}_{j}" for j in range(p) for c in range(r)]
        L.append(f"        {needs[i]} = " + " + ".join([f"y{i}"] + terms))
    for c in range(nf):
        L.append(f"        s{c} = {exprs[c]}")
    if ch.gust:
        L.append(f"        s{r - 1} = g[k + 1]")
    for i in range(n):
        terms = [f"c{c}_0_{i}*s{c}" for c in range(r)]
        terms += [f"c{c}_{j + 1}_{i}*u{c}_{j}" for j in range(p) for c in range(r)]
        L.append(f"        z{i} = " + " + ".join([f"y{i}"] + terms))
    for i in used:
        L.append(f"        {needs[i]} = z{i}")
    for c in range(r):
        for j in range(p - 1, 0, -1):
            L.append(f"        u{c}_{j} = u{c}_{j - 1}")
        L.append(f"        u{c}_0 = {exprs[c] if c < nf else f's{c}'}")
    L.append(f"        app(({', '.join(z)},))")
    L.append(f"    return ({', '.join(z)},), [[{'], ['.join(', '.join(f'u{c}_{j}' for j in range(p)) for c in range(r))}]]"
             if r else f"    return ({', '.join(z)},), []")
    namespace: dict = {"_tanh": math.tanh}
    exec(compile("\n".join(L), f"<aeroelastic_twin kernel n={n} p={p} r={r}>", "exec"), namespace)
    fn = namespace["kernel"]
    _KERNELS[key] = fn
    return fn


def _flat(co: _StepCoefficients) -> tuple[float, ...]:
    """Coefficient tuple in the kernel's unpacking order."""
    # Wp[j, i, c] ordering j, i, c matches the generated names p{c}_{j}_{i}
    return tuple(np.concatenate([co.E.ravel(), co.Wp.ravel(), co.Wc.ravel()]).tolist())


def _run_scalar(model: AeroelasticModel, ch: _Channels, co: _StepCoefficients, Z: np.ndarray,
                hist: np.ndarray, nsteps: int, g: np.ndarray | None) -> tuple[list, np.ndarray, np.ndarray]:
    """Advance one state ``nsteps`` steps. hist: (p, r) newest first. Returns (states, Z, hist)."""
    p = co.Wp.shape[0]
    fn = _kernel(model, ch, model.n_states, p)
    out: list = []
    gl = g.tolist() if g is not None else None
    zend, hl = fn(Z.tolist(), hist.T.tolist(), _flat(co), nsteps, gl, out)
    hist_new = np.array(hl, dtype=float).T.reshape(p, ch.r) if ch.r else np.zeros((p, 0))
    return out, np.array(zend), hist_new


# ---------------------------------------------------------------------------------
# Batch kernel: numpy along a leading axis of speeds
# ---------------------------------------------------------------------------------
def _run_batch(model: AeroelasticModel, ch: _Channels, co: _StepCoefficients, Z: np.ndarray,
               hist: np.ndarray, nsteps: int, g: np.ndarray | None, step0: int, every: int,
               out: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Advance states Z (nb, n), history hist (p, nb, r) newest first, from global step
    ``step0``; the state after global step s is stored in out[s // every] when
    s % every == 0."""
    nf = len(ch.force_rows)
    p = co.Wp.shape[-3]
    E = co.E
    nb, n = Z.shape
    r = ch.r
    # Fold the history sum into one matmul per step: (nb, n, p r) @ (nb, p r)
    Wp = np.moveaxis(co.Wp, -3, -2).reshape(nb, n, p * r)
    Wc0 = co.Wc[:, 0]
    Wch = np.moveaxis(co.Wc[:, 1:], -3, -2).reshape(nb, n, p * r)
    H_ = np.moveaxis(hist, 0, 1).reshape(nb, p * r).copy()   # newest first per speed
    ustar = np.zeros((nb, r))
    for k in range(nsteps):
        y = np.einsum("bij,bj->bi", E, Z)
        if nf:
            Zp = y + np.einsum("bij,bj->bi", Wp, H_)
            ustar[:, :nf] = _forces(model, ch, Zp)
        if ch.gust:
            ustar[:, nf] = g[k + 1]
        Z = y + np.einsum("bir,br->bi", Wc0, ustar) + np.einsum("bij,bj->bi", Wch, H_)
        if r:
            H_[:, r:] = H_[:, :-r].copy()
        if nf:
            H_[:, :nf] = _forces(model, ch, Z)
        if ch.gust:
            H_[:, nf] = g[k + 1]
        s = step0 + k + 1
        if s % every == 0:
            out[s // every] = Z
    return Z, np.moveaxis(H_.reshape(nb, p, r), 1, 0)


# ---------------------------------------------------------------------------------
# Front door
# ---------------------------------------------------------------------------------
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


def _max_step(model: AeroelasticModel, dt: float | None) -> float:
    """Internal step bound (s): the user's dt, else the default, tightened for friction."""
    h = DEFAULT_MAX_STEP if dt is None else float(dt)
    nl = model.nonlinearity
    if nl.M_f:
        # smoothed friction acts like a damper of M_f / eps (N m s/rad); keep h L << 1
        L = nl.M_f / COULOMB_SMOOTHING_RAD_S * abs(model.mass_inverse[1, 1])
        h = min(h, 0.1 / L)
    return h


def _check_finite(Z: np.ndarray, t: float, h: float) -> None:
    if not np.all(np.isfinite(Z)):
        raise SolverError(
            f"integration diverged by t = {t:.4f} s (state no longer finite); "
            f"reduce dt = {h:.3g} s or check the parameters."
        )


def simulate(model: AeroelasticModel, duration: float, Z0: np.ndarray | None = None,
             U: SpeedInput = 0.0, *, dt: float | None = None, output_rate: float = 1000.0,
             t0: float = 0.0, gust: Callable[[float], float] | None = None,
             order: int = DEFAULT_ORDER) -> Trajectory:
    """Integrate the model for ``duration`` seconds, sampling at ``output_rate`` Hz.

    Parameters
    ----------
    model : the aeroelastic model (any effects).
    duration : s. Z0 : one state (n,) or, for a batch, (batch, n) or (n,) broadcast;
        default rest.
    U : speed (m/s): a number, a 1-D array (a batch of trajectories), or a callable U(t)
        (held at each step's mid-time).
    dt : largest internal step (s); the step used divides the output interval.
        Default 1 ms (smaller with strong Coulomb friction).
    output_rate : Hz. t0 : start time (s). gust : callable w_g(t) (m/s, upward), sampled
        at every internal step, called in increasing time order.
    order : predictor order p of the exponential Adams scheme (corrector p + 1).

    Returns
    -------
    Trajectory with samples at t0 + k / output_rate, k = 0 .. floor(duration * rate).
    """
    if not (np.isfinite(duration) and duration > 0):
        raise ValueError(f"duration = {duration} s must be positive.")
    if not (np.isfinite(output_rate) and output_rate > 0):
        raise ValueError(f"output_rate = {output_rate} Hz must be positive.")
    if dt is not None and not (np.isfinite(dt) and dt > 0):
        raise ValueError(f"dt = {dt} s must be positive.")
    if not (isinstance(order, int) and 1 <= order <= 8):
        raise ValueError(f"order = {order!r} must be an integer from 1 to 8.")
    speed, batch = _speed_function(U)
    n = model.n_states
    Z = np.array(model.zero_state() if Z0 is None else Z0, dtype=float)
    if batch:
        nb = np.asarray(speed(t0)).size
        Z = np.broadcast_to(Z, (nb, n)).copy()
    if Z.shape[-1] != n or Z.ndim > 2 or (not batch and Z.ndim != 1):
        raise ValueError(f"initial state has shape {Z.shape}; the model has {n} states.")
    out_dt = 1.0 / output_rate
    every = max(1, int(np.ceil(out_dt / _max_step(model, dt) - 1e-9)))
    h = out_dt / every
    n_out = int(np.floor(duration * output_rate + 1e-9)) + 1
    nsteps = (n_out - 1) * every
    t_out = t0 + np.arange(n_out) * out_dt
    ch = _channels(model, gust is not None)
    p = order
    g = None
    if gust is not None:
        g = np.array([float(gust(t0 + k * h)) for k in range(nsteps + p + 1)])

    if batch:
        speeds = np.asarray(speed(t0), dtype=float)
        co = _step_coefficients(model, ch, speeds, h, p)
        Z_out = np.empty((n_out,) + Z.shape)
        Z_out[0] = Z
        Zs, u = _start(model, ch, co, Z, None if g is None else g[:p + 1])
        for j in range(1, min(p, nsteps) + 1):
            if j % every == 0:
                Z_out[j // every] = Zs[j - 1]
        if nsteps > p:
            _run_batch(model, ch, co, Zs[-1], u[::-1][:p], nsteps - p,
                       None if g is None else g[p:], p, every, Z_out)
        _check_finite(Z_out, t_out[-1], h)
        U_out = np.broadcast_to(speeds, (n_out, speeds.size)).copy()
        return Trajectory(t=t_out, Z=Z_out, U=U_out, state_names=model.state_names)

    # one trajectory: constant speed, or a callable held at step mid-times
    if callable(U):
        t_mid = t0 + (np.arange(nsteps + p) + 0.5) * h
        try:
            u_steps = np.asarray(U(t_mid), dtype=float)
            if u_steps.shape != t_mid.shape:
                raise TypeError
        except (TypeError, ValueError):
            u_steps = np.array([float(U(t)) for t in t_mid])
        if not np.all(np.isfinite(u_steps)) or np.any(u_steps < 0):
            raise ValueError("the speed schedule U(t) returned a negative or non-finite speed (m/s).")
    else:
        u_steps = np.full(nsteps + p, float(speed(t0)))
    states = _integrate_runs(model, ch, Z, u_steps, h, p, nsteps, g)
    Z_out = np.empty((n_out, n))
    Z_out[0] = Z
    Z_out[1:] = states[every - 1::every][:n_out - 1]
    _check_finite(Z_out, t_out[-1], h)
    U_out = np.asarray(speed(t_out), dtype=float) if callable(U) else np.full(n_out, float(speed(t0)))
    if U_out.shape != t_out.shape:
        U_out = np.array([float(speed(t)) for t in t_out])
    return Trajectory(t=t_out, Z=Z_out, U=U_out, state_names=model.state_names)


def _integrate_runs(model: AeroelasticModel, ch: _Channels, Z: np.ndarray, u_steps: np.ndarray,
                    h: float, p: int, nsteps: int, g: np.ndarray | None) -> np.ndarray:
    """States after each of ``nsteps`` steps (nsteps, n), speed u_steps[k] over step k."""
    n = model.n_states
    states = np.empty((max(nsteps, p), n))
    # start block at the first speed (the start spans p steps; speeds there are held)
    co = _cached_coefficients(model, ch, u_steps[0], h, p)
    Zs, u = _start(model, ch, co, Z, None if g is None else g[:p + 1])
    states[:p] = Zs
    hist = u[::-1][:p]            # (p, r) newest first
    Zc = Zs[-1]
    k = p
    # runs of equal speed share one kernel call
    change = np.nonzero(np.diff(u_steps[p:nsteps]) != 0)[0] + 1 + p if nsteps > p else []
    bounds = [p] + list(change) + [nsteps]
    run_speeds = np.array([u_steps[a] for a in bounds[:-1]])
    uniq, inverse = np.unique(run_speeds, return_inverse=True)
    if uniq.size > 8:
        # a ramp: coefficients for all distinct speeds at once, in chunks
        parts = [_step_coefficients(model, ch, uniq[i:i + 2048], h, p, start=False)
                 for i in range(0, uniq.size, 2048)]
        table = [_StepCoefficients(*(np.concatenate([getattr(c, f) for c in parts]) if f in ("E", "Wp", "Wc")
                                     else None for f in ("E", "Wp", "Wc", "Es", "Ws")))]
    for r_i, (a, b) in enumerate(zip(bounds[:-1], bounds[1:])):
        if b <= a:
            continue
        if uniq.size > 8:
            j = inverse[r_i]
            t0 = table[0]
            co = _StepCoefficients(t0.E[j], t0.Wp[j], t0.Wc[j], t0.Es, t0.Ws)
        else:
            co = _cached_coefficients(model, ch, u_steps[a], h, p)
        out, Zc, hist = _run_scalar(model, ch, co, Zc, hist, b - a, None if g is None else g[a:])
        states[a:b] = out
        k = b
        if not all(math.isfinite(x) for x in out[-1]):
            _check_finite(np.asarray(out[-1]), k * h, h)
    return states[:nsteps]


# Streaming state carried between step_block calls: if a call starts exactly where the
# previous one ended (same model, step and state), the multistep history is reused, so
# block-by-block streaming equals one continuous integration.
_STREAM: "weakref.WeakKeyDictionary[AeroelasticModel, tuple]" = weakref.WeakKeyDictionary()


def step_block(model: AeroelasticModel, Z0: np.ndarray, dt: float, U: np.ndarray,
               w_g: np.ndarray | None = None, substeps: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """Advance one state through len(U) consecutive samples of step ``dt`` (s).

    Speed U[k] (m/s) and gust w_g[k] (m/s) are held over sample interval k (zero-order
    hold, as a sampled tunnel would apply them); speeds are rounded to
    STREAM_SPEED_RESOLUTION. Returns (Z, dZ): the states at the end of each interval,
    shape (len(U), n), and their rates (for accelerations such as h''). ``substeps``
    internal steps are taken per sample (1 is accurate to ~1e-7 at dt = 1 ms).
    This is the streaming entry point used by the simulator, one block at a time.
    """
    U = np.asarray(U, dtype=float)
    w = np.zeros_like(U) if w_g is None else np.asarray(w_g, dtype=float)
    if U.ndim != 1 or w.shape != U.shape:
        raise ValueError("U and w_g must be 1-D arrays of the same length (one per sample).")
    if not (np.isfinite(dt) and dt > 0):
        raise ValueError(f"dt = {dt} s must be positive.")
    if not (isinstance(substeps, (int, np.integer)) and substeps >= 1):
        raise ValueError(f"substeps = {substeps!r} must be a positive integer.")
    n = model.n_states
    Z = np.array(Z0, dtype=float)
    if Z.shape != (n,):
        raise ValueError(f"Z0 has shape {Z.shape}; the model has {n} states.")
    if U.size == 0:
        return np.empty((0, n)), np.empty((0, n))
    h = dt / substeps
    p = DEFAULT_ORDER
    use_gust = bool(np.any(w))
    ch = _channels(model, True) if use_gust else _channels(model, False)
    Uq = np.round(U / STREAM_SPEED_RESOLUTION) * STREAM_SPEED_RESOLUTION
    us = np.repeat(Uq, substeps)
    gs = np.repeat(w, substeps)
    Z_out = np.empty((U.size, n))
    prev = _STREAM.get(model)
    if prev is not None and prev[0] == (ch, h) and np.array_equal(prev[1], Z):
        hist, Zc = prev[2], Z
        k = 0
    else:
        co = _cached_coefficients(model, ch, us[0], h, p)
        g0 = np.full(p + 1, gs[0]) if use_gust else None
        Zs, u = _start(model, ch, co, Z, g0)
        hist = u[::-1][:p]
        # the start block covers p steps at the first speed and gust sample
        k = min(p, us.size)
        states = Zs[:k]
        Zc = Zs[k - 1]
        if k < p:
            # fewer steps than the start block: restart next time
            hist = None
        for j in range(substeps - 1, k, substeps):
            Z_out[j // substeps] = states[j]
    total = us.size
    a = k
    while a < total and hist is not None:
        b = a + 1
        while b < total and us[b] == us[a]:
            b += 1
        co = _cached_coefficients(model, ch, us[a], h, p)
        # gust samples g[j + 1] are the values at the end of step a + j (held)
        g = np.concatenate([[gs[a]], gs[a:b]]) if use_gust else None
        out, Zc, hist = _run_scalar(model, ch, co, Zc, hist, b - a, g)
        for j in range(a, b):
            if (j + 1) % substeps == 0:
                Z_out[j // substeps] = out[j - a]
        a = b
    if hist is None:
        # very short block: a fresh start covered it
        for j in range(substeps - 1, total, substeps):
            Z_out[j // substeps] = Zs[j]
        _STREAM.pop(model, None)
    else:
        _STREAM[model] = ((ch, h), Z_out[-1].copy(), hist)
    if not np.all(np.isfinite(Z_out)):
        raise SolverError("integration diverged (state no longer finite); check the parameters.")
    dZ_out = model.rhs(Z_out, U, w)
    return Z_out, dZ_out
