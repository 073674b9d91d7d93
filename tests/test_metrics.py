"""Motion metrics (pipeline.metrics) on hand-made rows, and the clearance against exhaustive distances."""

from __future__ import annotations

import coal
import numpy as np
import pinocchio as pin
import pytest

from pipeline.core.robot import load_panda
from pipeline.core.scene import BASE_LINK_PREFIX, Box, densify
from pipeline.core.tasks import Task
from pipeline.core.clearance import min_clearance
from pipeline.metrics import motion_summary, paired, path_length, static_bound, union_success

READY = np.array([0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785])
OTHER = np.array([0.5, -0.3, 0.1, -2.0, 0.05, 1.9, -0.4])


def row(task_id, payload, success, plan_time, duration=None, length=None):
    """A row whose path is a straight line of `length` rad along joint 1, sampled at 3 times up to `duration`."""
    if not success:
        return {"task_id": task_id, "payload_kg": payload, "success": False, "plan_time_s": plan_time,
                "t": None, "q": None, "qd": None, "qdd": None}
    q = np.zeros((3, 7))
    q[:, 0] = [0.0, 0.25 * length, length]
    return {"task_id": task_id, "payload_kg": payload, "success": True, "plan_time_s": plan_time,
            "t": np.array([0.0, 0.5 * duration, duration]), "q": q, "qd": np.zeros((3, 7)), "qdd": np.zeros((3, 7))}


ROWS_A = [row("A", 3.0, True, 0.1, 2.0, 4.0), row("B", 3.0, True, 0.2, 3.0, 1.0),
          row("C", 3.0, True, 0.4, 5.0, 3.0), row("D", 3.0, False, 2.0)]
ROWS_B = [row("A", 3.0, False, 2.0), row("B", 3.0, True, 1.0, 1.0, 2.0), row("C", 3.0, True, 3.0, 2.0, 2.0),
          row("D", 3.0, True, 0.5, 1.5, 6.0), row("B", 5.0, True, 0.1, 1.0, 1.0)]


def test_path_length_is_the_sum_of_l2_steps():
    q = np.zeros((3, 7))
    q[1, :2] = [3.0, 4.0]  # a step of 5
    q[2, :2] = [3.0, 5.0]  # then 1
    assert path_length(q) == pytest.approx(6.0)
    assert path_length(q[:1]) == 0.0


def test_motion_summary_excludes_failures_from_motion_stats():
    m = motion_summary(ROWS_A)
    assert (m["tasks"], m["success"], m["success_rate"]) == (4, 3, 0.75)
    assert m["plan_time_all_median_s"] == pytest.approx(0.3)  # (0.2 + 0.4) / 2
    assert m["plan_time_all_p90_s"] == pytest.approx(0.4 + 0.7 * 1.6)  # 90th percentile of 0.1 0.2 0.4 2.0
    assert m["plan_time_success_median_s"] == pytest.approx(0.2)
    assert m["duration_success_median_s"] == pytest.approx(3.0)
    assert m["path_length_success_median_rad"] == pytest.approx(3.0)  # median of 4, 1, 3
    assert m["plan_execute_success_median_s"] == pytest.approx(3.2)  # 2.1, 3.2, 5.4


def test_paired_uses_only_tasks_both_solve_at_the_same_payload():
    p = paired(ROWS_A, ROWS_B)
    assert p["both_solved"] == 2  # B and C at 3 kg; B at 5 kg is B's only
    assert p["plan_time_s_median_a"] == pytest.approx(0.3)
    assert p["plan_time_s_median_b"] == pytest.approx(2.0)
    assert p["plan_time_s_median_ratio"] == pytest.approx(0.15)
    assert p["duration_s_median_ratio"] == pytest.approx(4.0 / 1.5, rel=1e-4)
    assert p["path_length_rad_median_ratio"] == pytest.approx(1.0)
    assert p["plan_execute_s_median_ratio"] == pytest.approx(4.3 / 3.5, rel=1e-4)  # (3.2+5.4)/2 against (2+5)/2
    empty = paired(ROWS_A[3:], ROWS_B)
    assert empty["both_solved"] == 0 and empty["duration_s_median_ratio"] is None


def test_union_per_payload():
    u = union_success({"a": ROWS_A, "b": ROWS_B})
    assert u == {3.0: {"A", "B", "C", "D"}, 5.0: {"B"}}


def test_static_bound_holds_light_payloads_only():
    light = Task("light", READY, OTHER, 3.0, [])
    heavy = Task("heavy", READY, OTHER, 50.0, [])  # 50 kg: beyond any joint's torque at these poses
    assert static_bound([light, heavy]) == ["light"]
    assert static_bound([light, heavy], payload_kg=0.0) == ["light", "heavy"]


def exhaustive_clearance(obstacles: list[Box], q: np.ndarray) -> float:
    """Every robot geometry (base link excluded) against every box at every densified configuration."""
    panda = load_panda()
    geom = panda.collision_model.copy()
    geom.removeAllCollisionPairs()
    robot = [i for i, g in enumerate(geom.geometryObjects) if not g.name.startswith(BASE_LINK_PREFIX)]
    for k, b in enumerate(obstacles):
        oid = geom.addGeometryObject(pin.GeometryObject(f"box{k}", 0, 0, b.placement(),
                                                        coal.Box(*(2.0 * np.asarray(b.half_extents)))))
        for rid in robot:
            geom.addCollisionPair(pin.CollisionPair(rid, oid))
    data, gdata = panda.model.createData(), geom.createData()
    best = np.inf
    for qi in densify(q):
        pin.computeDistances(panda.model, data, geom, gdata, qi)
        best = min(best, min(r.min_distance for r in gdata.distanceResults))
    return best


def test_min_clearance_equals_exhaustive_distances():
    q = np.linspace(READY, OTHER, 6)
    boxes = [Box((0.35, 0.0, -0.03), (0.65, 0.8, 0.025)), Box((0.55, 0.25, 0.3), (0.05, 0.05, 0.1)),
             Box((0.2, -0.45, 0.6), (0.1, 0.02, 0.3), (0.0, 0.0, 0.3826834323650898, 0.9238795325112867))]
    assert min_clearance(boxes, q) == pytest.approx(exhaustive_clearance(boxes, q), abs=1e-9)


def test_min_clearance_moves_with_a_wall():
    """A wall in front of the arm, far larger than it: moving it 0.1 m away adds exactly 0.1 m."""
    q = np.linspace(READY, OTHER, 4)
    near = min_clearance([Box((1.2, 0.0, 0.5), (0.05, 3.0, 3.0))], q)
    far = min_clearance([Box((1.3, 0.0, 0.5), (0.05, 3.0, 3.0))], q)
    assert 0.0 < near < 1.2
    assert far - near == pytest.approx(0.1, abs=1e-9)
    assert min_clearance([], q) == np.inf
