"""benchmarks/missed_tasks.py on hand-made evaluation tables: only the pairs the second method solves
and the first does not are counted, by the category of the first one's failure, per payload and scene
type; `--scene` keeps one type; a missing table exits 2 with its path."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq

SCRIPT = Path(__file__).resolve().parents[1] / "benchmarks" / "missed_tasks.py"


def _table(path: Path, rows: list[tuple[str, float, bool, str]]) -> str:
    pq.write_table(pa.table({"task_id": [r[0] for r in rows], "payload_kg": [r[1] for r in rows],
                             "success": [r[2] for r in rows], "failure": [r[3] for r in rows]}), path)
    return str(path)


def _run(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, str(SCRIPT), *args], capture_output=True, text=True)


def test_misses_are_counted_by_category_payload_and_scene(tmp_path):
    box, cage = "mbm-box-0001-3kg", "mbm-cage-0002-3kg"
    planner = _table(tmp_path / "a.parquet", [
        (box, 3.0, False, "no valid sample of 50 (SPEC 6.7: collision along the sampled path)"),
        (box, 7.0, False, "no valid sample of 9 (static torque above the limit along the sampled path)"),
        (cage, 3.0, False, "no valid sample of 12 (clearance: 0.700 mm from obstacle 0, 2.000 mm promised)"),
        ("mbm-box-0003-3kg", 3.0, False, "no valid sample of 3 (clearance: 1.500 mm from obstacle 2, ...)"),
        ("mbm-box-0004-3kg", 3.0, True, ""),  # solved by both: not a miss
        ("mbm-box-0005-3kg", 3.0, False, "SPEC 6.7: collision"),  # the other misses it too
        ("mbm-box-0006-3kg", 3.0, False, "SPEC 6.7: collision"),  # not in the other table
    ])
    other = _table(tmp_path / "b.parquet", [
        (box, 3.0, True, ""), (box, 7.0, True, ""), (cage, 3.0, True, ""), ("mbm-box-0003-3kg", 3.0, True, ""),
        ("mbm-box-0004-3kg", 3.0, True, ""), ("mbm-box-0005-3kg", 3.0, False, "budget")])
    done = _run(planner, "--solved-by", other)
    assert done.returncode == 0, done.stderr
    out = json.loads(done.stdout)
    assert out["3kg"]["all"] == {"tasks": 3, "by_category": {"collision along the path": 1, "clearance": 2},
                                 "clearance_mm_range": [0.7, 1.5]}
    assert out["3kg"]["box"]["tasks"] == 2 and out["3kg"]["cage"]["by_category"] == {"clearance": 1}
    assert out["7kg"]["all"]["by_category"] == {"static torque along the path": 1}
    only_box = json.loads(_run(planner, "--solved-by", other, "--scene", "box").stdout)
    assert only_box["3kg"]["all"]["tasks"] == 2 and "cage" not in only_box["3kg"]


def test_a_missing_table_exits_2_with_its_path(tmp_path):
    planner = _table(tmp_path / "a.parquet", [("t", 3.0, False, "x")])
    done = _run(planner, "--solved-by", str(tmp_path / "absent.parquet"))
    assert done.returncode == 2 and "absent.parquet" in done.stderr and not done.stdout
    (tmp_path / "broken.parquet").write_bytes(b"not parquet")
    done = _run(str(tmp_path / "broken.parquet"), "--solved-by", planner)
    assert done.returncode == 2 and "broken.parquet" in done.stderr
