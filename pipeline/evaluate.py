"""Stage `evaluate`: every method on a fixed benchmark, the encoding sweep, workspace accessibility,
metrics (DVC), plots and the report page.

The benchmark plans the methods side by side: each job, in a fresh worker process (OMPL is seeded
once per process), takes `chunk_tasks` consecutive tasks and plans them with every method in turn on
one task before the next (`pipeline.planners.plan_side_by_side`), so that the machine's drift in
speed falls on all methods alike and their plan times compare. The encoding sweep and the workspace
report success only: there each job is one method on all tasks. SPEC section 5 rows; one Parquet
table per method is written (zstd).
"""

from __future__ import annotations

import json
import time
from dataclasses import asdict, dataclass, field
from functools import lru_cache
from pathlib import Path

import numpy as np

from pipeline.core.clearance import DEFAULT_CLEARANCE_M
from pipeline.core.tasks import Task, load_tasks, save_tasks, write_atomic

PAPER = {  # figures quoted in the paper's text
    "ddim_plan_time_s": 0.01,
    "workspace_at_3x_nominal": 0.676,
}


@dataclass
class EvalParams:
    out: str = "reports/eval-quick"
    metrics: str = "reports/metrics-quick.json"  # DVC metrics: success rates and times per method and payload
    seed: int = 2025
    n_tasks: int = 50
    payloads: list = field(default_factory=lambda: [3.0, 6.0, 9.0])
    methods: list = field(default_factory=lambda: [
        "diffusion-ddim/one-hot", "diffusion-ddim/numeric", "diffusion-ddim/less-than",
        "diffusion-ddim/supported-range/less-than", "diffusion-ddim/supported-range/one-hot",
        "diffusion-ddpm/one-hot", "plan-filter", "toppra-torque", "slsqp", "kinodynamic-rrt"])
    reference: str = "diffusion-ddim/one-hot"
    budget_s: float = 2.0
    candidates: int = 8
    workers: int = 2
    chunk_tasks: int = 20  # benchmark tasks per side-by-side job (every method plans them, in turn per task)
    clearance_m: float = DEFAULT_CLEARANCE_M  # every planner keeps this from the obstacles (pipeline.core.clearance)
    models: str = "models"
    sweep_tasks: int = 20
    sweep_payloads: list = field(default_factory=lambda: list(range(0, 19, 2)))
    sweep_encodings: list = field(default_factory=lambda: ["numeric", "one-hot", "less-than",
                                                           "supported-range/less-than", "supported-range/one-hot"])
    workspace_spacing_m: float = 0.1
    workspace_height_m: float = 0.15
    workspace_payloads: list = field(default_factory=lambda: [0.0, 3.0, 6.0, 9.0, 12.0])
    workspace_methods: list = field(default_factory=lambda: ["diffusion-ddim/one-hot", "toppra-torque"])
    record_tasks: int = 5  # MCAP recording of the first tasks of every method
    training_data: str = "data/train-12k"
    resume: bool = False  # read back the per-method tables already in `tables` / `cache` that were planned
    # by the same code, models, settings and tasks (`job_fingerprint`); plan the others
    cache: str = "data/eval-cache/quick"  # trajectory tables of the sweep and the workspace (not committed)
    tables: str = ""  # folder of the per-method trajectory tables and the MCAP recording (a DVC output,
    # never git); "" = `out` itself

    @classmethod
    def from_dict(cls, raw: dict) -> "EvalParams":
        unknown = sorted(set(raw) - set(cls.__dataclass_fields__))
        if unknown:
            raise ValueError(f"params evaluate: unknown key(s) {unknown}")
        p = cls(**raw)
        if (p.n_tasks < 1 or p.budget_s <= 0 or any(m < 0 for m in p.payloads) or not p.clearance_m >= 0
                or p.chunk_tasks < 1):
            raise ValueError("params evaluate: n_tasks >= 1, budget_s > 0, payloads >= 0, clearance_m >= 0 and "
                             "chunk_tasks >= 1 required")
        for spec in p.methods:
            method_variant(spec, p.models)
        return p


