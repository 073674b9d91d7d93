"""Scene-family mix: task sampling throughput and rejects per family, then the data stages on a mix.

    python benchmarks/scene_mix.py [--per-family 30] [--n 100] [--workers 2] [--shard-size 25]
                                   [--families tabletop:0.2,shelf:0.2,...] [--out reports/data/scene_mix.json]

Part 1 samples `--per-family` tasks of every family (`sample_task` / `sample_scene_task`, a
generator per task) and reports tasks per second and the reasons tries were rejected (IK found no
solution, collision, static capacity below MIN_HOLD_KG, no reachable place, start and goal too
close; tabletop's sampler does not count its tries). Part 2 writes a copy of params.yaml's `data`
section with `families` set to the mix into a temporary folder, loads it the way `supernominal
datagen --params` does, and runs the data stages (tasks -> OMPL plan -> TOPP-RA time -> label, the
functions `datagen` runs per shard, one fresh process per shard) on `--n` tasks, keeping each task's
outcome so that the OMPL, TOPP-RA and label rejects can be split by family. Writes the JSON report
with the command, git commit and date.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from collections import Counter
from concurrent.futures import ProcessPoolExecutor
from dataclasses import replace
from pathlib import Path

import numpy as np
import yaml

from _report import provenance  # benchmarks/_report.py, beside this script

MIX = "tabletop:0.2,shelf:0.2,cage:0.15,bin:0.15,clutter:0.15,under:0.15"


def sample_families(per_family: int, seed: int) -> dict:
    from pipeline.core.robot import load_panda
    from pipeline.task_sampler import FAMILIES, sample_scene_task, sample_task

    load_panda()
    out = {}
    for family in FAMILIES:
        rejects: dict = {}
        failed, boxes = 0, []
        t0 = time.perf_counter()
        for k in range(per_family):
            rng = np.random.default_rng([seed, k])
            if family == "tabletop":
                task = sample_task(f"{family}-{k}", rng)
            else:
                st = sample_scene_task(f"{family}-{k}", rng, family=family, rejects=rejects)
                task = None if st is None else st.task
            failed += task is None
            if task is not None:
                boxes.append(len(task.obstacles))
        wall = time.perf_counter() - t0
        out[family] = {"tasks": per_family - failed, "failed": failed, "seconds": round(wall, 3),
                       "tasks_per_s": round((per_family - failed) / wall, 3),
                       "rejected_tries": dict(sorted(rejects.items())) if family != "tabletop" else "not counted",
                       "boxes_mean": round(float(np.mean(boxes)), 2) if boxes else None,
                       "boxes_max": int(max(boxes)) if boxes else None}
        print(f"{family:9s} {out[family]['tasks_per_s']:6.2f} tasks/s  rejects {out[family]['rejected_tries']}",
              file=sys.stderr)
    return out


def shard_outcomes(raw: dict, shard: int) -> list[dict]:
    """Every stage of one shard, with each task's outcome (family, stage reached, reason, seconds)."""
    from pipeline.data.stages import DataParams, label_shard, plan_shard, tasks_for_shard, time_shard
    from pipeline.task_sampler import choose_family, parse_family_mix

    p = DataParams.from_dict(raw)
    mix = parse_family_mix(p.families)
    one = replace(p, shard_size=1)  # a task's tasks are a pure function of (seed, index): the same task, timed alone
    tasks, sample_s = [], {}
    for k in p.shard_tasks(shard):
        t0 = time.perf_counter()
        tasks += tasks_for_shard(one, k)
        sample_s[k] = time.perf_counter() - t0
    paths = plan_shard(p, shard, tasks)
    timed = time_shard(p, shard, tasks, paths)
    sampled = {t.id for t in tasks}
    out = []
    for k in p.shard_tasks(shard):
        tid = f"d{p.seed}-{k:06d}"
        row = {"task": tid, "family": choose_family(mix, np.random.default_rng([p.seed, 1, k])),
               "sample_s": sample_s[k]}
        if tid not in sampled:
            out.append(row | {"outcome": "sample", "reason": "no task within max_tries"})
            continue
        i = timed.column("task_id").to_pylist().index(tid)
        row |= {"plan_s": timed.column("plan_s")[i].as_py(), "time_s": timed.column("time_s")[i].as_py()}
        failure = timed.column("failure")[i].as_py()
        if timed.column("q")[i].as_py() is None:
            stage = "time" if failure.startswith("time:") else "plan"
            out.append(row | {"outcome": stage, "reason": failure.split(" within")[0] or "unknown"})
            continue
        table, rejects = label_shard(p, shard, tasks, timed.slice(i, 1))
        if table.num_rows:
            out.append(row | {"outcome": "valid", "label_kg": table.column("max_payload_kg")[0].as_py()})
        else:
            out.append(row | {"outcome": "label", "reason": next(iter(rejects))})
    return out


