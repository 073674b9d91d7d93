"""Ablations of the diffusion planner: post-processing steps, collision guidance and avoidance, best-of-K.

    python benchmarks/diffusion_ablation.py [--tasks reports/eval/tasks.json] [--n 60] [--models models]

Every variant plans the same tasks at 3, 6 and 9 kg with DDIM (one-hot); success is the SPEC 6
verdict. Writes reports/ablation/ablation.json and reports/ablation/*.png.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np


VARIANTS = {
    "raw sample (model's duration)": dict(project=False, retime=False, repair_steps=0, avoid_steps=0),
    "projection only": dict(project=True, retime=False, repair_steps=0, avoid_steps=0),
    "time scaling only": dict(project=False, retime=True, repair_steps=0, avoid_steps=0),
    "projection + time scaling": dict(project=True, retime=True, repair_steps=0, avoid_steps=0),
    "+ static-torque repair": dict(project=True, retime=True, avoid_steps=0),
    "+ collision avoidance (default)": dict(project=True, retime=True),
    "default without re-derived derivatives": dict(project=True, retime=True, rederive=False),
    "default, no collision guidance": dict(project=True, retime=True, guidance_beta=0.0),
    "default + torque guidance in the loop": dict(project=True, retime=True, torque_beta=2.0),
}


def run_variant(tasks, payloads, models: Path, candidates: int, batches: int, **kw) -> dict:
    from pipeline.core.validity import Validator
    from dataclasses import fields, replace

    from pipeline.diffusion.sampling import DiffusionPlanner, SamplerConfig, diffusion_refine_config
    from pipeline.planners.base import run_task
    from pipeline.refine import RefineConfig

    chain = {f.name for f in fields(RefineConfig)}  # a variant's settings of the refinement chain
    refine = replace(diffusion_refine_config(), **{k: v for k, v in kw.items() if k in chain})
    sampler = {k: v for k, v in kw.items() if k not in chain}
    planner = DiffusionPlanner(models / "one-hot.pt", "one-hot",
                               SamplerConfig(candidates=candidates, batches=batches, first_batch=0, refine=refine,
                                             **sampler))
    planner.prepare()
    validator = Validator()
    out = {}
    for m in payloads:
        rows = [run_task(planner, t.with_payload(m), validator) for t in tasks]
        times = [r["plan_time_s"] for r in rows]
        fails = {}
        for r in rows:
            if not r["success"]:
                key = r["failure"].split("(")[-1].split(":")[0].strip(") ")[:24] or "?"
                fails[key] = fails.get(key, 0) + 1
        out[f"{m:g}kg"] = {"success_rate": round(float(np.mean([r["success"] for r in rows])), 4),
                           "median_time_s": round(float(np.median(times)), 4), "failures": fails}
    return out


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--tasks", default="reports/eval/tasks.json")
    ap.add_argument("--n", type=int, default=60)
    ap.add_argument("--models", default="models")
    ap.add_argument("--out", default="reports/ablation")
    args = ap.parse_args()
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import torch

    from pipeline.core.tasks import load_tasks, write_atomic
    from pipeline.plan import seed_process

    torch.set_num_threads(1)
    seed_process(99)
    tasks = load_tasks(args.tasks)[: args.n]
    payloads = [3.0, 6.0, 9.0]
    models, out = Path(args.models), Path(args.out)
    report = {"tasks": len(tasks), "task_file": args.tasks, "variants": {}, "best_of_k": {}}
    t0 = time.perf_counter()
    for name, kw in VARIANTS.items():
        report["variants"][name] = run_variant(tasks, payloads, models, candidates=8, batches=1, **kw)
        print(name, {k: v["success_rate"] for k, v in report["variants"][name].items()}, flush=True)
    for k in (1, 2, 4, 8, 16):
        report["best_of_k"][str(k)] = run_variant(tasks, payloads, models, candidates=k, batches=1)
        print("K", k, {p: (v["success_rate"], v["median_time_s"]) for p, v in report["best_of_k"][str(k)].items()}, flush=True)
    report["wall_s"] = round(time.perf_counter() - t0, 1)
    write_atomic(out / "ablation.json", json.dumps(report, indent=1).encode())

    fig, axes = plt.subplots(1, 2, figsize=(12, 4))
    names = list(report["variants"])
    x = np.arange(len(names))
    for j, p in enumerate(payloads):
        axes[0].bar(x + (j - 1) * 0.27, [report["variants"][n][f"{p:g}kg"]["success_rate"] for n in names], 0.27, label=f"{p:g} kg")
    axes[0].set_xticks(x)
    axes[0].set_xticklabels(names, rotation=20, ha="right", fontsize=8)
    axes[0].set_ylabel("success rate (DDIM one-hot, K=8)")
    axes[0].legend()
    ks = list(report["best_of_k"])
    for p in payloads:
        axes[1].plot([int(k) for k in ks], [report["best_of_k"][k][f"{p:g}kg"]["success_rate"] for k in ks], "o-", label=f"{p:g} kg success")
    ax2 = axes[1].twinx()
    ax2.plot([int(k) for k in ks], [report["best_of_k"][k]["3kg"]["median_time_s"] for k in ks], "k--", label="median time (3 kg)")
    ax2.set_ylabel("median plan time (s)")
    axes[1].set_xscale("log", base=2)
    axes[1].set_xlabel("K (candidates sampled in one batch)")
    axes[1].set_ylabel("success rate")
    axes[1].legend(loc="lower right")
    fig.tight_layout()
    import io

    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110)
    write_atomic(out / "ablation.png", buf.getvalue())


if __name__ == "__main__":
    main()
