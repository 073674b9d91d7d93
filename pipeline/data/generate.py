"""The drivers of the data stages: `supernominal stage NAME` (one DVC stage over every shard, each
shard's output a file of the stage's folder) and `supernominal datagen` (every stage per shard in
the worker, resumable, into one dataset folder)."""

from __future__ import annotations

import os
import sys
import time
from dataclasses import asdict, astuple, dataclass
from pathlib import Path

import pyarrow.parquet as pq

from pipeline.core.tasks import load_tasks, save_tasks
from pipeline.data.dataset import (adopt_legacy_records, dir_lock, finalize_dataset, refuse_foreign,
                                   remove_temp_files, shard_is_complete, write_dataset_shard)
from pipeline.data.executor import executor_session, map_jobs
from pipeline.data.stages import (STAGES, DataGenError, DataParams, compute_shard, label_shard, plan_shard,
                                  tasks_for_shard, time_shard)
from pipeline.shards import shard_name, table_to_parquet, write_table_atomic


@dataclass(frozen=True)
class Layout:
    """Where each stage writes. The DVC stages use all four folders; `datagen` only `dataset`."""

    tasks: Path = Path("data/tasks")
    paths: Path = Path("data/paths")
    timed: Path = Path("data/timed")
    dataset: Path = Path("datasets/panda-tabletop")

    def resolved(self) -> "Layout":
        return Layout(*(Path(x).resolve() for x in astuple(self)))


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
        write_dataset_shard(layout.dataset, shard, res.pop("parquet"), res["rows"], res["rejects"],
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
        write_dataset_shard(layout.dataset, shard, table_to_parquet(table), table.num_rows, rejects,
                             len(p.shard_tasks(shard)), p.shard_job(shard))
    return {"shard": shard, "rows": table.num_rows, "seconds": time.perf_counter() - t0}


def map_shards(stage: str, p: DataParams, shards: list[int], layout: Layout, progress: bool = True) -> list[dict]:
    """Run `stage` on each shard with the configured executor, one fresh process per shard job.
    The shard jobs write their own outputs (the DVC stages); with Ray the folders must be shared."""
    if p.executor == "ray":
        layout = layout.resolved()  # Ray workers do not start in this process's working directory
    config = p.executor_config(fresh_process=stage != "tasks")  # task sampling seeds no process-wide generator
    with executor_session(config):
        results = map_jobs(run_job, [(stage, asdict(p), s, layout) for s in shards], config,
                           desc=f"{stage} shards", unit="shard", progress=progress, postfix=_rows_so_far())
    return sorted(results, key=lambda r: r["shard"])


def _rows_so_far():
    """The progress bar's postfix: rows of the shards finished so far."""
    total = 0

    def postfix(res: dict) -> dict:
        nonlocal total
        total += res["rows"]
        return {"rows": total}

    return postfix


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
        refuse_foreign(out, p)  # before Ray starts; checked again under the lock
    config = p.executor_config()
    with executor_session(config):
        out.mkdir(parents=True, exist_ok=True)
        lock = dir_lock(out)
        try:
            refuse_foreign(out, p)
            removed = remove_temp_files(out)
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
                write_dataset_shard(out, res["shard"], res["parquet"], res["rows"], res["rejects"],
                                     res["attempted"], res["job"])

            map_jobs(compute_shard, [(asdict(p), s) for s in todo], config, on_result=write, desc="all shards",
                     unit="shard", progress=progress, postfix=_rows_so_far())
            return finalize_dataset(p, out, report_dir)
        finally:
            os.close(lock)
