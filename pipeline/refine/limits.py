"""Profiles that meet the trajectory constraints and the joint position limits: the projection of
sampled (q, q', q'') profiles (`core.projection`), the re-derivation of derivatives from positions,
and the limit passes that clip paths pushed past a joint limit and derive them again."""

from __future__ import annotations

import numpy as np

from pipeline.core.projection import project_profile, project_rederived, rederive_profile
from pipeline.core.robot import Q_MAX, Q_MIN
from pipeline.core.tasks import Task
from pipeline.refine.config import RefineConfig

POSITION_INSET_RAD = 1e-6  # where the refinement clamps a state to a joint limit, it keeps it this far
# inside: a state exactly at a limit passes SPEC 6.3, but the 1 kHz stream interpolated through it (SPEC 8)
# can round past it, and the float32 limits of the avoidance lie up to 6e-8 rad outside the float64 ones
Q_LO = Q_MIN + POSITION_INSET_RAD
Q_HI = Q_MAX - POSITION_INSET_RAD


def rederived(task: Task, q: np.ndarray, scales: tuple[float, float, float]):
    """Velocities and accelerations of the paths q (B, N, 7) by central differences, projected
    again: the projection then barely moves the positions, which keeps a sampled path (and its
    clearance) where sampled velocity channels disagree with it."""
    return rederive_profile(q, task.start, task.goal, scales)


def within_position_limits(task: Task, q, dq, ddq, passes: int, scales: tuple[float, float, float]):
    """The profiles (B, N, 7 each) with every path that leaves the joint range clipped into it (by
    POSITION_INSET_RAD) and re-derived, at most `passes` times (a re-derivation can push a clipped path
    out again)."""
    for _ in range(passes):
        out = np.flatnonzero(((q < Q_MIN) | (q > Q_MAX)).any(axis=(1, 2)))
        if len(out) == 0:
            break
        q, dq, ddq = q.copy(), dq.copy(), ddq.copy()
        q[out], dq[out], ddq[out] = rederived(task, np.clip(q[out], Q_LO, Q_HI), scales)
    return q, dq, ddq


def constrained_profiles(task: Task, q, dq, ddq, config: RefineConfig):
    """Profiles (B, N, 7) in normalized time that integrate consistently, start and end at rest at the
    task's endpoints and stay within the position limits. Without derivatives (dq, ddq None) they are
    derived from the positions (a re-derivation, which projects); otherwise projected when
    `config.project` (and re-derived when `config.rederive`), or left as they are."""
    scales = config.profile_scales
    if dq is None:
        return within_position_limits(task, *rederived(task, q, scales), config.limit_passes, scales)
    if not config.project:
        return q, dq, ddq
    project = project_rederived if config.rederive else project_profile  # the first is both in one product
    q, dq, ddq = project(q, dq, ddq, task.start, task.goal, scales)
    if config.rederive:
        q, dq, ddq = within_position_limits(task, q, dq, ddq, config.limit_passes, scales)
    return q, dq, ddq
