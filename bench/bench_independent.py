"""Independent cross-check of the estimator: sessions from a simulator written here.

The project's campaign (bench_campaign.py) simulates with the project's own rig simulator,
so it cannot show what the estimator is tuned to. This bench builds the sessions from a
second implementation of ../shared/docs/MODEL.md, written in this file from the equations
(structure eq. 1-2, aerodynamics eq. 3-5 and 18-27 with R. T. Jones's Wagner approximation,
the nonlinear pitch spring k_a0 a + k_a1 a^2 + k_a2 a^3), integrated by scipy's DOP853 at
rtol 1e-9 and read at every sensor sample instant. It imports nothing of
aeroelastic_twin.rig nor aeroelastic_twin.nonlinear; only the prior parameters
(physics.parameters), the SessionData container and ``analyse_session`` are the project's.

What it varies that the project's simulator does not: uneven step schedules with speed ramps
of 1-10 s between dwells of 25-90 s; band-limited random forcing on the plunge force (a
cubic spline through low-passed noise at 200 Hz) instead of or besides plucks, and sessions
with no pluck at all; plucks a few seconds into the dwell, as releases (h = h0, h' = 0) or
hammer hits (h' += v0); coloured sensor noise (AR(1) or 1/f) on plunge and accelerometer;
a DC offset on plunge; encoder quantisation down to 8192 counts/rev; sample clocks off by up
to 2e-4 with 30 us jitter (stamps say the nominal times); noisy airspeed; bursts of a few
stuck full-scale samples on pitch; sessions ending at 0.6-0.95 U_f and some past flutter
into an LCO (every fourth seed; their rig alternates with seed // 4, so both rigs fly
LCO sessions). The hidden rig's c_a, c_h (log-normal 20 %) and k_a0, k_h (3 %) differ from
the prior given to the analysis, as in bench_campaign.hidden_rig.

Self-checks (``--check``, and always before a campaign): the linear flutter speed of this
file's equations against physics.flutter (within 0.1 %) for both rigs and both aerodynamic
models, and against the paper's Table 2 as MODEL.md restates it (unsteady 10.902 m/s,
2.59 Hz; quasi-steady 14.35 m/s, 2.78 Hz); the LCO at 1.02 U_f against MODEL.md's checked
amplitudes (pitch 0.0189 rad, plunge 3.58 mm).

Printed per session and in total: |error| of the fused prediction against this file's U_f,
band coverage, nulls with reasons, constraint violations (prediction or band at or below
the highest speed flown stable), false LCO onsets, missed onsets, LCO amplitude error, the
data-quality warnings of the glitch sessions, and any exception.

    .venv/bin/python bench/bench_independent.py [--sessions 20] [--first-seed 0]
        [--workers 1] [--json F] [--check] [--online] [--top LO HI [--forced]]
        [--hidden-structure SCALE]

``--top`` redraws the top speed (``with_top``): the labelled near-flutter and LCO sessions
of the LCO rule (tuning seeds 200-219, hard negatives 300-307 with ``--forced``).

``--hidden-structure SCALE`` also moves the hidden rig's x_a, I_a, m_T and a (8, 5, 3, 5 % x
SCALE, 1 sigma), which the model update does not free: model-form error for it (tuning seeds
130-143, report 100-119; docs/estimation.md "Model-based margin").

Seeds 0-7 were looked at while fixing (tuning); the report seeds start at 100.
"""
from __future__ import annotations

import argparse
import math
import os
import sys
import time
import traceback
from functools import partial
from multiprocessing import Pool

import numpy as np
from scipy.integrate import solve_ivp
from scipy.interpolate import CubicSpline
from scipy.optimize import brentq
from scipy.signal import butter, sosfilt

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from bench_campaign import finish  # noqa: E402  (printing only: the simulator here is its own)

RIGS = ("abdelkefi2013.yaml", "bristol_model1.yaml")
#: R. T. Jones's approximation of the Wagner function (MODEL.md): c0..c4.
JONES = (1.0, 0.165, 0.0455, 0.335, 0.3)
SAMPLE_RATES_HZ = {"pitch": 1000.0, "plunge": 500.0, "airspeed": 20.0}
RTOL, ATOL = 1e-9, 1e-12


