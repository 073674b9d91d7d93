"""The refinement chain (`pipeline.refine.Refiner`) on paths of real tasks, and the `ompl-refine` method
that sends OMPL's RRTConnect paths through it."""

from __future__ import annotations

import time

import numpy as np
import pytest

from pipeline.core.robot import NDOF, Q_MAX, Q_MIN, TAU_MAX
from pipeline.core.scene import Box
from pipeline.core.tasks import Task
from pipeline.core.validity import Validator, first_collision
from pipeline.planners.base import Trajectory
from pipeline.refine import (COLLISION_FAILURE, REPAIR_FALLBACK_SCALE, REPAIR_LIMIT_SCALE, STATIC_TORQUE_FAILURE,
                             RefineConfig, Refiner)
from pipeline.task_sampler import TABLE


@pytest.fixture(scope="module")
def validator() -> Validator:
    return Validator()


@pytest.fixture(scope="module")
def refiner(validator) -> Refiner:
    return Refiner(dynamics=validator.dynamics)


def straight(task: Task, n: int = 64) -> np.ndarray:
    """The straight joint-space path from start to goal, as a batch of one (1, n, 7)."""
    return np.linspace(task.start, task.goal, n)[None]


def test_straight_line_of_a_real_task_becomes_a_valid_trajectory(spec_tasks, refiner, validator):
    """A free straight path of a reference task, positions only: its derivatives are re-derived, the
    timing is as short as the limits allow, and the validator accepts it. A longer duration asked for
    is kept; a shorter one than the limits allow is not."""
    task = spec_tasks["h424242-0000"]
    assert first_collision(task, straight(task)[0]) < 0
    (fastest,) = list(refiner.refine(task, straight(task)))
    assert isinstance(fastest, Trajectory), fastest
    assert fastest.q.shape == fastest.qd.shape == fastest.qdd.shape == (64, NDOF)
    assert np.allclose(fastest.q[[0, -1]], [task.start, task.goal], atol=1e-12) and np.allclose(fastest.qd[[0, -1]], 0, atol=1e-9)
    verdict = validator.check(task, fastest.t, fastest.q, fastest.qd, fastest.qdd)
    assert verdict.valid, verdict.reason
    t_min = fastest.t[-1]
    slow, clipped = refiner.refine(task, np.repeat(straight(task), 2, axis=0), durations=[3.0 * t_min, 0.5 * t_min])
    assert slow.t[-1] == pytest.approx(3.0 * t_min) and clipped.t[-1] == pytest.approx(t_min)
    assert validator.check(task, slow.t, slow.q, slow.qd, slow.qdd).valid
    # a slower timing of the same path is the same path (to the rounding of a batch of two): uniform
    # scaling leaves the positions alone
    assert np.allclose(slow.q, fastest.q, atol=1e-12, rtol=0)


@pytest.mark.parametrize("task_id", ["h424242-0001-blocked", "h424242-0004"])
def test_a_path_through_an_obstacle_is_freed_by_the_avoidance_or_reported(spec_tasks, refiner, validator, task_id):
    """A straight path through a box: without time for the avoidance it is reported as colliding;
    with it the candidate is either a trajectory whose path is free (and valid) with the task's
    endpoints, or still reported as colliding, never a colliding trajectory."""
    task = spec_tasks[task_id]
    line = straight(task)
    assert first_collision(task, line[0]) >= 0
    assert list(refiner.refine(task, line)) == [COLLISION_FAILURE]
    candidates = list(refiner.refine(task, line, avoid_until=time.perf_counter() + 30.0))
    assert 1 <= len(candidates) <= 3  # the path avoided, and its escape version (free, or avoided too)
    for moved in candidates:
        if isinstance(moved, str):
            assert moved == COLLISION_FAILURE
            continue
        assert first_collision(task, moved.q) < 0
        assert np.allclose(moved.q[0], task.start, atol=1e-12) and np.allclose(moved.q[-1], task.goal, atol=1e-12)
        assert np.all(moved.q >= Q_MIN) and np.all(moved.q <= Q_MAX)
        verdict = validator.check(task, moved.t, moved.q, moved.qd, moved.qdd)
        assert verdict.valid, verdict.reason


