"""Time-optimal, jerk-limited timing of a given path (`pipeline.refine.time_optimal`) and the
`toppra-torque-jerk` planner: on real paths (straight lines between IK configurations of sampled
tabletop tasks, OMPL paths) the result is SPEC 6 valid and SPEC 8 executable and shorter than the
uniform time scaling of the same path; infeasible input gives None, malformed input a ValueError."""

from __future__ import annotations

import time

import numpy as np
import pytest
from scipy.interpolate import CubicSpline

from pipeline.core.dynamics import PayloadDynamics, static_capacity
from pipeline.core.execution import check_executable
from pipeline.core.retime import minimal_duration
from pipeline.core.scene import Box, arc_length_knots
from pipeline.core.tasks import Task
from pipeline.core.validity import first_collision
from pipeline.plan import PlannerConfig, plan_path
from pipeline.planners.classical import ToppraTorqueJerk
from pipeline.refine.time_optimal import TimeOptimalConfig, time_optimal_timing, time_optimal_trajectory
from pipeline.task_sampler import sample_tasks

SAMPLES = 64
TABLE = Box(center=(0.35, 0.0, -0.025), half_extents=(0.65, 0.8, 0.025))
SRDF_DEFAULT = np.array([0.0, -0.785398, 0.0, -2.35619, 0.0, 1.5707, 0.785398])


def _smoothstep(tau: np.ndarray):
    """Quintic rest-to-rest profile s(tau) on [0, 1] and its first two derivatives."""
    return (10 * tau**3 - 15 * tau**4 + 6 * tau**5, 30 * tau**2 - 60 * tau**3 + 30 * tau**4,
            60 * tau - 180 * tau**2 + 120 * tau**3)


def _uniform_profile(points: np.ndarray, n: int = SAMPLES):
    """The path through `points` (arc-length spline) in normalized time with a rest-to-rest quintic
    profile: q, dq, ddq (n, 7) for `minimal_duration`."""
    pts, s_knots = arc_length_knots(points)
    spline = CubicSpline(s_knots, pts)
    s, sd, sdd = _smoothstep(np.linspace(0.0, 1.0, n))
    return spline(s), spline(s, 1) * sd[:, None], spline(s, 2) * (sd**2)[:, None] + spline(s, 1) * sdd[:, None]


def _straight_line_tasks(payload_kg: float, count: int) -> list[tuple[Task, np.ndarray]]:
    """Sampled tabletop tasks whose straight joint-space line is collision-free, with that line."""
    out = []
    for task in sample_tasks(3 * count, seed=2024, payload_kg=payload_kg):
        line = np.linspace(task.start, task.goal, SAMPLES)
        if first_collision(task, line) < 0 and static_capacity(line, PayloadDynamics()) > payload_kg:
            out.append((task, line))
        if len(out) == count:
            break
    assert len(out) == count, "not enough collision-free straight lines among the sampled tasks"
    return out


def _assert_valid_and_executable(task, traj, validator, dynamics):
    verdict = validator.check(task, traj.t, traj.q, traj.qd, traj.qdd)
    assert verdict.valid, verdict.reason
    execution = check_executable(task, traj.t, traj.q, traj.qd, traj.qdd, dynamics)
    assert execution.executable, execution.reason


@pytest.mark.parametrize("payload_kg", [3.0, 6.0])
def test_straight_lines_are_valid_executable_and_faster_than_uniform_scaling(payload_kg, dynamics, validator):
    for task, line in _straight_line_tasks(payload_kg, 3):
        traj = time_optimal_trajectory(task, line, dynamics, samples=SAMPLES)
        assert traj is not None, task.id
        assert traj.t.shape == (SAMPLES,) and traj.q.shape == traj.qd.shape == traj.qdd.shape == (SAMPLES, 7)
        assert traj.t[0] == 0.0 and np.all(np.diff(traj.t) > 0)
        _assert_valid_and_executable(task, traj, validator, dynamics)
        # the positions stay on the given line (resampled along it, never off it)
        along = (traj.q - task.start) @ (task.goal - task.start) / np.sum((task.goal - task.start) ** 2)
        off = traj.q - (task.start + along[:, None] * (task.goal - task.start))
        assert np.max(np.abs(off)) < 1e-9 and np.all(np.diff(along) >= -1e-12)
        uniform = minimal_duration(*_uniform_profile(line), task.payload_kg, dynamics, 0.99)
        assert traj.t[-1] < uniform, (task.id, traj.t[-1], uniform)


def test_ompl_path_is_valid_executable_and_faster_than_uniform_scaling(dynamics, validator):
    task = sample_tasks(1, seed=2025, payload_kg=3.0)[0]
    path = plan_path(task, PlannerConfig())
    assert path.waypoints is not None, path.failure
    result = time_optimal_timing(task, path.waypoints, dynamics, samples=SAMPLES)
    assert result.trajectory is not None, result.failure
    _assert_valid_and_executable(task, result.trajectory, validator, dynamics)
    uniform = minimal_duration(*_uniform_profile(path.waypoints), task.payload_kg, dynamics, 0.99)
    assert result.trajectory.t[-1] < uniform


def test_endpoints_that_cannot_hold_the_payload_give_none(dynamics):
    task, line = _straight_line_tasks(3.0, 1)[0]
    heavy = task.with_payload(static_capacity(task.start, dynamics) + 0.5)
    assert time_optimal_trajectory(heavy, line, dynamics) is None
    assert "static torque" in time_optimal_timing(heavy, line, dynamics).failure


