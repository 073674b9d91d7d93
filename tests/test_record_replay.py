"""MCAP recording (pipeline.record) and Rerun replay (pipeline.replay) of real trajectories.

The trajectories are rest-to-rest quintic profiles with exact qd, qdd; the efforts in the file are checked
against the independent torque model of conftest.py, the /tf stream against Pinocchio's forward
kinematics, and the Rerun outputs with the `rerun` CLI of the virtualenv (`rrd verify`, `rrd print`,
`mcap convert`) and Rerun's own .rrd reader."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pinocchio as pin
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory

from pipeline.core.dynamics import PayloadDynamics
from pipeline.core.robot import load_panda
from pipeline.core.scene import Box
from pipeline.core.tasks import Task, load_tasks, parse_tasks, save_tasks
from pipeline.record import record_table, record_trajectories
from pipeline.replay import read_recording, replay

SPEC_TAU_MAX = np.array([87.0, 87.0, 87.0, 87.0, 12.0, 12.0, 12.0])  # SPEC section 1
RERUN = str(Path(sys.executable).with_name("rerun"))
Q_DEFAULT = np.array([0.0, -0.785398, 0.0, -2.35619, 0.0, 1.5707, 0.785398])
TABLE = Box(center=(0.35, 0.0, -0.025), half_extents=(0.65, 0.8, 0.025))
JOINTS = [f"panda_joint{i}" for i in range(1, 8)]
PALETTE = {0: (0x00, 0x68, 0x37), 1: (0x84, 0xCA, 0x66), 2: (0xEF, 0xBF, 0x04), 3: (0xF9, 0x8E, 0x52),
           4: (0xA5, 0x00, 0x26)}


def quintic(q0, q1, duration, n):
    """Rest-to-rest quintic from q0 to q1: (t, q, qd, qdd) with exact derivatives."""
    t = np.linspace(0.0, duration, n)
    s = t / duration
    p = 10 * s**3 - 15 * s**4 + 6 * s**5
    dp = (30 * s**2 - 60 * s**3 + 30 * s**4) / duration
    ddp = (60 * s - 180 * s**2 + 120 * s**3) / duration**2
    d = np.asarray(q1) - np.asarray(q0)
    return t, q0 + p[:, None] * d, dp[:, None] * d, ddp[:, None] * d


def row(task_id, method, payload, traj=None, success=True, failure="", max_payload=8.5):
    t, q, qd, qdd = traj if traj is not None else (None, None, None, None)
    return {"task_id": task_id, "method": method, "payload_kg": payload, "success": success, "failure": failure,
            "plan_time_s": 0.25, "t": None if t is None else t.tolist(), "q": None if q is None else q.tolist(),
            "qd": qd, "qdd": qdd, "max_payload_kg": max_payload}


def env_with_package_path():
    urdf = os.path.realpath(load_panda().urdf_path)
    env = dict(os.environ)
    env["ROS_PACKAGE_PATH"] = urdf.split("/example-robot-data/")[0]
    return env


def read_mcap(path):
    """(messages by topic: list of (log_time, decoded)), metadata by name, attachments by name)."""
    topics: dict[str, list] = {}
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for _, channel, message, decoded in reader.iter_decoded_messages(log_time_order=True):
            topics.setdefault(channel.topic, []).append((message, decoded))
        metadata = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
        attachments = {a.name: (a.media_type, bytes(a.data)) for a in reader.iter_attachments()}
    return topics, metadata, attachments


def rrd_chunks(path, entity):
    import rerun.chunk as rc

    return [c for c in rc.RrdReader(path).stream().to_chunks() if c.entity_path == entity]


def column_values(chunks, component, index="time"):
    """(index values in ns, component rows) of an entity's temporal chunks, sorted by index."""
    rows = []
    for c in chunks:
        rb = c.to_record_batch()
        if component not in rb.schema.names or index not in rb.schema.names:
            continue
        rows += list(zip(rb.column(index).cast(pa.int64()).to_pylist(), rb.column(component).to_pylist()))
    rows.sort(key=lambda r: r[0])
    return [r[0] for r in rows], [r[1] for r in rows]