# ---------------------------------------------------------------- the independent model
class IndependentRig:
    """MODEL.md's pitch-plunge section, assembled here from its equations (SI units).

    The state is Z = [h, alpha, xbar, h', alpha', xbar'] (unsteady) or [h, alpha, h',
    alpha'] (quasi-steady); Z' = A(U) Z + nonlinear spring + plunge force, with
    A(U) = sum_k U^k A_k (the aerodynamic matrices are polynomials in U).

    Parameters
    ----------
    p : dict of b, a, rho, m_w, m_T, I_a, c_a, c_h, k_a0, k_h, x_a (SI), k_a1 (N m/rad^2),
        k_a2 (N m/rad^3).
    aero : 'unsteady' or 'quasi-steady'.
    """

    def __init__(self, p: dict, aero: str = "unsteady"):
        self.p, self.aero = dict(p), aero
        M, D, K = self._structure_and_aero()
        n = M.shape[0]
        self.n = n
        Mi = np.linalg.inv(M)
        self.A = []  # A_k, k = 0..3
        for k in range(4):
            A = np.zeros((2 * n, 2 * n))
            if k == 0:
                A[:n, n:] = np.eye(n)
            A[n:, :n] = -Mi @ K[k]
            A[n:, n:] = -Mi @ D[k]
            self.A.append(A)
        self.spring_column = -Mi[:, 1]  # accelerations from a pitch moment of 1 N m
        self.force_column = Mi[:, 0]  # accelerations from a plunge force of 1 N (down)

    def _structure_and_aero(self):
        """M and the coefficient lists D[k], K[k] of U^k (MODEL.md eq. 28-32)."""
        p = self.p
        b, a, rho = p["b"], p["a"], p["rho"]
        c0, c1, c2, c3, c4 = JONES
        qs = self.aero == "quasi-steady"
        e = 1.0 if qs else c0 - c1 - c3
        s1, s2 = c1 * c2 + c3 * c4, c2 * c4 * (c1 + c3)
        n = 2 if qs else 3
        pi = math.pi
        M = np.zeros((n, n))
        M[0, 0] = p["m_T"] + pi * rho * b**2
        M[0, 1] = M[1, 0] = p["m_w"] * p["x_a"] * b - a * pi * rho * b**3
        M[1, 1] = p["I_a"] + pi * (1 / 8 + a**2) * rho * b**4
        D = [np.zeros((n, n)) for _ in range(4)]
        K = [np.zeros((n, n)) for _ in range(4)]
        D[0][0, 0], D[0][1, 1] = p["c_h"], p["c_a"]
        K[0][0, 0], K[0][1, 1] = p["k_h"], p["k_a0"]
        # circulatory lift 2 pi rho U b e Q and moment 2 pi rho b^2 U (a + 1/2) e Q,
        # Q = U alpha + h' + b (1/2 - a) alpha'; plus the non-circulatory terms
        D[1][0, 0] = 2 * pi * rho * b * e
        D[1][0, 1] = (1 + e * (1 - 2 * a)) * pi * rho * b**2
        D[1][1, 0] = -2 * pi * (a + 0.5) * rho * b**2 * e
        D[1][1, 1] = (0.5 - a) * (1 - e * (1 + 2 * a)) * pi * rho * b**3
        K[2][0, 1] = 2 * pi * rho * b * e
        K[2][1, 1] = -2 * pi * (0.5 + a) * rho * e * b**2
        if not qs:  # the lag state xbar: xbar'' + (c2+c4)(U/b) xbar' + c2 c4 (U/b)^2 xbar = Q/b
            M[2, 2] = 1.0
            D[2][0, 2] = 2 * pi * rho * b * s1
            D[2][1, 2] = -2 * pi * rho * b**2 * (a + 0.5) * s1
            K[3][0, 2] = 2 * pi * rho * s2
            K[3][1, 2] = -2 * pi * rho * b * (a + 0.5) * s2
            D[0][2, 0], D[0][2, 1] = -1 / b, a - 0.5
            D[1][2, 2] = (c2 + c4) / b
            K[1][2, 1] = -1 / b
            K[2][2, 2] = c2 * c4 / b**2
        return M, D, K

    def matrix(self, U: float) -> np.ndarray:
        """A(U) of the linear system (1/s)."""
        return self.A[0] + U * (self.A[1] + U * (self.A[2] + U * self.A[3]))

    def rhs(self, Z: np.ndarray, U: float, force: float) -> np.ndarray:
        """Z' at speed U (m/s) with plunge force ``force`` (N, down); Z may be (6,) or (6, N)."""
        n = self.n
        alpha = Z[1]
        dZ = self.matrix(U) @ Z
        nl = self.p["k_a1"] * alpha**2 + self.p["k_a2"] * alpha**3
        dZ[n:] += np.multiply.outer(self.spring_column, nl) + np.multiply.outer(self.force_column, force)
        return dZ

    def rhs_many(self, Z: np.ndarray, U: np.ndarray, force: np.ndarray) -> np.ndarray:
        """Z' (2n, N) at N states Z (2n, N), speeds U (N,) m/s and plunge forces (N,) N."""
        dZ = sum(U**k * (A @ Z) for k, A in enumerate(self.A))
        alpha = Z[1]
        nl = self.p["k_a1"] * alpha**2 + self.p["k_a2"] * alpha**3
        dZ[self.n:] += np.multiply.outer(self.spring_column, nl) + np.multiply.outer(self.force_column, force)
        return dZ

    def max_growth(self, U: float) -> tuple[float, float]:
        """Largest Re(lambda) (1/s) and its |Im| / 2 pi (Hz) of the linear system."""
        lam = np.linalg.eigvals(self.matrix(U))
        j = int(np.argmax(lam.real))
        return float(lam[j].real), float(abs(lam[j].imag) / (2 * math.pi))

    def flutter_speed(self, U_max: float = 60.0) -> tuple[float, float]:
        """Linear flutter speed (m/s) and frequency (Hz): first zero of the growth rate."""
        grid = np.linspace(0.2, U_max, 600)
        g = [self.max_growth(U)[0] for U in grid]
        i = next(k for k in range(1, grid.size) if g[k - 1] < 0 <= g[k])
        U_f = brentq(lambda U: self.max_growth(U)[0], grid[i - 1], grid[i], xtol=1e-12)
        return U_f, self.max_growth(U_f)[1]


