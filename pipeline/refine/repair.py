"""Static-torque repair: paths whose interior cannot hold the payload at rest (gravity and payload
alone exceed the torque limits somewhere) are moved until they can; no time scaling fixes that."""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from pipeline.core.dynamics import PayloadDynamics
from pipeline.core.robot import TAU_MAX
from pipeline.core.tasks import Task
from pipeline.refine.config import RefineConfig
from pipeline.refine.limits import Q_HI, Q_LO, rederived

REPAIR_LIMIT_SCALE = RefineConfig.repair_limit_scale  # the fraction of the limits the repair works above, by default
REPAIR_FALLBACK_SCALE = RefineConfig.repair_fallback_scale  # and the one it falls back to, by default


def repair_static_torque(q: np.ndarray, task: Task, tau: np.ndarray, dynamics: PayloadDynamics,
                         config: RefineConfig, metric: np.ndarray | None = None) -> np.ndarray:
    """Move the interior states of each path (B, N, 7) whose static torque (gravity and payload at
    rest, `tau` (B, N, 7) from the caller's check) exceeds `config.repair_limit_scale` x the limits, until none
    does or `config.repair_steps` run out. Each step is a Gauss-Newton step per state on
    r = ||excess / tau_max|| in the metric `repair_joint_weights` (`metric`, the same as an array: the
    smallest weighted step that would zero r if the torque were linear in q), lengthened by
    `repair_overshoot` and at most `repair_step_rad` on any joint: two steps at 9 kg where a fixed
    0.1 rad gradient step took four. (The same with the sphere-model obstacle penetration added made
    results worse: 26/30 against 29/30 valid at 3 kg, by pushing paths into self-collision, which the
    spheres do not model; as a second chance for colliding candidates only, it cost seconds and
    rescued none.) Returns the repaired positions; the endpoints never move."""
    if metric is None:
        metric = np.asarray(config.repair_joint_weights, dtype=float)
    m = float(task.payload_kg)
    q = np.array(q, dtype=float)
    flat = q.reshape(-1, 7)  # a view: rows of flat are states of q
    tau = np.array(tau, dtype=float).reshape(-1, 7)
    inside = np.ones(q.shape[:2], dtype=bool)
    inside[:, [0, -1]] = False  # the task fixes the endpoints
    inside = inside.reshape(-1, 1)
    for step in range(config.repair_steps):
        excess = np.maximum(np.abs(tau) - config.repair_limit_scale * TAU_MAX, 0.0) * inside
        rows = np.flatnonzero(excess.any(axis=1))
        if len(rows) == 0:
            break
        # f = sum_j (excess_j / tau_max_j)^2 = r^2; its gradient g is the static torque's Jacobian
        # applied to the weights, and the step -r W^-1 grad r / (grad r . W^-1 grad r) = -2 f W^-1 g / (g . W^-1 g)
        e = excess[rows]
        weight = 2.0 * e * np.sign(tau[rows]) / TAU_MAX**2
        grad = dynamics.static_torque_gradient(flat[rows], weight, m, tau[rows])
        f = np.sum((e / TAU_MAX) ** 2, axis=1, keepdims=True)
        w_grad = metric * grad
        dq = config.repair_overshoot * 2.0 * f * w_grad / np.maximum(np.sum(grad * w_grad, axis=1, keepdims=True), 1e-300)
        dq *= np.minimum(1.0, config.repair_step_rad / np.maximum(np.abs(dq).max(axis=1, keepdims=True), 1e-300))
        flat[rows] = np.clip(flat[rows] - dq, Q_LO, Q_HI)
        if step + 1 < config.repair_steps:  # only the states that moved change their torque
            tau[rows] = dynamics.static_torque(flat[rows], m)
    return q


def repaired_profiles(task: Task, q, dq, ddq, dynamics: PayloadDynamics, config: RefineConfig,
                      metric: np.ndarray | None = None):
    """The profiles (B, N, 7 each) with the paths whose static torque exceeds `config.repair_limit_scale`
    x the limits inside repaired and re-derived (one batched Pinocchio RNEA decides; most paths at moderate
    payloads skip the repair and come back as they were). A repaired path that the re-derivation leaves
    above `config.repair_fallback_scale` x the limits is repaired again from where it was, at that scale."""
    tau = dynamics.static_torque(q.reshape(-1, 7), task.payload_kg).reshape(q.shape)
    rows = _over(tau, config.repair_limit_scale)
    if len(rows) == 0:
        return q, dq, ddq
    q, dq, ddq = q.copy(), dq.copy(), ddq.copy()
    before = q[rows], dq[rows], ddq[rows]
    q[rows], dq[rows], ddq[rows] = rederived(task, repair_static_torque(q[rows], task, tau[rows], dynamics, config, metric),
                                             config.profile_scales)
    if config.repair_fallback_scale > config.repair_limit_scale:
        again = _over(dynamics.static_torque(q[rows].reshape(-1, 7), task.payload_kg).reshape(len(rows), *q.shape[1:]),
                      config.repair_fallback_scale)
        if len(again):
            fallback = replace(config, repair_limit_scale=config.repair_fallback_scale)
            again_q, again_dq, again_ddq = repaired_profiles(task, *(b[again] for b in before), dynamics, fallback, metric)
            q[rows[again]], dq[rows[again]], ddq[rows[again]] = again_q, again_dq, again_ddq
    return q, dq, ddq


def _over(tau: np.ndarray, scale: float) -> np.ndarray:
    """The paths (rows of `tau`, B x N x 7) whose static torque exceeds `scale` x the limits inside."""
    return np.flatnonzero((np.abs(tau[:, 1:-1]) > scale * TAU_MAX).any(axis=(1, 2)))  # the task fixes the endpoints