def run_stages(n: int, workers: int, shard_size: int, families: str, seed: int) -> tuple[dict, dict]:
    from pipeline.data.stages import DataParams
    from pipeline.params import load_params, section

    data = dict(section(load_params("params.yaml"), "data"))
    data.update(families=families, n_tasks=n, shard_size=shard_size, workers=workers, seed=seed)
    with tempfile.TemporaryDirectory() as tmp:
        params_file = Path(tmp) / "params.yaml"
        params_file.write_text(yaml.safe_dump({"data": data}, sort_keys=False))
        p = DataParams.from_dict(section(load_params(params_file), "data", params_file))
    raw = {k: getattr(p, k) for k in p.__dataclass_fields__}
    t0 = time.perf_counter()
    with ProcessPoolExecutor(workers, max_tasks_per_child=1) as pool:  # OMPL's seed is per process
        rows = [r for shard in pool.map(shard_outcomes, [raw] * p.n_shards, range(p.n_shards)) for r in shard]
    wall = time.perf_counter() - t0
    per_family = {}
    for family in sorted({r["family"] for r in rows}):
        mine = [r for r in rows if r["family"] == family]
        outcomes = Counter(r["outcome"] for r in mine)
        labels = [r["label_kg"] for r in mine if r["outcome"] == "valid"]
        per_family[family] = {
            "attempted": len(mine), "valid": outcomes["valid"],
            "rejects": {stage: dict(Counter(r["reason"] for r in mine if r["outcome"] == stage))
                        for stage in ("sample", "plan", "time", "label") if outcomes[stage]},
            "mean_s": {k: round(float(np.mean([r[k] for r in mine if k in r])), 3)
                       for k in ("sample_s", "plan_s", "time_s") if any(k in r for r in mine)},
            "label_kg_p50": round(float(np.median(labels)), 3) if labels else None,
        }
    valid = sum(r["outcome"] == "valid" for r in rows)
    summary = {"params": {k: raw[k] for k in ("seed", "n_tasks", "shard_size", "workers", "families",
                                              "max_iterations", "clearance_m")},
               "wall_s": round(wall, 1), "attempted": len(rows), "valid": valid,
               "tasks_per_s": round(len(rows) / wall, 3), "valid_per_s": round(valid / wall, 3)}
    print(json.dumps(summary), file=sys.stderr)
    return summary, per_family


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--per-family", type=int, default=30, help="tasks sampled per family in part 1")
    ap.add_argument("--n", type=int, default=100, help="tasks of the mix run through the data stages (0: skip)")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--shard-size", type=int, default=25)
    ap.add_argument("--families", default=MIX)
    ap.add_argument("--seed", type=int, default=321)
    ap.add_argument("--out", default="reports/data/scene_mix.json")
    args = ap.parse_args()
    if args.per_family < 1 or args.n < 0 or args.workers < 1 or args.shard_size < 1:
        sys.exit("scene_mix: --per-family, --workers and --shard-size must be >= 1 and --n >= 0")
    from pipeline.core.tasks import write_atomic
    from pipeline.task_sampler import parse_family_mix

    try:
        parse_family_mix(args.families)
    except ValueError as exc:
        sys.exit(f"scene_mix: --families: {exc}")
    report = {**provenance("scene_mix.py"), "cpus": os.cpu_count(),
              "sampling": sample_families(args.per_family, args.seed)}
    if args.n:
        report["stages"], report["stages_per_family"] = run_stages(args.n, args.workers, args.shard_size,
                                                                   args.families, args.seed)
    write_atomic(Path(args.out), (json.dumps(report, indent=1) + "\n").encode())
    print(f"wrote {args.out}", file=sys.stderr)


if __name__ == "__main__":
    main()
