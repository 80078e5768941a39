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
descriptor and witness point at once, instead of one Drake call per point or body.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numpy.typing import NDArray

__all__ = ["JointAxes", "WorldAxes", "joint_axes_in_world", "point_jacobians"]


# Levi-Civita map: (a @ _SKEW).reshape(3, 3) is [a]_x, the matrix with [a]_x r = a x r.
_SKEW = np.zeros((3, 9))
for _i, _j, _k in ((0, 1, 2), (1, 2, 0), (2, 0, 1)):
    # [a]_x[i, j] = -a_k and [a]_x[j, i] = a_k for each cyclic (i, j, k).
    _SKEW[_k, 3 * _i + _j] = -1.0
    _SKEW[_k, 3 * _j + _i] = 1.0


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
        skew_T: (3, 3 nv) ``[[â_1]_×; …; [â_nv]_×]ᵀ`` for revolute joints (zero for
            prismatic ones), so ``p @ skew_T`` is every ``â_j × p``.
        offset: (3 nv,) ``−â_j × o_j`` for revolute joints plus ``â_j`` for prismatic ones.
        support3: (num_bodies, 3 nv) ``support`` with each column repeated 3 times.
    """

    skew_T: NDArray[np.float64]
    offset: NDArray[np.float64]
    support3: NDArray[np.float64]


def joint_axes_in_world(axes: JointAxes, R_WB: NDArray[np.float64], p_WB: NDArray[np.float64]
                        ) -> WorldAxes:
    """The world joint axes ``â_j`` through ``o_j`` from body poses.

    Args:
        axes: The joint table.
        R_WB: (num_bodies, 3, 3) body orientations in world.
        p_WB: (num_bodies, 3) body origins in world [m].
    """
    R = R_WB[axes.slot]  # (nv, 3, 3)
    a_W = (R @ axes.axis_B[:, :, None])[:, :, 0]
    o_W = (R @ axes.origin_B[:, :, None])[:, :, 0] + p_WB[axes.slot]
    revolute = ~axes.prismatic
    skew = (a_W * revolute[:, None]) @ _SKEW  # (nv, 9) rows of [â_j]_×
    skew = skew.reshape(-1, 3, 3)
    offset = -(skew @ o_W[:, :, None])[:, :, 0] + a_W * axes.prismatic[:, None]
    return WorldAxes(skew_T=skew.reshape(-1, 3).T, offset=offset.reshape(-1),
                     support3=np.repeat(axes.support, 3, axis=1))


def point_jacobians(world: WorldAxes, p_W: NDArray[np.float64], body: NDArray[np.int_]
                    ) -> NDArray[np.float64]:
    """Translational Jacobians (k, 3, nv) of world points ``p_W`` (k, 3) on bodies ``body``.

    Args:
        world: From :func:`joint_axes_in_world`.
        p_W: (k, 3) points in world [m].
        body: (k,) index of the body each point moves with (rows of ``axes.support``).
    """
    columns = p_W @ world.skew_T  # (k, 3 nv): â_j × p, joint-major
    columns += world.offset
    columns *= world.support3[body]
    return columns.reshape(p_W.shape[0], -1, 3).transpose(0, 2, 1)
