"""benchmarks/fallback_stages.py on hand-made evaluation tables: successes split by the planner that
returned them, medians over successes only, the diffusion planner's own successes past the handoff
counted, and a missing or unreadable table refused with exit 2 and its path."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq

SCRIPT = Path(__file__).resolve().parents[1] / "benchmarks" / "fallback_stages.py"


def _table(path: Path, rows: list[tuple[float, bool, float, str]]) -> str:
    pq.write_table(pa.table({"payload_kg": [r[0] for r in rows], "success": [r[1] for r in rows],
                             "plan_time_s": [r[2] for r in rows],
                             "info": [json.dumps({"stage": r[3]}) for r in rows]}), path)
    return str(path)


def _run(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, str(SCRIPT), *args], capture_output=True, text=True)


def test_successes_are_split_by_stage_and_timed_over_successes_only(tmp_path):
    fallback = _table(tmp_path / "fb.parquet", [
        (3.0, True, 0.1, "diffusion-ddim/one-hot"), (3.0, True, 0.9, "ompl-refine"),
        (3.0, True, 0.3, "diffusion-ddim/one-hot"), (3.0, False, 2.0, ""), (5.0, False, 2.0, "")])
    alone = _table(tmp_path / "alone.parquet", [
        (3.0, True, 0.2, ""), (3.0, True, 0.7, ""), (3.0, True, 1.5, ""), (3.0, False, 2.0, ""),
        (5.0, True, 0.6, "")])
    done = _run(fallback, "--alone", alone, "--budget", "2", "--share", "0.25")
    assert done.returncode == 0, done.stderr
    split = json.loads(done.stdout)
    assert split["3kg"]["by_stage"] == {"diffusion-ddim/one-hot": 2, "ompl-refine": 1}
    assert split["3kg"]["success"] == 3 and split["3kg"]["tasks"] == 4
    assert split["3kg"]["plan_time_success_median_s"] == 0.3  # the 2 s failure is not a success
    assert split["3kg"]["alone"] == {"success": 3, "after_handoff": 2}  # 0.7 and 1.5 s, past 0.5 s
    assert split["5kg"]["success"] == 0 and split["5kg"]["plan_time_success_median_s"] is None
    assert split["5kg"]["alone"] == {"success": 1, "after_handoff": 1}
    assert "reference" not in split["3kg"]


def test_a_missing_table_exits_2_naming_it(tmp_path):
    done = _run(str(tmp_path / "absent.parquet"))
    assert done.returncode == 2 and "absent.parquet" in done.stderr and "Traceback" not in done.stderr


def test_an_unreadable_table_exits_2_naming_it(tmp_path):
    broken = tmp_path / "broken.parquet"
    broken.write_bytes(b"not parquet")
    done = _run(str(broken))
    assert done.returncode == 2 and "broken.parquet" in done.stderr and "Traceback" not in done.stderr
