"""Stage `plan`: every method behind one command, one SPEC section 5 row per task.

    supernominal plan TASKS.json --method diffusion-ddim|diffusion-ddpm|plan-filter|toppra-torque|slsqp|kinodynamic-rrt|ompl-refine|toppra-torque-jerk|diffusion-ddim+ompl-refine
                      [--encoding E] [--checkpoint PATH] [--random-weights SEED] [--budget S] [--clearance M]
                      [--payload KG]
                      [--record DIR] --out OUT.parquet
"""

from __future__ import annotations

import json
from pathlib import Path

import pyarrow as pa

from pipeline.core.clearance import DEFAULT_CLEARANCE_M
from pipeline.planners.base import Planner, run_task

METHODS = ("diffusion-ddim", "diffusion-ddpm", "plan-filter", "toppra-torque", "slsqp", "kinodynamic-rrt", "ompl-refine",
           "toppra-torque-jerk", "diffusion-ddim+ompl-refine")


def make_planner(method: str, *, encoding: str = "one-hot", checkpoint: str | None = None,
                 budget_s: float = 10.0, seed: int = 0, candidates: int | None = None,
                 clearance_m: float = DEFAULT_CLEARANCE_M, **sampler_kw) -> Planner:
    """The planner of `method`, keeping `clearance_m` from the obstacles (`pipeline.core.clearance`)."""
    if not clearance_m >= 0:
        raise ValueError(f"clearance must be >= 0 m, got {clearance_m}")
    planner = _make_planner(method, encoding, checkpoint, budget_s, seed, candidates, **sampler_kw)
    planner.clearance_m = float(clearance_m)
    return planner


def _make_planner(method: str, encoding: str, checkpoint: str | None, budget_s: float, seed: int,
                  candidates: int | None, **sampler_kw) -> Planner:
    if method == "diffusion-ddim+ompl-refine":  # the diffusion planner, then OMPL's path refined the same way
        from pipeline.planners.fallback import DEFAULT_DIFFUSION_SHARE, FallbackPlanner

        share = sampler_kw.pop("diffusion_share", DEFAULT_DIFFUSION_SHARE)
        primary = _make_planner("diffusion-ddim", encoding, checkpoint, budget_s, seed, candidates, **sampler_kw)
        return FallbackPlanner(primary, _make_planner("ompl-refine", encoding, None, budget_s, seed, None), budget_s,
                               diffusion_share=share)
    if method in ("diffusion-ddim", "diffusion-ddpm"):
        from dataclasses import fields, replace

        from pipeline.diffusion.sampling import DiffusionPlanner, SamplerConfig, diffusion_refine_config
        from pipeline.refine import RefineConfig

        # the refinement chain's settings may also be given flat, beside the sampler's (they win over `refine`)
        chain = {f.name for f in fields(RefineConfig)}
        refine = replace(sampler_kw.pop("refine", None) or diffusion_refine_config(),
                         **{k: sampler_kw.pop(k) for k in list(sampler_kw) if k in chain})
        cfg = SamplerConfig(scheduler=method.split("-")[1], seed=seed, refine=refine, **sampler_kw)
        if candidates is not None:
            cfg.candidates = candidates
        return DiffusionPlanner(checkpoint, encoding, cfg, budget_s)
    if method in ("plan-filter", "toppra-torque", "toppra-torque-jerk"):
        from pipeline.planners.classical import PlanFilter, ToppraTorque, ToppraTorqueJerk

        classes = {"plan-filter": PlanFilter, "toppra-torque": ToppraTorque, "toppra-torque-jerk": ToppraTorqueJerk}
        return classes[method](time_budget_s=budget_s)
    if method == "slsqp":
        from pipeline.planners.slsqp import SlsqpPlanner

        return SlsqpPlanner(time_budget_s=budget_s)
    if method == "ompl-refine":
        from pipeline.planners.ompl_refine import OmplRefine

        return OmplRefine(time_budget_s=budget_s)
    if method == "kinodynamic-rrt":
        from pipeline.planners.kinodynamic import KinodynamicRrt

        return KinodynamicRrt(time_budget_s=budget_s, seed=seed)
    raise ValueError(f"unknown method {method!r}; one of {list(METHODS)}")


def plan_tasks(planner: Planner, tasks, progress: bool = True) -> list[dict]:
    from tqdm import tqdm

    from pipeline.core.validity import Validator

    validator = Validator()
    planner.prepare()
    rows, ok = [], 0
    bar = tqdm(tasks, desc=planner.name, unit="task", disable=not progress)
    for task in bar:
        row = run_task(planner, task, validator)
        ok += row["success"]
        rows.append(row)
        bar.set_postfix(success=f"{ok}/{len(rows)}")
    return rows


def forget_memos() -> None:
    """Forget the validator's and the execution check's remembered verdicts and the endpoints'
    clearances: a planner that plans a task after another would otherwise find the verdicts of the
    states they share, and plan faster than it would alone."""
    from pipeline.core import clearance, execution, validity

    clearance._endpoint_clearances.cache_clear()
    validity._MEMO.clear()
    validity._COLLISION_MEMO.clear()
    execution._MEMO.clear()


