"""Benchmarks of issues 4 and 16: the compiled integrator vs scipy solve_ivp at equal
accuracy, its compile cost, a 40-speed sweep, 40 sessions (models) at once, a 100-point
continued branch, streaming cost, and the cost of a new tunnel speed on a ramp (issue of
helper H: old per-speed coefficients vs the batched phi-block exponential). Baselines run in
this process.

Run: PYTHONPATH=. python bench/bench_nonlinear.py         (everything)
     PYTHONPATH=. python bench/bench_nonlinear.py ramp    (only the new-speed / ramp figures)
"""
from __future__ import annotations

import math
import os

if os.environ.get("BENCH_DEFAULT_BLAS_THREADS") != "1":
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # small matrices: threads only contend

import subprocess  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402
from scipy.integrate import solve_ivp  # noqa: E402
from scipy.linalg import expm  # noqa: E402

from aeroelastic_twin.nonlinear import integrate  # noqa: E402
from aeroelastic_twin.nonlinear.continuation import continue_lco  # noqa: E402
from aeroelastic_twin.nonlinear.integrate import simulate, simulate_many, step_block  # noqa: E402
from aeroelastic_twin.physics.model import AeroelasticModel  # noqa: E402
from aeroelastic_twin.physics.parameters import load_parameters  # noqa: E402
from aeroelastic_twin.rig.schedule import SpeedSchedule  # noqa: E402
from aeroelastic_twin.rig.simulator import RigSimulator  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
U_F = 10.90195


def timed(fn):
    t0 = time.perf_counter()
    out = fn()
    return out, time.perf_counter() - t0


def ivp(model, U, T, Z0, method, rtol, t_eval):
    sol = solve_ivp(lambda t, z: model.rhs(z, U), (0, T), Z0, method=method, rtol=rtol,
                    atol=rtol * 1e-3, t_eval=t_eval)
    assert sol.success, sol.message
    return sol.y.T


FIRST_CALL = """
import time
t0 = time.perf_counter()
from aeroelastic_twin.nonlinear.integrate import simulate
from aeroelastic_twin.physics.model import AeroelasticModel
from aeroelastic_twin.physics.parameters import load_parameters
m = AeroelasticModel(load_parameters("abdelkefi2013.yaml"))
t1 = time.perf_counter()
simulate(m, 0.01, m.initial_state(h=0.01), 11.0)
t2 = time.perf_counter()
simulate(m, 0.01, m.initial_state(h=0.01), 11.0)
print(t2 - t1, time.perf_counter() - t2)
"""


def compile_cost() -> None:
    """First simulate() in a fresh process: with an empty kernel cache, then a warm one."""
    with tempfile.TemporaryDirectory() as cache:
        env = dict(os.environ, AEROELASTIC_TWIN_CACHE=cache, PYTHONPATH=str(ROOT))
        for label in ("empty cache (compiles)", "warm cache (loads)"):
            out = subprocess.run([sys.executable, "-c", FIRST_CALL], env=env, capture_output=True,
                                 text=True, check=True).stdout.split()
            first, second = float(out[0]), float(out[1])
            print(f"first simulate() in a new process, {label}: {first:.2f} s (next call {second * 1e3:.1f} ms)")


# --- baseline for the new-speed figures: the coefficients as computed before ------------
def old_convolution_weights(B, G, tau, nodes):
    """The former polynomial_convolution_weights for one matrix: scipy expm per call."""
    n, r = G.shape
    K = nodes.size
    A = np.zeros((n + K * r, n + K * r))
    A[:n, :n], A[:n, n:n + r] = tau * B, tau * G
    for j in range(K - 1):
        A[n + j * r:n + (j + 1) * r, n + (j + 1) * r:n + (j + 2) * r] = np.eye(r)
    X = expm(A)
    blocks = np.stack([X[:n, n + j * r:n + (j + 1) * r] for j in range(K)])
    C = np.linalg.inv(np.vander(nodes / tau, K, increasing=True))
    fact = np.array([math.factorial(m) for m in range(K)], dtype=float)
    return X[:n, :n], np.einsum("mi,m,mnr->inr", C, fact, blocks)


