"""Differentiable sphere model of the Panda in torch, for collision guidance of sampled trajectories.

Forward kinematics uses the joint placements of the Pinocchio model (all seven joints revolute about
their local z axis). Each link's collision geometry is covered by a few spheres whose union contains
every one of its triangles (a coal BVH mesh's, or the 12 of a box), not only its vertices: the
triangles are subdivided finely, the sphere centers fitted on those points, and each radius padded
by how far a point of a triangle can lie from the nearest of them (`covering_spheres`). A box that
the exact check (coal, `core.scene`) finds touching a link therefore overlaps one of its spheres:
the model is conservative, and its distance to a box is a lower bound of the exact one. The cost is
the squared penetration of the spheres into the box obstacles (signed point-box distance), zero
when clear by `margin`.
"""

from __future__ import annotations

import functools

import numpy as np
import torch

from pipeline.core.robot import NDOF, Panda, load_panda
from pipeline.core.scene import BASE_LINK_PREFIX, Box

SPHERES_PER_LINK = {"panda_link1": 3, "panda_link2": 3, "panda_link3": 3, "panda_link4": 3, "panda_link5": 4,
                    "panda_link6": 3, "panda_link7": 2, "panda_hand": 4, "panda_leftfinger": 1, "panda_rightfinger": 1}

SAMPLE_SPACING_M = 0.01  # longest edge of the sub-triangles whose corners stand for a link's surface
FIT_POINTS = 1000  # surface points per link that the centers are fitted on (the radii use them all)
RADIUS_PAD_M = 1e-6  # added to every radius: float32 forward kinematics must not undo the containment

_BOX_TRIANGLES = np.array([[0, 1, 3], [0, 3, 2], [4, 6, 7], [4, 7, 5], [0, 4, 5], [0, 5, 1],
                           [2, 3, 7], [2, 7, 6], [0, 2, 6], [0, 6, 4], [1, 5, 7], [1, 7, 3]])  # of _box_corners


def _box_corners(half_extents) -> np.ndarray:
    """(8, 3) corners of a centered box, index = 4 sx + 2 sy + sz with s = 0 for -, 1 for +."""
    return np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)]) * np.asarray(half_extents)


def geometry_triangles(geom) -> np.ndarray:
    """(T, 3, 3) triangle corners of a pinocchio GeometryObject in its parent joint's frame: a coal
    BVH mesh's triangles, or the 12 surface triangles of a coal.Box."""
    g = geom.geometry
    if hasattr(g, "num_tris") and g.num_tris > 0:
        verts = np.array(g.vertices(), dtype=float)
        tris = np.array([[t[0], t[1], t[2]] for t in map(g.tri_indices, range(g.num_tris))], dtype=int)
    else:  # coal.Box
        verts, tris = _box_corners(g.halfSide), _BOX_TRIANGLES
    m = geom.placement
    return verts[tris] @ m.rotation.T + m.translation


def surface_points(corners: np.ndarray, spacing: float) -> tuple[np.ndarray, float]:
    """Corners of a regular subdivision of every triangle of corners (T, 3, 3) into sub-triangles whose
    longest edge is at most `spacing`, and `reach`: every point of every triangle lies within `reach`
    of one of them. (Each point of a triangle with longest edge e is within e / sqrt(3) of one of its
    corners: the point farthest from all three is the circumcenter when the triangle is acute, and
    the circumradius is then at most e / sqrt(3), the angle opposite e being at least 60 degrees;
    otherwise it lies on a side, within half that side of one of its ends.)"""
    edge = np.linalg.norm(corners - np.roll(corners, 1, axis=1), axis=-1).max(axis=-1)
    splits = np.maximum(1, np.ceil(edge / spacing)).astype(int)
    points = []
    for n in np.unique(splits):
        i, j = np.meshgrid(np.arange(n + 1), np.arange(n + 1), indexing="ij")
        keep = i + j <= n
        weights = np.stack([i[keep], j[keep], n - i[keep] - j[keep]], axis=-1) / n  # barycentric (P, 3)
        points.append((weights @ corners[splits == n]).reshape(-1, 3))
    return np.concatenate(points), float((edge / splits).max() / np.sqrt(3.0))


