"""Inverse kinematics of the TCP by damped least squares (Pinocchio), with random restarts."""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from pipeline.core.robot import Q_MAX, Q_MIN, Panda, load_panda


def top_down_pose(xyz, yaw: float, panda: Panda | None = None) -> pin.SE3:
    """TCP pose with the gripper pointing straight down: the SRDF `default` orientation yawed about
    world z by `yaw` (SPEC section 3)."""
    panda = panda or load_panda()
    rot0 = panda.tcp_pose(panda.default_q).rotation
    rz = pin.utils.rotate("z", float(yaw))
    return pin.SE3(rz @ rot0, np.asarray(xyz, dtype=float))


def solve_ik(target: pin.SE3, rng: np.random.Generator, panda: Panda | None = None, *,
             seed_q: np.ndarray | None = None, restarts: int = 20, iters: int = 150,
             tol: float = 1e-5, damping: float = 1e-4, restart_noise: float = 0.6):
    """Joint configuration within limits whose TCP is at `target` (6D error < tol), or None.

    The first attempt starts from `seed_q` (default: SRDF default pose), later ones from that seed
    plus uniform noise of `restart_noise` rad, clipped to the limits."""
    panda = panda or load_panda()
    model, data, fid = panda.model, panda.model.createData(), panda.tcp_frame_id
    base = panda.default_q if seed_q is None else np.asarray(seed_q, dtype=float)
    for attempt in range(restarts):
        q = base.copy() if attempt == 0 else np.clip(base + rng.uniform(-restart_noise, restart_noise, 7), Q_MIN, Q_MAX)
        for _ in range(iters):
            pin.framesForwardKinematics(model, data, q)
            i_m_d = data.oMf[fid].actInv(target)
            err = pin.log6(i_m_d).vector
            if np.linalg.norm(err) < tol:
                if np.all(q >= Q_MIN) and np.all(q <= Q_MAX):
                    return q
                break
            jac = pin.computeFrameJacobian(model, data, q, fid, pin.LOCAL)
            jac = -pin.Jlog6(i_m_d.inverse()) @ jac
            dq = -jac.T @ np.linalg.solve(jac @ jac.T + damping * np.eye(6), err)
            q = np.clip(q + dq, Q_MIN, Q_MAX)
    return None
