"""MCAP recordings of planned trajectories (ROS 2 profile, CDR-encoded), self-contained and viewable in
Foxglove or Rerun without this package.

Layout of one file (`FORMAT` below):

* `/robot_description` (`std_msgs/msg/String`, one message at log time 0): the Panda URDF text
  (the file at `load_panda().urdf_path`). Rerun (`rerun mcap convert -d ros2msg -d urdf ...`) and
  Foxglove build the robot model from this topic; meshes are `package://example-robot-data/...` URIs,
  resolved by the viewer through `ROS_PACKAGE_PATH` (the `share` folder of example-robot-data).
* `/tf_static` (`tf2_msgs/msg/TFMessage`, one message at 0): the URDF's fixed joints (link7 -> link8 ->
  hand -> hand_tcp) and the two finger joints locked at 0.04 m (SPEC section 1).
* `/tf` (`tf2_msgs/msg/TFMessage`, one message per sample): `panda_link{i-1}` -> `panda_link{i}` for the
  seven arm joints, so the model moves in a viewer that only knows ROS conventions.
* Per recorded trajectory, under `PREFIX = /<task_id>/<method>` (both sanitized to ROS 2 name tokens,
  `[A-Za-z0-9_]`, not starting with a digit; a `_2`, `_3` ... suffix keeps prefixes unique):
  - `PREFIX/joint_states` (`sensor_msgs/msg/JointState`): name = panda_joint1..7, position = q,
    velocity = qd, effort = the SPEC section 2 torque with the row's payload and friction
    (`PayloadDynamics.torque`);
  - `PREFIX/torque_fraction` (`std_msgs/msg/Float64MultiArray`, one dimension labelled `joint`, size 7):
    signed `tau / tau_max` per joint (|value| <= 1 is the torque limit);
  - `PREFIX/info` (`std_msgs/msg/String`, one message at the trajectory's first sample): JSON with the
    row's verdict and the fields of its metadata record.
* Metadata records: `supernominal` (file level: format, time convention, joint names, tau_max, ...) and
  one `trajectory/NNNN` per input row, in input order, including rows whose trajectory is null (these
  are recorded as metadata only: task id, method, payload, verdict, failure reason, ...).
* Attachments: `panda.urdf` (the URDF) and `tasks.json` (a SPEC section 4 task file holding every task
  referenced by a row: start, goal, payload and the obstacles, i.e. the scene).

Timestamps: trajectories are *stacked*. The first recorded trajectory starts at log time 0 and each
next one starts `GAP_S` (1 s) after the previous one's last sample, so the whole file plays back as one
sequence (needed for `/tf`, whose frames all trajectories share). Sample i of a trajectory has
`log_time = publish_time = header.stamp = start_time_ns + round((t_i - t_0) * 1e9)`; `start_time_ns`,
`end_time_ns` and `t0_s` are in its metadata record, so trajectory time is
`t = t0_s + (log_time - start_time_ns) / 1e9`.
"""

from __future__ import annotations

import json
import math
import os
import re
import uuid
import xml.etree.ElementTree as ET
from collections.abc import Iterable, Mapping
from pathlib import Path

import numpy as np

from pipeline.core.robot import ARM_JOINTS, FINGER_OPENING, NDOF, TAU_MAX, load_panda
from pipeline.core.tasks import TASKS_FORMAT, Task

FORMAT = "supernominal-mcap/1"
GAP_S = 1.0
TIME_CONVENTION = (
    "stacked: the first recorded trajectory starts at log_time 0 ns, each next one GAP_S after the previous "
    "one's last sample; sample i: log_time = publish_time = header.stamp = start_time_ns + round((t_i - t0_s) * 1e9)"
)
FILE_METADATA_NAME = "supernominal"
TRAJECTORY_METADATA_PREFIX = "trajectory/"
URDF_ATTACHMENT = "panda.urdf"
TASKS_ATTACHMENT = "tasks.json"
ROBOT_DESCRIPTION_TOPIC = "/robot_description"
TF_TOPIC = "/tf"
TF_STATIC_TOPIC = "/tf_static"
JOINT_STATES = "joint_states"
TORQUE_FRACTION = "torque_fraction"
INFO = "info"
WORLD_FRAME = "panda_link0"

# ROS 2 message definitions (msgdef text, dependencies concatenated as rosbag2 writes them).
_SEP = "=" * 80 + "\n"
_TIME_DEF = "MSG: builtin_interfaces/Time\nint32 sec\nuint32 nanosec\n"
_HEADER_DEF = "MSG: std_msgs/Header\nbuiltin_interfaces/Time stamp\nstring frame_id\n"

