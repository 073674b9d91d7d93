"""Export of executable trajectories as the 1 kHz joint command stream a Panda controller sends (SPEC
section 8): CSV for libfranka-style clients and a ROS 2 `trajectory_msgs/msg/JointTrajectory` in MCAP.

`supernominal export TABLE --tasks TASKS.json (--task ID | --all) --out DIR` writes, per requested row
that is valid (SPEC 6, checked again here at the row's payload) and executable (SPEC 8), two files named
`<task>__<method>` (ROS 2 name tokens, `_2`, `_3` ... when a pair repeats):

* `.csv`: first line `# ` + one JSON object (`STREAM_FORMAT`, task id, method, payload, the SPEC 6 and
  SPEC 8 verdicts, the worst ratio of each limit, the torque rate, the command period), then the column
  header `time,q1..q7,dq1..dq7,ddq1..ddq7,tau1..tau7` and one line per command, every number in
  Python's shortest repr (it reads back to the same double).
* `.mcap`: topic `JOINT_TRAJECTORY_TOPIC`, one `JointTrajectory` message (joint names panda_joint1..7,
  one point per command with positions, velocities, accelerations, effort and time_from_start; with
  `--mcap-points samples`, one point per sample of the trajectory instead),
  encoded `cdr` with the standard `ros2msg` schema; metadata record `EXPORT_METADATA_NAME` with the same
  fields as the CSV header (values as strings, numbers in repr); attachments `panda.urdf` and
  `tasks.json` (the row's task at its payload: start, goal, obstacles), as `pipeline.record` writes them.

`--mcap-points samples` is for ros2_control's joint_trajectory_controller, which interpolates
between points that carry positions, velocities and accelerations with the quintic polynomial matching
them at both ends: the polynomial of the SPEC 8 reference stream. Sampling it at its update rate, the
controller commands the stream that was checked (at 1 kHz the same commands, up to rounding) from a
few dozen points instead of one per millisecond. The metadata's `points` says which the file holds.

The torque (`tau`, `effort`) is the SPEC section 2 torque at each command at the row's payload
(rigid body with the payload as a point mass at the TCP, plus friction): the joint torque the motion
needs, which SPEC 8 checks against tau_max, and the feedforward of a torque controller. libfranka's
torque interface adds the arm's gravity compensation itself (`franka::Model::gravity`), so a client
commanding these torques there subtracts it. Their rate of change is not bounded: the header's
`torque_rate_ratio` is its worst ratio to libfranka's kMaxTorqueRate, whose rate limiter would clip
commanded torques where it exceeds 1 (SPEC 8 reports it, does not require it).

A refused row (not a success, invalid, or not executable) is printed with the reason and nothing is
written for it; the command then exits 1. Every file is written whole to a temporary name and renamed.
"""

from __future__ import annotations

import io
import json
import math
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from pipeline.core.execution import (COMMAND_DT, TORQUE_RATE_MAX, CommandStream, ExecutionVerdict, check_executable,
                                     reference_stream)
from pipeline.core.robot import ARM_JOINTS, NDOF, load_panda
from pipeline.core.tasks import Task, write_atomic
from pipeline.record import (_HEADER_DEF, _SEP, _TIME_DEF, TASKS_ATTACHMENT, URDF_ATTACHMENT, _json_number, _stamp,
                             tasks_document, topic_token)

STREAM_FORMAT = "supernominal-stream/2"  # /1: the same without the torque columns (still read)
MCAP_POINTS = ("stream", "samples")  # the JointTrajectory's points: the 1 kHz commands, or the samples
EXPORT_METADATA_NAME = "supernominal-export"
JOINT_TRAJECTORY_TOPIC = "/joint_trajectory"
JOINT_TRAJECTORY_SCHEMA = "trajectory_msgs/msg/JointTrajectory"
_STATE_COLUMNS = (["time"] + [f"q{i}" for i in range(1, NDOF + 1)] + [f"dq{i}" for i in range(1, NDOF + 1)]
                  + [f"ddq{i}" for i in range(1, NDOF + 1)])
