"""The evaluation stage at a tiny size: tables, metrics, report and figures, every success re-checked."""

from __future__ import annotations

import json
from pathlib import Path

import pyarrow.parquet as pq
import pytest

from pipeline.core.tasks import load_tasks
from pipeline.core.validity import Validator
from pipeline.data.generate import generate
from pipeline.data.stages import DataParams
from pipeline.evaluate import EvalParams, evaluate, file_token, split_method
from pipeline.shards import read_matrix
from pipeline.train import TrainConfig, train

MODELS = Path(__file__).resolve().parents[1] / "models"


def test_split_method():
    assert split_method("diffusion-ddim/supported-range/one-hot") == ("diffusion-ddim", "supported-range/one-hot")
    assert split_method("toppra-torque") == ("toppra-torque", "one-hot")
    assert file_token("diffusion-ddim/one-hot") == "diffusion-ddim__one-hot"
    with pytest.raises(ValueError, match="bogus"):
        EvalParams.from_dict({"bogus": 1})


@pytest.fixture(scope="module")
def evaluated(tmp_path_factory):
    root = tmp_path_factory.mktemp("eval")
    generate(DataParams(seed=31, n_tasks=2, shard_size=2, workers=1), root / "ds", progress=False)
    train("one-hot", root / "ds", root / "models" / "one-hot.pt",
          TrainConfig(steps=30, batch_size=8, down_dims=(16, 32, 64), log_every=10, val_fraction=0.5), progress=False)
    p = EvalParams(out=str(root / "out"), metrics=str(root / "metrics.json"), models=str(root / "models"),
                   cache=str(root / "cache"),
                   training_data=str(root / "ds"), n_tasks=2, payloads=[3.0, 40.0],
                   methods=["diffusion-ddim/one-hot", "toppra-torque"], budget_s=1.0, candidates=2, workers=2,
                   sweep_tasks=1, sweep_payloads=[0, 4], sweep_encodings=["one-hot"], workspace_spacing_m=0.4,
                   workspace_payloads=[0.0, 40.0], workspace_methods=["toppra-torque"], record_tasks=1)
    return root, p, evaluate(p)


def test_tables_metrics_and_report(evaluated):
    root, p, summary = evaluated
    out = root / "out"
    tasks = {t.id: t for t in load_tasks(out / "tasks.json")}
    assert len(tasks) == 2
    validator = Validator()
    for spec in p.methods:
        table = pq.read_table(out / f"{file_token(spec)}.parquet")
        assert table.num_rows == 4  # 2 tasks x 2 payloads
        assert set(table.column("payload_kg").to_pylist()) == {3.0, 40.0}
        for i in range(table.num_rows):
            if not table.column("success")[i].as_py():
                assert table.column("failure")[i].as_py()
                continue
            task = tasks[table.column("task_id")[i].as_py()].with_payload(table.column("payload_kg")[i].as_py())
            t = table.column("t")[i].values.to_numpy()
            verdict = validator.check(task, t, *(read_matrix(table.column(c), i) for c in ("q", "qd", "qdd")))
            assert verdict.valid, verdict.reason
        # 40 kg exceeds what any pose of the Panda holds: every such attempt fails
        heavy = [s for s, m in zip(table.column("success").to_pylist(), table.column("payload_kg").to_pylist()) if m == 40.0]
        assert heavy == [False, False]
    m = summary["benchmark"]
    assert set(m) == set(p.methods) and set(m["toppra-torque"]) == {"3kg", "40kg"}
    assert m["toppra-torque"]["40kg"]["success_rate"] == 0.0
    assert m["diffusion-ddim/one-hot"]["3kg"]["time_factor_vs_ref"] == 1.0
    assert summary["workspace_fraction"]["static-bound"]["40"] == 0.0
    assert summary["workspace_fraction"]["static-bound"]["0"] > 0.5
    assert json.loads((root / "metrics.json").read_text())["benchmark"].keys() == m.keys()
    report = (out / "REPORT.md").read_text()
    for fig in ("benchmark.png", "success_vs_time.png", "encoding_sweep.png", "workspace_curves.png",
                "workspace_heatmaps.png"):
        assert (out / fig).read_bytes()[:4] == b"\x89PNG" and fig in report
    assert (out / "recordings.mcap").stat().st_size > 0


