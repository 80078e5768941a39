"""Closed-loop inverse kinematics: task errors, the task command and eq 7's joint velocity.

As implemented, with the joint speed limits: ``docs/method.md`` (M5)-(M7), (M31)-(M32).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

from cclik_drake.core.pseudo_inverse import solve_weighted_damped
from cclik_drake.exceptions import ConfigError

__all__ = [
    "clik_joint_velocity",
    "expand_gains",
    "limit_joint_velocity",
    "orientation_error",
    "position_error",
    "saturate_joint_velocity",
    "stack_task_command",
]


def position_error(p_ref: ArrayLike, p: ArrayLike) -> NDArray[np.float64]:
    """Stacked position errors :math:`e_{p_k} = p_{r_k} - p_k` of eq 7 (``docs/method.md`` (M5)).

    .. math::

        e_p = [ (p_{r_1} - p_1)^T \\; \\dots \\; (p_{r_k} - p_k)^T ]^T.

    Args:
        p_ref: Reference positions, shape (k, 3) (or (3,) for one descriptor) [m].
        p: Current positions of the same descriptors, same shape [m].

    Returns:
        The stacked error, shape (3k,) [m].

    Raises:
        ConfigError: When the shapes differ or the last axis is not 3.
    """
    p_ref = np.asarray(p_ref, dtype=float)
    p = np.asarray(p, dtype=float)
    if p_ref.shape != p.shape or p.ndim not in (1, 2) or p.shape[-1] != 3:
        raise ConfigError(
            f"expected p_ref and p of equal shape (k, 3), got {p_ref.shape} and {p.shape}"
        )
    return (p_ref - p).reshape(-1)


def _rotation_to_quaternion(R: NDArray[np.float64]) -> NDArray[np.float64]:
    """Unit quaternion [w, x, y, z] of a rotation matrix (Shepperd's method), w >= 0."""
    t = np.trace(R)
    if t > max(R[0, 0], R[1, 1], R[2, 2]):
        r = np.sqrt(1.0 + t)
        quat = np.array([0.5 * r, 0.0, 0.0, 0.0])
        quat[1] = (R[2, 1] - R[1, 2]) / (2.0 * r)
        quat[2] = (R[0, 2] - R[2, 0]) / (2.0 * r)
        quat[3] = (R[1, 0] - R[0, 1]) / (2.0 * r)
    else:
        i = int(np.argmax(np.diag(R)))
        j, k = (i + 1) % 3, (i + 2) % 3
        r = np.sqrt(max(1.0 + R[i, i] - R[j, j] - R[k, k], 0.0))
        quat = np.empty(4)
        quat[1 + i] = 0.5 * r
        quat[0] = (R[k, j] - R[j, k]) / (2 * r)
        quat[1 + j] = (R[j, i] + R[i, j]) / (2 * r)
        quat[1 + k] = (R[k, i] + R[i, k]) / (2 * r)
    if quat[0] < 0.0:
        quat = -quat
    return quat / np.linalg.norm(quat)


def orientation_error(R_ref: ArrayLike, R: ArrayLike) -> NDArray[np.float64]:
    """Orientation error vector :math:`e_o` of eq 7 (the rotation vector, after [11];
    ``docs/method.md`` (M5)).

    With :math:`R_e = R_r R^T` (rotation from the current to the reference frame,
    expressed in the base frame) and its unit quaternion
    :math:`(\\eta, \\epsilon)`, :math:`\\eta \\ge 0`,

    .. math::

        e_o = \\theta\\, u = 2\\, \\operatorname{atan2}(\\|\\epsilon\\|, \\eta)
              \\frac{\\epsilon}{\\|\\epsilon\\|}, \\qquad \\theta \\in [0, \\pi],

    the axis-angle vector of :math:`R_e`; for small errors
    :math:`e_o \\approx 2 \\eta \\epsilon`, the quaternion error of [11]. A
    commanded angular velocity :math:`K e_o` rotates along the geodesic, so
    :math:`\\|e_o\\|` decreases monotonically. At :math:`\\theta = \\pi` the axis
    sign is arbitrary (both are valid).

    Args:
        R_ref: Reference rotation matrix, shape (3, 3) [-].
        R: Current rotation matrix, shape (3, 3) [-].

    Returns:
        :math:`e_o`, shape (3,) [rad], expressed in the base frame.

    Raises:
        ConfigError: When either input is not 3 x 3.
    """
    R_ref = np.asarray(R_ref, dtype=float)
    R = np.asarray(R, dtype=float)
    if R_ref.shape != (3, 3) or R.shape != (3, 3):
        raise ConfigError(f"expected 3 x 3 rotation matrices, got {R_ref.shape} and {R.shape}")
    R_e = R_ref @ R.T  # (3, 3)
    quat = _rotation_to_quaternion(R_e)
    eta, eps = quat[0], quat[1:]
    sin_half = float(np.linalg.norm(eps))
    if sin_half < 1e-12:
        return 2.0 * eps  # theta / sin(theta/2) -> 2 as theta -> 0
    theta = 2.0 * np.arctan2(sin_half, eta)
    return (theta / sin_half) * eps


def expand_gains(
    per_descriptor: ArrayLike, rows_per_descriptor: int | Sequence[int] = 3
) -> NDArray[np.float64]:
    """Diagonal of the task gain K of eq 7, one value per task row (``docs/method.md`` (M6)).

    .. math::

        K = \\mathrm{blockdiag}(K_1, \\dots, K_{n_t}), \\qquad K_k = k_k I_{r_k}.

    Args:
        per_descriptor: Gain of each task descriptor, shape (k,), each >= 0 [1/s].
        rows_per_descriptor: Rows of each descriptor: 3 (position or orientation only)
            or 6 (full pose); one int for all or a sequence of k ints.

    Returns:
        The per-row gains, shape (sum of rows,) [1/s].

    Raises:
        ConfigError: On negative gains or row counts other than 3 or 6.
    """
    gains = np.atleast_1d(np.asarray(per_descriptor, dtype=float))
    if gains.ndim != 1:
        raise ConfigError(f"expected per-descriptor gains of shape (k,), got {gains.shape}")
    if not np.isfinite(gains).all() or (gains < 0.0).any():
        raise ConfigError("expected per-descriptor gains finite and >= 0 [1/s]")
    rows = np.broadcast_to(np.asarray(rows_per_descriptor), gains.shape)
    if not np.isin(rows, (3, 6)).all():
        raise ConfigError(f"expected rows_per_descriptor of 3 or 6, got {rows_per_descriptor!r}")
    return np.repeat(gains, rows.astype(int))


def stack_task_command(
    x_dot_ref: ArrayLike, error: ArrayLike, gains: ArrayLike
) -> NDArray[np.float64]:
    """Task-space command of eq 7: :math:`v = \\dot x_r + K e` with diagonal K
    (``docs/method.md`` (M7)).

    Args:
        x_dot_ref: Reference task velocity :math:`\\dot x_r`, shape (m,) [m/s, rad/s].
        error: Task error e, shape (m,) [m, rad].
        gains: Diagonal of K, shape (m,) [1/s].

    Returns:
        v, shape (m,) [m/s, rad/s].

    Raises:
        ConfigError: When the shapes differ.
    """
    x_dot_ref = np.asarray(x_dot_ref, dtype=float)
    error = np.asarray(error, dtype=float)
    gains = np.asarray(gains, dtype=float)
    if x_dot_ref.ndim != 1 or error.shape != x_dot_ref.shape or gains.shape != x_dot_ref.shape:
        raise ConfigError(
            "expected x_dot_ref, error and gains of equal shape (m,), got "
            f"{x_dot_ref.shape}, {error.shape} and {gains.shape}"
        )
    return x_dot_ref + gains * error


def clik_joint_velocity(
    J: ArrayLike,
    x_dot_ref: ArrayLike,
    error: ArrayLike,
    gains: ArrayLike,
    w: ArrayLike | None,
    damping: float,
) -> NDArray[np.float64]:
    """Joint velocity of the closed-loop inverse kinematics, eq 7 (``docs/method.md`` (M7)).

    .. math::

        \\dot q = J^* (\\dot x_r + K e), \\qquad
        J^* = W^{-1} J^T (J W^{-1} J^T + \\lambda^2 I)^{-1} \\;\\text{(eq 8)}.

    Args:
        J: Task Jacobian, shape (m, n).
        x_dot_ref: Reference task velocity, shape (m,) [m/s, rad/s].
        error: Task error, shape (m,) [m, rad].
        gains: Diagonal of K, shape (m,) [1/s].
        w: Diagonal of W, shape (n,), entries > 0; None means W = I.
        damping: Damping :math:`\\lambda \\ge 0`.

    Returns:
        :math:`\\dot q`, shape (n,) [rad/s].
    """
    v = stack_task_command(x_dot_ref, error, gains)  # (m,)
    return solve_weighted_damped(J, w, damping, v)


def limit_joint_velocity(qdot: ArrayLike, qdot_max: ArrayLike) -> tuple[NDArray[np.float64], float]:
    """Uniformly scales a joint velocity so that :math:`|\\dot q_i| \\le \\dot q_{max,i}`
    (``docs/method.md`` (M31)).

    .. math::

        s = \\min\\left(1, \\min_i \\frac{\\dot q_{max,i}}{|\\dot q_i|}\\right), \\qquad
        \\dot q' = s\\, \\dot q.

    Applied after eq 7: the weighting matrix W of eq 8 shapes the *direction* of
    :math:`\\dot q` (which joints move), this limit only scales its *magnitude*, so
    the ratios between joints chosen by the weighting are preserved and a joint the
    weighting has (nearly) stopped stays (nearly) stopped. The task is then tracked
    more slowly along the same direction. A non-finite :math:`\\dot q` gives zeros
    and :math:`s = 0` (the step is skipped rather than propagating NaN).

    Args:
        qdot: Joint velocity, shape (n,) [rad/s].
        qdot_max: Speed limits, shape (n,), each > 0 (inf = unlimited) [rad/s].

    Returns:
        ``(qdot_scaled, scale)``: the scaled velocity, shape (n,) [rad/s], and
        :math:`s \\in [0, 1]`.

    Raises:
        ConfigError: On mismatched shapes or non-positive limits.
    """
    qdot = np.asarray(qdot, dtype=float)
    qdot_max = np.asarray(qdot_max, dtype=float)
    if qdot.ndim != 1 or qdot_max.shape != qdot.shape:
        raise ConfigError(
            f"expected qdot and qdot_max of equal shape (n,), got {qdot.shape} and {qdot_max.shape}"
        )
    if np.isnan(qdot_max).any() or (qdot_max <= 0.0).any():
        raise ConfigError("expected qdot_max > 0 for every joint (inf for unlimited) [rad/s]")
    if not np.isfinite(qdot).all():
        return np.zeros_like(qdot), 0.0
    speed = np.abs(qdot)
    over = speed > qdot_max
    if not over.any():
        return qdot.copy(), 1.0
    scale = float(np.min(qdot_max[over] / speed[over]))
    return qdot * scale, scale


def saturate_joint_velocity(
    J: ArrayLike,
    w: ArrayLike | None,
    damping: float,
    v: ArrayLike,
    qdot: ArrayLike,
    qdot_max: ArrayLike,
) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
    r"""Joint-velocity limits by saturating joints and re-solving the task with the rest.

    A simplified saturation-in-the-null-space scheme (Flacco, De Luca, Khatib 2012, without
    task scaling): every joint whose speed exceeds its limit is fixed at the limit, and
    eq 7 is solved again for the remaining (free) joints with the same weights and
    damping,

    .. math::

        \dot q_F = J^*_F (v - J_S \dot q_S), \qquad
        \dot q_S = \operatorname{sign}(\dot q_S)\, \dot q_{max,S},

    repeating until no free joint exceeds its limit (at most n rounds). Unlike the uniform
    scaling of :func:`limit_joint_velocity`, the unsaturated joints keep tracking the task at
    full speed, so a single fast joint no longer slows the whole motion. A final uniform
    scaling guarantees the limits if the rounds run out, and the uniformly scaled
    velocity is returned instead when it has the smaller task residual
    :math:`\|J \dot q - v\|` (greedy saturation is not optimal). Not in the paper (which
    has no velocity limits); ``docs/method.md`` (M32).

    Args:
        J: Task Jacobian, shape (m, n).
        w: Diagonal of W, shape (n,) (None: identity).
        damping: Damping λ of eq 8 [m/rad].
        v: Task command ``ẋ_r + K e``, shape (m,).
        qdot: The unconstrained solution ``J* v``, shape (n,) [rad/s].
        qdot_max: Speed limits, shape (n,), each > 0 (inf = unlimited) [rad/s].

    Returns:
        ``(qdot_limited, saturated)``: the limited velocity (n,) and which joints were
        saturated (n,).
    """
    J = np.asarray(J, dtype=float)
    v = np.asarray(v, dtype=float)
    out = np.asarray(qdot, dtype=float).copy()
    qdot_max = np.asarray(qdot_max, dtype=float)
    n = out.shape[0]
    w_all = np.ones(n) if w is None else np.asarray(w, dtype=float)
    saturated = np.zeros(n, dtype=bool)
    if not np.isfinite(out).all():
        return np.zeros(n), saturated
    for _ in range(n):
        over = ~saturated & (np.abs(out) > qdot_max)
        if not over.any():
            break
        saturated |= over
        out[over] = np.sign(out[over]) * qdot_max[over]
        free = ~saturated
        if not free.any():
            break
        residual = v - J[:, saturated] @ out[saturated]
        out[free] = solve_weighted_damped(J[:, free], w_all[free], damping, residual)
    out, _ = limit_joint_velocity(out, qdot_max)
    # Greedy saturation is not optimal: keep the uniform scaling when it tracks better.
    uniform, _ = limit_joint_velocity(qdot, qdot_max)
    if np.linalg.norm(J @ uniform - v) < np.linalg.norm(J @ out - v):
        return uniform, np.zeros(n, dtype=bool)
    return out, saturated
