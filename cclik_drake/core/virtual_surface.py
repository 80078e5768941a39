"""Virtual-surface redirection of near-colliding task descriptors (section V, Fig 9, eq 24).

The paper gives the idea (redirect the collision point along the tangent of a virtual
surface once :math:`d < d_c`, blend to avoid discontinuities, lower the feedback gain
as d decreases, eq 24) but not every formula. This module implements the following
formulation, evaluated afresh at every control step (stateless); ``docs/method.md``
(M23)-(M29) numbers its equations.

**Inputs.** For each of k pairs: distance :math:`d_j` [m], distance gradient
:math:`g_j = \\partial d_j/\\partial q` (n,) [m/rad], unit normal :math:`\\hat n_j`
(3,) from B to A, and *redirect targets* :math:`T_j = \\{(l, \\sigma)\\}`: task
descriptors l whose reference velocity may be shifted to move the pair apart, with
:math:`\\sigma = +1` for a descriptor on A's chain (moving it along
:math:`+\\hat n_j` increases :math:`d_j`) and :math:`\\sigma = -1` on B's chain. Also
the reference :math:`\\dot x_r`, error e and gains K (so that eq 24's :math:`K'` can
be built), the pseudo-inverse :math:`J^*` (n, m) actually used (weighted for the
hybrid, W = I for the virtual surface alone), the critical distance :math:`d_c` and
a restoring rate :math:`\\kappa` [1/s]. :math:`E_l` (m, 3) selects descriptor l's
position rows: all 3 rows for 3-row descriptors, rows 3-5 of a 6-row descriptor
(eq 2's order :math:`[\\omega_k\\; \\dot p_k]`).

**1. Blend (M24).** :math:`s_j = S\\big(\\mathrm{clip}((d_c - d_j)/(d_c/2), 0, 1)\\big)`,
:math:`S(t) = 3t^2 - 2t^3`: 0 for :math:`d_j \\ge d_c`, 1 for :math:`d_j \\le d_c/2`,
:math:`C^1` with zero slope at both ends. A pair is *active* when :math:`s_j > 0`.

**2. Gain reduction (eq 24's K'; M25).** :math:`\\gamma_l = 1 - \\max_{j: l \\in T_j} s_j`
(1 when no active pair redirects l), :math:`K' = \\mathrm{diag}(\\gamma) K` on all
rows of descriptor l, and :math:`v' = \\dot x_r + K' e`.

**3. Required normal velocity (M26).** Nominal :math:`v_{n,j} = g_j^T J^* v'`, target

.. math::

    t_j = (1 - s_j) \\min(0, v_{n,j}) + s_j\\, \\kappa \\max(0, d_c/2 - d_j),
    \\qquad b_j = t_j - v_{n,j}.

Separating motion is never reduced; between :math:`d_c/2` and :math:`d_c` an
approach is slowed by the factor :math:`1 - s_j`; at or below :math:`d_c/2` no
approach is allowed and a penetration of the :math:`d_c/2` surface is pushed back
out at rate :math:`\\kappa`.

**4. Redirect (the task-level correction; M27, M28).** Direction
:math:`u_j = |T_j|^{-1} \\sum_{(l,\\sigma) \\in T_j} \\sigma E_l \\hat n_j` (m,),
modified reference :math:`\\dot x_r' = \\dot x_r + \\sum_j c_j u_j` with speeds
:math:`c_j \\ge 0` [m/s]; only the normal component of the descriptor's velocity
changes, so the collision point slides along the virtual-surface tangent. A pair is
*servable* when it has targets and :math:`A_{jj} >` ``min_redirect_effect``, where
:math:`A_{ij} = g_i^T J^* u_j` (otherwise the descriptor barely moves the collision
point, e.g. in over-constrained stacks, and the pair is left to step 5). Over the
servable active pairs S,

.. math::

    c = \\arg\\min_{c \\ge 0} \\sum_{j \\in S} \\frac{c_j^2}{s_j}
    \\quad \\text{s.t.} \\quad
    A_{ii} c_i + s_i \\sum_{j \\ne i} A_{ij} c_j \\ge b_i \\quad (i \\in S),

a least-distance program (in :math:`y_j = c_j / \\sqrt{s_j}`) solved exactly through
NNLS (Lawson & Hanson, ch. 23); then :math:`c \\le` ``max_redirect_speed``. If the
program is infeasible the non-negative least-squares compromise over the pairs with
:math:`b_i > 0` is used. The weights are the one addition to the plain
:math:`\\min \\|c\\|, A c \\ge b`: with hard, unweighted coupling a pair entering
the zone (:math:`s_i = 0^+`) would at once forbid other corrections from lowering its
normal velocity and lend its redirect to other pairs, a jump in :math:`\\dot q`.
Weighting the cross-pair terms of row i by :math:`s_i` and the cost of :math:`c_j` by
:math:`1/s_j` makes every pair's influence fade out continuously at :math:`d_c`,
while for :math:`s = 1` (all pairs within :math:`d_c/2`) it is exactly
:math:`\\min \\|c\\|` s.t. :math:`A c \\ge b`, and a single pair gets exactly
:math:`c = b / A_{jj}`. The joint velocity is :math:`\\dot q = J^* (\\dot x_r' + K' e)`,
eq 24.

**5. Joint-space fallback (a deviation from the paper that guarantees the
property; M29).** Remaining deficits, with the same :math:`s_i` weighting of other pairs'
redirects, :math:`r_i = t_i - (v_{n,i} + A_{ii} c_i + s_i \\sum_{j \\ne i} A_{ij} c_j)`.
If any :math:`r_i > 0` the correction :math:`\\delta = W^{-1} \\sum_j g_j \\mu_j`,
:math:`\\mu \\ge 0`, minimizing
:math:`\\delta^T W \\delta + \\sum_j \\frac{1 - s_j}{s_j} M_{jj} \\mu_j^2` s.t.
:math:`M_{ii} \\mu_i + s_i \\sum_{j \\ne i} M_{ij} \\mu_j \\ge r_i` for every
active i, with :math:`M = G W^{-1} G^T`, is added to :math:`\\dot q` (W from
``joint_weights``, default I). For one pair this is
:math:`\\delta = W^{-1} g_j r_j / (g_j^T W^{-1} g_j)`, i.e.
:math:`g_j r_j / \\|g_j\\|^2` for W = I; with every :math:`s = 1` it is the
W-minimal :math:`\\delta` with :math:`g_i^T \\delta \\ge r_i`. If the constraints
contradict each other (e.g. opposite gradients: squeezed between two bodies), the
least-squares :math:`\\delta` over the pairs with :math:`r_i > 0` is used and a warning
logged.

**Properties.** All pairs at :math:`d_j \\ge d_c`: the output equals eq 7 exactly.
Continuous in every :math:`d_j` (at :math:`d_c` and :math:`d_c/2` in particular) as
long as the programs stay feasible. For :math:`d_i \\le d_c/2` (:math:`s_i = 1`) row i
is exact, so :math:`g_i^T \\dot q \\ge t_i \\ge 0`: no approaching normal velocity
whenever step 5 is feasible (e.g. linearly independent active gradients). Between
:math:`d_c/2` and :math:`d_c` a lone pair's approach speed is exactly
:math:`(1 - s_i) |v_{n,i}|`; with several pairs it may exceed that by
:math:`(1 - s_i)` times the harm other pairs' corrections do to it. **Assumptions:**
:math:`\\dot d_j = g_j^T \\dot q` to first order; the normals and signs σ follow the
conventions above; the caller integrates the returned :math:`\\dot q` with the same
:math:`J^*` used here.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from typing import NamedTuple

import numpy as np
from numpy.typing import ArrayLike, NDArray

from cclik_drake.exceptions import ConfigError

__all__ = [
    "VirtualSurfacePairs",
    "VirtualSurfaceResult",
    "descriptor_gain_scale",
    "modified_reference_position",
    "smoothstep_blend",
    "virtual_surface_velocity",
]

_logger = logging.getLogger(__name__)

# A remaining normal-velocity deficit below this is considered met [m/s].
_DEFICIT_TOLERANCE = 1e-12


class VirtualSurfacePairs(NamedTuple):
    """Near pairs handed to :func:`virtual_surface_velocity` (k pairs, n joints)."""

    #: Signed minimum distances, shape (k,) [m].
    d: NDArray[np.float64]
    #: Distance gradients :math:`\partial d_j/\partial q`, shape (k, n) [m/rad].
    G: NDArray[np.float64]
    #: Unit normals from B to A, shape (k, 3).
    normals: NDArray[np.float64]
    #: Redirect targets of each pair: (descriptor index, sign +1 for A / -1 for B).
    targets: Sequence[Sequence[tuple[int, int]]]


class VirtualSurfaceResult(NamedTuple):
    """Result of :func:`virtual_surface_velocity` (m task rows, n joints, k pairs)."""

    #: Redirected reference velocity :math:`\dot x_r'`, shape (m,) [m/s, rad/s].
    x_dot_ref_modified: NDArray[np.float64]
    #: Per-row factor of K in eq 24, :math:`K' = \mathrm{diag}(\gamma) K`, shape (m,).
    gain_scale: NDArray[np.float64]
    #: Joint velocity (eq 24 plus any fallback correction), shape (n,) [rad/s].
    qdot: NDArray[np.float64]
    #: Pairs inside the critical distance (:math:`s_j > 0`), shape (k,).
    active: NDArray[np.bool_]
    #: Blend :math:`s_j \in [0, 1]`, shape (k,).
    blend: NDArray[np.float64]
    #: Redirect speed :math:`c_j` along the normal, shape (k,) [m/s].
    correction: NDArray[np.float64]
    #: Pairs that needed the joint-space fallback, shape (k,).
    used_fallback: NDArray[np.bool_]


def smoothstep_blend(d: ArrayLike, d_c: float) -> NDArray[np.float64]:
    """Blend :math:`s(d)` of the virtual surface (section V; step 1 of the module docstring;
    ``docs/method.md`` (M24)).

    .. math::

        t = \\mathrm{clip}\\left(\\frac{d_c - d}{d_c/2}, 0, 1\\right), \\qquad
        s = 3t^2 - 2t^3.

    Args:
        d: Distances, any shape [m].
        d_c: Critical distance > 0 [m].

    Returns:
        s in [0, 1] with the shape of d: 0 at :math:`d \\ge d_c`, 1 at
        :math:`d \\le d_c/2`.
    """
    t = np.clip((d_c - np.asarray(d, dtype=float)) / (0.5 * d_c), 0.0, 1.0)
    return t * t * (3.0 - 2.0 * t)


def descriptor_gain_scale(
    blend: ArrayLike, targets: Sequence[Sequence[tuple[int, int]]], num_descriptors: int
) -> NDArray[np.float64]:
    """Per-descriptor factor :math:`\\gamma_l` of eq 24's reduced gain :math:`K'`
    (``docs/method.md`` (M25)).

    .. math::

        \\gamma_l = 1 - \\max_{j:\\, l \\in T_j} s_j \\quad (1 \\text{ if no pair redirects } l).

    Args:
        blend: :math:`s_j` of each pair, shape (k,).
        targets: Redirect targets of each pair, k lists of (descriptor, sign).
        num_descriptors: Number of task descriptors.

    Returns:
        :math:`\\gamma`, shape (num_descriptors,), in [0, 1].
    """
    s = np.asarray(blend, dtype=float)
    s_max = np.zeros(num_descriptors)
    for s_j, targets_j in zip(s, targets, strict=True):
        for l, _sign in targets_j:
            s_max[l] = max(s_max[l], s_j)
    return 1.0 - s_max


def modified_reference_position(
    p_ref: ArrayLike, p: ArrayLike, gain_scale: ArrayLike
) -> NDArray[np.float64]:
    """Modified reference position :math:`p_r'` with :math:`K' e = K e'` (eq 24;
    ``docs/method.md`` (M25)).

    .. math::

        e' = p_r' - p = \\gamma (p_r - p) \\quad\\Rightarrow\\quad p_r' = p + \\gamma (p_r - p),

    so scaling the gain by :math:`\\gamma` is the same as pulling the reference toward
    the current position; useful to log or draw the redirected reference.

    Args:
        p_ref: Reference positions, shape (k, 3) [m].
        p: Current positions, shape (k, 3) [m].
        gain_scale: :math:`\\gamma` per descriptor (k,) or per row (3k,).

    Returns:
        :math:`p_r'`, shape (k, 3) [m].
    """
    p_ref = np.asarray(p_ref, dtype=float).reshape(-1, 3)
    p = np.asarray(p, dtype=float).reshape(-1, 3)
    gamma = np.asarray(gain_scale, dtype=float)
    gamma = gamma.reshape(-1, 3) if gamma.size == p.size else gamma.reshape(-1, 1)
    return p + gamma * (p_ref - p)


def _least_distance(G: NDArray[np.float64], h: NDArray[np.float64]) -> NDArray[np.float64] | None:
    """Minimal-norm x with ``G x >= h`` (LDP, Lawson & Hanson ch. 23); None if infeasible
    (``docs/method.md`` (M28))."""
    p, n = G.shape
    if p == 0 or (h <= 0.0).all():
        return np.zeros(n)
    E = np.vstack([G.T, h[None, :]])  # (n+1, p)
    f = np.zeros(n + 1)
    f[n] = 1.0
    try:
        from scipy.optimize import nnls  # lazily: scipy.optimize costs ~0.5 s to import

        u, _ = nnls(E, f)  # (p,)
    except (RuntimeError, ValueError, np.linalg.LinAlgError):
        return None
    r = E @ u - f  # (n+1,)
    if not np.isfinite(r).all() or r[n] > -1e-12:
        return None
    x = -r[:n] / r[n]
    # Polish on the active set: x = G_P^T (G_P G_P^T)^+ h_P meets those rows exactly.
    P = u > 0.0
    if P.any():
        x_polished = np.linalg.lstsq(G[P], h[P], rcond=None)[0]
        if (G @ x_polished >= h - 1e-12 * (1.0 + np.abs(h))).all():
            x = x_polished
    tol = 1e-9 * (1.0 + np.abs(h))
    if not (G @ x >= h - tol).all():
        return None
    return x


def _coupled(M: NDArray[np.float64], s: NDArray[np.float64]) -> NDArray[np.float64]:
    """Row i of M with its off-diagonal (cross-pair) entries weighted by s_i
    (``docs/method.md`` (M28))."""
    M_tilde = M * s[:, None]
    np.fill_diagonal(M_tilde, np.diag(M))
    return M_tilde


def _joint_correction(
    G: NDArray[np.float64],
    s: NDArray[np.float64],
    remaining: NDArray[np.float64],
    needs: NDArray[np.bool_],
    w: NDArray[np.float64],
) -> NDArray[np.float64]:
    """Step 5: the joint correction delta = W^-1 G^T mu of the module docstring
    (``docs/method.md`` (M29))."""
    ka, n = G.shape
    w_inv_sqrt = 1.0 / np.sqrt(w)  # (n,)
    G = G * w_inv_sqrt  # (ka, n) = G W^-1/2: the W metric becomes the Euclidean one
    usable = np.sum(G * G, axis=1) > 1e-24  # a zero gradient cannot be corrected
    if (needs & ~usable).any():
        count = int(np.sum(needs & ~usable))
        _logger.warning("virtual surface: %d pairs have a zero distance gradient", count)
    G_u, s_u, r_u = G[usable], s[usable], remaining[usable]
    ku = r_u.size
    if ku == 0:
        return np.zeros(n)
    M = G_u @ G_u.T  # (ku, ku) = G W^-1 G^T
    # Cost delta^T W delta + sum_j (1 - s_j)/s_j M_jj mu_j^2 = mu^T Q mu; x = R mu with
    # R^T R = Q turns it into the least-distance min ||x||. s is floored only to keep the
    # (then prohibitive) cost finite.
    s_cost = np.maximum(s_u, 1e-12)
    Q = M + np.diag(np.diag(M) * (1.0 - s_cost) / s_cost)
    eps = 1e-12 * max(float(np.trace(M)) / ku, 1e-300)
    try:
        R = np.linalg.cholesky(Q + eps * np.eye(ku)).T  # (ku, ku) upper
        from scipy.linalg import solve_triangular  # lazily, as nnls

        R_inv = solve_triangular(R, np.eye(ku))  # (ku, ku)
        constraints = np.vstack([_coupled(M, s_u) @ R_inv, R_inv])
        x = _least_distance(constraints, np.concatenate([r_u, np.zeros(ku)]))
    except np.linalg.LinAlgError:
        x = None
    if x is not None:
        mu = np.maximum(R_inv @ x, 0.0)
        return w_inv_sqrt * (G_u.T @ mu)
    needy = needs[usable]
    _logger.warning(
        "virtual surface: contradictory constraints of %d pairs; using a least-squares "
        "joint correction",
        int(np.sum(needy)),
    )
    return w_inv_sqrt * np.linalg.lstsq(G_u[needy], r_u[needy], rcond=None)[0]


def _check_inputs(
    J_star: ArrayLike,
    x_dot_ref: ArrayLike,
    error: ArrayLike,
    gains: ArrayLike,
    pairs: VirtualSurfacePairs,
    d_c: float,
    restoring_rate: float,
    max_redirect_speed: float,
    rows_per_descriptor: int,
) -> tuple:
    """Validates the inputs of :func:`virtual_surface_velocity` and converts them."""
    J_star = np.asarray(J_star, dtype=float)
    if J_star.ndim != 2:
        raise ConfigError(f"expected J_star of shape (n, m), got {J_star.shape}")
    n, m = J_star.shape
    x_dot_ref = np.asarray(x_dot_ref, dtype=float)
    error = np.asarray(error, dtype=float)
    gains = np.asarray(gains, dtype=float)
    for name, arr in (("x_dot_ref", x_dot_ref), ("error", error), ("gains", gains)):
        if arr.shape != (m,):
            raise ConfigError(f"expected {name} of shape ({m},) to match J_star, got {arr.shape}")
    if rows_per_descriptor not in (3, 6) or m % rows_per_descriptor != 0:
        raise ConfigError(
            f"expected rows_per_descriptor 3 or 6 dividing m={m}, got {rows_per_descriptor!r}"
        )
    for name, value, low in (
        ("d_c", d_c, 0.0),
        ("restoring_rate", restoring_rate, None),
        ("max_redirect_speed", max_redirect_speed, None),
    ):
        bad = not np.isfinite(value) or value < 0.0 or (low is not None and value <= low)
        if bad:
            relation = "> 0" if low is not None else ">= 0"
            raise ConfigError(f"expected {name} finite and {relation}, got {value!r}")
    d = np.asarray(pairs.d, dtype=float).reshape(-1)
    k = d.shape[0]
    G = np.asarray(pairs.G, dtype=float)
    normals = np.asarray(pairs.normals, dtype=float)
    if k == 0 and G.size == 0 and normals.size == 0:
        G, normals = np.zeros((0, n)), np.zeros((0, 3))
    if G.shape != (k, n) or normals.shape != (k, 3) or len(pairs.targets) != k:
        raise ConfigError(
            f"expected pairs with d (k,), G (k, {n}), normals (k, 3) and k target lists; got "
            f"d {d.shape}, G {np.shape(pairs.G)}, normals {np.shape(pairs.normals)}, "
            f"{len(pairs.targets)} target lists"
        )
    num_descriptors = m // rows_per_descriptor
    targets = []
    for targets_j in pairs.targets:
        checked = []
        for target in targets_j:
            l, sign = int(target[0]), int(target[1])
            if not 0 <= l < num_descriptors or sign not in (1, -1):
                raise ConfigError(
                    f"expected redirect targets (descriptor in [0, {num_descriptors}), sign +1 "
                    f"or -1), got {tuple(target)!r}"
                )
            checked.append((l, sign))
        targets.append(checked)
    return J_star, x_dot_ref, error, gains, d, G, normals, targets


def virtual_surface_velocity(
    J_star: ArrayLike,
    x_dot_ref: ArrayLike,
    error: ArrayLike,
    gains: ArrayLike,
    pairs: VirtualSurfacePairs,
    d_c: float,
    restoring_rate: float = 10.0,
    max_redirect_speed: float = 2.0,
    rows_per_descriptor: int = 3,
    min_redirect_effect: float = 1e-3,
    joint_weights: ArrayLike | None = None,
) -> VirtualSurfaceResult:
    """Virtual-surface CLIK, eq 24: :math:`\\dot q = J^* (\\dot x_r' + K' e)` (+ fallback;
    ``docs/method.md`` (M23)).

    .. math::

        \\dot x_r' = \\dot x_r + \\sum_j c_j u_j, \\qquad
        K' = \\mathrm{diag}(\\gamma) K, \\qquad
        \\dot q = J^* (\\dot x_r' + K' e) + \\delta,

    with the blend, targets, redirect speeds c and fallback :math:`\\delta` defined in
    the module docstring (steps 1-5).

    Args:
        J_star: Pseudo-inverse used by the controller, shape (n, m) (eq 8).
        x_dot_ref: Reference task velocity, shape (m,) [m/s, rad/s].
        error: Task error, shape (m,) [m, rad].
        gains: Diagonal of K, shape (m,) [1/s].
        pairs: The k near pairs (distances, gradients, normals, redirect targets).
        d_c: Critical distance :math:`d_c > 0` [m].
        restoring_rate: :math:`\\kappa \\ge 0`, rate at which a pair inside
            :math:`d_c/2` is pushed back out [1/s].
        max_redirect_speed: Cap on every :math:`c_j` [m/s].
        rows_per_descriptor: Task rows per descriptor, 3 or 6.
        min_redirect_effect: Smallest :math:`A_{jj}` for which pair j is served by
            redirection rather than the fallback [-].
        joint_weights: Diagonal of W, shape (n,), entries > 0, for the metric of the
            joint-space fallback (the hybrid passes its weighting matrix so the
            fallback, too, spares joints near their limits); None means W = I.

    Returns:
        A :class:`VirtualSurfaceResult`.

    Raises:
        ConfigError: On inconsistent shapes, bad targets or invalid parameters.
    """
    J_star, x_dot_ref, error, gains, d, G, normals, targets = _check_inputs(
        J_star,
        x_dot_ref,
        error,
        gains,
        pairs,
        d_c,
        restoring_rate,
        max_redirect_speed,
        rows_per_descriptor,
    )
    n, m = J_star.shape
    k = d.shape[0]
    r = rows_per_descriptor
    w = np.ones(n) if joint_weights is None else np.asarray(joint_weights, dtype=float)
    if w.shape != (n,) or not np.isfinite(w).all() or (w <= 0.0).any():
        raise ConfigError(f"expected joint_weights of shape ({n},), finite and > 0")
    s = smoothstep_blend(d, d_c) if k else np.zeros(0)  # (k,)
    active = s > 0.0  # (k,)
    if not active.any():
        return VirtualSurfaceResult(
            x_dot_ref_modified=x_dot_ref.copy(),
            gain_scale=np.ones(m),
            qdot=J_star @ (x_dot_ref + gains * error),
            active=active,
            blend=s,
            correction=np.zeros(k),
            used_fallback=np.zeros(k, dtype=bool),
        )

    # Step 2: eq 24's reduced gain K' = diag(gamma) K.
    gamma = descriptor_gain_scale(s, targets, m // r)  # (num_descriptors,)
    gain_scale = np.repeat(gamma, r)  # (m,)
    v = x_dot_ref + gain_scale * gains * error  # (m,) = v'

    # Step 3 (docs/method.md (M26)): target normal velocities and deficits of the active pairs.
    idx = np.flatnonzero(active)  # (ka,)
    G_act = G[idx]  # (ka, n)
    s_act = s[idx]
    v_n = G_act @ (J_star @ v)  # (ka,)
    target = (1.0 - s_act) * np.minimum(0.0, v_n) + s_act * restoring_rate * np.maximum(
        0.0, 0.5 * d_c - d[idx]
    )  # (ka,)
    b = target - v_n  # (ka,)

    # Step 4 (docs/method.md (M27)-(M28)): redirect directions u_j and speeds c_j.
    offset = 3 if r == 6 else 0
    U = np.zeros((m, idx.size))  # (m, ka) columns u_j
    for col, j in enumerate(idx):
        norm = float(np.linalg.norm(normals[j]))
        if not targets[j] or not norm > 0.0:
            continue
        n_hat = normals[j] / norm
        for l, sign in targets[j]:
            rows = slice(l * r + offset, l * r + offset + 3)
            U[rows, col] += sign * n_hat / len(targets[j])
    A = G_act @ (J_star @ U)  # (ka, ka) A_ij = g_i^T J* u_j
    servable = np.diag(A) > min_redirect_effect  # (ka,)
    c_act = np.zeros(idx.size)
    if (servable & (b > 0.0)).any():
        s_s, b_s = s_act[servable], b[servable]
        ks = b_s.size
        # y = c / sqrt(s): min sum c_j^2 / s_j becomes the least-distance min ||y||.
        A_y = _coupled(A[np.ix_(servable, servable)], s_s) * np.sqrt(s_s)  # (ks, ks)
        y = _least_distance(np.vstack([A_y, np.eye(ks)]), np.concatenate([b_s, np.zeros(ks)]))
        if y is None:
            needy = b_s > 0.0
            from scipy.optimize import nnls  # lazily, as above

            y = nnls(A_y[needy], b_s[needy])[0]
        c_act[servable] = np.clip(np.sqrt(s_s) * y, 0.0, max_redirect_speed)
    x_dot_ref_mod = x_dot_ref + U @ c_act  # (m,)
    qdot = J_star @ (x_dot_ref_mod + gain_scale * gains * error)  # (n,)

    # Step 5: joint-space fallback for what the redirect could not deliver.
    # Deficits with other pairs' redirect effects on pair i weighted by s_i (as in step 4).
    own = np.diag(A) * c_act  # (ka,)
    cross = A @ c_act - own  # (ka,)
    remaining = target - (v_n + own + s_act * cross)  # (ka,)
    fallback_act = remaining > _DEFICIT_TOLERANCE * (1.0 + np.abs(target))
    if fallback_act.any():
        qdot = qdot + _joint_correction(G_act, s_act, remaining, fallback_act, w)

    correction = np.zeros(k)
    correction[idx] = c_act
    used_fallback = np.zeros(k, dtype=bool)
    used_fallback[idx] = fallback_act
    return VirtualSurfaceResult(
        x_dot_ref_modified=x_dot_ref_mod,
        gain_scale=gain_scale,
        qdot=qdot,
        active=active,
        blend=s,
        correction=correction,
        used_fallback=used_fallback,
    )