def test_avoidance_frees_the_blocked_straight_path(spec_tasks, refiner):
    """The reference task whose straight path a box blocks is one the covariant avoidance solves."""
    task = spec_tasks["h424242-0001-blocked"]
    no_escape = Refiner(RefineConfig(escape_m=0.0), refiner.dynamics)
    (moved,) = list(no_escape.refine(task, straight(task), avoid_until=time.perf_counter() + 30.0))
    assert isinstance(moved, Trajectory) and first_collision(task, moved.q) < 0, moved


# a straight line between these cannot hold 9 kg at rest in its middle (the wrist at 1.8x its limit)
REPAIR_START = np.array([-0.3269, -0.1707, -0.375, -2.6584, -0.1037, 2.4966, 0.8852])
REPAIR_GOAL = np.array([-2.6095, -1.7628, 1.384, -1.403, 1.7936, 1.4224, -1.2976])


def test_a_path_that_cannot_hold_the_payload_at_rest_is_repaired(validator):
    """A straight path whose middle cannot hold 9 kg at rest (the wrist at 1.8x its limit): no timing
    can make it valid, so without the repair it is dropped with that reason; with it the path's
    static torque comes under the repair's threshold and the trajectory is valid."""
    start, goal = REPAIR_START, REPAIR_GOAL
    task = Task("repair", start, goal, 9.0, [TABLE])
    line = straight(task)
    assert np.max(np.abs(validator.dynamics.static_torque(line[0], 9.0)) / TAU_MAX) > 1.7
    assert list(Refiner(RefineConfig(repair_steps=0), validator.dynamics).refine(task, line)) == [STATIC_TORQUE_FAILURE]
    (repaired,) = list(Refiner(RefineConfig(), validator.dynamics).refine(task, line))
    assert isinstance(repaired, Trajectory), repaired
    assert np.max(np.abs(validator.dynamics.static_torque(repaired.q, 9.0)) / TAU_MAX) <= 1.0
    assert np.max(np.abs(validator.dynamics.static_torque(repaired.q[1:-1], 9.0)) / TAU_MAX) < REPAIR_FALLBACK_SCALE + 0.01
    verdict = validator.check(task, repaired.t, repaired.q, repaired.qd, repaired.qdd)
    assert verdict.valid, verdict.reason


def _zigzag(corners: int, payload_kg: float):
    """A task and a joint-space zigzag path for it: the elbow (joint 4) swings +-0.25 rad at `corners`
    corners while the shoulder pan turns 1.2 rad, densified to 0.25 rad."""
    from pipeline.core.scene import densify

    start = np.array([0.0, -0.3, 0.0, -2.2, 0.0, 2.0, 0.8])
    goal = start + np.array([1.2, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0])
    n = corners + 1
    points = [start + (goal - start) * i / n + np.eye(NDOF)[3] * (0.25 if i % 2 else -0.25) for i in range(1, n)]
    return Task("zigzag", start, goal, payload_kg, [TABLE]), densify(np.vstack([start, *points, goal]), 0.25)


def test_the_time_optimal_timing_of_a_winding_path_is_shorter_on_denser_samples_and_grid(validator):
    """A zigzag of nine corners at 7 kg: the time-optimal timing on 256 samples and 240 grid points
    backs off its limits less after the final check and finishes sooner than on the default 64 samples
    and 80 points (no retry); both are valid (SPEC 6) and executable at 1 kHz (SPEC 8). Fifteen corners at
    3 kg back the sparse timing off below `time_optimal_retry_below`: the default then retries densely
    and keeps the dense timing, shorter."""
    from pipeline.core.execution import check_executable
    from pipeline.refine.timing import time_optimal_path_timing

    dense_cfg = RefineConfig(time_optimal_samples=256, time_optimal_gridpoints=240)
    sparse_cfg = RefineConfig(time_optimal_retry_below=0.0)
    task, path = _zigzag(9, 7.0)
    dense = time_optimal_path_timing(task, path, validator.dynamics, dense_cfg)
    sparse = time_optimal_path_timing(task, path, validator.dynamics, sparse_cfg)
    for traj in (dense, sparse):
        assert traj is not None
        assert validator.check(task, traj.t, traj.q, traj.qd, traj.qdd).valid
        assert check_executable(task, traj.t, traj.q, traj.qd, traj.qdd, validator.dynamics).executable
    assert len(dense.t) == 256 and len(sparse.t) == 64
    assert dense.t[-1] < 0.95 * sparse.t[-1], (dense.t[-1], sparse.t[-1])
    assert time_optimal_path_timing(task, path, validator.dynamics, RefineConfig()).t[-1] == sparse.t[-1]  # no retry

    task, path = _zigzag(15, 3.0)
    sparse = time_optimal_path_timing(task, path, validator.dynamics, sparse_cfg)
    retried = time_optimal_path_timing(task, path, validator.dynamics, RefineConfig())
    assert len(retried.t) == RefineConfig().time_optimal_retry_samples
    assert retried.t[-1] < 0.95 * sparse.t[-1], (retried.t[-1], sparse.t[-1])
    assert validator.check(task, retried.t, retried.q, retried.qd, retried.qdd).valid


