"""The data stages end to end on real OMPL, TOPP-RA and Pinocchio, at a tiny size."""

from __future__ import annotations

import json
import subprocess
import sys
from dataclasses import asdict
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest

from pipeline.core.dynamics import PayloadDynamics, trajectory_max_payload
from pipeline.core.tasks import Task, load_tasks
from pipeline.core.scene import Box
from pipeline.core.validity import Validator
from pipeline.data.dataset import shard_is_complete
from pipeline.data.generate import generate
from pipeline.data.stages import DataGenError, DataParams
from _helpers import dataset_rows
from pipeline.shards import shard_name

TINY = DataParams(seed=5, n_tasks=6, shard_size=3, workers=2)


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    out = tmp_path_factory.mktemp("ds")
    manifest = generate(TINY, out, out / "report", progress=False)
    return out, manifest


def _rows(path):
    return dataset_rows(path, ("task_id", "start", "goal", "obstacles", "max_payload_kg", "payload_kg", "success"))


def test_every_row_is_valid_at_its_exact_label(dataset):
    out, manifest = dataset
    assert manifest["rows"] >= 4, manifest  # at most a couple of the 6 tasks may be rejected
    assert manifest["rows"] + sum(manifest["rejects"].values()) == manifest["attempted"] == 6
    validator, dyn = Validator(), PayloadDynamics()
    for entry in manifest["shards"]:
        for row in _rows(out / entry["name"]):
            task = Task(row["task_id"], np.array(row["start"]), np.array(row["goal"]), row["max_payload_kg"],
                        [Box(tuple(b["center"]), tuple(b["half_extents"]), tuple(b["quaternion_xyzw"]))
                         for b in json.loads(row["obstacles"])])
            label = trajectory_max_payload(dyn, row["t"], row["q"], row["qd"], row["qdd"])
            assert row["max_payload_kg"] == pytest.approx(label, rel=1e-9)
            assert label >= 0 and row["success"]
            verdict = validator.check(task, row["t"], row["q"], row["qd"], row["qdd"])
            assert verdict.valid, verdict.reason
            # just above the label the torque condition must fail: the label is tight
            above = validator.check(task, row["t"], row["q"], row["qd"], row["qdd"], payload_kg=label * 1.01 + 0.01)
            assert above.condition == 6
            assert row["q"].shape == (TINY.samples, 7)