JOINT_STATE_MSGDEF = (
    "std_msgs/Header header\n\nstring[] name\nfloat64[] position\nfloat64[] velocity\nfloat64[] effort\n"
    + _SEP + _HEADER_DEF + _SEP + _TIME_DEF
)
FLOAT64_MULTI_ARRAY_MSGDEF = (
    "MultiArrayLayout layout\nfloat64[] data\n"
    + _SEP + "MSG: std_msgs/MultiArrayLayout\nMultiArrayDimension[] dim\nuint32 data_offset\n"
    + _SEP + "MSG: std_msgs/MultiArrayDimension\nstring label\nuint32 size\nuint32 stride\n"
)
STRING_MSGDEF = "string data\n"
TF_MESSAGE_MSGDEF = (
    "geometry_msgs/TransformStamped[] transforms\n"
    + _SEP + "MSG: geometry_msgs/TransformStamped\nstd_msgs/Header header\nstring child_frame_id\nTransform transform\n"
    + _SEP + _HEADER_DEF
    + _SEP + _TIME_DEF
    + _SEP + "MSG: geometry_msgs/Transform\nVector3 translation\nQuaternion rotation\n"
    + _SEP + "MSG: geometry_msgs/Vector3\nfloat64 x\nfloat64 y\nfloat64 z\n"
    + _SEP + "MSG: geometry_msgs/Quaternion\nfloat64 x 0\nfloat64 y 0\nfloat64 z 0\nfloat64 w 1\n"
)


# ----------------------------------------------------------------------------------------------------
# URDF kinematics (for /tf and /tf_static), straight from the URDF text.


def _quat_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product of xyzw quaternions, broadcasting over leading axes."""
    ax, ay, az, aw = np.moveaxis(np.asarray(a, dtype=float), -1, 0)
    bx, by, bz, bw = np.moveaxis(np.asarray(b, dtype=float), -1, 0)
    return np.stack(
        [
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
            aw * bw - ax * bx - ay * by - az * bz,
        ],
        axis=-1,
    )


def _rpy_to_quat(r: float, p: float, y: float) -> np.ndarray:
    """URDF fixed-axis roll-pitch-yaw (R = Rz(y) Ry(p) Rx(r)) as an xyzw quaternion."""
    qx = np.array([math.sin(r / 2), 0.0, 0.0, math.cos(r / 2)])
    qy = np.array([0.0, math.sin(p / 2), 0.0, math.cos(p / 2)])
    qz = np.array([0.0, 0.0, math.sin(y / 2), math.cos(y / 2)])
    return _quat_mul(qz, _quat_mul(qy, qx))


def _quat_rotate(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Rotate vectors v (..., 3) by xyzw quaternions q (..., 4)."""
    u, w = q[..., :3], q[..., 3:4]
    t = 2.0 * np.cross(u, v)
    return v + w * t + np.cross(u, t)


