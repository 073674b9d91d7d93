"""Stage `time`: TOPP-RA time parameterization under velocity, acceleration and payload torque limits.

The path is a clamped cubic spline through the densified waypoints (rest-to-rest ends); the torque
constraint is the SPEC section 2 model at a target payload, its coefficients computed in one batched
RNEA per gridpoint set. Velocity-dependent friction is not representable in TOPP-RA's form, so the
torque bound is reduced by the largest friction torque any admissible velocity can produce; the
exact label is computed afterwards anyway (stage `label`).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np
import toppra as ta
import toppra.algorithm as algo
import toppra.constraint as constraint

from pipeline.core.dynamics import PayloadDynamics
from pipeline.core.retime import kinematic_stretch_factor, stretch
from pipeline.core.scene import arc_length_knots
from pipeline.core.robot import QD_MAX, QDD_MAX, TAU_MAX, friction_torque

logging.getLogger("toppra").setLevel(logging.ERROR)  # failures are returned as None and counted
FRICTION_BOUND = np.max(np.abs(friction_torque(np.linspace(-1.0, 1.0, 2001)[:, None] * QD_MAX)), axis=0)


@dataclass(frozen=True)
class TimingConfig:
    samples: int = 64  # N samples of the output trajectory, uniform in time
    gridpoints: int = 60  # minimum TOPP-RA gridpoints along the path
    grid_error: float = 1e-3  # gridpoints refined until the path's interpolation error is below this
    limit_scale: float = 1.0  # fraction of velocity, acceleration and torque limits used


@dataclass
class TimedTrajectory:
    t: np.ndarray
    q: np.ndarray
    qd: np.ndarray
    qdd: np.ndarray


class PayloadTorqueConstraint(constraint.JointTorqueConstraint):
    """|tau(q, qd, qdd; m)| <= tau_lim with the batched Pinocchio payload model."""

    def __init__(self, dynamics: PayloadDynamics, payload_kg: float, tau_lim: np.ndarray):
        super().__init__(None, np.stack([-tau_lim, tau_lim], axis=1), np.zeros(len(tau_lim)),
                         constraint.DiscretizationType.Interpolation)
        self.dynamics, self.payload_kg = dynamics, payload_kg

    def compute_constraint_params(self, path, gridpoints):
        p, ps, pss = path.eval(gridpoints), path.evald(gridpoints), path.evaldd(gridpoints)
        zero = np.zeros_like(p)
        m = self.payload_kg
        rnea = self.dynamics.rigid_body_torque
        c = rnea(p, zero, zero, m)
        a = rnea(p, zero, ps, m) - c
        b = rnea(p, ps, pss, m) - c
        dof = path.dof
        F = np.vstack([np.eye(dof), -np.eye(dof)])
        g = np.concatenate([self.tau_lim[:, 1], -self.tau_lim[:, 0]])
        return constraint.canlinear_colloc_to_interpolate(a, b, c, F, g, None, None, gridpoints, identical=True)


def time_path(waypoints: np.ndarray, payload_kg: float | None, dynamics: PayloadDynamics,
              config: TimingConfig = TimingConfig()) -> TimedTrajectory | None:
    """Time-optimal rest-to-rest trajectory along the waypoints, or None when TOPP-RA fails.
    `payload_kg=None` leaves out the torque constraint (velocity and acceleration only)."""
    knots = arc_length_knots(waypoints)
    if knots is None:
        return None
    waypoints, s = knots
    path = ta.SplineInterpolator(s, waypoints, bc_type="clamped")
    grid = ta.interpolator.propose_gridpoints(path, max_err_threshold=config.grid_error,
                                             min_nb_points=config.gridpoints)
    ends = np.geomspace(1e-4, 0.05, 12)  # the clamped ends stall the path: refine the grid there
    grid = np.unique(np.concatenate([grid, ends, 1.0 - ends]))
    k = config.limit_scale
    cons = [constraint.JointVelocityConstraint(np.stack([-k * QD_MAX, k * QD_MAX], axis=1)),
            constraint.JointAccelerationConstraint(np.stack([-k * QDD_MAX, k * QDD_MAX], axis=1),
                                                   constraint.DiscretizationType.Interpolation)]
    if payload_kg is not None:
        tau_lim = k * TAU_MAX - FRICTION_BOUND
        cons.append(PayloadTorqueConstraint(dynamics, payload_kg, tau_lim))
    instance = algo.TOPPRA(cons, path, gridpoints=grid, parametrizer="ParametrizeConstAccel")
    try:
        traj = instance.compute_trajectory(0.0, 0.0)
    except Exception:  # toppra raises on numerically degenerate paths; treat as a timing failure
        return None
    if traj is None or not np.isfinite(traj.duration) or traj.duration <= 0:
        return None
    t = np.linspace(0.0, traj.duration, config.samples)
    q, qd, qdd = traj.eval(t), traj.evald(t), traj.evaldd(t)
    q[0], q[-1] = waypoints[0], waypoints[-1]
    qd[0] = qd[-1] = 0.0
    # TOPP-RA holds the limits at gridpoints; a uniform stretch removes what slips in between
    r = kinematic_stretch_factor(t, qd, qdd, config.limit_scale)
    t, qd, qdd = stretch(t, qd, qdd, r)
    return TimedTrajectory(t, q, qd, qdd)
