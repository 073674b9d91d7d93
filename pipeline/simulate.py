"""Simulated execution: closed-loop tracking of a trajectory by the Panda carrying its payload.

Plant.  The 7-DoF arm of SPEC section 1 with the payload point mass `m` appended at
`panda_hand_tcp` (built exactly as `robot.load_panda` builds `model_unit_payload`, with mass `m`
instead of 1 kg), so its inverse dynamics is the SPEC section 2 torque.  Gaz friction acts against
the motion: `qdd = ABA(q, qd, tau_cmd - tau_f(qd))`.  No motor dynamics, no rotor inertia, no
joint elasticity, no sensor noise or delay: this is the most favourable plant the torque model
allows, so a trajectory that cannot be tracked here cannot be tracked on the robot either.

Reference.  By default (`interpolation="stream"`) the reference is the SPEC 8 reference command stream
(`pipeline.core.execution.reference_stream`): the quintic Hermite on `(q, qd, qdd)` per interval at
`min(k dt, t_end)`, the commands the robot receives, one per control period (the controller runs on the
stream's own grid: `steps = ceil(t_end / dt)`, `dt` exact, the last command holding the goal).  Its
saturation and tracking error are those of the stream that `supernominal export` writes.

The other references are evaluated on a grid of `dt` adjusted down so that a whole number of steps ends
exactly at the trajectory's final time.  `interpolation="cubic"` is a cubic Hermite spline on the
sampled `(q, qd)`: it passes through every sample position and velocity,
is C1, and its acceleration (the spline's own second derivative, linear inside each interval, so
the reference is self-consistent) has mean `a_i = (qd_i+1 - qd_i)/dt` over interval i -- the
acceleration SPEC 6.5/6.6 check at midpoints.  It deviates from `a_i` by at most
`6 |q_i+1 - q_i - dt (qd_i + qd_i+1)/2| / dt^2`, which SPEC 6.4 bounds by 1.5 qdd_max; for
trajectories with constant acceleration per interval it equals `a_i` exactly.  The sampled `qdd`
is not used by the cubic reference.  `interpolation="quintic"` uses a quintic Hermite on
`(q, qd, qdd)` instead (C2, reproduces the sampled qdd at the samples).
`interpolation="constant-acceleration"` is the motion SPEC 6.6 checks at midpoints: acceleration
`a_i` throughout interval i, velocity linear through the sampled qd, position exact at the start of
each interval and off by the SPEC 6.4 defect (<= qdd_max dt^2/4) at its end, so the position
reference steps by that much at each sample.  No motion through the samples avoids deviating from
`a_i` by 4 |defect| / dt^2 somewhere in the interval (the cubic spline deviates by 1.5 times that),
so torque between samples is not bounded by SPEC 6.6 under any of them.

Controller (1 kHz, torque held constant over each control period, clipped at TAU_MAX):

* ``"computed-torque"``: `tau = M(q)(qdd_ref + Kp e + Kd edot) + h(q, qd) + tau_f(qd)`, evaluated
  as one RNEA of the controller's model (the plant itself unless `controller_payload_kg` differs),
  with `e = q_ref - q`.  Gains in 1/s^2 and 1/s; default critically damped at 40 rad/s.
* ``"pd-ff"``: `tau = tau_ff(q_ref, qd_ref, qdd_ref) + Kp e + Kd edot` with `tau_ff` the SPEC 2 torque
  (`PayloadDynamics.torque`, friction included).  Gains in Nm/rad and Nm s/rad, scalars, 7-vectors
  (diagonal) or 7x7 matrices; default: the joint-space inertia matrix at the start configuration
  (payload included) times 40^2 and 2*40, the same bandwidth as computed torque near the start.
  Diagonal (decentralised) gains do not work at that bandwidth: diag(M)*40^2 and diag(M)*80 make
  the coupled mode of joints 1/3/5 (eigenvalue of M^-1 diag(M) up to ~60) unstable at 1 kHz, and
  robot-style fixed gains (Franka's 10-15 Nm s/rad on joint 7, which has 0.0067 kg m^2 here and no
  rotor inertia) are unstable too.

Integration.  Each control period is integrated with classical RK4 (default; friction re-evaluated at
every stage) or semi-implicit Euler (`integrator="euler"`).  The step is the control period (see
Reference for its grid).  Errors are measured at every
step; `hold_s > 0` keeps regulating to the final sample for that long after the trajectory ends
(the final error is then the error at the end of the hold).

Saturation: a control step saturates when some |tau_cmd_j| > TAU_MAX_j (strictly, before
clipping).  Valid trajectories may themselves carry up to 1e-3 relative torque slack (SPEC 6.3);
`max_torque_ratio` (unclipped |tau_cmd|/TAU_MAX, per joint) shows how marginal a saturation is.
"""

