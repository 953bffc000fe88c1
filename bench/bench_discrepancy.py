"""Benchmark of the discrepancy workflow: wall time per case (target < 2 min each).

Cases: one hidden effect per vocabulary entry (strong strength), the negative control,
the paper's Table 2 case and the Bristol CBC case. The in-process baseline is the cost
of one replay of the experiment (one batch integration + features), so the ratio says
how many replay-equivalents a diagnosis costs.

Run: PYTHONPATH=. python bench/bench_discrepancy.py [effect ...]
"""
from __future__ import annotations

import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "test"))

import discrepancy_data as dd  # noqa: E402

from aeroelastic_twin.discrepancy.features import experiment_features, load_summary  # noqa: E402
from aeroelastic_twin.discrepancy.workflow import DiagnoseSettings, diagnose, evaluate  # noqa: E402
from aeroelastic_twin.physics.parameters import load_parameters  # noqa: E402


def main(effects: list[str]) -> None:
    base = dd.linear_baseline()
    exp0 = dd.generate(base, dd.programme_speeds(), seed=11)
    meas = {f.name: f for f in experiment_features(exp0)}
    t0 = time.perf_counter()
    evaluate(base.with_effect("pitch_cubic_stiffness", k_a2=1.0), exp0, meas, DiagnoseSettings())
    replay_s = time.perf_counter() - t0
    print(f"one replay + features (5 segments x 6 s): {replay_s:.3f} s")
    rows = []

    def case(label: str, params, exp, truth: str, value: float | None = None) -> None:
        t = time.perf_counter()
        d = diagnose(params, exp)
        dt = time.perf_counter() - t
        got = ""
        if value is not None and d.parameters.get(truth):
            (k, v), = d.parameters[truth].items()
            got = f"{k} = {v:.4g} (true {value:.4g}, {100 * (v - value) / value:+.1f} %)"
        rows.append((label, d.missing_effect, dt, dt / replay_s, d.gap_before, d.gap_after, got))

    case("negative control", base, exp0, "none")
    for eff in effects:
        key, _weak, strong = dd.HIDDEN[eff]
        t = time.perf_counter()
        exp = dd.generate(dd.hidden_truth(eff, strong), dd.programme_speeds(), seed=3)
        print(f"generated {eff} data in {time.perf_counter() - t:.1f} s")
        case(f"hidden {eff}", base, exp, eff, strong)
    qs = load_parameters("abdelkefi2013.yaml").replace(aero="quasi-steady", name="abdelkefi2013_qs")
    case("paper Table 2 (quasi-steady)", qs, load_summary(ROOT / "config" / "abdelkefi2013_table2.yaml"),
         "unsteady_aerodynamics")
    bristol = ROOT.parent / "shared" / "data" / "bristol-flutter-rig" / "model1"
    if bristol.is_dir():
        lin = load_parameters("bristol_model1.yaml").replace(effects={}, name="bristol_model1_linear")
        exp_b = dd.bristol_cbc_experiment(bristol)
        t = time.perf_counter()
        d = diagnose(lin, exp_b)
        dt = time.perf_counter() - t
        p = d.parameters
        rows.append(("Bristol CBC (linear model 1)", d.missing_effect, dt, dt / replay_s, d.gap_before,
                     d.gap_after,
                     f"k_a1 = {p.get('pitch_quadratic_stiffness', {}).get('k_a1', float('nan')):.1f} "
                     f"(authors 751.6), k_a2 = {p.get('pitch_cubic_stiffness', {}).get('k_a2', float('nan')):.1f} "
                     f"(authors 5006.7), {d.signatures['updated'].get('criticality')}"))
    print(f"\n{'case':34s} {'named':52s} {'time s':>7s} {'replays':>8s} {'gap':>14s}  parameter")
    for label, name, dt, ratio, gb, ga, got in rows:
        print(f"{label:34s} {name:52s} {dt:7.1f} {ratio:8.0f} {gb:6.2f}->{ga:5.2f}  {got}")
    worst = max(r[2] for r in rows)
    print(f"\nslowest case: {worst:.1f} s (target < 120 s)")


if __name__ == "__main__":
    main(sys.argv[1:] or list(dd.HIDDEN))
