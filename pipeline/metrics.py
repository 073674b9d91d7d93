"""Motion metrics of SPEC section 5 rows: success, planning time, trajectory duration, joint-space path
length, plan + execute time, clearance and the SPEC 8 execution check, per method and payload; the
paired comparison of two methods over the tasks both solve; the union of all methods' successes; the
static bound (tasks whose endpoints hold the payload at rest).

Key names say which rows a statistic is over: `_all_` over every attempt, `_success_` over the valid
rows only (a failed attempt has no trajectory, so durations, path lengths and clearances exclude it).

Minimum clearance is the smallest distance from the robot to any obstacle along the densified path
(SPEC 6.7 spacing), exact (`pipeline.core.clearance.min_clearance`).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np

from pipeline.core.clearance import min_clearance

PERCENTILE = 90  # the tail statistic of planning times
ALL_METHODS = "_all_methods"  # key of the per-payload union and static bound beside the methods


# ------------------------------------------------------------------ per-row quantities

@dataclass(frozen=True)
class RowStats:
    """Vectorized per-row quantities of a list of rows (NaN where a row has no valid trajectory)."""

    task_id: np.ndarray  # (R,) str
    payload_kg: np.ndarray  # (R,)
    success: np.ndarray  # (R,) bool
    plan_time_s: np.ndarray  # (R,)
    duration_s: np.ndarray  # (R,) t[-1]
    path_length_rad: np.ndarray  # (R,) sum over samples of |q_i+1 - q_i| (L2)

    @property
    def plan_execute_s(self) -> np.ndarray:
        return self.plan_time_s + self.duration_s

    @property
    def keys(self) -> list[tuple[str, float]]:
        return list(zip(self.task_id.tolist(), self.payload_kg.tolist()))


def path_length(q: np.ndarray) -> float:
    """Joint-space path length: sum of the L2 norms of consecutive sample differences (rad)."""
    q = np.asarray(q, dtype=float)
    return float(np.linalg.norm(np.diff(q, axis=0), axis=1).sum()) if len(q) > 1 else 0.0


def row_stats(rows: list[dict]) -> RowStats:
    n = len(rows)
    success = np.array([bool(r["success"]) for r in rows], dtype=bool)
    duration = np.full(n, np.nan)
    length = np.full(n, np.nan)
    for i in np.flatnonzero(success):
        r = rows[i]
        duration[i] = float(np.asarray(r["t"])[-1])
        length[i] = path_length(r["q"])
    return RowStats(np.array([r["task_id"] for r in rows], dtype=object),
                    np.array([float(r["payload_kg"]) for r in rows]), success,
                    np.array([float(r["plan_time_s"]) for r in rows]), duration, length)


def _stat(x: np.ndarray, fn) -> float | None:
    x = np.asarray(x, dtype=float)
    x = x[np.isfinite(x)]
    return round(float(fn(x)), 5) if len(x) else None


def _median(x) -> float | None:
    return _stat(x, np.median)


def _p90(x) -> float | None:
    return _stat(x, lambda v: np.percentile(v, PERCENTILE))


def motion_summary(rows: list[dict]) -> dict:
    """Success and motion statistics of one method's rows (one payload, or any subset)."""
    s = row_stats(rows)
    ok = s.success
    n = len(rows)
    return {"tasks": n, "success": int(ok.sum()), "success_rate": round(float(ok.sum()) / n, 4) if n else None,
            "plan_time_all_median_s": _median(s.plan_time_s), "plan_time_all_p90_s": _p90(s.plan_time_s),
            "plan_time_success_median_s": _median(s.plan_time_s[ok]), "plan_time_success_p90_s": _p90(s.plan_time_s[ok]),
            "duration_success_median_s": _median(s.duration_s[ok]),
            "path_length_success_median_rad": _median(s.path_length_rad[ok]),
            "plan_execute_success_median_s": _median(s.plan_execute_s[ok])}


