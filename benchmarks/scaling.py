"""Ray scaling of `datagen`: valid labelled trajectories per second with 1, 2, ... Ray workers.

    python benchmarks/scaling.py [--n 200] [--shard-size 25] [--workers 1,2] [--seed 123] [--local]

For each worker count a fresh local Ray instance with that many CPUs is started (its startup is
timed apart), `generate` runs the whole pipeline (tasks -> plan -> time -> label -> write, one Ray
task in a fresh process per shard) into a temporary folder, and Ray is shut down again. Prints a
JSON report. `--local` adds the same runs on the local (multiprocessing) executor for comparison.
Every run of one seed gives the same rows, so the throughputs compare like for like.

On a shared machine the numbers are only as good as the idle cores: the report records the CPU
count and the load average before each run.
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time
from dataclasses import replace
from pathlib import Path

from pipeline.data.generate import generate
from pipeline.data.stages import DataParams


def _run(p: DataParams) -> dict:
    load_before = os.getloadavg()[0]
    startup = 0.0
    if p.executor == "ray":
        import ray

        os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
        t0 = time.perf_counter()
        ray.init(address="local", num_cpus=p.workers, include_dashboard=False, log_to_driver=False,
                 logging_level="ERROR")
        startup = time.perf_counter() - t0
    try:
        with tempfile.TemporaryDirectory() as tmp:
            t0 = time.perf_counter()
            manifest = generate(p, Path(tmp) / "ds", progress=False)
            wall = time.perf_counter() - t0
    finally:
        if p.executor == "ray":
            import ray

            ray.shutdown()
    rows = manifest["rows"]
    return {"executor": p.executor, "workers": p.workers, "valid_trajectories": rows,
            "attempted": manifest["attempted"], "wall_s": round(wall, 2), "valid_per_s": round(rows / wall, 2),
            "executor_startup_s": round(startup, 2), "load_avg_1min_before": round(load_before, 2)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--n", type=int, default=200)
    ap.add_argument("--shard-size", type=int, default=25)
    ap.add_argument("--workers", default="1,2", help="comma-separated worker counts")
    ap.add_argument("--seed", type=int, default=123)
    ap.add_argument("--local", action="store_true", help="also time the local executor")
    args = ap.parse_args()
    counts = [int(w) for w in args.workers.split(",")]
    base = replace(DataParams(), n_tasks=args.n, shard_size=args.shard_size, seed=args.seed)
    runs = []
    for executor in ("ray", "local") if args.local else ("ray",):
        for w in counts:
            runs.append(_run(replace(base, executor=executor, workers=w)))
    for r in runs:
        one = next(x for x in runs if x["executor"] == r["executor"] and x["workers"] == counts[0])
        r["speedup_vs_%d" % counts[0]] = round(r["valid_per_s"] / one["valid_per_s"], 2)
        r["efficiency"] = round(r["speedup_vs_%d" % counts[0]] * counts[0] / r["workers"], 2)
    rows = {r["valid_trajectories"] for r in runs}
    report = {"tasks_attempted": args.n, "shard_size": args.shard_size, "shards": base.n_shards,
              "seed": args.seed, "cpu_count": os.cpu_count(), "same_rows_in_every_run": len(rows) == 1,
              "runs": runs}
    print(json.dumps(report, indent=1))


if __name__ == "__main__":
    main()
