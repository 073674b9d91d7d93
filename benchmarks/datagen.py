"""Data-generation throughput: valid labelled trajectories per second, split by stage.

    python benchmarks/datagen.py [--n 400] [--workers 2] [--shard-size 50]

Runs the `datagen` shard jobs (tasks -> plan -> time -> label -> write) into a temporary folder
and reports wall-clock throughput and each stage's share of the workers' time. Task sampling (IK)
is reported separately: the throughput figure counts plan + time + label + write, as the baseline
(a plain OMPL + TOPP-RA-with-torque + label + validity loop, 46/s with 2 processes) did.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from dataclasses import replace
from pathlib import Path

from pipeline.data.generate import Layout, map_shards
from pipeline.data.stages import DataParams


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--n", type=int, default=400)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--shard-size", type=int, default=50)
    ap.add_argument("--seed", type=int, default=123)
    args = ap.parse_args()
    p = replace(DataParams(), n_tasks=args.n, shard_size=args.shard_size, workers=args.workers, seed=args.seed)
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        results = map_shards("all", p, list(range(p.n_shards)), Layout(dataset=Path(tmp)), progress=False)
        wall = time.perf_counter() - t0
    rows = sum(r["rows"] for r in results)
    stages = {k: sum(r["stages"][k] for r in results) for k in results[0]["stages"]}
    worker_total = sum(stages.values())
    without_tasks = worker_total - stages["tasks"]
    # wall time that is not task sampling, assuming the workers were busy in the same proportions
    wall_without_tasks = wall * without_tasks / worker_total
    report = {
        "tasks_attempted": args.n, "valid_trajectories": rows, "workers": args.workers, "wall_s": round(wall, 2),
        "valid_per_s_including_task_sampling": round(rows / wall, 1),
        "valid_per_s_plan_time_label_write": round(rows / wall_without_tasks, 1),
        "stage_ms_per_trajectory": {k: round(v / max(rows, 1) * 1e3, 2) for k, v in stages.items()},
        "stage_share": {k: round(v / worker_total, 3) for k, v in stages.items()},
    }
    print(json.dumps(report, indent=1))


if __name__ == "__main__":
    main()
