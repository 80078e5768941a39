"""Gradient projection baseline: collision-potential descent in the task null space (sec. III;
``docs/method.md`` (M22))."""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from cclik_drake.core.clik import stack_task_command
from cclik_drake.core.pseudo_inverse import weighted_damped_pinv
from cclik_drake.exceptions import ConfigError

__all__ = ["gradient_projection_velocity"]


def gradient_projection_velocity(
    J: ArrayLike,
    x_dot_ref: ArrayLike,
    error: ArrayLike,
    gains: ArrayLike,
    grad_P_total: ArrayLike,
    k: float,
    damping: float,
) -> NDArray[np.float64]:
    """Gradient projection baseline: eq 7 plus a null-space term (section III, [1], [13];
    ``docs/method.md`` (M22)).

    .. math::

        \\dot q = J^+ (\\dot x_r + K e) + (I - J^+ J)(-k\\, \\nabla P_{total}),

    with :math:`J^+` the damped, unweighted (W = I) pseudo-inverse of eq 8. The
    constraint acts only as a secondary task, so it is not guaranteed, and the
    projector is ill-conditioned when J loses rank: this is the baseline the weighting
    method improves on. Computed as :math:`z + J^+(v - J z)` with
    :math:`z = -k \\nabla P_{total}`, which equals the formula above.

    Args:
        J: Task Jacobian, shape (m, n).
        x_dot_ref: Reference task velocity, shape (m,) [m/s, rad/s].
        error: Task error, shape (m,) [m, rad].
        gains: Diagonal of K, shape (m,) [1/s].
        grad_P_total: :math:`\\nabla P_{total} = \\sum_j \\nabla P_j`, shape (n,) [1/rad].
        k: Step size of the null-space descent, >= 0 [rad^2/s].
        damping: Damping :math:`\\lambda \\ge 0` of :math:`J^+`.

    Returns:
        :math:`\\dot q`, shape (n,) [rad/s].

    Raises:
        ConfigError: On a negative k or mismatched shapes.
    """
    J = np.asarray(J, dtype=float)
    if not np.isfinite(k) or k < 0.0:
        raise ConfigError(f"expected gradient projection gain k finite and >= 0, got {k!r}")
    grad = np.asarray(grad_P_total, dtype=float)
    if J.ndim != 2 or grad.shape != (J.shape[1],):
        raise ConfigError(
            f"expected grad_P_total of shape ({J.shape[-1]},) for J of shape {J.shape}, got "
            f"{grad.shape}"
        )
    v = stack_task_command(x_dot_ref, error, gains)  # (m,)
    J_pinv = weighted_damped_pinv(J, None, damping)  # (n, m)
    z = -k * grad  # (n,)
    return z + J_pinv @ (v - J @ z)
