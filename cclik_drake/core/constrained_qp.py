"""The ``constrained_qp`` step: eq 7's task command solved as a small QP with the joint
limits, joint speeds and eq 24's normal-velocity condition as hard inequalities.

Beyond the paper (``docs/constrained_qp.md`` gives the derivation and every deviation;
``docs/method.md`` (M35) the summary):

.. math::

    \\min_{\\dot q}\\; \\tfrac12 \\lVert J \\dot q - v \\rVert^2
      + \\tfrac12 \\lambda^2 \\lVert \\dot q \\rVert^2
      + \\tfrac12 \\mu \\lVert \\dot q - \\dot q_{prev} \\rVert^2
      + \\tfrac12 \\mu_N \\lVert N (\\dot q - \\dot q_{prev}) \\rVert^2
      + \\tfrac12 \\beta \\lVert N (\\dot q - \\dot q_p) \\rVert^2,
    \\qquad v = \\dot x_r + K e, \\quad \\dot q_p = k_p (q_{nom} - q),
    \\quad N = \\varepsilon (J^T J + \\varepsilon I)^{-1}

subject to, for every joint ``i`` and every pair ``j`` closer than the influence
distance ``d_i``,

.. math::

    \\max(-\\dot q_{max,i},\\, -\\xi_J (q_i - q_{min,i})) \\le \\dot q_i
      \\le \\min(\\dot q_{max,i},\\, \\xi_J (q_{max,i} - q_i)),
    \\qquad
    \\nabla d_j^T \\dot q \\ge -\\xi_C (d_j - d_s).

The first is a joint-limit *velocity damper* (a joint may approach its limit no faster
than exponentially, at rate ``ξ_J``); the second is eq 24's condition on the normal
velocity of a pair (eq 13/14 gradient), written as an inequality with the same damper
shape (a pair approaches the safety distance ``d_s`` no faster than exponentially at
rate ``ξ_C``, and is pushed back out below it); beyond ``d_s`` the approach speed is also
at most the braking curve ``sqrt(2 a_C (d_j - d_s))`` (``collision_deceleration``).
``W`` of eqs 9-23 is not needed: the constraints act only when binding, so joints are
never slowed before their limits (eq 10's drawback) and no Δ rule is involved (eq 16's
flicker).

When the collision inequalities cannot all hold together with the joint bounds, they
become soft (the least violation in the QP's sense), so the step always has a solution.
"""

# No ``from __future__ import annotations``: pydrake's ``yaml_load_typed`` reads the
# field types of ConstrainedQpConfig at run time.

import math
from dataclasses import dataclass
from typing import NamedTuple

import daqp
import numpy as np
from numpy.typing import NDArray

from cclik_drake.core import kernels
from cclik_drake.exceptions import ConfigError

__all__ = [
    "ConstrainedQpConfig",
    "QpProblem",
    "QpStep",
    "build_qp",
    "build_qp_reference",
    "joint_velocity_bounds",
    "solve_qp",
]

_IDENTITY: dict[int, NDArray[np.float64]] = {}


def _eye(n: int) -> NDArray[np.float64]:
    """A cached read-only n × n identity (the right-hand side of the projector's solve)."""
    eye = _IDENTITY.get(n)
    if eye is None:
        eye = _IDENTITY[n] = np.eye(n)
        eye.setflags(write=False)
    return eye


# DAQP constraint type (``sense``) of a soft inequality (0 is an ordinary one).
_SOFT = 8


def _require(ok: bool, what: str, value: object) -> None:
    if not ok:
        raise ConfigError(f"expected constrained_qp.{what}, got {value!r}")


def _finite(x: object) -> bool:
    return isinstance(x, int | float) and not isinstance(x, bool) and math.isfinite(x)


