"""Method ``constrained_qp`` (the default; beyond the paper): eq 7 as a QP with joint
limits, joint speeds and eq 24's normal velocity as inequalities
(``cclik_drake.core.constrained_qp``; ``docs/constrained_qp.md``, ``docs/method.md`` (M35))."""

# No ``from __future__ import annotations`` here: pydrake's ``yaml_load_typed`` reads
# ``dataclasses.fields(...).type`` directly and needs real types, not strings.

from dataclasses import dataclass, field

import numpy as np

from cclik_drake.core.clik import stack_task_command
from cclik_drake.core.constrained_qp import ConstrainedQpConfig, build_qp, solve_qp
from cclik_drake.core.methods.base import (
    EMPTY_HISTORY,
    CheckedInput,
    Method,
    MethodParams,
    StepHistory,
    StepInput,
    StepResult,
    unredirected,
)

__all__ = ["ConstrainedQp", "ConstrainedQpMethod"]


@dataclass
class ConstrainedQpMethod(MethodParams):
    """Method ``constrained_qp``'s config (YAML ``!ConstrainedQpMethod``); K is
    ``clik.gains``."""

    # The QP step.
    constrained_qp: ConstrainedQpConfig = field(default_factory=ConstrainedQpConfig)


class ConstrainedQp(Method):
    """The QP step; the controller runs it in its own update (``qp_update``)."""

    name = "constrained_qp"
    config_class = ConstrainedQpMethod
    qp_update = True

    def influence_distance(self, config: ConstrainedQpMethod) -> float:
        """Pairs beyond ``constrained_qp.influence_distance`` get no constraint row."""
        return config.constrained_qp.influence_distance

    def solve(self, config: ConstrainedQpMethod, x: CheckedInput, inp: StepInput,
              history: StepHistory) -> StepResult:
        """Builds and solves the QP (it uses ``clik.gains`` for K through ``inp.gains``)."""
        n = x.J.shape[1]
        v = stack_task_command(x.x_dot_ref, x.error, x.gains)  # (m,)
        problem = build_qp(
            config.constrained_qp, J=x.J, v=v, q=x.q, q_min=x.q_min, q_max=x.q_max,
            q_nominal=x.q if inp.q_nominal is None else np.asarray(inp.q_nominal, float),
            qdot_prev=np.zeros(n) if inp.qdot_prev is None else np.asarray(inp.qdot_prev,
                                                                           float),
            qdot_max=None if inp.qdot_max is None else np.asarray(inp.qdot_max, float),
            pair_distance=x.d, pair_gradient=x.G, dt=float(inp.dt))
        step = solve_qp(problem)
        return StepResult(qdot=step.qdot, w=np.ones(n), history=EMPTY_HISTORY,
                          damping=config.constrained_qp.damping,
                          **{**unredirected(x), "fallback_used": step.failed})

    def limit_velocity(self, config: ConstrainedQpMethod, x: CheckedInput, inp: StepInput,
                       result: StepResult) -> StepResult:
        """Nothing to do: the QP's bounds hold the limit already."""
        return result
