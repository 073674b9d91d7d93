"""Where the time of one planning try goes: the diffusion planner limited to a single 1-step sample
per task, its own calls timed (wall clock, medians over the tasks and repeats).

    python benchmarks/try_profile.py [--tasks reports/eval/tasks.json] [--n 100] [--payload 3]
                                     [--checkpoint models/one-hot.pt] [--repeats 3]

Parts: the network pass, the whole denoising call (pass + diffusers' DDIM step + inpainting + noise),
the re-derivation, the repair check, the collision screen + time scaling of the candidate, and the
validator's own work on it (its collision check is then remembered); `total` is the runner's
plan_time_s. torch runs with one intra-op thread; run it on an otherwise idle machine.
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--tasks", default="reports/eval/tasks.json")
    ap.add_argument("--n", type=int, default=100)
    ap.add_argument("--payload", type=float, default=3.0)
    ap.add_argument("--checkpoint", default="models/one-hot.pt")
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()
    import torch

    import pipeline.core.validity as validity
    from pipeline.core.tasks import load_tasks
    from pipeline.diffusion.sampling import DiffusionPlanner, SamplerConfig
    from pipeline.planners.base import run_task

    torch.set_num_threads(1)
    planner = DiffusionPlanner(args.checkpoint, "one-hot", SamplerConfig(first_tries=1, batches=0))
    planner.prepare()
    times: dict[str, list[float]] = {}

    def timed(obj, name: str, key: str) -> None:
        fn = getattr(obj, name)

        def wrapper(*a, **k):
            t0 = time.perf_counter()
            out = fn(*a, **k)
            times.setdefault(key, []).append(time.perf_counter() - t0)
            return out

        setattr(obj, name, wrapper)

    net = planner._net(1)

    def network(*a):
        t0 = time.perf_counter()
        out = net(*a)
        times.setdefault("network pass", []).append(time.perf_counter() - t0)
        return out

    planner._nets[1] = network
    timed(planner, "_denoise", "denoising call")
    timed(planner, "_rederived", "re-derivation")
    timed(planner, "_repaired_profiles", "repair check")
    timed(planner, "_timed", "collision screen + time scaling")
    timed(planner.validator, "_check", "validation")
    validator = validity.Validator(planner.dynamics)
    tasks = [t.with_payload(args.payload) for t in load_tasks(args.tasks)[: args.n]]
    run_task(planner, tasks[0], validator)
    times.clear()
    total, valid = [], 0
    for _ in range(args.repeats):
        for task in tasks:
            validity._MEMO.clear()
            validity._COLLISION_MEMO.clear()
            row = run_task(planner, task, validator)
            total.append(row["plan_time_s"])
            valid += row["success"]
    report = {k: round(float(np.median(v)) * 1e3, 3) for k, v in times.items()}
    report["total"] = round(float(np.median(total)) * 1e3, 3)
    report["first sample valid"] = f"{valid} of {len(total)}"
    print(json.dumps({"payload_kg": args.payload, "median_ms": report}, indent=1))


if __name__ == "__main__":
    main()
