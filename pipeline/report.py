"""Plots (matplotlib, PNG) and the report page for the evaluation stage."""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np

from pipeline.core.tasks import write_atomic



def git_commit() -> str:
    """The short commit of the working tree the report is made from ("unknown" outside git)."""
    import subprocess

    try:
        return subprocess.run(["git", "rev-parse", "--short=12", "HEAD"], capture_output=True, text=True, check=True,
                              timeout=10).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return "unknown"

def _save(fig, path: Path) -> None:
    import matplotlib.pyplot as plt

    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110, bbox_inches="tight")
    plt.close(fig)
    write_atomic(path, buf.getvalue())


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def plot_benchmark(metrics: dict, reference: str, out: Path) -> None:
    plt = _plt()
    methods = list(metrics)
    payloads = list(next(iter(metrics.values())).keys())
    fig, axes = plt.subplots(2, 2, figsize=(13, 8))
    width = 0.8 / len(payloads)
    x = np.arange(len(methods))
    panels = [("time_factor_vs_ref", f"(a) mean planning time / {reference}", True),
              ("success_change_vs_ref_pct", f"(b) success change vs {reference} (%)", False),
              ("success_rate", "(c) success rate", False),
              ("time_std_s", "(d) std of planning time (s)", True)]
    for ax, (key, title, log) in zip(axes.flat, panels):
        for j, pl in enumerate(payloads):
            vals = [metrics[m][pl].get(key) for m in methods]
            vals = [np.nan if v is None else v for v in vals]
            ax.bar(x + j * width - 0.4 + width / 2, vals, width, label=pl)
        ax.set_xticks(x)
        ax.set_xticklabels(methods, rotation=35, ha="right", fontsize=8)
        ax.set_title(title)
        if log:
            ax.set_yscale("log")
        ax.grid(axis="y", alpha=0.3)
    axes[0, 0].legend(title="payload")
    fig.tight_layout()
    _save(fig, out / "benchmark.png")

    fig, ax = plt.subplots(figsize=(7, 5))
    for m in methods:
        pts = [(metrics[m][pl]["time_mean_s"], metrics[m][pl]["success_rate"]) for pl in payloads]
        xs = [a if a else np.nan for a, _ in pts]
        ax.plot(xs, [b for _, b in pts], "o-", label=m)
        for (a, b), pl in zip(pts, payloads):
            if a:
                ax.annotate(pl, (a, b), fontsize=6)
    ax.set_xscale("log")
    ax.set_xlabel("mean time to first valid solution (s)")
    ax.set_ylabel("success rate")
    ax.legend(fontsize=7)
    ax.grid(alpha=0.3)
    _save(fig, out / "success_vs_time.png")


def plot_encoding_sweep(sweep: dict, support: dict, out: Path) -> None:
    plt = _plt()
    fig, ax = plt.subplots(figsize=(9, 4.5))
    encs = list(sweep)
    payloads = list(next(iter(sweep.values())).keys()) if sweep else []
    x = np.arange(len(payloads))
    width = 0.8 / max(len(encs), 1)
    for j, e in enumerate(encs):
        ax.bar(x + j * width - 0.4 + width / 2, [sweep[e][p] for p in payloads], width, label=e)
    if support:
        ax.plot(x, [support.get(p, np.nan) for p in payloads], "k--o", label="training labels >= payload")
    ax.set_xticks(x)
    ax.set_xticklabels([f"{p} kg" for p in payloads])
    ax.set_ylabel("success rate (DDIM)")
    ax.set_ylim(0, 1.05)
    ax.legend(fontsize=8)
    ax.grid(axis="y", alpha=0.3)
    _save(fig, out / "encoding_sweep.png")


