"""Property tests of the integrator: invariants that hold for any rig (STYLE.md item 6).

Wind off (U = 0) and without structural damping, the aerodynamic terms vanish except the
apparent mass (in M1), so the section is conservative: the energy
    E = 1/2 p'^T M p' + 1/2 k_h h^2 + 1/2 k_a0 alpha^2 + k_a1 alpha^3 / 3 + k_a2 alpha^4 / 4
      + k_h3 h^4 / 4
(p = [h, alpha], M the top-left block of M1, docs/model.md) stays constant along any trajectory.
With damping it can only fall.
"""
from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from aeroelastic_twin.nonlinear.integrate import simulate
from aeroelastic_twin.physics.model import AeroelasticModel
from aeroelastic_twin.physics.parameters import load_parameters


def energy(model: AeroelasticModel, Z: np.ndarray) -> np.ndarray:
    p = model.params
    M = model.matrices(0.0)[0][:2, :2]
    h, hd, a, ad = Z[..., 0], Z[..., 1], Z[..., 2], Z[..., 3]
    v = np.stack([hd, ad], axis=-1)
    kinetic = 0.5 * np.einsum("...i,ij,...j->...", v, M, v)
    e = p.effects
    k_a1 = e.get("pitch_quadratic_stiffness", {}).get("k_a1", 0.0)
    k_a2 = e.get("pitch_cubic_stiffness", {}).get("k_a2", 0.0)
    k_h3 = e.get("plunge_cubic_stiffness", {}).get("k_h3", 0.0)
    potential = (0.5 * p.k_h * h**2 + 0.5 * p.k_a0 * a**2 + k_a1 * a**3 / 3 + k_a2 * a**4 / 4
                 + k_h3 * h**4 / 4)
    return kinetic + potential


rigs = st.sampled_from(["abdelkefi2013.yaml", "bristol_model1.yaml"])
aeros = st.sampled_from(["quasi-steady", "unsteady"])


@settings(max_examples=12, deadline=None)
@given(rigs, aeros, st.floats(-0.01, 0.01), st.floats(-0.05, 0.05), st.floats(0.0, 2e6))
def test_undamped_rig_at_rest_conserves_energy(config, aero, h0, a0, k_h3):
    params = load_parameters(config).replace(aero=aero, c_a=0.0, c_h=0.0)
    if k_h3:
        params = params.with_effect("plunge_cubic_stiffness", k_h3=k_h3)
    model = AeroelasticModel(params)
    traj = simulate(model, 5.0, model.initial_state(h=h0, alpha=a0), U=0.0, output_rate=200.0)
    E = energy(model, traj.Z)
    if E[0] == 0:
        assert np.all(E == 0)
        return
    assert np.max(np.abs(E / E[0] - 1)) < 1e-7


@settings(max_examples=8, deadline=None)
@given(rigs, st.floats(0.002, 0.01), st.floats(0.01, 0.05))
def test_damped_rig_at_rest_loses_energy(config, h0, a0):
    model = AeroelasticModel(load_parameters(config))
    traj = simulate(model, 5.0, model.initial_state(h=h0, alpha=a0), U=0.0, output_rate=200.0)
    E = energy(model, traj.Z)
    # monotone up to integration round-off
    assert np.all(np.diff(E) <= 1e-9 * E[0]) and E[-1] < E[0]