def covering_spheres(corners: np.ndarray, k: int, rng: np.random.Generator, spacing: float = SAMPLE_SPACING_M,
                     fit_points: int = FIT_POINTS, kmeans_steps: int = 20,
                     minimax_steps: int = 60) -> tuple[np.ndarray, np.ndarray]:
    """At most k spheres (centers (k, 3), radii (k,)) whose union contains every triangle of corners
    (T, 3, 3). The centers are fitted on surface points (`surface_points`): k-means, then steps of
    each center towards its cluster's farthest point (which lower the largest radius); each radius
    reaches the farthest surface point nearest its center, plus the points' `reach`, so every point
    of every triangle lies in the sphere of its nearest surface point."""
    points, reach = surface_points(corners, spacing)
    fit = points[rng.choice(len(points), size=min(fit_points, len(points)), replace=False)]
    k = min(k, len(fit))
    centers = fit[rng.choice(len(fit), size=k, replace=False)]

    def nearest(p: np.ndarray) -> np.ndarray:
        return np.argmin(((p[:, None] - centers[None]) ** 2).sum(-1), axis=1)

    for _ in range(kmeans_steps):
        assign = nearest(fit)
        centers = np.array([fit[assign == j].mean(0) if np.any(assign == j) else centers[j] for j in range(k)])
    for step in range(minimax_steps):  # towards the minimax centers (Badoiu-Clarkson steps)
        assign = nearest(fit)
        for j in range(k):
            cluster = fit[assign == j]
            if len(cluster):
                far = cluster[np.argmax(((cluster - centers[j]) ** 2).sum(-1))]
                centers[j] = centers[j] + (far - centers[j]) / (step + 2)
    assign = nearest(points)
    used = [j for j in range(k) if np.any(assign == j)]
    radii = np.array([np.linalg.norm(points[assign == j] - centers[j], axis=-1).max() for j in used])
    return centers[used], radii + reach + RADIUS_PAD_M


