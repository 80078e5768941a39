"""Collision potential and the collision weighting matrix (eqs 11-12, 15-23;
``docs/method.md`` (M15)-(M20)); the distance gradients of eqs 13-14 (M14) come from
``cclik_drake.systems.robot_kinematics``."""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from cclik_drake.core.joint_limit_weighting import gradient_weights
from cclik_drake.exceptions import ConfigError

__all__ = [
    "DEFAULT_DISTANCE_FLOOR",
    "MAX_WEIGHT",
    "collision_gradient",
    "collision_potential",
    "collision_potential_derivative",
    "collision_weights",
    "composite_weights",
]

# Distance below which eqs 17-18 are evaluated at the floor instead [m]: a touching or
# penetrating pair gets the largest finite potential and gradient.
DEFAULT_DISTANCE_FLOOR = 1e-3

# Largest diagonal entry of the composite W (eq 22) [-]; keeps eq 8's solve finite.
MAX_WEIGHT = 1e10


def _check_potential_parameters(rho: float, alpha: float, beta: float, d_floor: float) -> None:
    for name, value in (("rho", rho), ("alpha", alpha), ("beta", beta), ("d_floor", d_floor)):
        if not np.isfinite(value) or value <= 0.0:
            raise ConfigError(f"expected collision parameter {name} finite and > 0, got {value!r}")


def _as_output(x: NDArray[np.float64]) -> NDArray[np.float64] | float:
    return float(x) if x.ndim == 0 else x


def collision_potential(
    d: ArrayLike,
    rho: float = 1.0,
    alpha: float = 50.0,
    beta: float = 2.0,
    d_floor: float = DEFAULT_DISTANCE_FLOOR,
) -> NDArray[np.float64] | float:
    """Collision potential :math:`P` of eq 17 (eq 19 per pair), vectorised over d
    (``docs/method.md`` (M15)).

    .. math::

        P = \\rho\\, e^{-\\alpha \\bar d} \\bar d^{-\\beta}, \\qquad
        \\bar d = \\max(d, d_{floor}).

    Deviation: the paper's P is infinite at d = 0 and undefined for d < 0; here d is
    clamped to ``d_floor`` so touching or penetrating pairs get the maximum finite
    potential.

    Args:
        d: Minimum distance(s), any shape [m] (negative = penetration).
        rho: Amplitude :math:`\\rho > 0` [-].
        alpha: Exponential decay rate :math:`\\alpha > 0` [1/m].
        beta: Power-law exponent :math:`\\beta > 0` [-].
        d_floor: Clamp distance > 0 [m].

    Returns:
        P with the shape of d (a float for a scalar d).

    Raises:
        ConfigError: When a parameter is not > 0.
    """
    _check_potential_parameters(rho, alpha, beta, d_floor)
    db = np.maximum(np.asarray(d, dtype=float), d_floor)
    return _as_output(rho * np.exp(-alpha * db) * db**-beta)


def collision_potential_derivative(
    d: ArrayLike,
    rho: float = 1.0,
    alpha: float = 50.0,
    beta: float = 2.0,
    d_floor: float = DEFAULT_DISTANCE_FLOOR,
) -> NDArray[np.float64] | float:
    """Derivative :math:`\\partial P / \\partial d` of eq 18, vectorised over d
    (``docs/method.md`` (M16)).

    .. math::

        \\frac{\\partial P}{\\partial d} =
        -\\rho\\, e^{-\\alpha \\bar d} \\bar d^{-\\beta} (\\beta \\bar d^{-1} + \\alpha),
        \\qquad \\bar d = \\max(d, d_{floor}).

    Deviation: below the floor (touching or penetrating) it is the first-order (C^1)
    extension of eq 18 from the floor (not the zero slope of the clamped P),

    .. math::

        \\frac{\\partial P}{\\partial d}(d) = P'(d_{floor}) - P''(d_{floor})(d_{floor} - d),
        \\qquad d < d_{floor},

    finite, equal to eq 18 at the floor and growing in magnitude with the penetration
    depth. A constant slope there would make :math:`\\Delta|\\partial P/\\partial q_i|`
    of eq 16 reflect only the change of :math:`\\partial d/\\partial q`, so a pair going
    deeper could read as "moving away" and lose its weight (a start in penetration was
    driven deeper by the weighting method); with the extension, deeper reads as
    approaching and shallower as moving away.

    Args:
        d: Minimum distance(s), any shape [m].
        rho: Amplitude :math:`\\rho > 0` [-].
        alpha: Decay rate :math:`\\alpha > 0` [1/m].
        beta: Exponent :math:`\\beta > 0` [-].
        d_floor: Clamp distance > 0 [m].

    Returns:
        :math:`\\partial P/\\partial d` (<= 0) with the shape of d [1/m].

    Raises:
        ConfigError: When a parameter is not > 0.
    """
    _check_potential_parameters(rho, alpha, beta, d_floor)
    d = np.asarray(d, dtype=float)
    db = np.maximum(d, d_floor)
    slope = -rho * np.exp(-alpha * db) * db**-beta * (beta / db + alpha)
    f = d_floor
    p_floor = rho * np.exp(-alpha * f) * f**-beta
    curvature = p_floor * ((beta / f + alpha) ** 2 + beta / f**2)  # d2P/dd2 at the floor
    below = d < f
    slope = np.where(below, -p_floor * (beta / f + alpha) - curvature * (f - d), slope)
    return _as_output(slope)


