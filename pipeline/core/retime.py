"""Uniform time stretching: t -> r t, qd -> qd / r, qdd -> qdd / r^2 (positions unchanged).

The smallest r >= 1 that brings sampled velocities, accelerations and the accelerations implied by
the velocities inside a fraction of the limits; a stretch keeps SPEC 6.4 consistency (the trapezoid
residual is unchanged while its bound grows with r^2).
"""

from __future__ import annotations

import numpy as np

from pipeline.core.robot import QD_MAX, QDD_MAX


def stretch(t, qd, qdd, r: float):
    return np.asarray(t) * r, np.asarray(qd) / r, np.asarray(qdd) / r**2


def kinematic_stretch_factor(t, qd, qdd, limit_scale: float = 1.0) -> float:
    """Smallest r >= 1 with |qd|/r, |qdd|/r^2 and |diff(qd)/dt|/r^2 within limit_scale x limits."""
    t, qd, qdd = np.asarray(t), np.asarray(qd), np.asarray(qdd)
    a = np.diff(qd, axis=0) / np.diff(t)[:, None]
    r_v = np.max(np.abs(qd) / (limit_scale * QD_MAX))
    r_a = np.sqrt(np.max(np.abs(qdd) / (limit_scale * QDD_MAX)))
    r_i = np.sqrt(np.max(np.abs(a) / (limit_scale * QDD_MAX)))
    return float(max(1.0, r_v, r_a, r_i))


def _speed_sq_bound(static: np.ndarray, dyn: np.ndarray, limit: np.ndarray) -> float:
    """Largest u^2 >= 0 with |static + u^2 dyn| <= limit at every element (0 when static alone exceeds
    it somewhere): static + u^2 dyn moves linearly in u^2, towards the limit on dyn's side."""
    room = np.where(dyn > 0, limit - static, limit + static)
    with np.errstate(divide="ignore", invalid="ignore"):
        bound = np.where(dyn != 0, room / np.abs(dyn), np.where(room >= 0, np.inf, 0.0))
    return max(float(np.min(bound)), 0.0)


def minimal_duration(q, dq, ddq, payload_kg: float, dynamics, limit_scale: float = 1.0,
                     grid: int = 8, rounds: int = 6) -> float:
    """Smallest duration T of a profile in normalized time (q(tau), q'(tau), q''(tau) on a uniform
    tau grid over [0, 1]) such that, with qd = q'/T and qdd = q''/T^2, velocities, accelerations and
    the SPEC section 2 torque (samples and interval midpoints) stay within limit_scale x limits.

    RNEA(q, v/T, a/T^2) = G(q) + (RNEA(q, v, a) - G(q)) / T^2, so torque is evaluated from two batched
    RNEA calls (on the model carrying the payload) for any T, plus friction at v/T. Without friction
    the largest speed u = 1/T is closed form; friction is smaller than phi1 per joint, so the bound
    with the limits reduced by phi1 is feasible everywhere below it and the bound with them raised by
    phi1 infeasible above it. The first infeasible speed between the two is bracketed on a grid of
    `grid` speeds per round, vectorized (8^6: 4e-6 of that bracket), and the feasible end returned.
    Returns inf when even T -> inf (static torque) violates the limit."""
    from pipeline.core.dynamics import sample_and_midpoint_states
    from pipeline.core.robot import FRICTION_PHI1, TAU_MAX, friction_torque

    q, dq, ddq = (np.asarray(x, dtype=float) for x in (q, dq, ddq))
    n = len(q)
    qs, vs, accs = sample_and_midpoint_states(np.arange(n) / (n - 1.0), q, dq, ddq)
    # midpoint acceleration from the velocities: in tau units, (v_i+1 - v_i) / h
    static = dynamics.static_torque(qs, payload_kg)
    dyn = dynamics.rigid_body_torque(qs, vs, accs, payload_kg) - static
    limit = limit_scale * TAU_MAX
    if np.any(np.abs(static) > limit):
        return float("inf")
    u_v = np.min(limit_scale * QD_MAX / np.maximum(np.max(np.abs(np.vstack([dq, vs])), axis=0), 1e-12))
    u_a = np.sqrt(np.min(limit_scale * QDD_MAX / np.maximum(np.max(np.abs(np.vstack([ddq, accs])), axis=0), 1e-12)))
    hi = min(u_v, u_a, np.sqrt(_speed_sq_bound(static, dyn, limit + FRICTION_PHI1)))
    lo = min(np.sqrt(_speed_sq_bound(static, dyn, limit - FRICTION_PHI1)), hi)

    # only states where |static + u^2 dyn| can exceed limit - phi1 for some u <= hi can be infeasible
    # (it is linear in u^2: its largest magnitude on [0, hi] is at u = 0 or u = hi)
    reach = np.maximum(np.abs(static), np.abs(static + hi * hi * dyn))
    rows = np.flatnonzero(np.any(reach > limit - FRICTION_PHI1, axis=1))
    static, dyn, vs = static[rows], dyn[rows], vs[rows]

    def feasible(u: np.ndarray) -> np.ndarray:  # (G,) speeds -> (G,) all torques within the limit
        uu = u[:, None, None]
        return np.all(np.abs(static + uu * uu * dyn + friction_torque(uu * vs)) <= limit, axis=(1, 2))

    ok_hi, ok_lo = feasible(np.array([hi, lo]))
    if ok_hi:
        return 1.0 / hi
    if not ok_lo:  # rounding at the closed-form bound: bracket from rest instead
        lo = 0.0
    for _ in range(rounds):  # grid refinement: the bracket shrinks by `grid` per vectorized round
        u = lo + (hi - lo) * np.arange(1, grid + 1) / grid
        bad = np.flatnonzero(~feasible(u))
        j = int(bad[0]) if len(bad) else grid - 1
        lo, hi = (u[j - 1] if j > 0 else lo), u[j]
    return 1.0 / lo if lo > 0 else float("inf")
