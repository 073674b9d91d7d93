"""The data stages of one shard: DataParams, then tasks -> plan -> time -> label.

Every shard is a pure function of (params, shard index): its tasks, OMPL seed, payload targets and
limit scales derive from the seed and the shard/task index only, so shards can run in any order, in
any process (local pool or Ray). `plan_shard` seeds OMPL's process-wide generator, so a shard that
is planned runs in a fresh process (pipeline.data.executor does that).
"""

from __future__ import annotations

import json
import time
from collections import Counter
from dataclasses import asdict, dataclass

import numpy as np
import pyarrow as pa

from pipeline.core.tasks import Task
from pipeline.data.executor import ExecutorConfig, ExecutorError, split_address
from pipeline.shards import MATRIX, TRAJECTORY_FIELDS, VECTOR, read_matrix, rows_to_table, table_to_parquet

DATASET_METHOD = "ompl-rrtconnect+toppra-torque"
STAGES = ("tasks", "plan", "time", "label")


class DataGenError(RuntimeError):
    """A bad parameter or input for data generation; the message names it."""


# the type each params.yaml `data` key must have (bool is refused where a number is expected)
_FIELD_TYPES = {"seed": int, "n_tasks": int, "shard_size": int, "samples": int, "workers": int,
                "executor": str, "ray_address": (str, type(None)), "limit_scale_min": float,
                "limit_scale_max": float, "clearance_m": float, "max_iterations": int,
                "simplify_iterations": int, "gridpoints": int, "families": str}
# the CLI flag that sets a key, named in messages
_FLAGS = {"n_tasks": "--n", "seed": "--seed", "executor": "--executor", "ray_address": "--address",
          "workers": "--workers"}
# keys that do not change what a shard contains (only where and how fast it is computed)
_RUN_ONLY = ("n_tasks", "workers", "executor", "ray_address")


def _key(name: str) -> str:
    flag = _FLAGS.get(name)
    return f"{name} ({flag})" if flag else name


def _type_name(t) -> str:
    if isinstance(t, tuple):
        return " or ".join("null" if x is type(None) else x.__name__ for x in t)
    return {int: "an integer", float: "a number", str: "a string"}.get(t, t.__name__)


