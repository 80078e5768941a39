"""What every method shares: the step's input and output, the shared CLIK parameters and
the :class:`Method` interface a method module implements (``docs/method.md``)."""

# No ``from __future__ import annotations`` here: pydrake's ``yaml_load_typed`` reads
# ``dataclasses.fields(...).type`` directly and needs real types, not strings.

import dataclasses
import math
from collections.abc import Hashable, Sequence
from dataclasses import dataclass, field
from typing import Any, ClassVar, NamedTuple

import numpy as np
from numpy.typing import NDArray

from cclik_drake.core.clik import (
    limit_joint_velocity,
    saturate_joint_velocity,
    stack_task_command,
)
from cclik_drake.core.pseudo_inverse import damping_schedule, solve_weighted_damped
from cclik_drake.exceptions import ConfigError

__all__ = [
    "EMPTY_HISTORY",
    "CheckedInput",
    "ClikConfig",
    "Method",
    "MethodParams",
    "StepHistory",
    "StepInput",
    "StepResult",
    "check_input",
    "damping",
    "finite",
    "require",
    "scale_uniformly",
    "unredirected",
    "weighted_step",
]


def require(ok: bool, what: str, value: object) -> None:
    """Raises ConfigError ``expected {what}, got {value!r}`` unless ``ok``."""
    if not ok:
        raise ConfigError(f"expected {what}, got {value!r}")


def finite(x: float) -> bool:
    """Whether ``x`` is a finite int or float (not a bool)."""
    return isinstance(x, int | float) and not isinstance(x, bool) and math.isfinite(x)


@dataclass
class ClikConfig:
    """Parameters of the CLIK core shared by every method (eqs 7-8)."""

    # Damping lambda of eq 8 [m/rad for position rows; same units as the singular values
    # of J W^-1/2].
    damping: float = 0.05
    # Default per-descriptor feedback gain K_k of eq 7, expanded by the caller into
    # StepInput.gains [1/s].
    gains: float = 20.0
    # Extra damping at a singularity for the variable-damping schedule; 0 turns it off
    # [same units as damping].
    max_damping: float = 0.0
    # Smallest singular value of J W^-1/2 below which the extra damping starts
    # [same units as damping].
    singular_threshold: float = 0.05

    def validate(self) -> None:
        """Raises ConfigError when a field is out of range."""
        require(finite(self.damping) and self.damping >= 0, "clik.damping >= 0", self.damping)
        require(finite(self.gains) and self.gains >= 0, "clik.gains >= 0 [1/s]", self.gains)
        require(
            finite(self.max_damping) and self.max_damping >= 0,
            "clik.max_damping >= 0",
            self.max_damping,
        )
        require(
            finite(self.singular_threshold) and self.singular_threshold > 0,
            "clik.singular_threshold > 0",
            self.singular_threshold,
        )


@dataclass
class MethodParams:
    """Base of every method's own config (its YAML tag is the class name).

    It holds what every method shares, :class:`ClikConfig` (damping and default gains);
    a method's subclass adds the method's own fields. :meth:`validate` checks every
    field that is a config with a ``validate()``; a subclass with scalar fields extends it.
    """

    #: The method name this class is registered under (set by the registry; "" until then).
    registered_name: ClassVar[str] = ""

    # Damping and default gains of eqs 7-8 (all methods).
    clik: ClikConfig = field(default_factory=ClikConfig)

    @property
    def name(self) -> str:
        """The registered method name of this config class (``clik.method.name``)."""
        if not type(self).registered_name:
            raise ConfigError(f"the config class {type(self).__name__} belongs to no "
                              f"registered method")
        return type(self).registered_name

    @name.setter
    def name(self, value: str) -> None:
        raise ConfigError(
            f"cannot rename a !{type(self).__name__} config to {value!r}; choose another "
            f"method with select_method(config, {value!r}) (or --set clik.method.name=...)")

    def validate(self) -> None:
        """Raises ConfigError when a field is invalid."""
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            if isinstance(f.type, type) and dataclasses.is_dataclass(f.type):
                if not isinstance(value, f.type):
                    raise ConfigError(f"expected a {f.type.__name__} for {f.name}, got "
                                      f"{type(value).__name__}")
                value.validate()