@dataclass
class ConstrainedQpConfig:
    """Parameters of the ``constrained_qp`` step (see the module docstring)."""

    # Damping lambda of the joint velocity [m/rad]; like eq 8's damping it keeps the step
    # bounded at singularities (the QP's speed bounds do too, so it can be small: it also
    # pulls every direction towards zero velocity, i.e. lag).
    damping: float = 0.01
    # Weight mu of the change of joint velocity from the previous step, in every
    # direction [m²/rad²]: it smooths the output at a cost in lag along the tasks. 0 by
    # default: null_space_smoothing smooths without that lag (0.002 here and 0 there is
    # the step of the 2026-12-19 benchmark).
    smoothing: float = 0.0
    # Weight mu_N of the change of joint velocity in the directions the tasks leave
    # (nearly) free: mu_N ||N (q̇ - q̇_prev)||², with the posture term's projector N
    # [m²/rad²]. It damps the redundancy's switching (joint and collision bounds taking
    # turns) without lagging the tracked descriptors (docs/constrained_qp.md).
    null_space_smoothing: float = 0.002
    # Gain k_p of the posture velocity k_p (q_nom - q) [1/s]; q_nom is the controller's
    # initial (settled) pose.
    posture_gain: float = 3.0
    # Weight beta of the posture term, which acts only in the directions the tasks leave
    # (nearly) free: beta ||N (q̇ - k_p (q_nom - q))||² with the damped null-space
    # projector N = eps (JᵀJ + eps I)^-1 [m²/rad²]; 0 turns it off. N is only nearly 0 in
    # weakly constrained task directions (N = eps/(sigma² + eps)), so a large beta lets the
    # posture compete with the tracking there (docs/constrained_qp.md).
    posture_weight: float = 0.001
    # eps of N: directions of JᵀJ with eigenvalues well below it count as free [m²/rad²].
    null_space_threshold: float = 1e-5
    # Rate xi_J of the joint-limit velocity damper [1/s] (capped at 1/dt).
    joint_limit_rate: float = 50.0
    # Safety distance d_s every checked pair is kept beyond [m] (the linearisation and
    # the servos' lag eat into it; see docs/constrained_qp.md).
    safety_distance: float = 0.008
    # Pairs closer than this get a collision inequality [m]; farther ones could not bind
    # (their bound -collision_rate (d - d_s) is beyond any segment speed).
    influence_distance: float = 0.06
    # Rate xi_C of the collision velocity damper [1/s] (capped at 1/dt).
    collision_rate: float = 100.0
    # Largest deceleration a_C of a pair's approach the damper asks for [m/s²]: beyond
    # d_s the approach speed is also at most sqrt(2 a_C (d - d_s)), the speed from which
    # the pair can stop at d_s decelerating at a_C (a braking curve: a fast approach is
    # slowed early enough for servos to follow); inf turns it off.
    collision_deceleration: float = 20.0

    def validate(self) -> None:
        """Raise ConfigError naming the field when a value is out of range."""
        for name in ("damping", "smoothing", "null_space_smoothing", "posture_gain",
                     "posture_weight"):
            value = getattr(self, name)
            _require(_finite(value) and value >= 0, f"{name} >= 0", value)
        for name in ("joint_limit_rate", "collision_rate"):
            value = getattr(self, name)
            _require(_finite(value) and value > 0, f"{name} > 0 [1/s]", value)
        _require(not math.isnan(self.collision_deceleration)
                 and self.collision_deceleration > 0,
                 "collision_deceleration > 0 [m/s²] (inf: off)", self.collision_deceleration)
        _require(_finite(self.null_space_threshold) and self.null_space_threshold > 0,
                 "null_space_threshold > 0", self.null_space_threshold)
        _require(_finite(self.safety_distance) and self.safety_distance >= 0,
                 "safety_distance >= 0 [m]", self.safety_distance)
        _require(_finite(self.influence_distance)
                 and self.influence_distance > self.safety_distance,
                 "influence_distance > safety_distance [m]", self.influence_distance)


