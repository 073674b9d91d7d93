"""Time-optimal, jerk-limited timing of a given geometric path at the task's payload.

The positions q (N, 7) define the path: a cubic spline through them, parameterized by normalized arc
length s in [0, 1]. Along it, with u = sddot and x = sdot^2,

    qd = q'(s) sdot,   qdd = q'(s) u + q''(s) x,   tau = a(s) u + b(s) x + c(s) + friction(qd)

(a, b, c from one batched RNEA on the model carrying the payload). Every acceleration and torque
limit is then an interval on u whose ends move linearly with x, the velocity limits a bound on x,
at each of `gridpoints` points uniform in s. A step i -> i+1 (constant u) must meet the rows of both
its ends (TOPP-RA's interpolation discretization); the speed is also capped by the kinematic limits
at a few points inside each step, where the spline's curvature can peak. The admissible x of each
step is an interval (its lower end above 0 where rest alone breaks a torque limit), found by Newton
steps on the active rows of a concave piecewise-linear gap. A backward pass gives each gridpoint's
controllable interval (closed form per step), a forward pass accelerates as hard as the rows allow
inside it: the time-optimal bang-bang profile of TOPP-RA's reachability analysis. Friction depends
on the velocity: it is bounded at each point by its value at the speed the velocity limits allow
there (it lies between 0 and that value, being monotone), that speed capped where friction would
take more than `friction_share` of the torque room rest leaves.

The bang-bang path acceleration is then made jerk-limited by convolving s(t) with two box filters in
time (exactly, through the antiderivatives of the piecewise-quadratic s(t)): the first bounds
sddot's rate of change (jerk), the second makes it continuous, so that the quintic Hermite stream of
SPEC 8 between the output samples follows the motion. Their widths are set from the output sample
spacing and the jerk limits; the duration grows by their sum. The output samples are uniform in time
along the smoothed motion; positions are resampled along the spline (the caller screens collisions
again on them).

A final check with the project's validator (SPEC 6, collisions included) and `check_executable`
(SPEC 8) decides; on a limit failure the limit scale backs off by the worst ratio to a limit and the
passes run again on the same path coefficients, so the result is valid and executable, or None.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.interpolate import CubicSpline, PPoly

from pipeline.core.dynamics import PayloadDynamics
from pipeline.core.execution import JERK_MAX, check_executable
from pipeline.core.robot import (FRICTION_PHI1, FRICTION_PHI2, FRICTION_PHI3, NDOF, QD_MAX, QDD_MAX, TAU_MAX,
                                 friction_torque)
from pipeline.core.scene import arc_length_knots
from pipeline.core.tasks import Task
from pipeline.core.validity import Validator
from pipeline.planners.base import Trajectory

COLLISION_CONDITION = 7  # SPEC 6.7: no time scaling of the same path can change it
_HUGE = 1e30


@dataclass(frozen=True)
class TimeOptimalConfig:
    """Knobs of `time_optimal_trajectory`.

    gridpoints: points of the reachability grid, uniform in arc length along the path.
    fine_points: points inside each step where velocity and acceleration limits also bound the speed.
    smoothing_widths: widths of the two box filters on s(t), in output sample intervals.
    jerk_fraction: the first filter is at least wide enough that the path acceleration's rate of
        change keeps joint jerk below this fraction of libfranka's limits (its term q'(s) s''').
    friction_share: friction is bounded at each gridpoint at a speed where it takes at most this share
        of the torque room that rest leaves there.
    motion_floor: where rest holds the payload just under the scaled limit, the motion keeps at least
        this share of the scaled room that rest leaves under tau_max (without it the room for motion
        there shrinks to nothing and the profile crawls: tests/data/crawl_path.json, backed off to
        0.77 of the limits, took 2e7 s).
    max_duration_s: a timing longer than this is refused, its 1 kHz stream never built.
    backoff: largest factor on the limit scale after a trajectory fails a limit check; smaller when
        the worst ratio to a limit (less `backoff_margin`) asks for it.
    attempts: timings tried (the first at `limit_scale`, then backed off) before giving up.
    """

    gridpoints: int = 80
    fine_points: int = 3
    smoothing_widths: tuple[float, float] = (1.0, 1.0)
    jerk_fraction: float = 0.5
    friction_share: float = 0.5
    motion_floor: float = 0.25
    max_duration_s: float = 120.0
    backoff: float = 0.97
    backoff_margin: float = 0.01
    attempts: int = 8

    def __post_init__(self):
        if self.gridpoints < 3:
            raise ValueError(f"gridpoints must be >= 3, got {self.gridpoints}")
        if self.fine_points < 0:
            raise ValueError(f"fine_points must be >= 0, got {self.fine_points}")
        if len(self.smoothing_widths) != 2 or min(self.smoothing_widths) <= 0:
            raise ValueError(f"smoothing_widths must be two positive widths, got {self.smoothing_widths}")
        if not 0 < self.jerk_fraction <= 1:
            raise ValueError(f"jerk_fraction must be in (0, 1], got {self.jerk_fraction}")
        if not 0 < self.friction_share < 1:
            raise ValueError(f"friction_share must be in (0, 1), got {self.friction_share}")
        if not 0 <= self.motion_floor <= 1 or not self.max_duration_s > 0:
            raise ValueError(f"motion_floor must be in [0, 1] and max_duration_s > 0, got {self.motion_floor}, "
                             f"{self.max_duration_s}")
        if not 0 <= self.backoff_margin < 1:
            raise ValueError(f"backoff_margin must be in [0, 1), got {self.backoff_margin}")
        if not 0 < self.backoff < 1:
            raise ValueError(f"backoff must be in (0, 1), got {self.backoff}")
        if self.attempts < 1:
            raise ValueError(f"attempts must be >= 1, got {self.attempts}")


@dataclass
class TimeOptimalResult:
    """The trajectory (None on failure), why not, the limit scale it was timed at and the attempts."""

    trajectory: Trajectory | None
    failure: str = ""
    limit_scale: float = float("nan")
    attempts: int = 0


@dataclass
class PathCoefficients:
    """The spline path and, on the grid s (M,), q'(s), q''(s) (M, 7) and the torque coefficients
    a, b, c (M, 7) of tau = a u + b x + c (rigid body, at the payload; friction apart); q', q'' also
    at `fine_dq`, `fine_ddq` (M-1, F, 7): F points inside each step, where the path's curvature may
    peak between gridpoints."""

    spline: CubicSpline
    s: np.ndarray
    dq: np.ndarray
    ddq: np.ndarray
    a: np.ndarray
    b: np.ndarray
    c: np.ndarray
    fine_dq: np.ndarray
    fine_ddq: np.ndarray


def path_coefficients(q: np.ndarray, payload_kg: float, dynamics: PayloadDynamics,
                      gridpoints: int, fine: int = 0) -> PathCoefficients | None:
    """Spline through q (N, 7) by normalized arc length and its coefficients on a uniform grid (one
    batched RNEA of 3 x gridpoints states); None when the path has fewer than two distinct points."""
    knots = arc_length_knots(q)
    if knots is None:
        return None
    points, s_knots = knots
    spline = CubicSpline(s_knots, points)
    s = np.linspace(0.0, 1.0, gridpoints)
    inner = (s[:-1, None] + (s[1] - s[0]) * np.arange(1, fine + 1) / (fine + 1)).ravel()
    both = np.concatenate([s, inner])
    p, dq_all, ddq_all = spline(s), spline(both, 1), spline(both, 2)
    dq, ddq = dq_all[:gridpoints], ddq_all[:gridpoints]
    zero = np.zeros_like(p)
    tau = dynamics.rigid_body_torque(np.vstack([p, p, p]), np.vstack([zero, zero, dq]),
                                     np.vstack([zero, dq, ddq]), payload_kg)
    c = tau[:gridpoints]
    fine_shape = (gridpoints - 1, fine, NDOF)
    return PathCoefficients(spline, s, dq, ddq, tau[gridpoints:2 * gridpoints] - c, tau[2 * gridpoints:] - c, c,
                            dq_all[gridpoints:].reshape(fine_shape), ddq_all[gridpoints:].reshape(fine_shape))


def _fine_kinematic_cap(coef: PathCoefficients, limit_scale: float) -> np.ndarray:
    """Largest x (M-1,) each step admits at its inner points under the velocity and acceleration limits
    alone: |q' sdot| <= qd_max and some u with |q' u + q'' x| <= qdd_max."""
    steps, fine = coef.fine_dq.shape[:2]
    if fine == 0:
        return np.full(steps, np.inf)
    dq, ddq = coef.fine_dq.reshape(-1, NDOF), coef.fine_ddq.reshape(-1, NDOF)
    speed_sq = np.min((limit_scale * QD_MAX) ** 2 / np.maximum(dq**2, 1e-300), axis=1)
    lim = limit_scale * QDD_MAX
    tiny = np.abs(dq) < 1e-9
    safe = np.where(tiny, 1.0, dq)
    u_hi, u_lo, d = lim / np.abs(safe), -lim / np.abs(safe), -ddq / safe
    u_hi, u_lo = np.where(tiny, _HUGE, u_hi), np.where(tiny, -_HUGE, u_lo)
    with np.errstate(divide="ignore"):
        speed_sq = np.minimum(speed_sq, np.min(np.where(tiny, lim / np.abs(ddq), np.inf), axis=1))
    _, x_hi = _velocity_interval(u_lo, np.where(tiny, 0.0, d), u_hi, speed_sq)
    return x_hi.reshape(steps, fine).min(axis=1)


def _friction_speed_cap(coef: PathCoefficients, tau_lim: np.ndarray, share: float) -> np.ndarray:
    """Largest sdot (M,) at which friction takes at most `share` of the torque room |tau_lim| - |c| that
    rest leaves at each gridpoint (inverting the monotone friction sigmoid per joint; inf where it
    never does), so that friction bounded at that speed cannot eat the room rest needs; no cap where
    rest leaves no room (the arm passes there only moving)."""
    room = share * np.maximum(tau_lim - np.abs(coef.c), 0.0)
    f_rest = FRICTION_PHI1 / (1.0 + np.exp(-FRICTION_PHI2 * FRICTION_PHI3))  # the sigmoid's offset at qd = 0
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        hi = (room + f_rest) / FRICTION_PHI1  # f(v) <= room  <=>  sigmoid(phi2 (v + phi3)) <= hi
        lo = (f_rest - room) / FRICTION_PHI1  # f(v) >= -room <=>  sigmoid(phi2 (v + phi3)) >= lo
        v_pos = np.where(hi < 1.0, np.log(hi / (1.0 - hi)) / FRICTION_PHI2 - FRICTION_PHI3, np.inf)
        v_neg = np.where(lo > 0.0, np.log(lo / (1.0 - lo)) / FRICTION_PHI2 - FRICTION_PHI3, -np.inf)
        cap = np.where(coef.dq > 0, v_pos / coef.dq, np.where(coef.dq < 0, v_neg / coef.dq, np.inf))
    cap = np.where(room > 0.0, np.maximum(cap, 0.0), np.inf)  # no room at rest: only motion passes there
    return np.min(cap, axis=1)


def _acceleration_bounds(coef: PathCoefficients, limit_scale: float, friction_share: float | None,
                         motion_floor: float = 0.0):
    """The constraints as u in [max_r (u_lo_r + d_r x), min_r (u_hi_r + d_r x)] per gridpoint: u_lo, d,
    u_hi (M, 2*7 rows: acceleration, torque), and the velocity limit x <= x_velocity (M,), which also holds the rows whose u-coefficient
    vanishes and the friction speed cap (none when `friction_share` is None); None when rest at either
    end breaks a torque limit."""
    # the scale is a margin for motion; where rest alone needs more, motion gets that share of the room
    # rest leaves (so that a backed-off scale also slows the motion there, where the torque between
    # gridpoints and after the smoothing reaches the limit first), and where rest alone breaks the
    # limit, the limit itself (the arm passes there only moving); below the scaled limit, the motion keeps
    # at least `motion_floor` of that share
    rest = np.abs(coef.c)
    room = np.maximum(TAU_MAX - rest, 0.0)
    motion = np.where(rest > limit_scale * TAU_MAX, limit_scale * room,
                      np.maximum(limit_scale * TAU_MAX - rest, motion_floor * limit_scale * room))
    tau_lim = np.minimum(rest + motion, TAU_MAX)
    if np.any(rest[[0, -1]] > TAU_MAX):
        return None  # the ends are at rest; inside, motion itself may carry the arm through
    speed_sq = np.min((limit_scale * QD_MAX) ** 2 / np.maximum(coef.dq**2, 1e-300), axis=1)
    if friction_share is not None:
        speed_sq = np.minimum(speed_sq, _friction_speed_cap(coef, tau_lim, friction_share) ** 2)
    # friction lies between 0 and its value at the largest admissible speed (monotone in qd)
    f_top = friction_torque(coef.dq * np.sqrt(speed_sq)[:, None])
    f_lo, f_hi = np.minimum(f_top, 0.0), np.maximum(f_top, 0.0)
    alpha = np.hstack([coef.dq, coef.a])
    beta = np.hstack([coef.ddq, coef.b])
    gamma = np.hstack([np.zeros_like(coef.c), coef.c])
    hi = np.hstack([np.broadcast_to(limit_scale * QDD_MAX, coef.dq.shape), tau_lim - f_hi])
    lo = np.hstack([np.broadcast_to(-limit_scale * QDD_MAX, coef.dq.shape), -tau_lim - f_lo])
    tiny = np.abs(alpha) < 1e-9
    safe = np.where(tiny, 1.0, alpha)
    upper, lower, d = (hi - gamma) / safe, (lo - gamma) / safe, -beta / safe
    neg = alpha < 0
    u_hi = np.where(tiny, _HUGE, np.where(neg, lower, upper))
    u_lo = np.where(tiny, -_HUGE, np.where(neg, upper, lower))
    d = np.where(tiny, 0.0, d)
    # rows without u: lo <= beta x + gamma <= hi bounds x alone
    with np.errstate(divide="ignore", invalid="ignore"):
        x_row = np.where(beta > 0, (hi - gamma) / beta, np.where(beta < 0, (lo - gamma) / beta, np.inf))
    x_velocity = np.minimum(speed_sq, np.min(np.where(tiny, x_row, np.inf), axis=1))
    return u_lo, d, u_hi, x_velocity


def _velocity_interval(u_lo, d, u_hi, x_cap, iterations: int = 16) -> tuple[np.ndarray, np.ndarray]:
    """Smallest and largest x (P,) in [0, x_cap] at each of P points with some admissible u, for rows
    u_lo + d x <= u <= u_hi + d x (P, R): where g(x) = min_h (u_hi_h + d_h x) - max_l (u_lo_l + d_l x)
    >= 0. g is concave and piecewise linear, so Newton steps on the active pair of rows converge to
    its largest root from above (and to its smallest from below), exactly after a few pieces: a
    vectorized search instead of all R^2 row pairs. The smallest is above 0 where rest itself breaks a
    limit (the arm can only pass there moving); an empty interval (smallest above largest) where no
    speed is admissible."""
    rows = np.arange(len(u_lo))

    def gap_and_slope(x):
        lower, upper = u_lo + d * x[:, None], u_hi + d * x[:, None]
        l, h = lower.argmax(axis=1), upper.argmin(axis=1)
        return upper[rows, h] - lower[rows, l], d[rows, h] - d[rows, l]

    scale = 1e-12 * (1.0 + np.abs(u_lo).clip(max=1e6).max(axis=1) + np.abs(u_hi).clip(max=1e6).max(axis=1))
    hi = np.minimum(x_cap, 1e12)
    lo = np.zeros_like(hi)
    for _ in range(iterations):  # from above: the largest root
        g, slope = gap_and_slope(hi)
        bad = g < -scale
        if not bad.any():
            break
        with np.errstate(divide="ignore", invalid="ignore"):
            hi = np.where(bad, np.where(slope < 0, hi - g / slope, -1.0), hi)
        hi = np.where(hi < 0.0, -1.0, hi)
    g, slope = gap_and_slope(lo)
    below = g < -scale
    for _ in range(iterations if below.any() else 0):  # from below, where rest is not admissible
        with np.errstate(divide="ignore", invalid="ignore"):
            lo = np.where(below, np.where(slope > 0, lo - g / slope, np.inf), lo)
        lo = np.where(np.isfinite(lo), lo, np.inf)
        g, slope = gap_and_slope(np.minimum(lo, 1e12))
        below = below & (g < -scale) & np.isfinite(lo)
        if not below.any():
            break
    return lo, hi


def _step_rows(u_lo: np.ndarray, d: np.ndarray, u_hi: np.ndarray, ds: float):
    """The constraints on the step i -> i+1 (M-1 steps): the rows at i in x_i and the rows at i+1 in
    x_i+1 = x_i + 2 ds u, solved for u (TOPP-RA's interpolation discretization). Each stays an
    interval on u, affine in x_i with one slope for both ends: u_lo + d x <= u <= u_hi + d x."""
    den = 1.0 - 2.0 * ds * d[1:]
    pos, neg = den > 1e-12, den < -1e-12
    inv = 1.0 / np.where(pos | neg, den, 1.0)
    lo_next = np.where(pos, u_lo[1:] * inv, np.where(neg, u_hi[1:] * inv, -_HUGE))
    hi_next = np.where(pos, u_hi[1:] * inv, np.where(neg, u_lo[1:] * inv, _HUGE))
    d_next = np.where(pos | neg, d[1:] * inv, 0.0)
    return (np.hstack([u_lo[:-1], lo_next]), np.hstack([d[:-1], d_next]), np.hstack([u_hi[:-1], hi_next]))


def _undominated_rows(slope: np.ndarray, offset: np.ndarray, x_top: np.ndarray) -> list[list[tuple[float, float]]]:
    """Per step i, the rows r of offset_r + slope_r x (M-1, R) that can be the minimum for some x in
    [0, x_top_i], as (slope, offset) pairs: a row is left out when the row lowest at x = 0 or the one
    lowest at x = x_top_i lies below it at both ends (and so on the whole interval). The passes then
    take their minima over one or two rows instead of all."""
    at_top = offset + slope * x_top[:, None]
    steps = np.arange(len(offset))
    keep = np.ones(offset.shape, dtype=bool)
    for best in (offset.argmin(axis=1), at_top.argmin(axis=1)):
        below = (offset[steps, best][:, None] <= offset) & (at_top[steps, best][:, None] <= at_top)
        below[steps, best] = False
        keep &= ~below
    pairs = list(zip(slope[keep].tolist(), offset[keep].tolist()))
    ends = np.cumsum(keep.sum(axis=1)).tolist()
    return [pairs[a:b] for a, b in zip([0] + ends[:-1], ends)]


def _reachable_profile(ds: float, u_lo, d, u_hi, x_lo, x_hi) -> np.ndarray | None:
    """sdot^2 at the M gridpoints of the time-optimal rest-to-rest profile, or None when no profile
    reaches the end. u_lo, d, u_hi (M-1, R) are the step rows (`_step_rows`), [x_lo, x_hi] (M-1,) the
    x admissible at the start of each step. The backward pass computes each gridpoint's controllable
    interval [lo_i, hi_i] (the x from which some admissible u reaches the next one), closed form per
    step since every row r bounds u by an affine function of x with the same slope d_r on both sides:
    x (1 + 2 ds d_r) against hi_i+1 - 2 ds u_lo_r and lo_i+1 - 2 ds u_hi_r. The forward pass then
    accelerates as hard as the rows allow, staying inside the controllable intervals."""
    m, two_ds = len(x_hi) + 1, 2.0 * ds
    f = 1.0 + two_ds * d
    pos, neg = f > 1e-12, f < -1e-12
    inv = 1.0 / np.where(pos | neg, f, 1.0)
    brake = -two_ds * u_lo * inv  # the strongest braking row r, divided by its factor
    push = -two_ds * u_hi * inv  # the strongest acceleration row r, divided by its factor
    # upper bounds on x_i: (hi' - 2ds u_lo) / f for f > 0, (lo' - 2ds u_hi) / f for f < 0; lower bounds swapped
    pos_slope = np.where(pos, inv, 0.0)
    # hi_i+1 lies in [0, x_hi_i+1] (0 at the end): the upper bound is a minimum over few rows there
    top_rows = _undominated_rows(pos_slope, np.where(pos, brake, _HUGE), np.append(x_hi[1:], 0.0))
    pos_push = np.where(pos, push, -_HUGE)
    has_neg = neg.any(axis=1).tolist()
    neg_slope, neg_brake, neg_push = np.where(neg, inv, 0.0), np.where(neg, brake, -_HUGE), np.where(neg, push, _HUGE)
    # while the next interval starts at 0 (the usual case), the lower bound needs no row evaluation
    bottom_at_rest = np.maximum(x_lo, pos_push.max(axis=1)).tolist()
    lo_cap, hi_cap = x_lo.tolist(), x_hi.tolist()
    lo, hi = [0.0] * m, [0.0] * m
    lo_next = hi_next = 0.0
    for i in range(m - 2, -1, -1):
        top = min(hi_cap[i], min([hi_next * p + b for p, b in top_rows[i]]))
        if has_neg[i]:  # rows whose braking factor is negative: evaluated in full (rare)
            top = min(top, float((lo_next * neg_slope[i] + neg_push[i]).min()))
            bottom = max(lo_cap[i], float((lo_next * pos_slope[i] + pos_push[i]).max()),
                         float((hi_next * neg_slope[i] + neg_brake[i]).max()))
        elif lo_next == 0.0:
            bottom = bottom_at_rest[i]
        else:
            bottom = max(lo_cap[i], float((lo_next * pos_slope[i] + pos_push[i]).max()))
        if top < bottom or top < 0.0:
            return None
        lo[i], hi[i] = lo_next, hi_next = bottom, top
    if lo[0] > 0.0:
        return None  # the start is at rest
    rows = _undominated_rows(d, u_hi, np.minimum(x_hi, hi[:-1]))
    x = [0.0] * m
    xi = 0.0
    for i in range(m - 1):
        u = min([xi * a + b for a, b in rows[i]])
        xi = max(lo[i + 1], min(hi[i + 1], xi + two_ds * u))
        x[i + 1] = xi
    x[-1] = 0.0
    return np.array(x)


def _path_parameter(ds: float, x: np.ndarray) -> PPoly | None:
    """s(t) of the profile (constant u = (x_i+1 - x_i) / 2 ds per step) as a piecewise quadratic in
    time, or None when it stalls (two consecutive points at rest)."""
    speed = np.sqrt(np.maximum(x, 0.0))
    mean = speed[:-1] + speed[1:]
    if np.any(mean <= 0):
        return None
    dt = 2.0 * ds / mean
    u = (x[1:] - x[:-1]) / (2.0 * ds)
    breaks = np.concatenate([[0.0], np.cumsum(dt)])
    s0 = np.arange(len(x) - 1) * ds
    coeffs = np.vstack([0.5 * u, speed[:-1], s0])
    return PPoly(coeffs, breaks)


def _smoothed_samples(profile: PPoly, samples: int, widths: tuple[float, float], min_first_width: float):
    """Times (samples,) and s, sdot, sddot at them of s(t) convolved with two box filters, of widths
    `widths` output intervals h (the first at least `min_first_width` seconds), h = (T + w1 + w2) /
    (samples - 1). With w2 >= h the first and last output intervals hold one polynomial each (s(t)
    starts as a quartic), which the quintic Hermite stream reproduces exactly."""
    duration = float(profile.x[-1])
    h = duration / (samples - 1 - widths[0] - widths[1])
    w1 = widths[0] * h
    if w1 < min_first_width:
        w1 = min_first_width
        h = (duration + w1) / (samples - 1 - widths[1])
    w2 = widths[1] * h
    pad = w1 + w2 + h
    # extend s(t): 0 before the start, 1 after the end, then integrate twice
    coeffs = np.zeros((3, len(profile.x) + 1))
    coeffs[:, 1:-1] = profile.c
    coeffs[2, -1] = 1.0
    extended = PPoly(coeffs, np.concatenate([[-pad], profile.x, [duration + pad]]))
    s2 = extended.antiderivative(2)
    a, b = 0.5 * w1, 0.5 * w2
    t_out = np.linspace(0.0, duration + w1 + w2, samples)
    pts = (t_out - a - b)[:, None] + np.array([a + b, a - b, b - a, -a - b])
    signs = np.array([1.0, -1.0, -1.0, 1.0]) / (w1 * w2)
    s, sd, sdd = (s2(pts, nu) @ signs for nu in (0, 1, 2))
    s[0], s[-1] = 0.0, 1.0
    sd[0] = sd[-1] = sdd[0] = sdd[-1] = 0.0
    return t_out, np.clip(s, 0.0, 1.0), sd, sdd


def _trajectory(coef: PathCoefficients, t, s, sd, sdd, start: np.ndarray, goal: np.ndarray) -> Trajectory:
    spline = coef.spline
    dq, ddq = spline(s, 1), spline(s, 2)
    q = spline(s)
    q[0], q[-1] = start, goal
    qd = dq * sd[:, None]
    qdd = dq * sdd[:, None] + ddq * (sd * sd)[:, None]
    return Trajectory(t, q, qd, qdd)


def _check_input(q, samples: int, limit_scale: float) -> np.ndarray:
    try:
        q = np.asarray(q, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"q must be a numeric (N, {NDOF}) array: {exc}") from None
    if q.ndim != 2 or q.shape[1] != NDOF or len(q) < 2:
        raise ValueError(f"q must have shape (N, {NDOF}) with N >= 2, got {q.shape}")
    if not np.all(np.isfinite(q)):
        raise ValueError("q must be finite")
    if int(samples) != samples or samples < 4:
        raise ValueError(f"samples must be an integer >= 4, got {samples}")
    if not 0 < limit_scale <= 1:
        raise ValueError(f"limit_scale must be in (0, 1], got {limit_scale}")
    return q


def _worst_ratio(traj: Trajectory, execution) -> float:
    """The largest ratio to a limit that the trajectory reaches: velocities, accelerations and the
    accelerations the velocities imply at its samples, and every ratio of its 1 kHz stream."""
    a = np.diff(traj.qd, axis=0) / np.diff(traj.t)[:, None]
    ratios = [np.max(np.abs(traj.qd) / QD_MAX), np.max(np.abs(traj.qdd) / QDD_MAX), np.max(np.abs(a) / QDD_MAX)]
    ratios += [v for k, v in execution.ratios.items() if k != "position"]
    return float(max(ratios))


def time_optimal_timing(task: Task, q, dynamics: PayloadDynamics, *, samples: int = 64, limit_scale: float = 0.99,
                        config: TimeOptimalConfig | None = None,
                        validator: Validator | None = None) -> TimeOptimalResult:
    """`time_optimal_trajectory` with the reason of a failure, the limit scale used and the attempts."""
    config = config or TimeOptimalConfig()
    q = _check_input(q, samples, limit_scale)
    if samples - 1 <= sum(config.smoothing_widths):
        raise ValueError(f"samples must exceed 1 + the smoothing widths {config.smoothing_widths}, got {samples}")
    validator = validator or Validator(dynamics)
    coef = path_coefficients(q, task.payload_kg, dynamics, config.gridpoints, config.fine_points)
    if coef is None:
        return TimeOptimalResult(None, "path has fewer than two distinct positions")
    ds = 1.0 / (config.gridpoints - 1)
    start, goal = np.asarray(task.start, dtype=float), np.asarray(task.goal, dtype=float)
    min_width = float(np.max(2.0 * QDD_MAX / (config.jerk_fraction * JERK_MAX)))
    scale = tried = float(limit_scale)
    failure = ""
    for attempt in range(1, config.attempts + 1):
        profile = None
        # the friction speed cap keeps slow motion feasible where rest leaves little torque room; where
        # the path must instead pass such a point moving, the profile exists only without it
        for share in (config.friction_share, None):
            bounds = _acceleration_bounds(coef, scale, share, config.motion_floor)
            if bounds is None:
                return TimeOptimalResult(None, "static torque above the limits along the path", scale, attempt)
            u_lo, d, u_hi = _step_rows(*bounds[:3], ds)
            x_lo, x_hi = _velocity_interval(u_lo, d, u_hi, bounds[3][:-1])
            x_hi = np.minimum(x_hi, _fine_kinematic_cap(coef, scale))
            x = _reachable_profile(ds, u_lo, d, u_hi, x_lo, x_hi)
            profile = None if x is None else _path_parameter(ds, x)
            if profile is not None:
                break
        if profile is None:
            return TimeOptimalResult(None, "no rest-to-rest profile within the limits", scale, attempt)
        traj = _trajectory(coef, *_smoothed_samples(profile, int(samples), config.smoothing_widths, min_width),
                           start, goal)
        if not traj.t[-1] <= config.max_duration_s:
            return TimeOptimalResult(None, f"timing of {traj.t[-1]:.4g} s, longer than max_duration_s "
                                     f"{config.max_duration_s:g}", scale, attempt)
        verdict = validator.check(task, traj.t, traj.q, traj.qd, traj.qdd)
        if not verdict.valid and (verdict.condition in (1, 2, COLLISION_CONDITION) or "position" in verdict.reason):
            return TimeOptimalResult(None, f"SPEC 6.{verdict.condition}: {verdict.reason}", scale, attempt)
        execution = check_executable(task, traj.t, traj.q, traj.qd, traj.qdd, dynamics)
        if verdict.valid and execution.executable:
            return TimeOptimalResult(traj, "", scale, attempt)
        if execution.ratios.get("position", 0.0) > 0.0:
            return TimeOptimalResult(None, f"SPEC 8: {execution.reason}", scale, attempt)
        failure = f"SPEC 6.{verdict.condition}: {verdict.reason}" if not verdict.valid else f"SPEC 8: {execution.reason}"
        tried = scale
        # a limit broken between gridpoints or by the smoothing: scale the limits down by what it took
        scale *= min(config.backoff, (1.0 - config.backoff_margin) / max(_worst_ratio(traj, execution), 1e-9))
    return TimeOptimalResult(None, failure, tried, config.attempts)


def time_optimal_trajectory(task: Task, q, dynamics: PayloadDynamics, *, samples: int = 64, limit_scale: float = 0.99,
                            config: TimeOptimalConfig | None = None) -> Trajectory | None:
    """Non-uniform rest-to-rest timing of the path through the positions q (N, 7), as short as the
    velocity, acceleration and torque limits (times `limit_scale`, backed off when needed) at
    `task.payload_kg` allow, jerk-limited: the `samples` states returned pass the project's
    validator (SPEC 6) and are executable at 1 kHz (SPEC 8), or None. The positions are resampled
    along a cubic spline through q by arc length (uniform in time), so they are not q's own: SPEC 6.7
    is checked on them here, and callers that screen collisions must do so on the returned q.
    Raises ValueError on malformed q, samples or limit_scale."""
    return time_optimal_timing(task, q, dynamics, samples=samples, limit_scale=limit_scale, config=config).trajectory