def old_step_coefficients(model, ch, U, h, p, start=True):
    """Before: 7 scipy expm calls per speed (predictor, corrector, p start steps), always
    including the start block; a batch of speeds is a loop."""
    U = np.asarray(U, dtype=float)
    if U.ndim:
        cos = [old_step_coefficients(model, ch, u, h, p) for u in U]
        return integrate._StepCoefficients(*(np.stack([getattr(c, f) for c in cos])
                                             for f in ("E", "Wp", "Wc", "Es", "Ws")))
    B, G = model.state_matrices(U), integrate._input_matrix(model, ch, U)
    E, Wp = old_convolution_weights(B, G, h, -h * np.arange(p))
    _, Wc = old_convolution_weights(B, G, h, h * np.arange(1, -p, -1))
    start_blocks = [old_convolution_weights(B, G, j * h, h * np.arange(p + 1)) for j in range(1, p + 1)]
    return integrate._StepCoefficients(E, Wp, Wc, np.stack([e for e, _ in start_blocks]),
                                       np.stack([w for _, w in start_blocks]))


def cpu_per_call(fn, repeats):
    """CPU time (s, all threads of this process) per call."""
    t0 = time.process_time()
    for _ in range(repeats):
        fn()
    return (time.process_time() - t0) / repeats