def test_the_repair_falls_back_where_its_aim_cannot_hold(validator):
    """The repair task's goal holds 9 kg with its shoulder (joint 2) at 0.98 of its limit: aiming at
    REPAIR_LIMIT_SCALE (0.9) there moves the states next to the goal, and the re-derivation pulls them
    back over the limit, so without the fallback the path is dropped; with it the path is repaired
    again at REPAIR_FALLBACK_SCALE and valid. Where the endpoints hold the payload within the aim, the
    repair keeps its headroom: the same path at 6 kg (its middle at 1.26x) ends under 0.9, not 0.985."""
    task = Task("repair", REPAIR_START, REPAIR_GOAL, 9.0, [TABLE])
    at_goal = np.abs(validator.dynamics.static_torque(REPAIR_GOAL[None], 9.0)[0]) / TAU_MAX
    assert REPAIR_LIMIT_SCALE < at_goal.max() < REPAIR_FALLBACK_SCALE
    no_fallback = RefineConfig(repair_fallback_scale=REPAIR_LIMIT_SCALE)
    assert list(Refiner(no_fallback, validator.dynamics).refine(task, straight(task))) == [STATIC_TORQUE_FAILURE]
    (repaired,) = list(Refiner(RefineConfig(), validator.dynamics).refine(task, straight(task)))
    assert isinstance(repaired, Trajectory), repaired
    assert validator.check(task, repaired.t, repaired.q, repaired.qd, repaired.qdd).valid

    light = Task("repair-6kg", REPAIR_START, REPAIR_GOAL, 6.0, [TABLE])
    line = straight(light)
    before = np.abs(validator.dynamics.static_torque(line[0, 1:-1], 6.0)) / TAU_MAX
    ends = np.abs(validator.dynamics.static_torque(np.stack([REPAIR_START, REPAIR_GOAL]), 6.0)) / TAU_MAX
    assert before.max() > 1.0 and ends.max() < REPAIR_LIMIT_SCALE
    (timed,) = list(Refiner(RefineConfig(), validator.dynamics).refine(light, line))
    assert isinstance(timed, Trajectory), timed
    after = np.abs(validator.dynamics.static_torque(timed.q[1:-1], 6.0)) / TAU_MAX
    assert after.max() <= REPAIR_LIMIT_SCALE + 0.01, after.max()


def test_an_avoided_path_that_cannot_hold_the_payload_is_repaired_again(validator):
    """The 9 kg repair task with a box where the repaired path's wrist passes: the avoidance frees the
    path but knows no torque, so without the second repair every candidate fails on static torque;
    with it (the default) every candidate is a valid trajectory."""
    start, goal = REPAIR_START, REPAIR_GOAL
    task = Task("repair-avoid", start, goal, 9.0, [TABLE, Box((0.239, -0.295, 0.617), (0.05, 0.05, 0.05), (0, 0, 0, 1))])
    line = straight(task)
    assert first_collision(task, line[0]) >= 0
    without = Refiner(RefineConfig(repair_after_avoid=False), validator.dynamics)
    assert list(without.refine(task, line, avoid_until=time.perf_counter() + 30.0)) == [STATIC_TORQUE_FAILURE] * 2
    candidates = list(Refiner(RefineConfig(), validator.dynamics).refine(task, line, avoid_until=time.perf_counter() + 30.0))
    assert len(candidates) == 2
    for moved in candidates:
        assert isinstance(moved, Trajectory), moved
        assert first_collision(task, moved.q) < 0
        verdict = validator.check(task, moved.t, moved.q, moved.qd, moved.qdd)
        assert verdict.valid, verdict.reason


