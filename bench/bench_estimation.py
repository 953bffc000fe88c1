"""Cost of the online estimator at default rates: 1000 Hz pitch, 500 Hz plunge (and
500 Hz acceleration), 20 Hz airspeed, one update per second, 60 s window.

Prints the cost per update, the cost of ingesting one second of data, and the share of
one core they take together; the baseline in the same process is the bare numpy work of
copying the samples (np.concatenate of the same arrays). Target: < 10 % of one core.
Run: PYTHONPATH=. python bench/bench_estimation.py  (OPENBLAS_NUM_THREADS=1 recommended:
threaded BLAS is slower on these small matrices when cores are busy).
"""
from __future__ import annotations

import time

import numpy as np

from aeroelastic_twin.estimation.online import EstimatorConfig, OnlineEstimator
from aeroelastic_twin.physics.parameters import load_parameters


def synthetic(seconds: float, rate: float, seed: int = 0):
    rng = np.random.default_rng(seed)
    t = np.arange(int(seconds * rate)) / rate
    tau = t % 15.0
    x = (np.exp(-0.1 * tau) * np.cos(2 * np.pi * 2.45 * tau)
         + 0.5 * np.exp(-3 * tau) * np.cos(2 * np.pi * 7.5 * tau))
    return t, x + 0.01 * rng.standard_normal(t.size)


def main() -> None:
    params = load_parameters("abdelkefi2013.yaml")
    est = OnlineEstimator(params, EstimatorConfig())
    total = 120.0
    tp, a = synthetic(total, 1000.0)
    th, h = synthetic(total, 500.0, 1)
    ts = np.arange(0, total, 0.05)
    ingest, update, n_upd = 0.0, [], 0
    base = 0.0
    for s in range(int(total)):
        sp = slice(s * 1000, (s + 1) * 1000)
        sh = slice(s * 500, (s + 1) * 500)
        ss = slice(s * 20, (s + 1) * 20)
        c0 = time.perf_counter()
        # messages arrive in small batches: 10 per call as a node would buffer them
        for k in range(0, 1000, 10):
            est.add_pitch(tp[sp][k:k + 10], 0.004 * a[sp][k:k + 10])
        for k in range(0, 500, 10):
            est.add_plunge(th[sh][k:k + 10], 0.001 * h[sh][k:k + 10])
            est.add_acceleration(th[sh][k:k + 10], 0.2 * h[sh][k:k + 10])
        est.add_speed(ts[ss], np.full(20, 5.0))
        c1 = time.perf_counter()
        e = est.update(float(tp[sp][-1]))
        c2 = time.perf_counter()
        np.concatenate([tp[sp], a[sp], th[sh], h[sh], h[sh]])
        c3 = time.perf_counter()
        ingest += c1 - c0
        base += c3 - c2
        if e is not None:
            update.append(c2 - c1)
            n_upd += 1
    upd = np.array(update)
    identifying = upd[20:]  # after min_dwell_s the SSI runs every update
    per_s = ingest / total + identifying.mean()
    print(f"ingest: {ingest / total * 1e3:.2f} ms per second of data (1000 + 500 + 500 + 20 samples; "
          f"bare copy baseline {base / total * 1e3:.3f} ms, ratio {ingest / max(base, 1e-12):.0f}x)")
    print(f"update: median {np.median(identifying) * 1e3:.1f} ms, max {identifying.max() * 1e3:.1f} ms "
          f"({identifying.size} updates with identification, window up to 60 s at 100 Hz)")
    print(f"update before identification: median {np.median(upd[:15]) * 1e3:.2f} ms")
    print(f"load at default rates: {per_s * 100:.1f} % of one core (target < 10 %)")
    print(f"last estimate: f = {e.frequencies_hz.round(3)} Hz, zeta = {e.damping_ratios.round(4)}, "
          f"level {e.level}")
    # Closing a dwell: once final (about 6.5 s into the next dwell, or at the end of input)
    # it is analysed as ``analyse`` does (estimation.dwell_analysis) and the fusion (the
    # model-based margin included) runs. ``finish`` closes it now: a one-off cost per dwell.
    c0 = time.perf_counter()
    fin = est.finish(total)
    c1 = time.perf_counter()
    med = float(np.median(identifying))
    print(f"dwell close (analyse_dwell + fusion of {len(est.dwells)} dwell(s)): {(c1 - c0) * 1e3:.0f} ms "
          f"({(c1 - c0) / med:.1f}x the median update); final estimate "
          f"{'none' if fin is None else f'{fin.predicted_flutter_speed_mps:.3f} m/s'}")


if __name__ == "__main__":
    main()
