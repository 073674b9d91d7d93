"""From a path to an executable trajectory, for any planner: projection and limit passes,
static-torque repair, collision screen and avoidance, timing (uniform or time-optimal).

    from pipeline.refine import Refiner, RefineConfig
    for candidate in Refiner(RefineConfig()).refine(task, q):  # q (B, N, 7): paths in normalized time
        ...  # a Trajectory, or the reason (str) the candidate was dropped
"""

from pipeline.refine.avoid import avoid_collisions, covariant_metric
from pipeline.refine.config import TIMINGS, RefineConfig
from pipeline.refine.limits import constrained_profiles, rederived, within_position_limits
from pipeline.refine.refine import COLLISION_FAILURE, Refiner
from pipeline.refine.repair import REPAIR_LIMIT_SCALE, repair_static_torque, repaired_profiles
from pipeline.refine.timing import STATIC_TORQUE_FAILURE, TIME_OPTIMAL_FAILURE, optimal_timing, uniform_timing

__all__ = [
    "COLLISION_FAILURE", "REPAIR_LIMIT_SCALE", "STATIC_TORQUE_FAILURE", "TIME_OPTIMAL_FAILURE", "TIMINGS",
    "RefineConfig", "Refiner", "avoid_collisions", "constrained_profiles", "covariant_metric", "optimal_timing",
    "rederived", "repair_static_torque", "repaired_profiles", "uniform_timing", "within_position_limits",
]
