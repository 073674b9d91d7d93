"""The data stages end to end: tasks -> plan -> time -> label, shard by shard.

Every shard is a pure function of (params, shard index): its tasks, OMPL seed, payload targets and
limit scales derive from the seed and the shard/task index only, so shards can run in any order, in
any process (local pool or Ray), and a killed run resumes by regenerating just the shards that are
missing or do not match their checksum record. Each shard job runs in a fresh process (OMPL's
generator can be seeded once per process).
"""

from __future__ import annotations

import hashlib
import json
import logging
import multiprocessing as mp
import os
import re
import socket
import subprocess
import sys
import time
from collections import Counter
from contextlib import contextmanager
from dataclasses import asdict, astuple, dataclass
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from pipeline.core.tasks import Task, load_tasks, save_tasks, write_atomic
from pipeline.shards import (MATRIX, TRAJECTORY_FIELDS, VECTOR, read_matrix, rows_to_table, shard_name,
                             table_to_parquet, verify_shard, write_manifest, write_table_atomic)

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
            _split_address(self.ray_address)  # raises on a malformed address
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


SHARD_FORMAT = "supernominal-shard/1"


def _split_address(address: str) -> tuple[str, str | None, int | None]:
    """('auto'|'local'|'gcs'|'client', host, port) of a Ray address; DataGenError if malformed."""
    if not isinstance(address, str) or not address.strip():
        raise DataGenError(f"params data: ray_address (--address) must be auto, HOST:PORT or ray://HOST:PORT, "
                           f"got {address!r}")
    address = address.strip()
    if address in ("auto", "local"):
        return address, None, None
    kind, rest = ("client", address[len("ray://"):]) if address.startswith("ray://") else ("gcs", address)
    host, sep, port = rest.rpartition(":")
    host = host.strip("[]")
    if not sep or not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise DataGenError(f"params data: ray_address (--address) {address!r} is not auto, HOST:PORT or "
                           "ray://HOST:PORT (the head node's GCS port is 6379 by default)")
    return kind, host, int(port)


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


# ---------------------------------------------------------------- shard jobs and executors

@dataclass(frozen=True)
class Layout:
    """Where each stage writes. The DVC stages use all four folders; `datagen` only `dataset`."""

    tasks: Path = Path("data/tasks")
    paths: Path = Path("data/paths")
    timed: Path = Path("data/timed")
    dataset: Path = Path("datasets/panda-tabletop")

    def resolved(self) -> "Layout":
        return Layout(*(Path(x).resolve() for x in astuple(self)))


_SHARD_FILE = re.compile(r"^shard-(\d{5,})\.(parquet|json)$")


def _record_path(dataset: Path, shard: int) -> Path:
    return Path(dataset) / (shard_name(shard).replace(".parquet", ".json"))