def plot_workspace(fractions: dict, workspace: dict, out: Path) -> None:
    plt = _plt()
    fig, ax = plt.subplots(figsize=(7, 4.5))
    for name, per in fractions.items():
        ms = sorted(per, key=float)
        ax.plot([float(m) for m in ms], [per[m] for m in ms], "--" if name == "static-bound" else "o-", label=name)
    ax.axvline(9.0, color="grey", lw=0.8)
    ax.set_xlabel("payload (kg)")
    ax.set_ylabel("accessible fraction of the pick region")
    ax.set_ylim(0, 1.05)
    ax.legend()
    ax.grid(alpha=0.3)
    _save(fig, out / "workspace_curves.png")

    cells = workspace["cells"]
    xs = sorted({c["x"] for c in cells.values()})
    ys = sorted({c["y"] for c in cells.values()})
    sources = dict(workspace["methods"])
    sources["static-bound"] = workspace["static_bound"]
    payload = "9" if "9" in workspace["static_bound"] else sorted(workspace["static_bound"], key=float)[-1]
    fig, axes = plt.subplots(1, len(sources), figsize=(4 * len(sources), 4.2), squeeze=False)
    for ax, (name, per) in zip(axes[0], sources.items()):
        grid = np.zeros((len(ys), len(xs)))
        ok = set(per.get(payload, []))
        for tid, c in cells.items():
            grid[ys.index(c["y"]), xs.index(c["x"])] = 1.0 if tid in ok else 0.0
        hx = (xs[1] - xs[0]) / 2 if len(xs) > 1 else 0.025
        hy = (ys[1] - ys[0]) / 2 if len(ys) > 1 else 0.025
        ax.imshow(grid, origin="lower", extent=[xs[0] - hx, xs[-1] + hx, ys[0] - hy, ys[-1] + hy], cmap="RdYlGn",
                  vmin=0, vmax=1, aspect="auto")
        ax.set_title(f"{name} @ {payload} kg: {grid.mean():.0%}", fontsize=9)
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m)")
    _save(fig, out / "workspace_heatmaps.png")


def _side_by_side(p: dict) -> str:
    """How an evaluation's params (`EvalParams`, `MbmParams`) plan the methods, for the report pages."""
    return (f"the methods side by side (each in turn on a task before the next task, {p['chunk_tasks']} tasks per "
            f"job, {p['workers']} job(s) at a time)")


def write_report(summary: dict, out: Path) -> None:
    p = summary["params"]
    metrics = summary["benchmark"]
    plot_benchmark(metrics, p["reference"], out)
    if summary["encoding_sweep"]:
        plot_encoding_sweep(summary["encoding_sweep"], summary["training_label_support"], out)
    import json

    ws = json.loads((out / "workspace.json").read_text())
    plot_workspace(summary["workspace_fraction"], ws, out)
    payloads = list(next(iter(metrics.values())).keys())
    lines = ["# Evaluation report", "",
             f"{p['n_tasks']} tabletop tasks (SPEC section 3, seed {p['seed']}, `tasks.json`) x payloads "
             f"{', '.join(payloads)}; budget {p['budget_s']} s per task; {_side_by_side(p)}; "
             "every row re-validated by SPEC section 6. "
             f"Wall time {summary['wall_s']} s"
             + (f" (the trajectory tables of {summary['reused_tables']} jobs read back from an earlier run of the same "
                "tasks and models, `resume`: their planning time is not in it)" if summary.get("reused_tables") else "")
             + ". Reproduce: `supernominal evaluate --section <profile>`.", "",
             "## Success rate and time to first valid solution", "",
             "| method | " + " | ".join(f"{pl} success | {pl} median s | {pl} mean s" for pl in payloads) + " |",
             "|---|" + "---|" * (3 * len(payloads))]
    for m, per in metrics.items():
        cells = []
        for pl in payloads:
            v = per[pl]
            cells += [f"{v['success_rate']:.0%}", f"{v['time_median_s']}" if v["time_median_s"] is not None else "-",
                      f"{v['time_mean_s']}" if v["time_mean_s"] is not None else "-"]
        lines.append(f"| {m} | " + " | ".join(cells) + " |")
    lines += _benchmark_motion_tables(metrics, p["reference"], payloads)
    lines += ["", "![benchmark](benchmark.png)", "", "![success vs time](success_vs_time.png)", "",
              "## Payload encodings (DDIM)", "", "![encodings](encoding_sweep.png)", "",
              "| encoding | " + " | ".join(f"{k} kg" for k in next(iter(summary["encoding_sweep"].values()), {})) + " |",
              "|---|" + "---|" * len(next(iter(summary["encoding_sweep"].values()), {}))]
    for e, per in summary["encoding_sweep"].items():
        lines.append(f"| {e} | " + " | ".join(f"{v:.0%}" for v in per.values()) + " |")
    if summary["training_label_support"]:
        lines.append("| training labels >= payload | " + " | ".join(f"{v:.0%}" for v in summary["training_label_support"].values()) + " |")
    lines += ["", "## Workspace accessibility", "",
              f"{summary['workspace_cells']} top-down TCP positions over the pick region, {p['workspace_spacing_m']} m spacing, "
              f"{p['workspace_height_m']} m above the table, from the SRDF `default` pose; goal IK chosen for the largest static "
              "payload margin (over yaw and restarts). Paper: 67.6% at more than 3x nominal.", "",
              "| method | " + " | ".join(f"{m} kg" for m in next(iter(summary["workspace_fraction"].values()))) + " |",
              "|---|" + "---|" * len(next(iter(summary["workspace_fraction"].values())))]
    for name, per in summary["workspace_fraction"].items():
        lines.append(f"| {name} | " + " | ".join(f"{v:.1%}" for v in per.values()) + " |")
    lines += ["", "![workspace curves](workspace_curves.png)", "", "![workspace heat maps](workspace_heatmaps.png)", ""]
    write_atomic(out / "REPORT.md", "\n".join(lines).encode())


