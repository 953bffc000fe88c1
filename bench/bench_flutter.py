"""Benchmark: one flutter solve and a 1000-speed root locus (issue 3 targets: < 5 ms, < 0.2 s).

Baseline in the same process: the same flutter search done naively, one np.linalg.eigvals
call per grid speed and a bisection to the same tolerance, to show what the batched
eigenvalues and Brent's method buy. Run: .venv/bin/python bench/bench_flutter.py
"""
from __future__ import annotations

import time

import numpy as np

from aeroelastic_twin.physics.flutter import flutter_speed, root_locus
from aeroelastic_twin.physics.model import AeroelasticModel
from aeroelastic_twin.physics.parameters import load_parameters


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
        return lam.real[lam.imag > 1e-9].max()
    speeds = np.linspace(lo, hi, n)
    g = [growth(u) for u in speeds]
    i = next(k for k in range(n - 1) if g[k] < 0 <= g[k + 1])
    a, b = speeds[i], speeds[i + 1]
    while b - a > xtol:
        m = 0.5 * (a + b)
        a, b = (m, b) if growth(m) < 0 else (a, m)
    return 0.5 * (a + b)


def main() -> None:
    print(f"{'case':42s} {'time':>10s} {'target':>8s}")
    for config in ("abdelkefi2013.yaml", "bristol_model1.yaml"):
        model = AeroelasticModel(load_parameters(config))
        t_ours = best_of(lambda: flutter_speed(model), 20)
        t_naive = best_of(lambda: naive_flutter(model), 3)
        U_ours, U_naive = flutter_speed(model).flutter_speed_mps, naive_flutter(model)
        print(f"{'flutter solve, ' + config:42s} {t_ours*1e3:8.2f} ms {'5 ms':>8s}"
              f"   naive {t_naive*1e3:.1f} ms, ratio {t_naive/t_ours:.1f}x, |dU| {abs(U_ours-U_naive):.1e} m/s")
        speeds = np.linspace(0.05, 20.0, 1000)
        t_rl = best_of(lambda: root_locus(model, speeds), 5)
        print(f"{'root locus 1000 speeds, ' + config:42s} {t_rl*1e3:8.2f} ms {'200 ms':>8s}")


if __name__ == "__main__":
    main()
