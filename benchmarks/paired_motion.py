"""Where a method's motion time differs from a reference's, task by task: the per-task ratios of
duration and path length over the (task, payload) pairs that both solve, read from evaluation tables.

    python benchmarks/paired_motion.py [--tables reports/eval/tables] [--method diffusion-ddim__one-hot]
        [--reference toppra-torque-jerk] [--alike 0.01] [--out reports/paired_motion_tabletop.json]

The evaluation reports give the ratio of the two methods' median durations. This script splits that
ratio: a pair is "alike" when the two joint-space path lengths differ by at most `--alike` (the two
methods time nearly the same geometric path, which on open scenes is the straight line between the
endpoints), otherwise "different" (one method detours or takes another route). Per payload: the pairs
both solve, the ratio of medians, quantiles of the per-task duration ratio, and the share and the
median duration ratio of the alike and of the different pairs, and the share of pairs whose two paths
are both the straight segment between the endpoints. Prints a table and writes the numbers
with the command, git commit and date to `--out` (atomically).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from _report import provenance  # benchmarks/_report.py, beside this script

QUANTILES = (0.1, 0.25, 0.5, 0.75, 0.9)


def read_rows(path: Path) -> list[dict]:
    import pyarrow.parquet as pq

    return pq.read_table(path, columns=["task_id", "payload_kg", "success", "plan_time_s", "t", "q"]).to_pylist()


STRAIGHT_RAD = 1e-6  # a path whose samples all lie this close to the segment start -> goal is straight


def straight_deviation(q) -> float:
    """Largest distance (rad, L2 in joint space) of a path's samples from the segment start -> goal."""
    q = np.asarray(q, dtype=float)
    d = q[-1] - q[0]
    lam = np.clip(((q - q[0]) @ d) / max(float(d @ d), 1e-300), 0.0, 1.0)
    return float(np.max(np.linalg.norm(q - (q[0] + lam[:, None] * d), axis=1)))


def paired_rows(rows_a: list[dict], rows_b: list[dict]) -> dict[float, dict[str, np.ndarray]]:
    """Per payload, over the pairs both solve: each method's durations and path lengths, and whether both
    paths are the straight segment between the endpoints."""
    from pipeline.metrics import row_stats

    sa, sb = row_stats(rows_a), row_stats(rows_b)
    index_b = {k: i for i, k in enumerate(sb.keys) if sb.success[i]}
    out: dict[float, dict[str, list]] = {}
    for i, key in enumerate(sa.keys):
        j = index_b.get(key)
        if sa.success[i] and j is not None:
            pair = out.setdefault(float(key[1]), {n: [] for n in ("duration_a", "duration_b", "length_a", "length_b",
                                                               "straight")})
            pair["duration_a"].append(sa.duration_s[i])
            pair["duration_b"].append(sb.duration_s[j])
            pair["length_a"].append(sa.path_length_rad[i])
            pair["length_b"].append(sb.path_length_rad[j])
            pair["straight"].append(max(straight_deviation(rows_a[i]["q"]),
                                        straight_deviation(rows_b[j]["q"])) <= STRAIGHT_RAD)
    return {m: {n: np.array(v) for n, v in pair.items()} for m, pair in sorted(out.items())}


def split_summary(pair: dict[str, np.ndarray], alike: float) -> dict:
    duration = pair["duration_a"] / pair["duration_b"]
    length = pair["length_a"] / pair["length_b"]
    straight = pair["straight"]
    same = np.abs(length - 1.0) <= alike
    of_medians = float(np.median(pair["duration_a"]) / np.median(pair["duration_b"]))

    def med(x):
        return round(float(np.median(x)), 4) if len(x) else None

    return {"both_solved": int(len(duration)), "duration_ratio_of_medians": round(of_medians, 4),
            "duration_ratio_quantiles": {f"q{int(100 * q)}": round(float(np.quantile(duration, q)), 4)
                                         for q in QUANTILES},
            "alike_share": round(float(same.mean()), 4), "alike_duration_ratio_median": med(duration[same]),
            "both_straight_share": round(float(straight.mean()), 4),
            "different_share": round(float((~same).mean()), 4),
            "different_duration_ratio_median": med(duration[~same]),
            "different_path_length_ratio_median": med(length[~same])}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--tables", default="reports/eval/tables", help="folder of one Parquet table per method")
    ap.add_argument("--method", default="diffusion-ddim__one-hot", help="table name of the method, no suffix")
    ap.add_argument("--reference", default="toppra-torque-jerk", help="table name of the reference")
    ap.add_argument("--alike", type=float, default=0.01, help="path lengths within this share count as alike")
    ap.add_argument("--out", default="reports/paired_motion_tabletop.json")
    args = ap.parse_args(argv)
    tables = Path(args.tables)
    paths = [tables / f"{name}.parquet" for name in (args.method, args.reference)]
    missing = [str(p) for p in paths if not p.is_file()]
    if missing:
        print(f"error: no table {', '.join(missing)} (dvc pull, or run the evaluation)", file=sys.stderr)
        return 1
    if not 0 <= args.alike < 1:
        ap.error(f"--alike must be in [0, 1), got {args.alike}")
    rows_a, rows_b = (read_rows(p) for p in paths)
    payloads = {f"{m:g}kg": split_summary(pair, args.alike) for m, pair in paired_rows(rows_a, rows_b).items()}
    report = {**provenance("paired_motion.py", argv), "tables": str(tables), "method": args.method,
              "reference": args.reference, "alike": args.alike, "payloads": payloads}
    print(f"{args.method} / {args.reference}, duration ratios over the pairs both solve (alike: path lengths "
          f"within {args.alike:.0%})")
    print("| payload | both | ratio of medians | median ratio | alike share | both straight | alike median | "
          "different median |")
    print("|---|---|---|---|---|---|---|---|")
    for m, s in payloads.items():
        print(f"| {m} | {s['both_solved']} | {s['duration_ratio_of_medians']} | {s['duration_ratio_quantiles']['q50']} "
              f"| {s['alike_share']:.0%} | {s['both_straight_share']:.0%} | {s['alike_duration_ratio_median']} "
              f"| {s['different_duration_ratio_median']} |")
    from pipeline.core.tasks import write_atomic

    write_atomic(args.out, (json.dumps(report, indent=1) + "\n").encode())
    print(f"-> {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