class QpProblem(NamedTuple):
    """``min ½ q̇ᵀHq̇ + fᵀq̇`` s.t. ``lower ≤ [q̇; A q̇] ≤ upper`` (DAQP's form: the first n
    entries of ``lower``/``upper`` bound ``q̇`` itself, the others the rows of ``A``)."""

    H: NDArray[np.float64]
    f: NDArray[np.float64]
    A: NDArray[np.float64]
    lower: NDArray[np.float64]
    upper: NDArray[np.float64]


class QpStep(NamedTuple):
    """Result of :func:`solve_qp`."""

    #: Joint velocity (n,).
    qdot: NDArray[np.float64]
    #: Whether the collision inequalities had to be softened (infeasible as hard).
    softened: bool
    #: Whether the solver failed and the step fell back to zero velocity.
    failed: bool


def joint_velocity_bounds(q: NDArray[np.float64], q_min: NDArray[np.float64],
                          q_max: NDArray[np.float64], qdot_max: NDArray[np.float64] | None,
                          rate: float) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """The joint-limit velocity damper intersected with the speed limit.

    ``max(−q̇_max, −ξ (q − q_min)) ≤ q̇ ≤ min(q̇_max, ξ (q_max − q))``; an infinite limit
    (an unbounded joint) gives no bound (``q`` is finite), and ``q`` outside its range
    gives a bound that moves it back. Where that is faster than ``q̇_max`` allows, the
    interval collapses to the speed limit nearest to it (never empty).
    """
    lower = rate * (q_min - q)
    upper = rate * (q_max - q)
    if qdot_max is not None:
        np.maximum(lower, -qdot_max, out=lower)
        np.minimum(upper, qdot_max, out=upper)
    np.maximum(upper, lower, out=upper)
    return lower, upper


# The kernel's "no speed limit" (qdot_max None).
_NO_SPEED_LIMIT = np.empty(0)


def build_qp(config: ConstrainedQpConfig, *, J: NDArray[np.float64], v: NDArray[np.float64],
             q: NDArray[np.float64], q_min: NDArray[np.float64], q_max: NDArray[np.float64],
             q_nominal: NDArray[np.float64], qdot_prev: NDArray[np.float64],
             qdot_max: NDArray[np.float64] | None, pair_distance: NDArray[np.float64],
             pair_gradient: NDArray[np.float64], dt: float) -> QpProblem:
    """The QP of the module docstring for one step (``docs/method.md`` (M35)):
    :func:`build_qp_reference`, computed by the compiled kernel when it is available
    (:mod:`cclik_drake.core.kernels`)."""
    if kernels.native is None:
        return build_qp_reference(
            config, J=J, v=v, q=q, q_min=q_min, q_max=q_max, q_nominal=q_nominal,
            qdot_prev=qdot_prev, qdot_max=qdot_max, pair_distance=pair_distance,
            pair_gradient=pair_gradient, dt=dt)
    ok, H, f, A, lower, upper = kernels.native.build_qp(
        J, v, q, q_min, q_max, q_nominal, qdot_prev,
        _NO_SPEED_LIMIT if qdot_max is None else qdot_max, pair_distance, pair_gradient,
        config.damping, config.smoothing, config.null_space_smoothing, config.posture_gain,
        config.posture_weight,
        config.null_space_threshold, config.joint_limit_rate, config.safety_distance,
        config.influence_distance, config.collision_rate, config.collision_deceleration, dt)
    if not ok:  # JᵀJ + ε I is positive definite; this guards against NaN input
        raise np.linalg.LinAlgError("JᵀJ + eps I not positive definite")
    return QpProblem(H=H, f=f, A=A, lower=lower, upper=upper)


