"""Zero-phase Butterworth low-pass filtering of motion samples (paper section IV).

The paper low-pass filters the human motion before scaling it. The default cutoff of
6 Hz is the usual choice for human-movement capture (D. A. Winter, *Biomechanics and
Motor Control of Human Movement*): almost all the power of voluntary whole-body motion
lies below it, while marker jitter and soft-tissue noise lie above. At 60-120 Hz capture
6 Hz is 0.1-0.2 of the Nyquist frequency, where a 4th-order Butterworth is well
conditioned. Filtering matters twice here: the CLIK feeds the reference *velocity*
forward, and differentiation amplifies high-frequency noise.

The filter runs forward and backward (:func:`scipy.signal.sosfiltfilt`, the second-order
sections form of ``filtfilt``, numerically safer at low normalised cutoffs): no phase lag,
squared magnitude response (effective order ``2 * order``, -6 dB at the cutoff).
"""

from __future__ import annotations

import math

import numpy as np

from cclik_drake.exceptions import ConfigError

__all__ = ["DEFAULT_CUTOFF_HZ", "lowpass_zero_phase"]

DEFAULT_CUTOFF_HZ = 6.0
"""[Hz] Default cutoff, see the module docstring."""


def lowpass_zero_phase(x: np.ndarray, frame_time: float, cutoff_hz: float = DEFAULT_CUTOFF_HZ,
                       order: int = 4) -> np.ndarray:
    """Low-pass filter samples along axis 0 with a zero-phase Butterworth filter.

    Args:
        x: (N, ...) samples, uniformly spaced in time.
        frame_time: Time between samples [s].
        cutoff_hz: Cutoff frequency [Hz], below the Nyquist frequency ``0.5 / frame_time``.
        order: Butterworth order of one pass (the forward-backward filter doubles it).

    Returns:
        Filtered samples, same shape as ``x``. The ends are padded by odd extension over
        about two cutoff periods, but by at most N - 1 samples, so short inputs work; a
        single sample is returned unchanged; constants pass unchanged.

    Raises:
        ConfigError: Non-positive frame time, cutoff or order, cutoff at or above Nyquist,
            or non-finite samples.
    """
    x = np.asarray(x, dtype=np.float64)
    if not math.isfinite(frame_time) or frame_time <= 0:
        raise ConfigError(f"frame_time must be > 0 [s], got {frame_time}")
    if not math.isfinite(cutoff_hz) or cutoff_hz <= 0:
        raise ConfigError(f"cutoff_hz must be > 0 [Hz], got {cutoff_hz}")
    if int(order) != order or order < 1:
        raise ConfigError(f"filter order must be a positive integer, got {order}")
    nyquist = 0.5 / frame_time
    if cutoff_hz >= nyquist:
        raise ConfigError(f"cutoff {cutoff_hz:g} Hz must be below the Nyquist frequency "
                          f"{nyquist:g} Hz of frame time {frame_time:g} s")
    if x.ndim == 0:
        raise ConfigError("lowpass_zero_phase needs samples along axis 0, got a scalar")
    if not np.all(np.isfinite(x)):
        raise ConfigError("lowpass_zero_phase got non-finite samples")
    if x.shape[0] <= 1:
        return x.copy()
    # Imported here: scipy.signal takes ~0.7 s to import and readers never need it.
    from scipy import signal

    sos = signal.butter(int(order), cutoff_hz / nyquist, btype="low", output="sos")
    # Pad over about two cutoff periods (the filter's settling time), at least scipy's own
    # default, and never more than the signal offers (N - 1), so short clips work.
    settle = math.ceil(2.0 / (cutoff_hz * frame_time))
    padlen = min(max(3 * (2 * len(sos) + 1), settle), x.shape[0] - 1)
    return signal.sosfiltfilt(sos, x, axis=0, padtype="odd", padlen=padlen)
