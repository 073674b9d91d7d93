"""Motion metrics of SPEC section 5 rows: success, planning time, trajectory duration, joint-space path
length, plan + execute time, clearance and the SPEC 8 execution check, per method and payload; the
paired comparison of two methods over the tasks both solve; the union of all methods' successes; the
static bound (tasks whose endpoints hold the payload at rest).

Key names say which rows a statistic is over: `_all_` over every attempt, `_success_` over the valid
rows only (a failed attempt has no trajectory, so durations, path lengths and clearances exclude it).

Minimum clearance is the smallest distance from the robot to any obstacle along the densified path
(SPEC 6.7 spacing), exact by coal on the CollisionScene's geometry (the Panda's collision meshes and
boxes, the base link excluded as in SPEC 3). Exact distances are only taken where a bound says they
can matter: each robot geometry's bounding sphere gives a lower bound on its distance to each box at
every densified configuration (vectorized over the path), and the pairs are evaluated exactly in
order of that bound until the bound exceeds the smallest distance found.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np

from pipeline.core.scene import BASE_LINK_PREFIX, Box, densify

PERCENTILE = 90  # the tail statistic of planning times
ALL_METHODS = "_all_methods"  # key of the per-payload union and static bound beside the methods


# ------------------------------------------------------------------ per-row quantities

@dataclass(frozen=True)
class RowStats:
    """Vectorized per-row quantities of a list of rows (NaN where a row has no valid trajectory)."""

    task_id: np.ndarray  # (R,) str
    payload_kg: np.ndarray  # (R,)
    success: np.ndarray  # (R,) bool
    plan_time_s: np.ndarray  # (R,)
    duration_s: np.ndarray  # (R,) t[-1]
    path_length_rad: np.ndarray  # (R,) sum over samples of |q_i+1 - q_i| (L2)

    @property
    def plan_execute_s(self) -> np.ndarray:
        return self.plan_time_s + self.duration_s

    @property
    def keys(self) -> list[tuple[str, float]]:
        return list(zip(self.task_id.tolist(), self.payload_kg.tolist()))


def path_length(q: np.ndarray) -> float:
    """Joint-space path length: sum of the L2 norms of consecutive sample differences (rad)."""
    q = np.asarray(q, dtype=float)
    return float(np.linalg.norm(np.diff(q, axis=0), axis=1).sum()) if len(q) > 1 else 0.0


def row_stats(rows: list[dict]) -> RowStats:
    n = len(rows)
    success = np.array([bool(r["success"]) for r in rows], dtype=bool)
    duration = np.full(n, np.nan)
    length = np.full(n, np.nan)
    for i in np.flatnonzero(success):
        r = rows[i]
        duration[i] = float(np.asarray(r["t"])[-1])
        length[i] = path_length(r["q"])
    return RowStats(np.array([r["task_id"] for r in rows], dtype=object),
                    np.array([float(r["payload_kg"]) for r in rows]), success,
                    np.array([float(r["plan_time_s"]) for r in rows]), duration, length)


def _stat(x: np.ndarray, fn) -> float | None:
    x = np.asarray(x, dtype=float)
    x = x[np.isfinite(x)]
    return round(float(fn(x)), 5) if len(x) else None


def _median(x) -> float | None:
    return _stat(x, np.median)


def _p90(x) -> float | None:
    return _stat(x, lambda v: np.percentile(v, PERCENTILE))


def motion_summary(rows: list[dict]) -> dict:
    """Success and motion statistics of one method's rows (one payload, or any subset)."""
    s = row_stats(rows)
    ok = s.success
    n = len(rows)
    return {"tasks": n, "success": int(ok.sum()), "success_rate": round(float(ok.sum()) / n, 4) if n else None,
            "plan_time_all_median_s": _median(s.plan_time_s), "plan_time_all_p90_s": _p90(s.plan_time_s),
            "plan_time_success_median_s": _median(s.plan_time_s[ok]), "plan_time_success_p90_s": _p90(s.plan_time_s[ok]),
            "duration_success_median_s": _median(s.duration_s[ok]),
            "path_length_success_median_rad": _median(s.path_length_rad[ok]),
            "plan_execute_success_median_s": _median(s.plan_execute_s[ok])}


PAIRED_METRICS = ("plan_time_s", "duration_s", "path_length_rad", "plan_execute_s")  # RowStats fields


