"""SPEC section 2: the affine payload torque model and the exact maximum supported payload."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pinocchio as pin
import pyarrow.parquet as pq
import pytest

from pipeline.core.dynamics import (
    PayloadDynamics,
    max_supported_payload,
    sample_and_midpoint_states,
    trajectory_max_payload,
)
from pipeline.core.robot import Q_MAX, Q_MIN, QD_MAX, QDD_MAX, friction_torque, load_panda

ROWS = pq.read_table(Path(__file__).parent / "data" / "spec_vectors" / "trajectories.parquet").to_pylist()


@pytest.fixture(scope="module")
def dynamics() -> PayloadDynamics:
    return PayloadDynamics()


def random_states(n: int, seed: int):
    rng = np.random.default_rng(seed)
    return rng.uniform(Q_MIN, Q_MAX, (n, 7)), rng.uniform(-QD_MAX, QD_MAX, (n, 7)), rng.uniform(-QDD_MAX, QDD_MAX, (n, 7))


def rows(case: str) -> list[dict]:
    return [r for r in ROWS if r["case"] == case]


def traj(row):
    return tuple(np.array(row[k], dtype=float) for k in ("t", "q", "qd", "qdd"))


def assert_close_rel(actual, expected, rel):
    """Max-norm relative agreement per sample: |a - e| <= rel * max(1, |e|_inf)."""
    actual, expected = np.atleast_2d(actual), np.atleast_2d(expected)
    scale = np.maximum(1.0, np.max(np.abs(expected), axis=1, keepdims=True))
    err = np.abs(actual - expected) / scale
    assert np.max(err) <= rel, np.max(err)


# ----------------------------------------------------------------------------------------------
# the model itself


def test_friction_matches_spec_formula(reference_torque):
    qd = np.concatenate([random_states(50, 1)[1], np.zeros((1, 7)), np.full((1, 7), 0.01), np.full((1, 7), -3.0)])
    expected = np.array([reference_torque.friction(v) for v in qd])
    np.testing.assert_allclose(friction_torque(qd), expected, rtol=1e-13, atol=1e-15)
    assert np.all(friction_torque(np.zeros(7)) == 0.0)


def test_reduced_model(reference_torque):
    panda = load_panda()
    assert panda.model.nq == 7 and panda.model.nv == 7
    np.testing.assert_allclose(panda.model.gravity.linear, [0.0, 0.0, -9.81])
    # the same kinematics and inertias as the independently reduced model
    q = random_states(5, 2)[0]
    d_ref = reference_torque.arm.createData()
    for qi in q:
        pin.framesForwardKinematics(reference_torque.arm, d_ref, qi)
        np.testing.assert_allclose(panda.tcp_pose(qi).homogeneous, d_ref.oMf[reference_torque.tcp_id].homogeneous,
                                   atol=1e-12)
    assert sum(i.mass for i in panda.model.inertias) == pytest.approx(
        sum(i.mass for i in reference_torque.arm.inertias), rel=1e-12)
    # the unit payload model carries exactly 1 kg more
    assert sum(i.mass for i in panda.model_unit_payload.inertias) == pytest.approx(
        sum(i.mass for i in panda.model.inertias) + 1.0, rel=1e-12)


# ----------------------------------------------------------------------------------------------
# affine_torque against per-sample RNEA with the point mass appended


@pytest.mark.parametrize("m", [0.0, 1.0, 4.2, 11.5])
def test_affine_torque_matches_rnea(dynamics, reference_torque, m):
    q, qd, qdd = random_states(200, seed=42)
    tau0, b = dynamics.affine_torque(q, qd, qdd)
    assert tau0.shape == (200, 7) and b.shape == (200, 7)
    expected = reference_torque.torque(q, qd, qdd, m)
    assert_close_rel(tau0 + m * b, expected, 1e-9)
    assert_close_rel(dynamics.torque(q, qd, qdd, m), expected, 1e-9)


def test_payload_models_cached_and_bounded(reference_torque):
    """`torque` runs on one model per payload (kept for the last POOL_CACHE payloads): every payload,
    evicted and rebuilt ones included, gives the SPEC torque."""
    from pipeline.core.dynamics import POOL_CACHE

    dyn = PayloadDynamics()
    q, qd, qdd = random_states(20, seed=8)
    masses = [0.5 * k for k in range(POOL_CACHE + 3)] + [0.0, 2.5]
    for m in masses:
        assert_close_rel(dyn.torque(q, qd, qdd, m), reference_torque.torque(q, qd, qdd, m), 1e-9)
        assert len(dyn._payload_pools) <= POOL_CACHE
    assert list(dyn._payload_pools)[-1] == 2.5
    assert dyn.torque(q[0], qd[0], qdd[0], 3.0).shape == (1, 7)


def test_affine_torque_rnea_written_out(dynamics, reference_torque):
    """The same check with the 4.2 kg model built inline at the panda_hand_tcp frame placement."""
    panda = load_panda()
    model = pin.Model(panda.model)
    frame = model.frames[model.getFrameId("panda_hand_tcp")]
    assert model.names[frame.parentJoint] == "panda_joint7"
    model.appendBodyToJoint(frame.parentJoint, pin.Inertia(4.2, np.zeros(3), np.zeros((3, 3))), frame.placement)
    data = model.createData()
    q, qd, qdd = random_states(100, seed=3)
    tau0, b = dynamics.affine_torque(q, qd, qdd)
    friction = reference_torque.friction  # the SPEC formula, written out in conftest
    expected = np.array([pin.rnea(model, data, q[i], qd[i], qdd[i]) + friction(qd[i]) for i in range(len(q))])
    assert_close_rel(tau0 + 4.2 * b, expected, 1e-9)


def test_payload_term_at_rest_is_static_gravity(dynamics):
    """At rest the payload term is b = J_v(tcp)^T [0, 0, 9.81]: the static wrench of 1 kg."""
    panda = load_panda()
    q = random_states(20, seed=4)[0]
    z = np.zeros_like(q)
    tau0, b = dynamics.affine_torque(q, z, z)
    data = panda.model.createData()
    for i, qi in enumerate(q):
        J = pin.computeFrameJacobian(panda.model, data, qi, panda.tcp_frame_id, pin.LOCAL_WORLD_ALIGNED)
        np.testing.assert_allclose(b[i], J[:3].T @ np.array([0.0, 0.0, 9.81]), atol=1e-10)
        np.testing.assert_allclose(tau0[i], pin.computeGeneralizedGravity(panda.model, data, qi), atol=1e-10)


@pytest.mark.parametrize("payload_kg", [0.0, 6.0, 9.0])
def test_static_torque_gradient_matches_pinocchio_derivatives(dynamics, payload_kg):
    """The repair's batched gradient J(q)^T w of the static torque equals Pinocchio's analytic gravity
    derivatives of the arm carrying the payload (tau0 + m b at rest), to 1e-6 relative."""
    panda = load_panda()
    q = random_states(25, seed=11)[0]
    w = np.random.default_rng(12).normal(size=q.shape) * np.array([1e-3, 1e-2, 1.0, 0.0, 1e2, 1e-1, 1.0])
    grad = dynamics.static_torque_gradient(q, w, payload_kg)
    z = np.zeros_like(q)
    given = dynamics.static_torque_gradient(q, w, payload_kg, dynamics.torque(q, z, z, payload_kg))
    np.testing.assert_array_equal(given, grad)  # the static torque passed in or computed: the same
    d_arm, d_unit = panda.model.createData(), panda.model_unit_payload.createData()
    for i, qi in enumerate(q):
        j_arm = pin.computeGeneralizedGravityDerivatives(panda.model, d_arm, qi)
        j_unit = pin.computeGeneralizedGravityDerivatives(panda.model_unit_payload, d_unit, qi)
        expected = w[i] @ ((1.0 - payload_kg) * j_arm + payload_kg * j_unit)
        np.testing.assert_allclose(grad[i], expected, rtol=0, atol=1e-6 * np.abs(expected).max())


def test_payload_inertial_forces_count(dynamics):
    """b depends on qdd (the full model, not the static wrench only)."""
    q, qd, qdd = random_states(10, seed=5)
    _, b_moving = dynamics.affine_torque(q, qd, qdd)
    _, b_static = dynamics.affine_torque(q, np.zeros_like(qd), np.zeros_like(qdd))
    assert np.max(np.abs(b_moving - b_static)) > 0.1


def test_affine_torque_single_state_and_threads(dynamics):
    q, qd, qdd = random_states(64, seed=6)
    tau0, b = dynamics.affine_torque(q, qd, qdd)
    t1, b1 = dynamics.affine_torque(q[7], qd[7], qdd[7])
    np.testing.assert_allclose(np.reshape(t1, 7), tau0[7], rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(np.reshape(b1, 7), b[7], rtol=1e-12, atol=1e-12)
    par = PayloadDynamics(num_threads=2, pool_size=2)
    t2, b2 = par.affine_torque(q, qd, qdd)
    np.testing.assert_allclose(t2, tau0, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(b2, b, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("shape", [(7,), (1, 7)])
def test_affine_torque_shapes_single_state(dynamics, shape):
    # pin.rneaInParallel returns a 1-D vector for a batch of one; both outputs must still be (1, 7)
    q, qd, qdd = (x[0].reshape(shape) for x in random_states(1, seed=8))
    tau0, b = dynamics.affine_torque(q, qd, qdd)
    assert tau0.shape == (1, 7)
    assert b.shape == (1, 7)


def test_sample_and_midpoint_states(reference_torque):
    t, q, qd, qdd = traj(rows("valid")[0])
    t = t.copy()
    t[1:] += np.linspace(0.0, 0.05, len(t) - 1)  # uneven dt
    got = sample_and_midpoint_states(t, q, qd, qdd)
    expected = reference_torque.check_states(t, q, qd, qdd)
    for g, e in zip(got, expected):
        assert g.shape == (2 * len(t) - 1, 7)
        np.testing.assert_allclose(g, e, rtol=1e-14, atol=1e-14)


# ----------------------------------------------------------------------------------------------
# the exact maximum supported payload


def bisect_payload(reference_torque, states, hi: float = 60.0, iters: int = 44) -> float:
    """Largest m with |tau(m)| <= tau_max at every state, by bisection on the full RNEA with m appended."""

    def ok(m):
        return bool(np.all(np.abs(reference_torque.torque(*states, m)) <= reference_torque.tau_max))

    if not ok(0.0):
        return -1.0
    lo = 0.0
    assert not ok(hi)
    for _ in range(iters):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if ok(mid) else (lo, mid)
    return lo


BISECT_ROWS = [r for r in ROWS if r["case"] == "valid" and r["task_id"] in ("h424242-0000", "h424242-0004")] + \
    rows("position limit") + rows("start not at rest")


@pytest.mark.parametrize("row", BISECT_ROWS, ids=[f"{r['task_id']}:{r['case']}" for r in BISECT_ROWS])
def test_trajectory_max_payload_against_bisection(dynamics, reference_torque, row):
    t, q, qd, qdd = traj(row)
    label = trajectory_max_payload(dynamics, t, q, qd, qdd)
    states = reference_torque.check_states(t, q, qd, qdd)
    expected = bisect_payload(reference_torque, states)
    assert expected > 0
    assert label == pytest.approx(expected, abs=1e-6)
    assert label == pytest.approx(row["max_payload_kg"], rel=1e-6)


def test_label_is_tight(dynamics, reference_torque):
    """At the label some joint torque sits exactly at its limit (samples or midpoints)."""
    t, q, qd, qdd = traj(rows("valid")[2])
    label = trajectory_max_payload(dynamics, t, q, qd, qdd)
    tau = np.abs(reference_torque.torque(*reference_torque.check_states(t, q, qd, qdd), label))
    assert np.max(tau / reference_torque.tau_max) == pytest.approx(1.0, abs=1e-9)


def test_midpoints_count_in_label(dynamics, reference_torque):
    """The label over samples and midpoints is the smaller of the two labels (here the midpoints bind)."""
    (row,) = [r for r in ROWS if r["case"] == "valid" and r["task_id"] == "h424242-0001"]
    t, q, qd, qdd = traj(row)
    qdd[1:-1] = 0.0  # only the samples' torque depends on the sampled qdd
    n = len(t)
    states = reference_torque.check_states(t, q, qd, qdd)
    on_samples = bisect_payload(reference_torque, tuple(s[:n] for s in states))
    on_midpoints = bisect_payload(reference_torque, tuple(s[n:] for s in states))
    assert on_midpoints < on_samples - 0.5
    assert trajectory_max_payload(dynamics, t, q, qd, qdd) == pytest.approx(on_midpoints, abs=1e-6)


@pytest.mark.parametrize("case", ["velocity limit", "implied acceleration above limit"])
def test_trajectory_max_payload_minus_one(dynamics, reference_torque, case):
    (row,) = rows(case)
    assert row["max_payload_kg"] == -1.0
    t, q, qd, qdd = traj(row)
    tau = np.abs(reference_torque.torque(*reference_torque.check_states(t, q, qd, qdd), 0.0))
    assert np.any(tau > reference_torque.tau_max)  # even without payload
    assert trajectory_max_payload(dynamics, t, q, qd, qdd) == -1.0


def test_max_supported_payload_closed_form():
    tau_max = np.array([5.0, 5.0])
    # b > 0 bounds by (tau_max - tau0)/b, b < 0 by (-tau_max - tau0)/b, b = 0 not at all
    assert max_supported_payload(np.array([[1.0, 0.0]]), np.array([[2.0, 0.0]]), tau_max) == pytest.approx(2.0)
    assert max_supported_payload(np.array([[1.0, 0.0]]), np.array([[-2.0, 0.0]]), tau_max) == pytest.approx(3.0)
    assert max_supported_payload(np.array([[1.0, -4.0]]), np.array([[2.0, -0.5]]), tau_max) == pytest.approx(2.0)
    assert max_supported_payload(np.array([[1.0, -4.0]]), np.array([[0.1, -0.5]]), tau_max) == pytest.approx(2.0)
    assert max_supported_payload(np.array([[1.0], [3.0]]), np.array([[1.0], [1.0]]), tau_max[:1]) == pytest.approx(2.0)
    # exactly at the limit with m = 0: 0, not -1; just beyond: -1
    assert max_supported_payload(np.array([[5.0, 0.0]]), np.array([[1.0, 0.0]]), tau_max) == 0.0
    assert max_supported_payload(np.array([[5.0 + 1e-9, 0.0]]), np.array([[-1.0, 0.0]]), tau_max) == -1.0
    assert max_supported_payload(np.array([[-6.0, 0.0]]), np.array([[-1.0, 0.0]]), tau_max) == -1.0
