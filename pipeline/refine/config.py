"""The refinement chain's settings: one documented dataclass for every stage (projection and limit
passes, static-torque repair, collision screen and avoidance, timing, acceptance)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

TIMINGS = ("uniform", "time-optimal")
TIME_OPTIMAL_STAGES = ("accept", "candidate")


@dataclass
class RefineConfig:
    """What `Refiner.refine` does to a batch of paths in normalized time, stage by stage."""

    # -- projection and position limits (`limits.py`)
    project: bool = True  # project sampled profiles onto the integration and boundary constraints
    rederive: bool = True  # after the projection, derivatives from the projected positions, projected again
    limit_passes: int = 3  # then paths past a position limit clipped and derived again, at most this often
    profile_scales: tuple[float, float, float] = (2.4, 9.1, 229.0)  # typical magnitudes of q, q', q'' in
    # normalized time (the projection weights are their inverse squares); the default is the shipped
    # training data's normalization half-ranges, and a diffusion planner passes its checkpoint's own
    # -- static-torque repair (`repair.py`)
    repair_steps: int = 30  # Gauss-Newton steps on a path's static torque excess (0 = off)
    repair_limit_scale: float = 0.9  # the repair works on the static torque above this fraction of the
    # limits, leaving the timing torque to move with. Against 0.985, side by side: 120 held-out tabletop tasks
    # at 3 / 6 / 9 kg, the same 87 solved, 9 kg median duration 1.00 s against 1.46 s; the 57 of 180
    # procedural scene tasks the planner takes over 0.3 s on, 48 solved against 46 (reports/repair_scale_*.json)
    repair_fallback_scale: float = 0.985  # a path whose repair leaves its static torque above this fraction
    # (the re-derivation pulled it back: next to an endpoint that itself holds the payload above
    # `repair_limit_scale`, as the goal of tests/test_refine.py's repair task, its shoulder at 0.98) is
    # repaired again from where it was, above this fraction only
    repair_overshoot: float = 1.5  # each step this many times the linearized step to the threshold
    repair_step_rad: float = 0.3  # largest joint change of a state per repair step
    repair_joint_weights: tuple[float, ...] = (0.1, 0.1, 0.3, 0.3, 1.0, 1.0, 1.0)  # how readily each joint
    # moves in the repair (the metric W^-1 of its steps): a shoulder step swings the hand about 3x as far
    # as a wrist step. Valid first samples at 9 kg, 3 seeds x 39 tasks: 84 of 117 with these, 66 with
    # equal weights (which bent the elbow and put the fingers into the table); 6 kg 164 / 163 of 216
    # -- collision screen and avoidance (`avoid.py`)
    screen_collisions: bool = True  # check each candidate's path for collisions (SPEC 6.7) before timing it
    avoid_steps: int = 60  # steps of the collision avoidance (0 = off; it runs only when the caller gives
    # `avoid_until`): a candidate whose path collides descends the sphere model's penetration
    # (`avoid_margin_m`) along the covariant gradient (CHOMP's: the gradient smoothed by the inverse of
    # the paths' squared second differences, so a step bends the whole path, not single states) until its
    # re-derived path is free (checked exactly) or the steps run out
    avoid_step_rad: float = 0.03  # largest joint change of any state per avoidance step
    avoid_state_stride: int = 2  # each avoidance step evaluates every this-many-th interior state, in turn
    # (half the sphere-model cost a step; the covariant metric spreads the gradient over the path). On the
    # 68 of 180 held-out procedural tasks (3 / 5 / 7 kg) the planner takes over 0.3 s on, side by side:
    # stride 1 solved 56 (median plan time 600 ms), 2 59 (461 ms), 4 56 (433 ms); reports/hard_scene_variants.json
    avoid_check_every: int = 10  # re-derivation and exact collision check of the paths still moving, every this many steps
    avoid_margin_m: float = 0.02  # clearance the avoidance's sphere-model penetration cost asks for
    repair_after_avoid: bool = True  # the avoided paths that cannot hold the payload at rest inside (the
    # descent knows no torque) go through the static-torque repair again, kept where still free
    repair_avoid_rounds: int = 0  # a repaired path that collides again is avoided again and repaired
    # again, up to this many rounds (0: the avoided path is kept unrepaired)
    escape_m: float = 0.12  # escape moves (`escape.py`, with the avoidance): colliding candidates also go
    # start -> a retreat of the hand this far back -> the sampled path -> the goal's retreat -> goal (0 = off)
    escape_fraction: float = 0.2  # share of a path's states on each straight move to or from a retreat
    # -- timing (`timing.py`)
    retime: bool = True  # time the path at the target payload (off: the given durations as they are)
    timing: str = "uniform"  # "uniform": one uniform time scaling (`core.retime.minimal_duration`);
    # "time-optimal": `pipeline.refine.time_optimal.time_optimal_trajectory` (non-uniform, jerk-limited)
    time_optimal_stage: str = "accept"  # where the time-optimal timing runs: "accept" = candidates are
    # screened with the uniform timing and only the one `Refiner.accept` is about to return is timed
    # time-optimally (one call per plan; the uniform one is kept where that finds none, or none shorter);
    # "candidate" = every candidate time-optimally as `refine` yields it
    time_optimal_samples: int = 64  # output samples (at least the path's own) and reachability grid points of
    time_optimal_gridpoints: int = 80  # the time-optimal timing (`time_optimal.TimeOptimalConfig.gridpoints`)
    time_optimal_retry_below: float = 0.9  # a timing that found none, or had to back its limit scale off below
    # this share of `limit_scale`, is tried again on the retry's samples and grid, and the shorter kept
    # (0 = never): denser, the 1 kHz stream's quintics between samples follow the smoothed motion and the
    # grid misses less of a winding path's curvature, so the timing backs off less. On the accepted
    # candidates of 42 held-out procedural tasks at 5 / 7 kg, 256 samples on 240 points timed the same paths
    # in a median 1.45 s (mean 1.82 s) against 1.57 s (2.52 s) on 64 on 80, never longer; always dense, the
    # tabletop's median plan time was 26 ms against 17 ms (reports/time_optimal_density_*.json)
    time_optimal_retry_samples: int = 256
    time_optimal_retry_gridpoints: int = 240
    limit_scale: float = 0.995  # fraction of the limits the time scaling aims at
    time_scaling_rounds: int = 3  # grid rounds of the uniform scaling's search (each 8x finer): durations at
    # most 0.2% above the shortest (6 rounds: 4e-6), 0.06 ms a 9 kg try sooner
    # -- shortcuts at acceptance (`shortcut.py`; with the time-optimal timing at acceptance)
    shortcut: bool = True  # time the path through the candidate's farthest feasible samples first (kept
    # when valid, clear, executable and faster; else the candidate's own path as before)
    shortcut_margin_m: float = 0.01  # shortcut segments keep this from the boxes (at least the clearance;
    # less near an endpoint), so that the spline through them keeps the clearance
    shortcut_torque_scale: float = 0.95  # and hold the payload at rest within this share of tau_max
    shortcut_spacing_rad: float = 0.25  # the shortcut polyline densified to this (max-norm) before the
    # timing fits its spline through it: a spline through the corners alone swings wide of the segments,
    # one through a dense polyline turns its corners tightly and the timing slows to a crawl there. On the
    # same 68 tasks: 0.1 rad solved 58, median duration 3.15 s; 0.25 59, 2.57 s; 0.4 57, 2.59 s
    corner_rounds: int = 2  # passes of `shortcut.cut_corners` over the shortcut polyline (0 = none): where
    # it cuts a corner, both polylines are timed and the faster one that passes acceptance is returned
    corner_fractions: tuple[float, ...] = (0.5, 0.25)  # where on its legs a corner is cut, tried in order
    # -- acceptance (`executable.py`, `Refiner.accept`)
    require_executable: bool = True  # accept a SPEC 6 valid candidate only when it is also executable at
    # 1 kHz (SPEC 8, `core.execution.check_executable`); else slow it down uniformly and check again
    execution_rounds: int = 3  # uniform slow-downs of a valid, non-executable candidate before it is dropped
    execution_margin: float = 1.02  # each slow-down this much beyond what the worst limit ratio asks

    def __post_init__(self) -> None:
        weights = np.asarray(self.repair_joint_weights, dtype=float)
        if weights.shape != (7,) or not np.all(weights > 0):
            raise ValueError(f"repair_joint_weights must be 7 positive numbers, got {self.repair_joint_weights!r}")
        if self.timing not in TIMINGS:
            raise ValueError(f"timing must be one of {list(TIMINGS)}, got {self.timing!r}")
        if self.time_optimal_stage not in TIME_OPTIMAL_STAGES:
            raise ValueError(f"time_optimal_stage must be one of {list(TIME_OPTIMAL_STAGES)}, "
                             f"got {self.time_optimal_stage!r}")
        if len(self.profile_scales) != 3 or not all(s > 0 for s in self.profile_scales):
            raise ValueError(f"profile_scales must be 3 positive numbers, got {self.profile_scales!r}")
        for name in ("limit_passes", "repair_steps", "avoid_steps", "repair_avoid_rounds", "time_scaling_rounds",
                     "execution_rounds"):
            if getattr(self, name) < 0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)}")
        if self.escape_m < 0 or not 0 < self.escape_fraction < 0.5:
            raise ValueError(f"escape_m must be >= 0 and escape_fraction in (0, 0.5), got {self.escape_m}, "
                             f"{self.escape_fraction}")
        if self.avoid_check_every < 1 or self.avoid_state_stride < 1:
            raise ValueError(f"avoid_check_every and avoid_state_stride must be >= 1, got {self.avoid_check_every}, "
                             f"{self.avoid_state_stride}")
        if (min(self.time_optimal_samples, self.time_optimal_retry_samples) < 4
                or min(self.time_optimal_gridpoints, self.time_optimal_retry_gridpoints) < 3
                or not 0 <= self.time_optimal_retry_below <= 1):
            raise ValueError("time_optimal_samples and time_optimal_retry_samples must be >= 4, the gridpoints >= 3 "
                             f"and time_optimal_retry_below in [0, 1], got {self.time_optimal_samples}, "
                             f"{self.time_optimal_retry_samples}, {self.time_optimal_gridpoints}, "
                             f"{self.time_optimal_retry_gridpoints}, {self.time_optimal_retry_below}")
        if not self.execution_margin >= 1.0:
            raise ValueError(f"execution_margin must be >= 1, got {self.execution_margin}")
        if not 0 < self.repair_limit_scale <= self.repair_fallback_scale <= 1:
            raise ValueError("0 < repair_limit_scale <= repair_fallback_scale <= 1 required, got "
                             f"{self.repair_limit_scale}, {self.repair_fallback_scale}")
        if not 0 < self.limit_scale <= 1:
            raise ValueError(f"limit_scale must be in (0, 1], got {self.limit_scale}")
        if self.corner_rounds < 0 or not all(0 < f <= 0.5 for f in self.corner_fractions):
            raise ValueError("corner_rounds must be >= 0 and every corner fraction in (0, 0.5], got "
                             f"{self.corner_rounds}, {self.corner_fractions}")
        if not (self.shortcut_margin_m >= 0 and 0 < self.shortcut_torque_scale <= 1 and self.shortcut_spacing_rad > 0):
            raise ValueError("shortcut_margin_m >= 0, shortcut_torque_scale in (0, 1] and shortcut_spacing_rad > 0 "
                             f"required, got {self.shortcut_margin_m}, {self.shortcut_torque_scale}, "
                             f"{self.shortcut_spacing_rad}")
