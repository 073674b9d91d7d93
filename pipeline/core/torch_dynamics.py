"""Differentiable payload dynamics of SPEC section 2 in torch: batched recursive Newton-Euler.

The same model as `pipeline.core.dynamics.PayloadDynamics` (Pinocchio RNEA of the reduced 7-DoF arm,
a point mass m with zero rotational inertia at `panda_hand_tcp` on joint 7, Gaz friction), written with
torch tensor operations so that torques can be differentiated w.r.t. q, qd and qdd, e.g. for guidance
of sampled trajectories. Any leading batch shape (..., 7); the only Python loops are over the 7 joints.

Conventions follow Pinocchio: each body's spatial quantities are expressed in its joint frame at the
joint origin, a motion is (linear v, angular w), a force is (linear f, angular n), joint i's placement
relative to its parent is jointPlacements[i] * Rz(q_i), and gravity enters as the base acceleration
a_0 = -g (so `rnea` returns the torques balancing gravity and inertia). tau = tau0 + m b, where tau0 is
the RNEA of the arm plus friction and b the torque of a 1 kg point mass at the TCP.
"""

from __future__ import annotations

import numpy as np
import torch

from pipeline.core.robot import (
    FRICTION_PHI1,
    FRICTION_PHI2,
    FRICTION_PHI3,
    NDOF,
    TAU_MAX,
    Panda,
    load_panda,
)


