"""From a path to an executable trajectory, for any planner: projection and limit passes,
static-torque repair, collision screen and avoidance, timing (uniform or time-optimal), and the
acceptance of a candidate (SPEC 6 valid and executable at 1 kHz, slowed down where that makes it so).

    from pipeline.refine import Refiner, RefineConfig
    for candidate in Refiner(RefineConfig()).refine(task, q):  # q (B, N, 7): paths in normalized time
        ...  # a Trajectory, or the reason (str) the candidate was dropped; then Refiner.accept(task, candidate)
"""

from pipeline.refine.avoid import avoid_collisions, avoided_paths, covariant_metric
from pipeline.refine.config import TIMINGS, RefineConfig
from pipeline.refine.executable import executable_candidate, slowdown_factor
from pipeline.refine.limits import constrained_profiles, rederived, within_position_limits
from pipeline.refine.refine import COLLISION_FAILURE, Refiner
from pipeline.refine.repair import REPAIR_FALLBACK_SCALE, REPAIR_LIMIT_SCALE, repair_static_torque, repaired_profiles
from pipeline.refine.timing import STATIC_TORQUE_FAILURE, TIME_OPTIMAL_FAILURE, optimal_timing, uniform_timing

__all__ = [
    "COLLISION_FAILURE", "REPAIR_FALLBACK_SCALE", "REPAIR_LIMIT_SCALE", "STATIC_TORQUE_FAILURE",
    "TIME_OPTIMAL_FAILURE", "TIMINGS",
    "RefineConfig", "Refiner", "avoid_collisions", "avoided_paths", "constrained_profiles", "covariant_metric",
    "executable_candidate",
    "optimal_timing", "rederived", "repair_static_torque", "repaired_profiles", "slowdown_factor", "uniform_timing",
    "within_position_limits",
]
