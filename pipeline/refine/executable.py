"""Acceptance of a candidate: SPEC 6 valid (the project's validator) and executable at 1 kHz (SPEC 8,
`core.execution.check_executable`). A valid candidate whose command stream breaks a velocity,
acceleration, jerk or torque limit is slowed down uniformly and checked again: a uniform stretch by r
leaves the path and the stream's quintic Hermite shape alone and divides the stream's velocity by r,
its acceleration by r^2 and its jerk by r^3 (the torque's dynamic part by about r^2). A position
excursion of the stream between samples is the shape's own and no stretch removes it."""

from __future__ import annotations

import numpy as np

from pipeline.core.dynamics import PayloadDynamics
from pipeline.core.execution import ExecutionVerdict, check_executable
from pipeline.core.retime import stretch
from pipeline.core.tasks import Task
from pipeline.core.validity import Validator
from pipeline.planners.base import Trajectory

SLOWDOWN_POWERS = {"velocity": 1.0, "acceleration": 2.0, "jerk": 3.0, "torque": 2.0}  # ratio ~ r^-power


def slowdown_factor(verdict: ExecutionVerdict, margin: float = 1.0) -> float:
    """The uniform stretch r >= 1 that would bring every limit ratio of `verdict` to 1 / margin if each
    fell as r^-power (`SLOWDOWN_POWERS`); inf when a position excursion makes any stretch useless."""
    if verdict.ratios.get("position", 0.0) > 0.0:
        return float("inf")
    need = [(verdict.ratios.get(name, 0.0) * margin) ** (1.0 / power) for name, power in SLOWDOWN_POWERS.items()]
    return float(max([1.0, *need]))


def executable_candidate(task: Task, traj: Trajectory, dynamics: PayloadDynamics, validator: Validator,
                         rounds: int = 3, margin: float = 1.02) -> Trajectory | str:
    """`traj`, already SPEC 6 valid, when it is executable at 1 kHz; else slowed down uniformly by
    `slowdown_factor` (with `margin`) and checked again (SPEC 8, then SPEC 6: the validator has the
    last word), at most `rounds` times. The reason, naming the SPEC section, when none of them is."""
    for attempt in range(rounds + 1):
        verdict = check_executable(task, traj.t, traj.q, traj.qd, traj.qdd, dynamics)
        if verdict.executable:
            if attempt:  # a slowed-down copy: SPEC 6 again (torque with friction at the new speeds)
                valid = validator.check(task, traj.t, traj.q, traj.qd, traj.qdd)
                if not valid.valid:
                    return f"SPEC 6.{valid.condition} after slowing down for SPEC 8: {valid.reason}"
            return traj
        r = slowdown_factor(verdict, margin)
        if attempt == rounds or not np.isfinite(r):
            break
        t, qd, qdd = stretch(traj.t, traj.qd, traj.qdd, r)
        traj = Trajectory(t, traj.q, qd, qdd)
    suffix = f" after {attempt} uniform slow-downs" if attempt else ""
    return f"SPEC 8: {verdict.reason}{suffix}"
