"""Time integration of the nonlinear model: one speed, a speed schedule, or a batch.

Front door: :func:`simulate`. Speeds may be a number (m/s), an array of speeds (one
trajectory per speed, integrated together as a batch), or a callable U(t) such as a
:class:`~aeroelastic_twin.rig.schedule.SpeedSchedule`. A gust w_g(t) (m/s, upward) may be
added as a callable. :func:`simulate_many` integrates many models (sessions, candidate
parameter sets) at once; :func:`step_block` is the streaming entry point of the simulator.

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
  and predictor and corrector share one augmented matrix exponential (phi-functions);
* the method starts itself with a Picard (fixed-point) iteration over its first
  ``order`` steps, so no lower-order start spoils the accuracy; its coefficients (one more
  exponential, batched over the p start steps) are made only where a run (re)starts.

A new speed therefore costs one small batched exponential (:func:`expm_small`, numpy
only; scipy's expm costs milliseconds per matrix when OpenBLAS threads contend), about
0.1 ms, and the new speeds of one streamed block share one call (bench_nonlinear.py ramp).

Every path (one trajectory, a batch of speeds, many models, streaming) runs the same
compiled loop over a leading batch axis (:func:`compiled_kernel`): generated once from the
effects registry, compiled by numba and cached on disk (about 0.1-0.2 us per step).
Accuracy for the smooth polynomial effects is about 1e-7 relative on a 20 s LCO at the
default 1 ms step; non-smooth effects (free-play clip, steep tanh friction) make the
forcing non-polynomial over a step, so the error there is O(h^2) near the kinks and the
step is reduced automatically for friction (see docs/nonlinear.md).
"""
from __future__ import annotations

import hashlib
import importlib.util
import math
import os
import sys
import tempfile
import weakref
from collections import OrderedDict
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from aeroelastic_twin.errors import SolverError
from aeroelastic_twin.physics.effects import COULOMB_SMOOTHING_RAD_S, kernel_source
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
    return _Channels(model.nonlinearity.rows, bool(gust))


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
        out[..., c] = nl.row_force(row, Z[..., H], Z[..., H_DOT], Z[..., ALPHA], Z[..., ALPHA_DOT])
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


def _phi_blocks(B: np.ndarray, G: np.ndarray, taus: np.ndarray, K: int) -> tuple[np.ndarray, np.ndarray]:
    """E = expm(tau B) and the K convolution blocks of one augmented exponential per tau.

    Parameters
    ----------
    B : (..., n, n) state matrix (1/s). G : (..., n, r) input columns.
    taus : (J,) step lengths (s). K : number of blocks (polynomial degree K - 1).

    Returns
    -------
    E : (..., J, n, n). X : (..., J, K, n, r), X[m] = int_0^tau e^{B(tau-s)} G sigma^m ds / m!
    with sigma = s / tau, i.e. tau phi_{m+1}(tau B) G.

    Notes
    -----
    All blocks come from expm of [[tau B, tau G, 0..], [0, 0, I, 0..], ..., [0 .. 0]]
    (top block row); every tau and every batch member goes through one batched
    :func:`expm_small` call (scipy's expm loops in Python and costs ms per matrix).
    """
    n, r = G.shape[-2:]
    N = n + K * r
    tau = np.asarray(taus, dtype=float)[:, None, None]
    A = np.zeros(B.shape[:-2] + (tau.shape[0], N, N))
    A[..., :n, :n] = tau * B[..., None, :, :]
    A[..., :n, n:n + r] = tau * G[..., None, :, :]
    for j in range(K - 1):
        A[..., n + j * r:n + (j + 1) * r, n + (j + 1) * r:n + (j + 2) * r] = np.eye(r)
    X = expm_small(A)
    top = X[..., :n, n:].reshape(X.shape[:-2] + (n, K, r))
    return X[..., :n, :n], np.moveaxis(top, -2, -3)


