"""Plain helpers shared by test modules (not fixtures)."""

from __future__ import annotations


def lookup(doc: dict, dotted: str):
    """The value at `dotted` ("evaluate.n_tasks") in a nested mapping; KeyError naming the whole key."""
    node = doc
    for part in dotted.split("."):
        if not isinstance(node, dict) or part not in node:
            raise KeyError(dotted)
        node = node[part]
    return node


def dataset_rows(path, columns: tuple[str, ...]):
    """The rows of a Parquet trajectory table: `columns` as Python values, `t` as an array and `q`, `qd`,
    `qdd` as (N, 7) arrays."""
    import numpy as np
    import pyarrow.parquet as pq

    from pipeline.shards import read_matrix

    table = pq.read_table(path)
    for i in range(table.num_rows):
        row = {c: table.column(c)[i].as_py() for c in columns}
        row["t"] = np.array(table.column("t")[i].as_py())
        row["q"], row["qd"], row["qdd"] = (read_matrix(table.column(c), i) for c in ("q", "qd", "qdd"))
        yield row


def benchmark_module(name: str):
    """The script `benchmarks/<name>.py` imported as a module (registered as `name` in sys.modules), with
    `benchmarks/` on the path while it loads, for the scripts that import their helpers (`_report`,
    `_tables`) from beside them."""
    import importlib.util
    import sys
    from pathlib import Path

    folder = str(Path(__file__).resolve().parents[1] / "benchmarks")
    sys.path.insert(0, folder)
    try:
        spec = importlib.util.spec_from_file_location(name, f"{folder}/{name}.py")
        module = importlib.util.module_from_spec(spec)
        sys.modules[name] = module
        spec.loader.exec_module(module)
        return module
    finally:
        sys.path.remove(folder)
