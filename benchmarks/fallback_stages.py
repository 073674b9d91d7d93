"""Where the fallback method's successes come from, read from evaluation tables.

    python benchmarks/fallback_stages.py data/mbm/small/diffusion-ddim+ompl-refine__one-hot.parquet \
        --reference data/mbm/small/toppra-torque.parquet --alone data/mbm/small/diffusion-ddim__one-hot.parquet

Per payload: the fallback method's successes, split by the planner that returned them (the rows'
`info.stage`), and its median plan time over them; the reference method's successes and median plan
time over them; and how many of the diffusion planner's own successes (`--alone`, planned with the whole
budget) took longer than the handoff (`--share` of the budget, the fallback's default), that is, would
have been left to the fallback. Prints JSON; a missing or unreadable table exits 2 with its path.
"""

from __future__ import annotations

import argparse
import json
import sys
import numpy as np
from _tables import table_rows  # benchmarks/_tables.py, beside this script

from pipeline.planners.fallback import DEFAULT_DIFFUSION_SHARE


def _rows_by_payload(path: str) -> dict[float, list[dict]]:
    """The table's rows (payload, success, plan time, `info` decoded from its JSON), per payload."""
    out: dict[float, list[dict]] = {}
    for row in table_rows(path, ("payload_kg", "success", "plan_time_s", "info")):
        row["info"] = json.loads(row.get("info") or "{}")
        out.setdefault(float(row["payload_kg"]), []).append(row)
    return out


def _median(values: list[float]) -> float | None:
    return round(float(np.median(values)), 3) if values else None


def stage_split(fallback: dict[float, list[dict]], reference: dict[float, list[dict]] | None,
                alone: dict[float, list[dict]] | None, handoff_s: float) -> dict:
    out = {}
    for payload, rows in sorted(fallback.items()):
        won = [r for r in rows if r["success"]]
        stages: dict[str, int] = {}
        for r in won:
            stage = r["info"].get("stage") or "?"
            stages[stage] = stages.get(stage, 0) + 1
        entry = {"tasks": len(rows), "success": len(won), "by_stage": dict(sorted(stages.items())),
                 "plan_time_success_median_s": _median([r["plan_time_s"] for r in won])}
        if reference is not None:
            ref = [r for r in reference.get(payload, []) if r["success"]]
            entry["reference"] = {"success": len(ref), "plan_time_success_median_s": _median([r["plan_time_s"] for r in ref])}
        if alone is not None:
            own = [r for r in alone.get(payload, []) if r["success"]]
            entry["alone"] = {"success": len(own), "after_handoff": sum(r["plan_time_s"] > handoff_s for r in own)}
        out[f"{payload:g}kg"] = entry
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("fallback", help="evaluation table of the fallback method")
    ap.add_argument("--reference", help="evaluation table of a reference method of the same run")
    ap.add_argument("--alone", help="evaluation table of the diffusion method alone, same run")
    ap.add_argument("--budget", type=float, default=2.0, help="the run's budget per task, s (default 2)")
    ap.add_argument("--share", type=float, default=DEFAULT_DIFFUSION_SHARE,
                    help=f"the fallback's diffusion share of the budget (default {DEFAULT_DIFFUSION_SHARE})")
    args = ap.parse_args(argv)
    try:
        fallback, reference, alone = (_rows_by_payload(p) if p else None
                                      for p in (args.fallback, args.reference, args.alone))
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    split = stage_split(fallback, reference, alone, args.share * args.budget)
    print(json.dumps(split, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
