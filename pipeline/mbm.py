"""The MotionBenchMaker section of the evaluation: every method on a third-party task file whose tasks
carry their own payloads (`../shared/benchmarks/mbm/`), reported per scene type and payload.

    supernominal evaluate --section evaluate_mbm        (a params section with a `tasks` key)

Planning goes through the evaluation's side-by-side jobs (`pipeline.evaluate.run_side_by_side`: every
method in turn on one task before the next, `chunk_tasks` tasks per fresh process, each task at its
own payload); one Parquet table per method is written to `out`. The scene type of a task is read
from its id, `mbm-<scene type>-<problem number>-<payload>kg` (everything between `mbm-` and the
problem number), so scene types the code has never seen are reported under their own name.
Metrics (`pipeline.metrics`): success, the union of all methods' successes, the static bound,
planning time (median, p90), trajectory duration, path length, plan + execute, over all tasks and
over the tasks that the reference and each other method both solve; SPEC 8 executable rate and
torque rate; minimum clearance.
"""

from __future__ import annotations

import json
import re
import sys
import time
from dataclasses import asdict, dataclass, field
from datetime import datetime, timezone
from pathlib import Path

from pipeline.core.clearance import DEFAULT_CLEARANCE_M
from pipeline.core.tasks import load_tasks, write_atomic
from pipeline.report import git_commit

SCENE_ID = re.compile(r"^mbm-(?P<scene>.+)-(?P<problem>\d+)(?:-(?P<payload>[0-9.]+)kg)?$")
UNKNOWN_SCENE = "other"  # ids that do not follow the MotionBenchMaker pattern
ALL_SCENES = "all"


@dataclass
class MbmParams:
    """A params section of the MotionBenchMaker evaluation (recognized by its `tasks` key)."""

    tasks: str = "../shared/benchmarks/mbm/mbm-dev-small.json"  # SPEC 4 task file, payloads per task
    out: str = "data/mbm/small"  # one Parquet table per method (and the MCAP recording); not in git
    report: str = "reports/mbm"  # REPORT.md and the plot
    metrics: str = "reports/mbm/metrics.json"  # the summary (DVC metrics)
    methods: list = field(default_factory=lambda: ["diffusion-ddim/one-hot", "toppra-torque", "plan-filter"])
    reference: str = "diffusion-ddim/one-hot"  # compared with every other method on the tasks both solve
    budget_s: float = 2.0
    candidates: int = 8  # diffusion: samples per batch
    workers: int = 1  # side-by-side planning jobs at a time (each plans every method, in turn per task)
    chunk_tasks: int = 20  # tasks per side-by-side job
    clearance_m: float = DEFAULT_CLEARANCE_M  # every planner keeps this from the obstacles (pipeline.core.clearance)
    seed: int = 2025
    models: str = "models"
    record_tasks: int = 0  # MCAP recording of the first tasks of every method (0: none)
    clearance: bool = True  # minimum clearance of every valid row (exact distances)

    @classmethod
    def from_dict(cls, raw: dict, section: str = "evaluate_mbm") -> "MbmParams":
        unknown = sorted(set(raw) - set(cls.__dataclass_fields__))
        if unknown:
            raise ValueError(f"params {section}: unknown key(s) {unknown}")
        p = cls(**raw)
        if (not p.methods or p.budget_s <= 0 or p.workers < 1 or p.candidates < 1 or p.record_tasks < 0
                or not p.clearance_m >= 0 or p.chunk_tasks < 1):
            raise ValueError(f"params {section}: methods non-empty, budget_s > 0, workers >= 1, candidates >= 1, "
                             "record_tasks >= 0, clearance_m >= 0 and chunk_tasks >= 1 required")
        from pipeline.evaluate import method_variant

        for spec in p.methods:
            method_variant(spec, p.models)
        if p.reference not in p.methods:
            raise ValueError(f"params {section}: reference {p.reference!r} is not one of the methods {p.methods}")
        return p

    def eval_params(self) -> dict:
        """The EvalParams dict that `pipeline.evaluate.build_planner` builds the planners from."""
        from pipeline.evaluate import EvalParams

        return asdict(EvalParams(out=self.out, seed=self.seed, methods=list(self.methods), reference=self.reference,
                                 budget_s=self.budget_s, candidates=self.candidates, workers=self.workers,
                                 chunk_tasks=self.chunk_tasks,
                                 clearance_m=self.clearance_m, models=self.models, record_tasks=0))


def scene_type(task_id: str) -> str:
    """'mbm-bookshelf_small-0004-3kg' -> 'bookshelf_small'; ids outside the pattern -> 'other'."""
    m = SCENE_ID.match(task_id)
    return m.group("scene") if m else UNKNOWN_SCENE


def scene_groups(task_id: str) -> tuple[str, str]:
    return scene_type(task_id), ALL_SCENES


def evaluate_mbm(p: MbmParams, command: str | None = None) -> dict:
    """Plan every task with every method, write the tables, the metrics, the report and the plot."""
    from pipeline.evaluate import run_side_by_side
    from pipeline.metrics import method_metrics

    t_start = time.perf_counter()
    tasks = load_tasks(p.tasks)  # a malformed file stops here, before any planning
    if not tasks:
        raise ValueError(f"params: task file {p.tasks} holds no tasks")
    task_map = {t.id: t for t in tasks}
    out = Path(p.out)
    out.mkdir(parents=True, exist_ok=True)
    results = run_side_by_side(p.methods, None, str(p.tasks), p.eval_params(), "mbm", out)
    rows_by_method: dict[str, list[dict]] = {spec: [] for spec in p.methods}
    for spec, _, rows in sorted(results, key=lambda r: (p.methods.index(r[0]), r[1])):
        rows_by_method[spec].extend(rows)
    metrics = method_metrics(rows_by_method, task_map, p.reference, groups=scene_groups, clearance=p.clearance)
    if p.record_tasks:
        from pipeline.record import record_trajectories

        keep = {t.id for t in tasks[: p.record_tasks]}
        record_trajectories(out / "recordings.mcap", [r for rows in rows_by_method.values() for r in rows
                                                      if r["task_id"] in keep], {tid: task_map[tid] for tid in keep})
    scenes = sorted({scene_type(t.id) for t in tasks})
    summary = {"command": command or "supernominal evaluate --section evaluate_mbm", "git_commit": git_commit(),
               "date_utc": datetime.now(timezone.utc).strftime("%Y-%m-%d %H:%M UTC"),
               "tasks_file": str(p.tasks), "tasks": len(tasks), "scene_types": scenes,
               "tasks_per_scene": {s: sum(scene_type(t.id) == s for t in tasks) for s in scenes},
               "wall_s": round(time.perf_counter() - t_start, 1), "params": asdict(p),
               "metrics": {g: metrics[g] for g in [ALL_SCENES] + scenes if g in metrics}}
    write_atomic(Path(p.metrics), json.dumps(summary, indent=1).encode())
    from pipeline.report import write_mbm_report

    write_mbm_report(summary, Path(p.report))
    return summary


def run_section(raw: dict, section: str) -> int:
    """`supernominal evaluate --section S` for a section with a `tasks` key."""
    p = MbmParams.from_dict(dict(raw), section)
    s = evaluate_mbm(p, command=f"supernominal evaluate --section {section}")
    for spec in p.methods:
        per = s["metrics"][ALL_SCENES].get(spec, {})
        print(spec, {pl: v["success_rate"] for pl, v in per.items()})
    print(f"-> {p.metrics}, {Path(p.report) / 'REPORT.md'}", file=sys.stderr)
    return 0