class StepInput(NamedTuple):
    """Everything one control step needs (m task rows, n joints, k near pairs)."""

    #: Joint positions, shape (n,) [rad].
    q: NDArray[np.float64]
    #: Lower joint limits, shape (n,) [rad] (-inf allowed).
    q_min: NDArray[np.float64]
    #: Upper joint limits, shape (n,) [rad] (inf allowed).
    q_max: NDArray[np.float64]
    #: Task Jacobian, shape (m, n).
    J: NDArray[np.float64]
    #: Reference task velocity, shape (m,) [m/s, rad/s].
    x_dot_ref: NDArray[np.float64]
    #: Task error, shape (m,) [m, rad].
    error: NDArray[np.float64]
    #: Diagonal of K, shape (m,) [1/s].
    gains: NDArray[np.float64]
    #: Stable identities of the k pairs within the influence distance.
    pair_keys: tuple[Hashable, ...]
    #: Signed distances, shape (k,) [m].
    pair_distance: NDArray[np.float64]
    #: Distance gradients d(d_j)/dq, shape (k, n) [m/rad].
    pair_gradient: NDArray[np.float64]
    #: Unit normals from B to A, shape (k, 3).
    pair_normal: NDArray[np.float64]
    #: Redirect targets of each pair: lists of (descriptor index, sign +1 A / -1 B).
    pair_targets: Sequence[Sequence[tuple[int, int]]]
    #: N_c of eqs 21 and 23: every pair checked for collision (>= k).
    num_checked_pairs: int
    #: Control period [s] (caps the virtual surface's restoring rate at 1/dt).
    dt: float
    #: Task rows per descriptor, 3 (positions) or 6 ([omega; p] per eq 2).
    rows_per_descriptor: int = 3
    #: Joint speed limits, shape (n,) [rad/s or m/s] (inf = unlimited), or None (no limit);
    #: see :meth:`Method.limit_velocity`.
    qdot_max: NDArray[np.float64] | None = None
    #: Posture the constrained_qp regularisation pulls towards, shape (n,); None: q.
    q_nominal: NDArray[np.float64] | None = None
    #: Joint velocity of the previous step (constrained_qp smoothing), shape (n,); None: 0.
    qdot_prev: NDArray[np.float64] | None = None


class StepHistory(NamedTuple):
    """What the Delta rules of eqs 10 and 16 remember between steps (``docs/method.md`` (M12))."""

    #: |dH/dq| of the previous step, shape (n,), or None (first step).
    prev_abs_grad_H: NDArray[np.float64] | None
    #: |dP_j/dq| of the previous step, shape (n,), keyed by the pair's stable identity.
    prev_abs_grad_P: dict[Hashable, NDArray[np.float64]]


class StepResult(NamedTuple):
    """Output of :func:`~cclik_drake.core.methods.clik_step` (always finite)."""

    #: Joint velocity, shape (n,) [rad/s].
    qdot: NDArray[np.float64]
    #: Diagonal of the W used, shape (n,) (ones for unweighted methods) [-].
    w: NDArray[np.float64]
    #: History to pass to the next step.
    history: StepHistory
    #: Reference task velocity actually used (redirected by the virtual surface),
    #: shape (m,) [m/s, rad/s].
    x_dot_ref_used: NDArray[np.float64]
    #: Per-row factor of K (eq 24's K'), shape (m,) (ones without virtual surface).
    gain_scale: NDArray[np.float64]
    #: Pairs inside the virtual surface's critical distance, shape (k,).
    vs_active: NDArray[np.bool_]
    #: Whether the virtual surface needed its joint-space fallback this step.
    fallback_used: bool
    #: Damping lambda used in eq 8.
    damping: float


EMPTY_HISTORY = StepHistory(prev_abs_grad_H=None, prev_abs_grad_P={})
"""The history of a first step (and of every method without a Delta rule)."""


