"""LCO characterisation on synthetic signals with known answers, and on measured CBC data."""
from __future__ import annotations

import numpy as np
import pytest

from aeroelastic_twin.errors import DataError
from aeroelastic_twin.nonlinear.lco import characterize


def test_known_waveform_with_offset_and_noise():
    fs, f0 = 1000.0, 2.5
    t = np.arange(0, 20, 1 / fs)
    w = 2 * np.pi * f0 * t
    x = 0.3 + 0.05 * np.cos(w) + 0.004 * np.cos(2 * w + 0.3) + 0.006 * np.cos(3 * w + 1.0)
    rng = np.random.default_rng(1)
    c = characterize(t, x + rng.normal(0, 5e-4, t.size))
    assert c.frequency_hz == pytest.approx(f0, rel=1e-4)
    assert c.mean == pytest.approx(0.3, abs=2e-4)
    assert c.harmonics[1] == pytest.approx(0.05, rel=0.01)
    assert c.harmonics[2] == pytest.approx(0.004, rel=0.05)
    assert c.harmonics[3] == pytest.approx(0.006, rel=0.05)
    exact = 0.5 * (x.max() - x.min())
    assert c.amplitude == pytest.approx(exact, rel=0.01)
    rms = np.sqrt(0.5 * (0.05**2 + 0.004**2 + 0.006**2))
    assert c.rms == pytest.approx(rms, rel=0.01)
    assert c.state == "steady" and c.steady


def test_growth_decay_and_none():
    t = np.arange(0, 20, 1e-3)
    grow = np.exp(0.1 * t) * np.sin(2 * np.pi * 3 * t)
    c = characterize(t, grow)
    assert c.state == "growing" and c.growth_rate == pytest.approx(0.1, rel=0.05)
    c = characterize(t, np.exp(-0.1 * t) * np.sin(2 * np.pi * 3 * t))
    assert c.state == "decaying" and c.growth_rate == pytest.approx(-0.1, rel=0.05)
    c = characterize(t, np.full(t.size, 0.2))
    assert c.state == "none" and c.amplitude == 0.0


def test_bad_input():
    with pytest.raises(DataError):
        characterize(np.arange(5.0), np.zeros(5))
    with pytest.raises(DataError):
        characterize(np.r_[0.0, np.cumsum(np.random.default_rng(0).uniform(0.5, 1.5, 99))], np.zeros(100))


def test_measured_cbc_heave(bristol_dir):
    # data README: CBC_stable_v14_9 heave amplitude 0.0196 m (authors' summary) at 5 kHz
    sio = pytest.importorskip("scipy.io")
    d = sio.loadmat(bristol_dir / "model1" / "CBC_stable_v14_9.mat")
    data = np.asarray(d["data"], dtype=float)
    t = np.arange(data.shape[1]) / 5000.0
    c = characterize(t, data[0] * 0.18)
    print("measured heave amplitude", c.amplitude, "m at", c.frequency_hz, "Hz")
    assert c.amplitude == pytest.approx(0.0196, rel=0.05)
    assert c.frequency_hz == pytest.approx(float(np.ravel(d["freq_actual"])[0]), rel=0.02)
