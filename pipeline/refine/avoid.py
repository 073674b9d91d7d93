"""Collision avoidance of paths: covariant gradient descent (CHOMP's) on the sphere model's
penetration of the task's boxes, until the re-derived path is free by the exact check."""

from __future__ import annotations

import functools
import time

import numpy as np
import torch

from pipeline.core.robot import Q_MAX, Q_MIN
from pipeline.core.spheres import TorchPanda, boxes_tensor, collision_cost_and_grad
from pipeline.core.tasks import Task
from pipeline.core.validity import first_collision
from pipeline.refine.config import RefineConfig
from pipeline.refine.limits import rederived


@functools.lru_cache(maxsize=4)
def covariant_metric(n: int) -> torch.Tensor:
    """CHOMP's smoothing of a gradient on the N - 2 interior states of a path: the inverse of the
    squared second-difference matrix (endpoints fixed), scaled to a largest entry of 1."""
    second = np.zeros((n, n))
    for i in range(1, n - 1):
        second[i, i - 1:i + 2] = (1.0, -2.0, 1.0)
    inv = np.linalg.inv((second.T @ second)[1:-1, 1:-1] + 1e-3 * np.eye(n - 2))
    return torch.tensor(inv / np.abs(inv).max(), dtype=torch.float32)


def avoid_collisions(task: Task, q: np.ndarray, config: RefineConfig, panda: TorchPanda,
                     deadline: float = np.inf):
    """The paths q (B, N, 7) moved out of collision where the descent finds a way
    (`config.avoid_steps`), as re-derived profiles (q, q', q''): covariant gradient steps on the
    sphere model (`panda`)'s penetration of the boxes within `avoid_margin_m`, each scaled so that no
    joint of any state moves more than `avoid_step_rad`, endpoints fixed, positions clamped to the
    joint limits. Every `avoid_check_every` steps the paths are re-derived (which moves positions
    slightly) and those whose re-derived path is free (SPEC 6.7, exact) stop moving. Stops early at
    `deadline` (time.perf_counter); with no steps, the paths re-derived as they are."""
    q = np.array(q, dtype=float)
    scales = config.profile_scales
    if config.avoid_steps == 0:
        return rederived(task, q, scales)
    out = [np.empty_like(q) for _ in range(3)]
    boxes = boxes_tensor(list(task.obstacles))
    smooth = covariant_metric(q.shape[1])
    lo, hi = torch.tensor(Q_MIN, dtype=torch.float32), torch.tensor(Q_MAX, dtype=torch.float32)
    active = np.arange(len(q))
    inner = torch.tensor(q[:, 1:-1], dtype=torch.float32)
    ends = torch.tensor(q[:, [0, -1]], dtype=torch.float32)
    for step in range(config.avoid_steps):
        x = inner[active]
        _, grad = collision_cost_and_grad(panda, torch.cat([ends[active, :1], x, ends[active, 1:]], dim=1), boxes,
                                          config.avoid_margin_m)
        move = torch.einsum("ij,bjk->bik", smooth, grad[:, 1:-1])
        move *= config.avoid_step_rad / move.abs().amax(dim=(1, 2), keepdim=True).clamp(min=1e-12)
        inner[active] = torch.maximum(torch.minimum(x - move, hi), lo)
        last = step + 1 == config.avoid_steps or time.perf_counter() >= deadline
        if last or (step + 1) % config.avoid_check_every == 0:
            q[active, 1:-1] = inner[active].numpy()
            profiles = rederived(task, q[active], scales)
            for o, p in zip(out, profiles):
                o[active] = p
            active = active[[first_collision(task, path) >= 0 for path in profiles[0]]]
            if len(active) == 0 or last:
                break
    return tuple(out)
