"""`none` only where the data could have shown the effect (discrepancy/detectability.py).

Sessions of bench_independent's second implementation of MODEL.md through
bench/bench_discrepancy_independent.py (docs/discrepancy.md, "Independent-simulator
campaign"). Below flutter, 3-5 mm plucks reach pitch amplitudes of 0.1-12 mrad, where a
weak change of a pitch spring (k_a1 x 1.3, k_a2 x 1.5) moves no feature beyond 3 sigma,
although it changes the LCO amplitude at 1.05 U_f by 10-20 % (harmonic balance of the
model). Before, the answer was `none`; the data cannot tell, so it is `undetermined`,
naming the spring and the experiment that would tell. An LCO session of the exact model
does excite the springs: every candidate is excluded and the answer stays `none`.
"""
from __future__ import annotations

import json
import math
import warnings

import discrepancy_data as dd

from aeroelastic_twin.discrepancy.diagnose import diagnose
from aeroelastic_twin.discrepancy.evaluation import DiagnoseSettings
from aeroelastic_twin.discrepancy.features import experiment_from_session
from aeroelastic_twin.jsonable import jsonable
from aeroelastic_twin.viz.report import markdown

bench = dd.independent_bench()


def _diagnose(seed: int, rig: str, kind: str, truth: str, dwell_s: float):
    sim, prior, _ = bench.simulate_case(seed, rig, kind, truth, dwell_s=dwell_s)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the plunge-offset notice
        exp = experiment_from_session(sim["session"])
        return diagnose(prior, exp, DiagnoseSettings(n_jobs=1)), exp


def test_weak_spring_change_below_flutter_is_undetermined():
    """bristol_model1, k_a1 x 1.3 hidden (751.6 -> 977 N m/rad^2), plucked decays at
    0.55-0.92 U_f (report seed 100, 15 s dwells): the old answer was `none` (training gap
    below 0.4). The quadratic spring is not excluded: its detectable change is larger than
    the change that moves the LCO at 1.05 U_f by 10 %."""
    d, exp = _diagnose(100, "bristol_model1.yaml", "below", "quad", 15.0)
    assert d.missing_effect == "undetermined", d.reason
    assert "pitch_quadratic_stiffness" in d.reason and "larger plucks" in d.reason
    det = {x.name: x for x in d.detectability}
    quad = det["pitch_quadratic_stiffness"]
    assert not quad.excluded and quad.detectable > quad.matters
    # the hidden change (+225 N m/rad^2) is itself below what these data can reveal
    assert quad.detectable > 0.3 * 751.6
    doc = json.loads(json.dumps(jsonable(d.to_dict())))
    assert "pitch_quadratic_stiffness" in doc["not_excluded"]
    # report.md carries the table: the spring that decides `undetermined` is first, not excluded
    text = markdown(d, exp, {})
    table = text.split("## Detectability")[1].split("## Ranking")[0]
    rows = [r for r in table.splitlines() if r.startswith("| ") and not r.startswith("| candidate")]
    assert len(rows) == len(d.detectability) and rows[0].endswith("| **no** |")
    assert f"| pitch_quadratic_stiffness | k_a1 (N m/rad^2) | 752 | {quad.detectable:.3g} |" in table


def test_exact_model_lco_session_stays_none_with_every_effect_excluded():
    """abdelkefi2013, nothing hidden, dwells at 1.03-1.09 U_f plucked or hit (report seed
    100, 15 s dwells): the LCO excites the springs, so every candidate is excluded (its
    detectable change at most the change that matters) and the answer stays `none`; the
    cubic spring is pinned to a few % of its 107 N m/rad^3."""
    d, _ = _diagnose(100, "abdelkefi2013.yaml", "lco", "exact", 15.0)
    assert d.missing_effect == "none", d.reason
    assert d.detectability and all(x.excluded for x in d.detectability), [x.text() for x in d.detectability]
    cubic = next(x for x in d.detectability if x.name == "pitch_cubic_stiffness")
    assert math.isfinite(cubic.detectable) and cubic.detectable < 0.1 * 107.0
