"""`supernominal retime` (`pipeline.data.retime`): a generated dataset timed time-optimally at each
row's label: every row valid at its new label, which holds the old one, executable at 1 kHz, faster
than the source's TOPP-RA timing at a fraction of the limits; resumable; bad input refused."""

from __future__ import annotations

import json
import os

import numpy as np
import pytest

from pipeline.core.execution import check_executable
from pipeline.core.scene import Box
from pipeline.core.tasks import Task
from pipeline.core.validity import Validator
from pipeline.data.generate import generate
from pipeline.data.retime import retime_dataset
from pipeline.data.stages import DataGenError, DataParams
from _helpers import dataset_rows

TINY = DataParams(seed=5, n_tasks=3, shard_size=3, workers=1)


@pytest.fixture(scope="module")
def source_and_retimed(tmp_path_factory):
    src = tmp_path_factory.mktemp("src")
    generate(TINY, src, progress=False)
    dst = tmp_path_factory.mktemp("dst")
    manifest = retime_dataset(src, dst, workers=1)
    return src, dst, manifest


def _rows(folder):
    manifest = json.loads((folder / "manifest.json").read_text())
    for entry in manifest["shards"]:
        yield from dataset_rows(folder / entry["name"], ("task_id", "start", "goal", "obstacles", "max_payload_kg",
                                                         "payload_kg", "planner"))


def test_retimed_rows_are_valid_executable_faster_and_hold_their_old_label(source_and_retimed):
    src, dst, manifest = source_and_retimed
    source = {r["task_id"]: r for r in _rows(src)}
    validator = Validator()
    ratios = []
    retimed = list(_rows(dst))
    assert retimed and manifest["rows"] == len(retimed)
    assert manifest["rows"] + sum(manifest["rejects"].values()) == len(source) == manifest["attempted"]
    for row in retimed:
        old = source[row["task_id"]]
        task = Task(row["task_id"], np.array(row["start"]), np.array(row["goal"]), row["max_payload_kg"],
                    [Box.from_json(b) for b in json.loads(row["obstacles"])])
        verdict = validator.check(task, row["t"], row["q"], row["qd"], row["qdd"], payload_kg="label")
        assert verdict.valid and verdict.max_payload_kg == pytest.approx(row["max_payload_kg"], abs=1e-9)
        assert row["max_payload_kg"] >= old["max_payload_kg"] - 1e-9 and row["payload_kg"] == old["max_payload_kg"]
        assert check_executable(task, row["t"], row["q"], row["qd"], row["qdd"], validator.dynamics).executable
        assert np.allclose(row["q"][[0, -1]], old["q"][[0, -1]], atol=1e-9)
        assert row["planner"].endswith("+time-optimal")
        ratios.append(row["t"][-1] / old["t"][-1])
    assert np.median(ratios) < 1.0


def test_a_second_run_keeps_the_finished_shards(source_and_retimed):
    src, dst, manifest = source_and_retimed
    stamps = {p.name: p.stat().st_mtime_ns for p in dst.glob("shard-*.parquet")}
    again = retime_dataset(src, dst, workers=1)
    assert {p.name: p.stat().st_mtime_ns for p in dst.glob("shard-*.parquet")} == stamps
    assert again["shards"] == manifest["shards"]


def test_bad_input_is_refused_with_a_message(source_and_retimed, tmp_path):
    src, _, _ = source_and_retimed
    with pytest.raises(DataGenError, match="not a finished dataset"):
        retime_dataset(tmp_path, tmp_path / "out")
    with pytest.raises(DataGenError, match="another folder"):
        retime_dataset(src, src)
    with pytest.raises(DataGenError, match="limit_scale"):
        retime_dataset(src, tmp_path / "out", limit_scale=1.5)
    assert not os.path.exists(tmp_path / "out")


def test_rejects_are_counted_by_the_check_and_joint_that_failed_not_by_the_command():
    """Two motions leaving joint 1's range at different commands are one kind of reject."""
    from pipeline.core.robot import Q_MAX, Q_MIN
    from pipeline.data.retime import reject_reason

    reasons = []
    for end in (Q_MAX[0] + 0.01, Q_MAX[0] + 0.2):
        t = np.linspace(0.0, 1.0, 11)
        q = np.tile((Q_MIN + Q_MAX) / 2, (11, 1))
        q[:, 0] = np.linspace(Q_MAX[0] - 0.3, end, 11)
        qd = np.gradient(q, t, axis=0)
        verdict = check_executable(2.0, t, q, qd, np.gradient(qd, t, axis=0))
        reasons.append(f"SPEC 8: {verdict.reason}")
    assert reasons[0] != reasons[1] and all("at command" in r for r in reasons)
    assert reject_reason(reasons[0]) == reject_reason(reasons[1]) == "SPEC 8: position limit at 1 kHz: joint 1"
    kept = "SPEC 6.6: torque limit joint 6 at midpoints"
    assert reject_reason(f"{kept} (worst 1.0042x at sample 17)") == kept
