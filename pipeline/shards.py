"""Parquet shards: SPEC section 5 trajectory columns, atomic writes, manifest with checksums."""

from __future__ import annotations

import hashlib
import io
import json
import os
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from pipeline.core.tasks import write_atomic

MATRIX = pa.list_(pa.list_(pa.float64()))
VECTOR = pa.list_(pa.float64())
TRAJECTORY_FIELDS = [
    pa.field("task_id", pa.string()),
    pa.field("method", pa.string()),
    pa.field("payload_kg", pa.float64()),
    pa.field("success", pa.bool_()),
    pa.field("failure", pa.string()),
    pa.field("plan_time_s", pa.float64()),
    pa.field("t", VECTOR),
    pa.field("q", MATRIX),
    pa.field("qd", MATRIX),
    pa.field("qdd", MATRIX),
    pa.field("max_payload_kg", pa.float64()),
]


def shard_name(index: int) -> str:
    return f"shard-{index:05d}.parquet"


def sha256_file(path: str | os.PathLike) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _to_list(x):
    if x is None:
        return None
    return np.asarray(x, dtype=float).tolist()


def rows_to_table(rows: list[dict], schema: pa.Schema) -> pa.Table:
    cols = {}
    for f in schema:
        vals = [r.get(f.name) for r in rows]
        if f.type in (MATRIX, VECTOR):
            vals = [_to_list(v) for v in vals]
        cols[f.name] = pa.array(vals, type=f.type)
    return pa.table(cols, schema=schema)


def table_to_parquet(table: pa.Table) -> bytes:
    """The Parquet (zstd) file of `table` as bytes (what a remote shard job sends back)."""
    buf = io.BytesIO()
    pq.write_table(table, buf, compression="zstd")
    return buf.getvalue()


def write_table_atomic(path: str | os.PathLike, table: pa.Table) -> None:
    """Parquet (zstd) to a temporary name in the same folder, then renamed: never half-written."""
    write_atomic(path, table_to_parquet(table))


# write_atomic's temporary files: ".<final name>.<random>.tmp" beside the final file
TEMP_GLOB = ".*.tmp"


def read_matrix(column: pa.ChunkedArray, i: int, ncols: int = 7) -> np.ndarray | None:
    """Row i of a list<list<double>> column as an (N, ncols) array without Python lists."""
    scalar = column[i]
    if not scalar.is_valid:
        return None
    flat = scalar.values.flatten().to_numpy(zero_copy_only=False)
    return flat.reshape(-1, ncols)


def write_manifest(path: str | os.PathLike, manifest: dict) -> None:
    write_atomic(path, (json.dumps(manifest, indent=1, sort_keys=True) + "\n").encode())


def verify_shard(path: Path, entry: dict) -> str:
    """'' if the shard at `path` matches its manifest entry (rows and sha256), else the problem.

    The checksum covers truncation and any flipped byte; the row count is read from the Parquet
    footer, so a record that names the wrong count (or a file that is not Parquet) fails too."""
    path = Path(path)
    if not isinstance(entry, dict) or not isinstance(entry.get("sha256"), str) \
            or not isinstance(entry.get("rows"), int) or isinstance(entry.get("rows"), bool):
        return "record lacks sha256/rows"
    if not path.is_file():
        return "missing"
    if sha256_file(path) != entry["sha256"]:
        return "checksum mismatch"
    try:
        rows = pq.ParquetFile(path).metadata.num_rows
    except Exception as exc:  # pyarrow raises several types on corrupt files
        return f"unreadable ({exc})"
    if rows != entry["rows"]:
        return f"row count {rows} != {entry['rows']}"
    return ""