def test_a_repair_that_collides_again_is_avoided_and_repaired_again(validator):
    """The 9 kg repair task with a box just above where the repaired path's hand passes (not on the
    straight path): the repaired path collides, the avoidance frees it and the second repair puts it
    back into the box, so by default every candidate is left unrepaired and fails on static torque;
    with `repair_avoid_rounds` the repair and the avoidance alternate until both hold."""
    box = Box((0.4203, -0.088, 0.5904), (0.05, 0.05, 0.05), (0, 0, 0, 1))
    task = Task("repair-avoid-rounds", REPAIR_START, REPAIR_GOAL, 9.0, [TABLE, box])
    line = straight(task)
    assert first_collision(task, line[0]) < 0
    default = Refiner(RefineConfig(), validator.dynamics)
    assert list(default.refine(task, line, avoid_until=time.perf_counter() + 30.0)) == [STATIC_TORQUE_FAILURE] * 2
    rounds = Refiner(RefineConfig(repair_avoid_rounds=2), validator.dynamics)
    candidates = list(rounds.refine(task, line, avoid_until=time.perf_counter() + 30.0))
    assert len(candidates) == 2
    for moved in candidates:
        assert isinstance(moved, Trajectory), moved
        verdict = validator.check(task, moved.t, moved.q, moved.qd, moved.qdd)
        assert verdict.valid, verdict.reason


def test_sampled_derivatives_are_projected_and_kept_consistent(spec_tasks, refiner, validator):
    """Positions with velocity and acceleration channels that disagree with them (as a sampler's do) come
    out integrating consistently (SPEC 6.4 after the timing) and start and end at rest."""
    task = spec_tasks["h424242-0000"]
    rng = np.random.default_rng(0)
    q = straight(task).repeat(3, axis=0) + rng.normal(0.0, 0.01, (3, 64, NDOF))
    dq, ddq = rng.normal(0.0, 1.0, q.shape), rng.normal(0.0, 10.0, q.shape)
    out = list(refiner.refine(task, q, dq, ddq, durations=np.full(3, 2.0)))
    assert len(out) == 3
    for traj in out:
        assert isinstance(traj, Trajectory), traj
        assert np.allclose(traj.q[[0, -1]], [task.start, task.goal], atol=1e-9)
        h = np.diff(traj.t)[:, None]
        assert np.allclose(np.diff(traj.q, axis=0), h / 2 * (traj.qd[1:] + traj.qd[:-1]), atol=1e-9)
        assert validator.check(task, traj.t, traj.q, traj.qd, traj.qdd).valid


def test_time_optimal_timing_hook_gives_valid_executable_and_shorter_trajectories(spec_tasks, validator):
    """`RefineConfig.timing = "time-optimal"` at every candidate times the refined path with
    `pipeline.refine.time_optimal.time_optimal_trajectory`: valid (SPEC 6) and executable at 1 kHz
    (SPEC 8), and shorter than the uniform scaling of the same path, which is one of the timings it
    chooses among. A longer duration asked for stretches it, still valid."""
    from pipeline.core.execution import check_executable

    task = spec_tasks["h424242-0001"]
    (uniform,) = Refiner(RefineConfig(), validator.dynamics).refine(task, straight(task))
    optimal_refiner = Refiner(RefineConfig(timing="time-optimal", time_optimal_stage="candidate"), validator.dynamics)
    (optimal,) = optimal_refiner.refine(task, straight(task))
    assert isinstance(uniform, Trajectory) and isinstance(optimal, Trajectory), (uniform, optimal)
    assert validator.check(task, optimal.t, optimal.q, optimal.qd, optimal.qdd).valid
    verdict = check_executable(task, optimal.t, optimal.q, optimal.qd, optimal.qdd, validator.dynamics)
    assert verdict.executable, verdict.reason
    assert optimal.t[-1] < uniform.t[-1], (optimal.t[-1], uniform.t[-1])
    (slow,) = optimal_refiner.refine(task, straight(task), durations=[2.0 * uniform.t[-1]])
    assert slow.t[-1] == pytest.approx(2.0 * uniform.t[-1])
    assert validator.check(task, slow.t, slow.q, slow.qd, slow.qdd).valid


