"""Timing of the SPEC 8 check: `reference_stream` and `check_executable` on trajectories of N samples
lasting T seconds, and optionally the executable rate of a trajectory table.

    python benchmarks/execution.py [--samples 64] [--duration 1.0] [--repeat 7] [--number 200]
        [--table TABLE.parquet] [--threads 1 2]

The trajectory is a reference vector of the SPEC (tests/data/spec_vectors/dense.parquet, its first case)
resampled to N samples by its own reference stream and scaled in time to T seconds, so it is a real
planned path, not a synthetic curve. Prints one JSON object: the best-of-`repeat` mean time per call (us)
of the stream alone, of the check without its memo (stream, finite differences, the batched torque), of
the batched torque alone, and of a memo hit; with `--table`, the count of valid rows executable at their
payload and the wall time of checking them.
"""

from __future__ import annotations

import argparse
import json
import time
import timeit
from pathlib import Path

import numpy as np
import pinocchio as pin
import pyarrow.parquet as pq

from pipeline.core import execution
from pipeline.core.execution import check_executable, reference_stream

VECTORS = Path(__file__).resolve().parents[1] / "tests" / "data" / "spec_vectors" / "dense.parquet"


def trajectory(samples: int, duration: float):
    row = pq.read_table(VECTORS).slice(0, 1).to_pylist()[0]
    t, q, qd, qdd = (np.asarray(row[k], dtype=float) for k in ("t", "q", "qd", "qdd"))
    stream = reference_stream(t, q, qd, qdd, dt=t[-1] / (samples - 1))  # the same motion at N samples
    scale = duration / t[-1]
    return row["payload_kg"], stream.time * scale, stream.q, stream.qd / scale, stream.qdd / scale**2


def per_call_us(fn, repeat: int, number: int) -> float:
    return min(timeit.repeat(fn, repeat=repeat, number=number)) / number * 1e6


def table_rate(path: str) -> dict:
    from pipeline.shards import read_matrix

    table = pq.read_table(path)
    rows = [i for i, s in enumerate(table.column("success").to_pylist()) if s]
    wall = time.perf_counter()
    executable = 0
    for i in rows:
        t = table.column("t")[i].values.to_numpy()
        q, qd, qdd = (read_matrix(table.column(c), i) for c in ("q", "qd", "qdd"))
        executable += check_executable(table.column("payload_kg")[i].as_py(), t, q, qd, qdd).executable
    return {"table": path, "successful_rows": len(rows), "executable": executable,
            "wall_s": time.perf_counter() - wall}


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--samples", type=int, default=64)
    ap.add_argument("--duration", type=float, default=1.0, help="trajectory duration (s)")
    ap.add_argument("--repeat", type=int, default=7)
    ap.add_argument("--number", type=int, default=200)
    ap.add_argument("--table", help="also count the executable rows of this SPEC 5 table")
    ap.add_argument("--threads", type=int, nargs="*", default=[1, 2],
                    help="also time the check's batched RNEA alone with these thread counts")
    args = ap.parse_args(argv)
    payload, t, q, qd, qdd = trajectory(args.samples, args.duration)
    dynamics = execution.default_dynamics()
    stream = reference_stream(t, q, qd, qdd)
    check_executable(payload, t, q, qd, qdd)  # warm caches (model pools)

    def uncached():
        execution._MEMO.clear()
        check_executable(payload, t, q, qd, qdd)

    report = {
        "samples": args.samples, "duration_s": args.duration, "commands": len(stream),
        "reference_stream_us": per_call_us(lambda: reference_stream(t, q, qd, qdd), args.repeat, args.number),
        "check_executable_us": per_call_us(uncached, args.repeat, args.number),
        "torque_only_us": per_call_us(lambda: dynamics.torque(stream.q, stream.qd, stream.qdd, payload),
                                      args.repeat, args.number),
        "check_executable_memo_hit_us": per_call_us(lambda: check_executable(payload, t, q, qd, qdd),
                                                    args.repeat, args.number),
    }
    for threads in args.threads:  # the check's batched RNEA over `threads` threads (a pool of as many models)
        pool = pin.ModelPool(dynamics.payload_pool(payload).getModel(0), threads)
        cols = [np.ascontiguousarray(x.T) for x in (stream.q, stream.qd, stream.qdd)]
        report[f"rnea_{threads}_threads_us"] = per_call_us(lambda: pin.rneaInParallel(threads, pool, *cols),
                                                           args.repeat, args.number)
    if args.table:
        report["table"] = table_rate(args.table)
    print(json.dumps(report, indent=1))


if __name__ == "__main__":
    main()