from __future__ import annotations

import functools
import math
import time
from dataclasses import asdict, dataclass, field

import numpy as np
import pinocchio as pin

from pipeline.core.robot import NDOF, TAU_MAX, friction_torque, load_panda

CONTROLLERS = ("computed-torque", "pd-ff")
INTERPOLATIONS = ("stream", "cubic", "quintic", "constant-acceleration")
DEFAULT_BANDWIDTH = 40.0  # rad/s, critically damped
TORQUE_SLACK = 1e-3  # SPEC 6.3 relative torque slack


@dataclass
class TrackingResult:
    controller: str
    payload_kg: float
    steps: int
    dt: float
    max_joint_error_rad: float  # max over time and joints of |q_ref - q|
    rms_joint_error_rad: float  # RMS over time and joints
    max_joint_error_per_joint: np.ndarray  # (7,)
    max_tcp_error_m: float  # max over time of |p_tcp(q_ref) - p_tcp(q)|
    final_joint_error_rad: float  # max over joints at the last step
    final_tcp_error_m: float
    saturated: bool  # some |tau_cmd| > TAU_MAX at some step (before clipping)
    saturated_fraction: float  # fraction of control steps with some joint clipped
    saturated_beyond_slack: bool  # some |tau_cmd| > TAU_MAX (1 + 1e-3)
    max_torque_ratio: np.ndarray  # (7,) max over time of unclipped |tau_cmd| / TAU_MAX
    diverged: bool  # the state became non-finite (simulation stopped there)
    wall_s: float
    interpolation: str = "stream"  # the reference followed (module docstring)
    series: dict | None = field(default=None, repr=False)

    def summary(self) -> dict:
        """JSON-friendly scalars and per-joint lists (no time series)."""
        out = {}
        for k, v in asdict(self).items():
            if k == "series":
                continue
            out[k] = v.tolist() if isinstance(v, np.ndarray) else v
        return out


# ----------------------------------------------------------------------------------------------
# models


@functools.lru_cache(maxsize=16)
def plant_model(payload_kg: float) -> pin.Model:
    """The arm with a point mass `payload_kg` appended at the TCP frame (as robot.py builds the
    unit-payload model); the bare arm for 0 kg."""
    panda = load_panda()
    model = pin.Model(panda.model)
    if payload_kg != 0.0:
        frame = model.frames[panda.tcp_frame_id]
        model.appendBodyToJoint(frame.parentJoint, pin.Inertia(float(payload_kg), np.zeros(3), np.zeros((3, 3))),
                                frame.placement)
    return model


@functools.lru_cache(maxsize=1)
def _payload_dynamics():
    from pipeline.core.dynamics import PayloadDynamics

    return PayloadDynamics()


# ----------------------------------------------------------------------------------------------
# reference interpolation

# p(s) = sum_k c_k s^k on s in [0, 1], c = B @ [p0, h v0, p1, h v1] (cubic) or
# c = B @ [p0, h v0, h^2 a0, p1, h v1, h^2 a1] (quintic)
_CUBIC = np.array([
    [1, 0, 0, 0],
    [0, 1, 0, 0],
    [-3, -2, 3, -1],
    [2, 1, -2, 1],
], dtype=float)
_QUINTIC = np.array([
    [1, 0, 0, 0, 0, 0],
    [0, 1, 0, 0, 0, 0],
    [0, 0, 0.5, 0, 0, 0],
    [-10, -6, -1.5, 10, -4, 0.5],
    [15, 8, 1.5, -15, 7, -1],
    [-6, -3, -0.5, 6, -3, 0.5],
], dtype=float)


