"""Bristol rig free decay (data/bristol-flutter-rig, model1/Measured_data.mat) and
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

from aeroelastic_twin.estimation.modal_id import ModalIdSettings, identify_modes
from aeroelastic_twin.estimation.model_update import ModeObservation, fit_decay_authors_grey_box, update_model
from aeroelastic_twin.nonlinear.lco import spectral_frequency
from aeroelastic_twin.physics.flutter import oscillatory_eigenvalues
from aeroelastic_twin.physics.model import AeroelasticModel
from aeroelastic_twin.physics.parameters import load_parameters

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
    lam = oscillatory_eigenvalues(np.linalg.eigvals(AeroelasticModel(truth).state_matrix(SPEED)))[0]
    start = truth.replace(c_a=2 * truth.c_a, c_h=0.5 * truth.c_h)
    r = update_model(start, [ModeObservation(SPEED, lam)], ("c_a", "c_h"))
    assert abs(r.updated["c_a"] / truth.c_a - 1) < 1e-3
    assert abs(r.updated["c_h"] / truth.c_h - 1) < 1e-3
    assert abs(r.flutter_speed_mps - 17.9573) < 0.01
    assert abs(r.initial_flutter_speed_mps - 17.9573) > 0.1


@pytest.fixture(scope="module")
def authors_update(bristol_dir):
    """The authors' update (Linear_system_ID.m in dawbarton/AeroelasticCBC.jl): window of
    3 s + 1 sample from 1 s after the largest |heave| sample, rest values (mean of the
    record's last 101 samples) removed, start from the file's scalars (their guesses)."""
    d = scipy.io.loadmat(bristol_dir / "model1" / "Measured_data.mat")
    g = {k: float(v[0, 0]) for k, v in d.items() if not k.startswith("__") and np.size(v) == 1}
    fs = g["fs"]
    alpha = d["data"][0]
    h = d["data"][1] * g["sen"]
    rest = (float(h[-101:].mean()), float(alpha[-101:].mean()))
    i0 = int(np.argmax(np.abs(h))) + int(fs * 1.0)
    sel = slice(i0, i0 + int(g["t_end"] * fs) + 1)
    t = np.arange(h.size)[sel] / fs
    start = load_parameters("bristol_model1.yaml").replace(
        I_a=g["I__alpha"], k_a0=g["k__alpha"], c_a=g["c__alpha"], c_h=g["c__h"],
        k_h=g["k__h"])
    fit = fit_decay_authors_grey_box(
        start, t, h[sel], alpha[sel], offsets=rest, pitch_frequency_rad_s=g["w_a"],
        plunge_frequency_rad_s=g["w_h"], start=(g["r_a"], g["c__alpha"], g["c__h"]))
    return fit, t, h[sel] - rest[0], alpha[sel] - rest[1]


def test_authors_update_from_decay_predicts_flutter_speed(authors_update):
    """Issue 6: the model updated from the 16.4 m/s decay predicts U_f within 3 % of
    17.96 m/s (README). Also checks the identified parameters against the README's
    model-1 values and the identified heave mode against the classical log decrement."""
    fit, t, h, alpha = authors_update
    print(f"\nBristol decay, authors' grey-box update: r_a = {fit.radius_of_gyration:.4f}, "
          f"I_a = {fit.params.I_a:.4f} kg m^2, k_a0 = {fit.params.k_a0:.3f} N m/rad, "
          f"c_a = {fit.params.c_a:.4f} kg m^2/s, c_h = {fit.params.c_h:.3f} kg/s; modes "
          f"{fit.frequencies_hz[0]:.3f} Hz zeta {fit.damping_ratios[0]:.4f}, "
          f"{fit.frequencies_hz[1]:.3f} Hz zeta {fit.damping_ratios[1]:.4f}; RMS error "
          f"{fit.rms_error[0] * 1e3:.2f} mm / {fit.rms_error[1]:.4f} rad; U_f "
          f"{fit.initial_flutter_speed_mps:.2f} -> {fit.flutter_speed_mps:.3f} m/s")
    assert abs(fit.flutter_speed_mps / 17.96 - 1) < 0.03
    # the answer is not in the starting guesses: they give U_f near 13.1 m/s
    assert fit.initial_flutter_speed_mps < 0.8 * 17.96
    # README model-1 values: I_a 0.1724, c_a 0.5628, c_h 14.5756 (k_a0 = I_a w_a^2)
    assert abs(fit.params.I_a / 0.1724 - 1) < 0.01
    assert abs(fit.params.k_a0 / 54.1162 - 1) < 0.01
    assert abs(fit.params.c_a / 0.5628 - 1) < 0.01
    assert abs(fit.params.c_h / 14.5756 - 1) < 0.01
    # identified heave-dominated mode vs the heave peaks' log decrement on the same window
    # (0.53 1/s about the rest value, 0.49 1/s about the window mean: the second mode
    # beats in the peaks, hence the same 20 % tolerance as the SSI test above)
    peaks, _ = find_peaks(h, distance=int(0.25 / (t[1] - t[0])))
    decay_rate = -np.polyfit(t[peaks], np.log(h[peaks]), 1)[0]
    lam_rate = fit.damping_ratios[0] * 2 * np.pi * fit.frequencies_hz[0]
    assert abs(lam_rate / decay_rate - 1) < 0.2
    assert fit.frequencies_hz[0] < fit.frequencies_hz[1]
    # output-error fit quality: residual RMS well below the signals' RMS
    assert fit.rms_error[0] < 0.3 * np.std(h) and fit.rms_error[1] < 0.5 * np.std(alpha)