def simulator_ramp_cpu(params, seconds=10.0, block=10, end_speed=13.0):
    """CPU (s) of RigSimulator over a 8 -> end_speed m/s ramp of ``seconds`` (500 speeds at
    0.01 m/s to 13 m/s), in blocks of ``block`` samples as the node advances it, after a
    pluck at 0.1 s; kernel load and start excluded. Returns (CPU s, end state)."""
    sched = SpeedSchedule.from_segments([{"speed": 8.0, "dwell": 0.2},
                                         {"ramp_to": end_speed, "duration": seconds}])
    integrate._CACHE.clear()
    sim = RigSimulator(params, schedule=sched, plucks=[(0.1, 0.005)])
    sim.run(0.2)
    t0 = time.process_time()
    for _ in range(int(seconds * sim.rate) // block):
        sim.advance(block)
    return time.process_time() - t0, sim.state


def ramp_cost() -> None:
    """New-speed cost and a simulated 10 s ramp: old coefficients vs the batched phi blocks."""
    threads = os.environ.get("OPENBLAS_NUM_THREADS", "default")
    print(f"new tunnel speed (OPENBLAS_NUM_THREADS={threads}; CPU time of all threads):")
    params = load_parameters(ROOT / "config" / "abdelkefi2013.yaml")
    model = AeroelasticModel(params)
    ch, h, p = integrate._channels(model, False), 1e-3, integrate.DEFAULT_ORDER
    speeds = 8.0 + 0.01 * np.arange(40)
    it = iter(np.tile(speeds, 1000))
    old = cpu_per_call(lambda: old_step_coefficients(model, ch, next(it), h, p), 40)
    new_start = cpu_per_call(lambda: integrate._step_coefficients(model, ch, next(it), h, p), 40)
    new_one = cpu_per_call(lambda: integrate._step_coefficients(model, ch, next(it), h, p, False), 40)
    new_ten = cpu_per_call(lambda: integrate._step_coefficients(model, ch, speeds[:10], h, p, False), 10) / 10
    ref, got = old_step_coefficients(model, ch, speeds, h, p), integrate._step_coefficients(model, ch, speeds, h, p)
    diff = max(float(np.max(np.abs(getattr(ref, f) - getattr(got, f))) / np.max(np.abs(getattr(ref, f))))
               for f in ("E", "Wp", "Wc", "Es", "Ws"))
    print(f"  before (7 scipy expm, with start block): {old * 1e3:.2f} ms per speed")
    print(f"  after, with start block (a restart):     {new_start * 1e3:.3f} ms ({old / new_start:.0f}x less)")
    print(f"  after, ramp speed (no start block):      {new_one * 1e3:.3f} ms ({old / new_one:.0f}x less)")
    print(f"  after, 10 new speeds in one block:       {new_ten * 1e3:.3f} ms per speed ({old / new_ten:.0f}x less)")
    print(f"  largest coefficient difference before/after: {diff:.1e} of the coefficient's size")
    saved = integrate._step_coefficients
    integrate._step_coefficients = old_step_coefficients
    try:
        t_old, Z_old = simulator_ramp_cpu(params)
    finally:
        integrate._step_coefficients = saved
    t_new, Z_new = simulator_ramp_cpu(params)
    t_dwell, _ = simulator_ramp_cpu(params, end_speed=8.0)
    rel = float(np.max(np.abs(Z_old - Z_new)) / np.max(np.abs(Z_old)))
    print(f"  RigSimulator, 10 s ramp 8 -> 13 m/s (500 speeds), 10-sample blocks: before {t_old:.2f} s CPU, "
          f"after {t_new:.3f} s CPU ({t_old / t_new:.0f}x less; {t_new / 10 * 100:.1f} % of a core at 1x, "
          f"{t_new / 5 * 100:.1f} % at 2x real time); end states differ by {rel:.1e} "
          f"relative (h at the end {Z_new[0]:.2e} m)")
    print(f"  same simulator at a constant 8 m/s for 10 s (floor): {t_dwell:.3f} s CPU")


def ramp_cost_default_threads() -> None:
    """The same figures in a process with OpenBLAS's default threads, as the node runs."""
    env = {k: v for k, v in os.environ.items() if k != "OPENBLAS_NUM_THREADS"}
    env.update(BENCH_DEFAULT_BLAS_THREADS="1", PYTHONPATH=str(ROOT))
    subprocess.run([sys.executable, __file__, "ramp"], env=env, check=True)


def main() -> None:
    compile_cost()
    model = AeroelasticModel(load_parameters(ROOT / "config" / "abdelkefi2013.yaml"))
    Z0 = model.initial_state(h=0.01)
    # --- one 200 s LCO trajectory -------------------------------------------------
    T, rate = 200.0, 500.0
    te = np.arange(0, T + 1e-9, 1 / rate)
    U = 1.02 * U_F
    ref, t_ref = timed(lambda: ivp(model, U, T, Z0, "DOP853", 1e-12, te))
    scale = np.max(np.abs(ref), axis=0)
    err = lambda Z: float(np.max(np.abs(Z - ref) / scale))  # noqa: E731
    print(f"200 s LCO at 1.02 U_f (reference DOP853 rtol 1e-12: {t_ref:.2f} s)")
    ours = {}
    for dt in (1e-3, 2e-3):
        simulate(model, 1.0, Z0, U, dt=dt, output_rate=rate)  # warm caches / kernel
        tr, t_us = timed(lambda: simulate(model, T, Z0, U, dt=dt, output_rate=rate))
        ours[dt] = (err(tr.Z), t_us)
        print(f"  ours dt = {dt * 1e3:.0f} ms: error {ours[dt][0]:.2e}, {t_us:.3f} s")
    for method in ("DOP853", "LSODA"):
        rows = []
        for rtol in (1e-6, 1e-7, 1e-8, 1e-9, 1e-10):
            Z, t_m = timed(lambda: ivp(model, U, T, Z0, method, rtol, te))
            rows.append((rtol, err(Z), t_m))
            print(f"  {method} rtol {rtol:.0e}: error {rows[-1][1]:.2e}, {t_m:.2f} s")
        for dt, (e_us, t_us) in ours.items():
            ok = [r for r in rows if r[1] <= e_us]
            if ok:
                r = min(ok, key=lambda r: r[2])
                print(f"  -> equal accuracy vs ours dt={dt * 1e3:.0f} ms: {method} rtol {r[0]:.0e} "
                      f"({r[1]:.1e} <= {e_us:.1e}): speed-up {r[2] / t_us:.1f}x")
            else:
                print(f"  -> {method}: no tested tolerance reaches ours dt={dt * 1e3:.0f} ms "
                      f"({e_us:.1e}); tightest {rows[-1][1]:.1e} at {rows[-1][2]:.2f} s: "
                      f"speed-up >= {rows[-1][2] / t_us:.1f}x")
    # --- 40-speed sweep -----------------------------------------------------------
    speeds = np.linspace(0.9, 1.5, 40) * U_F
    Ts = 20.0
    te = np.arange(0, Ts + 1e-9, 1 / rate)
    batch, t_b = timed(lambda: simulate(model, Ts, Z0, speeds, dt=2e-3, output_rate=rate))
    loop, t_l = timed(lambda: [simulate(model, Ts, Z0, u, dt=2e-3, output_rate=rate) for u in speeds])
    refs = [ivp(model, u, Ts, Z0, "DOP853", 1e-12, te) for u in speeds[::13]]
    e_b = max(float(np.max(np.abs(batch.Z[:, 13 * i] - r)) / np.max(np.abs(r))) for i, r in enumerate(refs))
    print(f"40 speeds x {Ts:.0f} s: ours batch {t_b:.2f} s, ours loop {t_l:.2f} s (error {e_b:.1e})")
    for rtol in (1e-8, 1e-9):
        _, t_i = timed(lambda: [ivp(model, u, Ts, Z0, "DOP853", rtol, te) for u in speeds])
        e_i = max(float(np.max(np.abs(ivp(model, u, Ts, Z0, "DOP853", rtol, te) - r)) / np.max(np.abs(r)))
                  for u, r in zip(speeds[::13], refs))
        best = min(t_b, t_l)
        print(f"  loop of DOP853 rtol {rtol:.0e} (error {e_i:.1e}): {t_i:.2f} s -> speed-up {t_i / best:.0f}x")
    # --- many sessions (models) at once ---------------------------------------------
    base = model.params
    models = [AeroelasticModel(base.with_effect("pitch_cubic_stiffness", k_a2=k))
              for k in np.linspace(60.0, 160.0, 40)]
    simulate_many(models[:2], 0.1, Z0, 1.1 * U_F)
    many, t_m = timed(lambda: simulate_many(models, Ts, Z0, 1.1 * U_F, dt=2e-3, output_rate=rate))
    single, t_s = timed(lambda: [simulate(m, Ts, Z0, 1.1 * U_F, dt=2e-3, output_rate=rate) for m in models])
    same = max(float(np.max(np.abs(many.Z[:, i] - s.Z))) for i, s in enumerate(single))
    print(f"40 models x {Ts:.0f} s (k_a2 60..160): simulate_many {t_m:.3f} s, loop of simulate "
          f"{t_s:.3f} s (ratio {t_s / t_m:.1f}x, max difference {same:.1e})")
    # --- continuation -------------------------------------------------------------
    bristol = AeroelasticModel(load_parameters(ROOT / "config" / "bristol_model1.yaml"))
    continue_lco(bristol, (13.0, 22.0), points=10)
    br, t_c = timed(lambda: continue_lco(bristol, (13.0, 22.0), points=100))
    print(f"continuation bristol_model1: {len(br.points)} points, fold {br.fold_speed_mps:.4f} m/s, "
          f"last speed {br.points[-1].speed_mps:.2f} m/s, {t_c:.2f} s")
    # --- streaming ----------------------------------------------------------------
    Uc = np.full(10000, U)
    Z = Z0.copy()
    step_block(model, Z, 1e-3, Uc[:100])
    t0 = time.perf_counter()
    for k in range(0, Uc.size, 50):
        Zb, _ = step_block(model, Z, 1e-3, Uc[k:k + 50])
        Z = Zb[-1]
    per = (time.perf_counter() - t0) / Uc.size
    print(f"step_block: {per * 1e6:.1f} us per 1 ms sample = {per * 1e3 * 100:.2f} % of a core at 1 kHz")


if __name__ == "__main__":
    if sys.argv[1:] == ["ramp"]:
        ramp_cost()
        if os.environ.get("BENCH_DEFAULT_BLAS_THREADS") != "1":
            ramp_cost_default_threads()
    else:
        main()
        ramp_cost()
        ramp_cost_default_threads()
