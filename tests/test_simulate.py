"""Simulated execution (pipeline/simulate.py): closed-loop tracking on the Panda carrying its payload."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pinocchio as pin
import pyarrow as pa
import pytest

from pipeline.core.dynamics import trajectory_max_payload
from pipeline.core.robot import Q_MAX, Q_MIN, QD_MAX, QDD_MAX, TAU_MAX, friction_torque
from pipeline.core.tasks import Task
from pipeline.shards import TRAJECTORY_FIELDS, rows_to_table, write_table_atomic
from pipeline.core.execution import check_executable, reference_stream
from pipeline.simulate import interpolate_reference, plant_model, simulate_tracking, track_table

Q0 = np.array([0, -0.785398, 0, -2.35619, 0, 1.5707, 0.785398])  # SRDF "default"
DELTA = np.array([0.4, 0.3, -0.3, 0.4, 0.3, 0.3, 0.4])
DURATION = 1.5


def min_jerk(duration: float = DURATION, n: int = 64):
    """Quintic minimum-jerk rest-to-rest motion Q0 -> Q0 + DELTA with exact qd, qdd."""
    t = np.linspace(0.0, duration, n)
    s = t / duration
    q = Q0 + np.outer(10 * s**3 - 15 * s**4 + 6 * s**5, DELTA)
    qd = np.outer(30 * s**2 - 60 * s**3 + 30 * s**4, DELTA) / duration
    qdd = np.outer(60 * s - 180 * s**2 + 120 * s**3, DELTA) / duration**2
    return t, q, qd, qdd


def faster(traj, k: float = 3.0):
    t, q, qd, qdd = traj
    return t / k, q, qd * k, qdd * k * k


def task(payload_kg: float) -> Task:
    return Task("sim", Q0, Q0 + DELTA, payload_kg, [])


# ----------------------------------------------------------------------------------------------
# the plant is the SPEC section 2 model


def test_plant_inverse_dynamics_at_rest_is_spec_torque(dynamics):
    rng = np.random.default_rng(0)
    qs = np.vstack([Q0, rng.uniform(Q_MIN, Q_MAX, (20, 7))])
    zero = np.zeros_like(qs)
    for m in (0.0, 3.0, 7.5):
        plant = plant_model(m)
        data = plant.createData()
        expected = dynamics.torque(qs, zero, zero, m)
        got = np.array([pin.rnea(plant, data, qi, np.zeros(7), np.zeros(7)) + friction_torque(np.zeros(7))
                        for qi in qs])
        np.testing.assert_allclose(got, expected, rtol=1e-12, atol=1e-10)


def test_plant_matches_spec_torque_in_motion_and_aba_inverts_it(dynamics, reference_torque):
    rng = np.random.default_rng(1)
    q = rng.uniform(Q_MIN, Q_MAX, (10, 7))
    qd = rng.uniform(-QD_MAX, QD_MAX, (10, 7))
    qdd = rng.uniform(-QDD_MAX, QDD_MAX, (10, 7))
    m = 4.0
    plant = plant_model(m)
    data = plant.createData()
    tau = dynamics.torque(q, qd, qdd, m)
    np.testing.assert_allclose(tau, reference_torque.torque(q, qd, qdd, m), rtol=1e-10, atol=1e-9)
    for i in range(len(q)):
        rigid = pin.rnea(plant, data, q[i], qd[i], qdd[i])
        np.testing.assert_allclose(rigid + friction_torque(qd[i]), tau[i], rtol=1e-12, atol=1e-10)
        # the simulator's forward dynamics: qdd = ABA(q, qd, tau - tau_f(qd))
        np.testing.assert_allclose(pin.aba(plant, data, q[i], qd[i], tau[i] - friction_torque(qd[i])), qdd[i],
                                   rtol=1e-8, atol=1e-8)


# ----------------------------------------------------------------------------------------------
# reference


@pytest.mark.parametrize("interpolation,degree", [("cubic", 3), ("quintic", 5)])
def test_hermite_reference_reproduces_polynomials(interpolation, degree):
    rng = np.random.default_rng(2)
    coef = rng.normal(size=(degree + 1, 7))

    def poly(x, d):
        return sum(np.outer(np.prod(np.arange(k - d + 1, k + 1)) * x ** (k - d), coef[k]) for k in range(d, degree + 1))

    t = np.array([0.0, 0.1, 0.35, 0.4, 0.9])
    ts = np.linspace(0.0, t[-1], 97)
    ref = interpolate_reference(t, poly(t, 0), poly(t, 1), poly(t, 2), ts, interpolation)
    for d in range(3):
        np.testing.assert_allclose(ref[d], poly(ts, d), atol=1e-9)


def test_default_reference_is_the_spec8_stream():
    """The controller follows the 1 kHz reference stream, one command per period, on its own grid
    (1235 periods for 1.2345 s, the last command holding the goal); on a minimum-jerk motion the stream
    is the motion itself."""
    duration = 1.2345
    t, q, qd, qdd = min_jerk(duration, n=40)
    res = simulate_tracking(t, q, qd, qdd, 3.0, return_series=True)
    stream = reference_stream(t, q, qd, qdd)
    assert res.interpolation == "stream" and res.dt == 1e-3 and res.steps == len(stream) - 1 == 1235
    for got, want in (("q_ref", stream.q), ("qd_ref", stream.qd), ("qdd_ref", stream.qdd)):
        np.testing.assert_array_equal(res.series[got], want)
    s = np.arange(1235) * 1e-3 / duration  # commands at 0, 1, ..., 1234 ms, then the goal at 1.2345 s
    np.testing.assert_allclose(res.series["q_ref"][:-1], Q0 + np.outer(_min_jerk_s(s), DELTA), atol=1e-12)
    np.testing.assert_allclose(res.series["q_ref"][-1], q[-1], atol=1e-12)
    assert res.max_joint_error_rad < 1e-3 and not res.saturated
    held = simulate_tracking(t, q, qd, qdd, 3.0, hold_s=0.1, return_series=True)
    assert held.steps == 1235 + 100
    np.testing.assert_array_equal(held.series["q_ref"][-100:], np.repeat(stream.q[-1:], 100, axis=0))
    assert not np.any(held.series["qd_ref"][-100:])


def _min_jerk_s(s):
    return 10 * s**3 - 15 * s**4 + 6 * s**5


def _wrist_bend(duration: float = 3.0, n: int = 4):
    """Joint 4 bends by 0.6 rad and back (A sin^4), sampled at n points only, exact derivatives."""
    s = np.linspace(0.0, 1.0, n)
    w = np.pi / duration
    sn, cs = np.sin(np.pi * s), np.cos(np.pi * s)
    q = np.tile(Q0, (n, 1))
    qd, qdd = np.zeros_like(q), np.zeros_like(q)
    q[:, 3] += 0.6 * sn**4
    qd[:, 3] = 0.6 * w * 4 * sn**3 * cs
    qdd[:, 3] = 0.6 * w * w * (12 * sn**2 * cs**2 - 4 * sn**4)
    return s * duration, q, qd, qdd


def test_stream_tracking_shows_what_spec8_reports(dynamics, validator):
    """At its SPEC 6 label the coarse wrist bend is valid, but its stream needs 13% more wrist torque
    between samples than the limit (SPEC 8): following it, the controller saturates and loses the
    path. At 80% of the label the stream is executable, and the torque the controller commands peaks
    at SPEC 8's worst torque ratio."""
    traj = _wrist_bend()
    label = trajectory_max_payload(dynamics, *traj)
    assert validator.check(Task("sim", traj[1][0], traj[1][-1], label, []), *traj).valid
    at_label = check_executable(label, *traj, dynamics=dynamics)
    assert not at_label.executable and at_label.ratios["torque"] > 1.1
    res = simulate_tracking(*traj, label)
    assert res.saturated_beyond_slack and res.max_joint_error_rad > 0.05
    lighter = check_executable(0.8 * label, *traj, dynamics=dynamics)
    assert lighter.executable
    res = simulate_tracking(*traj, 0.8 * label)
    assert not res.saturated and res.max_joint_error_rad < 1e-3
    assert np.max(res.max_torque_ratio) == pytest.approx(lighter.ratios["torque"], rel=1e-4)


