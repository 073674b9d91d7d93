"""Planning latency, batch 1, on this CPU: diffusion-ddim (sampling, inpainting, guidance, projection,
time scaling and validation) beside toppra-torque, in the same run.

    python benchmarks/latency.py [--tasks reports/eval/tasks.json] [--n 50] [--payload 3 6 9]
                                 [--checkpoint models/one-hot.pt [more.pt ...]] [--budget 2] [--levers]
                                 [--interleave] [--out FILE]

Several checkpoints are measured one after the other in the same run (the default sampler each; the
first checkpoint's name is the headline row). With --levers, variants of the diffusion planner measure the levers: the default (DDIM, two single-sample unguided
1-step first tries from t=30 through the frozen TorchScript network, then guided 5-step best-of-8
batches on the trailing schedule), first tries from t=99 or t=60, more steps on them, the eager network, guided first tries, one first
try, best-of-8 from the start, a first round of one batch of 2, no collision screening of paths
before their time scaling, oneDNN convolutions, first tries through the checkpoint's own network
instead of its -x0 sibling, and the same pipeline around randomly initialized networks (what the
networks add). The planners run one after the other over all tasks, or with --interleave side by
side, task by task (each keeps its own random stream). torch runs with one intra-op thread. Prints a JSON report (median / p90 / mean ms and
success, the median plan time, duration, joint-space path length and plan + execute time over the solved
tasks, and the same four over the tasks that the default and toppra-torque both solve) and writes it
to --out.
"""

from __future__ import annotations

import argparse
import json

import numpy as np

from _report import provenance  # benchmarks/_report.py, beside this script


def summary(rows) -> dict:
    """Plan time over every attempt and over the successes, and the motion it gave: median duration
    (`t[-1]`), joint-space path length and plan + execute time over the successes (`pipeline.metrics`)."""
    from pipeline.metrics import motion_summary

    ms = np.array([r["plan_time_s"] for r in rows]) * 1e3
    ok = np.array([r["success"] for r in rows], dtype=bool)
    motion = motion_summary(rows)
    return {"median_ms": round(float(np.median(ms)), 2), "p90_ms": round(float(np.percentile(ms, 90)), 2),
            "mean_ms": round(float(ms.mean()), 2), "success_rate": round(float(ok.mean()), 4),
            # over the tasks it solved: at 9 kg most tasks are endpoint rejections, which set the median above
            "median_success_ms": round(float(np.median(ms[ok])), 2) if ok.any() else None,
            **{k: motion[k] for k in ("duration_success_median_s", "path_length_success_median_rad",
                                      "plan_execute_success_median_s")}}


def measure(planners: dict, tasks, validator, interleave: bool = False) -> dict:
    """The rows of every planner on every task, after three untimed warm-up tasks each (allocations, lazy imports,
    TorchScript's profiling runs; at 9 kg the first task fails at its endpoints before any sampling):
    one planner after the other over all tasks (each plans back to back, its code and data in the
    caches), or with `interleave` side by side (`pipeline.planners.plan_side_by_side`: all planners on
    the first task, then on the second, ..., each as if alone), so that a slow spell of the machine
    falls on all of them alike but each plan starts after the others' work. Each planner keeps its
    own random stream either way."""
    from pipeline.planners import plan_side_by_side
    from pipeline.planners.base import run_task

    if interleave:
        rows = plan_side_by_side(planners, tasks, warmup=3)
    else:
        rows = {}
        for name, planner in planners.items():
            planner.prepare()
            for task in tasks[:3]:
                run_task(planner, task, validator)
            rows[name] = [run_task(planner, t, validator) for t in tasks]
    return rows


