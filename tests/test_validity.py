"""SPEC section 6: the validator against the reference vectors and hand-made violations of each condition."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest

from pipeline.core.robot import Q_MAX, Q_MIN, QD_MAX, QDD_MAX, load_panda
from pipeline.core.scene import Box, CollisionScene, densify
from pipeline.core.tasks import Task
from pipeline.core.validity import Validator

ROWS = pq.read_table(Path(__file__).parent / "data" / "spec_vectors" / "trajectories.parquet").to_pylist()
ROW_IDS = [f"{r['task_id']}:{r['case']}" for r in ROWS]

TABLE = Box((0.35, 0.0, -0.025), (0.65, 0.8, 0.025))


@pytest.fixture(scope="module")
def validator() -> Validator:
    return Validator()


# ----------------------------------------------------------------------------------------------
# helpers


def valid_row(task_id: str = "h424242-0000"):
    """Copies of (t, q, qd, qdd) of the reference row `valid` of a task."""
    (row,) = [r for r in ROWS if r["case"] == "valid" and r["task_id"] == task_id]
    return tuple(np.array(row[k], dtype=float) for k in ("t", "q", "qd", "qdd"))


def quintic(q0, q1, T: float, n: int):
    """Rest-to-rest minimum-jerk motion q0 -> q1 in T seconds, n samples, exact derivatives."""
    q0, q1 = np.asarray(q0, dtype=float), np.asarray(q1, dtype=float)
    t = np.linspace(0.0, T, n)
    x = (t / T)[:, None]
    d = (q1 - q0)[None, :]
    s = 10 * x**3 - 15 * x**4 + 6 * x**5
    sd = (30 * x**2 - 60 * x**3 + 30 * x**4) / T
    sdd = (60 * x - 180 * x**2 + 120 * x**3) / T**2
    return t, q0 + d * s, d * sd, d * sdd


def expect_fail(verdict, condition: int, *words: str):
    assert not verdict.valid, verdict
    assert not bool(verdict)
    assert verdict.condition == condition, verdict
    for w in words:
        assert w.lower() in verdict.reason.lower(), (w, verdict.reason)


def expect_valid(verdict):
    assert verdict.valid, verdict
    assert verdict.condition == 0, verdict
    assert verdict.reason == ""


def with_obstacles(task: Task, *boxes: Box) -> Task:
    return Task(task.id, task.start, task.goal, task.payload_kg, list(task.obstacles) + list(boxes))


def with_endpoints(task: Task, start=None, goal=None) -> Task:
    return Task(task.id, task.start if start is None else np.asarray(start, dtype=float),
                task.goal if goal is None else np.asarray(goal, dtype=float), task.payload_kg, list(task.obstacles))


# ----------------------------------------------------------------------------------------------
# reference vectors (SPEC 7)


@pytest.mark.parametrize("row", ROWS, ids=ROW_IDS)
def test_reference_vector_verdict(validator, spec_tasks, row):
    v = validator.check(spec_tasks[row["task_id"]], row["t"], row["q"], row["qd"], row["qdd"],
                        payload_kg=row["payload_kg"])
    assert v.valid == row["valid"], (v, row["reason"])
    assert v.condition == row["failed_condition"], (v, row["reason"])
    assert bool(v) == row["valid"]


@pytest.mark.parametrize("row", ROWS, ids=ROW_IDS)
def test_reference_vector_label(validator, spec_tasks, row):
    v = validator.check(spec_tasks[row["task_id"]], row["t"], row["q"], row["qd"], row["qdd"],
                        payload_kg=row["payload_kg"])
    assert v.max_payload_kg is not None
    assert v.max_payload_kg == pytest.approx(row["max_payload_kg"], rel=1e-6, abs=0.0)


def test_label_is_computed_when_read(validator, spec_tasks, monkeypatch):
    """A check at a payload defers the label (planning needs only the verdict); read, it is the label
    the check at the label computes."""
    import pipeline.core.validity as validity

    row = next(r for r in ROWS if r["valid"])
    task, arrays = spec_tasks[row["task_id"]], [np.array(row[k], dtype=float) for k in ("t", "q", "qd", "qdd")]
    validity._MEMO.clear()
    calls = []
    real = validator.dynamics.affine_torque  # tau0 and b: what the label needs and the check does not
    monkeypatch.setattr(validator.dynamics, "affine_torque", lambda *a: calls.append(1) or real(*a))
    v = validator.check(task, *arrays)
    assert v.valid and calls == []
    assert v.max_payload_kg == validator.check(task, *arrays, payload_kg="label").max_payload_kg
    assert v.max_payload_kg == v.max_payload_kg and len(calls) == 2  # once per verdict, then remembered


def test_reference_vectors_cover_every_condition():
    # guards the parametrized tests above against a silently shrunken data set
    assert {r["failed_condition"] for r in ROWS} == {0, 1, 2, 3, 4, 5, 6, 7}
    assert sum(r["valid"] for r in ROWS) >= 12


# ----------------------------------------------------------------------------------------------
# condition 1: shapes, finiteness, time


def _n1(t, q, qd, qdd):
    return t[:1], q[:1], qd[:1], qdd[:1]


def _n0(t, q, qd, qdd):
    return t[:0], q[:0], qd[:0], qdd[:0]


def _six_columns(t, q, qd, qdd):
    return t, q[:, :6], qd, qdd


def _eight_columns_qd(t, q, qd, qdd):
    return t, q, np.hstack([qd, np.zeros((len(t), 1))]), qdd


def _transposed(t, q, qd, qdd):
    return t, q.T, qd.T, qdd.T


def _short_t(t, q, qd, qdd):
    return t[:-1], q, qd, qdd


def _short_qdd(t, q, qd, qdd):
    return t, q, qd, qdd[:-1]


def _t_2d(t, q, qd, qdd):
    return t[:, None], q, qd, qdd


def _ragged(t, q, qd, qdd):
    rows = [list(r) for r in q]
    rows[5] = rows[5][:6]
    return t, rows, qd, qdd


def _nan_q(t, q, qd, qdd):
    q[10, 2] = np.nan
    return t, q, qd, qdd


def _inf_qd(t, q, qd, qdd):
    qd[20, 6] = np.inf
    return t, q, qd, qdd


def _nan_qdd(t, q, qd, qdd):
    qdd[-1, 0] = np.nan
    return t, q, qd, qdd


def _nan_t(t, q, qd, qdd):
    t[-1] = np.nan
    return t, q, qd, qdd


def _repeated_time(t, q, qd, qdd):
    t[11] = t[10]
    return t, q, qd, qdd


def _swapped_time(t, q, qd, qdd):
    t[30], t[31] = t[31], t[30]
    return t, q, qd, qdd


CONDITION_1 = [
    (_n1, "shape"), (_n0, "shape"), (_six_columns, "shape"), (_eight_columns_qd, "shape"), (_transposed, "shape"),
    (_short_t, "shape"), (_short_qdd, "shape"), (_t_2d, "shape"), (_ragged, "ragged"),
    (_nan_q, "non-finite"), (_inf_qd, "non-finite"), (_nan_qdd, "non-finite"), (_nan_t, "non-finite"),
    (_repeated_time, "time"), (_swapped_time, "time"),
]


@pytest.mark.parametrize("mutate, word", CONDITION_1, ids=[f.__name__.strip("_") for f, _ in CONDITION_1])
def test_condition_1(validator, spec_tasks, mutate, word):
    v = validator.check(spec_tasks["h424242-0000"], *mutate(*valid_row()))
    expect_fail(v, 1, word)


# ----------------------------------------------------------------------------------------------
# condition 2: endpoints, rest to rest


def _shifted(vec, j, delta):
    out = np.array(vec, dtype=float)
    out[j] += delta
    return out


@pytest.mark.parametrize("which, j, delta", [("start", 0, 2e-3), ("start", 6, -2e-3), ("goal", 3, 2e-3),
                                             ("goal", 1, -1.5e-3)])
def test_condition_2_endpoint_position_off(validator, spec_tasks, which, j, delta):
    task = spec_tasks["h424242-0000"]
    task = with_endpoints(task, **{which: _shifted(getattr(task, which), j, delta)})
    expect_fail(validator.check(task, *valid_row()), 2, "endpoint position")


@pytest.mark.parametrize("which, j, delta", [("start", 0, 0.9e-3), ("goal", 4, -0.9e-3)])
def test_condition_2_endpoint_position_within_tolerance(validator, spec_tasks, which, j, delta):
    task = spec_tasks["h424242-0000"]
    task = with_endpoints(task, **{which: _shifted(getattr(task, which), j, delta)})
    expect_valid(validator.check(task, *valid_row()))


@pytest.mark.parametrize("array, k, j, value", [
    ("qd", -1, 3, 0.02), ("qd", 0, 0, -0.02), ("qd", -1, 6, 0.0101),
    ("qdd", -1, 2, 0.2), ("qdd", 0, 5, -0.2), ("qdd", 0, 1, 0.101),
])
def test_condition_2_not_at_rest(validator, spec_tasks, array, k, j, value):
    t, q, qd, qdd = valid_row()
    {"qd": qd, "qdd": qdd}[array][k, j] = value
    expect_fail(validator.check(spec_tasks["h424242-0000"], t, q, qd, qdd), 2, "rest")


@pytest.mark.parametrize("array, k, j, value", [("qd", -1, 3, 0.009), ("qdd", -1, 2, 0.09), ("qdd", 0, 5, -0.09)])
def test_condition_2_rest_within_tolerance(validator, spec_tasks, array, k, j, value):
    t, q, qd, qdd = valid_row()
    {"qd": qd, "qdd": qdd}[array][k, j] = value
    expect_valid(validator.check(spec_tasks["h424242-0000"], t, q, qd, qdd))


# ----------------------------------------------------------------------------------------------
# condition 3: limits at every sample


@pytest.mark.parametrize("j, side", [(0, "max"), (3, "max"), (5, "min"), (1, "min")])
def test_condition_3_position_beyond_limit(validator, spec_tasks, j, side):
    # no slack on positions: 1e-4 rad beyond the limit fails
    t, q, qd, qdd = valid_row()
    q[32, j] = Q_MAX[j] + 1e-4 if side == "max" else Q_MIN[j] - 1e-4
    expect_fail(validator.check(spec_tasks["h424242-0000"], t, q, qd, qdd), 3, "position limit")


@pytest.mark.parametrize("j, sign", [(0, 1), (4, -1), (6, 1)])
def test_condition_3_velocity_1p01(validator, spec_tasks, j, sign):
    t, q, qd, qdd = valid_row()
    qd[20, j] = sign * 1.01 * QD_MAX[j]
    expect_fail(validator.check(spec_tasks["h424242-0000"], t, q, qd, qdd), 3, "velocity limit", f"joint {j + 1}")


@pytest.mark.parametrize("j, sign", [(1, 1), (3, -1), (6, -1)])
def test_condition_3_acceleration_1p01(validator, spec_tasks, j, sign):
    t, q, qd, qdd = valid_row()
    qdd[40, j] = sign * 1.01 * QDD_MAX[j]
    v = validator.check(spec_tasks["h424242-0000"], t, q, qd, qdd)
    expect_fail(v, 3, "acceleration limit", f"joint {j + 1}")
    assert "between samples" not in v.reason


# Slack on qd and qdd is exactly 1e-3 (relative). A joint-7 minimum-jerk rotation whose peak velocity
# (1.875 D / T, reached at the middle sample) is f * qd_max: only f decides condition 3.

SLACK_D7 = -3.0


@pytest.fixture(scope="module")
def slack_task(spec_tasks) -> Task:
    start = spec_tasks["h424242-0001"].start.copy()
    goal = start.copy()
    goal[6] += SLACK_D7
    return Task("slack", start, goal, 2.0, [TABLE])


def joint7_sweep(task: Task, f: float, n: int = 201):
    T = 1.875 * abs(SLACK_D7) / (QD_MAX[6] * f)
    traj = quintic(task.start, task.goal, T, n)
    assert np.max(np.abs(traj[2][:, 6])) / QD_MAX[6] == pytest.approx(f, rel=1e-9)
    return traj


@pytest.mark.parametrize("f", [0.9, 1.0, 1.0005, 1.0009])
def test_velocity_slack_accepts(validator, slack_task, f):
    expect_valid(validator.check(slack_task, *joint7_sweep(slack_task, f)))


@pytest.mark.parametrize("f", [1.0011, 1.002, 1.01])
def test_velocity_slack_rejects(validator, slack_task, f):
    expect_fail(validator.check(slack_task, *joint7_sweep(slack_task, f)), 3, "velocity limit", "joint 7")


@pytest.mark.parametrize("f, ok", [(1.0, True), (1.0005, True), (1.0009, True), (1.0011, False), (1.002, False)])
def test_acceleration_slack(validator, slack_task, f, ok):
    # the sampled qdd enters only conditions 2, 3 and 6; joint 7 accelerating at 20 rad/s^2 needs < 1 Nm
    t, q, qd, qdd = joint7_sweep(slack_task, 0.9)
    qdd[60, 6] = -f * QDD_MAX[6]
    v = validator.check(slack_task, t, q, qd, qdd)
    if ok:
        expect_valid(v)
    else:
        expect_fail(v, 3, "acceleration limit", "joint 7")


# ----------------------------------------------------------------------------------------------
# condition 4: positions integrate velocities


def test_condition_4_scaled_velocities(validator, spec_tasks):
    t, q, qd, qdd = valid_row()
    expect_fail(validator.check(spec_tasks["h424242-0000"], t, q, 0.9 * qd, qdd), 4, "integrate")


def test_condition_4_time_stretched(validator, spec_tasks):
    # same samples over a 1.2x longer time: the velocities (and accelerations) are too large for the positions
    t, q, qd, qdd = valid_row()
    expect_fail(validator.check(spec_tasks["h424242-0000"], 1.2 * t, q, qd, qdd), 4, "integrate")


def test_condition_4_position_spike(validator, spec_tasks):
    t, q, qd, qdd = valid_row()
    q[25, 0] += 2e-3  # joint 1 bound: 15 * dt^2 / 4 ~ 5.2e-4 rad
    expect_fail(validator.check(spec_tasks["h424242-0000"], t, q, qd, qdd), 4, "integrate")


def test_condition_4_tolerance_is_tight_bound(validator, spec_tasks):
    # a position error below the bound qdd_max dt^2/4 of every joint (minus what the trajectory already
    # uses) does not fail condition 4; the same error at 3x the bound does
    t, q, qd, qdd = valid_row()
    dt = np.diff(t)
    k, j = 25, 6
    bound = QDD_MAX[j] * dt[k - 1:k + 1].min() ** 2 / 4
    used = np.abs(np.diff(q, axis=0) - dt[:, None] * 0.5 * (qd[1:] + qd[:-1]))[k - 1:k + 1, j].max()
    assert used < 0.5 * bound
    q_ok = q.copy()
    q_ok[k, j] += 0.4 * bound
    assert validator.check(spec_tasks["h424242-0000"], t, q_ok, qd, qdd).condition != 4
    q_bad = q.copy()
    q_bad[k, j] += 3 * bound
    expect_fail(validator.check(spec_tasks["h424242-0000"], t, q_bad, qd, qdd), 4, "integrate")


# ----------------------------------------------------------------------------------------------
# condition 5: accelerations implied by the velocities


def test_condition_5_zigzag_velocity(validator, spec_tasks):
    """A +-eps zigzag on joint 2's velocity keeps every trapezoid average (condition 4 untouched) and the
    end velocities within 1e-2, but implies accelerations of 2 eps / dt = 12 rad/s^2 > 7.5."""
    task = spec_tasks["h424242-0001"]
    t, q, qd, qdd = quintic(task.start, task.goal, 1.5, 1001)
    expect_valid(validator.check(task, t, q, qd, qdd))  # the base trajectory
    eps = 0.009
    qd[:, 1] += eps * (-1.0) ** np.arange(len(t))
    assert np.all(np.abs(qdd) <= 0.5 * QDD_MAX)  # the sampled qdd is fine
    assert np.all(np.abs(qd) <= QD_MAX)
    v = validator.check(task, t, q, qd, qdd)
    expect_fail(v, 5, "between samples", "joint 2")


def test_condition_5_single_velocity_bump(validator, spec_tasks):
    """Joint 7 of the reference trajectory already accelerates at ~0.97 qdd_max; bumping one velocity
    sample pushes the implied acceleration of the steepest interval to 1.02 qdd_max while the trapezoid
    residuals stay within the condition-4 bound and the velocities within their limits."""
    t, q, qd, qdd = valid_row("h424242-0000")
    j = 6
    dt = np.diff(t)
    a = np.diff(qd[:, j]) / dt
    i = int(np.argmax(np.abs(a)))
    assert 0.9 * QDD_MAX[j] < abs(a[i]) <= QDD_MAX[j]
    qd[i + 1, j] += np.sign(a[i]) * (1.02 * QDD_MAX[j] - abs(a[i])) * dt[i]
    # preconditions, computed here: conditions 3 and 4 still hold
    assert np.all(np.abs(qd) <= QD_MAX)
    residual = np.abs(np.diff(q, axis=0) - dt[:, None] * 0.5 * (qd[1:] + qd[:-1]))
    assert np.all(residual <= QDD_MAX * dt[:, None] ** 2 / 4)
    v = validator.check(spec_tasks["h424242-0000"], t, q, qd, qdd)
    expect_fail(v, 5, "between samples", "joint 7", "1.020x")


# ----------------------------------------------------------------------------------------------
# condition 6: torque at samples and at interval midpoints


@pytest.mark.parametrize("task_id", ["h424242-0000", "h424242-0003", "h424242-0005"])
def test_condition_6_payload_above_label(validator, spec_tasks, task_id):
    traj = valid_row(task_id)
    label = validator.check(spec_tasks[task_id], *traj).max_payload_kg
    assert label > 1.0
    expect_valid(validator.check(spec_tasks[task_id], *traj, payload_kg=label * 0.999))
    expect_fail(validator.check(spec_tasks[task_id], *traj, payload_kg=label * 1.01), 6, "torque limit")


def _label(tau0, b, tau_max):
    """Independent closed form: largest m >= 0 with |tau0 + m b| <= tau_max (b > 0 somewhere)."""
    assert np.all(np.abs(tau0) <= tau_max)
    hi = np.where(b > 0, (tau_max - tau0) / np.where(b > 0, b, 1), np.inf)
    lo = np.where(b < 0, (-tau_max - tau0) / np.where(b < 0, b, 1), np.inf)
    return float(min(hi.min(), lo.min()))


def _affine(reference_torque, states):
    tau0 = reference_torque.torque(*states, 0.0)
    return tau0, reference_torque.torque(*states, 1.0) - tau0


def test_condition_6_torque_slack(validator, spec_tasks, reference_torque):
    # payloads putting the worst joint torque at 1.0005x and 1.002x tau_max (computed independently)
    task = spec_tasks["h424242-0002"]
    traj = valid_row("h424242-0002")
    tau0, b = _affine(reference_torque, reference_torque.check_states(*traj))
    m_in = _label(tau0, b, reference_torque.tau_max * 1.0005)
    m_out = _label(tau0, b, reference_torque.tau_max * 1.002)
    expect_valid(validator.check(task, *traj, payload_kg=m_in))
    v = validator.check(task, *traj, payload_kg=m_out)
    expect_fail(v, 6, "torque limit", "1.002x")
    # the label itself ignores the slack
    assert v.max_payload_kg == pytest.approx(_label(tau0, b, reference_torque.tau_max), rel=1e-9)


def test_condition_6_midpoints_only(validator, spec_tasks, reference_torque):
    """The sampled qdd (interior) is set to 0; conditions 1-5 do not look at it. The midpoints, which use
    the implied accelerations, then need much more torque than the samples: a payload between the two
    labels fails at the midpoints only."""
    task = spec_tasks["h424242-0001"]
    t, q, qd, qdd = valid_row("h424242-0001")
    qdd[1:-1] = 0.0
    n = len(t)
    qs, qds, qdds = reference_torque.check_states(t, q, qd, qdd)
    tau0, b = _affine(reference_torque, (qs, qds, qdds))
    slack = reference_torque.tau_max * 1.001
    m_samples = _label(tau0[:n], b[:n], slack)
    m_mid = _label(tau0[n:], b[n:], slack)
    assert m_mid < 0.95 * m_samples, (m_mid, m_samples)
    m = 0.5 * (m_mid + m_samples)
    # independent confirmation: at m the samples are within the slackened limit, some midpoint is not
    tau = np.abs(reference_torque.torque(qs, qds, qdds, m))
    assert np.all(tau[:n] <= slack) and np.any(tau[n:] > slack)
    v = validator.check(task, t, q, qd, qdd, payload_kg=m)
    expect_fail(v, 6, "torque limit", "midpoints")
    expect_valid(validator.check(task, t, q, qd, qdd, payload_kg=0.98 * m_mid))


def test_condition_6_samples_reported_before_midpoints(validator, spec_tasks):
    t, q, qd, qdd = valid_row("h424242-0000")
    v = validator.check(spec_tasks["h424242-0000"], t, q, qd, qdd, payload_kg=50.0)
    expect_fail(v, 6, "torque limit", "samples")


# ----------------------------------------------------------------------------------------------
# condition 7: collisions


def test_condition_7_box_on_path(validator, spec_tasks):
    task = spec_tasks["h424242-0000"]
    t, q, qd, qdd = valid_row("h424242-0000")
    label = validator.check(task, t, q, qd, qdd).max_payload_kg
    tcp = load_panda().tcp_pose(q[len(t) // 2]).translation
    box = Box(tuple(tcp), (0.03, 0.03, 0.03))
    blocked = with_obstacles(task, box)
    v = validator.check(blocked, t, q, qd, qdd)
    expect_fail(v, 7, "collision", f"obstacle_{len(task.obstacles)}")
    assert v.max_payload_kg == pytest.approx(label, rel=1e-12)
    # the same box 0.5 m higher is clear of the arm
    clear = with_obstacles(task, Box((tcp[0], tcp[1], tcp[2] + 0.5), (0.03, 0.03, 0.03)))
    expect_valid(validator.check(clear, t, q, qd, qdd))


@pytest.fixture(scope="module")
def sweep_case():
    """A two-sample joint-1 sweep (static at both samples, valid dynamics) and a box at the TCP of the
    configuration halfway, which neither sample touches."""
    panda = load_panda()
    start, goal = panda.default_q.copy(), panda.default_q.copy()
    start[0], goal[0] = -0.6, 0.6
    t = np.array([0.0, 1.0])
    q = np.vstack([start, goal])
    z = np.zeros((2, 7))
    mid = 0.5 * (start + goal)
    tcp = panda.tcp_pose(mid).translation
    box = Box((tcp[0], tcp[1], tcp[2] + 0.03), (0.02, 0.02, 0.02))  # between the fingers' roots
    task = Task("sweep", start, goal, 2.0, [TABLE])
    return task, (t, q, z, z.copy()), box, mid


def test_condition_7_between_samples(validator, sweep_case):
    task, traj, box, mid = sweep_case
    expect_valid(validator.check(task, *traj))  # without the box
    blocked = with_obstacles(task, box)
    scene = CollisionScene(list(blocked.obstacles))
    t, q, _, _ = traj
    assert np.max(np.abs(q[1] - q[0])) > 1.0  # the validator has to interpolate
    assert not scene.in_collision(q[0]) and not scene.in_collision(q[1])
    assert scene.in_collision(mid)
    expect_fail(validator.check(blocked, *traj), 7, "collision", "obstacle_1")


def test_condition_7_interpolation_resolution(validator, sweep_case):
    """A small box that the sweep touches only over short arcs of joint 1 (each >= 0.05 rad, so any
    interpolation at <= 0.05 rad must land in one) lying between the points of a 0.1 rad grid: a
    validator interpolating more coarsely than SPEC 6.7 would miss it."""
    task, traj, _, _ = sweep_case
    panda = load_panda()
    q0, q1 = traj[1]
    near = q0.copy()
    near[0] = 0.25
    tcp = panda.tcp_pose(near).translation
    blocked = with_obstacles(task, Box((tcp[0], tcp[1], tcp[2] + 0.03), (0.002, 0.002, 0.002)))
    scene = CollisionScene(list(blocked.obstacles))
    angle = np.linspace(-0.6, 0.6, 4801)  # 0.00025 rad
    hits = scene.in_collision_batch(q0 + ((angle + 0.6) / 1.2)[:, None] * (q1 - q0))
    idx = np.flatnonzero(hits)
    assert len(idx) > 0
    runs = np.split(idx, np.flatnonzero(np.diff(idx) > 1) + 1)
    assert all(angle[r[-1]] - angle[r[0]] >= 0.055 for r in runs), [(angle[r[0]], angle[r[-1]]) for r in runs]
    coarse = np.linspace(-0.6, 0.6, 13)  # 0.1 rad grid
    assert not scene.in_collision_batch(q0 + ((coarse + 0.6) / 1.2)[:, None] * (q1 - q0)).any()
    expect_fail(validator.check(blocked, *traj), 7, "collision", "obstacle_1")


@pytest.mark.parametrize("end", [0, 1])
def test_condition_7_only_at_an_end_sample(validator, sweep_case, end):
    """A box that only the first (or last) sample touches, over less than 0.05 rad of the sweep: the
    samples themselves are checked, not only the interpolated points between them."""
    task, traj, _, _ = sweep_case
    q0, q1 = traj[1]
    near = (q0, q1)[end].copy()
    near[0] += -0.2 if end == 0 else 0.2  # beyond the sweep's end
    tcp = load_panda().tcp_pose(near).translation
    blocked = with_obstacles(task, Box((tcp[0], tcp[1], tcp[2] + 0.03), (0.002, 0.002, 0.002)))
    angle = np.linspace(-0.6, 0.6, 4801)
    hits = CollisionScene(list(blocked.obstacles)).in_collision_batch(q0 + ((angle + 0.6) / 1.2)[:, None] * (q1 - q0))
    assert hits[-end]
    touched = angle[hits]
    assert np.ptp(touched) < 0.04 and np.min(np.abs(touched - angle[-end])) == 0.0
    expect_fail(validator.check(blocked, *traj), 7, "collision", "obstacle_1")


@pytest.mark.parametrize("half, quat, hits", [
    ((0.15, 0.005, 0.005), (0.0, 0.0, 0.0, 1.0), True),   # long in x: reaches the hand's path
    ((0.15, 0.005, 0.005), (0.0, 0.0, np.sin(np.pi / 4), np.cos(np.pi / 4)), False),  # yawed: long in y, outside
    ((0.005, 0.15, 0.005), (0.0, 0.0, 0.0, 1.0), False),
    ((0.005, 0.15, 0.005), (0.0, 0.0, np.sin(np.pi / 4), np.cos(np.pi / 4)), True),
    ((0.005, 0.005, 0.15), (0.0, np.sin(np.pi / 4), 0.0, np.cos(np.pi / 4)), True),  # pitched: long in x
])
def test_condition_7_rotated_box(validator, sweep_case, half, quat, hits):
    """A slab centred 0.15 m beyond the hand's path (radially, at y = 0), checked in the order x, y, z, w."""
    task, traj, _, mid = sweep_case
    tcp = load_panda().tcp_pose(mid).translation
    box = Box((tcp[0] + 0.15, tcp[1], tcp[2] + 0.03), half, quat)
    v = validator.check(with_obstacles(task, box), *traj)
    if hits:
        expect_fail(v, 7, "collision", "obstacle_1")
    else:
        expect_valid(v)


