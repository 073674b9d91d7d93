"""Payload dynamics of SPEC section 2: tau(m) = tau0 + m b, evaluated over whole trajectories.

`tau0` is the RNEA of the arm plus Gaz friction; `b` is the torque of a 1 kg point mass at the TCP
(gravity and inertial forces), i.e. RNEA(arm + 1 kg) - RNEA(arm). Both are computed in one batched
`pin.rneaInParallel` call per model, never a Python loop over samples.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from pipeline.core.robot import TAU_MAX, Panda, friction_torque, load_panda, with_tcp_point_mass

RELATIVE_SLACK = 1e-3  # SPEC 6.3: relative slack on velocity, acceleration and torque limits
POOL_CACHE = 8  # payload-specific model pools kept per PayloadDynamics


class PayloadDynamics:
    """Batched affine torque model of the Panda carrying a TCP point mass."""

    def __init__(self, panda: Panda | None = None, num_threads: int = 1, pool_size: int = 1):
        self.panda = panda or load_panda()
        self.num_threads = num_threads
        self._pool_arm = pin.ModelPool(self.panda.model, pool_size)
        self._pool_unit = pin.ModelPool(self.panda.model_unit_payload, pool_size)
        self._pool_size = pool_size
        self._payload_pools: dict[float, pin.ModelPool] = {}

    def affine_torque(self, q: np.ndarray, qd: np.ndarray, qdd: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(tau0, b), each (N, 7), for states of shape (N, 7): tau(m) = tau0 + m * b."""
        q_t = np.ascontiguousarray(np.atleast_2d(q).T, dtype=float)
        qd_t = np.ascontiguousarray(np.atleast_2d(qd).T, dtype=float)
        qdd_t = np.ascontiguousarray(np.atleast_2d(qdd).T, dtype=float)
        shape = q_t.shape  # rneaInParallel returns a vector for a batch of one
        rigid = pin.rneaInParallel(self.num_threads, self._pool_arm, q_t, qd_t, qdd_t).reshape(shape)
        unit = pin.rneaInParallel(self.num_threads, self._pool_unit, q_t, qd_t, qdd_t).reshape(shape)
        tau0 = rigid.T + friction_torque(qd_t.T)
        b = (unit - rigid).T
        return tau0, b

    def rigid_body_torque(self, q: np.ndarray, qd: np.ndarray, qdd: np.ndarray, payload_kg: float) -> np.ndarray:
        """RNEA of the arm carrying the payload, without friction: (N, 7), one batched call on the model
        with the payload attached (`payload_pool`)."""
        q_t, qd_t, qdd_t = (np.ascontiguousarray(np.atleast_2d(x).T, dtype=float) for x in (q, qd, qdd))
        pool = self.payload_pool(payload_kg)
        return pin.rneaInParallel(self.num_threads, pool, q_t, qd_t, qdd_t).reshape(q_t.shape).T

    def torque(self, q: np.ndarray, qd: np.ndarray, qdd: np.ndarray, payload_kg: float) -> np.ndarray:
        """SPEC section 2 torque at one payload, (N, 7): equal to tau0 + m b (RNEA is linear in the
        payload's mass) at half the cost of `affine_torque`."""
        return self.rigid_body_torque(q, qd, qdd, payload_kg) + friction_torque(np.atleast_2d(qd))

    def static_torque(self, q: np.ndarray, payload_kg: float) -> np.ndarray:
        """Static torque (gravity and payload at rest; friction is zero at rest) of states q (N, 7) in
        one batched RNEA on the model carrying the payload: (N, 7)."""
        q = np.atleast_2d(np.asarray(q, dtype=float))
        zero = np.zeros_like(q)
        return self.rigid_body_torque(q, zero, zero, payload_kg)

    def static_torque_gradient(self, q: np.ndarray, w: np.ndarray, payload_kg: float,
                               static: np.ndarray | None = None, step_rad: float = 1e-7) -> np.ndarray:
        """grad_q (w . g(q)) for states q (N, 7) and weights w (N, 7), with g the static torque
        (gravity and payload at rest): (N, 7). g is the gradient of the potential energy, so its
        Jacobian is symmetric and grad = J(q) w is the derivative of g along w: a forward difference
        (steps of `step_rad` on the largest weight; 3e-7 relative to Pinocchio's analytic derivatives)
        in one batched RNEA, from `static` = g(q) when the caller has it, instead of one Jacobian per
        state."""
        q = np.atleast_2d(np.asarray(q, dtype=float))
        w = np.atleast_2d(np.asarray(w, dtype=float))
        eps = step_rad / np.maximum(np.abs(w).max(axis=1, keepdims=True), 1e-300)
        states = q + eps * w if static is not None else np.concatenate([q + eps * w, q])
        g = self.static_torque(states, payload_kg)
        base = np.atleast_2d(static) if static is not None else g[len(q):]
        return (g[: len(q)] - base) / eps

    def payload_pool(self, payload_kg: float) -> pin.ModelPool:
        """Model pool of the arm with a `payload_kg` point mass at the TCP (the last POOL_CACHE kept)."""
        m = float(payload_kg)
        if self._payload_pools and next(reversed(self._payload_pools)) == m:  # the usual case: the same again
            return self._payload_pools[m]
        pool = self._payload_pools.pop(m, None)
        if pool is None:
            pool = pin.ModelPool(with_tcp_point_mass(self.panda.model, self.panda.tcp_frame_id, m), self._pool_size)
        self._payload_pools[m] = pool  # most recent last
        while len(self._payload_pools) > POOL_CACHE:
            self._payload_pools.pop(next(iter(self._payload_pools)))
        return pool