@dataclass(frozen=True)
class DataParams:
    """params.yaml `data`: what the data stages compute, and where (`workers`, `executor`,
    `ray_address` only decide where and how fast: the same shards either way)."""

    seed: int = 0  # every task, OMPL seed, payload target and limit scale derives from it
    n_tasks: int = 2000  # tasks attempted; each gives at most one trajectory
    shard_size: int = 250  # tasks per shard (one job, in a fresh process)
    samples: int = 64  # N samples per trajectory, uniform in time
    workers: int = 2  # processes of the local pool, or CPUs of a new local Ray
    executor: str = "local"  # local | ray
    ray_address: str | None = None  # None: a new local Ray; auto, HOST:PORT or ray://HOST:PORT
    limit_scale_min: float = 0.7  # per-trajectory fraction of qd/qdd/tau limits used by TOPP-RA
    limit_scale_max: float = 1.0
    clearance_m: float = 0.01  # obstacles inflated for planning only (validation uses the exact scene)
    max_iterations: int = 20_000  # RRTConnect iteration budget (deterministic, not wall-clock)
    simplify_iterations: int = 20
    gridpoints: int = 60  # TOPP-RA grid
    families: str = "tabletop"  # scene families of the tasks and their weights: "tabletop" or
    # "tabletop:0.3,shelf:0.3,..." (pipeline.task_sampler.parse_family_mix)

    @classmethod
    def from_dict(cls, raw: dict) -> "DataParams":
        if not isinstance(raw, dict):
            raise DataGenError(f"params data: must be a mapping, got {type(raw).__name__}")
        known = {f for f in cls.__dataclass_fields__}
        unknown = sorted(set(raw) - known, key=str)
        if unknown:
            raise DataGenError(f"params data: unknown key(s) {unknown}; known: {sorted(known)}")
        clean = {}
        for key, val in raw.items():
            want = _FIELD_TYPES[key]
            ok = isinstance(val, want) and not isinstance(val, bool)
            if want is float and isinstance(val, int) and not isinstance(val, bool):
                val, ok = float(val), True
            if not ok:
                raise DataGenError(f"params data: {_key(key)} must be {_type_name(want)}, "
                                   f"got {type(val).__name__} {val!r}")
            if want is float and not np.isfinite(val):
                raise DataGenError(f"params data: {_key(key)} must be finite, got {val!r}")
            clean[key] = val
        p = cls(**clean)
        p.check()
        return p

    def check(self) -> None:
        for key, low in (("n_tasks", 1), ("shard_size", 1), ("samples", 2), ("workers", 1), ("seed", 0),
                         ("max_iterations", 1), ("simplify_iterations", 0), ("gridpoints", 2)):
            val = getattr(self, key)
            if not isinstance(val, int) or isinstance(val, bool) or val < low:
                raise DataGenError(f"params data: {_key(key)} must be an integer >= {low}, got {val!r}")
        if not 0 < self.limit_scale_min <= self.limit_scale_max <= 1.0:
            raise DataGenError("params data: need 0 < limit_scale_min <= limit_scale_max <= 1, got "
                               f"{self.limit_scale_min!r}, {self.limit_scale_max!r}")
        if self.executor not in ("local", "ray"):
            raise DataGenError(f"params data: executor (--executor) must be 'local' or 'ray', got {self.executor!r}")
        if not self.clearance_m >= 0:
            raise DataGenError(f"params data: clearance_m must be >= 0, got {self.clearance_m}")
        if self.ray_address is not None:
            if self.executor != "ray":
                raise DataGenError(f"params data: ray_address (--address) {self.ray_address!r} is set but the "
                                   "executor is 'local'; pass --executor ray (or drop the address)")
            try:
                split_address(self.ray_address, "params data: ray_address (--address)")
            except ExecutorError as exc:
                raise DataGenError(str(exc)) from None
        from pipeline.task_sampler import parse_family_mix

        try:
            parse_family_mix(self.families)
        except ValueError as exc:
            raise DataGenError(f"params data: families: {exc}") from None

    @property
    def n_shards(self) -> int:
        return -(-self.n_tasks // self.shard_size)

    def shard_tasks(self, shard: int) -> range:
        return range(shard * self.shard_size, min(self.n_tasks, (shard + 1) * self.shard_size))

    def shard_job(self, shard: int) -> dict:
        """Everything a shard's content depends on; stored in its record, compared on resume."""
        job = {k: v for k, v in asdict(self).items() if k not in _RUN_ONLY}
        if job["families"] == "tabletop":  # the only family before there were others: records stay comparable
            del job["families"]
        r = self.shard_tasks(shard)
        job.update(format=SHARD_FORMAT, method=DATASET_METHOD, shard=shard, tasks=[r.start, r.stop])
        return job

    def executor_config(self, fresh_process: bool = True) -> ExecutorConfig:
        """Where the shard jobs run (pipeline.data.executor)."""
        return ExecutorConfig(kind=self.executor, workers=self.workers, ray_address=self.ray_address,
                              fresh_process=fresh_process)


SHARD_FORMAT = "supernominal-shard/1"


# ---------------------------------------------------------------- stage functions (one shard each)

def tasks_for_shard(p: DataParams, shard: int) -> list[Task]:
    from pipeline.task_sampler import choose_family, parse_family_mix, sample_task

    mix = parse_family_mix(p.families)
    out = []
    for k in p.shard_tasks(shard):
        family = choose_family(mix, np.random.default_rng([p.seed, 1, k]))
        task = sample_task(f"d{p.seed}-{k:06d}", np.random.default_rng([p.seed, 0, k]), family=family)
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
    from pipeline.core.dynamics import PayloadDynamics, static_capacity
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
            cap = static_capacity(np.vstack([task.start, task.goal]), dyn)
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


def compute_shard(params: dict, shard: int) -> dict:
    """Every stage of one shard in the calling process, writing nothing: returns the shard's
    Parquet bytes with its row count, rejects and per-stage seconds (the driver writes them)."""
    p = DataParams.from_dict(params)
    t0 = tick = time.perf_counter()
    clock = {}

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
    parquet = table_to_parquet(table)
    lap("serialize")
    return {"shard": shard, "rows": table.num_rows, "parquet": parquet, "rejects": dict(rejects),
            "attempted": len(p.shard_tasks(shard)), "job": p.shard_job(shard),
            "seconds": time.perf_counter() - t0, "stages": clock}
