"""`diffusion-ddim+ompl-refine`: the diffusion planner first, OMPL's path through the same refinement
after it when the samples find no valid trajectory.

The diffusion planner plans in milliseconds where its samples are free, and runs out of samples in
shelves and cages, where a classical planner still finds a path. This method gives the diffusion
planner the first `diffusion_share` of the budget and `ompl-refine` (`pipeline.planners.ompl_refine`)
the rest: the learned prior's latency where it works, the classical planner's reach where it does not.
It is a method of its own, reported beside `diffusion-ddim` and `ompl-refine`, never in their place:
the `diffusion-*` methods plan without OMPL.

A task whose start or goal cannot hold the payload at rest is refused at once (no trajectory can be
valid), without the fallback. The row's `info` says which planner returned the trajectory (`stage`)
and holds each planner's own info.
"""

from __future__ import annotations

import time

from pipeline.core.tasks import Task
from pipeline.planners.base import PlanOutcome, Planner, endpoint_payload_failure

DEFAULT_DIFFUSION_SHARE = 0.25  # of the budget, before the fallback starts (docs/design.md, "Fallback")


class FallbackPlanner(Planner):
    """`primary` until `diffusion_share` of the budget has passed, then `fallback` until the deadline."""

    def __init__(self, primary: Planner, fallback: Planner, time_budget_s: float = 10.0,
                 diffusion_share: float = DEFAULT_DIFFUSION_SHARE):
        if not 0.0 < diffusion_share < 1.0:
            raise ValueError(f"diffusion_share must be in (0, 1), got {diffusion_share}")
        self.primary, self.fallback = primary, fallback
        self.time_budget_s = time_budget_s
        self.diffusion_share = float(diffusion_share)
        method, slash, encoding = primary.name.partition("/")  # the encoding, as the diffusion methods' names carry it
        self.name = f"{method}+{fallback.name}{slash}{encoding}"

    @property
    def clearance_m(self) -> float:
        return self.primary.clearance_m

    @clearance_m.setter
    def clearance_m(self, value: float) -> None:
        self.primary.clearance_m = self.fallback.clearance_m = float(value)

    def prepare(self) -> None:
        self.primary.prepare()
        self.fallback.prepare()

    def randomize_weights(self, seed: int = 0, std: float = 0.05) -> None:
        """The primary's networks with random weights (the `@random` ablation of the diffusion part)."""
        self.primary.randomize_weights(seed, std)

    def plan(self, task: Task, deadline: float) -> PlanOutcome:
        start = time.perf_counter()
        handoff = min(deadline, start + self.diffusion_share * max(deadline - start, 0.0))
        first = self.primary.plan(task, handoff)
        if first.trajectory is not None:
            return PlanOutcome(first.trajectory, "", {"stage": self.primary.name, "primary": first.info})
        dynamics = getattr(self.primary, "dynamics", None)
        if dynamics is not None and endpoint_payload_failure(task, dynamics):
            return PlanOutcome(None, first.failure, {"stage": "", "primary": first.info})
        second = self.fallback.plan(task, deadline)
        info = {"stage": self.fallback.name if second.trajectory is not None else "", "primary": first.info,
                "fallback": second.info, "fallback_start_s": round(time.perf_counter() - start, 6)}
        if second.trajectory is not None:
            return PlanOutcome(second.trajectory, "", info)
        return PlanOutcome(None, f"{self.primary.name}: {first.failure}; {self.fallback.name}: {second.failure}", info)
