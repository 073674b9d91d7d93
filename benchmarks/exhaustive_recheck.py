"""Re-check SPEC 6.7 of every successful row of evaluation tables with the plain all-pairs loop on
each task's scene geometry built from scratch (not the shared broadphase slots the validator uses).

    python benchmarks/exhaustive_recheck.py TASKS TABLE [TABLE ...]

Prints, per table, the successful rows checked and how many collide anywhere on their densified path
(must be 0); exits non-zero if any does.
"""

from __future__ import annotations

import argparse
import sys

import numpy as np


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("tasks")
    ap.add_argument("tables", nargs="+")
    args = ap.parse_args()
    import pyarrow.parquet as pq

    from pipeline.core.scene import CollisionScene, densify
    from pipeline.core.tasks import load_tasks

    tasks = {t.id: t for t in load_tasks(args.tasks)}
    scenes: dict[str, CollisionScene] = {}
    bad_total = 0
    for path in args.tables:
        rows = pq.read_table(path, columns=["task_id", "success", "q"]).to_pylist()
        checked = bad = 0
        for row in rows:
            if not row["success"]:
                continue
            task = tasks[row["task_id"]]
            scene = scenes.setdefault(task.id, CollisionScene(list(task.obstacles)))
            hits = scene.in_collision_batch_exhaustive(densify(np.asarray(row["q"], dtype=float)))
            checked += 1
            bad += bool(hits.any())
        bad_total += bad
        print(f"{path}: {checked} successful rows, {bad} colliding", flush=True)
    sys.exit(1 if bad_total else 0)


if __name__ == "__main__":
    main()
