"""The README's results table: the main methods on the tabletop benchmark and on MotionBenchMaker.

    python benchmarks/results_table.py [--tabletop reports/metrics.json]
                                       [--tabletop-detail reports/eval/metrics.json]
                                       [--mbm reports/mbm/metrics.json [reports/mbm-full/metrics.json]]
                                       [--motion-time reports/motion_time.json]
                                       [--methods M [M ...]] [--readme README.md]

Prints one markdown block per benchmark (a table, rows = methods, columns = payloads), each cell
"success rate / median plan time / median duration / median plan + execute", the medians over the
successful plans, and under each table the file it was read from with the command, git commit and
date recorded in it (where the file records them).

Sources, as the evaluation writes them:

* `--tabletop`: the DVC metrics of `supernominal evaluate --section evaluate_full`,
  `benchmark.<method>.<payload>kg.{success_rate, time_median_s}` (the median over successful plans).
* `--tabletop-detail`: the same run's full summary (`<out>/metrics.json`), read for the task count
  and, where it has them, `duration_success_median_s` and `plan_execute_success_median_s`. Optional:
  a missing file, or a summary whose success rates disagree with `--tabletop` (another run), leaves
  those cells as "-" and says why under the table.
* `--mbm`: summaries of MotionBenchMaker sections, one table each, in the order given (default: the
  123-task `evaluate_mbm` and the 682-task `evaluate_mbm_full`), `metrics.all.<method>.<payload>kg`
  with `tasks`, `success_rate`, `plan_time_success_median_s`, `duration_success_median_s`,
  `plan_execute_success_median_s`, and `metrics.all._all_methods` (union and static bound) when present.
* `--motion-time`: `benchmarks/motion_time.py`'s report, `methods.<method>.all` with `tasks`, `success`,
  `executable_rate_of_valid`, `plan_time_success_median_s`, `duration_success_median_s`,
  `plan_execute_success_median_s`, and `methods.diffusion-time-optimal.paired.<reference>` (its ratios
  to each reference on the tasks both solve) when present; every method of the file is listed.

With `--readme FILE`, the text replaces what stands between the file's `<!--RESULTS-->` and
`<!--/RESULTS-->` lines (written atomically) instead of being printed.

A required key that is missing is reported with the file and the key path and the script exits 2;
a statistic that is null (no successful plan) prints as "-". Only the methods present in a file are
listed, in the order of `--methods`.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

MAIN_METHODS = ("diffusion-ddim/one-hot", "diffusion-ddim+ompl-refine/one-hot", "toppra-torque", "toppra-torque-jerk",
                "ompl-refine", "plan-filter", "slsqp", "kinodynamic-rrt")
MISSING = "-"
PROVENANCE_KEYS = ("command", "git_commit", "date_utc")


class InputError(Exception):
    """A source file that cannot be read, or lacks a key the table needs (the message names both)."""


@dataclass
class Cell:
    """One method at one payload; None where the source has no value (no successful plan)."""

    success_rate: float | None
    plan_time_s: float | None
    duration_s: float | None = None
    plan_execute_s: float | None = None


@dataclass
class Block:
    """One benchmark's table: payload columns (keys like "3kg") and rows of cells per method."""

    title: str
    payloads: list[str]
    tasks_per_payload: dict[str, int]
    rows: dict[str, dict[str, Cell]]
    extra_rows: list[tuple[str, dict[str, str]]] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)


# ------------------------------------------------------------------ reading

def load_json(path: Path) -> dict:
    try:
        data = json.loads(path.read_text())
    except FileNotFoundError:
        raise InputError(f"{path}: no such file") from None
    except (OSError, UnicodeDecodeError) as e:
        raise InputError(f"{path}: cannot be read ({e})") from None
    except json.JSONDecodeError as e:
        raise InputError(f"{path}: not valid JSON ({e})") from None
    if not isinstance(data, dict):
        raise InputError(f"{path}: expected a JSON object at the top level")
    return data


def require(node, keys: tuple[str, ...], path: Path):
    """node[keys[0]][keys[1]]...; an InputError naming the file and the dotted key when absent."""
    for i, key in enumerate(keys):
        if not isinstance(node, dict) or key not in node:
            raise InputError(f"{path}: missing key {'.'.join(keys[: i + 1])}")
        node = node[key]
    return node


def number(value, keys: tuple[str, ...], path: Path) -> float | None:
    if value is None:
        return None
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise InputError(f"{path}: {'.'.join(keys)} is {value!r}, not a number")
    return float(value)


def payload_order(keys) -> list[str]:
    def kg(key: str) -> float:
        try:
            return float(key.removesuffix("kg"))
        except ValueError:
            return float("inf")
    return sorted(keys, key=lambda k: (kg(k), k))


