"""Replay a recorded trajectory (see `pipeline.record`) in Rerun: the Panda model moving along it, the
scene, the TCP path and the torque as a percentage of each joint's limit.

Entity paths (all spatial data lives in the `panda_link0` frame, the SPEC world frame):

* `/panda/...`: the robot model from the recorded URDF (Rerun's URDF importer: `visual_geometries`,
  `collision_geometries` (hidden in the blueprint), static joint transforms on `/tf_static`).
* `/transforms/panda_joint1..7` (and `panda_finger_joint1/2`, at 0.04 m): per-sample `Transform3D`
  between the named link frames (`parent_frame` -> `child_frame`), which moves the model.
* `/panda/visual_geometries/panda_link{i}/visual_0`: per-sample `Asset3D` albedo, link i coloured by joint
  i's |tau| / tau_max in the bins 0-20-40-60-80-100 % (green #006837, #84CA66, #EFBF04, #F98E52,
  red #A50026; above 100 % is red too).
* `/world/joint_torque`: the same colours as points at the joint origins, labelled with the percentage.
* `/world/obstacles` (`Boxes3D`), `/world/tcp_path` (`LineStrips3D`), `/world/tcp` (current TCP point).
* `/torque_pct/joint1..7` (`Scalars`, 100 |tau| / tau_max) and `/torque_pct/limit` (the 100 % line).
* `/info`: the row's verdict (markdown `TextDocument`).

Timeline: `time`, a duration in seconds equal to the trajectory's own time t (starting at t_0, normally 0).

An exported 1 kHz command stream (`pipeline.export`: a `trajectory_msgs/msg/JointTrajectory` on
`/joint_trajectory`) replays the same way, one sample per command at its time_from_start; the torque is
the points' effort, or where they carry none that of SPEC section 2 at the payload of the file's
metadata (0 kg when it has none), and `/info` adds the stream's SPEC 8 verdict. A file of the
trajectory's samples (`export --mcap-points samples`) replays as the 1 kHz stream a controller
interpolates from them (the SPEC 8 reference stream), its torque computed at every command.
"""

from __future__ import annotations

import contextlib
import json
import os
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from pipeline.core.robot import ARM_JOINTS, FINGER_OPENING, NDOF, TAU_MAX, load_panda
from pipeline.core.tasks import Task, TaskFileError, parse_tasks
from pipeline.record import (
    FILE_METADATA_NAME,
    JOINT_STATES,
    TASKS_ATTACHMENT,
    TORQUE_FRACTION,
    TRAJECTORY_METADATA_PREFIX,
    URDF_ATTACHMENT,
    WORLD_FRAME,
    parse_metadata_strings,
)

TIMELINE = "time"
APPLICATION_ID = "supernominal_replay"

# Torque bins (fraction of the limit) and their colours, the paper's qualitative figure.
TORQUE_BIN_EDGES = (0.2, 0.4, 0.6, 0.8)
TORQUE_BIN_COLORS = ("#006837", "#84CA66", "#EFBF04", "#F98E52", "#A50026")
FINGER_JOINTS = ("panda_finger_joint1", "panda_finger_joint2")
SERIES_COLORS = ("#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b", "#e377c2")


def _rgb(hex_color: str) -> tuple[int, int, int]:
    h = hex_color.lstrip("#")
    return int(h[0:2], 16), int(h[2:4], 16), int(h[4:6], 16)


def torque_bin_colors(fraction: np.ndarray) -> np.ndarray:
    """RGB (..., 3) uint8 colour of |fraction| (torque / limit) by the 20 % bins."""
    idx = np.digitize(np.abs(np.asarray(fraction, dtype=float)), TORQUE_BIN_EDGES)
    palette = np.array([_rgb(c) for c in TORQUE_BIN_COLORS], dtype=np.uint8)
    return palette[idx]


# ----------------------------------------------------------------------------------------------------
# Reading a recording


@dataclass
class Recording:
    path: Path
    file_metadata: dict[str, str]
    entries: list[dict]
    tasks: dict[str, Task] = field(default_factory=dict)
    urdf_text: str | None = None


@dataclass
class RecordedTrajectory:
    entry: dict
    t: np.ndarray
    q: np.ndarray
    qd: np.ndarray
    effort: np.ndarray
    torque_fraction: np.ndarray
    log_time_ns: np.ndarray