def interpolate_reference(t, q, qd, qdd, times, interpolation: str = "cubic"):
    """(q_ref, qd_ref, qdd_ref), each (len(times), 7), of the Hermite spline through the samples;
    times beyond the last sample hold the last sample at rest."""
    t = np.asarray(t, dtype=float)
    q, qd, qdd = (np.asarray(x, dtype=float) for x in (q, qd, qdd))
    times = np.asarray(times, dtype=float)
    i = np.clip(np.searchsorted(t, times, side="right") - 1, 0, len(t) - 2)
    h = (t[i + 1] - t[i])[:, None]
    s = np.clip((times - t[i])[:, None] / h, 0.0, 1.0)
    if interpolation == "cubic":
        knots = np.stack([q[i], h * qd[i], q[i + 1], h * qd[i + 1]])  # (4, K, 7)
        coef = np.einsum("kj,jnd->knd", _CUBIC, knots)
    elif interpolation == "quintic":
        knots = np.stack([q[i], h * qd[i], h * h * qdd[i], q[i + 1], h * qd[i + 1], h * h * qdd[i + 1]])
        coef = np.einsum("kj,jnd->knd", _QUINTIC, knots)
    elif interpolation == "constant-acceleration":
        a = (qd[i + 1] - qd[i]) / h
        tau = times[:, None] - t[i][:, None]
        return _hold_after(t, q, times, q[i] + tau * qd[i] + 0.5 * tau * tau * a, qd[i] + tau * a, a)
    else:
        raise ValueError(f"interpolation must be one of {INTERPOLATIONS[1:]} here (\"stream\" is "
                         f"simulate_tracking's own), not {interpolation!r}")
    deg = coef.shape[0] - 1
    p = np.zeros_like(coef[0])
    dp = np.zeros_like(coef[0])
    ddp = np.zeros_like(coef[0])
    for k in range(deg, -1, -1):  # Horner for the value and both derivatives
        ddp = ddp * s + dp * 2.0
        dp = dp * s + p
        p = p * s + coef[k]
    return _hold_after(t, q, times, p, dp / h, ddp / (h * h))


def _hold_after(t, q, times, q_ref, qd_ref, qdd_ref):
    after = times > t[-1]
    if np.any(after):
        q_ref[after] = q[-1]
        qd_ref[after] = 0.0
        qdd_ref[after] = 0.0
    return q_ref, qd_ref, qdd_ref


def _stream_reference(t, q, qd, qdd, dt: float, hold_s: float):
    """(q_ref, qd_ref, qdd_ref, dt) of the SPEC 8 reference stream at period dt, followed by the goal
    at rest for `hold_s` (whole periods, rounded up)."""
    from pipeline.core.execution import reference_stream

    stream = reference_stream(t, q, qd, qdd, dt)
    hold = max(0, int(math.ceil(float(hold_s) / dt - 1e-9)))
    at_rest = np.zeros((hold, NDOF))
    return (np.vstack([stream.q, np.repeat(stream.q[-1:], hold, axis=0)]), np.vstack([stream.qd, at_rest]),
            np.vstack([stream.qdd, at_rest]), float(dt))


# ----------------------------------------------------------------------------------------------
# simulation


def _as_gain(x) -> np.ndarray:
    """A scalar, a 7-vector (diagonal) or a 7x7 matrix, as a 7x7 matrix."""
    a = np.asarray(x, dtype=float)
    if a.ndim == 2:
        if a.shape != (NDOF, NDOF):
            raise ValueError(f"gain matrix must be {NDOF}x{NDOF}, not {a.shape}")
        return a.copy()
    return np.diag(np.broadcast_to(a, (NDOF,)).astype(float))