def paired(rows_a: list[dict], rows_b: list[dict]) -> dict:
    """Methods A and B over the (task, payload) pairs that both solve: the count, each metric's median
    for A and for B, and the ratio of medians A / B."""
    sa, sb = row_stats(rows_a), row_stats(rows_b)
    index_b = {k: i for i, k in enumerate(sb.keys) if sb.success[i]}
    ia, ib = [], []
    for i, k in enumerate(sa.keys):
        if sa.success[i] and k in index_b:
            ia.append(i)
            ib.append(index_b[k])
    ia, ib = np.array(ia, dtype=int), np.array(ib, dtype=int)
    out: dict = {"both_solved": int(len(ia))}
    for name in PAIRED_METRICS:
        va, vb = getattr(sa, name)[ia], getattr(sb, name)[ib]
        ma, mb = _median(va), _median(vb)
        out[f"{name}_median_a"] = ma
        out[f"{name}_median_b"] = mb
        out[f"{name}_median_ratio"] = round(ma / mb, 5) if ma is not None and mb else None
    return out


def union_success(rows_by_method: dict[str, list[dict]]) -> dict[float, set]:
    """Per payload, the task ids that at least one method solves."""
    union: dict[float, set] = {}
    for rows in rows_by_method.values():
        for r in rows:
            solved = union.setdefault(float(r["payload_kg"]), set())
            if r["success"]:
                solved.add(r["task_id"])
    return union


def static_bound(tasks, payload_kg: float | None = None) -> list[str]:
    """Ids of the tasks whose start and goal both hold the payload at rest (SPEC section 2 at zero
    velocity): `static_capacity` of the pair >= the payload (the task's own, or `payload_kg`)."""
    from pipeline.core.dynamics import static_capacity

    dyn = _dynamics()
    return [t.id for t in tasks
            if static_capacity(np.vstack([t.start, t.goal]), dyn) >= (t.payload_kg if payload_kg is None else payload_kg)]


@functools.lru_cache(maxsize=1)
def _dynamics():
    from pipeline.core.dynamics import PayloadDynamics

    return PayloadDynamics()


# ------------------------------------------------------------------ SPEC 8 (pipeline.core.execution)

def _execution_module():
    try:
        from pipeline.core import execution
    except ImportError:
        return None
    return execution if hasattr(execution, "check_executable") else None


def execution_rows(rows: list[dict], tasks: dict) -> list | None:
    """SPEC 8 verdict of each valid row by `pipeline.core.execution.check_executable` (None for failed
    rows), at the row's payload; None where that module is missing."""
    execution = _execution_module()
    if execution is None:
        return None
    return [execution.check_executable(tasks[r["task_id"]].with_payload(r["payload_kg"]), r["t"], r["q"], r["qd"],
                                       r["qdd"]) if r["success"] else None for r in rows]


def execution_summary(verdicts: list, index=None) -> dict:
    """Executable count and rate over the valid rows among `verdicts[index]`, and the largest and the
    median torque-rate ratio (against libfranka's 1000 Nm/s, SPEC 8: reported, not required)."""
    chosen = [verdicts[i] for i in (range(len(verdicts)) if index is None else index)]
    valid = [v for v in chosen if v is not None]
    rates = np.array([v.torque_rate_ratio for v in valid], dtype=float)
    n_exec = int(sum(bool(v.executable) for v in valid))
    return {"executable_of_valid": n_exec,
            "executable_rate_of_valid": round(n_exec / len(valid), 4) if valid else None,
            "torque_rate_ratio_success_max": _stat(rates, np.max),
            "torque_rate_ratio_success_median": _median(rates)}


# ------------------------------------------------------------------ clearance

PROPAGATION_SLACK_M = 1e-7  # rounding of the motion bound (squared-norm differences), taken off the bound
SPHERES_PER_GEOMETRY = 4  # bounding spheres per collision mesh (triangle clusters); boxes get one


def _convex_hull(geometry):
    """The convex hull of a mesh (coal Convex, by qhull), or the shape itself when it is convex."""
    import coal

    if not (hasattr(geometry, "num_tris") and geometry.num_tris > 0):
        return geometry
    verts = coal.StdVec_Vec3s()
    verts.extend(np.array(geometry.vertices(), dtype=float))
    return coal.Convex.convexHull(verts, False, "Qt")