DIFFUSION_VARIANTS = ("blind", "random")  # `<spec>@blind`: the scene-blind models/<encoding>.pt (the paper's
# configuration); `<spec>@random`: the default networks with randomly initialized weights (what training adds);
# besides these, `<spec>@<folder>`: the default networks of the folder `<models>/<folder>` (`model_folder`),
# e.g. `@mix-15k` for models/mix-15k/, networks trained on other data
ABLATIONS = {  # `<spec>@<name>`: the default planner with one part of its scene-aware inference changed
    "guided": {"guidance_beta": 0.05},  # the denoising's collision guidance on (off by default)
    "no-avoidance": {"avoid_steps": 0},  # without the refiner's covariant collision avoidance
    "no-escape": {"escape_m": 0.0},  # without its escape moves for wedged ends
    "repair-rounds": {"repair_avoid_rounds": 2},  # a repair that collides avoided and repaired again, twice
}


def split_method(spec: str) -> tuple[str, str]:
    """'diffusion-ddim/supported-range/one-hot' -> ('diffusion-ddim', 'supported-range/one-hot')
    (a diffusion spec's `@variant` suffix is left out: `method_variant`)."""
    if spec.startswith("diffusion-"):
        method, _, enc = spec.split("@")[0].partition("/")
        return method, enc or "one-hot"
    return spec, "one-hot"


def method_variant(spec: str, models: str | Path | None = None) -> str:
    """'' or the `@variant` of a diffusion method spec (DIFFUSION_VARIANTS, ABLATIONS, or with `models` a
    folder of networks inside it, `model_folder`); ValueError for any other."""
    base, sep, variant = spec.partition("@")
    if not sep:
        return ""
    known = list(DIFFUSION_VARIANTS) + list(ABLATIONS)
    if base.startswith("diffusion-") and (variant in known or model_folder(variant, models) is not None):
        return variant
    folders = f" or a folder of networks in {models}" if models is not None else ""
    raise ValueError(f"method {spec!r}: only diffusion methods take a variant, one of {known}{folders}")


def model_folder(variant: str, models: str | Path | None) -> Path | None:
    """`<models>/<variant>` when the variant names a folder of networks there (not a named variant, no
    path separators), else None: `<spec>@<folder>` plans with that folder's default networks."""
    if (models is None or not variant or variant in DIFFUSION_VARIANTS or variant in ABLATIONS
            or variant in (".", "..") or "/" in variant or "\\" in variant):
        return None
    folder = Path(models) / variant
    return folder if folder.is_dir() else None


def file_token(spec: str) -> str:
    return spec.replace("/", "__")


# ------------------------------------------------------------------ jobs

WARMUP_BUDGET_S = 0.5  # each planner's untimed warm-up plan in a side-by-side job (its first task)


def build_planner(spec: str, p: EvalParams, seed: int):
    """The planner of a method spec (`split_method`, `method_variant`) under the evaluation's models,
    budget, candidates and clearance, named by the spec where it has a variant."""
    from pipeline.planners import make_planner

    method, enc = split_method(spec)
    variant = method_variant(spec, p.models)
    ckpt = None
    if method.startswith("diffusion"):
        from pipeline.diffusion.sampling import default_checkpoint

        base = enc.split("/")[0]
        folder = model_folder(variant, p.models) or Path(p.models)
        ckpt = str(folder / f"{base}.pt" if variant == "blind" else default_checkpoint(base, folder))
    planner = make_planner(method, encoding=enc, checkpoint=ckpt, budget_s=p.budget_s, seed=seed,
                           candidates=p.candidates, clearance_m=p.clearance_m, **ABLATIONS.get(variant, {}))
    if variant == "random":
        planner.randomize_weights(p.seed)
    if variant:
        planner.name = spec
    return planner