def test_constant_acceleration_reference_hits_samples():
    t, q, qd, qdd = min_jerk()
    q_ref, qd_ref, qdd_ref = interpolate_reference(t, q, qd, qdd, t[:-1], "constant-acceleration")
    np.testing.assert_allclose(q_ref, q[:-1], atol=1e-15)
    np.testing.assert_allclose(qd_ref, qd[:-1], atol=1e-15)
    np.testing.assert_allclose(qdd_ref, np.diff(qd, axis=0) / np.diff(t)[:, None], atol=1e-12)


# ----------------------------------------------------------------------------------------------
# tracking


@pytest.mark.parametrize("controller", ["computed-torque", "pd-ff"])
def test_valid_trajectory_is_tracked_without_saturation(controller, validator):
    traj = min_jerk()
    assert validator.check(task(3.0), *traj).valid
    simulate_tracking(*traj, 3.0, controller=controller)  # warm caches before timing
    res = simulate_tracking(*traj, 3.0, controller=controller, return_series=True)
    assert not res.diverged
    assert res.steps == 1500 and res.dt == pytest.approx(1e-3)
    assert res.max_joint_error_rad < 1e-3
    assert res.rms_joint_error_rad <= res.max_joint_error_rad
    assert res.max_tcp_error_m < 1e-3
    assert res.final_joint_error_rad < 1e-3 and res.final_tcp_error_m < 1e-3
    assert not res.saturated and res.saturated_fraction == 0.0
    assert np.all(res.max_torque_ratio < 1.0) and res.max_torque_ratio.shape == (7,)
    assert res.wall_s < 1.0, res.wall_s
    s = res.series
    assert s["q"].shape == (1501, 7) and s["tau_cmd"].shape == (1500, 7)
    np.testing.assert_allclose(s["q_ref"][-1], traj[1][-1], atol=1e-12)
    assert np.all(np.abs(s["tau_cmd"]) <= TAU_MAX)
    json.dumps(res.summary())


