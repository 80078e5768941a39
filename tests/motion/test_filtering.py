"""Tests of cclik_drake.motion.filtering: zero-phase low-pass behaviour."""

from __future__ import annotations

import numpy as np
import pytest

from cclik_drake.exceptions import ConfigError
from cclik_drake.motion.filtering import butterworth_sections, lowpass_zero_phase, sosfiltfilt

DT = 1.0 / 120.0  # [s]


def _sine(frequency: float, seconds: float = 4.0, phase: float = 0.3) -> np.ndarray:
    t = np.arange(int(round(seconds / DT))) * DT
    return np.sin(2 * np.pi * frequency * t + phase)


@pytest.mark.parametrize("frequency", [0.5, 1.0, 1.5])
def test_slow_sine_passes_without_lag(frequency):
    x = _sine(frequency)
    y = lowpass_zero_phase(x, DT, cutoff_hz=6.0)
    interior = slice(60, -60)  # half a second from each end
    amplitude = np.max(np.abs(y[interior])) / np.max(np.abs(x[interior]))
    assert abs(amplitude - 1.0) < 0.01
    assert np.max(np.abs(y[interior] - x[interior])) < 0.01
    # No phase lag: the cross-correlation peaks at zero shift.
    lags = range(-5, 6)
    scores = [np.dot(np.roll(y, lag)[interior], x[interior]) for lag in lags]
    assert list(lags)[int(np.argmax(scores))] == 0
    # Ends are handled by padding, without a large transient.
    assert np.max(np.abs(y - x)) < 0.05


@pytest.mark.parametrize("frequency", [15.0, 25.0])
def test_fast_sine_is_attenuated(frequency):
    y = lowpass_zero_phase(_sine(frequency), DT, cutoff_hz=6.0)
    assert np.max(np.abs(y[60:-60])) < 0.01


def test_filters_along_axis_zero_only():
    rng = np.random.default_rng(2)
    slow = _sine(0.5)[:, None, None] * rng.normal(size=(1, 8, 3))
    noisy = slow + 0.01 * rng.normal(size=slow.shape)
    y = lowpass_zero_phase(noisy, DT)
    assert y.shape == noisy.shape
    assert np.abs(y - slow)[60:-60].max() < np.abs(noisy - slow)[60:-60].max()
    # Each channel filtered independently: equals filtering it on its own.
    np.testing.assert_allclose(y[:, 3, 1], lowpass_zero_phase(noisy[:, 3, 1], DT), atol=1e-12)


@pytest.mark.parametrize("n", [2, 3, 4, 7, 16, 40])
def test_short_clips(n):
    x = np.cumsum(np.random.default_rng(n).normal(size=(n, 3)), axis=0)
    y = lowpass_zero_phase(x, DT)
    assert y.shape == x.shape
    assert np.all(np.isfinite(y))
    np.testing.assert_allclose(lowpass_zero_phase(np.full((n, 2), 3.5), DT), 3.5)


def test_single_frame_returns_itself():
    x = np.array([[1.0, 2.0, 3.0]])
    y = lowpass_zero_phase(x, DT)
    np.testing.assert_array_equal(y, x)
    assert y is not x


@pytest.mark.parametrize("kwargs", [
    {"cutoff_hz": 60.0}, {"cutoff_hz": 80.0}, {"cutoff_hz": 0.0}, {"cutoff_hz": -1.0},
    {"frame_time": 0.0}, {"order": 0}, {"order": 2.5},
])
def test_bad_parameters(kwargs):
    arguments = {"x": np.zeros((10, 3)), "frame_time": DT, **kwargs}
    with pytest.raises(ConfigError):
        lowpass_zero_phase(**arguments)


def test_non_finite_samples():
    with pytest.raises(ConfigError):
        lowpass_zero_phase(np.array([0.0, np.nan, 1.0]), DT)


@pytest.mark.parametrize("order", [1, 2, 3, 4, 5, 6])
@pytest.mark.parametrize("cutoff", [0.02, 0.1, 0.3, 0.7])
def test_butterworth_design_equals_scipys(order, cutoff):
    """The sections have scipy.signal.butter's frequency response (the filter is written
    in numpy to spare scipy.signal's import)."""
    from scipy import signal

    ours = butterworth_sections(order, cutoff)
    assert ours.shape == ((order + 1) // 2, 6)
    _, h_ours = signal.sosfreqz(ours, 512)
    _, h_scipy = signal.sosfreqz(signal.butter(order, cutoff, output="sos"), 512)
    np.testing.assert_allclose(h_ours, h_scipy, rtol=0, atol=1e-12)


@pytest.mark.parametrize("padlen", [1, 27, 300, 799])
def test_sosfiltfilt_equals_scipys(padlen):
    from scipy import signal

    rng = np.random.default_rng(padlen)
    x = np.cumsum(rng.normal(size=(800, 5, 3)), axis=0)
    sos = butterworth_sections(4, 0.1)
    expected = signal.sosfiltfilt(signal.butter(4, 0.1, output="sos"), x, axis=0,
                                  padtype="odd", padlen=padlen)
    np.testing.assert_allclose(sosfiltfilt(sos, x, padlen), expected, rtol=0,
                               atol=1e-10 * np.abs(expected).max())


@pytest.mark.parametrize("native", [True, False])
def test_sosfiltfilt_equals_scipys_with_and_without_the_kernels(monkeypatch, native):
    """The compiled cascade (core/_kernels.cpp: sosfilt) and the numpy loop both give
    scipy's result, and each other's to rounding."""
    from scipy import signal

    from cclik_drake.core import kernels
    from cclik_drake.motion import filtering

    if native and not kernels.available:
        pytest.skip("the compiled kernels are off or missing")
    if not native:
        monkeypatch.setattr(kernels, "native", None)
    rng = np.random.default_rng(4)
    x = np.cumsum(rng.normal(size=(500, 7)), axis=0)
    sos = butterworth_sections(4, 0.08)
    expected = signal.sosfiltfilt(signal.butter(4, 0.08, output="sos"), x, axis=0,
                                  padtype="odd", padlen=40)
    np.testing.assert_allclose(sosfiltfilt(sos, x, 40), expected, rtol=0,
                               atol=1e-10 * np.abs(expected).max())
    zi = rng.normal(size=(len(sos), 2, x.shape[1]))
    if native:
        np.testing.assert_allclose(filtering._sosfilt(sos, x, zi),
                                   filtering._sosfilt_numpy(sos, x, zi), rtol=1e-14, atol=1e-12)


def test_lowpass_does_not_import_scipy_signal():
    """scipy.signal costs 1.2-1.5 s to import; filtering a clip must not pull it in."""
    import subprocess
    import sys

    code = ("import sys, numpy as np; from cclik_drake.motion.filtering import "
            "lowpass_zero_phase; lowpass_zero_phase(np.ones((50, 3)), 0.01); "
            "print('scipy.signal' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True)
    assert out.stdout.strip() == "False"