def test_time_optimal_timing_at_acceptance_times_only_the_accepted_candidate(spec_tasks, validator):
    """With the time-optimal timing at acceptance (the default stage), `refine` yields the uniform
    timing (the screen) and `accept` returns the same path timed time-optimally: shorter, valid and
    executable at 1 kHz, ending at the task's goal; its acceptance reuses the timing's own SPEC 8 check."""
    from pipeline.core.execution import check_executable

    task = spec_tasks["h424242-0001"]
    uniform_refiner = Refiner(RefineConfig(), validator.dynamics)
    refiner = Refiner(RefineConfig(timing="time-optimal"), validator.dynamics)
    (screened,) = refiner.refine(task, straight(task))
    (uniform,) = uniform_refiner.refine(task, straight(task))
    assert np.array_equal(screened.t, uniform.t) and np.array_equal(screened.q, uniform.q)
    accepted = refiner.accept(task, screened)
    assert isinstance(accepted, Trajectory), accepted
    assert accepted.t[-1] < uniform_refiner.accept(task, uniform).t[-1]
    assert not np.array_equal(accepted.q, screened.q)  # resampled along the path: the time-optimal timing's own
    from pipeline.core import execution

    checked = list(execution._MEMO)  # the timing's own final SPEC 8 check of these bytes is remembered:
    assert check_executable(task, accepted.t, accepted.q, accepted.qd, accepted.qdd, validator.dynamics).executable
    assert set(execution._MEMO) == set(checked)  # a memo hit: no new entry
    assert validator.check(task, accepted.t, accepted.q, accepted.qd, accepted.qdd).valid
    assert np.allclose(accepted.q[-1], task.goal)


def test_a_valid_candidate_that_is_not_executable_is_slowed_down_until_it_is(spec_tasks, validator):
    """SPEC 8 at 1 kHz between the samples: a straight path of 8 states timed at the limits is SPEC 6
    valid but its command stream's velocity breaks the limit between samples. `accept` returns it
    slowed down uniformly (same positions, longer), valid and executable; with `require_executable`
    off, as it was. An invalid candidate is dropped with its SPEC 6 reason."""
    from pipeline.core.execution import check_executable

    task = spec_tasks["h424242-0003"]
    refiner = Refiner(RefineConfig(), validator.dynamics)
    (fast,) = refiner.refine(task, straight(task, 8))
    assert validator.check(task, fast.t, fast.q, fast.qd, fast.qdd).valid
    before = check_executable(task, fast.t, fast.q, fast.qd, fast.qdd, validator.dynamics)
    assert not before.executable and "velocity" in before.reason
    accepted = refiner.accept(task, fast)
    assert isinstance(accepted, Trajectory), accepted
    assert accepted.t[-1] > fast.t[-1] and np.array_equal(accepted.q, fast.q)
    assert check_executable(task, accepted.t, accepted.q, accepted.qd, accepted.qdd, validator.dynamics).executable
    assert validator.check(task, accepted.t, accepted.q, accepted.qd, accepted.qdd).valid
    assert Refiner(RefineConfig(require_executable=False), validator.dynamics).accept(task, fast) is fast
    too_fast = Trajectory(fast.t / 2.0, fast.q, fast.qd * 2.0, fast.qdd * 4.0)
    assert refiner.accept(task, too_fast).startswith("SPEC 6.")


def test_slowdown_factor_follows_each_limit_and_gives_up_on_positions():
    from pipeline.core.execution import ExecutionVerdict
    from pipeline.refine.executable import slowdown_factor

    inside = {"position": -0.1, "velocity": 0.5, "acceleration": 0.9, "jerk": 0.3, "torque": 0.7}
    assert slowdown_factor(ExecutionVerdict(True, "", inside)) == 1.0
    assert slowdown_factor(ExecutionVerdict(False, "v", {**inside, "velocity": 1.5})) == pytest.approx(1.5)
    assert slowdown_factor(ExecutionVerdict(False, "a", {**inside, "acceleration": 2.25})) == pytest.approx(1.5)
    assert slowdown_factor(ExecutionVerdict(False, "j", {**inside, "jerk": 8.0}), margin=1.0) == pytest.approx(2.0)
    assert slowdown_factor(ExecutionVerdict(False, "j", {**inside, "jerk": 8.0}), margin=1.331) == pytest.approx(2.2)
    assert slowdown_factor(ExecutionVerdict(False, "p", {**inside, "position": 1e-3})) == float("inf")


