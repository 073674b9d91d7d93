"""Shared fixtures: the SPEC reference vectors and an independent torque model (SPEC sections 1-2).

The reference torque is built here from `example-robot-data` and Pinocchio directly (not through
`pipeline.core.robot`), with the SPEC friction table written out, so that tests comparing against
it check the project's model rather than restate it."""

from __future__ import annotations

import json
from pathlib import Path

import example_robot_data as erd
import numpy as np
import pinocchio as pin
import pyarrow.parquet as pq
import pytest

SPEC_DIR = Path(__file__).parent / "data" / "spec_vectors"

# SPEC section 1 tables, copied by hand.
SPEC_TAU_MAX = np.array([87.0, 87.0, 87.0, 87.0, 12.0, 12.0, 12.0])
SPEC_PHI1 = np.array([0.54615, 0.87224, 0.64068, 1.2794, 0.83904, 0.30301, 0.56489])
SPEC_PHI2 = np.array([5.1181, 9.0657, 10.136, 5.5903, 8.3469, 17.133, 10.336])
SPEC_PHI3 = np.array([0.039533, 0.025882, -0.04607, 0.036194, 0.026226, -0.021047, 0.0035526])


def spec_friction(qd: np.ndarray) -> np.ndarray:
    """tau_f(qd) = phi1 / (1 + exp(-phi2 (qd + phi3))) - phi1 / (1 + exp(-phi2 phi3)), per joint."""
    out = np.empty(7)
    for j in range(7):
        p1, p2, p3 = SPEC_PHI1[j], SPEC_PHI2[j], SPEC_PHI3[j]
        out[j] = p1 / (1.0 + np.exp(-p2 * (qd[j] + p3))) - p1 / (1.0 + np.exp(-p2 * p3))
    return out


class ReferenceTorque:
    """Per-sample RNEA of the 7-DoF Panda with a point mass m appended at panda_hand_tcp, plus friction."""

    tau_max = SPEC_TAU_MAX
    friction = staticmethod(spec_friction)

    def __init__(self):
        robot = erd.load("panda")
        full = robot.model
        q_lock = pin.neutral(full)
        finger_ids = [full.getJointId("panda_finger_joint1"), full.getJointId("panda_finger_joint2")]
        for jid in finger_ids:
            q_lock[full.joints[jid].idx_q] = 0.04
        self.arm = pin.buildReducedModel(full, finger_ids, q_lock)
        self.arm.gravity = pin.Motion(np.array([0.0, 0.0, -9.81]), np.zeros(3))
        assert self.arm.nq == 7
        self.tcp_id = self.arm.getFrameId("panda_hand_tcp")
        self._models: dict[float, tuple[pin.Model, pin.Data]] = {}

    def model_with_mass(self, m: float) -> tuple[pin.Model, pin.Data]:
        if m not in self._models:
            model = pin.Model(self.arm)
            if m != 0.0:
                frame = model.frames[self.tcp_id]
                model.appendBodyToJoint(frame.parentJoint, pin.Inertia(m, np.zeros(3), np.zeros((3, 3))),
                                        frame.placement)
            self._models[m] = (model, model.createData())
        return self._models[m]

    def torque(self, q, qd, qdd, m: float) -> np.ndarray:
        """(N, 7) joint torques of states (N, 7) carrying m kg, friction included."""
        model, data = self.model_with_mass(float(m))
        q, qd, qdd = (np.atleast_2d(np.asarray(x, dtype=float)) for x in (q, qd, qdd))
        return np.array([pin.rnea(model, data, q[i], qd[i], qdd[i]) + spec_friction(qd[i]) for i in range(len(q))])

    @staticmethod
    def check_states(t, q, qd, qdd):
        """Samples (with qdd) followed by interval midpoints (SPEC 6.6), computed independently."""
        t, q, qd, qdd = (np.asarray(x, dtype=float) for x in (t, q, qd, qdd))
        qs, qds, qdds = list(q), list(qd), list(qdd)
        for i in range(len(t) - 1):
            dt = t[i + 1] - t[i]
            qs.append(0.5 * (q[i] + q[i + 1]))
            qds.append(0.5 * (qd[i] + qd[i + 1]))
            qdds.append((qd[i + 1] - qd[i]) / dt)
        return np.array(qs), np.array(qds), np.array(qdds)


@pytest.fixture(scope="session")
def reference_torque() -> ReferenceTorque:
    return ReferenceTorque()


@pytest.fixture(scope="session")
def spec_tasks():
    """Task id -> Task, from the reference task file."""
    from pipeline.core.tasks import load_tasks

    return {t.id: t for t in load_tasks(SPEC_DIR / "tasks.json")}


@pytest.fixture(scope="session")
def spec_tasks_json() -> dict:
    return json.loads((SPEC_DIR / "tasks.json").read_text(encoding="utf-8"))


@pytest.fixture(scope="session")
def spec_rows() -> list[dict]:
    return pq.read_table(SPEC_DIR / "trajectories.parquet").to_pylist()


@pytest.fixture(scope="session")
def dynamics():
    """The project's payload dynamics (one Pinocchio model for the whole run)."""
    from pipeline.core.dynamics import PayloadDynamics

    return PayloadDynamics()


@pytest.fixture(scope="session")
def validator(dynamics):
    """The SPEC section 6 validator on the shared dynamics."""
    from pipeline.core.validity import Validator

    return Validator(dynamics)


@pytest.fixture(scope="session")
def tiny_dataset(tmp_path_factory):
    """A dataset folder of 6 tabletop tasks (seed 5, one shard), made by the data stages, for tests
    that train on real rows; read-only."""
    from pipeline.data.generate import generate
    from pipeline.data.stages import DataParams

    root = tmp_path_factory.mktemp("tiny") / "ds"
    generate(DataParams(seed=5, n_tasks=6, shard_size=6, workers=1), root, progress=False)
    return root
