"""SPEC section 4: the task file, its field-level errors, and atomic writing."""

from __future__ import annotations

import copy
import json
import os

import numpy as np
import pytest

from pipeline.core.robot import Q_MAX, Q_MIN
from pipeline.core.scene import Box
from pipeline.core.tasks import TASKS_FORMAT, Task, TaskFileError, load_tasks, save_tasks, write_atomic

TID = "t0001"


def good_doc() -> dict:
    return {
        "format": "supernominal-tasks/1",
        "tasks": [
            {"id": TID,
             "start": [0.0, -0.785398, 0.0, -2.35619, 0.0, 1.5707, 0.785398],
             "goal": [0.5, -0.3, 0.1, -2.0, 0.05, 1.9, -0.4],
             "payload_kg": 6.0,
             "obstacles": [{"center": [0.35, 0.0, -0.025], "half_extents": [0.65, 0.8, 0.025]},
                           {"center": [0.5, 0.1, 0.05], "half_extents": [0.05, 0.04, 0.05],
                            "quaternion_xyzw": [0.0, 0.0, 0.3826834323650898, 0.9238795325112867]}]},
            {"id": "t0002",
             "start": [0.1, 0.2, 0.3, -1.0, 0.1, 1.0, 0.0],
             "goal": [-0.1, 0.2, -0.3, -1.5, 0.2, 2.0, 1.0],
             "payload_kg": 0,
             "obstacles": []},
        ],
    }


def write_json(path, doc) -> None:
    path.write_text(json.dumps(doc), encoding="utf-8")


def raises_naming(path, *words: str) -> TaskFileError:
    with pytest.raises(TaskFileError) as info:
        load_tasks(path)
    msg = str(info.value)
    for w in words:
        assert w in msg, (w, msg)
    return info.value


# ----------------------------------------------------------------------------------------------
# valid files


def test_load_valid_file(tmp_path):
    p = tmp_path / "tasks.json"
    write_json(p, good_doc())
    tasks = load_tasks(p)
    assert [t.id for t in tasks] == [TID, "t0002"]
    t = tasks[0]
    np.testing.assert_array_equal(t.start, good_doc()["tasks"][0]["start"])
    np.testing.assert_array_equal(t.goal, good_doc()["tasks"][0]["goal"])
    assert t.start.shape == (7,) and t.start.dtype == float
    assert t.payload_kg == 6.0 and isinstance(tasks[1].payload_kg, float) and tasks[1].payload_kg == 0.0
    assert t.obstacles[0] == Box((0.35, 0.0, -0.025), (0.65, 0.8, 0.025), (0.0, 0.0, 0.0, 1.0))  # default quaternion
    assert t.obstacles[1].quaternion_xyzw == (0.0, 0.0, 0.3826834323650898, 0.9238795325112867)
    assert tasks[1].obstacles == []


def test_round_trip(tmp_path):
    src = tmp_path / "a.json"
    write_json(src, good_doc())
    tasks = load_tasks(src)
    dst = tmp_path / "sub" / "b.json"
    save_tasks(dst, tasks)
    doc = json.loads(dst.read_text(encoding="utf-8"))
    assert doc["format"] == TASKS_FORMAT
    again = load_tasks(dst)
    assert len(again) == len(tasks)
    for a, b in zip(tasks, again):
        assert a.id == b.id and a.payload_kg == b.payload_kg and a.obstacles == b.obstacles
        np.testing.assert_array_equal(a.start, b.start)  # exact: floats survive JSON
        np.testing.assert_array_equal(a.goal, b.goal)
    save_tasks(tmp_path / "c.json", again)
    assert (tmp_path / "c.json").read_bytes() == dst.read_bytes()


def test_round_trip_reference_file(tmp_path, spec_tasks_json, spec_tasks):
    save_tasks(tmp_path / "ref.json", list(spec_tasks.values()))
    again = load_tasks(tmp_path / "ref.json")
    assert [t.id for t in again] == [t["id"] for t in spec_tasks_json["tasks"]]
    for raw, t in zip(spec_tasks_json["tasks"], again):
        assert t.start.tolist() == raw["start"] and t.goal.tolist() == raw["goal"]
        assert [list(b.center) for b in t.obstacles] == [o["center"] for o in raw["obstacles"]]


