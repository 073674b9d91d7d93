"""The collision cost's gradient two ways: autograd through `collision_cost`, and the closed form of
`collision_cost_and_grad` that the refiner's avoidance and the sampler's guidance call.

    python benchmarks/avoidance_cost.py [--tasks 8] [--family shelf] [--paths 16] [--states 64]
        [--repeat 5] [--seed 90210] [--out reports/avoidance_cost.json]

Tasks: `pipeline.task_sampler.sample_task(..., family=--family)` from `numpy.random.default_rng(--seed)`
(procedural scenes, never the third-party benchmark's). For each task, `--paths` joint-space straight
lines from its start to its goal, each state jittered by N(0, 0.1 rad) (a noisy batch, as the avoidance
meets it), `--states` states each, float32 as the planner runs. Both gradients are taken on the same
batch; the least wall time of `--repeat` calls is reported per task, the median over tasks printed,
with the largest absolute difference between the two gradients and the costs. Timings share the
machine with other work: compare the two within one run (the ratio), not across runs. Writes the
numbers with the command, git commit and date to `--out` (atomically).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np
import torch

from _report import provenance  # benchmarks/_report.py, beside this script



def _least_ms(fn, repeat: int) -> float:
    best = float("inf")
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best * 1e3


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--tasks", type=int, default=8)
    ap.add_argument("--family", default="shelf")
    ap.add_argument("--paths", type=int, default=16)
    ap.add_argument("--states", type=int, default=64)
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--margin", type=float, default=0.02)
    ap.add_argument("--seed", type=int, default=90210)
    ap.add_argument("--out", default="reports/avoidance_cost.json")
    args = ap.parse_args(argv)
    if min(args.tasks, args.paths, args.states, args.repeat) < 1 or args.states < 2:
        ap.error("--tasks, --paths and --repeat must be >= 1, --states >= 2")

    from pipeline.core.spheres import TorchPanda, boxes_tensor, collision_cost, collision_cost_and_grad
    from pipeline.core.tasks import write_atomic
    from pipeline.task_sampler import FAMILIES, sample_task

    if args.family not in FAMILIES:
        ap.error(f"--family: unknown family {args.family!r}; one of {list(FAMILIES)}")
    torch.set_num_threads(1)
    panda = TorchPanda(torch.float32)
    rng = np.random.default_rng(args.seed)
    rows = []
    while len(rows) < args.tasks:
        task = sample_task(f"{args.family}-{len(rows)}", rng, 0.0, family=args.family)
        if task is None:
            continue
        s = np.linspace(0.0, 1.0, args.states)[None, :, None]
        q = np.asarray(task.start) + s * (np.asarray(task.goal) - np.asarray(task.start))
        q = q + rng.normal(0.0, 0.1, size=(args.paths, args.states, 7))
        q_t = torch.tensor(q, dtype=torch.float32)
        boxes = boxes_tensor(task.obstacles, torch.float32)

        def autograd():
            x = q_t.clone().requires_grad_(True)
            cost = collision_cost(panda, x, boxes, args.margin)
            (grad,) = torch.autograd.grad(cost.sum(), x)
            return cost.detach(), grad

        def closed_form():
            return collision_cost_and_grad(panda, q_t, boxes, args.margin)

        cost_a, grad_a = autograd()
        cost_c, grad_c = closed_form()
        rows.append({"task": task.id, "boxes": len(task.obstacles),
                     "autograd_ms": _least_ms(autograd, args.repeat),
                     "closed_form_ms": _least_ms(closed_form, args.repeat),
                     "max_grad_abs_diff": float((grad_a - grad_c).abs().max()),
                     "max_grad_abs": float(grad_a.abs().max()),
                     "max_cost_rel_diff": float(((cost_a - cost_c).abs() / cost_a.abs().clamp(min=1e-12)).max()),
                     "paths_in_contact": int((cost_a > 0).sum())})
    auto = np.array([r["autograd_ms"] for r in rows])
    closed = np.array([r["closed_form_ms"] for r in rows])
    summary = {"autograd_median_ms": round(float(np.median(auto)), 2),
               "closed_form_median_ms": round(float(np.median(closed)), 2),
               "speedup_median": round(float(np.median(auto / closed)), 2),
               "max_grad_abs_diff": max(r["max_grad_abs_diff"] for r in rows),
               "max_grad_abs": max(r["max_grad_abs"] for r in rows),
               "max_cost_rel_diff": max(r["max_cost_rel_diff"] for r in rows)}
    print(f"{len(rows)} {args.family} tasks, {args.paths} paths x {args.states} states, float32, 1 thread")
    print(f"autograd {summary['autograd_median_ms']} ms, closed form {summary['closed_form_median_ms']} ms "
          f"(median speedup {summary['speedup_median']}x); largest gradient difference "
          f"{summary['max_grad_abs_diff']:.2e} of {summary['max_grad_abs']:.2e}")
    report = {**provenance("avoidance_cost.py", argv),
              "family": args.family, "seed": args.seed, "paths": args.paths, "states": args.states,
              "margin_m": args.margin, "repeat": args.repeat, "summary": summary, "tasks": rows}
    write_atomic(Path(args.out), (json.dumps(report, indent=1) + "\n").encode())
    return 0


if __name__ == "__main__":
    sys.exit(main())
