"""Weighted, damped (regularized) right pseudo-inverse of the task Jacobian (eq 8;
``docs/method.md`` (M8)).

Every function works on the *symmetrically scaled* Jacobian
:math:`\\hat J = J W^{-1/2}` (columns scaled by :math:`1/\\sqrt{w_i}`), because

.. math::

    J^* = W^{-1} J^T (J W^{-1} J^T + \\lambda^2 I_m)^{-1}
        = W^{-1/2}\\, \\hat J^T (\\hat J \\hat J^T + \\lambda^2 I_m)^{-1}
        = W^{-1/2}\\, (\\hat J^T \\hat J + \\lambda^2 I_n)^{-1} \\hat J^T
        = (J^T J + \\lambda^2 W)^{-1} J^T .

The last two forms follow from
:math:`(J^T J + \\lambda^2 W) W^{-1} J^T = J^T (J W^{-1} J^T + \\lambda^2 I)`.
The scaled systems are bounded below by :math:`\\lambda^2 I`, so they stay well
conditioned even for joint weights of :math:`10^{10}`, whereas
:math:`J^T J + \\lambda^2 W` would not. The smaller of the two systems is factored
(m x m when the task is under-constrained, n x n when over-constrained, e.g. 24 x 14).
For :math:`\\lambda = 0` (or a damping negligible against :math:`\\|\\hat J\\|^2`)
an SVD is used instead, which gives the weighted Moore-Penrose pseudo-inverse
:math:`W^{-1/2} \\hat J^+` and stays finite for rank-deficient :math:`J`.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from cclik_drake.exceptions import ConfigError

__all__ = [
    "damping_schedule",
    "solve_weighted_damped",
    "weighted_damped_pinv",
]

# Below this ratio of lambda^2 to the squared Frobenius norm of the scaled Jacobian the
# damping is numerically invisible; an SVD handles that (near-)undamped case.
_NEGLIGIBLE_DAMPING = 1e-13


def _check_inputs(
    J: ArrayLike, w: ArrayLike | None, damping: float
) -> tuple[NDArray[np.float64], NDArray[np.float64], float]:
    """Validates and converts the common inputs of this module."""
    J = np.asarray(J, dtype=float)
    if J.ndim != 2:
        raise ConfigError(f"expected a 2-D Jacobian J of shape (m, n), got shape {J.shape}")
    n = J.shape[1]
    if w is None:
        w = np.ones(n)
    w = np.asarray(w, dtype=float)
    if w.shape != (n,):
        raise ConfigError(f"expected joint weights w of shape ({n},), got shape {w.shape}")
    if not np.isfinite(w).all() or (w <= 0.0).any():
        raise ConfigError("expected joint weights w finite and > 0 (diagonal of W)")
    lam = float(damping)
    if not np.isfinite(lam) or lam < 0.0:
        raise ConfigError(f"expected damping lambda finite and >= 0, got {damping!r}")
    return J, w, lam


def _spd_solve(A: NDArray[np.float64], B: NDArray[np.float64]) -> NDArray[np.float64] | None:
    """Solves ``A X = B`` for SPD ``A`` by Cholesky; None when ``A`` is not SPD.

    LAPACK's ``dposv`` (Cholesky factorisation and solve in one call; the matrices here
    are at most 24 x 24, where the Python-level wrappers would cost more than the
    arithmetic).
    """
    from scipy.linalg.lapack import dposv  # lazily: scipy.linalg costs ~0.5 s to import

    _, X, info = dposv(A, B, lower=1)
    if info != 0 or not np.isfinite(X).all():
        return None
    return X


def _svd_damped_factors(
    Jh: NDArray[np.float64], lam: float
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """SVD ``Jh = U S Vt`` and the damped inverse singular values ``S/(S^2+lam^2)``.

    Singular values below numpy's default ``pinv`` cutoff are dropped when undamped.
    """
    U, S, Vt = np.linalg.svd(Jh, full_matrices=False)
    if lam > 0.0:
        inv_s = S / (S * S + lam * lam)
    else:
        # Same cutoff as numpy.linalg.pinv's default (rcond = 1e-15 of the largest).
        cutoff = 1e-15 * (S[0] if S.size else 0.0)
        inv_s = np.zeros_like(S)
        keep = S > cutoff
        inv_s[keep] = 1.0 / S[keep]
    return U, inv_s, Vt


def _use_svd(lam: float, Jh: NDArray[np.float64]) -> bool:
    """True when the damping is zero or numerically negligible for ``Jh``.

    Negligible means :math:`\\lambda^2 \\le 10^{-13} \\|\\hat J\\|_F^2` (the squared
    Frobenius norm bounds every diagonal entry of both normal matrices).
    """
    if lam == 0.0:
        return True
    return lam * lam <= _NEGLIGIBLE_DAMPING * float(np.vdot(Jh, Jh))


def weighted_damped_pinv(J: ArrayLike, w: ArrayLike | None, damping: float) -> NDArray[np.float64]:
    """Weighted, damped right pseudo-inverse :math:`J^*` of eq 8 (``docs/method.md`` (M8)).

    .. math::

        J^* = W^{-1} J^T (J W^{-1} J^T + \\lambda^2 I)^{-1}
            = (J^T J + \\lambda^2 W)^{-1} J^T, \\qquad W = \\mathrm{diag}(w).

    Computed without forming inverses: the smaller of the two (scaled) normal
    systems is Cholesky-factored; see the module docstring. For :math:`\\lambda = 0`
    the result is :math:`W^{-1/2} (J W^{-1/2})^+` (SVD), which equals
    ``numpy.linalg.pinv(J)`` at :math:`W = I` and is finite for rank-deficient J.

    Args:
        J: Task Jacobian, shape (m, n) [m/rad or rad/rad per row].
        w: Diagonal of the positive definite weighting matrix W, shape (n,), every
            entry > 0 [-]. None means W = I.
        damping: Damping :math:`\\lambda \\ge 0` [same units as the singular values of
            :math:`J W^{-1/2}`, i.e. m/rad for position rows].

    Returns:
        :math:`J^*`, shape (n, m).

    Raises:
        ConfigError: On a non-2-D J, wrongly shaped or non-positive w, or negative damping.
    """
    J, w, lam = _check_inputs(J, w, damping)
    m, n = J.shape
    s = 1.0 / np.sqrt(w)  # (n,) diagonal of W^{-1/2}
    Jh = J * s  # (m, n) = J W^{-1/2}
    if m == 0 or n == 0:
        return np.zeros((n, m))
    Jh_star = None  # (n, m) damped pseudo-inverse of Jh
    if not _use_svd(lam, Jh):
        lam2 = lam * lam
        if m <= n:
            A = Jh @ Jh.T + lam2 * np.eye(m)  # (m, m)
            X = _spd_solve(A, Jh)  # (m, n) = A^{-1} Jh
            Jh_star = None if X is None else X.T
        else:
            A = Jh.T @ Jh + lam2 * np.eye(n)  # (n, n)
            Jh_star = _spd_solve(A, Jh.T)  # (n, m)
    if Jh_star is None:
        U, inv_s, Vt = _svd_damped_factors(Jh, lam)
        Jh_star = (Vt.T * inv_s) @ U.T  # (n, m)
    return s[:, None] * Jh_star


def solve_weighted_damped(
    J: ArrayLike, w: ArrayLike | None, damping: float, rhs: ArrayLike
) -> NDArray[np.float64]:
    """Applies the weighted damped pseudo-inverse to a task vector: :math:`J^* b` (eq 8;
    ``docs/method.md`` (M8)).

    .. math::

        \\dot q = J^* b = W^{-1/2} \\hat J^T (\\hat J \\hat J^T + \\lambda^2 I)^{-1} b
                      = W^{-1/2} (\\hat J^T \\hat J + \\lambda^2 I)^{-1} \\hat J^T b,
        \\qquad \\hat J = J W^{-1/2}.

    Cheaper than forming :math:`J^*`: one Cholesky factorization and one
    vector solve. Same conventions and fallbacks as :func:`weighted_damped_pinv`.

    Args:
        J: Task Jacobian, shape (m, n).
        w: Diagonal of W, shape (n,), entries > 0 [-]; None means W = I.
        damping: Damping :math:`\\lambda \\ge 0`.
        rhs: Task-space vector b, shape (m,) [m/s or rad/s per row].

    Returns:
        :math:`J^* b`, shape (n,) [rad/s].

    Raises:
        ConfigError: On inconsistent shapes or invalid w / damping.
    """
    J, w, lam = _check_inputs(J, w, damping)
    m, n = J.shape
    b = np.asarray(rhs, dtype=float)
    if b.shape != (m,):
        raise ConfigError(f"expected rhs of shape ({m},), got shape {b.shape}")
    if m == 0 or n == 0:
        return np.zeros(n)
    s = 1.0 / np.sqrt(w)  # (n,)
    Jh = J * s  # (m, n)
    y = None  # (n,) = Jh^* b
    if not _use_svd(lam, Jh):
        lam2 = lam * lam
        if m <= n:
            z = _spd_solve(Jh @ Jh.T + lam2 * np.eye(m), b)  # (m,)
            y = None if z is None else Jh.T @ z
        else:
            y = _spd_solve(Jh.T @ Jh + lam2 * np.eye(n), Jh.T @ b)  # (n,)
    if y is None:
        U, inv_s, Vt = _svd_damped_factors(Jh, lam)
        y = Vt.T @ (inv_s * (U.T @ b))
    return s * y


def damping_schedule(
    J: ArrayLike,
    w: ArrayLike | None,
    *,
    damping: float,
    max_damping: float,
    singular_threshold: float,
) -> float:
    """Variable damping that grows near singularities (used in eq 8's :math:`\\lambda`;
    ``docs/method.md`` (M9)).

    Maciejewski / Nakamura style: with :math:`\\sigma_{min}` the smallest singular
    value of :math:`J W^{-1/2}` (the matrix actually inverted in eq 8),

    .. math::

        \\lambda^2 =
        \\begin{cases}
            \\lambda_0^2 + \\lambda_{max}^2 \\left(1 - (\\sigma_{min}/\\varepsilon)^2\\right)
                & \\sigma_{min} < \\varepsilon, \\\\
            \\lambda_0^2 & \\text{otherwise,}
        \\end{cases}

    which is continuous at :math:`\\sigma_{min} = \\varepsilon` and reaches
    :math:`\\lambda_0^2 + \\lambda_{max}^2` at a singularity. With
    ``max_damping == 0`` the schedule is off: ``damping`` is returned without looking at
    ``J`` (no SVD, no check of ``J`` and ``w``).

    Args:
        J: Task Jacobian, shape (m, n).
        w: Diagonal of W, shape (n,), entries > 0; None means W = I.
        damping: Constant damping :math:`\\lambda_0 \\ge 0`.
        max_damping: Extra damping :math:`\\lambda_{max} \\ge 0` at a singularity.
        singular_threshold: :math:`\\varepsilon > 0`, the singular value below which
            the extra damping starts (required > 0 when ``max_damping > 0``).

    Returns:
        The damping :math:`\\lambda` (not squared) to pass to eq 8.

    Raises:
        ConfigError: On negative dampings or a non-positive threshold.
    """
    lam0 = float(damping)
    if not np.isfinite(lam0) or lam0 < 0.0:
        raise ConfigError(f"expected damping lambda finite and >= 0, got {damping!r}")
    lam_max = float(max_damping)
    if not np.isfinite(lam_max) or lam_max < 0.0:
        raise ConfigError(f"expected max_damping finite and >= 0, got {max_damping!r}")
    if lam_max == 0.0:
        return lam0  # schedule off: J and w are not needed (nor checked)
    J, w, lam0 = _check_inputs(J, w, damping)
    eps = float(singular_threshold)
    if not np.isfinite(eps) or eps <= 0.0:
        raise ConfigError(
            f"expected singular_threshold > 0 when max_damping > 0, got {singular_threshold!r}"
        )
    if J.size == 0:
        return lam0
    sigma = np.linalg.svd(J / np.sqrt(w), compute_uv=False)  # (min(m, n),) descending
    sigma_min = float(sigma[-1])
    if sigma_min >= eps:
        return lam0
    lam2 = lam0 * lam0 + lam_max * lam_max * (1.0 - (sigma_min / eps) ** 2)
    return float(np.sqrt(lam2))
