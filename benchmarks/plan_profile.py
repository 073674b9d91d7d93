"""Where the default diffusion planner's plan time goes on a task file: each task planned once under
cProfile, the time spent inside each part of the plan summed per task, medians over the tasks.

    python benchmarks/plan_profile.py [--tasks ../shared/benchmarks/mbm/mbm-dev-small.json] [--payload 3]
        [--n 16] [--checkpoint PATH] [--budget 2] [--seed 2025] [--successful-only] [--out PATH]

Tasks: the first `--n` of the file at `--payload` kg (each task's own payload). Planner:
`diffusion-ddim/one-hot` as `supernominal evaluate` builds it, on `--checkpoint` (default:
`sampling.default_checkpoint`, the scene model when there is one), after one untimed warm-up plan,
each task after `forget_memos` (as if planned alone). Parts (`PARTS`) nest: the avoidance runs inside
the refinement of a batch, the time-optimal timing inside acceptance, the exact collision checks
inside several of them; each row is the time inside that function, wherever it was called from.
cProfile slows pure-Python code more than compiled code, so compare shares within one run, not
milliseconds with an evaluation's plan times. Prints a table and, with `--out`, writes it with the
command, git commit and date (atomically).
"""

from __future__ import annotations

import argparse
import cProfile
import json
import os
import pstats
import statistics
import sys
from pathlib import Path

from _report import provenance  # benchmarks/_report.py, beside this script

PARTS = {  # label -> (module path suffix, function name)
    "denoising (network and scheduler)": ("pipeline/diffusion/sampling.py", "_denoise"),
    "refinement of batches with obstacles (screen, escape, avoidance)": ("pipeline/refine/refine.py", "_avoiding"),
    "  covariant avoidance": ("pipeline/refine/avoid.py", "avoided_paths"),
    "    sphere-model cost and gradient": ("pipeline/core/spheres.py", "collision_cost_and_grad"),
    "acceptance (shortcut, time-optimal timing, checks)": ("pipeline/refine/refine.py", "accept"),
    "  time-optimal timing": ("pipeline/refine/time_optimal.py", "time_optimal_timing"),
    "  clearance check": ("pipeline/core/clearance.py", "keeps_clearance"),
    "  SPEC 8 execution check": ("pipeline/core/execution.py", "check_executable"),
    "SPEC 6 validation (wherever called)": ("pipeline/core/validity.py", "_check"),
    "exact collision checks (broadphase)": ("pipeline/core/scene.py", "_broadphase_batch"),
}


def part_times(profile: cProfile.Profile) -> dict[str, float]:
    """Seconds inside each of `PARTS` (cumulative time; 0 when not called)."""
    stats = pstats.Stats(profile).stats
    out = dict.fromkeys(PARTS, 0.0)
    for (filename, _, name), (_, _, _, cumulative, _) in stats.items():
        for label, (suffix, function) in PARTS.items():
            if name == function and filename.replace(os.sep, "/").endswith(suffix):
                out[label] += cumulative
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--tasks", default="../shared/benchmarks/mbm/mbm-dev-small.json")
    ap.add_argument("--payload", type=float, default=3.0)
    ap.add_argument("--n", type=int, default=16)
    ap.add_argument("--checkpoint", default=None)
    ap.add_argument("--budget", type=float, default=2.0)
    ap.add_argument("--seed", type=int, default=2025)
    ap.add_argument("--successful-only", action="store_true", help="medians over the tasks the planner solves")
    ap.add_argument("--out", default=None)
    args = ap.parse_args(argv)
    if args.n < 1 or args.budget <= 0:
        ap.error("--n must be >= 1 and --budget > 0")
    import torch

    from pipeline.core.tasks import TaskFileError, load_tasks, write_atomic
    from pipeline.core.validity import Validator
    from pipeline.diffusion.sampling import default_checkpoint
    from pipeline.planners import forget_memos, make_planner
    from pipeline.planners.base import run_task

    try:
        tasks = [t for t in load_tasks(args.tasks) if abs(t.payload_kg - args.payload) < 1e-9][:args.n]
    except (OSError, TaskFileError) as exc:
        print(f"plan_profile: {exc}", file=sys.stderr)
        return 2
    if not tasks:
        print(f"plan_profile: no task at {args.payload} kg in {args.tasks}", file=sys.stderr)
        return 2
    torch.set_num_threads(1)
    checkpoint = args.checkpoint or str(default_checkpoint("one-hot"))
    planner = make_planner("diffusion-ddim", encoding="one-hot", checkpoint=checkpoint, budget_s=args.budget,
                           seed=args.seed)
    planner.prepare()
    validator = Validator()
    run_task(planner, tasks[0], validator)  # warm-up: lazy imports, traces, allocations
    rows = []
    for task in tasks:
        forget_memos()
        profile = cProfile.Profile()
        profile.enable()
        row = run_task(planner, task, validator)
        profile.disable()
        rows.append({"task_id": task.id, "success": bool(row["success"]), "plan_time_s": row["plan_time_s"],
                     "parts_s": part_times(profile)})
    kept = [r for r in rows if r["success"]] if args.successful_only else rows
    if not kept:
        print("plan_profile: no task solved", file=sys.stderr)
        return 1
    total = statistics.median(r["plan_time_s"] for r in kept)
    medians = {label: statistics.median(r["parts_s"][label] for r in kept) for label in PARTS}
    print(f"{len(kept)} of {len(rows)} tasks ({sum(r['success'] for r in rows)} solved), checkpoint {checkpoint}")
    print(f"{'part':66s} {'median ms':>10s} {'of plan':>8s}")
    print(f"{'plan (profiled)':66s} {1e3 * total:10.1f} {'':>8s}")
    for label, value in medians.items():
        print(f"{label:66s} {1e3 * value:10.1f} {value / total:8.0%}")
    if args.out:
        report = {**provenance("plan_profile.py", argv), "checkpoint": checkpoint, "tasks": args.tasks,
                  "payload_kg": args.payload, "successful_only": args.successful_only, "planned": len(rows),
                  "kept": len(kept), "plan_time_median_s": total, "part_median_s": medians, "rows": rows}
        write_atomic(Path(args.out), (json.dumps(report, indent=1) + "\n").encode())
        print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
