"""Reading the evaluation tables (SPEC 5 Parquet) that the benchmark scripts summarize."""

from __future__ import annotations

from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq


def table_rows(path, columns: tuple[str, ...]) -> list[dict]:
    """The rows of the table at `path` as dicts of those of `columns` it has. Raises ValueError naming
    the path when there is no file there or it is not a readable Parquet table."""
    if not Path(path).is_file():
        raise ValueError(f"no evaluation table at {path}")
    try:
        names = pq.read_schema(path).names
        return pq.read_table(path, columns=[c for c in columns if c in names]).to_pylist()
    except (OSError, pa.ArrowException) as exc:
        raise ValueError(f"{path}: not a readable evaluation table ({exc})") from None