CSV_COLUMNS = _STATE_COLUMNS + [f"tau{i}" for i in range(1, NDOF + 1)]
_DURATION_DEF = "MSG: builtin_interfaces/Duration\nint32 sec\nuint32 nanosec\n"
JOINT_TRAJECTORY_MSGDEF = (
    "std_msgs/Header header\n\nstring[] joint_names\n\nJointTrajectoryPoint[] points\n"
    + _SEP + _HEADER_DEF
    + _SEP + _TIME_DEF
    + _SEP + "MSG: trajectory_msgs/JointTrajectoryPoint\nfloat64[] positions\nfloat64[] velocities\n"
             "float64[] accelerations\nfloat64[] effort\nbuiltin_interfaces/Duration time_from_start\n"
    + _SEP + _DURATION_DEF
)


@dataclass(frozen=True)
class ExportRequest:
    """What to export: the table and task file, the rows (one task id, or every row; optionally one
    method) and the output folder."""

    table: Path
    tasks: Path
    out: Path
    task_id: str | None = None  # None: every row of the table
    method: str | None = None
    mcap_points: str = "stream"  # one of MCAP_POINTS


@dataclass(frozen=True)
class ExportOutcome:
    """One requested row: the files written, or the reason it was refused (nothing written)."""

    row: int
    task_id: str
    method: str
    written: tuple[Path, ...] = ()
    refused: str = ""


def stream_metadata(task: Task, method: str, spec6_reason: str, verdict: ExecutionVerdict) -> dict:
    """The header of an exported stream (CSV JSON line and MCAP metadata record, decoded)."""
    return {
        "format": STREAM_FORMAT,
        "task_id": task.id,
        "method": method,
        "payload_kg": float(task.payload_kg),
        "spec6_valid": spec6_reason == "",
        "spec6_reason": spec6_reason,
        "spec8_executable": verdict.executable,
        "spec8_reason": verdict.reason,
        **{f"worst_{name}": float(value) for name, value in verdict.ratios.items()},
        "torque_rate_ratio": float(verdict.torque_rate_ratio),
        "torque_rate_limit_nm_s": TORQUE_RATE_MAX,
        "commands": int(verdict.commands),
        "command_dt_s": COMMAND_DT,
        "joint_names": list(ARM_JOINTS),
        "stream": ("SPEC 8 reference: quintic Hermite per interval matching q, qd, qdd at both ends, "
                   "at min(k * command_dt_s, t_end); worst_position in rad beyond a limit (negative: margin)"),
    }


def stream_csv(stream: CommandStream, torque: np.ndarray, metadata: Mapping) -> bytes:
    """The CSV file of a stream and its torque (K, 7): `# {json}`, the column header, one repr-exact
    line per command."""
    values = np.column_stack([stream.time, stream.q, stream.qd, stream.qdd, torque]).tolist()
    lines = ["# " + json.dumps(metadata), ",".join(CSV_COLUMNS)]
    lines.extend(",".join(map(repr, row)) for row in values)
    return ("\n".join(lines) + "\n").encode("utf-8")


def read_stream_csv(path) -> tuple[dict, CommandStream, np.ndarray | None]:
    """(metadata, stream, torque (K, 7)) of an exported CSV; torque None in a file of the format
    without it (supernominal-stream/1)."""
    text = Path(path).read_text(encoding="utf-8")
    first, header, *rows = text.splitlines()
    columns = header.split(",")
    if not first.startswith("# ") or columns not in (CSV_COLUMNS, _STATE_COLUMNS):
        raise ValueError(f"{path}: not an exported stream (header)")
    data = np.array([[float(x) for x in row.split(",")] for row in rows], dtype=float).reshape(-1, len(columns))
    torque = data[:, 22:29] if len(columns) == len(CSV_COLUMNS) else None
    return json.loads(first[2:]), CommandStream(data[:, 0], data[:, 1:8], data[:, 8:15], data[:, 15:22]), torque