PAIRED_METRICS = ("plan_time_s", "duration_s", "path_length_rad", "plan_execute_s")  # RowStats fields


def paired(rows_a: list[dict], rows_b: list[dict]) -> dict:
    """Methods A and B over the (task, payload) pairs that both solve: the count, each metric's median
    for A and for B, and the ratio of medians A / B."""
    sa, sb = row_stats(rows_a), row_stats(rows_b)
    index_b = {k: i for i, k in enumerate(sb.keys) if sb.success[i]}
    ia, ib = [], []
    for i, k in enumerate(sa.keys):
        if sa.success[i] and k in index_b:
            ia.append(i)
            ib.append(index_b[k])
    ia, ib = np.array(ia, dtype=int), np.array(ib, dtype=int)
    out: dict = {"both_solved": int(len(ia))}
    for name in PAIRED_METRICS:
        va, vb = getattr(sa, name)[ia], getattr(sb, name)[ib]
        ma, mb = _median(va), _median(vb)
        out[f"{name}_median_a"] = ma
        out[f"{name}_median_b"] = mb
        out[f"{name}_median_ratio"] = round(ma / mb, 5) if ma is not None and mb else None
    return out


def union_success(rows_by_method: dict[str, list[dict]]) -> dict[float, set]:
    """Per payload, the task ids that at least one method solves."""
    union: dict[float, set] = {}
    for rows in rows_by_method.values():
        for r in rows:
            solved = union.setdefault(float(r["payload_kg"]), set())
            if r["success"]:
                solved.add(r["task_id"])
    return union


def static_bound(tasks, payload_kg: float | None = None) -> list[str]:
    """Ids of the tasks whose start and goal both hold the payload at rest (SPEC section 2 at zero
    velocity): `static_capacity` of the pair >= the payload (the task's own, or `payload_kg`)."""
    from pipeline.core.dynamics import static_capacity

    dyn = _dynamics()
    return [t.id for t in tasks
            if static_capacity(np.vstack([t.start, t.goal]), dyn) >= (t.payload_kg if payload_kg is None else payload_kg)]


@functools.lru_cache(maxsize=1)
def _dynamics():
    from pipeline.core.dynamics import PayloadDynamics

    return PayloadDynamics()


# ------------------------------------------------------------------ SPEC 8 (pipeline.core.execution)

def _execution_module():
    try:
        from pipeline.core import execution
    except ImportError:
        return None
    return execution if hasattr(execution, "check_executable") else None


def execution_rows(rows: list[dict], tasks: dict) -> list | None:
    """SPEC 8 verdict of each valid row by `pipeline.core.execution.check_executable` (None for failed
    rows), at the row's payload; None where that module is missing."""
    execution = _execution_module()
    if execution is None:
        return None
    return [execution.check_executable(tasks[r["task_id"]].with_payload(r["payload_kg"]), r["t"], r["q"], r["qd"],
                                       r["qdd"]) if r["success"] else None for r in rows]


def execution_summary(verdicts: list, index=None) -> dict:
    """Executable count and rate over the valid rows among `verdicts[index]`, and the largest and the
    median torque-rate ratio (against libfranka's 1000 Nm/s, SPEC 8: reported, not required)."""
    chosen = [verdicts[i] for i in (range(len(verdicts)) if index is None else index)]
    valid = [v for v in chosen if v is not None]
    rates = np.array([v.torque_rate_ratio for v in valid], dtype=float)
    n_exec = int(sum(bool(v.executable) for v in valid))
    return {"executable_of_valid": n_exec,
            "executable_rate_of_valid": round(n_exec / len(valid), 4) if valid else None,
            "torque_rate_ratio_success_max": _stat(rates, np.max),
            "torque_rate_ratio_success_median": _median(rates)}


# ------------------------------------------------------------------ clearance

