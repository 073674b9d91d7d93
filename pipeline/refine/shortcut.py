"""Shortcuts of an accepted path: fewer, straighter waypoints for the time-optimal timing.

A sampled path that the refinement chain made valid keeps the wiggles of the samples and the detours
of its repair and avoidance; the time-optimal timing of a path is held back by its curvature, so such
a path is slow to execute even when it is barely longer. `shortcut_waypoints` keeps, greedily from
the start, the farthest sample that a straight segment reaches without leaving the feasible set:
every configuration of the segment (densified to the SPEC 6.7 spacing) free of the boxes grown by a
margin (`core.clearance.inflated_obstacles`, so the clearance promise survives the spline through the
waypoints) and able to hold the payload at rest within a torque margin. The farthest such sample is
found by bisection over the samples ahead (a heuristic: feasibility need not be monotone in the
index; the original segments always are, so the result is never worse than the path).
"""

from __future__ import annotations

import numpy as np

from pipeline.core.clearance import inflated_obstacles
from pipeline.core.dynamics import PayloadDynamics
from pipeline.core.robot import TAU_MAX
from pipeline.core.scene import CollisionScene, densify
from pipeline.core.tasks import Task


class SegmentCheck:
    """Whether straight joint-space segments are feasible for a task: free of the grown boxes and
    statically able to hold the payload at every densified configuration."""

    def __init__(self, task: Task, dynamics: PayloadDynamics, margin_m: float, torque_scale: float):
        self.task, self.dynamics = task, dynamics
        self.scene = CollisionScene(inflated_obstacles(task.obstacles, task.start, task.goal, margin_m))
        self.tau_limit = torque_scale * TAU_MAX
        self.calls = 0

    def __call__(self, a: np.ndarray, b: np.ndarray) -> bool:
        self.calls += 1
        dense = densify(np.vstack([a, b]))[1:-1]
        if not len(dense):
            return True
        if np.any(np.abs(self.dynamics.static_torque(dense, self.task.payload_kg)) > self.tau_limit):
            return False
        return self.scene.first_collision(dense) < 0


def shortcut_waypoints(q: np.ndarray, feasible: SegmentCheck) -> np.ndarray:
    """Waypoints (K, 7), K <= N, a subset of the path q (N, 7) from its first to its last sample, each
    consecutive pair joined by a feasible straight segment (or an original one)."""
    q = np.asarray(q, dtype=float)
    keep, i, last = [0], 0, len(q) - 1
    while i < last:
        lo, hi = i + 1, last  # lo: reachable (the path's own segment); find the farthest reachable <= hi
        if feasible(q[i], q[hi]):
            lo = hi
        while hi - lo > 1:
            mid = (lo + hi) // 2
            if feasible(q[i], q[mid]):
                lo = mid
            else:
                hi = mid
        keep.append(lo)
        i = lo
    return q[keep]