def test_bad_shapes_and_settings_give_a_clear_value_error(spec_tasks, refiner):
    task = spec_tasks["h424242-0000"]
    line = straight(task)
    with pytest.raises(ValueError, match=r"q must be a batch of paths \(B, N, 7\)"):
        refiner.refine(task, line[0])
    with pytest.raises(ValueError, match=r"q must be a batch"):
        refiner.refine(task, line[..., :6])
    with pytest.raises(ValueError, match="dq must have the paths' shape"):
        refiner.refine(task, line, line[:, :10], line)
    with pytest.raises(ValueError, match="dq and ddq"):
        refiner.refine(task, line, dq=line)
    with pytest.raises(ValueError, match="durations"):
        refiner.refine(task, line, durations=[1.0, 2.0])
    with pytest.raises(ValueError, match="durations are required"):
        Refiner(RefineConfig(retime=False)).refine(task, line)
    with pytest.raises(ValueError, match="timing"):
        RefineConfig(timing="fastest")
    with pytest.raises(ValueError, match="time_optimal_stage"):
        RefineConfig(timing="time-optimal", time_optimal_stage="later")
    with pytest.raises(ValueError, match="avoid_steps"):
        RefineConfig(avoid_steps=-1)


# ---------------------------------------------------------------------------------------- ompl-refine
SRDF_DEFAULT = np.array([0.0, -0.785398, 0.0, -2.35619, 0.0, 1.5707, 0.785398])
WALL = Box(center=(0.32, 0.09, 0.25), half_extents=(0.03, 0.03, 0.25))  # blocks the direct yaw of the arm


def _tabletop(task_id: str, payload_kg: float, obstacles=()) -> Task:
    goal = SRDF_DEFAULT.copy()
    goal[0] += 0.6
    return Task(task_id, SRDF_DEFAULT.copy(), goal, payload_kg, [TABLE, *obstacles])


def test_resampling_by_arc_length_stays_on_the_path():
    from pipeline.planners.ompl_refine import resample_by_arc_length

    corner = np.array([np.zeros(7), np.eye(7)[0], np.eye(7)[0] + np.eye(7)[1]])  # two unit legs at a right angle
    q = resample_by_arc_length(corner, 64, "uniform")
    assert q.shape == (64, 7) and np.array_equal(q[0], corner[0]) and np.array_equal(q[-1], corner[-1])
    assert np.allclose(q[:, 0] + q[:, 1], np.linspace(0.0, 2.0, 64))  # equal steps of arc length along the legs
    assert np.all((q[:, 0] == 1.0) | (q[:, 1] == 0.0))  # on one leg or the other
    eased = resample_by_arc_length(corner, 64)  # min-jerk: short steps near both ends
    steps = np.linalg.norm(np.diff(eased, axis=0), axis=1)
    assert steps[0] < 0.01 * steps[31] and steps[-1] < 0.01 * steps[31]
    assert resample_by_arc_length(np.zeros((3, 7)), 64) is None


def test_ompl_refine_solves_a_tabletop_detour_and_refuses_an_unholdable_payload(validator):
    from pipeline.planners import METHODS, make_planner
    from pipeline.planners.base import run_task

    assert "ompl-refine" in METHODS
    planner = make_planner("ompl-refine", budget_s=10.0)
    task = _tabletop("detour", 3.0, [WALL])
    assert first_collision(task, straight(task)[0]) >= 0  # the straight motion is blocked
    row = run_task(planner, task, validator)
    assert row["success"], row["failure"]
    cfg = planner.config.refine  # 64 samples, or 256 where the timing had to back its limits off far
    assert row["method"] == "ompl-refine" and row["info"]["attempts"] >= 1
    assert len(row["t"]) in (cfg.time_optimal_samples, cfg.time_optimal_retry_samples)
    heavy = planner.plan(_tabletop("heavy", 30.0), time.perf_counter() + 10.0)
    assert heavy.trajectory is None and "static torque at start/goal" in heavy.failure and "30" in heavy.failure
    assert heavy.info["attempts"] == 0