def selected(available, methods: tuple[str, ...]) -> list[str]:
    return [m for m in methods if m in available]


def provenance(path: Path, data: dict) -> str:
    recorded = [f"{k} `{data[k]}`" for k in PROVENANCE_KEYS if isinstance(data.get(k), str)]
    return f"Source: `{path}`" + (f" ({', '.join(recorded)})" if recorded else " (no command, commit or date recorded in it)")


def tabletop_block(path: Path, detail_path: Path | None, methods: tuple[str, ...]) -> Block:
    data = load_json(path)
    bench = require(data, ("benchmark",), path)
    if not isinstance(bench, dict):
        raise InputError(f"{path}: benchmark is not an object")
    names = selected(bench, methods)
    if not names:
        raise InputError(f"{path}: none of the methods {', '.join(methods)} under benchmark")
    rows: dict[str, dict[str, Cell]] = {}
    for m in names:
        per = require(bench, (m,), path)
        if not isinstance(per, dict) or not per:
            raise InputError(f"{path}: benchmark.{m} has no payloads")
        rows[m] = {}
        for pl in per:
            keys = ("benchmark", m, pl)
            rows[m][pl] = Cell(number(require(data, keys + ("success_rate",), path), keys + ("success_rate",), path),
                               number(require(data, keys + ("time_median_s",), path), keys + ("time_median_s",), path))
    payloads = payload_order({pl for per in rows.values() for pl in per})
    notes = [provenance(path, data)]
    tasks: dict[str, int] = {}
    if detail_path is not None:
        tasks = _merge_detail(rows, detail_path, notes)
    return Block("Tabletop benchmark (SPEC 3 scenes, one payload for every task)", payloads, tasks, rows, notes=notes)


def _merge_detail(rows: dict[str, dict[str, Cell]], detail_path: Path, notes: list[str]) -> dict[str, int]:
    """Duration and plan + execute from the full summary of the same run, when it is that run's."""
    try:
        detail = load_json(detail_path)
        bench = require(detail, ("benchmark",), detail_path)
    except InputError as e:
        notes.append(f"Duration and plan + execute: not available ({e}).")
        return {}
    tasks: dict[str, int] = {}
    lacking = False
    for m, per in rows.items():
        for pl, cell in per.items():
            entry = bench.get(m, {}).get(pl) if isinstance(bench.get(m), dict) else None
            if not isinstance(entry, dict):
                lacking = True
                continue
            if entry.get("success_rate") != cell.success_rate:
                notes.append(f"Duration and plan + execute: not shown, `{detail_path}` is another run "
                             f"(its {m} success rate at {pl} is {entry.get('success_rate')}, not {cell.success_rate}).")
                for per2 in rows.values():
                    for c in per2.values():
                        c.duration_s = c.plan_execute_s = None
                return {}
            if isinstance(entry.get("tasks"), int):
                tasks[pl] = entry["tasks"]
            if "duration_success_median_s" in entry and "plan_execute_success_median_s" in entry:
                keys = ("benchmark", m, pl)
                cell.duration_s = number(entry["duration_success_median_s"], keys + ("duration_success_median_s",), detail_path)
                cell.plan_execute_s = number(entry["plan_execute_success_median_s"],
                                             keys + ("plan_execute_success_median_s",), detail_path)
            else:
                lacking = True
    notes.append(f"Task counts, duration and plan + execute: `{detail_path}`")
    if lacking:
        notes.append(f"Cells with \"{MISSING}\" for duration and plan + execute: `{detail_path}` has no "
                     "`duration_success_median_s` / `plan_execute_success_median_s` there "
                     "(`supernominal evaluate --section evaluate_full` writes them).")
    return tasks


MBM_KEYS = ("tasks", "success_rate", "plan_time_success_median_s", "duration_success_median_s",
            "plan_execute_success_median_s")


