"""Timing of a path in normalized time at the target payload: one uniform time scaling (the given
duration unless velocity, acceleration or torque need longer, `core.retime.minimal_duration`), or
the time-optimal, jerk-limited timing of `pipeline.refine.time_optimal` (`RefineConfig.timing`)."""

from __future__ import annotations

import numpy as np

from pipeline.core.dynamics import PayloadDynamics
from pipeline.core.retime import minimal_duration
from pipeline.core.tasks import Task
from pipeline.planners.base import Trajectory
from pipeline.refine.config import RefineConfig

STATIC_TORQUE_FAILURE = "static torque above the limit along the sampled path"
TIME_OPTIMAL_FAILURE = "time-optimal timing: no parameterization within the limits"


def uniform_timing(task: Task, q, dq, ddq, duration: float, dynamics: PayloadDynamics,
                   config: RefineConfig) -> Trajectory | str:
    """One profile (N, 7 each, normalized time) -> a trajectory of `duration` seconds, or longer where
    the limits at the target payload need it (`config.retime`; `duration` 0 = as short as they allow).
    Instead STATIC_TORQUE_FAILURE when even rest violates the torque limits somewhere on the path."""
    dur = float(duration)
    if config.retime:
        t_min = minimal_duration(q, dq, ddq, task.payload_kg, dynamics, config.limit_scale,
                                 rounds=config.time_scaling_rounds)
        if not np.isfinite(t_min):
            return STATIC_TORQUE_FAILURE
        dur = max(dur, t_min)
    t = np.linspace(0.0, dur, len(q))
    return Trajectory(t, q, dq / dur, ddq / dur**2)


def optimal_timing(task: Task, q, duration: float, dynamics: PayloadDynamics,
                        config: RefineConfig) -> Trajectory | str:
    """The path q (N, 7) timed by `time_optimal_path_timing`: non-uniform, as short as the limits at the
    payload allow, jerk-limited, with `config.time_optimal_samples` samples (q's own count where that is
    more). A longer `duration` stretches the result uniformly to it. The function resamples along the
    path: callers screen the returned positions again. The reason instead when it finds no timing."""
    from pipeline.core.retime import stretch

    traj = time_optimal_path_timing(task, q, dynamics, config)
    if traj is None:
        return TIME_OPTIMAL_FAILURE
    if float(duration) > traj.t[-1] > 0:
        t, qd, qdd = stretch(traj.t, traj.qd, traj.qdd, float(duration) / traj.t[-1])
        traj = Trajectory(t, traj.q, qd, qdd)
    return traj


def time_optimal_path_timing(task: Task, q, dynamics: PayloadDynamics, config: RefineConfig) -> Trajectory | None:
    """`pipeline.refine.time_optimal.time_optimal_timing` of the path q (N, 7) with the refinement's
    settings (`config.limit_scale`, `time_optimal_samples` (at least N), `time_optimal_gridpoints`; imported
    here, only for this timing); where it finds none, or backs the limit scale off below
    `time_optimal_retry_below` x `limit_scale`, again on `time_optimal_retry_samples` and
    `time_optimal_retry_gridpoints`, the shorter kept. None when neither finds a timing."""
    from pipeline.refine.time_optimal import TimeOptimalConfig, time_optimal_timing

    def timed(samples: int, gridpoints: int):
        return time_optimal_timing(task, q, dynamics, samples=max(len(q), samples), limit_scale=config.limit_scale,
                                   config=TimeOptimalConfig(gridpoints=gridpoints))

    first = timed(config.time_optimal_samples, config.time_optimal_gridpoints)
    backed_off = first.trajectory is None or first.limit_scale < config.time_optimal_retry_below * config.limit_scale
    if config.time_optimal_retry_below <= 0 or not backed_off:
        return first.trajectory
    retry = timed(config.time_optimal_retry_samples, config.time_optimal_retry_gridpoints).trajectory
    if first.trajectory is None or (retry is not None and retry.t[-1] < first.trajectory.t[-1]):
        return retry
    return first.trajectory