def _payload_groups(tasks: list[Task], payloads) -> list[tuple[float, list[Task]]]:
    """(payload, tasks at it) in payload order: every task at each payload, or with `payloads` None each
    task at its own (task files whose payloads differ per task)."""
    if payloads is None:
        return [(m, [t for t in tasks if t.payload_kg == m]) for m in sorted({float(t.payload_kg) for t in tasks})]
    return [(float(m), [t.with_payload(m) for t in tasks]) for m in payloads]


def _job(args) -> list[tuple[str, float, list[dict]]]:
    """One method on every task at each payload of the job, in this (fresh) process."""
    spec, payloads, tasks_path, p_dict, job_index = args
    from pipeline.plan import seed_process
    from pipeline.planners import plan_tasks

    p = EvalParams.from_dict(p_dict)
    seed_process(p.seed * 1000 + job_index + 1)
    planner = build_planner(spec, p, p.seed + job_index)
    return [(spec, m, plan_tasks(planner, tasks, progress=False))
            for m, tasks in _payload_groups(load_tasks(tasks_path), payloads)]


def _side_by_side_job(args) -> tuple[int, list[tuple[str, float, list[dict]]]]:
    """Every method of the job on tasks [lo, hi) of the file at each payload, in turn on one task
    before the next, in this (fresh) process: the job's chunk index and (method, payload, rows) per
    method and payload."""
    specs, payloads, tasks_path, p_dict, chunk, (lo, hi) = args
    from pipeline.plan import seed_process
    from pipeline.planners import plan_side_by_side

    p = EvalParams.from_dict(p_dict)
    seed_process(p.seed * 1000 + chunk + 1)
    planners = {spec: build_planner(spec, p, p.seed + 100 * chunk + i) for i, spec in enumerate(specs)}
    groups = _payload_groups(load_tasks(tasks_path)[lo:hi], payloads)
    rows = plan_side_by_side(planners, [t for _, tasks in groups for t in tasks], warmup=1,
                             warmup_budget_s=WARMUP_BUDGET_S)
    out = []
    for spec in specs:
        start = 0
        for m, tasks in groups:
            out.append((spec, m, rows[spec][start:start + len(tasks)]))
            start += len(tasks)
    return chunk, out


def _job_table(cache_dir: Path, spec: str) -> Path:
    return cache_dir / f"{file_token(spec)}.parquet"


_UNPLANNED_KEYS = ("out", "metrics", "tables", "cache", "resume", "workers", "record_tasks")  # settings that
# change where results go or how many run at once, not what a job plans


@lru_cache(maxsize=8)
def _code_and_models_digest(models: str, folders: tuple[str, ...] = ()) -> str:
    """sha256 over the package's Python sources and the files directly in `models` (names and
    contents), where every checkpoint a job reads lies (`<models>/<name>.pt`), and in each of the
    `folders` inside it that the job's `@<folder>` variants read; other folders inside it are other
    model sets (the quick pipeline writes `models/repro/`) and leave the digest alone."""
    import hashlib

    import pipeline

    package, model_dir = Path(pipeline.__file__).resolve().parent, Path(models)
    h = hashlib.sha256()
    sources = [(package, package.rglob("*.py")), (model_dir, model_dir.glob("*"))]
    sources += [(model_dir, (model_dir / folder).glob("*")) for folder in folders]
    for root, files in sources:
        for f in sorted(f for f in files if f.is_file()):
            h.update(str(f.relative_to(root)).encode() + b"\0" + f.read_bytes() + b"\0")
    return h.hexdigest()


