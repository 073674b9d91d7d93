"""The tasks one method misses and another solves, by why the first one gave up, read from the tables of
one evaluation run.

    python benchmarks/missed_tasks.py data/mbm/full/diffusion-ddim__one-hot.parquet \
        --solved-by data/mbm/full/toppra-torque-jerk.parquet [--scene box]

Pairs the rows of the two tables by (task id, payload). For every pair that the second table's method
solves and the first one's does not, the first row's `failure` is put in a category (`CATEGORIES`,
matched in order on the reason it last gave: a diffusion planner's "no valid sample of N (...)" names
its last refused candidate). Prints JSON: per payload and per MotionBenchMaker scene type (from the
task id, `pipeline.mbm.scene_type`; `--scene` keeps one), the count of such tasks and of each
category, and for the clearance category the range of the distances the reasons give. A missing or
unreadable table exits 2 with its path.
"""

from __future__ import annotations

import argparse
import json
import re
import sys
from _tables import table_rows  # benchmarks/_tables.py, beside this script

from pipeline.mbm import scene_type

CATEGORIES = (  # (category, pattern in the failure reason), the first match counts
    ("static torque at the endpoints", re.compile(r"static torque at start/goal|holds at most")),
    ("collision along the path", re.compile(r"SPEC 6\.7|collision")),
    ("static torque along the path", re.compile(r"static torque above the limit along")),
    ("clearance", re.compile(r"clearance")),
    ("limits (SPEC 6.2-6.6)", re.compile(r"SPEC 6\.[2-6]")),
    ("execution at 1 kHz (SPEC 8)", re.compile(r"SPEC 8|1 kHz")),
)
OTHER = "other"
CLEARANCE_MM = re.compile(r"clearance: ([0-9.]+) mm")


def category(failure: str) -> str:
    """The first of `CATEGORIES` whose pattern the reason matches, else `OTHER`."""
    for name, pattern in CATEGORIES:
        if pattern.search(failure or ""):
            return name
    return OTHER


def _rows(path: str) -> dict[tuple[str, float], dict]:
    return {(r["task_id"], float(r["payload_kg"])): r for r in table_rows(path, ("task_id", "payload_kg", "success",
                                                                                 "failure"))}


def missed(rows: dict[tuple[str, float], dict], solved_by: dict[tuple[str, float], dict],
           scene: str | None = None) -> dict:
    """Per payload ("3kg") and scene type, the tasks `solved_by` solves and `rows` does not, by category."""
    out: dict = {}
    for (task_id, payload), row in sorted(rows.items(), key=lambda kv: (kv[0][1], kv[0][0])):
        other = solved_by.get((task_id, payload))
        kind = scene_type(task_id)
        if row["success"] or other is None or not other["success"] or (scene is not None and kind != scene):
            continue
        failure = row.get("failure") or ""
        name = category(failure)
        distance = CLEARANCE_MM.search(failure) if name == "clearance" else None
        for group in ("all", kind):
            entry = out.setdefault(f"{payload:g}kg", {}).setdefault(group, {"tasks": 0, "by_category": {}})
            entry["tasks"] += 1
            entry["by_category"][name] = entry["by_category"].get(name, 0) + 1
            if distance:
                mm = float(distance.group(1))
                low, high = entry.get("clearance_mm_range", (mm, mm))
                entry["clearance_mm_range"] = (min(low, mm), max(high, mm))
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("table", help="evaluation table of the method whose misses are counted")
    ap.add_argument("--solved-by", required=True, help="evaluation table of a method of the same run")
    ap.add_argument("--scene", help="only this MotionBenchMaker scene type (e.g. box)")
    args = ap.parse_args(argv)
    try:
        result = missed(_rows(args.table), _rows(args.solved_by), args.scene)
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(json.dumps(result, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
