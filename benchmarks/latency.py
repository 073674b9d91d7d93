"""Planning latency, batch 1, on this CPU: diffusion-ddim (sampling, inpainting, guidance, projection,
time scaling and validation) beside toppra-torque, in the same run.

    python benchmarks/latency.py [--tasks reports/eval/tasks.json] [--n 50] [--payload 3] [--models models]

Variants of the diffusion planner are the levers measured: the default (DDIM, trailing schedule, two
single-sample unguided 1-step first tries through the frozen TorchScript network, then guided 5-step
best-of-8 batches), more steps on the first tries, the eager network, guided first tries, one first
try, and best-of-8 from the start. torch runs with one intra-op thread. Prints a JSON report (median / p90 / mean ms and success)
and writes it to --out.
"""

from __future__ import annotations

import argparse
import json

import numpy as np


def measure(planner, tasks, validator) -> dict:
    from pipeline.planners.base import run_task

    planner.prepare()
    run_task(planner, tasks[0], validator)  # warm-up (allocations, lazy imports)
    rows = [run_task(planner, t, validator) for t in tasks]
    ms = np.array([r["plan_time_s"] for r in rows]) * 1e3
    return {"median_ms": round(float(np.median(ms)), 2), "p90_ms": round(float(np.percentile(ms, 90)), 2),
            "mean_ms": round(float(ms.mean()), 2), "success_rate": round(float(np.mean([r["success"] for r in rows])), 4)}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--tasks", default="reports/eval/tasks.json")
    ap.add_argument("--n", type=int, default=50)
    ap.add_argument("--payload", type=float, default=3.0)
    ap.add_argument("--models", default="models")
    ap.add_argument("--out", default=None, help="also write the JSON report here")
    args = ap.parse_args()
    import torch

    from pipeline.core.tasks import load_tasks
    from pipeline.core.validity import Validator
    from pipeline.diffusion.sampling import DiffusionPlanner, SamplerConfig
    from pipeline.plan import seed_process
    from pipeline.planners.classical import ToppraTorque

    torch.set_num_threads(1)
    seed_process(5)
    tasks = [t.with_payload(args.payload) for t in load_tasks(args.tasks)[: args.n]]
    validator = Validator()
    ckpt = f"{args.models}/one-hot.pt"
    variants = {
        "diffusion-ddim/one-hot (default: first tries 1 step, batches 5)": SamplerConfig(),
        "diffusion-ddim/one-hot (first tries 2 steps)": SamplerConfig(first_steps=2),
        "diffusion-ddim/one-hot (first tries 5 steps)": SamplerConfig(first_steps=5),
        "diffusion-ddim/one-hot (eager network)": SamplerConfig(jit=False),
        "diffusion-ddim/one-hot (guided first tries)": SamplerConfig(first_guidance=True),
        "diffusion-ddim/one-hot (one first try)": SamplerConfig(first_tries=1),
        "diffusion-ddim/one-hot (K=8 batches only)": SamplerConfig(first_batch=0),
    }
    report = {"tasks": len(tasks), "payload_kg": args.payload, "torch_threads": 1}
    for name, cfg in variants.items():
        planner = DiffusionPlanner(ckpt, "one-hot", cfg)
        report[name] = measure(planner, tasks, validator)
        print(name, report[name], flush=True)
    report["toppra-torque"] = measure(ToppraTorque(time_budget_s=10.0), tasks, validator)
    print("toppra-torque", report["toppra-torque"], flush=True)
    report["diffusion_over_toppra_median"] = round(
        report[next(iter(variants))]["median_ms"] / report["toppra-torque"]["median_ms"], 3)
    print(json.dumps(report, indent=1))
    if args.out:
        from pathlib import Path

        Path(args.out).write_text(json.dumps(report, indent=1) + "\n")


if __name__ == "__main__":
    main()
