"""Fast exponential integrator: accuracy against scipy DOP853 and docs/model.md's checked LCOs."""
from __future__ import annotations

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from aeroelastic_twin.errors import SolverError
from aeroelastic_twin.nonlinear.integrate import simulate, step_block
from aeroelastic_twin.nonlinear.lco import characterize
from aeroelastic_twin.physics.effects import FORCE_EFFECTS
from aeroelastic_twin.physics.model import AeroelasticModel
from aeroelastic_twin.physics.parameters import load_parameters
from aeroelastic_twin.rig.schedule import SpeedSchedule

U_F = 10.90195  # abdelkefi2013 unsteady flutter speed, docs/model.md (checked)


@pytest.fixture(scope="module")
def params(repo_root):
    return load_parameters(repo_root / "config" / "abdelkefi2013.yaml")


@pytest.fixture(scope="module")
def model(params):
    return AeroelasticModel(params)


def reference(model, U, T, Z0, gust=None, **kw):
    """DOP853 at tight tolerance, sampled at 1 kHz."""
    g = gust or (lambda t: 0.0)
    Uf = U if callable(U) else (lambda t: U)
    sol = solve_ivp(lambda t, z: model.rhs(z, Uf(t), g(t)), (0, T), Z0, method="DOP853",
                    rtol=1e-10, atol=1e-13, t_eval=np.arange(0, T + 1e-9, 1e-3), **kw)
    assert sol.success
    return sol.y.T


def rel_err(a, b):
    return float(np.max(np.abs(a - b)) / np.max(np.abs(b)))


def test_20s_trajectory_matches_dop853_to_1e6(model):
    # issue 4: 1e-6 relative against solve_ivp DOP853 rtol 1e-10 on a 20 s trajectory
    Z0 = model.initial_state(h=0.01)
    tr = simulate(model, 20.0, Z0, 1.02 * U_F)
    assert rel_err(tr.Z, reference(model, 1.02 * U_F, 20.0, Z0)) < 1e-6


def test_batch_gust_schedule_and_quasi_steady(model, params):
    Z0 = model.initial_state(h=0.01)
    speeds = np.array([0.9, 1.25]) * U_F
    gust = lambda t: 0.1 * np.sin(2 * np.pi * 3.0 * t)  # noqa: E731
    tr = simulate(model, 3.0, Z0, speeds, gust=gust)
    for i, U in enumerate(speeds):
        assert rel_err(tr.Z[:, i], reference(model, U, 3.0, Z0, gust)) < 1e-6
    sch = SpeedSchedule((0.0, 1.0, 2.0, 3.0), (10.0, 10.0, 12.0, 12.0))
    tr = simulate(model, 3.0, Z0, sch)
    # the speed is held at each 1 ms step's mid-time: second order in the ramp
    assert rel_err(tr.Z, reference(model, sch, 3.0, Z0, max_step=1e-3)) < 1e-5
    np.testing.assert_allclose(tr.U, sch(tr.t))
    mq = AeroelasticModel(params.replace(aero="quasi-steady"))
    Zq = mq.initial_state(h=0.01)
    assert rel_err(simulate(mq, 3.0, Zq, 15.0).Z, reference(mq, 15.0, 3.0, Zq)) < 1e-6


# Every force effect of the registry, alone, against DOP853 (quadratic and cubic pitch
# stiffness are the seed rig's own effects, tested above and in the LCO runs below).
OTHER_EFFECTS = [
    ("pitch_freeplay", {"delta": 0.01}, 2e-3),          # clip: kink inside steps
    ("pitch_coulomb_friction", {"M_f": 2e-4}, 2e-3),    # steep tanh
    ("plunge_cubic_stiffness", {"k_h3": 1e5}, 1e-6),    # smooth
    ("plunge_freeplay", {"gap": 2e-3}, 2e-3),           # clip in plunge
]


def test_every_force_effect_is_tested_against_dop853():
    tested = {e for e, _, _ in OTHER_EFFECTS} | {"pitch_quadratic_stiffness", "pitch_cubic_stiffness"}
    assert set(FORCE_EFFECTS) <= tested


@pytest.mark.parametrize("effect, values, tol", OTHER_EFFECTS)
def test_other_effects(params, effect, values, tol):
    m = AeroelasticModel(params.with_effect(effect, **values))
    Z0 = m.initial_state(h=0.01)
    tr = simulate(m, 3.0, Z0, 1.1 * U_F)
    assert rel_err(tr.Z, reference(m, 1.1 * U_F, 3.0, Z0, max_step=1e-3)) < tol


