"""The compiled per-step kernels (``_kernels.cpp``, built by ``pip install``), if present.

They compute what numpy functions of this package compute, faster on the small matrices
of one controller step: the forward kinematics, the descriptor and witness-point Jacobians
from the joint axes and the distance gradients (:mod:`cclik_drake.core.joint_axes`, used
by ``RobotKinematics.evaluate``; ``docs/method.md`` (M2)-(M3), (M14)) and the
``constrained_qp`` problem (:func:`cclik_drake.core.constrained_qp.build_qp`, (M35)), and
the whole controller update of ``constrained_qp`` and of the paper's ``hybrid``,
``weighting``, ``virtual_surface`` and ``clik`` (``QpControllerStep``,
``PaperControllerStep``; ``ConstrainedClik`` says which configs keep numpy). The numpy
code stays the reference: the tests compare the two, and it runs wherever the kernels are
missing (no C++ compiler at install) or turned off with ``CCLIK_DRAKE_PURE_PYTHON=1``.
"""

from __future__ import annotations

import os
from types import ModuleType

__all__ = ["available", "native"]


def _load() -> ModuleType | None:
    if os.environ.get("CCLIK_DRAKE_PURE_PYTHON", "").strip() not in ("", "0"):
        return None
    try:
        from cclik_drake.core import _kernels
    except ImportError:
        return None
    return _kernels


#: The compiled module, or None (numpy reference only).
native: ModuleType | None = _load()
#: Whether the compiled kernels are in use.
available: bool = native is not None