UNTRAINED = "untrained networks (weights N(0, 0.05^2)), same pipeline"


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--tasks", default="reports/eval/tasks.json")
    ap.add_argument("--n", type=int, default=50)
    ap.add_argument("--payload", type=float, nargs="+", default=[3.0])
    ap.add_argument("--checkpoint", nargs="+", default=["models/one-hot.pt"])
    ap.add_argument("--budget", type=float, default=2.0, help="seconds per task, every method (the evaluation's)")
    ap.add_argument("--levers", action="store_true", help="also the variants of the diffusion planner")
    ap.add_argument("--interleave", action="store_true",
                    help="run the planners task by task instead of one after the other (see measure)")
    ap.add_argument("--out", default=None, help="also write the JSON report here")
    args = ap.parse_args(argv)
    import torch

    from pipeline.core.tasks import load_tasks
    from pipeline.core.validity import Validator
    from dataclasses import replace

    from pipeline.diffusion.sampling import DiffusionPlanner, SamplerConfig, diffusion_refine_config
    from pipeline.metrics import paired
    from pipeline.plan import seed_process
    from pipeline.planners.classical import ToppraTorque

    torch.set_num_threads(1)
    seed_process(5)
    validator = Validator()
    default = ("diffusion-ddim/one-hot (default: 2 first tries of 1 step from t=30 through the -x0 sibling, "
               "then 5-step batches of 8)")
    variants = {default: (args.checkpoint[0], SamplerConfig())}
    for ckpt in args.checkpoint[1:]:
        variants[f"diffusion-ddim/one-hot {ckpt}"] = (ckpt, SamplerConfig())
    if args.levers:
        variants.update({
            "first tries from t=99 (trailing)": (args.checkpoint[0], SamplerConfig(first_start=-1)),
            "first tries from t=60": (args.checkpoint[0], SamplerConfig(first_start=60)),
            "first tries of 2 steps from t=99": (args.checkpoint[0], SamplerConfig(first_steps=2, first_start=-1)),
            "first tries of 5 steps from t=99": (args.checkpoint[0], SamplerConfig(first_steps=5, first_start=-1)),
            "eager network (no TorchScript)": (args.checkpoint[0], SamplerConfig(jit=False)),
            "guided first tries": (args.checkpoint[0], SamplerConfig(first_guidance=True)),
            "one first try": (args.checkpoint[0], SamplerConfig(first_tries=1)),
            "K=8 batches only": (args.checkpoint[0], SamplerConfig(first_batch=0)),
            "first round one batch of 2": (args.checkpoint[0], SamplerConfig(first_batch=2, first_tries=1)),
            "no collision screening before timing": (args.checkpoint[0], SamplerConfig(refine=replace(diffusion_refine_config(), screen_collisions=False))),
            "no collision avoidance or escape moves in the batches": (args.checkpoint[0], SamplerConfig(refine=replace(diffusion_refine_config(), avoid_steps=0, escape_m=0.0))),
            "uniform timing of the accepted candidate (no time-optimal timing)":
                (args.checkpoint[0], SamplerConfig(refine=replace(diffusion_refine_config(), timing="uniform"))),
            "valid only (no SPEC 8 execution check before accepting)":
                (args.checkpoint[0], SamplerConfig(refine=replace(diffusion_refine_config(), require_executable=False))),
            "oneDNN convolutions": (args.checkpoint[0], SamplerConfig(mkldnn=True)),
            "first tries through the checkpoint's own network (no -x0 sibling)":
                (args.checkpoint[0], SamplerConfig(first_checkpoint="")),
            UNTRAINED: (args.checkpoint[0], SamplerConfig()),
        })
    report = {**provenance("latency.py", argv), "tasks_file": args.tasks, "tasks": args.n,
              "checkpoints": args.checkpoint, "budget_s": args.budget,
              "torch_threads": 1, "payloads": {}}
    for payload in args.payload:
        tasks = [t.with_payload(payload) for t in load_tasks(args.tasks)[: args.n]]
        planners = {}
        for name, (ckpt, cfg) in variants.items():
            planners[name] = DiffusionPlanner(ckpt, "one-hot", cfg, args.budget)
            if name == UNTRAINED:  # as benchmarks/first_try.py --untrained
                planners[name].randomize_weights(seed=0)
        planners["toppra-torque"] = ToppraTorque(time_budget_s=args.budget)
        rows = measure(planners, tasks, validator, args.interleave)
        res = {name: summary(r) for name, r in rows.items()}
        for name, r in res.items():
            print(f"{payload:g} kg", name, r, flush=True)
        res["diffusion_over_toppra_median"] = round(res[default]["median_ms"] / res["toppra-torque"]["median_ms"], 3)
        if res[default]["median_success_ms"] and res["toppra-torque"]["median_success_ms"]:
            res["diffusion_over_toppra_median_success"] = round(
                res[default]["median_success_ms"] / res["toppra-torque"]["median_success_ms"], 3)
        # over the tasks both solve: plan time, duration, path length and plan + execute, each method's
        # median and the ratio of medians default / toppra-torque
        res["diffusion_vs_toppra_both_solved"] = paired(rows[default], rows["toppra-torque"])
        report["payloads"][f"{payload:g}"] = res
    print(json.dumps(report, indent=1))
    if args.out:
        from pathlib import Path

        from pipeline.core.tasks import write_atomic

        write_atomic(Path(args.out), (json.dumps(report, indent=1) + "\n").encode())


if __name__ == "__main__":
    main()