def plan_side_by_side(planners: dict[str, Planner], tasks, warmup: int = 0,
                      warmup_budget_s: float | None = None) -> dict[str, list[dict]]:
    """Every planner on every task, the planners in turn on one task before the next task (side by side:
    the machine's drift in speed falls on all of them alike), each after `forget_memos`, as if it
    planned alone; one SPEC section 5 row each (`run_task`), per planner in task order. First every
    planner is prepared and plans the first `warmup` tasks, untimed and discarded (lazy imports,
    allocations, TorchScript's profiling runs), each within `warmup_budget_s` (default: its own budget)."""
    import time

    from pipeline.core.validity import Validator

    validator = Validator()
    for planner in planners.values():
        planner.prepare()
        for task in list(tasks)[:warmup]:
            budget = planner.time_budget_s if warmup_budget_s is None else min(warmup_budget_s, planner.time_budget_s)
            try:
                planner.plan(task, time.perf_counter() + budget)
            except Exception:  # noqa: BLE001 - a warm-up is discarded; the timed run records any error
                pass
    rows: dict[str, list[dict]] = {name: [] for name in planners}
    for task in tasks:
        for name, planner in planners.items():
            forget_memos()
            rows[name].append(run_task(planner, task, validator))
    return rows


def rows_table(rows: list[dict]) -> pa.Table:
    from pipeline.shards import TRAJECTORY_FIELDS, rows_to_table

    schema = pa.schema(TRAJECTORY_FIELDS + [pa.field("clearance_m", pa.float64()), pa.field("min_clearance_m", pa.float64()),
                                            pa.field("info", pa.string())])
    return rows_to_table([{**r, "info": json.dumps(r.get("info", {}))} for r in rows], schema)


def register_cli(sub) -> None:
    p = sub.add_parser("plan", help="plan every task of a task file with one method (SPEC section 5 table)")
    p.add_argument("tasks")
    p.add_argument("--method", required=True, choices=list(METHODS))
    p.add_argument("--encoding", default="one-hot",
                   help="diffusion payload encoding: numeric, one-hot, less-than, supported-range[/one-hot|/less-than]")
    p.add_argument("--checkpoint", help="diffusion: model file (default: the scene model models/<encoding>-scene.pt "
                   "when there is one with a set encoder, else the scene-blind models/<encoding>.pt)")
    p.add_argument("--random-weights", type=int, metavar="SEED",
                   help="diffusion: the networks' weights replaced by random ones drawn with SEED (the ablation of training)")
    p.add_argument("--budget", type=float, default=10.0, help="time budget per task in seconds (default 10)")
    p.add_argument("--clearance", type=float, default=DEFAULT_CLEARANCE_M, metavar="M",
                   help="distance in m every returned path keeps from the obstacles, less only from an obstacle "
                        f"an endpoint is itself closer to, where it comes no closer than that endpoint (default {DEFAULT_CLEARANCE_M:g})")
    p.add_argument("--payload", type=float, help="override every task's payload_kg")
    p.add_argument("--candidates", type=int, help="diffusion: samples per batch (best-of-K)")
    p.add_argument("--guidance-beta", type=float, help="diffusion: collision-guidance weight of the denoising (default 0: off)")
    p.add_argument("--steps", type=int, help="diffusion: denoising steps of the best-of-K batches (default 5 DDIM, 25 DDPM; the first single-sample tries take 1 DDIM step)")
    p.add_argument("--seed", type=int, default=0,
                   help="diffusion: each task's noise comes from this seed, the task's id and payload; "
                        "OMPL's process seed is this + 1")
    p.add_argument("--record", help="folder for an MCAP recording of the results")
    p.add_argument("--out", required=True)
    p.set_defaults(func=_cmd_plan)


def _cmd_plan(args) -> int:
    from pipeline.core.tasks import load_tasks
    from pipeline.diffusion.encodings import check_encoding
    from pipeline.plan import seed_process
    from pipeline.shards import write_table_atomic

    if args.budget <= 0:
        raise ValueError(f"--budget must be > 0 s, got {args.budget}")
    if not args.clearance >= 0:
        raise ValueError(f"--clearance must be >= 0 m, got {args.clearance}")
    if args.payload is not None and args.payload < 0:
        raise ValueError(f"--payload must be >= 0 kg, got {args.payload}")
    if args.candidates is not None and args.candidates < 1:
        raise ValueError(f"--candidates must be >= 1, got {args.candidates}")
    check_encoding(args.encoding)
    tasks = load_tasks(args.tasks)
    if args.payload is not None:
        tasks = [t.with_payload(args.payload) for t in tasks]
    seed_process(args.seed + 1)
    sampler_kw = {k: v for k, v in (("guidance_beta", args.guidance_beta), ("steps", args.steps)) if v is not None}
    if sampler_kw and not args.method.startswith("diffusion"):
        raise ValueError(f"--guidance-beta and --steps apply to diffusion methods, not {args.method}")
    if args.steps is not None and args.steps < 1:
        raise ValueError(f"--steps must be >= 1, got {args.steps}")
    checkpoint = args.checkpoint
    if args.method.startswith("diffusion"):
        from pipeline.diffusion.sampling import default_checkpoint

        checkpoint = checkpoint or str(default_checkpoint(args.encoding))
    elif args.random_weights is not None:
        raise ValueError(f"--random-weights applies to diffusion methods, not {args.method}")
    planner = make_planner(args.method, encoding=args.encoding, checkpoint=checkpoint, budget_s=args.budget,
                           seed=args.seed, candidates=args.candidates, clearance_m=args.clearance, **sampler_kw)
    if args.random_weights is not None:
        planner.randomize_weights(args.random_weights)
    rows = plan_tasks(planner, tasks)
    write_table_atomic(args.out, rows_table(rows))
    if args.record:
        from pipeline.record import record_trajectories

        out = Path(args.record) / (Path(args.out).stem + ".mcap")
        record_trajectories(out, rows, {t.id: t for t in tasks})
        print(f"recorded {out}")
    ok = sum(r["success"] for r in rows)
    times = sorted(r["plan_time_s"] for r in rows)
    print(f"{planner.name}: {ok}/{len(rows)} valid, median plan time {times[len(times) // 2]:.3f} s -> {args.out}")
    return 0