def test_a_stretch_that_cannot_hold_the_payload_at_rest_is_passed_moving(dynamics, validator):
    task = sample_tasks(9, seed=2024)[8].with_payload(6.4)
    line = np.linspace(task.start, task.goal, SAMPLES)
    assert first_collision(task, line) < 0
    assert static_capacity(line, dynamics) < task.payload_kg < static_capacity(np.vstack([task.start, task.goal]), dynamics)
    traj = time_optimal_trajectory(task, line, dynamics)
    assert traj is not None
    _assert_valid_and_executable(task, traj, validator, dynamics)


def test_smaller_limit_scale_is_slower(dynamics):
    task, line = _straight_line_tasks(3.0, 1)[0]
    fast = time_optimal_trajectory(task, line, dynamics, limit_scale=0.99)
    slow = time_optimal_trajectory(task, line, dynamics, limit_scale=0.9)
    assert fast is not None and slow is not None and slow.t[-1] > fast.t[-1]


def test_malformed_input_raises_value_error(dynamics):
    task, line = _straight_line_tasks(3.0, 1)[0]
    with pytest.raises(ValueError, match="shape"):
        time_optimal_trajectory(task, line[:, :6], dynamics)
    with pytest.raises(ValueError, match="shape"):
        time_optimal_trajectory(task, line[:1], dynamics)
    bad = line.copy()
    bad[3, 2] = np.nan
    with pytest.raises(ValueError, match="finite"):
        time_optimal_trajectory(task, bad, dynamics)
    with pytest.raises(ValueError, match="samples"):
        time_optimal_trajectory(task, line, dynamics, samples=2)
    with pytest.raises(ValueError, match="limit_scale"):
        time_optimal_trajectory(task, line, dynamics, limit_scale=0.0)
    with pytest.raises(ValueError, match="gridpoints"):
        TimeOptimalConfig(gridpoints=2)


def test_toppra_torque_jerk_solves_a_feasible_task_executably():
    goal = SRDF_DEFAULT.copy()
    goal[0] += 0.6
    goal[6] -= 0.6
    task = Task("easy-yaw", SRDF_DEFAULT.copy(), goal, 3.0, [TABLE])
    planner = ToppraTorqueJerk(time_budget_s=5.0)
    outcome = planner.plan(task, time.perf_counter() + 5.0)
    traj = outcome.trajectory
    assert traj is not None, outcome.failure
    _assert_valid_and_executable(task, traj, planner.validator, planner.dynamics)


def test_toppra_torque_jerk_refuses_an_infeasible_task():
    task = Task("too-heavy", SRDF_DEFAULT.copy(), SRDF_DEFAULT + 0.3 * np.eye(7)[0], 40.0, [TABLE])
    outcome = ToppraTorqueJerk(time_budget_s=2.0).plan(task, time.perf_counter() + 2.0)
    assert outcome.trajectory is None and "static torque" in outcome.failure


def test_a_path_near_the_static_torque_limit_is_timed(dynamics, validator):
    """A path the diffusion planner's chain gave in a shelf at 5 kg (tests/data), whose interior holds
    the payload at rest within 1.5% of tau_max: where rest needs more than the scaled limit, the motion
    still gets only a share of the room left, so that backing off slows it there too, and the timing
    is valid and executable (with the whole room it broke the torque limit between gridpoints at every
    limit scale tried)."""
    import json
    from pathlib import Path

    from pipeline.core.robot import TAU_MAX
    from pipeline.core.tasks import parse_tasks

    doc = json.loads((Path(__file__).parent / "data" / "near_static_limit_path.json").read_text())
    (task,) = parse_tasks(doc["tasks"])
    q = np.asarray(doc["q"])
    rest = np.abs(dynamics.static_torque(q, task.payload_kg)) / TAU_MAX
    assert 0.98 < rest.max() < 1.0
    result = time_optimal_timing(task, q, dynamics, samples=len(q), limit_scale=0.995)
    assert result.trajectory is not None, result.failure
    _assert_valid_and_executable(task, result.trajectory, validator, dynamics)


def test_a_path_whose_backed_off_limits_left_no_room_for_motion_is_timed(dynamics, validator):
    """A path the diffusion planner's chain gave on an under-table task at 5 kg (tests/data): timed at
    0.97 of the limits, the first timing broke an acceleration limit at 1 kHz and the backoff went to
    0.77, where one gridpoint holds the payload at rest just under the scaled limit. With no room left
    there for motion the profile crawled (2e7 s, refused by `max_duration_s` before its 1 kHz stream
    is built); the motion's floor of the room keeps it a few seconds, valid and executable."""
    import json
    from pathlib import Path

    from pipeline.core.tasks import parse_tasks

    doc = json.loads((Path(__file__).parent / "data" / "crawl_path.json").read_text())
    (task,) = parse_tasks(doc["tasks"])
    q = np.asarray(doc["q"])
    result = time_optimal_timing(task, q, dynamics, samples=len(q), limit_scale=0.97)
    assert result.trajectory is not None, result.failure
    assert result.trajectory.t[-1] < 5.0
    _assert_valid_and_executable(task, result.trajectory, validator, dynamics)
    crawl = time_optimal_timing(task, q, dynamics, samples=len(q), limit_scale=0.97,
                                config=TimeOptimalConfig(motion_floor=0.0))
    assert crawl.trajectory is None and "longer than max_duration_s" in crawl.failure
