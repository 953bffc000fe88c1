"""Bristol rig free decay (shared/data/bristol-flutter-rig, model1/Measured_data.mat) and
model updating.

Reference for the identification: the data README (free decay at 16.4 m/s, 5 kHz,
heave = volts * 0.18, the authors' 3 s window from 1 s after the largest heave peak) and
two independent classical estimates on the same window: the heave spectrum's peak
frequency and the logarithmic decrement of the heave peaks.
"""
from __future__ import annotations

import numpy as np
import pytest
import scipy.io
from scipy.signal import find_peaks

from aeroelastic_twin.flutter import _oscillatory
from aeroelastic_twin.lco import spectral_frequency
from aeroelastic_twin.modal_id import ModalIdSettings, identify_modes
from aeroelastic_twin.model import AeroelasticModel
from aeroelastic_twin.model_update import ModeObservation, update_model
from aeroelastic_twin.parameters import load_parameters

SPEED = 16.4  # m/s, Wind_sped in the file


@pytest.fixture(scope="module")
def decay(bristol_dir):
    d = scipy.io.loadmat(bristol_dir / "model1" / "Measured_data.mat")
    fs = float(d["fs"][0, 0])
    alpha = d["data"][0]
    h = d["data"][1] * float(d["sen"][0, 0])
    t = d["time"][0]
    start = t[np.argmax(h)] + 1.0
    sel = (t >= start) & (t < start + 3.0)
    return fs, t[sel], h[sel], alpha[sel], float(d["Wind_sped"][0, 0])


def test_free_decay_modes_match_classical_estimates(decay):
    fs, t, h, alpha, speed = decay
    assert speed == SPEED
    y = np.column_stack([h, alpha])
    y = y[: y.shape[0] // 20 * 20].reshape(-1, 20, 2).mean(axis=1)  # 5 kHz -> 250 Hz
    e = identify_modes(y, fs / 20, ModalIdSettings(block_rows=20, orders=(6, 8, 10, 12, 14), n_segments=6))
    x = h - h.mean()
    f_peak, _ = spectral_frequency(x, fs)
    peaks, _ = find_peaks(x, distance=int(fs / 4))
    decay_rate = -np.polyfit(t[peaks], np.log(x[peaks]), 1)[0]
    # the heave-dominated mode
    k = int(np.argmin(np.abs(e.frequencies_hz - f_peak)))
    assert abs(e.frequencies_hz[k] / f_peak - 1) < 0.01
    assert abs(e.decay_rates[k] / decay_rate - 1) < 0.2
    assert 0 < e.damping_ratios[k] < 0.1 and np.isfinite(e.damping_std[k])
    # the second (pitch-dominated) mode lies above it and is damped
    other = 1 - k
    assert e.frequencies_hz[other] > e.frequencies_hz[k] and e.damping_ratios[other] > 0


def test_model_update_recovers_damping_from_modes():
    """Self-consistency: modes of bristol_model1 at 16.4 m/s, start from damping off by
    x2 and /2; the update returns the config's c_a, c_h and its U_f = 17.957 m/s."""
    truth = load_parameters("bristol_model1.yaml")
    lam = _oscillatory(np.linalg.eigvals(AeroelasticModel(truth).state_matrix(SPEED)))[0]
    start = truth.replace(c_a=2 * truth.c_a, c_h=0.5 * truth.c_h)
    r = update_model(start, [ModeObservation(SPEED, lam)], ("c_a", "c_h"))
    assert abs(r.updated["c_a"] / truth.c_a - 1) < 1e-3
    assert abs(r.updated["c_h"] / truth.c_h - 1) < 1e-3
    assert abs(r.flutter_speed_mps - 17.9573) < 0.01
    assert abs(r.initial_flutter_speed_mps - 17.9573) > 0.1
