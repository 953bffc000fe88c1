"""Benchmarks of issue 4: fast integrator vs scipy solve_ivp at equal accuracy, a 40-speed
sweep, a 100-point continued branch, and streaming cost. Baselines run in this process.

Run: PYTHONPATH=. python bench/bench_nonlinear.py
"""
from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # small matrices: threads only contend

import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402
from scipy.integrate import solve_ivp  # noqa: E402

from aeroelastic_twin.nonlinear.continuation import continue_lco  # noqa: E402
from aeroelastic_twin.nonlinear.integrate import simulate, step_block  # noqa: E402
from aeroelastic_twin.physics.model import AeroelasticModel  # noqa: E402
from aeroelastic_twin.physics.parameters import load_parameters  # noqa: E402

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


def main() -> None:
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
    main()
