"""Uniform time scaling of a normalized-time profile: `minimal_duration` returns the shortest duration
at which sampled velocities, accelerations and the SPEC 2 torque (samples and midpoints) fit the
limits, checked here against Pinocchio's torque of the stretched trajectory."""

from __future__ import annotations

import numpy as np
import pytest

from pipeline.core.dynamics import PayloadDynamics, sample_and_midpoint_states, static_capacity
from pipeline.core.retime import minimal_duration
from pipeline.core.robot import QD_MAX, QDD_MAX, TAU_MAX, load_panda

N = 64


def quintic_profile(q0, q1):
    s = np.linspace(0.0, 1.0, N)[:, None]
    d = q1 - q0
    return (q0 + d * (10 * s**3 - 15 * s**4 + 6 * s**5), d * (30 * s**2 - 60 * s**3 + 30 * s**4),
            d * (60 * s - 180 * s**2 + 120 * s**3))


def worst_ratio(q, dq, ddq, duration, payload, dyn):
    t = np.linspace(0.0, duration, N)
    qd, qdd = dq / duration, ddq / duration**2
    tau = dyn.torque(*sample_and_midpoint_states(t, q, qd, qdd), payload)
    a = np.diff(qd, axis=0) / np.diff(t)[:, None]
    return max(np.max(np.abs(tau) / TAU_MAX), np.max(np.abs(qd) / QD_MAX), np.max(np.abs(qdd) / QDD_MAX),
               np.max(np.abs(a) / QDD_MAX)), np.max(np.abs(tau) / TAU_MAX)


@pytest.fixture(scope="module")
def dyn():
    return PayloadDynamics()


@pytest.mark.parametrize("fraction", [0.0, 0.5, 0.985])
def test_shortest_duration_within_the_limits(dyn, fraction):
    q0 = load_panda().default_q.copy()
    q1 = q0 + np.array([1.2, 0.4, -0.5, 0.6, 0.8, -0.5, 1.0])
    q, dq, ddq = quintic_profile(q0, q1)
    payload = fraction * static_capacity(q, dyn)  # up to the payload the path can just hold at rest
    scale = 0.995
    t_min = minimal_duration(q, dq, ddq, payload, dyn, scale)
    assert np.isfinite(t_min) and t_min > 0
    ratio, _ = worst_ratio(q, dq, ddq, t_min, payload, dyn)
    assert ratio <= scale * (1 + 1e-9)
    faster, _ = worst_ratio(q, dq, ddq, t_min * (1 - 1e-5), payload, dyn)
    assert faster > scale  # any shorter duration breaks a limit: t_min is tight
    coarse = minimal_duration(q, dq, ddq, payload, dyn, scale, rounds=3)  # the diffusion sampler's search
    assert t_min <= coarse <= t_min * (1 + 2e-3)
    assert worst_ratio(q, dq, ddq, coarse, payload, dyn)[0] <= scale * (1 + 1e-9)


def out_and_back_profile(q0, q1):
    """q0 -> q1 -> q0: at rest and accelerating hardest at q1, where the static torque peaks."""
    s = np.linspace(0.0, 1.0, N)[:, None]
    d = q1 - q0
    return (q0 + d * np.sin(np.pi * s) ** 2, d * np.pi * np.sin(2 * np.pi * s),
            d * 2 * np.pi**2 * np.cos(2 * np.pi * s))


def test_a_heavier_payload_needs_a_longer_duration(dyn):
    q0 = np.array([0.0, -0.6, 0.0, -2.4, 0.0, 1.8, 0.8])  # folded: holds a lot
    q, dq, ddq = out_and_back_profile(q0, np.array([0.0, 0.6, 0.0, -1.2, 0.0, 1.8, 0.8]))  # reaching out
    cap = static_capacity(q, dyn)
    durations = [minimal_duration(q, dq, ddq, f * cap, dyn, 0.995) for f in (0.0, 0.9, 0.98)]
    assert durations[0] < durations[1] < durations[2]  # the torque limit binds before the kinematic ones
    for f, t_min in zip((0.9, 0.98), durations[1:]):
        _, torque = worst_ratio(q, dq, ddq, t_min, f * cap, dyn)
        assert abs(torque - 0.995) < 1e-5


def test_a_path_that_cannot_hold_the_payload_has_no_duration(dyn):
    q0 = np.array([0.0, 0.8, 0.0, -0.4, 0.0, 1.2, 0.8])  # arm stretched forward
    q, dq, ddq = quintic_profile(q0, q0 + 0.2)
    assert minimal_duration(q, dq, ddq, static_capacity(q, dyn) * 1.05, dyn) == float("inf")
