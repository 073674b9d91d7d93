"""What each part of the diffusion planner's scene-aware inference adds, on the project's own
procedural scenes: held-out tasks of the shelf, cage, bin, clutter and under-table families, planned
by variants of `diffusion-ddim` that switch one part at a time.

    python benchmarks/scene_inference.py [--per-family 20] [--families shelf cage bin clutter under]
        [--payloads 3 5 7] [--budget 2] [--seed 90210] [--checkpoint PATH] [--variants NAME ...]
        [--also NAME=PATH ...] [--slower-than SECONDS] [--out reports/scene_inference.json]

Tasks: `pipeline.task_sampler.sample_task(..., family=f)` from `numpy.random.default_rng(--seed)` (a
seed other than the training data's), each at every payload. Variants (`VARIANTS`): the default
planner; without the denoising's collision guidance (`guidance_beta = 0`, the default), or with it
at 0.05; without the refiner's collision avoidance (`avoid_steps = 0`); without its escape moves for
wedged ends (`escape_m = 0`); without avoidance and escape; without all three; more seeds per batch
(`candidates = 16`); the batches sampled by the planner's own network (for a scene model its noise
predictor, `batch_network = "own"`; by default its x0 sibling), as it is and without guidance,
avoidance and escape; the x0 batches without the noise predictor's batches after them
(`own_batches = 0`; by default 8); the colliding first tries given the avoidance for 0.05 or 0.15 s
(`first_avoid_s`; by default none); the avoidance with a longer descent (`avoid_steps = 150`); the avoidance
evaluating every state, or every fourth, each step (`avoid_state_stride` 1 or 4; the default 2);
avoidance steps of 0.05 rad (`avoid_step_rad`; default 0.03); exact checks every 5 steps
(`avoid_check_every`; default 10); batches of 4 candidates (`candidates`; default 8); the
static-torque repair working above 0.95 or 0.985 of the limits (`repair_limit_scale`; default 0.9),
or without its fallback to 0.985 where 0.9 cannot hold (`repair_fallback_scale = 0.9`); the
time-optimal timing always on 256 output samples and 240 grid points (`time_optimal_samples`,
`time_optimal_gridpoints`; by default 64 on 80, and 256 on 240 only where that backs off below 0.9
of the limit scale), or never (`time_optimal_retry_below = 0`); shortcuts at acceptance whose
segments need only hold the payload within the whole limit (`shortcut_torque_scale = 1`), densified
to 0.1, 0.25 or 0.4 rad (`shortcut_spacing_rad`; the default 0.25), or none (`shortcut = False`);
shortcuts without their corners cut (`corner_rounds = 0`; by default 2 passes); the same pipeline
around random weights, as it is and without guidance, avoidance and escape moves. With
`--slower-than S`, a first pass plans every task with the default planner and keeps the tasks on
which it took over S seconds (and whose endpoints hold the payload): the tasks where the avoidance
runs, on which the variants are then compared; every variant plans a task before the next task (side
by side, so that the machine's drift in speed falls on all of them alike), after one untimed warm-up
plan each (0.5 s at most), each with the validator's memos emptied first, as if it planned alone
(`pipeline.planners.plan_side_by_side`). The network is `--checkpoint` (default:
`sampling.default_checkpoint`, the scene model when there is one); `--also NAME=PATH` (repeatable)
plans the same variants with another network too, side by side with the first, reported as
`<variant>@NAME` (to compare networks trained on other data; `random-weights` is planned once, with
the first network's architecture). Prints success and median plan time per variant, family and
payload, and writes them, with the medians of duration and plan time over the tasks that each
variant and the first one named both solve, and with the command, git commit and date, to `--out`
(atomically). Only these procedural scenes are used here, never the third-party benchmark tasks.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

from _report import provenance  # benchmarks/_report.py, beside this script

FAMILIES = ("shelf", "cage", "bin", "clutter", "under")  # the default; any of task_sampler.FAMILIES may be named
VARIANTS = {  # name -> settings of make_planner (flat SamplerConfig / RefineConfig fields); "random_weights": seed
    "default": {},
    "no-guidance": {"guidance_beta": 0.0},
    "guidance-0.05": {"guidance_beta": 0.05},
    "no-avoidance": {"avoid_steps": 0},
    "no-escape": {"escape_m": 0.0},
    "no-avoidance-no-escape": {"avoid_steps": 0, "escape_m": 0.0},
    "no-guidance-no-avoidance-no-escape": {"guidance_beta": 0.0, "avoid_steps": 0, "escape_m": 0.0},
    "no-repair-after-avoidance": {"repair_after_avoid": False},
    "seeds-16": {"candidates": 16},
    "avoid-150": {"avoid_steps": 150},
    "stride-1": {"avoid_state_stride": 1},
    "stride-4": {"avoid_state_stride": 4},
    "shortcut-torque-1": {"shortcut_torque_scale": 1.0},
    "shortcut-spacing-0.1": {"shortcut_spacing_rad": 0.1},
    "shortcut-spacing-0.25": {"shortcut_spacing_rad": 0.25},
    "shortcut-spacing-0.4": {"shortcut_spacing_rad": 0.4},
    "shortcut-spacing-0.25-torque-1": {"shortcut_spacing_rad": 0.25, "shortcut_torque_scale": 1.0},
    "no-shortcut": {"shortcut": False},
    "no-corner-cuts": {"corner_rounds": 0},
    "avoid-step-0.05": {"avoid_step_rad": 0.05},
    "avoid-check-5": {"avoid_check_every": 5},
    "seeds-4": {"candidates": 4},
    "repair-0.95": {"repair_limit_scale": 0.95},
    "repair-rounds-2": {"repair_avoid_rounds": 2},
    "repair-0.985": {"repair_limit_scale": 0.985},
    "time-optimal-256-on-240": {"time_optimal_samples": 256, "time_optimal_gridpoints": 240},
    "time-optimal-no-retry": {"time_optimal_retry_below": 0.0},
    "no-repair-fallback": {"repair_fallback_scale": 0.9},
    "own-batches": {"batch_network": "own"},
    "own-batches-no-guidance-no-avoidance-no-escape": {"batch_network": "own", "guidance_beta": 0.0, "avoid_steps": 0,
                                                       "escape_m": 0.0},
    "no-own-batches-after": {"own_batches": 0},
    "first-avoid-0.05": {"first_avoid_s": 0.05},
    "first-avoid-0.15": {"first_avoid_s": 0.15},
    "random-weights": {"random_weights": 0},
    "random-weights-no-guidance-no-avoidance-no-escape": {"random_weights": 0, "guidance_beta": 0.0, "avoid_steps": 0,
                                                         "escape_m": 0.0},
}


def held_out_tasks(families, per_family: int, seed: int) -> list:
    """`per_family` tasks of each family (ids '<family>-<i>'), payload 0, from one generator."""
    from pipeline.task_sampler import sample_task

    rng = np.random.default_rng(seed)
    tasks = []
    for family in families:
        found = 0
        for attempt in range(4 * per_family):
            task = sample_task(f"{family}-{found}", rng, 0.0, family=family)
            if task is not None:
                tasks.append(task)
                found += 1
            if found == per_family:
                break
    return tasks


CAPACITY_BANDS = {"<5": (0.0, 5.0), "5-7": (5.0, 7.0), ">=7": (7.0, np.inf)}  # payload bands, kg


def capacity_band(payload_kg: float) -> str:
    return next(name for name, (lo, hi) in CAPACITY_BANDS.items() if lo <= payload_kg < hi)


def near_capacity(tasks, fraction: float) -> list:
    """Each task at `fraction` of the payload its weaker endpoint holds at rest (rounded down to 0.1 kg):
    paths between endpoints near their static capacity, through configurations that may hold less."""
    from pipeline.core.dynamics import PayloadDynamics, static_capacity
    from pipeline.core.robot import load_panda

    dynamics = PayloadDynamics(load_panda())
    out = []
    for task in tasks:
        held = min(static_capacity(task.start, dynamics), static_capacity(task.goal, dynamics))
        out.append(task.with_payload(float(np.floor(fraction * held * 10.0) / 10.0)))
    return out


def add_held_out_arguments(ap: argparse.ArgumentParser) -> None:
    """The held-out tasks and their budget: --per-family, --families, --payloads, --budget, --seed."""
    ap.add_argument("--per-family", type=int, default=20)
    ap.add_argument("--families", nargs="+", default=list(FAMILIES))
    ap.add_argument("--payloads", type=float, nargs="+", default=[3.0, 5.0, 7.0])
    ap.add_argument("--budget", type=float, default=2.0)
    ap.add_argument("--seed", type=int, default=90210, help="task seed (the training data's is 7)")


def build(variant: dict, checkpoint: str, budget_s: float, seed: int):
    from pipeline.planners import make_planner

    settings = dict(variant)
    random_seed = settings.pop("random_weights", None)
    candidates = settings.pop("candidates", None)
    planner = make_planner("diffusion-ddim", checkpoint=checkpoint, budget_s=budget_s, seed=seed,
                           candidates=candidates, **settings)
    if random_seed is not None:
        planner.randomize_weights(random_seed)
    return planner


def variant_of(name: str) -> str:
    """'no-escape@15k' -> 'no-escape'."""
    return name.partition("@")[0]


def network_of(name: str) -> str:
    """'no-escape@15k' -> '@15k', the key of its network; '' for the first network's variants."""
    return name[len(variant_of(name)):]


