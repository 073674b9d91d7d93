"""Classical baselines on OMPL + TOPP-RA.

- `plan-filter`: RRTConnect + TOPP-RA with velocity/acceleration limits only, then dynamics
  validation at the payload; repeated until valid or out of budget (the paper's VAMP + Ruckig
  plan-and-filter baseline, with OMPL and TOPP-RA in place of VAMP and Ruckig).
- `toppra-torque`: RRTConnect + TOPP-RA with the payload torque constraint; retried on failure.
- `toppra-torque-jerk`: RRTConnect + the time-optimal, jerk-limited timing of
  `pipeline.refine.time_optimal` (reachability under the same torque model, then smoothing of the path
  acceleration in time): every returned trajectory is SPEC 6 valid and executable at 1 kHz (SPEC 8).
"""

from __future__ import annotations

from pipeline.core.dynamics import PayloadDynamics
from pipeline.core.tasks import Task
from pipeline.core.validity import Validator
from pipeline.plan import PlannerConfig
from pipeline.planners.base import PlanOutcome, Planner, Trajectory, plan_with_path_retries
from pipeline.timeparam import TimingConfig, time_path


class _OmplToppra(Planner):
    torque_constraint = False

    def __init__(self, time_budget_s: float = 10.0, limit_scale: float = 0.98, samples: int = 64,
                 planner_config: PlannerConfig | None = None):
        self.time_budget_s = time_budget_s
        self.limit_scale, self.samples = limit_scale, samples
        self.planner_config = planner_config or PlannerConfig()
        self.dynamics = PayloadDynamics()
        self.validator = Validator(self.dynamics)

    def plan(self, task: Task, deadline: float) -> PlanOutcome:
        cfg = TimingConfig(samples=self.samples, limit_scale=self.limit_scale)
        return plan_with_path_retries(task, self.planner_config, deadline, self.dynamics,
                                      lambda waypoints: self._validated(task, waypoints, cfg),
                                      clearance_m=self.clearance_m)

    def _validated(self, task: Task, waypoints, cfg: TimingConfig):
        """(trajectory, '') of a planned path that the validator accepts, or (None, the reason)."""
        traj, why = self._time(task, waypoints, cfg)
        if traj is None:
            return None, why
        verdict = self.validator.check(task, traj.t, traj.q, traj.qd, traj.qdd)
        if not verdict.valid:
            return None, f"SPEC 6.{verdict.condition}: {verdict.reason}"
        return Trajectory(traj.t, traj.q, traj.qd, traj.qdd), ""

    def _time(self, task: Task, waypoints, cfg: TimingConfig):
        """(timed trajectory, '') of a planned path, or (None, the reason)."""
        traj = time_path(waypoints, task.payload_kg if self.torque_constraint else None, self.dynamics, cfg)
        return (traj, "") if traj is not None else (None, "time: TOPP-RA found no parameterization")


class PlanFilter(_OmplToppra):
    name = "plan-filter"
    torque_constraint = False


class ToppraTorque(_OmplToppra):
    name = "toppra-torque"
    torque_constraint = True


class ToppraTorqueJerk(_OmplToppra):
    """`toppra-torque` with a timing that 1 kHz execution accepts: the OMPL path timed by
    `time_optimal_timing` (SPEC 6 valid, SPEC 8 executable, or a new path is planned)."""

    name = "toppra-torque-jerk"
    torque_constraint = True

    def _time(self, task: Task, waypoints, cfg: TimingConfig):
        from pipeline.refine.time_optimal import time_optimal_timing

        result = time_optimal_timing(task, waypoints, self.dynamics, samples=cfg.samples,
                                     limit_scale=cfg.limit_scale, validator=self.validator)
        return (result.trajectory, "") if result.trajectory is not None else (None, f"time: {result.failure}")