def test_manifest_card_and_histogram(dataset):
    out, manifest = dataset
    assert (out / "manifest.json").exists() and (out / "README.md").exists()
    assert sum(manifest["label_histogram"]["counts"]) == manifest["rows"]
    png = (out / "report" / "label_histogram.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n"
    assert f"{manifest['rows']} valid of 6 attempted" in (out / "README.md").read_text()


def test_resume_regenerates_missing_and_corrupted_shards_identically(dataset, tmp_path):
    out, manifest = dataset
    copy = tmp_path / "copy"
    copy.mkdir()
    for f in out.glob("shard-*"):
        (copy / f.name).write_bytes(f.read_bytes())
    (copy / shard_name(0)).unlink()  # as if killed before shard 0 was renamed into place
    corrupted = copy / shard_name(1)
    corrupted.write_bytes(corrupted.read_bytes()[:-50])  # truncated
    assert not shard_is_complete(copy, 0) and not shard_is_complete(copy, 1)
    again = generate(TINY, copy, progress=False)
    for a, b in zip(manifest["shards"], again["shards"]):
        assert a["rows"] == b["rows"]
        ta, tb = pq.read_table(out / a["name"]), pq.read_table(copy / b["name"])
        for col in ("task_id", "t", "q", "qd", "qdd", "max_payload_kg", "start", "goal", "obstacles"):
            assert ta.column(col).equals(tb.column(col)), col


def test_bad_params_are_rejected_with_the_key_named():
    with pytest.raises(DataGenError, match="n_tasks"):
        DataParams.from_dict({"n_tasks": 0})
    with pytest.raises(DataGenError, match="bogus"):
        DataParams.from_dict({"bogus": 1})
    with pytest.raises(DataGenError, match="executor"):
        DataParams.from_dict({"executor": "slurm"})


def test_cli_datagen_families_override_and_unknown_family(tmp_path, capsys):
    """`datagen --families` replaces the params' mix: a crate-only run's tasks are crates (boxes beside
    the support); an unknown family is named, exits 2 and leaves no dataset folder."""
    from pipeline.cli import main

    bad = tmp_path / "bad"
    assert main(["datagen", "--families", "tabletop:0.5,drawer:0.5", "--n", "2", "--out", str(bad)]) == 2
    assert "drawer" in capsys.readouterr().err and not bad.exists()
    out = tmp_path / "crates"
    assert main(["datagen", "--families", "crate", "--n", "2", "--shard-size", "2", "--workers", "1",
                 "--out", str(out)]) == 0
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["params"]["families"] == "crate"
    rows = pq.read_table(out / manifest["shards"][0]["name"]).column("obstacles").to_pylist()
    assert rows and all(len(json.loads(o) if isinstance(o, str) else o) >= 6 for o in rows)  # support, floor, 4 walls


def test_cli_tasks_then_validate_rejects_bad_file(tmp_path, capsys):
    """`tasks` through the CLI's entry point in this process; `validate` of the broken file in its own."""
    from pipeline.cli import main

    out = tmp_path / "tasks.json"
    assert main(["tasks", "--n", "2", "--seed", "3", "--out", str(out)]) == 0
    tasks = load_tasks(out)
    assert len(tasks) == 2 and all(t.payload_kg == 3.0 for t in tasks)
    doc = json.loads(out.read_text())
    doc["tasks"][1]["start"] = doc["tasks"][1]["start"][:6]
    out.write_text(json.dumps(doc))
    run = subprocess.run([sys.executable, "-m", "pipeline.cli", "validate", str(out), str(tmp_path / "none.parquet")],
                         capture_output=True, text=True)
    assert run.returncode == 2
    assert "Traceback" not in run.stderr
    assert doc["tasks"][1]["id"] in run.stderr and "start" in run.stderr


# ---------------------------------------------------------------- the installed CLI, from any directory

SUPERNOMINAL = Path(sys.executable).with_name("supernominal")
TIMING = {"plan_time_s"}  # wall-clock: the only column allowed to differ between runs


def _same_shards(a: Path, b: Path) -> int:
    """Asserts that the datasets a and b hold the same shards, every column but the timing equal."""
    ma, mb = (json.loads((d / "manifest.json").read_text()) for d in (a, b))
    assert [(e["name"], e["rows"]) for e in ma["shards"]] == [(e["name"], e["rows"]) for e in mb["shards"]]
    for entry in ma["shards"]:
        ta, tb = pq.read_table(a / entry["name"]), pq.read_table(b / entry["name"])
        assert ta.schema == tb.schema
        for col in set(ta.column_names) - TIMING:
            assert ta.column(col).equals(tb.column(col)), (entry["name"], col)
    return ma["rows"]


@pytest.fixture(scope="module")
def cli_dataset(tmp_path_factory):
    """`supernominal datagen` run in an empty folder, with no params file: the package's defaults."""
    if not SUPERNOMINAL.exists():
        pytest.skip("the supernominal entry point is not installed in this environment")
    cwd = tmp_path_factory.mktemp("anywhere")
    run = subprocess.run([str(SUPERNOMINAL), "datagen", "--n", "2", "--shard-size", "2", "--workers", "1", "--seed", "3",
                          "--out", "ds", "--report", "report"], cwd=cwd, capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stderr
    return cwd


def test_installed_cli_runs_datagen_from_any_directory(cli_dataset):
    out = cli_dataset / "ds"
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["params"] == dict(asdict(DataParams()), n_tasks=2, shard_size=2, workers=1, seed=3)
    assert manifest["attempted"] == 2 and manifest["rows"] >= 1
    assert (cli_dataset / "report" / "label_histogram.png").exists()
    assert sorted(p.name for p in cli_dataset.iterdir()) == ["ds", "report"]  # nothing written elsewhere


def test_stage_commands_write_where_they_are_told_and_give_the_datagen_dataset(cli_dataset, tmp_path, monkeypatch):
    """The four DVC stage commands, run from another folder with every folder given explicitly,
    make the dataset that `datagen` makes in one go (in this process: the CLI's start-up, not the
    stages, is what a subprocess per command would add)."""
    from pipeline.cli import main

    params = tmp_path / "tiny.yaml"
    params.write_text("data:\n  n_tasks: 2\n  shard_size: 2\n  workers: 1\n  seed: 3\n")
    folders = ["--tasks", "work/t", "--paths", "work/p", "--timed", "work/tm", "--dataset", "out/ds",
               "--report", "out/report"]
    monkeypatch.chdir(tmp_path)
    for stage in ("tasks", "plan", "time", "label"):
        assert main(["stage", stage, "--params", str(params), *folders]) == 0, stage
    assert {p.name for p in tmp_path.iterdir()} == {"tiny.yaml", "work", "out"}
    assert (tmp_path / "out/report/datagen.json").exists()
    assert _same_shards(cli_dataset / "ds", tmp_path / "out/ds") >= 1