def failure_kind(failure: str) -> str:
    """A failure reason without its numbers: the endpoints' static torque, or the last candidate's
    reason up to its first colon (the SPEC section, or the refiner's reason)."""
    if "at start/goal" in failure:
        return "static torque at start/goal"
    return failure.split(" (")[-1].split(":")[0].rstrip(")")[:60]


def summary(rows: list[dict]) -> dict:
    ok = np.array([r["success"] for r in rows], dtype=bool)
    ms = np.array([r["plan_time_s"] for r in rows]) * 1e3
    return {"tasks": len(rows), "success": int(ok.sum()),
            "success_rate": round(float(ok.mean()), 4) if len(rows) else None,
            "plan_time_median_ms": round(float(np.median(ms)), 2) if len(rows) else None,
            "plan_time_success_median_ms": round(float(np.median(ms[ok])), 2) if ok.any() else None,
            "duration_median_s": round(float(np.median([r["t"][-1] for r, k in zip(rows, ok) if k])), 3) if ok.any() else None}


def paired(rows: list[dict], reference: list[dict]) -> dict:
    """Medians over the tasks that both a variant (`rows`) and the reference variant (`reference`, the
    first one named) solve (`pipeline.metrics.paired`): duration and plan time, each as [variant, reference]."""
    from pipeline.metrics import paired as paired_medians

    both = paired_medians(rows, reference)
    if not both["both_solved"]:
        return {"both_solve": 0}
    return {"both_solve": both["both_solved"],
            "duration_median_s": [round(both[f"duration_s_median_{k}"], 3) for k in "ab"],
            "plan_time_median_ms": [round(1e3 * both[f"plan_time_s_median_{k}"], 3) for k in "ab"]}