def test_task_with_payload():
    t = Task("x", np.zeros(7), np.ones(7), 1.0, [Box((0, 0, 0), (1, 1, 1))])
    h = t.with_payload(7.5)
    assert h.payload_kg == 7.5 and t.payload_kg == 1.0 and h.obstacles == t.obstacles and h.id == "x"


def test_unknown_keys_ignored(tmp_path):
    doc = good_doc()
    doc["comment"] = "generated"
    doc["tasks"][0]["note"] = {"anything": [1, 2, None]}
    doc["tasks"][0]["start_deg"] = "not checked"
    doc["tasks"][0]["obstacles"][0]["color"] = "brown"
    p = tmp_path / "extra.json"
    write_json(p, doc)
    q = tmp_path / "plain.json"
    write_json(q, good_doc())
    a, b = load_tasks(p), load_tasks(q)
    assert [t.to_json() for t in a] == [t.to_json() for t in b]


# ----------------------------------------------------------------------------------------------
# malformed tasks: the message names the task id and the field


@pytest.mark.parametrize("key", ["start", "goal", "payload_kg", "obstacles"])
def test_missing_key(tmp_path, key):
    doc = good_doc()
    del doc["tasks"][0][key]
    write_json(tmp_path / "f.json", doc)
    raises_naming(tmp_path / "f.json", TID, key)


def test_missing_key_in_second_task_names_it(tmp_path):
    doc = good_doc()
    del doc["tasks"][1]["goal"]
    write_json(tmp_path / "f.json", doc)
    err = raises_naming(tmp_path / "f.json", "t0002", "goal")
    assert TID not in str(err)


def test_missing_id(tmp_path):
    doc = good_doc()
    del doc["tasks"][1]["id"]
    write_json(tmp_path / "f.json", doc)
    raises_naming(tmp_path / "f.json", "#1", "id")


def test_duplicate_id(tmp_path):
    doc = good_doc()
    doc["tasks"][1]["id"] = TID
    write_json(tmp_path / "f.json", doc)
    raises_naming(tmp_path / "f.json", TID, "id")


@pytest.mark.parametrize("key, value", [
    ("start", [0.0] * 6), ("start", [0.0, 0.0, 0.0, -1.0, 0.0, 1.0, 0.0, 0.0]), ("goal", [0.1] * 6),
    ("goal", []), ("start", 0.5), ("goal", "0 0 0 -1 0 1 0"), ("start", [0.0, 0.0, 0.0, -1.0, 0.0, 1.0, "0"]),
    ("start", [0.0, 0.0, 0.0, -1.0, 0.0, 1.0, None]), ("goal", [0.0, 0.0, 0.0, -1.0, 0.0, 1.0, True]),
])
def test_wrong_length_or_type(tmp_path, key, value):
    doc = good_doc()
    doc["tasks"][0][key] = value
    write_json(tmp_path / "f.json", doc)
    raises_naming(tmp_path / "f.json", TID, key)


@pytest.mark.parametrize("field, literal", [
    ("start", "NaN"), ("goal", "Infinity"), ("start", "-Infinity"), ("goal", "1e999"), ("start", "-1e999"),
    ("payload_kg", "NaN"), ("payload_kg", "1e999"), ("obstacles[0].center", "NaN"),
    ("obstacles[1].half_extents", "1e999"), ("obstacles[1].quaternion_xyzw", "NaN"),
])
def test_non_finite_number(tmp_path, field, literal):
    """Written as JSON text, since json.dumps would refuse or round them."""
    doc = good_doc()
    marker = 987654.25
    if field in ("start", "goal"):
        doc["tasks"][0][field][2] = marker
    elif field == "payload_kg":
        doc["tasks"][0]["payload_kg"] = marker
    else:
        k = int(field[len("obstacles[")])
        doc["tasks"][0]["obstacles"][k][field.split(".")[1]][0] = marker
    text = json.dumps(doc)
    assert text.count(repr(marker)) == 1
    (tmp_path / "f.json").write_text(text.replace(repr(marker), literal), encoding="utf-8")
    raises_naming(tmp_path / "f.json", TID, field.split(".")[-1], "obstacles" if "obstacles" in field else field)


