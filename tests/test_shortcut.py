"""Shortcuts at acceptance (`pipeline.refine.shortcut`): a wiggly free path collapses to its
endpoints, a path around a post keeps feasible segments only, segments that cannot hold the payload
are refused, and `Refiner.accept` returns the faster shortcut timing, valid and executable."""

from __future__ import annotations

import numpy as np
import pytest

from pipeline.core.clearance import keeps_clearance
from pipeline.core.execution import check_executable
from pipeline.core.scene import Box, CollisionScene, densify
from pipeline.core.tasks import Task
from pipeline.core.validity import Validator, first_collision
from pipeline.planners.base import Trajectory
from pipeline.refine import RefineConfig, Refiner
from pipeline.refine.shortcut import SegmentCheck, cut_corners, shortcut_waypoints
from pipeline.task_sampler import TABLE

READY = np.array([0.0, -0.785398, 0.0, -2.35619, 0.0, 1.5707, 0.785398])
TURN = READY + np.r_[1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
POST = Box((0.269, 0.147, 0.487), (0.015, 0.015, 0.06))  # where the hand passes halfway through the turn


@pytest.fixture(scope="module")
def validator() -> Validator:
    return Validator()


def wiggly(start: np.ndarray, goal: np.ndarray, n: int = 64, amplitude: float = 0.15) -> np.ndarray:
    """The straight path with a sine of `amplitude` rad on joints 3 and 5 (zero at both ends)."""
    s = np.linspace(0.0, 1.0, n)[:, None]
    bump = amplitude * np.sin(3 * np.pi * s) * np.eye(7)[[2, 4]].sum(axis=0)
    return start + s * (goal - start) + bump


def over_the_post(n: int = 64) -> np.ndarray:
    """The turn from READY to TURN with the arm lifted over POST on the way (zero lift at both ends)."""
    s = np.linspace(0.0, 1.0, n)[:, None]
    return READY + s * (TURN - READY) + np.sin(np.pi * s) * np.r_[0.0, -0.35, 0.0, 0.5, 0.0, -0.2, 0.0]


def test_a_free_wiggly_path_shortcuts_to_its_endpoints(validator):
    task = Task("free", READY.copy(), TURN.copy(), 3.0, [TABLE])
    q = wiggly(task.start, task.goal)
    assert first_collision(task, q) < 0
    check = SegmentCheck(task, validator.dynamics, 0.01, 0.95)
    waypoints = shortcut_waypoints(q, check)
    assert np.array_equal(waypoints, q[[0, -1]])
    assert check.calls == 1


def test_around_a_post_only_feasible_segments_are_kept(validator):
    """A path that swings the hand over the post: the straight turn would hit it, so the shortcut keeps
    intermediate samples of the path, and every segment it keeps is clear of the grown post."""
    task = Task("post", READY.copy(), TURN.copy(), 3.0, [TABLE, POST])
    q = over_the_post()
    assert first_collision(task, q) < 0
    assert first_collision(task, np.vstack([task.start, task.goal])) >= 0
    check = SegmentCheck(task, validator.dynamics, 0.01, 0.95)
    waypoints = shortcut_waypoints(q, check)
    assert 3 <= len(waypoints) < len(q)
    rows = [int(np.flatnonzero(np.all(q == w, axis=1))[0]) for w in waypoints]
    assert rows[0] == 0 and rows[-1] == len(q) - 1 and rows == sorted(rows)
    grown = CollisionScene([TABLE, POST.inflated(0.01)])
    for a, b, i, j in zip(waypoints[:-1], waypoints[1:], rows[:-1], rows[1:]):
        assert j == i + 1 or not grown.in_collision_batch(densify(np.vstack([a, b]))).any()


def test_a_segment_that_cannot_hold_the_payload_is_refused(validator):
    light = SegmentCheck(Task("light", READY.copy(), TURN.copy(), 3.0, [TABLE]), validator.dynamics, 0.01, 0.95)
    heavy = SegmentCheck(Task("heavy", READY.copy(), TURN.copy(), 40.0, [TABLE]), validator.dynamics, 0.01, 0.95)
    assert light(READY, TURN) and not heavy(READY, TURN)


def test_accept_returns_the_faster_shortcut_timing(validator):
    """The same wiggly candidate accepted with and without the shortcut: with it, shorter, SPEC 6
    valid, executable at 1 kHz, keeping the clearance, from the task's start to its goal."""
    task = Task("free", READY.copy(), TURN.copy(), 6.0, [TABLE])
    with_shortcut = Refiner(RefineConfig(timing="time-optimal"), validator.dynamics)
    without = Refiner(RefineConfig(timing="time-optimal", shortcut=False), validator.dynamics)
    (candidate,) = with_shortcut.refine(task, wiggly(task.start, task.goal)[None])
    assert isinstance(candidate, Trajectory), candidate
    fast, slow = with_shortcut.accept(task, candidate), without.accept(task, candidate)
    assert isinstance(fast, Trajectory) and isinstance(slow, Trajectory), (fast, slow)
    assert fast.t[-1] < 0.9 * slow.t[-1]
    assert validator.check(task, fast.t, fast.q, fast.qd, fast.qdd).valid
    assert check_executable(task, fast.t, fast.q, fast.qd, fast.qdd, validator.dynamics).executable
    assert keeps_clearance(task.obstacles, fast.q).kept
    assert np.allclose(fast.q[[0, -1]], [task.start, task.goal], atol=1e-9)


def test_cut_corners_keeps_the_ends_and_joins_only_feasible_cuts(validator):
    """Around the post, one pass: the cut polyline starts and ends where the shortcut does, is shorter
    in joint space, each of its points lies on a leg of the shortcut, and each segment that joins two
    legs is one that the segment check passed."""
    task = Task("post", READY.copy(), TURN.copy(), 3.0, [TABLE, POST])
    q = over_the_post()
    check = SegmentCheck(task, validator.dynamics, 0.01, 0.95)
    waypoints = shortcut_waypoints(q, check)
    passed = []
    recording = lambda a, b: check(a, b) and (passed.append((a, b)) or True)
    cut = cut_corners(waypoints, recording, rounds=1)
    assert len(cut) > len(waypoints)
    assert np.array_equal(cut[[0, -1]], waypoints[[0, -1]])
    length = lambda w: np.linalg.norm(np.diff(w, axis=0), axis=1).sum()
    assert length(cut) < length(waypoints)

    def leg(x) -> int:  # the shortcut leg x lies on
        for k, (a, b) in enumerate(zip(waypoints[:-1], waypoints[1:])):
            t = np.dot(x - a, b - a) / np.dot(b - a, b - a)
            if -1e-12 <= t <= 1 + 1e-12 and np.allclose(a + t * (b - a), x, atol=1e-9):
                return k
        raise AssertionError(f"{x} lies on no leg of the shortcut")

    joins = [(a, b) for a, b in zip(cut[:-1], cut[1:]) if leg(a) != leg(b) and not
             any(np.array_equal(a, w) or np.array_equal(b, w) for w in waypoints[1:-1])]
    assert joins
    for a, b in joins:
        assert any(np.array_equal(a, p) and np.array_equal(b, r) for p, r in passed)


def test_cut_corners_without_a_feasible_cut_is_the_polyline_itself(validator):
    never = lambda a, b: False
    w = np.vstack([READY, READY + 0.3 * np.eye(7)[0], TURN])
    assert np.array_equal(cut_corners(w, never), w)


def test_accept_around_a_post_is_faster_with_the_corners_cut(validator):
    """The path over the post accepted with and without corner cuts: with them no slower (here faster),
    SPEC 6 valid, executable at 1 kHz and keeping the clearance."""
    task = Task("post", READY.copy(), TURN.copy(), 6.0, [TABLE, POST])
    q = over_the_post()
    cutting = Refiner(RefineConfig(timing="time-optimal"), validator.dynamics)
    plain = Refiner(RefineConfig(timing="time-optimal", corner_rounds=0), validator.dynamics)
    (candidate,) = cutting.refine(task, q[None])
    assert isinstance(candidate, Trajectory), candidate
    fast, slow = cutting.accept(task, candidate), plain.accept(task, candidate)
    assert isinstance(fast, Trajectory) and isinstance(slow, Trajectory), (fast, slow)
    assert fast.t[-1] < slow.t[-1]
    assert validator.check(task, fast.t, fast.q, fast.qd, fast.qdd).valid
    assert check_executable(task, fast.t, fast.q, fast.qd, fast.qdd, validator.dynamics).executable
    assert keeps_clearance(task.obstacles, fast.q).kept


def test_corner_settings_out_of_range_are_refused():
    with pytest.raises(ValueError, match="corner"):
        RefineConfig(corner_rounds=-1)
    with pytest.raises(ValueError, match="corner"):
        RefineConfig(corner_fractions=(0.6,))