def test_sphere_collision_cost_is_the_sum_over_every_sphere_and_box():
    """`spheres.collision_cost` (one matrix product for all boxes, far boxes left out) equals the sum of
    relu(radius + margin - signed distance)^2 taken pair by pair in numpy, with boxes turned, far away,
    or none near at all; its gradient is finite and zero where nothing is near."""
    import torch

    from pipeline.core.spheres import TorchPanda, boxes_tensor, collision_cost

    rng = np.random.default_rng(3)
    panda = TorchPanda(torch.float64)
    boxes = [TABLE, Box((0.5, 0.1, 0.4), (0.2, 0.05, 0.3), (0.0, 0.0, 0.38268343, 0.92387953)),
             Box((0.3, -0.3, 0.6), (0.1, 0.1, 0.1), (0.2, 0.4, 0.1, 0.8869)), Box((9.0, 9.0, 9.0), (0.1, 0.1, 0.1))]
    q = torch.tensor(rng.uniform(Q_MIN, Q_MAX, (3, 5, 7)), requires_grad=True)
    cost = collision_cost(panda, q, boxes_tensor(boxes, torch.float64), 0.05)
    pts = panda.spheres(q).detach().numpy()
    radius = panda.sphere_radius.numpy()
    expected = np.zeros(3)
    for box in boxes:
        rot = box.placement().rotation
        local = np.abs((pts - np.asarray(box.center)) @ rot) - np.asarray(box.half_extents)
        sd = np.linalg.norm(np.maximum(local, 0.0), axis=-1) + np.minimum(local.max(axis=-1), 0.0)
        expected += (np.maximum(radius + 0.05 - sd, 0.0) ** 2).sum(axis=(1, 2))
    assert np.allclose(cost.detach().numpy(), expected, rtol=1e-9, atol=1e-12) and expected.min() > 0
    far = collision_cost(panda, q, boxes_tensor(boxes[3:], torch.float64), 0.05)
    (grad,) = torch.autograd.grad(cost.sum() + far.sum(), q)
    assert far.detach().numpy().tolist() == [0.0] * 3 and torch.isfinite(grad).all() and grad.abs().sum() > 0


def test_escape_moves_retreat_the_hand_and_reanchor_paths_on_the_retreats():
    """A bin task's ends get retreats: the TCP `escape_m` away, orientation kept, the straight move to
    them collision-free; a path re-anchored on them starts and ends at the task's ends at rest, passes
    near the retreats, and is free where the straight joint path through the bin collides."""
    from pipeline.core.robot import load_panda
    from pipeline.refine.escape import escape_paths, retreats
    from pipeline.task_sampler import sample_task

    panda = load_panda()
    task = sample_task("bin-test", np.random.default_rng(11), 3.0, family="bin")
    cfg = RefineConfig()
    ends = retreats(task, cfg.escape_m, panda)
    assert all(end is not None for end in ends)
    for q_end, q_r in zip((task.start, task.goal), ends):
        a, b = panda.tcp_pose(q_end), panda.tcp_pose(q_r)
        assert np.linalg.norm(b.translation - a.translation) == pytest.approx(cfg.escape_m, abs=1e-3)
        assert np.allclose(a.rotation, b.rotation, atol=1e-3)
        assert first_collision(task, np.linspace(q_end, q_r, 8)) < 0
    line = straight(task)
    q, dq, ddq = escape_paths(task, line, ends, cfg)
    assert q.shape == line.shape and np.allclose(q[0, 0], task.start) and np.allclose(q[0, -1], task.goal)
    assert np.allclose(dq[0, [0, -1]], 0) and np.allclose(ddq[0, [0, -1]], 0)
    n_a = int(round(cfg.escape_fraction * len(line[0])))
    assert np.abs(q[0, n_a] - ends[0]).max() < 0.1
    assert first_collision(task, line[0]) >= 0 and first_collision(task, q[0]) < 0


def test_the_refinement_clamps_inside_the_joint_limits_also_in_float32():
    """The avoidance clamps in float32, whose nearest values to the limits lie up to 6e-8 rad outside
    them; its limits, and the others' clamps, stay inside (SPEC 6.3 and the 1 kHz stream of SPEC 8)."""
    import torch

    from pipeline.core.robot import Q_MAX, Q_MIN
    from pipeline.refine.limits import Q_HI, Q_LO

    assert np.any(torch.tensor(Q_MAX, dtype=torch.float32).double().numpy() > Q_MAX)  # the rounding is real
    lo32 = torch.tensor(Q_LO, dtype=torch.float32).double().numpy()
    hi32 = torch.tensor(Q_HI, dtype=torch.float32).double().numpy()
    assert np.all(lo32 > Q_MIN) and np.all(hi32 < Q_MAX) and np.all(hi32 - lo32 > 0.05)


