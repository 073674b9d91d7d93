"""The sphere model of the arm (pipeline.core.spheres: the diffusion guidance's and the avoidance's
collision cost) is conservative against the exact coal check: it contains every link's surface, it
overlaps every box that the exact check finds touching the arm, and its distance to a box is never
more than coal's. Self-collision is not the sphere model's job: configurations are drawn free of it."""

from __future__ import annotations

import coal
import numpy as np
import pinocchio as pin
import pytest
import torch

from pipeline.core.robot import load_panda
from pipeline.core.scene import BASE_LINK_PREFIX, Box, CollisionScene
from pipeline.core.spheres import (FEW_BOXES, SPHERES_PER_LINK, TorchPanda, boxes_tensor, collision_cost,
                                   collision_cost_and_grad, sphere_model)


def random_boxes(rng: np.random.Generator, n: int, half_extents=(0.02, 0.12)) -> list[Box]:
    """n boxes of 4 to 24 cm sides (by default), randomly turned, where the arm reaches."""
    boxes = []
    for _ in range(n):
        quat = rng.normal(size=4)
        boxes.append(Box(tuple(rng.uniform([-0.6, -0.6, 0.0], [0.6, 0.6, 1.0])), tuple(rng.uniform(*half_extents, 3)),
                         tuple(quat / np.linalg.norm(quat))))
    return boxes


def self_free_configurations(rng: np.random.Generator, n: int) -> np.ndarray:
    """Up to n configurations uniform in the joint limits, those in self-collision (empty scene) left out."""
    model = load_panda().model
    qs = rng.uniform(model.lowerPositionLimit, model.upperPositionLimit, size=(n, 7))
    return qs[~CollisionScene([]).in_collision_batch_exhaustive(qs)]


def _robot_geometries():
    panda = load_panda()
    return panda, [(i, g) for i, g in enumerate(panda.collision_model.geometryObjects)
                   if not g.name.startswith(BASE_LINK_PREFIX)]


def test_every_link_surface_point_lies_in_a_sphere_of_its_joint():
    """Points drawn uniformly on every triangle of every link mesh (coal's own vertices and triangles)
    and on every face of the finger boxes, in the joint frame: each lies inside one of that joint's
    spheres. Vertices alone are not enough: a mesh's long triangles pass outside spheres fitted to
    the vertices."""
    rng = np.random.default_rng(3)
    joints, centers, radii = sphere_model()
    _, geoms = _robot_geometries()
    links = {g.name.rsplit("_", 1)[0] for _, g in geoms}
    for link in links:  # the per-link sphere counts stay as configured
        parent = next(g.parentJoint for _, g in geoms if g.name.startswith(link + "_"))
        assert np.sum(joints == parent) >= SPHERES_PER_LINK[link]
    worst = -np.inf
    for _, g in geoms:
        shape = g.geometry
        if isinstance(shape, coal.Box):  # points on the six faces: one coordinate at +-half
            h = np.asarray(shape.halfSide)
            local = rng.uniform(-h, h, size=(3000, 3))
            axis = rng.integers(0, 3, size=len(local))
            local[np.arange(len(local)), axis] = h[axis] * rng.choice([-1.0, 1.0], size=len(local))
        else:
            verts = np.array(shape.vertices())
            tris = np.array([[t[0], t[1], t[2]] for t in map(shape.tri_indices, range(shape.num_tris))])
            w = rng.dirichlet(np.ones(3), size=(len(tris), 30))  # (T, 30, 3) barycentric
            local = np.einsum("tpk,tkd->tpd", w, verts[tris]).reshape(-1, 3)
        pts = local @ g.placement.rotation.T + g.placement.translation  # in the parent joint's frame
        mine = joints == g.parentJoint
        gap = np.linalg.norm(pts[:, None] - centers[mine][None], axis=-1) - radii[mine]
        worst = max(worst, gap.min(axis=1).max())
    assert worst <= 0.0, f"a surface point lies {worst * 1000:.2f} mm outside every sphere of its joint"


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_no_box_the_exact_check_finds_is_missed_at_margin_zero(dtype):
    """4 seeded scenes of 4 random boxes, 1,200 random configurations each (those free of
    self-collision): every
    configuration the exact check (coal, every pair) finds colliding has a positive sphere
    penetration cost at margin 0, in the planners' float32 as in float64."""
    rng = np.random.default_rng(11)
    panda_t = TorchPanda(dtype)
    colliding, missed = 0, 0
    for _ in range(4):
        boxes = random_boxes(rng, 4)
        qs = self_free_configurations(rng, 1200)
        hit = CollisionScene(boxes).in_collision_batch_exhaustive(qs)
        cost = collision_cost(panda_t, torch.tensor(qs[:, None, :], dtype=dtype), boxes_tensor(boxes, dtype), 0.0)
        colliding += int(hit.sum())
        missed += int((hit & (cost.numpy() <= 0.0)).sum())
    assert colliding > 1000  # the scenes do put boxes in the arm's way
    assert missed == 0, f"{missed} of {colliding} colliding configurations have zero sphere cost"