def _covering_spheres(geometry, placement, k: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Spheres (centers in the joint frame, radii) whose union contains the geometry: a mesh's triangles
    are clustered by centroid (k-means) and each sphere contains every corner of its triangles (a
    sphere containing a triangle's corners contains the triangle); a box gets the sphere of its corners."""
    pad = 1e-9  # m, against rounding: the bound must never exceed the exact distance
    if not (hasattr(geometry, "num_tris") and geometry.num_tris > 0):  # coal.Box: the hull of its corners
        h = np.asarray(geometry.halfSide, dtype=float)
        return placement.translation[None].copy(), np.array([np.linalg.norm(h) + pad])
    verts = np.array(geometry.vertices(), dtype=float) @ placement.rotation.T + placement.translation
    tris = np.array([[t[0], t[1], t[2]] for t in map(geometry.tri_indices, range(geometry.num_tris))], dtype=int)
    corners = verts[tris]  # (T, 3, 3)
    centroid = corners.mean(axis=1)
    k = min(k, len(tris))
    centers = centroid[rng.choice(len(tris), size=k, replace=False)]
    for _ in range(20):
        assign = np.argmin(((centroid[:, None] - centers[None]) ** 2).sum(-1), axis=1)
        centers = np.array([centroid[assign == j].mean(0) if np.any(assign == j) else centers[j] for j in range(k)])
    assign = np.argmin(((centroid[:, None] - centers[None]) ** 2).sum(-1), axis=1)
    used = [j for j in range(k) if np.any(assign == j)]
    radii = np.array([np.linalg.norm(corners[assign == j] - centers[j], axis=-1).max() + pad for j in used])
    return centers[used], radii


class ClearanceModel:
    """The robot geometries that SPEC 3 checks against obstacles (the Panda's collision model without
    the base link), each covered by a few spheres in its joint's frame (a lower bound on its distance
    to a box), and batched forward kinematics of the revolute-z arm joints."""

    def __init__(self, panda=None):
        import pinocchio as pin

        from pipeline.core.robot import load_panda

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
            c, r = _covering_spheres(geoms[i].geometry, geoms[i].placement, SPHERES_PER_GEOMETRY, rng)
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
    import coal

    placements = [b.placement() for b in obstacles]
    shapes = [coal.Box(*(2.0 * np.asarray(b.half_extents, dtype=float))) for b in obstacles]
    rot = np.array([p.rotation for p in placements]).reshape(-1, 3, 3)
    center = np.array([p.translation for p in placements]).reshape(-1, 3)
    half = np.array([b.half_extents for b in obstacles], dtype=float).reshape(-1, 3)
    return shapes, placements, rot, center, half


def min_clearance(obstacles: list[Box], q: np.ndarray, model: ClearanceModel | None = None) -> float:
    """Smallest distance (m) from the robot to any box along the densified path q (N, 7); inf without
    obstacles. Exact coal distances on the collision geometry, where lower bounds say they can matter:
    pairs (configuration, robot geometry, box) are taken in order of their covering spheres' distance
    to the box; a pair's distance to the geometry's convex hull (GJK, less its tolerance) comes first,
    the mesh's only when the hull's is below the smallest distance found. Every distance taken also
    bounds the same pair at the other configurations (less how far the geometry moves between them);
    a pair whose bound is at least the smallest distance found is skipped, and the walk stops once the
    sphere bounds are."""
    import coal

    if not obstacles:
        return float("inf")
    model = model or clearance_model()
    pin = model.pin
    shapes, placements, box_rot, box_center, box_half = _box_arrays(tuple(obstacles))
    qs = densify(np.asarray(q, dtype=float))
    rot, trans = model.joint_frames(qs)
    centers = trans[:, model.sphere_joint] + (rot[:, model.sphere_joint] @ model.sphere_center[:, :, None])[..., 0]
    rel = centers[:, :, None, :] - box_center[None, None]  # (M, S, K, 3)
    local = (rel[..., None, :] @ box_rot)[..., 0, :]  # R^T (p - c), as a row vector times R
    outside = np.linalg.norm(np.maximum(np.abs(local) - box_half, 0.0), axis=-1)
    sphere_bound = outside - model.sphere_radius[None, :, None]  # (M, S, K)
    # (M, G, K): lower bound on each pair's distance, the nearest of the geometry's spheres (stored in runs)
    bound = np.minimum.reduceat(sphere_bound, model.sphere_start, axis=1)
    order = np.argsort(bound, axis=None)
    first_bound = bound.ravel().copy()
    best = np.inf
    request, result = coal.DistanceRequest(), coal.DistanceResult()
    n_geom, n_box = bound.shape[1], bound.shape[2]
    box_tf = [coal.Transform3s(pl.rotation, pl.translation) for pl in placements]
    rot_flat = rot.reshape(len(qs), -1, 9)
    origin_sq = (trans**2).sum(axis=-1)
    for idx in order:
        if first_bound[idx] >= best:
            break
        m, rest = divmod(int(idx), n_geom * n_box)
        g, k = divmod(rest, n_box)
        if bound[m, g, k] >= best:
            continue
        j = model.parent[g]
        oMg = pin.SE3(rot[m, j], trans[m, j]) * model.local[g]
        tf = coal.Transform3s(oMg.rotation, oMg.translation)
        result.clear()  # the convex hull first: GJK on it is cheaper than the mesh's BVH, and never farther
        d = float(coal.distance(model.hulls[g], tf, shapes[k], box_tf[k], request, result)) - request.gjk_tolerance
        if d < best:
            result.clear()
            d = float(coal.distance(model.shapes[g], tf, shapes[k], box_tf[k], request, result))
            best = min(best, d)
        # every point of geometry g lies within reach[g] of joint j's origin: between configurations it
        # moves at most |o' - o| + |R' - R| reach, with |R' - R| (spectral) = sqrt(3 - trace(R^T R'))
        turn = np.sqrt(np.maximum(3.0 - rot_flat[:, j] @ rot_flat[m, j], 0.0))
        shift = np.sqrt(np.maximum(origin_sq[:, j] + origin_sq[m, j] - 2.0 * (trans[:, j] @ trans[m, j]), 0.0))
        np.maximum(bound[:, g, k], d - shift - turn * model.reach[g] - PROPAGATION_SLACK_M, out=bound[:, g, k])
    return best


def clearances(rows: list[dict], tasks: dict) -> np.ndarray:
    """Minimum clearance of each row (NaN for failed rows)."""
    out = np.full(len(rows), np.nan)
    for i, r in enumerate(rows):
        if r["success"]:
            out[i] = min_clearance(tasks[r["task_id"]].obstacles, r["q"])
    return out


def clearance_summary(values: np.ndarray) -> dict:
    v = np.asarray(values, dtype=float)
    v = v[~np.isnan(v)]
    finite = v[np.isfinite(v)]
    return {"clearance_success_min_m": _stat(finite, np.min), "clearance_success_median_m": _median(finite)}


# ------------------------------------------------------------------ tables of methods

def method_metrics(rows_by_method: dict[str, list[dict]], tasks: dict, reference: str | None = None,
                   groups=None, clearance: bool = True, execution: bool = True) -> dict:
    """metrics[group][method]['<payload>kg'] for every method; per group and payload, under the key
    `ALL_METHODS`, the union of the methods' successes and the static bound; and in the `reference`
    method's entries the paired comparison against every other method (`paired_vs_<method>`, reference
    = A). `groups(task_id) -> tuple of group names` splits the tasks (default: the one group 'all');
    `tasks` maps ids to Tasks (the static bound, clearances and SPEC 8 need them). Clearances and the
    SPEC 8 check run once per row whatever the number of groups."""
    groups = groups or (lambda tid: ("all",))
    row_clearance = {spec: clearances(rows, tasks) if clearance else None for spec, rows in rows_by_method.items()}

    def split(rows):
        parts: dict[tuple[str, str], list[int]] = {}
        for i, r in enumerate(rows):
            for g in groups(r["task_id"]):
                parts.setdefault((g, f"{float(r['payload_kg']):g}kg"), []).append(i)
        return parts

    parts_by_method = {spec: split(rows) for spec, rows in rows_by_method.items()}
    verdicts = {spec: execution_rows(rows, tasks) if execution else None for spec, rows in rows_by_method.items()}
    out: dict = {}
    for spec, rows in rows_by_method.items():
        for (g, pl), idx in sorted(parts_by_method[spec].items()):
            m = motion_summary([rows[i] for i in idx])
            if clearance:
                m.update(clearance_summary(row_clearance[spec][idx]))
            if verdicts[spec] is not None:
                m.update(execution_summary(verdicts[spec], idx))
            out.setdefault(g, {}).setdefault(spec, {})[pl] = m
    if reference in rows_by_method:
        ref_parts = parts_by_method[reference]
        for spec, rows in rows_by_method.items():
            if spec == reference:
                continue
            for (g, pl), idx in parts_by_method[spec].items():
                ref_rows = [rows_by_method[reference][i] for i in ref_parts.get((g, pl), [])]
                if ref_rows:
                    out[g][reference][pl][f"paired_vs_{spec}"] = paired(ref_rows, [rows[i] for i in idx])
    for g, per_method in out.items():
        payloads = sorted({pl for per in per_method.values() for pl in per}, key=lambda s: float(s[:-2]))
        agg = {}
        for pl in payloads:
            rows_here = {spec: [rows_by_method[spec][i] for i in parts_by_method[spec].get((g, pl), [])]
                         for spec in rows_by_method}
            ids = sorted({r["task_id"] for rows in rows_here.values() for r in rows})
            solved = union_success(rows_here).get(float(pl[:-2]), set())
            bound = static_bound([tasks[t] for t in ids], float(pl[:-2]))
            agg[pl] = {"tasks": len(ids), "union_success": len(solved),
                       "union_success_rate": round(len(solved) / len(ids), 4) if ids else None,
                       "static_bound": len(bound), "static_bound_rate": round(len(bound) / len(ids), 4) if ids else None}
        per_method[ALL_METHODS] = agg
    return out