def sample_and_midpoint_states(t: np.ndarray, q: np.ndarray, qd: np.ndarray, qdd: np.ndarray):
    """States at which SPEC 6.6 checks torque: every sample (with its qdd) followed by every interval
    midpoint ((q_i+q_i+1)/2, (qd_i+qd_i+1)/2, a_i) with a_i = (qd_i+1 - qd_i)/dt."""
    dt = np.diff(t)[:, None]
    a = np.diff(qd, axis=0) / dt
    qm = 0.5 * (q[1:] + q[:-1])
    qdm = 0.5 * (qd[1:] + qd[:-1])
    return np.vstack([q, qm]), np.vstack([qd, qdm]), np.vstack([qdd, a])


def max_supported_payload(tau0: np.ndarray, b: np.ndarray, tau_max: np.ndarray = TAU_MAX) -> float:
    """Largest m >= 0 with |tau0 + m b| <= tau_max everywhere (SPEC section 2); -1 if m = 0 fails.

    Each element bounds m from above by (tau_max - tau0)/b where b > 0 and by (-tau_max - tau0)/b
    where b < 0; elements with b == 0 do not depend on m."""
    if np.any(np.abs(tau0) > tau_max):
        return -1.0
    with np.errstate(divide="ignore", invalid="ignore"):
        upper = np.where(b > 0, (tau_max - tau0) / b, np.where(b < 0, (-tau_max - tau0) / b, np.inf))
    return float(np.min(upper))


def static_capacity(q: np.ndarray, dynamics: PayloadDynamics, tau_max: np.ndarray = TAU_MAX) -> float:
    """Largest payload the arm can hold at rest at every configuration of q ((7,) or (K, 7)): gravity
    only, friction is zero at rest; -1 if one of them cannot even hold itself."""
    q = np.atleast_2d(q)
    zero = np.zeros_like(q)
    tau0, b = dynamics.affine_torque(q, zero, zero)
    return max_supported_payload(tau0, b, tau_max)


def trajectory_max_payload(dynamics: PayloadDynamics, t, q, qd, qdd) -> float:
    """Exact maximum supported payload of a trajectory, over samples and interval midpoints."""
    states = sample_and_midpoint_states(np.asarray(t), np.asarray(q), np.asarray(qd), np.asarray(qdd))
    return states_max_payload(dynamics, states)


def states_max_payload(dynamics: PayloadDynamics, states) -> float:
    """The same from the (q, qd, qdd) check states of `sample_and_midpoint_states`: the largest m with
    |tau0 + m b| <= tau_max at all of them."""
    return max_supported_payload(*dynamics.affine_torque(*states))