def static_values(chunks, component):
    for c in chunks:
        rb = c.to_record_batch()
        if c.is_static and component in rb.schema.names:
            return rb.column(component).to_pylist()[-1]
    raise AssertionError(f"no static {component}")


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    q_a1 = Q_DEFAULT + np.array([0.5, 0.25, -0.3, 0.35, 0.4, -0.25, 0.6])
    traj_a = quintic(Q_DEFAULT, q_a1, 2.0, 32)
    q_b0 = Q_DEFAULT + np.array([-0.4, 0.1, 0.2, -0.2, -0.3, 0.3, -0.5])
    traj_b = quintic(q_b0, Q_DEFAULT, 1.5, 20)
    tasks = {
        "t0001": Task("t0001", Q_DEFAULT, q_a1, 6.0, [TABLE]),
        "t0002": Task("t0002", q_b0, Q_DEFAULT, 3.0,
                      [TABLE, Box((0.5, 0.2, 0.1), (0.05, 0.05, 0.1), (0.0, 0.0, 0.3826834, 0.9238795))]),
    }
    rows = [
        row("t0001", "diffusion-ddim/one-hot", 6.0, traj_a),
        row("t0002", "slsqp", 3.0, None, success=False, failure="torque limit at joint 2", max_payload=-1.0),
        row("t0002", "plan-filter", 3.0, traj_b),
    ]
    path = tmp_path_factory.mktemp("rec") / "trajectories.mcap"
    entries = record_trajectories(path, rows, tasks)
    return {"path": path, "rows": rows, "tasks": tasks, "entries": entries, "trajs": {"t0001": traj_a, "t0002": traj_b}}


def test_mcap_joint_states_round_trip(recorded, reference_torque):
    topics, _, _ = read_mcap(recorded["path"])
    entries = recorded["entries"]
    assert [e["recorded"] for e in entries] == [True, False, True]
    assert entries[0]["topic_prefix"] == "/t0001/diffusion_ddim_one_hot"
    assert entries[2]["topic_prefix"] == "/t0002/plan_filter"
    for entry, task_id, payload in ((entries[0], "t0001", 6.0), (entries[2], "t0002", 3.0)):
        t, q, qd, qdd = recorded["trajs"][task_id]
        msgs = topics[entry["topic_prefix"] + "/joint_states"]
        assert len(msgs) == len(t)
        pos = np.array([d.position for _, d in msgs])
        vel = np.array([d.velocity for _, d in msgs])
        eff = np.array([d.effort for _, d in msgs])
        assert all(list(d.name) == JOINTS for _, d in msgs)
        np.testing.assert_array_equal(pos, q)
        np.testing.assert_array_equal(vel, qd)
        # effort is the SPEC section 2 torque (payload + friction): the project's model exactly ...
        np.testing.assert_array_equal(eff, PayloadDynamics().torque(q, qd, qdd, payload))
        # ... and the independent reference model of conftest.py.
        np.testing.assert_allclose(eff, reference_torque.torque(q, qd, qdd, payload), rtol=1e-9, atol=1e-9)
        assert np.abs(eff).max() > 1.0  # a real load, not zeros
        frac = np.array([d.data for _, d in topics[entry["topic_prefix"] + "/torque_fraction"]])
        np.testing.assert_allclose(frac, eff / SPEC_TAU_MAX, rtol=1e-12, atol=0)
        # timestamps: log_time == header.stamp == start + t (ns)
        log_times = np.array([m.log_time for m, _ in msgs])
        stamps = np.array([d.header.stamp.sec * 10**9 + d.header.stamp.nanosec for _, d in msgs])
        np.testing.assert_array_equal(log_times, stamps)
        np.testing.assert_array_equal(log_times, entry["start_time_ns"] + np.round(t * 1e9).astype(np.int64))
        info = json.loads(topics[entry["topic_prefix"] + "/info"][0][1].data)
        assert info["task_id"] == task_id and info["success"] is True and info["n_samples"] == len(t)
    # stacked: the first starts at 0, the second 1 s after the first's last sample
    assert entries[0]["start_time_ns"] == 0
    assert entries[2]["start_time_ns"] == entries[0]["end_time_ns"] + 10**9


