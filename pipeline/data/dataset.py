"""The dataset folder: shard records and resume, the folder lock, manifest, dataset card and
label histogram.

A shard is complete when its record (shard-NNNNN.json, written after the Parquet file) names it,
matches the file's sha256 and row count and carries the parameters it was made with. Only the
process that owns the folder lock writes to it; every file is written atomically.
"""

from __future__ import annotations

import hashlib
import json
import os
import re
from collections import Counter
from dataclasses import asdict
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq

from pipeline.core.tasks import write_atomic
from pipeline.data.stages import DATASET_METHOD, DataGenError, DataParams
from pipeline.shards import shard_name, verify_shard, write_manifest


_SHARD_FILE = re.compile(r"^shard-(\d{5,})\.(parquet|json)$")


def record_path(dataset: Path, shard: int) -> Path:
    return Path(dataset) / (shard_name(shard).replace(".parquet", ".json"))


def shard_problem(dataset: Path, shard: int, p: DataParams | None = None) -> str:
    """'' if shard `shard` in `dataset` is complete: its record exists, names it, matches the file's
    sha256 and row count and (given `p`) was generated with the same content parameters."""
    rec = record_path(dataset, shard)
    if not rec.exists():
        return "no record"
    try:
        entry = json.loads(rec.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        return f"unreadable record ({exc})"
    if not isinstance(entry, dict) or entry.get("name") != shard_name(shard):
        return "record does not name this shard"
    if p is not None and entry.get("job") != p.shard_job(shard):
        return "generated with other parameters"
    return verify_shard(Path(dataset) / entry["name"], entry)


def shard_is_complete(dataset: Path, shard: int, p: DataParams | None = None) -> bool:
    return shard_problem(dataset, shard, p) == ""


def write_dataset_shard(dataset: Path, shard: int, parquet: bytes, rows: int, rejects: Counter | dict,
                         attempted: int, job: dict) -> dict:
    path = Path(dataset) / shard_name(shard)
    write_atomic(path, parquet)
    entry = {"name": path.name, "rows": rows, "sha256": hashlib.sha256(parquet).hexdigest(),
             "attempted": attempted, "rejects": dict(sorted(dict(rejects).items())), "job": job}
    write_manifest(record_path(dataset, shard), entry)  # written last: marks the shard complete
    return entry


def library_versions() -> dict:
    from importlib.metadata import PackageNotFoundError, version

    out = {}
    for dist in ("pin", "example-robot-data", "ompl", "toppra", "pyarrow", "numpy", "coal"):
        try:
            out[dist] = version(dist)
        except PackageNotFoundError:
            pass
    return out


def finalize_dataset(p: DataParams, dataset: Path, report_dir: Path | None = None) -> dict:
    """Aggregate the per-shard records into manifest.json, the dataset card and the label histogram."""
    entries, rejects = [], Counter()
    for shard in range(p.n_shards):
        problem = shard_problem(dataset, shard, p)
        if problem:
            raise DataGenError(f"{dataset / shard_name(shard)}: {problem}; re-run to regenerate it")
        entry = json.loads(record_path(dataset, shard).read_text())
        entries.append({k: entry[k] for k in ("name", "rows", "sha256", "attempted")})
        rejects.update(entry["rejects"])
    labels, label_stats = dataset_labels(dataset, entries)
    manifest = {
        "format": "supernominal-dataset/1", "method": DATASET_METHOD, "params": asdict(p),
        "rows": int(sum(e["rows"] for e in entries)), "attempted": int(sum(e["attempted"] for e in entries)),
        "rejects": dict(sorted(rejects.items())), "shards": entries, **label_stats,
        "versions": library_versions(),
    }
    write_manifest(dataset / "manifest.json", manifest)
    write_atomic(dataset / "README.md", dataset_card(manifest).encode())
    if report_dir is not None:
        plot_label_histogram(labels, report_dir / "label_histogram.png", manifest)
        write_manifest(report_dir / "datagen.json", {k: manifest[k] for k in ("rows", "attempted", "rejects", "label_kg")})
    return manifest


def dataset_labels(dataset: Path, entries: list[dict]) -> tuple[np.ndarray, dict]:
    """The labels `max_payload_kg` of the shards `entries` (names in `dataset`) and the manifest's
    `label_kg` percentiles and `label_histogram` (1 kg bins) of them."""
    labels = np.concatenate([pq.read_table(Path(dataset) / e["name"], columns=["max_payload_kg"])
                             .column("max_payload_kg").to_numpy() for e in entries]) if entries else np.zeros(0)
    edges = np.arange(0, 19 + 1, 1.0)
    hist, _ = np.histogram(np.clip(labels, 0, 18.999), bins=edges)
    return labels, {"label_kg": {"p5": _pct(labels, 5), "p50": _pct(labels, 50), "p95": _pct(labels, 95),
                                 "min": _pct(labels, 0), "max": _pct(labels, 100)},
                    "label_histogram": {"edges_kg": edges.tolist(), "counts": hist.tolist()}}


def _pct(x: np.ndarray, q: float) -> float | None:
    return round(float(np.percentile(x, q)), 4) if len(x) else None


def dataset_card(m: dict) -> str:
    lines = [
        "# panda-tabletop: payload-labelled Panda trajectories", "",
        "Generated by `supernominal` (OMPL RRTConnect -> TOPP-RA with payload torque -> exact labels).",
        "Every row is valid under SPEC section 6 at its label `max_payload_kg` (the exact maximum",
        "supported payload, SPEC section 2). This card is regenerated with the data; do not edit.", "",
        f"- rows: {m['rows']} valid of {m['attempted']} attempted, in {len(m['shards'])} shards",
        f"- label (kg): p5 {m['label_kg']['p5']}, p50 {m['label_kg']['p50']}, p95 {m['label_kg']['p95']}, "
        f"max {m['label_kg']['max']}", "", "## Rejected attempts", "",
    ]
    lines += [f"- {k}: {v}" for k, v in m["rejects"].items()] or ["- none"]
    lines += ["", "## Label histogram (1 kg bins)", "", "| kg | rows |", "|---|---|"]
    lines += [f"| {int(e)}-{int(e) + 1} | {c} |" for e, c in zip(m["label_histogram"]["edges_kg"], m["label_histogram"]["counts"])]
    lines += ["", "## Parameters", "", "```json", json.dumps(m["params"], indent=1), "```", "",
              "## Library versions", ""]
    lines += [f"- {k} {v}" for k, v in m["versions"].items()]
    lines += ["", "## Columns", "",
              "SPEC section 5 (`task_id`, `method`, `payload_kg` = target payload of the timing, `success`,",
              "`failure`, `plan_time_s`, `t`, `q`, `qd`, `qdd`, `max_payload_kg`) plus `start`, `goal`,",
              "`obstacles` (JSON list of boxes, the table first), `target_payload_kg`, `limit_scale`, `seed`,",
              "`shard`, `planner`, `planner_iterations`, `planner_max_iterations`, `clearance_m`.", ""]
    return "\n".join(lines)


def plot_label_histogram(labels: np.ndarray, out: Path, manifest: dict) -> None:
    import io as _io

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 3.2), dpi=120)
    ax.hist(labels, bins=np.arange(0, 19.5, 0.5), color="#3b75af", edgecolor="white")
    ax.axvline(3.0, color="k", ls="--", lw=1, label="nominal 3 kg")
    ax.set_xlabel("maximum supported payload (kg)")
    ax.set_ylabel("trajectories")
    ax.set_title(f"{manifest['rows']} valid trajectories, p50 {manifest['label_kg']['p50']} kg")
    ax.legend()
    fig.tight_layout()
    buf = _io.BytesIO()
    fig.savefig(buf, format="png")
    plt.close(fig)
    write_atomic(out, buf.getvalue())