def _open_reader(path: Path, f):
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    try:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        reader.get_summary()
    except Exception as exc:  # the mcap reader raises several unrelated types on garbage
        raise ValueError(f"replay: {path}: not an MCAP file ({exc})") from None
    return reader


def _check_path(mcap_path) -> Path:
    path = Path(mcap_path)
    if not path.exists():
        raise ValueError(f"replay: {path}: file not found")
    if not path.is_file():
        raise ValueError(f"replay: {path}: not a file")
    return path


def _attached_tasks(attachments: dict[str, bytes], path: Path) -> dict[str, Task]:
    """The task file attached to a recording or an exported stream, by task id ({} when there is none)."""
    if TASKS_ATTACHMENT not in attachments:
        return {}
    try:
        return {t.id: t for t in parse_tasks(json.loads(attachments[TASKS_ATTACHMENT].decode("utf-8")))}
    except (TaskFileError, ValueError) as exc:
        raise ValueError(f"replay: {path}: attachment '{TASKS_ATTACHMENT}' is malformed ({exc})") from None


def read_recording(mcap_path: str | os.PathLike) -> Recording:
    """Metadata, tasks and URDF of a recording; raises ValueError naming the file if it is not one."""
    path = _check_path(mcap_path)
    with open(path, "rb") as f:
        reader = _open_reader(path, f)
        try:
            metadata = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
            attachments = {a.name: bytes(a.data) for a in reader.iter_attachments()}
        except Exception as exc:
            raise ValueError(f"replay: {path}: unreadable MCAP ({exc})") from None
    if FILE_METADATA_NAME not in metadata:
        raise ValueError(f"replay: {path}: not a supernominal recording (no '{FILE_METADATA_NAME}' metadata record)")
    entries = sorted(
        (parse_metadata_strings(v) for k, v in metadata.items() if k.startswith(TRAJECTORY_METADATA_PREFIX)),
        key=lambda e: e.get("index", 0),
    )
    tasks = _attached_tasks(attachments, path)
    urdf = attachments.get(URDF_ATTACHMENT)
    return Recording(path, metadata[FILE_METADATA_NAME], entries, tasks,
                     urdf.decode("utf-8") if urdf is not None else None)


def select_entry(recording: Recording, task_id: str | None = None, method: str | None = None) -> dict:
    """The recorded trajectory of `task_id` (and `method`), default the first recorded one."""
    path = recording.path
    candidates = recording.entries
    if task_id is not None:
        candidates = [e for e in candidates if e["task_id"] == task_id]
        if not candidates:
            known = sorted({e["task_id"] for e in recording.entries})
            shown = ", ".join(known[:10]) + (", ..." if len(known) > 10 else "")
            raise ValueError(f"replay: {path}: unknown task id '{task_id}' (recorded: {shown or 'none'})")
    if method is not None:
        matching = [e for e in candidates if e["method"] == method]
        if not matching:
            methods = sorted({e["method"] for e in candidates})
            raise ValueError(f"replay: {path}: no trajectory with method '{method}'"
                             + (f" for task '{task_id}'" if task_id else "") + f" (recorded: {', '.join(methods)})")
        candidates = matching
    recorded = [e for e in candidates if e["recorded"]]
    if not recorded:
        if task_id is None and method is None:
            raise ValueError(f"replay: {path}: holds no recorded trajectory (metadata only)")
        e = candidates[0]
        raise ValueError(f"replay: {path}: task '{e['task_id']}' method '{e['method']}' has no recorded trajectory "
                         f"(success={e['success']}, failure: {e['failure'] or e['not_recorded_reason']})")
    return recorded[0]


