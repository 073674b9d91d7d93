"""Execution at 1 kHz: SPEC section 8, a property reported beside validity (section 6).

`reference_stream` builds the reference 1 kHz joint command stream of a trajectory: on each interval the
quintic Hermite polynomial per joint matching q, qd and qdd at both ends, evaluated at
tau_k = min(k dt, t_end) for k = 0 .. ceil(t_end / dt), with its derivatives exact. `check_executable`
takes the finite differences of that stream as libfranka does (the arm at rest at q_c[0] before it) and
checks them, the positions and the section 2 torque at every command against the arm's limits, in the
order position, velocity, acceleration, jerk, torque. The torque rate is reported, not required.

Verdicts are remembered per process (the last `MEMO_SIZE`), keyed on the exact bytes of the arrays, the
payload and the robot model object, as the section 6 validator does.
"""

from __future__ import annotations

import math
from collections import OrderedDict
from dataclasses import dataclass, field

import numpy as np

from pipeline.core.dynamics import RELATIVE_SLACK, PayloadDynamics
from pipeline.core.robot import NDOF, Q_MAX, Q_MIN, QD_MAX, QDD_MAX, TAU_MAX
from pipeline.core.tasks import Task

COMMAND_DT = 1e-3  # s: the Panda's control period
JERK_MAX = np.array([7500.0, 3750.0, 5000.0, 6250.0, 7500.0, 10000.0, 10000.0])  # rad/s^3, kMaxJointJerk
TORQUE_RATE_MAX = 1000.0  # Nm/s, libfranka's kMaxTorqueRate (reported, not required)
LIMIT_ORDER = ("position", "velocity", "acceleration", "jerk", "torque")
MEMO_SIZE = 64
MAX_CHECKED_S = 600.0  # a trajectory longer than this is not checked and not executable: its stream alone
# would hold over 600,000 commands (gigabytes of interpolation coefficients), and no motion of this arm's
# tasks takes ten minutes
_MEMO: OrderedDict = OrderedDict()
_DEFAULT_DYNAMICS: list[PayloadDynamics] = []


@dataclass(frozen=True)
class CommandStream:
    """A joint command stream at a fixed period: `time` (K,) and `q`, `qd`, `qdd` (K, 7)."""

    time: np.ndarray
    q: np.ndarray
    qd: np.ndarray
    qdd: np.ndarray

    def __len__(self) -> int:
        return len(self.time)


@dataclass(frozen=True)
class ExecutionVerdict:
    """SPEC 8 verdict of one stream.

    `reason` is empty when executable, else the first failed check (in the order of `LIMIT_ORDER`) with
    its worst command: joint, command index and time, ratio (excursion in rad for positions). `ratios` holds the worst value of each limit over
    the whole stream: "position" is the largest signed excursion beyond a position limit in rad (negative:
    the smallest margin inside the limits), the others the largest |value| / limit. `torque_rate_ratio` is
    the largest |tau[k] - tau[k-1]| / dt / TORQUE_RATE_MAX. `commands` is the stream's length K."""

    executable: bool
    reason: str
    ratios: dict = field(default_factory=dict)
    torque_rate_ratio: float = float("nan")
    commands: int = 0

    def __bool__(self) -> bool:
        return self.executable


def _hermite_coefficients(t: np.ndarray, q: np.ndarray, qd: np.ndarray, qdd: np.ndarray) -> np.ndarray:
    """Coefficients (6, N-1, 7) of the quintic per interval in local time u = tau - t_i:
    p(u) = c0 + c1 u + ... + c5 u^5 with p, p', p'' equal to (q, qd, qdd) at u = 0 and u = h."""
    h = np.diff(t)[:, None]
    p0, p1, v0, v1, a0, a1 = q[:-1], q[1:], qd[:-1], qd[1:], qdd[:-1], qdd[1:]
    dp = p1 - p0
    h2 = h * h
    c3 = (20.0 * dp - (8.0 * v1 + 12.0 * v0) * h - (3.0 * a0 - a1) * h2) / (2.0 * h2 * h)
    c4 = (-30.0 * dp + (14.0 * v1 + 16.0 * v0) * h + (3.0 * a0 - 2.0 * a1) * h2) / (2.0 * h2 * h2)
    c5 = (12.0 * dp - 6.0 * (v1 + v0) * h - (a0 - a1) * h2) / (2.0 * h2 * h2 * h)
    return np.stack([p0, v0, 0.5 * a0, c3, c4, c5])