def test_step_block_streaming_equals_continuous(model):
    Z0 = model.initial_state(h=0.01)
    U = np.full(2000, 11.12)
    Z, out = Z0, []
    for k in range(0, U.size, 50):
        Zb, dZ = step_block(model, Z, 1e-3, U[k:k + 50])
        out.append(Zb)
        Z = Zb[-1]
    out = np.vstack(out)
    ref = reference(model, 11.12, 2.0, Z0)[1:]
    assert rel_err(out, ref) < 1e-6
    np.testing.assert_allclose(dZ, model.rhs(Zb, 11.12))


def test_divergence_raises(params):
    # cubic softening above flutter: blows up in finite time
    m = AeroelasticModel(params.with_effect("pitch_cubic_stiffness", k_a2=-107.0))
    with pytest.raises(SolverError, match="diverged"):
        simulate(m, 100.0, m.initial_state(h=0.01), 1.25 * U_F, dt=2e-3, output_rate=100)


@pytest.mark.parametrize("kw", [dict(duration=-1.0), dict(output_rate=0.0), dict(dt=-1e-3), dict(order=0)])
def test_bad_arguments(model, kw):
    args = dict(duration=1.0)
    args.update(kw)
    with pytest.raises(ValueError):
        simulate(model, args.pop("duration"), None, 10.0, **args)


@pytest.fixture(scope="module")
def lco_runs(model):
    """200 s from h = 0.01 m at U/U_f = 1.02 and 1.25 (docs/model.md's checked runs)."""
    return {r: simulate(model, 200.0, model.initial_state(h=0.01), r * U_F, dt=2e-3,
                        output_rate=500.0) for r in (1.02, 1.25)}


# docs/model.md, "Checked numbers": 150-200 s window after release from h = 0.01 m
CHECKED = {
    1.02: dict(pitch_amp=0.0189, pitch_rms=0.0133, plunge_amp=3.58e-3, plunge_rms=2.52e-3, pitch_mean=-0.0007),
    1.25: dict(pitch_amp=0.0594, pitch_rms=0.0422, plunge_amp=13.4e-3, plunge_rms=9.5e-3, pitch_mean=-0.0040),
}


@pytest.mark.parametrize("ratio", [1.02, 1.25])
def test_lco_matches_model_md(lco_runs, ratio):
    tr = lco_runs[ratio]
    ref = CHECKED[ratio]
    ca = characterize(tr.t, tr.alpha, settle_time=150.0)
    ch = characterize(tr.t, tr.h, settle_time=150.0)
    assert ca.amplitude == pytest.approx(ref["pitch_amp"], rel=0.02)
    assert ca.rms == pytest.approx(ref["pitch_rms"], rel=0.02)
    assert ch.amplitude == pytest.approx(ref["plunge_amp"], rel=0.02)
    assert ch.rms == pytest.approx(ref["plunge_rms"], rel=0.02)
    # docs/model.md's mean is the plain mean of the 150-200 s window, quoted to 1-2 digits:
    # compare that, within 2 % or half a unit of the last quoted digit.
    window = tr.t >= 150.0
    plain = float(np.mean(tr.alpha[window]))
    assert abs(plain - ref["pitch_mean"]) <= max(0.02 * abs(ref["pitch_mean"]), 0.5e-4)
    assert ca.state == "steady" and ca.frequency_hz == pytest.approx(2.6, rel=0.03)


def test_simulate_many_equals_one_model_at_a_time(params):
    """The batch over models (sessions) runs the same loop: equal to separate runs (which
    are checked against DOP853 above) far below their 1e-6 accuracy."""
    from aeroelastic_twin.nonlinear.integrate import simulate_many
    models = [AeroelasticModel(params),
              AeroelasticModel(params.with_effect("plunge_freeplay", gap=2e-3)),
              AeroelasticModel(params.replace(effects={}).with_effect("plunge_cubic_stiffness", k_h3=1e5))]
    speeds = np.array([1.02, 1.1, 0.95]) * U_F
    Z0 = models[0].initial_state(h=0.01)
    many = simulate_many(models, 3.0, Z0, speeds, output_rate=500.0)
    assert many.Z.shape == (1501, 3, models[0].n_states)
    for b, (m, u) in enumerate(zip(models, speeds)):
        one = simulate(m, 3.0, Z0, u, output_rate=500.0)
        # same scheme; only the matrix exponentials differ (batched Taylor vs scipy expm)
        assert rel_err(many.Z[:, b], one.Z) < 1e-8
    with pytest.raises(ValueError, match="one per model"):
        simulate_many(models, 1.0, Z0, [10.0, 11.0])
