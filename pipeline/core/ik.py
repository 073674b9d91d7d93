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


def approach_pose(xyz, approach, roll: float = 0.0) -> pin.SE3:
    """TCP pose at `xyz` whose z axis (the direction the fingers point, the way the gripper moves in to
    reach the place) is `approach` (world frame, normalized here), turned by `roll` about it. Roll 0
    puts the TCP x axis along the component of world up perpendicular to the approach (world x when
    the approach is vertical), so for a horizontal approach the fingers close horizontally and for a
    top-down one `roll` plays the role of a yaw."""
    z = np.asarray(approach, dtype=float)
    z = z / np.linalg.norm(z)
    up = np.array([0.0, 0.0, 1.0]) if abs(z[2]) < 0.95 else np.array([1.0, 0.0, 0.0])
    x = up - z * (up @ z)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    rot = np.column_stack([x, y, z]) @ pin.utils.rotate("z", float(roll))
    return pin.SE3(rot, np.asarray(xyz, dtype=float))


def ik_solutions(target: pin.SE3, rng: np.random.Generator, panda: Panda | None = None, *,
                 seed_q: np.ndarray | None = None, restarts: int = 20, iters: int = 150,
                 tol: float = 1e-5, damping: float = 1e-4, restart_noise: float = 0.6):
    """Every joint configuration within limits whose TCP is at `target` (6D error < tol), one per
    restart that converges, yielded as found (lazily: a caller that stops early draws no more noise
    from `rng`).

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
                    yield q
                break
            jac = pin.computeFrameJacobian(model, data, q, fid, pin.LOCAL)
            jac = -pin.Jlog6(i_m_d.inverse()) @ jac
            dq = -jac.T @ np.linalg.solve(jac @ jac.T + damping * np.eye(6), err)
            q = np.clip(q + dq, Q_MIN, Q_MAX)


def solve_ik(target: pin.SE3, rng: np.random.Generator, panda: Panda | None = None, *,
             seed_q: np.ndarray | None = None, restarts: int = 20, iters: int = 150,
             tol: float = 1e-5, damping: float = 1e-4, restart_noise: float = 0.6):
    """Joint configuration within limits whose TCP is at `target` (6D error < tol), or None: the first
    of `ik_solutions` (same restarts, same draws from `rng`)."""
    return next(ik_solutions(target, rng, panda, seed_q=seed_q, restarts=restarts, iters=iters, tol=tol,
                             damping=damping, restart_noise=restart_noise), None)