@functools.lru_cache(maxsize=1)
def sphere_model() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(joint index 1..7 per sphere, centers in that joint's frame, radii): SPHERES_PER_LINK spheres
    per link (every collision geometry of the link together), the base link left out (SPEC 3)."""
    panda = load_panda()
    rng = np.random.default_rng(0)
    by_link: dict[str, list[np.ndarray]] = {}
    parent: dict[str, int] = {}
    for geom in panda.collision_model.geometryObjects:
        if geom.name.startswith(BASE_LINK_PREFIX):
            continue
        link = geom.name.rsplit("_", 1)[0]
        by_link.setdefault(link, []).append(geometry_triangles(geom))
        parent[link] = geom.parentJoint
    joints, centers, radii = [], [], []
    for link, chunks in by_link.items():
        c, r = covering_spheres(np.concatenate(chunks), SPHERES_PER_LINK.get(link, 2), rng)
        joints += [parent[link]] * len(r)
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
        self._joints_used = sorted(set((joints - 1).tolist()))  # grouped by joint for `sphere_points`
        grouped = np.concatenate([np.flatnonzero(joints - 1 == j) for j in self._joints_used])
        self._centers_of = {j: self.sphere_center[torch.tensor(np.flatnonzero(joints - 1 == j))]
                            for j in self._joints_used}
        self._sphere_order = torch.tensor(np.argsort(grouped))  # back to the model's order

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
        return self.sphere_points(*self.joint_frames(q))

    def sphere_points(self, rots: torch.Tensor, origins: torch.Tensor) -> torch.Tensor:
        """World centers (..., S, 3) of the spheres, from the joint frames (`joint_frames`): each joint's
        spheres in one product with its rotation."""
        parts = [origins[..., j:j + 1, :] + self._centers_of[j] @ rots[..., j, :, :].transpose(-1, -2)
                 for j in self._joints_used]
        return torch.cat(parts, dim=-2)[..., self._sphere_order, :]


def boxes_tensor(obstacles: list[Box], dtype=torch.float32) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    centers = torch.tensor([b.center for b in obstacles], dtype=dtype)
    halves = torch.tensor([b.half_extents for b in obstacles], dtype=dtype)
    rots = torch.tensor(np.array([b.placement().rotation for b in obstacles]), dtype=dtype)
    return centers, halves, rots


def _within_reach(panda_t: TorchPanda, flat: torch.Tensor, boxes, margin: float) -> torch.Tensor:
    """(P, K) mask of the sphere centers flat (P, 3) (the model's spheres, in order, repeated) whose
    sphere comes within `margin` of box k's bounding sphere: the other pairs add exactly 0 to the cost
    and its gradient."""
    centers, halves, _ = boxes
    radius = panda_t.sphere_radius.repeat(flat.shape[0] // len(panda_t.sphere_radius))
    return torch.cdist(flat, centers) - halves.norm(dim=-1) - radius.unsqueeze(-1) < margin


FEW_BOXES = 32  # up to this many boxes near the spheres' bounds, `collision_cost_and_grad` tests every
# sphere against each: on 16 paths x 32 states of the shelf, cage and clutter families, 0.75-0.86x the time of
# testing each (sphere, box) pair's bounding spheres first; on 300 small boxes around the arm, that test
# first is 1.6-2.7x faster


def _boxes_near(panda_t: TorchPanda, flat: torch.Tensor, boxes, margin: float) -> torch.Tensor:
    """Indices of the boxes whose bounding sphere comes within `margin` of the axis-aligned bounds of
    the sphere centers flat (P, 3) grown by the largest sphere radius: the others add exactly 0."""
    centers, halves, _ = boxes
    grow = float(panda_t.sphere_radius.max()) + margin
    lo, hi = flat.amin(dim=0) - grow, flat.amax(dim=0) + grow
    gap = torch.linalg.norm(torch.clamp(lo - centers, min=0.0) + torch.clamp(centers - hi, min=0.0), dim=-1)
    return torch.nonzero(gap <= halves.norm(dim=-1)).flatten()


def _box_frames(centers: torch.Tensor, rots: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """(3, 3K) and (3K,) such that p @ frames - offsets = [R_k^T (p - c_k)]_k, every box in one product."""
    k = len(centers)
    frames = rots.permute(1, 0, 2).reshape(3, 3 * k)  # column block k: R_k, so p @ frames = [R_k^T p]_k
    offsets = torch.einsum("kj,kji->ki", centers, rots).reshape(3 * k)  # R_k^T c_k
    return frames, offsets


@torch.no_grad()
def collision_cost_and_grad(panda_t: TorchPanda, q: torch.Tensor, boxes,
                            margin: float = 0.02) -> tuple[torch.Tensor, torch.Tensor]:
    """`collision_cost` of q (B, N, 7) -> (B,) and its gradient with respect to q (B, N, 7), in closed
    form rather than by autograd (the avoidance's and the guidance's hot loop). The signed distances
    of the spheres that some box's bounding sphere comes near, to those boxes, come from one matrix
    product, as in `collision_cost`; the gradient is then formed for the (sphere, box) pairs that
    penetrate only (few: most of a path is clear). The cost's gradient at a sphere center p_s is f_s = sum_k -2 pen_sk grad sd_k(p_s); a
    revolute joint i with world axis z_i at o_i moves every sphere beyond it at z_i x (p_s - o_i), so
    dcost/dq_i = z_i . (sum p_s x f_s - o_i x sum f_s), the sums over the spheres of joints i..7 (a
    reverse cumulative sum over the joints)."""
    rots_j, origins = panda_t.joint_frames(q)  # (B, N, 7, 3, 3), (B, N, 7, 3)
    pts = panda_t.sphere_points(rots_j, origins)  # (B, N, S, 3)
    centers, halves, rots = boxes
    flat = pts.reshape(-1, 3)
    reach = panda_t.sphere_radius.repeat(flat.shape[0] // len(panda_t.sphere_radius)) + margin
    near_box = _boxes_near(panda_t, flat, boxes, margin)
    if len(near_box) > FEW_BOXES:  # many boxes: only the (sphere, box) rectangle that some pair may reach
        maybe = _within_reach(panda_t, flat, tuple(b[near_box] for b in boxes), margin)
        near_box, near_pt = near_box[maybe.any(dim=0)], torch.nonzero(maybe.any(dim=1)).flatten()
    else:  # few: every sphere against them (the per-sphere test would cost more than it saves)
        near_pt = torch.arange(flat.shape[0])
    centers, halves, rots = centers[near_box], halves[near_box], rots[near_box]
    k = len(centers)
    frames, offsets = _box_frames(centers, rots)
    # component-major (K', 3, P'): R_k^T (p - c_k), so that every operation below runs over contiguous rows
    local = (frames.T @ flat[near_pt].T - offsets.unsqueeze(-1)).view(k, 3, -1)
    d = local.abs() - halves.unsqueeze(-1)
    out = torch.clamp(d, min=0.0)
    outside = (out[:, 0] * out[:, 0] + out[:, 1] * out[:, 1] + out[:, 2] * out[:, 2]).sqrt()  # (K', P')
    inside = torch.clamp(torch.maximum(torch.maximum(d[:, 0], d[:, 1]), d[:, 2]), max=0.0)
    pen = torch.relu(reach[near_pt] - outside - inside)  # (K', P')
    per_point = torch.zeros(flat.shape[0], dtype=q.dtype).index_add_(0, near_pt, (pen * pen).sum(0))
    cost = per_point.reshape(pts.shape[:-1]).sum(dim=(-1, -2))
    ik, jp = torch.nonzero(pen, as_tuple=True)  # the penetrating pairs: the only ones with a gradient
    local_c, d_c, out_c, outside_c = local[ik, :, jp], d[ik, :, jp], out[ik, :, jp], outside[ik, jp]
    ip = near_pt[jp]
    # grad of the signed distance in the box's frame: outside, the unit vector from the box to the
    # point; inside, the outward normal of the nearest face
    g_local = torch.where((outside_c > 0).unsqueeze(-1), out_c / outside_c.clamp(min=1e-12).unsqueeze(-1),
                          torch.nn.functional.one_hot(d_c.argmax(dim=-1), 3).to(q.dtype)) * torch.sign(local_c)
    g_world = (rots.index_select(0, ik) * g_local.unsqueeze(-2)).sum(-1)  # R_k g_local
    f = torch.zeros_like(flat).index_add_(0, ip, -2.0 * pen[ik, jp].unsqueeze(-1) * g_world).reshape(pts.shape)
    joint = panda_t.sphere_joint
    torque = torch.linalg.cross(pts, f, dim=-1)
    per_joint_f = torch.zeros(*f.shape[:-2], 7, 3, dtype=q.dtype).index_add_(-2, joint, f)
    per_joint_m = torch.zeros_like(per_joint_f).index_add_(-2, joint, torque)
    f_beyond = per_joint_f.flip(-2).cumsum(-2).flip(-2)  # spheres of joints i..7
    m_beyond = per_joint_m.flip(-2).cumsum(-2).flip(-2)
    axes = rots_j[..., :, 2]  # (B, N, 7, 3): joint i's axis (its frame's z) in the world
    grad = (axes * (m_beyond - torch.linalg.cross(origins, f_beyond, dim=-1))).sum(-1)
    return cost, grad


def collision_cost(panda_t: TorchPanda, q: torch.Tensor, boxes, margin: float = 0.02) -> torch.Tensor:
    """Sum over spheres and boxes of relu(radius + margin - signed distance)^2, per leading batch
    element of q (B, N, 7) -> (B,). Every sphere center goes into every box's frame in one matrix
    product (the boxes' rotations side by side), not one small product per pair; boxes that no sphere
    comes near (by the boxes' bounding spheres) are left out first, which changes nothing."""
    pts = panda_t.spheres(q)  # (B, N, S, 3)
    centers, halves, rots = boxes
    with torch.no_grad():  # boxes whose bounding sphere no sphere comes within margin of add exactly 0
        near = torch.nonzero(_within_reach(panda_t, pts.reshape(-1, 3), boxes, margin).any(dim=0)).flatten()
    if len(near) < len(centers):
        centers, halves, rots = centers[near], halves[near], rots[near]
    k = len(centers)
    frames, offsets = _box_frames(centers, rots)
    local = (pts @ frames - offsets).unflatten(-1, (k, 3))  # (B, N, S, K, 3): R_k^T (p - c_k)
    d = local.abs() - halves
    outside = torch.linalg.norm(torch.clamp(d, min=0.0), dim=-1)
    inside = torch.clamp(d.max(dim=-1).values, max=0.0)
    sd = outside + inside
    pen = torch.relu(panda_t.sphere_radius.unsqueeze(-1) + margin - sd)
    return (pen**2).sum(dim=(-1, -2, -3))
