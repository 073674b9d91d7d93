"""Task file of SPEC section 4: loading with field-level errors, and writing."""

from __future__ import annotations

import json
import math
import os
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from pipeline.core.robot import NDOF, Q_MAX, Q_MIN
from pipeline.core.scene import Box

TASKS_FORMAT = "supernominal-tasks/1"


class TaskFileError(ValueError):
    """A malformed task file; the message names the task id and the field."""


@dataclass(frozen=True)
class Task:
    id: str
    start: np.ndarray
    goal: np.ndarray
    payload_kg: float
    obstacles: list[Box] = field(default_factory=list)

    def to_json(self) -> dict:
        return {
            "id": self.id,
            "start": [float(x) for x in self.start],
            "goal": [float(x) for x in self.goal],
            "payload_kg": float(self.payload_kg),
            "obstacles": [b.to_json() for b in self.obstacles],
        }

    def with_payload(self, payload_kg: float) -> "Task":
        return Task(self.id, self.start, self.goal, float(payload_kg), list(self.obstacles))


def _finite(x) -> bool:
    try:
        return math.isfinite(x)
    except OverflowError:  # an integer literal too large for a float
        return False


def _floats(value, n: int, where: str) -> np.ndarray:
    if not isinstance(value, (list, tuple)) or len(value) != n:
        raise TaskFileError(f"{where}: expected a list of {n} numbers, got {json.dumps(value)[:80]}")
    out = []
    for x in value:
        if isinstance(x, bool) or not isinstance(x, (int, float)) or not _finite(x):
            raise TaskFileError(f"{where}: expected finite numbers, got {json.dumps(value)[:80]}")
        out.append(float(x))
    return np.array(out)


def parse_task(raw: object, index: int) -> Task:
    if not isinstance(raw, dict):
        raise TaskFileError(f"task #{index}: expected an object")
    tid = raw.get("id")
    if not isinstance(tid, str) or not tid:
        raise TaskFileError(f"task #{index}: field 'id' missing or not a non-empty string")
    for key in ("start", "goal", "payload_kg", "obstacles"):
        if key not in raw:
            raise TaskFileError(f"task {tid}: missing field '{key}'")
    start = _floats(raw["start"], NDOF, f"task {tid}: field 'start'")
    goal = _floats(raw["goal"], NDOF, f"task {tid}: field 'goal'")
    for name, q in (("start", start), ("goal", goal)):
        bad = np.where((q < Q_MIN) | (q > Q_MAX))[0]
        if len(bad):
            j = int(bad[0])
            raise TaskFileError(
                f"task {tid}: field '{name}' joint {j + 1} = {q[j]:.4f} rad outside [{Q_MIN[j]}, {Q_MAX[j]}]"
            )
    payload = raw["payload_kg"]
    if isinstance(payload, bool) or not isinstance(payload, (int, float)) or not _finite(payload):
        raise TaskFileError(f"task {tid}: field 'payload_kg' must be a finite number, got {payload!r}")
    if payload < 0:
        raise TaskFileError(f"task {tid}: field 'payload_kg' must be >= 0, got {payload}")
    if not isinstance(raw["obstacles"], list):
        raise TaskFileError(f"task {tid}: field 'obstacles' must be a list")
    boxes = []
    for k, ob in enumerate(raw["obstacles"]):
        where = f"task {tid}: field 'obstacles[{k}]"
        if not isinstance(ob, dict):
            raise TaskFileError(f"{where}' must be an object")
        shape = ob.get("type", "box")
        if not isinstance(shape, str) or shape.lower() != "box":
            raise TaskFileError(f"{where}.type' is {json.dumps(shape)[:40]}: only boxes are supported "
                                "(center, half_extents, optional quaternion_xyzw)")
        for key in ("center", "half_extents"):
            if key not in ob:
                raise TaskFileError(f"{where}.{key}' missing (obstacles are boxes: center, half_extents, "
                                    "optional quaternion_xyzw)")
        center = _floats(ob["center"], 3, f"{where}.center'")
        half = _floats(ob["half_extents"], 3, f"{where}.half_extents'")
        if np.any(half <= 0):
            raise TaskFileError(f"{where}.half_extents' must be positive, got {half.tolist()}")
        quat = _floats(ob.get("quaternion_xyzw", [0, 0, 0, 1]), 4, f"{where}.quaternion_xyzw'")
        if np.linalg.norm(quat) < 1e-9:
            raise TaskFileError(f"{where}.quaternion_xyzw' must not be zero")
        boxes.append(Box(tuple(center), tuple(half), tuple(quat)))
    return Task(tid, start, goal, float(payload), boxes)


def parse_tasks(doc: object) -> list[Task]:
    if not isinstance(doc, dict):
        raise TaskFileError("task file: top level must be an object")
    if doc.get("format") != TASKS_FORMAT:
        raise TaskFileError(f"task file: field 'format' must be {TASKS_FORMAT!r}, got {doc.get('format')!r}")
    raw_tasks = doc.get("tasks")
    if not isinstance(raw_tasks, list):
        raise TaskFileError("task file: field 'tasks' must be a list")
    tasks = [parse_task(raw, i) for i, raw in enumerate(raw_tasks)]
    seen = set()
    for t in tasks:
        if t.id in seen:
            raise TaskFileError(f"task {t.id}: field 'id' is duplicated")
        seen.add(t.id)
    return tasks


def load_tasks(path: str | os.PathLike) -> list[Task]:
    """Read and check a SPEC section 4 file; raises TaskFileError naming the task and field."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise TaskFileError(f"task file {path}: not found") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise TaskFileError(f"task file {path}: cannot be read ({exc})") from None
    try:
        doc = json.loads(text)
    except ValueError as exc:  # JSONDecodeError, or an integer literal too long to convert
        raise TaskFileError(f"task file {path}: not valid JSON ({exc})") from None
    return parse_tasks(doc)


def write_atomic(path: str | os.PathLike, data: bytes) -> None:
    """Write bytes to `path` through a temporary file in the same folder and a rename."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.chmod(tmp, 0o644)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def save_tasks(path: str | os.PathLike, tasks: list[Task]) -> None:
    doc = {"format": TASKS_FORMAT, "tasks": [t.to_json() for t in tasks]}
    write_atomic(path, (json.dumps(doc, indent=1) + "\n").encode("utf-8"))
