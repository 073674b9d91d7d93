"""Where the time of one planning try goes: the diffusion planner limited to a single 1-step sample
per task, its own calls timed (wall clock, medians over the tasks and repeats).

    python benchmarks/try_profile.py [--tasks reports/eval/tasks.json] [--n 100] [--payload 3]
                                     [--checkpoint models/one-hot.pt] [--repeats 3] [--gap-ms 0]

Parts: the endpoint payload check, the network pass, the whole denoising call (pass + diffusers' DDIM
step + inpainting + noise), the projection with its re-derivation (one matrix product), later
re-derivations (paths clipped at a joint limit, repaired paths), the repair check (and repair), the collision screen
and the time scaling of the candidate, the validator's own work on it (its collision check is
then remembered) and the SPEC 8 execution check of a valid candidate; `total` is the runner's plan_time_s. Medians per call over all tasks, and the
parts summed per task over the tasks whose first sample was valid (`first valid: ...`), which set
the median planning time. torch runs with one intra-op thread; run it on an otherwise idle machine.

With --gap-ms the process sleeps that long before each task: the plan then starts cold, as a planner
called now and then does (on this shared host a 20 ms pause, slept or spent in other code, evicts
enough of the plan's code and data that the next plan takes about twice as long), and the report
shows which parts pay for it.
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
    ap.add_argument("--gap-ms", type=float, default=0.0, help="sleep this long before each task (cold starts)")
    args = ap.parse_args()
    import torch

    import pipeline.core.validity as validity
    import pipeline.diffusion.sampling as sampling
    import pipeline.refine.executable as executable
    import pipeline.refine.limits as limits
    import pipeline.refine.refine as refine
    import pipeline.refine.repair as repair
    import pipeline.refine.timing as timing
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

    net = planner._net(1, "first")

    def network(*a):
        t0 = time.perf_counter()
        out = net(*a)
        times.setdefault("network pass", []).append(time.perf_counter() - t0)
        return out

    planner._nets.update({key: network for key, value in planner._nets.items() if value is net})
    timed(sampling, "endpoint_payload_failure", "endpoint check")
    timed(refine, "first_collision", "collision screen")
    timed(timing, "minimal_duration", "time scaling")
    timed(planner, "_denoise", "denoising call")
    timed(limits, "project_rederived", "projection and re-derivation")
    for module in (limits, repair):  # the refiner's modules that re-derive (the first tries never avoid)
        timed(module, "rederived", "later re-derivations")
    timed(refine, "repaired_profiles", "repair check")
    timed(planner.validator, "_check", "validation")
    timed(executable, "check_executable", "execution check")
    validator = validity.Validator(planner.dynamics)
    tasks = [t.with_payload(args.payload) for t in load_tasks(args.tasks)[: args.n]]
    run_task(planner, tasks[0], validator)
    times.clear()
    total, valid, per_task = [], 0, {}
    for _ in range(args.repeats):
        for task in tasks:
            if args.gap_ms:
                time.sleep(args.gap_ms / 1e3)
            validity._MEMO.clear()
            validity._COLLISION_MEMO.clear()
            counts = {k: len(v) for k, v in times.items()}
            row = run_task(planner, task, validator)
            total.append(row["plan_time_s"])
            valid += row["success"]
            if row["success"]:  # one sample, valid: the parts of this task's planning time
                for k, v in times.items():
                    per_task.setdefault(k, []).append(sum(v[counts.get(k, 0):]))
                per_task.setdefault("total", []).append(row["plan_time_s"])
    report = {k: round(float(np.median(v)) * 1e3, 3) for k, v in times.items()}
    report["total"] = round(float(np.median(total)) * 1e3, 3)
    report["first sample valid"] = f"{valid} of {len(total)}"
    report["first valid: parts per task"] = {k: round(float(np.median(v)) * 1e3, 3) for k, v in per_task.items()}
    print(json.dumps({"payload_kg": args.payload, "gap_ms": args.gap_ms, "median_ms": report}, indent=1))


if __name__ == "__main__":
    main()
