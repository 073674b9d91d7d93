"""The clearance a planner promises (`pipeline.core.clearance`): per-box distances and the promise's
check against an exhaustive computation (every robot geometry against every box at every densified
configuration, by Pinocchio), its endpoint exception, the runner holding planners to it, and every
planner keeping it."""

from __future__ import annotations

import re
import time

import coal
import numpy as np
import pinocchio as pin
import pytest

from pipeline.core.clearance import (ClearanceFloor, box_clearances, endpoint_clearances, inflated_obstacles,
                                     keeps_clearance)
from pipeline.core.robot import load_panda
from pipeline.core.scene import BASE_LINK_PREFIX, Box, CollisionScene, densify
from pipeline.core.tasks import Task
from pipeline.core.validity import Validator
from pipeline.planners import make_planner
from pipeline.planners.base import PlanOutcome, Planner, Trajectory, run_task

READY = np.array([0.0, -0.785398, 0.0, -2.35619, 0.0, 1.5707, 0.785398])
TABLE = Box((0.35, 0.0, -0.025), (0.65, 0.8, 0.025))
TILTED = Box((0.25, -0.35, 0.55), (0.08, 0.02, 0.25), (0.0, 0.0, 0.3826834323650898, 0.9238795325112867))


def exhaustive_box_distances(obstacles: list[Box], qs: np.ndarray) -> np.ndarray:
    """(M, K): distance of the robot (base link excluded) to each box at each configuration."""
    panda = load_panda()
    geom = panda.collision_model.copy()
    geom.removeAllCollisionPairs()
    robot = [i for i, g in enumerate(geom.geometryObjects) if not g.name.startswith(BASE_LINK_PREFIX)]
    pairs = []
    for k, b in enumerate(obstacles):
        oid = geom.addGeometryObject(pin.GeometryObject(f"box{k}", 0, 0, b.placement(),
                                                        coal.Box(*(2.0 * np.asarray(b.half_extents)))))
        for rid in robot:
            geom.addCollisionPair(pin.CollisionPair(rid, oid))
            pairs.append(k)
    data, gdata = panda.model.createData(), geom.createData()
    pairs = np.array(pairs)
    out = np.empty((len(qs), len(obstacles)))
    for m, q in enumerate(np.atleast_2d(qs)):
        pin.computeDistances(panda.model, data, geom, gdata, q)
        d = np.array([r.min_distance for r in gdata.distanceResults])
        out[m] = [d[pairs == k].min() for k in range(len(obstacles))]
    return out


def exhaustive_kept(obstacles: list[Box], q: np.ndarray, clearance_m: float) -> bool:
    """The promise decided exhaustively: per box, the path's minimum against min(M, its endpoints')."""
    dense = densify(q)
    d = exhaustive_box_distances(obstacles, dense)
    floors = np.minimum(clearance_m, np.minimum(d[0], d[-1]))
    return bool(np.all(d.min(axis=0) >= floors - 1e-9))


def wall_at(distance_m: float, q: np.ndarray) -> Box:
    """A wall in front of the arm (normal +x, far larger than it) placed `distance_m` from the robot at q."""
    probe = Box((1.5, 0.0, 0.5), (0.05, 3.0, 3.0))
    d = exhaustive_box_distances([probe], q[None])[0, 0]
    return Box((1.5 - d + distance_m, 0.0, 0.5), (0.05, 3.0, 3.0))


