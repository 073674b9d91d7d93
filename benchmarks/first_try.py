"""How often the very first single sample is already valid: the number that sets the diffusion
planner's median latency (the planner stops at the first valid candidate).

    python benchmarks/first_try.py [--tasks reports/eval/tasks.json] [--n 100] [--payload 3 6]
                                   [--checkpoints models/one-hot.pt models/one-hot-scene.pt]
                                   [--schedules 1@30 1@60 1@99 2@99 5@99] [--seeds 0 1] [--untrained]
                                   [--out FILE]

For each checkpoint (e.g. the shipped one-hot model and the scene-conditioned one), DDIM schedule
(STEPS@START: that many steps from timestep START; 99 is the trailing schedule of the batches) and
sampler seed: valid first samples out of the tasks whose endpoints can hold the payload, and the
failures by SPEC 6 condition. --untrained also runs each checkpoint's pipeline with a randomly
initialized network (what the post-processing alone achieves). Prints and optionally writes a JSON
report.
"""

from __future__ import annotations

import argparse
import collections
import json


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--tasks", default="reports/eval/tasks.json")
    ap.add_argument("--n", type=int, default=100)
    ap.add_argument("--payload", type=float, nargs="+", default=[3.0, 6.0])
    ap.add_argument("--checkpoints", nargs="+", default=["models/one-hot.pt", "models/one-hot-scene.pt"])
    ap.add_argument("--schedules", nargs="+", default=["1@30", "1@60", "1@99", "2@99", "5@99"])
    ap.add_argument("--untrained", action="store_true")
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1])
    ap.add_argument("--out")
    args = ap.parse_args()
    import torch

    from pipeline.core.tasks import load_tasks
    from pipeline.core.validity import Validator
    from pipeline.diffusion.sampling import DiffusionPlanner, SamplerConfig
    from pipeline.planners.base import endpoint_payload_failure, run_task

    torch.set_num_threads(1)
    validator = Validator()
    base = load_tasks(args.tasks)[: args.n]
    report = {"tasks_file": args.tasks, "tasks": args.n, "results": []}
    schedules = []
    for text in args.schedules:
        try:
            steps, start = (int(x) for x in text.split("@"))
        except ValueError:
            ap.error(f"--schedules: {text!r} is not STEPS@START")
        schedules.append((steps, start))
    runs = [(c, False) for c in args.checkpoints] + ([(c, True) for c in args.checkpoints] if args.untrained else [])
    for ckpt, untrained in runs:
        for steps, start in schedules:
            for seed in args.seeds:
                cfg = SamplerConfig(first_tries=1, batches=0, first_steps=steps, seed=seed, first_checkpoint="",
                                    first_start=-1 if start == 99 else start)  # the checkpoint's own network
                planner = DiffusionPlanner(ckpt, "one-hot", cfg)
                if untrained:
                    planner.randomize_weights(seed=0)
                planner.prepare()
                for payload in args.payload:
                    tasks = [t.with_payload(payload) for t in base]
                    tasks = [t for t in tasks if not endpoint_payload_failure(t, validator.dynamics)]
                    rows = [run_task(planner, t, validator) for t in tasks]
                    why = collections.Counter(
                        "static torque (repair failed)" if "static torque" in r["failure"] else r["failure"].split("(")[1][:8]
                        for r in rows if not r["success"])
                    res = {"checkpoint": ckpt, "untrained": untrained, "steps": steps, "start": start, "seed": seed,
                           "timesteps": planner.first_scheduler.timesteps.tolist(), "payload_kg": payload,
                           "feasible_tasks": len(tasks), "valid_first": int(sum(r["success"] for r in rows)),
                           "failures": dict(why)}
                    report["results"].append(res)
                    print(json.dumps(res), flush=True)
    if args.out:
        from pathlib import Path

        Path(args.out).write_text(json.dumps(report, indent=1) + "\n")


if __name__ == "__main__":
    main()