def _metadata_strings(metadata: Mapping) -> dict[str, str]:
    out = {}
    for key, value in metadata.items():
        if isinstance(value, bool):
            out[key] = "true" if value else "false"
        elif isinstance(value, (int, float)) and not isinstance(value, bool):
            out[key] = str(value) if isinstance(value, int) else _json_number(value)
        elif isinstance(value, str):
            out[key] = value
        else:
            out[key] = json.dumps(value)
    return out


def parse_export_metadata(strings: Mapping[str, str]) -> dict:
    """Inverse of the MCAP metadata encoding of `stream_metadata`."""
    out: dict = {}
    for key, value in strings.items():
        if key in ("spec6_valid", "spec8_executable"):
            out[key] = value == "true"
        elif key == "commands":
            out[key] = int(value)
        elif key == "joint_names":
            out[key] = json.loads(value)
        elif key.startswith("worst_") or key in ("payload_kg", "torque_rate_ratio", "torque_rate_limit_nm_s",
                                                   "command_dt_s"):
            out[key] = math.nan if value == "null" else float(value)
        else:
            out[key] = value
    return out


def _duration(seconds: float) -> dict:
    ns = int(round(seconds * 1e9))
    return {"sec": ns // 1_000_000_000, "nanosec": ns % 1_000_000_000}


def stream_mcap(stream: CommandStream, torque: np.ndarray, metadata: Mapping, task: Task) -> bytes:
    """The MCAP file of a stream and its torque (K, 7, as each point's effort): one JointTrajectory
    message, the metadata record, URDF and task."""
    from mcap_ros2.writer import Writer

    buf = io.BytesIO()
    writer = Writer(buf)
    schema = writer.register_msgdef(JOINT_TRAJECTORY_SCHEMA, JOINT_TRAJECTORY_MSGDEF)
    urdf_text = Path(load_panda().urdf_path).read_text(encoding="utf-8")
    writer.add_attachment(0, 0, URDF_ATTACHMENT, "application/xml", urdf_text.encode("utf-8"))
    writer.add_attachment(0, 0, TASKS_ATTACHMENT, "application/json",
                          (json.dumps(tasks_document([task]), indent=1) + "\n").encode("utf-8"))
    q, qd, qdd, tau = stream.q.tolist(), stream.qd.tolist(), stream.qdd.tolist(), np.asarray(torque).tolist()
    points = [{"positions": q[k], "velocities": qd[k], "accelerations": qdd[k], "effort": tau[k],
               "time_from_start": _duration(float(tk))} for k, tk in enumerate(stream.time)]
    writer.write_message(JOINT_TRAJECTORY_TOPIC, schema, {
        "header": {"stamp": _stamp(0), "frame_id": ""},
        "joint_names": list(ARM_JOINTS),
        "points": points,
    }, log_time=0, publish_time=0)
    writer.add_metadata(EXPORT_METADATA_NAME, _metadata_strings(metadata))
    writer.finish()
    return buf.getvalue()


def read_stream_mcap(path) -> tuple[dict, CommandStream, np.ndarray | None]:
    """(metadata, stream, effort (K, 7)) of an MCAP holding a JointTrajectory on `JOINT_TRAJECTORY_TOPIC`
    (the first such message; any file of that schema and topic, not only this package's, and {} without
    its metadata; effort None unless every point has one per joint). Times are those of time_from_start
    (ns resolution). Raises ValueError naming the file otherwise."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    path = Path(path)
    if not path.is_file():
        raise ValueError(f"{path}: file not found")
    with open(path, "rb") as f:
        try:
            reader = make_reader(f, decoder_factories=[DecoderFactory()])
            metadata = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
            message = next((decoded for schema, _, _, decoded in reader.iter_decoded_messages(
                topics=[JOINT_TRAJECTORY_TOPIC]) if schema.name == JOINT_TRAJECTORY_SCHEMA), None)
        except Exception as exc:  # the mcap reader raises several unrelated types on garbage
            raise ValueError(f"{path}: not a readable MCAP file ({exc})") from None
    if message is None:
        raise ValueError(f"{path}: no {JOINT_TRAJECTORY_SCHEMA} message on {JOINT_TRAJECTORY_TOPIC}")
    names = list(message.joint_names)
    if sorted(names) != sorted(ARM_JOINTS) or not message.points:
        raise ValueError(f"{path}: the JointTrajectory names joints {names}, expected {list(ARM_JOINTS)}")
    order = [names.index(n) for n in ARM_JOINTS]
    pts = message.points
    time = np.array([p.time_from_start.sec + p.time_from_start.nanosec * 1e-9 for p in pts])
    arrays = []
    for field in ("positions", "velocities", "accelerations", "effort"):
        rows = [list(getattr(p, field)) for p in pts]
        complete = all(len(r) == NDOF for r in rows)
        arrays.append(np.array(rows, dtype=float)[:, order] if complete
                      else None if field == "effort" else np.zeros((len(pts), NDOF)))
    meta = parse_export_metadata(metadata[EXPORT_METADATA_NAME]) if EXPORT_METADATA_NAME in metadata else {}
    return meta, CommandStream(time, *arrays[:3]), arrays[3]


def _file_stem(task_id: str, method: str, taken: set[str]) -> str:
    base = f"{topic_token(task_id)}__{topic_token(method)}"
    stem, k = base, 2
    while stem in taken:
        stem, k = f"{base}_{k}", k + 1
    taken.add(stem)
    return stem


def export_rows(request: ExportRequest, log=print) -> list[ExportOutcome]:
    """Export the requested rows (see the module docstring); returns one outcome per requested row.
    Raises ValueError, naming the argument, for an unreadable table or task file, a table without the
    SPEC 5 columns, a task id absent from the table, or a row whose task is not in the task file."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    from pipeline.core.tasks import load_tasks
    from pipeline.core.validity import Validator
    from pipeline.shards import read_matrix

    if request.mcap_points not in MCAP_POINTS:
        raise ValueError(f"export: mcap_points {request.mcap_points!r}: not one of {', '.join(MCAP_POINTS)}")
    if not request.table.is_file():
        raise ValueError(f"export: table {request.table}: not found")
    try:
        table = pq.read_table(request.table)
    except (OSError, pa.ArrowException) as exc:
        raise ValueError(f"export: table {request.table}: not a readable Parquet file ({exc})") from None
    missing = [c for c in ("task_id", "method", "payload_kg", "success", "t", "q", "qd", "qdd")
               if c not in table.column_names]
    if missing:
        raise ValueError(f"export: table {request.table}: missing column(s) {', '.join(missing)}")
    tasks = {t.id: t for t in load_tasks(request.tasks)}
    if request.out.exists() and not request.out.is_dir():
        raise ValueError(f"export: --out {request.out}: exists and is not a folder")
    ids, methods = table.column("task_id").to_pylist(), table.column("method").to_pylist()
    rows = [i for i in range(table.num_rows) if (request.task_id is None or ids[i] == request.task_id)
            and (request.method is None or methods[i] == request.method)]
    if not rows:
        what = f"task id {request.task_id!r}" if request.task_id is not None else "rows"
        raise ValueError(f"export: table {request.table}: no {what}"
                         + (f" with method {request.method!r}" if request.method is not None else ""))
    unknown = sorted({ids[i] for i in rows} - set(tasks))
    if unknown:
        raise ValueError(f"export: --tasks {request.tasks}: no task {unknown[0]!r} (named by the table)")

    validator = Validator()
    taken: set[str] = set()
    outcomes = []
    for i in rows:
        task = tasks[ids[i]].with_payload(table.column("payload_kg")[i].as_py())
        outcome = ExportOutcome(i, ids[i], methods[i])
        t = table.column("t")[i]
        q, qd, qdd = (read_matrix(table.column(c), i) for c in ("q", "qd", "qdd"))
        if not table.column("success")[i].as_py():
            failure = table.column("failure")[i].as_py() if "failure" in table.column_names else ""
            outcome = ExportOutcome(i, ids[i], methods[i], refused=f"not a success ({failure or 'no reason given'})")
        elif not t.is_valid or q is None or qd is None or qdd is None:
            outcome = ExportOutcome(i, ids[i], methods[i], refused="no trajectory (null t, q, qd or qdd)")
        else:
            t = t.values.to_numpy()
            valid = validator.check(task, t, q, qd, qdd)
            verdict = check_executable(task, t, q, qd, qdd, dynamics=validator.dynamics)
            if not valid:
                outcome = ExportOutcome(i, ids[i], methods[i], refused=f"invalid: SPEC 6.{valid.condition} {valid.reason}")
            elif not verdict.executable:
                outcome = ExportOutcome(i, ids[i], methods[i], refused=f"not executable: {verdict.reason}")
            else:
                stream = reference_stream(t, q, qd, qdd)
                torque = validator.dynamics.torque(stream.q, stream.qd, stream.qdd, task.payload_kg)
                metadata = stream_metadata(task, methods[i], "", verdict)
                points = stream if request.mcap_points == "stream" else CommandStream(t, q, qd, qdd)
                points_torque = torque if points is stream else validator.dynamics.torque(q, qd, qdd, task.payload_kg)
                stem = _file_stem(ids[i], methods[i], taken)
                files = {request.out / f"{stem}.csv": stream_csv(stream, torque, {**metadata, "points": "stream"}),
                         request.out / f"{stem}.mcap": stream_mcap(points, points_torque,
                                                                   {**metadata, "points": request.mcap_points}, task)}
                for path, data in files.items():
                    write_atomic(path, data)
                outcome = ExportOutcome(i, ids[i], methods[i], written=tuple(files))
        if outcome.refused:
            log(f"row {i} {outcome.task_id} {outcome.method}: refused, {outcome.refused}; nothing written")
        else:
            log(f"row {i} {outcome.task_id} {outcome.method}: wrote {', '.join(str(p) for p in outcome.written)}")
        outcomes.append(outcome)
    return outcomes


def register_cli(sub) -> None:
    p = sub.add_parser("export", help="write the 1 kHz command stream of valid, executable rows (SPEC 8), with the "
                                      "SPEC 2 torque of each command, as CSV and as a ROS 2 JointTrajectory in MCAP")
    p.add_argument("table", help="SPEC 5 trajectory table (Parquet)")
    p.add_argument("--tasks", required=True, help="SPEC 4 task file holding the rows' tasks")
    which = p.add_mutually_exclusive_group(required=True)
    which.add_argument("--task", help="export the rows of this task id")
    which.add_argument("--all", action="store_true", help="export every row of the table")
    p.add_argument("--method", help="only the rows of this method")
    p.add_argument("--out", required=True, help="output folder (created)")
    p.add_argument("--mcap-points", choices=MCAP_POINTS, default="stream",
                   help="the JointTrajectory's points: the 1 kHz commands (default), or the trajectory's samples, "
                        "which ros2_control's joint_trajectory_controller interpolates into the same stream")
    p.set_defaults(func=_cmd_export)


def _cmd_export(args) -> int:
    request = ExportRequest(table=Path(args.table), tasks=Path(args.tasks), out=Path(args.out),
                            task_id=None if args.all else args.task, method=args.method,
                            mcap_points=args.mcap_points)
    outcomes = export_rows(request)
    refused = sum(bool(o.refused) for o in outcomes)
    print(f"{len(outcomes) - refused} of {len(outcomes)} requested rows exported to {request.out}"
          + (f"; {refused} refused" if refused else ""))
    return 1 if refused else 0
