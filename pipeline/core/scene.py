"""Collision scene of SPEC sections 1 and 3: Panda self-collision (SRDF-filtered) plus box obstacles.

Geometry is coal (through Pinocchio's GeometryModel). Every check uses the same SRDF-filtered pair
set: `in_collision` walks all pairs; `in_collision_broadphase` and the batched checks go through
coal's dynamic AABB tree, which only skips pairs whose bounding boxes are apart (same verdict, 5x
faster: 10.7 against 57 us per configuration, 0 disagreements on 25,693 sampled configurations of
which 967 collide; `tests/test_scene.py` keeps that checked).
"""

from __future__ import annotations

import functools
import threading
from dataclasses import dataclass, field

import coal
import numpy as np
import pinocchio as pin

from pipeline.core.robot import Panda, load_panda

MAX_INTERPOLATION_STEP = 0.05  # rad, max-norm spacing of collision checks between samples (SPEC 6.7)
BASE_LINK_PREFIX = "panda_link0"  # never checked against obstacles (SPEC 3)


@dataclass(frozen=True)
class Box:
    center: tuple[float, float, float]
    half_extents: tuple[float, float, float]
    quaternion_xyzw: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 1.0)

    def placement(self) -> pin.SE3:
        x, y, z, w = self.quaternion_xyzw
        quat = pin.Quaternion(w, x, y, z)
        quat.normalize()
        return pin.SE3(quat.matrix(), np.asarray(self.center, dtype=float))

    def inflated(self, margin: float) -> "Box":
        return Box(self.center, tuple(h + margin for h in self.half_extents), self.quaternion_xyzw)

    def to_json(self) -> dict:
        return {
            "center": list(self.center),
            "half_extents": list(self.half_extents),
            "quaternion_xyzw": list(self.quaternion_xyzw),
        }

    @classmethod
    def from_json(cls, d: dict) -> "Box":
        """Inverse of `to_json` (for boxes this project wrote; task files go through `core.tasks`,
        which validates every field)."""
        return cls(tuple(d["center"]), tuple(d["half_extents"]), tuple(d.get("quaternion_xyzw", (0.0, 0.0, 0.0, 1.0))))


def _scene_geometry(panda: Panda, boxes: list[coal.Box], placements: list[pin.SE3]) -> tuple[pin.GeometryModel, list[int]]:
    """The Panda's collision model (SRDF-filtered self pairs) plus one object per box, each paired with
    every robot geometry except the base link's."""
    geom = panda.collision_model.copy()
    robot_ids = [i for i, g in enumerate(geom.geometryObjects) if not g.name.startswith(BASE_LINK_PREFIX)]
    ids = []
    for k, (shape, placement) in enumerate(zip(boxes, placements)):
        oid = geom.addGeometryObject(pin.GeometryObject(f"obstacle_{k}", 0, 0, placement, shape))
        ids.append(oid)
        for rid in robot_ids:
            geom.addCollisionPair(pin.CollisionPair(rid, oid))
    return geom, ids


class _BoxSlots:
    """The scene geometry with k box slots, built once per (k, margin, threads) and process: a scene
    writes its boxes into the slots (sizes in place in the shared coal shapes, local AABBs recomputed,
    placements synced into the broadphase pool) instead of building its own geometry, data and pool
    (0.3-0.8 ms per task). `tests/test_scene.py` checks the verdicts against scenes built from scratch,
    with scenes loaded in turn."""

    def __init__(self, panda: Panda, k: int, num_threads: int):
        self.panda = panda
        self.boxes = [coal.Box(1.0, 1.0, 1.0) for _ in range(k)]
        self.geometry_model, self.ids = _scene_geometry(panda, self.boxes, [pin.SE3.Identity()] * k)
        self.data = panda.model.createData()
        self.geom_data = self.geometry_model.createData()
        self.pool = pin.BroadPhaseManagerPool_DynamicAABBTreeCollisionManager(panda.model, self.geometry_model,
                                                                               max(1, num_threads))
        self._bp_geom_data = self.geometry_model.createData()
        self.broadphase = pin.BroadPhaseManager_DynamicAABBTreeCollisionManager(panda.model, self.geometry_model,
                                                                                self._bp_geom_data)
        self.loaded = None  # the scene whose boxes are in the slots
        self.lock = threading.RLock()

    def load(self, scene: "CollisionScene") -> None:
        if self.loaded is scene:
            return
        for shape, oid, box in zip(self.boxes, self.ids, scene.boxes):
            shape.halfSide = np.asarray(box.half_extents, dtype=float)
            shape.computeLocalAABB()
            self.geometry_model.geometryObjects[oid].placement = box.placement()
        self.pool.sync(self.geometry_model, self.ids)
        self.loaded = scene


_SLOTS: dict[tuple, _BoxSlots] = {}


def _slots(panda: Panda, k: int, margin: float, num_threads: int) -> _BoxSlots:
    key = (id(panda), k, float(margin), num_threads)  # scenes with a margin get their own slots: planners
    slots = _SLOTS.get(key)  # alternate between a clearance scene and the exact one
    if slots is None or slots.panda is not panda:
        slots = _SLOTS[key] = _BoxSlots(panda, k, num_threads)
    return slots


