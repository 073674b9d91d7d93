"""How far the robot stays from the obstacles: exact distances, and the clearance a planner promises.

Distances are coal's, on the CollisionScene's geometry (the Panda's collision meshes and the boxes, the
base link excluded as in SPEC 3), at the densified configurations of a path (samples plus the SPEC 6.7
interpolations, at most 0.05 rad apart in max-norm). Exact distances are only taken where a bound says
they can matter: each robot geometry is covered by a few spheres, which give a lower bound on its
distance to each box at every configuration (vectorized over the path); pairs (configuration, robot
geometry, box) are evaluated in order of that bound, the convex hull's distance first and the mesh's
only when the hull's is below what is being decided, and every exact distance bounds the same pair at
the other configurations (less how far the geometry moves between them).

The clearance promise (`ClearanceFloor`): a planner given a clearance M returns only paths that keep
at least M from every box, except from a box that an endpoint of the path is itself closer to than M:
from that box the path comes no closer than the nearer endpoint does. Validity stays SPEC section 6;
the promise is the planners' own, and `pipeline.planners.base.run_task` holds every planner to it.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import coal
import numpy as np
import pinocchio as pin

from pipeline.core.robot import load_panda
from pipeline.core.scene import BASE_LINK_PREFIX, Box, densify
from pipeline.core.spheres import covering_spheres, geometry_triangles

DEFAULT_CLEARANCE_M = 0.002  # the clearance every planner keeps unless told otherwise (`--clearance`)
ROUNDING_M = 1e-9  # distances this close to a floor count as on it (the same pair computed in two batches)


PROPAGATION_SLACK_M = 1e-7  # rounding of the motion bound (squared-norm differences), taken off the bound
SPHERES_PER_GEOMETRY = 4  # covering spheres per robot geometry (`core.spheres.covering_spheres`)


def _convex_hull(geometry):
    """The convex hull of a mesh (coal Convex, by qhull), or the shape itself when it is convex."""
    if not (hasattr(geometry, "num_tris") and geometry.num_tris > 0):
        return geometry
    verts = coal.StdVec_Vec3s()
    verts.extend(np.array(geometry.vertices(), dtype=float))
    return coal.Convex.convexHull(verts, False, "Qt")


class ClearanceModel:
    """The robot geometries that SPEC 3 checks against obstacles (the Panda's collision model without
    the base link), each covered by a few spheres in its joint's frame (a lower bound on its distance
    to a box), and batched forward kinematics of the revolute-z arm joints."""

    def __init__(self, panda=None):
        self.pin = pin
        self.panda = panda or load_panda()
        model = self.panda.model
        geoms = self.panda.collision_model.geometryObjects
        self.ids = [i for i, g in enumerate(geoms) if not g.name.startswith(BASE_LINK_PREFIX)]
        self.shapes = [geoms[i].geometry for i in self.ids]
        self.hulls = [_convex_hull(geoms[i].geometry) for i in self.ids]  # contain the meshes: a lower bound
        self.parent = np.array([geoms[i].parentJoint for i in self.ids])
        self.local = [geoms[i].placement for i in self.ids]
        rng = np.random.default_rng(0)
        centers, radii, owner = [], [], []
        for g, i in enumerate(self.ids):
            c, r = covering_spheres(geometry_triangles(geoms[i]), SPHERES_PER_GEOMETRY, rng)
            centers.append(c)
            radii.append(r)
            owner += [g] * len(r)
        self.sphere_center = np.vstack(centers)  # (S, 3) in the parent joint's frame
        self.sphere_radius = np.concatenate(radii)  # (S,)
        self.sphere_geometry = np.array(owner)  # (S,) index into self.ids
        self.sphere_joint = self.parent[self.sphere_geometry]
        self.sphere_start = np.searchsorted(self.sphere_geometry, np.arange(len(self.ids)))  # first sphere of each
        # farthest point of each geometry from its joint's origin (m): how far it moves when the joint turns
        self.reach = np.maximum.reduceat(np.linalg.norm(self.sphere_center, axis=1) + self.sphere_radius,
                                         self.sphere_start)
        self.revolute_z = all(model.joints[j].shortname() == "JointModelRZ" for j in range(1, model.njoints))
        self.joint_rot = np.array([model.jointPlacements[j].rotation for j in range(model.njoints)])
        self.joint_trans = np.array([model.jointPlacements[j].translation for j in range(model.njoints)])
        self.joint_parent = np.array(model.parents)
        self.data = model.createData()

    def joint_frames(self, qs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """World rotations (M, J, 3, 3) and translations (M, J, 3) of every joint (the universe first) at
        configurations qs (M, 7): batched over M for a chain of revolute-z joints, else pinocchio's
        forward kinematics configuration by configuration."""
        model = self.panda.model
        qs = np.atleast_2d(np.asarray(qs, dtype=float))
        nj, m = model.njoints, len(qs)
        rot = np.empty((m, nj, 3, 3))
        trans = np.empty((m, nj, 3))
        if not self.revolute_z:
            for i, q in enumerate(qs):
                self.pin.forwardKinematics(model, self.data, q)
                for j in range(nj):
                    rot[i, j] = self.data.oMi[j].rotation
                    trans[i, j] = self.data.oMi[j].translation
            return rot, trans
        rot[:, 0], trans[:, 0] = np.eye(3), 0.0
        c, s = np.cos(qs), np.sin(qs)
        rz = np.zeros((m, qs.shape[1], 3, 3))
        rz[..., 0, 0], rz[..., 0, 1], rz[..., 1, 0], rz[..., 1, 1], rz[..., 2, 2] = c, -s, s, c, 1.0
        for j in range(1, nj):
            pr, pt = rot[:, self.joint_parent[j]], trans[:, self.joint_parent[j]]
            trans[:, j] = pt + pr @ self.joint_trans[j]
            rot[:, j] = pr @ self.joint_rot[j] @ rz[:, model.joints[j].idx_q]
        return rot, trans


@functools.lru_cache(maxsize=1)
def clearance_model() -> ClearanceModel:
    return ClearanceModel()


@functools.lru_cache(maxsize=32)
def _box_arrays(obstacles: tuple[Box, ...]):
    placements = [b.placement() for b in obstacles]
    shapes = [coal.Box(*(2.0 * np.asarray(b.half_extents, dtype=float))) for b in obstacles]
    rot = np.array([p.rotation for p in placements]).reshape(-1, 3, 3)
    center = np.array([p.translation for p in placements]).reshape(-1, 3)
    half = np.array([b.half_extents for b in obstacles], dtype=float).reshape(-1, 3)
    return shapes, placements, rot, center, half

class _PairWalk:
    """Sphere lower bounds of every (configuration, geometry, box) pair of configurations qs (M, 7)
    against `obstacles`, and the exact walk over them (see the module docstring)."""

    def __init__(self, obstacles: list[Box], qs: np.ndarray, model: ClearanceModel):
        self.model = model
        self.shapes, placements, box_rot, box_center, box_half = _box_arrays(tuple(obstacles))
        self.box_tf = [coal.Transform3s(pl.rotation, pl.translation) for pl in placements]
        self.qs = np.atleast_2d(np.asarray(qs, dtype=float))
        self.rot, self.trans = model.joint_frames(self.qs)
        centers = (self.trans[:, model.sphere_joint]
                   + (self.rot[:, model.sphere_joint] @ model.sphere_center[:, :, None])[..., 0])
        rel = centers[:, :, None, :] - box_center[None, None]  # (M, S, K, 3)
        # R^T (p - c) in each box's frame, as row vectors times R
        local = rel[..., 0:1] * box_rot[:, 0] + rel[..., 1:2] * box_rot[:, 1] + rel[..., 2:3] * box_rot[:, 2]
        gap = np.maximum(np.abs(local) - box_half, 0.0)
        outside = np.sqrt(np.einsum("mski,mski->msk", gap, gap))
        sphere_bound = outside - model.sphere_radius[None, :, None]  # (M, S, K)
        # (M, G, K): lower bound on each pair's distance, the nearest of the geometry's spheres (stored in runs)
        self.bound = np.minimum.reduceat(sphere_bound, model.sphere_start, axis=1)
        self.rot_flat = self.rot.reshape(len(self.qs), -1, 9)
        self.origin_sq = (self.trans**2).sum(axis=-1)
        self.request, self.result = coal.DistanceRequest(), coal.DistanceResult()

    def run(self, best: np.ndarray, per_box: bool, stop_below: np.ndarray | None = None) -> np.ndarray:
        """Lower `best` ((K,) per box, or (1,) for all boxes together) to the exact minimum wherever it is
        below it, and return it. With `stop_below` (K,), stop at the first exact distance below it."""
        model, bound = self.model, self.bound
        _, n_geom, n_box = bound.shape
        slot = np.arange(n_box) if per_box else np.zeros(n_box, dtype=int)
        flat = bound.reshape(-1)  # a view: the propagation below raises it
        # best only decreases: a pair bounded at or above its box's best never matters again
        (order,) = np.nonzero(flat < best[slot[np.arange(flat.size) % n_box]])
        order = order[np.argsort(flat[order], kind="stable")]
        while order.size:
            idx = int(order[0])
            m, rest = divmod(idx, n_geom * n_box)
            g, k = divmod(rest, n_box)
            j = model.parent[g]
            oMg = pin.SE3(self.rot[m, j], self.trans[m, j]) * model.local[g]
            tf = coal.Transform3s(oMg.rotation, oMg.translation)
            self.result.clear()  # the convex hull first: GJK on it is cheaper than the mesh's BVH, never farther
            d = float(coal.distance(model.hulls[g], tf, self.shapes[k], self.box_tf[k], self.request, self.result))
            d -= self.request.gjk_tolerance
            if d < best[slot[k]]:
                self.result.clear()
                d = float(coal.distance(model.shapes[g], tf, self.shapes[k], self.box_tf[k], self.request, self.result))
                best[slot[k]] = min(best[slot[k]], d)
                if stop_below is not None and d < stop_below[k]:
                    return best
            # every point of geometry g lies within reach[g] of joint j's origin: between configurations it
            # moves at most |o' - o| + |R' - R| reach, with |R' - R| (spectral) = sqrt(3 - trace(R^T R'))
            turn = np.sqrt(np.maximum(3.0 - self.rot_flat[:, j] @ self.rot_flat[m, j], 0.0))
            shift = np.sqrt(np.maximum(self.origin_sq[:, j] + self.origin_sq[m, j]
                                       - 2.0 * (self.trans[:, j] @ self.trans[m, j]), 0.0))
            np.maximum(bound[:, g, k], d - shift - turn * model.reach[g] - PROPAGATION_SLACK_M, out=bound[:, g, k])
            bound[m, g, k] = max(bound[m, g, k], d)  # this pair is decided: exact (or its hull's bound)
            order = order[1:]
            order = order[flat[order] < best[slot[order % n_box]]]  # the pairs still undecided
        return best


def min_clearance(obstacles: list[Box], q: np.ndarray, model: ClearanceModel | None = None) -> float:
    """Smallest distance (m) from the robot to any box along the densified path q (N, 7); inf without
    obstacles (negative or zero where they touch)."""
    if not obstacles:
        return float("inf")
    walk = _PairWalk(obstacles, densify(np.asarray(q, dtype=float)), model or clearance_model())
    return float(walk.run(np.array([np.inf]), per_box=False)[0])


def endpoint_clearances(obstacles, start, goal, cap_m: float, model: ClearanceModel | None = None) -> np.ndarray:
    """`box_clearances` of a task's two endpoints. With the default model, remembered for the last 64
    (boxes, endpoints, cap), read-only: every candidate of a plan asks the same, and in a scene of many
    boxes each costs tens of ms."""
    ends = np.vstack([np.asarray(start, dtype=float), np.asarray(goal, dtype=float)])
    if model is not None:
        return box_clearances(list(obstacles), ends, cap_m, model)
    return _endpoint_clearances(tuple(obstacles), ends.tobytes(), float(cap_m))


@functools.lru_cache(maxsize=64)
def _endpoint_clearances(obstacles: tuple[Box, ...], ends: bytes, cap_m: float) -> np.ndarray:
    out = box_clearances(list(obstacles), np.frombuffer(ends, dtype=float).reshape(2, 7), cap_m)
    out.setflags(write=False)
    return out


def box_clearances(obstacles: list[Box], qs: np.ndarray, cap_m: float = np.inf,
                   model: ClearanceModel | None = None) -> np.ndarray:
    """(K,) smallest distance from the robot to each box over the configurations qs (M, 7) (not
    densified here), each capped at `cap_m` (distances beyond it are not computed)."""
    if not obstacles:
        return np.empty(0)
    walk = _PairWalk(obstacles, qs, model or clearance_model())
    return walk.run(np.full(len(obstacles), float(cap_m)), per_box=True)


@dataclass(frozen=True)
class ClearanceCheck:
    """Whether a path keeps its floors; where not, the box, a distance below its floor that the path
    reaches (the check stops at the first one) and the floor."""

    kept: bool
    box: int = -1
    distance_m: float = float("nan")
    floor_m: float = float("nan")

    def reason(self) -> str:
        return "" if self.kept else (f"clearance: {self.distance_m * 1e3:.3f} mm from obstacle {self.box}, "
                                     f"{self.floor_m * 1e3:.3f} mm promised")


@dataclass(frozen=True)
class ClearanceFloor:
    """The clearance promise of one path's endpoints: `floors[k]` = min(M, the distance of the start, the
    distance of the goal to box k), the least a path between them may come to box k."""

    obstacles: tuple[Box, ...]
    clearance_m: float
    floors: np.ndarray  # (K,)

    @classmethod
    def of(cls, obstacles, start, goal, clearance_m: float = DEFAULT_CLEARANCE_M,
           model: ClearanceModel | None = None) -> "ClearanceFloor":
        if not clearance_m >= 0:
            raise ValueError(f"clearance must be >= 0 m, got {clearance_m}")
        obstacles = tuple(obstacles)
        floors = (endpoint_clearances(obstacles, start, goal, clearance_m, model) if clearance_m > 0
                  else np.zeros(len(obstacles)))
        return cls(obstacles, float(clearance_m), np.maximum(floors, 0.0))

    @classmethod
    def of_path(cls, obstacles, q: np.ndarray, clearance_m: float = DEFAULT_CLEARANCE_M,
                model: ClearanceModel | None = None) -> "ClearanceFloor":
        """The floors of a path's own endpoints (within SPEC 6.2's 1e-3 rad of the task's)."""
        q = np.asarray(q, dtype=float)
        return cls.of(obstacles, q[0], q[-1], clearance_m, model)

    def check(self, q: np.ndarray, model: ClearanceModel | None = None) -> ClearanceCheck:
        """Whether the densified path q (N, 7) keeps every floor (to `ROUNDING_M`)."""
        if not self.obstacles or self.clearance_m <= 0:
            return ClearanceCheck(True)
        walk = _PairWalk(list(self.obstacles), densify(np.asarray(q, dtype=float)), model or clearance_model())
        stop = self.floors - ROUNDING_M
        best = walk.run(self.floors.copy(), per_box=True, stop_below=stop)
        below = np.flatnonzero(best < stop)
        if not len(below):
            return ClearanceCheck(True)
        k = int(below[np.argmin(best[below] - self.floors[below])])
        return ClearanceCheck(False, k, float(best[k]), float(self.floors[k]))