def clearances(rows: list[dict], tasks: dict) -> np.ndarray:
    """Minimum clearance of each row (NaN for failed rows): the table's `min_clearance_m` where the row
    has one, else computed."""
    out = np.full(len(rows), np.nan)
    for i, r in enumerate(rows):
        if r["success"]:
            known = r.get("min_clearance_m")
            out[i] = known if known is not None and not np.isnan(known) else min_clearance(
                tasks[r["task_id"]].obstacles, r["q"])
    return out


def clearance_summary(values: np.ndarray) -> dict:
    v = np.asarray(values, dtype=float)
    v = v[~np.isnan(v)]
    finite = v[np.isfinite(v)]
    return {"clearance_success_min_m": _stat(finite, np.min), "clearance_success_median_m": _median(finite)}


# ------------------------------------------------------------------ tables of methods

def method_metrics(rows_by_method: dict[str, list[dict]], tasks: dict, reference: str | None = None,
                   groups=None, clearance: bool = True, execution: bool = True) -> dict:
    """metrics[group][method]['<payload>kg'] for every method; per group and payload, under the key
    `ALL_METHODS`, the union of the methods' successes and the static bound; and in the `reference`
    method's entries the paired comparison against every other method (`paired_vs_<method>`, reference
    = A). `groups(task_id) -> tuple of group names` splits the tasks (default: the one group 'all');
    `tasks` maps ids to Tasks (the static bound, clearances and SPEC 8 need them). Clearances and the
    SPEC 8 check run once per row whatever the number of groups."""
    groups = groups or (lambda tid: ("all",))
    row_clearance = {spec: clearances(rows, tasks) if clearance else None for spec, rows in rows_by_method.items()}

    def split(rows):
        parts: dict[tuple[str, str], list[int]] = {}
        for i, r in enumerate(rows):
            for g in groups(r["task_id"]):
                parts.setdefault((g, f"{float(r['payload_kg']):g}kg"), []).append(i)
        return parts

    parts_by_method = {spec: split(rows) for spec, rows in rows_by_method.items()}
    verdicts = {spec: execution_rows(rows, tasks) if execution else None for spec, rows in rows_by_method.items()}
    out: dict = {}
    for spec, rows in rows_by_method.items():
        for (g, pl), idx in sorted(parts_by_method[spec].items()):
            m = motion_summary([rows[i] for i in idx])
            if clearance:
                m.update(clearance_summary(row_clearance[spec][idx]))
            if verdicts[spec] is not None:
                m.update(execution_summary(verdicts[spec], idx))
            out.setdefault(g, {}).setdefault(spec, {})[pl] = m
    if reference in rows_by_method:
        ref_parts = parts_by_method[reference]
        for spec, rows in rows_by_method.items():
            if spec == reference:
                continue
            for (g, pl), idx in parts_by_method[spec].items():
                ref_rows = [rows_by_method[reference][i] for i in ref_parts.get((g, pl), [])]
                if ref_rows:
                    out[g][reference][pl][f"paired_vs_{spec}"] = paired(ref_rows, [rows[i] for i in idx])
    for g, per_method in out.items():
        payloads = sorted({pl for per in per_method.values() for pl in per}, key=lambda s: float(s[:-2]))
        agg = {}
        for pl in payloads:
            rows_here = {spec: [rows_by_method[spec][i] for i in parts_by_method[spec].get((g, pl), [])]
                         for spec in rows_by_method}
            ids = sorted({r["task_id"] for rows in rows_here.values() for r in rows})
            solved = union_success(rows_here).get(float(pl[:-2]), set())
            bound = static_bound([tasks[t] for t in ids], float(pl[:-2]))
            agg[pl] = {"tasks": len(ids), "union_success": len(solved),
                       "union_success_rate": round(len(solved) / len(ids), 4) if ids else None,
                       "static_bound": len(bound), "static_bound_rate": round(len(bound) / len(ids), 4) if ids else None}
        per_method[ALL_METHODS] = agg
    return out