def test_method_specs_name_their_encoding_and_variant():
    from pipeline.evaluate import method_variant

    assert split_method("diffusion-ddim/supported-range/one-hot@blind") == ("diffusion-ddim", "supported-range/one-hot")
    assert method_variant("diffusion-ddim/one-hot@random") == "random"
    assert method_variant("diffusion-ddpm/one-hot") == ""
    for bad in ("toppra-torque@random", "diffusion-ddim/one-hot@bogus"):
        with pytest.raises(ValueError, match="variant"):
            method_variant(bad)
    with pytest.raises(ValueError, match="variant"):
        EvalParams.from_dict({"methods": ["diffusion-ddim/one-hot@nope"]})


def test_a_folder_variant_plans_with_that_folders_networks_and_fingerprints_them(tmp_path):
    """`<spec>@<folder>` takes the default networks of `<models>/<folder>` (here the scene models of the
    three-times-larger mix beside those of the mix); a folder that is not there is refused; the job
    fingerprint follows the folder's files for jobs that name it, and only for those."""
    import shutil
    from dataclasses import asdict

    import torch

    from pipeline.evaluate import _code_and_models_digest, build_planner, job_fingerprint, method_variant

    models = tmp_path / "models"
    (models / "larger").mkdir(parents=True)
    for name in ("one-hot-scene.pt", "one-hot-scene-x0.pt"):
        shutil.copy(MODELS / name, models / name)
        shutil.copy(MODELS / "mix-15k" / name, models / "larger" / name)
    p = EvalParams(models=str(models), methods=["diffusion-ddim/one-hot", "diffusion-ddim/one-hot@larger"])
    assert method_variant("diffusion-ddim/one-hot@larger", models) == "larger"
    for bad in ("diffusion-ddim/one-hot@missing", "diffusion-ddim/one-hot@..", "toppra-torque@larger"):
        with pytest.raises(ValueError, match="variant"):
            method_variant(bad, models)
    with pytest.raises(ValueError, match="variant"):
        EvalParams.from_dict({"models": str(models), "methods": ["diffusion-ddim/one-hot@missing"]})

    def weights(spec):
        return torch.cat([prm.detach().flatten() for prm in build_planner(spec, p, 0).model.parameters()])

    def saved(path):
        from pipeline.diffusion.checkpoint import load_checkpoint
        return torch.cat([prm.detach().flatten() for prm in load_checkpoint(path)[0].parameters()])

    assert torch.equal(weights("diffusion-ddim/one-hot@larger"), saved(models / "larger" / "one-hot-scene.pt"))
    assert torch.equal(weights("diffusion-ddim/one-hot"), saved(models / "one-hot-scene.pt"))
    assert not torch.equal(saved(models / "larger" / "one-hot-scene.pt"), saved(models / "one-hot-scene.pt"))

    tasks_path = tmp_path / "tasks.json"
    tasks_path.write_text("[]")
    with_folder = (["diffusion-ddim/one-hot", "diffusion-ddim/one-hot@larger"], [3.0], str(tasks_path), asdict(p), 0)
    without = (["diffusion-ddim/one-hot"], [3.0], str(tasks_path), asdict(p), 0)
    before = job_fingerprint(with_folder), job_fingerprint(without)
    shutil.copy(MODELS / "one-hot-scene.pt", models / "larger" / "one-hot-scene.pt")
    _code_and_models_digest.cache_clear()  # remembered per process: the files do not change inside a run
    assert job_fingerprint(with_folder) != before[0] and job_fingerprint(without) == before[1]


