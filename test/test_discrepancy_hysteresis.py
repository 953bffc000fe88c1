"""Up/down hysteresis features of the discrepancy workflow (issue 8, step 2).

Measured data: bristol_model1 with the authors' pitch spring (k_alpha2 = 751.6,
k_alpha3 = 5006.7; subcritical Hopf, fold 14.66 m/s, linear flutter 17.96 m/s, Bristol
data README and docs/discrepancy.md). Between the fold and the flutter speed an up sweep
from rest (small pluck) decays, while a down sweep started on the large LCO keeps it:
the hysteresis the linear model (k_alpha2 = k_alpha3 = 0) cannot have.
"""
from __future__ import annotations

import numpy as np
import pytest

from aeroelastic_twin.discrepancy.diagnose import diagnose
from aeroelastic_twin.discrepancy.evaluation import DiagnoseSettings, evaluate, overall_gap, residuals
from aeroelastic_twin.discrepancy.features import (
    HYSTERESIS_KINDS,
    MeasuredExperiment,
    MeasuredSegment,
    experiment_features,
)
from aeroelastic_twin.nonlinear.integrate import simulate
from aeroelastic_twin.physics.model import AeroelasticModel
from aeroelastic_twin.physics.parameters import load_parameters
from aeroelastic_twin.viz.report import markdown

SPEEDS = (15.0, 16.0, 17.0)  # m/s, between the fold (14.66) and the Hopf (17.96)
DURATION = 6.0  # s per record
RATE = 200.0  # Hz, the replay's sampling
DT = 2.5e-3  # s, the replay's step for smooth effects
PLUCK = 0.002  # m, small release height of the up sweep
NOISE = {"alpha": 2e-4, "h": 2e-5}  # rad, m: sensor noise added to the records


def _record(traj, i: int, rng) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    t = traj.t
    return (t, traj.alpha[:, i] + rng.normal(0, NOISE["alpha"], t.size),
            traj.h[:, i] + rng.normal(0, NOISE["h"], t.size))


@pytest.fixture(scope="module")
def truth():
    return load_parameters("bristol_model1.yaml")


@pytest.fixture(scope="module")
def sweep(truth) -> MeasuredExperiment:
    model = AeroelasticModel(truth)
    rng = np.random.default_rng(8)
    segs = []
    # Up sweep: each speed from rest with a small pluck (stable equilibrium below the Hopf).
    up = simulate(model, DURATION, np.stack([model.initial_state(h=PLUCK)] * len(SPEEDS)),
                  U=np.array(SPEEDS), dt=DT, output_rate=RATE)
    for i, U in enumerate(SPEEDS):
        t, a, h = _record(up, i, rng)
        segs.append(MeasuredSegment(U, t, a, t, h, pluck_h_m=PLUCK, direction="up", label=f"up {U}"))
    # Down sweep: settle on the large LCO at the top speed, then step down; each record
    # starts from the end state of the previous one (lag states at rest, as the replay).
    settle = simulate(model, 4.0, model.initial_state(h=0.03), U=SPEEDS[-1], dt=DT, output_rate=RATE)
    Z = settle.Z[-1]
    for U in SPEEDS[::-1]:
        start = (float(Z[0]), float(Z[1]), float(Z[2]), float(Z[3]))
        tr = simulate(model, DURATION, model.initial_state(h=start[0], h_dot=start[1], alpha=start[2],
                                                           alpha_dot=start[3]),
                      U=U, dt=DT, output_rate=RATE)
        t = tr.t
        a = tr.alpha + rng.normal(0, NOISE["alpha"], t.size)
        h = tr.h + rng.normal(0, NOISE["h"], t.size)
        segs.append(MeasuredSegment(U, t, a, t, h, start_state=start, direction="down", label=f"down {U}"))
        Z = tr.Z[-1]
    return MeasuredExperiment(segments=tuple(segs), name="bristol_model1_sweep")


@pytest.fixture(scope="module")
def measured(sweep):
    return {f.name: f for f in experiment_features(sweep)}


def _hyst(measured):
    return {n: f for n, f in measured.items() if f.kind in HYSTERESIS_KINDS}


def test_measured_hysteresis_is_large(measured):
    h = _hyst(measured)
    for U in SPEEDS:
        f = h[f"hyst.alpha.amplitude_difference.U{U:.3f}"]
        # LCO pitch amplitude of model 1 here is 0.07-0.09 rad; the up record has decayed.
        assert f.value > 0.05 and f.value / f.sigma > 20, (U, f)
        fh = h[f"hyst.h.amplitude_difference.U{U:.3f}"]
        assert fh.value > 0.01 and fh.value / fh.sigma > 20, (U, fh)
    # Down sweep sustains an LCO at all three speeds, up sweep at none: 3 cells of 1 m/s.
    assert h["hysteresis_width"].value == pytest.approx(3.0)
    assert h["hysteresis_width"].sigma == pytest.approx(0.5)
    # LCOs reach down to the lowest tested speed, below the linear flutter speed 17.96 m/s.
    assert h["lco_lowest_speed"].value == pytest.approx(15.0)


def test_true_model_matches_linear_model_does_not(truth, sweep, measured):
    h = _hyst(measured)
    names = list(h)
    s = DiagnoseSettings()
    z_true = residuals(measured, evaluate(truth, sweep, h, s), names, use_proxy=False)
    linear = truth.replace(effects={}, name="bristol_model1_linear")
    z_lin = residuals(measured, evaluate(linear, sweep, h, s), names, use_proxy=False)
    zt, zl = dict(zip(names, z_true)), dict(zip(names, z_lin))
    assert np.max(np.abs(z_true)) < 3.0, zt
    assert overall_gap(z_true) < 1.5
    # The linear model has no LCO below 17.96 m/s: no hysteresis at all.
    assert zl["hysteresis_width"] < -5.0
    assert zl["lco_lowest_speed"] > 3.0
    for U in SPEEDS:
        assert zl[f"hyst.alpha.amplitude_difference.U{U:.3f}"] < -10.0
    assert overall_gap(z_lin) > 10 * overall_gap(z_true)


def test_hysteresis_enters_gap_table_and_json(truth, sweep):
    """Linear model against the sweep: the hysteresis features are in the feature gaps
    (before/after, JSON) and the report table. (Which effect the workflow names from
    these three speeds is not asserted here; the Bristol CBC case tests that.)"""
    linear = truth.replace(effects={}, name="bristol_model1_linear")
    d = diagnose(linear, sweep, DiagnoseSettings(max_candidates=2))
    rows = {g["name"]: g for g in d.to_dict()["features"]}
    for key in ("hysteresis_width", "lco_lowest_speed", "hyst.alpha.amplitude_difference.U16.000"):
        assert key in rows and {"before", "after", "z_before", "z_after"} <= set(rows[key])
    assert abs(rows["hysteresis_width"]["z_before"]) > 5.0
    assert rows["hyst.alpha.amplitude_difference.U16.000"]["heldout"]  # 16 m/s held out by default
    assert "hysteresis_width" in markdown(d, sweep, {})
    print(f"\nsweep: {d.missing_effect} {d.parameters}; gap {d.gap_before:.1f} -> {d.gap_after:.1f}; "
          f"hysteresis_width z {rows['hysteresis_width']['z_before']:+.1f} -> "
          f"{rows['hysteresis_width']['z_after']:+.1f}")
