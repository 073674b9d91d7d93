"""Collision avoidance of paths: covariant gradient descent (CHOMP's) on the sphere model's
penetration of the task's boxes, until the re-derived path is free by the exact check."""

from __future__ import annotations

import functools
import time
from collections.abc import Iterator

import numpy as np
import torch

from pipeline.core.spheres import TorchPanda, boxes_tensor, collision_cost_and_grad
from pipeline.core.tasks import Task
from pipeline.core.validity import first_collision
from pipeline.refine.config import RefineConfig
from pipeline.refine.limits import Q_HI, Q_LO, rederived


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
    """The paths q (B, N, 7) moved out of collision where the descent finds a way, all at once: the
    re-derived profiles (q, q', q'') of `avoided_paths`, in the order of q."""
    q = np.asarray(q, dtype=float)
    out = [np.empty_like(q) for _ in range(3)]
    for rows, profiles in avoided_paths(task, q, config, panda, deadline):
        for o, p in zip(out, profiles):
            o[rows] = p
    return tuple(out)


def avoided_paths(task: Task, q: np.ndarray, config: RefineConfig, panda: TorchPanda,
                  deadline: float = np.inf) -> Iterator[tuple[np.ndarray, tuple[np.ndarray, ...]]]:
    """The paths q (B, N, 7) moved out of collision where the descent finds a way
    (`config.avoid_steps`), as groups (rows of q, re-derived profiles (q, q', q'') of those rows) in the
    order they come free, then the rows still colliding when the steps or the time run out: a caller
    that takes the first free path stops the descent there. Covariant gradient steps on the sphere model
    (`panda`)'s penetration of the boxes within `avoid_margin_m`, each scaled so that no joint of any
    state moves more than `avoid_step_rad`, endpoints fixed, positions clamped inside the joint limits
    (`limits.Q_LO`, `Q_HI`); each step evaluates every `avoid_state_stride`-th interior state, in turn
    (the covariant metric spreads their gradient over the path). Every `avoid_check_every` steps, and as
    soon as a path's evaluated states are clear on the spheres, the paths are re-derived (which moves
    positions slightly) and those whose re-derived path is free (SPEC 6.7, exact) stop moving and are
    given out. Stops early at `deadline` (time.perf_counter); with no steps, the paths re-derived as
    they are, in one group."""
    q = np.array(q, dtype=float)
    scales = config.profile_scales
    if config.avoid_steps == 0:
        yield np.arange(len(q)), rederived(task, q, scales)
        return
    boxes = boxes_tensor(list(task.obstacles))
    smooth = covariant_metric(q.shape[1])
    lo, hi = torch.tensor(Q_LO, dtype=torch.float32), torch.tensor(Q_HI, dtype=torch.float32)
    stride = config.avoid_state_stride
    active = np.arange(len(q))
    clear_for = np.zeros(len(q), dtype=int)  # consecutive steps each path's evaluated states were clear
    stuck = []  # (row, q, dq, ddq) of the paths the descent can move no further, still colliding
    inner = torch.tensor(q[:, 1:-1], dtype=torch.float32)
    for step in range(config.avoid_steps):
        x = inner[active]
        states = torch.arange(step % stride, x.shape[1], stride)  # this step's share of the interior states
        cost, grad = collision_cost_and_grad(panda, x[:, states], boxes, config.avoid_margin_m)
        full = torch.zeros_like(x)
        full[:, states] = grad
        move = torch.einsum("ij,bjk->bik", smooth, full)
        move *= config.avoid_step_rad / move.abs().amax(dim=(1, 2), keepdim=True).clamp(min=1e-12)
        inner[active] = torch.maximum(torch.minimum(x - move, hi), lo)
        clear = (cost == 0).numpy()
        clear_for[active] = np.where(clear, clear_for[active] + 1, 0)
        last = step + 1 == config.avoid_steps or time.perf_counter() >= deadline
        due = last or (step + 1) % config.avoid_check_every == 0
        # a path whose evaluated states clear every box by the margin on the sphere model: checked now
        rows = active if due else active[clear]
        if not len(rows):
            continue
        q[rows, 1:-1] = inner[rows].numpy()
        profiles = rederived(task, q[rows], scales)
        if last:
            yield rows, profiles
            break
        free = np.array([first_collision(task, path) < 0 for path in profiles[0]])
        # clear on the spheres at every state (`stride` steps in a row) and still colliding by the exact
        # check after the re-derivation: no gradient moves it further (given out at the end)
        done = free | (clear_for[rows] >= stride)
        if free.any():
            yield rows[free], tuple(p[free] for p in profiles)
        stuck.extend(zip(rows[done & ~free], *(p[done & ~free] for p in profiles)))
        active = active[~np.isin(active, rows[done])]
        if len(active) == 0:
            break
    if stuck:
        rows, *profiles = zip(*stuck)
        yield np.array(rows), tuple(np.stack(p) for p in profiles)
