"""The paper's four payload encodings (section 4.2), exactly, plus their normalization.

All vectors have 19 entries for 0..18 kg in 1 kg steps; continuous payloads are quantized UP
(ceil), conservatively. Encodings are normalized to [-1, 1] (2x - 1) before entering the network.
"""

from __future__ import annotations

import numpy as np

MAX_PAYLOAD_KG = 18
DIM = MAX_PAYLOAD_KG + 1
ENCODINGS = ("numeric", "one-hot", "less-than", "supported-range")
# supported-range is trained on ceil(m_i) and read at inference as one-hot or less-than of ceil(p)
INFERENCE_READINGS = {"numeric": "numeric", "one-hot": "one-hot", "less-than": "less-than",
                      "supported-range": "less-than", "supported-range/less-than": "less-than",
                      "supported-range/one-hot": "one-hot"}


class EncodingError(ValueError):
    pass


def check_encoding(name: str) -> str:
    if name not in INFERENCE_READINGS:
        raise EncodingError(f"unknown encoding {name!r}; one of {sorted(INFERENCE_READINGS)}")
    return name


def base_encoding(name: str) -> str:
    """The trained model an encoding name refers to ('supported-range/one-hot' -> 'supported-range')."""
    return check_encoding(name).split("/")[0]


def cond_dim(name: str) -> int:
    return 1 if base_encoding(name) == "numeric" else DIM


def _index(p: np.ndarray) -> np.ndarray:
    return np.clip(np.ceil(np.asarray(p, dtype=float) - 1e-9), 0, MAX_PAYLOAD_KG).astype(int)


def one_hot(p) -> np.ndarray:
    idx = _index(p)
    out = np.zeros(idx.shape + (DIM,))
    np.put_along_axis(out, idx[..., None], 1.0, axis=-1)
    return out


def less_than(p) -> np.ndarray:
    idx = _index(p)
    return (np.arange(DIM) <= idx[..., None]).astype(float)


def numeric(p) -> np.ndarray:
    return (np.asarray(p, dtype=float) / MAX_PAYLOAD_KG)[..., None]


def training_encoding(name: str, label_kg: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Raw (0/1 or scalar) encoding for training rows with labels m_i: p ~ U(0, m_i), except
    supported-range which encodes ceil(m_i) itself."""
    label_kg = np.clip(np.asarray(label_kg, dtype=float), 0.0, MAX_PAYLOAD_KG)
    name = base_encoding(name)
    if name == "supported-range":
        return less_than(label_kg)
    p = rng.uniform(0.0, 1.0, size=label_kg.shape) * label_kg
    return {"numeric": numeric, "one-hot": one_hot, "less-than": less_than}[name](p)


def inference_encoding(name: str, payload_kg) -> np.ndarray:
    """Raw encoding of a target payload at inference, for the encoding's reading."""
    reading = INFERENCE_READINGS[check_encoding(name)]
    return {"numeric": numeric, "one-hot": one_hot, "less-than": less_than}[reading](payload_kg)


def normalize(raw: np.ndarray) -> np.ndarray:
    return 2.0 * raw - 1.0


# ------------------------------------------------------------------ scene (obstacle) conditioning

SCENE_SLOTS = 4  # boxes besides the table encoded in the conditioning (the task family has at most 3)
BOX_FEATURES = 9  # present, center xyz, half extents xyz, cos 2yaw, sin 2yaw


def scene_features(boxes, table=None) -> np.ndarray:
    """(SCENE_SLOTS * BOX_FEATURES,) description of the obstacles other than the table, in file order;
    empty slots are zero, boxes beyond the slots are left to guidance and validation. Yaw from the
    quaternion's z rotation, doubled (a box turned by 180 degrees is the same box)."""
    if table is None:
        from pipeline.task_sampler import TABLE as table
    out = np.zeros((SCENE_SLOTS, BOX_FEATURES))
    slot = 0
    for box in boxes:
        if box == table or slot == SCENE_SLOTS:
            continue
        x, y, z, w = box.quaternion_xyzw
        yaw = 2.0 * np.arctan2(z, w)
        out[slot] = [1.0, *box.center, *box.half_extents, np.cos(2 * yaw), np.sin(2 * yaw)]
        slot += 1
    return out.ravel()
