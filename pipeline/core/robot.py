"""The Franka Panda of SPEC section 1: 7-DoF model, limits, Gaz et al. friction, payload body."""

from __future__ import annotations

import functools
from dataclasses import dataclass

import example_robot_data as erd
import numpy as np
import pinocchio as pin

NDOF = 7
Q_MIN = np.array([-2.8973, -1.7628, -2.8973, -3.0718, -2.8973, -0.0175, -2.8973])
Q_MAX = np.array([2.8973, 1.7628, 2.8973, -0.0698, 2.8973, 3.7525, 2.8973])
QD_MAX = np.array([2.175, 2.175, 2.175, 2.175, 2.61, 2.61, 2.61])
QDD_MAX = np.array([15.0, 7.5, 10.0, 12.5, 15.0, 20.0, 20.0])
TAU_MAX = np.array([87.0, 87.0, 87.0, 87.0, 12.0, 12.0, 12.0])

# Gaz et al. 2019 friction: tau_f(qd) = phi1/(1+exp(-phi2(qd+phi3))) - phi1/(1+exp(-phi2 phi3))
FRICTION_PHI1 = np.array([0.54615, 0.87224, 0.64068, 1.2794, 0.83904, 0.30301, 0.56489])
FRICTION_PHI2 = np.array([5.1181, 9.0657, 10.136, 5.5903, 8.3469, 17.133, 10.336])
FRICTION_PHI3 = np.array([0.039533, 0.025882, -0.04607, 0.036194, 0.026226, -0.021047, 0.0035526])

GRAVITY = 9.81
FINGER_OPENING = 0.04
NOMINAL_PAYLOAD_KG = 3.0
TCP_FRAME = "panda_hand_tcp"
ARM_JOINTS = [f"panda_joint{i}" for i in range(1, 8)]


def friction_torque(qd: np.ndarray) -> np.ndarray:
    """Gaz et al. joint friction for velocities of shape (..., 7); zero at rest."""
    qd = np.asarray(qd, dtype=float)
    return FRICTION_PHI1 / (1.0 + np.exp(-FRICTION_PHI2 * (qd + FRICTION_PHI3))) - FRICTION_PHI1 / (
        1.0 + np.exp(-FRICTION_PHI2 * FRICTION_PHI3)
    )


@dataclass(frozen=True)
class Panda:
    """Reduced 7-DoF Panda: `model` (arm), `model_unit_payload` (arm + 1 kg point mass at the TCP),
    the collision and visual geometry models reduced alongside, and the file paths they came from."""

    model: pin.Model
    model_unit_payload: pin.Model
    collision_model: pin.GeometryModel
    visual_model: pin.GeometryModel
    urdf_path: str
    srdf_path: str
    tcp_frame_id: int
    default_q: np.ndarray

    def tcp_pose(self, q: np.ndarray) -> pin.SE3:
        data = self.model.createData()
        pin.framesForwardKinematics(self.model, data, np.asarray(q, dtype=float))
        return data.oMf[self.tcp_frame_id].copy()


def _srdf_default_q(full_model: pin.Model, srdf_path: str) -> np.ndarray:
    pin.loadReferenceConfigurations(full_model, srdf_path, False)
    return np.array(full_model.referenceConfigurations["default"], dtype=float)


def with_tcp_point_mass(model: pin.Model, tcp_frame_id: int, mass_kg: float) -> pin.Model:
    """A copy of `model` carrying a point mass of `mass_kg` at the TCP frame (SPEC section 2's payload)."""
    out = pin.Model(model)
    tcp = out.frames[tcp_frame_id]
    out.appendBodyToJoint(tcp.parentJoint, pin.Inertia(float(mass_kg), np.zeros(3), np.zeros((3, 3))), tcp.placement)
    return out


@functools.lru_cache(maxsize=1)
def load_panda() -> Panda:
    """Load the Panda of SPEC section 1 (cached per process)."""
    robot, _, urdf_path, srdf_path = erd.load_full("panda")
    full = robot.model
    q_ref = _srdf_default_q(full, srdf_path)
    finger_ids = [full.getJointId(n) for n in ("panda_finger_joint1", "panda_finger_joint2")]
    for jid in finger_ids:
        q_ref[full.joints[jid].idx_q] = FINGER_OPENING
    model, (collision_model, visual_model) = pin.buildReducedModel(
        full, [robot.collision_model, robot.visual_model], finger_ids, q_ref
    )
    model.gravity = pin.Motion(np.array([0.0, 0.0, -GRAVITY]), np.zeros(3))
    assert model.nq == NDOF, model.nq

    collision_model.addAllCollisionPairs()
    pin.removeCollisionPairs(model, collision_model, srdf_path)

    tcp_frame_id = model.getFrameId(TCP_FRAME)
    model_unit_payload = with_tcp_point_mass(model, tcp_frame_id, 1.0)
    default_q = np.array(q_ref[:NDOF])
    return Panda(
        model=model,
        model_unit_payload=model_unit_payload,
        collision_model=collision_model,
        visual_model=visual_model,
        urdf_path=urdf_path,
        srdf_path=srdf_path,
        tcp_frame_id=tcp_frame_id,
        default_q=default_q,
    )
