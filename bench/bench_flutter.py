"""Benchmark: one flutter solve and a 1000-speed root locus (issue 16 target: solve < 1 ms
at 1e-9 m/s).

Baselines in the same process:
* previous: the method this project used before issue 16 (eigenvalues on the whole grid,
  Brent's method on the growth rate, a divergence loop, finite-difference slope and a
  40-speed root locus for the mode name), kept here verbatim in behaviour;
* naive: one np.linalg.eigvals call per grid speed and a bisection to the same tolerance.
The ratios are the figures to quote; absolute times depend on the machine's load.
Run: .venv/bin/python bench/bench_flutter.py
"""
from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # small matrices: threads only contend

import time  # noqa: E402

import numpy as np  # noqa: E402
from scipy.optimize import brentq, linear_sum_assignment  # noqa: E402

from aeroelastic_twin.physics.flutter import (  # noqa: E402
    MODE_NAMES,
    flutter_speed,
    max_growth_rate,
    oscillatory_eigenvalues,
    root_locus,
)
from aeroelastic_twin.physics.model import AeroelasticModel  # noqa: E402
from aeroelastic_twin.physics.parameters import load_parameters  # noqa: E402


def best_of(fn, repeat: int) -> float:
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times)


def naive_flutter(model: AeroelasticModel, lo=0.05, hi=100.0, n=200, xtol=1e-9) -> float:
    def growth(u):
        lam = np.linalg.eigvals(model._state_matrix_direct(u))
        osc = lam.real[lam.imag > 1e-9]
        return osc.max() if osc.size else -np.inf
    speeds = np.linspace(lo, hi, n)
    g = [growth(u) for u in speeds]
    i = next(k for k in range(n - 1) if g[k] < 0 <= g[k + 1])
    a, b = speeds[i], speeds[i + 1]
    while b - a > xtol:
        m = 0.5 * (a + b)
        a, b = (m, b) if growth(m) < 0 else (a, m)
    return 0.5 * (a + b)


def _previous_locus_mode(model: AeroelasticModel, speeds: np.ndarray) -> str:
    osc = oscillatory_eigenvalues(np.linalg.eigvals(model.state_matrices(speeds)))
    tracked = np.empty_like(osc)
    tracked[0] = osc[0][np.argsort(np.abs(osc[0].imag))]
    for i in range(1, len(speeds)):
        pred = tracked[i - 1] if i < 2 else 2 * tracked[i - 1] - tracked[i - 2]
        cost = np.abs(pred[:, None] - osc[i][None, :])
        _, cols = linear_sum_assignment(np.where(np.isfinite(cost), cost, 1e12))
        tracked[i] = osc[i][cols]
    return MODE_NAMES[int(np.argmax(tracked[-1].real))]


def previous_flutter(model: AeroelasticModel, U_min=0.05, U_max=100.0, n_grid=200, xtol=1e-9):
    """The pre-issue-16 flutter_speed: (U_f, slope, mode, divergence)."""
    speeds = np.linspace(U_min, U_max, n_grid)
    lam = oscillatory_eigenvalues(np.linalg.eigvals(model.state_matrices(speeds)))
    growth = np.max(np.where(np.isnan(lam.real), -np.inf, lam.real), axis=1)
    i = int(np.nonzero((growth[:-1] < 0) & (growth[1:] >= 0))[0][0])
    dets = np.array([np.linalg.det(model.matrices(u)[2]) for u in speeds])
    change = np.nonzero(np.sign(dets[:-1]) * np.sign(dets[1:]) < 0)[0]
    divergence = None if change.size == 0 else change[0]
    U_f = float(brentq(lambda u: max_growth_rate(model, u), speeds[i], speeds[i + 1],
                       xtol=xtol, rtol=4 * np.finfo(float).eps))
    np.linalg.eigvals(model.state_matrix(U_f))
    du = 1e-4 * max(U_f, 1.0)
    slope = (max_growth_rate(model, U_f + du) - max_growth_rate(model, U_f - du)) / (2 * du)
    mode = _previous_locus_mode(model, np.linspace(U_min, U_f, 40))
    return U_f, slope, mode, divergence


def main() -> None:
    print(f"{'case':44s} {'time':>10s} {'target':>8s}")
    for config in ("abdelkefi2013.yaml", "bristol_model1.yaml"):
        model = AeroelasticModel(load_parameters(config))
        t_ours = best_of(lambda: flutter_speed(model), 50)
        t_mode = best_of(lambda: flutter_speed(model).mode, 20)
        t_prev = best_of(lambda: previous_flutter(model), 20)
        t_naive = best_of(lambda: naive_flutter(model), 3)
        r = flutter_speed(model)
        U_prev, slope_prev, mode_prev, _ = previous_flutter(model)
        U_naive = naive_flutter(model)
        print(f"{'flutter solve, ' + config:44s} {t_ours*1e3:8.3f} ms {'1 ms':>8s}"
              f"   previous {t_prev*1e3:.2f} ms (ratio {t_prev/t_ours:.1f}x), "
              f"naive {t_naive*1e3:.1f} ms (ratio {t_naive/t_ours:.1f}x)")
        print(f"{'  accuracy':44s} |U - U_previous| {abs(r.flutter_speed_mps - U_prev):.1e} m/s, "
              f"|U - U_naive| {abs(r.flutter_speed_mps - U_naive):.1e} m/s, "
              f"slope {r.growth_rate_slope:.6f} vs FD {slope_prev:.6f} 1/m")
        print(f"{'  solve + mode name (lazy), ' + config:44s} {t_mode*1e3:8.3f} ms"
              f"   previous (always named) {t_prev*1e3:.2f} ms, mode {r.mode} (previous {mode_prev})")
        speeds = np.linspace(0.05, 20.0, 1000)
        t_rl = best_of(lambda: root_locus(model, speeds), 5)
        print(f"{'root locus 1000 speeds, ' + config:44s} {t_rl*1e3:8.2f} ms {'200 ms':>8s}")


if __name__ == "__main__":
    main()
