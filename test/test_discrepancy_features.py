"""Features of the discrepancy workflow: harmonic window fit, summaries, validation."""
from __future__ import annotations

import math

import numpy as np
import pytest

from aeroelastic_twin.discrepancy.evaluation import DiagnoseSettings, overall_gap
from aeroelastic_twin.discrepancy.features import (
    MeasuredExperiment,
    MeasuredSegment,
    fit_window,
    load_summary,
    segment_features,
)
from aeroelastic_twin.errors import DataError, ParameterError


def test_fit_window_recovers_known_signal():
    """Analytic: mean + first/second/third harmonic at a frequency off the FFT grid."""
    t = np.arange(0, 2.0, 1e-3)
    f = 2.5371
    x = 0.003 + 0.05 * np.cos(2 * np.pi * f * t + 0.3) + 0.004 * np.cos(4 * np.pi * f * t) \
        + 0.001 * np.sin(6 * np.pi * f * t)
    w = fit_window(t, x)
    assert w.frequency_hz == pytest.approx(f, rel=1e-5)
    assert w.amplitude == pytest.approx(0.05, rel=1e-4)
    assert w.mean == pytest.approx(0.003, abs=1e-5)
    assert w.harmonics[1] == pytest.approx(0.004, rel=1e-3)
    assert w.harmonics[2] == pytest.approx(0.001, rel=1e-2)


def test_decay_damping_feature_matches_analytic():
    """Exponential decay exp(-zeta w t): the damping feature returns zeta."""
    t = np.arange(0, 8.0, 1e-3)
    zeta, f = 0.01, 2.4
    w = 2 * np.pi * f
    x = 0.05 * np.exp(-zeta * w * t) * np.cos(w * np.sqrt(1 - zeta ** 2) * t)
    seg = MeasuredSegment(5.0, t, x)
    feats = {f.name: f for f in segment_features(seg, 0)}
    assert feats["seg00.alpha.damping"].value == pytest.approx(zeta, rel=0.02)


def test_summary_loading(tmp_path, repo_root):
    exp = load_summary(repo_root / "config" / "abdelkefi2013_table2.yaml")
    assert exp.flutter_speed_mps == pytest.approx(10.905)
    assert exp.flutter_speed_range_mps == (10.89, 10.92)
    assert exp.flutter_frequency_hz == 2.63
    csv = tmp_path / "lco.csv"
    csv.write_text("speed_mps,plunge_amplitude_m,branch\n14.9,0.0196,stable\n14.9,0.0158,unstable\n")
    pts = load_summary(csv).lco_points
    assert [p.branch for p in pts] == ["stable", "unstable"] and math.isnan(pts[0].pitch_amplitude_rad)


@pytest.mark.parametrize("kwargs,match", [
    ({"n_windows": 0}, "n_windows"), ({"output_rate_hz": -1.0}, "output_rate_hz"),
    ({"dt_s": 0.5}, "dt_s"), ({"none_gap": 0.0}, "none_gap"),
])
def test_settings_validation(kwargs, match):
    with pytest.raises(ParameterError, match=match):
        DiagnoseSettings(**kwargs)


def test_bad_measured_data():
    with pytest.raises(DataError, match="increasing"):
        MeasuredSegment(5.0, np.array([0.0, 0.0, 1.0]), np.zeros(3))
    with pytest.raises(ParameterError, match="speed_mps"):
        MeasuredSegment(-1.0, np.arange(3.0), np.zeros(3))
    with pytest.raises(DataError, match="no segments"):
        MeasuredExperiment()
    assert overall_gap(np.array([3.0, 4.0])) == pytest.approx(math.sqrt(12.5))


def _dwell_with_late_release(offset_m: float, release_s: float = 3.0, h0: float = 0.004):
    """A 12 s dwell at 8 m/s of the linear abdelkefi2013 rig: at rest (light turbulence) until
    a release h = h0 at ``release_s``, then the free decay; plunge read ``offset_m`` off."""
    from aeroelastic_twin.nonlinear.integrate import simulate
    from aeroelastic_twin.physics.model import AeroelasticModel
    from aeroelastic_twin.physics.parameters import load_parameters
    from aeroelastic_twin.session.data import SessionData

    model = AeroelasticModel(load_parameters("abdelkefi2013.yaml").replace(effects={}))
    rest = simulate(model, release_s, model.initial_state(h=2e-5), U=8.0, dt=1e-3, output_rate=500.0)
    decay = simulate(model, 12.0 - release_s, model.initial_state(h=h0), U=8.0, dt=1e-3, output_rate=500.0)
    t = np.r_[rest.t[:-1], decay.t + release_s]
    h = np.r_[rest.h[:-1], decay.h]
    h_dot = np.r_[rest.h_dot[:-1], decay.h_dot]
    alpha = np.r_[rest.alpha[:-1], decay.alpha]
    alpha_dot = np.gradient(alpha, t)
    session = SessionData.from_arrays(pitch=(t, alpha, alpha_dot), plunge=(t, h + offset_m, h_dot),
                                      airspeed=(t[::10], np.full(t[::10].size, 8.0)), source="late_release")
    return session, decay


def test_a_free_segment_starts_at_its_release_and_about_the_plunge_rest():
    """The model replays a free segment from its start state. A pluck released 3 s into a
    dwell (as the independent bench and lab sessions have them) used to be replayed from the
    rest before it, and a plunge transducer read 2.5 mm off made the replay start 2.5 mm from
    rest: on an independent session with a 50 % stronger cubic spring the diagnosis was
    'unexplained' (now pitch_cubic_stiffness, k_a2 158 for 160.5: docs/discrepancy.md)."""
    from aeroelastic_twin.discrepancy.features import experiment_from_session

    session, decay = _dwell_with_late_release(0.0025)
    with pytest.warns(UserWarning, match=r"plunge offset 0.0025\d* m removed"):
        exp = experiment_from_session(session)
    (seg,) = exp.segments
    assert seg.t_h[-1] == pytest.approx(12.0 - 3.0, abs=0.01)  # starts at the release
    assert seg.start_state[0] == pytest.approx(0.004, rel=0.02)  # h0, the offset removed
    assert np.allclose(seg.h, decay.h[:seg.h.size], atol=5e-5)
    clean, _ = _dwell_with_late_release(0.0)
    (seg0,) = experiment_from_session(clean).segments  # no offset: nothing to warn about
    assert seg0.start_state[0] == pytest.approx(0.004, rel=0.02)
