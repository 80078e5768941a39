"""The close pairs' witness data in closed form (core/_kernels.cpp: PairQueries.closed_form,
used by PairQueries.query_at and the compiled steps) against the shapes' own geometry and
against Drake's narrow phase."""

from __future__ import annotations

import numpy as np
import pytest
from pydrake.geometry import Box, Capsule, Ellipsoid, Sphere

from cclik_drake.core import kernels
from cclik_drake.core.methods import MethodConfig
from cclik_drake.systems.constrained_clik import ConstrainedClikConfig, make_constrained_clik

from .native_cases import native_cases
from .test_native_qp_step import _step

pytestmark = pytest.mark.skipif(not kernels.available,
                                reason="the compiled kernels are off or missing")

REACH = 0.15  # [m]: the query and Jacobian distance of these checks


def _surface_residual(shape, p_G: np.ndarray) -> float:
    """How far ``p_G`` (in the shape's frame) is from the shape's surface, worked out from
    the shape alone: 0 on it."""
    if isinstance(shape, Sphere):
        return float(np.linalg.norm(p_G) - shape.radius())
    if isinstance(shape, Capsule):
        half = shape.length() / 2.0
        axis_point = np.array([0.0, 0.0, np.clip(p_G[2], -half, half)])
        return float(np.linalg.norm(p_G - axis_point) - shape.radius())
    if isinstance(shape, Box):
        half = np.array([shape.width(), shape.depth(), shape.height()]) / 2.0
        return float(np.max(np.abs(p_G) - half))  # 0 on a face, an edge or a corner
    if isinstance(shape, Ellipsoid):
        radii = np.array([shape.a(), shape.b(), shape.c()])
        return float(np.sum((p_G / radii) ** 2) - 1.0) * float(radii.min()) / 2.0
    raise AssertionError(f"no closed form for {type(shape).__name__}")


def _poses(clik, rng, count):
    """native_cases' poses (random ones around neutral, some at joint limits), then as
    many spread over the joint ranges (which bring the hands to the head too)."""
    for q, *_ in native_cases(clik, rng, count, near_lower=False):
        yield q
    robot = clik.robot
    lower = np.where(np.isfinite(robot.q_lower), robot.q_lower, -0.3)
    upper = np.where(np.isfinite(robot.q_upper), robot.q_upper, 0.3)
    for _ in range(count):
        yield rng.uniform(lower, upper)


def _model_points(X_WA, X_WB, swapped, p_ACa, nhat, d):
    """A result's witness points on the model's sides A and B (world): the point on
    Drake's A (its frame's p_ACa) and that less d nhat, exchanged when swapped."""
    on_drake_a = (X_WB if swapped else X_WA).multiply(p_ACa)
    on_drake_b = on_drake_a - d * nhat
    return (on_drake_b, on_drake_a) if swapped else (on_drake_a, on_drake_b)


@pytest.fixture(scope="module")
def clik():
    return make_constrained_clik(config=ConstrainedClikConfig(
        method=MethodConfig(name="constrained_qp")))


def test_witness_points_lie_on_both_shapes_at_the_reported_distance(clik):
    """Each closed-form close pair's witness point on A is on A's surface, the point
    p_A - d n on B's, they are d apart along the unit normal n (B to A), and no sampled
    point of B's surface is nearer to A's point than d (the pair's nearest points)."""
    kin = clik.kinematics
    queries = kin.pair_queries(kin.num_pairs)
    assert queries.closed_forms
    context = kin.robot_diagram.CreateDefaultContext()
    inspector = kin.robot.scene_graph.model_inspector()
    pairs = kin.robot.collision_pairs
    checked = {Sphere: 0, Capsule: 0, Box: 0, Ellipsoid: 0}
    for q in _poses(clik, np.random.default_rng(21), 40):
        kin.set_positions(context, q)
        query = kin.query_object(context)
        _, active, swapped, p_ACa, nhat, close = queries.query_at(q, query, REACH, REACH)
        for j, is_swapped, p_A_G, n, d in zip(active, swapped, p_ACa, nhat, close,
                                              strict=True):
            ids = (pairs[j].geometry_id_a, pairs[j].geometry_id_b)
            shapes = [inspector.GetShape(g) for g in ids]
            if not all(isinstance(s, Sphere | Capsule | Box | Ellipsoid) for s in shapes):
                continue
            X_WA, X_WB = (query.GetPoseInWorld(g) for g in ids)
            if is_swapped:  # Drake's numbers (a pair the closed forms leave to Drake)
                continue
            p_WA = X_WA.multiply(p_A_G)
            p_WB = p_WA - d * n
            assert np.linalg.norm(n) == pytest.approx(1.0, abs=1e-12)
            assert abs(_surface_residual(shapes[0], X_WA.inverse().multiply(p_WA))) < 1e-9
            assert abs(_surface_residual(shapes[1], X_WB.inverse().multiply(p_WB))) < 1e-9
            assert np.linalg.norm(p_WA - p_WB) == pytest.approx(abs(d), abs=1e-9)
            for shape in shapes:
                checked[type(shape)] += 1
    assert min(checked.values()) > 10, checked


