"""Timing the same paths three ways: uniform scaling, plain TOPP-RA, time-optimal jerk-limited.

    python benchmarks/time_optimal.py [--tasks 51] [--seed 7031] [--family tabletop] [--source ompl]
        [--payloads 3 6 9] [--limit-scale 0.98]
        [--samples 64] [--repeat 1] [--out reports/time_optimal.json]

Tasks are sampled with `pipeline.task_sampler.sample_tasks` (tabletop, or the procedural scene family
`--family`); each task's RRTConnect path (`pipeline.plan.plan_path`, OMPL seeded
once) is timed at every payload (`--source diffusion`: instead, at each payload, the positions of the
trajectory `diffusion-ddim` plans there with its default network, 2 s budget) by

- `uniform`: the path (arc-length spline) along a rest-to-rest quintic time law in normalized time,
  stretched uniformly to `core.retime.minimal_duration`;
- `toppra`: `pipeline.timeparam.time_path` (TOPP-RA with the batched payload torque constraint);
- `time-optimal`: `pipeline.refine.time_optimal.time_optimal_timing` (reachability, jerk limiting and
  its own final SPEC 6 + SPEC 8 checks with backoff), the same call also on the path resampled to
  `--samples` states (`time-optimal-64`, the diffusion planner's input size). Its cost includes those
  checks; how long one of them takes from scratch is reported beside it.

Every result is checked by the project's validator (SPEC 6) and `check_executable` (SPEC 8, counted
over the valid ones): rates of valid over all paths, executable over valid, also per payload. Paths whose endpoints cannot hold the payload are left out (no timing can be
valid). Prints a table (medians and p90 of duration over the rows each method timed validly, and of
its cost in ms: wall and CPU time (this thread's, `time.thread_time`, which a shared machine's
scheduler does not inflate) of the first call, and the least wall time over `--repeat` calls) and writes the numbers with the command, git commit and date to `--out` (atomic).
Timings share the machine with other work: compare the methods within one run.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np
from scipy.interpolate import CubicSpline

from pipeline.core.dynamics import PayloadDynamics
from pipeline.core.execution import check_executable, reference_stream
from pipeline.core.retime import minimal_duration
from pipeline.core.scene import arc_length_knots, cached_scene
from pipeline.core.tasks import write_atomic
from pipeline.core.validity import Validator
from pipeline.plan import PlannerConfig, plan_path, seed_process
from pipeline.planners.base import endpoint_payload_failure
from pipeline.refine.time_optimal import time_optimal_timing
from pipeline.task_sampler import FAMILIES, sample_tasks
from pipeline.timeparam import TimingConfig, time_path

from _report import provenance  # benchmarks/_report.py, beside this script

METHODS = ("uniform", "toppra", "time-optimal", "time-optimal-64")


def quintic_profile(waypoints: np.ndarray, samples: int):
    """The path through `waypoints` (arc-length spline) at `samples` uniform normalized times along the
    rest-to-rest law s = 10 tau^3 - 15 tau^4 + 6 tau^5: q, dq, ddq (samples, 7) in normalized time."""
    points, s_knots = arc_length_knots(waypoints)
    spline = CubicSpline(s_knots, points)
    tau = np.linspace(0.0, 1.0, samples)
    s, sd, sdd = (10 * tau**3 - 15 * tau**4 + 6 * tau**5, 30 * tau**2 - 60 * tau**3 + 30 * tau**4,
                  60 * tau - 180 * tau**2 + 120 * tau**3)
    return spline(s), spline(s, 1) * sd[:, None], spline(s, 2) * (sd**2)[:, None] + spline(s, 1) * sdd[:, None]


def _timed(call, repeat: int):
    """(result of the first call, (its wall seconds, its CPU seconds in this thread), the least wall
    seconds over `repeat` calls)."""
    costs = []
    for k in range(repeat):
        t0, c0 = time.perf_counter(), time.thread_time()
        out = call()
        costs.append(time.perf_counter() - t0)
        if k == 0:
            first, cpu = out, time.thread_time() - c0
    return first, (costs[0], cpu), min(costs)


def _uniform(task, waypoints, dynamics, args):
    q, dq, ddq = quintic_profile(waypoints, args.samples)
    duration, cost, least = _timed(lambda: minimal_duration(q, dq, ddq, task.payload_kg, dynamics, args.limit_scale),
                                   args.repeat)
    if not np.isfinite(duration):
        return None, cost, least
    return (np.linspace(0.0, duration, args.samples), q, dq / duration, ddq / duration**2), cost, least


def _toppra(task, waypoints, dynamics, args):
    cfg = TimingConfig(samples=args.samples, limit_scale=args.limit_scale)
    traj, cost, least = _timed(lambda: time_path(waypoints, task.payload_kg, dynamics, cfg), args.repeat)
    return (None if traj is None else (traj.t, traj.q, traj.qd, traj.qdd)), cost, least


def _time_optimal(task, waypoints, dynamics, args, validator):
    result, cost, least = _timed(lambda: time_optimal_timing(task, waypoints, dynamics, samples=args.samples,
                                                             limit_scale=args.limit_scale, validator=validator),
                                 args.repeat)
    traj = result.trajectory
    return (None if traj is None else (traj.t, traj.q, traj.qd, traj.qdd)), cost, least, result


def _check_cost(task, traj, dynamics, validator) -> float:
    """CPU seconds (this thread) one SPEC 6 + SPEC 8 check of a trajectory takes from scratch (the
    verdict memos bypassed: an explicit scene and stream), the part of the time-optimal cost that each
    of its final checks is."""
    t0 = time.thread_time()
    validator.check(task, *traj, scene=cached_scene(tuple(task.obstacles)))
    check_executable(task, *traj, dynamics, stream=reference_stream(*traj))
    return time.thread_time() - t0


def _stats(values) -> dict:
    v = np.asarray([x for x in values if x is not None and np.isfinite(x)], dtype=float)
    if len(v) == 0:
        return {"n": 0, "median": None, "p90": None}
    return {"n": int(len(v)), "median": float(np.median(v)), "p90": float(np.percentile(v, 90))}



def run(args) -> dict:
    seed_process(args.seed)
    dynamics = PayloadDynamics()
    validator = Validator(dynamics)
    base = sample_tasks(args.tasks, seed=args.seed, payload_kg=0.0, prefix="to", family=args.family)
    rows = []
    planner = None
    if args.source == "diffusion":
        from pipeline.planners import make_planner

        planner = make_planner("diffusion-ddim", budget_s=2.0, seed=0)
        planner.prepare()
    for task0 in base:
        if planner is None:
            path = plan_path(task0, PlannerConfig()).waypoints
            if path is None:
                continue
        for payload in args.payloads:
            task = task0.with_payload(payload)
            if endpoint_payload_failure(task, dynamics):
                continue
            if planner is not None:  # the positions of the diffusion planner's trajectory at this payload
                outcome = planner.plan(task, time.perf_counter() + planner.time_budget_s)
                if outcome.trajectory is None:
                    continue
                path = outcome.trajectory.q
            row = {"task_id": task.id, "payload_kg": payload, "waypoints": len(path)}
            line = quintic_profile(path, args.samples)[0]  # the path at the planner's N states
            timed = {"uniform": _uniform(task, path, dynamics, args),
                     "toppra": _toppra(task, path, dynamics, args)}
            for name, q_in in (("time-optimal", path), ("time-optimal-64", line)):
                traj, cost, least, result = _time_optimal(task, q_in, dynamics, args, validator)
                timed[name] = (traj, cost, least)
                row[f"{name}_attempts"] = result.attempts
                row[f"{name}_failure"] = result.failure
                row[f"{name}_check_ms"] = None if traj is None else 1e3 * _check_cost(task, traj, dynamics, validator)
            for name in METHODS:
                traj, (cost, cpu), least = timed[name]
                row[f"{name}_cost_ms"] = 1e3 * cost
                row[f"{name}_cpu_ms"] = 1e3 * cpu
                row[f"{name}_least_cost_ms"] = 1e3 * least
                if traj is None:
                    row.update({f"{name}_duration_s": None, f"{name}_valid": False, f"{name}_executable": False})
                    continue
                verdict = validator.check(task, *traj)
                execution = check_executable(task, *traj, dynamics)
                row.update({f"{name}_duration_s": float(traj[0][-1]), f"{name}_valid": bool(verdict.valid),
                            f"{name}_executable": bool(verdict.valid and execution.executable),
                            f"{name}_reason": verdict.reason or execution.reason})
            rows.append(row)
    summary = {}
    for name in METHODS:
        valid = [r for r in rows if r[f"{name}_valid"]]
        executable = sum(r[f"{name}_executable"] for r in valid)
        summary[name] = {
            "timed": sum(r[f"{name}_duration_s"] is not None for r in rows),
            "valid": len(valid),
            "executable": executable,
            "valid_rate": len(valid) / max(len(rows), 1),
            "executable_rate_of_valid": executable / max(len(valid), 1),
            "by_payload": {f"{m:g}kg": {"paths": sum(r["payload_kg"] == m for r in rows),
                                        "valid": sum(r[f"{name}_valid"] for r in rows if r["payload_kg"] == m),
                                        "executable": sum(r[f"{name}_executable"] for r in rows if r["payload_kg"] == m)}
                           for m in args.payloads},
            "duration_s": _stats(r[f"{name}_duration_s"] for r in valid),
            "cost_ms": _stats(r[f"{name}_cost_ms"] for r in rows),
            "cpu_ms": _stats(r[f"{name}_cpu_ms"] for r in rows),
            "least_cost_ms": _stats(r[f"{name}_least_cost_ms"] for r in rows),
        }
        if name.startswith("time-optimal"):
            summary[name]["final_check_ms"] = _stats(r[f"{name}_check_ms"] for r in rows)
            summary[name]["attempts"] = {str(k): sum(r[f"{name}_attempts"] == k for r in rows)
                                         for k in sorted({r[f"{name}_attempts"] for r in rows})}
    both = [r for r in rows if r["uniform_valid"] and r["time-optimal_valid"]]
    ratio = _stats(r["time-optimal_duration_s"] / r["uniform_duration_s"] for r in both)
    both_t = [r for r in rows if r["toppra_valid"] and r["time-optimal_valid"]]
    ratio_t = _stats(r["time-optimal_duration_s"] / r["toppra_duration_s"] for r in both_t)
    return {**provenance("time_optimal.py"),
            "settings": {"tasks": args.tasks, "seed": args.seed, "family": args.family, "source": args.source,
                         "payloads": args.payloads,
                         "limit_scale": args.limit_scale, "samples": args.samples, "repeat": args.repeat},
            "paths": len(rows), "summary": summary,
            "duration_ratio_time_optimal_to_uniform": ratio, "duration_ratio_time_optimal_to_toppra": ratio_t,
            "rows": rows}


def print_table(report: dict) -> None:
    print(f"{report['paths']} paths ({report['settings']['tasks']} tasks x payloads {report['settings']['payloads']}), "
          f"limit scale {report['settings']['limit_scale']}")
    print(f"{'method':16s} {'timed':>5s} {'valid':>5s} {'exec':>5s} {'valid%':>6s} {'exec%':>6s} {'T med s':>8s} {'T p90 s':>8s} "
          f"{'wall med':>8s} {'wall p90':>8s} {'cpu med':>7s} {'cpu p90':>7s} {'least med':>9s} {'least p90':>9s}  (ms)")
    for name, s in report["summary"].items():
        d, c, cpu, lc = s["duration_s"], s["cost_ms"], s["cpu_ms"], s["least_cost_ms"]
        fmt = lambda x, p: "-" if x is None else f"{x:.{p}f}"  # noqa: E731
        print(f"{name:16s} {s['timed']:5d} {s['valid']:5d} {s['executable']:5d} {100 * s['valid_rate']:6.1f} "
              f"{100 * s['executable_rate_of_valid']:6.1f} {fmt(d['median'], 3):>8s} "
              f"{fmt(d['p90'], 3):>8s} {fmt(c['median'], 2):>8s} {fmt(c['p90'], 2):>8s} {fmt(cpu['median'], 2):>7s} "
              f"{fmt(cpu['p90'], 2):>7s} {fmt(lc['median'], 2):>9s} {fmt(lc['p90'], 2):>9s}")
    print("valid / executable by payload: " + "; ".join(
        f"{name} " + ", ".join(f"{k} {v['valid']}/{v['executable']} of {v['paths']}" for k, v in s["by_payload"].items())
        for name, s in report["summary"].items()))
    for name, s in report["summary"].items():
        if "final_check_ms" in s and s["final_check_ms"]["n"]:
            c = s["final_check_ms"]
            print(f"{name}: of its cost, one final SPEC 6 + SPEC 8 check from scratch takes median {c['median']:.2f} ms CPU, "
                  f"p90 {c['p90']:.2f} ms; attempts {s['attempts']}")
    for key in ("duration_ratio_time_optimal_to_uniform", "duration_ratio_time_optimal_to_toppra"):
        r = report[key]
        if r["n"]:
            print(f"{key}: median {r['median']:.3f}, p90 {r['p90']:.3f} over {r['n']} paths valid in both")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--tasks", type=int, default=51)
    ap.add_argument("--seed", type=int, default=7031)
    ap.add_argument("--family", default="tabletop", help="scene family of the tasks (pipeline.task_sampler.FAMILIES)")
    ap.add_argument("--source", choices=["ompl", "diffusion"], default="ompl",
                    help="whose paths are timed: OMPL's RRTConnect (one per task) or the diffusion planner's "
                         "(its accepted trajectory's positions, one per task and payload)")
    ap.add_argument("--payloads", type=float, nargs="+", default=[3.0, 6.0, 9.0])
    ap.add_argument("--limit-scale", type=float, default=0.98)
    ap.add_argument("--samples", type=int, default=64)
    ap.add_argument("--repeat", type=int, default=1,
                    help="time every call this many times; 'least' is the fastest (the time-optimal calls after the "
                         "first find their checks' verdicts remembered: the timing work alone)")
    ap.add_argument("--out", default="reports/time_optimal.json")
    args = ap.parse_args(argv)
    if args.tasks < 1:
        ap.error(f"--tasks must be >= 1, got {args.tasks}")
    if args.family not in FAMILIES:
        ap.error(f"--family: unknown family {args.family!r}; one of {list(FAMILIES)}")
    if any(not np.isfinite(m) or m < 0 for m in args.payloads):
        ap.error(f"--payloads must be finite and >= 0 kg, got {args.payloads}")
    if not 0 < args.limit_scale <= 1:
        ap.error(f"--limit-scale must be in (0, 1], got {args.limit_scale}")
    if args.repeat < 1:
        ap.error(f"--repeat must be >= 1, got {args.repeat}")
    if args.samples < 4:
        ap.error(f"--samples must be >= 4, got {args.samples}")
    report = run(args)
    print_table(report)
    write_atomic(args.out, (json.dumps(report, indent=1) + "\n").encode("utf-8"))
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
