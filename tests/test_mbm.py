"""The MotionBenchMaker section (pipeline.mbm) on its own tiny box scenes: tables, metrics, report and
plot; scene types from ids never seen before; the union and paired metrics on hand-made rows."""

from __future__ import annotations

import json

import numpy as np
import pyarrow.parquet as pq
import pytest

from pipeline.core.tasks import Task, save_tasks
from pipeline.core.scene import Box
from pipeline.evaluate import file_token
from pipeline.mbm import ALL_SCENES, MbmParams, evaluate_mbm, scene_type
from pipeline.metrics import ALL_METHODS, method_metrics

READY = np.array([0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785])
GOAL_A = np.array([0.5, -0.3, 0.1, -2.0, 0.05, 1.9, -0.4])
GOAL_B = np.array([-0.4, -0.2, -0.1, -2.1, 0.0, 1.9, 0.6])
FLOOR = Box((0.3, 0.0, -0.02), (0.8, 0.8, 0.02))


def shelf() -> list[Box]:
    """A floor, a back panel behind the arm and a shelf board above it (the MotionBenchMaker kind of
    scene, boxes only)."""
    return [FLOOR, Box((-0.55, 0.0, 0.6), (0.02, 0.6, 0.6)), Box((0.3, 0.0, 1.25), (0.4, 0.6, 0.02))]


def crate() -> list[Box]:
    """An open box on the floor beside the arm: a bottom and four walls."""
    c = np.array([0.35, -0.55, 0.0])
    walls = [Box(tuple(c + [0, 0, 0.01]), (0.12, 0.1, 0.01))]
    walls += [Box(tuple(c + [sx * 0.12, 0, 0.08]), (0.01, 0.1, 0.08)) for sx in (-1, 1)]
    walls += [Box(tuple(c + [0, sy * 0.1, 0.08]), (0.12, 0.01, 0.08)) for sy in (-1, 1)]
    return [FLOOR] + walls


def test_scene_type_from_the_id():
    assert scene_type("mbm-bookshelf_small-0004-3kg") == "bookshelf_small"
    assert scene_type("mbm-table_pick-0100-7kg") == "table_pick"
    assert scene_type("mbm-kitchen-shelf_2-0012-5.5kg") == "kitchen-shelf_2"  # dashes and digits in the name
    assert scene_type("mbm-box-7") == "box"
    assert scene_type("t0001") == "other"