def keeps_clearance(obstacles, q: np.ndarray, clearance_m: float = DEFAULT_CLEARANCE_M) -> ClearanceCheck:
    """The promise checked on a path q (N, 7): its floors from its own endpoints, then the whole path."""
    if not obstacles or clearance_m <= 0:
        return ClearanceCheck(True)
    return ClearanceFloor.of_path(obstacles, q, clearance_m).check(q)


def planning_inflation(obstacles, start, goal, margin_m: float) -> np.ndarray:
    """(K,) how much to inflate each box for planning: `margin_m`, less for a box that an endpoint is
    close to: 0.99 of its distance / sqrt(3) there (a box grown by e lies within e sqrt(3) of the box,
    so the endpoints stay free of every inflated box)."""
    if not obstacles or margin_m <= 0:
        return np.zeros(len(obstacles))
    reach = np.sqrt(3.0) * margin_m
    dist = endpoint_clearances(obstacles, start, goal, reach)
    return np.where(dist >= reach, margin_m, np.maximum(0.0, 0.99 * dist / np.sqrt(3.0)))


def inflated_obstacles(obstacles, start, goal, margin_m: float) -> list[Box]:
    """The boxes grown by `planning_inflation`: what a planner plans against to keep its clearance."""
    grow = planning_inflation(obstacles, start, goal, margin_m)
    return [b.inflated(float(e)) for b, e in zip(obstacles, grow)]