def load_trajectory(mcap_path: str | os.PathLike, task_id: str | None = None, method: str | None = None,
                    recording: Recording | None = None) -> RecordedTrajectory:
    """Decode one recorded trajectory's joint states and torque fractions."""
    recording = recording or read_recording(mcap_path)
    entry = select_entry(recording, task_id, method)
    prefix = entry["topic_prefix"]
    js_topic, tf_topic = f"{prefix}/{JOINT_STATES}", f"{prefix}/{TORQUE_FRACTION}"
    stamps, q, qd, effort, fraction = [], [], [], [], []
    with open(recording.path, "rb") as f:
        reader = _open_reader(recording.path, f)
        for _, channel, message, decoded in reader.iter_decoded_messages(topics=[js_topic, tf_topic],
                                                                         log_time_order=True):
            if channel.topic == js_topic:
                names = list(decoded.name)
                order = [names.index(n) for n in ARM_JOINTS] if names != list(ARM_JOINTS) else list(range(NDOF))
                stamps.append(message.log_time)
                q.append(np.asarray(decoded.position, dtype=float)[order])
                qd.append(np.asarray(decoded.velocity, dtype=float)[order])
                effort.append(np.asarray(decoded.effort, dtype=float)[order])
            else:
                fraction.append(np.asarray(decoded.data, dtype=float))
    if not stamps:
        raise ValueError(f"replay: {recording.path}: topic '{js_topic}' has no messages")
    stamps = np.asarray(stamps, dtype=np.int64)
    effort = np.asarray(effort)
    fraction = np.asarray(fraction) if len(fraction) == len(stamps) else effort / TAU_MAX
    t = entry["t0_s"] + (stamps - entry["start_time_ns"]) / 1e9
    return RecordedTrajectory(entry, t, np.asarray(q), np.asarray(qd), effort, fraction, stamps)


def holds_joint_trajectory(mcap_path: str | os.PathLike) -> bool:
    """Whether an MCAP file carries a JointTrajectory (an exported command stream) rather than a recording."""
    from pipeline.export import JOINT_TRAJECTORY_SCHEMA

    path = _check_path(mcap_path)
    with open(path, "rb") as f:
        summary = _open_reader(path, f).get_summary()
    return summary is not None and any(s.name == JOINT_TRAJECTORY_SCHEMA for s in summary.schemas.values())


def load_exported_stream(mcap_path: str | os.PathLike, task_id: str | None = None,
                         method: str | None = None) -> tuple[Recording, RecordedTrajectory]:
    """An exported 1 kHz command stream as a one-trajectory recording: the JointTrajectory's points, their
    effort (the export's SPEC section 2 torque; computed at the metadata's payload for a file whose
    points carry none), the attached URDF and task. `task_id` / `method`, when given, must be the file's
    own."""
    from pipeline.core.dynamics import PayloadDynamics
    from pipeline.export import EXPORT_METADATA_NAME, JOINT_TRAJECTORY_TOPIC, read_stream_mcap

    path = _check_path(mcap_path)
    try:
        meta, stream, effort = read_stream_mcap(path)
    except ValueError as exc:
        raise ValueError(f"replay: {exc}") from None
    if meta.get("points") == "samples":  # the stream a controller interpolates from them, as checked
        from pipeline.core.execution import reference_stream

        stream, effort = reference_stream(stream.time, stream.q, stream.qd, stream.qdd), None
    with open(path, "rb") as f:
        reader = _open_reader(path, f)
        attachments = {a.name: bytes(a.data) for a in reader.iter_attachments()}
    tasks = _attached_tasks(attachments, path)
    own_task, own_method = meta.get("task_id", path.stem), meta.get("method", "exported stream")
    for asked, own, what in ((task_id, own_task, "task id"), (method, own_method, "method")):
        if asked is not None and asked != own:
            raise ValueError(f"replay: {path}: unknown {what} '{asked}' (the exported stream is '{own}')")
    payload = meta.get("payload_kg")
    duration = float(stream.time[-1] - stream.time[0])
    entry = {"index": 0, "task_id": own_task, "method": own_method, "payload_kg": payload,
             "success": meta.get("spec6_valid", True), "failure": meta.get("spec6_reason", ""),
             "plan_time_s": None, "max_payload_kg": None, "recorded": True, "not_recorded_reason": "",
             "topic_prefix": JOINT_TRAJECTORY_TOPIC, "n_samples": len(stream), "t0_s": float(stream.time[0]),
             "duration_s": duration, "start_time_ns": 0, "end_time_ns": int(round(duration * 1e9))}
    if "spec8_executable" in meta:
        entry.update(spec8_executable=meta["spec8_executable"], spec8_reason=meta.get("spec8_reason", ""),
                     spec8_worst={k[len("worst_"):]: v for k, v in meta.items() if k.startswith("worst_")},
                     torque_rate_ratio=meta.get("torque_rate_ratio"))
    if effort is None:
        effort = PayloadDynamics(load_panda()).torque(stream.q, stream.qd, stream.qdd, payload or 0.0)
    urdf = attachments.get(URDF_ATTACHMENT)
    recording = Recording(path, {"source": EXPORT_METADATA_NAME}, [entry], tasks,
                          urdf.decode("utf-8") if urdf is not None else None)
    traj = RecordedTrajectory(entry, stream.time, stream.q, stream.qd, effort, effort / TAU_MAX,
                              np.round(stream.time * 1e9).astype(np.int64))
    return recording, traj


