"""The network's conditioning from (payload code, start, goal, boxes), the one builder that training
and planning share.

The conditioning vector that `ConditionalUnet1D.forward` reads (after its own diffusion-step
embedding) is, in order:

1. the normalized payload code (`encodings.normalize` of a payload encoding);
2. with `endpoint_cond`, start and goal normalized like the trajectories' positions;
3. with `obstacle_cond`, the fixed four-slot description of the boxes besides the table
   (`encodings.scene_features`, kept for the checkpoints trained with it);
4. with `scene_encoder = "set"`, the network's own embedding of the scene's box set
   (`ConditionalUnet1D.encode_scene`), which is computed once per task, not per denoising step.

Parts 1-3 are plain numbers (`build_conditioning`); part 4 needs the network (`network_conditioning`
in torch for training, `planning_conditioning` in numpy for a plan). The box set lists every box of the
scene, the table included (a third-party scene may have none), as `box_set_features` rows.
"""

from __future__ import annotations

import functools
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import torch

from pipeline.core.scene import Box
from pipeline.diffusion.encodings import BOX_FEATURES as SLOT_FEATURES
from pipeline.diffusion.encodings import SCENE_SLOTS, scene_features

BOX_SET_FEATURES = 12  # per box: center xyz, half extents xyz (largest first), the two longest axes (3 + 3)
SCENE_ENCODERS = ("none", "set")


class ConditioningError(ValueError):
    pass


def _quaternion_map() -> np.ndarray:
    """(16, 9) matrix A with R^T flattened = I + 2 (q q^T flattened) A for a unit quaternion q = (x, y, z, w):
    the rotation's columns (the box's axes) as rows, from the products of the quaternion's entries."""
    x, y, z, w = range(4)
    terms = {  # entry (axis a, component i) of R^T = R[i, a] - delta: signed products q_j q_k
        (0, 0): [(-1, y, y), (-1, z, z)], (0, 1): [(1, x, y), (1, z, w)], (0, 2): [(1, x, z), (-1, y, w)],
        (1, 0): [(1, x, y), (-1, z, w)], (1, 1): [(-1, x, x), (-1, z, z)], (1, 2): [(1, y, z), (1, x, w)],
        (2, 0): [(1, x, z), (1, y, w)], (2, 1): [(1, y, z), (-1, x, w)], (2, 2): [(-1, x, x), (-1, y, y)]}
    a = np.zeros((16, 9))
    for (axis, comp), products in terms.items():
        for sign, j, k in products:
            a[4 * j + k, 3 * axis + comp] += sign
    return a


_QUATERNION_MAP = 2.0 * _quaternion_map()
_IDENTITY = np.eye(3).ravel()
_TIE_WEIGHTS = np.array([0.2, 0.3, 0.5])  # orders axes of equal half extent (x, y, z weights: any fixed choice)