def _cross(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    return torch.linalg.cross(a, b, dim=-1)


class TorchPayloadDynamics:
    """Batched, differentiable RNEA + Gaz friction + TCP point-mass payload of the Panda."""

    def __init__(self, dtype=torch.float64, panda: Panda | None = None, device=None):
        panda = panda or load_panda()
        model = panda.model
        self.dtype = dtype
        self.device = torch.device(device) if device is not None else torch.device("cpu")
        tcp = model.frames[panda.tcp_frame_id]
        assert tcp.parentJoint == NDOF, tcp.parentJoint
        self._np = {
            "rot": np.array([model.jointPlacements[i].rotation for i in range(1, NDOF + 1)]),
            "trans": np.array([model.jointPlacements[i].translation for i in range(1, NDOF + 1)]),
            "mass": np.array([model.inertias[i].mass for i in range(1, NDOF + 1)]),
            "lever": np.array([model.inertias[i].lever for i in range(1, NDOF + 1)]),
            "inertia": np.array([model.inertias[i].inertia for i in range(1, NDOF + 1)]),  # about the CoM
            "armature": np.array(model.armature, dtype=float),
            "gravity": np.array(model.gravity.linear, dtype=float),
            "payload_lever": np.array(tcp.placement.translation, dtype=float),  # point mass in joint-7 frame
            "phi1": FRICTION_PHI1,
            "phi2": FRICTION_PHI2,
            "phi3": FRICTION_PHI3,
            "tau_max": TAU_MAX,
        }
        self._cache: dict = {}
        self._c = self._consts(dtype, self.device)

    # ------------------------------------------------------------------ constants per dtype/device
    def _consts(self, dtype, device) -> dict:
        key = (dtype, device)
        if key not in self._cache:
            c = {k: torch.as_tensor(v, dtype=dtype, device=device) for k, v in self._np.items()}
            # rows as tuples of per-joint tensors avoid indexing in the loop
            c["rot_i"] = [c["rot"][i] for i in range(NDOF)]
            c["rotT_i"] = [c["rot"][i].T.contiguous() for i in range(NDOF)]
            c["trans_i"] = [c["trans"][i] for i in range(NDOF)]
            c["mass_i"] = [c["mass"][i] for i in range(NDOF)]
            c["lever_i"] = [c["lever"][i] for i in range(NDOF)]
            c["inertiaT_i"] = [c["inertia"][i].T.contiguous() for i in range(NDOF)]
            c["trans_nonzero"] = [bool(np.any(self._np["trans"][i] != 0.0)) for i in range(NDOF)]
            self._cache[key] = c
        return self._cache[key]

    def _prepare(self, q, qd, qdd):
        q, qd, qdd = (torch.as_tensor(x) for x in (q, qd, qdd))
        dtype = q.dtype if q.is_floating_point() else self.dtype
        q, qd, qdd = (x.to(dtype) for x in (q, qd, qdd))
        q, qd, qdd = torch.broadcast_tensors(q, qd, qdd)
        if q.shape[-1] != NDOF:
            raise ValueError(f"expected states of shape (..., {NDOF}), got {tuple(q.shape)}")
        return q, qd, qdd, self._consts(dtype, q.device)

    # ------------------------------------------------------------------ friction
    def friction(self, qd: torch.Tensor) -> torch.Tensor:
        """Gaz et al. friction (pipeline.core.robot.friction_torque) for qd (..., 7); zero at rest."""
        qd = torch.as_tensor(qd)
        if not qd.is_floating_point():
            qd = qd.to(self.dtype)
        c = self._consts(qd.dtype, qd.device)
        p1, p2, p3 = c["phi1"], c["phi2"], c["phi3"]
        return p1 / (1.0 + torch.exp(-p2 * (qd + p3))) - p1 / (1.0 + torch.exp(-p2 * p3))

    # ------------------------------------------------------------------ RNEA passes
    @staticmethod
    def _rz_t(x: torch.Tensor, cs, sn) -> torch.Tensor:
        """Rz(q)^T x for x (..., 3)."""
        x0, x1, x2 = x.unbind(-1)
        return torch.stack((cs * x0 + sn * x1, cs * x1 - sn * x0, x2), dim=-1)

    @staticmethod
    def _rz(x: torch.Tensor, cs, sn) -> torch.Tensor:
        """Rz(q) x for x (..., 3)."""
        x0, x1, x2 = x.unbind(-1)
        return torch.stack((cs * x0 - sn * x1, sn * x0 + cs * x1, x2), dim=-1)

    @staticmethod
    def _cross_z(w: torch.Tensor, s: torch.Tensor) -> torch.Tensor:
        """w x (0, 0, s) for w (..., 3), s (...)."""
        w0, w1, _ = w.unbind(-1)
        return torch.stack((w1 * s, -w0 * s, torch.zeros_like(s)), dim=-1)

    @staticmethod
    def _add_z(w: torch.Tensor, s: torch.Tensor) -> torch.Tensor:
        """w + (0, 0, s)."""
        w0, w1, w2 = w.unbind(-1)
        return torch.stack((w0, w1, w2 + s), dim=-1)

    def _forward(self, q, qd, qdd, c):
        """Body velocities and accelerations (each in its joint frame) for joints 1..7."""
        batch = q.shape[:-1]
        cs, sn = torch.cos(q), torch.sin(q)
        qd_j, qdd_j = qd.unbind(-1), qdd.unbind(-1)
        cs_j, sn_j = cs.unbind(-1), sn.unbind(-1)
        zero3 = torch.zeros(*batch, 3, dtype=q.dtype, device=q.device)
        v, w = zero3, zero3
        a = (-c["gravity"]).expand(*batch, 3)  # base acceleration -g
        al = zero3
        bodies = []
        for i in range(NDOF):
            rot, p = c["rot_i"][i], c["trans_i"][i]
            if c["trans_nonzero"][i]:
                v_in = v + _cross(w, p.expand_as(w))
                a_in = a + _cross(al, p.expand_as(al))
            else:
                v_in, a_in = v, a
            # rot^T x == x @ rot for row vectors
            w_c = self._rz_t(w @ rot, cs_j[i], sn_j[i])
            v_c = self._rz_t(v_in @ rot, cs_j[i], sn_j[i])
            al_c = self._rz_t(al @ rot, cs_j[i], sn_j[i])
            a_c = self._rz_t(a_in @ rot, cs_j[i], sn_j[i])
            w = self._add_z(w_c, qd_j[i])
            v = v_c
            # a_i = X a_parent + S qdd + v_i x (S qd):  angular w_c x z qd, linear v_i x z qd
            al = self._add_z(al_c + self._cross_z(w_c, qd_j[i]), qdd_j[i])
            a = a_c + self._cross_z(v, qd_j[i])
            bodies.append((v, w, a, al))
        return bodies, cs_j, sn_j

    @staticmethod
    def _body_force(v, w, a, al, mass, lever, inertia_t=None):
        """f = I a + v x* (I v) for a spatial inertia (mass, lever = CoM, inertia about the CoM)."""
        lever = lever.expand_as(w)
        h_l = mass * (v + _cross(w, lever))
        f_l = mass * (a + _cross(al, lever))
        if inertia_t is not None:
            h_a = w @ inertia_t + _cross(lever, h_l)
            f_a = al @ inertia_t + _cross(lever, f_l)
        else:  # point mass
            h_a = _cross(lever, h_l)
            f_a = _cross(lever, f_l)
        # (v, w) x* (h_l, h_a) = (w x h_l, w x h_a + v x h_l)
        return f_l + _cross(w, h_l), f_a + _cross(w, h_a) + _cross(v, h_l)

    def _backward(self, forces, cs_j, sn_j, c):
        """Joint torques (..., 7) from body forces (list of 7 (f_l, f_a) or None), propagated to the base."""
        taus = [None] * NDOF
        f_l = f_a = None
        for i in reversed(range(NDOF)):
            if forces[i] is not None:
                fl_i, fa_i = forces[i]
                f_l = fl_i if f_l is None else f_l + fl_i
                f_a = fa_i if f_a is None else f_a + fa_i
            taus[i] = f_a[..., 2]
            if i > 0:
                # to the parent frame: R = rot Rz(q); (R f_l, R f_a + p x R f_l); rot x == x @ rot^T
                rl = self._rz(f_l, cs_j[i], sn_j[i]) @ c["rotT_i"][i]
                ra = self._rz(f_a, cs_j[i], sn_j[i]) @ c["rotT_i"][i]
                if c["trans_nonzero"][i]:
                    ra = ra + _cross(c["trans_i"][i].expand_as(rl), rl)
                f_l, f_a = rl, ra
        return torch.stack(taus, dim=-1)

    def _arm_forces(self, bodies, c):
        return [self._body_force(*bodies[i], c["mass_i"][i], c["lever_i"][i], c["inertiaT_i"][i])
                for i in range(NDOF)]

    def _payload_force(self, bodies, c):
        one = torch.ones((), dtype=c["mass"].dtype, device=c["mass"].device)
        return self._body_force(*bodies[NDOF - 1], one, c["payload_lever"])

    # ------------------------------------------------------------------ public API
    def rnea(self, q, qd, qdd) -> torch.Tensor:
        """Rigid-body torque of the arm (no payload, no friction): (..., 7)."""
        q, qd, qdd, c = self._prepare(q, qd, qdd)
        bodies, cs_j, sn_j = self._forward(q, qd, qdd, c)
        tau = self._backward(self._arm_forces(bodies, c), cs_j, sn_j, c)
        return tau + c["armature"] * qdd

    def affine(self, q, qd, qdd) -> tuple[torch.Tensor, torch.Tensor]:
        """(tau0, b), each (..., 7): tau(m) = tau0 + m b; tau0 = RNEA of the arm + friction, b = torque of
        a 1 kg point mass at the TCP (its gravity and inertial forces)."""
        q, qd, qdd, c = self._prepare(q, qd, qdd)
        bodies, cs_j, sn_j = self._forward(q, qd, qdd, c)
        tau0 = self._backward(self._arm_forces(bodies, c), cs_j, sn_j, c) + c["armature"] * qdd + self.friction(qd)
        b = self._backward([None] * (NDOF - 1) + [self._payload_force(bodies, c)], cs_j, sn_j, c)
        return tau0, b

    def torque(self, q, qd, qdd, payload_kg) -> torch.Tensor:
        """SPEC section 2 torque with a payload of payload_kg (a float or a tensor broadcastable to the
        batch shape `...`): RNEA of the arm + point mass, plus friction, (..., 7). One backward pass."""
        q, qd, qdd, c = self._prepare(q, qd, qdd)
        bodies, cs_j, sn_j = self._forward(q, qd, qdd, c)
        forces = self._arm_forces(bodies, c)
        m = torch.as_tensor(payload_kg, dtype=q.dtype, device=q.device)
        pl, pa = self._payload_force(bodies, c)
        m = m.unsqueeze(-1) if m.ndim else m
        fl7, fa7 = forces[NDOF - 1]
        forces[NDOF - 1] = (fl7 + m * pl, fa7 + m * pa)
        tau = self._backward(forces, cs_j, sn_j, c)
        return tau + c["armature"] * qdd + self.friction(qd)

    def tau_max(self, dtype=None, device=None) -> torch.Tensor:
        return self._consts(dtype or self.dtype, torch.device(device) if device else self.device)["tau_max"]


def torque_violation_cost(dyn: TorchPayloadDynamics, q: torch.Tensor, dq: torch.Tensor, ddq: torch.Tensor,
                          duration: torch.Tensor, payload_kg, limit_scale: float = 0.95) -> torch.Tensor:
    """Differentiable torque-limit violation of profiles in normalized time.

    q, dq = dq/dtau, ddq = d2q/dtau2 of shape (B, N, 7) on tau in [0, 1], duration (B,) seconds. The
    torque (SPEC section 2, payload_kg) is evaluated at the samples with qd = dq / T, qdd = ddq / T^2;
    returns (B,): sum over samples and joints of relu(|tau| - limit_scale tau_max)^2 / tau_max^2.
    Differentiable w.r.t. q, dq, ddq and duration."""
    duration = torch.as_tensor(duration, dtype=q.dtype, device=q.device)
    T = duration.reshape(*duration.shape, *([1] * (q.ndim - duration.ndim)))
    qd = dq / T
    qdd = ddq / (T * T)
    m = torch.as_tensor(payload_kg, dtype=q.dtype, device=q.device)
    if m.ndim:  # per-batch payload (B,) -> (B, 1) to broadcast over the samples
        m = m.reshape(*m.shape, *([1] * (q.ndim - 1 - m.ndim)))
    tau = dyn.torque(q, qd, qdd, m)
    tau_max = dyn.tau_max(q.dtype, q.device)
    excess = torch.relu(tau.abs() - limit_scale * tau_max)
    return (excess**2 / tau_max**2).sum(dim=tuple(range(duration.ndim, q.ndim)))