# ----------------------------------------------------------------------------------------------------
# Rerun


def _ros_package_path_entry(urdf_path: str) -> str | None:
    """The folder holding the package (the first ancestor of the URDF with a package.xml), for package:// URIs."""
    d = Path(os.path.realpath(urdf_path)).parent
    for _ in range(8):
        if (d / "package.xml").is_file():
            return str(d.parent)
        if d.parent == d:
            break
        d = d.parent
    return None


@contextlib.contextmanager
def _ros_package_path(entry: str | None):
    old = os.environ.get("ROS_PACKAGE_PATH")
    if entry:
        os.environ["ROS_PACKAGE_PATH"] = entry if not old else f"{entry}{os.pathsep}{old}"
    try:
        yield
    finally:
        if entry:
            if old is None:
                os.environ.pop("ROS_PACKAGE_PATH", None)
            else:
                os.environ["ROS_PACKAGE_PATH"] = old


def blueprint():
    import rerun.blueprint as rrb

    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Spatial3DView(
                name="Panda (links coloured by |tau|/tau_max)",
                origin="/",
                contents=["+ /panda/**", "+ /world/**", "+ /transforms/**", "+ /tf_static",
                          "- /panda/collision_geometries/**"],
            ),
            rrb.Vertical(
                rrb.TimeSeriesView(name="|tau| / tau_max (%)", origin="/torque_pct"),
                rrb.TextDocumentView(name="trajectory", origin="/info"),
                row_shares=[3, 1],
            ),
            column_shares=[3, 2],
        ),
        rrb.TimePanel(timeline=TIMELINE),
        collapse_panels=False,
    )


def _info_markdown(entry: dict, task: Task | None) -> str:
    def fmt(v, unit=""):
        return "n/a" if v is None else f"{v:.4g}{unit}"

    lines = [
        f"### {entry['task_id']} / {entry['method']}",
        "",
        f"- verdict: **{'valid' if entry['success'] else 'failed'}**"
        + (f" ({entry['failure']})" if entry["failure"] else ""),
        f"- payload planned for: {fmt(entry['payload_kg'], ' kg')}",
        f"- max supported payload: {fmt(entry['max_payload_kg'], ' kg')}",
        f"- plan time: {fmt(entry['plan_time_s'], ' s')}",
        f"- samples: {entry['n_samples']}, duration {fmt(entry['duration_s'], ' s')}",
    ]
    if "spec8_executable" in entry:
        worst = ", ".join(f"{k} {v:.3g}" for k, v in entry.get("spec8_worst", {}).items())
        lines.append(f"- at 1 kHz (SPEC 8): **{'executable' if entry['spec8_executable'] else 'not executable'}**"
                     + (f" ({entry['spec8_reason']})" if entry.get("spec8_reason") else "")
                     + (f"; worst ratios: {worst}" if worst else ""))
    if task is not None:
        lines.append(f"- obstacles: {len(task.obstacles)} (table first)")
    return "\n".join(lines) + "\n"


