"""From paths to executable trajectories, for any planner: `Refiner.refine` takes a batch of paths in
normalized time (positions, optionally with the sampler's own velocities and accelerations) through

1. the projection onto the integration and boundary constraints, or the re-derivation of the
   derivatives from the positions, and the limit passes (`limits.py`);
2. the static-torque repair of paths that cannot hold the payload at rest inside (`repair.py`);
3. a collision screen of each path (SPEC 6.7 on the positions, which a time scaling leaves alone;
   remembered, so the validator does not repeat it) and, when the caller allows the time, the
   covariant collision avoidance of the colliding ones (`avoid.py`), the avoided paths repaired again
   where the descent left them unable to hold the payload;
4. the timing at the target payload (`timing.py`): uniform, or time-optimal (by default only for the
   candidate being accepted: the others are screened with the uniform timing), the accepted one first
   along its shortcut path (`shortcut.py`: the farthest samples that straight, clear segments reach,
   and the same with its corners cut, the faster kept).

`Refiner.accept` then decides on a candidate: SPEC 6 valid, keeping the planner's clearance from the
obstacles (`pipeline.core.clearance`), and executable at 1 kHz (SPEC 8), slowed down uniformly where
that makes it executable (`executable.py`).

Stages 1 and 2 run on the whole batch at once; each candidate is screened and timed only when the
caller reaches it, so a planner that takes the first valid candidate pays for one.
"""

from __future__ import annotations

import time
from collections.abc import Iterator

import numpy as np
import torch

from pipeline.core.clearance import DEFAULT_CLEARANCE_M, keeps_clearance
from pipeline.core.dynamics import PayloadDynamics
from pipeline.core.spheres import TorchPanda
from pipeline.core.scene import densify
from pipeline.core.tasks import Task
from pipeline.core.validity import Validator, first_collision
from pipeline.planners.base import Trajectory
from pipeline.refine.avoid import avoided_paths
from pipeline.refine.config import RefineConfig
from pipeline.refine.escape import escape_paths, retreats
from pipeline.refine.executable import executable_candidate
from pipeline.refine.limits import constrained_profiles
from pipeline.refine.repair import repaired_profiles
from pipeline.refine.shortcut import SegmentCheck, cut_corners, shortcut_waypoints
from pipeline.refine.timing import optimal_timing, time_optimal_path_timing, uniform_timing

COLLISION_FAILURE = "SPEC 6.7: collision along the sampled path"


def _batch(name: str, x, shape: tuple[int, ...] | None) -> np.ndarray:
    """x as a float array of `shape` ((B, N, 7) when None, N >= 2), or a ValueError naming it."""
    arr = np.asarray(x, dtype=float)
    if shape is None:
        if arr.ndim != 3 or arr.shape[2] != 7 or arr.shape[1] < 2:
            raise ValueError(f"{name} must be a batch of paths (B, N, 7) with N >= 2, got shape {arr.shape}")
    elif arr.shape != shape:
        raise ValueError(f"{name} must have the paths' shape {shape}, got {arr.shape}")
    return arr