def mbm_block(path: Path, methods: tuple[str, ...]) -> Block:
    data = load_json(path)
    overall = require(data, ("metrics", "all"), path)
    if not isinstance(overall, dict):
        raise InputError(f"{path}: metrics.all is not an object")
    names = selected(overall, methods)
    if not names:
        raise InputError(f"{path}: none of the methods {', '.join(methods)} under metrics.all")
    rows: dict[str, dict[str, Cell]] = {}
    tasks: dict[str, int] = {}
    for m in names:
        per = overall[m]
        if not isinstance(per, dict) or not per:
            raise InputError(f"{path}: metrics.all.{m} has no payloads")
        rows[m] = {}
        for pl in per:
            keys = ("metrics", "all", m, pl)
            v = {k: require(data, keys + (k,), path) for k in MBM_KEYS}
            if isinstance(v["tasks"], int):
                tasks.setdefault(pl, v["tasks"])
            rows[m][pl] = Cell(*(number(v[k], keys + (k,), path) for k in MBM_KEYS[1:]))
    payloads = payload_order({pl for per in rows.values() for pl in per})
    extra: list[tuple[str, dict[str, str]]] = []
    union = overall.get("_all_methods")
    if isinstance(union, dict):
        cells = {}
        for pl in payloads:
            u = union.get(pl, {})
            cells[pl] = f"{percent(u.get('union_success_rate'))} / {percent(u.get('static_bound_rate'))}"
        extra.append(("any method listed in the file / static bound", cells))
    source = data.get("tasks_file")
    title = "MotionBenchMaker (third-party scenes, each task at its own payload" + (f", `{source}`)" if source else ")")
    return Block(title, payloads, tasks, rows, extra, [provenance(path, data)])


# ------------------------------------------------------------------ printing

def percent(rate) -> str:
    if rate is None or isinstance(rate, bool) or not isinstance(rate, (int, float)):
        return MISSING
    text = f"{100.0 * rate:.1f}"
    return (text[:-2] if text.endswith(".0") else text) + "%"


def seconds(value: float | None) -> str:
    if value is None:
        return MISSING
    if value < 1.0:
        ms = 1000.0 * value
        return f"{ms:.1f} ms" if ms < 10 else f"{ms:.0f} ms"
    return f"{value:.2f} s"


def format_cell(cell: Cell | None) -> str:
    if cell is None:
        return MISSING
    return " / ".join((percent(cell.success_rate), seconds(cell.plan_time_s), seconds(cell.duration_s),
                       seconds(cell.plan_execute_s)))


def payload_header(pl: str, tasks: dict[str, int]) -> str:
    name = pl.removesuffix("kg") + " kg" if pl.endswith("kg") else pl
    return f"{name} ({tasks[pl]} tasks)" if pl in tasks else name


def render(block: Block) -> str:
    lines = [f"**{block.title}**", "",
             "| method | " + " | ".join(payload_header(pl, block.tasks_per_payload) for pl in block.payloads) + " |",
             "|---|" + "---|" * len(block.payloads)]
    for m, per in block.rows.items():
        lines.append(f"| {m} | " + " | ".join(format_cell(per.get(pl)) for pl in block.payloads) + " |")
    for label, cells in block.extra_rows:
        lines.append(f"| {label} | " + " | ".join(cells.get(pl, MISSING) for pl in block.payloads) + " |")
    lines.append("")
    lines.extend(block.notes)
    return "\n".join(lines)


MOTION_TIME_LABELS = {  # benchmarks/motion_time.py's method names, as the table says them
    "diffusion-time-optimal": "diffusion-ddim, time-optimal timing of the shortcut path (the default)",
    "diffusion-time-optimal-no-shortcut": "diffusion-ddim, time-optimal timing without shortcuts",
    "diffusion-uniform": "diffusion-ddim, uniform timing",
}
MOTION_TIME_REFERENCE = "diffusion-time-optimal"


def motion_time_block(path: Path) -> str:
    """The motion-time report as a markdown table: a row per method (solved, executable, median plan
    time, duration, plan + execute over its successes), then the default's ratios on shared tasks."""
    data = load_json(path)
    methods = require(data, ("methods",), path)
    n = len(data.get("payloads_kg", [])) * int(data.get("n_tasks", 0))
    lines = [f"**Motion time on the tabletop, side by side in one run** (`{data.get('command', path)}`: "
             f"{data.get('n_tasks', '?')} tasks of `{data.get('tasks', '?')}` x "
             f"{' / '.join(f'{m:g}' for m in data.get('payloads_kg', []))} kg, {data.get('budget_s', '?')} s budget, "
             f"network `{data.get('checkpoint', '?')}`). Medians over each method's successes; executable = SPEC 8 "
             "rate of its valid rows.", "",
             f"| method | solved{f' of {n}' if n else ''} | executable | plan time | duration | plan + execute |",
             "|---|---|---|---|---|---|"]
    for name in methods:
        keys = ("methods", name, "all")
        part = require(data, keys, path)
        solved = require(part, ("success",), path)
        rate = number(part.get("executable_rate_of_valid"), keys + ("executable_rate_of_valid",), path)
        lines.append(f"| {MOTION_TIME_LABELS.get(name, name)} | {solved} | {percent(rate)} | "
                     + " | ".join(seconds(number(part.get(k), keys + (k,), path)) for k in (
                         "plan_time_success_median_s", "duration_success_median_s", "plan_execute_success_median_s"))
                     + " |")
    paired = methods.get(MOTION_TIME_REFERENCE, {}).get("paired", {})
    lines.append("")
    for ref, pair in paired.items():
        keys = ("methods", MOTION_TIME_REFERENCE, "paired", ref)
        ratio = {k: number(pair.get(f"{k}_s_median_ratio"), keys + (f"{k}_s_median_ratio",), path)
                 for k in ("duration", "plan_time", "plan_execute")}
        lines.append(f"On the {pair.get('both_solved', '?')} tasks that the default and `{ref}` both solve: median "
                     f"duration {ratio['duration']:.2f}x, plan time {ratio['plan_time']:.2f}x, plan + execute "
                     f"{ratio['plan_execute']:.2f}x `{ref}`'s." if None not in ratio.values() else
                     f"`{ref}`: no task that both solve.")
    lines.append("")
    lines.append(provenance(path, {**data, "date_utc": data.get("date")}))  # the benchmark writes `date`
    return "\n".join(lines)


