"""Method ``clik``: the unconstrained CLIK of eqs 7-8 with W = I (the paper's baseline;
``docs/method.md`` (M21))."""

# No ``from __future__ import annotations`` here: pydrake's ``yaml_load_typed`` reads
# ``dataclasses.fields(...).type`` directly and needs real types, not strings.

from dataclasses import dataclass

import numpy as np

from cclik_drake.core.methods.base import (
    EMPTY_HISTORY,
    CheckedInput,
    Method,
    MethodParams,
    StepHistory,
    StepInput,
    StepResult,
    damping,
    weighted_step,
)

__all__ = ["Clik", "ClikMethod"]


@dataclass
class ClikMethod(MethodParams):
    """Method ``clik``'s config: the shared CLIK parameters alone (YAML ``!ClikMethod``)."""


class Clik(Method):
    """q̇ = J*_{W=I} (ẋ_r + K e) (eqs 7-8); no pair takes part."""

    name = "clik"
    config_class = ClikMethod

    def solve(self, config: ClikMethod, x: CheckedInput, inp: StepInput,
              history: StepHistory) -> StepResult:
        """Eq 7 with the damped pseudo-inverse of eq 8."""
        w = np.ones(x.J.shape[1])
        return weighted_step(x, w, damping(config.clik, x, w), EMPTY_HISTORY)