def rig_dict(params) -> dict:
    """The numbers of a RigParameters object as plain floats (k_a1, k_a2 from its effects)."""
    keys = ("b", "a", "rho", "m_w", "m_T", "I_a", "c_a", "c_h", "k_a0", "k_h", "x_a")
    p = {k: float(getattr(params, k)) for k in keys}
    eff = params.effects or {}
    p["k_a1"] = float(eff.get("pitch_quadratic_stiffness", {}).get("k_a1", 0.0))
    p["k_a2"] = float(eff.get("pitch_cubic_stiffness", {}).get("k_a2", 0.0))
    return p


# ---------------------------------------------------------------- sessions
def draw_spec(seed: int) -> dict:
    """A random session (all SI); see the module docstring for what varies."""
    rng = np.random.default_rng(10_000 + seed)
    kind = ("below", "below", "below", "lco")[seed % 4]
    top = rng.uniform(1.03, 1.12) if kind == "lco" else rng.uniform(0.6, 0.95)
    n = int(rng.integers(3, 7))
    lo = rng.uniform(0.4, min(0.6, top - 0.1))
    inner = np.sort(rng.uniform(lo, top, n - 2)) if n > 2 else np.array([])
    fractions = np.concatenate(([lo], inner, [top]))
    fractions = [float(f) for k, f in enumerate(fractions) if k == 0 or f - fractions[k - 1] > 0.03
                 or k == len(fractions) - 1]
    excitation = ("plucks", "forcing", "both", "some-plucks")[int(rng.integers(4))]
    return {
        # LCO sessions (every fourth seed, all odd) alternate the rigs too: RIGS[seed % 2]
        # alone would give them all to bristol_model1
        "seed": int(seed), "rig": RIGS[seed % 2] if kind != "lco" else RIGS[(seed // 4) % 2], "kind": kind,
        "factors": {"c_a": float(np.exp(rng.normal(0, 0.2))), "c_h": float(np.exp(rng.normal(0, 0.2))),
                    "k_a0": float(np.exp(rng.normal(0, 0.03))), "k_h": float(np.exp(rng.normal(0, 0.03)))},
        "fractions": fractions,
        "dwells_s": [float(rng.uniform(25, 90)) for _ in fractions],
        "ramps_s": [float(rng.uniform(1, 10)) for _ in fractions],
        "excitation": excitation,
        "pluck_m": [float(rng.uniform(0.001, 0.006)) for _ in fractions],
        "pluck_on": [bool(excitation in ("plucks", "both") or rng.random() < 0.5) and excitation != "forcing"
                     for _ in fractions],
        "pluck_delay_s": [float(rng.uniform(0.3, 4.0)) for _ in fractions],
        "pluck_kind": "release" if rng.random() < 0.6 else "hammer",
        # plunge force std as the static deflection it would cause (m)
        "forcing_m": float(rng.uniform(2e-5, 1.2e-4)) if excitation in ("forcing", "both") else 0.0,
        "noise": "ar1" if rng.random() < 0.5 else "pink",
        "plunge_noise_m": float(rng.uniform(2e-5, 8e-5)),
        "accel_noise_mps2": float(rng.uniform(0.02, 0.06)),
        "ar1_phi": float(rng.uniform(0.9, 0.995)),
        "plunge_offset_m": float(rng.uniform(0.5e-3, 3e-3)) if rng.random() < 0.5 else 0.0,
        "encoder_counts": int(rng.choice([8192, 16384, 65536])),
        "clock_error": {k: float(rng.uniform(-2e-4, 2e-4)) for k in SAMPLE_RATES_HZ},
        "jitter_s": 30e-6,
        "airspeed_noise_mps": float(rng.uniform(0.002, 0.012)),
        "glitches": int(rng.integers(3, 9)) if seed % 3 == 2 else 0,
    }


def with_top(spec: dict, lo: float, hi: float, forced: bool = False) -> dict:
    """The spec with its top speed redrawn in [lo, hi] x U_f (speeds above top - 0.03 U_f
    dropped) and its rig RIGS[(seed // 2) % 2]: the labelled windows of the LCO rule
    (docs/estimation.md, "One LCO rule"; tuning: even seeds 200-218 with 0.85 0.97, odd
    201-219 with 1.02 1.10).
    ``forced``: random forcing of 0.6-1.5e-4 m (static plunge) on every session, with plucks
    on every dwell for half the seeds, rig RIGS[seed % 2] (the hard negatives near U_f:
    seeds 300-307 with 0.88 0.97)."""
    sp = dict(spec)
    seed = spec["seed"]
    rng = np.random.default_rng((99_000 if forced else 77_000) + seed)
    sp["rig"] = RIGS[seed % 2] if forced else RIGS[(seed // 2) % 2]
    top = float(rng.uniform(lo, hi))
    fr = [f for f in spec["fractions"][:-1] if f < min(top, 0.97) - 0.03] + [top]
    sp["fractions"] = fr
    for k in ("dwells_s", "ramps_s", "pluck_m", "pluck_on", "pluck_delay_s"):
        sp[k] = (list(spec[k]) * 3)[:len(fr)]
    sp["kind"] = "lco" if lo > 1.0 else "near"
    if forced:
        sp["excitation"] = "both" if seed % 4 < 2 else "forcing"
        sp["pluck_on"] = [sp["excitation"] == "both"] * len(fr)
        sp["dwells_s"][-1] = float(rng.uniform(60, 90))
        sp["forcing_m"] = float(rng.uniform(6e-5, 1.5e-4))
    return sp


#: 1-sigma log-normal spread, at --hidden-structure 1, of the hidden rig's parameters that the
#: model update does not free (their errors are model-form error for it)
HIDDEN_STRUCTURE_STD = {"x_a": 0.08, "I_a": 0.05, "m_T": 0.03, "a": 0.05}


def with_hidden_structure(spec: dict, scale: float) -> dict:
    """The spec with the hidden rig's x_a, I_a, m_T and a also off (HIDDEN_STRUCTURE_STD x
    ``scale``, a draw of its own per seed), besides the freed c_a, c_h, k_a0, k_h."""
    rng = np.random.default_rng(77_000 + spec["seed"])
    factors = {k: float(np.exp(rng.normal(0, sd * scale))) for k, sd in HIDDEN_STRUCTURE_STD.items()}
    return {**spec, "factors": {**spec["factors"], **factors}}


def hidden_truth(spec: dict):
    """(prior RigParameters, truth RigParameters) of a spec."""
    from aeroelastic_twin.physics.parameters import load_parameters

    prior = load_parameters(spec["rig"])
    truth = prior.replace(**{k: getattr(prior, k) * f for k, f in spec["factors"].items()})
    return prior, truth


def speed_schedule(spec: dict, U_f: float) -> tuple[np.ndarray, np.ndarray, list]:
    """Corner times (s) and speeds (m/s) of the piecewise-linear U(t), and the dwells
    (speed, start, end); the session starts at rest in the first dwell."""
    times, speeds, dwells = [0.0], [spec["fractions"][0] * U_f], []
    t = 0.0
    for k, f in enumerate(spec["fractions"]):
        U = f * U_f
        if k > 0:
            t += spec["ramps_s"][k]
            times.append(t)
            speeds.append(U)
        dwells.append((U, t, t + spec["dwells_s"][k]))
        t += spec["dwells_s"][k]
        times.append(t)
        speeds.append(U)
    return np.array(times), np.array(speeds), dwells


def plunge_force(spec: dict, p: dict, duration: float, rng) -> CubicSpline | None:
    """Band-limited (0.3-15 Hz) random plunge force (N): a cubic spline at 200 Hz."""
    if spec["forcing_m"] <= 0:
        return None
    fs = 200.0
    n = int(duration * fs) + 400
    sos = butter(4, [0.3, 15.0], btype="band", fs=fs, output="sos")
    x = sosfilt(sos, rng.standard_normal(n))
    x *= spec["forcing_m"] * p["k_h"] / np.std(x[200:])
    return CubicSpline(np.arange(n) / fs - 1.0, x)


def integrate(rig: IndependentRig, spec: dict, times, speeds, plucks, force, t_end: float):
    """Dense solution pieces [(t0, t1, sol)] of the session, DOP853 at rtol 1e-9, split at
    the schedule's corners and at the plucks (which reset h, h')."""
    n = rig.n
    cuts = sorted(set([float(t) for t in times if 0 < t < t_end] + [tp for tp, _h, _v in plucks] + [t_end]))
    by_time = {tp: (h0, v0) for tp, h0, v0 in plucks}
    Z = np.zeros(2 * n)
    pieces, t0 = [], 0.0
    for t1 in cuts:
        if t1 > t0:
            def f(t, z):
                return rig.rhs(z, float(np.interp(t, times, speeds)), float(force(t)) if force else 0.0)
            sol = solve_ivp(f, (t0, t1), Z, method="DOP853", rtol=RTOL, atol=ATOL, dense_output=True)
            if not sol.success:
                raise RuntimeError(f"DOP853 failed at t = {sol.t[-1]:.3f} s: {sol.message}")
            pieces.append((t0, t1, sol.sol))
            Z = sol.y[:, -1].copy()
        if t1 in by_time:
            h0, v0 = by_time[t1]
            if h0 is not None:
                Z[0], Z[n] = h0, 0.0  # released from h0 at rest (the paper's pluck)
            else:
                Z[n] += v0  # hammer hit: a plunge velocity step
        t0 = t1
    return pieces


def evaluate(pieces, t: np.ndarray) -> np.ndarray:
    """The state at times t (s): (2n, len(t))."""
    out = np.empty((pieces[0][2](pieces[0][0]).size, t.size))
    for t0, t1, sol in pieces:
        sel = (t >= t0) & (t < t1) if t1 != pieces[-1][1] else (t >= t0) & (t <= t1)
        if sel.any():
            out[:, sel] = sol(t[sel])
    return out


def coloured_noise(kind: str, n: int, std: float, phi: float, rng) -> np.ndarray:
    """AR(1) (coefficient phi) or 1/f (FFT-shaped) noise of standard deviation ``std``."""
    if kind == "ar1":
        x = sosfilt(np.array([[1.0, 0, 0, 1.0, -phi, 0]]), rng.standard_normal(n))
    else:
        spec = np.fft.rfft(rng.standard_normal(n))
        f = np.arange(spec.size)
        spec[1:] /= np.sqrt(f[1:])
        spec[0] = 0
        x = np.fft.irfft(spec, n)
    return std * x / np.std(x)


def sample_instants(name: str, spec: dict, t_end: float, rng) -> tuple[np.ndarray, np.ndarray]:
    """(true instants, stamps) of a sensor: the DAQ stamps nominal times k / rate while its
    clock runs off by ``clock_error`` and jitters."""
    rate = SAMPLE_RATES_HZ[name]
    k = np.arange(int(t_end * rate))
    stamps = k / rate
    true = stamps * (1 + spec["clock_error"][name]) + spec["jitter_s"] * rng.standard_normal(k.size)
    keep = (true >= 0) & (true <= t_end)
    return np.clip(true[keep], 0, t_end), stamps[keep]


def simulate(spec: dict) -> dict:
    """The session of a spec: SessionData, prior, true U_f and per-dwell truth."""
    from aeroelastic_twin.session.data import SessionData

    prior, truth = hidden_truth(spec)
    p = rig_dict(truth)
    rig = IndependentRig(p)
    U_f, f_f = rig.flutter_speed()
    times, speeds, dwells = speed_schedule(spec, U_f)
    t_end = float(times[-1])
    rng = np.random.default_rng(spec["seed"])
    plucks = []
    for k, (_U, start, end) in enumerate(dwells):
        if spec["pluck_on"][k]:
            tp = round(start + spec["pluck_delay_s"][k], 3)
            if spec["pluck_kind"] == "release":
                plucks.append((tp, spec["pluck_m"][k], None))
            else:  # a hit giving about the same amplitude: v0 = h0 * omega_h
                plucks.append((tp, None, spec["pluck_m"][k] * math.sqrt(p["k_h"] / p["m_T"])))
    force = plunge_force(spec, p, t_end, rng)
    pieces = integrate(rig, spec, times, speeds, plucks, force, t_end)

    n = rig.n
    tp_true, tp_stamp = sample_instants("pitch", spec, t_end, rng)
    q = 2 * math.pi / spec["encoder_counts"]
    alpha_true = evaluate(pieces, tp_true)[1]
    alpha = np.round(alpha_true / q) * q
    glitch = glitch_bursts(alpha, spec, q, rng)
    alpha_rate = np.diff(alpha, prepend=alpha[0]) * SAMPLE_RATES_HZ["pitch"]

    th_true, th_stamp = sample_instants("plunge", spec, t_end, rng)
    Zh = evaluate(pieces, th_true)
    U_h = np.interp(th_true, times, speeds)
    F_h = force(th_true) if force else np.zeros(th_true.size)
    h_ddot = rig.rhs_many(Zh, U_h, F_h)[n]
    noise = spec["noise"]
    h = Zh[0] + spec["plunge_offset_m"] + coloured_noise(noise, th_true.size, spec["plunge_noise_m"],
                                                          spec["ar1_phi"], rng)
    h_dot = Zh[n] + 1e-3 * rng.standard_normal(th_true.size)
    acc = h_ddot + coloured_noise(noise, th_true.size, spec["accel_noise_mps2"], spec["ar1_phi"], rng)

    tu_true, tu_stamp = sample_instants("airspeed", spec, t_end, rng)
    U_meas = np.interp(tu_true, times, speeds) + spec["airspeed_noise_mps"] * rng.standard_normal(tu_true.size)

    session = SessionData.from_arrays(pitch=(tp_stamp, alpha, alpha_rate), plunge=(th_stamp, h, h_dot),
                                      accel=(th_stamp, acc), airspeed=(tu_stamp, U_meas),
                                      source=f"independent seed {spec['seed']}")
    return {"session": session, "prior": prior, "U_f": U_f, "f_f": f_f, "dwells": dwells,
            "dwell_truth": dwell_truth(pieces, dwells, U_f), "glitch_samples": glitch}


def glitch_bursts(alpha: np.ndarray, spec: dict, q: float, rng) -> int:
    """Put ``spec['glitches']`` bursts of 2-6 stuck full-scale samples into alpha (in
    place); the number of samples hit."""
    full_scale = (spec["encoder_counts"] // 2 - 1) * q
    hit = 0
    for _ in range(spec["glitches"]):
        i = int(rng.integers(1000, alpha.size - 10))
        m = int(rng.integers(2, 7))
        alpha[i:i + m] = full_scale
        hit += m
    return hit


def dwell_truth(pieces, dwells, U_f: float) -> list[dict]:
    """Per dwell, from the noise-free state: pitch and plunge half peak-to-peak over the
    last 10 s, and whether an LCO was flown there: above U_f a pitch oscillation not
    decaying and above 5 mrad (the analysis's threshold; an unexcited rig above U_f grows
    from rest too slowly to get there in a dwell), below U_f one above 20 mrad (a
    subcritical rig kicked onto its branch; the random forced response of the stable rig
    stays at a few mrad)."""
    out = []
    for U, start, end in dwells:
        t = np.arange(max(start, end - 20.0), end, 1e-3)
        Z = evaluate(pieces, t)
        half = t.size // 2
        a_early = 0.5 * np.ptp(Z[1, :half])
        a_late = 0.5 * np.ptp(Z[1, half:])
        h_late = 0.5 * np.ptp(Z[0, half:])
        out.append({"speed_mps": U, "fraction": U / U_f, "pitch_amp_rad": float(a_late),
                    "plunge_amp_m": float(h_late),
                    "lco": bool(a_late >= 0.9 * a_early and a_late > (0.005 if U > U_f else 0.02))})
    return out


# ---------------------------------------------------------------- checks
def self_check(verbose: bool = True) -> list[str]:
    """This file's equations against physics.flutter (0.1 %) and MODEL.md / Table 2; the
    failures (empty when all agree)."""
    from aeroelastic_twin.physics.flutter import flutter_speed
    from aeroelastic_twin.physics.model import AeroelasticModel
    from aeroelastic_twin.physics.parameters import load_parameters

    fails, lines = [], []
    for cfg in ("abdelkefi2013.yaml", "abdelkefi2013_quasi_steady.yaml", "bristol_model1.yaml"):
        params = load_parameters(cfg)
        mine = IndependentRig(rig_dict(params), params.aero).flutter_speed()
        theirs = flutter_speed(AeroelasticModel(params))
        rel = mine[0] / theirs.flutter_speed_mps - 1
        lines.append(f"{cfg:34s} this file U_f {mine[0]:8.4f} m/s {mine[1]:6.3f} Hz; physics.flutter "
                     f"{theirs.flutter_speed_mps:8.4f} m/s {theirs.flutter_frequency_hz:6.3f} Hz ({100 * rel:+.4f} %)")
        if abs(rel) > 1e-3:
            fails.append(f"{cfg}: U_f differs by {100 * rel:+.3f} % from physics.flutter")
    p = rig_dict(load_parameters("abdelkefi2013.yaml"))
    for aero, U_ref, f_ref in (("unsteady", 10.9019, 2.586), ("quasi-steady", 14.3548, 2.787)):
        U, f = IndependentRig(p, aero).flutter_speed()
        lines.append(f"Table 2 ({aero:12s}): U_f {U:.4f} m/s (MODEL.md {U_ref}), f {f:.3f} Hz (MODEL.md {f_ref})")
        if abs(U / U_ref - 1) > 1e-4 or abs(f - f_ref) > 0.002:
            fails.append(f"{aero}: U_f {U:.4f} m/s, {f:.3f} Hz against MODEL.md {U_ref} m/s, {f_ref} Hz")
    # MODEL.md's checked LCO at 1.02 U_f, released from h = 1 cm, 150-200 s window
    rig = IndependentRig(p)
    U = 1.02 * rig.flutter_speed()[0]
    Z0 = np.zeros(6)
    Z0[0] = 0.01
    sol = solve_ivp(lambda t, z: rig.rhs(z, U, 0.0), (0, 200), Z0, method="DOP853", rtol=RTOL, atol=ATOL,
                    t_eval=np.arange(150, 200, 1e-3))
    a_amp, h_amp = 0.5 * np.ptp(sol.y[1]), 0.5 * np.ptp(sol.y[0])
    lines.append(f"LCO at 1.02 U_f: pitch {a_amp:.4f} rad (MODEL.md 0.0189), plunge {1e3 * h_amp:.2f} mm (3.58)")
    if abs(a_amp - 0.0189) > 0.0003 or abs(1e3 * h_amp - 3.58) > 0.05:
        fails.append(f"LCO at 1.02 U_f: {a_amp:.4f} rad, {1e3 * h_amp:.2f} mm against 0.0189 rad, 3.58 mm")
    if verbose:
        print("\n".join(lines))
    return fails


# ---------------------------------------------------------------- one session
def run_session(spec: dict, online: bool = False) -> dict:
    """Simulate and analyse one session (and feed it to the live estimator if ``online``);
    its outcome row (an exception is recorded)."""
    t0 = time.perf_counter()
    row = {"seed": spec["seed"], "rig": spec["rig"].split(".")[0], "kind": spec["kind"],
           "excitation": spec["excitation"], "glitches": spec["glitches"], "exception": ""}
    try:
        sim = simulate(spec)
    except Exception:  # noqa: BLE001 - a failure of the bench's own simulator, reported apart
        row["exception"] = "simulator: " + traceback.format_exc(limit=3)
        return row
    row.update(true_mps=sim["U_f"], top_fraction=max(d["fraction"] for d in sim["dwell_truth"]),
               dwell_truth=sim["dwell_truth"])
    try:
        from aeroelastic_twin.session.analysis import analyse_session

        res = analyse_session(sim["session"], params=sim["prior"], show_progress=False)
    except Exception:  # noqa: BLE001 - any exception of the analysis is a finding
        row["exception"] = traceback.format_exc()
        row["sim_s"] = time.perf_counter() - t0
        return row
    row.update(outcome(res, sim))
    if online:
        try:
            row.update(run_online(sim))
        except Exception:  # noqa: BLE001 - any exception of the live core is a finding
            row["exception"] = "online: " + traceback.format_exc()
    row["wall_s"] = time.perf_counter() - t0
    return row


def lco_flown_near(sim: dict, t: float) -> bool:
    """True if the truth has an LCO in the dwell holding time t (s), or, on a ramp, in
    either dwell beside it."""
    spans = [(a, b) for _U, a, b in sim["dwells"]]
    inside = [k for k, (a, b) in enumerate(spans) if a <= t < b]
    if inside:
        near = inside
    else:
        before = [k for k, (a, _b) in enumerate(spans) if a <= t]
        near = [k for k in (before[-1] if before else 0, (before[-1] + 1) if before else 0) if k < len(spans)]
    return any(sim["dwell_truth"][k]["lco"] for k in near)


def glitch_filtered(t: np.ndarray, x: np.ndarray, min_width: float, angle: bool = False
                    ) -> tuple[np.ndarray, np.ndarray]:
    """The samples the estimator node passes on: its live glitch filter
    (session.quality.StreamingChecker.take with the node's settings, nodes/estimator.
    GLITCH_FILTERS: half-width floor 0.5 rad and an angle for pitch, 0.1 m for plunge)
    drops a stuck full-scale burst."""
    from aeroelastic_twin.session.quality import StreamingChecker

    checker = StreamingChecker(min_width=min_width, angle=angle)
    y = np.array([checker.take(v) for v in x.tolist()])
    keep = np.isfinite(y)
    return t[keep], y[keep]


def run_online(sim: dict, step_s: float = 0.5) -> dict:
    """Feed the session to the live estimator core (estimation.online) in ``step_s``
    blocks, as the player would; its false onsets (an ``lco_onset`` estimate in a dwell
    the truth has no LCO in) and its final flutter prediction."""
    from aeroelastic_twin.estimation.online import OnlineEstimator

    s = sim["session"]
    est = OnlineEstimator(sim["prior"])
    pitch = glitch_filtered(s.pitch.t, s.pitch["alpha"], 0.5, angle=True)
    plunge = glitch_filtered(s.plunge.t, s.plunge["h"], 0.1)
    feeds = ((*pitch, est.add_pitch), (*plunge, est.add_plunge),
             (s.accel.t, s.accel["h_ddot"], est.add_acceleration), (s.airspeed.t, s.airspeed["U"], est.add_speed))
    false_at = []
    for t0 in np.arange(0.0, s.end_s, step_s):
        for t, v, add in feeds:
            i0, i1 = np.searchsorted(t, [t0, t0 + step_s])
            add(t[i0:i1], v[i0:i1])
        e = est.update(t0 + step_s)
        if e is not None and e.lco_onset and not lco_flown_near(sim, float(t0)):
            false_at.append(round(float(t0), 1))
    e = est.finish(s.end_s)
    return {"online_mps": e.predicted_flutter_speed_mps, "online_low_mps": e.predicted_flutter_speed_low_mps,
            "online_high_mps": e.predicted_flutter_speed_high_mps, "online_false_onset_s": false_at[:5],
            "online_false_onsets": len(false_at)}


def outcome(res, sim: dict) -> dict:
    """The figures of one analysed session against the truth."""
    f = res.fused
    U_f = sim["U_f"]
    U, lo, hi = f.flutter_speed_mps, f.low_mps, f.high_mps
    truth = sim["dwell_truth"]
    stable = [d["speed_mps"] for d in truth if not d["lco"] and d["speed_mps"] < U_f]
    U_st = max(stable) if stable else math.nan
    lco_true = [d for d in truth if d["lco"]]
    onset = res.lco_onset_speed_mps
    r = {"predicted_mps": U, "low_mps": lo, "high_mps": hi, "used": list(f.used_methods),
         "reason": f.reason, "methods": {m.method: m.flutter_speed_mps for m in f.methods},
         "method_reasons": {m.method: getattr(m, "reason", "") for m in f.methods},
         "fusion_stable_mps": f.highest_stable_speed_mps, "true_stable_mps": U_st,
         "onset_mps": onset, "warnings": list(f.warnings)}
    r["error"] = U / U_f - 1 if math.isfinite(U) else math.nan
    r["covered"] = bool(math.isfinite(U) and lo <= U_f <= hi)
    r["violation"] = bool(math.isfinite(U) and math.isfinite(U_st) and (U <= U_st or lo <= U_st))
    # the fusion's warning of a headline below a speed flown without LCO (fusion._calm_checked)
    r["calm_warned"] = any("flown without a limit cycle" in w for w in f.warnings)
    r["false_onset"] = bool(math.isfinite(onset) and not any(d["lco"] and abs(d["speed_mps"] - onset) < 0.05 * U_f
                                                               for d in truth))
    r["missed_onset"] = bool(lco_true and not math.isfinite(onset))
    r["lco_amp_error"] = math.nan
    if lco_true and math.isfinite(onset):
        seg = next((s for s in res.segments if s.is_lco and s.segment.direction == "up"), None)
        ref = min(lco_true, key=lambda d: abs(d["speed_mps"] - onset))
        if seg is not None and "alpha" in seg.lco and ref["pitch_amp_rad"] > 0:
            r["lco_amp_error"] = seg.lco["alpha"].get("amplitude", math.nan) / ref["pitch_amp_rad"] - 1
    r["quality_warnings"] = [n for n in res.notes if n.startswith("data quality")]
    r["pitch_quality_warning"] = any("encoder/pitch" in n for n in r["quality_warnings"])
    return r


# ---------------------------------------------------------------- report
def fmt(x: float, spec: str = "7.3f") -> str:
    return format(x, spec) if isinstance(x, (int, float)) and math.isfinite(x) else "   -   "


def print_row(r: dict) -> None:
    if r.get("exception") and "predicted_mps" not in r:
        print(f"seed {r['seed']:4d} {r['rig']:14s} EXCEPTION {r['exception'].strip().splitlines()[-1]}")
        return
    flags = [k for k in ("violation", "calm_warned", "false_onset", "missed_onset") if r.get(k)]
    amp = f" lco amp {100 * r['lco_amp_error']:+.1f} %" if math.isfinite(r["lco_amp_error"]) else ""
    q = (f" glitches {'flagged' if r['pitch_quality_warning'] else 'NOT FLAGGED'}" if r["glitches"] else "")
    live = (f" | live {fmt(r['online_mps'])} false onsets {r['online_false_onsets']}"
            if "online_mps" in r else "")
    print(f"seed {r['seed']:4d} {r['rig']:14s} {r['kind']:5s} {r['excitation']:11s} U_f {r['true_mps']:6.3f} "
          f"top {r['top_fraction']:.2f} pred {fmt(r['predicted_mps'])} [{fmt(r['low_mps'])}, "
          f"{fmt(r['high_mps'])}] err {fmt(100 * r['error'], '+6.2f')} % "
          f"{'in ' if r['covered'] else 'OUT'} {'+'.join(r['used']) or 'null: ' + r['reason'][:70]} "
          f"onset {fmt(r['onset_mps'], '.2f')}{amp}{q} {' '.join(flags).upper()}{live}", flush=True)


def table(rows: list[dict]) -> str:
    lines = [f"{'rig':15s} {'n':>3s} {'median|e|':>9s} {'worst|e|':>8s} {'coverage':>8s} {'nulls':>5s} "
             f"{'viol.':>5s} {'false onset':>11s} {'missed':>6s} {'lco amp |e|':>11s} {'glitches flagged':>16s} "
             f"{'exceptions':>10s} {'calm warned':>11s}"]
    for rig in sorted({r["rig"] for r in rows}) + ["all"]:
        sel = [r for r in rows if rig in ("all", r["rig"])]
        done = [r for r in sel if "predicted_mps" in r]
        made = [r for r in done if math.isfinite(r["error"])]
        err = np.array([abs(r["error"]) for r in made])
        amp = [abs(r["lco_amp_error"]) for r in done if math.isfinite(r["lco_amp_error"])]
        med = f"{100 * np.median(err):.2f} %" if err.size else "-"
        worst = f"{100 * err.max():.2f} %" if err.size else "-"
        cov = f"{100 * np.mean([r['covered'] for r in made]):.0f} %" if made else "-"
        amp_txt = f"{100 * max(amp):.1f} %" if amp else "-"
        glitchy = [r for r in done if r["glitches"]]
        flagged = f"{sum(r['pitch_quality_warning'] for r in glitchy)}/{len(glitchy)}"
        lines.append(
            f"{rig:15s} {len(sel):3d} {med:>9s} {worst:>8s} {cov:>8s} {len(done) - len(made):5d} "
            f"{sum(r['violation'] for r in done):5d} {sum(r['false_onset'] for r in done):11d} "
            f"{sum(r['missed_onset'] for r in done):6d} {amp_txt:>11s} {flagged:>16s} "
            f"{sum(bool(r['exception']) for r in sel):10d} {sum(r.get('calm_warned', False) for r in done):11d}")
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--sessions", type=int, default=20)
    ap.add_argument("--first-seed", type=int, default=100, help="report seeds from 100; 0-7 were tuning")
    ap.add_argument("--seeds", type=int, nargs="*", help="exactly these seeds")
    ap.add_argument("--workers", type=int, default=1)
    ap.add_argument("--json", help="write the rows here")
    ap.add_argument("--check", action="store_true", help="only the self-checks")
    ap.add_argument("--online", action="store_true",
                    help="also feed each session to the live estimator core (slower)")
    ap.add_argument("--top", type=float, nargs=2, metavar=("LO", "HI"),
                    help="redraw each session's top speed in [LO, HI] x U_f (with_top)")
    ap.add_argument("--forced", action="store_true", help="with --top: strong random forcing (with_top)")
    ap.add_argument("--hidden-structure", type=float, default=0.0, metavar="SCALE",
                    help="the hidden rig's x_a, I_a, m_T, a off too (with_hidden_structure; 1: 8/5/3/5 %%)")
    args = ap.parse_args(argv)
    fails = self_check()
    for f in fails:
        print(f"SELF-CHECK FAILED: {f}")
    if fails:
        return 1
    if args.check:
        return 0
    seeds = args.seeds if args.seeds else range(args.first_seed, args.first_seed + args.sessions)
    specs = [draw_spec(s) for s in seeds]
    if args.top:
        specs = [with_top(sp, *args.top, forced=args.forced) for sp in specs]
    if args.hidden_structure < 0 or not math.isfinite(args.hidden_structure):
        ap.error(f"--hidden-structure = {args.hidden_structure} (-) must be >= 0")
    if args.hidden_structure:
        specs = [with_hidden_structure(sp, args.hidden_structure) for sp in specs]
    t0 = time.perf_counter()
    if args.workers > 1:
        with Pool(args.workers) as pool:
            rows = []
            for r in pool.imap(partial(run_session, online=args.online), specs, chunksize=1):
                print_row(r)
                rows.append(r)
    else:
        rows = []
        for sp in specs:
            r = run_session(sp, online=args.online)
            print_row(r)
            rows.append(r)
    for r in rows:
        if r.get("exception"):
            print(f"--- seed {r['seed']} exception:\n{r['exception']}")
        if r.get("null") or (r.get("predicted_mps") is not None and not math.isfinite(r.get("predicted_mps", 0))):
            print(f"--- seed {r['seed']} null: {r['reason']}; methods: {r['method_reasons']}")
    finish(rows, table(rows), t0, args.workers, args.json)
    return 0


if __name__ == "__main__":
    sys.exit(main())
