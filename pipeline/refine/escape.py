"""Escape moves for start and goal configurations wedged among boxes (a hand inside a shelf, a cage or
a bin): a short straight retreat of the hand, and sampled paths re-anchored on the retreats.

A sampled path that leaves a shelf compartment sideways collides near its ends, and the covariant
avoidance, whose endpoints are fixed, has little room to pull its first states out. `retreats` finds,
per end, a configuration whose TCP lies `escape_m` back from the end's, orientation kept: back along the
TCP's approach axis, else straight up, else horizontally toward the robot's base (damped least-squares
steps on the TCP pose, the straight joint-space move to it free by the exact check, SPEC 6.7).
`escape_paths` then runs each path start -> retreat -> the sampled path between the two retreats
(shifted linearly onto them) -> retreat -> goal, re-derived (`limits.constrained_profiles`)."""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from pipeline.core.robot import Q_MAX, Q_MIN, Panda, load_panda
from pipeline.core.tasks import Task
from pipeline.core.validity import first_collision
from pipeline.refine.config import RefineConfig
from pipeline.refine.limits import Q_HI, Q_LO, constrained_profiles

RETREAT_SEGMENT_STATES = 8  # states of the straight joint-space move to a retreat checked for collisions


def _retreat_directions(pose: pin.SE3) -> list[np.ndarray]:
    """World-frame unit directions to try, in order: back along the TCP's approach axis (its -z), up,
    horizontally toward the base."""
    back = -pose.rotation[:, 2]
    radial = -np.array([pose.translation[0], pose.translation[1], 0.0])
    out = [back, np.array([0.0, 0.0, 1.0])]
    if np.linalg.norm(radial) > 1e-6:
        out.append(radial / np.linalg.norm(radial))
    return out


def _reach(panda: Panda, data, q0: np.ndarray, target: pin.SE3, iters: int = 40, tol: float = 1e-4,
           damping: float = 1e-4) -> np.ndarray | None:
    """Damped least-squares steps from q0 to the TCP pose `target`; None if it does not converge
    within the joint limits."""
    q = q0.copy()
    fid = panda.tcp_frame_id
    for _ in range(iters):
        pin.framesForwardKinematics(panda.model, data, q)
        i_m_d = data.oMf[fid].actInv(target)
        err = pin.log6(i_m_d).vector
        if np.linalg.norm(err) < tol:
            return q if np.all(q >= Q_MIN) and np.all(q <= Q_MAX) else None
        jac = -pin.Jlog6(i_m_d.inverse()) @ pin.computeFrameJacobian(panda.model, data, q, fid, pin.LOCAL)
        q = np.clip(q - jac.T @ np.linalg.solve(jac @ jac.T + damping * np.eye(6), err), Q_LO, Q_HI)
    return None


def retreat(task: Task, q_end: np.ndarray, distance_m: float, panda: Panda | None = None) -> np.ndarray | None:
    """A configuration whose TCP is `distance_m` from q_end's along the first retreat direction that
    works (orientation kept), the straight joint-space move to it collision-free; None when none is."""
    panda = panda or load_panda()
    data = panda.model.createData()
    q_end = np.asarray(q_end, dtype=float)
    pose = panda.tcp_pose(q_end)
    for direction in _retreat_directions(pose):
        target = pin.SE3(pose.rotation, pose.translation + distance_m * direction)
        q = _reach(panda, data, q_end, target)
        if q is not None and first_collision(task, np.linspace(q_end, q, RETREAT_SEGMENT_STATES)) < 0:
            return q
    return None


def retreats(task: Task, distance_m: float, panda: Panda | None = None) -> tuple[np.ndarray | None, np.ndarray | None]:
    """The retreats of the task's start and goal (`retreat`), None for an end that has none."""
    return retreat(task, task.start, distance_m, panda), retreat(task, task.goal, distance_m, panda)


def escape_paths(task: Task, q: np.ndarray, ends: tuple[np.ndarray | None, np.ndarray | None],
                 config: RefineConfig):
    """The paths q (B, N, 7) re-anchored on the retreats `ends` (start's, goal's; None: that end stays):
    the first and last `config.escape_fraction` of the states move straight to and from the retreats,
    the states between follow the sampled path shifted linearly from (start, goal) onto the retreats;
    returned as re-derived profiles (q, q', q'') in normalized time (`limits.constrained_profiles`)."""
    q = np.asarray(q, dtype=float)
    b, n, _ = q.shape
    start_r = task.start if ends[0] is None else ends[0]
    goal_r = task.goal if ends[1] is None else ends[1]
    n_a = 0 if ends[0] is None else max(2, int(round(config.escape_fraction * n)))
    n_b = 0 if ends[1] is None else max(2, int(round(config.escape_fraction * n)))
    n_mid = n - n_a - n_b
    s = np.linspace(0.0, 1.0, n_mid)
    idx = s * (n - 1)
    lo = np.minimum(idx.astype(int), n - 2)
    w = (idx - lo)[None, :, None]
    mid = (1.0 - w) * q[:, lo] + w * q[:, lo + 1]  # the sampled path at n_mid states
    mid = mid + (1.0 - s)[None, :, None] * (start_r - task.start) + s[None, :, None] * (goal_r - task.goal)
    parts = []
    if n_a:
        parts.append(np.broadcast_to(np.linspace(task.start, start_r, n_a, endpoint=False), (b, n_a, 7)))
    parts.append(mid)
    if n_b:
        parts.append(np.broadcast_to(np.linspace(goal_r, task.goal, n_b + 1)[1:], (b, n_b, 7)))
    return constrained_profiles(task, np.concatenate(parts, axis=1), None, None, config)