def test_each_ablation_variant_changes_its_own_part_of_the_planner_only():
    from dataclasses import asdict

    from pipeline.evaluate import ABLATIONS, method_variant
    from pipeline.planners import make_planner

    def settings(planner):
        flat = asdict(planner.cfg)
        flat.update(flat.pop("refine"))
        flat.pop("profile_scales")
        return flat

    default = settings(make_planner("diffusion-ddim", checkpoint=str(MODELS / "one-hot.pt")))
    for name, changes in ABLATIONS.items():
        assert method_variant(f"diffusion-ddim/one-hot@{name}") == name
        ablated = settings(make_planner("diffusion-ddim", checkpoint=str(MODELS / "one-hot.pt"), **changes))
        differs = {k for k in default if ablated[k] != default[k]}
        assert differs == set(changes), name


def test_resume_reads_back_only_tables_planned_under_the_same_fingerprint(tmp_path):
    """A job's table is read back by `resume` only when the fingerprint beside it (code, models, the
    job's settings and tasks) is the job's own: the same job again is read back, the same method under
    another planning setting is planned again (and its table takes the new fingerprint)."""
    from dataclasses import asdict

    from pipeline.core.tasks import save_tasks
    from pipeline.evaluate import _fingerprint_path, _job_table, _run_jobs, job_fingerprint
    from pipeline.task_sampler import sample_tasks

    tasks_path = tmp_path / "tasks.json"
    save_tasks(tasks_path, sample_tasks(1, 5, payload_kg=3.0, prefix="r", progress=False))
    settings = asdict(EvalParams(budget_s=0.5, models=str(tmp_path / "models")))
    job = ("toppra-torque", [40.0], str(tasks_path), settings, 0)  # 40 kg: refused at once, nothing to plan
    cache = tmp_path / "cache"
    cache.mkdir()
    stamp = _fingerprint_path(_job_table(cache, "toppra-torque"))

    def reused_by(j) -> list:
        reused = []
        (spec, payload, rows), = _run_jobs([j], 1, "test", cache, True, reused)
        assert spec == "toppra-torque" and payload == 40.0 and len(rows) == 1 and not rows[0]["success"]
        return reused

    assert reused_by(job) == [] and stamp.read_text().strip() == job_fingerprint(job)
    assert reused_by(job) == [str(_job_table(cache, "toppra-torque"))]
    other = ("toppra-torque", [40.0], str(tasks_path), {**settings, "budget_s": 0.6}, 0)
    assert job_fingerprint(other) != job_fingerprint(job)
    assert job_fingerprint(("toppra-torque", [40.0], str(tasks_path), {**settings, "workers": 7}, 0)) == job_fingerprint(job)
    assert reused_by(other) == [] and stamp.read_text().strip() == job_fingerprint(other)


def test_fingerprint_follows_the_checkpoints_not_the_model_sets_inside_the_models_folder(tmp_path):
    """A job's fingerprint changes with a checkpoint in its models folder, and not with a folder of
    other models inside it (the quick pipeline writes `models/repro/` beside the shipped ones)."""
    from dataclasses import asdict

    from pipeline.evaluate import _code_and_models_digest, job_fingerprint

    models = tmp_path / "models"
    models.mkdir()
    (models / "one-hot.pt").write_bytes(b"weights")
    tasks_path = tmp_path / "tasks.json"
    tasks_path.write_text("[]")
    job = ("diffusion-ddim/one-hot", [3.0], str(tasks_path), asdict(EvalParams(models=str(models))), 0)

    def fingerprint() -> str:
        _code_and_models_digest.cache_clear()
        return job_fingerprint(job)

    before = fingerprint()
    (models / "repro").mkdir()
    (models / "repro" / "one-hot.pt").write_bytes(b"other weights")
    assert fingerprint() == before
    (models / "one-hot.pt").write_bytes(b"retrained weights")
    assert fingerprint() != before


