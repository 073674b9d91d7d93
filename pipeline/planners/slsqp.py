"""`slsqp`: the optimization baseline, fixed-duration trajectory optimization with SciPy's SLSQP.

Representation (exact rest-to-rest ends). In normalized time tau = t / T in [0, 1],

    q(tau) = start + (goal - start) s(tau) + sum_k c_k B_k(tau),

with s the quintic rest-to-rest blend 10 tau^3 - 15 tau^4 + 6 tau^5 and B_k the interior basis
functions of a clamped quintic B-spline on uniform knots: the three first and three last basis
functions are dropped, so every remaining B_k vanishes with its first and second derivatives at both
ends. The decision variables are the K x 7 control points c_k (K = `knots`); q, qd = q'/T and
qdd = q''/T^2 are exact polynomials, so the output samples carry their exact derivatives.

Objective: the integral of the squared jerk (exact Gauss-Legendre quadrature), normalized by that of
the plain blend. Inequality constraints on collocation grids:

- joint position limits, velocity and acceleration limits (times `velocity_scale`,
  `acceleration_scale`): linear in c, constant Jacobians;
- torque at the payload, |tau0 + m b| <= `torque_scale` tau_max, with the analytic Jacobian from
  Pinocchio's RNEA derivatives (of the arm with the payload appended) plus the friction derivative;
- collision: per collocation configuration and per robot link, the coal distance to the nearest
  obstacle (the table included) minus `plan_margin_m`, clipped at `activation_m`, linearized through
  the witness point's Jacobian (the formulation of the paper's SLSQP baseline). Self-collision is
  left to the final validation.

The duration is fixed per solve and taken from a ladder (`durations`, shortest first); rungs below
the minimum rest-to-rest time of the straight move (trapezoidal profile at the scaled limits) are
skipped. The initial guess is the blend (the straight line in joint space, which is also the
unconstrained minimum-jerk solution) or, when that collides with the inflated obstacles, a least-squares
fit to an OMPL path (`pipeline.plan.plan_path`; OMPL's generator is not seeded here, so this guess, and
then the result, can vary between runs). A rung that fails hands its shape to the next rung as a warm
start when that shape is within the limits and collision-free.

Each optimized trajectory is sampled at `samples` uniform times with its exact derivatives and checked
with the Validator; the first valid one is returned (the SLSQP iterate is also validated every
`check_every` iterations, and the latest valid iterate is kept in case the final one is not valid).
The deadline is checked in every function evaluation; each rung but the last gets half of the time left.
"""

from __future__ import annotations

import functools
import time
import warnings

import coal
import numpy as np
import pinocchio as pin
from scipy.interpolate import BSpline
from scipy.optimize import minimize

from pipeline.core.clearance import inflated_obstacles, keeps_clearance
from pipeline.core.dynamics import PayloadDynamics
from pipeline.core.robot import (FRICTION_PHI1, FRICTION_PHI2, FRICTION_PHI3, NDOF, Q_MAX, Q_MIN, QD_MAX,
                                 QDD_MAX, TAU_MAX)
from pipeline.core.scene import BASE_LINK_PREFIX, CollisionScene, densify
from pipeline.core.tasks import Task
from pipeline.core.validity import Validator
from pipeline.planners.base import PlanOutcome, Planner, Trajectory, endpoint_failure

DEGREE = 5


class _Deadline(Exception):
    pass


# ---------------------------------------------------------------------- representation
def _blend(tau: np.ndarray, nu: int) -> np.ndarray:
    """Quintic rest-to-rest blend s(tau) and its derivatives."""
    if nu == 0:
        return 10 * tau**3 - 15 * tau**4 + 6 * tau**5
    if nu == 1:
        return 30 * tau**2 - 60 * tau**3 + 30 * tau**4
    if nu == 2:
        return 60 * tau - 180 * tau**2 + 120 * tau**3
    return 60 - 360 * tau + 360 * tau**2


@functools.lru_cache(maxsize=4)
def _knot_vector(k_free: int) -> np.ndarray:
    n_basis = k_free + 6
    interior = np.linspace(0.0, 1.0, n_basis - DEGREE + 1)[1:-1]
    return np.concatenate([np.zeros(DEGREE + 1), interior, np.ones(DEGREE + 1)])


