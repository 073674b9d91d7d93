"""Stage `plan`: collision-free joint-space paths by OMPL RRTConnect, simplified and densified.

Deterministic for a seed: termination is bounded by iteration counts (never wall-clock) and OMPL's
generator is seeded once per process (`seed_process`), so each worker process plans one shard.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
from ompl import base as ob
from ompl import geometric as og
from ompl import util as ou

from pipeline.core.robot import NDOF, Q_MAX, Q_MIN
from pipeline.core.scene import CollisionScene, arc_length_knots, densify
from pipeline.core.tasks import Task

_SEEDED: list[int] = []


def seed_process(seed: int) -> None:
    """Seed OMPL's global generator; allowed once per process, before OMPL samples anything."""
    if _SEEDED:
        if _SEEDED[0] != seed:
            raise RuntimeError(f"OMPL already seeded with {_SEEDED[0]} in this process; plan each seed in its own process")
        return
    ou.setLogLevel(ou.LogLevel.LOG_ERROR)
    ou.RNG.setSeed(int(seed) % (2**31 - 1) or 1)
    _SEEDED.append(seed)


@dataclass(frozen=True)
class PlannerConfig:
    max_iterations: int = 20_000  # RRTConnect iterations before giving up
    simplify_iterations: int = 20  # termination checks granted to the path simplifier
    range_rad: float = 0.0  # RRTConnect extension length (0 = OMPL's default)
    resolution_rad: float = 0.04  # motion-validation step, as a length in joint space (L2)
    clearance_m: float = 0.004  # boxes grown by this for planning only (the planners keep 2 mm by default; on
    # 40 held-out procedural scene tasks at 5 and 7 kg, 4 mm solved as many or more than 10 mm, with a
    # shorter planning-time tail). The data stages pass their own (`data.clearance_m`)
    densify_rad: float = 0.05  # max-norm spacing of the returned waypoints


@dataclass
class PlannedPath:
    waypoints: np.ndarray | None  # (K, 7) or None on failure
    iterations: int
    failure: str = ""


class _CountingCondition:
    """OMPL's termination condition: after `limit` checks, or once `deadline` (time.perf_counter) passes."""

    def __init__(self, limit: int, deadline: float | None = None):
        self.limit, self.count, self.deadline = limit, 0, deadline
        self.timed_out = False

    def __call__(self) -> bool:
        self.count += 1
        if self.deadline is not None and time.perf_counter() >= self.deadline:
            self.timed_out = True
            return True
        return self.count > self.limit


def _set_state(state, q) -> None:
    for i in range(NDOF):
        state[i] = float(q[i])


def plan_path(task: Task, config: PlannerConfig = PlannerConfig(), scene: CollisionScene | None = None,
              inflation: np.ndarray | None = None, deadline: float | None = None) -> PlannedPath:
    """RRTConnect from task.start to task.goal against the task's obstacles: each box inflated by
    `inflation` (K,) (the planners': `core.clearance.planning_inflation`), or by default all of them by
    `config.clearance_m`, unless an endpoint is then in collision (the data stages' planning), or
    against a given `scene`. RRTConnect stops after `config.max_iterations` termination checks (the
    data stages' deterministic budget) or at `deadline` (time.perf_counter; a planner's budget)."""
    if scene is None:
        if inflation is None:
            scene = CollisionScene(list(task.obstacles), margin=config.clearance_m)
        else:
            scene = CollisionScene([b.inflated(float(e)) for b, e in zip(task.obstacles, inflation)])
    if (scene.margin > 0 or inflation is not None) and (scene.in_collision(task.start) or scene.in_collision(task.goal)):
        scene = CollisionScene(list(task.obstacles))  # an endpoint in an inflated box: plan without them
    if scene.in_collision(task.start):
        return PlannedPath(None, 0, "start in collision")
    if scene.in_collision(task.goal):
        return PlannedPath(None, 0, "goal in collision")

    space = ob.RealVectorStateSpace(NDOF)
    bounds = ob.RealVectorBounds(NDOF)
    for i in range(NDOF):
        bounds.setLow(i, float(Q_MIN[i]))
        bounds.setHigh(i, float(Q_MAX[i]))
    space.setBounds(bounds)
    ss = og.SimpleSetup(space)
    buf = np.empty(NDOF)

    def is_valid(state) -> bool:
        for i in range(NDOF):
            buf[i] = state[i]
        return not scene.in_collision_broadphase(buf)

    ss.setStateValidityChecker(is_valid)
    si = ss.getSpaceInformation()
    si.setStateValidityCheckingResolution(config.resolution_rad / space.getMaximumExtent())
    start, goal = space.allocState(), space.allocState()
    _set_state(start, task.start)
    _set_state(goal, task.goal)
    ss.setStartAndGoalStates(start, goal)
    planner = og.RRTConnect(si)
    if config.range_rad > 0:
        planner.setRange(config.range_rad)
    ss.setPlanner(planner)

    cond = _CountingCondition(config.max_iterations, deadline)
    ss.solve(ob.PlannerTerminationCondition(cond))
    if not ss.haveExactSolutionPath():
        if cond.timed_out:
            return PlannedPath(None, cond.count, f"no path within the budget ({cond.count} iterations)")
        return PlannedPath(None, cond.count, f"no path within {config.max_iterations} iterations")
    ss.simplifySolution(ob.PlannerTerminationCondition(_CountingCondition(config.simplify_iterations)))
    path = ss.getSolutionPath()
    states = path.getStates()
    raw = np.array([[s[i] for i in range(NDOF)] for s in states])
    raw[0], raw[-1] = task.start, task.goal
    return PlannedPath(smooth_path(raw, scene, config.densify_rad), cond.count)


def arc_length_spline(waypoints: np.ndarray):
    """Clamped cubic spline through waypoints, parameterized by normalized arc length; None if degenerate."""
    from scipy.interpolate import CubicSpline

    knots = arc_length_knots(waypoints)
    return None if knots is None else CubicSpline(knots[1], knots[0], bc_type="clamped")


def smooth_path(raw: np.ndarray, scene: CollisionScene, step: float, max_rounds: int = 6) -> np.ndarray:
    """Dense samples (<= step apart) of a smooth spline through the simplified waypoints that stays
    collision-free; segments of the polyline are subdivided until it does, which converges to the
    checked polyline itself (returned densified if smoothing never clears)."""
    knots = np.asarray(raw, dtype=float)
    for _ in range(max_rounds):
        spline = arc_length_spline(knots)
        if spline is None:
            break
        coarse = spline(np.linspace(0.0, 1.0, 200))
        dense = densify(coarse, step)
        lo_hi = np.all((dense >= Q_MIN) & (dense <= Q_MAX))
        if lo_hi and not any(scene.in_collision_broadphase(q) for q in dense):
            return dense
        mids = 0.5 * (knots[1:] + knots[:-1])
        knots = np.vstack([np.column_stack([knots[:-1], mids]).reshape(-1, NDOF), knots[-1:]])
    return densify(np.asarray(raw, dtype=float), step)
