"""Continuation of limit cycles from the Hopf point: harmonic balance + pseudo-arclength.

A periodic orbit with frequency w is written in the phase theta = w t as a truncated
Fourier series Z(theta) = X0 + sum_k (Xc_k cos k theta + Xs_k sin k theta), k = 1..H.
Harmonic balance of w dZ/dtheta = B(U) Z + N(Z) (alternating frequency-time: forces
evaluated on M samples per period and projected back) gives (2H+1) n equations; the phase
is fixed by Xs_1[alpha] = 0. The unknowns [X, w, U] are followed by pseudo-arclength
continuation (Keller) with an analytic Jacobian, so branches pass through folds.
Stability comes from the Floquet multipliers of the orbit: the monodromy matrix is the
product of exp(J(t_j) dt) over M mid-interval samples (second order in dt); the orbit
is stable when every multiplier except the trivial one lies inside the unit circle.

The branch starts at the Hopf point (amplitude 0) from the normal-form prediction
(normal_form.py) a small distance along the branch.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.linalg import lu_factor, lu_solve

from aeroelastic_twin.errors import ParameterError, SolverError
from aeroelastic_twin.nonlinear.integrate import expm_small
from aeroelastic_twin.nonlinear.normal_form import NormalForm, hopf_normal_form
from aeroelastic_twin.physics.model import ALPHA, ALPHA_DOT, AeroelasticModel, H
from aeroelastic_twin.progress import progress

DEFAULT_HARMONICS = 10


@dataclass(frozen=True)
class BranchPoint:
    """One LCO on a branch: speed (m/s), amplitudes (half peak-to-peak), means, RMS,
    frequency (Hz), stability and the largest non-trivial Floquet multiplier modulus.
    ``response`` is 'lco' on a continued branch ('hopf' at its first point); a sweep point may also be 'decaying',
    'rest' or 'growing' (sweep.py): then it is not an LCO."""

    speed_mps: float
    plunge_amplitude_m: float
    pitch_amplitude_rad: float
    frequency_hz: float
    stable: bool
    plunge_rms_m: float = 0.0
    pitch_rms_rad: float = 0.0
    plunge_mean_m: float = 0.0
    pitch_mean_rad: float = 0.0
    floquet_max: float = float("nan")
    response: str = "lco"

    def to_dict(self) -> dict:
        return dict(self.__dict__)


@dataclass(frozen=True)
class Branch:
    """A continued LCO branch.

    Attributes
    ----------
    points : BranchPoint list in continuation order (first: the Hopf point).
    hopf_speed_mps : U_f (m/s). criticality : from the normal form.
    fold_speeds_mps : speeds of folds (turning points in U) found on the branch (m/s).
    harmonics : Fourier harmonics used. coefficients : (N, 2H+1, n) Fourier
        coefficients of each point (after the Hopf point) for reuse as guesses.
    """

    points: list[BranchPoint]
    hopf_speed_mps: float
    criticality: str
    fold_speeds_mps: list[float]
    harmonics: int
    coefficients: np.ndarray = field(repr=False)
    frequencies_rad_s: np.ndarray = field(repr=False)

    @property
    def fold_speed_mps(self) -> float | None:
        return self.fold_speeds_mps[0] if self.fold_speeds_mps else None

    def arrays(self) -> dict[str, np.ndarray]:
        keys = ("speed_mps", "plunge_amplitude_m", "pitch_amplitude_rad", "frequency_hz", "stable")
        return {k: np.array([getattr(p, k) for p in self.points]) for k in keys}

    def to_dict(self) -> dict:
        return {
            "hopf_speed_mps": self.hopf_speed_mps,
            "criticality": self.criticality,
            "fold_speed_mps": self.fold_speed_mps,
            "fold_speeds_mps": self.fold_speeds_mps,
            "harmonics": self.harmonics,
            "branch": [p.to_dict() for p in self.points],
        }


class HarmonicBalance:
    """Harmonic-balance residual and Jacobian of one model's periodic orbits.

    Parameters
    ----------
    model : the aeroelastic model. harmonics : H (-). samples : M time samples per period
        for the forces (default the smallest power of two >= 4 (H + 1)).
    """

    def __init__(self, model: AeroelasticModel, harmonics: int = DEFAULT_HARMONICS,
                 samples: int | None = None):
        if not (isinstance(harmonics, int) and 1 <= harmonics <= 64):
            raise ParameterError(f"harmonics = {harmonics!r}: need an integer from 1 to 64.")
        self.model = model
        self.H = harmonics
        self.n = model.n_states
        self.K = 2 * harmonics + 1
        M = samples or 1 << int(np.ceil(np.log2(4 * (harmonics + 1))))
        self.M = M
        th = 2 * np.pi * np.arange(M) / M
        E = np.ones((M, self.K))
        for k in range(1, harmonics + 1):
            E[:, 2 * k - 1] = np.cos(k * th)
            E[:, 2 * k] = np.sin(k * th)
        self.E = E
        self.P = np.linalg.pinv(E)
        D = np.zeros((self.K, self.K))
        for k in range(1, harmonics + 1):
            D[2 * k - 1, 2 * k] = k        # d/dtheta of the sin term feeds cos
            D[2 * k, 2 * k - 1] = -k
        self.D = D
        n = self.n
        vel = np.arange(1, n, 2)
        G = np.zeros((n, 2))
        G[vel, 0] = -model.mass_inverse[:, 0]
        G[vel, 1] = -model.mass_inverse[:, 1]
        self.G = G
        self.kDI = np.kron(D, np.eye(n))
        self._dU = 1e-4

    def synthesize(self, X: np.ndarray) -> np.ndarray:
        """States on the M phase samples, (M, n)."""
        return self.E @ X

    def _forces(self, Z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """f = (F_h, M_a) on samples (M, 2) and df/dZ (M, 2, n) by central differences."""
        nl = self.model.nonlinearity
        h, a, ad = Z[:, H], Z[:, ALPHA], Z[:, ALPHA_DOT]
        f = np.stack([nl.plunge_force(h), nl.pitch_moment(a, ad)], axis=1)
        df = np.zeros((Z.shape[0], 2, self.n))
        eps_h = 1e-7 * max(1e-3, float(np.max(np.abs(h))))
        eps_a = 1e-7 * max(1e-3, float(np.max(np.abs(a))))
        eps_ad = 1e-7 * max(1e-3, float(np.max(np.abs(ad))))
        df[:, 0, H] = (nl.plunge_force(h + eps_h) - nl.plunge_force(h - eps_h)) / (2 * eps_h)
        df[:, 1, ALPHA] = (nl.pitch_moment(a + eps_a, ad) - nl.pitch_moment(a - eps_a, ad)) / (2 * eps_a)
        if nl.M_f:
            df[:, 1, ALPHA_DOT] = (nl.pitch_moment(a, ad + eps_ad) - nl.pitch_moment(a, ad - eps_ad)) / (2 * eps_ad)
        return f, df

    def residual(self, y: np.ndarray, jacobian: bool = True):
        """Residual (K n + 1,) and Jacobian (K n + 1, K n + 2) at y = [vec X, w, U]."""
        n, K = self.n, self.K
        X = y[:K * n].reshape(K, n)
        w, U = y[-2], y[-1]
        B = self.model.state_matrix(U)
        Z = self.E @ X
        f, df = self._forces(Z)
        R = w * (self.D @ X) - X @ B.T - self.P @ (f @ self.G.T)
        F = np.concatenate([R.ravel(), [X[2, ALPHA]]])
        if not jacobian:
            return F, None
        J = np.zeros((K * n + 1, K * n + 2))
        Jx = w * self.kDI - np.kron(np.eye(K), B)
        # force Jacobian: sum over channels c and states v of kron(P diag(df_cv) E, G_c e_v^T)
        for c in range(2):
            for v in range(n):
                d = df[:, c, v]
                if not np.any(d):
                    continue
                T = (self.P * d[None, :]) @ self.E
                Gv = np.zeros((n, n))
                Gv[:, v] = self.G[:, c]
                Jx -= np.kron(T, Gv)
        J[:K * n, :K * n] = Jx
        J[:K * n, K * n] = (self.D @ X).ravel()
        dU = self._dU * max(1.0, abs(U))
        dB = (self.model.state_matrix(U + dU) - self.model.state_matrix(U - dU)) / (2 * dU)
        J[:K * n, K * n + 1] = -(X @ dB.T).ravel()
        J[K * n, 2 * n + ALPHA] = 1.0
        return F, J

    def floquet(self, X: np.ndarray, w: float, U: float, steps: int = 128) -> np.ndarray:
        """Floquet multipliers of the orbit (n,), complex, sorted by modulus (largest first)."""
        th = 2 * np.pi * (np.arange(steps) + 0.5) / steps
        Ef = np.ones((steps, self.K))
        for k in range(1, self.H + 1):
            Ef[:, 2 * k - 1] = np.cos(k * th)
            Ef[:, 2 * k] = np.sin(k * th)
        Z = Ef @ X
        _, df = self._forces(Z)
        J = self.model.state_matrix(U)[None] + np.einsum("sc,mcv->msv", self.G, df)
        dt = 2 * np.pi / w / steps
        Phis = expm_small(J * dt)
        Phi = np.eye(self.n)
        for P_ in Phis:
            Phi = P_ @ Phi
        mult = np.linalg.eigvals(Phi)
        return mult[np.argsort(-np.abs(mult))]

    def describe(self, X: np.ndarray, w: float, U: float, n_plot: int = 512) -> BranchPoint:
        """Amplitudes, means and stability of one orbit."""
        th = 2 * np.pi * np.arange(n_plot) / n_plot
        Ef = np.ones((n_plot, self.K))
        for k in range(1, self.H + 1):
            Ef[:, 2 * k - 1] = np.cos(k * th)
            Ef[:, 2 * k] = np.sin(k * th)
        Z = Ef @ X
        mean = Z.mean(axis=0)
        amp = 0.5 * (Z.max(axis=0) - Z.min(axis=0))
        rms = np.sqrt(((Z - mean) ** 2).mean(axis=0))
        mult = self.floquet(X, w, U)
        # drop the trivial multiplier (closest to 1)
        k1 = int(np.argmin(np.abs(mult - 1.0)))
        others = np.delete(mult, k1)
        fmax = float(np.max(np.abs(others))) if others.size else 0.0
        return BranchPoint(speed_mps=float(U), plunge_amplitude_m=float(amp[H]),
                           pitch_amplitude_rad=float(amp[ALPHA]), frequency_hz=float(w / (2 * np.pi)),
                           stable=bool(fmax < 1.0), plunge_rms_m=float(rms[H]),
                           pitch_rms_rad=float(rms[ALPHA]), plunge_mean_m=float(mean[H]),
                           pitch_mean_rad=float(mean[ALPHA]), floquet_max=fmax)

    def from_waveform(self, Zs: np.ndarray) -> np.ndarray:
        """Fourier coefficients (K, n) of a waveform sampled uniformly over one period."""
        m = Zs.shape[0]
        th = 2 * np.pi * np.arange(m) / m
        Ef = np.ones((m, self.K))
        for k in range(1, self.H + 1):
            Ef[:, 2 * k - 1] = np.cos(k * th)
            Ef[:, 2 * k] = np.sin(k * th)
        X = np.linalg.lstsq(Ef, Zs, rcond=None)[0]
        return self.align(X)

    def align(self, X: np.ndarray) -> np.ndarray:
        """Shift the phase so that the sin-1 coefficient of alpha vanishes (cos-1 >= 0)."""
        a, b = X[1, ALPHA], X[2, ALPHA]
        phi = np.arctan2(b, a)   # alpha_1 = r cos(theta - phi)
        out = X.copy()
        for k in range(1, self.H + 1):
            c, s = np.cos(k * phi), np.sin(k * phi)
            ck, sk = X[2 * k - 1], X[2 * k]
            # theta -> theta + phi
            out[2 * k - 1] = ck * c + sk * s
            out[2 * k] = -ck * s + sk * c
        return out


def _solve(A: np.ndarray, b: np.ndarray) -> np.ndarray:
    return lu_solve(lu_factor(A, check_finite=False), b, check_finite=False)


def _newton(hb: HarmonicBalance, y: np.ndarray, extra, tol: float, max_iter: int):
    """Newton on [F(y); extra(y)] = 0; returns (y, iterations) or raises ValueError."""
    for it in range(1, max_iter + 1):
        F, J = hb.residual(y)
        g, dg = extra(y)
        Fa = np.concatenate([F, [g]])
        Ja = np.vstack([J, dg[None, :]])
        try:
            dy = _solve(Ja, -Fa)
        except (np.linalg.LinAlgError, ValueError) as exc:
            raise ValueError(f"singular Jacobian ({exc})") from exc
        y = y + dy
        if not np.all(np.isfinite(y)):
            raise ValueError("Newton iterate is not finite")
        if np.max(np.abs(dy[:-2])) < tol * max(1e-12, np.max(np.abs(y[:-2]))) and \
                abs(dy[-1]) < 1e-9 * max(1.0, abs(y[-1])):
            return y, it
    raise ValueError(f"no convergence in {max_iter} iterations (last residual {np.max(np.abs(Fa)):.3g})")


def _solve_at_speed(hb: HarmonicBalance, X0: np.ndarray, w0: float, speed_mps: float,
                    what: str) -> np.ndarray:
    """Newton solve of the harmonic balance with the speed held at ``speed_mps`` (m/s).

    Returns y = [X.ravel(), omega, U]; raises SolverError naming ``what`` and the speed.
    """
    y0 = np.concatenate([np.asarray(X0, dtype=float).ravel(), [w0, speed_mps]])
    iU = y0.size - 1

    def fix_speed(y):
        d = np.zeros(y.size)
        d[iU] = 1.0
        return y[iU] - speed_mps, d
    try:
        y, _ = _newton(hb, y0, fix_speed, 1e-10, 30)
    except ValueError as exc:
        raise SolverError(f"{what} at U = {speed_mps:.4g} m/s failed: {exc}.") from exc
    return y


def periodic_orbit(model: AeroelasticModel, speed_mps: float, guess: Branch | np.ndarray | None = None,
                   harmonics: int = DEFAULT_HARMONICS, frequency_rad_s: float | None = None) -> BranchPoint:
    """The LCO at a fixed speed (m/s), by Newton from a guess.

    ``guess``: a Branch (its point nearest in speed is used), Fourier coefficients (K, n),
    or None (the normal-form prediction at that speed).
    """
    hb = HarmonicBalance(model, harmonics)
    if isinstance(guess, Branch):
        sp = np.array([p.speed_mps for p in guess.points[1:]])
        i = int(np.argmin(np.abs(sp - speed_mps)))
        X0, w0 = guess.coefficients[i], guess.frequencies_rad_s[i]
        if guess.harmonics != harmonics:
            hb = HarmonicBalance(model, guess.harmonics)
    elif guess is None:
        nf = hopf_normal_form(model)
        Zw = nf.waveform(speed_mps)
        if Zw is None:
            raise SolverError(f"no small LCO at U = {speed_mps} m/s per the normal form; give a guess.")
        X0 = hb.from_waveform(Zw)
        w0 = 2 * np.pi * nf.predict([speed_mps])[0].frequency_hz
    else:
        X0, w0 = np.asarray(guess, dtype=float), frequency_rad_s
        if w0 is None:
            raise ParameterError("frequency_rad_s (rad/s) is needed with a coefficient guess.")
    y = _solve_at_speed(hb, X0, w0, speed_mps, "periodic-orbit solve")
    K, n = hb.K, hb.n
    return hb.describe(y[:K * n].reshape(K, n), y[-2], y[-1])


def continue_lco(model: AeroelasticModel, speed_range: tuple[float, float] | None = None,
                 points: int = 100, harmonics: int = DEFAULT_HARMONICS, step: float | None = None,
                 max_pitch_amplitude: float = 0.5, progress_bar: bool = False) -> Branch:
    """Continue the LCO branch born at the Hopf (flutter) point.

    Pseudo-arclength continuation of the harmonic-balance orbits [X, w, U]: a predictor
    along the branch tangent, a Newton corrector on the plane normal to it, the step
    adapted to the corrector's effort; folds are where the tangent's speed component
    changes sign.

    Parameters
    ----------
    model : the aeroelastic model (smooth effects; non-smooth ones work with more
        harmonics but converge slowly). speed_range : (lo, hi) m/s, the branch stops when
        it leaves it (default 0.5..1.6 U_f). points : branch points including the Hopf
        point. harmonics : H. step : initial arclength step in scaled units (speed / range
        width, amplitude / 0.1 rad); default chosen from ``points``.
    max_pitch_amplitude : stop beyond this pitch amplitude (rad).

    Raises
    ------
    SolverError naming the speed and amplitude where continuation could not proceed.
    """
    if not (isinstance(points, int) and points >= 3):
        raise ParameterError(f"points = {points!r}: need an integer >= 3.")
    nf = hopf_normal_form(model)
    U_f = nf.flutter_speed_mps
    lo, hi = _continuation_range(speed_range, U_f)
    hb = HarmonicBalance(model, harmonics)
    K, n = hb.K, hb.n
    scale = _arclength_scale(nf, K, hi - lo)
    ds = step if step is not None else 2.0 / points
    ds_max, ds_min = 2 * ds, ds * 1e-4

    y = _start_near_hopf(nf, hb)
    hopf = BranchPoint(U_f, 0.0, 0.0, nf.flutter_frequency_hz, nf.criticality == "supercritical",
                       floquet_max=1.0, response="hopf")
    pts = [hopf, hb.describe(y[:K * n].reshape(K, n), y[-2], y[-1])]
    coeffs, freqs = [y[:K * n].reshape(K, n).copy()], [y[-2]]
    # initial direction: from the Hopf point (zero amplitude) to the first orbit
    y_hopf = np.concatenate([np.zeros(K * n), [nf.omega, U_f]])
    tan = (y - y_hopf) / scale
    tan = _tangent(hb, scale, y, tan / np.linalg.norm(tan))
    folds: list[float] = []
    for _ in progress(range(points - 2), "continuation", enabled=progress_bar or None):
        y, iterations, ds = _arclength_step(hb, y, tan, scale, ds, ds_min, pts[-1])
        pt = hb.describe(y[:K * n].reshape(K, n), y[-2], y[-1])
        pts.append(pt)
        coeffs.append(y[:K * n].reshape(K, n).copy())
        freqs.append(y[-2])
        ds = _adapted_step(ds, iterations, ds_max)
        speed_direction = tan[-1]
        tan = _tangent(hb, scale, y, tan)
        if np.sign(tan[-1]) != np.sign(speed_direction) and len(pts) >= 4:
            folds.append(_fold_speed(pts[-3:]))
        if not (lo <= y[-1] <= hi) or pt.pitch_amplitude_rad > max_pitch_amplitude:
            break
    return Branch(points=pts, hopf_speed_mps=U_f, criticality=nf.criticality, fold_speeds_mps=folds,
                  harmonics=harmonics, coefficients=np.array(coeffs), frequencies_rad_s=np.array(freqs))


def _continuation_range(speed_range: tuple[float, float] | None, U_f: float) -> tuple[float, float]:
    """(lo, hi) m/s of the continuation, default 0.5..1.6 U_f; it must hold U_f."""
    lo, hi = speed_range if speed_range is not None else (0.5 * U_f, 1.6 * U_f)
    if not (np.isfinite(lo) and np.isfinite(hi) and 0 <= lo < hi):
        raise ParameterError(f"speed_range = ({lo}, {hi}) m/s: need finite 0 <= lo < hi.")
    if not lo <= U_f <= hi:
        raise SolverError(f"the Hopf speed {U_f:.4g} m/s lies outside the speed range [{lo}, {hi}] m/s.")
    return float(lo), float(hi)


def _arclength_scale(nf: NormalForm, K: int, speed_width: float) -> np.ndarray:
    """Scale of each unknown [X, w, U] in the arclength metric: the flutter mode at a
    pitch amplitude of 0.1 rad, the flutter frequency (rad/s) and the speed range (m/s)."""
    q = nf.q / abs(nf.q[ALPHA])
    sx = np.tile(np.maximum(np.abs(q), 1e-6) * 0.1, K)
    return np.concatenate([sx, [nf.omega], [speed_width]])


def _start_near_hopf(nf: NormalForm, hb: HarmonicBalance) -> np.ndarray:
    """First orbit [X, w, U]: Newton from the normal-form cycle 0.2 % past U_f on the LCO side."""
    side = 1.0 if nf.criticality == "supercritical" else -1.0
    U1 = nf.flutter_speed_mps * (1 + side * 0.002)
    X1 = hb.from_waveform(nf.waveform(U1))
    w1 = 2 * np.pi * nf.predict([U1])[0].frequency_hz
    return _solve_at_speed(hb, X1, w1, U1, "continuation start near the Hopf point")


def _tangent(hb: HarmonicBalance, scale: np.ndarray, y: np.ndarray, previous: np.ndarray) -> np.ndarray:
    """Unit tangent of the branch at y (scaled unknowns), oriented along ``previous``:
    the null vector of the scaled Jacobian, normalised by its product with ``previous``."""
    _, J = hb.residual(y)
    A = np.vstack([J * scale[None, :], previous[None, :]])
    rhs = np.zeros(y.size)
    rhs[-1] = 1.0
    try:
        t = _solve(A, rhs)
    except (np.linalg.LinAlgError, ValueError) as exc:
        raise SolverError(f"continuation stopped at U = {y[-1]:.4g} m/s: singular tangent "
                          "system (branch point or lost convergence).") from exc
    t /= np.linalg.norm(t)
    return t if t @ previous >= 0 else -t


def _arclength_step(hb: HarmonicBalance, y: np.ndarray, tan: np.ndarray, scale: np.ndarray,
                    ds: float, ds_min: float, last: BranchPoint) -> tuple[np.ndarray, int, float]:
    """One predictor-corrector step of length ds along ``tan``, halved until Newton converges.

    Returns (new orbit, Newton iterations, step length used); SolverError once the step
    falls below ds_min, naming the last point reached.
    """
    while True:
        def arclength(yv, ds=ds):
            # the corrector stays on the plane at distance ds along the tangent
            return float(((yv - y) / scale) @ tan - ds), tan / scale
        try:
            y_new, iterations = _newton(hb, y + ds * tan * scale, arclength, 1e-9, 10)
            return y_new, iterations, ds
        except ValueError as exc:
            ds *= 0.5
            if ds < ds_min:
                raise SolverError(
                    f"continuation stopped at U = {last.speed_mps:.4g} m/s (pitch amplitude "
                    f"{last.pitch_amplitude_rad:.3g} rad): Newton failed even with step {ds:.2g} ({exc})."
                ) from exc


def _adapted_step(ds: float, iterations: int, ds_max: float) -> float:
    """Longer after an easy correction (<= 3 Newton iterations), shorter after a hard one (> 5)."""
    if iterations <= 3:
        return min(ds * 1.3, ds_max)
    if iterations > 5:
        return ds * 0.7
    return ds


def _fold_speed(last_three: list[BranchPoint]) -> float:
    """Speed (m/s) of a fold just passed: the extremum of the parabola U(pitch amplitude)
    through the last three points (the middle speed if they are collinear)."""
    speeds = np.array([p.speed_mps for p in last_three])
    amplitudes = np.array([p.pitch_amplitude_rad for p in last_three])
    c = np.polyfit(amplitudes, speeds, 2)
    return float(np.polyval(c, -c[1] / (2 * c[0]))) if c[0] != 0 else float(speeds[1])


# --------------------------------------------------------------------------------------
# amplitude-parametrised branch (for fitting: many cheap branch evaluations)
@dataclass(frozen=True)
class AmplitudeBranch:
    """LCO branch by harmonic balance at prescribed first-harmonic pitch amplitudes.

    Attributes
    ----------
    pitch_amplitude_rad : (N,) first-harmonic pitch amplitude A (rad), the parameter.
    speed_mps : (N,) speed of the LCO (m/s), NaN where no orbit was found.
    plunge_amplitude_m : (N,) first-harmonic plunge amplitude (m).
    pitch_mean_rad : (N,) mean pitch (rad). frequency_hz : (N,) (Hz).
    stable : (N,) bool, from the slope of the branch (see :func:`amplitude_branch`).
    hopf_speed_mps : linear flutter speed (m/s). harmonics : H used.
    """

    pitch_amplitude_rad: np.ndarray
    speed_mps: np.ndarray
    plunge_amplitude_m: np.ndarray
    pitch_mean_rad: np.ndarray
    frequency_hz: np.ndarray
    stable: np.ndarray
    hopf_speed_mps: float
    harmonics: int

    def _amp(self, signal: str) -> np.ndarray:
        return self.plunge_amplitude_m if signal == "h" else self.pitch_amplitude_rad

    def amplitude_at(self, speed_mps: float, branch: str, signal: str = "h",
                     near: float | None = None) -> float:
        """First-harmonic amplitude (m or rad) of the ``branch`` ('stable'/'unstable') LCO
        at ``speed_mps`` (linear interpolation); 0 when there is none. With several
        crossings the one nearest ``near`` is returned."""
        amp, U = self._amp(signal), self.speed_mps
        want = branch == "stable"
        hits = []
        for i in range(U.size - 1):
            u0, u1 = U[i], U[i + 1]
            if not (np.isfinite(u0) and np.isfinite(u1)) or u0 == u1:
                continue
            if (u0 - speed_mps) * (u1 - speed_mps) <= 0 and want in (bool(self.stable[i]), bool(self.stable[i + 1])):
                s = (speed_mps - u0) / (u1 - u0)
                hits.append(float(amp[i] + s * (amp[i + 1] - amp[i])))
        if not hits:
            return 0.0
        return hits[0] if near is None else min(hits, key=lambda a: abs(a - near))

    def speed_at(self, amplitude: float, signal: str = "h") -> float:
        """Branch speed (m/s) at a first-harmonic amplitude (first crossing; NaN if none)."""
        amp = self._amp(signal)
        ok = np.isfinite(self.speed_mps) & np.isfinite(amp)
        a, u = amp[ok], self.speed_mps[ok]
        for i in range(a.size - 1):
            if (a[i] - amplitude) * (a[i + 1] - amplitude) <= 0 and a[i] != a[i + 1]:
                s = (amplitude - a[i]) / (a[i + 1] - a[i])
                return float(u[i] + s * (u[i + 1] - u[i]))
        return float("nan")

    @property
    def criticality(self) -> str:
        """'subcritical' when the smallest LCOs lie below the Hopf speed, else 'supercritical'."""
        U = self.speed_mps[np.isfinite(self.speed_mps)]
        if U.size < 2:
            return "none"
        return "subcritical" if float(np.mean(U[:3])) < self.hopf_speed_mps else "supercritical"

    @property
    def fold_speed_mps(self) -> float | None:
        """Speed of the first fold (stability change) on the branch (m/s), or None; the
        extremum of a parabola U(A) through the three points around the change."""
        ok = np.isfinite(self.speed_mps)
        U, A, st = self.speed_mps[ok], self.pitch_amplitude_rad[ok], self.stable[ok]
        change = np.nonzero(st[1:] != st[:-1])[0]
        if not change.size:
            return None
        j = int(np.clip(change[0], 1, U.size - 2))
        c = np.polyfit(A[j - 1:j + 2], U[j - 1:j + 2], 2)
        if c[0] == 0:
            return float(U[j])
        a_ext = -c[1] / (2 * c[0])
        if not A[j - 1] <= a_ext <= A[j + 1]:
            return float(U[change[0]])
        return float(np.polyval(c, a_ext))


_HOPF_CACHE: dict[bytes, tuple[float, float, np.ndarray]] = {}


def _hopf_of_linear_part(model: AeroelasticModel) -> tuple[float, float, np.ndarray]:
    """(U_f m/s, omega rad/s, flutter eigenvector with alpha component 1) of B(U), cached
    per linear rig (pitch-moment and plunge effects change N only, not B)."""
    from aeroelastic_twin.physics.flutter import flutter_mode_shape, flutter_speed

    key = b"".join(model.state_matrix(u).tobytes() for u in (1.0, 7.0, 13.0))
    hit = _HOPF_CACHE.get(key)
    if hit is None:
        fr = flutter_speed(model, 0.05, 300.0)
        lam, v = flutter_mode_shape(model, fr.flutter_speed_mps)
        hit = (fr.flutter_speed_mps, abs(lam.imag), v / v[ALPHA])
        if len(_HOPF_CACHE) > 64:
            _HOPF_CACHE.clear()
        _HOPF_CACHE[key] = hit
    return hit


def amplitude_branch(model: AeroelasticModel, pitch_amplitudes, harmonics: int = 4,
                     max_speed_factor: float = 3.0, max_failures: int = 4) -> AmplitudeBranch:
    """LCO branch by harmonic balance at the given first-harmonic pitch amplitudes (rad).

    The amplitude is the continuation parameter: unknowns [X, w, U], equations the
    harmonic balance of :class:`HarmonicBalance` (all effects, plunge and pitch, with the
    mean and the higher harmonics), the phase condition Xs_1[alpha] = 0 and
    Xc_1[alpha] = A. Amplitudes are visited in increasing order; each Newton solve starts
    from the secant extrapolation of the previous two solutions (the first from the linear
    flutter mode at U_f scaled to A), so a branch through a fold in speed is followed
    without arclength steps, as long as it has no fold in amplitude. A failed point is NaN
    and the next starts afresh from the flutter mode; after ``max_failures`` consecutive
    failures the rest is NaN. Speeds outside (0, max_speed_factor U_f) are NaN.

    Stability: for flutter that grows with speed (the Hopf branch of a pitch-plunge rig),
    an LCO is stable where the branch speed rises with amplitude (dU/dA > 0); the exact
    Floquet test (:meth:`HarmonicBalance.floquet`) agrees away from folds and costs ~100x.

    Cost: about 3 Newton steps per point, ~0.5 ms per point at H = 4 (6 states).
    """
    A = np.asarray(pitch_amplitudes, dtype=float).ravel()
    if A.size < 2 or not np.all(np.isfinite(A)) or np.any(A <= 0):
        raise ParameterError("pitch_amplitudes: need >= 2 positive finite amplitudes (rad).")
    hb = HarmonicBalance(model, harmonics)
    U_f, w_f, v = _hopf_of_linear_part(model)
    order = np.argsort(A)
    Y = np.full((A.size, hb.K * hb.n + 2), np.nan)
    done: list[int] = []  # solved indices since the last gap, in amplitude order
    failures = 0
    for j in order:
        guesses = _secant_guesses(Y, A, done, float(A[j])) + [_flutter_mode_guess(hb, v, float(A[j]), U_f, w_f)]
        y = _orbit_at_amplitude(hb, guesses, float(A[j]), max_speed_factor * U_f)
        if y is None:
            failures += 1
            if failures >= max_failures:
                break
            done = []  # restart the predictor after a gap
            continue
        failures = 0
        Y[j] = y
        done.append(j)
    return _amplitude_branch_from(hb, A, order, Y, U_f)


def _flutter_mode_guess(hb: HarmonicBalance, v: np.ndarray, a: float, U: float, w: float) -> np.ndarray:
    """[X, w, U] of the linear flutter mode v (alpha component 1) at pitch amplitude a (rad)."""
    X = np.zeros((hb.K, hb.n))
    X[1], X[2] = a * v.real, -a * v.imag
    return np.concatenate([X.ravel(), [w, U]])


def _secant_guesses(Y: np.ndarray, A: np.ndarray, done: list[int], a: float) -> list[np.ndarray]:
    """Predictors for amplitude a from the solved points: the secant through the last two,
    or the last one scaled to a; none before the first solve."""
    if len(done) >= 2:
        i1, i2 = done[-2], done[-1]
        return [Y[i2] + (Y[i2] - Y[i1]) * (a - A[i2]) / (A[i2] - A[i1])]
    if done:
        i = done[-1]
        n_coeff = Y.shape[1] - 2
        return [Y[i] * np.concatenate([np.full(n_coeff, a / A[i]), [1.0, 1.0]])]
    return []


def _orbit_at_amplitude(hb: HarmonicBalance, guesses: list[np.ndarray], a: float,
                        max_speed: float) -> np.ndarray | None:
    """The orbit whose first-harmonic pitch amplitude is a (rad), from the first guess that
    converges to a speed in (0, max_speed) m/s and a positive frequency; None otherwise."""
    ic = hb.n + ALPHA  # Xc_1[alpha] in the flattened unknowns

    def fix_amplitude(y):
        d = np.zeros(y.size)
        d[ic] = 1.0
        return y[ic] - a, d
    for guess in guesses:
        try:
            y, _ = _newton(hb, guess, fix_amplitude, 1e-9, 15)
        except ValueError:
            continue
        if 0.0 < y[-1] < max_speed and y[-2] > 0:
            return y
    return None


def _amplitude_branch_from(hb: HarmonicBalance, A: np.ndarray, order: np.ndarray, Y: np.ndarray,
                           U_f: float) -> AmplitudeBranch:
    """The AmplitudeBranch of the solved rows Y (NaN rows: no orbit); stable where dU/dA > 0."""
    K, n, N = hb.K, hb.n, A.size
    U = Y[:, -1]
    ok = np.isfinite(U)
    X = Y[:, :K * n].reshape(N, K, n)
    h1 = np.hypot(X[:, 1, H], X[:, 2, H])
    # dU/dA on the ordered points (NaN gaps split the branch)
    slope = np.zeros(N)
    idx = order[ok[order]]
    if idx.size >= 2:
        slope[idx] = np.gradient(U[idx], A[idx])
    return AmplitudeBranch(pitch_amplitude_rad=A.copy(), speed_mps=np.where(ok, U, np.nan),
                           plunge_amplitude_m=np.where(ok, h1, np.nan),
                           pitch_mean_rad=np.where(ok, X[:, 0, ALPHA], np.nan),
                           frequency_hz=np.where(ok, Y[:, -2] / (2 * np.pi), np.nan),
                           stable=ok & (slope > 0), hopf_speed_mps=float(U_f), harmonics=hb.H)
