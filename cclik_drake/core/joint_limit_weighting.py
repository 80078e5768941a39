"""Joint-limit potential, its gradient and the joint-limit weighting matrix (eqs 9-10;
``docs/method.md`` (M10)-(M12))."""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from cclik_drake.exceptions import ConfigError

__all__ = [
    "GRADIENT_CAP",
    "LIMIT_MARGIN",
    "gradient_weights",
    "joint_limit_gradient",
    "joint_limit_potential",
    "joint_limit_weights",
]

# Width of the band at each limit, relative to the joint's range, inside which (and
# beyond the limit) the gradient is extended linearly instead of going to infinity [-].
LIMIT_MARGIN = 1e-6

# Largest magnitude ever returned for dH/dq_i [1/rad]; only reached for absurd
# violations, it just keeps the value finite.
GRADIENT_CAP = 1e300


def _check_limits(
    q: ArrayLike, q_min: ArrayLike, q_max: ArrayLike
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    q = np.asarray(q, dtype=float)
    q_min = np.asarray(q_min, dtype=float)
    q_max = np.asarray(q_max, dtype=float)
    if q.ndim != 1 or q_min.shape != q.shape or q_max.shape != q.shape:
        raise ConfigError(
            f"expected q, q_min and q_max of equal shape (n,), got {q.shape}, {q_min.shape}, "
            f"{q_max.shape}"
        )
    if not (q_min < q_max).all():  # also rejects NaN limits
        raise ConfigError("expected joint limits q_min < q_max (use -inf / inf for no limit)")
    return q, q_min, q_max


def joint_limit_potential(q: ArrayLike, q_min: ArrayLike, q_max: ArrayLike) -> float:
    """Joint-limit performance criterion :math:`H(q)` of [14] whose gradient is eq 9's
    (``docs/method.md`` (M10)).

    .. math::

        H(q) = \\sum_i \\frac{1}{4}
               \\frac{(q_{i,max} - q_{i,min})^2}{(q_{i,max} - q_i)(q_i - q_{i,min})}.

    Joints with an infinite limit contribute 0; at or beyond a limit the sum is inf.
    Provided for tests and diagnostics; the weighting only needs the gradient.

    Args:
        q: Joint positions, shape (n,) [rad].
        q_min: Lower limits, shape (n,) [rad] (-inf allowed).
        q_max: Upper limits, shape (n,) [rad] (inf allowed).

    Returns:
        H [-].
    """
    q, q_min, q_max = _check_limits(q, q_min, q_max)
    finite = np.isfinite(q_min) & np.isfinite(q_max)
    qf, lo, hi = q[finite], q_min[finite], q_max[finite]
    den = (hi - qf) * (qf - lo)  # (n_finite,)
    if (den <= 0.0).any():
        return float("inf")
    return float(np.sum(0.25 * (hi - lo) ** 2 / den))


def _chan_dubey(q, lo, hi):
    """dH/dq_i of [14] and its derivative d^2H/dq_i^2, elementwise (finite limits)."""
    a, b = hi - q, q - lo  # distances to the upper and lower limit
    R2 = (hi - lo) ** 2
    f = R2 * (2.0 * q - hi - lo) / (4.0 * a * a * b * b)
    df = (
        R2
        / 4.0
        * (
            2.0 / (a * a * b * b)
            + (2.0 * q - hi - lo) * (2.0 / (a**3 * b * b) - 2.0 / (a * a * b**3))
        )
    )
    return f, df


def joint_limit_gradient(q: ArrayLike, q_min: ArrayLike, q_max: ArrayLike) -> NDArray[np.float64]:
    """Joint-limit gradient :math:`\\partial H / \\partial q_i` (the equation after eq 9;
    ``docs/method.md`` (M11)).

    .. math::

        \\frac{\\partial H}{\\partial q_i} =
        \\frac{(q_{i,max} - q_{i,min})^2 (2 q_i - q_{i,max} - q_{i,min})}
             {4 (q_{i,max} - q_i)^2 (q_i - q_{i,min})^2}.

    Zero at mid-range, it tends to :math:`\\pm\\infty` at the limits. Deviations kept
    for robustness: a joint with an infinite limit (e.g. a continuous yaw) gets 0.
    Within :math:`\\epsilon =` :data:`LIMIT_MARGIN` :math:`\\cdot (q_{i,max} - q_{i,min})` of a
    limit, at it and beyond it, the formula is replaced by its first-order (C^1)
    extension from :math:`q_{i,max} - \\epsilon` (or :math:`q_{i,min} + \\epsilon`):
    large, finite (about :math:`7.5 \\cdot 10^{11}/\\text{range}` at the limit), with the
    sign of the nearer limit (+ upper, - lower), and still growing with the violation.
    A flat cap would make :math:`\\Delta|\\partial H/\\partial q_i| = 0` there, which
    eq 10 counts as "moving toward", freezing for good a joint that starts beyond its
    limit; with the extension, moving back in is recognised as moving away. Values
    are clipped to :data:`GRADIENT_CAP`. A NaN in ``q`` propagates to that entry.

    Args:
        q: Joint positions, shape (n,) [rad].
        q_min: Lower limits, shape (n,), q_min < q_max [rad] (-inf allowed).
        q_max: Upper limits, shape (n,) [rad] (inf allowed).

    Returns:
        :math:`\\nabla H`, shape (n,) [1/rad].

    Raises:
        ConfigError: On mismatched shapes or q_min >= q_max.
    """
    q, q_min, q_max = _check_limits(q, q_min, q_max)
    grad = np.zeros_like(q)  # (n,)
    finite = np.isfinite(q_min) & np.isfinite(q_max)
    if not finite.any():
        return grad
    qf, lo, hi = q[finite], q_min[finite], q_max[finite]
    eps = LIMIT_MARGIN * (hi - lo)  # (n_finite,)
    q_eval = np.clip(qf, lo + eps, hi - eps)  # the formula is only evaluated in the band
    with np.errstate(over="ignore", invalid="ignore"):
        f, df = _chan_dubey(q_eval, lo, hi)
        g = f + df * (qf - q_eval)  # C^1 extension; equals f inside the band
    grad[finite] = np.clip(g, -GRADIENT_CAP, GRADIENT_CAP)
    grad[np.isnan(q)] = np.nan
    return grad


def gradient_weights(grad: ArrayLike, prev_abs_grad: ArrayLike | None) -> NDArray[np.float64]:
    """The gradient-magnitude weighting rule shared by eq 10 and eq 16 (``docs/method.md`` (M12)).

    .. math::

        w_i = \\begin{cases}
            1 + |g_i| & \\Delta |g_i| \\ge 0 \\;\\text{(moving toward the constraint)},\\\\
            1 & \\Delta |g_i| < 0 \\;\\text{(moving away)},
        \\end{cases}
        \\qquad \\Delta |g_i| = |g_i| - |g_i|_{prev}.

    Without a previous value (first step, or a constraint seen for the first time)
    every joint is treated as moving toward the constraint, i.e. weighted: the
    conservative choice (the same as a previous value of 0).

    Args:
        grad: Current gradient g, shape (n,), or (k, n) for k constraints at once.
        prev_abs_grad: :math:`|g|` of the previous step, the shape of ``grad``, or None.

    Returns:
        Diagonal weights, the shape of ``grad``, each >= 1 [-].

    Raises:
        ConfigError: On mismatched shapes.
    """
    abs_g = np.abs(np.asarray(grad, dtype=float))
    if abs_g.ndim not in (1, 2):
        raise ConfigError(f"expected a gradient of shape (n,) or (k, n), got {abs_g.shape}")
    w = 1.0 + abs_g
    if prev_abs_grad is None:
        return w
    prev = np.asarray(prev_abs_grad, dtype=float)
    if prev.shape != abs_g.shape:
        raise ConfigError(
            f"expected a previous |gradient| of shape {abs_g.shape}, got {prev.shape}"
        )
    return np.where(abs_g - prev >= 0.0, w, 1.0)


def joint_limit_weights(grad: ArrayLike, prev_abs_grad: ArrayLike | None) -> NDArray[np.float64]:
    """Diagonal of the joint-limit weighting matrix :math:`W_{JL}`, eq 10
    (``docs/method.md`` (M12)).

    .. math::

        w_{JL_i} = \\begin{cases}
            1 + |\\partial H/\\partial q_i| & \\Delta|\\partial H/\\partial q_i| \\ge 0,\\\\
            1 & \\Delta|\\partial H/\\partial q_i| < 0.
        \\end{cases}

    ``prev_abs_grad=None`` (first step) counts as moving toward the limit: weighted.
    The caller stores ``abs(grad)`` as the next step's ``prev_abs_grad``.

    Args:
        grad: :math:`\\nabla H` from :func:`joint_limit_gradient`, shape (n,) [1/rad].
        prev_abs_grad: :math:`|\\nabla H|` of the previous step, shape (n,), or None.

    Returns:
        :math:`w_{JL}`, shape (n,), each >= 1 [-].
    """
    return gradient_weights(grad, prev_abs_grad)