def test_three_times_faster_at_heavy_payload_saturates_and_tracks_worse(validator, dynamics):
    slow = min_jerk()
    fast = faster(slow)
    m = 6.0
    # valid slow, invalid fast at 6 kg (the fast one's own label is ~4.2 kg)
    assert validator.check(task(m), *slow).valid
    assert trajectory_max_payload(dynamics, *fast) < m
    r_slow = simulate_tracking(*slow, m)
    r_fast = simulate_tracking(*fast, m, return_series=True)
    assert not r_slow.saturated and r_slow.max_joint_error_rad < 1e-3
    assert r_fast.saturated and r_fast.saturated_beyond_slack and r_fast.saturated_fraction > 0.0
    assert np.max(r_fast.max_torque_ratio) > 1.0
    assert np.all(np.abs(r_fast.series["tau_cmd"]) <= TAU_MAX)  # what reaches the plant is clipped
    assert r_fast.max_joint_error_rad > 10 * r_slow.max_joint_error_rad
    assert r_fast.max_tcp_error_m > 10 * r_slow.max_tcp_error_m


def test_fast_trajectory_at_its_label_is_tracked_at_the_limit(dynamics):
    """At its exact maximum supported payload the feed-forward touches TAU_MAX: the simulated torque
    peaks there (within the discretisation), and the error stays small."""
    fast = faster(min_jerk())
    label = trajectory_max_payload(dynamics, *fast)
    res = simulate_tracking(*fast, label)
    assert np.max(res.max_torque_ratio) == pytest.approx(1.0, abs=5e-3)
    assert res.max_joint_error_rad < 1e-3


def test_controller_payload_mismatch_tracks_worse():
    traj = min_jerk()
    exact = simulate_tracking(*traj, 6.0)
    nominal = simulate_tracking(*traj, 6.0, controller_payload_kg=3.0)
    assert nominal.max_joint_error_rad > 5 * exact.max_joint_error_rad


def test_rejects_unknown_options():
    traj = min_jerk(n=8)
    with pytest.raises(ValueError):
        simulate_tracking(*traj, 3.0, controller="lqr")
    with pytest.raises(ValueError):
        simulate_tracking(*traj, 3.0, interpolation="linear")


# ----------------------------------------------------------------------------------------------
# whole tables


def _table(tmp_path: Path) -> Path:
    slow, fast = min_jerk(), faster(min_jerk())
    rows = [
        {"task_id": "slow", "method": "test", "payload_kg": 6.0, "success": True, "failure": "", "plan_time_s": 0.1,
         "t": slow[0], "q": slow[1], "qd": slow[2], "qdd": slow[3], "max_payload_kg": 6.64},
        {"task_id": "failed", "method": "test", "payload_kg": 6.0, "success": False, "failure": "no trajectory",
         "plan_time_s": 0.1, "t": None, "q": None, "qd": None, "qdd": None, "max_payload_kg": float("nan")},
        # marked valid although it is not at 6 kg: the simulation must show it
        {"task_id": "fast", "method": "test", "payload_kg": 6.0, "success": True, "failure": "", "plan_time_s": 0.1,
         "t": fast[0], "q": fast[1], "qd": fast[2], "qdd": fast[3], "max_payload_kg": 4.23},
    ]
    path = tmp_path / "table.parquet"
    write_table_atomic(path, rows_to_table(rows, pa.schema(TRAJECTORY_FIELDS)))
    return path


def test_track_table_aggregates_valid_rows(tmp_path):
    path = _table(tmp_path)
    report = track_table(path, controller="computed-torque", worst=1)
    assert report["rows"] == 3 and report["count"] == 2
    assert report["fraction_never_saturated"] == pytest.approx(0.5)
    assert report["max_joint_error_rad"]["max"] > 0.01
    assert report["not_tracked_within_tolerance"] == 1 and report["not_tracked"][0]["task_id"] == "fast"
    assert [r["task_id"] for r in report["worst"]] == ["fast"]
    assert report["worst"][0]["saturated"] and report["worst"][0]["max_torque_ratio_joint"] == 6
    json.dumps(report)


def test_benchmark_prints_json(tmp_path):
    path = _table(tmp_path)
    script = Path(__file__).resolve().parents[1] / "benchmarks" / "tracking.py"
    out = subprocess.run([sys.executable, str(script), str(path), "--controller", "pd-ff", "--limit", "1"],
                         capture_output=True, text=True, check=True, timeout=120)
    report = json.loads(out.stdout)
    assert report["controller"] == "pd-ff" and report["count"] == 1
    assert report["fraction_never_saturated"] == 1.0