def command_count(t_end: float, dt: float = COMMAND_DT) -> int:
    """Number of commands K = ceil(t_end / dt) + 1 of a stream lasting t_end."""
    return int(math.ceil(t_end / dt)) + 1


def _derivative_maps() -> np.ndarray:
    """(3, 6, 6): row p of map d gives the coefficient of u^p in the d-th derivative of sum_c c_c u^c."""
    maps = np.zeros((3, 6, 6))
    for d in range(3):
        for p in range(6 - d):
            maps[d, p, p + d] = math.perm(p + d, d)
    return maps


_DERIVATIVE_MAPS = _derivative_maps()


def reference_stream(t, q, qd, qdd, dt: float = COMMAND_DT) -> CommandStream:
    """The SPEC 8 reference stream of a trajectory (t (N,), q/qd/qdd (N, 7), t[0] = 0 and increasing):
    the quintic Hermite interpolant evaluated at tau_k = min(k dt, t[-1]), k = 0 .. ceil(t[-1] / dt),
    positions, velocities and accelerations all from the polynomials themselves (one Horner pass over
    the three, with the coefficients of each interval gathered per command)."""
    t = np.asarray(t, dtype=float)
    q, qd, qdd = (np.asarray(x, dtype=float) for x in (q, qd, qdd))
    t_end = float(t[-1])
    tau = np.minimum(np.arange(command_count(t_end, dt)) * dt, t_end)
    coef = _hermite_coefficients(t, q, qd, qdd)  # (6, N-1, 7)
    per_interval = np.einsum("dpc,cnj->npdj", _DERIVATIVE_MAPS, coef).reshape(len(t) - 1, 6, 3 * NDOF)
    idx = np.clip(np.searchsorted(t, tau, side="right") - 1, 0, len(t) - 2)
    c = np.take(per_interval, idx, axis=0)  # (K, 6, 21): u^p coefficients of q, qd, qdd per command
    u = (tau - t[idx])[:, None]
    out = c[:, 5]
    for p in range(4, -1, -1):
        out = out * u + c[:, p]
    out = out.reshape(len(tau), 3, NDOF)
    return CommandStream(tau, out[:, 0], out[:, 1], out[:, 2])


