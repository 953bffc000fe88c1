"""The fusion's stability constraint (estimation/fusion.py, step 5): only a speed at which
the flutter mode was measured decaying bounds the flutter speed from below.

Rows are the exact poles of abdelkefi2013 (physics.flutter, MODEL.md's Table 2 rig:
U_f = 10.902 m/s) at 8, 9 and 10 m/s, plus one at 1.002 U_f where an LCO grows too slowly
to tell: identified as decaying by a fraction of its std (bench_independent seed 107 cut
its band at 9.908 m/s, above the true 9.888)."""
from __future__ import annotations

import numpy as np

from aeroelastic_twin.estimation.fusion import SpeedModes, fuse_flutter_predictions
from aeroelastic_twin.physics.flutter import eigenvalues, oscillatory_eigenvalues
from aeroelastic_twin.physics.model import AeroelasticModel
from aeroelastic_twin.physics.parameters import load_parameters


def _row(params, U: float, decay_std: float, decay_shift: float = 0.0) -> SpeedModes:
    lam = oscillatory_eigenvalues(eigenvalues(AeroelasticModel(params), U))[0] - decay_shift
    return SpeedModes(U, lam, np.full(2, decay_std), np.full(2, 0.002), np.full(2, 0.001), np.ones(2))


def test_a_speed_decaying_within_its_std_is_not_a_stable_speed():
    params = load_parameters("abdelkefi2013.yaml")
    rows = [_row(params, U, 0.02) for U in (8.0, 9.0, 10.0)]
    near = _row(params, 10.925, 0.05, decay_shift=0.03)  # 1.002 U_f, read ~0.03 1/s decaying
    assert near.eigenvalues.real.max() < 0
    fused = fuse_flutter_predictions(rows + [near], params.rho, params=params)
    assert fused.highest_stable_speed_mps == 10.0
    assert fused.low_mps < 10.902  # the truth is not cut off
    clear = _row(params, 10.925, 0.002, decay_shift=0.03)  # the same decay, over 10 of its stds
    assert fuse_flutter_predictions(rows + [clear], params.rho, params=params).highest_stable_speed_mps == 10.925


def test_without_a_rig_model_the_model_based_method_says_why_it_is_missing():
    """`analyse` without --config has no model to update: the model-based method (on by
    default, issue 12) was silently absent from the methods; now it is listed, unused, with
    the reason. With the model (the rig's exact poles, docs/model.md U_f 10.90 m/s) it runs."""
    params = load_parameters("abdelkefi2013.yaml")
    rows = [_row(params, U, 0.01) for U in (7.0, 8.0, 9.0, 10.0)]
    bare = fuse_flutter_predictions(rows, params.rho).method("model-based")
    assert bare is not None and not bare.used and "--config" in bare.reason
    full = fuse_flutter_predictions(rows, params.rho, params=params).method("model-based")
    assert full is not None and full.used and abs(full.flutter_speed_mps / 10.90 - 1) < 0.01


def test_a_headline_below_a_speed_flown_without_lco_is_warned():
    """The brief's first trust failure: a flutter prediction below a speed already flown
    stable, said without a warning. A dwell flown without a limit cycle whose decay was not
    measured beyond its std is no constraint (above), but a headline below it is warned
    (rows: the rig's exact poles, U_f 10.90 m/s per docs/model.md)."""
    from aeroelastic_twin.estimation.dwell_analysis import DwellSpan, calm_speeds

    params = load_parameters("abdelkefi2013.yaml")
    rows = [_row(params, U, 0.01) for U in (7.0, 8.0, 9.0, 10.0)]
    quiet = fuse_flutter_predictions(rows, params.rho, params=params, calm_speeds_mps=[10.0])
    assert abs(quiet.flutter_speed_mps / 10.90 - 1) < 0.02
    assert quiet.highest_calm_speed_mps == 10.0
    assert not any("flown without a limit cycle" in w for w in quiet.warnings)
    # the same data, and the rig flown 11.5 m/s without an LCO: the session contradicts it
    loud = fuse_flutter_predictions(rows, params.rho, params=params, calm_speeds_mps=[10.0, 11.5])
    assert loud.flutter_speed_mps == quiet.flutter_speed_mps  # a warning, not a change
    assert any("below 11.50 m/s, flown without a limit cycle" in w for w in loud.warnings)
    assert loud.to_dict()["highest_calm_speed_mps"] == 11.5
    # which dwells count: up-sweep ones with modes, up to the first limit cycle
    modes = object()
    spans = [(DwellSpan(8.0, 0, 30, "up", 0), False, modes), (DwellSpan(9.0, 30, 60, "up", 1), False, None),
             (DwellSpan(10.0, 60, 90, "up", 2), False, modes), (DwellSpan(9.5, 90, 120, "down", 3), False, modes),
             (DwellSpan(11.0, 120, 150, "up", 4), True, None), (DwellSpan(12.0, 150, 180, "up", 5), False, modes)]
    assert calm_speeds(spans) == [8.0, 10.0]
