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

`cut_corners` then blunts the polyline's corners: the timing must slow down where the path turns, the
more the tighter the turn, so a corner replaced by a feasible segment between two points on its legs
is faster to pass. The segments are checked the same way (`SegmentCheck`); the feasibility of the
sub-segments that the cuts leave of the legs is the legs' own (checked at the SPEC 6.7 spacing, a
heuristic, as above). Nothing here decides validity: the timed trajectory is validated, its clearance
and its execution checked, before a planner returns it.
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


def cut_corners(waypoints: np.ndarray, feasible: SegmentCheck, fractions=(0.5, 0.25), rounds: int = 2) -> np.ndarray:
    """The polyline through `waypoints` (K, 7) with its corners cut: each interior waypoint c, between
    the point kept before it (a) and the next waypoint (b), is replaced by c + f (a - c) and c + f (b - c)
    when the segment between those two is feasible, for the first f of `fractions` (each in (0, 0.5])
    that makes it so, and kept where none does. Up to `rounds` passes, the next over the result of the
    one before, stopping when a pass cuts nothing. The ends stay; with nothing cut, `waypoints` itself."""
    w = np.asarray(waypoints, dtype=float)
    for _ in range(int(rounds)):
        out = [w[0]]
        for c, b in zip(w[1:-1], w[2:]):
            a = out[-1]
            for f in fractions:
                p, r = c + f * (a - c), c + f * (b - c)
                if feasible(p, r):
                    out += [p, r]
                    break
            else:
                out.append(c)
        out.append(w[-1])
        if len(out) == len(w):
            break
        w = np.array(out)
    return w
