"""How long `diffusion-ddim` takes to succeed on the project's own procedural scenes: the share of the
budget that `diffusion-ddim+ompl-refine` (`pipeline.planners.fallback`) gives it before OMPL.

    python benchmarks/fallback_share.py [--per-family 20] [--families shelf cage bin clutter under]
        [--payloads 3 5 7] [--budget 2] [--seed 90210] [--shares 0.1 0.25 0.5]
        [--out reports/fallback_share.json]

Plans held-out tasks of the scene families (`scene_inference.held_out_tasks`, from a seed other than
the training data's) at each payload with `diffusion-ddim` (the default checkpoint, `--budget` s a
task). Over its successes it reports the plan-time percentiles and, for each share, the fraction of
them that came within share x budget: the successes the hybrid keeps from the diffusion planner with
that share (the others it would hand to OMPL, later). Writes them, per family too, with the command,
git commit and date, to `--out` (atomically). Only these procedural scenes are used, never the
third-party benchmark's tasks.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from _report import provenance  # benchmarks/_report.py, beside this script
from scene_inference import FAMILIES, add_held_out_arguments, held_out_tasks

PERCENTILES = (50, 90, 95, 99)


def summary(rows: list[dict], budget_s: float, shares) -> dict:
    """Success and, over the successes, plan-time percentiles (ms) and the fraction within each share."""
    times = np.array([r["plan_time_s"] for r in rows if r["success"]])
    out = {"tasks": len(rows), "success": int(len(times))}
    if len(times):
        out["plan_time_success_ms"] = {f"p{p}": round(float(np.percentile(times, p)) * 1e3, 2) for p in PERCENTILES}
        out["within_share"] = {f"{s:g}": round(float(np.mean(times <= s * budget_s)), 4) for s in shares}
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    add_held_out_arguments(ap)
    ap.add_argument("--shares", type=float, nargs="+", default=[0.1, 0.25, 0.5])
    ap.add_argument("--out", default="reports/fallback_share.json")
    args = ap.parse_args(argv)
    if args.per_family < 1 or args.budget <= 0 or not all(0 < s < 1 for s in args.shares):
        sys.exit("fallback_share: --per-family >= 1, --budget > 0 and shares in (0, 1) required")
    unknown = sorted(set(args.families) - set(FAMILIES))
    if unknown:
        sys.exit(f"fallback_share: unknown families {unknown}; one of {list(FAMILIES)}")

    from pipeline.core.tasks import write_atomic
    from pipeline.core.validity import Validator
    from pipeline.diffusion.sampling import default_checkpoint
    from pipeline.plan import seed_process
    from pipeline.planners import make_planner
    from pipeline.planners.base import run_task

    seed_process(1)
    tasks = held_out_tasks(args.families, args.per_family, args.seed)
    checkpoint = str(default_checkpoint("one-hot"))
    planner = make_planner("diffusion-ddim", checkpoint=checkpoint, budget_s=args.budget, seed=0)
    planner.prepare()
    validator = Validator()
    rows = []
    for payload in args.payloads:
        for task in tasks:
            row = run_task(planner, task.with_payload(payload), validator)
            rows.append({"family": task.id.rsplit("-", 1)[0], "payload_kg": payload, "success": row["success"],
                         "plan_time_s": row["plan_time_s"]})
    report = {**provenance("fallback_share.py", argv), "checkpoint": checkpoint,
              "budget_s": args.budget, "payloads_kg": args.payloads, "per_family": args.per_family,
              "all": summary(rows, args.budget, args.shares),
              "family": {f: summary([r for r in rows if r["family"] == f], args.budget, args.shares)
                         for f in args.families},
              "payload": {f"{m:g}": summary([r for r in rows if r["payload_kg"] == m], args.budget, args.shares)
                          for m in args.payloads}}
    print(json.dumps(report["all"]))
    write_atomic(Path(args.out), (json.dumps(report, indent=1) + "\n").encode())
    print(f"wrote {args.out}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
