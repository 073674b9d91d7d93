"""`supernominal export`: rows planned by real planners (SLSQP, executable; TOPP-RA, whose acceleration
steps between samples libfranka would reject) exported as the SPEC 8 reference stream in CSV and in a
ROS 2 JointTrajectory MCAP, read back with plain parsers and the mcap / mcap_ros2 readers."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory

from pipeline.cli import main
from pipeline.core.execution import check_executable, reference_stream
from pipeline.core.tasks import load_tasks
from pipeline.export import read_stream_csv, read_stream_mcap, stream_csv, stream_mcap

SPEC_TASKS = Path(__file__).parent / "data" / "spec_vectors" / "tasks.json"
TASK_ID = "h424242-0000"
JOINTS = [f"panda_joint{i}" for i in range(1, 8)]


@pytest.fixture(scope="module")
def planned(tmp_path_factory):
    """A SPEC 5 table of one task planned by SLSQP and by TOPP-RA (both valid by SPEC 6)."""
    from pipeline.planners import make_planner, plan_tasks, rows_table

    (task,) = [t for t in load_tasks(SPEC_TASKS) if t.id == TASK_ID]
    rows = []
    for method in ("slsqp", "toppra-torque"):
        (row,) = plan_tasks(make_planner(method, budget_s=5.0), [task], progress=False)
        assert row["success"], row["failure"]
        rows.append(row)
    path = tmp_path_factory.mktemp("planned") / "table.parquet"
    pq.write_table(rows_table(rows), path)
    return {"table": path, "rows": {r["method"]: r for r in rows}, "task": task}


def arrays(row):
    return tuple(np.asarray(row[k], dtype=float) for k in ("t", "q", "qd", "qdd"))


def export(planned, out, *extra):
    return main(["export", str(planned["table"]), "--tasks", str(SPEC_TASKS), *extra, "--out", str(out)])


def test_export_round_trip(tmp_path, planned, capsys, reference_torque):
    out = tmp_path / "out"
    assert export(planned, out, "--task", TASK_ID, "--method", "slsqp") == 0
    assert "1 of 1 requested rows exported" in capsys.readouterr().out
    assert sorted(p.name for p in out.iterdir()) == [f"h424242_0000__slsqp.{ext}" for ext in ("csv", "mcap")]
    row = planned["rows"]["slsqp"]
    expected = reference_stream(*arrays(row))
    verdict = check_executable(row["payload_kg"], *arrays(row))
    assert verdict.executable and len(expected) > 100

    # CSV, parsed by the standard library alone
    lines = (out / "h424242_0000__slsqp.csv").read_text(encoding="utf-8").splitlines()
    header = json.loads(lines[0].removeprefix("# "))
    table = list(csv.reader(lines[1:]))
    assert table[0] == ["time"] + [f"{p}{i}" for p in ("q", "dq", "ddq", "tau") for i in range(1, 8)]
    values = np.array(table[1:], dtype=float)
    assert values.shape == (len(expected), 29)
    for got, want in ((values[:, 0], expected.time), (values[:, 1:8], expected.q), (values[:, 8:15], expected.qd),
                      (values[:, 15:22], expected.qdd)):
        np.testing.assert_allclose(got, want, rtol=0, atol=1e-12)
    # the torque columns: SPEC 2 at the row's payload, from the independent reference model (conftest:
    # Pinocchio's RNEA with the payload appended, plus the SPEC friction written out); their worst ratio
    # is the header's SPEC 8 torque ratio
    torque = reference_torque.torque(expected.q, expected.qd, expected.qdd, row["payload_kg"])
    np.testing.assert_allclose(values[:, 22:29], torque, rtol=1e-9, atol=1e-9)
    assert np.max(np.abs(values[:, 22:29]) / reference_torque.tau_max) == pytest.approx(verdict.ratios["torque"],
                                                                               rel=1e-9)
    assert (header["task_id"], header["method"], header["payload_kg"]) == (TASK_ID, "slsqp", row["payload_kg"])
    assert header["spec6_valid"] and header["spec8_executable"] and header["commands"] == len(expected)
    for name, ratio in verdict.ratios.items():
        assert header[f"worst_{name}"] == ratio
    meta_csv, stream_csv, torque_csv = read_stream_csv(out / "h424242_0000__slsqp.csv")
    assert meta_csv == header and header["format"] == "supernominal-stream/2"
    np.testing.assert_array_equal(stream_csv.q, values[:, 1:8])
    np.testing.assert_array_equal(torque_csv, values[:, 22:29])

    # MCAP, read with the plain mcap reader and the mcap_ros2 decoder (no code of this package)
    with open(out / "h424242_0000__slsqp.mcap", "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        summary = reader.get_summary()
        (schema,) = summary.schemas.values()
        (channel,) = summary.channels.values()
        assert (schema.name, schema.encoding, channel.message_encoding) == (
            "trajectory_msgs/msg/JointTrajectory", "ros2msg", "cdr")
        assert channel.topic == "/joint_trajectory"
        ((_, _, _, msg),) = list(reader.iter_decoded_messages())
        metadata = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
        attachments = {a.name: bytes(a.data) for a in reader.iter_attachments()}
    assert list(msg.joint_names) == JOINTS and len(msg.points) == len(expected)
    for field, want in (("positions", expected.q), ("velocities", expected.qd), ("accelerations", expected.qdd),
                        ("effort", values[:, 22:29])):
        np.testing.assert_allclose(np.array([getattr(p, field) for p in msg.points]), want, rtol=0, atol=1e-12)
    times = np.array([p.time_from_start.sec + 1e-9 * p.time_from_start.nanosec for p in msg.points])
    np.testing.assert_allclose(times, expected.time, rtol=0, atol=1e-9)
    exported = metadata["supernominal-export"]
    assert exported["spec8_executable"] == "true" and exported["spec6_valid"] == "true"
    assert float(exported["payload_kg"]) == row["payload_kg"]
    assert float(exported["worst_torque"]) == verdict.ratios["torque"]
    task_doc = json.loads(attachments["tasks.json"])
    assert task_doc["tasks"][0]["id"] == TASK_ID and "<robot" in attachments["panda.urdf"].decode()
    meta_mcap, stream_mcap, effort_mcap = read_stream_mcap(out / "h424242_0000__slsqp.mcap")
    assert meta_mcap["spec8_executable"] is True and meta_mcap["worst_jerk"] == verdict.ratios["jerk"]
    np.testing.assert_array_equal(stream_mcap.qdd, expected.qdd)
    np.testing.assert_array_equal(effort_mcap, values[:, 22:29])
    assert not list(out.glob(".*"))  # no temporary file left behind


def test_non_executable_row_is_refused(tmp_path, planned, capsys):
    """TOPP-RA's acceleration steps between samples: valid by SPEC 6, refused by SPEC 8."""
    out = tmp_path / "out"
    assert not check_executable(planned["task"], *arrays(planned["rows"]["toppra-torque"])).executable
    assert export(planned, out, "--task", TASK_ID) == 1
    text = capsys.readouterr().out
    assert "toppra-torque: refused, not executable: acceleration limit at 1 kHz" in text
    assert "1 of 2 requested rows exported" in text and "1 refused" in text
    assert sorted(p.name for p in out.iterdir()) == ["h424242_0000__slsqp.csv", "h424242_0000__slsqp.mcap"]
    assert export(planned, tmp_path / "only", "--all", "--method", "toppra-torque") == 1
    assert not (tmp_path / "only").exists() or not any((tmp_path / "only").iterdir())