class UrdfJoint:
    def __init__(self, name: str, kind: str, parent: str, child: str, xyz, rpy, axis):
        self.name, self.kind, self.parent, self.child = name, kind, parent, child
        self.xyz = np.asarray(xyz, dtype=float)
        self.quat = _rpy_to_quat(*rpy)
        axis = np.asarray(axis, dtype=float)
        self.axis = axis / np.linalg.norm(axis)

    def transforms(self, values: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Parent-link -> child-link (translations (N, 3), xyzw quaternions (N, 4)) at joint values (N,)."""
        values = np.asarray(values, dtype=float).reshape(-1)
        n = len(values)
        if self.kind in ("revolute", "continuous"):
            half = 0.5 * values[:, None]
            q_axis = np.concatenate([np.sin(half) * self.axis, np.cos(half)], axis=1)
            return np.repeat(self.xyz[None], n, axis=0), _quat_mul(self.quat[None], q_axis)
        quat = np.repeat(self.quat[None], n, axis=0)
        if self.kind == "prismatic":
            return self.xyz[None] + _quat_rotate(quat, values[:, None] * self.axis[None]), quat
        return np.repeat(self.xyz[None], n, axis=0), quat


def parse_urdf_joints(urdf_text: str) -> dict[str, UrdfJoint]:
    """Joints of a URDF by name (origin, axis, parent and child link)."""
    root = ET.fromstring(urdf_text)
    joints = {}
    for el in root.iter("joint"):
        origin = el.find("origin")
        xyz = [float(v) for v in (origin.get("xyz", "0 0 0") if origin is not None else "0 0 0").split()]
        rpy = [float(v) for v in (origin.get("rpy", "0 0 0") if origin is not None else "0 0 0").split()]
        axis_el = el.find("axis")
        axis = [float(v) for v in (axis_el.get("xyz", "1 0 0") if axis_el is not None else "1 0 0").split()]
        joints[el.get("name")] = UrdfJoint(
            el.get("name"), el.get("type"), el.find("parent").get("link"), el.find("child").get("link"),
            xyz, rpy, axis,
        )
    return joints


def static_transforms(joints: Mapping[str, UrdfJoint]) -> list[tuple[str, str, np.ndarray, np.ndarray]]:
    """(parent, child, translation, quaternion xyzw) of every non-arm joint: fixed ones, fingers locked."""
    out = []
    for j in joints.values():
        if j.name in ARM_JOINTS:
            continue
        value = FINGER_OPENING if j.kind == "prismatic" else 0.0
        trans, quat = j.transforms(np.array([value]))
        out.append((j.parent, j.child, trans[0], quat[0]))
    return out


def arm_transforms(joints: Mapping[str, UrdfJoint], q: np.ndarray) -> list[tuple[str, str, np.ndarray, np.ndarray]]:
    """Per arm joint: (parent, child, translations (N, 3), quaternions (N, 4)) at configurations q (N, 7)."""
    q = np.atleast_2d(np.asarray(q, dtype=float))
    out = []
    for k, name in enumerate(ARM_JOINTS):
        j = joints[name]
        trans, quat = j.transforms(q[:, k])
        out.append((j.parent, j.child, trans, quat))
    return out


# ----------------------------------------------------------------------------------------------------
# Helpers


def topic_token(text: str) -> str:
    """A ROS 2 topic-name token for an arbitrary id: [A-Za-z0-9_], not starting with a digit, not empty."""
    token = re.sub(r"[^A-Za-z0-9_]", "_", str(text))
    if not token:
        token = "_"
    if token[0].isdigit():
        token = "_" + token
    return token


def _stamp(ns: int) -> dict:
    return {"sec": int(ns // 1_000_000_000), "nanosec": int(ns % 1_000_000_000)}


def _float_or_none(value) -> float | None:
    if value is None:
        return None
    try:
        return float(value)
    except (TypeError, ValueError):
        return None


def _json_number(value: float | None) -> str:
    """Metadata values are strings: numbers as JSON (repr, exact round trip), missing/NaN as 'null'."""
    if value is None or not math.isfinite(value):
        return "null"
    return repr(float(value))


def _trajectory_arrays(row: Mapping) -> tuple[tuple[np.ndarray, ...] | None, str]:
    """(t, q, qd, qdd) as arrays when the row carries a recordable trajectory, else (None, reason)."""
    fields = [row.get(k) for k in ("t", "q", "qd", "qdd")]
    if any(f is None for f in fields):
        return None, "no trajectory"
    try:
        t = np.asarray(fields[0], dtype=float).reshape(-1)
        q, qd, qdd = (np.asarray(f, dtype=float) for f in fields[1:])
    except (TypeError, ValueError) as exc:
        return None, f"trajectory columns not numeric ({exc})"
    n = len(t)
    if n == 0:
        return None, "no trajectory"
    for name, arr in (("q", q), ("qd", qd), ("qdd", qdd)):
        if arr.shape != (n, NDOF):
            return None, f"column '{name}' has shape {arr.shape}, expected ({n}, {NDOF})"
    if not np.all(np.isfinite(t)) or np.any(np.diff(t) < 0):
        return None, "column 't' is not finite and non-decreasing"
    return (t, q, qd, qdd), ""


def tasks_document(tasks: Iterable[Task]) -> dict:
    return {"format": TASKS_FORMAT, "tasks": [t.to_json() for t in tasks]}


# ----------------------------------------------------------------------------------------------------
# Writing


def record_trajectories(path: str | os.PathLike, rows: Iterable[Mapping], tasks: Mapping[str, Task],
                        *, gap_s: float = GAP_S) -> list[dict]:
    """Write the trajectories of `rows` (dicts with the SPEC section 5 keys) to one MCAP file at `path`,
    atomically (a temporary file in the same folder, then `os.replace`).

    `tasks` maps task id -> Task; every row's task must be there (its obstacles are the scene). Rows whose
    trajectory columns are null (or unusable: wrong shapes, non-finite or decreasing t) are recorded as
    metadata only. Returns the metadata written per row (the `trajectory/NNNN` records, decoded)."""
    from mcap_ros2.writer import Writer

    from pipeline.core.dynamics import PayloadDynamics

    path = Path(path)
    rows = list(rows)
    for i, row in enumerate(rows):
        for key in ("task_id", "method"):
            if not isinstance(row.get(key), str):
                raise ValueError(f"record {path}: row {i}: field '{key}' missing or not a string")
        if row["task_id"] not in tasks:
            raise ValueError(f"record {path}: row {i}: task '{row['task_id']}' is not among the given tasks")

    panda = load_panda()
    urdf_text = Path(panda.urdf_path).read_text(encoding="utf-8")
    joints = parse_urdf_joints(urdf_text)
    dynamics = PayloadDynamics(panda)
    gap_ns = int(round(gap_s * 1e9))

    used_tasks: dict[str, Task] = {}
    for row in rows:
        used_tasks.setdefault(row["task_id"], tasks[row["task_id"]])

    path.parent.mkdir(parents=True, exist_ok=True)
    # A unique sibling name opened exclusively (not mkstemp: the result keeps the umask's permissions).
    tmp = path.parent / f".{path.name}.{os.getpid()}.{uuid.uuid4().hex}.tmp"
    entries: list[dict] = []
    try:
        with open(tmp, "xb") as f:
            writer = Writer(f)
            s_joint_state = writer.register_msgdef("sensor_msgs/msg/JointState", JOINT_STATE_MSGDEF)
            s_array = writer.register_msgdef("std_msgs/msg/Float64MultiArray", FLOAT64_MULTI_ARRAY_MSGDEF)
            s_string = writer.register_msgdef("std_msgs/msg/String", STRING_MSGDEF)
            s_tf = writer.register_msgdef("tf2_msgs/msg/TFMessage", TF_MESSAGE_MSGDEF)

            writer.add_attachment(0, 0, URDF_ATTACHMENT, "application/xml", urdf_text.encode("utf-8"))
            writer.add_attachment(0, 0, TASKS_ATTACHMENT, "application/json",
                                  (json.dumps(tasks_document(used_tasks.values()), indent=1) + "\n").encode("utf-8"))
            writer.write_message(ROBOT_DESCRIPTION_TOPIC, s_string, {"data": urdf_text}, log_time=0)
            writer.write_message(TF_STATIC_TOPIC, s_tf, {"transforms": [
                _transform_stamped(0, parent, child, trans, quat)
                for parent, child, trans, quat in static_transforms(joints)
            ]}, log_time=0)

            cursor_ns = 0
            prefixes: set[str] = set()
            for index, row in enumerate(rows):
                arrays, skip_reason = _trajectory_arrays(row)
                entry = {
                    "index": index,
                    "task_id": row["task_id"],
                    "method": row["method"],
                    "payload_kg": _float_or_none(row.get("payload_kg")),
                    "success": bool(row.get("success", False)),
                    "failure": str(row.get("failure") or ""),
                    "plan_time_s": _float_or_none(row.get("plan_time_s")),
                    "max_payload_kg": _float_or_none(row.get("max_payload_kg")),
                    "recorded": arrays is not None,
                    "not_recorded_reason": skip_reason,
                    "topic_prefix": "",
                    "n_samples": 0,
                    "t0_s": None,
                    "duration_s": None,
                    "start_time_ns": None,
                    "end_time_ns": None,
                }
                if arrays is not None:
                    t, q, qd, qdd = arrays
                    payload = entry["payload_kg"] if entry["payload_kg"] is not None else 0.0
                    tau = dynamics.torque(q, qd, qdd, payload)
                    fraction = tau / TAU_MAX
                    prefix = f"/{topic_token(row['task_id'])}/{topic_token(row['method'])}"
                    base, k = prefix, 2
                    while prefix in prefixes:
                        prefix, k = f"{base}_{k}", k + 1
                    prefixes.add(prefix)
                    stamps = cursor_ns + np.round((t - t[0]) * 1e9).astype(np.int64)
                    entry.update(topic_prefix=prefix, n_samples=len(t), t0_s=float(t[0]),
                                 duration_s=float(t[-1] - t[0]), start_time_ns=int(stamps[0]),
                                 end_time_ns=int(stamps[-1]))
                    writer.write_message(f"{prefix}/{INFO}", s_string, {"data": json.dumps(entry)},
                                         log_time=int(stamps[0]))
                    arm = arm_transforms(joints, q)
                    for i, ns in enumerate(stamps):
                        ns = int(ns)
                        header = {"stamp": _stamp(ns), "frame_id": ""}
                        writer.write_message(f"{prefix}/{JOINT_STATES}", s_joint_state, {
                            "header": header,
                            "name": list(ARM_JOINTS),
                            "position": q[i].tolist(),
                            "velocity": qd[i].tolist(),
                            "effort": tau[i].tolist(),
                        }, log_time=ns, sequence=i)
                        writer.write_message(f"{prefix}/{TORQUE_FRACTION}", s_array, {
                            "layout": {"dim": [{"label": "joint", "size": NDOF, "stride": NDOF}], "data_offset": 0},
                            "data": fraction[i].tolist(),
                        }, log_time=ns, sequence=i)
                        writer.write_message(TF_TOPIC, s_tf, {"transforms": [
                            _transform_stamped(ns, parent, child, trans[i], quat[i])
                            for parent, child, trans, quat in arm
                        ]}, log_time=ns)
                    cursor_ns = int(stamps[-1]) + gap_ns
                entries.append(entry)
                writer.add_metadata(f"{TRAJECTORY_METADATA_PREFIX}{index:04d}", _metadata_strings(entry))

            writer.add_metadata(FILE_METADATA_NAME, {
                "format": FORMAT,
                "time_convention": TIME_CONVENTION,
                "gap_s": repr(float(gap_s)),
                "world_frame": WORLD_FRAME,
                "joint_names": json.dumps(list(ARM_JOINTS)),
                "tau_max": json.dumps(TAU_MAX.tolist()),
                "effort": ("SPEC section 2 torque (RNEA with the payload as a point mass at panda_hand_tcp, "
                           "plus Gaz friction), N m"),
                "torque_fraction": "signed effort / tau_max per joint",
                "trajectory_count": str(len(entries)),
                "recorded_count": str(sum(e["recorded"] for e in entries)),
                "urdf_attachment": URDF_ATTACHMENT,
                "tasks_attachment": TASKS_ATTACHMENT,
                "topics_per_trajectory": json.dumps([JOINT_STATES, TORQUE_FRACTION, INFO]),
            })
            writer.finish()
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    return entries


def _transform_stamped(ns: int, parent: str, child: str, trans: np.ndarray, quat: np.ndarray) -> dict:
    return {
        "header": {"stamp": _stamp(ns), "frame_id": parent},
        "child_frame_id": child,
        "transform": {
            "translation": {"x": float(trans[0]), "y": float(trans[1]), "z": float(trans[2])},
            "rotation": {"x": float(quat[0]), "y": float(quat[1]), "z": float(quat[2]), "w": float(quat[3])},
        },
    }


def _metadata_strings(entry: Mapping) -> dict[str, str]:
    out = {}
    for key, value in entry.items():
        if isinstance(value, bool):
            out[key] = "true" if value else "false"
        elif isinstance(value, str):
            out[key] = value
        elif isinstance(value, int):
            out[key] = str(value)
        else:
            out[key] = _json_number(value)
    return out


def parse_metadata_strings(data: Mapping[str, str]) -> dict:
    """Inverse of the per-trajectory metadata encoding (see `record_trajectories`)."""
    out: dict = {}
    for key, value in data.items():
        if key in ("task_id", "method", "failure", "not_recorded_reason", "topic_prefix"):
            out[key] = value
        elif key in ("success", "recorded"):
            out[key] = value == "true"
        elif key in ("index", "n_samples"):
            out[key] = int(value)
        elif key in ("start_time_ns", "end_time_ns"):
            out[key] = None if value == "null" else int(value)
        else:
            out[key] = None if value == "null" else float(value)
    return out


def record_table(parquet_path: str | os.PathLike, tasks_json_path: str | os.PathLike,
                 out_path: str | os.PathLike) -> list[dict]:
    """Record every row of a SPEC section 5 Parquet table, with the tasks of a SPEC section 4 file."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    from pipeline.core.tasks import load_tasks

    parquet_path = Path(parquet_path)
    if not parquet_path.is_file():
        raise ValueError(f"trajectory table {parquet_path}: not found")
    try:
        table = pq.read_table(parquet_path)
    except (OSError, pa.ArrowException) as exc:
        raise ValueError(f"trajectory table {parquet_path}: not a readable Parquet file ({exc})") from None
    missing = [c for c in ("task_id", "method", "t", "q", "qd", "qdd") if c not in table.column_names]
    if missing:
        raise ValueError(f"trajectory table {parquet_path}: missing column(s) {', '.join(missing)}")
    tasks = {t.id: t for t in load_tasks(tasks_json_path)}
    return record_trajectories(out_path, table.to_pylist(), tasks)