def results_table(tabletop: Path | None, tabletop_detail: Path | None, mbm: Path | Sequence[Path] | None,
                  methods: tuple[str, ...] = MAIN_METHODS, motion_time: Path | None = None) -> str:
    """The markdown text of the results: one block per given source (`mbm`: one summary, or several,
    a block each in their order)."""
    blocks = []
    if tabletop is not None:
        blocks.append(tabletop_block(tabletop, tabletop_detail, methods))
    for path in [mbm] if isinstance(mbm, Path) else (mbm or []):
        blocks.append(mbm_block(path, methods))
    header = ("Each cell: success rate / median plan time / median duration / median plan + execute "
              "(medians over the successful plans; plan time includes validation). "
              "Made by `python benchmarks/results_table.py`.")
    texts = [header] + [render(b) for b in blocks]
    if motion_time is not None:
        texts.append(motion_time_block(motion_time))
    return "\n\n".join(texts) + "\n"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--tabletop", type=Path, default=Path("reports/metrics.json"),
                    help="tabletop evaluation metrics (default reports/metrics.json)")
    ap.add_argument("--tabletop-detail", type=Path, default=Path("reports/eval/metrics.json"),
                    help="the same run's full summary (default reports/eval/metrics.json)")
    ap.add_argument("--mbm", type=Path, nargs="+",
                    default=[Path("reports/mbm/metrics.json"), Path("reports/mbm-full/metrics.json")],
                    help="MotionBenchMaker summaries, a table each (default reports/mbm/metrics.json "
                         "reports/mbm-full/metrics.json)")
    ap.add_argument("--motion-time", type=Path, default=Path("reports/motion_time.json"),
                    help="benchmarks/motion_time.py's report (default reports/motion_time.json)")
    ap.add_argument("--no-tabletop", action="store_true", help="leave the tabletop block out")
    ap.add_argument("--no-motion-time", action="store_true", help="leave the motion-time block out")
    ap.add_argument("--no-mbm", action="store_true", help="leave the MotionBenchMaker block out")
    ap.add_argument("--readme", type=Path, help="write the text between this file's RESULTS markers instead of printing it")
    ap.add_argument("--methods", nargs="+", default=list(MAIN_METHODS),
                    help="methods to list, in this order, where present (default: the main methods)")
    args = ap.parse_args(argv)
    try:
        text = results_table(None if args.no_tabletop else args.tabletop,
                             None if args.no_tabletop else args.tabletop_detail,
                             None if args.no_mbm else args.mbm, tuple(args.methods),
                             None if args.no_motion_time else args.motion_time)
        if args.readme is not None:
            write_between_markers(args.readme, text)
            return 0
    except InputError as e:
        print(f"results_table: {e}", file=sys.stderr)
        return 2
    sys.stdout.write(text)
    return 0


BEGIN, END = "<!--RESULTS-->", "<!--/RESULTS-->"


def write_between_markers(path: Path, text: str) -> None:
    """Replace the lines between `path`'s BEGIN and END marker lines by `text` (atomically), or an
    InputError naming the file when it cannot be read or lacks the markers."""
    from pipeline.core.tasks import write_atomic

    try:
        doc = path.read_text()
    except OSError as e:
        raise InputError(f"{path}: cannot read it ({e.strerror or e})") from None
    lines = doc.splitlines(keepends=True)
    try:
        begin = next(i for i, line in enumerate(lines) if line.strip() == BEGIN)
        end = next(i for i in range(begin + 1, len(lines)) if lines[i].strip() == END)
    except StopIteration:
        raise InputError(f"{path}: no {BEGIN} line followed by a {END} line") from None
    write_atomic(path, ("".join(lines[: begin + 1]) + text + "".join(lines[end:])).encode())


if __name__ == "__main__":
    sys.exit(main())