def finite_differences(q_c: np.ndarray, dt: float = COMMAND_DT) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Velocity, acceleration and jerk (each (K, 7)) as libfranka takes them from commanded positions,
    the arm at rest at q_c[0] before the stream (q_c[-1] = q_c[0], v[-1] = a[-1] = 0)."""
    v = np.diff(q_c, axis=0, prepend=q_c[:1]) / dt
    a = np.diff(v, axis=0, prepend=np.zeros((1, q_c.shape[1]))) / dt
    j = np.diff(a, axis=0, prepend=np.zeros((1, q_c.shape[1]))) / dt
    return v, a, j


def default_dynamics() -> PayloadDynamics:
    """One PayloadDynamics per process for callers that pass none."""
    if not _DEFAULT_DYNAMICS:
        _DEFAULT_DYNAMICS.append(PayloadDynamics())
    return _DEFAULT_DYNAMICS[0]


def _worst_reason(name: str, ratio: np.ndarray, times: np.ndarray, unit: str = "x") -> str:
    """Reason naming the worst command (its index, time and joint) of a failed limit and its ratio."""
    k, j = np.unravel_index(int(np.argmax(ratio)), ratio.shape)
    value = f"{ratio[k, j]:.3e} rad outside" if unit == "rad" else f"{ratio[k, j]:.4f}x"
    return f"{name} limit at 1 kHz: joint {j + 1} at command {k} (t = {times[k]:.3f} s), {value}"


def _malformed(t, q, qd, qdd) -> str:
    n = len(t) if t.ndim == 1 else -1
    if n < 2 or any(x.shape != (n, NDOF) for x in (q, qd, qdd)):
        return f"shapes: t {t.shape}, q {q.shape}, qd {qd.shape}, qdd {qdd.shape}; need N x 7, N >= 2"
    if not all(np.all(np.isfinite(x)) for x in (t, q, qd, qdd)):
        return "non-finite values"
    if t[0] != 0.0 or not np.all(np.diff(t) > 0):
        return "time must start at 0 and increase strictly"
    return ""


def check_executable(task_or_payload: Task | float, t, q, qd, qdd, dynamics: PayloadDynamics | None = None,
                     stream: CommandStream | None = None) -> ExecutionVerdict:
    """SPEC 8 verdict of a trajectory at the task's payload (or at `task_or_payload` kg): the reference
    1 kHz stream (or `stream`, when the caller sends a different one) within position limits, its finite
    differences within the velocity, acceleration and jerk limits, and its section 2 torque within
    tau_max at every command (relative slack 1e-3 on all but positions). Malformed input (shapes,
    non-finite values, time not starting at 0 or not increasing) is not executable, with the reason."""
    payload_kg = float(task_or_payload.payload_kg if isinstance(task_or_payload, Task) else task_or_payload)
    dynamics = dynamics or default_dynamics()
    try:
        t = np.asarray(t, dtype=float)
        q, qd, qdd = (np.asarray(x, dtype=float) for x in (q, qd, qdd))
    except (TypeError, ValueError):
        return ExecutionVerdict(False, "trajectory arrays are ragged or not numeric")
    arrays = (t, q, qd, qdd) if stream is None else (t, q, qd, qdd, stream.time, stream.q, stream.qd, stream.qdd)
    key = (id(dynamics.panda), payload_kg, tuple((x.shape, np.ascontiguousarray(x).tobytes()) for x in arrays))
    hit = _MEMO.get(key)
    if hit is not None and hit[0] is dynamics.panda:
        _MEMO.move_to_end(key)
        return hit[1]
    verdict = _check(payload_kg, t, q, qd, qdd, dynamics, stream)
    _MEMO[key] = (dynamics.panda, verdict)
    if len(_MEMO) > MEMO_SIZE:
        _MEMO.popitem(last=False)
    return verdict


def _check(payload_kg: float, t, q, qd, qdd, dynamics: PayloadDynamics, stream: CommandStream | None):
    problem = _malformed(t, q, qd, qdd)
    if problem:
        return ExecutionVerdict(False, problem)
    if stream is None and t[-1] > MAX_CHECKED_S:
        return ExecutionVerdict(False, f"lasts {t[-1]:.4g} s, longer than the {MAX_CHECKED_S:g} s a 1 kHz "
                                       "stream is checked for")
    s = reference_stream(t, q, qd, qdd) if stream is None else stream
    v, a, j = finite_differences(s.q)
    tau = dynamics.torque(s.q, s.qd, s.qdd, payload_kg)
    excursion = np.maximum(s.q - Q_MAX, Q_MIN - s.q)
    ratios = {
        "position": float(np.max(excursion)),
        "velocity": float(np.max(np.abs(v) / QD_MAX)),
        "acceleration": float(np.max(np.abs(a) / QDD_MAX)),
        "jerk": float(np.max(np.abs(j) / JERK_MAX)),
        "torque": float(np.max(np.abs(tau) / TAU_MAX)),
    }
    rate = np.abs(np.diff(tau, axis=0)) / COMMAND_DT / TORQUE_RATE_MAX
    torque_rate_ratio = float(np.max(rate)) if len(rate) else 0.0
    reason = ""
    if ratios["position"] > 0.0:
        reason = _worst_reason("position", excursion, s.time, unit="rad")
    else:
        for name, value, limit in (("velocity", v, QD_MAX), ("acceleration", a, QDD_MAX), ("jerk", j, JERK_MAX),
                                   ("torque", tau, TAU_MAX)):
            if ratios[name] > 1.0 + RELATIVE_SLACK:
                reason = _worst_reason(name, np.abs(value) / limit, s.time)
                break
    return ExecutionVerdict(not reason, reason, ratios, torque_rate_ratio, len(s))