def test_condition_7_self_collision(validator):
    """A configuration in self-collision (found by a seeded search, no obstacles at all) held at rest."""
    rng = np.random.default_rng(7)
    scene = CollisionScene([])
    for _ in range(5000):
        q = rng.uniform(Q_MIN, Q_MAX)
        if scene.in_collision(q):
            break
    else:
        pytest.fail("no self-colliding configuration found")
    pair = scene.colliding_pair(q)
    assert pair is not None and all(name.startswith("panda_") for name in pair)
    task = Task("self", q, q, 0.0, [])
    z = np.zeros((2, 7))
    v = validator.check(task, np.array([0.0, 1.0]), np.vstack([q, q]), z, z.copy(), payload_kg=0.0)
    expect_fail(v, 7, "collision", "panda_")
    assert "obstacle" not in v.reason


def test_scene_argument_is_used(validator, spec_tasks):
    # an explicitly passed scene takes the place of the task's obstacles
    task = spec_tasks["h424242-0000"]
    t, q, qd, qdd = valid_row("h424242-0000")
    tcp = load_panda().tcp_pose(q[len(t) // 2]).translation
    scene = CollisionScene(list(task.obstacles) + [Box(tuple(tcp), (0.03, 0.03, 0.03))])
    expect_fail(validator.check(task, t, q, qd, qdd, scene=scene), 7, "collision")


# ----------------------------------------------------------------------------------------------
# valid trajectories


@pytest.mark.parametrize("task_id", ["h424242-0001", "h424242-0003"])
def test_minimum_jerk_trajectory_is_valid(validator, spec_tasks, task_id):
    task = spec_tasks[task_id]
    traj = quintic(task.start, task.goal, 2.0, 121)
    v = validator.check(task, *traj)
    expect_valid(v)
    assert v.max_payload_kg > task.payload_kg


def test_payload_defaults_to_task(validator, spec_tasks):
    traj = valid_row("h424242-0000")
    task = spec_tasks["h424242-0000"]
    label = validator.check(task, *traj).max_payload_kg
    heavy = task.with_payload(label * 1.01)
    expect_fail(validator.check(heavy, *traj), 6, "torque")
    expect_valid(validator.check(heavy, *traj, payload_kg=task.payload_kg))


@pytest.mark.parametrize("task_id", ["h424242-0000", "h424242-0004"])
def test_payload_at_label(validator, spec_tasks, task_id):
    """payload_kg="label" checks at the trajectory's own exact label, which passes condition 6 by definition."""
    traj = valid_row(task_id)
    task = spec_tasks[task_id].with_payload(100.0)
    expect_fail(validator.check(task, *traj), 6, "torque")
    v = validator.check(task, *traj, payload_kg="label")
    expect_valid(v)
    (row,) = [r for r in ROWS if r["case"] == "valid" and r["task_id"] == task_id]
    assert v.max_payload_kg == pytest.approx(row["max_payload_kg"], rel=1e-6)
    # a trajectory failing earlier still reports that condition
    t, q, qd, qdd = traj
    expect_fail(validator.check(task, t, q, 0.9 * qd, qdd, payload_kg="label"), 4, "integrate")


def test_payload_at_label_with_overflowing_acceleration(validator):
    q0 = load_panda().default_q
    task = Task("overflow", q0, q0, 1.0, [])
    t = np.array([0.0, 1e-320, 1.0])  # a subnormal first interval: 0.005 / 1e-320 overflows
    q = np.vstack([q0] * 3)
    qd = np.zeros((3, 7))
    qd[1, 0] = 0.005
    qdd = np.zeros((3, 7))
    with np.errstate(over="ignore"):
        expect_fail(validator.check(task, t, q, qd, qdd), 5, "between samples")
        expect_fail(validator.check(task, t, q, qd, qdd, payload_kg="label"), 5, "between samples")


# ----------------------------------------------------------------------------------------------
# remembered verdicts


def test_a_remembered_verdict_follows_the_bytes(validator, spec_tasks, monkeypatch):
    """The same task and arrays are checked once; changing any array in place, the payload or the
    obstacles is a new check."""
    import collections

    import pipeline.core.validity as validity

    monkeypatch.setattr(validity, "_MEMO", collections.OrderedDict())  # nothing remembered from other tests
    calls = []
    real = Validator._check
    monkeypatch.setattr(Validator, "_check", lambda self, *a: calls.append(1) or real(self, *a))
    task = spec_tasks["h424242-0000"]
    t, q, qd, qdd = valid_row()
    expect_valid(validator.check(task, t, q, qd, qdd))
    expect_valid(Validator().check(task, t, q, qd, qdd))  # another validator of the same robot
    assert len(calls) == 1
    qd[3] *= 50.0  # in place: the remembered verdict must not be reused
    expect_fail(validator.check(task, t, q, qd, qdd), 3)
    assert len(calls) == 2
    qd[3] /= 50.0
    validator.check(task.with_payload(task.payload_kg + 30.0), t, q, qd, qdd)
    validator.check(with_obstacles(task, Box((9.0, 9.0, 9.0), (0.1, 0.1, 0.1))), t, q, qd, qdd)
    assert len(calls) == 4


def test_remembered_collision_follows_positions_and_obstacles(validator, sweep_case, monkeypatch):
    """`first_collision` (condition 7 by itself) is computed once per obstacles and position bytes: a
    remembered free path that is then edited in place, or checked among other obstacles, is checked again,
    and the validator's condition 7 agrees with it in both directions."""
    import collections

    import pipeline.core.validity as validity

    monkeypatch.setattr(validity, "_COLLISION_MEMO", collections.OrderedDict())
    task, traj, box, mid = sweep_case
    t, q, qd, qdd = (np.array(x) for x in traj)
    blocked = with_obstacles(task, box)
    assert validity.first_collision(task, q) == -1
    hit = validity.first_collision(blocked, q)
    assert hit > 0 and hit == CollisionScene(list(blocked.obstacles)).first_collision(densify(q))
    assert len(validity._COLLISION_MEMO) == 2
    expect_fail(validator.check(blocked, t, q, qd, qdd), 7, "collision", "obstacle_1")
    expect_valid(validator.check(task, t, q, qd, qdd))
    still = np.vstack([q[0], q[0]])  # no motion: free among the same obstacles
    assert validity.first_collision(blocked, still) == -1
    still[1] = q[1]  # edited in place into the colliding sweep: not the remembered -1
    assert validity.first_collision(blocked, still) == hit
    assert len(validity._COLLISION_MEMO) == 3  # the edited path has the sweep's bytes: remembered already