def collision_gradient(
    d: float,
    grad_d: ArrayLike,
    rho: float = 1.0,
    alpha: float = 50.0,
    beta: float = 2.0,
    d_floor: float = DEFAULT_DISTANCE_FLOOR,
) -> NDArray[np.float64]:
    """Collision gradient of one pair by the chain rule, eqs 12 and 20 (``docs/method.md`` (M17)).

    .. math::

        \\frac{\\partial P_j}{\\partial q} =
        \\frac{\\partial P_j}{\\partial d_j} \\frac{\\partial d_j}{\\partial q}.

    Args:
        d: Distance of the pair [m].
        grad_d: :math:`\\partial d/\\partial q` (eqs 13-14; computed by
            ``cclik_drake.systems.robot_kinematics``), shape (n,) [m/rad].
        rho: Amplitude [-].
        alpha: Decay rate [1/m].
        beta: Exponent [-].
        d_floor: Clamp distance of eqs 17-18 [m].

    Returns:
        :math:`\\nabla P_j`, shape (n,) [1/rad].
    """
    dP_dd = collision_potential_derivative(float(d), rho, alpha, beta, d_floor)
    return dP_dd * np.asarray(grad_d, dtype=float)


def collision_weights(grad_P: ArrayLike, prev_abs_grad_P: ArrayLike | None) -> NDArray[np.float64]:
    """Diagonal of one pair's collision weighting matrix :math:`W_{COL_j}`, eqs 15-16
    (``docs/method.md`` (M18)).

    .. math::

        w_{col_i} = \\begin{cases}
            1 + |\\partial P/\\partial q_i| & \\Delta|\\partial P/\\partial q_i| \\ge 0,\\\\
            1 & \\Delta|\\partial P/\\partial q_i| < 0.
        \\end{cases}

    ``prev_abs_grad_P=None`` (pair seen for the first time) counts as moving toward
    collision: weighted.

    Args:
        grad_P: :math:`\\nabla P_j`, shape (n,) [1/rad], or (k, n) for k pairs at once.
        prev_abs_grad_P: :math:`|\\nabla P_j|` of the previous step for the *same* pair(s),
            the shape of ``grad_P``, or None.

    Returns:
        Weights, the shape of ``grad_P``, each >= 1 [-].
    """
    return gradient_weights(grad_P, prev_abs_grad_P)


def composite_weights(
    w_jl: ArrayLike,
    w_col_pairs: ArrayLike,
    num_checked_pairs: int,
    max_weight: float = MAX_WEIGHT,
) -> NDArray[np.float64]:
    """Diagonal of the composite weighting matrix W, eqs 21-23 (``docs/method.md`` (M19)-(M20)).

    .. math::

        W_{COL} = \\frac{1}{N_c} \\sum_{j=1}^{N_c} W_{COL_j}, \\qquad
        W = a W_{JL} + (1 - a) W_{COL}, \\qquad a = \\frac{1}{N_c + 1}.

    Of the :math:`N_c` checked pairs only the k rows of ``w_col_pairs`` are given; the
    other :math:`N_c - k` pairs (culled, far away) have a small potential, see
    ``docs/method.md`` (M19), and contribute :math:`W_{COL_j} = I`. :math:`N_c = 0` gives
    :math:`W = W_{JL}`. The result is capped at ``max_weight`` so eq 8 stays finite.

    Args:
        w_jl: Diagonal of :math:`W_{JL}`, shape (n,) (ones without joint-limit weighting).
        w_col_pairs: Diagonals of :math:`W_{COL_j}` of the near pairs, shape (k, n).
        num_checked_pairs: :math:`N_c \\ge k`, every pair checked for collision.
        max_weight: Cap of every diagonal entry, >= 1 [-].

    Returns:
        Diagonal of W, shape (n,), in [1, max_weight] [-].

    Raises:
        ConfigError: On mismatched shapes, :math:`N_c < k` or a cap below 1.
    """
    w_jl = np.asarray(w_jl, dtype=float)
    if w_jl.ndim != 1:
        raise ConfigError(f"expected w_jl of shape (n,), got {w_jl.shape}")
    n = w_jl.shape[0]
    W_pairs = np.asarray(w_col_pairs, dtype=float).reshape(-1, n)  # (k, n)
    k = W_pairs.shape[0]
    N_c = int(num_checked_pairs)
    if N_c != num_checked_pairs or N_c < k:
        raise ConfigError(
            f"expected num_checked_pairs an integer >= {k} (the given pair rows), "
            f"got {num_checked_pairs!r}"
        )
    if not max_weight >= 1.0:
        raise ConfigError(f"expected max_weight >= 1, got {max_weight!r}")
    if N_c == 0:
        return np.minimum(w_jl, max_weight)
    w_col = (W_pairs.sum(axis=0) + (N_c - k)) / N_c  # (n,)
    a = 1.0 / (N_c + 1)
    return np.minimum(a * w_jl + (1.0 - a) * w_col, max_weight)
