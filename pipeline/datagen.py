"""The data stages end to end: tasks -> plan -> time -> label, shard by shard.

Every shard is a pure function of (params, shard index): its tasks, OMPL seed, payload targets and
limit scales derive from the seed and the shard/task index only, so shards can run in any order, in
any process (local pool or Ray), and a killed run resumes by regenerating just the shards that are
missing or do not match their checksum record. Each shard job runs in a fresh process (OMPL's
generator can be seeded once per process).
"""

from __future__ import annotations

import json
import multiprocessing as mp
import time
from collections import Counter
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from pipeline.core.tasks import Task, parse_task, save_tasks, load_tasks
from pipeline.shards import (MATRIX, TRAJECTORY_FIELDS, VECTOR, read_matrix, rows_to_table, sha256_file,
                             shard_name, verify_shard, write_manifest, write_table_atomic)

DATASET_METHOD = "ompl-rrtconnect+toppra-torque"
STAGES = ("tasks", "plan", "time", "label")


class DataGenError(RuntimeError):
    """A bad parameter or input for data generation; the message names it."""


@dataclass(frozen=True)
class DataParams:
    seed: int = 0
    n_tasks: int = 2000
    shard_size: int = 250
    samples: int = 64
    workers: int = 2
    executor: str = "local"
    ray_address: str | None = None
    limit_scale_min: float = 0.7
    limit_scale_max: float = 1.0
    clearance_m: float = 0.01
    max_iterations: int = 20_000
    simplify_iterations: int = 20
    gridpoints: int = 60

    @classmethod
    def from_dict(cls, raw: dict) -> "DataParams":
        known = {f for f in cls.__dataclass_fields__}
        unknown = sorted(set(raw) - known)
        if unknown:
            raise DataGenError(f"params data: unknown key(s) {unknown}; known: {sorted(known)}")
        p = cls(**raw)
        p.check()
        return p

    def check(self) -> None:
        if self.n_tasks < 1 or self.shard_size < 1:
            raise DataGenError(f"params data: n_tasks ({self.n_tasks}) and shard_size ({self.shard_size}) must be >= 1")
        if self.samples < 2:
            raise DataGenError(f"params data: samples must be >= 2, got {self.samples}")
        if not 0 < self.limit_scale_min <= self.limit_scale_max <= 1.0:
            raise DataGenError("params data: need 0 < limit_scale_min <= limit_scale_max <= 1")
        if self.executor not in ("local", "ray"):
            raise DataGenError(f"params data: executor must be 'local' or 'ray', got {self.executor!r}")
        if self.workers < 1:
            raise DataGenError(f"params data: workers must be >= 1, got {self.workers}")
        if self.clearance_m < 0:
            raise DataGenError(f"params data: clearance_m must be >= 0, got {self.clearance_m}")

    @property
    def n_shards(self) -> int:
        return -(-self.n_tasks // self.shard_size)

    def shard_tasks(self, shard: int) -> range:
        return range(shard * self.shard_size, min(self.n_tasks, (shard + 1) * self.shard_size))


# ---------------------------------------------------------------- stage functions (one shard each)

def tasks_for_shard(p: DataParams, shard: int) -> list[Task]:
    from pipeline.task_sampler import sample_task

    out = []
    for k in p.shard_tasks(shard):
        task = sample_task(f"d{p.seed}-{k:06d}", np.random.default_rng([p.seed, 0, k]))
        if task is not None:
            out.append(task)
    return out


PATH_SCHEMA = pa.schema([pa.field("task_id", pa.string()), pa.field("waypoints", MATRIX),
                         pa.field("iterations", pa.int64()), pa.field("failure", pa.string()),
                         pa.field("plan_s", pa.float64())])


def plan_shard(p: DataParams, shard: int, tasks: list[Task]) -> pa.Table:
    from pipeline.plan import PlannerConfig, plan_path, seed_process

    seed_process((p.seed * 100_003 + shard) % (2**31 - 2) + 1)
    cfg = PlannerConfig(max_iterations=p.max_iterations, simplify_iterations=p.simplify_iterations,
                        clearance_m=p.clearance_m)
    rows = []
    for task in tasks:
        t0 = time.perf_counter()
        res = plan_path(task, cfg)
        rows.append({"task_id": task.id, "waypoints": res.waypoints, "iterations": res.iterations,
                     "failure": res.failure, "plan_s": time.perf_counter() - t0})
    return rows_to_table(rows, PATH_SCHEMA)


TIMED_SCHEMA = pa.schema([pa.field("task_id", pa.string()), pa.field("t", VECTOR), pa.field("q", MATRIX),
                          pa.field("qd", MATRIX), pa.field("qdd", MATRIX),
                          pa.field("target_payload_kg", pa.float64()), pa.field("limit_scale", pa.float64()),
                          pa.field("iterations", pa.int64()), pa.field("failure", pa.string()),
                          pa.field("plan_s", pa.float64()), pa.field("time_s", pa.float64())])


def time_shard(p: DataParams, shard: int, tasks: list[Task], paths: pa.Table) -> pa.Table:
    from pipeline.core.dynamics import PayloadDynamics
    from pipeline.task_sampler import static_capacity
    from pipeline.timeparam import TimingConfig, time_path

    dyn = PayloadDynamics()
    by_id = {t.id: t for t in tasks}
    rows = []
    for i, tid in enumerate(paths.column("task_id").to_pylist()):
        k = int(tid.rsplit("-", 1)[1])
        rng = np.random.default_rng([p.seed, 2, k])
        scale = float(rng.uniform(p.limit_scale_min, p.limit_scale_max))
        u = float(rng.uniform())
        row = {"task_id": tid, "limit_scale": scale, "iterations": paths.column("iterations")[i].as_py(),
               "failure": paths.column("failure")[i].as_py(), "plan_s": paths.column("plan_s")[i].as_py(),
               "time_s": 0.0, "target_payload_kg": None}
        wps = read_matrix(paths.column("waypoints"), i)
        if wps is not None:
            t0 = time.perf_counter()
            task = by_id[tid]
            cap = min(static_capacity(task.start, dyn), static_capacity(task.goal, dyn))
            cfg = TimingConfig(samples=p.samples, gridpoints=p.gridpoints, limit_scale=scale)
            traj = None
            for target in (u * max(cap, 0.0) * scale, 0.5 * u * max(cap, 0.0) * scale, 0.0):
                traj = time_path(wps, target, dyn, cfg)
                if traj is not None:
                    break
            row["time_s"] = time.perf_counter() - t0
            if traj is None:
                row["failure"] = "time: TOPP-RA found no parameterization"
            else:
                row.update(t=traj.t, q=traj.q, qd=traj.qd, qdd=traj.qdd, target_payload_kg=target)
        rows.append(row)
    return rows_to_table(rows, TIMED_SCHEMA)


DATASET_SCHEMA = pa.schema(TRAJECTORY_FIELDS + [
    pa.field("start", VECTOR), pa.field("goal", VECTOR), pa.field("obstacles", pa.string()),
    pa.field("target_payload_kg", pa.float64()), pa.field("limit_scale", pa.float64()),
    pa.field("seed", pa.int64()), pa.field("shard", pa.int64()), pa.field("planner", pa.string()),
    pa.field("planner_iterations", pa.int64()), pa.field("planner_max_iterations", pa.int64()),
    pa.field("clearance_m", pa.float64()),
])


def label_shard(p: DataParams, shard: int, tasks: list[Task], timed: pa.Table) -> tuple[pa.Table, Counter]:
    """Exact label and the full SPEC 6 check at it; only valid trajectories are kept."""
    from pipeline.core.validity import Validator

    validator = Validator()
    by_id = {t.id: t for t in tasks}
    rows, rejects = [], Counter()
    for i, tid in enumerate(timed.column("task_id").to_pylist()):
        failure = timed.column("failure")[i].as_py()
        q = read_matrix(timed.column("q"), i)
        if q is None:
            rejects[failure.split(" within")[0] or "unknown"] += 1
            continue
        t0 = time.perf_counter()
        t = timed.column("t")[i].values.to_numpy()
        qd, qdd = read_matrix(timed.column("qd"), i), read_matrix(timed.column("qdd"), i)
        task = by_id[tid]
        verdict = validator.check(task, t, q, qd, qdd, payload_kg="label")
        label = verdict.max_payload_kg
        if not verdict.valid or label is None or label < 0:
            reason = f"label: SPEC 6.{verdict.condition} " + verdict.reason.split(" (")[0] if not verdict.valid \
                else "label: torque limit at zero payload"
            rejects[reason] += 1
            continue
        label_s = time.perf_counter() - t0
        rows.append({
            "task_id": tid, "method": DATASET_METHOD, "payload_kg": timed.column("target_payload_kg")[i].as_py(),
            "success": True, "failure": "",
            "plan_time_s": timed.column("plan_s")[i].as_py() + timed.column("time_s")[i].as_py() + label_s,
            "t": t, "q": q, "qd": qd, "qdd": qdd, "max_payload_kg": label,
            "start": task.start, "goal": task.goal,
            "obstacles": json.dumps([b.to_json() for b in task.obstacles]),
            "target_payload_kg": timed.column("target_payload_kg")[i].as_py(),
            "limit_scale": timed.column("limit_scale")[i].as_py(), "seed": p.seed, "shard": shard,
            "planner": "ompl-rrtconnect", "planner_iterations": timed.column("iterations")[i].as_py(),
            "planner_max_iterations": p.max_iterations, "clearance_m": p.clearance_m,
        })
    return rows_to_table(rows, DATASET_SCHEMA), rejects


# ---------------------------------------------------------------- shard jobs and executors

@dataclass(frozen=True)
class Layout:
    """Where each stage writes. The DVC stages use all four folders; `datagen` only `dataset`."""

    tasks: Path = Path("data/tasks")
    paths: Path = Path("data/paths")
    timed: Path = Path("data/timed")
    dataset: Path = Path("datasets/panda-tabletop")


def _record_path(dataset: Path, shard: int) -> Path:
    return dataset / (shard_name(shard).replace(".parquet", ".json"))


def shard_is_complete(dataset: Path, shard: int) -> bool:
    rec = _record_path(dataset, shard)
    if not rec.exists():
        return False
    try:
        entry = json.loads(rec.read_text())
    except (OSError, json.JSONDecodeError):
        return False
    return verify_shard(dataset / entry["name"], entry) == ""


def _write_dataset_shard(dataset: Path, shard: int, table: pa.Table, rejects: Counter, attempted: int) -> dict:
    path = dataset / shard_name(shard)
    write_table_atomic(path, table)
    entry = {"name": path.name, "rows": table.num_rows, "sha256": sha256_file(path),
             "attempted": attempted, "rejects": dict(sorted(rejects.items()))}
    write_manifest(_record_path(dataset, shard), entry)  # written last: marks the shard complete
    return entry


def run_job(stage: str, params: dict, shard: int, layout: Layout) -> dict:
    """One stage of one shard (or `all` stages), in the calling process. Returns a summary."""
    p = DataParams.from_dict(params)
    name = shard_name(shard)
    t0 = time.perf_counter()
    if stage == "tasks":
        tasks = tasks_for_shard(p, shard)
        save_tasks(layout.tasks / name.replace(".parquet", ".json"), tasks)
        return {"shard": shard, "rows": len(tasks), "seconds": time.perf_counter() - t0}
    if stage == "all":
        clock = {}
        tick = time.perf_counter()

        def lap(name):
            nonlocal tick
            now = time.perf_counter()
            clock[name], tick = now - tick, now

        tasks = tasks_for_shard(p, shard)
        lap("tasks")
        paths = plan_shard(p, shard, tasks)
        lap("plan")
        timed = time_shard(p, shard, tasks, paths)
        lap("time")
        table, rejects = label_shard(p, shard, tasks, timed)
        lap("label")
        entry = _write_dataset_shard(layout.dataset, shard, table, rejects, len(p.shard_tasks(shard)))
        lap("write")
        return {"shard": shard, "rows": entry["rows"], "seconds": time.perf_counter() - t0, "stages": clock}
    tasks = load_tasks(layout.tasks / name.replace(".parquet", ".json"))
    if stage == "plan":
        table = plan_shard(p, shard, tasks)
        write_table_atomic(layout.paths / name, table)
    elif stage == "time":
        table = time_shard(p, shard, tasks, pq.read_table(layout.paths / name))
        write_table_atomic(layout.timed / name, table)
    elif stage == "label":
        table, rejects = label_shard(p, shard, tasks, pq.read_table(layout.timed / name))
        _write_dataset_shard(layout.dataset, shard, table, rejects, len(p.shard_tasks(shard)))
    else:
        raise DataGenError(f"unknown stage {stage!r}; one of {STAGES + ('all',)}")
    return {"shard": shard, "rows": table.num_rows, "seconds": time.perf_counter() - t0}


def _run_job_star(args):
    return run_job(*args)


def map_shards(stage: str, p: DataParams, shards: list[int], layout: Layout, progress: bool = True) -> list[dict]:
    """Run `stage` on each shard with the configured executor, one fresh process per shard job."""
    from tqdm import tqdm

    jobs = [(stage, asdict(p), s, layout) for s in shards]
    bar = tqdm(total=len(jobs), desc=f"{stage} shards", unit="shard", disable=not progress)
    results = []
    if not jobs:
        bar.close()
        return results
    if p.executor == "ray":
        results = _map_ray(jobs, p, bar)
    elif p.workers == 1 and stage == "tasks":
        for job in jobs:
            results.append(run_job(*job))
            bar.update()
    else:
        ctx = mp.get_context("spawn")
        with ctx.Pool(min(p.workers, len(jobs)), maxtasksperchild=1) as pool:
            for res in pool.imap_unordered(_run_job_star, jobs):
                results.append(res)
                bar.update()
                bar.set_postfix(rows=sum(r["rows"] for r in results))
    bar.close()
    return sorted(results, key=lambda r: r["shard"])


def _map_ray(jobs, p: DataParams, bar) -> list[dict]:
    import ray

    try:
        if not ray.is_initialized():
            if p.ray_address:
                ray.init(address=p.ray_address, log_to_driver=False, include_dashboard=False)
            else:
                ray.init(num_cpus=p.workers, log_to_driver=False, include_dashboard=False)
    except Exception as exc:  # ray raises ConnectionError, RuntimeError, ValueError... for bad addresses
        raise DataGenError(f"cannot connect to Ray at {p.ray_address or 'a new local instance'}: {exc}") from None
    remote = ray.remote(num_cpus=1, max_calls=1)(run_job)
    pending = [remote.remote(*job) for job in jobs]
    results = []
    while pending:
        done, pending = ray.wait(pending, num_returns=1)
        results.extend(ray.get(done))
        bar.update(len(done))
    return results


# ---------------------------------------------------------------- dataset manifest, card, histogram

def library_versions() -> dict:
    from importlib.metadata import PackageNotFoundError, version

    out = {}
    for dist in ("pin", "example-robot-data", "ompl", "toppra", "pyarrow", "numpy", "coal"):
        try:
            out[dist] = version(dist)
        except PackageNotFoundError:
            pass
    return out


def finalize_dataset(p: DataParams, dataset: Path, report_dir: Path | None = None) -> dict:
    """Aggregate the per-shard records into manifest.json, the dataset card and the label histogram."""
    entries, rejects = [], Counter()
    for shard in range(p.n_shards):
        if not shard_is_complete(dataset, shard):
            raise DataGenError(f"{dataset / shard_name(shard)}: missing or does not match its record; re-run to regenerate")
        entry = json.loads(_record_path(dataset, shard).read_text())
        entries.append({k: entry[k] for k in ("name", "rows", "sha256", "attempted")})
        rejects.update(entry["rejects"])
    labels = np.concatenate([pq.read_table(dataset / e["name"], columns=["max_payload_kg"])
                             .column("max_payload_kg").to_numpy() for e in entries]) if entries else np.zeros(0)
    edges = np.arange(0, 19 + 1, 1.0)
    hist, _ = np.histogram(np.clip(labels, 0, 18.999), bins=edges)
    rows = int(sum(e["rows"] for e in entries))
    manifest = {
        "format": "supernominal-dataset/1", "method": DATASET_METHOD, "params": asdict(p),
        "rows": rows, "attempted": int(sum(e["attempted"] for e in entries)),
        "rejects": dict(sorted(rejects.items())), "shards": entries,
        "label_kg": {"p5": _pct(labels, 5), "p50": _pct(labels, 50), "p95": _pct(labels, 95),
                     "min": _pct(labels, 0), "max": _pct(labels, 100)},
        "label_histogram": {"edges_kg": edges.tolist(), "counts": hist.tolist()},
        "versions": library_versions(),
    }
    write_manifest(dataset / "manifest.json", manifest)
    from pipeline.core.tasks import write_atomic

    write_atomic(dataset / "README.md", dataset_card(manifest).encode())
    if report_dir is not None:
        plot_label_histogram(labels, report_dir / "label_histogram.png", manifest)
        write_manifest(report_dir / "datagen.json", {k: manifest[k] for k in ("rows", "attempted", "rejects", "label_kg")})
    return manifest


def _pct(x: np.ndarray, q: float) -> float | None:
    return round(float(np.percentile(x, q)), 4) if len(x) else None


def dataset_card(m: dict) -> str:
    lines = [
        "# panda-tabletop: payload-labelled Panda trajectories", "",
        "Generated by `supernominal` (OMPL RRTConnect -> TOPP-RA with payload torque -> exact labels).",
        "Every row is valid under SPEC section 6 at its label `max_payload_kg` (the exact maximum",
        "supported payload, SPEC section 2). This card is regenerated with the data; do not edit.", "",
        f"- rows: {m['rows']} valid of {m['attempted']} attempted, in {len(m['shards'])} shards",
        f"- label (kg): p5 {m['label_kg']['p5']}, p50 {m['label_kg']['p50']}, p95 {m['label_kg']['p95']}, "
        f"max {m['label_kg']['max']}", "", "## Rejected attempts", "",
    ]
    lines += [f"- {k}: {v}" for k, v in m["rejects"].items()] or ["- none"]
    lines += ["", "## Label histogram (1 kg bins)", "", "| kg | rows |", "|---|---|"]
    lines += [f"| {int(e)}-{int(e) + 1} | {c} |" for e, c in zip(m["label_histogram"]["edges_kg"], m["label_histogram"]["counts"])]
    lines += ["", "## Parameters", "", "```json", json.dumps(m["params"], indent=1), "```", "",
              "## Library versions", ""]
    lines += [f"- {k} {v}" for k, v in m["versions"].items()]
    lines += ["", "## Columns", "",
              "SPEC section 5 (`task_id`, `method`, `payload_kg` = target payload of the timing, `success`,",
              "`failure`, `plan_time_s`, `t`, `q`, `qd`, `qdd`, `max_payload_kg`) plus `start`, `goal`,",
              "`obstacles` (JSON list of boxes, the table first), `target_payload_kg`, `limit_scale`, `seed`,",
              "`shard`, `planner`, `planner_iterations`, `planner_max_iterations`, `clearance_m`.", ""]
    return "\n".join(lines)


def plot_label_histogram(labels: np.ndarray, out: Path, manifest: dict) -> None:
    import io as _io

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from pipeline.core.tasks import write_atomic

    fig, ax = plt.subplots(figsize=(6, 3.2), dpi=120)
    ax.hist(labels, bins=np.arange(0, 19.5, 0.5), color="#3b75af", edgecolor="white")
    ax.axvline(3.0, color="k", ls="--", lw=1, label="nominal 3 kg")
    ax.set_xlabel("maximum supported payload (kg)")
    ax.set_ylabel("trajectories")
    ax.set_title(f"{manifest['rows']} valid trajectories, p50 {manifest['label_kg']['p50']} kg")
    ax.legend()
    fig.tight_layout()
    buf = _io.BytesIO()
    fig.savefig(buf, format="png")
    plt.close(fig)
    write_atomic(out, buf.getvalue())


def generate(p: DataParams, out: Path, report_dir: Path | None = None, progress: bool = True) -> dict:
    """`supernominal datagen`: every stage per shard, resumable; returns the manifest."""
    out.mkdir(parents=True, exist_ok=True)
    todo = [s for s in range(p.n_shards) if not shard_is_complete(out, s)]
    map_shards("all", p, todo, Layout(dataset=out), progress)
    return finalize_dataset(p, out, report_dir)