def job_fingerprint(job) -> str:
    """What a job's table depends on: the package's code, the models, the job's method and planning
    settings, its payloads and its task file's contents (a side-by-side job: all its methods and its
    task range). `resume` reads a table back only when the fingerprint written beside it
    (`<table>.fingerprint`) is this one: a table planned by other code, models or settings is planned
    again."""
    import hashlib

    key, tasks_path, p_dict = [job[0], job[1], *job[4:]], job[2], job[3]
    settings = {k: v for k, v in p_dict.items() if k not in _UNPLANNED_KEYS}
    models = str(p_dict.get("models", "models"))
    specs = job[0] if isinstance(job[0], (list, tuple)) else [job[0]]
    variants = {spec.partition("@")[2] for spec in specs}
    folders = tuple(sorted(v for v in variants if model_folder(v, models) is not None))
    h = hashlib.sha256(_code_and_models_digest(models, folders).encode())
    h.update(json.dumps([key, settings], sort_keys=True, default=str).encode())
    h.update(Path(tasks_path).read_bytes())
    return h.hexdigest()[:32]


def _fingerprint_path(table: Path) -> Path:
    return table.with_suffix(".fingerprint")


def _read_rows(path: Path) -> list[dict]:
    import pyarrow.parquet as pq

    from pipeline.shards import read_matrix

    table = pq.read_table(path)
    rows = []
    for i in range(table.num_rows):
        row = {c: table.column(c)[i].as_py() for c in ("task_id", "method", "payload_kg", "success", "failure",
                                                        "plan_time_s", "max_payload_kg")}
        for c in ("clearance_m", "min_clearance_m"):  # tables written before the clearance columns lack them
            row[c] = table.column(c)[i].as_py() if c in table.column_names else None
        t = table.column("t")[i]
        row["t"] = None if not t.is_valid else t.values.to_numpy()
        for c in ("q", "qd", "qdd"):
            row[c] = read_matrix(table.column(c), i)
        row["info"] = json.loads(table.column("info")[i].as_py() or "{}")
        rows.append(row)
    return rows


def _run_jobs(jobs, workers: int, desc: str, cache_dir: Path, resume: bool,
              reused: list | None = None) -> list[tuple[str, float, list[dict]]]:
    """Run the jobs; each job's rows are also written to cache_dir/<method>.parquet, its
    `job_fingerprint` beside it. With `resume`, a job whose table holds every requested payload and was
    planned under the same fingerprint is read back instead of re-run (its path appended to `reused`)."""
    from pipeline.data.executor import ExecutorConfig, map_jobs
    from pipeline.planners import rows_table
    from pipeline.shards import write_table_atomic

    fingerprints = {job[0]: job_fingerprint(job) for job in jobs}
    out, todo = [], []
    for job in jobs:
        path = _job_table(cache_dir, job[0])
        stamp = _fingerprint_path(path)
        if resume and path.exists() and stamp.exists() and stamp.read_text().strip() == fingerprints[job[0]]:
            rows = _read_rows(path)
            by_payload = {}
            for r in rows:
                by_payload.setdefault(float(r["payload_kg"]), []).append(r)
            if all(m in by_payload for m in job[1]):
                out.extend((job[0], m, by_payload[m]) for m in job[1])
                if reused is not None:
                    reused.append(str(path))
                continue
        todo.append(job)
    if not todo:
        return out

    def keep(res):
        table = _job_table(cache_dir, res[0][0])
        _fingerprint_path(table).unlink(missing_ok=True)  # never a fingerprint beside another run's table
        write_table_atomic(table, rows_table([r for _, _, rows in res for r in rows]))
        write_atomic(_fingerprint_path(table), (fingerprints[res[0][0]] + "\n").encode())
        out.extend(res)

    # one fresh process per job (OMPL is seeded once per process), as the data stages run theirs
    map_jobs(_job, [(job,) for job in todo], ExecutorConfig(kind="local", workers=workers), on_result=keep,
             desc=desc, unit="method",
             postfix=lambda res: {"last": res[0][0], "success": " ".join(
                 f"{m:g}kg:{sum(r['success'] for r in rows)}/{len(rows)}" for _, m, rows in res)})
    return out


