"""Stage `retime`: a labelled dataset whose timing is time-optimal at the payload it is conditioned on.

The data stages time each OMPL path with TOPP-RA at a target payload below the path's capacity and
at a random fraction of the limits, and the label is the exact maximum payload of the result: a
network conditioned on the label learns motions slower than that payload allows. `retime_dataset`
times every row's path again with `pipeline.refine.time_optimal.time_optimal_timing` at the row's
label (full limits times `limit_scale`, jerk-limited: SPEC 6 valid and executable at 1 kHz), labels
the result exactly (it holds the old label, and a little more where the timing backs off), and
writes the rows that pass the validator at their new label to a dataset folder of the same format
(shards with records, manifest, card). Rows the timing cannot handle are counted as rejects.

    supernominal retime SRC --out DST [--limit-scale 0.99] [--workers 2]
"""

from __future__ import annotations

import hashlib
import json
import os
import re
from collections import Counter
from pathlib import Path

import numpy as np

from pipeline.data.stages import DATASET_SCHEMA, DataGenError

RETIMED_PLANNER_SUFFIX = "+time-optimal"  # appended to each row's `planner`


def reject_reason(failure: str) -> str:
    """The kind of a timing failure, as rejects are counted: the failed check and joint, without the
    detail that differs from row to row (the command index, the time, the ratio).

    >>> reject_reason("SPEC 8: position limit at 1 kHz: joint 1 at command 12603 (t = 12.603 s), 1e-06 rad")
    'SPEC 8: position limit at 1 kHz: joint 1'
    """
    return re.sub(r" at command \d+$", "", failure.split(" (")[0])


def retime_rows(table, limit_scale: float) -> tuple[list[dict], Counter]:
    """The rows of a dataset shard (pyarrow Table) timed time-optimally at their label, relabelled."""
    from pipeline.core.dynamics import PayloadDynamics
    from pipeline.core.scene import Box
    from pipeline.core.tasks import Task
    from pipeline.core.validity import Validator
    from pipeline.refine.time_optimal import time_optimal_timing
    from pipeline.shards import read_matrix

    dynamics = PayloadDynamics()
    validator = Validator(dynamics)
    rows, rejects = [], Counter()
    for i, row in enumerate(table.drop_columns(["t", "q", "qd", "qdd"]).to_pylist()):
        q = read_matrix(table.column("q"), i)
        obstacles = [Box.from_json(b) for b in json.loads(row["obstacles"])]
        task = Task(row["task_id"], np.asarray(row["start"]), np.asarray(row["goal"]), float(row["max_payload_kg"]),
                    obstacles)
        result = time_optimal_timing(task, q, dynamics, samples=len(q), limit_scale=limit_scale, validator=validator)
        traj = result.trajectory
        if traj is None:
            rejects[f"retime: {reject_reason(result.failure)}"] += 1
            continue
        verdict = validator.check(task, traj.t, traj.q, traj.qd, traj.qdd, payload_kg="label")
        if not verdict.valid or verdict.max_payload_kg is None:
            rejects[f"retime label: SPEC 6.{verdict.condition}"] += 1
            continue
        rows.append({**row, "t": traj.t, "q": traj.q, "qd": traj.qd, "qdd": traj.qdd,
                     "payload_kg": task.payload_kg, "target_payload_kg": task.payload_kg,
                     "max_payload_kg": float(verdict.max_payload_kg), "limit_scale": limit_scale,
                     "planner": row["planner"] + RETIMED_PLANNER_SUFFIX})
    return rows, rejects


def retime_shard(src: str, name: str, limit_scale: float) -> dict:
    """One shard, in a worker process: its retimed Parquet bytes, row count and rejects."""
    import pyarrow.parquet as pq

    from pipeline.shards import rows_to_table, table_to_parquet

    table = pq.read_table(Path(src) / name)
    rows, rejects = retime_rows(table, limit_scale)
    return {"name": name, "attempted": table.num_rows, "rows": len(rows), "rejects": dict(rejects),
            "parquet": table_to_parquet(rows_to_table(rows, DATASET_SCHEMA))}