def shard_problem(dataset: Path, shard: int, p: DataParams | None = None) -> str:
    """'' if shard `shard` in `dataset` is complete: its record exists, names it, matches the file's
    sha256 and row count and (given `p`) was generated with the same content parameters."""
    rec = _record_path(dataset, shard)
    if not rec.exists():
        return "no record"
    try:
        entry = json.loads(rec.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        return f"unreadable record ({exc})"
    if not isinstance(entry, dict) or entry.get("name") != shard_name(shard):
        return "record does not name this shard"
    if p is not None and entry.get("job") != p.shard_job(shard):
        return "generated with other parameters"
    return verify_shard(Path(dataset) / entry["name"], entry)


def shard_is_complete(dataset: Path, shard: int, p: DataParams | None = None) -> bool:
    return shard_problem(dataset, shard, p) == ""


def _write_dataset_shard(dataset: Path, shard: int, parquet: bytes, rows: int, rejects: Counter | dict,
                         attempted: int, job: dict) -> dict:
    path = Path(dataset) / shard_name(shard)
    write_atomic(path, parquet)
    entry = {"name": path.name, "rows": rows, "sha256": hashlib.sha256(parquet).hexdigest(),
             "attempted": attempted, "rejects": dict(sorted(dict(rejects).items())), "job": job}
    write_manifest(_record_path(dataset, shard), entry)  # written last: marks the shard complete
    return entry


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
        res = compute_shard(params, shard)
        tick = time.perf_counter()
        _write_dataset_shard(layout.dataset, shard, res.pop("parquet"), res["rows"], res["rejects"],
                             res["attempted"], res["job"])
        res["stages"]["write"] = time.perf_counter() - tick
        res["seconds"] = time.perf_counter() - t0
        return res
    if stage not in STAGES:
        raise DataGenError(f"unknown stage {stage!r}; one of {STAGES + ('all',)}")
    tasks = load_tasks(layout.tasks / name.replace(".parquet", ".json"))
    if stage == "plan":
        table = plan_shard(p, shard, tasks)
        write_table_atomic(layout.paths / name, table)
    elif stage == "time":
        table = time_shard(p, shard, tasks, pq.read_table(layout.paths / name))
        write_table_atomic(layout.timed / name, table)
    else:
        table, rejects = label_shard(p, shard, tasks, pq.read_table(layout.timed / name))
        _write_dataset_shard(layout.dataset, shard, table_to_parquet(table), table.num_rows, rejects,
                             len(p.shard_tasks(shard)), p.shard_job(shard))
    return {"shard": shard, "rows": table.num_rows, "seconds": time.perf_counter() - t0}


def _call_star(args):
    fn, rest = args[0], args[1:]
    return fn(*rest)


def _execute(fn, jobs: list[tuple], p: DataParams, on_result, desc: str, progress: bool) -> None:
    """fn(*job) for every job, one fresh process per job (OMPL is seeded once per process), with the
    configured executor; `on_result` runs in this process on each result as it arrives."""
    from tqdm import tqdm

    if not jobs:
        return
    bar = tqdm(total=len(jobs), desc=desc, unit="shard", disable=not progress)
    rows, results = 0, None
    try:
        if p.executor == "ray":
            results = _ray_results(fn, jobs, p)
        elif p.workers == 1 and fn is run_job and jobs[0][0] == "tasks":
            results = (fn(*job) for job in jobs)  # task sampling needs no fresh process
        else:
            results = _pool_results(fn, jobs, p.workers)
        for res in results:
            on_result(res)
            rows += res["rows"]
            bar.update()
            bar.set_postfix(rows=rows)
    finally:
        if hasattr(results, "close"):
            results.close()  # stops the pool / cancels the Ray tasks still pending
        bar.close()


def _pool_results(fn, jobs, workers: int):
    """Spawned processes, each retired after one job (maxtasksperchild=1); results as they finish."""
    with mp.get_context("spawn").Pool(min(workers, len(jobs)), maxtasksperchild=1) as pool:
        yield from pool.imap_unordered(_call_star, [(fn, *job) for job in jobs])


def map_shards(stage: str, p: DataParams, shards: list[int], layout: Layout, progress: bool = True) -> list[dict]:
    """Run `stage` on each shard with the configured executor, one fresh process per shard job.
    The shard jobs write their own outputs (the DVC stages); with Ray the folders must be shared."""
    if p.executor == "ray":
        layout = layout.resolved()  # Ray workers do not start in this process's working directory
    results = []
    with _executor_session(p):
        _execute(run_job, [(stage, asdict(p), s, layout) for s in shards], p, results.append,
                 f"{stage} shards", progress)
    return sorted(results, key=lambda r: r["shard"])


# ---------------------------------------------------------------- Ray

@contextmanager
def _executor_session(p: DataParams):
    """Connects to (or starts) Ray for the ray executor, before anything is written; shuts down
    what it started. A no-op for the local executor."""
    if p.executor != "ray":
        yield
        return
    try:
        import ray
    except ImportError:
        raise DataGenError("executor 'ray' needs the ray package: pip install 'ray>=2.30'") from None
    if ray.is_initialized():  # the caller's Ray (a benchmark, a notebook): use it, leave it running
        yield
        return
    saved = {k: os.environ.get(k) for k in ("RAY_AUTH_MODE", "RAY_USAGE_STATS_ENABLED")}
    os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")  # ray.init sets RAY_AUTH_MODE for a local instance
    try:
        if p.ray_address in (None, "local"):
            kwargs = dict(address="local", num_cpus=p.workers, include_dashboard=False,
                          object_store_memory=RAY_LOCAL_OBJECT_STORE_BYTES)
            where = f"a new local Ray instance ({p.workers} CPUs)"
        else:
            address = _check_ray_address(p.ray_address)
            # ship this package to the workers: they run the driver's code, not whatever they have installed
            kwargs = dict(address=address, runtime_env={"py_modules": [str(Path(__file__).resolve().parent)],
                                                        "excludes": ["__pycache__", "*.pyc"]})
            where = f"the Ray cluster at {address}"
        try:
            ray.init(log_to_driver=False, logging_level=logging.WARNING, **kwargs)
        except Exception as exc:  # ConnectionError, RuntimeError (version mismatch), ValueError...
            raise DataGenError(f"cannot connect to {where}: {_first_line(exc)}") from None
        try:
            yield
        finally:
            ray.shutdown()
    finally:
        _restore_env(saved)


def _restore_env(saved: dict) -> None:
    for k, v in saved.items():
        if v is None:
            os.environ.pop(k, None)
        else:
            os.environ[k] = v


RAY_LOCAL_OBJECT_STORE_BYTES = 256 * 2**20  # shards are ~1 MB each; the default (30% of RAM) is far more


def _first_line(exc: BaseException) -> str:
    text = str(exc).strip() or type(exc).__name__
    return text.splitlines()[0]


_GCS_PROBE = """
import sys
try:
    import ray._raylet
    if sys.argv[2] == "auto":  # as ray.init does for auto: use a local token if there is one
        try:
            from ray._private.authentication.authentication_token_setup import (
                maybe_enable_token_auth_if_token_available)
            maybe_enable_token_auth_if_token_available(warn_if_disabled=False)
        except Exception:
            pass
    ray._raylet.GcsClient(address=sys.argv[1])
except Exception as exc:
    sys.exit(3 if "Authentication" in type(exc).__name__ else 1)
"""


def _check_ray_address(address: str, timeout_s: float = 5.0) -> str:
    """The address to give ray.init, after checking, within seconds, that a Ray head answers there:
    ray.init itself retries an unreachable or non-Ray address for minutes."""
    kind, host, port = _split_address(address)
    auto = kind == "auto"
    if auto:
        try:
            from ray._private.services import canonicalize_bootstrap_address
        except ImportError:  # private API moved: let ray.init look for itself
            return address
        try:
            found = canonicalize_bootstrap_address("auto")
        except ConnectionError:
            found = None
        except Exception:
            return address
        if found is None:
            raise DataGenError("--address auto: no running Ray cluster found on this machine (RAY_ADDRESS unset, "
                               "none started by `ray start`); start one with `ray start --head`, or pass HOST:6379")
        kind, host, port = _split_address(found)
    elif kind == "gcs":
        try:  # ray.init maps 127.0.0.1/localhost to this node's address: probe what it will use
            from ray._private.services import resolve_ip_for_localhost

            host = resolve_ip_for_localhost(host)
        except Exception:
            pass
    try:
        with socket.create_connection((host, port), timeout=timeout_s):
            pass
    except socket.gaierror as exc:
        raise DataGenError(f"cannot reach Ray at {address}: unknown host {host!r} ({exc.strerror})") from None
    except (socket.timeout, TimeoutError):
        raise DataGenError(f"cannot reach Ray at {address}: no answer from {host}:{port} within {timeout_s:g} s "
                           "(is the head node up, `ray start --head`, and the port open?)") from None
    except OSError as exc:
        raise DataGenError(f"cannot reach Ray at {address}: {host}:{port}: {exc.strerror or exc} "
                           "(is `ray start --head` running there?)") from None
    if kind == "client":
        return address
    target = f"[{host}]:{port}" if ":" in host else f"{host}:{port}"
    env = dict(os.environ, RAY_py_gcs_connect_timeout_s=str(int(timeout_s)),
               RAY_gcs_rpc_server_connect_timeout_s=str(int(timeout_s)))
    try:  # in a subprocess: the GCS client's timeouts are read from the environment once per process
        rc = subprocess.run([sys.executable, "-c", _GCS_PROBE, target, "auto" if auto else kind], env=env, capture_output=True,
                            timeout=6 * timeout_s + 30).returncode
    except subprocess.TimeoutExpired:
        rc = 1
    if rc == 3:
        raise DataGenError(f"cannot connect to Ray at {address}: the cluster requires token authentication; "
                           "export RAY_AUTH_MODE=token with the cluster's token in ~/.ray/auth_token (or "
                           "RAY_AUTH_TOKEN / RAY_AUTH_TOKEN_PATH), as on every node (see docs/sharing.md)")
    if rc != 0:
        raise DataGenError(f"cannot connect to Ray at {address}: {host}:{port} accepts connections but no Ray "
                           "GCS answers there (wrong port? the head's GCS port is 6379 by default)")
    return "auto" if auto else target  # auto: ray.init then also picks up the local token


def _ray_results(fn, jobs, p: DataParams):
    """Each job is one Ray task in a worker process of its own (max_calls=1); results as they finish."""
    import ray

    remote = ray.remote(num_cpus=1, max_calls=1, max_retries=2)(fn)
    pending = [remote.remote(*job) for job in jobs]
    try:
        while pending:
            done, pending = ray.wait(pending, num_returns=1)
            try:
                res = ray.get(done[0])
            except ray.exceptions.RayError as exc:
                cause = getattr(exc, "cause", None)
                what = _first_line(cause) if isinstance(cause, BaseException) else _first_line(exc)
                raise DataGenError(f"a shard job failed on Ray: {what}") from None
            yield res
    finally:
        for ref in pending:
            try:
                ray.cancel(ref, force=True)
            except Exception:
                pass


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
        problem = shard_problem(dataset, shard, p)
        if problem:
            raise DataGenError(f"{dataset / shard_name(shard)}: {problem}; re-run to regenerate it")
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


def _dir_lock(out: Path):
    """An exclusive flock on the folder itself (no lock file in the dataset): one writer at a time.
    The kernel drops it when the process dies, so a SIGKILLed run never leaves it held."""
    fd = os.open(out, os.O_RDONLY)
    try:
        import fcntl

        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except ImportError:  # no fcntl (Windows): no lock
        pass
    except OSError:
        os.close(fd)
        raise DataGenError(f"{out}: another `supernominal datagen` is writing to this folder") from None
    return fd


def _remove_temp_files(out: Path) -> list[str]:
    """write_atomic's temporary files that a killed run left (`.shard-*.tmp`, manifest, card)."""
    removed = []
    for f in out.iterdir():
        if f.name.startswith((".shard-", ".manifest.json.", ".README.md.")) and f.name.endswith(".tmp") and f.is_file():
            f.unlink()
            removed.append(f.name)
    return removed


def foreign_shards(out: Path, p: DataParams) -> list[str]:
    """Shards in `out` that another parameter set made: records whose parameters differ (other than
    the task range of a last shard when --n changes), and shards beyond this run's shard count.
    `generate` refuses to overwrite or delete them."""
    found = []
    want = {k: v for k, v in p.shard_job(0).items() if k not in ("shard", "tasks")}
    for f in sorted(out.iterdir()):
        m = _SHARD_FILE.match(f.name)
        if m is None:
            continue
        index = int(m.group(1))
        if index >= p.n_shards:
            found.append(f"{f.name} (beyond the {p.n_shards} shards of --n {p.n_tasks})")
        elif m.group(2) == "json":
            try:
                job = json.loads(f.read_text()).get("job")
            except (OSError, UnicodeDecodeError, json.JSONDecodeError, AttributeError):
                continue  # unreadable: an incomplete shard of this run, regenerated
            if not isinstance(job, dict):
                continue  # a record without parameters (older format): regenerated
            diff = sorted(k for k in want if job.get(k) != want[k])
            if diff:
                found.append(f"{f.name} (" + ", ".join(f"{k} {job.get(k)!r} != {want[k]!r}" for k in diff) + ")")
    return found


def adopt_legacy_records(out: Path, p: DataParams) -> int:
    """Shard records written before records carried their parameters ("job") are adopted, not
    regenerated, when the folder's manifest.json says they were made with these parameters and
    they verify; the record is rewritten with its job. Returns how many were adopted."""
    try:
        old = DataParams.from_dict(json.loads((out / "manifest.json").read_text())["params"])
    except (OSError, UnicodeDecodeError, ValueError, KeyError, TypeError, DataGenError):
        return 0
    adopted = 0
    for shard in range(min(p.n_shards, old.n_shards)):
        rec = _record_path(out, shard)
        try:
            entry = json.loads(rec.read_text())
        except (OSError, UnicodeDecodeError, ValueError):
            continue
        if not isinstance(entry, dict) or "job" in entry or entry.get("name") != shard_name(shard):
            continue
        if old.shard_job(shard) != p.shard_job(shard) or verify_shard(out / entry["name"], entry):
            continue
        write_manifest(rec, dict(entry, job=p.shard_job(shard)))
        adopted += 1
    return adopted


def _refuse_foreign(out: Path, p: DataParams) -> None:
    foreign = foreign_shards(out, p)
    if foreign:
        raise DataGenError(f"{out} holds shards of another run: {'; '.join(foreign[:4])}"
                           + (f" and {len(foreign) - 4} more" if len(foreign) > 4 else "")
                           + "; use another --out, or delete them to regenerate")


def generate(p: DataParams, out: Path, report_dir: Path | None = None, progress: bool = True) -> dict:
    """`supernominal datagen`: every stage per shard, resumable; returns the manifest.

    Shards whose record matches (sha256, row count, parameters) are kept; the others are generated
    again, bit for bit the same data (timing columns aside). Shards of other parameters (another
    seed, shard size..., or beyond --n) are never overwritten: the run stops and names them.
    The workers only compute: this process writes each shard (temporary file + rename) and then
    its record, so a kill at any moment leaves complete shards, ignorable temporary files, or
    nothing more; manifest.json and README.md are removed while shards are missing and written
    again once all are complete. Bad parameters, a bad --out or an unreachable Ray fail before
    anything is written."""
    p.check()
    out = Path(out).absolute()
    if out.exists() and not out.is_dir():
        raise DataGenError(f"--out {out}: exists and is not a folder")
    if out.is_dir():
        _refuse_foreign(out, p)  # before Ray starts; checked again under the lock
    with _executor_session(p):
        out.mkdir(parents=True, exist_ok=True)
        lock = _dir_lock(out)
        try:
            _refuse_foreign(out, p)
            removed = _remove_temp_files(out)
            adopt_legacy_records(out, p)
            todo = [s for s in range(p.n_shards) if not shard_is_complete(out, s, p)]
            if todo:
                for name in ("manifest.json", "README.md"):  # stale until every shard is complete again
                    (out / name).unlink(missing_ok=True)
            if progress and (removed or todo):
                print(f"datagen: {p.n_shards - len(todo)} of {p.n_shards} shards complete in {out}, "
                      f"{len(todo)} to generate" + (f"; removed {len(removed)} leftover file(s)" if removed else ""),
                      file=sys.stderr)

            def write(res):
                _write_dataset_shard(out, res["shard"], res["parquet"], res["rows"], res["rejects"],
                                     res["attempted"], res["job"])

            _execute(compute_shard, [(asdict(p), s) for s in todo], p, write, "all shards", progress)
            return finalize_dataset(p, out, report_dir)
        finally:
            os.close(lock)