def test_section_writes_tables_metrics_report_and_plot(tmp_path):
    tasks = [Task("mbm-shelfy-0001-3kg", READY, GOAL_A, 3.0, shelf()),
             Task("mbm-shelfy-0002-5kg", READY, GOAL_B, 5.0, shelf()),
             Task("mbm-crate_top-0007-3kg", READY, GOAL_A, 3.0, crate())]
    save_tasks(tmp_path / "tasks.json", tasks)
    methods = ["toppra-torque", "plan-filter"]
    p = MbmParams(tasks=str(tmp_path / "tasks.json"), out=str(tmp_path / "out"), report=str(tmp_path / "rep"),
                  metrics=str(tmp_path / "rep" / "metrics.json"), methods=methods, reference="toppra-torque",
                  budget_s=1.0, workers=2, record_tasks=0)
    summary = evaluate_mbm(p)
    solved: dict[str, set] = {}
    for spec in methods:
        table = pq.read_table(tmp_path / "out" / f"{file_token(spec)}.parquet")
        payload_of = dict(zip(table.column("task_id").to_pylist(), table.column("payload_kg").to_pylist()))
        assert payload_of == {t.id: t.payload_kg for t in tasks}  # every task once, at its own payload
        for tid, ok in zip(table.column("task_id").to_pylist(), table.column("success").to_pylist()):
            if ok:
                solved.setdefault(tid, set()).add(spec)
    assert solved  # the scenes leave room: the union below is not vacuous
    written = json.loads((tmp_path / "rep" / "metrics.json").read_text())
    assert written["scene_types"] == ["crate_top", "shelfy"]
    m = written["metrics"]
    assert set(m) == {ALL_SCENES, "crate_top", "shelfy"}
    for g, ids in ((ALL_SCENES, [t.id for t in tasks]), ("shelfy", [tasks[0].id, tasks[1].id]),
                   ("crate_top", [tasks[2].id])):
        for pl in {f"{t.payload_kg:g}kg" for t in tasks if t.id in ids}:
            here = [t for t in tasks if t.id in ids and f"{t.payload_kg:g}kg" == pl]
            assert m[g][ALL_METHODS][pl]["tasks"] == len(here)
            assert m[g][ALL_METHODS][pl]["union_success"] == sum(t.id in solved for t in here)
            assert m[g][ALL_METHODS][pl]["static_bound"] == len(here)  # light payloads at these poses
            for spec in methods:
                assert m[g][spec][pl]["success"] == sum(spec in solved.get(t.id, ()) for t in here)
    assert "paired_vs_plan-filter" in m[ALL_SCENES]["toppra-torque"]["3kg"]
    report = (tmp_path / "rep" / "REPORT.md").read_text()
    assert "Scene type crate_top" in report and "Scene type shelfy" in report
    assert written["git_commit"] in report
    png = (tmp_path / "rep" / "success.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) < 200_000
    assert summary["tasks"] == 3


def row(task_id, payload, success, plan_time, duration=None):
    if not success:
        return {"task_id": task_id, "payload_kg": payload, "success": False, "plan_time_s": plan_time,
                "t": None, "q": None, "qd": None, "qdd": None}
    q = np.zeros((2, 7))
    q[1, 0] = 1.0
    return {"task_id": task_id, "payload_kg": payload, "success": True, "plan_time_s": plan_time,
            "t": np.array([0.0, duration]), "q": q, "qd": np.zeros((2, 7)), "qdd": np.zeros((2, 7))}


def test_union_static_bound_and_paired_per_scene_on_hand_made_rows():
    ids = ["mbm-alpha-0001-3kg", "mbm-alpha-0002-3kg", "mbm-beta_new-0001-3kg", "mbm-beta_new-0002-50kg"]
    tasks = {tid: Task(tid, READY, GOAL_A, 50.0 if tid.endswith("50kg") else 3.0, []) for tid in ids}
    rows = {"ref": [row(ids[0], 3.0, True, 0.1, 2.0), row(ids[1], 3.0, False, 2.0),
                    row(ids[2], 3.0, True, 0.3, 4.0), row(ids[3], 50.0, False, 0.01)],
            "x": [row(ids[0], 3.0, True, 1.0, 1.0), row(ids[1], 3.0, True, 2.0, 1.0),
                  row(ids[2], 3.0, False, 2.0), row(ids[3], 50.0, False, 0.01)]}
    m = method_metrics(rows, tasks, "ref", groups=lambda tid: (scene_type(tid), "all"), clearance=False,
                       execution=False)
    assert set(m) == {"all", "alpha", "beta_new"}
    assert m["all"][ALL_METHODS]["3kg"] == {"tasks": 3, "union_success": 3, "union_success_rate": 1.0,
                                            "static_bound": 3, "static_bound_rate": 1.0}
    assert m["all"][ALL_METHODS]["50kg"]["union_success"] == 0
    assert m["all"][ALL_METHODS]["50kg"]["static_bound"] == 0  # no pose holds 50 kg
    assert m["beta_new"][ALL_METHODS]["3kg"]["union_success"] == 1
    assert m["all"]["ref"]["3kg"]["success"] == 2 and m["all"]["x"]["3kg"]["success"] == 2
    both = m["alpha"]["ref"]["3kg"]["paired_vs_x"]
    assert both["both_solved"] == 1  # alpha-0001 only
    assert both["plan_time_s_median_ratio"] == pytest.approx(0.1)
    assert both["duration_s_median_ratio"] == pytest.approx(2.0)
    assert m["all"]["ref"]["3kg"]["paired_vs_x"]["both_solved"] == 1
    assert m["beta_new"]["ref"]["3kg"]["paired_vs_x"]["both_solved"] == 0
    assert "paired_vs_ref" not in m["all"]["x"]["3kg"]