def _basis(k_free: int, tau: np.ndarray, nu: int) -> np.ndarray:
    """(len(tau), k_free): the nu-th derivative of the interior basis functions at tau."""
    knots = _knot_vector(k_free)
    n_basis = k_free + 6
    spline = BSpline(knots, np.eye(n_basis), DEGREE, extrapolate=False)
    vals = spline.derivative(nu)(np.clip(tau, 0.0, 1.0)) if nu else spline(np.clip(tau, 0.0, 1.0))
    return np.nan_to_num(vals)[:, 3:-3]


@functools.lru_cache(maxsize=4)
def _jerk_quadrature(k_free: int):
    """Gauss-Legendre nodes and weights, exact for the squared (piecewise quadratic) jerk."""
    knots = np.unique(_knot_vector(k_free))
    x, w = np.polynomial.legendre.leggauss(3)
    a, b = knots[:-1, None], knots[1:, None]
    nodes = (0.5 * (b - a) * x + 0.5 * (a + b)).ravel()
    weights = (0.5 * (b - a) * w).ravel()
    return nodes, weights


class _Profile:
    """q, qd, qdd on a tau grid for control points C (K, 7), duration T."""

    def __init__(self, k_free: int, tau: np.ndarray, start: np.ndarray, goal: np.ndarray, duration: float):
        self.tau = tau
        self.k = k_free
        self.T = duration
        delta = goal - start
        self.phi = [_basis(k_free, tau, nu) for nu in range(3)]
        self.base = [start + np.outer(_blend(tau, 0), delta), np.outer(_blend(tau, 1), delta) / duration,
                     np.outer(_blend(tau, 2), delta) / duration**2]
        self.scale = [1.0, 1.0 / duration, 1.0 / duration**2]

    def states(self, c: np.ndarray):
        return tuple(self.base[d] + self.scale[d] * (self.phi[d] @ c) for d in range(3))

    def linear_jacobian(self, nu: int) -> np.ndarray:
        """d(x_nu.ravel())/d(c.ravel()): (M*7, K*7), x_nu the nu-th derivative in time."""
        return self.scale[nu] * np.kron(self.phi[nu], np.eye(NDOF))


def _friction_derivative(qd: np.ndarray) -> np.ndarray:
    x = np.clip(FRICTION_PHI2 * (qd + FRICTION_PHI3), -50.0, 50.0)
    return FRICTION_PHI1 * FRICTION_PHI2 * 0.25 / np.cosh(0.5 * x) ** 2


# ---------------------------------------------------------------------- collision distances
class _Clearance:
    """Distances between the robot links (base excluded) and the obstacles, with gradients in q."""

    def __init__(self, scene: CollisionScene, activation_m: float):
        self.model = scene.panda.model
        self.data = self.model.createData()
        self.gm = scene.panda.collision_model
        self.gd = self.gm.createData()
        self.activation = activation_m
        self.robot_ids = [i for i, g in enumerate(self.gm.geometryObjects) if not g.name.startswith(BASE_LINK_PREFIX)]
        self.groups = sorted({self.gm.geometryObjects[i].parentJoint for i in self.robot_ids})
        self.group_of = {i: self.groups.index(self.gm.geometryObjects[i].parentJoint) for i in self.robot_ids}
        centers, radii = [], []  # bounding spheres, in the parent joint's frame
        for i in self.robot_ids:
            obj = self.gm.geometryObjects[i]
            obj.geometry.computeLocalAABB()
            centers.append(obj.placement.act(np.array(obj.geometry.aabb_center)))
            radii.append(float(obj.geometry.aabb_radius))
        self.local_centers = np.array(centers)
        self.radii = np.array(radii)
        self.parent = np.array([self.gm.geometryObjects[i].parentJoint for i in self.robot_ids])
        self.obstacles = []
        for box in scene.obstacles:
            placement = box.placement()
            shape = coal.Box(*(2.0 * np.asarray(box.half_extents)))
            self.obstacles.append((shape, coal.Transform3s(placement.rotation, placement.translation),
                                   placement.rotation, placement.translation, np.asarray(box.half_extents)))
        self.request = coal.DistanceRequest()
        self.request.enable_signed_distance = True

    def group_distances(self, q: np.ndarray, with_gradient: bool):
        """(G,) min distance per link group (clipped at activation) and (G, 7) gradients."""
        n_groups = len(self.groups)
        dist = np.full(n_groups, self.activation)
        grad = np.zeros((n_groups, NDOF))
        pin.forwardKinematics(self.model, self.data, q)
        rot = np.array([self.data.oMi[j].rotation for j in range(self.model.njoints)])
        trans = np.array([self.data.oMi[j].translation for j in range(self.model.njoints)])
        world_centers = np.einsum("gab,gb->ga", rot[self.parent], self.local_centers) + trans[self.parent]
        placed = set()
        jac_done = False
        for shape, tf, box_rot, box_pos, half in self.obstacles:
            local = (world_centers - box_pos) @ box_rot
            lower = np.linalg.norm(np.maximum(np.abs(local) - half, 0.0), axis=1) - self.radii
            for idx in np.nonzero(lower < self.activation)[0]:
                gid = self.robot_ids[idx]
                grp = self.group_of[gid]
                if gid not in placed:
                    self.gd.oMg[gid] = self.data.oMi[int(self.parent[idx])] * self.gm.geometryObjects[gid].placement
                    placed.add(gid)
                res = coal.DistanceResult()
                d = coal.distance(self.gm.geometryObjects[gid].geometry, self.gd.oMg[gid], shape, tf, self.request, res)
                if d >= dist[grp]:
                    continue
                dist[grp] = d
                if not with_gradient:
                    continue
                if not jac_done:
                    pin.computeJointJacobians(self.model, self.data, q)
                    jac_done = True
                joint = self.gm.geometryObjects[gid].parentJoint
                jac = pin.getJointJacobian(self.model, self.data, joint, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)
                point = np.asarray(res.getNearestPoint1())
                normal = np.asarray(res.normal)  # from the robot geometry towards the obstacle
                r = point - self.data.oMi[joint].translation
                jp = jac[:3] - pin.skew(r) @ jac[3:]
                grad[grp] = -normal @ jp
        return dist, grad


