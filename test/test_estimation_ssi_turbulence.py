"""SSI-cov with skipped short lags (modal_id.ModalIdSettings.skip_lags).

Reference: the linear model's eigenvalues at the dwell's speed (physics.flutter.eigenvalues,
docs/model.md): for a noise-free free decay R_k = C A^(k-1) G holds at every lag, so the
identified poles equal the model's whichever lag the Toeplitz matrix starts at
(docs/estimation.md "Modal identification (SSI-cov)": exact to 5 digits from lag 1).
"""
from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg

from aeroelastic_twin.errors import ParameterError
from aeroelastic_twin.estimation.modal_id import ModalIdSettings, identify_modes
from aeroelastic_twin.physics.flutter import eigenvalues, flutter_speed
from aeroelastic_twin.physics.model import ALPHA, AeroelasticModel, H
from aeroelastic_twin.physics.parameters import load_parameters


def _noise_free_decay(fraction: float = 0.7, duration_s: float = 20.0):
    """[h, alpha] at 100 Hz of the linear bristol_model1 model's free decay from a 2 mm
    plunge (the exact discrete-time response, x_(k+1) = expm(A dt) x_k), and the model's two
    oscillatory poles (1/s) at that speed."""
    model = AeroelasticModel(load_parameters("bristol_model1.yaml").replace(effects={}))
    U = fraction * flutter_speed(model).flutter_speed_mps
    A = model.state_matrix(U)
    Ad = scipy.linalg.expm(A * 0.01)
    x = model.initial_state(h=0.002)
    X = np.empty((int(duration_s * 100), x.size))
    for k in range(X.shape[0]):
        X[k] = x
        x = Ad @ x
    lam = np.asarray(eigenvalues(model, U))
    osc = lam[lam.imag > 1e-6]
    return X[:, [H, ALPHA]], osc[np.argsort(osc.imag)]


def test_skipped_lags_keep_the_modes_of_a_noise_free_decay():
    y, truth = _noise_free_decay()
    for skip in (0, 10):
        est = identify_modes(y, 100.0, ModalIdSettings(skip_lags=skip, n_segments=0), reference=truth)
        # both modes (the flutter mode decays at 0.57 1/s, the pitch-like one at 2.27 1/s):
        # the decay rates to 1e-4 of their value
        np.testing.assert_allclose(est.eigenvalues.real, truth.real, rtol=1e-4)
        np.testing.assert_allclose(est.eigenvalues.imag, truth.imag, rtol=1e-6)


def test_skip_lags_must_be_a_non_negative_integer():
    with pytest.raises(ParameterError, match=r"skip_lags = -1 samples: must be an integer >= 0"):
        ModalIdSettings(skip_lags=-1)