@pytest.mark.parametrize("field", ["payload_kg", "start"])
def test_huge_integer_literal(tmp_path, field):
    """An integer literal too large for a float (1 followed by 400 zeros) is a non-finite number too."""
    doc = good_doc()
    marker = 987654.25
    if field == "start":
        doc["tasks"][0]["start"][0] = marker
    else:
        doc["tasks"][0]["payload_kg"] = marker
    (tmp_path / "f.json").write_text(json.dumps(doc).replace(repr(marker), "1" + "0" * 400), encoding="utf-8")
    raises_naming(tmp_path / "f.json", TID, field)


@pytest.mark.parametrize("key, joint, side", [("start", 3, "max"), ("start", 0, "min"), ("goal", 5, "min"),
                                              ("goal", 6, "max"), ("start", 1, "max")])
def test_outside_joint_limits(tmp_path, key, joint, side):
    doc = good_doc()
    doc["tasks"][0][key][joint] = float(Q_MAX[joint] + 1e-3 if side == "max" else Q_MIN[joint] - 1e-3)
    write_json(tmp_path / "f.json", doc)
    raises_naming(tmp_path / "f.json", TID, key, f"joint {joint + 1}")


@pytest.mark.parametrize("joint", range(7))
def test_exactly_at_joint_limits_accepted(tmp_path, joint):
    doc = good_doc()
    doc["tasks"][0]["start"][joint] = float(Q_MAX[joint])
    doc["tasks"][0]["goal"][joint] = float(Q_MIN[joint])
    write_json(tmp_path / "f.json", doc)
    assert load_tasks(tmp_path / "f.json")[0].start[joint] == Q_MAX[joint]


@pytest.mark.parametrize("value", [-1.0, -1e-9, -3])
def test_negative_payload(tmp_path, value):
    doc = good_doc()
    doc["tasks"][0]["payload_kg"] = value
    write_json(tmp_path / "f.json", doc)
    raises_naming(tmp_path / "f.json", TID, "payload_kg")


@pytest.mark.parametrize("value", ["6.0", None, [6.0], True])
def test_payload_not_a_number(tmp_path, value):
    doc = good_doc()
    doc["tasks"][0]["payload_kg"] = value
    write_json(tmp_path / "f.json", doc)
    raises_naming(tmp_path / "f.json", TID, "payload_kg")


@pytest.mark.parametrize("key", ["half_extents", "center"])
def test_obstacle_missing_field(tmp_path, key):
    doc = good_doc()
    del doc["tasks"][0]["obstacles"][1][key]
    write_json(tmp_path / "f.json", doc)
    raises_naming(tmp_path / "f.json", TID, "obstacles[1]", key)


@pytest.mark.parametrize("key, value", [
    ("half_extents", [0.1, 0.1]), ("half_extents", [0.1, 0.0, 0.1]), ("half_extents", [0.1, -0.1, 0.1]),
    ("center", [0.1, 0.2, 0.3, 0.4]), ("quaternion_xyzw", [0.0, 0.0, 1.0]), ("quaternion_xyzw", [0.0, 0.0, 0.0, 0.0]),
])
def test_obstacle_bad_field(tmp_path, key, value):
    doc = good_doc()
    doc["tasks"][0]["obstacles"][1][key] = value
    write_json(tmp_path / "f.json", doc)
    raises_naming(tmp_path / "f.json", TID, "obstacles[1]", key)


@pytest.mark.parametrize("value", [{"center": [0, 0, 0]}, "box"])
def test_obstacles_not_a_list_of_objects(tmp_path, value):
    doc = good_doc()
    doc["tasks"][0]["obstacles"] = value if isinstance(value, str) else [value]
    write_json(tmp_path / "f.json", doc)
    raises_naming(tmp_path / "f.json", TID, "obstacles")