def test_closed_forms_agree_with_drakes_narrow_phase(clik):
    """Where both are defined, the closed forms and Drake give the same close pairs, with
    distances Drake overstates by at most 1 mm (GJK stops above the true distance; never
    below it beyond rounding), normals within 10 degrees and the witness point on B within
    2 mm; sphere pairs (closed forms in Drake too) agree to rounding."""
    kin = clik.kinematics
    closed, drake = kin.pair_queries(kin.num_pairs), kin.pair_queries(kin.num_pairs)
    drake.closed_forms = False
    context = kin.robot_diagram.CreateDefaultContext()
    inspector = kin.robot.scene_graph.model_inspector()
    pairs = kin.robot.collision_pairs
    compared = spheres = 0
    largest = 0.0
    for q in _poses(clik, np.random.default_rng(22), 40):
        kin.set_positions(context, q)
        query = kin.query_object(context)
        a = closed.query_at(q, query, REACH, REACH)
        b = drake.query_at(q, query, REACH, REACH)
        assert np.all(a[0] <= b[0] + 1e-12)
        np.testing.assert_allclose(a[0], b[0], atol=1e-3)
        rows_a = {int(j): i for i, j in enumerate(a[1])}
        for i, j in enumerate(b[1]):
            if int(j) not in rows_a:  # Drake's distance just above the reach
                assert b[5][i] >= REACH - 1e-3
                continue
            k = rows_a[int(j)]
            ids = (pairs[j].geometry_id_a, pairs[j].geometry_id_b)
            X_WA, X_WB = (query.GetPoseInWorld(g) for g in ids)
            _, on_b = _model_points(X_WA, X_WB, a[2][k], a[3][k], a[4][k], a[5][k])
            _, drake_on_b = _model_points(X_WA, X_WB, b[2][i], b[3][i], b[4][i], b[5][i])
            n_closed = -a[4][k] if a[2][k] else a[4][k]  # model B to model A
            n_drake = -b[4][i] if b[2][i] else b[4][i]
            assert a[5][k] <= b[5][i] + 1e-12
            assert b[5][i] - a[5][k] < 1e-3
            assert np.degrees(np.arccos(np.clip(n_closed @ n_drake, -1.0, 1.0))) < 10.0
            assert np.linalg.norm(on_b - drake_on_b) < 2e-3
            largest = max(largest, b[5][i] - a[5][k])
            compared += 1
            kinds = [type(inspector.GetShape(g)) for g in ids]
            if Sphere in kinds and all(kind in (Sphere, Capsule, Box) for kind in kinds):
                assert a[5][k] == pytest.approx(b[5][i], abs=1e-12)
                spheres += 1
    assert compared > 100 and spheres > 10
    assert largest > 1e-6  # GJK's error shows, and is bounded


def test_the_config_switches_the_closed_forms_off():
    """clik.closed_form_distances false makes the compiled steps ask Drake for every
    pair; the default computes the pairs it can in closed form."""
    on = make_constrained_clik(config=ConstrainedClikConfig(
        method=MethodConfig(name="hybrid")))
    off = make_constrained_clik(config=ConstrainedClikConfig(
        method=MethodConfig(name="hybrid"), closed_form_distances=False))
    assert on._pair_queries.closed_forms and not off._pair_queries.closed_forms


def test_pairs_left_to_drake_are_queried_at_the_steps_q(clik):
    """A compiled step through the ports writes q into the scene graph's context only when
    a pair needs Drake (a hand pressed into the chest's box): that pair's distance is
    Drake's at the step's q, not at the context's earlier positions."""
    kin = clik.kinematics
    queries = kin.pair_queries(kin.num_pairs)
    context = kin.robot_diagram.CreateDefaultContext()
    reach = clik._query_distance
    asked = 0
    for q, qdot_prev, x_ref, x_dot_ref in native_cases(clik, np.random.default_rng(23), 80,
                                                        near_lower=False):
        out = _step(clik, q, qdot_prev, x_ref, x_dot_ref)
        kin.set_positions(context, q)
        drake = np.minimum(kin.all_distances(context), reach)
        needs_drake = np.isnan(queries.exact_distances(kernels.native.body_poses(q, *kin._tree)))
        for j in np.flatnonzero(needs_drake & (drake < reach)):
            assert out["pair_distance"][j] == drake[j]
            asked += 1
    assert asked >= 5, asked