def test_side_by_side_plans_every_method_on_a_task_before_the_next_each_as_if_alone():
    """`plan_side_by_side`: after one untimed warm-up plan each, the planners take their turns on a
    task before the next task, each starting with the validator's memos empty (a planner that plans
    after another would otherwise find the verdicts the first one left), rows in task order."""
    from pipeline.core import validity
    from pipeline.planners import make_planner, plan_side_by_side
    from pipeline.task_sampler import sample_tasks

    tasks = sample_tasks(2, 11, payload_kg=3.0, prefix="s", progress=False)
    calls = []

    def logged(planner, name):
        plan = planner.plan

        def wrapper(task, deadline):
            calls.append((name, task.id, len(validity._MEMO)))
            return plan(task, deadline)
        planner.plan = wrapper
        return planner

    planners = {name: logged(make_planner(name, budget_s=1.0, seed=0), name)
                for name in ("toppra-torque", "plan-filter")}
    rows = plan_side_by_side(planners, tasks, warmup=1, warmup_budget_s=0.5)
    ids = [t.id for t in tasks]
    assert [c[:2] for c in calls] == [("toppra-torque", ids[0]), ("plan-filter", ids[0]),  # the warm-ups
                                      ("toppra-torque", ids[0]), ("plan-filter", ids[0]),
                                      ("toppra-torque", ids[1]), ("plan-filter", ids[1])]
    assert all(memo == 0 for _, _, memo in calls[2:])
    assert len(validity._MEMO) > 0  # the planners did leave verdicts behind them
    for name, planner_rows in rows.items():
        assert [r["task_id"] for r in planner_rows] == ids and all(r["method"] == name for r in planner_rows)
        assert any(r["success"] for r in planner_rows)


def test_side_by_side_jobs_split_the_tasks_and_keep_payload_then_task_order(tmp_path):
    """`run_side_by_side` in jobs of one task each: every method's table holds every task at every
    payload, in payload then task order, as one job over all tasks gives; with a cache folder and
    `resume`, the same jobs are read back, and a changed setting plans them again."""
    from dataclasses import asdict

    from pipeline.core.tasks import save_tasks
    from pipeline.evaluate import run_side_by_side
    from pipeline.task_sampler import sample_tasks

    tasks_path = tmp_path / "tasks.json"
    tasks = sample_tasks(2, 5, payload_kg=3.0, prefix="c", progress=False)
    save_tasks(tasks_path, tasks)
    specs = ["toppra-torque", "plan-filter"]
    settings = asdict(EvalParams(budget_s=0.5, models=str(tmp_path / "models"), workers=2, chunk_tasks=1))

    def run(settings, cache=None, resume=False, out="tables"):
        reused = []
        res = run_side_by_side(specs, [40.0, 45.0], str(tasks_path), settings, "test", tmp_path / out, cache,
                               resume, reused)  # above what the Panda holds: refused at once
        return res, reused

    res, reused = run(settings, tmp_path / "cache", resume=True)
    assert reused == [] and sorted((s, m) for s, m, _ in res) == sorted((s, m) for s in specs for m in (40.0, 45.0))
    for spec in specs:
        table = pq.read_table(tmp_path / "tables" / f"{file_token(spec)}.parquet")
        assert table.column("payload_kg").to_pylist() == [40.0] * 2 + [45.0] * 2
        assert table.column("task_id").to_pylist() == [t.id for t in tasks] * 2
        assert not any(table.column("success").to_pylist())
    run({**settings, "chunk_tasks": 2}, out="one-job")
    for spec in specs:
        a, b = (pq.read_table(tmp_path / d / f"{file_token(spec)}.parquet") for d in ("tables", "one-job"))
        assert a.column("task_id").to_pylist() == b.column("task_id").to_pylist()
        assert a.column("failure").to_pylist() == b.column("failure").to_pylist()
    _, reused = run(settings, tmp_path / "cache", resume=True)
    assert reused == [str(tmp_path / "cache" / f"chunk-{i:03d}") for i in range(2)]
    _, reused = run({**settings, "budget_s": 0.6}, tmp_path / "cache", resume=True)
    assert reused == []