@pytest.mark.parametrize("fmt", ["supernominal-tasks/2", "supernominal-tasks", "", None, 1])
def test_wrong_format(tmp_path, fmt):
    doc = good_doc()
    doc["format"] = fmt
    write_json(tmp_path / "f.json", doc)
    raises_naming(tmp_path / "f.json", "format")


def test_missing_format(tmp_path):
    doc = good_doc()
    del doc["format"]
    write_json(tmp_path / "f.json", doc)
    raises_naming(tmp_path / "f.json", "format")


@pytest.mark.parametrize("doc", [[], {"format": TASKS_FORMAT}, {"format": TASKS_FORMAT, "tasks": {}}, "x"])
def test_bad_top_level(tmp_path, doc):
    write_json(tmp_path / "f.json", doc)
    with pytest.raises(TaskFileError):
        load_tasks(tmp_path / "f.json")


@pytest.mark.parametrize("text", ["", "not json", "{\"format\": \"supernominal-tasks/1\", \"tasks\": [", "{'a': 1}"])
def test_not_json(tmp_path, text):
    (tmp_path / "f.json").write_text(text, encoding="utf-8")
    raises_naming(tmp_path / "f.json", "f.json", "JSON")


def test_not_utf8(tmp_path):
    (tmp_path / "f.json").write_bytes(b"\xff\xfe{}")
    raises_naming(tmp_path / "f.json", "f.json")


def test_missing_file(tmp_path):
    raises_naming(tmp_path / "nope.json", "nope.json", "not found")


def test_directory_instead_of_file(tmp_path):
    (tmp_path / "d.json").mkdir()
    raises_naming(tmp_path / "d.json", "d.json")


def test_empty_task_list(tmp_path):
    write_json(tmp_path / "f.json", {"format": TASKS_FORMAT, "tasks": []})
    assert load_tasks(tmp_path / "f.json") == []


# ----------------------------------------------------------------------------------------------
# atomic writing


def test_write_atomic_leaves_no_temp_file(tmp_path):
    target = tmp_path / "out" / "data.bin"
    write_atomic(target, b"first")
    write_atomic(target, b"second")
    assert target.read_bytes() == b"second"
    assert sorted(os.listdir(target.parent)) == ["data.bin"]


def test_save_tasks_leaves_no_temp_file(tmp_path):
    src = tmp_path / "in.json"
    write_json(src, good_doc())
    save_tasks(tmp_path / "out.json", load_tasks(src))
    assert sorted(os.listdir(tmp_path)) == ["in.json", "out.json"]


def test_write_atomic_failure_keeps_old_file_and_no_temp(tmp_path):
    target = tmp_path / "data.bin"
    target.write_bytes(b"old")
    with pytest.raises(TypeError):
        write_atomic(target, "not bytes")  # fails inside the write, after the temp file exists
    assert target.read_bytes() == b"old"
    assert os.listdir(tmp_path) == ["data.bin"]


def test_save_tasks_does_not_mutate(tmp_path):
    src = tmp_path / "in.json"
    doc = good_doc()
    write_json(src, doc)
    tasks = load_tasks(src)
    before = copy.deepcopy([t.to_json() for t in tasks])
    save_tasks(tmp_path / "out.json", tasks)
    assert [t.to_json() for t in tasks] == before


def test_integer_literal_beyond_python_digit_limit(tmp_path):
    doc = good_doc()
    doc["tasks"][0]["payload_kg"] = 987654.25
    (tmp_path / "f.json").write_text(json.dumps(doc).replace("987654.25", "1" + "0" * 5000), encoding="utf-8")
    with pytest.raises(TaskFileError):
        load_tasks(tmp_path / "f.json")


# ----------------------------------------------------------------------------------------------
# obstacles that are not boxes, empty scenes, large scenes