def default_gains(controller: str, q_start: np.ndarray, payload_kg: float, bandwidth: float = DEFAULT_BANDWIDTH):
    """(Kp, Kd) as 7x7 matrices: critically damped at `bandwidth` rad/s.  Computed torque: w^2 I and
    2 w I (1/s^2, 1/s).  PD + feed-forward: w^2 M(q_start) and 2 w M(q_start) (Nm/rad, Nm s/rad),
    M the joint-space inertia of the arm carrying the payload."""
    w = float(bandwidth)
    if controller == "computed-torque":
        return np.eye(NDOF) * w * w, np.eye(NDOF) * 2.0 * w
    plant = plant_model(float(payload_kg))
    m = pin.crba(plant, plant.createData(), np.asarray(q_start, dtype=float))
    m = np.triu(m) + np.triu(m, 1).T
    return m * w * w, m * 2.0 * w


def simulate_tracking(t, q, qd, qdd, payload_kg: float, controller: str = "computed-torque", dt: float = 1e-3,
                      kp=None, kd=None, *, controller_payload_kg: float | None = None,
                      interpolation: str = "stream", integrator: str = "rk4", hold_s: float = 0.0,
                      return_series: bool = False) -> TrackingResult:
    """Track the trajectory (t, q, qd, qdd) in closed loop on the arm carrying `payload_kg` (module
    docstring: plant, reference, controllers, integration).  The plant starts at the first sample.

    `controller_payload_kg` (default: `payload_kg`) is the payload the controller's model assumes:
    computed torque's RNEA model, or pd-ff's feed-forward; the plant always carries `payload_kg`."""
    if controller not in CONTROLLERS:
        raise ValueError(f"controller must be one of {CONTROLLERS}, not {controller!r}")
    if integrator not in ("rk4", "euler"):
        raise ValueError(f"integrator must be 'rk4' or 'euler', not {integrator!r}")
    wall0 = time.perf_counter()
    t = np.asarray(t, dtype=float)
    q, qd, qdd = (np.asarray(x, dtype=float) for x in (q, qd, qdd))
    t = t - t[0]
    if interpolation == "stream":
        q_ref, qd_ref, qdd_ref, h = _stream_reference(t, q, qd, qdd, dt, hold_s)
        steps = len(q_ref) - 1
        times = np.arange(steps + 1) * h
    else:
        duration = float(t[-1]) + max(float(hold_s), 0.0)
        steps = max(1, int(math.ceil(duration / dt - 1e-9)))
        h = duration / steps
        times = np.arange(steps + 1) * h
        times[-1] = duration
        q_ref, qd_ref, qdd_ref = interpolate_reference(t, q, qd, qdd, times, interpolation)
    # the acceleration fed forward over control period k: the reference's mean acceleration over
    # it (its velocity change / h), not its value at t_k, so the torque held over the period does
    # not lag a reference whose acceleration ramps (the cubic spline's does, by up to ~1e3 rad/s^3)
    qdd_ff = np.diff(qd_ref, axis=0) / h

    m_plant = float(payload_kg)
    m_ctrl = m_plant if controller_payload_kg is None else float(controller_payload_kg)
    plant = plant_model(m_plant)
    pdata = plant.createData()
    kp_default, kd_default = default_gains(controller, q[0], m_plant) if kp is None or kd is None else (None, None)
    kp = kp_default if kp is None else _as_gain(kp)
    kd = kd_default if kd is None else _as_gain(kd)
    if controller == "computed-torque":
        ctrl = plant if m_ctrl == m_plant else plant_model(m_ctrl)
        cdata = ctrl.createData()
        tau_ff = None
    else:
        tau_ff = _payload_dynamics().torque(q_ref[:-1], qd_ref[:-1], qdd_ff, m_ctrl)

    aba, rnea, fric = pin.aba, pin.rnea, friction_torque
    tau_max = TAU_MAX
    xs = np.empty((steps + 1, NDOF))
    vs = np.empty((steps + 1, NDOF))
    taus = np.empty((steps, NDOF))  # unclipped command
    x, v = q[0].copy(), qd[0].copy()
    xs[0], vs[0] = x, v
    diverged = False
    last = steps
    half = 0.5 * h
    for k in range(steps):
        e = q_ref[k] - x
        ed = qd_ref[k] - v
        if tau_ff is None:
            tau = rnea(ctrl, cdata, x, v, qdd_ff[k] + kp @ e + kd @ ed) + fric(v)
        else:
            tau = tau_ff[k] + kp @ e + kd @ ed
        taus[k] = tau
        u = np.clip(tau, -tau_max, tau_max)
        if integrator == "euler":
            a = aba(plant, pdata, x, v, u - fric(v))
            v = v + h * a
            x = x + h * v
        else:
            a1 = aba(plant, pdata, x, v, u - fric(v))
            v2 = v + half * a1
            a2 = aba(plant, pdata, x + half * v, v2, u - fric(v2))
            v3 = v + half * a2
            a3 = aba(plant, pdata, x + half * v2, v3, u - fric(v3))
            v4 = v + h * a3
            a4 = aba(plant, pdata, x + h * v3, v4, u - fric(v4))
            x = x + (h / 6.0) * (v + 2.0 * v2 + 2.0 * v3 + v4)
            v = v + (h / 6.0) * (a1 + 2.0 * a2 + 2.0 * a3 + a4)
        xs[k + 1], vs[k + 1] = x, v
        if not (np.all(np.isfinite(x)) and np.all(np.isfinite(v))):
            diverged, last = True, k + 1
            break

    xs, vs, taus = xs[: last + 1], vs[: last + 1], taus[:last]
    err = q_ref[: last + 1] - xs
    abs_err = np.abs(err)
    ratio = np.abs(taus) / tau_max
    sat_steps = np.any(ratio > 1.0, axis=1)

    fid = load_panda().tcp_frame_id
    tcp_err = np.empty(last + 1)
    for k in range(last + 1):  # TCP positions of the plant and of the reference (same kinematics)
        if not np.all(np.isfinite(xs[k])):
            tcp_err[k] = np.inf
            continue
        pin.framesForwardKinematics(plant, pdata, xs[k])
        p_act = pdata.oMf[fid].translation.copy()
        pin.framesForwardKinematics(plant, pdata, q_ref[k])
        tcp_err[k] = np.linalg.norm(pdata.oMf[fid].translation - p_act)

    series = None
    if return_series:
        series = {"t": times[: last + 1], "q": xs, "qd": vs, "q_ref": q_ref[: last + 1], "qd_ref": qd_ref[: last + 1],
                  "qdd_ref": qdd_ref[: last + 1], "tau_cmd": np.clip(taus, -tau_max, tau_max), "tau_unclipped": taus,
                  "tcp_error": tcp_err}
    with np.errstate(invalid="ignore"):
        return TrackingResult(
            controller=controller, payload_kg=m_plant, steps=last, dt=h,
            max_joint_error_rad=float(np.max(abs_err)) if not diverged else float("inf"),
            rms_joint_error_rad=float(np.sqrt(np.mean(err ** 2))) if not diverged else float("inf"),
            max_joint_error_per_joint=np.max(abs_err, axis=0),
            max_tcp_error_m=float(np.max(tcp_err)),
            final_joint_error_rad=float(np.max(abs_err[-1])) if not diverged else float("inf"),
            final_tcp_error_m=float(tcp_err[-1]),
            saturated=bool(np.any(sat_steps)),
            saturated_fraction=float(np.mean(sat_steps)) if len(sat_steps) else 0.0,
            saturated_beyond_slack=bool(np.any(ratio > 1.0 + TORQUE_SLACK)),
            max_torque_ratio=np.max(ratio, axis=0) if len(ratio) else np.zeros(NDOF),
            diverged=diverged, wall_s=time.perf_counter() - wall0, interpolation=interpolation, series=series,
        )