def test_mcap_metadata_and_attachments(recorded):
    topics, metadata, attachments = read_mcap(recorded["path"])
    assert metadata["supernominal"]["format"] == "supernominal-mcap/1"
    assert json.loads(metadata["supernominal"]["tau_max"]) == SPEC_TAU_MAX.tolist()
    rows = [metadata[f"trajectory/{i:04d}"] for i in range(3)]
    assert [(r["task_id"], r["method"]) for r in rows] == [(x["task_id"], x["method"]) for x in recorded["rows"]]
    failed = rows[1]
    assert failed["success"] == "false" and failed["recorded"] == "false"
    assert failed["failure"] == "torque limit at joint 2" and failed["max_payload_kg"] == "-1.0"
    assert failed["payload_kg"] == "3.0" and failed["topic_prefix"] == ""
    assert not any(topic.startswith("/t0002/slsqp") for topic in topics)
    assert rows[0]["success"] == "true" and float(rows[0]["max_payload_kg"]) == 8.5

    urdf_text = Path(load_panda().urdf_path).read_text(encoding="utf-8")
    assert attachments["panda.urdf"] == ("application/xml", urdf_text.encode("utf-8"))
    assert topics["/robot_description"][0][1].data == urdf_text
    media, data = attachments["tasks.json"]
    assert media == "application/json"
    tasks = {t.id: t for t in parse_tasks(json.loads(data))}
    assert set(tasks) == {"t0001", "t0002"}
    assert tasks["t0001"].obstacles == [TABLE]
    assert tasks["t0002"].obstacles[1].quaternion_xyzw == (0.0, 0.0, 0.3826834, 0.9238795)
    np.testing.assert_array_equal(tasks["t0002"].start, recorded["tasks"]["t0002"].start)

    rec = read_recording(recorded["path"])
    assert [e["recorded"] for e in rec.entries] == [True, False, True]
    assert rec.entries[1]["max_payload_kg"] == -1.0 and rec.entries[0]["plan_time_s"] == 0.25


def _se3(tf) -> pin.SE3:
    r, p = tf.transform.rotation, tf.transform.translation
    return pin.SE3(pin.Quaternion(r.w, r.x, r.y, r.z).matrix(), np.array([p.x, p.y, p.z]))


def test_tf_matches_forward_kinematics(recorded):
    """Chaining /tf and /tf_static from panda_link0 to panda_hand_tcp gives Pinocchio's TCP pose."""
    topics, _, _ = read_mcap(recorded["path"])
    static = {tf.child_frame_id: (tf.header.frame_id, _se3(tf)) for tf in topics["/tf_static"][0][1].transforms}
    assert static["panda_leftfinger"][1].translation[1] == pytest.approx(0.04)
    panda = load_panda()
    t, q, _, _ = recorded["trajs"]["t0001"]
    tf_msgs = [d for m, d in topics["/tf"] if m.log_time <= recorded["entries"][0]["end_time_ns"]]
    assert len(tf_msgs) == len(t)
    for i in (0, 13, len(t) - 1):
        frames = dict(static)
        frames.update({tf.child_frame_id: (tf.header.frame_id, _se3(tf)) for tf in tf_msgs[i].transforms})
        pose, frame = pin.SE3.Identity(), "panda_hand_tcp"
        while frame != "panda_link0":
            parent, m = frames[frame]
            pose, frame = m * pose, parent
        expected = panda.tcp_pose(q[i])
        np.testing.assert_allclose(pose.translation, expected.translation, atol=1e-9)
        np.testing.assert_allclose(pose.rotation, expected.rotation, atol=1e-9)


def test_record_errors_and_atomicity(tmp_path, recorded):
    out = tmp_path / "x.mcap"
    out.write_bytes(b"previous")
    bad = [row("nope", "slsqp", 3.0)]
    with pytest.raises(ValueError, match="nope"):
        record_trajectories(out, bad, recorded["tasks"])
    assert out.read_bytes() == b"previous"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["x.mcap"]
    # shape errors do not abort the file: the row is recorded as metadata only, with the reason
    t, q, qd, qdd = recorded["trajs"]["t0001"]
    broken = row("t0001", "a-b", 6.0, (t, q[:, :6], qd, qdd))
    entries = record_trajectories(out, [broken, row("t0001", "a_b", 6.0, (t, q, qd, qdd)),
                                        row("t0001", "a.b", 6.0, (t, q, qd, qdd))], recorded["tasks"])
    assert entries[0]["recorded"] is False and "'q'" in entries[0]["not_recorded_reason"]
    assert [e["topic_prefix"] for e in entries[1:]] == ["/t0001/a_b", "/t0001/a_b_2"]  # sanitized, kept unique
    assert sorted(p.name for p in tmp_path.iterdir()) == ["x.mcap"]