@pytest.mark.parametrize("obstacle, words", [
    ({"type": "sphere", "center": [0.5, 0.0, 0.3], "radius": 0.1}, ["type", "sphere", "boxes"]),
    ({"type": "cylinder", "center": [0.5, 0.0, 0.3], "half_extents": [0.1, 0.1, 0.2]}, ["type", "cylinder"]),
    ({"type": 3, "center": [0.5, 0.0, 0.3], "half_extents": [0.1, 0.1, 0.2]}, ["type"]),
    ({"center": [0.5, 0.0, 0.3], "radius": 0.1}, ["half_extents", "missing", "boxes"]),
    ({"center": [0.5, 0.0, 0.3], "half_extents": [0.1, 0.1, 0.1, 0.1]}, ["half_extents"]),
    ({"center": [0.5, 0.0, 0.3], "half_extents": [0.1, float("inf"), 0.1]}, ["half_extents", "finite"]),
    ({"center": [0.5, float("nan"), 0.3], "half_extents": [0.1, 0.1, 0.1]}, ["center", "finite"]),
    ({"center": [0.5, 0.0], "half_extents": [0.1, 0.1, 0.1]}, ["center"]),
])
def test_non_box_or_malformed_obstacle_names_task_and_field(tmp_path, obstacle, words):
    doc = good_doc()
    doc["tasks"][1]["obstacles"] = [{"center": [0.35, 0.0, -0.025], "half_extents": [0.65, 0.8, 0.025]}, obstacle]
    (tmp_path / "f.json").write_text(json.dumps(doc, allow_nan=True), encoding="utf-8")
    raises_naming(tmp_path / "f.json", "t0002", "obstacles[1]", *words)


def test_explicit_box_type_accepted(tmp_path):
    doc = good_doc()
    doc["tasks"][0]["obstacles"][1]["type"] = "box"
    write_json(tmp_path / "f.json", doc)
    assert load_tasks(tmp_path / "f.json")[0].obstacles[1].half_extents == (0.05, 0.04, 0.05)


def test_plan_cli_rejects_non_box_obstacle_without_traceback(tmp_path, capsys):
    from pipeline.cli import main

    doc = good_doc()
    doc["tasks"][0]["obstacles"][1] = {"type": "sphere", "center": [0.5, 0.0, 0.3], "radius": 0.1}
    write_json(tmp_path / "f.json", doc)
    rc = main(["plan", str(tmp_path / "f.json"), "--method", "toppra-torque", "--out", str(tmp_path / "o.parquet")])
    err = capsys.readouterr().err
    assert rc != 0
    assert TID in err and "obstacles[1].type" in err and "sphere" in err
    assert "Traceback" not in err
    assert not (tmp_path / "o.parquet").exists()


def test_empty_obstacle_list_loads_and_plans(tmp_path):
    import pyarrow.parquet as pq

    from pipeline.cli import main

    doc = good_doc()
    doc["tasks"] = [doc["tasks"][1]]
    doc["tasks"][0]["payload_kg"] = 1.0
    write_json(tmp_path / "f.json", doc)
    assert load_tasks(tmp_path / "f.json")[0].obstacles == []
    rc = main(["plan", str(tmp_path / "f.json"), "--method", "toppra-torque", "--budget", "2",
               "--out", str(tmp_path / "o.parquet")])
    assert rc == 0
    table = pq.read_table(tmp_path / "o.parquet")
    assert table.column("success").to_pylist() == [True]


def test_scene_with_hundreds_of_boxes_loads(tmp_path):
    from pipeline.core.scene import CollisionScene

    rng = np.random.default_rng(7)
    doc = good_doc()
    centers = np.column_stack([rng.uniform(-2.0, 2.0, 400), rng.uniform(-2.0, 2.0, 400), rng.uniform(1.5, 2.5, 400)])
    doc["tasks"][0]["obstacles"] = [{"center": c.tolist(), "half_extents": [0.02, 0.03, 0.04]} for c in centers]
    write_json(tmp_path / "f.json", doc)
    task = load_tasks(tmp_path / "f.json")[0]
    assert len(task.obstacles) == 400
    assert task.obstacles[123].center == tuple(centers[123])
    # every box lies above 1.45 m, out of the arm's reach at its start pose: a real check on 400 boxes
    assert not CollisionScene(task.obstacles).in_collision(task.start)
    # one more box around the hand makes it collide
    hit = CollisionScene(task.obstacles + [Box((0.3, 0.0, 0.5), (0.3, 0.3, 0.3))])
    assert hit.in_collision(task.start)
