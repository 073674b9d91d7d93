"""What every planning method returns, and the one runner that times and validates it.

A planner turns a task into a trajectory (or a failure) before its deadline; planners that retry
may call the project's Validator to decide whether to keep trying. The runner's own final check
sets `success`: no method can report a trajectory the validator rejects.

Every planner also keeps a clearance (`Planner.clearance_m`, `pipeline.core.clearance`): it returns
only paths that stay that far from every obstacle (less, only from an obstacle an endpoint is itself
closer to). The runner holds each planner to it: a row that breaks it is a failure, never a success.
"""

from __future__ import annotations

import itertools
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from pipeline.core.clearance import DEFAULT_CLEARANCE_M, ROUNDING_M, keeps_clearance, min_clearance
from pipeline.core.scene import Box
from pipeline.core.tasks import Task
from pipeline.core.validity import Validator, Verdict


@dataclass
class Trajectory:
    t: np.ndarray
    q: np.ndarray
    qd: np.ndarray
    qdd: np.ndarray


@dataclass
class PlanOutcome:
    trajectory: Trajectory | None
    failure: str = ""
    info: dict = field(default_factory=dict)  # method-specific counters (attempts, iterations, ...)


class Planner:
    """Base class: subclasses set `name` and implement `plan`."""

    name: str = "planner"
    time_budget_s: float = 10.0
    clearance_m: float = DEFAULT_CLEARANCE_M  # the clearance its paths keep (pipeline.core.clearance)

    def plan(self, task: Task, deadline: float) -> PlanOutcome:  # pragma: no cover - interface
        raise NotImplementedError

    def prepare(self) -> None:
        """Load models, warm caches: called once before timing starts (`warm_up_checks`)."""
        warm_up_checks()


# a small, feasible rest-to-rest task: a 0.2 rad turn of joint 1 from the ready pose, one box far away
_WARM_UP_START = np.array([0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785])
_WARM_UP_TASK = Task("warm-up", _WARM_UP_START, _WARM_UP_START + np.array([0.2, 0, 0, 0, 0, 0, 0]), 3.0,
                     [Box((0.5, 0.5, 0.05), (0.05, 0.05, 0.05))])


def warm_up_checks() -> None:
    """Build, outside any timed plan, what the checks build on first use in a process: the clearance
    model's covering spheres, SciPy's splines (imported by the time-optimal timing), the validator's and
    the 1 kHz check's collision and dynamics data. A planner's first task otherwise pays them inside
    its plan time (`supernominal plan` on three tabletop tasks: 1.25 s for the first, 25-60 ms for the
    next two). Runs the time-optimal timing (SPEC 6 and 8 checks included) and the clearance check on
    one small task; the memos it fills hold only that task's states."""
    from pipeline.core.dynamics import PayloadDynamics
    from pipeline.refine.time_optimal import time_optimal_trajectory

    task = _WARM_UP_TASK
    traj = time_optimal_trajectory(task, np.linspace(task.start, task.goal, 4), PayloadDynamics())
    keeps_clearance(task.obstacles, traj.q if traj is not None else np.array([task.start, task.goal]))


def run_task(planner: Planner, task: Task, validator: Validator) -> dict:
    """One SPEC section 5 row: plan_time_s runs from the task to the first returned trajectory,
    the validation included; success is the validator's verdict at the task's payload, for a
    trajectory that keeps the planner's clearance. Beside the SPEC columns: `clearance_m` (what the
    planner promised) and `min_clearance_m` (the exact minimum along a valid row's densified path)."""
    t0 = time.perf_counter()
    try:
        outcome = planner.plan(task, t0 + planner.time_budget_s)
    except Exception as exc:  # a planner crash is a failed attempt, recorded, never a success
        outcome = PlanOutcome(None, f"planner error: {type(exc).__name__}: {exc}")
    traj = outcome.trajectory
    verdict: Verdict | None = None
    if traj is not None:
        verdict = validator.check(task, traj.t, traj.q, traj.qd, traj.qdd)
    elapsed = time.perf_counter() - t0
    success = bool(verdict is not None and verdict.valid)
    failure = "" if success else (outcome.failure or (f"SPEC 6.{verdict.condition}: {verdict.reason}"
                                                      if verdict is not None else "no trajectory"))
    nearest = float("nan")
    if success:  # the planner's own promise, re-checked outside its planning time
        nearest = min_clearance(task.obstacles, traj.q)
        if nearest < planner.clearance_m - ROUNDING_M:  # closer than promised: only an endpoint may allow it
            kept = keeps_clearance(task.obstacles, traj.q, planner.clearance_m)
            if not kept.kept:
                success, failure, nearest = False, f"{planner.name} broke its clearance: {kept.reason()}", float("nan")
    return {
        "task_id": task.id, "method": planner.name, "payload_kg": float(task.payload_kg), "success": success,
        "failure": failure, "plan_time_s": elapsed,
        "t": None if traj is None else np.asarray(traj.t), "q": None if traj is None else np.asarray(traj.q),
        "qd": None if traj is None else np.asarray(traj.qd), "qdd": None if traj is None else np.asarray(traj.qdd),
        "max_payload_kg": (verdict.max_payload_kg if verdict is not None and verdict.max_payload_kg is not None else float("nan")),
        "clearance_m": float(planner.clearance_m),
        "min_clearance_m": nearest,
        "info": outcome.info,
    }