class CheckedInput(NamedTuple):
    """A :class:`StepInput` with validated shapes, as float arrays."""

    q: NDArray[np.float64]
    q_min: NDArray[np.float64]
    q_max: NDArray[np.float64]
    J: NDArray[np.float64]
    x_dot_ref: NDArray[np.float64]
    error: NDArray[np.float64]
    gains: NDArray[np.float64]
    keys: tuple[Hashable, ...]
    d: NDArray[np.float64]
    G: NDArray[np.float64]
    normals: NDArray[np.float64]
    targets: list[list[tuple[int, int]]]


def check_input(inp: StepInput) -> CheckedInput:
    """Validates shapes of a StepInput (ConfigError) and converts to arrays."""
    J = np.asarray(inp.J, dtype=float)
    if J.ndim != 2:
        raise ConfigError(f"expected StepInput.J of shape (m, n), got {J.shape}")
    m, n = J.shape
    arrays = {}
    for name, size in (("q", n), ("q_min", n), ("q_max", n)):
        arrays[name] = np.asarray(getattr(inp, name), dtype=float)
        if arrays[name].shape != (size,):
            raise ConfigError(
                f"expected StepInput.{name} of shape ({size},), got {arrays[name].shape}"
            )
    for name in ("x_dot_ref", "error", "gains"):
        arrays[name] = np.asarray(getattr(inp, name), dtype=float)
        if arrays[name].shape != (m,):
            raise ConfigError(
                f"expected StepInput.{name} of shape ({m},), got {arrays[name].shape}"
            )
    keys = tuple(inp.pair_keys)
    k = len(keys)
    if len(set(keys)) != k:
        raise ConfigError("expected unique StepInput.pair_keys (one stable identity per pair)")
    d = np.asarray(inp.pair_distance, dtype=float).reshape(-1)
    G = np.asarray(inp.pair_gradient, dtype=float)
    normals = np.asarray(inp.pair_normal, dtype=float)
    if k == 0:
        G = G.reshape(0, n) if G.size == 0 else G
        normals = normals.reshape(0, 3) if normals.size == 0 else normals
    targets = [list(t) for t in inp.pair_targets]
    if d.shape != (k,) or G.shape != (k, n) or normals.shape != (k, 3) or len(targets) != k:
        raise ConfigError(
            f"expected {k} pairs (one per key): pair_distance ({k},), pair_gradient ({k}, {n}), "
            f"pair_normal ({k}, 3), {k} target lists; got {d.shape}, {G.shape}, "
            f"{normals.shape}, {len(targets)}"
        )
    if not (isinstance(inp.num_checked_pairs, int | np.integer) and inp.num_checked_pairs >= k):
        raise ConfigError(
            f"expected StepInput.num_checked_pairs an integer >= {k} (the given pairs), got "
            f"{inp.num_checked_pairs!r}"
        )
    require(finite(float(inp.dt)) and inp.dt >= 0, "StepInput.dt >= 0 [s]", inp.dt)
    return CheckedInput(
        q=arrays["q"],
        q_min=arrays["q_min"],
        q_max=arrays["q_max"],
        J=J,
        x_dot_ref=arrays["x_dot_ref"],
        error=arrays["error"],
        gains=arrays["gains"],
        keys=keys,
        d=d,
        G=G,
        normals=normals,
        targets=targets,
    )


def unredirected(x: CheckedInput) -> dict[str, Any]:
    """The :class:`StepResult` fields of a step without virtual surface."""
    m = x.J.shape[0]
    return {
        "x_dot_ref_used": x.x_dot_ref.copy(),
        "gain_scale": np.ones(m),
        "vs_active": np.zeros(len(x.keys), dtype=bool),
        "fallback_used": False,
    }