def retime_dataset(src: Path, dst: Path, limit_scale: float = 0.99, workers: int = 2) -> dict:
    """Every shard of the dataset `src` retimed into `dst` (shards already complete there are kept);
    returns the manifest written last."""
    from pipeline.data.dataset import dataset_card, dataset_labels, dir_lock, library_versions
    from pipeline.data.executor import ExecutorConfig, map_jobs
    from pipeline.core.tasks import write_atomic
    from pipeline.shards import verify_shard, write_manifest

    src, dst = Path(src), Path(dst)
    if not 0 < limit_scale <= 1:
        raise DataGenError(f"retime: limit_scale must be in (0, 1], got {limit_scale}")
    try:
        source = json.loads((src / "manifest.json").read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise DataGenError(f"retime: {src} is not a finished dataset (manifest.json: {exc})") from exc
    if src.resolve() == dst.resolve():
        raise DataGenError("retime: --out must be another folder than the source")
    for entry in source["shards"]:
        problem = verify_shard(src / entry["name"], entry)
        if problem:
            raise DataGenError(f"retime: {src / entry['name']}: {problem}")
    dst.mkdir(parents=True, exist_ok=True)
    job = {"source_sha256": [e["sha256"] for e in source["shards"]], "limit_scale": limit_scale}
    lock = dir_lock(dst)  # one writer at a time; released when closed or when the process dies
    try:
        done = {}
        for entry in source["shards"]:
            record = dst / entry["name"].replace(".parquet", ".json")
            if record.exists():
                rec = json.loads(record.read_text())
                if rec.get("source_sha256") == entry["sha256"] and rec.get("limit_scale") == limit_scale \
                        and not verify_shard(dst / rec["name"], rec):
                    done[entry["name"]] = rec

        def keep(res: dict) -> dict:
            parquet = res.pop("parquet")
            write_atomic(dst / res["name"], parquet)
            source_sha = next(e["sha256"] for e in source["shards"] if e["name"] == res["name"])
            rec = {**res, "sha256": hashlib.sha256(parquet).hexdigest(), "source_sha256": source_sha,
                   "limit_scale": limit_scale}
            write_manifest(dst / res["name"].replace(".parquet", ".json"), rec)  # last: the shard is complete
            done[res["name"]] = rec
            return rec

        todo = [(str(src), e["name"], limit_scale) for e in source["shards"] if e["name"] not in done]
        map_jobs(retime_shard, todo, ExecutorConfig(kind="local", workers=workers), on_result=keep,
                 desc="retime", unit="shard", postfix=lambda r: {"rows": r["rows"], "of": r["attempted"]})
        entries = [done[e["name"]] for e in source["shards"]]
        rejects = Counter()
        for e in entries:
            rejects.update(e["rejects"])
        _, label_stats = dataset_labels(dst, entries)
        manifest = {
            "format": "supernominal-dataset/1", "method": source.get("method"),
            "params": source.get("params", {}), "retimed": {"source": str(src), **job, "timing": "time-optimal"},
            "rows": int(sum(e["rows"] for e in entries)), "attempted": int(sum(e["attempted"] for e in entries)),
            "rejects": dict(sorted(rejects.items())),
            "shards": [{k: e[k] for k in ("name", "rows", "sha256", "attempted")} for e in entries], **label_stats,
            "versions": library_versions(),
        }
        write_manifest(dst / "manifest.json", manifest)
        card = dataset_card(manifest) + (f"\n## Timing\n\nRetimed from `{src}` by `supernominal retime`: each path "
                                         f"time-optimal (jerk-limited) at its source label, limits x {limit_scale}, "
                                         "then labelled again.\n")
        write_atomic(dst / "README.md", card.encode())
    finally:
        os.close(lock)
    return manifest


def register_cli(sub) -> None:
    p = sub.add_parser("retime", help="a dataset's paths timed time-optimally at each row's label, relabelled")
    p.add_argument("dataset", help="a finished dataset folder (manifest.json and its shards)")
    p.add_argument("--out", required=True, help="the retimed dataset folder (resumes the shards already there)")
    p.add_argument("--limit-scale", type=float, default=0.99, help="fraction of the limits the timing aims at")
    p.add_argument("--workers", type=int, default=2)
    p.set_defaults(func=_cmd_retime)


def _cmd_retime(args) -> int:
    if args.workers < 1:
        raise DataGenError(f"--workers must be >= 1, got {args.workers}")
    m = retime_dataset(Path(args.dataset), Path(args.out), args.limit_scale, args.workers)
    print(f"{m['rows']} of {m['attempted']} trajectories retimed into {args.out}; rejects {m['rejects']}")
    return 0