# ------------------------------------------------------------------ MotionBenchMaker section

def _fmt(v, spec: str = "{:.3g}") -> str:
    return "-" if v is None else spec.format(v)


def _pct(v) -> str:
    return "-" if v is None else f"{v:.0%}"


def plot_mbm_success(metrics: dict, methods: list, out: Path) -> None:
    """Success rate per scene type (panels) and payload (groups), one bar per method, with the union
    and the static bound as markers."""
    plt = _plt()
    from pipeline.metrics import ALL_METHODS

    groups = list(metrics)
    fig, axes = plt.subplots(1, len(groups), figsize=(2.6 * len(groups) + 1, 3.2), squeeze=False, sharey=True)
    width = 0.8 / max(len(methods), 1)
    for ax, g in zip(axes[0], groups):
        payloads = list(metrics[g][ALL_METHODS])
        x = np.arange(len(payloads))
        for j, m in enumerate(methods):
            vals = [metrics[g].get(m, {}).get(pl, {}).get("success_rate") for pl in payloads]
            ax.bar(x + j * width - 0.4 + width / 2, [np.nan if v is None else v for v in vals], width, label=m)
        agg = metrics[g][ALL_METHODS]
        ax.plot(x, [agg[pl]["union_success_rate"] for pl in payloads], "k_", ms=14, mew=2, label="union")
        ax.plot(x, [agg[pl]["static_bound_rate"] for pl in payloads], "kv", ms=4, label="static bound")
        ax.set_xticks(x)
        ax.set_xticklabels(payloads, fontsize=7)
        ax.set_title(g, fontsize=8)
        ax.set_ylim(0, 1.08)
        ax.grid(axis="y", alpha=0.3)
    axes[0, 0].set_ylabel("success rate")
    handles, labels = axes[0, 0].get_legend_handles_labels()
    fig.tight_layout(rect=(0, 0, 1, 0.9))
    fig.legend(handles, labels, loc="upper center", ncol=len(labels), fontsize=7, frameon=False)
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=80, bbox_inches="tight")
    plt.close(fig)
    write_atomic(out / "success.png", buf.getvalue())


