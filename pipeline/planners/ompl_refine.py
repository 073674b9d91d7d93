"""`ompl-refine`: OMPL's RRTConnect path through the same refinement chain as the diffusion planner's
samples (`pipeline.refine.Refiner`), the ablation of the learned prior: what the diffusion planner
adds over a classical path refined the same way.

Each attempt plans a collision-free path (`pipeline.plan.plan_path`), resamples it by arc length to
the refiner's N states along a rest-to-rest time law, refines it (derivatives re-derived from the
positions, static-torque repair, collision screen, timing as short as the limits allow) and accepts
it when valid and executable at 1 kHz (`Refiner.accept`); attempts repeat within the time budget, as
the OMPL + TOPP-RA baselines do.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from pipeline.core.dynamics import PayloadDynamics
from pipeline.core.scene import arc_length_knots
from pipeline.core.tasks import Task
from pipeline.plan import PlannerConfig
from pipeline.planners.base import PlanOutcome, Planner, plan_with_path_retries
from pipeline.refine import RefineConfig, Refiner

TIME_LAWS = ("min-jerk", "uniform")


@dataclass
class OmplRefineConfig:
    """Settings of the `ompl-refine` method."""

    samples: int = 64  # N states of the resampled path (the diffusion model's horizon)
    time_law: str = "min-jerk"  # arc-length fraction of state i at normalized time tau_i = i / (N - 1):
    # "min-jerk" 10 tau^3 - 15 tau^4 + 6 tau^5 (at rest at both ends, as the re-derived profile must be),
    # "uniform" tau (constant speed along the path, so the re-derivation must brake within one interval)
    planner: PlannerConfig = field(default_factory=PlannerConfig)  # RRTConnect, simplification, densification
    refine: RefineConfig = field(default_factory=lambda: RefineConfig(timing="time-optimal"))  # the chain as the
    # diffusion planner runs it (`sampling.diffusion_refine_config`: the accepted candidate's shortcut and
    # its own path timed time-optimally); no avoidance: the path is free

    def __post_init__(self) -> None:
        if self.samples < 3:
            raise ValueError(f"samples must be >= 3, got {self.samples}")
        if self.time_law not in TIME_LAWS:
            raise ValueError(f"time_law must be one of {list(TIME_LAWS)}, got {self.time_law!r}")


def resample_by_arc_length(waypoints: np.ndarray, samples: int, time_law: str = "min-jerk") -> np.ndarray | None:
    """`samples` states (samples, 7) along the polyline through `waypoints` (K, 7), at the arc-length
    fractions the time law gives at uniform normalized times, linearly interpolated between waypoints
    (so on the path the planner checked); None when the path has fewer than two distinct points."""
    knots = arc_length_knots(waypoints)
    if knots is None:
        return None
    points, s = knots
    tau = np.linspace(0.0, 1.0, samples)
    frac = tau**3 * (10.0 - 15.0 * tau + 6.0 * tau**2) if time_law == "min-jerk" else tau
    seg = np.clip(np.searchsorted(s, frac, side="right") - 1, 0, len(s) - 2)
    w = ((frac - s[seg]) / (s[seg + 1] - s[seg]))[:, None]
    out = points[seg] + w * (points[seg + 1] - points[seg])
    out[0], out[-1] = points[0], points[-1]
    return out


class OmplRefine(Planner):
    name = "ompl-refine"

    def __init__(self, time_budget_s: float = 10.0, config: OmplRefineConfig | None = None):
        self.time_budget_s = time_budget_s
        self.config = config or OmplRefineConfig()
        self.dynamics = PayloadDynamics()
        self.refiner = Refiner(self.config.refine, self.dynamics)

    def plan(self, task: Task, deadline: float) -> PlanOutcome:
        return plan_with_path_retries(task, self.config.planner, deadline, self.dynamics,
                                      lambda waypoints: self._refined(task, waypoints),
                                      clearance_m=self.clearance_m)

    def _refined(self, task: Task, waypoints: np.ndarray):
        """(trajectory, '') of a planned path through the refiner, valid and executable at 1 kHz, or
        (None, the reason)."""
        q = resample_by_arc_length(waypoints, self.config.samples, self.config.time_law)
        if q is None:
            return None, "plan: the path has no length"
        last = "refine: no candidate"
        for candidate in self.refiner.refine(task, q[None]):
            accepted = (candidate if isinstance(candidate, str)
                        else self.refiner.accept(task, candidate, self.clearance_m))
            if not isinstance(accepted, str):  # valid, and executable at 1 kHz
                return accepted, ""
            last = accepted
        return None, last
