"""Differentiable sphere model of the Panda in torch, for collision guidance of sampled trajectories.

Forward kinematics uses the joint placements of the Pinocchio model (all seven joints revolute about
their local z axis); each link's collision mesh (coal BVH vertices) is covered by a few spheres
fitted by k-means, radius = farthest vertex of the cluster. The cost is the squared penetration of
the spheres into the box obstacles (signed point-box distance), zero when clear by `margin`.
"""

from __future__ import annotations

import functools

import numpy as np
import torch

from pipeline.core.robot import NDOF, Panda, load_panda
from pipeline.core.scene import BASE_LINK_PREFIX, Box

SPHERES_PER_LINK = {"panda_link1": 3, "panda_link2": 3, "panda_link3": 3, "panda_link4": 3, "panda_link5": 4,
                    "panda_link6": 3, "panda_link7": 2, "panda_hand": 4, "panda_leftfinger": 1, "panda_rightfinger": 1}


def _kmeans(points: np.ndarray, k: int, rng: np.random.Generator, iters: int = 25) -> tuple[np.ndarray, np.ndarray]:
    centers = points[rng.choice(len(points), size=k, replace=False)]
    for _ in range(iters):
        assign = np.argmin(((points[:, None] - centers[None]) ** 2).sum(-1), axis=1)
        centers = np.array([points[assign == j].mean(0) if np.any(assign == j) else centers[j] for j in range(k)])
    assign = np.argmin(((points[:, None] - centers[None]) ** 2).sum(-1), axis=1)
    radii = np.array([np.linalg.norm(points[assign == j] - centers[j], axis=1).max() if np.any(assign == j) else 0.0
                      for j in range(k)])
    return centers, radii


def _geometry_points(geom) -> np.ndarray:
    g = geom.geometry
    if hasattr(g, "num_vertices") and g.num_vertices > 0:
        pts = np.array(g.vertices())
    else:  # coal.Box: its 8 corners
        h = np.asarray(g.halfSide)
        pts = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)]) * h
    m = geom.placement
    return pts @ m.rotation.T + m.translation


@functools.lru_cache(maxsize=1)
def sphere_model() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(joint index 1..7 per sphere, centers in that joint's frame, radii)."""
    panda = load_panda()
    rng = np.random.default_rng(0)
    by_link: dict[str, list[np.ndarray]] = {}
    parent: dict[str, int] = {}
    for geom in panda.collision_model.geometryObjects:
        if geom.name.startswith(BASE_LINK_PREFIX):
            continue
        link = geom.name.rsplit("_", 1)[0]
        by_link.setdefault(link, []).append(_geometry_points(geom))
        parent[link] = geom.parentJoint
    joints, centers, radii = [], [], []
    for link, chunks in by_link.items():
        pts = np.vstack(chunks)
        k = min(SPHERES_PER_LINK.get(link, 2), len(pts))
        c, r = _kmeans(pts, k, rng)
        joints += [parent[link]] * k
        centers.append(c)
        radii.append(r)
    return np.array(joints), np.vstack(centers), np.concatenate(radii)


class TorchPanda:
    """Batched forward kinematics and sphere positions in torch (float64 or float32)."""

    def __init__(self, dtype=torch.float32, panda: Panda | None = None):
        panda = panda or load_panda()
        model = panda.model
        self.dtype = dtype
        self.rot = torch.tensor(np.array([model.jointPlacements[i].rotation for i in range(1, NDOF + 1)]), dtype=dtype)
        self.trans = torch.tensor(np.array([model.jointPlacements[i].translation for i in range(1, NDOF + 1)]), dtype=dtype)
        joints, centers, radii = sphere_model()
        self.sphere_joint = torch.tensor(joints - 1)  # 0-based arm joint
        self.sphere_center = torch.tensor(centers, dtype=dtype)
        self.sphere_radius = torch.tensor(radii, dtype=dtype)

    def joint_frames(self, q: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """q (..., 7) -> world rotations (..., 7, 3, 3) and origins (..., 7, 3) of joints 1..7."""
        c, s = torch.cos(q), torch.sin(q)
        zero, one = torch.zeros_like(q), torch.ones_like(q)
        rz = torch.stack([c, -s, zero, s, c, zero, zero, zero, one], dim=-1).reshape(*q.shape, 3, 3)
        rots, origins = [], []
        r_prev = torch.eye(3, dtype=self.dtype).expand(*q.shape[:-1], 3, 3)
        p_prev = torch.zeros(*q.shape[:-1], 3, dtype=self.dtype)
        for i in range(NDOF):
            p = p_prev + (r_prev @ self.trans[i].unsqueeze(-1)).squeeze(-1)
            r = r_prev @ self.rot[i] @ rz[..., i, :, :]
            rots.append(r)
            origins.append(p)
            r_prev, p_prev = r, p
        return torch.stack(rots, dim=-3), torch.stack(origins, dim=-2)

    def spheres(self, q: torch.Tensor) -> torch.Tensor:
        """World centers (..., S, 3) of the sphere model at q (..., 7)."""
        rots, origins = self.joint_frames(q)
        r = rots[..., self.sphere_joint, :, :]
        p = origins[..., self.sphere_joint, :]
        return p + (r @ self.sphere_center.unsqueeze(-1)).squeeze(-1)


def boxes_tensor(obstacles: list[Box], dtype=torch.float32) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    centers = torch.tensor([b.center for b in obstacles], dtype=dtype)
    halves = torch.tensor([b.half_extents for b in obstacles], dtype=dtype)
    rots = torch.tensor(np.array([b.placement().rotation for b in obstacles]), dtype=dtype)
    return centers, halves, rots


def collision_cost(panda_t: TorchPanda, q: torch.Tensor, boxes, margin: float = 0.02) -> torch.Tensor:
    """Sum over spheres and boxes of relu(radius + margin - signed distance)^2, per leading batch
    element of q (B, N, 7) -> (B,). Every sphere center goes into every box's frame in one matrix
    product (the boxes' rotations side by side), not one small product per pair; boxes that no sphere
    comes near (by the boxes' bounding spheres) are left out first, which changes nothing."""
    centers, halves, rots = boxes
    pts = panda_t.spheres(q)  # (B, N, S, 3)
    with torch.no_grad():  # boxes whose bounding sphere no sphere comes within margin of add exactly 0
        gap = torch.cdist(pts.reshape(-1, 3), centers) - halves.norm(dim=-1) - panda_t.sphere_radius.repeat(
            pts[..., 0].numel() // len(panda_t.sphere_radius)).unsqueeze(-1)
        near = torch.nonzero(gap.amin(dim=0) < margin).flatten()
    if len(near) < len(centers):
        centers, halves, rots = centers[near], halves[near], rots[near]
    k = len(centers)
    frames = rots.permute(1, 0, 2).reshape(3, 3 * k)  # column block k: R_k, so p @ frames = [R_k^T p]_k
    offsets = torch.einsum("kj,kji->ki", centers, rots).reshape(3 * k)  # R_k^T c_k
    local = (pts @ frames - offsets).unflatten(-1, (k, 3))  # (B, N, S, K, 3): R_k^T (p - c_k)
    d = local.abs() - halves
    outside = torch.linalg.norm(torch.clamp(d, min=0.0), dim=-1)
    inside = torch.clamp(d.max(dim=-1).values, max=0.0)
    sd = outside + inside
    pen = torch.relu(panda_t.sphere_radius.unsqueeze(-1) + margin - sd)
    return (pen**2).sum(dim=(-1, -2, -3))
