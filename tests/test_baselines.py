"""The two baseline planners, `slsqp` and `kinodynamic-rrt`: valid trajectories on easy hand-built tasks,
failures with a reason (never an accepted trajectory) on infeasible ones, and the SPEC section 5 row
fields through `run_task`."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import pytest

from pipeline.core.robot import NDOF
from pipeline.core.scene import Box
from pipeline.core.tasks import Task
from pipeline.core.validity import Validator
from pipeline.planners.base import run_task
from pipeline.planners.kinodynamic import KinodynamicRrt
from pipeline.planners.slsqp import SlsqpPlanner

TABLE = Box(center=(0.35, 0.0, -0.025), half_extents=(0.65, 0.8, 0.025))
SRDF_DEFAULT = np.array([0.0, -0.785398, 0.0, -2.35619, 0.0, 1.5707, 0.785398])
BUDGET_S = 5.0
EVAL_TASKS = Path(__file__).resolve().parents[1] / "reports" / "eval" / "tasks.json"


def _task(task_id: str, dq: dict[int, float], payload_kg: float = 3.0, obstacles=None) -> Task:
    goal = SRDF_DEFAULT.copy()
    for j, d in dq.items():
        goal[j] += d
    return Task(task_id, SRDF_DEFAULT.copy(), goal, payload_kg, [TABLE] + list(obstacles or []))


EASY = [_task("easy-yaw+", {0: 0.6}), _task("easy-yaw-", {0: -0.6, 6: -0.6})]

PLANNERS = {
    "slsqp": lambda: SlsqpPlanner(time_budget_s=BUDGET_S),
    "kinodynamic-rrt": lambda: KinodynamicRrt(time_budget_s=BUDGET_S, seed=0),
}


@pytest.fixture(scope="module")
def validator() -> Validator:
    return Validator()


@pytest.fixture(scope="module", params=sorted(PLANNERS))
def planner(request):
    p = PLANNERS[request.param]()
    p.prepare()
    return p


@pytest.mark.parametrize("task", EASY, ids=[t.id for t in EASY])
def test_easy_task_gives_valid_trajectory(planner, task, validator):
    outcome = planner.plan(task, time.perf_counter() + planner.time_budget_s)
    assert outcome.trajectory is not None, outcome.failure
    traj = outcome.trajectory
    n = len(traj.t)
    assert n >= 2 and traj.q.shape == traj.qd.shape == traj.qdd.shape == (n, NDOF)
    if planner.name == "slsqp":
        assert n == planner.samples
    else:
        assert n <= planner.max_samples
    verdict = validator.check(task, traj.t, traj.q, traj.qd, traj.qdd)
    assert verdict.valid and verdict.condition == 0, verdict.reason
    assert verdict.max_payload_kg >= task.payload_kg

    row = run_task(planner, task, validator)
    assert row["task_id"] == task.id and row["method"] == planner.name
    assert row["payload_kg"] == pytest.approx(task.payload_kg)
    assert row["success"] is True and row["failure"] == ""
    assert 0.0 < row["plan_time_s"] < planner.time_budget_s + 2.0
    assert row["t"][0] == 0.0 and np.all(np.diff(row["t"]) > 0)
    assert np.asarray(row["q"]).shape == (len(row["t"]), NDOF)
    assert row["max_payload_kg"] >= task.payload_kg


WALL = Box(center=(0.32, 0.09, 0.25), half_extents=(0.03, 0.03, 0.25))  # blocks the direct motion of EASY[0]


def test_detour_around_obstacle_gives_valid_trajectory(planner, validator):
    """Exercises the obstacle handling: SLSQP's OMPL initial guess and distance constraints, the RRT's
    tree growth. The deadline is generous (10 s) for a loaded machine; both usually take well under 3 s."""
    task = _task("detour", {0: 0.6}, obstacles=[WALL])
    outcome = planner.plan(task, time.perf_counter() + 10.0)
    assert outcome.trajectory is not None, outcome.failure
    traj = outcome.trajectory
    verdict = validator.check(task, traj.t, traj.q, traj.qd, traj.qdd)
    assert verdict.valid and verdict.condition == 0, verdict.reason


def test_infeasible_payload_fails_with_reason(planner, validator):
    task = _task("heavy", {0: 0.6}, payload_kg=30.0)
    outcome = planner.plan(task, time.perf_counter() + planner.time_budget_s)
    assert outcome.failure
    if outcome.trajectory is not None:  # a planner may return its best try; it must not be accepted
        traj = outcome.trajectory
        assert not validator.check(task, traj.t, traj.q, traj.qd, traj.qdd).valid
    row = run_task(planner, task, validator)
    assert row["task_id"] == "heavy" and row["method"] == planner.name and row["payload_kg"] == 30.0
    assert row["success"] is False and row["failure"]
    assert "30" in row["failure"]  # the reason names the payload it could not carry
    if row["t"] is None:
        assert np.isnan(row["max_payload_kg"])


def test_goal_in_collision_fails_with_reason(planner, validator):
    goal_tcp = planner.dynamics.panda.tcp_pose(SRDF_DEFAULT.copy() + np.eye(NDOF)[0] * 0.6).translation
    block = Box(center=tuple(goal_tcp), half_extents=(0.05, 0.05, 0.05))
    task = _task("blocked", {0: 0.6}, obstacles=[block])
    row = run_task(planner, task, validator)
    assert row["success"] is False and "goal in collision" in row["failure"]


def test_kinodynamic_rrt_is_deterministic_per_seed(validator):
    task = _task("detour", {0: 0.6}, obstacles=[WALL])  # the tree grows beyond the direct connection
    a = KinodynamicRrt(time_budget_s=BUDGET_S, seed=3).plan(task, time.perf_counter() + BUDGET_S)
    b = KinodynamicRrt(time_budget_s=BUDGET_S, seed=3).plan(task, time.perf_counter() + BUDGET_S)
    assert (a.trajectory is None) == (b.trajectory is None)
    if a.trajectory is not None:
        np.testing.assert_array_equal(a.trajectory.q, b.trajectory.q)
        np.testing.assert_array_equal(a.trajectory.t, b.trajectory.t)
        assert validator.check(task, a.trajectory.t, a.trajectory.q, a.trajectory.qd, a.trajectory.qdd).valid
    assert a.info["iterations"] == b.info["iterations"] > 1


def test_endpoint_payload_check_matches_static_capacity():
    """The one-RNEA shortcut of `endpoint_payload_failure` decides exactly as the static capacity of
    start and goal, payloads right at each task's capacity included."""
    from pipeline.core.dynamics import PayloadDynamics, static_capacity
    from pipeline.core.tasks import load_tasks
    from pipeline.planners.base import endpoint_payload_failure

    dyn = PayloadDynamics()
    failed = 0
    for task in load_tasks(EVAL_TASKS)[:40]:
        cap = static_capacity(np.vstack([task.start, task.goal]), dyn)
        for m in (3.0, 9.0, cap - 1e-6, cap + 1e-6):
            fails = bool(endpoint_payload_failure(task.with_payload(m), dyn))
            assert fails == (cap < m), (task.id, m, cap)
            failed += fails
    assert 40 <= failed < 120


def test_prepare_builds_what_the_checks_load_on_first_use():
    """`Planner.prepare` (every method's) builds the clearance model (covering spheres, about a second)
    and runs the time-optimal timing and its SPEC 6 / 8 checks once, so that no timed plan pays them;
    the warm-up task itself is timed within the limits."""
    from pipeline.core import clearance
    from pipeline.planners.base import _WARM_UP_TASK, Planner

    clearance.clearance_model.cache_clear()
    Planner().prepare()
    assert clearance.clearance_model.cache_info().currsize == 1
    from pipeline.core.dynamics import PayloadDynamics
    from pipeline.refine.time_optimal import time_optimal_trajectory

    traj = time_optimal_trajectory(_WARM_UP_TASK, np.linspace(_WARM_UP_TASK.start, _WARM_UP_TASK.goal, 4),
                                   PayloadDynamics())
    assert traj is not None and Validator().check(_WARM_UP_TASK, traj.t, traj.q, traj.qd, traj.qdd).valid