# ---------------------------------------------------------------------- the planner
class SlsqpPlanner(Planner):
    name = "slsqp"

    def __init__(self, time_budget_s: float = 10.0, samples: int = 64, knots: int = 12,
                 durations: tuple[float, ...] = (1.5, 2.5, 4.0, 6.0), collocation: int = 40,
                 collision_step_rad: float = 0.12, velocity_scale: float = 0.95, acceleration_scale: float = 0.9,
                 torque_scale: float = 0.95, plan_margin_m: float = 0.015, activation_m: float = 0.06,
                 maxiter: int = 100, ftol: float = 1e-3, check_every: int = 4, ompl_iterations: int = 5000):
        self.time_budget_s = time_budget_s
        self.samples = samples
        self.knots = knots
        self.durations = tuple(durations)
        self.collocation = collocation
        self.collision_step_rad = collision_step_rad
        self.velocity_scale, self.acceleration_scale, self.torque_scale = velocity_scale, acceleration_scale, torque_scale
        self.plan_margin_m, self.activation_m = plan_margin_m, activation_m
        self.maxiter, self.ftol, self.check_every = maxiter, ftol, check_every
        self.ompl_iterations = ompl_iterations
        self.dynamics = PayloadDynamics()
        self.validator = Validator(self.dynamics)
        self._payload_models: dict[float, tuple[pin.Model, pin.Data]] = {}

    def _payload_model(self, payload: float):
        if payload not in self._payload_models:
            panda = self.dynamics.panda
            model = pin.Model(panda.model)
            if payload > 0:
                frame = model.frames[panda.tcp_frame_id]
                model.appendBodyToJoint(frame.parentJoint, pin.Inertia(payload, np.zeros(3), np.zeros((3, 3))),
                                        frame.placement)
            self._payload_models[payload] = (model, model.createData())
        return self._payload_models[payload]

    # ------------------------------------------------------------------ initial guess
    def _initial_guess(self, task: Task, scene: CollisionScene) -> tuple[np.ndarray, str]:
        start, goal = task.start, task.goal
        k = self.knots
        line = densify(np.vstack([start, goal]))
        if not any(scene.in_collision_broadphase(q) for q in line):
            return np.zeros((k, NDOF)), "straight line"
        from ompl import util as ou

        from pipeline.plan import PlannerConfig, arc_length_spline, plan_path

        ou.setLogLevel(ou.LogLevel.LOG_ERROR)
        path = plan_path(task, PlannerConfig(max_iterations=self.ompl_iterations,
                                                   clearance_m=max(self.plan_margin_m, self.clearance_m)))
        if path.waypoints is None:
            return np.zeros((k, NDOF)), f"straight line (OMPL: {path.failure})"
        spline = arc_length_spline(path.waypoints)
        if spline is None:
            return np.zeros((k, NDOF)), "straight line"
        tau = np.linspace(0.0, 1.0, 200)
        target = spline(_blend(tau, 0))
        resid = target - start - np.outer(_blend(tau, 0), goal - start)
        c, *_ = np.linalg.lstsq(_basis(k, tau, 0), resid, rcond=None)
        return c, "OMPL path fit"

    # ------------------------------------------------------------------ one fixed-duration solve
    def _problem(self, task: Task, duration: float, c0: np.ndarray, clearance: _Clearance, deadline: float):
        """Objective, its gradient and the SLSQP constraint dicts of one fixed-duration solve."""
        start, goal = np.asarray(task.start, float), np.asarray(task.goal, float)
        k = self.knots
        payload = float(task.payload_kg)
        model, data = self._payload_model(payload)

        # objective: squared jerk, normalized by the larger of the blend's and the initial guess's
        qn, qw = _jerk_quadrature(k)
        phi3 = _basis(k, qn, 3)
        base3 = np.outer(_blend(qn, 3), goal - start)
        jerk0 = base3 + phi3 @ c0
        f0 = max(float(np.sum(qw[:, None] * base3**2)), float(np.sum(qw[:, None] * jerk0**2))) + 1e-9

        def objective(x):
            if time.perf_counter() > deadline:
                raise _Deadline
            jerk = base3 + phi3 @ x.reshape(k, NDOF)
            return float(np.sum(qw[:, None] * jerk**2)) / f0

        def objective_grad(x):
            jerk = base3 + phi3 @ x.reshape(k, NDOF)
            return (2.0 * phi3.T @ (qw[:, None] * jerk)).ravel() / f0

        # positions, velocities, accelerations (linear in c) on the dynamics grid; each two-sided bound
        # lo <= x <= hi is one row 1 - ((x - mid) / half)^2 >= 0 (half as many rows for SLSQP's QP)
        tau_d = np.linspace(0.0, 1.0, self.collocation + 2)[1:-1]
        prof = _Profile(k, tau_d, start, goal, duration)
        eps = 1e-3  # position margin, never tighter than the endpoints themselves
        q_lo = np.minimum(Q_MIN + eps, np.minimum(start, goal))
        q_hi = np.maximum(Q_MAX - eps, np.maximum(start, goal))
        lin_jac, lin_base, lin_mid, lin_half = [], [], [], []
        for nu, lo, hi in ((0, q_lo, q_hi),
                           (1, -self.velocity_scale * QD_MAX, self.velocity_scale * QD_MAX),
                           (2, -self.acceleration_scale * QDD_MAX, self.acceleration_scale * QDD_MAX)):
            lin_jac.append(prof.linear_jacobian(nu))
            lin_base.append(prof.base[nu].ravel())
            lin_mid.append(np.tile(0.5 * (hi + lo), len(tau_d)))
            lin_half.append(np.tile(0.5 * (hi - lo), len(tau_d)))
        lin_a = np.vstack(lin_jac) / np.concatenate(lin_half)[:, None]
        lin_b = (np.concatenate(lin_base) - np.concatenate(lin_mid)) / np.concatenate(lin_half)

        def bounds_fun(x):
            u = lin_a @ x + lin_b
            return 1.0 - u * u

        def bounds_jac(x):
            u = lin_a @ x + lin_b
            return -2.0 * u[:, None] * lin_a

        # torque on the dynamics grid
        tau_lim = np.tile(self.torque_scale * TAU_MAX, len(tau_d))
        phi0, phi1, phi2 = prof.phi
        cache: dict = {}

        def torque_terms(x):
            key = x.tobytes()
            if cache.get("key") != key:
                q, qd, qdd = prof.states(x.reshape(k, NDOF))
                with np.errstate(over="ignore", invalid="ignore"):
                    tau0, b = self.dynamics.affine_torque(q, qd, qdd)
                cache.update(key=key, q=q, qd=qd, qdd=qdd, tau=(tau0 + payload * b).ravel())
            return cache

        def torque_fun(x):
            if time.perf_counter() > deadline:
                raise _Deadline
            tau = torque_terms(x)["tau"]
            u = tau / tau_lim
            return 1.0 - u * u

        def torque_jac(x):
            st = torque_terms(x)
            m = len(tau_d)
            dq = np.empty((m, NDOF, NDOF))
            dv = np.empty_like(dq)
            da = np.empty_like(dq)
            for i in range(m):
                jq, jv, ja = pin.computeRNEADerivatives(model, data, st["q"][i], st["qd"][i], st["qdd"][i])
                ja = np.triu(ja) + np.triu(ja, 1).T
                dq[i], dv[i], da[i] = jq, jv + np.diag(_friction_derivative(st["qd"][i])), ja
            # J[m, i, k, j] = phi0[m,k] dq[m,i,j] + phi1[m,k]/T dv[m,i,j] + phi2[m,k]/T^2 da[m,i,j]
            jac = (np.einsum("mk,mij->mikj", phi0, dq) + np.einsum("mk,mij->mikj", phi1 / duration, dv)
                   + np.einsum("mk,mij->mikj", phi2 / duration**2, da)).reshape(m * NDOF, k * NDOF)
            u = st["tau"] / tau_lim
            return -2.0 * (u / tau_lim)[:, None] * jac

        # collision on a grid dense enough for the initial guess's joint motion
        extent = np.max(np.abs(np.diff(prof.states(c0)[0], axis=0)).sum(axis=0))
        n_c = int(np.clip(np.ceil(extent / self.collision_step_rad), 16, 64))
        tau_c = np.linspace(0.0, 1.0, n_c + 2)[1:-1]
        phi_c = _basis(k, tau_c, 0)
        base_c = start + np.outer(_blend(tau_c, 0), goal - start)
        n_groups = len(clearance.groups)
        ccache: dict = {}

        def clearance_terms(x):
            key = x.tobytes()
            if ccache.get("key") != key:
                qs = base_c + phi_c @ x.reshape(k, NDOF)
                dists = np.empty((n_c, n_groups))
                grads = np.empty((n_c, n_groups, NDOF))
                for i, q in enumerate(qs):
                    dists[i], grads[i] = clearance.group_distances(q, True)
                ccache.update(key=key, d=dists, g=grads)
            return ccache

        def clearance_fun(x):
            if time.perf_counter() > deadline:
                raise _Deadline
            return (clearance_terms(x)["d"] - self.plan_margin_m).ravel() / self.activation_m

        def clearance_jac(x):
            g = clearance_terms(x)["g"]  # (n_c, G, 7)
            jac = np.einsum("mk,mgj->mgkj", phi_c, g).reshape(n_c * n_groups, k * NDOF)
            return jac / self.activation_m

        constraints = [
            {"type": "ineq", "fun": bounds_fun, "jac": bounds_jac},
            {"type": "ineq", "fun": torque_fun, "jac": torque_jac},
            {"type": "ineq", "fun": clearance_fun, "jac": clearance_jac},
        ]
        return objective, objective_grad, constraints

    def _solve(self, task: Task, duration: float, c0: np.ndarray, clearance: _Clearance, deadline: float,
               scene: CollisionScene):
        """One SLSQP run at a fixed duration: (valid trajectory or None, final control points, SLSQP status,
        iterations, the verdict of the final iterate). Every `check_every` iterations the iterate is validated,
        and the latest valid one is kept for when the final iterate (at convergence, the iteration limit or
        the deadline) is not valid."""
        k = self.knots
        objective, objective_grad, constraints = self._problem(task, duration, c0, clearance, deadline)
        last = {"x": c0.ravel().copy(), "iterations": 0, "valid": None}

        def callback(xk, *args):
            last["x"] = np.array(xk, copy=True)
            last["iterations"] += 1
            if self.check_every and last["iterations"] % self.check_every == 0:
                traj = self._sample(task, last["x"].reshape(k, NDOF), duration)
                if self._check(task, traj, scene).valid:
                    last["valid"] = traj

        status = ""
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                res = minimize(objective, c0.ravel(), jac=objective_grad, method="SLSQP", constraints=constraints,
                               callback=callback, options={"maxiter": self.maxiter, "ftol": self.ftol})
            x = res.x
            status = str(res.message)
        except _Deadline:
            x = last["x"]
            status = "deadline"
        c = x.reshape(k, NDOF)
        traj = self._sample(task, c, duration)
        verdict = self._check(task, traj, scene)
        if verdict.valid:
            return traj, c, status, last["iterations"], verdict
        if last["valid"] is not None:
            return last["valid"], c, status + " (latest valid iterate)", last["iterations"], verdict
        return None, c, status, last["iterations"], verdict

    def _check(self, task: Task, traj: Trajectory, scene: CollisionScene):
        with np.errstate(over="ignore", invalid="ignore"):
            return self.validator.check(task, traj.t, traj.q, traj.qd, traj.qdd, scene=scene)

    def jerk_cost(self, task: Task, c: np.ndarray, duration: float) -> float:
        """Integral of the squared jerk over the trajectory, sum over joints (rad^2 / s^5)."""
        nodes, weights = _jerk_quadrature(self.knots)
        jerk = np.outer(_blend(nodes, 3), np.asarray(task.goal) - np.asarray(task.start)) + _basis(self.knots, nodes, 3) @ c
        return float(np.sum(weights[:, None] * jerk**2)) / duration**5

    def _sample(self, task: Task, c: np.ndarray, duration: float) -> Trajectory:
        tau = np.linspace(0.0, 1.0, self.samples)
        prof = _Profile(self.knots, tau, np.asarray(task.start, float), np.asarray(task.goal, float), duration)
        q, qd, qdd = prof.states(c)
        q[0], q[-1] = task.start, task.goal
        qd[0] = qd[-1] = qdd[0] = qdd[-1] = 0.0
        return Trajectory(tau * duration, q, qd, qdd)

    # ------------------------------------------------------------------ planning
    def plan(self, task: Task, deadline: float) -> PlanOutcome:
        start, goal = np.asarray(task.start, float), np.asarray(task.goal, float)
        info: dict = {"solves": 0, "iterations": 0, "skipped_durations": []}
        check_scene = CollisionScene(list(task.obstacles))
        failure = endpoint_failure(task, check_scene, self.dynamics, self.torque_scale)
        if failure:
            return PlanOutcome(None, failure, info)

        margin = max(self.plan_margin_m, self.clearance_m)
        plan_scene = CollisionScene(inflated_obstacles(task.obstacles, start, goal, margin))
        c0, guess = self._initial_guess(task, plan_scene)
        info["initial_guess"] = guess
        clearance = _Clearance(check_scene, self.activation_m)

        delta = np.abs(goal - start)
        v, a = self.velocity_scale * QD_MAX, self.acceleration_scale * QDD_MAX
        # minimum rest-to-rest time of each joint's straight move (trapezoidal velocity profile)
        t_kin = float(np.max(np.where(delta >= v * v / a, delta / v + v / a, 2.0 * np.sqrt(delta / a))))
        rungs = [T for T in self.durations if T >= t_kin]
        info["skipped_durations"] = [T for T in self.durations if T < t_kin]
        if not rungs:
            return PlanOutcome(None, f"every duration in {self.durations} is below the kinematic minimum "
                                     f"{t_kin:.2f} s", info)
        last = "no solve within the budget"
        for n, duration in enumerate(rungs):
            now = time.perf_counter()
            if now >= deadline:
                break
            # half of what is left (all of it for the last rung): later rungs start warm and converge faster
            rung_deadline = deadline if n == len(rungs) - 1 else now + 0.5 * (deadline - now)
            traj, c, status, iters, verdict = self._solve(task, duration, c0, clearance, rung_deadline, check_scene)
            info["solves"] += 1
            info["iterations"] += iters
            kept = keeps_clearance(task.obstacles, traj.q, self.clearance_m) if traj is not None else None
            if kept is not None and kept.kept:
                info.update(duration_s=duration, slsqp_status=status, jerk_cost=self.jerk_cost(task, c, duration))
                return PlanOutcome(traj, "", info)
            last = (f"T={duration:g} s: SLSQP '{status}', " + (kept.reason() if kept is not None
                                                               else f"SPEC 6.{verdict.condition}: {verdict.reason}"))
            # warm start the next (longer, easier) rung from this shape if it is a usable path
            q = self._sample(task, c, duration).q
            if np.all((q >= Q_MIN) & (q <= Q_MAX)) and not np.any(plan_scene.in_collision_batch(densify(q))):
                c0 = c
                info["warm_starts"] = info.get("warm_starts", 0) + 1
        return PlanOutcome(None, f"no valid trajectory over durations {rungs} ({last})", info)