def run_side_by_side(specs: list[str], payloads, tasks_path: str, p_dict: dict, desc: str, tables: Path,
                     cache_dir: Path | None = None, resume: bool = False,
                     reused: list | None = None) -> list[tuple[str, float, list[dict]]]:
    """Every method in `specs` on every task of the file (at each payload, or with `payloads` None at
    its own), side by side in jobs of `chunk_tasks` consecutive tasks (`_side_by_side_job`), `workers`
    jobs at a time; one table per method in `tables` (`<method>.parquet`, rows in payload then task
    order). With `cache_dir`, each job's tables go to `<cache_dir>/chunk-<i>/` with its
    `job_fingerprint`, and with `resume` a job whose tables were planned under the same fingerprint is
    read back instead (its folder appended to `reused`)."""
    from pipeline.data.executor import ExecutorConfig, map_jobs
    from pipeline.planners import rows_table
    from pipeline.shards import write_table_atomic

    p = EvalParams.from_dict(p_dict)
    tasks = load_tasks(tasks_path)
    n = len(tasks)
    bounds = [(lo, min(lo + p.chunk_tasks, n)) for lo in range(0, n, p.chunk_tasks)]
    jobs = [(list(specs), payloads, str(tasks_path), p_dict, c, b) for c, b in enumerate(bounds)]
    done: dict[int, list] = {}

    def folder(chunk: int) -> Path:
        return cache_dir / f"chunk-{chunk:03d}"

    todo = []
    for job in jobs:
        chunk = job[4]
        stamp = None if cache_dir is None else _fingerprint_path(folder(chunk) / "job")
        tables_of = [] if cache_dir is None else [_job_table(folder(chunk), spec) for spec in specs]
        if (resume and stamp is not None and stamp.exists() and all(t.exists() for t in tables_of)
                and stamp.read_text().strip() == job_fingerprint(job)):
            job_payloads = [m for m, _ in _payload_groups(tasks[slice(*job[5])], payloads)]
            res = []
            for spec, table in zip(specs, tables_of):
                by_payload = {m: [] for m in job_payloads}
                for r in _read_rows(table):
                    by_payload[float(r["payload_kg"])].append(r)
                res += [(spec, m, rows) for m, rows in by_payload.items()]
            done[chunk] = res
            if reused is not None:
                reused.append(str(folder(chunk)))
        else:
            todo.append(job)

    def keep(result):
        chunk, res = result
        done[chunk] = res
        if cache_dir is None:
            return
        stamp = _fingerprint_path(folder(chunk) / "job")
        stamp.unlink(missing_ok=True)  # never a fingerprint beside another run's tables
        for spec in specs:
            write_table_atomic(_job_table(folder(chunk), spec), rows_table([r for s, _, rows in res if s == spec
                                                                            for r in rows]))
        write_atomic(stamp, (job_fingerprint(jobs[chunk]) + "\n").encode())

    map_jobs(_side_by_side_job, [(job,) for job in todo], ExecutorConfig(kind="local", workers=p.workers),
             on_result=keep, desc=desc, unit="chunk")
    merged: dict[tuple[str, float], list[dict]] = {}
    for chunk in sorted(done):
        for spec, m, rows in done[chunk]:
            merged.setdefault((spec, m), []).extend(rows)
    tables.mkdir(parents=True, exist_ok=True)
    for spec in specs:
        write_table_atomic(_job_table(tables, spec), rows_table([r for (s, _), rows in sorted(
            merged.items(), key=lambda kv: kv[0][1]) if s == spec for r in rows]))
    return [(spec, m, rows) for (spec, m), rows in merged.items()]


def benchmark_tasks(p: EvalParams, path: Path) -> list[Task]:
    from pipeline.task_sampler import sample_tasks

    if path.exists():
        tasks = load_tasks(path)
        if len(tasks) >= p.n_tasks:
            return tasks[: p.n_tasks]
    tasks = sample_tasks(p.n_tasks, p.seed, payload_kg=p.payloads[0], prefix="e", progress=True)
    save_tasks(path, tasks)
    return tasks


