"""`supernominal`: thin command line over the pipeline stages."""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path


def _cmd_tasks(args) -> int:
    from pipeline.core.tasks import save_tasks
    from pipeline.task_sampler import sample_tasks

    if args.n < 1:
        raise ValueError(f"--n must be >= 1, got {args.n}")
    if args.payload < 0:
        raise ValueError(f"--payload must be >= 0 kg, got {args.payload}")
    tasks = sample_tasks(args.n, args.seed, args.payload, prefix=args.prefix, progress=True, family=args.family)
    save_tasks(args.out, tasks)
    print(f"wrote {len(tasks)} tasks to {args.out}")
    return 0


def _data_section(args) -> dict:
    """The `data` section of --params; without --params, {}: DataParams' own defaults, which are
    params.yaml's (tests/test_params.py), so the command needs no params file where it runs."""
    from pipeline.params import load_params, section

    if args.params is None:
        return {}
    return dict(section(load_params(args.params), "data", args.params))


def _cmd_stage(args) -> int:
    from pipeline.data.dataset import finalize_dataset
    from pipeline.data.generate import Layout, map_shards
    from pipeline.data.stages import DataParams

    p = DataParams.from_dict(_data_section(args))
    layout = Layout(tasks=Path(args.tasks), paths=Path(args.paths), timed=Path(args.timed), dataset=Path(args.dataset))
    map_shards(args.stage, p, list(range(p.n_shards)), layout)
    if args.stage == "label":
        m = finalize_dataset(p, layout.dataset, Path(args.report))
        print(f"{m['rows']} valid trajectories of {m['attempted']} attempted; rejects {m['rejects']}")
    return 0


def _cmd_datagen(args) -> int:
    from pipeline.data.generate import generate
    from pipeline.data.stages import DataParams

    raw = _data_section(args)
    for key, val in (("n_tasks", args.n), ("seed", args.seed), ("executor", args.executor),
                     ("ray_address", args.address), ("workers", args.workers),
                     ("shard_size", args.shard_size), ("families", args.families)):
        if val is not None:
            raw[key] = val
    p = DataParams.from_dict(raw)
    m = generate(p, Path(args.out), Path(args.report) if args.report else None)
    print(f"{m['rows']} valid trajectories of {m['attempted']} attempted in {args.out}; rejects {m['rejects']}")
    return 0