def _box_arrays(boxes: Sequence[Box]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Centers (M, 3), half extents (M, 3) and axes (M, 3 axes, xyz: the rotation's columns) of `boxes`."""
    if not len(boxes):
        return np.zeros((0, 3)), np.zeros((0, 3)), np.zeros((0, 3, 3))
    raw = np.array([(*b.center, *b.half_extents, *b.quaternion_xyzw) for b in boxes], dtype=float)
    if raw.shape[1] != 10 or not np.isfinite(raw).all():
        raise ConditioningError("boxes: every box needs a finite center (3), half_extents (3) and quaternion_xyzw (4)")
    q = raw[:, 6:]
    norm2 = (q * q).sum(axis=1)
    if (raw[:, 3:6] < 0).any() or (norm2 < 1e-18).any():
        raise ConditioningError("boxes: half_extents must be non-negative and quaternion_xyzw non-zero")
    products = (q[:, :, None] * q[:, None, :]).reshape(-1, 16) / norm2[:, None]
    axes = (_IDENTITY + products @ _QUATERNION_MAP).reshape(-1, 3, 3)
    return raw[:, :3], raw[:, 3:6], axes


def _distance_to_origin(centers: np.ndarray, half: np.ndarray, axes: np.ndarray) -> np.ndarray:
    """(M,) distance from the robot's base (the world origin) to each box (0 inside it)."""
    local = np.abs(np.einsum("mij,mj->mi", axes, -centers))  # the origin in the box's frame
    return np.linalg.norm(np.maximum(local - half, 0.0), axis=-1)


def box_set_features(boxes: Sequence[Box], max_boxes: int | None = None) -> np.ndarray:
    """(M, BOX_SET_FEATURES) float32 description of every box in `boxes`, the table included, in the
    canonical form that makes equivalent boxes (the same solid written with axes permuted or flipped,
    or turned by a symmetry) give equal rows: the axes sorted by half extent, largest first (equal half
    extents, to 1e-6 m, in a fixed order of the axes themselves), each axis signed so that its first
    component of z, y, x larger than 1e-6 in magnitude is positive; a row is [center, sorted half extents,
    longest axis, second axis] (the third axis follows from the two up to its sign, which a box does not
    have). With `max_boxes`, the boxes nearest the robot's base are kept (in their order). Any number of
    boxes, 0 included; about 30 numpy operations whatever the number (this runs inside every plan).
    The last 16 scenes' rows are remembered (a plan asks once per network), as read-only arrays."""
    try:
        return _remembered_features(tuple(boxes), max_boxes)
    except TypeError:  # unhashable box objects: computed each time
        return _box_set_features(boxes, max_boxes)


@functools.lru_cache(maxsize=16)
def _remembered_features(boxes: tuple[Box, ...], max_boxes: int | None) -> np.ndarray:
    out = _box_set_features(boxes, max_boxes)
    out.flags.writeable = False
    return out


def _box_set_features(boxes: Sequence[Box], max_boxes: int | None = None) -> np.ndarray:
    """The features of `box_set_features`, computed."""
    centers, half, axes = _box_arrays(boxes)
    if max_boxes is not None and len(centers) > max_boxes:
        keep = np.sort(np.argsort(_distance_to_origin(centers, half, axes), kind="stable")[:max_boxes])
        centers, half, axes = centers[keep], half[keep], axes[keep]
    x, y, z = axes[..., 0], axes[..., 1], axes[..., 2]
    lead = np.where(np.abs(z) > 1e-6, z, np.where(np.abs(y) > 1e-6, y, x))
    axes = np.where((lead < 0)[..., None], -axes, axes)
    # one sort key: half extent in whole micrometres, then the tie order (|0.1 axis . w| < 0.07 < 0.5)
    key = np.rint(half * 1e6) + 0.1 * (axes @ _TIE_WEIGHTS)
    order = np.argsort(-key, axis=-1, kind="stable")
    rows = np.arange(len(order))[:, None]
    half, axes = half[rows, order], axes[rows, order[:, :2]]
    return np.concatenate([centers, half, axes[:, 0], axes[:, 1]], axis=-1).astype(np.float32)


@dataclass(frozen=True)
class SceneRows:
    """The scene inputs of B rows, built once (a dataset's, or one task's): the box sets padded to a
    common length with a mask, and the fixed-slot features of `obstacle_cond` networks."""

    box_set: np.ndarray  # (B, M, BOX_SET_FEATURES) float32, zero where masked
    box_mask: np.ndarray  # (B, M) bool, True for a box
    slots: np.ndarray  # (B, SCENE_SLOTS * encodings.BOX_FEATURES) float32

    @classmethod
    def from_boxes(cls, rows: Sequence[Sequence[Box]], max_boxes: int | None = None, box_sets: bool = True,
                   slots: bool = True) -> "SceneRows":
        """`box_sets` / `slots` False leave that part empty (what a network that does not read it needs)."""
        n = len(rows)
        sets = [_box_set_features(r, max_boxes) for r in rows] if box_sets else [np.zeros((0, BOX_SET_FEATURES))] * n
        width = max((len(s) for s in sets), default=0)
        box_set = np.zeros((n, width, BOX_SET_FEATURES), dtype=np.float32)
        box_mask = np.zeros((n, width), dtype=bool)
        for i, s in enumerate(sets):
            box_set[i, :len(s)] = s
            box_mask[i, :len(s)] = True
        slot = (np.array([scene_features(r) for r in rows], dtype=np.float32).reshape(n, -1) if slots
                else np.zeros((n, 0), dtype=np.float32))
        return cls(box_set, box_mask, slot)

    def __len__(self) -> int:
        return len(self.box_mask)

    def __getitem__(self, idx) -> "SceneRows":
        return SceneRows(self.box_set[idx], self.box_mask[idx], self.slots[idx])


def _global_vec(mcfg, norm, payload_code: np.ndarray, start: np.ndarray, goal: np.ndarray,
                slots: np.ndarray) -> np.ndarray:
    """Parts 1-3 of B rows (B, D0) float32: payload_code (B, P), start and goal (B, 7), slots (B, S)."""
    if payload_code.shape[-1] != mcfg.payload_dim:
        raise ConditioningError(f"payload_code: {mcfg.payload_dim} entries expected, got shape {payload_code.shape}")
    parts = [payload_code.astype(np.float32, copy=False)]
    if mcfg.endpoint_cond:
        b = len(payload_code)
        ends = norm.normalize_q(np.concatenate([start, goal])).astype(np.float32)
        parts += [ends[:b], ends[b:]]
    if mcfg.obstacle_cond:
        if slots.shape[-1] != SCENE_SLOTS * SLOT_FEATURES:
            raise ConditioningError("boxes: the rows lack the fixed-slot scene features this network reads")
        parts.append(slots.astype(np.float32, copy=False))
    return np.concatenate(parts, axis=-1)


def build_conditioning(mcfg, norm, payload_code: np.ndarray, start: np.ndarray, goal: np.ndarray,
                       boxes: Sequence[Box] | SceneRows) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(global_vec, box_set, box_mask) of the network configured by `mcfg` (a DiffusionConfig) with the
    normalization `norm`: global_vec = parts 1-3 of the module docstring (float32), box_set and box_mask
    the scene's boxes for `network_conditioning` (empty, (0, F) and (0,), for a network without a set
    encoder, which does not read them).

    One task: payload_code (P,), start and goal (7,) in radians, boxes a sequence of Box ->
    (D0,), (M, F), (M,). B rows: payload_code (B, P), start and goal (B, 7), boxes a SceneRows of B rows
    -> (B, D0), (B, M, F), (B, M)."""
    if isinstance(boxes, SceneRows):
        payload_code = np.asarray(payload_code)
        if payload_code.ndim != 2 or not len(boxes) == len(payload_code) == len(start) == len(goal):
            raise ConditioningError(f"payload_code, start, goal, boxes: the same number of rows expected, got "
                                    f"{np.shape(payload_code)}, {np.shape(start)}, {np.shape(goal)}, {len(boxes)}")
        return (_global_vec(mcfg, norm, payload_code, np.reshape(start, (-1, 7)), np.reshape(goal, (-1, 7)), boxes.slots),
                boxes.box_set, boxes.box_mask)
    # one task, in as few numpy operations as the network needs (this runs inside every plan)
    slots = np.asarray(scene_features(boxes), dtype=np.float32)[None] if mcfg.obstacle_cond else None
    global_vec = _global_vec(mcfg, norm, np.asarray(payload_code)[None], np.reshape(start, (1, 7)),
                             np.reshape(goal, (1, 7)), slots)[0]
    if mcfg.scene_encoder == "set":
        box_set = box_set_features(boxes)
        return global_vec, box_set, np.ones(len(box_set), dtype=bool)
    return global_vec, _NO_BOXES, _NO_MASK


_NO_BOXES = np.zeros((0, BOX_SET_FEATURES), dtype=np.float32)
_NO_MASK = np.zeros(0, dtype=bool)
_NO_BOXES.flags.writeable = False
_NO_MASK.flags.writeable = False


def network_conditioning(model, global_vec, box_set, box_mask) -> torch.Tensor:
    """The vector `model(x, t, cond)` reads as cond, in torch on the model's device (gradients flow into
    the scene encoder): global_vec followed by `model.encode_scene(box_set, box_mask)` when the model
    has a set encoder. Batched (B, ...) inputs from `build_conditioning`, numpy or torch."""
    device = next(model.parameters()).device
    cond = torch.as_tensor(global_vec, dtype=torch.float32).to(device)
    if model.cfg.scene_encoder != "set":
        return cond
    if isinstance(box_set, np.ndarray) and not box_set.flags.writeable:  # box_set_features' remembered rows
        box_set = box_set.copy()
    boxes = torch.as_tensor(box_set, dtype=torch.float32).to(device)
    mask = torch.as_tensor(box_mask, dtype=torch.bool).to(device)
    return torch.cat([cond, model.encode_scene(boxes, mask)], dim=-1)


def planning_conditioning(model, norm, payload_code: np.ndarray, start: np.ndarray, goal: np.ndarray,
                          boxes: Sequence[Box]) -> np.ndarray:
    """The cond vector (D,) float32 numpy of one task for `model` (each network its own: a set encoder
    is part of the network's weights), in numpy only: the set encoder through `BoxSetEncoder.embed_one`
    (equal to `network_conditioning` to float rounding). For a network without a set encoder this is
    `build_conditioning`'s global_vec itself."""
    global_vec, box_set, box_mask = build_conditioning(model.cfg, norm, payload_code, start, goal, boxes)
    if model.cfg.scene_encoder != "set":
        return global_vec
    return np.concatenate([global_vec, model.scene_encoder.embed_one(box_set)])