# ------------------------------------------------------------------ metrics

def summarize(rows: list[dict], reference_rows: list[dict] | None = None) -> dict:
    """Success and planning time; duration, path length and plan + execute over the valid rows
    (pipeline.metrics); with `reference_rows` (the reference method at the same payload), the paired
    comparison over the tasks both solve (this method / the reference)."""
    from pipeline.metrics import motion_summary, paired

    n = len(rows)
    ok = [r for r in rows if r["success"]]
    times = np.array([r["plan_time_s"] for r in ok]) if ok else np.array([np.nan])
    all_times = np.array([r["plan_time_s"] for r in rows])
    return {"tasks": n, "success": len(ok), "success_rate": round(len(ok) / max(n, 1), 4),
            "time_mean_s": _r(np.mean(times)), "time_median_s": _r(np.median(times)), "time_std_s": _r(np.std(times)),
            "time_mean_all_s": _r(np.mean(all_times)),
            **{k: v for k, v in motion_summary(rows).items() if k.startswith(("duration_", "path_length_", "plan_execute_"))},
            **({"paired_vs_ref": paired(rows, reference_rows)} if reference_rows is not None else {})}


def execution_and_clearance(rows: list[dict], tasks_by_id: dict) -> dict:
    """SPEC 8 over the valid rows (executable count and rate, torque-rate ratios) and their minimum
    clearance (smallest and median), as the MotionBenchMaker section reports them."""
    from pipeline.metrics import clearance_summary, clearances, execution_rows, execution_summary

    out = {}
    verdicts = execution_rows(rows, tasks_by_id)
    if verdicts is not None:
        out.update(execution_summary(verdicts))
    out.update(clearance_summary(clearances(rows, tasks_by_id)))
    return out


def _r(x) -> float | None:
    return None if x is None or not np.isfinite(x) else round(float(x), 5)


def compare(metrics: dict, reference: str) -> None:
    for spec, per_payload in metrics.items():
        for payload, m in per_payload.items():
            ref = metrics.get(reference, {}).get(payload)
            if not ref:
                continue
            m["time_factor_vs_ref"] = _r(m["time_mean_s"] / ref["time_mean_s"]) if m["time_mean_s"] and ref["time_mean_s"] else None
            m["success_change_vs_ref_pct"] = (_r(100.0 * (m["success_rate"] - ref["success_rate"]) / ref["success_rate"])
                                              if ref["success_rate"] else None)


# ------------------------------------------------------------------ workspace

def workspace_cells(p: EvalParams) -> list[tuple[float, float]]:
    xs = np.round(np.arange(0.3, 0.7 + 1e-9, p.workspace_spacing_m), 4)
    ys = np.round(np.arange(-0.45, 0.45 + 1e-9, p.workspace_spacing_m), 4)
    return [(float(x), float(y)) for x in xs for y in ys]


def best_goal_configuration(xy, height: float, rng: np.random.Generator, yaws: int = 13, restarts: int = 3):
    """Payload-aware goal: among IK solutions over yaws in [-90, 90] deg and restarts, the collision-free
    one with the largest static payload capacity. Returns (q or None, capacity)."""
    from pipeline.core.dynamics import PayloadDynamics
    from pipeline.core.ik import solve_ik, top_down_pose
    from pipeline.core.scene import CollisionScene
    from pipeline.core.dynamics import static_capacity
    from pipeline.task_sampler import TABLE

    dyn = PayloadDynamics()
    scene = CollisionScene([TABLE])
    best, best_cap = None, -1.0
    for yaw in np.linspace(-np.pi / 2, np.pi / 2, yaws):
        target = top_down_pose([xy[0], xy[1], height], yaw)
        for r in range(restarts):
            q = solve_ik(target, rng, restarts=4 if r else 1)
            if q is None or scene.in_collision(q):
                continue
            cap = static_capacity(q, dyn)
            if cap > best_cap:
                best, best_cap = q, cap
    return best, best_cap


