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
from pipeline.export import read_stream_csv, read_stream_mcap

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


def test_export_round_trip(tmp_path, planned, capsys):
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
    assert table[0] == ["time"] + [f"{p}{i}" for p in ("q", "dq", "ddq") for i in range(1, 8)]
    values = np.array(table[1:], dtype=float)
    assert values.shape == (len(expected), 22)
    for got, want in ((values[:, 0], expected.time), (values[:, 1:8], expected.q), (values[:, 8:15], expected.qd),
                      (values[:, 15:22], expected.qdd)):
        np.testing.assert_allclose(got, want, rtol=0, atol=1e-12)
    assert (header["task_id"], header["method"], header["payload_kg"]) == (TASK_ID, "slsqp", row["payload_kg"])
    assert header["spec6_valid"] and header["spec8_executable"] and header["commands"] == len(expected)
    for name, ratio in verdict.ratios.items():
        assert header[f"worst_{name}"] == ratio
    meta_csv, stream_csv = read_stream_csv(out / "h424242_0000__slsqp.csv")
    assert meta_csv == header
    np.testing.assert_array_equal(stream_csv.q, values[:, 1:8])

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
    for field, want in (("positions", expected.q), ("velocities", expected.qd), ("accelerations", expected.qdd)):
        np.testing.assert_allclose(np.array([getattr(p, field) for p in msg.points]), want, rtol=0, atol=1e-12)
    times = np.array([p.time_from_start.sec + 1e-9 * p.time_from_start.nanosec for p in msg.points])
    np.testing.assert_allclose(times, expected.time, rtol=0, atol=1e-9)
    exported = metadata["supernominal-export"]
    assert exported["spec8_executable"] == "true" and exported["spec6_valid"] == "true"
    assert float(exported["payload_kg"]) == row["payload_kg"]
    assert float(exported["worst_torque"]) == verdict.ratios["torque"]
    task_doc = json.loads(attachments["tasks.json"])
    assert task_doc["tasks"][0]["id"] == TASK_ID and "<robot" in attachments["panda.urdf"].decode()
    meta_mcap, stream_mcap = read_stream_mcap(out / "h424242_0000__slsqp.mcap")
    assert meta_mcap["spec8_executable"] is True and meta_mcap["worst_jerk"] == verdict.ratios["jerk"]
    np.testing.assert_array_equal(stream_mcap.qdd, expected.qdd)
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