def test_record_table(tmp_path, recorded):
    rows = recorded["rows"]
    table = pa.Table.from_pylist([{**r, "qd": None if r["qd"] is None else np.asarray(r["qd"]).tolist(),
                                   "qdd": None if r["qdd"] is None else np.asarray(r["qdd"]).tolist()} for r in rows])
    pq.write_table(table, tmp_path / "traj.parquet")
    save_tasks(tmp_path / "tasks.json", list(recorded["tasks"].values()))
    entries = record_table(tmp_path / "traj.parquet", tmp_path / "tasks.json", tmp_path / "out.mcap")
    assert [e["recorded"] for e in entries] == [True, False, True]
    topics, _, _ = read_mcap(tmp_path / "out.mcap")
    q = recorded["trajs"]["t0002"][1]
    np.testing.assert_array_equal(np.array([d.position for _, d in topics["/t0002/plan_filter/joint_states"]]), q)
    with pytest.raises(ValueError, match="missing.parquet"):
        record_table(tmp_path / "missing.parquet", tmp_path / "tasks.json", tmp_path / "o.mcap")


def test_replay_rrd(tmp_path, recorded, reference_torque):
    out = tmp_path / "x.rrd"
    result = replay(recorded["path"], task_id="t0002", save=out)
    assert (result["task_id"], result["method"], result["n_samples"]) == ("t0002", "plan-filter", 20)
    verify = subprocess.run([RERUN, "rrd", "verify", str(out)], capture_output=True, text=True, timeout=60)
    assert verify.returncode == 0, verify.stderr
    printed = subprocess.run([RERUN, "rrd", "print", str(out)], capture_output=True, text=True, timeout=60)
    assert printed.returncode == 0, printed.stderr
    text = printed.stdout
    for k in range(1, 8):
        assert f"/transforms/panda_joint{k} - data columns: [Transform3D:child_frame" in text
        assert f"/torque_pct/joint{k} - data columns: [Scalars:scalars]" in text
        assert f"/panda/visual_geometries/panda_link{k}/visual_0 - data columns: [Asset3D:albedo_factor]" in text
        assert f"/panda/visual_geometries/panda_link{k}/visual_0 - data columns: [Asset3D:blob" in text
    for entity in ("/world/obstacles", "/world/tcp_path", "/world/joint_torque", "/info"):
        assert f"{entity} - data columns" in text
    assert "ViewportBlueprint" in text  # the blueprint is in the file

    # values: torque % equals the independent model, links are coloured by its bins
    t, q, qd, qdd = recorded["trajs"]["t0002"]
    pct = 100 * np.abs(reference_torque.torque(q, qd, qdd, 3.0)) / SPEC_TAU_MAX
    times, values = column_values(rrd_chunks(out, "/torque_pct/joint2"), "Scalars:scalars")
    np.testing.assert_allclose(np.array(times) / 1e9, t, atol=1e-9)
    np.testing.assert_allclose(np.array(values)[:, 0], pct[:, 1], rtol=1e-9, atol=1e-9)
    assert pct[:, 1].max() - pct[:, 1].min() > 5.0  # the profile actually varies
    for k in (1, 4):
        _, albedo = column_values(rrd_chunks(out, f"/panda/visual_geometries/panda_link{k + 1}/visual_0"),
                                  "Asset3D:albedo_factor")
        got = [((v[0] >> 24) & 255, (v[0] >> 16) & 255, (v[0] >> 8) & 255) for v in albedo]
        expected = [PALETTE[min(int(p // 20), 4)] for p in pct[:, k]]
        assert got == expected
    centers = static_values(rrd_chunks(out, "/world/obstacles"), "Boxes3D:centers")
    np.testing.assert_allclose(centers, [b.center for b in recorded["tasks"]["t0002"].obstacles], atol=1e-6)


def test_replay_selection_and_errors(tmp_path, recorded):
    first = replay(recorded["path"], save=tmp_path / "a.rrd")
    assert (first["task_id"], first["method"], first["n_samples"]) == ("t0001", "diffusion-ddim/one-hot", 32)
    with pytest.raises(ValueError, match="missing.mcap.*not found"):
        replay(tmp_path / "missing.mcap", save=tmp_path / "b.rrd")
    garbage = tmp_path / "garbage.mcap"
    garbage.write_bytes(b"this is not an mcap file")
    with pytest.raises(ValueError, match="garbage.mcap.*not an MCAP"):
        replay(garbage, save=tmp_path / "b.rrd")
    with pytest.raises(ValueError, match="unknown task id 'zzz'.*t0001, t0002"):
        replay(recorded["path"], task_id="zzz", save=tmp_path / "b.rrd")
    with pytest.raises(ValueError, match="slsqp.*torque limit at joint 2"):
        replay(recorded["path"], task_id="t0002", method="slsqp", save=tmp_path / "b.rrd")
    from mcap.writer import Writer

    foreign = tmp_path / "foreign.mcap"
    with open(foreign, "wb") as f:
        w = Writer(f)
        w.start()
        w.finish()
    with pytest.raises(ValueError, match="foreign.mcap.*not a supernominal recording"):
        replay(foreign, save=tmp_path / "b.rrd")
    assert not (tmp_path / "b.rrd").exists()


def test_rerun_mcap_convert(tmp_path, recorded):
    """`rerun mcap convert` (no code of ours) turns the file into joint series, TF and the URDF model."""
    out = tmp_path / "conv.rrd"
    conv = subprocess.run([RERUN, "mcap", "convert", str(recorded["path"]), "-o", str(out)],
                          capture_output=True, text=True, timeout=60, env=env_with_package_path())
    assert conv.returncode == 0, conv.stderr
    t, q, qd, qdd = recorded["trajs"]["t0001"]
    effort = PayloadDynamics().torque(q, qd, qdd, 6.0)
    prefix = "/t0001/diffusion_ddim_one_hot/joint_states"
    for field, expected in (("position", q), ("velocity", qd), ("effort", effort)):
        times, values = column_values(rrd_chunks(out, f"{prefix}/{field}"), "Scalars:scalars", index="message_log_time")
        assert len(values) == len(t)
        np.testing.assert_array_equal(np.array(times), np.round(t * 1e9).astype(np.int64))
        np.testing.assert_array_equal(np.array(values), expected)
    printed = subprocess.run([RERUN, "rrd", "print", str(out)], capture_output=True, text=True, timeout=60)
    assert "/tf - data columns: [Transform3D:child_frame" in printed.stdout
    assert "/panda/visual_geometries/panda_link3/visual_0 - data columns: [Asset3D:blob" in printed.stdout
    assert "/t0001/diffusion_ddim_one_hot/torque_fraction - data columns: [Scalars:scalars]" in printed.stdout


def test_replay_cli(tmp_path, recorded, capsys):
    """`supernominal replay` in its own process; the refused task through the same entry point in this one."""
    import subprocess
    import sys

    from pipeline.cli import main

    out = tmp_path / "cli.rrd"
    run = subprocess.run([sys.executable, "-m", "pipeline.cli", "replay", str(recorded["path"]), "--task", "t0002",
                          "--save", str(out)], capture_output=True, text=True)
    assert run.returncode == 0, run.stderr
    assert out.exists() and out.stat().st_size > 1000
    assert main(["replay", str(recorded["path"]), "--task", "nope", "--save", str(tmp_path / "x.rrd")]) == 2
    assert "nope" in capsys.readouterr().err
    assert not (tmp_path / "x.rrd").exists()


def _export_first(recorded, folder: Path, mcap_points: str = "stream") -> dict:
    """The first recorded trajectory exported (pipeline.export) into `folder`: its MCAP and arrays."""
    from pipeline.export import ExportRequest, export_rows
    from pipeline.planners import rows_table

    traj = recorded["trajs"]["t0001"]
    table = folder / "table.parquet"
    pq.write_table(rows_table([{**recorded["rows"][0], "qd": traj[2], "qdd": traj[3]}]), table)
    save_tasks(folder / "tasks.json", list(recorded["tasks"].values()))
    (outcome,) = export_rows(ExportRequest(table, folder / "tasks.json", folder / "out", mcap_points=mcap_points),
                             log=lambda _: None)
    assert not outcome.refused, outcome.refused
    return {"path": next(p for p in outcome.written if p.suffix == ".mcap"), "traj": traj}


@pytest.fixture(scope="module")
def exported(tmp_path_factory, recorded):
    """The first recorded trajectory exported as its 1 kHz command stream."""
    return _export_first(recorded, tmp_path_factory.mktemp("export"))


def test_replay_exported_stream(tmp_path, exported, reference_torque):
    from pipeline.core.execution import reference_stream

    out = tmp_path / "stream.rrd"
    result = replay(exported["path"], save=out)
    stream = reference_stream(*exported["traj"])
    assert (result["task_id"], result["method"], result["n_samples"]) == ("t0001", "diffusion-ddim/one-hot",
                                                                         len(stream))
    verify = subprocess.run([RERUN, "rrd", "verify", str(out)], capture_output=True, text=True, timeout=60)
    assert verify.returncode == 0, verify.stderr
    pct = 100 * np.abs(reference_torque.torque(stream.q, stream.qd, stream.qdd, 6.0)) / SPEC_TAU_MAX
    times, values = column_values(rrd_chunks(out, "/torque_pct/joint2"), "Scalars:scalars")
    np.testing.assert_allclose(np.array(times) / 1e9, stream.time, atol=1e-9)
    np.testing.assert_allclose(np.array(values)[:, 0], pct[:, 1], rtol=1e-9, atol=1e-9)
    info = static_values(rrd_chunks(out, "/info"), "TextDocument:text")
    assert "at 1 kHz (SPEC 8): **executable**" in str(info)
    with pytest.raises(ValueError, match="unknown task id 't0002'.*'t0001'"):
        replay(exported["path"], task_id="t0002", save=tmp_path / "b.rrd")
    assert not (tmp_path / "b.rrd").exists()


def test_replay_of_exported_samples_is_the_1khz_stream(tmp_path, recorded, reference_torque):
    """`export --mcap-points samples`: the file holds the trajectory's samples; the replay shows the 1 kHz
    reference stream they interpolate into, with its torque at every command."""
    from pipeline.core.execution import reference_stream

    exported = _export_first(recorded, tmp_path, mcap_points="samples")
    path, traj = exported["path"], exported["traj"]
    out = tmp_path / "samples.rrd"
    result = replay(path, save=out)
    stream = reference_stream(*traj)
    assert result["n_samples"] == len(stream) > 10 * len(traj[0])
    pct = 100 * np.abs(reference_torque.torque(stream.q, stream.qd, stream.qdd, 6.0)) / SPEC_TAU_MAX
    times, values = column_values(rrd_chunks(out, "/torque_pct/joint2"), "Scalars:scalars")
    np.testing.assert_allclose(np.array(times) / 1e9, stream.time, atol=1e-9)
    np.testing.assert_allclose(np.array(values)[:, 0], pct[:, 1], rtol=1e-6, atol=1e-6)

def test_replay_of_a_stream_without_effort_computes_the_torque(tmp_path, exported, reference_torque):
    """A JointTrajectory whose points carry no effort (as other tools write them): the overlay is the
    SPEC 2 torque at the metadata's payload, as for the export's own effort."""
    from pipeline.export import read_stream_mcap, stream_mcap

    meta, stream, effort = read_stream_mcap(exported["path"])
    (task,) = [t for t in load_tasks(exported["path"].parent.parent / "tasks.json") if t.id == "t0001"]
    bare = tmp_path / "bare.mcap"
    bare.write_bytes(stream_mcap(stream, np.zeros((len(stream), 0)), meta, task.with_payload(meta["payload_kg"])))
    assert read_stream_mcap(bare)[2] is None
    out = tmp_path / "bare.rrd"
    replay(bare, save=out)
    pct = 100 * np.abs(reference_torque.torque(stream.q, stream.qd, stream.qdd, 6.0)) / SPEC_TAU_MAX
    _, values = column_values(rrd_chunks(out, "/torque_pct/joint4"), "Scalars:scalars")
    np.testing.assert_allclose(np.array(values)[:, 0], pct[:, 3], rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(effort, reference_torque.torque(stream.q, stream.qd, stream.qdd, 6.0),
                               rtol=1e-9, atol=1e-9)