def log_trajectory(rec, traj: RecordedTrajectory, urdf_text: str | None, task: Task | None) -> dict:
    """Log one trajectory to the Rerun recording stream `rec`; returns the entity paths logged."""
    import pinocchio as pin
    import rerun as rr

    panda = load_panda()
    n = len(traj.t)
    times = rr.TimeColumn(TIMELINE, duration=traj.t)
    entity_paths: dict[str, list[str]] = {}

    # Robot model (static) from the recorded URDF; meshes resolve through ROS_PACKAGE_PATH.
    with tempfile.TemporaryDirectory(prefix="supernominal-replay-") as tmp:
        urdf_file = Path(tmp) / URDF_ATTACHMENT
        urdf_file.write_text(urdf_text if urdf_text is not None else Path(panda.urdf_path).read_text(encoding="utf-8"),
                             encoding="utf-8")
        with _ros_package_path(_ros_package_path_entry(panda.urdf_path)):
            tree = rr.urdf.UrdfTree.from_file_path(urdf_file)
            tree.log_urdf_to_recording(rec)
    # The entity-path root and the robot's world frame coincide.
    rec.log("/transforms/world", rr.Transform3D(parent_frame="tf#/", child_frame=WORLD_FRAME), static=True)

    joint_paths = []
    for k, name in enumerate(ARM_JOINTS):
        joint = tree.get_joint_by_name(name)
        entity = f"/transforms/{name}"
        rec.send_columns(entity, indexes=[times], columns=joint.compute_transform_columns(traj.q[:, k], clamp=False))
        joint_paths.append(entity)
    rec.set_time(TIMELINE, duration=float(traj.t[0]))
    for name in FINGER_JOINTS:
        joint = tree.get_joint_by_name(name)
        if joint is not None:
            rec.log(f"/transforms/{name}", joint.compute_transform(FINGER_OPENING, clamp=False))
            joint_paths.append(f"/transforms/{name}")
    entity_paths["joint_transforms"] = joint_paths

    # Links coloured by the torque bin of their joint.
    colors = torque_bin_colors(traj.torque_fraction)  # (N, 7, 3)
    link_paths = []
    for k in range(NDOF):
        for vis in tree.get_visual_geometry_paths(f"panda_link{k + 1}"):
            rgba = np.concatenate([colors[:, k], np.full((n, 1), 255, dtype=np.uint8)], axis=1)
            rec.send_columns(vis, indexes=[times], columns=rr.Asset3D.columns(albedo_factor=rgba))
            link_paths.append(vis)
    entity_paths["link_colors"] = link_paths

    # Forward kinematics for the joint markers and the TCP path.
    model = panda.model
    data = model.createData()
    joint_pos = np.empty((n, NDOF, 3))
    tcp = np.empty((n, 3))
    for i in range(n):
        pin.framesForwardKinematics(model, data, traj.q[i])
        for k in range(NDOF):
            joint_pos[i, k] = data.oMi[k + 1].translation
        tcp[i] = data.oMf[panda.tcp_frame_id].translation

    # World-frame entities are placed in the robot's base frame explicitly.
    world_entities = ["/world/joint_torque", "/world/tcp_path", "/world/tcp"]
    if task is not None and task.obstacles:
        world_entities.append("/world/obstacles")
    for path in world_entities:
        rec.log(path, rr.CoordinateFrame(WORLD_FRAME), static=True)
    pct = 100.0 * np.abs(traj.torque_fraction)
    rec.log("/world/joint_torque", rr.Points3D.from_fields(radii=0.03), static=True)
    rec.send_columns(
        "/world/joint_torque", indexes=[times],
        columns=rr.Points3D.columns(
            positions=joint_pos.reshape(-1, 3),
            colors=colors.reshape(-1, 3),
            labels=[f"J{k + 1} {pct[i, k]:.0f}%" for i in range(n) for k in range(NDOF)],
        ).partition([NDOF] * n),
    )
    rec.log("/world/tcp_path", rr.LineStrips3D([tcp], colors=[(60, 60, 60)], radii=0.004), static=True)
    rec.send_columns("/world/tcp", indexes=[times],
                     columns=rr.Points3D.columns(positions=tcp).partition([1] * n))
    rec.log("/world/tcp", rr.Points3D.from_fields(radii=0.012, colors=[(20, 20, 20)]), static=True)
    if task is not None and task.obstacles:
        rec.log("/world/obstacles", rr.Boxes3D(
            centers=[b.center for b in task.obstacles],
            half_sizes=[b.half_extents for b in task.obstacles],
            quaternions=[rr.Quaternion(xyzw=b.quaternion_xyzw) for b in task.obstacles],
            colors=[(150, 150, 160, 255)] + [(200, 120, 60, 255)] * (len(task.obstacles) - 1),
            fill_mode="solid",
            labels=["table"] + [f"obstacle {i}" for i in range(1, len(task.obstacles))],
        ), static=True)
    entity_paths["world"] = world_entities

    # Torque time series.
    series = []
    for k in range(NDOF):
        entity = f"/torque_pct/joint{k + 1}"
        rec.log(entity, rr.SeriesLines(names=f"joint {k + 1}", colors=_rgb(SERIES_COLORS[k]), widths=2.0), static=True)
        rec.send_columns(entity, indexes=[times], columns=rr.Scalars.columns(scalars=pct[:, k]))
        series.append(entity)
    rec.log("/torque_pct/limit", rr.SeriesLines(names="limit (100 %)", colors=(120, 120, 120), widths=1.0),
            static=True)
    rec.send_columns("/torque_pct/limit", indexes=[rr.TimeColumn(TIMELINE, duration=[traj.t[0], traj.t[-1]])],
                     columns=rr.Scalars.columns(scalars=[100.0, 100.0]))
    entity_paths["torque_pct"] = series + ["/torque_pct/limit"]

    rec.log("/info", rr.TextDocument(_info_markdown(traj.entry, task), media_type=rr.MediaType.MARKDOWN), static=True)
    entity_paths["info"] = ["/info"]
    return entity_paths


