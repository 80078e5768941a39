"""cclik_drake: constrained closed-loop inverse kinematics (CLIK) for humanoids in Drake.

Implements the constrained CLIK of ``constrained_clik_paper.md``: the weighted, damped
pseudo-inverse CLIK (eqs 1-8), joint-limit and collision weighting (eqs 9-23), the
virtual-surface redirection and the hybrid of both (section V, eq 24), and the baselines.
``docs/method.md`` numbers the equations as implemented, (M1)-(M36), with the paper's
numbers and every deviation; docstrings cite it as ``docs/method.md`` (Mn).

Layers (arrows point down only):
    ``cli`` -> ``scenarios`` / diagram builders -> ``systems`` (Drake glue)
    -> ``core`` (pure numpy, never imports pydrake) ; ``motion`` (mocap in, numpy + Drake
    trajectories only at its output).

Notation (Drake monogram): ``p_WQ`` position of point Q in world W; ``X_WB`` pose of
frame B in W; ``J_WQ`` translational Jacobian of Q in W w.r.t. generalized velocities;
``nhat_BA_W`` unit normal from geometry B to A expressed in W; ``q`` joint positions,
``v``/``qdot`` joint velocities (identical here: every joint is 1-DOF).
"""

__version__ = "0.1.0"