def box_below(q: np.ndarray, gap_m: float) -> Box:
    """A 2 cm cube under the gripper (which points down) at the middle of path q, raised until the
    densified path passes `gap_m` above it (its top face is the nearest feature)."""
    tcp = load_panda().tcp_pose(q[len(q) // 2]).translation
    box = Box(tuple(tcp - np.r_[0.0, 0.0, 0.2]), (0.01, 0.01, 0.01))
    for _ in range(3):
        gap = exhaustive_box_distances([box], densify(q))[:, 0].min()
        box = Box((box.center[0], box.center[1], box.center[2] + gap - gap_m), box.half_extents)
    return box


def test_box_clearances_equal_exhaustive_distances():
    rng = np.random.default_rng(4)
    qs = densify(np.linspace(READY, READY + rng.uniform(-0.6, 0.6, 7), 5))
    boxes = [TABLE, Box((0.55, 0.25, 0.3), (0.05, 0.05, 0.1)), TILTED]
    exact = exhaustive_box_distances(boxes, qs).min(axis=0)
    np.testing.assert_allclose(box_clearances(boxes, qs), exact, atol=1e-9)
    np.testing.assert_allclose(box_clearances(boxes, qs, cap_m=0.05), np.minimum(exact, 0.05), atol=1e-9)


def test_endpoint_clearances_are_the_endpoints_exact_distances_computed_once():
    goal = READY + np.random.default_rng(5).uniform(-0.6, 0.6, 7)
    boxes = [TABLE, Box((0.55, 0.25, 0.3), (0.05, 0.05, 0.1)), TILTED]
    exact = exhaustive_box_distances(boxes, np.vstack([READY, goal])).min(axis=0)
    first = endpoint_clearances(boxes, READY, goal, np.inf)
    np.testing.assert_allclose(first, exact, atol=1e-9)
    assert endpoint_clearances(tuple(boxes), READY.copy(), goal.copy(), np.inf) is first  # the same task: remembered
    assert not first.flags.writeable  # shared between callers: nobody may change it
    other = endpoint_clearances(boxes, READY, goal + 0.01, np.inf)  # another goal: computed
    np.testing.assert_allclose(other, exhaustive_box_distances(boxes, np.vstack([READY, goal + 0.01])).min(axis=0),
                               atol=1e-9)


def test_promise_check_matches_the_exhaustive_decision():
    """Random paths near boxes, at a clearance that some keep and some break: the same verdict."""
    rng = np.random.default_rng(11)
    boxes = [TABLE, Box((0.45, 0.0, 0.35), (0.04, 0.2, 0.04)), TILTED]
    verdicts = []
    for _ in range(24):
        a = READY + rng.uniform(-0.5, 0.5, 7)
        b = READY + rng.uniform(-0.5, 0.5, 7)
        q = np.linspace(a, b, 4)
        if CollisionScene(boxes).in_collision(a) or CollisionScene(boxes).in_collision(b):
            continue
        for clearance in (0.002, 0.05):
            got = keeps_clearance(boxes, q, clearance)
            assert got.kept == exhaustive_kept(boxes, q, clearance), (clearance, got)
            verdicts.append(got.kept)
            if not got.kept:
                assert got.distance_m < got.floor_m <= clearance and "clearance" in got.reason()
    assert 0 < sum(verdicts) < len(verdicts)  # both outcomes occur: the comparison decides something


def test_an_endpoint_closer_than_the_clearance_sets_that_box_floor():
    """A goal 1 mm from a wall: a path that comes no closer than the goal keeps a 2 mm clearance; one
    that passes the goal toward the wall does not."""
    start = READY.copy()
    goal = READY + np.r_[0.0, 0.25, 0.0, 0.2, 0.0, 0.0, 0.0]
    wall = wall_at(0.001, goal)
    d = exhaustive_box_distances([wall], densify(np.linspace(start, goal, 8)))[:, 0]
    assert d[0] > 0.002 and np.all(np.diff(d) < 0)  # the straight path closes on the wall to the end
    floor = ClearanceFloor.of([wall], start, goal, 0.002)
    assert floor.floors[0] == pytest.approx(0.001, abs=1e-9)
    assert keeps_clearance([wall], np.linspace(start, goal, 8)).kept
    overshoot = np.vstack([np.linspace(start, goal + 0.3 * (goal - start), 8), goal])
    assert not keeps_clearance([wall], overshoot).kept


class _Fixed(Planner):
    """Returns one given trajectory: what the runner does with a planner that breaks its promise."""

    name = "fixed"

    def __init__(self, trajectory: Trajectory):
        self.trajectory = trajectory

    def plan(self, task, deadline):
        return PlanOutcome(self.trajectory)


@pytest.fixture(scope="module")
def validator() -> Validator:
    return Validator()


@pytest.fixture(scope="module")
def open_task_trajectory(validator):
    """A valid trajectory of a task with only the table (planned by toppra-torque-jerk)."""
    task = Task("open", READY.copy(), READY + np.r_[0.6, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0], 3.0, [TABLE])
    row = run_task(make_planner("toppra-torque-jerk", budget_s=10.0), task, validator)
    assert row["success"], row["failure"]
    return task, Trajectory(row["t"], row["q"], row["qd"], row["qdd"])


def test_the_runner_refuses_a_row_that_breaks_the_clearance(open_task_trajectory, validator):
    task, traj = open_task_trajectory
    near = box_below(traj.q, 0.001)
    ends = exhaustive_box_distances([near], traj.q[[0, -1]])[:, 0]
    assert np.all(ends > 0.002)
    crowded = Task("crowded", task.start, task.goal, task.payload_kg, [TABLE, near])
    planner = _Fixed(traj)
    planner.clearance_m = 0.0
    row = run_task(planner, crowded, validator)
    assert row["success"], row["failure"]  # SPEC 6 valid: 1 mm is not a collision
    assert row["min_clearance_m"] == pytest.approx(0.001, abs=1e-5)
    planner.clearance_m = 0.002
    row = run_task(planner, crowded, validator)
    assert not row["success"] and "broke its clearance" in row["failure"]


def test_validate_checks_the_clearance_of_a_table(open_task_trajectory, validator, tmp_path, capsys):
    """`supernominal validate --clearance M`: non-zero exit, naming the row, when a valid row comes
    closer than M; zero at a clearance the row keeps."""
    from pipeline.cli import main
    from pipeline.core.tasks import save_tasks
    from pipeline.planners import rows_table
    from pipeline.shards import write_table_atomic

    task, traj = open_task_trajectory
    near = box_below(traj.q, 0.001)
    crowded = Task("crowded", task.start, task.goal, task.payload_kg, [TABLE, near])
    planner = _Fixed(traj)
    planner.clearance_m = 0.0
    row = run_task(planner, crowded, validator)
    save_tasks(tmp_path / "tasks.json", [crowded])
    write_table_atomic(tmp_path / "table.parquet", rows_table([row]))
    args = ["validate", str(tmp_path / "tasks.json"), str(tmp_path / "table.parquet")]
    assert main(args + ["--clearance", "0.002"]) == 1
    out = capsys.readouterr().out
    assert re.search(r"row 0 crowded: clearance: 1\.0\d\d mm from obstacle 1, 2\.000 mm promised", out)
    assert "0 of 1 valid rows keep 0.002 m" in out
    assert main(args + ["--clearance", "0.0009"]) == 0
    assert "1 of 1 valid rows keep 0.0009 m" in capsys.readouterr().out


POST = Box((0.269, 0.147, 0.487), (0.015, 0.015, 0.06))  # where the hand passes halfway through a 1 rad base turn
CLASSICAL = ("plan-filter", "toppra-torque", "toppra-torque-jerk", "ompl-refine", "slsqp", "kinodynamic-rrt")


@pytest.mark.parametrize("method", CLASSICAL + ("diffusion-ddim",))
def test_every_planner_keeps_the_clearance_it_is_given(method, validator):
    """A detour around a post at a 3 cm clearance, the endpoints just over 3 cm from it: what each
    planner returns keeps 3 cm, by the exhaustive check, and the row reports its minimum clearance."""
    task = Task("detour", READY.copy(), READY + np.r_[1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0], 3.0, [TABLE, POST])
    planner = make_planner(method, budget_s=3.0 if method == "slsqp" else 8.0, clearance_m=0.03)
    planner.prepare()
    assert np.all(ClearanceFloor.of(task.obstacles, task.start, task.goal, 0.03).floors == 0.03)
    assert CollisionScene(task.obstacles).in_collision_batch(densify(np.vstack([task.start, task.goal]))).any()
    outcome = planner.plan(task, time.perf_counter() + planner.time_budget_s)
    if method in ("plan-filter", "toppra-torque", "toppra-torque-jerk", "ompl-refine"):
        assert outcome.trajectory is not None, outcome.failure  # OMPL finds a path around the post
    if outcome.trajectory is not None:
        assert exhaustive_kept(task.obstacles, outcome.trajectory.q, 0.03)
        row = run_task(planner, task, validator)
        if row["success"]:
            assert row["min_clearance_m"] >= 0.03 - 1e-9


def test_planning_inflation_keeps_the_endpoints_free():
    """Boxes grown for planning never swallow an endpoint, however close it is to them."""
    goal = READY + np.r_[0.0, 0.25, 0.0, 0.2, 0.0, 0.0, 0.0]
    for gap in (0.0005, 0.004, 0.02):
        grown = inflated_obstacles([TABLE, wall_at(gap, goal)], READY, goal, 0.01)
        assert grown[1].half_extents[0] > wall_at(gap, goal).half_extents[0]
        scene = CollisionScene(grown)
        assert not scene.in_collision(READY) and not scene.in_collision(goal)
