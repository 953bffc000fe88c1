"""Benchmark of the discrepancy workflow: wall time per case, ratios to one replay.

Cases: one hidden effect per vocabulary entry (strong strength), the wrong coefficient
of a present effect and the linear-parameter errors, a stiffness error with a cubic
(sequential, up to 3 steps), the negative and wrong-rig controls, a 10-recording
campaign (10 plucked decays), the paper's Table 2 case and the Bristol CBC case. The
in-process baseline is the cost of one replay of the 5-segment experiment (one batch
integration + features), so each ratio says how many replay-equivalents a diagnosis
costs; "cores" is CPU time (this process and its workers) over wall time, and the
parallel speed-up the 1-process time over the 2-process time of one case (both only mean
something when the machine is otherwise idle).
Targets (issue 13/16): worst single case < 15 s, 10-recording campaign < 2 min, 3-step
sequential diagnosis < 5 min.

Run: .venv/bin/python bench/bench_discrepancy.py [quick]
"""
from __future__ import annotations

import resource
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "test"))

import discrepancy_data as dd  # noqa: E402

from aeroelastic_twin.discrepancy.diagnose import diagnose  # noqa: E402
from aeroelastic_twin.discrepancy.evaluation import DiagnoseSettings, evaluate  # noqa: E402
from aeroelastic_twin.discrepancy.features import experiment_features, load_summary  # noqa: E402
from aeroelastic_twin.physics.parameters import load_parameters  # noqa: E402
from aeroelastic_twin.resources import data_path  # noqa: E402


def _cpu_s() -> float:
    """CPU seconds of this process and its finished worker processes."""
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return time.process_time() + r.ru_utime + r.ru_stime


def _timed(base, exp, settings=DiagnoseSettings()):
    t, c = time.perf_counter(), _cpu_s()
    d = diagnose(base, exp, settings)
    wall = time.perf_counter() - t
    return d, wall, (_cpu_s() - c) / wall


def main(quick: bool) -> None:
    base = dd.linear_baseline()
    exp0 = dd.generate(base, dd.programme_speeds(), seed=11)
    meas = {f.name: f for f in experiment_features(exp0)}
    t0 = time.perf_counter()
    evaluate(base.with_effect("pitch_cubic_stiffness", k_a2=1.0), exp0, meas, DiagnoseSettings())
    replay_s = time.perf_counter() - t0
    print(f"baseline: one replay + features (5 segments x 6 s): {replay_s:.3f} s")
    rows = []

    def case(label, params, exp, settings=DiagnoseSettings()):
        d, dt, cores = _timed(params, exp, settings)
        steps = "; ".join(f"{s.effect} {s.parameters}" for s in d.steps) or d.missing_effect
        rows.append((label, d.missing_effect, dt, cores, len(d.steps), d.gap_before, d.gap_after, steps))
        return dt

    cubic = base.with_effect("pitch_cubic_stiffness", k_a2=100.0)
    c_exp = dd.generate(cubic.with_effect("pitch_cubic_stiffness", k_a2=150.0), dd.programme_speeds(), seed=3)
    t1 = case("wrong cubic coefficient, 1 process", cubic, c_exp, DiagnoseSettings(n_jobs=1))
    t2 = case("wrong cubic coefficient, 2 processes", cubic, c_exp)
    case("negative control", base, exp0)
    bristol_lin = load_parameters("bristol_model1.yaml").replace(effects={}, name="bristol_linear")
    case("wrong rig", bristol_lin, exp0)
    two = base.replace(k_a0=base.k_a0 * 1.08).with_effect("pitch_cubic_stiffness", k_a2=160.0)
    case("k_a0 error + cubic (3 steps max)", base, dd.generate(two, dd.programme_speeds(), seed=3))
    speeds10 = [round(f * dd.BASELINE_UF_MPS, 3) for f in (0.45, 0.5, 0.55, 0.6, 0.65, 0.7, 0.75, 0.8, 0.85, 0.9)]
    case("10-recording campaign (k_h error)", base, dd.generate(base.replace(k_h=base.k_h * 0.9), speeds10, seed=3))
    if not quick:
        for eff in dd.HIDDEN:
            _key, _weak, strong = dd.HIDDEN[eff]
            case(f"hidden {eff}", base, dd.generate(dd.hidden_truth(eff, strong), dd.programme_speeds(), seed=3))
        qs = load_parameters("abdelkefi2013.yaml").replace(aero="quasi-steady", name="abdelkefi2013_qs")
        case("paper Table 2 (quasi-steady)", qs, load_summary(ROOT / "config" / "abdelkefi2013_table2.yaml"))
        lin = load_parameters("bristol_model1.yaml").replace(effects={}, name="bristol_model1_linear")
        cbc = dd.bristol_cbc_experiment(data_path("bristol-flutter-rig") / "model1")
        tb1 = case("Bristol CBC (linear model 1), 1 step, 1 process", lin, cbc, DiagnoseSettings(max_steps=1, n_jobs=1))
        tb2 = case("Bristol CBC (linear model 1), 1 step, 2 processes", lin, cbc, DiagnoseSettings(max_steps=1))
        print(f"parallel speed-up, Bristol case: {tb1 / tb2:.2f}x")
        case("Bristol CBC (linear model 1), 3 steps", lin, cbc)
    print(f"\n{'case':50s} {'named':46s} {'time s':>7s} {'replays':>8s} {'cores':>5s} {'steps':>5s} "
          f"{'gap':>14s}  steps")
    for label, name, dt, cores, n, gb, ga, steps in rows:
        print(f"{label:50s} {name:46s} {dt:7.1f} {dt / replay_s:8.0f} {cores:5.2f} {n:5d} {gb:6.2f}->{ga:5.2f}  "
              f"{steps}")
    print(f"\nparallel speed-up on 2 cores (1 process / 2 processes, wrong-cubic case): {t1 / t2:.2f}x")
    print(f"slowest case: {max(r[2] for r in rows):.1f} s")


if __name__ == "__main__":
    main("quick" in sys.argv[1:])
