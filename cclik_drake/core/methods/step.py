"""``clik_step``: one stateless step of the configured method, guarded to stay finite."""

import logging
import math

import numpy as np

from cclik_drake.core.methods.base import (
    EMPTY_HISTORY,
    StepHistory,
    StepInput,
    StepResult,
    check_input,
)
from cclik_drake.core.methods.config import MethodSpec, method_params
from cclik_drake.core.methods.registry import get_method

__all__ = ["clik_step"]

_logger = logging.getLogger("cclik_drake.core.methods")


def _zero_result(x: StepInput, history: StepHistory | None, damping: float) -> StepResult:
    J = np.asarray(x.J, dtype=float)
    m, n = J.shape
    x_dot_ref = np.asarray(x.x_dot_ref, dtype=float)
    x_dot_ref = np.where(np.isfinite(x_dot_ref), x_dot_ref, 0.0)
    return StepResult(
        qdot=np.zeros(n),
        w=np.ones(n),
        history=EMPTY_HISTORY if history is None else history,
        x_dot_ref_used=x_dot_ref,
        gain_scale=np.ones(m),
        vs_active=np.zeros(len(x.pair_keys), dtype=bool),
        fallback_used=False,
        damping=damping if math.isfinite(damping) else 0.0,
    )


def clik_step(
    config: MethodSpec, inp: StepInput, history: StepHistory | None = None, *,
    config_validated: bool = False,
) -> StepResult:
    """One stateless step of the configured method (eqs 7-8, 10, 16, 21-24).

    .. math::

        \\dot q =
        \\begin{cases}
            J^*_{W=I} (\\dot x_r + K e) & \\text{clik (eqs 7-8)}\\\\
            J^*_W (\\dot x_r + K e) & \\text{weighting, W from eqs 10, 16, 21-23}\\\\
            J^+ v + (I - J^+ J)(-k \\nabla P_{total}) & \\text{gradient projection}\\\\
            J^*_{W=I} (\\dot x_r' + K' e) + \\delta & \\text{virtual surface (eq 24)}\\\\
            J^*_W (\\dot x_r' + K' e) + \\delta & \\text{hybrid (eq 24, weighted)}
        \\end{cases}

    The method registered as ``config.name`` computes the step, with its own config
    (:func:`~cclik_drake.core.methods.config.method_params`)
    (:meth:`~cclik_drake.core.methods.base.Method.solve`) and then applies its
    joint-velocity limit (:meth:`~cclik_drake.core.methods.base.Method.limit_velocity`).
    The Delta rules of eqs 10 and 16 compare with ``history``; the per-pair history is
    keyed by ``inp.pair_keys``, so a pair keeps its own history when others appear,
    vanish or change order, and a pair absent from the previous step has none
    (weighted). Pairs absent this step are dropped from the returned history. The
    damping follows :func:`~cclik_drake.core.pseudo_inverse.damping_schedule` (constant
    unless ``config.clik.max_damping > 0``).

    The output is always finite: non-finite inputs or intermediates give a zero
    ``qdot`` (and the unchanged history) with a logged warning.

    Args:
        config: Method and parameters (either form of ``clik.method``); validated here.
        inp: The step's inputs (shapes validated here).
        history: The previous step's ``result.history``, or None on the first step.
        config_validated: True skips ``config.validate()`` when the caller has validated
            this (unchanged) config already, e.g. a controller at construction; it runs
            at the control rate, where re-validating every field each step is waste.

    Returns:
        A :class:`StepResult`.

    Raises:
        ConfigError: On an invalid config or inconsistent input shapes.
    """
    if not config_validated:
        config.validate()
    params = method_params(config)
    method = get_method(params.name)
    x = check_input(inp)
    history = EMPTY_HISTORY if history is None else history
    lam0 = float(params.clik.damping)
    values = (x.q, x.J.ravel(), x.x_dot_ref, x.error, x.gains, x.d, x.G.ravel(),
              x.normals.ravel())
    if not np.isfinite(np.concatenate(values)).all():
        _logger.warning("clik_step: non-finite input; commanding zero joint velocity")
        return _zero_result(inp, history, lam0)
    try:
        with np.errstate(all="ignore"):
            result = method.solve(params, x, inp, history)
            result = method.limit_velocity(params, x, inp, result)
    except (np.linalg.LinAlgError, FloatingPointError, RuntimeError) as err:
        _logger.warning(
            "clik_step: %s failed (%s); commanding zero joint velocity", params.name, err
        )
        return _zero_result(inp, history, lam0)
    finite = (result.qdot, result.w, result.x_dot_ref_used, result.gain_scale)
    if not np.isfinite(np.concatenate(finite)).all() or not math.isfinite(result.damping):
        _logger.warning(
            "clik_step: non-finite %s result; commanding zero joint velocity", params.name
        )
        return _zero_result(inp, history, lam0)
    return result