def test_the_fallback_method_keeps_the_diffusion_plan_and_falls_back_to_ompl_when_the_samples_fail(validator):
    """`diffusion-ddim+ompl-refine`: a free task is the diffusion planner's; when the diffusion planner
    returns nothing (here, by a sampler given no samples to draw), OMPL's refined path is returned, the
    fallback starting as soon as the diffusion planner gives up, not at the end of its share of the
    budget; a payload no endpoint can hold is refused at once, with no fallback."""
    from pipeline.diffusion.sampling import DiffusionPlanner, SamplerConfig, default_checkpoint
    from pipeline.planners import METHODS, make_planner
    from pipeline.planners.base import run_task
    from pipeline.planners.fallback import FallbackPlanner
    from pipeline.planners.ompl_refine import OmplRefine

    assert "diffusion-ddim+ompl-refine" in METHODS
    hybrid = make_planner("diffusion-ddim+ompl-refine", checkpoint=str(default_checkpoint("one-hot")), budget_s=4.0)
    hybrid.prepare()
    row = run_task(hybrid, _tabletop("free", 3.0), validator)
    assert row["success"], row["failure"]
    assert row["method"] == "diffusion-ddim+ompl-refine/one-hot" and row["info"]["stage"] == "diffusion-ddim/one-hot"
    assert "fallback" not in row["info"]

    empty = DiffusionPlanner(default_checkpoint("one-hot"), "one-hot", SamplerConfig(first_tries=0, batches=0,
                                                                                        own_batches=0))
    fallback = FallbackPlanner(empty, OmplRefine(time_budget_s=10.0), time_budget_s=10.0, diffusion_share=0.25)
    task = _tabletop("detour", 3.0, [WALL])
    row = run_task(fallback, task, validator)
    assert row["success"], row["failure"]
    assert row["info"]["stage"] == "ompl-refine" and row["info"]["primary"]["candidates"] == 0
    assert row["info"]["fallback"]["attempts"] >= 1 and first_collision(task, straight(task)[0]) >= 0
    assert row["info"]["fallback_start_s"] < 0.5  # the share is 2.5 s

    t0 = time.perf_counter()
    heavy = hybrid.plan(_tabletop("heavy", 30.0), t0 + 4.0)
    assert heavy.trajectory is None and "static torque at start/goal" in heavy.failure
    assert "fallback" not in heavy.info and time.perf_counter() - t0 < 1.0
    with pytest.raises(ValueError, match="diffusion_share"):
        FallbackPlanner(empty, OmplRefine(), diffusion_share=1.0)


def test_the_fallback_method_plans_from_the_command_line_with_random_weights(tmp_path):
    """`supernominal plan --method diffusion-ddim+ompl-refine` on the shipped default model, and with
    `--random-weights`: one row per task, named after the method and its encoding; the ablation
    replaces the diffusion part's weights."""
    import pyarrow.parquet as pq
    import torch

    from pipeline.cli import main
    from pipeline.diffusion.sampling import default_checkpoint
    from pipeline.planners import make_planner

    hybrid = make_planner("diffusion-ddim+ompl-refine", checkpoint=str(default_checkpoint("one-hot")))
    before = [t.clone() for t in hybrid.primary.model.state_dict().values()]
    hybrid.randomize_weights(4)
    after = list(hybrid.primary.model.state_dict().values())
    assert any(not torch.equal(a, b) for a, b in zip(before, after))

    tasks = tmp_path / "tasks.json"
    assert main(["tasks", "--n", "2", "--seed", "8", "--payload", "3", "--out", str(tasks)]) == 0
    for extra in ([], ["--random-weights", "4"]):
        out = tmp_path / f"hybrid{len(extra)}.parquet"
        assert main(["plan", str(tasks), "--method", "diffusion-ddim+ompl-refine", "--budget", "2", *extra,
                     "--out", str(out)]) == 0
        table = pq.read_table(out, columns=["method", "success"]).to_pylist()
        assert [r["method"] for r in table] == ["diffusion-ddim+ompl-refine/one-hot"] * 2