def _motion_table(per_method: dict, methods: list) -> list[str]:
    from pipeline.metrics import ALL_METHODS

    agg = per_method[ALL_METHODS]
    lines = ["| payload | method | success | union | static bound | plan time median / p90 s (all) | "
             "duration median s | path length median rad | plan + execute median s | executable (of valid) | "
             "torque rate max / 1000 Nm/s | clearance min / median m |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for pl, a in agg.items():
        for m in methods:
            v = per_method.get(m, {}).get(pl)
            if v is None:
                continue
            execu = (f"{v['executable_of_valid']}/{v['success']}" if "executable_of_valid" in v else "n/a")
            lines.append(
                f"| {pl} | {m} | {v['success']}/{v['tasks']} ({_pct(v['success_rate'])}) | {a['union_success']}/{a['tasks']} | "
                f"{a['static_bound']}/{a['tasks']} | {_fmt(v['plan_time_all_median_s'])} / {_fmt(v['plan_time_all_p90_s'])} | "
                f"{_fmt(v['duration_success_median_s'])} | {_fmt(v['path_length_success_median_rad'])} | "
                f"{_fmt(v['plan_execute_success_median_s'])} | {execu} | {_fmt(v.get('torque_rate_ratio_success_max'))} | "
                f"{_fmt(v.get('clearance_success_min_m'))} / {_fmt(v.get('clearance_success_median_m'))} |")
    return lines


def _paired_table(per_method: dict, reference: str) -> list[str]:
    lines = [f"| payload | {reference} against | both solve | plan time | duration | path length | plan + execute |",
             "|---|---|---|---|---|---|---|"]
    for pl, v in per_method.get(reference, {}).items():
        for key, pr in v.items():
            if not key.startswith("paired_vs_"):
                continue
            cells = [f"{_fmt(pr[f'{n}_median_a'])} / {_fmt(pr[f'{n}_median_b'])} = {_fmt(pr[f'{n}_median_ratio'])}x"
                     if pr[f"{n}_median_ratio"] is not None else "-"
                     for n in ("plan_time_s", "duration_s", "path_length_rad", "plan_execute_s")]
            lines.append(f"| {pl} | {key[len('paired_vs_'):]} | {pr['both_solved']} | " + " | ".join(cells) + " |")
    return lines


def write_mbm_report(summary: dict, out: Path) -> None:
    """REPORT.md and success.png of the MotionBenchMaker section (`pipeline.mbm`)."""
    from pipeline.metrics import ALL_METHODS

    p = summary["params"]
    metrics = summary["metrics"]
    methods = p["methods"]
    out.mkdir(parents=True, exist_ok=True)
    plot_mbm_success(metrics, methods, out)
    lines = ["# MotionBenchMaker evaluation", "",
             f"Made by `{summary['command']}` at git commit `{summary['git_commit']}` on {summary['date_utc']} "
             f"({summary['wall_s']} s).", "",
             f"{summary['tasks']} tasks from `{summary['tasks_file']}` (evaluation only: nothing is trained or tuned on "
             f"them), each at its own payload; scene types {', '.join(summary['scene_types'])} "
             f"({', '.join(f'{k} {v}' for k, v in summary['tasks_per_scene'].items())} tasks), read from the task ids. "
             f"Methods {', '.join(methods)}; budget {p['budget_s']} s per task; {_side_by_side(p)}; "
             "every row re-validated by SPEC section 6.", "",
             "Success counts valid rows (SPEC 6). Union: tasks that at least one method solves. Static bound: tasks "
             "whose start and goal hold the payload at rest (an upper bound on any method). Plan time is over all "
             "attempts (a failure counts with the time it spent); duration (`t[-1]`), joint-space path length, "
             "plan + execute (`plan_time_s + t[-1]`), clearance (smallest robot-obstacle distance along the densified "
             "path, exact) and the SPEC 8 columns (1 kHz reference stream; executable rate over valid rows; torque "
             "rate reported against libfranka's 1000 Nm/s, not required) are over the valid rows only. Every "
             f"planner keeps {p.get('clearance_m', 0.002) * 1e3:g} mm from every obstacle, less only from an obstacle "
             "that an endpoint is itself closer to (then no closer than that endpoint): a clearance minimum under "
             "it is such a case.", "",
             "![success per scene type and payload](success.png)", ""]
    for g, per_method in metrics.items():
        lines += [f"## {'All scene types' if g == 'all' else 'Scene type ' + g}", ""]
        lines += _motion_table(per_method, methods) + [""]
        paired = _paired_table(per_method, p["reference"])
        if len(paired) > 2:
            lines += [f"Over the tasks that both solve: median of {p['reference']} / median of the other = ratio.", ""]
            lines += paired + [""]
    lines += ["## Success per scene type and payload", "",
              "| scene type | payload | " + " | ".join(methods) + " | union | static bound |",
              "|---|---|" + "---|" * (len(methods) + 2)]
    for g, per_method in metrics.items():
        for pl, a in per_method[ALL_METHODS].items():
            cells = [_pct(per_method.get(m, {}).get(pl, {}).get("success_rate")) for m in methods]
            lines.append(f"| {g} | {pl} | " + " | ".join(cells) + f" | {_pct(a['union_success_rate'])} | "
                         f"{_pct(a['static_bound_rate'])} |")
    lines.append("")
    write_atomic(out / "REPORT.md", "\n".join(lines).encode())


def _benchmark_motion_tables(metrics: dict, reference: str, payloads: list) -> list[str]:
    """The motion columns of `pipeline.evaluate.summarize`: medians over each method's valid rows, and
    the ratios to the reference over the tasks both solve (absent from summaries written before)."""
    if not any("duration_success_median_s" in v for per in metrics.values() for v in per.values()):
        return []
    lines = ["", "## Motion of the valid trajectories", "",
             "Medians over each method's valid rows: trajectory duration `t[-1]` (s), joint-space path length (rad), "
             "plan + execute `plan_time_s + t[-1]` (s).", "",
             "| method | " + " | ".join(f"{pl} duration | {pl} path length | {pl} plan + execute" for pl in payloads) + " |",
             "|---|" + "---|" * (3 * len(payloads))]
    for m, per in metrics.items():
        cells = []
        for pl in payloads:
            v = per.get(pl, {})
            cells += [_fmt(v.get("duration_success_median_s")), _fmt(v.get("path_length_success_median_rad")),
                      _fmt(v.get("plan_execute_success_median_s"))]
        lines.append(f"| {m} | " + " | ".join(cells) + " |")
    if any("executable_of_valid" in v for per in metrics.values() for v in per.values()):
        lines += ["", "## Execution at 1 kHz and clearance of the valid trajectories", "",
                  "SPEC 8 on the 1 kHz reference stream: executable rows of the valid ones, and the largest torque "
                  "rate against libfranka's 1000 Nm/s (reported, not required); the smallest robot-obstacle distance "
                  "along the densified paths (exact), in mm.", "",
                  "| method | " + " | ".join(f"{pl} executable | {pl} torque rate max | {pl} clearance min mm"
                                             for pl in payloads) + " |",
                  "|---|" + "---|" * (3 * len(payloads))]
        for m, per in metrics.items():
            cells = []
            for pl in payloads:
                v = per.get(pl, {})
                clear = v.get("clearance_success_min_m")
                cells += [f"{v['executable_of_valid']}/{v['success']}" if "executable_of_valid" in v else "n/a",
                          _fmt(v.get("torque_rate_ratio_success_max")),
                          _fmt(None if clear is None else 1e3 * clear)]
            lines.append(f"| {m} | " + " | ".join(cells) + " |")
    lines += ["", f"Over the tasks that a method and {reference} both solve: the method's median / {reference}'s "
              "median (count of tasks both solve).", "",
              "| method | " + " | ".join(f"{pl} both | {pl} plan time | {pl} duration | {pl} path length | "
                                         f"{pl} plan + execute" for pl in payloads) + " |",
              "|---|" + "---|" * (5 * len(payloads))]
    for m, per in metrics.items():
        if m == reference:
            continue
        cells = []
        for pl in payloads:
            pr = per.get(pl, {}).get("paired_vs_ref")
            if pr is None:
                cells += ["-"] * 5
                continue
            cells += [str(pr["both_solved"])] + [_fmt(pr[f"{n}_median_ratio"]) for n in
                                                 ("plan_time_s", "duration_s", "path_length_rad", "plan_execute_s")]
        lines.append(f"| {m} | " + " | ".join(cells) + " |")
    return lines