def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    add_held_out_arguments(ap)
    ap.add_argument("--checkpoint", help="the network (default: sampling.default_checkpoint)")
    ap.add_argument("--near-capacity", type=float, metavar="FRACTION",
                    help="instead of --payloads: each task at this fraction of the payload its weaker endpoint "
                         "holds at rest")
    ap.add_argument("--variants", nargs="+", default=list(VARIANTS))
    ap.add_argument("--also", action="append", default=[], metavar="NAME=PATH",
                    help="plan the variants with this network too, reported as <variant>@NAME")
    ap.add_argument("--slower-than", type=float, default=None, metavar="SECONDS",
                    help="compare the variants only on the tasks the default planner takes over this long on")
    ap.add_argument("--out", default="reports/scene_inference.json")
    args = ap.parse_args(argv)
    for name in args.variants:
        if name not in VARIANTS:
            ap.error(f"--variants: unknown variant {name!r}; one of {list(VARIANTS)}")
    from pipeline.task_sampler import FAMILIES as ALL_FAMILIES

    for family in args.families:
        if family not in ALL_FAMILIES:
            ap.error(f"--families: unknown family {family!r}; one of {list(ALL_FAMILIES)}")
    if args.near_capacity is not None and not 0 < args.near_capacity <= 1:
        ap.error(f"--near-capacity must be in (0, 1], got {args.near_capacity}")
    if args.per_family < 1 or args.budget <= 0:
        ap.error("--per-family must be >= 1 and --budget > 0")
    also = {}  # '@NAME' (the suffix of its variants' names) -> checkpoint of each --also network
    for item in args.also:
        name, _, path = item.partition("=")
        if not name or not path or "@" in name or f"@{name}" in also:
            ap.error(f"--also: expected a new NAME=PATH (NAME without '@'), got {item!r}")
        if not Path(path).is_file():
            ap.error(f"--also: no checkpoint at {path}")
        also[f"@{name}"] = path

    from pipeline.core.tasks import write_atomic
    from pipeline.core.validity import Validator
    from pipeline.diffusion.sampling import default_checkpoint
    from pipeline.plan import seed_process
    from pipeline.planners import plan_side_by_side
    from pipeline.planners.base import run_task

    checkpoint = args.checkpoint or str(default_checkpoint("one-hot"))
    t0 = time.perf_counter()
    base = held_out_tasks(args.families, args.per_family, args.seed)
    print(f"{len(base)} tasks sampled in {time.perf_counter() - t0:.1f} s; network {checkpoint}", file=sys.stderr)
    if args.near_capacity is None:
        tasks = [t.with_payload(p) for p in args.payloads for t in base]
        groups = [f"{p:g}" for p in args.payloads]
        group_of = lambda row: f"{row['payload_kg']:g}"  # noqa: E731
    else:  # one task per sampled one, at the fraction of the payload its weaker endpoint holds at rest
        tasks = near_capacity(base, args.near_capacity)
        groups = list(CAPACITY_BANDS)
        group_of = lambda row: capacity_band(row["payload_kg"])  # noqa: E731
    validator = Validator()
    networks = {"": checkpoint, **also}  # the first network's variants keep their plain names
    # random weights replace every trained weight: planned once, whatever the networks compared
    names = [f"{variant}{suffix}" for suffix in networks for variant in args.variants
             if not suffix or "random_weights" not in VARIANTS[variant]]
    report = {**provenance("scene_inference.py", argv),
              "checkpoint": checkpoint, "also": {suffix[1:]: path for suffix, path in also.items()},
              "task_seed": args.seed, "families": args.families, "per_family": args.per_family,
              "payloads_kg": args.payloads if args.near_capacity is None else "near capacity",
              "near_capacity": args.near_capacity, "budget_s": args.budget, "variants": {}}
    print(f"{'variant':50s} {'all':>12s} " + " ".join(f"{f:>10s}" for f in args.families)
          + " " + " ".join(f"{g:>8s}kg" for g in groups) + "   median ms")
    if args.slower_than is not None:
        seed_process(1)
        planner = build(VARIANTS["default"], checkpoint, args.budget, 0)
        planner.prepare()
        first = [run_task(planner, task, validator) for task in tasks]
        tasks = [task for task, row in zip(tasks, first)
                 if row["plan_time_s"] > args.slower_than and "at start/goal" not in row["failure"]]
        report["slower_than_s"] = args.slower_than
        report["tasks_kept"] = [[t.id, t.payload_kg] for t in tasks]
        print(f"{len(tasks)} of {len(first)} tasks took the default over {args.slower_than:g} s", file=sys.stderr)
    seed_process(1)
    planners = {name: build(VARIANTS[variant_of(name)], networks[network_of(name)], args.budget, 0) for name in names}
    # every variant on a task before the next, as if alone, after one untimed warm-up plan each
    rows_of = plan_side_by_side(planners, tasks, warmup=1, warmup_budget_s=0.5)
    for rows in rows_of.values():
        for task, row in zip(tasks, rows):
            row["family"] = task.id.rsplit("-", 1)[0]
    for name in names:
        rows = rows_of[name]
        entry = {"settings": VARIANTS[variant_of(name)], "checkpoint": networks[network_of(name)], "all": summary(rows),
                 "family": {f: summary([r for r in rows if r["family"] == f]) for f in args.families},
                 "payload": {g: summary([r for r in rows if group_of(r) == g]) for g in groups},
                 "failures": {}}
        reference = rows_of[names[0]]
        if name != names[0]:
            entry[f"against_{names[0]}"] = {
                "all": paired(rows, reference),
                "payload": {g: paired([r for r in rows if group_of(r) == g],
                                      [r for r in reference if group_of(r) == g]) for g in groups}}
        for r in rows:
            if not r["success"]:
                reason = failure_kind(r["failure"])
                entry["failures"][reason] = entry["failures"].get(reason, 0) + 1
        report["variants"][name] = entry
        a = entry["all"]
        rate = lambda part: "-" if part["success_rate"] is None else f"{part['success_rate']:.2f}"
        print(f"{name:50s} {a['success']:4d}/{a['tasks']:<4d}   "
              + " ".join(f"{rate(entry['family'][f]):>10s}" for f in args.families) + " "
              + " ".join(f"{rate(entry['payload'][g]):>10s}" for g in groups)
              + f"   {a['plan_time_median_ms'] if a['plan_time_median_ms'] is not None else float('nan'):.1f}", flush=True)
    write_atomic(Path(args.out), (json.dumps(report, indent=1) + "\n").encode())
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