def _box_signed_distance(points: np.ndarray, box: Box) -> np.ndarray:
    """Signed distance of points (..., 3) to a solid oriented box (negative inside)."""
    m = box.placement()
    local = (points - m.translation) @ m.rotation
    d = np.abs(local) - np.asarray(box.half_extents)
    return np.linalg.norm(np.maximum(d, 0.0), axis=-1) + np.minimum(d.max(axis=-1), 0.0)


def test_sphere_distance_is_a_lower_bound_of_the_exact_distance():
    """For 150 random configurations and 4 boxes, per joint: the smallest sphere distance (center to
    box minus radius) of the joint's spheres is at most coal's distance from the joint's geometries
    to the box (pinocchio computeDistances), wherever coal finds them apart."""
    rng = np.random.default_rng(5)
    panda, geoms = _robot_geometries()
    boxes = random_boxes(rng, 4)
    geom_model = panda.collision_model.copy()
    geom_model.removeAllCollisionPairs()
    box_ids = [geom_model.addGeometryObject(pin.GeometryObject(f"box_{k}", 0, 0, b.placement(),
                                                               coal.Box(*(2.0 * np.asarray(b.half_extents)))))
               for k, b in enumerate(boxes)]
    pairs = [(gi, k) for gi, _ in geoms for k in range(len(boxes))]
    for gi, k in pairs:
        geom_model.addCollisionPair(pin.CollisionPair(gi, box_ids[k]))
    data, geom_data = panda.model.createData(), geom_model.createData()
    owner = np.array([geom_model.geometryObjects[gi].parentJoint for gi, _ in pairs])
    pair_box = np.array([k for _, k in pairs])

    panda_t = TorchPanda(torch.float64)
    qs = self_free_configurations(rng, 150)
    centers = panda_t.spheres(torch.tensor(qs)).numpy()  # (Q, S, 3)
    sphere_joint = panda_t.sphere_joint.numpy() + 1
    radius = panda_t.sphere_radius.numpy()
    compared, slack = 0, np.inf
    for q, c in zip(qs, centers):
        pin.computeDistances(panda.model, data, geom_model, geom_data, q)
        exact = np.array([r.min_distance for r in geom_data.distanceResults])
        for j in np.unique(owner):
            for k, box in enumerate(boxes):
                mine = (owner == j) & (pair_box == k)
                d_exact = exact[mine].min()
                if d_exact <= 0.0:
                    continue
                d_sphere = (_box_signed_distance(c[sphere_joint == j], box) - radius[sphere_joint == j]).min()
                slack = min(slack, d_exact - d_sphere)
                compared += 1
    assert compared > 2000
    assert slack >= 0.0, f"a sphere distance exceeds coal's by {-slack * 1000:.3f} mm"


@pytest.mark.parametrize("n_boxes, half_extents", [(5, (0.02, 0.12)), (FEW_BOXES + 8, (0.005, 0.02))])
def test_closed_form_gradient_equals_autograd_of_the_cost(n_boxes, half_extents):
    """`collision_cost_and_grad` (the avoidance's and the guidance's closed form over the near
    (sphere, box) pairs) gives `collision_cost` and its autograd gradient, in float64, on 6 batches of
    paths through random boxes, few (every sphere tested against them) and more than FEW_BOXES (the
    pairs' bounding spheres tested first): paths in contact and paths clear of every box alike."""
    rng = np.random.default_rng(23)
    panda_t = TorchPanda(torch.float64)
    in_contact = 0
    for _ in range(6):
        boxes = boxes_tensor(random_boxes(rng, n_boxes, half_extents), torch.float64)
        q = torch.tensor(self_free_configurations(rng, 200)[:12 * 2].reshape(12, 2, 7))
        x = q.clone().requires_grad_(True)
        cost = collision_cost(panda_t, x, boxes, 0.03)
        (expected,) = torch.autograd.grad(cost.sum(), x)
        got_cost, got_grad = collision_cost_and_grad(panda_t, q, boxes, 0.03)
        torch.testing.assert_close(got_cost, cost.detach(), rtol=1e-10, atol=1e-12)
        torch.testing.assert_close(got_grad, expected, rtol=1e-9, atol=1e-12)
        in_contact += int((cost > 0).sum())
        assert (got_grad[cost.detach() == 0] == 0).all()  # no contact, no push
    assert 0 < in_contact < 72  # both kinds of path were compared
