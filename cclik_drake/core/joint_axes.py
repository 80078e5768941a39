"""Translational Jacobians of points from the joint axes of a tree of 1-DOF joints (eq 4).

For a point ``p`` on body ``b`` and a joint ``j`` on the path from the world to ``b``,
column ``j`` of the point's translational Jacobian (with respect to the joint rates) is

.. math::

    J_{:,j} = \\begin{cases}
        \\hat a_j \\times (p - o_j) & \\text{revolute joint: axis } \\hat a_j
            \\text{ through } o_j\\\\
        \\hat a_j & \\text{prismatic joint}
    \\end{cases}

and zero for every joint not on that path (the geometric Jacobian). Given the world
poses of the bodies (one forward-kinematics pass), this gives the Jacobians of every
descriptor and witness point at once, instead of one Drake call per point or body
(``docs/method.md`` (M3); the compiled ``world_kinematics`` mirrors it).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numpy.typing import NDArray

__all__ = [
    "JointAxes",
    "WorldAxes",
    "joint_axes_in_world",
    "local_vectors",
    "point_jacobians",
    "world_axes",
]


# _SKEW_T[c, 3 l + i] = [e_c]_x[i, l]: (a @ _SKEW_T)[3 l + i] = ([a]_x)[i, l].
_SKEW_T = np.zeros((3, 9))
for _c, _i, _l in ((0, 2, 1), (1, 0, 2), (2, 1, 0)):
    # For each cyclic (i, l, c) = (x, y, z) ...: [a]_x[i, l] = -a_c and [a]_x[l, i] = a_c.
    _SKEW_T[_c, 3 * _l + _i] = 1.0
    _SKEW_T[_c, 3 * _i + _l] = -1.0


class JointAxes(NamedTuple):
    """The 1-DOF joints of a tree, one per velocity index (fixed data).

    Attributes:
        slot: (nv,) index of each joint's child body among the body poses.
        axis_B: (nv, 3) the joint axis in the child body's frame (unit).
        origin_B: (nv, 3) a point on the axis in the child body's frame [m].
        prismatic: (nv,) True for a prismatic joint, False for a revolute one.
        support: (num_bodies, nv) 1.0 where joint ``j`` moves body ``b`` (lies on the
            path from the world to it), else 0.0.
    """

    slot: NDArray[np.int_]
    axis_B: NDArray[np.float64]
    origin_B: NDArray[np.float64]
    prismatic: NDArray[np.bool_]
    support: NDArray[np.float64]


class WorldAxes(NamedTuple):
    """The joint axes at one configuration, arranged for :func:`point_jacobians`.

    Attributes:
        skew_T: (3, 3 nv) with ``(p @ skew_T)[3 j + i] = (â_j × p)_i`` for revolute
            joints (zero columns for prismatic ones).
        offset: (3 nv,) ``−â_j × o_j`` for revolute joints, ``â_j`` for prismatic ones.
        support3: (num_bodies, 3 nv) ``support`` with each column repeated 3 times.
    """

    skew_T: NDArray[np.float64]
    offset: NDArray[np.float64]
    support3: NDArray[np.float64]


def local_vectors(axes: JointAxes) -> tuple[NDArray[np.float64], NDArray[np.int_]]:
    """Homogeneous body-frame vectors (2 nv, 4) of the axes (w = 0) and axis points
    (w = 1), and the body of each row: ``X_WB[body] @ row`` gives them in world."""
    nv = axes.slot.shape[0]
    local = np.zeros((2 * nv, 4))
    local[:nv, :3] = axes.axis_B
    local[nv:, :3] = axes.origin_B
    local[nv:, 3] = 1.0
    return local, np.concatenate([axes.slot, axes.slot])


def world_axes(axes: JointAxes, a_W: NDArray[np.float64], o_W: NDArray[np.float64],
               support3: NDArray[np.float64] | None = None) -> WorldAxes:
    """:class:`WorldAxes` from the world axes ``â_j`` (nv, 3) through ``o_j`` (nv, 3).

    Args:
        axes: The joint table.
        a_W, o_W: The axes and axis points in world (e.g. ``X_WB @`` :func:`local_vectors`).
        support3: ``np.repeat(axes.support, 3, axis=1)``, if the caller keeps it.
    """
    revolute = ~axes.prismatic
    skew = (a_W * revolute[:, None]) @ _SKEW_T  # (nv, 9): [j, 3 l + i] = [â_j]_x[i, l]
    # -â_j × o_j = o_j × â_j; [â_j]_x o_j = Σ_l [â_j]_x[i, l] o_j[l].
    offset = -(o_W[:, None, :] @ skew.reshape(-1, 3, 3))[:, 0, :]
    offset[axes.prismatic] = a_W[axes.prismatic]
    skew_T = skew.reshape(-1, 3, 3).transpose(1, 0, 2).reshape(3, -1)
    if support3 is None:
        support3 = np.repeat(axes.support, 3, axis=1)
    return WorldAxes(skew_T=skew_T, offset=offset.reshape(-1), support3=support3)


def joint_axes_in_world(axes: JointAxes, R_WB: NDArray[np.float64], p_WB: NDArray[np.float64]
                        ) -> WorldAxes:
    """:class:`WorldAxes` from body poses ``R_WB`` (nb, 3, 3), ``p_WB`` (nb, 3)."""
    R = R_WB[axes.slot]  # (nv, 3, 3)
    a_W = (R @ axes.axis_B[:, :, None])[:, :, 0]
    o_W = (R @ axes.origin_B[:, :, None])[:, :, 0] + p_WB[axes.slot]
    return world_axes(axes, a_W, o_W)


def point_jacobians(world: WorldAxes, p_W: NDArray[np.float64], body: NDArray[np.int_]
                    ) -> NDArray[np.float64]:
    """Translational Jacobians (k, 3, nv) of world points ``p_W`` (k, 3) on bodies ``body``
    (``docs/method.md`` (M3)).

    Args:
        world: From :func:`world_axes`.
        p_W: (k, 3) points in world [m].
        body: (k,) index of the body each point moves with (rows of ``axes.support``).
    """
    columns = p_W @ world.skew_T  # (k, 3 nv): â_j × p, joint-major
    columns += world.offset
    columns *= world.support3[body]
    nv = world.offset.shape[0] // 3
    return columns.reshape(p_W.shape[0], nv, 3).transpose(0, 2, 1)
