"""Torch dataset over the Parquet shards: trajectories in normalized time, with normalization stats.

A row (t, q, qd, qdd) of duration T becomes 22 channels on the same N samples:
q, q' = qd T, q'' = qdd T^2 (derivatives in tau = t / T) and log T. Arrays are read column-wise
with pyarrow into one float32 block (no per-row Python lists). Each row's scene (the `obstacles` JSON
column) becomes a `conditioning.SceneRows` row: its box set, padded with a mask, and the fixed-slot features.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import torch

from pipeline.shards import verify_shard

COLUMNS = ("t", "q", "qd", "qdd", "max_payload_kg", "start", "goal", "obstacles")


class DatasetError(ValueError):
    pass


def _matrix_column(table, name: str, n: int) -> np.ndarray:
    col = table.column(name).combine_chunks()
    flat = col.values.values.to_numpy(zero_copy_only=False)  # list<list<double>> -> doubles
    return flat.reshape(len(col), n, -1)


def load_arrays(dataset_dir: str | Path, horizon: int | None = None, verify: bool = True,
                max_boxes: int | None = None) -> dict:
    """Read every shard listed in manifest.json (checksums verified) into numpy arrays; "scene" (the
    fixed-slot features) and "scene_rows" (a SceneRows: box sets of at most `max_boxes` boxes) describe
    the rows' obstacles."""
    dataset_dir = Path(dataset_dir)
    manifest_path = dataset_dir / "manifest.json"
    if not manifest_path.exists():
        raise DatasetError(f"{dataset_dir}: no manifest.json (not a generated dataset)")
    manifest = json.loads(manifest_path.read_text())
    parts = []
    for entry in manifest["shards"]:
        if entry["rows"] == 0:
            continue
        path = dataset_dir / entry["name"]
        if verify:
            problem = verify_shard(path, entry)
            if problem:
                raise DatasetError(f"{path}: {problem}; regenerate it (supernominal datagen resumes)")
        parts.append(pq.read_table(path, columns=list(COLUMNS)))
    if not parts:
        raise DatasetError(f"{dataset_dir}: no rows")
    import pyarrow as pa

    table = pa.concat_tables(parts)
    n = len(table.column("t")[0])
    if horizon is not None and n != horizon:
        raise DatasetError(f"{dataset_dir}: trajectories have {n} samples, the model's horizon is {horizon}")
    t = table.column("t").combine_chunks().values.to_numpy().reshape(len(table), n)
    return {
        "t": t, "q": _matrix_column(table, "q", n), "qd": _matrix_column(table, "qd", n),
        "qdd": _matrix_column(table, "qdd", n),
        "label": table.column("max_payload_kg").to_numpy(),
        "start": table.column("start").combine_chunks().values.to_numpy().reshape(len(table), 7),
        "goal": table.column("goal").combine_chunks().values.to_numpy().reshape(len(table), 7),
        **_scene_columns(table.column("obstacles").to_pylist(), max_boxes),
    }


def _scene_columns(raw: list[str], max_boxes: int | None) -> dict:
    """Obstacles JSON per row -> "scene" (B, SCENE_SLOTS * BOX_FEATURES) fixed-slot features (float64)
    and "scene_rows", the rows' SceneRows. Rows of the same scene share one parse."""
    from pipeline.core.scene import Box
    from pipeline.diffusion.conditioning import SceneRows
    from pipeline.diffusion.encodings import scene_features

    parsed: dict[str, list[Box]] = {}
    for doc in raw:
        if doc not in parsed:
            parsed[doc] = [Box.from_json(b) for b in json.loads(doc)]
    rows = [parsed[doc] for doc in raw]
    scene_rows = SceneRows.from_boxes(rows, max_boxes=max_boxes, slots=False)
    scene = np.array([scene_features(r) for r in rows]).reshape(len(rows), -1)
    return {"scene": scene, "scene_rows": SceneRows(scene_rows.box_set, scene_rows.box_mask, scene.astype(np.float32))}


def to_channels(t: np.ndarray, q: np.ndarray, qd: np.ndarray, qdd: np.ndarray) -> np.ndarray:
    """(B, N) times and (B, N, 7) states -> (B, N, 22) normalized-time channels."""
    dur = t[:, -1:]
    n = q.shape[1]
    log_t = np.broadcast_to(np.log(dur)[:, :, None], (len(t), n, 1))
    return np.concatenate([q, qd * dur[:, :, None], qdd * dur[:, :, None] ** 2, log_t], axis=-1)


@dataclass
class Normalizer:
    """Per-channel affine map of the data range to [-1, 1]."""

    lo: np.ndarray
    hi: np.ndarray

    @classmethod
    def fit(cls, x: np.ndarray) -> "Normalizer":
        flat = x.reshape(-1, x.shape[-1])
        lo, hi = flat.min(axis=0), flat.max(axis=0)
        pad = np.maximum(hi - lo, 1e-3) * 0.02
        return cls(lo - pad, hi + pad)

    def normalize(self, x):
        return 2.0 * (x - self.lo) / (self.hi - self.lo) - 1.0

    def unnormalize(self, x):
        return (x + 1.0) * 0.5 * (self.hi - self.lo) + self.lo

    def normalize_q(self, q):
        return 2.0 * (q - self.lo[:7]) / (self.hi[:7] - self.lo[:7]) - 1.0

    def to_dict(self) -> dict:
        return {"lo": self.lo.tolist(), "hi": self.hi.tolist()}

    @classmethod
    def from_dict(cls, d: dict) -> "Normalizer":
        return cls(np.array(d["lo"]), np.array(d["hi"]))


class TrajectoryDataset(torch.utils.data.Dataset):
    """Normalized channels (float32), endpoints (and scene features) and labels; payload encodings are
    drawn per batch. `start`, `goal` (radians) and `scene_rows` (padded box sets with masks) are the
    inputs of `conditioning.build_conditioning`; an item is (x, ends, label, box_set, box_mask)."""

    def __init__(self, arrays: dict, normalizer: Normalizer | None = None, obstacle_cond: bool = False):
        x = to_channels(arrays["t"], arrays["q"], arrays["qd"], arrays["qdd"])
        self.normalizer = normalizer or Normalizer.fit(x)
        self.x = torch.from_numpy(self.normalizer.normalize(x).astype(np.float32))
        ends = np.concatenate([self.normalizer.normalize_q(arrays["start"]),
                               self.normalizer.normalize_q(arrays["goal"])], axis=-1)
        if obstacle_cond:  # the scene's boxes follow start and goal in the conditioning
            ends = np.concatenate([ends, arrays["scene"]], axis=-1)
        self.ends = torch.from_numpy(ends.astype(np.float32))
        self.label = torch.from_numpy(arrays["label"].astype(np.float32))
        self.start, self.goal = np.asarray(arrays["start"]), np.asarray(arrays["goal"])
        self.scene_rows = arrays["scene_rows"]

    def __len__(self) -> int:
        return len(self.x)

    def __getitem__(self, i):
        return (self.x[i], self.ends[i], self.label[i], torch.from_numpy(self.scene_rows.box_set[i]),
                torch.from_numpy(self.scene_rows.box_mask[i]))