def _lagrange_weights(X: np.ndarray, sigma: np.ndarray) -> np.ndarray:
    """Weights W (..., K, n, r) of the samples u(sigma_i tau) from blocks X (..., >=K, n, r).

    The Lagrange basis through the nodes sigma (in units of the step) is
    l_i(sigma) = sum_m C[m, i] sigma^m, and the convolution of sigma^m is m! X[m].
    """
    K = sigma.size
    C = np.linalg.inv(np.vander(sigma, K, increasing=True))
    fact = np.array([math.factorial(m) for m in range(K)], dtype=float)
    return np.einsum("mi,m,...mnr->...inr", C, fact, X[..., :K, :, :])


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
    """
    B = np.asarray(B, dtype=float)
    G = np.asarray(G, dtype=float)
    nodes = np.asarray(nodes, dtype=float)
    E, X = _phi_blocks(B, G, np.array([tau]), nodes.size)
    return E[..., 0, :, :], _lagrange_weights(X[..., 0, :, :, :], nodes / tau)


@dataclass(frozen=True)
class _StepCoefficients:
    """Coefficients of one step of the PECE scheme at one (or a batch of) speed(s)."""

    E: np.ndarray    # (..., n, n)
    Wp: np.ndarray   # (..., p, n, r): predictor, samples at 0, -h, ..., -(p-1)h
    Wc: np.ndarray   # (..., p+1, n, r): corrector, samples at h, 0, ..., -(p-1)h
    Es: np.ndarray   # (..., p, n, n): start block, expm(j h B), j = 1..p (empty if not made)
    Ws: np.ndarray   # (..., p, p+1, n, r): start block weights, samples at 0, h, ..., p h

    @property
    def has_start(self) -> bool:
        return self.Es.size > 0


def _step_coefficients(model: AeroelasticModel, ch: _Channels, U, h: float,
                       order: int, start: bool = True) -> _StepCoefficients:
    U = np.asarray(U, dtype=float)
    return _weights(model.state_matrices(U), _input_matrix(model, ch, U), h, order, start)


def _weights(B: np.ndarray, G: np.ndarray, h: float, p: int, start: bool) -> _StepCoefficients:
    """Step coefficients for state matrices B (..., n, n) and input columns G (..., n, r).

    The predictor and corrector share one augmented exponential (p + 1 blocks at tau = h);
    the start block, needed only where an integration (re)starts, is one more batched
    exponential over tau = h, 2h, ..., p h.
    """
    B = np.asarray(B, dtype=float)
    G = np.asarray(G, dtype=float)
    E, X = _phi_blocks(B, G, np.array([h]), p + 1)
    E, X = E[..., 0, :, :], X[..., 0, :, :, :]
    Wp = _lagrange_weights(X, -np.arange(p, dtype=float))
    Wc = _lagrange_weights(X, np.arange(1, -p, -1, dtype=float))
    if not start:
        return _StepCoefficients(E, Wp, Wc, np.empty(0), np.empty(0))
    j = np.arange(1, p + 1, dtype=float)
    Es, Xs = _phi_blocks(B, G, j * h, p + 1)
    # samples at 0, h, ..., p h are at sigma = i / j in units of the start step j h
    Ws = np.stack([_lagrange_weights(Xs[..., jj, :, :, :], np.arange(p + 1) / j[jj])
                   for jj in range(p)], axis=-4)
    return _StepCoefficients(E, Wp, Wc, Es, Ws)


# Per-model cache of step coefficients: (channels, speed, h, order) -> coefficients.
_CACHE: "weakref.WeakKeyDictionary[AeroelasticModel, OrderedDict]" = weakref.WeakKeyDictionary()
#: Speeds kept per model: a 0-40 m/s ramp at the simulator's 0.01 m/s quantum (about 1 MB).
_CACHE_SIZE = 4096


def _cached_coefficients(model: AeroelasticModel, ch: _Channels, U: float, h: float,
                         order: int, start: bool = True) -> _StepCoefficients:
    """Coefficients at one speed (m/s), from the cache; the start block only if ``start``."""
    cache = _CACHE.setdefault(model, OrderedDict())
    key = (ch, float(U), float(h), int(order))
    hit = cache.get(key)
    if hit is not None and (hit.has_start or not start):
        cache.move_to_end(key)
        return hit
    coeffs = _step_coefficients(model, ch, float(U), h, order, start)
    _remember(cache, key, coeffs)
    return coeffs


def _remember(cache: OrderedDict, key: tuple, coeffs: _StepCoefficients) -> None:
    cache[key] = coeffs
    cache.move_to_end(key)
    if len(cache) > _CACHE_SIZE:
        cache.popitem(last=False)


def _coefficient_table(model: AeroelasticModel, ch: _Channels, speeds: np.ndarray, h: float,
                       p: int) -> _Table:
    """Stacked step coefficients (no start block) for distinct speeds (m/s).

    Speeds not in the cache are computed together in batched exponentials (chunks of
    2048), so a ramp's new speeds cost one call per block rather than one per speed.
    A table larger than the cache (a long fine ramp in ``simulate``) bypasses it.
    """
    use_cache = speeds.size <= _CACHE_SIZE // 2
    cache = _CACHE.setdefault(model, OrderedDict()) if use_cache else OrderedDict()
    keys = [(ch, float(u), float(h), int(p)) for u in speeds]
    found = [cache.get(k) for k in keys]
    missing = [i for i, c in enumerate(found) if c is None]
    for i0 in range(0, len(missing), 2048):
        idx = missing[i0:i0 + 2048]
        co = _step_coefficients(model, ch, speeds[idx], h, p, start=False)
        for b, i in enumerate(idx):
            found[i] = _StepCoefficients(co.E[b], co.Wp[b], co.Wc[b], co.Es, co.Ws)
            if use_cache:
                _remember(cache, keys[i], found[i])
    for k in keys:
        if k in cache:
            cache.move_to_end(k)
    return _Table(*(np.stack([getattr(c, f) for c in found]) for f in ("E", "Wp", "Wc")))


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
# Compiled kernel: one loop for every effect, single trajectories and batches alike
# ---------------------------------------------------------------------------------
# The module is generated once from the effects registry (effects.kernel_source: every
# force effect, inactive ones at their neutral parameter) plus the fixed step loop below,
# written to a file named by its content hash so that numba's on-disk cache (cache=True)
# stays valid; without numba the same source runs as plain Python (slow but correct).
_KERNEL_HEADER = '''\
"""Generated by aeroelastic_twin.nonlinear.integrate from the effects registry; do not edit."""
from math import tanh

import numpy as np

try:
    from numba import njit
except ImportError:  # plain Python fallback
    def njit(**_kw):
        return lambda f: f

'''

_STEP_SOURCE = '''

@njit(cache=True)
def run(E, Wp, Wc, seg_end, seg_coef, Z, H, g, gust, P, rig, rows, step0, every, offset, out):
    """Exponential Adams PECE steps for nb trajectories (see integrate.py).

    E (m, n, n), Wp (m, p, n, r), Wc (m, p + 1, n, r): coefficient table; segment s
    covers local steps up to seg_end[s] with table row seg_coef[s, b] for member b.
    Z (nb, n) and H (nb, p, r) (forcing history, newest first) are advanced in place.
    g[k + 1]: gust at the end of local step k (used when gust). P (nb, n_par) effect
    parameters; rig (nb, 2) = (k_h, k_a0); rows (nf,) force rows of the channels.
    After global step s = step0 + k + 1 with s % every == 0, Z[b] goes to
    out[s // every - offset, b].
    """
    nb, n = Z.shape
    p = Wp.shape[1]
    r = Wp.shape[3]
    nf = rows.shape[0]
    y = np.empty(n)
    zp = np.empty(n)
    s = np.zeros(r + 1)
    for b in range(nb):
        k = 0
        for seg in range(seg_end.shape[0]):
            c = seg_coef[seg, b]
            while k < seg_end[seg]:
                for i in range(n):
                    acc = 0.0
                    for j in range(n):
                        acc += E[c, i, j] * Z[b, j]
                    y[i] = acc
                    for j in range(p):
                        for q in range(r):
                            acc += Wp[c, j, i, q] * H[b, j, q]
                    zp[i] = acc
                F0, F1 = forces(zp[0], zp[1], zp[2], zp[3], rig[b, 0], rig[b, 1], P[b])
                for q in range(nf):
                    s[q] = F0 if rows[q] == 0 else F1
                if gust:
                    s[r - 1] = g[k + 1]
                for i in range(n):
                    acc = y[i]
                    for q in range(r):
                        acc += Wc[c, 0, i, q] * s[q]
                    for j in range(p):
                        for q in range(r):
                            acc += Wc[c, j + 1, i, q] * H[b, j, q]
                    Z[b, i] = acc
                for j in range(p - 1, 0, -1):
                    for q in range(r):
                        H[b, j, q] = H[b, j - 1, q]
                F0, F1 = forces(Z[b, 0], Z[b, 1], Z[b, 2], Z[b, 3], rig[b, 0], rig[b, 1], P[b])
                for q in range(nf):
                    H[b, 0, q] = F0 if rows[q] == 0 else F1
                if gust:
                    H[b, 0, r - 1] = g[k + 1]
                k += 1
                st = step0 + k
                if st % every == 0:
                    for i in range(n):
                        out[st // every - offset, b, i] = Z[b, i]
'''

_RUN: Callable | None = None


def _kernel_dir() -> Path:
    """Folder of the generated kernel (and numba's cache beside it)."""
    env = os.environ.get("AEROELASTIC_TWIN_CACHE")
    base = Path(env) if env else Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache"))
    folder = (base if env else base / "aeroelastic_twin") / "kernels"
    try:
        folder.mkdir(parents=True, exist_ok=True)
        if os.access(folder, os.W_OK):
            return folder
    except OSError:
        pass
    folder = Path(tempfile.gettempdir()) / f"aeroelastic_twin_kernels_{os.getuid()}"
    folder.mkdir(parents=True, exist_ok=True)
    return folder


def compiled_kernel() -> Callable:
    """The step loop, generated from the effects registry and compiled on first use.

    The first call in a fresh cache compiles it (a few seconds); later processes load it
    from numba's cache beside the generated file.
    """
    global _RUN
    if _RUN is not None:
        return _RUN
    forces_src = "@njit(cache=True)\n" + kernel_source()
    source = _KERNEL_HEADER + forces_src + "\n" + _STEP_SOURCE
    digest = hashlib.sha256(source.encode()).hexdigest()[:16]
    path = _kernel_dir() / f"kernel_{digest}.py"
    if not path.exists():
        # write once, atomically: rewriting would change the mtime numba's cache checks
        tmp = path.with_suffix(f".{os.getpid()}.tmp")
        tmp.write_text(source)
        os.replace(tmp, path)
    name = f"aeroelastic_twin_kernel_{digest}"
    spec = importlib.util.spec_from_file_location(name, path)
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module   # numba's cache re-imports the module by this name
    spec.loader.exec_module(module)
    _RUN = module.run
    return _RUN


@dataclass(frozen=True)
class _Table:
    """Step coefficients of several speeds stacked: E (m, n, n), Wp, Wc (m, ..., n, r)."""

    E: np.ndarray
    Wp: np.ndarray
    Wc: np.ndarray

    @staticmethod
    def of(co: _StepCoefficients) -> "_Table":
        if co.E.ndim == 2:
            return _Table(co.E[None], co.Wp[None], co.Wc[None])
        return _Table(co.E, co.Wp, co.Wc)


def _advance(models: AeroelasticModel | list[AeroelasticModel], ch: _Channels, table: _Table,
             seg_end: np.ndarray, seg_coef: np.ndarray, Z: np.ndarray, H: np.ndarray,
             g: np.ndarray | None, step0: int, every: int, offset: int, out: np.ndarray) -> None:
    """Run the compiled loop: Z (nb, n), H (nb, p, r) advanced in place; see ``run``.

    ``models``: one model for every member, or one model per member (simulate_many).
    """
    nb = Z.shape[0]
    members = models if isinstance(models, list) else [models]
    P = np.array([m.nonlinearity.kernel_parameters for m in members])
    rig = np.array([[m.nonlinearity.rig.k_h, m.nonlinearity.rig.k_a0] for m in members])
    if len(members) != nb:
        P, rig = np.repeat(P, nb, axis=0), np.repeat(rig, nb, axis=0)
    gg = np.zeros(1) if g is None else np.ascontiguousarray(g, dtype=float)
    compiled_kernel()(table.E, table.Wp, table.Wc, np.asarray(seg_end, dtype=np.int64),
                      np.asarray(seg_coef, dtype=np.int64), Z, H, gg, g is not None, P, rig,
                      np.array(ch.force_rows, dtype=np.int64), int(step0), int(every),
                      int(offset), out)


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
        table = _Table.of(co)
        seg_end, seg_coef = np.array([max(nsteps - p, 0)]), np.arange(speeds.size)[None]
    else:
        u_steps = _step_speeds(U, speed, t0, h, nsteps + p)
        co = _cached_coefficients(model, ch, u_steps[0], h, p)  # the start block's speed
        table, seg_end, seg_coef = _segments(model, ch, u_steps[p:nsteps], h, p)
        Z = Z[None]
    Z_out = np.empty((n_out,) + Z.shape)
    Z_out[0] = Z
    Zs, u = _start(model, ch, co, Z, None if g is None else g[:p + 1])
    for j in range(1, min(p, nsteps) + 1):
        if j % every == 0:
            Z_out[j // every] = Zs[j - 1]
    if nsteps > p:
        H_ = np.ascontiguousarray(np.moveaxis(u[::-1][:p], 0, 1))   # (nb, p, r), newest first
        _advance(model, ch, table, seg_end, seg_coef, Zs[-1].copy(), H_,
                 None if g is None else g[p:], p, every, 0, Z_out)
    _check_finite(Z_out, t_out[-1], h)
    if batch:
        U_out = np.broadcast_to(speeds, (n_out, speeds.size)).copy()
        return Trajectory(t=t_out, Z=Z_out, U=U_out, state_names=model.state_names)
    U_out = np.asarray(speed(t_out), dtype=float) if callable(U) else np.full(n_out, float(speed(t0)))
    if U_out.shape != t_out.shape:
        U_out = np.array([float(speed(t)) for t in t_out])
    return Trajectory(t=t_out, Z=Z_out[:, 0], U=U_out, state_names=model.state_names)


def _step_speeds(U: SpeedInput, speed: Callable, t0: float, h: float, count: int) -> np.ndarray:
    """Speed (m/s) over each of ``count`` steps: a callable is held at step mid-times."""
    if not callable(U):
        return np.full(count, float(speed(t0)))
    t_mid = t0 + (np.arange(count) + 0.5) * h
    try:
        u_steps = np.asarray(U(t_mid), dtype=float)
        if u_steps.shape != t_mid.shape:
            raise TypeError
    except (TypeError, ValueError):
        u_steps = np.array([float(U(t)) for t in t_mid])
    if not np.all(np.isfinite(u_steps)) or np.any(u_steps < 0):
        raise ValueError("the speed schedule U(t) returned a negative or non-finite speed (m/s).")
    return u_steps


def _segments(model: AeroelasticModel, ch: _Channels, u_steps: np.ndarray, h: float,
              p: int) -> tuple[_Table, np.ndarray, np.ndarray]:
    """Coefficient table and segments of equal speed for one trajectory's steps.

    Returns (table, seg_end, seg_coef): segment s ends at step seg_end[s] (exclusive,
    counted from the first step of ``u_steps``) and uses table row seg_coef[s, 0].
    """
    if u_steps.size == 0:
        return _coefficient_table(model, ch, np.zeros(1), h, p), np.zeros(0), np.zeros((0, 1))
    change = np.nonzero(np.diff(u_steps) != 0)[0] + 1
    starts = np.concatenate([[0], change])
    ends = np.concatenate([change, [u_steps.size]])
    uniq, inverse = np.unique(u_steps[starts], return_inverse=True)
    table = _coefficient_table(model, ch, uniq, h, p)
    return table, ends, inverse.reshape(-1, 1)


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
    ch = _channels(model, use_gust)
    us = np.repeat(np.round(U / STREAM_SPEED_RESOLUTION) * STREAM_SPEED_RESOLUTION, substeps)
    gs = np.repeat(w, substeps)
    total = us.size
    Z_out = np.empty((U.size, 1, n))
    prev = _STREAM.get(model)
    if prev is not None and prev[0] == (ch, h) and np.array_equal(prev[1], Z):
        H_, Zc, a = prev[2].copy(), Z[None].copy(), 0
    else:
        co = _cached_coefficients(model, ch, us[0], h, p)
        Zs, u = _start(model, ch, co, Z[None], np.full(p + 1, gs[0]) if use_gust else None)
        # the start block covers p steps at the first speed and gust sample
        a = min(p, total)
        for j in range(substeps - 1, a, substeps):
            Z_out[j // substeps] = Zs[j]
        Zc = Zs[a - 1].copy()
        H_ = np.ascontiguousarray(np.moveaxis(u[::-1][:p], 0, 1)) if a == p else None
    if H_ is not None and a < total:
        table, seg_end, seg_coef = _segments(model, ch, us[a:], h, p)
        # g[k + 1] is the gust held over local step k
        g = np.concatenate([[gs[a]], gs[a:]]) if use_gust else None
        _advance(model, ch, table, seg_end, seg_coef, Zc, H_, g, a, substeps, 1, Z_out)
    Z_out = Z_out[:, 0]
    if H_ is None:
        _STREAM.pop(model, None)   # fewer steps than the start block: restart next time
    else:
        _STREAM[model] = ((ch, h), Z_out[-1].copy(), H_)
    if not np.all(np.isfinite(Z_out)):
        raise SolverError("integration diverged (state no longer finite); check the parameters.")
    dZ_out = model.rhs(Z_out, U, w)
    return Z_out, dZ_out


def simulate_many(models, duration: float, Z0: np.ndarray | None = None, U=0.0, *,
                  dt: float | None = None, output_rate: float = 1000.0,
                  order: int = DEFAULT_ORDER) -> Trajectory:
    """Many models (e.g. sessions or candidate parameter sets) at once, one compiled loop.

    Parameters
    ----------
    models : sequence of AeroelasticModel with the same number of states (any effects).
    duration : s. Z0 : (n,) for all or (len(models), n); default rest.
    U : speed (m/s) for all, or one per model; held constant.
    dt : largest internal step (s), shared (the tightest any model needs).
    output_rate : Hz. order : predictor order of the exponential Adams scheme.

    Returns
    -------
    Trajectory with Z of shape (N, len(models), n) and U of shape (N, len(models)).
    """
    models = list(models)
    if not models:
        raise ValueError("models is empty: give at least one AeroelasticModel.")
    n = models[0].n_states
    if any(m.n_states != n for m in models):
        raise ValueError("all models must have the same number of states (same aerodynamic model).")
    nb = len(models)
    speeds = np.asarray(U, dtype=float)
    if speeds.ndim > 1 or speeds.size not in (1, nb) or not np.all(np.isfinite(speeds)) or np.any(speeds < 0):
        raise ValueError(f"U = {U!r} m/s: give one finite non-negative speed, or one per model ({nb}).")
    speeds = np.broadcast_to(speeds.ravel(), (nb,))
    Z = np.broadcast_to(np.zeros(n) if Z0 is None else np.asarray(Z0, dtype=float), (nb, n)).copy()
    if not (np.isfinite(duration) and duration > 0):
        raise ValueError(f"duration = {duration} s must be positive.")
    if not (np.isfinite(output_rate) and output_rate > 0):
        raise ValueError(f"output_rate = {output_rate} Hz must be positive.")
    out_dt = 1.0 / output_rate
    every = max(1, int(np.ceil(out_dt / min(_max_step(m, dt) for m in models) - 1e-9)))
    h, p = out_dt / every, order
    n_out = int(np.floor(duration * output_rate + 1e-9)) + 1
    nsteps = (n_out - 1) * every
    # one channel layout for all: a row some model does not force just carries zeros
    ch = _Channels(tuple(sorted({r for m in models for r in m.nonlinearity.rows})), False)
    # coefficients of all members in one batched computation (models differ, so no cache)
    co = _weights(np.stack([m.state_matrix(u) for m, u in zip(models, speeds)]),
                  np.stack([_input_matrix(m, ch, u) for m, u in zip(models, speeds)]), h, p, True)
    table = _Table.of(co)
    cos = [_StepCoefficients(co.E[b], co.Wp[b], co.Wc[b], co.Es[b], co.Ws[b]) for b in range(nb)]
    Z_out = np.empty((n_out, nb, n))
    Z_out[0] = Z
    starts = [_start(m, ch, c, Z[b], None) for b, (m, c) in enumerate(zip(models, cos))]
    Zs = np.stack([zs for zs, _ in starts], axis=1)               # (p, nb, n)
    for j in range(1, min(p, nsteps) + 1):
        if j % every == 0:
            Z_out[j // every] = Zs[j - 1]
    if nsteps > p:
        H_ = np.ascontiguousarray(np.stack([u[::-1][:p] for _, u in starts]))   # (nb, p, r)
        _advance(models, ch, table, np.array([nsteps - p]), np.arange(nb)[None], Zs[-1].copy(),
                 H_, None, p, every, 0, Z_out)
    t_out = np.arange(n_out) * out_dt
    _check_finite(Z_out, t_out[-1], h)
    return Trajectory(t=t_out, Z=Z_out, U=np.broadcast_to(speeds, (n_out, nb)).copy(),
                      state_names=models[0].state_names)