def _cmd_validate(args) -> int:
    """Re-check every row of a SPEC section 5 table against a task file."""
    import pyarrow.parquet as pq

    from pipeline.core.tasks import load_tasks
    from pipeline.core.validity import Validator
    from pipeline.shards import read_matrix

    tasks = {t.id: t for t in load_tasks(args.tasks)}
    table = pq.read_table(args.table)
    v, bad, checked = Validator(), 0, 0
    dense = args.dense or args.require_executable
    executable, worst = 0, {}  # SPEC 8 over the valid rows: count and worst ratio of each limit
    if args.clearance is not None and not args.clearance >= 0:
        raise ValueError(f"--clearance must be >= 0 m, got {args.clearance}")
    broken, nearest = 0, float("inf")  # rows closer to an obstacle than the clearance allows
    for i in range(table.num_rows):
        if not table.column("success")[i].as_py():
            continue
        tid = table.column("task_id")[i].as_py()
        if tid not in tasks:
            raise ValueError(f"{args.table}: row {i} task_id {tid!r} not in {args.tasks}")
        t = table.column("t")[i].values.to_numpy()
        q, qd, qdd = (read_matrix(table.column(c), i) for c in ("q", "qd", "qdd"))
        m = table.column("payload_kg")[i].as_py() if args.at != "label" else table.column("max_payload_kg")[i].as_py()
        verdict = v.check(tasks[tid], t, q, qd, qdd, payload_kg=m)
        checked += 1
        if not verdict.valid:
            bad += 1
            print(f"row {i} {tid}: SPEC 6.{verdict.condition} {verdict.reason}")
            continue
        if args.clearance is not None:
            from pipeline.core.clearance import keeps_clearance, min_clearance

            kept = keeps_clearance(tasks[tid].obstacles, q, args.clearance)
            nearest = min(nearest, min_clearance(tasks[tid].obstacles, q))
            if not kept.kept:
                broken += 1
                print(f"row {i} {tid}: {kept.reason()}")
        if dense:
            from pipeline.core.execution import check_executable

            ex = check_executable(m, t, q, qd, qdd, dynamics=v.dynamics)
            executable += ex.executable
            for name, r in (*ex.ratios.items(), ("torque_rate", ex.torque_rate_ratio)):
                worst[name] = max(worst.get(name, float("-inf")), r)
            ratios = ", ".join(f"{name} {r:.4g}" for name, r in ex.ratios.items())
            print(f"row {i} {tid} {table.column('method')[i].as_py()}: SPEC 8 "
                  f"{'executable' if ex.executable else 'NOT executable, ' + ex.reason} "
                  f"(worst: {ratios}; torque rate {ex.torque_rate_ratio:.4g}x of 1000 Nm/s)")
    print(f"{checked} successful rows checked, {bad} invalid")
    valid = checked - bad
    if dense and valid:
        print(f"{executable} of {valid} valid rows executable at 1 kHz; worst velocity/acceleration/jerk/torque "
              f"ratio {worst['velocity']:.4g}/{worst['acceleration']:.4g}/{worst['jerk']:.4g}/{worst['torque']:.4g}"
              f" (positions {worst['position']:+.4g} rad from the nearest limit, + outside); max torque rate "
              f"{worst['torque_rate'] * 1000.0:.4g} Nm/s ({worst['torque_rate']:.4g}x of 1000 Nm/s)")
    elif dense:
        print("0 of 0 valid rows executable at 1 kHz")
    if args.clearance is not None:
        print(f"{valid - broken} of {valid} valid rows keep {args.clearance:g} m from the obstacles (less only "
              f"where an endpoint is closer); nearest approach {nearest:.4g} m")
    return 1 if bad or broken or (args.require_executable and executable < valid) else 0


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="supernominal", description=__doc__)
    sub = ap.add_subparsers(dest="command", required=True)

    p = sub.add_parser("tasks", help="sample a SPEC section 4 task file (the tabletop family, or a scene family)")
    p.add_argument("--n", type=int, required=True)
    p.add_argument("--family", default="tabletop",
                   help="scene family: tabletop (SPEC section 3), shelf, cage, bin, crate, clutter or under")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--payload", type=float, default=3.0, help="payload_kg of every task (default 3)")
    p.add_argument("--prefix", default="t")
    p.add_argument("--out", required=True)
    p.set_defaults(func=_cmd_tasks)

    p = sub.add_parser("stage", help="run one DVC data stage over all shards (the folders default to the "
                                     "repository's data/ and datasets/)")
    p.add_argument("stage", choices=["tasks", "plan", "time", "label"])
    p.add_argument("--params", help="params file with a `data` section (default: the package's own "
                                    "defaults, those of the repository's params.yaml)")
    p.add_argument("--tasks", default="data/tasks", help="task files per shard: out of `tasks`, into the others")
    p.add_argument("--paths", default="data/paths", help="planned paths per shard: out of `plan`, into `time`")
    p.add_argument("--timed", default="data/timed", help="timed trajectories per shard: out of `time`, into `label`")
    p.add_argument("--dataset", default="datasets/panda-tabletop", help="the labelled dataset: out of `label`")
    p.add_argument("--report", default="reports/data", help="`label`: folder for the label histogram PNG and "
                                                            "the summary JSON (DVC metrics)")
    p.set_defaults(func=_cmd_stage)

    p = sub.add_parser("datagen", help="tasks -> plan -> time -> label end to end, resumable")
    p.add_argument("--n", type=int, help="tasks to attempt (default: the params' data.n_tasks)")
    p.add_argument("--seed", type=int)
    p.add_argument("--executor", choices=["local", "ray"])
    p.add_argument("--address", help="Ray head: auto, HOST:6379 or ray://HOST:10001; needs --executor ray")
    p.add_argument("--workers", type=int, help="worker processes, or CPUs of the local Ray; ignored with --address")
    p.add_argument("--shard-size", type=int, help="tasks per shard (default: the params' data.shard_size)")
    p.add_argument("--families", help="scene families and weights, e.g. 'tabletop:0.5,crate:0.5' "
                                      "(default: the params' data.families)")
    p.add_argument("--params", help="params file with a `data` section (default: the package's own "
                                    "defaults, those of the repository's params.yaml)")
    p.add_argument("--report", help="folder for the label histogram PNG and summary JSON")
    p.add_argument("--out", required=True)
    p.set_defaults(func=_cmd_datagen)

    p = sub.add_parser("validate", help="re-check the successful rows of a trajectory table (SPEC 6)")
    p.add_argument("tasks")
    p.add_argument("table")
    p.add_argument("--at", choices=["payload", "label"], default="payload",
                   help="check at the row's payload_kg (default) or at its max_payload_kg label")
    p.add_argument("--dense", action="store_true",
                   help="also report each valid row's execution at 1 kHz (SPEC 8) and a summary")
    p.add_argument("--require-executable", action="store_true",
                   help="exit non-zero when a valid row is not executable at 1 kHz (implies --dense)")
    p.add_argument("--clearance", type=float, metavar="M",
                   help="also check that every valid row keeps M m from the obstacles, as the planners promise "
                        "(less only from an obstacle an endpoint is closer to); non-zero exit when one does not")
    p.set_defaults(func=_cmd_validate)

    for register in _extensions():
        register(sub)
    return ap


def _extensions():
    """Sub-commands that live beside their stage modules (planning, training, evaluation, replay)."""
    out = []
    for mod in ("pipeline.planners", "pipeline.train", "pipeline.evaluate", "pipeline.replay", "pipeline.export",
                "pipeline.data.retime"):
        try:
            module = __import__(mod, fromlist=["register_cli"])
        except ModuleNotFoundError as exc:
            if exc.name == mod:
                continue
            raise
        if hasattr(module, "register_cli"):
            out.append(module.register_cli)
    return out


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except KeyboardInterrupt:
        print("supernominal: interrupted", file=sys.stderr)
        return 130
    except Exception as exc:  # noqa: BLE001 - the CLI reports, it does not dump tracebacks
        if os.environ.get("SUPERNOMINAL_DEBUG"):
            raise
        print(f"supernominal: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