class Method:
    """One CLIK method: its step, its influence distance and its velocity-limit policy.

    A method module subclasses this, sets :attr:`name` and, if the method has parameters,
    :attr:`config_class` (a :class:`MethodParams` dataclass of its own), implements
    :meth:`solve`, and registers an instance with
    :func:`~cclik_drake.core.methods.register_method`. Every hook gets the method's own
    config. :meth:`solve` and :meth:`limit_velocity` are called by ``clik_step`` inside
    its finiteness guard, so they may assume finite inputs and need not catch
    ``LinAlgError``.
    """

    #: The ``clik.method.name`` that selects this method.
    name: ClassVar[str] = ""
    #: This method's own config dataclass (a :class:`MethodParams`; its class name is the
    #: YAML tag). None: the registry makes an empty one, named after :attr:`name`.
    config_class: ClassVar[type[MethodParams] | None] = None
    #: Whether the controller runs its dedicated QP update (``ConstrainedClik._update_qp``:
    #: warm state q̇_prev, no Delta-rule history, no weights) instead of the generic
    #: ``clik_step`` update (which keeps the history of eqs 10 and 16 as discrete state).
    qp_update: ClassVar[bool] = False

    def influence_distance(self, config: MethodParams) -> float:
        """Distance below which a pair enters the method's constraint terms [m]
        (``-inf``: none does; the controller then computes no pair Jacobian)."""
        return -math.inf

    def solve(self, config: MethodParams, x: CheckedInput, inp: StepInput,
              history: StepHistory) -> StepResult:
        """One step before the joint-velocity limit (see ``clik_step``)."""
        raise NotImplementedError

    def guard_distance(self, config: MethodParams) -> float | None:
        """Distance d_c inside which the saturated velocity must not let a pair approach
        faster than the uniformly scaled one does (None: no such guard)."""
        return None

    def limit_velocity(self, config: MethodParams, x: CheckedInput, inp: StepInput,
                       result: StepResult) -> StepResult:
        """Joint-velocity limits (not in the paper) that keep the constraint guarantees
        (``docs/method.md`` (M33)).

        The default: the over-limit joints are saturated and the task is re-solved with
        the others (:func:`~cclik_drake.core.clik.saturate_joint_velocity`, same W and
        λ, with the task command the method used, including the virtual surface's
        redirected reference and reduced gains). If the saturated velocity would let a
        pair below :meth:`guard_distance` approach faster than the uniformly scaled
        solution does, the uniformly scaled one
        (:func:`~cclik_drake.core.clik.limit_joint_velocity`, which preserves every
        pair's sign of approach) is used instead; it is also used when the virtual
        surface's joint-space fallback was needed.
        """
        if inp.qdot_max is None:
            return result
        qdot_max = np.asarray(inp.qdot_max, dtype=float)
        if (np.abs(result.qdot) <= qdot_max).all():
            return result
        uniform, _ = limit_joint_velocity(result.qdot, qdot_max)
        if result.fallback_used:
            return result._replace(qdot=uniform)
        v = result.x_dot_ref_used + result.gain_scale * x.gains * x.error  # (m,)
        saturated, _ = saturate_joint_velocity(x.J, result.w, result.damping, v, result.qdot,
                                               qdot_max)
        d_c = self.guard_distance(config)
        if d_c is not None and x.d.size:
            G = x.G[x.d < d_c]  # (k_active, n)
            if G.size and (G @ saturated < np.minimum(0.0, G @ uniform) - 1e-12).any():
                return result._replace(qdot=uniform)
        return result._replace(qdot=saturated)


def scale_uniformly(inp: StepInput, result: StepResult) -> StepResult:
    """The uniform joint-velocity limit alone (direction kept)."""
    if inp.qdot_max is None:
        return result
    qdot_max = np.asarray(inp.qdot_max, dtype=float)
    if (np.abs(result.qdot) <= qdot_max).all():
        return result
    uniform, _ = limit_joint_velocity(result.qdot, qdot_max)
    return result._replace(qdot=uniform)


def damping(shared: ClikConfig, x: CheckedInput, w: NDArray[np.float64]) -> float:
    """λ of eq 8 from the variable-damping schedule (constant unless max_damping > 0)."""
    return damping_schedule(
        x.J,
        w,
        damping=shared.damping,
        max_damping=shared.max_damping,
        singular_threshold=shared.singular_threshold,
    )


def weighted_step(x: CheckedInput, w: NDArray[np.float64], lam: float,
                  history: StepHistory) -> StepResult:
    """Eq 7 with eq 8's J*_W: q̇ = J*_W (ẋ_r + K e)."""
    v = stack_task_command(x.x_dot_ref, x.error, x.gains)  # (m,)
    qdot = solve_weighted_damped(x.J, w, lam, v)
    return StepResult(qdot=qdot, w=w, history=history, damping=lam, **unredirected(x))