# ----------------------------------------------------------------------------------------------
# whole tables


def _vector(column, i: int) -> np.ndarray | None:
    scalar = column[i]
    if not scalar.is_valid:
        return None
    return scalar.values.to_numpy(zero_copy_only=False).astype(float)


def track_table(parquet_path, controller: str = "computed-torque", worst: int = 5, tolerance_rad: float = 1e-2,
                limit: int | None = None, **sim_kw) -> dict:
    """Simulate every `success == True` row of a SPEC section 5 table at its own payload_kg.

    Returns aggregate numbers (JSON-friendly): count, fraction never saturated (strictly, and beyond
    the SPEC 6.3 torque slack), median/max of the max joint error, median/max of the max TCP error,
    the rows whose max joint error exceeds `tolerance_rad` (or that diverged), and the `worst` rows
    by max joint error."""
    import pyarrow.parquet as pq

    from pipeline.shards import read_matrix

    table = pq.read_table(parquet_path)
    cols = set(table.column_names)
    success = table.column("success").to_pylist()
    idx = [i for i, s in enumerate(success) if s]
    if limit is not None:
        idx = idx[:limit]
    per_row = []
    wall0 = time.perf_counter()
    for i in idx:
        t = _vector(table.column("t"), i)
        q, qd, qdd = (read_matrix(table.column(k), i) for k in ("q", "qd", "qdd"))
        m = float(table.column("payload_kg")[i].as_py())
        res = simulate_tracking(t, q, qd, qdd, m, controller=controller, **sim_kw)
        per_row.append({
            "row": i,
            "task_id": table.column("task_id")[i].as_py() if "task_id" in cols else None,
            "method": table.column("method")[i].as_py() if "method" in cols else None,
            "payload_kg": m,
            "max_payload_kg": table.column("max_payload_kg")[i].as_py() if "max_payload_kg" in cols else None,
            "duration_s": float(t[-1] - t[0]),
            "max_joint_error_rad": res.max_joint_error_rad,
            "rms_joint_error_rad": res.rms_joint_error_rad,
            "max_tcp_error_m": res.max_tcp_error_m,
            "final_joint_error_rad": res.final_joint_error_rad,
            "final_tcp_error_m": res.final_tcp_error_m,
            "saturated": res.saturated,
            "saturated_fraction": res.saturated_fraction,
            "saturated_beyond_slack": res.saturated_beyond_slack,
            "max_torque_ratio": float(np.max(res.max_torque_ratio)),
            "max_torque_ratio_joint": int(np.argmax(res.max_torque_ratio)) + 1,
            "diverged": res.diverged,
        })
    n = len(per_row)

    def stat(key):
        vals = np.array([r[key] for r in per_row], dtype=float)
        return {"median": float(np.median(vals)), "max": float(np.max(vals))} if n else None

    def fraction(key):
        return sum(not r[key] for r in per_row) / n if n else None

    ranked = sorted(per_row, key=lambda r: -r["max_joint_error_rad"])
    untracked = [r for r in ranked if r["diverged"] or not r["max_joint_error_rad"] <= tolerance_rad]
    saturated = sorted((r for r in per_row if r["saturated"]), key=lambda r: -r["max_torque_ratio"])
    return {
        "table": str(parquet_path),
        "controller": controller,
        "settings": {"dt": sim_kw.get("dt", 1e-3), "interpolation": sim_kw.get("interpolation", "stream"),
                     "integrator": sim_kw.get("integrator", "rk4"), "kp": _jsonable(sim_kw.get("kp")),
                     "kd": _jsonable(sim_kw.get("kd")), "hold_s": sim_kw.get("hold_s", 0.0),
                     "controller_payload_kg": sim_kw.get("controller_payload_kg")},
        "rows": table.num_rows,
        "count": n,
        "fraction_never_saturated": fraction("saturated"),
        "fraction_never_saturated_beyond_slack": fraction("saturated_beyond_slack"),
        "max_joint_error_rad": stat("max_joint_error_rad"),
        "rms_joint_error_rad": stat("rms_joint_error_rad"),
        "max_tcp_error_m": stat("max_tcp_error_m"),
        "final_tcp_error_m": stat("final_tcp_error_m"),
        "max_torque_ratio": stat("max_torque_ratio"),
        "tolerance_rad": tolerance_rad,
        "not_tracked_within_tolerance": len(untracked),
        "not_tracked": [{k: r[k] for k in ("row", "task_id", "max_joint_error_rad", "max_tcp_error_m")} for r in untracked],
        "saturated": [{k: r[k] for k in ("row", "task_id", "max_torque_ratio", "max_torque_ratio_joint",
                                         "saturated_fraction", "max_joint_error_rad")} for r in saturated],
        "worst": ranked[:worst],
        "wall_s": time.perf_counter() - wall0,
    }


def _jsonable(x):
    if x is None:
        return None
    a = np.asarray(x, dtype=float)
    return a.tolist()