def replay(mcap_path: str | os.PathLike, task_id: str | None = None, save: str | os.PathLike | None = None,
           web: bool = False, *, method: str | None = None, open_browser: bool = True,
           block: bool = True) -> dict:
    """Log one recorded trajectory of `mcap_path` (or the exported command stream it holds) to Rerun.

    `task_id` (and `method`) pick the trajectory; default the first recorded one. `save` writes an .rrd
    file; `web` hosts a gRPC server and the web viewer (and, with `block`, keeps serving until Ctrl-C);
    with neither, a native viewer is spawned. Raises ValueError naming the input on a missing file, a file
    that is not a recording, or an unknown task id / method. Returns what was logged (task, method,
    samples, entity paths, the viewer URL when serving, and the `rr.RecordingStream` under "recording":
    with `web=True, block=False` the server lives as long as that stream is referenced)."""
    import rerun as rr

    if holds_joint_trajectory(mcap_path):
        recording, traj = load_exported_stream(mcap_path, task_id, method)
    else:
        recording = read_recording(mcap_path)
        traj = load_trajectory(mcap_path, task_id, method, recording=recording)
    entry = traj.entry
    bp = blueprint()
    rec = rr.RecordingStream(APPLICATION_ID, recording_id=f"{entry['task_id']}/{entry['method']}/{entry['index']}")
    rec.send_recording_name(f"{entry['task_id']} {entry['method']}")
    sinks = []
    if save is not None:
        save = Path(save)
        save.parent.mkdir(parents=True, exist_ok=True)
        sinks.append(rr.FileSink(str(save)))
    server = None
    if web:
        server = rr.GrpcServerSink()
        sinks.append(server)
    if sinks:
        rec.set_sinks(*sinks, default_blueprint=bp)
    else:
        rec.spawn(default_blueprint=bp)

    entity_paths = log_trajectory(rec, traj, recording.urdf_text, recording.tasks.get(entry["task_id"]))
    rec.flush()
    result = {"task_id": entry["task_id"], "method": entry["method"], "n_samples": len(traj.t),
              "entity_paths": entity_paths, "save": str(save) if save is not None else None, "url": None,
              "recording": rec}
    if server is not None:
        result["url"] = server.uri
        rr.serve_web_viewer(connect_to=server.uri, open_browser=open_browser)
        if block:
            print(f"serving the Rerun web viewer for {entry['task_id']} / {entry['method']} "
                  f"(data at {server.uri}); Ctrl-C to stop", flush=True)
            with contextlib.suppress(KeyboardInterrupt):
                while True:
                    time.sleep(1.0)
    if server is None or block:
        rec.disconnect()  # closes the file sink (writes the .rrd footer)
    return result


def register_cli(sub) -> None:
    p = sub.add_parser("replay", help="replay a recorded trajectory in Rerun (robot, obstacles, torque overlays)")
    p.add_argument("mcap", help="recording written by `plan --record` or the evaluate stage, or a stream written "
                                "by `export` (JointTrajectory)")
    p.add_argument("--task", help="task id to show (default: the first recorded trajectory)")
    p.add_argument("--method", help="method to show when a task was recorded for several")
    p.add_argument("--save", help="write an .rrd file instead of opening a viewer")
    p.add_argument("--web", action="store_true", help="serve the Rerun web viewer")
    p.set_defaults(func=_cmd_replay)


def _cmd_replay(args) -> int:
    result = replay(args.mcap, task_id=args.task, save=args.save, web=args.web, method=args.method)
    shown = {k: v for k, v in result.items() if isinstance(v, (str, int, float, bool))}
    print(f"replayed {args.mcap}: {shown}")
    return 0