def build_qp_reference(config: ConstrainedQpConfig, *, J: NDArray[np.float64],
                       v: NDArray[np.float64], q: NDArray[np.float64],
                       q_min: NDArray[np.float64], q_max: NDArray[np.float64],
                       q_nominal: NDArray[np.float64], qdot_prev: NDArray[np.float64],
                       qdot_max: NDArray[np.float64] | None,
                       pair_distance: NDArray[np.float64],
                       pair_gradient: NDArray[np.float64], dt: float) -> QpProblem:
    """The QP of the module docstring for one step, in numpy (the reference;
    ``docs/method.md`` (M35)).

    Args:
        config: Validated parameters.
        J: (m, n) task Jacobian.
        v: (m,) task command ``ẋ_r + K e`` of eq 7.
        q, q_min, q_max: (n,) joint positions and limits (±inf for an unbounded joint).
        q_nominal: (n,) posture the regularisation pulls towards.
        qdot_prev: (n,) joint velocity of the previous step.
        qdot_max: (n,) joint speed limits, or None.
        pair_distance: (k,) signed distances of the candidate pairs [m]; those below the
            influence distance are constrained.
        pair_gradient: (k, n) their gradients ``∂d/∂q`` (eq 13/14).
        dt: Controller period [s] (caps both damper rates at 1/dt).
    """
    n = q.shape[0]
    lam2 = config.damping * config.damping
    mu = config.smoothing
    H = J.T @ J
    # f = -(Jᵀ v + μ q̇_prev + β N² q̇_p)
    f = -(J.T @ v)
    f -= mu * qdot_prev
    beta = config.posture_weight
    mu_null = config.null_space_smoothing
    if beta > 0 or mu_null > 0:
        eps = config.null_space_threshold
        shifted = H.copy()
        shifted.flat[::n + 1] += eps
        # Imported here: scipy.linalg costs ~0.5 s to import, and the compiled path never
        # needs it.
        from scipy.linalg.lapack import dpotrf, dpotrs

        factor, info = dpotrf(shifted)
        if info != 0:  # JᵀJ + ε I is positive definite; this guards against NaN input
            raise np.linalg.LinAlgError(f"JᵀJ + eps I not positive definite (info {info})")
        N = eps * dpotrs(factor, _eye(n))[0]  # damped null-space projector (symmetric)
        N2 = N @ N
        f -= N2 @ (beta * config.posture_gain * (q_nominal - q) + mu_null * qdot_prev)
        H += (beta + mu_null) * N2
    H.flat[::n + 1] += lam2 + mu
    cap = 1.0 / dt if dt > 0 else math.inf
    lower, upper = joint_velocity_bounds(q, q_min, q_max, qdot_max,
                                         min(config.joint_limit_rate, cap))
    near = pair_distance < config.influence_distance
    if near.all():
        A, d = pair_gradient, pair_distance
    else:
        A, d = pair_gradient[near], pair_distance[near]
    k = d.shape[0]
    if k:
        gap = d - config.safety_distance
        b = (-min(config.collision_rate, cap)) * gap
        if math.isfinite(config.collision_deceleration):
            braking = -np.sqrt(2.0 * config.collision_deceleration * np.maximum(gap, 0.0))
            b = np.where(gap > 0, np.maximum(b, braking), b)
        lower = np.concatenate([lower, b])
        upper = np.concatenate([upper, np.full(k, math.inf)])
    return QpProblem(H=H, f=f, A=A.reshape(k, n), lower=lower, upper=upper)


def solve_qp(problem: QpProblem) -> QpStep:
    """Solve a :class:`QpProblem` with DAQP (dual active set, dense).

    The collision rows are hard first; if DAQP reports the problem infeasible they are
    solved again as soft constraints (DAQP's least violation). A solver failure gives zero
    velocity (``failed``).
    """
    H, f, A, lower, upper = problem
    x, _, exitflag, _ = daqp.solve(H, f, A, upper, lower)
    if exitflag >= 1:
        return QpStep(qdot=x, softened=False, failed=False)
    n = f.shape[0]
    k = A.shape[0]
    if k:
        sense = np.zeros(n + k, dtype=np.int32)
        sense[n:] = _SOFT
        x, _, exitflag, _ = daqp.solve(H, f, A, upper, lower, sense)
        if exitflag >= 1:
            return QpStep(qdot=x, softened=True, failed=False)
    return QpStep(qdot=np.zeros(n), softened=k > 0, failed=True)
