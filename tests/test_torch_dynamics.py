"""The differentiable torch payload dynamics agrees with the Pinocchio model of SPEC section 2."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest
import torch

from pipeline.core.dynamics import PayloadDynamics
from pipeline.core.robot import Q_MAX, Q_MIN, QD_MAX, QDD_MAX, TAU_MAX, friction_torque, load_panda
from pipeline.core.torch_dynamics import TorchPayloadDynamics, torque_violation_cost

REL = 1e-6
PAYLOADS = (0.0, 3.0, 9.5)


@pytest.fixture(scope="module")
def dynamics() -> PayloadDynamics:
    return PayloadDynamics()


@pytest.fixture(scope="module")
def tdyn() -> TorchPayloadDynamics:
    return TorchPayloadDynamics(torch.float64)


def random_states(n: int, seed: int):
    rng = np.random.default_rng(seed)
    return (rng.uniform(Q_MIN, Q_MAX, (n, 7)), rng.uniform(-QD_MAX, QD_MAX, (n, 7)),
            rng.uniform(-QDD_MAX, QDD_MAX, (n, 7)))


def rel_err(actual, expected) -> float:
    """max |a - e| / max(1, |e|), elementwise."""
    actual, expected = np.asarray(actual), np.asarray(expected)
    return float(np.max(np.abs(actual - expected) / np.maximum(1.0, np.abs(expected))))


def as_t(*xs, dtype=torch.float64):
    return tuple(torch.tensor(x, dtype=dtype) for x in xs)


def model_with_mass(m: float) -> pin.Model:
    panda = load_panda()
    model = pin.Model(panda.model)
    frame = model.frames[panda.tcp_frame_id]
    model.appendBodyToJoint(frame.parentJoint, pin.Inertia(m, np.zeros(3), np.zeros((3, 3))), frame.placement)
    return model


def quintic_profile(batch: int, n: int = 64):
    """Rest-to-rest quintic in normalized time between two configurations: (q, dq/dtau, d2q/dtau2)."""
    q0 = torch.tensor(load_panda().default_q, dtype=torch.float64)
    q1 = q0 + torch.tensor([1.5, 0.7, -1.0, 0.8, 1.2, 0.5, 1.0], dtype=torch.float64)
    s = torch.linspace(0.0, 1.0, n, dtype=torch.float64)[:, None]
    pos = 10 * s**3 - 15 * s**4 + 6 * s**5
    vel = 30 * s**2 - 60 * s**3 + 30 * s**4
    acc = 60 * s - 180 * s**2 + 120 * s**3
    d = q1 - q0
    rep = lambda x: x.unsqueeze(0).repeat(batch, 1, 1)  # noqa: E731
    return rep(q0 + d * pos), rep(d * vel), rep(d * acc)


# ----------------------------------------------------------------------------------------------
# agreement with Pinocchio


def test_rnea_matches_pinocchio(dynamics, tdyn):
    q, qd, qdd = random_states(500, 0)
    expected = dynamics.rigid_body_torque(q, qd, qdd, 0.0)
    assert rel_err(tdyn.rnea(*as_t(q, qd, qdd)).numpy(), expected) <= REL


def test_friction_matches_robot(tdyn):
    qd = np.concatenate([random_states(200, 1)[1], np.zeros((1, 7)), np.full((1, 7), -3.0)])
    np.testing.assert_allclose(tdyn.friction(torch.tensor(qd)).numpy(), friction_torque(qd), rtol=1e-12, atol=1e-14)
    assert torch.all(tdyn.friction(torch.zeros(7, dtype=torch.float64)) == 0.0)


def test_affine_matches_payload_dynamics(dynamics, tdyn):
    q, qd, qdd = random_states(500, 2)
    tau0, b = dynamics.affine_torque(q, qd, qdd)
    t0, tb = tdyn.affine(*as_t(q, qd, qdd))
    assert rel_err(t0.numpy(), tau0) <= REL
    assert rel_err(tb.numpy(), b) <= REL


@pytest.mark.parametrize("payload", PAYLOADS)
def test_torque_matches_payload_dynamics(dynamics, tdyn, payload):
    q, qd, qdd = random_states(500, 3)
    expected = dynamics.torque(q, qd, qdd, payload)
    assert rel_err(tdyn.torque(*as_t(q, qd, qdd), payload).numpy(), expected) <= REL
    t0, b = tdyn.affine(*as_t(q, qd, qdd))
    assert rel_err((t0 + payload * b).numpy(), expected) <= REL


@pytest.mark.parametrize("payload", PAYLOADS)
def test_torque_matches_independent_reference(reference_torque, tdyn, payload):
    """Against the conftest reference (its own model build, per-sample pin.rnea, SPEC friction table)."""
    q, qd, qdd = random_states(40, 4)
    expected = reference_torque.torque(q, qd, qdd, payload)
    assert rel_err(tdyn.torque(*as_t(q, qd, qdd), payload).numpy(), expected) <= REL


def test_float32_close(dynamics):
    q, qd, qdd = random_states(200, 5)
    got = TorchPayloadDynamics(torch.float32).torque(*as_t(q, qd, qdd, dtype=torch.float32), 3.0)
    assert got.dtype == torch.float32
    assert rel_err(got.double().numpy(), dynamics.torque(q, qd, qdd, 3.0)) <= 1e-4


# ----------------------------------------------------------------------------------------------
# gradients


def test_gradcheck(tdyn):
    q, qd, qdd = (x.requires_grad_(True) for x in as_t(*random_states(2, 6)))
    assert torch.autograd.gradcheck(lambda a, b, c: tdyn.torque(a, b, c, 3.0), (q, qd, qdd), eps=1e-6, atol=1e-5)
    assert torch.autograd.gradcheck(lambda a, b, c: tdyn.affine(a, b, c), (q, qd, qdd), eps=1e-6, atol=1e-5)


def test_jacobian_matches_pinocchio_derivatives(tdyn):
    """Autograd Jacobians vs pin.computeRNEADerivatives of the arm + 3 kg (plus friction's diagonal)."""
    model = model_with_mass(3.0)
    data = model.createData()
    q, qd, qdd = (x[0] for x in random_states(3, 7))
    dq, dv, da = pin.computeRNEADerivatives(model, data, q, qd, qdd)
    da = np.triu(da) + np.triu(da, 1).T  # Pinocchio fills the upper triangle of M
    p2 = np.array([5.1181, 9.0657, 10.136, 5.5903, 8.3469, 17.133, 10.336])
    sig = 1.0 / (1.0 + np.exp(-p2 * (qd + np.array([0.039533, 0.025882, -0.04607, 0.036194, 0.026226,
                                                      -0.021047, 0.0035526]))))
    dv = dv + np.diag(np.array([0.54615, 0.87224, 0.64068, 1.2794, 0.83904, 0.30301, 0.56489]) * p2 * sig * (1 - sig))
    jq, jv, ja = torch.autograd.functional.jacobian(lambda a, b, c: tdyn.torque(a, b, c, 3.0), as_t(q, qd, qdd))
    for got, want in ((jq, dq), (jv, dv), (ja, da)):
        assert rel_err(got.numpy(), want) <= REL


def test_gradients_match_finite_differences_of_pinocchio(dynamics, tdyn):
    """A few entries of d tau / d(q, qd, qdd) against central differences of PayloadDynamics."""
    q, qd, qdd = random_states(4, 8)
    payload, h = 3.0, 1e-6
    xs = [x.requires_grad_(True) for x in as_t(q, qd, qdd)]
    tau = tdyn.torque(*xs, payload)
    rng = np.random.default_rng(9)
    for _ in range(6):
        i, out_j, in_j, which = rng.integers(4), rng.integers(7), rng.integers(7), rng.integers(3)
        grads = torch.autograd.grad(tau[i, out_j], xs, retain_graph=True)
        assert all(g is not None and torch.all(torch.isfinite(g)) for g in grads)
        plus, minus = [np.array(x[i : i + 1]) for x in (q, qd, qdd)], [np.array(x[i : i + 1]) for x in (q, qd, qdd)]
        plus[which][0, in_j] += h
        minus[which][0, in_j] -= h
        fd = (dynamics.torque(*plus, payload)[0, out_j] - dynamics.torque(*minus, payload)[0, out_j]) / (2 * h)
        assert abs(grads[which][i, in_j].item() - fd) <= 1e-5 * max(1.0, abs(fd))


# ----------------------------------------------------------------------------------------------
# shapes


def test_shapes_and_broadcasting(dynamics, tdyn):
    q, qd, qdd = random_states(24, 10)
    flat = dynamics.torque(q, qd, qdd, 3.0)
    tq, tqd, tqdd = as_t(q, qd, qdd)
    assert tdyn.torque(tq, tqd, tqdd, 3.0).shape == (24, 7)
    batched = tdyn.torque(tq.reshape(3, 8, 7), tqd.reshape(3, 8, 7), tqdd.reshape(3, 8, 7), 3.0)
    assert batched.shape == (3, 8, 7)
    assert rel_err(batched.reshape(24, 7).numpy(), flat) <= REL
    t0, b = tdyn.affine(tq.reshape(3, 8, 7), tqd.reshape(3, 8, 7), tqdd.reshape(3, 8, 7))
    assert t0.shape == b.shape == (3, 8, 7)
    assert tdyn.rnea(tq.reshape(2, 3, 4, 7), tqd.reshape(2, 3, 4, 7), tqdd.reshape(2, 3, 4, 7)).shape == (2, 3, 4, 7)
    single = tdyn.torque(tq[0], tqd[0], tqdd[0], 3.0)
    assert single.shape == (7,) and rel_err(single.numpy(), flat[0]) <= REL
    # a payload per batch element, broadcast over the samples
    m = torch.tensor([0.0, 3.0, 9.5], dtype=torch.float64)
    per = tdyn.torque(tq.reshape(3, 8, 7), tqd.reshape(3, 8, 7), tqdd.reshape(3, 8, 7), m[:, None])
    for k in range(3):
        assert rel_err(per[k].numpy(), dynamics.torque(q[8 * k : 8 * k + 8], qd[8 * k : 8 * k + 8],
                                                       qdd[8 * k : 8 * k + 8], float(m[k]))) <= REL
    with pytest.raises(ValueError):
        tdyn.torque(tq[:, :6], tqd[:, :6], tqdd[:, :6], 3.0)


# ----------------------------------------------------------------------------------------------
# guidance cost


def test_cost_matches_numpy_definition(dynamics, tdyn):
    q, dq, ddq = quintic_profile(2, 32)
    duration = torch.tensor([0.5, 0.8], dtype=torch.float64)
    cost = torque_violation_cost(tdyn, q, dq, ddq, duration, 3.0, limit_scale=0.9)
    assert cost.shape == (2,)
    for k in range(2):
        T = float(duration[k])
        tau = dynamics.torque(q[k].numpy(), dq[k].numpy() / T, ddq[k].numpy() / T**2, 3.0)
        want = np.sum(np.maximum(np.abs(tau) - 0.9 * TAU_MAX, 0.0) ** 2 / TAU_MAX**2)
        assert abs(cost[k].item() - want) <= 1e-9 * max(1.0, want)


def test_cost_zero_when_slow_and_positive_when_fast(tdyn):
    q, dq, ddq = quintic_profile(2)
    cost = torque_violation_cost(tdyn, q, dq, ddq, torch.tensor([0.5, 5.0], dtype=torch.float64), 3.0)
    assert cost[0] > 0.0 and cost[1] == 0.0


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
def test_cost_gradient_step_reduces_violation(dtype):
    dyn = TorchPayloadDynamics(dtype)
    q, dq, ddq = (x.to(dtype).requires_grad_(True) for x in quintic_profile(2))
    duration = torch.tensor([0.5, 0.4], dtype=dtype, requires_grad=True)
    cost = torque_violation_cost(dyn, q, dq, ddq, duration, 3.0)
    assert torch.all(cost > 0)
    gq, gdq, gddq, gT = torch.autograd.grad(cost.sum(), (q, dq, ddq, duration))
    assert all(torch.all(torch.isfinite(g)) for g in (gq, gdq, gddq, gT))
    assert torch.all(gT < 0)  # a longer duration lowers the torque
    lr = 1e-2
    with torch.no_grad():
        after = torque_violation_cost(dyn, q - lr * gq, dq - lr * gdq, ddq - lr * gddq, duration, 3.0)
    assert torch.all(after < cost.detach())
