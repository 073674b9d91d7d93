"""benchmarks/latency.py's per-planner summary on hand-made rows: plan time over every attempt, and the
motion statistics (duration, joint-space path length, plan + execute) over the successes only."""

from __future__ import annotations

import numpy as np
from _helpers import benchmark_module


def _row(task: str, success: bool, plan_s: float, duration_s: float = 0.0, length_rad: float = 0.0) -> dict:
    q = np.zeros((3, 7))
    q[1, 0], q[2, 0] = length_rad / 2, length_rad  # two equal steps along joint 1
    return {"task_id": task, "payload_kg": 3.0, "success": success, "plan_time_s": plan_s,
            "t": np.array([0.0, duration_s / 2, duration_s]) if success else None, "q": q if success else None}


def test_motion_statistics_are_over_successes_and_plan_time_over_every_attempt():
    latency = benchmark_module("latency")
    rows = [_row("a", True, 0.010, 1.0, 2.0), _row("b", True, 0.030, 3.0, 4.0), _row("c", True, 0.020, 2.0, 3.0),
            _row("d", False, 2.0)]
    s = latency.summary(rows)
    assert s["success_rate"] == 0.75
    assert s["median_ms"] == 25.0  # (20 + 30) / 2 over all four attempts, the failure's 2 s among them
    assert s["median_success_ms"] == 20.0
    assert s["duration_success_median_s"] == 2.0
    assert s["path_length_success_median_rad"] == 3.0
    assert s["plan_execute_success_median_s"] == 2.02  # task c: 0.02 s planning + 2 s motion
