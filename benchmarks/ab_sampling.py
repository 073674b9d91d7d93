"""A/B of the diffusion planner's sampling module: this checkout's `pipeline/diffusion/sampling.py`
against the one of an earlier git revision, both run in one process, task by task (the base, then
this one, on each task), from the same seeds, on the shipped models.

    python benchmarks/ab_sampling.py --base REV [--tasks reports/eval/tasks.json] [--n 100]
                                     [--payload 3 6 9] [--gap-ms 0] [--budget 2]

The base revision's module is loaded as it was; everything it imports (the core, the validator) is
this checkout's, so the comparison isolates the sampler. Prints, per payload, each side's median
planning time over all tasks and over the solved ones, its solved count, how many of its solved rows
are executable at 1 kHz (SPEC 8) and their median duration, on how many tasks the
two had the same outcome and candidate count, and the largest difference of their trajectories'
positions and durations where both returned one. With --gap-ms the process sleeps that long before
every plan (cold starts, as in `try_profile.py`). torch runs with one intra-op thread.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def load_base(rev: str):
    """The sampling module as of git revision `rev`, imported under the name `sampling_base`."""
    try:
        text = subprocess.run(["git", "show", f"{rev}:pipeline/diffusion/sampling.py"], cwd=ROOT, check=True,
                              capture_output=True, text=True).stdout
    except subprocess.CalledProcessError as exc:
        sys.exit(f"ab_sampling: cannot read pipeline/diffusion/sampling.py at {rev!r}: {exc.stderr.strip()}")
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "sampling_base.py"
        path.write_text(text)
        spec = importlib.util.spec_from_file_location("sampling_base", path)
        module = importlib.util.module_from_spec(spec)
        sys.modules["sampling_base"] = module  # dataclasses look their module up
        try:
            spec.loader.exec_module(module)
        except ImportError as exc:
            sys.exit(f"ab_sampling: the sampler at {rev!r} needs something this checkout no longer has: {exc}")
    return module


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--base", required=True, help="git revision of the sampler to compare against")
    ap.add_argument("--tasks", default="reports/eval/tasks.json")
    ap.add_argument("--n", type=int, default=100)
    ap.add_argument("--payload", type=float, nargs="+", default=[3.0, 6.0, 9.0])
    ap.add_argument("--gap-ms", type=float, default=0.0, help="sleep this long before every plan (cold starts)")
    ap.add_argument("--budget", type=float, default=2.0)
    args = ap.parse_args()
    import torch

    from pipeline.core.execution import check_executable
    from pipeline.core.tasks import load_tasks
    from pipeline.core.validity import Validator
    from pipeline.diffusion import sampling
    from pipeline.planners.base import run_task

    torch.set_num_threads(1)
    base = load_base(args.base)
    validator = Validator()
    checkpoint = str(ROOT / "models" / "one-hot.pt")
    report = {"base": args.base, "tasks": args.n, "gap_ms": args.gap_ms, "payloads": {}}
    for payload in args.payload:
        tasks = [t.with_payload(payload) for t in load_tasks(args.tasks)[: args.n]]
        planners = {"base": base.DiffusionPlanner(checkpoint, "one-hot", base.SamplerConfig(), args.budget),
                    "this": sampling.DiffusionPlanner(checkpoint, "one-hot", sampling.SamplerConfig(), args.budget)}
        for planner in planners.values():
            planner.prepare()
            for task in tasks[:3]:  # warm-up
                run_task(planner, task, validator)
            planner.generator.manual_seed(planner.cfg.seed)
        rows = {name: [] for name in planners}
        for task in tasks:
            for name, planner in planners.items():
                if args.gap_ms:
                    time.sleep(args.gap_ms / 1e3)
                rows[name].append(run_task(planner, task, validator))
        res = {}
        for name, r in rows.items():
            ms = np.array([x["plan_time_s"] for x in r]) * 1e3
            ok = np.array([x["success"] for x in r], dtype=bool)
            solved = [(x, task) for x, task in zip(r, tasks) if x["success"]]
            res[name] = {"median_ms": round(float(np.median(ms)), 2), "solved": int(ok.sum()),
                         "median_solved_ms": round(float(np.median(ms[ok])), 2) if ok.any() else None,
                         "executable": sum(check_executable(task, x["t"], x["q"], x["qd"], x["qdd"]).executable
                                           for x, task in solved),
                         "median_duration_s": round(float(np.median([x["t"][-1] for x, _ in solved])), 3) if solved else None}
        pairs = list(zip(rows["base"], rows["this"]))
        both = [(a, b) for a, b in pairs if a["q"] is not None and b["q"] is not None and a["q"].shape == b["q"].shape]
        res["same_outcome_and_candidates"] = sum(a["success"] == b["success"] and a["info"] == b["info"] for a, b in pairs)
        res["max_position_difference_rad"] = float(max((np.abs(a["q"] - b["q"]).max() for a, b in both), default=0.0))
        res["max_duration_difference_s"] = float(max((abs(a["t"][-1] - b["t"][-1]) for a, b in both), default=0.0))
        print(f"{payload:g} kg", json.dumps(res), flush=True)
        report["payloads"][f"{payload:g}"] = res
    print(json.dumps(report, indent=1))


if __name__ == "__main__":
    main()