def workspace_tasks(p: EvalParams, path: Path) -> tuple[list[Task], dict]:
    from pipeline.core.robot import load_panda
    from pipeline.task_sampler import TABLE

    if path.exists():
        tasks = load_tasks(path)
        caps = json.loads(path.with_suffix(".caps.json").read_text())
        return tasks, caps
    start = load_panda().default_q
    tasks, caps = [], {}
    rng = np.random.default_rng(p.seed + 7)
    from tqdm import tqdm

    for i, xy in enumerate(tqdm(workspace_cells(p), desc="workspace IK", unit="cell")):
        q, cap = best_goal_configuration(xy, p.workspace_height_m, rng)
        tid = f"w{i:03d}_x{xy[0]:.2f}_y{xy[1]:+.2f}"
        caps[tid] = {"x": xy[0], "y": xy[1], "static_capacity_kg": cap if q is not None else -1.0}
        if q is not None:
            tasks.append(Task(tid, start, q, 0.0, [TABLE]))
    save_tasks(path, tasks)
    write_atomic(path.with_suffix(".caps.json"), json.dumps(caps, indent=1).encode())
    return tasks, caps


# ------------------------------------------------------------------ the stage

def evaluate(p: EvalParams, command: str | None = None) -> dict:
    """Every stage of the evaluation; `command` is recorded in the metrics beside the commit and date."""
    out = Path(p.out)
    out.mkdir(parents=True, exist_ok=True)
    t_start = time.perf_counter()
    reused: list[str] = []  # tables read back instead of planned (resume)
    tasks_path = out / "tasks.json"
    tasks = benchmark_tasks(p, tasks_path)

    # 1. benchmark: methods x payloads
    tables = Path(p.tables) if p.tables else out
    results = run_side_by_side(p.methods, [float(m) for m in p.payloads], str(tasks_path), asdict(p), "benchmark",
                               tables, Path(p.cache) / "benchmark", p.resume, reused)
    by_method: dict[str, list[dict]] = {}
    metrics: dict[str, dict] = {}
    reference_rows = {payload: rows for spec, payload, rows in results if spec == p.reference}
    for spec, payload, rows in sorted(results, key=lambda r: (p.methods.index(r[0]), r[1])):
        by_method.setdefault(spec, []).extend(rows)
        metrics.setdefault(spec, {})[f"{payload:g}kg"] = summarize(
            rows, reference_rows.get(payload) if spec != p.reference else None)
        metrics[spec][f"{payload:g}kg"].update(execution_and_clearance(rows, {t.id: t for t in tasks}))
    compare(metrics, p.reference)
    if p.record_tasks:
        from pipeline.record import record_trajectories

        task_map = {t.id: t for t in tasks}
        keep = {t.id for t in tasks[: p.record_tasks]}
        rec_rows = [r for rows in by_method.values() for r in rows if r["task_id"] in keep]
        record_trajectories(tables / "recordings.mcap", rec_rows,
                            {tid: task_map[tid] for tid in keep})

    # 2. encoding sweep: success against payload for the encodings (DDIM)
    sweep_path = out / "sweep_tasks.json"
    save_tasks(sweep_path, tasks[: p.sweep_tasks])
    sweep_jobs = [(f"diffusion-ddim/{enc}", [float(m) for m in p.sweep_payloads], str(sweep_path), asdict(p), 10_000 + i)
                  for i, enc in enumerate(p.sweep_encodings)]
    sweep = {}
    for spec, payload, rows in _run_jobs(sweep_jobs, p.workers, "encoding sweep", Path(p.cache) / "sweep", p.resume,
                                            reused):
        sweep.setdefault(spec.split("/", 1)[1], {})[f"{payload:g}"] = summarize(rows)["success_rate"]
    sweep = {e: dict(sorted(v.items(), key=lambda kv: float(kv[0]))) for e, v in sweep.items()}
    data_support = training_label_support(p)

    # 3. workspace accessibility
    ws_path = out / "workspace_tasks.json"
    ws_tasks, caps = workspace_tasks(p, ws_path)
    ws_jobs = [(spec, [float(m) for m in p.workspace_payloads], str(ws_path), asdict(p), 20_000 + i)
               for i, spec in enumerate(p.workspace_methods)]
    workspace = {"cells": caps, "methods": {}}
    n_cells = len(caps)
    for spec, payload, rows in _run_jobs(ws_jobs, p.workers, "workspace", Path(p.cache) / "workspace", p.resume,
                                            reused):
        workspace["methods"].setdefault(spec, {})[f"{payload:g}"] = [r["task_id"] for r in rows if r["success"]]
    workspace["static_bound"] = {f"{m:g}": [tid for tid, c in caps.items() if c["static_capacity_kg"] >= m]
                                 for m in p.workspace_payloads}
    fractions = {spec: {m: round(len(v) / n_cells, 4) for m, v in per.items()} for spec, per in workspace["methods"].items()}
    fractions["static-bound"] = {m: round(len(v) / n_cells, 4) for m, v in workspace["static_bound"].items()}
    write_atomic(out / "workspace.json", json.dumps(workspace, indent=1).encode())

    from datetime import datetime, timezone

    from pipeline.report import git_commit

    provenance = {"command": command or "supernominal evaluate", "git_commit": git_commit(),
                  "date_utc": datetime.now(timezone.utc).strftime("%Y-%m-%d %H:%M UTC"),
                  "reused_tables": len(reused)}  # read back (resume): planned by an earlier run
    summary = {**provenance, "benchmark": metrics, "encoding_sweep": sweep, "training_label_support": data_support,
               "workspace_fraction": fractions, "workspace_cells": n_cells, "wall_s": round(time.perf_counter() - t_start, 1),
               "params": asdict(p)}
    write_atomic(out / "metrics.json", json.dumps(summary, indent=1).encode())
    headline = {spec: {pl: {k: v[k] for k in ("success_rate", "time_median_s", "time_mean_s")} for pl, v in per.items()}
                for spec, per in metrics.items()}
    write_atomic(Path(p.metrics), json.dumps({**provenance, "benchmark": headline, "workspace_fraction": fractions},
                                             indent=1).encode())
    from pipeline.report import write_report

    write_report(summary, out)
    return summary


