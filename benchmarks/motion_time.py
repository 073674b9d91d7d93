"""Plan time against motion time, side by side in one run: the diffusion planner with the uniform and
with the time-optimal timing, beside the classical planners, on the same tasks and payloads.

    python benchmarks/motion_time.py [--tasks reports/eval/tasks.json] [--n 40] [--payloads 3 6 9]
        [--budget 2] [--methods diffusion-uniform diffusion-time-optimal-no-shortcut diffusion-time-optimal
                               toppra-torque toppra-torque-jerk ompl-refine]
        [--checkpoint models/one-hot.pt] [--out reports/motion_time.json]

Methods: `diffusion-uniform`, `diffusion-time-optimal-no-shortcut` and `diffusion-time-optimal` are
`diffusion-ddim` on `--checkpoint` (the paper's scene-blind network by default) with
`RefineConfig.timing` "uniform" or "time-optimal" (the latter at acceptance: candidates screened with
the uniform timing, the accepted one timed time-optimally, by default first along its shortcut path,
`RefineConfig.shortcut`); a diffusion method with `@random` runs on randomly initialized networks,
with `@PATH` on that checkpoint; the others are `supernominal plan` methods. Every method plans every
task at every payload, each with its own planner, the methods in turn on one task before the next
task (side by side, so that the machine's drift in speed falls on all of them alike), each with the
validator's memos emptied first, as if it planned alone, after three untimed warm-up tasks; OMPL is
seeded once, before any planning, so the run as a whole is reproducible (SPEC 5 rows by
`pipeline.planners.base.run_task`, so plan_time_s includes the validation). Per method: success,
executable rate of the valid rows (SPEC 8, `pipeline.metrics.execution_rows`), median plan time,
duration and plan + execute (`plan_time_s + t[-1]`, `pipeline.metrics.motion_summary`) over all rows
and per payload, and over the (task, payload) pairs that both it and each reference solve
(`pipeline.metrics.paired`: ratios of medians to toppra-torque-jerk and to toppra-torque). Prints a
table and writes the numbers with the command, git commit and date to `--out` (atomically).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from _report import provenance  # benchmarks/_report.py, beside this script

REFERENCES = ("toppra-torque-jerk", "toppra-torque")
DIFFUSION_TIMINGS = {"diffusion-uniform": {"timing": "uniform"},
                     "diffusion-time-optimal-no-shortcut": {"timing": "time-optimal", "shortcut": False},
                     "diffusion-time-optimal": {"timing": "time-optimal"}}
DEFAULT_METHODS = (*DIFFUSION_TIMINGS, "toppra-torque", "toppra-torque-jerk", "ompl-refine")


def split_variant(method: str) -> tuple[str, str]:
    """'diffusion-uniform@random' -> ('diffusion-uniform', 'random'); '@PATH' names a checkpoint."""
    base, _, variant = method.partition("@")
    return base, variant


def build_planner(method: str, budget_s: float, checkpoint: str | None, seed: int):
    from pipeline.planners import make_planner

    base, variant = split_variant(method)
    if base in DIFFUSION_TIMINGS:
        ckpt = variant if variant not in ("", "random") else checkpoint
        planner = make_planner("diffusion-ddim", checkpoint=ckpt, budget_s=budget_s, seed=seed,
                               **DIFFUSION_TIMINGS[base])
        if variant == "random":
            planner.randomize_weights(seed)
        planner.name = method
        return planner
    return make_planner(method, budget_s=budget_s, seed=seed)


def summarize(rows: list[dict], tasks_by_id: dict) -> dict:
    from pipeline.metrics import execution_rows, execution_summary, motion_summary

    out = {"all": motion_summary(rows)}
    verdicts = execution_rows(rows, tasks_by_id)
    if verdicts is not None:
        out["all"].update(execution_summary(verdicts))
    for payload in sorted({r["payload_kg"] for r in rows}):
        index = [i for i, r in enumerate(rows) if r["payload_kg"] == payload]
        part = motion_summary([rows[i] for i in index])
        if verdicts is not None:
            part.update(execution_summary(verdicts, index))
        out[f"{payload:g}kg"] = part
    return out



def _ms(x) -> str:
    return "-" if x is None else f"{1e3 * x:8.1f}"


def _s(x) -> str:
    return "-" if x is None else f"{x:6.3f}"


def _ratio(x) -> str:
    return "-" if x is None else f"{x:5.2f}"


def print_table(report: dict) -> None:
    print(f"{'method':24s} {'success':>8s} {'exec':>6s} {'plan ms':>8s} {'dur s':>6s} {'p+e s':>6s} | "
          f"paired vs toppra-torque-jerk: n  plan  dur  p+e | vs toppra-torque: n  plan  dur  p+e")
    for name, m in report["methods"].items():
        a = m["all"]
        line = (f"{name:24s} {a['success']:3d}/{a['tasks']:<4d} {_ratio(a.get('executable_rate_of_valid')):>6s} "
                f"{_ms(a['plan_time_all_median_s']):>8s} {_s(a['duration_success_median_s']):>6s} "
                f"{_s(a['plan_execute_success_median_s']):>6s} |")
        for ref in REFERENCES:
            p = m["paired"].get(ref)
            if p is None:
                line += f" {'':>31s} |"
                continue
            line += (f" {p['both_solved']:4d} {_ratio(p['plan_time_s_median_ratio'])} {_ratio(p['duration_s_median_ratio'])}"
                     f" {_ratio(p['plan_execute_s_median_ratio'])} |")
        print(line)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--tasks", default="reports/eval/tasks.json")
    ap.add_argument("--n", type=int, default=40, help="the first N tasks of the file")
    ap.add_argument("--payloads", type=float, nargs="+", default=[3.0, 6.0, 9.0])
    ap.add_argument("--budget", type=float, default=2.0, help="time budget per task (s)")
    ap.add_argument("--methods", nargs="+", default=list(DEFAULT_METHODS))
    ap.add_argument("--checkpoint", default="models/one-hot.pt", help="the diffusion variants' network")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default="reports/motion_time.json")
    args = ap.parse_args(argv)
    if args.n < 1 or args.budget <= 0:
        ap.error("--n must be >= 1 and --budget > 0")

    from pipeline.core.tasks import load_tasks, write_atomic
    from pipeline.metrics import paired
    from pipeline.plan import seed_process
    from pipeline.planners import METHODS, plan_side_by_side

    for method in args.methods:
        base, variant = split_variant(method)
        if (base not in DIFFUSION_TIMINGS and method not in METHODS) or (
                variant and (base not in DIFFUSION_TIMINGS or (variant != "random" and not Path(variant).is_file()))):
            ap.error(f"--methods: unknown method {method!r}; one of {[*DIFFUSION_TIMINGS, *METHODS]}, the diffusion "
                     "ones optionally with @random (random weights) or @CHECKPOINT (a model file)")
    base = load_tasks(args.tasks)[:args.n]
    tasks = [t.with_payload(p) for p in args.payloads for t in base]
    tasks_by_id = {t.id: t for t in base}
    seed_process(args.seed + 1)  # before any planner draws from OMPL's generator, the warm-up included
    planners = {method: build_planner(method, args.budget, args.checkpoint, args.seed) for method in args.methods}
    # the methods in turn on each task, each as if alone, after three untimed warm-up tasks
    rows_by_method = plan_side_by_side(planners, tasks, warmup=3)
    for method, rows in rows_by_method.items():
        print(f"{method}: {sum(r['success'] for r in rows)}/{len(tasks)}", file=sys.stderr, flush=True)
    report = {**provenance("motion_time.py", argv),
              "tasks": args.tasks, "n_tasks": len(base), "payloads_kg": args.payloads, "budget_s": args.budget,
              "checkpoint": args.checkpoint, "methods": {}}
    for method, rows in rows_by_method.items():
        entry = summarize(rows, tasks_by_id)
        entry["paired"] = {ref: paired(rows, rows_by_method[ref]) for ref in REFERENCES
                           if ref in rows_by_method and ref != method}
        report["methods"][method] = entry
    print_table(report)
    write_atomic(Path(args.out), (json.dumps(report, indent=1) + "\n").encode())
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