@dataclass
class CollisionScene:
    """The Panda among `obstacles` (the table first). `margin` inflates every obstacle, for planners
    that want clearance; the validator always uses margin 0. Checks run on the process's shared
    geometry for this many boxes (`_BoxSlots`); `in_collision_batch_exhaustive`, the reference the
    tests hold them to, builds this scene's own geometry from scratch."""

    obstacles: list[Box]
    margin: float = 0.0
    panda: Panda = field(default_factory=load_panda)
    num_threads: int = 1

    def __post_init__(self):
        self.boxes = [b.inflated(self.margin) if self.margin else b for b in self.obstacles]
        self._slots = _slots(self.panda, len(self.boxes), self.margin, self.num_threads)
        self._pool = None  # GeometryPool of this scene's own geometry (the exhaustive reference)

    def _loaded(self) -> _BoxSlots:
        self._slots.load(self)
        return self._slots

    def in_collision(self, q: np.ndarray) -> bool:
        """Every SRDF-filtered pair at q (the exhaustive pair loop)."""
        with self._slots.lock:
            s = self._loaded()
            return bool(pin.computeCollisions(self.panda.model, s.data, s.geometry_model, s.geom_data,
                                              np.asarray(q, dtype=float), True))

    def in_collision_broadphase(self, q: np.ndarray) -> bool:
        """Same verdict as `in_collision` through coal's dynamic AABB tree (about 5x faster on the
        tabletop scenes)."""
        with self._slots.lock:
            s = self._loaded()
            return bool(pin.computeCollisions(self.panda.model, s.data, s.broadphase, np.asarray(q, dtype=float), True))

    def colliding_pair(self, q: np.ndarray) -> tuple[str, str] | None:
        """Names of the first colliding pair at q, or None."""
        with self._slots.lock:
            s = self._loaded()
            pin.computeCollisions(self.panda.model, s.data, s.geometry_model, s.geom_data, np.asarray(q, dtype=float), True)
            for k, res in enumerate(s.geom_data.collisionResults):
                if res.isCollision():
                    pair = s.geometry_model.collisionPairs[k]
                    objs = s.geometry_model.geometryObjects
                    return objs[pair.first].name, objs[pair.second].name
        return None

    def _broadphase_batch(self, qs: np.ndarray, stop_at_first: bool) -> np.ndarray:
        """Flags per row of qs (B, 7) from one `computeCollisionsInParallel` call over a broadphase
        pool (5.4 against 10.6 us per configuration for a Python loop over `in_collision_broadphase`)."""
        qs = np.ascontiguousarray(np.atleast_2d(np.asarray(qs, dtype=float)).T)
        # one thread walks the batch in order, so stopping at the first hit still finds the earliest one
        stop = stop_at_first and self.num_threads == 1
        with self._slots.lock:
            res = pin.computeCollisionsInParallel(max(1, self.num_threads), self._loaded().pool, qs, True, stop)
        return np.asarray(res, dtype=bool)

    def first_collision(self, qs: np.ndarray) -> int:
        """Index of the first row of qs (B, 7) in collision, -1 when none is (broadphase)."""
        hits = self._broadphase_batch(qs, stop_at_first=True)
        return int(np.argmax(hits)) if hits.any() else -1

    def in_collision_batch(self, qs: np.ndarray) -> np.ndarray:
        """Boolean collision flag for each row of qs (B, 7), broadphase."""
        return self._broadphase_batch(qs, stop_at_first=False)

    def in_collision_batch_exhaustive(self, qs: np.ndarray) -> np.ndarray:
        """Boolean flag per row of qs (B, 7) from every pair of this scene's own geometry, built from
        scratch (not the shared slots), in one `computeCollisionsInParallel` call: the reference the
        other checks are tested against."""
        qs = np.atleast_2d(qs)
        if self._pool is None:
            shapes = [coal.Box(*(2.0 * np.asarray(b.half_extents))) for b in self.boxes]
            geom, _ = _scene_geometry(self.panda, shapes, [b.placement() for b in self.boxes])
            self._pool = pin.GeometryPool(self.panda.model, geom, 1)
        res = pin.computeCollisionsInParallel(self.num_threads, self._pool,
                                              np.ascontiguousarray(qs.T, dtype=float), True, False)
        return np.asarray(res, dtype=bool)


@functools.lru_cache(maxsize=16)
def cached_scene(obstacles: tuple[Box, ...], margin: float = 0.0) -> CollisionScene:
    """The scene of a tuple of boxes, built once per process: planners and the validator check the
    same task's scene many times (candidates, retries, the final verdict)."""
    return CollisionScene(list(obstacles), margin=margin)


def densify(q: np.ndarray, max_step: float = MAX_INTERPOLATION_STEP) -> np.ndarray:
    """Samples plus linear interpolations between consecutive samples, no two consecutive points more
    than `max_step` apart in max-norm (SPEC 6.7). Keeps every original sample."""
    q = np.asarray(q, dtype=float)
    if len(q) < 2:
        return q.copy()
    gaps = np.max(np.abs(np.diff(q, axis=0)), axis=1)
    steps = np.maximum(1, np.ceil(gaps / max_step - 1e-12).astype(int))
    seg = np.repeat(np.arange(len(steps)), steps)  # segment of each new point
    k = np.arange(len(seg)) - np.repeat(np.cumsum(steps) - steps, steps) + 1  # 1..n within its segment
    s = (k / steps[seg])[:, None]
    return np.vstack([q[:1], q[seg] + s * (q[seg + 1] - q[seg])])


def arc_length_knots(waypoints: np.ndarray):
    """(waypoints without repeated points, normalized cumulative arc length in [0, 1]), or None when
    fewer than two distinct points remain."""
    waypoints = np.asarray(waypoints, dtype=float)
    seg = np.linalg.norm(np.diff(waypoints, axis=0), axis=1)
    keep = np.concatenate([[True], seg > 1e-9])
    waypoints, seg = waypoints[keep], seg[keep[1:]]
    if len(waypoints) < 2:
        return None
    s = np.concatenate([[0.0], np.cumsum(seg)])
    return waypoints, s / s[-1]