class Refiner:
    """The refinement chain with its settings (`RefineConfig`) and the payload dynamics it times and
    repairs with; one per planner, reused for every task."""

    def __init__(self, config: RefineConfig | None = None, dynamics: PayloadDynamics | None = None):
        self.config = config or RefineConfig()
        self.dynamics = dynamics or PayloadDynamics()
        self.validator = Validator(self.dynamics)
        self._repair_metric = np.asarray(self.config.repair_joint_weights, dtype=float)
        self.sphere_model = TorchPanda(torch.float32)  # the differentiable Panda the avoidance descends on
        self._retreat_memo = None

    def refine(self, task: Task, q, dq=None, ddq=None, durations=None,
               avoid_until: float | None = None) -> Iterator[Trajectory | str]:
        """The candidates of a batch of paths q (B, N, 7) in normalized time as trajectories, in order,
        or the reason a candidate was dropped. `dq`, `ddq` (B, N, 7): the paths' own derivatives in
        normalized time (both or neither; re-derived from the positions when absent); `durations` (B,):
        the durations to keep where the limits allow (None: as short as they allow). With `avoid_until`
        (a time.perf_counter deadline) and obstacles, the colliding candidates come last, moved out of
        collision first (escape moves, `config.escape_m`, and the avoidance, `config.avoid_steps`, each on
        its own switch). The batch stages run now; each candidate is timed when the iterator reaches it."""
        cfg = self.config
        q = _batch("q", q, None)
        if (dq is None) != (ddq is None):
            raise ValueError("dq and ddq must be given together (or neither: derived from the positions)")
        if dq is not None:
            dq, ddq = _batch("dq", dq, q.shape), _batch("ddq", ddq, q.shape)
        if durations is None:
            if not cfg.retime:
                raise ValueError("durations are required when the refiner does not retime (RefineConfig.retime=False)")
            durations = np.zeros(len(q))
        else:
            durations = np.asarray(durations, dtype=float)
            if durations.shape != (len(q),) or not np.all(np.isfinite(durations)) or np.any(durations < 0):
                raise ValueError(f"durations must be {len(q)} finite numbers >= 0 (one per path), got {durations!r}")
            if not cfg.retime and np.any(durations <= 0):
                raise ValueError("durations must be > 0 when the refiner does not retime (RefineConfig.retime=False)")
        q, dq, ddq = constrained_profiles(task, q, dq, ddq, cfg)
        if cfg.repair_steps:
            q, dq, ddq = repaired_profiles(task, q, dq, ddq, self.dynamics, cfg, self._repair_metric)
        if avoid_until is None or not (cfg.avoid_steps or cfg.escape_m) or not len(task.obstacles):
            return (self._timed(task, q[i], dq[i], ddq[i], durations[i]) for i in range(len(q)))
        return self._avoiding(task, q, dq, ddq, durations, avoid_until)

    def accept(self, task: Task, candidate: Trajectory, clearance_m: float = DEFAULT_CLEARANCE_M) -> Trajectory | str:
        """The candidate as it will be returned, when it is SPEC 6 valid, keeps `clearance_m` from the
        obstacles (`pipeline.core.clearance`) and (with `config.require_executable`) is executable at
        1 kHz, slowed down uniformly where that makes it so (`executable.executable_candidate`);
        otherwise the reason it is dropped, naming the SPEC section or the clearance.
        With the time-optimal timing at acceptance (`config.time_optimal_stage`), the candidate's
        shortcut path (`config.shortcut`, `shortcut.py`) and then its own path are first timed
        time-optimally (from rest to rest, as short as the limits allow); the first of those timings that
        is shorter and passes the same checks is returned."""
        if self._optimal_at_acceptance() and self.config.shortcut:
            short = self._shortcut(task, candidate, clearance_m)
            if short is not None:
                return short
        if self._optimal_at_acceptance():
            optimal = optimal_timing(task, candidate.q, 0.0, self.dynamics, self.config)
            if isinstance(optimal, Trajectory) and optimal.t[-1] < candidate.t[-1]:
                # its own final check ran SPEC 6 and SPEC 8 on these very arrays: both verdicts below
                # come from the validator's and the execution check's memos
                accepted = self._accepted(task, optimal, clearance_m)
                if not isinstance(accepted, str):
                    return accepted
        return self._accepted(task, candidate, clearance_m)

    def _shortcut(self, task: Task, candidate: Trajectory, clearance_m: float) -> Trajectory | None:
        """The candidate's shortcut path (`shortcut.shortcut_waypoints`), densified and timed
        time-optimally, when it has fewer waypoints, is faster, and passes what `accept` asks; where
        `shortcut.cut_corners` cuts its corners, the cut path is timed too and the faster of the two that
        passes is returned; else None."""
        cfg = self.config
        check = SegmentCheck(task, self.dynamics, max(cfg.shortcut_margin_m, clearance_m), cfg.shortcut_torque_scale)
        waypoints = shortcut_waypoints(candidate.q, check)
        if len(waypoints) >= len(candidate.q):
            return None
        polylines = [waypoints]
        if cfg.corner_rounds and len(waypoints) > 2:
            cut = cut_corners(waypoints, check, cfg.corner_fractions, cfg.corner_rounds)
            if len(cut) > len(waypoints):
                polylines.append(cut)
        timings = []
        for polyline in polylines:
            path = densify(polyline, cfg.shortcut_spacing_rad)
            if len(path) < 4:  # the spline fit wants a few points: a straight shortcut split in thirds
                path = np.linspace(polyline[0], polyline[-1], 4) if len(polyline) == 2 else path
            timed = time_optimal_path_timing(task, path, self.dynamics, cfg)
            if timed is not None and timed.t[-1] < candidate.t[-1]:
                timings.append(timed)
        for timed in sorted(timings, key=lambda traj: traj.t[-1]):
            accepted = self._accepted(task, timed, clearance_m)
            if not isinstance(accepted, str):
                return accepted
        return None

    def _optimal_at_acceptance(self) -> bool:
        cfg = self.config
        return cfg.timing == "time-optimal" and cfg.retime and cfg.time_optimal_stage == "accept"

    def _accepted(self, task: Task, candidate: Trajectory, clearance_m: float) -> Trajectory | str:
        verdict = self.validator.check(task, candidate.t, candidate.q, candidate.qd, candidate.qdd)
        if not verdict.valid:
            return f"SPEC 6.{verdict.condition}: {verdict.reason}"
        kept = keeps_clearance(task.obstacles, candidate.q, clearance_m)
        if not kept.kept:
            return kept.reason()
        if not self.config.require_executable:
            return candidate
        return executable_candidate(task, candidate, self.dynamics, self.validator, self.config.execution_rounds,
                                    self.config.execution_margin)

    def _avoiding(self, task: Task, q, dq, ddq, durations, deadline: float) -> Iterator[Trajectory | str]:
        """The candidates whose path is free first, then, only when none of them was taken, the
        colliding ones re-anchored on retreats of wedged ends (`escape.escape_paths`, those now free),
        then the colliding ones, originals and re-anchored, moved out of collision (`avoid.avoided_paths`),
        each as soon as the descent frees it."""
        colliding = []
        for i in range(len(q)):
            if first_collision(task, q[i]) >= 0:
                colliding.append(i)
            else:
                yield self._timed(task, q[i], dq[i], ddq[i], durations[i])
        if not colliding:
            return
        paths, sources = q[colliding], list(colliding)
        ends = self._retreats(task) if self.config.escape_m > 0 else (None, None)
        if any(end is not None for end in ends):  # escape moves: the colliding paths re-anchored on the retreats
            escaped = escape_paths(task, paths, ends, self.config)
            still = []
            for j, i in enumerate(colliding):
                if first_collision(task, escaped[0][j]) >= 0:
                    still.append(j)
                else:
                    yield self._timed(task, escaped[0][j], escaped[1][j], escaped[2][j], durations[i])
            paths = np.concatenate([paths, escaped[0][still]])
            sources += [colliding[j] for j in still]
        for rows, moved in avoided_paths(task, paths, self.config, self.sphere_model, deadline):
            if self.config.repair_after_avoid and self.config.repair_steps:
                moved = self._repaired_if_free(task, moved, deadline)
            for j, row in enumerate(rows):
                yield self._timed(task, moved[0][j], moved[1][j], moved[2][j], durations[sources[row]])

    def _repaired_if_free(self, task: Task, profiles, deadline: float = np.inf):
        """The profiles with the paths that the static-torque repair changes replaced by their repair,
        where the repaired path is still free (SPEC 6.7, exact); the others as they were. With
        `repair_avoid_rounds`, a repair that collides is moved out of collision again (`avoided_paths`)
        and, where that frees it, repaired again, round after round: the path that comes free last
        replaces the original (which is kept where no round frees a path)."""
        q, dq, ddq = (p.copy() for p in profiles)
        trying = np.arange(len(q))  # the paths whose repair is still to be tried
        for round_ in range(self.config.repair_avoid_rounds + 1):
            current = q[trying], dq[trying], ddq[trying]
            fixed = repaired_profiles(task, *current, self.dynamics, self.config, self._repair_metric)
            if fixed[0] is current[0]:
                break
            colliding = []
            for j, row in enumerate(trying):
                if np.array_equal(fixed[0][j], current[0][j]):
                    continue
                if first_collision(task, fixed[0][j]) < 0:
                    q[row], dq[row], ddq[row] = fixed[0][j], fixed[1][j], fixed[2][j]
                else:
                    colliding.append(j)
            if not colliding or round_ == self.config.repair_avoid_rounds or time.perf_counter() >= deadline:
                break
            freed = []  # free again, maybe above the static torque limits: repaired next round
            for rows, moved in avoided_paths(task, fixed[0][colliding], self.config, self.sphere_model, deadline):
                for k, r in enumerate(rows):
                    if first_collision(task, moved[0][k]) < 0:
                        row = trying[colliding[r]]
                        q[row], dq[row], ddq[row] = moved[0][k], moved[1][k], moved[2][k]
                        freed.append(row)
            if not freed:
                break
            trying = np.array(freed)
        return q, dq, ddq

    def _retreats(self, task: Task):
        """`escape.retreats` of the task's ends, remembered for the last task (a plan's batches share them)."""
        key = (task.id, np.asarray(task.start).tobytes(), np.asarray(task.goal).tobytes(), len(task.obstacles))
        if self._retreat_memo is None or self._retreat_memo[0] != key:
            self._retreat_memo = (key, retreats(task, self.config.escape_m))
        return self._retreat_memo[1]

    def _timed(self, task: Task, q, dq, ddq, duration: float) -> Trajectory | str:
        """One profile in normalized time -> a trajectory (`timing.py`), or why not: its path collides
        (checked first: no timing changes that) or the timing found none within the limits."""
        cfg = self.config
        if cfg.screen_collisions and first_collision(task, q) >= 0:
            return COLLISION_FAILURE
        if cfg.timing == "uniform" or not cfg.retime or self._optimal_at_acceptance():
            return uniform_timing(task, q, dq, ddq, duration, self.dynamics, cfg)
        traj = optimal_timing(task, q, duration, self.dynamics, cfg)
        if isinstance(traj, Trajectory) and cfg.screen_collisions and not np.array_equal(traj.q, q) \
                and first_collision(task, traj.q) >= 0:  # resampled along the path: screened again
            return COLLISION_FAILURE
        return traj
