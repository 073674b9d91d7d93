"""`kinodynamic-rrt`: RRT in (q, qd) state space with Ruckig as the steering function.

Tree nodes are states (q, qd) with qdd = 0; an edge is Ruckig's offline time-optimal, jerk-limited
trajectory between two nodes (`Ruckig.calculate(inp, traj)`), under the velocity limits times
`velocity_scale` and an acceleration/jerk ladder (full, then slower profiles when the payload torque
fails). An edge is accepted when, sampled every `edge_dt` s (samples and interval midpoints), its
positions stay within the limits (exactly: Ruckig's position extrema), its torque at the payload
(`PayloadDynamics.affine_torque`) stays within `torque_scale` x tau_max, and its configurations
(densified to 0.05 rad) are collision-free against the obstacles inflated by `plan_margin_m` (and at
least the clearance the planner keeps, less near an endpoint: `core.clearance.inflated_obstacles`).

Sampling is goal-biased: with probability `goal_bias` the nearest node is connected all the way to
the goal at rest; otherwise a random state (q uniform in the limits, qd zero or small random) is
steered toward, truncated to `step_rad` in max-norm. The returned trajectory concatenates the edges
start -> goal (after a greedy shortcut pass), sampled at uniform times with Ruckig's exact
`at_time` (position, velocity, acceleration), so positions integrate velocities (SPEC 6.4), and is
checked with the project's Validator before it is returned. Deterministic for a `seed`.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
from ruckig import InputParameter, Result, Ruckig, Trajectory as RuckigTrajectory

from pipeline.core.clearance import inflated_obstacles, keeps_clearance
from pipeline.core.dynamics import PayloadDynamics, sample_and_midpoint_states
from pipeline.core.robot import NDOF, Q_MAX, Q_MIN, QD_MAX, QDD_MAX, TAU_MAX
from pipeline.core.scene import CollisionScene, densify
from pipeline.core.tasks import Task
from pipeline.core.validity import Validator
from pipeline.planners.base import PlanOutcome, Planner, Trajectory, endpoint_failure

_RUCKIG_OK = (Result.Working, Result.Finished)


@dataclass
class _Edge:
    traj: RuckigTrajectory
    duration: float


@dataclass
class _Node:
    q: np.ndarray
    qd: np.ndarray
    parent: int
    edge: _Edge | None  # from the parent to this node


class KinodynamicRrt(Planner):
    name = "kinodynamic-rrt"

    def __init__(self, time_budget_s: float = 10.0, seed: int = 0, velocity_scale: float = 0.9,
                 acceleration_scales: tuple[float, ...] = (0.85, 0.45, 0.2), jerk_factor: float = 10.0,
                 torque_scale: float = 0.95, plan_margin_m: float = 0.01, goal_bias: float = 0.2,
                 step_rad: float = 0.8, node_velocity_scale: float = 0.3, edge_dt: float = 0.01,
                 sample_dt: float = 0.02, min_samples: int = 64, max_samples: int = 256,
                 max_nodes: int = 20_000):
        self.time_budget_s = time_budget_s
        self.seed = seed
        self.velocity_scale = velocity_scale
        self.acceleration_scales = tuple(acceleration_scales)
        self.jerk_factor = jerk_factor
        self.torque_scale = torque_scale
        self.plan_margin_m = plan_margin_m
        self.goal_bias = goal_bias
        self.step_rad = step_rad
        self.node_velocity_scale = node_velocity_scale
        self.edge_dt = edge_dt
        self.sample_dt = sample_dt
        self.min_samples, self.max_samples = min_samples, max_samples
        self.max_nodes = max_nodes
        self.dynamics = PayloadDynamics()
        self.validator = Validator(self.dynamics)
        self._otg = Ruckig(NDOF)

    # ------------------------------------------------------------------ steering and edge checks
    def _steer(self, q0, qd0, q1, qd1, acc_scale: float) -> _Edge | None:
        inp = InputParameter(NDOF)
        inp.current_position, inp.current_velocity, inp.current_acceleration = list(q0), list(qd0), [0.0] * NDOF
        inp.target_position, inp.target_velocity, inp.target_acceleration = list(q1), list(qd1), [0.0] * NDOF
        inp.max_velocity = list(self.velocity_scale * QD_MAX)
        inp.max_acceleration = list(acc_scale * QDD_MAX)
        inp.max_jerk = list(self.jerk_factor * acc_scale * QDD_MAX)
        traj = RuckigTrajectory(NDOF)
        try:
            res = self._otg.calculate(inp, traj)
        except Exception:  # RuckigError on an invalid input
            return None
        if res not in _RUCKIG_OK or not np.isfinite(traj.duration) or traj.duration <= 0:
            return None
        return _Edge(traj, float(traj.duration))

    @staticmethod
    def _sample_edge(edge: _Edge, times: np.ndarray):
        q = np.empty((len(times), NDOF))
        qd = np.empty_like(q)
        qdd = np.empty_like(q)
        for i, t in enumerate(times):
            p, v, a = edge.traj.at_time(float(t))
            q[i], qd[i], qdd[i] = p, v, a
        return q, qd, qdd

    def _edge_status(self, edge: _Edge, payload: float, scene: CollisionScene) -> str:
        """'' if the edge is valid, else 'limits', 'torque' or 'collision'."""
        for j, bound in enumerate(edge.traj.position_extrema):
            if bound.min < Q_MIN[j] or bound.max > Q_MAX[j]:
                return "limits"
        n = max(2, int(np.ceil(edge.duration / self.edge_dt)) + 1)
        times = np.linspace(0.0, edge.duration, n)
        q, qd, qdd = self._sample_edge(edge, times)
        tau0, b = self.dynamics.affine_torque(*sample_and_midpoint_states(times, q, qd, qdd))
        if np.any(np.abs(tau0 + payload * b) > self.torque_scale * TAU_MAX):
            return "torque"
        if np.any(scene.in_collision_batch(densify(q))):
            return "collision"
        return ""

    def _connect(self, q0, qd0, q1, qd1, payload, scene, counters) -> _Edge | None:
        for acc_scale in self.acceleration_scales:
            edge = self._steer(q0, qd0, q1, qd1, acc_scale)
            counters["edges"] += 1
            if edge is None:
                counters["steer_failures"] += 1
                return None
            status = self._edge_status(edge, payload, scene)
            if not status:
                return edge
            counters[status] += 1
            if status != "torque":  # only torque failures improve with slower profiles
                return None
        return None

    # ------------------------------------------------------------------ output
    def _sample_path(self, edges: list[_Edge], n: int) -> Trajectory:
        total = sum(e.duration for e in edges)
        t = np.linspace(0.0, total, n)
        ends = np.cumsum([e.duration for e in edges])
        k = np.minimum(np.searchsorted(ends, t, side="left"), len(edges) - 1)
        starts = ends - np.array([e.duration for e in edges])
        q = np.empty((n, NDOF))
        qd, qdd = np.empty_like(q), np.empty_like(q)
        for i in range(n):
            e = edges[k[i]]
            local = min(max(t[i] - starts[k[i]], 0.0), e.duration)
            p, v, a = e.traj.at_time(float(local))
            q[i], qd[i], qdd[i] = p, v, a
        return Trajectory(t, q, qd, qdd)

    def _shortcut(self, states, edges, payload, scene, counters, deadline):
        """Greedy: from each state, jump to the furthest later state reachable by one valid edge."""
        out_edges, i = [], 0
        while i < len(states) - 1:
            nxt, edge = i + 1, edges[i]
            for j in range(len(states) - 1, i + 1, -1):
                if time.perf_counter() >= deadline:
                    break
                cand = self._connect(states[i][0], states[i][1], states[j][0], states[j][1], payload, scene, counters)
                if cand is not None:
                    nxt, edge = j, cand
                    break
            out_edges.append(edge)
            i = nxt
        return out_edges

    # ------------------------------------------------------------------ planning
    def plan(self, task: Task, deadline: float) -> PlanOutcome:
        rng = np.random.default_rng(self.seed)
        payload = float(task.payload_kg)
        start, goal = np.asarray(task.start, dtype=float), np.asarray(task.goal, dtype=float)
        zero = np.zeros(NDOF)
        counters = {"edges": 0, "steer_failures": 0, "limits": 0, "torque": 0, "collision": 0,
                    "nodes": 1, "iterations": 0, "validations": 0}

        check_scene = CollisionScene(list(task.obstacles))
        failure = endpoint_failure(task, check_scene, self.dynamics, self.torque_scale)
        if failure:
            return PlanOutcome(None, failure, counters)

        margin = max(self.plan_margin_m, self.clearance_m)
        scene = CollisionScene(inflated_obstacles(task.obstacles, start, goal, margin))
        if scene.in_collision(start) or scene.in_collision(goal):
            scene = check_scene  # an endpoint in an inflated box: plan without them

        nodes = [_Node(start, zero.copy(), -1, None)]
        qs = [start]
        qds = [zero.copy()]
        banned_goal_parents: set[int] = set()
        weights = 1.0 / (Q_MAX - Q_MIN)
        last = "no path to the goal found"

        while time.perf_counter() < deadline and len(nodes) < self.max_nodes:
            counters["iterations"] += 1
            to_goal = rng.random() < self.goal_bias or counters["iterations"] == 1
            if to_goal:
                q_rand, qd_rand = goal, zero
            else:
                q_rand = rng.uniform(Q_MIN, Q_MAX)
                qd_rand = zero if rng.random() < 0.5 else rng.uniform(-1, 1, NDOF) * self.node_velocity_scale * QD_MAX
            q_arr = np.asarray(qs)
            qd_arr = np.asarray(qds)
            dist = np.max(np.abs(q_arr - q_rand) * weights, axis=1) + 0.05 * np.max(
                np.abs(qd_arr - qd_rand) / QD_MAX, axis=1)
            if to_goal and banned_goal_parents:
                dist[list(banned_goal_parents)] = np.inf
            near = int(np.argmin(dist))
            if not np.isfinite(dist[near]):
                continue
            q_near, qd_near = nodes[near].q, nodes[near].qd
            if to_goal:
                q_new, qd_new = goal, zero
            else:
                gap = np.max(np.abs(q_rand - q_near))
                frac = min(1.0, self.step_rad / gap) if gap > 0 else 1.0
                q_new = q_near + frac * (q_rand - q_near)
                qd_new = qd_rand if frac >= 1.0 else frac * qd_rand
            edge = self._connect(q_near, qd_near, q_new, qd_new, payload, scene, counters)
            if edge is None:
                if to_goal:
                    banned_goal_parents.add(near)  # deterministic steering: the same edge would fail again
                continue
            if not to_goal:
                nodes.append(_Node(np.asarray(q_new, dtype=float), np.asarray(qd_new, dtype=float), near, edge))
                qs.append(nodes[-1].q)
                qds.append(nodes[-1].qd)
                counters["nodes"] = len(nodes)
                continue

            # a goal edge: assemble start -> near -> goal, shortcut, sample, validate
            chain, k = [], near
            while k >= 0:
                chain.append(k)
                k = nodes[k].parent
            chain.reverse()
            states = [(nodes[c].q, nodes[c].qd) for c in chain] + [(goal, zero)]
            edges = [nodes[c].edge for c in chain[1:]] + [edge]
            edges = self._shortcut(states, edges, payload, scene, counters, deadline)
            total = sum(e.duration for e in edges)
            sizes = sorted({min(self.max_samples, max(self.min_samples, int(np.ceil(total / self.sample_dt)) + 1)),
                            self.max_samples})
            for n in sizes:
                traj = self._sample_path(edges, n)
                traj.q[0], traj.q[-1] = start, goal  # exact already, up to rounding
                counters["validations"] += 1
                verdict = self.validator.check(task, traj.t, traj.q, traj.qd, traj.qdd, scene=check_scene)
                kept = keeps_clearance(task.obstacles, traj.q, self.clearance_m) if verdict.valid else None
                if kept is not None and kept.kept:
                    info = dict(counters, duration_s=total, samples=n, path_edges=len(edges))
                    return PlanOutcome(traj, "", info)
                last = kept.reason() if kept is not None else f"SPEC 6.{verdict.condition}: {verdict.reason}"
            banned_goal_parents.add(near)

        reason = "node limit reached" if len(nodes) >= self.max_nodes else "budget exhausted"
        return PlanOutcome(None, f"{reason} after {counters['iterations']} iterations, {len(nodes)} nodes "
                                 f"({last}; edge failures: torque {counters['torque']}, collision "
                                 f"{counters['collision']}, limits {counters['limits']})", counters)
