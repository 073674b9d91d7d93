"""benchmarks/results_table.py on hand-made metrics files: the cells carry the values written here,
methods are filtered and ordered, null statistics print as "-", and bad input exits 2 with a message
naming the file and the key."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
from _helpers import benchmark_module

SCRIPT = Path(__file__).resolve().parents[1] / "benchmarks" / "results_table.py"


rt = benchmark_module("results_table")

HEADLINE = {"benchmark": {
    # Written in an order other than the table's, with a method the default list leaves out.
    "toppra-torque": {"3kg": {"success_rate": 0.9, "time_median_s": 0.0215, "time_mean_s": 0.03},
                      "9kg": {"success_rate": 0.25, "time_median_s": 0.0245, "time_mean_s": 0.07}},
    "diffusion-ddim/numeric": {"3kg": {"success_rate": 0.5, "time_median_s": 0.001, "time_mean_s": 0.001}},
    "diffusion-ddim/one-hot": {"3kg": {"success_rate": 1.0, "time_median_s": 0.0032, "time_mean_s": 0.01},
                               "9kg": {"success_rate": 0.0, "time_median_s": None, "time_mean_s": None}},
}}

DETAIL = {"benchmark": {
    "toppra-torque": {"3kg": {"tasks": 20, "success_rate": 0.9, "duration_success_median_s": 2.25,
                              "plan_execute_success_median_s": 2.2715},
                      "9kg": {"tasks": 20, "success_rate": 0.25, "duration_success_median_s": 3.5,
                              "plan_execute_success_median_s": 3.5245}},
    "diffusion-ddim/one-hot": {"3kg": {"tasks": 20, "success_rate": 1.0, "duration_success_median_s": 1.5,
                                       "plan_execute_success_median_s": 1.5032},
                               "9kg": {"tasks": 20, "success_rate": 0.0, "duration_success_median_s": None,
                                       "plan_execute_success_median_s": None}},
}}


def _mbm_entry(tasks, rate, plan, duration, plan_execute):
    return {"tasks": tasks, "success": round(tasks * rate), "success_rate": rate,
            "plan_time_all_median_s": 9.9, "plan_time_success_median_s": plan,
            "duration_success_median_s": duration, "plan_execute_success_median_s": plan_execute}


MBM = {"command": "supernominal evaluate --section evaluate_mbm", "git_commit": "0123abcd4567",
       "date_utc": "2030-01-02 03:04 UTC", "tasks_file": "mbm-test.json",
       "metrics": {"all": {
           "plan-filter": {"5kg": _mbm_entry(8, 0.125, 1.25, 1.75, 3.0)},
           "diffusion-ddim/one-hot": {"3kg": _mbm_entry(8, 0.375, 2.125, 4.0, 6.125),
                                      "5kg": _mbm_entry(8, 0.0, None, None, None)},
           "_all_methods": {"3kg": {"tasks": 8, "union_success_rate": 0.5, "static_bound_rate": 1.0},
                            "5kg": {"tasks": 8, "union_success_rate": 0.125, "static_bound_rate": 0.75}}}}}


def _write(tmp_path: Path, name: str, data) -> Path:
    path = tmp_path / name
    path.write_text(json.dumps(data))
    return path


@pytest.fixture
def sources(tmp_path):
    return (_write(tmp_path, "metrics.json", HEADLINE), _write(tmp_path, "detail.json", DETAIL),
            _write(tmp_path, "mbm.json", MBM))


def _rows(text: str) -> dict[str, list[str]]:
    """Markdown table rows by their first cell, in the order printed (later blocks after earlier ones)."""
    rows = {}
    for line in text.splitlines():
        if line.startswith("| ") and not line.startswith("| method"):
            cells = [c.strip() for c in line.strip("|").split("|")]
            rows.setdefault(cells[0], []).append(cells[1:])
    return rows


def test_cells_carry_the_written_values_in_the_method_order(sources):
    headline, detail, mbm = sources
    text = rt.results_table(headline, detail, mbm)
    rows = _rows(text)
    assert rows["diffusion-ddim/one-hot"][0] == ["100% / 3.2 ms / 1.50 s / 1.50 s", "0% / - / - / -"]
    assert rows["toppra-torque"][0] == ["90% / 22 ms / 2.25 s / 2.27 s", "25% / 24 ms / 3.50 s / 3.52 s"]
    assert rows["diffusion-ddim/one-hot"][1] == ["37.5% / 2.12 s / 4.00 s / 6.12 s", "0% / - / - / -"]
    # plan-filter has no 3 kg entry in the MotionBenchMaker file: its cell there is "-".
    assert rows["plan-filter"][0] == ["-", "12.5% / 1.25 s / 1.75 s / 3.00 s"]
    assert rows["any method listed in the file / static bound"][0] == ["50% / 100%", "12.5% / 75%"]
    # Not a main method: left out by default, listed when asked for.
    assert "diffusion-ddim/numeric" not in rows
    order = [line.split("|")[1].strip() for line in text.splitlines() if line.startswith("| diffusion") or
             line.startswith("| toppra") or line.startswith("| plan-filter")]
    assert order == ["diffusion-ddim/one-hot", "toppra-torque", "diffusion-ddim/one-hot", "plan-filter"]
    assert "| method | 3 kg (20 tasks) | 9 kg (20 tasks) |" in text
    assert "| method | 3 kg (8 tasks) | 5 kg (8 tasks) |" in text
    assert "git_commit `0123abcd4567`" in text and "date_utc `2030-01-02 03:04 UTC`" in text
    chosen = _rows(rt.results_table(headline, None, None, ("diffusion-ddim/numeric", "toppra-torque")))
    assert list(chosen) == ["diffusion-ddim/numeric", "toppra-torque"]
    assert chosen["diffusion-ddim/numeric"][0] == ["50% / 1.0 ms / - / -", "-"]


def test_a_summary_of_another_run_is_not_mixed_in(tmp_path, sources):
    headline, _, mbm = sources
    other = json.loads(json.dumps(DETAIL))
    other["benchmark"]["toppra-torque"]["9kg"]["success_rate"] = 0.3
    text = rt.results_table(headline, _write(tmp_path, "other.json", other), None)
    assert _rows(text)["toppra-torque"][0] == ["90% / 22 ms / - / -", "25% / 24 ms / - / -"]
    assert "is another run" in text
    missing = rt.results_table(headline, tmp_path / "absent.json", None)
    assert _rows(missing)["diffusion-ddim/one-hot"][0][0] == "100% / 3.2 ms / - / -"
    assert "no such file" in missing


@pytest.mark.parametrize("which, drop, key", [
    ("mbm", ("metrics", "all", "diffusion-ddim/one-hot", "3kg", "duration_success_median_s"),
     "metrics.all.diffusion-ddim/one-hot.3kg.duration_success_median_s"),
    ("mbm", ("metrics", "all"), "metrics.all"),
    ("tabletop", ("benchmark", "toppra-torque", "9kg", "time_median_s"), "benchmark.toppra-torque.9kg.time_median_s"),
])
def test_a_missing_key_exits_2_naming_file_and_key(tmp_path, which, drop, key):
    data = json.loads(json.dumps(MBM if which == "mbm" else HEADLINE))
    node = data
    for k in drop[:-1]:
        node = node[k]
    del node[drop[-1]]
    bad = _write(tmp_path, "bad.json", data)
    good_mbm, good_top = _write(tmp_path, "mbm.json", MBM), _write(tmp_path, "top.json", HEADLINE)
    args = ["--tabletop", str(good_top if which == "mbm" else bad), "--tabletop-detail", str(tmp_path / "none.json"),
            "--mbm", str(bad if which == "mbm" else good_mbm)]
    proc = subprocess.run([sys.executable, str(SCRIPT), *args], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2
    assert proc.stdout == ""
    assert f"{bad}: missing key {key}" in proc.stderr
    assert "Traceback" not in proc.stderr


def test_wrong_types_and_unreadable_files_are_refused(tmp_path):
    data = json.loads(json.dumps(HEADLINE))
    data["benchmark"]["toppra-torque"]["3kg"]["success_rate"] = "ninety"
    with pytest.raises(rt.InputError, match=r"benchmark\.toppra-torque\.3kg\.success_rate is 'ninety'"):
        rt.results_table(_write(tmp_path, "t.json", data), None, None)
    (tmp_path / "broken.json").write_text("{not json")
    with pytest.raises(rt.InputError, match="not valid JSON"):
        rt.results_table(None, None, tmp_path / "broken.json")
    with pytest.raises(rt.InputError, match="none of the methods"):
        rt.results_table(_write(tmp_path, "t2.json", HEADLINE), None, None, ("ompl-refine",))


def _motion_entry(tasks, success, rate, plan, duration, plan_execute):
    return {"tasks": tasks, "success": success, "executable_rate_of_valid": rate, "plan_time_success_median_s": plan,
            "duration_success_median_s": duration, "plan_execute_success_median_s": plan_execute}


MOTION = {"command": "python benchmarks/motion_time.py --n 4", "git_commit": "89abcdef0123", "date": "2030-01-02T03:04:05",
          "tasks": "tasks.json", "n_tasks": 4, "payloads_kg": [3.0, 6.0], "budget_s": 2.0, "checkpoint": "m.pt",
          "methods": {
              "diffusion-time-optimal": {"all": _motion_entry(8, 6, 1.0, 0.0125, 0.75, 0.8125),
                                         "paired": {"toppra-torque-jerk": {
                                             "both_solved": 5, "duration_s_median_ratio": 0.875,
                                             "plan_time_s_median_ratio": 0.25, "plan_execute_s_median_ratio": 0.625}}},
              "toppra-torque-jerk": {"all": _motion_entry(8, 5, 0.5, 0.05, 1.5, None)}}}


def test_the_motion_time_block_lists_every_method_and_the_defaults_ratios(tmp_path):
    text = rt.results_table(None, None, None, motion_time=_write(tmp_path, "motion.json", MOTION))
    rows = _rows(text)
    assert rows[rt.MOTION_TIME_LABELS["diffusion-time-optimal"]] == [["6", "100%", "12 ms", "750 ms", "812 ms"]]
    assert rows["toppra-torque-jerk"] == [["5", "50%", "50 ms", "1.50 s", "-"]]
    assert "| solved of 8 |" in text and "`python benchmarks/motion_time.py --n 4`" in text
    assert ("On the 5 tasks that the default and `toppra-torque-jerk` both solve: median duration 0.88x, plan time "
            "0.25x, plan + execute 0.62x") in text
    assert "git_commit `89abcdef0123`" in text and "date_utc `2030-01-02T03:04:05`" in text
    broken = {**MOTION, "methods": {"toppra-torque-jerk": {"all": {"tasks": 8}}}}
    result = subprocess.run([sys.executable, str(SCRIPT), "--no-tabletop", "--no-mbm", "--motion-time",
                             str(_write(tmp_path, "broken.json", broken))], capture_output=True, text=True)
    assert result.returncode == 2 and "broken.json" in result.stderr and "success" in result.stderr


def test_readme_gets_the_text_between_its_markers_and_a_file_without_them_exits_2(tmp_path, sources):
    headline, detail, mbm = sources
    readme = tmp_path / "README.md"
    readme.write_text("# title\n\nbefore\n<!--RESULTS-->\nold table\n<!--/RESULTS-->\nafter\n")
    args = ["--tabletop", str(headline), "--tabletop-detail", str(detail), "--mbm", str(mbm), "--no-motion-time"]
    assert subprocess.run([sys.executable, str(SCRIPT), *args, "--readme", str(readme)]).returncode == 0
    printed = subprocess.run([sys.executable, str(SCRIPT), *args], capture_output=True, text=True).stdout
    assert readme.read_text() == "# title\n\nbefore\n<!--RESULTS-->\n" + printed + "<!--/RESULTS-->\nafter\n"
    plain = tmp_path / "plain.md"
    plain.write_text("no markers\n")
    result = subprocess.run([sys.executable, str(SCRIPT), *args, "--readme", str(plain)], capture_output=True, text=True)
    assert result.returncode == 2 and "plain.md" in result.stderr and plain.read_text() == "no markers\n"


def test_each_mbm_summary_gets_its_own_table_in_the_order_given(tmp_path):
    full = json.loads(json.dumps(MBM))
    full.update(tasks_file="mbm-full.json", git_commit="89abcdef0123")
    full["metrics"]["all"]["diffusion-ddim/one-hot"]["3kg"] = _mbm_entry(40, 0.75, 0.5, 2.0, 2.5)
    small, large = _write(tmp_path, "small.json", MBM), _write(tmp_path, "full.json", full)
    args = ["--no-tabletop", "--no-motion-time", "--mbm", str(large), str(small)]
    text = subprocess.run([sys.executable, str(SCRIPT), *args], capture_output=True, text=True, check=True).stdout
    assert text.index("`mbm-full.json`") < text.index("`mbm-test.json`")
    assert text.index("89abcdef0123") < text.index("0123abcd4567")
    cells = _rows(text)["diffusion-ddim/one-hot"]
    assert [row[0] for row in cells] == ["75% / 500 ms / 2.00 s / 2.50 s", "37.5% / 2.12 s / 4.00 s / 6.12 s"]
    assert "3 kg (40 tasks)" in text and "3 kg (8 tasks)" in text