def dir_lock(out: Path):
    """An exclusive flock on the folder itself (no lock file in the dataset): one writer at a time.
    The kernel drops it when the process dies, so a SIGKILLed run never leaves it held."""
    fd = os.open(out, os.O_RDONLY)
    try:
        import fcntl

        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except ImportError:  # no fcntl (Windows): no lock
        pass
    except OSError:
        os.close(fd)
        raise DataGenError(f"{out}: another `supernominal datagen` is writing to this folder") from None
    return fd


def remove_temp_files(out: Path) -> list[str]:
    """write_atomic's temporary files that a killed run left (`.shard-*.tmp`, manifest, card)."""
    removed = []
    for f in out.iterdir():
        if f.name.startswith((".shard-", ".manifest.json.", ".README.md.")) and f.name.endswith(".tmp") and f.is_file():
            f.unlink()
            removed.append(f.name)
    return removed


def foreign_shards(out: Path, p: DataParams) -> list[str]:
    """Shards in `out` that another parameter set made: records whose parameters differ (other than
    the task range of a last shard when --n changes), and shards beyond this run's shard count.
    `generate` refuses to overwrite or delete them."""
    found = []
    want = {k: v for k, v in p.shard_job(0).items() if k not in ("shard", "tasks")}
    for f in sorted(out.iterdir()):
        m = _SHARD_FILE.match(f.name)
        if m is None:
            continue
        index = int(m.group(1))
        if index >= p.n_shards:
            found.append(f"{f.name} (beyond the {p.n_shards} shards of --n {p.n_tasks})")
        elif m.group(2) == "json":
            try:
                job = json.loads(f.read_text()).get("job")
            except (OSError, UnicodeDecodeError, json.JSONDecodeError, AttributeError):
                continue  # unreadable: an incomplete shard of this run, regenerated
            if not isinstance(job, dict):
                continue  # a record without parameters (older format): regenerated
            diff = sorted(k for k in want if job.get(k) != want[k])
            if diff:
                found.append(f"{f.name} (" + ", ".join(f"{k} {job.get(k)!r} != {want[k]!r}" for k in diff) + ")")
    return found


def adopt_legacy_records(out: Path, p: DataParams) -> int:
    """Shard records written before records carried their parameters ("job") are adopted, not
    regenerated, when the folder's manifest.json says they were made with these parameters and
    they verify; the record is rewritten with its job. Returns how many were adopted."""
    try:
        old = DataParams.from_dict(json.loads((out / "manifest.json").read_text())["params"])
    except (OSError, UnicodeDecodeError, ValueError, KeyError, TypeError, DataGenError):
        return 0
    adopted = 0
    for shard in range(min(p.n_shards, old.n_shards)):
        rec = record_path(out, shard)
        try:
            entry = json.loads(rec.read_text())
        except (OSError, UnicodeDecodeError, ValueError):
            continue
        if not isinstance(entry, dict) or "job" in entry or entry.get("name") != shard_name(shard):
            continue
        if old.shard_job(shard) != p.shard_job(shard) or verify_shard(out / entry["name"], entry):
            continue
        write_manifest(rec, dict(entry, job=p.shard_job(shard)))
        adopted += 1
    return adopted


def refuse_foreign(out: Path, p: DataParams) -> None:
    foreign = foreign_shards(out, p)
    if foreign:
        raise DataGenError(f"{out} holds shards of another run: {'; '.join(foreign[:4])}"
                           + (f" and {len(foreign) - 4} more" if len(foreign) > 4 else "")
                           + "; use another --out, or delete them to regenerate")
