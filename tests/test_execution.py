"""SPEC section 8: the 1 kHz reference stream and the executability check, against the reference
vectors (dense.parquet) and hand-made trajectories that are valid by section 6 but break one limit of
section 8 between their samples."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest
from scipy.interpolate import BPoly

from pipeline.core.dynamics import trajectory_max_payload
from pipeline.core.execution import (COMMAND_DT, JERK_MAX, check_executable, finite_differences,
                                     reference_stream)
from pipeline.core.robot import Q_MAX, QD_MAX, QDD_MAX, load_panda
from pipeline.core.scene import Box
from pipeline.core.tasks import Task

DENSE = pq.read_table(Path(__file__).parent / "data" / "spec_vectors" / "dense.parquet").to_pylist()
DENSE_IDS = [f"{r['task_id']}:{r['case']}" for r in DENSE]
LIMITS = ("position", "velocity", "acceleration", "jerk", "torque")
TABLE = Box((0.35, 0.0, -0.025), (0.65, 0.8, 0.025))
HOME = load_panda().default_q


def arrays(row):
    return tuple(np.array(row[k], dtype=float) for k in ("t", "q", "qd", "qdd"))


def bump(joint: int, q0: float, amplitude: float, duration: float, s) -> tuple[np.ndarray, ...]:
    """Rest-to-rest excursion of one joint from the SRDF default pose, q0 + A sin^4(pi t / T), sampled
    at the fractions s of T, with exact derivatives (rest at both ends: q', q'' vanish there)."""
    s = np.asarray(s, dtype=float)
    w = math.pi / duration
    sn, cs = np.sin(math.pi * s), np.cos(math.pi * s)
    q = np.tile(HOME, (len(s), 1))
    qd, qdd = np.zeros_like(q), np.zeros_like(q)
    q[:, joint] = q0 + amplitude * sn**4
    qd[:, joint] = amplitude * w * 4.0 * sn**3 * cs
    qdd[:, joint] = amplitude * w * w * (12.0 * sn**2 * cs**2 - 4.0 * sn**4)
    return s * duration, q, qd, qdd


def straddling(peak: float, half_gap: float, n: int = 9) -> np.ndarray:
    """n uniform fractions of [0, 1] plus peak +- half_gap, with none nearer the peak than that: the
    samples straddle the peak, which only the stream between them meets."""
    s = np.sort(np.r_[np.linspace(0.0, 1.0, n), peak - half_gap, peak + half_gap])
    return s[np.abs(s - peak) >= half_gap - 1e-12]


def task_of(q: np.ndarray, payload_kg: float) -> Task:
    return Task("hand-made", q[0].copy(), q[-1].copy(), payload_kg, [TABLE])


# ----------------------------------------------------------------------------------------------
# reference vectors


@pytest.mark.parametrize("row", DENSE, ids=DENSE_IDS)
def test_reference_vector(row, dynamics):
    verdict = check_executable(row["payload_kg"], *arrays(row), dynamics=dynamics)
    assert verdict.executable == row["executable"]
    if row["executable"]:
        assert verdict.reason == ""
    else:
        assert verdict.reason.split(":")[0] == row["reason"]
    for name in LIMITS:
        assert verdict.ratios[name] == pytest.approx(row[f"worst_{name}"], rel=1e-6), name
    assert verdict.torque_rate_ratio == pytest.approx(row["worst_torque_rate"], rel=1e-6)
    assert verdict.commands == math.ceil(row["t"][-1] / COMMAND_DT) + 1


def test_reference_vectors_cover_both_verdicts():
    reasons = {r["reason"] for r in DENSE}
    assert {"", "torque limit at 1 kHz", "acceleration limit at 1 kHz"} <= reasons


# ----------------------------------------------------------------------------------------------
# the stream itself


def test_stream_is_the_quintic_hermite_interpolant():
    """Equal to scipy's piecewise Bernstein polynomial through (q, qd, qdd) at every sample."""
    row = DENSE[0]
    t, q, qd, qdd = arrays(row)
    stream = reference_stream(t, q, qd, qdd)
    spline = BPoly.from_derivatives(t, np.stack([q, qd, qdd], axis=1))
    expected_time = np.minimum(np.arange(math.ceil(t[-1] / COMMAND_DT) + 1) * COMMAND_DT, t[-1])
    np.testing.assert_array_equal(stream.time, expected_time)
    assert stream.q.shape == stream.qd.shape == stream.qdd.shape == (len(expected_time), 7)
    np.testing.assert_allclose(stream.q, spline(stream.time), rtol=0, atol=1e-12)
    np.testing.assert_allclose(stream.qd, spline.derivative(1)(stream.time), rtol=0, atol=1e-10)
    np.testing.assert_allclose(stream.qdd, spline.derivative(2)(stream.time), rtol=0, atol=1e-8)
    assert stream.time[-1] == t[-1]
    np.testing.assert_allclose(stream.q[-1], q[-1], rtol=0, atol=1e-12)  # the last command holds the goal
    np.testing.assert_allclose(stream.q[0], q[0], rtol=0, atol=0)


def test_stream_matches_samples_on_the_command_grid():
    """Samples lying on the 1 ms grid are commanded exactly (position, velocity, acceleration)."""
    t, q, qd, qdd = bump(0, 0.0, 0.5, 0.5, np.linspace(0.0, 1.0, 11))  # samples every 50 ms
    stream = reference_stream(t, q, qd, qdd)
    on_grid = np.round(t / COMMAND_DT).astype(int)
    for got, want in ((stream.q, q), (stream.qd, qd), (stream.qdd, qdd)):
        np.testing.assert_allclose(got[on_grid], want, rtol=0, atol=1e-9)


def test_finite_differences_start_from_rest():
    q_c = np.zeros((4, 7))
    q_c[1:, 0] = [1e-3, 3e-3, 6e-3]  # 1, 2, 3 rad/s
    v, a, j = finite_differences(q_c)
    np.testing.assert_allclose(v[:, 0], [0.0, 1.0, 2.0, 3.0])
    np.testing.assert_allclose(a[:, 0], [0.0, 1000.0, 1000.0, 1000.0])
    np.testing.assert_allclose(j[:, 0], [0.0, 1e6, 0.0, 0.0])


# ----------------------------------------------------------------------------------------------
# hand-made trajectories, each valid by section 6


def _verdicts(validator, dynamics, trajectory, payload_kg=1.0):
    task = task_of(trajectory[1], payload_kg)
    valid = validator.check(task, *trajectory)
    assert valid, valid.reason  # section 6 does not see what follows
    return check_executable(task, *trajectory, dynamics=dynamics)


def test_smooth_slow_trajectory_is_executable(validator, dynamics):
    verdict = _verdicts(validator, dynamics, bump(0, 0.0, 0.5, 3.0, np.linspace(0.0, 1.0, 31)))
    assert verdict.executable and verdict.reason == ""
    assert all(verdict.ratios[name] < 1.0 for name in LIMITS[1:]) and verdict.ratios["position"] < 0.0
    assert bool(verdict)


def test_position_limit_between_samples(validator, dynamics):
    """Joint 1 peaks 2 mm beyond its upper limit midway between two samples that lie inside it."""
    amplitude = 0.9
    trajectory = bump(0, Q_MAX[0] - amplitude + 2e-3, amplitude, 3.0, np.linspace(0.0, 1.0, 20))
    verdict = _verdicts(validator, dynamics, trajectory)
    assert not verdict.executable
    assert verdict.reason.startswith("position limit at 1 kHz: joint 1 ")
    assert verdict.ratios["position"] == pytest.approx(2e-3, abs=1e-6)


def test_velocity_limit_between_samples(validator, dynamics):
    """The velocity of sin^4 peaks at 1.299 A pi / T at a third of the motion, 2% above the limit;
    the samples straddle the peak and stay below."""
    amplitude = 1.2
    duration = 1.299038 * amplitude * math.pi / (1.02 * QD_MAX[0])
    trajectory = bump(0, -0.6, amplitude, duration, straddling(1.0 / 3.0, 0.06))
    assert np.max(np.abs(trajectory[2][:, 0])) < QD_MAX[0]
    verdict = _verdicts(validator, dynamics, trajectory)
    assert not verdict.executable
    assert verdict.reason.startswith("velocity limit at 1 kHz: joint 1 ")
    assert verdict.ratios["velocity"] == pytest.approx(1.02, rel=2e-3)


def test_acceleration_limit_between_samples(validator, dynamics):
    """The deceleration of sin^4 peaks at 4 A pi^2 / T^2 midway, 2% above the limit, between samples."""
    amplitude = 0.5
    duration = math.sqrt(amplitude * 4.0 * math.pi**2 / (1.02 * QDD_MAX[0]))
    trajectory = bump(0, -0.6, amplitude, duration, straddling(0.5, 0.06))
    assert np.max(np.abs(trajectory[3][:, 0])) < QDD_MAX[0]
    verdict = _verdicts(validator, dynamics, trajectory)
    assert not verdict.executable
    assert verdict.reason.startswith("acceleration limit at 1 kHz: joint 1 ")
    assert verdict.ratios["acceleration"] > 1.01
    assert verdict.ratios["velocity"] < 1.0


def test_jerk_limit_at_an_acceleration_step(validator, dynamics):
    """Bang-bang acceleration of joint 1 (12 rad/s^2, within its limit) sampled at 1 kHz: section 6
    bounds no jerk, the acceleration steps by 12 rad/s^2 within one command (1.6x the jerk limit)."""
    accel, t_rest, t_ramp = 12.0, 0.05, 0.15
    t = np.round(np.arange(0.0, 2 * (t_rest + t_ramp) + 5e-4, 1e-3), 12)
    ramp = np.clip(t - t_rest, 0.0, 2 * t_ramp)
    up, down = np.minimum(ramp, t_ramp), np.clip(ramp - t_ramp, 0.0, t_ramp)
    q = np.tile(HOME, (len(t), 1))
    qd, qdd = np.zeros_like(q), np.zeros_like(q)
    q[:, 0] += 0.5 * accel * up**2 + accel * t_ramp * down - 0.5 * accel * down**2
    qd[:, 0] = accel * (up - down)
    qdd[:, 0] = np.where((t > t_rest) & (t <= t_rest + t_ramp), accel,
                         np.where((t > t_rest + t_ramp) & (t < t[-1] - t_rest), -accel, 0.0))
    verdict = _verdicts(validator, dynamics, (t, q, qd, qdd))
    assert not verdict.executable
    assert verdict.reason.startswith("jerk limit at 1 kHz: joint 1 ")
    assert verdict.ratios["jerk"] == pytest.approx(accel / COMMAND_DT / JERK_MAX[0], rel=1e-6)
    assert verdict.ratios["acceleration"] < 1.0


def test_torque_limit_between_samples(validator, dynamics):
    """Joint 4 bends by 0.6 rad and back, sampled at four points only, at the trajectory's own maximum
    payload (section 6 exact: the torque reaches its limit at a sample or midpoint); the wrist torque
    peaks between them."""
    trajectory = bump(3, HOME[3], 0.6, 3.0, np.linspace(0.0, 1.0, 4))
    label = trajectory_max_payload(dynamics, *trajectory)
    verdict = _verdicts(validator, dynamics, trajectory, payload_kg=label)
    assert not verdict.executable
    assert verdict.reason.startswith("torque limit at 1 kHz: joint ")
    assert verdict.ratios["torque"] > 1.01
    assert check_executable(label * 0.8, *trajectory, dynamics=dynamics).executable


# ----------------------------------------------------------------------------------------------
# interface


def test_malformed_input_is_not_executable(dynamics):
    t, q, qd, qdd = bump(0, 0.0, 0.5, 3.0, np.linspace(0.0, 1.0, 5))
    assert "shapes" in check_executable(1.0, t, q[:, :6], qd, qdd, dynamics=dynamics).reason
    q_nan = q.copy()
    q_nan[2, 1] = np.nan
    assert "non-finite" in check_executable(1.0, t, q_nan, qd, qdd, dynamics=dynamics).reason
    assert "time" in check_executable(1.0, t[::-1], q, qd, qdd, dynamics=dynamics).reason


def test_a_trajectory_longer_than_the_checked_stream_is_not_executable(dynamics):
    from pipeline.core.execution import MAX_CHECKED_S

    t, q, qd, qdd = bump(0, 0.0, 0.5, 3.0, np.linspace(0.0, 1.0, 9))
    assert check_executable(1.0, t, q, qd, qdd, dynamics=dynamics).executable
    r = 2.0 * MAX_CHECKED_S / t[-1]  # the same motion stretched beyond the limit: no stream is built
    verdict = check_executable(1.0, t * r, q, qd / r, qdd / r**2, dynamics=dynamics)
    assert not verdict.executable and f"longer than the {MAX_CHECKED_S:g} s" in verdict.reason


def test_verdict_is_remembered_by_exact_bytes(dynamics):
    t, q, qd, qdd = bump(0, 0.0, 0.5, 3.0, np.linspace(0.0, 1.0, 7))
    first = check_executable(1.0, t, q, qd, qdd, dynamics=dynamics)
    assert check_executable(1.0, t.copy(), q.copy(), qd.copy(), qdd.copy(), dynamics=dynamics) is first
    assert check_executable(2.0, t, q, qd, qdd, dynamics=dynamics) is not first
    q2 = q.copy()
    q2[3, 0] = np.nextafter(q2[3, 0], 10.0)
    assert check_executable(1.0, t, q2, qd, qdd, dynamics=dynamics) is not first


def test_a_given_stream_is_checked_instead(dynamics):
    """A stream other than the reference (what an export writes) is the one checked."""
    trajectory = bump(0, 0.0, 0.5, 3.0, np.linspace(0.0, 1.0, 31))
    stream = reference_stream(*trajectory)
    jumpy = type(stream)(stream.time, stream.q.copy(), stream.qd, stream.qdd)
    jumpy.q[500:, 0] += 0.01  # a 10 rad/s jump between two commands
    assert check_executable(1.0, *trajectory, dynamics=dynamics, stream=stream).executable
    verdict = check_executable(1.0, *trajectory, dynamics=dynamics, stream=jumpy)
    assert verdict.reason.startswith("velocity limit at 1 kHz: joint 1 at command 500 ")


# ----------------------------------------------------------------------------------------------
# `supernominal validate --dense`


def _dense_table(tmp_path, rows) -> Path:
    """A SPEC 5 table of dense vectors (valid by SPEC 6 at their payload), one row each."""
    import pyarrow as pa

    from pipeline.shards import TRAJECTORY_FIELDS, rows_to_table, write_table_atomic

    table_rows = [dict(task_id=r["task_id"], method=r["case"], payload_kg=r["payload_kg"], success=True, failure="",
                       plan_time_s=0.0, t=r["t"], q=r["q"], qd=r["qd"], qdd=r["qdd"], max_payload_kg=r["payload_kg"])
                  for r in rows]
    path = tmp_path / "dense.parquet"
    write_table_atomic(path, rows_to_table(table_rows, pa.schema(TRAJECTORY_FIELDS)))
    return path


def test_validate_dense_reports_executability(tmp_path, capsys):
    from pipeline.cli import main

    tasks = Path(__file__).parent / "data" / "spec_vectors" / "tasks.json"
    rows = [r for r in DENSE if r["task_id"] == "h424242-0004" and r["case"].startswith("valid-")]
    assert [r["executable"] for r in rows] == [False, True, True]  # x1 fails acceleration, the stretched pass
    table = _dense_table(tmp_path, rows)
    assert main(["validate", str(tasks), str(table), "--dense"]) == 0  # executability is reported only
    out = capsys.readouterr().out.splitlines()
    per_row = [line for line in out if line.startswith("row ")]
    assert len(per_row) == len(rows)
    for line, row in zip(per_row, rows):
        assert ("NOT executable, " + row["reason"] + ":" in line) if not row["executable"] else ("executable (" in line)
    expected = sum(r["executable"] for r in rows)
    summary = out[-1]
    assert summary.startswith(f"{expected} of {len(rows)} valid rows executable at 1 kHz; worst velocity/acceleration/"
                              "jerk/torque ratio ")
    worst_acc = max(r["worst_acceleration"] for r in rows)
    assert f"/{worst_acc:.4g}/" in summary
    assert main(["validate", str(tasks), str(table), "--require-executable"]) == 1
    stretched = _dense_table(tmp_path, [r for r in rows if r["executable"]])
    assert main(["validate", str(tasks), str(stretched), "--require-executable"]) == 0
    assert capsys.readouterr().out.splitlines()[-1].startswith(f"{expected} of {expected} valid rows executable")
