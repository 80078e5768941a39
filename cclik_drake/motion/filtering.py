"""Zero-phase Butterworth low-pass filtering of motion samples (paper section IV).

The paper low-pass filters the human motion before scaling it. The default cutoff of
6 Hz is the usual choice for human-movement capture (D. A. Winter, *Biomechanics and
Motor Control of Human Movement*): almost all the power of voluntary whole-body motion
lies below it, while marker jitter and soft-tissue noise lie above. At 60-120 Hz capture
6 Hz is 0.1-0.2 of the Nyquist frequency, where a 4th-order Butterworth is well
conditioned. Filtering matters twice here: the CLIK feeds the reference *velocity*
forward, and differentiation amplifies high-frequency noise.

The filter runs forward and backward (what :func:`scipy.signal.sosfiltfilt` computes, the
second-order sections form of ``filtfilt``, numerically safer at low normalised cutoffs):
no phase lag, squared magnitude response (effective order ``2 * order``, -6 dB at the
cutoff).

The design (:func:`butterworth_sections`, as ``scipy.signal.butter(..., output="sos")``)
and the filter (:func:`sosfiltfilt`, with scipy's odd padding and steady-state initial
conditions) are written here in numpy rather than imported: ``import scipy.signal`` takes
1.2-1.5 s, a third of a short ``retarget`` run. The tests compare both with scipy's to
1e-10; the cascade's sections come in another order than scipy's (conjugate pole pairs as
the prototype lists them), which changes only rounding.
"""

from __future__ import annotations

import math

import numpy as np

from cclik_drake.core import kernels
from cclik_drake.exceptions import ConfigError

__all__ = ["DEFAULT_CUTOFF_HZ", "butterworth_sections", "lowpass_zero_phase", "sosfiltfilt"]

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
    sos = butterworth_sections(int(order), cutoff_hz / nyquist)
    # Pad over about two cutoff periods (the filter's settling time), at least scipy's own
    # default, and never more than the signal offers (N - 1), so short clips work.
    settle = math.ceil(2.0 / (cutoff_hz * frame_time))
    padlen = min(max(3 * (2 * len(sos) + 1), settle), x.shape[0] - 1)
    return sosfiltfilt(sos, x, padlen)


def butterworth_sections(order: int, cutoff: float) -> np.ndarray:
    """Digital Butterworth low-pass of ``order`` as second-order sections (ceil(order/2),
    6): ``[b0, b1, b2, 1, a1, a2]`` rows, the gain in the first; ``cutoff`` is the
    normalised cutoff (1 = Nyquist). The analog prototype's poles
    ``-exp(iπm/(2 order))``, m = 1-order, 3-order, ..., order-1, are scaled to the
    pre-warped cutoff ``4 tan(π cutoff/2)`` and mapped by the bilinear transform
    ``z = (4 + s)/(4 - s)``; all zeros are at z = -1 (scipy's ``butter``, its fs = 2)."""
    warped = 4.0 * math.tan(math.pi * cutoff / 2.0)
    m = np.arange(1 - order, order, 2)
    p = warped * -np.exp(1j * np.pi * m / (2 * order))
    z_p = (4.0 + p) / (4.0 - p)
    gain = float(np.real(warped ** order / np.prod(4.0 - p)))
    sections = []
    upper = z_p[z_p.imag > 0]  # one of each conjugate pair
    for pole in upper:
        sections.append([1.0, 2.0, 1.0, 1.0, -2.0 * pole.real, abs(pole) ** 2])
    if order % 2:
        real_pole = float(z_p[np.argmin(np.abs(z_p.imag))].real)
        sections.append([1.0, 1.0, 0.0, 1.0, -real_pole, 0.0])
    sos = np.array(sections)
    sos[0, :3] *= gain
    return sos


def _steady_state(sos: np.ndarray) -> np.ndarray:
    """(sections, 2) states of each section in steady state for a unit step input
    (``scipy.signal.sosfilt_zi``): section s sees the DC gain of those before it."""
    zi = np.empty((len(sos), 2))
    scale = 1.0
    for s, (b0, b1, b2, _, a1, a2) in enumerate(sos):
        # Direct form II transposed at rest with input 1 and output y = b0 + z0:
        # z0 = b1 - a1 y + z1, z1 = b2 - a2 y.
        y = (b0 + b1 + b2) / (1.0 + a1 + a2)
        z1 = b2 - a2 * y
        zi[s] = scale * (y - b0), scale * z1
        scale *= y
    return zi


def _sosfilt(sos: np.ndarray, x: np.ndarray, zi: np.ndarray) -> np.ndarray:
    """The cascade along axis 0 of (N, C) ``x`` from states ``zi`` (sections, 2, C); the
    compiled kernel when it is built (the same operations), else :func:`_sosfilt_numpy`."""
    if kernels.native is not None:
        return kernels.native.sosfilt(np.ascontiguousarray(sos), np.ascontiguousarray(x),
                                      np.ascontiguousarray(zi))
    return _sosfilt_numpy(sos, x, zi)


def _sosfilt_numpy(sos: np.ndarray, x: np.ndarray, zi: np.ndarray) -> np.ndarray:
    """:func:`_sosfilt` in numpy, a loop over the samples (the reference)."""
    y = x.copy()
    for s, (b0, b1, b2, _, a1, a2) in enumerate(sos):
        z0, z1 = zi[s, 0].copy(), zi[s, 1].copy()
        for n in range(y.shape[0]):
            xn = y[n].copy()
            yn = b0 * xn + z0
            z0 = b1 * xn - a1 * yn + z1
            z1 = b2 * xn - a2 * yn
            y[n] = yn
    return y


def sosfiltfilt(sos: np.ndarray, x: np.ndarray, padlen: int) -> np.ndarray:
    """Forward-backward filtering along axis 0 with odd padding of ``padlen`` samples and
    steady-state initial conditions (``scipy.signal.sosfiltfilt(sos, x, axis=0,
    padtype="odd", padlen=padlen)``); ``0 < padlen < len(x)``."""
    shape = x.shape
    x2 = x.reshape(shape[0], -1)
    head = 2.0 * x2[0] - x2[padlen:0:-1]
    tail = 2.0 * x2[-1] - x2[-2:-padlen - 2:-1]
    ext = np.concatenate([head, x2, tail])
    zi = _steady_state(sos)[:, :, None]
    forward = _sosfilt(sos, ext, zi * ext[0])
    backward = _sosfilt(sos, forward[::-1], zi * forward[-1])[::-1]
    return backward[padlen:padlen + shape[0]].reshape(shape)