def test_invalid_and_failed_rows_are_refused(tmp_path, planned, capsys):
    """A row claiming success whose trajectory breaks SPEC 6 is checked again and refused; a failed
    row is refused with its failure."""
    from pipeline.planners import rows_table

    row = dict(planned["rows"]["slsqp"])
    q = np.asarray(row["q"], dtype=float).copy()
    q[len(q) // 2, 1] += 0.05  # positions no longer integrate the velocities
    row["q"] = q
    failed = {**row, "success": False, "failure": "time budget spent", "t": None, "q": None, "qd": None, "qdd": None}
    table = tmp_path / "tampered.parquet"
    pq.write_table(rows_table([row, failed]), table)
    out = tmp_path / "out"
    rc = main(["export", str(table), "--tasks", str(SPEC_TASKS), "--all", "--out", str(out)])
    assert rc == 1
    text = capsys.readouterr().out
    assert "row 0 h424242-0000 slsqp: refused, invalid: SPEC 6.4" in text
    assert "row 1 h424242-0000 slsqp: refused, not a success (time budget spent)" in text
    assert "0 of 2 requested rows exported" in text
    assert not out.exists() or not any(out.iterdir())


def test_bad_arguments(tmp_path, planned, capsys):
    out = tmp_path / "out"
    assert export(planned, out, "--task", "nope") == 2
    assert "no task id 'nope'" in capsys.readouterr().err
    assert main(["export", str(tmp_path / "missing.parquet"), "--tasks", str(SPEC_TASKS), "--all",
                 "--out", str(out)]) == 2
    assert "missing.parquet: not found" in capsys.readouterr().err
    assert main(["export", str(planned["table"]), "--tasks", str(tmp_path / "none.json"), "--all",
                 "--out", str(out)]) == 2
    assert "none.json" in capsys.readouterr().err
    other = tmp_path / "other_tasks.json"
    other.write_text(json.dumps({"format": "supernominal-tasks/1", "tasks": []}), encoding="utf-8")
    assert main(["export", str(planned["table"]), "--tasks", str(other), "--all", "--out", str(out)]) == 2
    assert f"no task '{TASK_ID}'" in capsys.readouterr().err
    with pytest.raises(SystemExit) as exc:  # --task and --all: exactly one
        export(planned, out)
    assert exc.value.code == 2
    with pytest.raises(SystemExit):
        export(planned, out, "--task", TASK_ID, "--all")
    assert "not allowed with argument" in capsys.readouterr().err
    assert not out.exists()


def test_read_stream_mcap_rejects_other_files(tmp_path):
    garbage = tmp_path / "garbage.mcap"
    garbage.write_bytes(b"not an mcap")
    with pytest.raises(ValueError, match="garbage.mcap: not a readable MCAP"):
        read_stream_mcap(garbage)
    with pytest.raises(ValueError, match="missing.mcap: file not found"):
        read_stream_mcap(tmp_path / "missing.mcap")


def test_streams_without_torque_read_back_with_none(tmp_path, planned):
    """A CSV of the format before the torque columns (supernominal-stream/1) and a JointTrajectory whose
    points carry no effort (as other tools write them) still read, their torque None."""
    row = planned["rows"]["slsqp"]
    stream = reference_stream(*arrays(row))
    verdict = check_executable(row["payload_kg"], *arrays(row))
    from pipeline.export import stream_metadata

    metadata = stream_metadata(planned["task"], "slsqp", "", verdict)
    lines = stream_csv(stream, np.zeros((len(stream), 7)), {**metadata, "format": "supernominal-stream/1"}
                       ).decode().splitlines()
    old = [lines[0], ",".join(lines[1].split(",")[:22])] + [",".join(x.split(",")[:22]) for x in lines[2:]]
    (tmp_path / "old.csv").write_text("\n".join(old) + "\n", encoding="utf-8")
    meta, read, torque = read_stream_csv(tmp_path / "old.csv")
    assert torque is None and meta["format"] == "supernominal-stream/1"
    np.testing.assert_array_equal(read.qd, stream.qd)
    (tmp_path / "bare.mcap").write_bytes(stream_mcap(stream, np.zeros((len(stream), 0)), metadata, planned["task"]))
    _, read, effort = read_stream_mcap(tmp_path / "bare.mcap")
    assert effort is None
    np.testing.assert_array_equal(read.q, stream.q)


def test_samples_as_points_interpolate_into_the_exported_stream(tmp_path, planned, reference_torque):
    """`--mcap-points samples`: the JointTrajectory holds the trajectory's own samples (with their
    torque), and their quintic Hermite interpolation, evaluated every millisecond, is the 1 kHz stream
    of the CSV beside it."""
    out = tmp_path / "out"
    assert export(planned, out, "--task", TASK_ID, "--method", "slsqp", "--mcap-points", "samples") == 0
    row = planned["rows"]["slsqp"]
    t, q, qd, qdd = arrays(row)
    meta, points, effort = read_stream_mcap(out / "h424242_0000__slsqp.mcap")
    assert meta["points"] == "samples" and len(points) == len(t) < 200
    np.testing.assert_allclose(points.time, t, rtol=0, atol=1e-9)
    for got, want in ((points.q, q), (points.qd, qd), (points.qdd, qdd)):
        np.testing.assert_array_equal(got, want)
    np.testing.assert_allclose(effort, reference_torque.torque(points.q, points.qd, points.qdd, row["payload_kg"]),
                               rtol=1e-9, atol=1e-9)
    meta_csv, stream, _ = read_stream_csv(out / "h424242_0000__slsqp.csv")
    assert meta_csv["points"] == "stream" and len(stream) > 10 * len(t)
    # a controller's quintic between the points read back: per interval, the 6 x 6 system of position,
    # velocity and acceleration at both ends solved here, evaluated at every 7th command
    for k in range(0, len(stream), 7):
        tau = stream.time[k]
        i = min(int(np.searchsorted(points.time, tau, side="right")) - 1, len(points) - 2)
        h = points.time[i + 1] - points.time[i]
        rows = [[u**p for p in range(6)] for u in (0.0, h)]
        rows += [[p * u ** (p - 1) if p >= 1 else 0.0 for p in range(6)] for u in (0.0, h)]
        rows += [[p * (p - 1) * u ** (p - 2) if p >= 2 else 0.0 for p in range(6)] for u in (0.0, h)]
        ends = np.stack([x[j] for x in (points.q, points.qd, points.qdd) for j in (i, i + 1)])
        coef = np.linalg.solve(np.array(rows), ends)
        u = tau - points.time[i]
        np.testing.assert_allclose(np.array([u**p for p in range(6)]) @ coef, stream.q[k], rtol=0, atol=1e-8)
    with pytest.raises(SystemExit):
        export(planned, tmp_path / "bad", "--task", TASK_ID, "--mcap-points", "dense")
    assert not (tmp_path / "bad").exists()