def training_label_support(p: EvalParams) -> dict:
    """Fraction of training trajectories whose label supports each sweep payload (label >= p)."""
    import pyarrow.parquet as pq

    if not p.training_data:  # a section without training data (its sweep's support is not reported)
        return {}
    d = Path(p.training_data)
    if not (d / "manifest.json").exists():
        return {}
    manifest = json.loads((d / "manifest.json").read_text())
    labels = np.concatenate([pq.read_table(d / e["name"], columns=["max_payload_kg"]).column(0).to_numpy()
                             for e in manifest["shards"] if e["rows"]])
    return {f"{m:g}": round(float(np.mean(labels >= m)), 4) for m in p.sweep_payloads}


def register_cli(sub) -> None:
    p = sub.add_parser("evaluate", help="benchmark every method, the encodings and the workspace (reports)")
    p.add_argument("--params", default="params.yaml")
    p.add_argument("--section", default="evaluate")
    p.set_defaults(func=_cmd_evaluate)


def _cmd_evaluate(args) -> int:
    from pipeline.params import load_params, section

    raw = section(load_params(args.params), args.section, args.params)
    if "tasks" in raw:  # a task file of its own (MotionBenchMaker): pipeline.mbm
        from pipeline.mbm import run_section

        return run_section(raw, args.section)
    p = EvalParams.from_dict(dict(raw))
    s = evaluate(p, command=f"supernominal evaluate --params {args.params} --section {args.section}")
    for spec, per in s["benchmark"].items():
        print(spec, {k: v["success_rate"] for k, v in per.items()})
    return 0