def endpoint_payload_failure(task: Task, dynamics, torque_scale: float = 1.0) -> str:
    """'' if start and goal can both hold the task's payload at rest, else why not: no trajectory
    between them can be valid (SPEC 6.6 fails at the first or last sample), so planners stop at once.
    A `torque_scale` < 1 also rejects endpoints inside a planner's own torque margin."""
    from pipeline.core.dynamics import static_capacity
    from pipeline.core.robot import TAU_MAX

    ends = np.vstack([task.start, task.goal])
    if torque_scale >= 1.0 and np.all(np.abs(dynamics.static_torque(ends, task.payload_kg)) < TAU_MAX * (1 - 1e-9)):
        return ""  # clearly inside the limits at the payload (one RNEA); otherwise the exact capacity decides
    cap = static_capacity(ends, dynamics)
    if cap < task.payload_kg:
        return (f"static torque at start/goal exceeds the limits at {task.payload_kg:g} kg "
                f"(holds at most {max(cap, 0.0):.2f} kg at rest)")
    if torque_scale < 1.0 and static_capacity(ends, dynamics, torque_scale * TAU_MAX) < task.payload_kg:
        return (f"static torque at start/goal within {1 - torque_scale:.0%} of the limits at "
                f"{task.payload_kg:g} kg (planner margin)")
    return ""


def endpoint_failure(task: Task, scene, dynamics, torque_scale: float = 1.0) -> str:
    """Start or goal in collision (exact scene), or unable to hold the payload: '' when neither."""
    for label, q in (("start", task.start), ("goal", task.goal)):
        if scene.in_collision(q):
            return f"{label} in collision"
    return endpoint_payload_failure(task, dynamics, torque_scale)


def plan_with_path_retries(task: Task, planner_config, deadline: float, dynamics,
                           trajectory_of: Callable[[np.ndarray], tuple["Trajectory | None", str]],
                           clearance_m: float = DEFAULT_CLEARANCE_M) -> PlanOutcome:
    """The OMPL-based planners' loop: RRTConnect paths of `task` (`pipeline.plan.plan_path` with
    `planner_config`, each box inflated by `planner_config.clearance_m` and at least `clearance_m`,
    less where an endpoint is closer) one after the other, each made a trajectory by
    `trajectory_of(waypoints)`, which returns (trajectory, "") or (None, why not), until one that keeps
    `clearance_m` is returned or `deadline` (time.perf_counter) passes. Stops at once when the
    endpoints cannot hold the payload or when a path cannot start (start or goal in collision): no
    retry can help then."""
    from pipeline.core.clearance import planning_inflation
    from pipeline.plan import plan_path  # OMPL only for the planners that use it

    last = "no attempt within the budget"
    static = endpoint_payload_failure(task, dynamics)
    if static:
        return PlanOutcome(None, static, {"attempts": 0})
    inflation = planning_inflation(task.obstacles, task.start, task.goal, max(planner_config.clearance_m, clearance_m))
    for attempt in itertools.count(1):
        if time.perf_counter() >= deadline:
            return PlanOutcome(None, f"budget exhausted after {attempt - 1} attempts ({last})", {"attempts": attempt - 1})
        path = plan_path(task, planner_config, inflation=inflation, deadline=deadline)
        if path.waypoints is None:
            last = f"plan: {path.failure}"
            if "collision" in path.failure:
                return PlanOutcome(None, last, {"attempts": attempt})
            continue
        trajectory, why = trajectory_of(path.waypoints)
        if trajectory is not None:
            kept = keeps_clearance(task.obstacles, trajectory.q, clearance_m)
            if kept.kept:
                return PlanOutcome(trajectory, "", {"attempts": attempt})
            why = kept.reason()
        last = why
