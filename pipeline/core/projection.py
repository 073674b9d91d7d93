"""Projection of a sampled (q, q', q'') profile in normalized time tau in [0, 1] onto the trajectory
constraints: positions integrate velocities and velocities integrate accelerations (trapezoid rule,
SPEC 6.4), start and goal positions, and rest (q' = q'' = 0) at both ends.

An equality-constrained weighted least squares, min sum w (x - x_hat)^2 s.t. A x = b, solved in
closed form x = x_hat - P (A x_hat - b) with P = W^-1 A^T (A W^-1 A^T)^-1 precomputed per horizon
and weights; applied to a whole batch of samples and all joints in one matrix product.

The projection is affine in the profile, and so is re-deriving velocities and accelerations from the
positions by central differences (`numpy.gradient`'s stencil): `rederive_profile` (positions ->
derived profile -> projection) and `project_rederived` (projection -> its positions re-derived and
projected again) are each one precomputed matrix, equal to the steps done in turn to rounding.
"""

from __future__ import annotations

import functools

import numpy as np


@functools.lru_cache(maxsize=8)
def _projector(n: int, w_q: float, w_v: float, w_a: float):
    h = 1.0 / (n - 1)
    rows = []
    m = 3 * n
    for i in range(n - 1):  # q_{i+1} - q_i - h/2 (v_i + v_{i+1}) = 0
        r = np.zeros(m)
        r[i + 1], r[i], r[n + i], r[n + i + 1] = 1.0, -1.0, -h / 2, -h / 2
        rows.append(r)
    for i in range(n - 1):  # v_{i+1} - v_i - h/2 (a_i + a_{i+1}) = 0
        r = np.zeros(m)
        r[n + i + 1], r[n + i], r[2 * n + i], r[2 * n + i + 1] = 1.0, -1.0, -h / 2, -h / 2
        rows.append(r)
    for idx in (0, n - 1, n, 2 * n - 1, 2 * n, 3 * n - 1):  # q_0, q_N-1, v_0, v_N-1, a_0, a_N-1
        r = np.zeros(m)
        r[idx] = 1.0
        rows.append(r)
    a_mat = np.array(rows)
    w_inv = np.concatenate([np.full(n, 1 / w_q), np.full(n, 1 / w_v), np.full(n, 1 / w_a)])
    awa = (a_mat * w_inv) @ a_mat.T
    p_mat = (w_inv[:, None] * a_mat.T) @ np.linalg.inv(awa)
    return a_mat, p_mat


def _rows(b_size: int, n: int, dof: int, *parts: np.ndarray) -> np.ndarray:
    """(B, N, 7) arrays -> (B * 7, len(parts) * N): one row per sample and joint, parts side by side."""
    x = np.concatenate(parts, axis=1) if len(parts) > 1 else parts[0]
    return x.transpose(0, 2, 1).reshape(b_size * dof, len(parts) * n)


def _profiles(x: np.ndarray, b_size: int, n: int, dof: int):
    """The inverse of `_rows` for three parts: (B * 7, 3N) -> q, q', q'' (B, N, 7) each."""
    x = x.reshape(b_size, dof, 3 * n).transpose(0, 2, 1)
    return x[:, :n], x[:, n:2 * n], x[:, 2 * n:]


def _difference_matrix(n: int) -> np.ndarray:
    """D (N, N) with D f = numpy.gradient(f, 1 / (N - 1)): central differences inside, one-sided at the ends."""
    h = 1.0 / (n - 1)
    d = np.zeros((n, n))
    for i in range(1, n - 1):
        d[i, i - 1], d[i, i + 1] = -0.5 / h, 0.5 / h
    d[0, :2] = (-1.0 / h, 1.0 / h)
    d[-1, -2:] = (-1.0 / h, 1.0 / h)
    return d


@functools.lru_cache(maxsize=8)
def _rederivation(n: int, w_q: float, w_v: float, w_a: float):
    """The affine maps of `rederive_profile` and `project_rederived`: (matrix, start column, goal column)
    each, on one joint's rows."""
    a_mat, p_mat = _projector(n, w_q, w_v, w_a)
    keep = np.eye(3 * n) - p_mat @ a_mat  # x -> projection of x, but for the constant P b
    s_col, g_col = p_mat[:, 2 * (n - 1)], p_mat[:, 2 * (n - 1) + 1]  # P b = start * s_col + goal * g_col
    d = _difference_matrix(n)
    derive = np.vstack([np.eye(n), d, d @ d])  # q -> (q, D q, D D q)
    rederive = keep @ derive  # (3N, N)
    # projection's positions (the first N rows) re-derived and projected: rederive @ (keep x + P b)_q + P b
    fused = rederive @ keep[:n]
    return (rederive, s_col, g_col), (fused, rederive @ s_col[:n] + s_col, rederive @ g_col[:n] + g_col)


def _affine(x: np.ndarray, maps, start, goal, b_size: int, dof: int) -> np.ndarray:
    mat, s_col, g_col = maps
    start = np.broadcast_to(np.asarray(start, dtype=float), (b_size, dof)).reshape(-1, 1)
    goal = np.broadcast_to(np.asarray(goal, dtype=float), (b_size, dof)).reshape(-1, 1)
    return x @ mat.T + start * s_col + goal * g_col


def rederive_profile(q: np.ndarray, start: np.ndarray, goal: np.ndarray,
                     scales: tuple[float, float, float] = (1.0, 1.0, 1.0)):
    """Velocities and accelerations of the paths q (B, N, 7) (normalized time) by central differences
    (`numpy.gradient`, applied twice), then `project_profile`: one matrix product."""
    q = np.asarray(q, dtype=float)
    b_size, n, dof = q.shape
    maps, _ = _rederivation(n, *(1.0 / s**2 for s in scales))
    return _profiles(_affine(_rows(b_size, n, dof, q), maps, start, goal, b_size, dof), b_size, n, dof)


def project_rederived(q: np.ndarray, dq: np.ndarray, ddq: np.ndarray, start: np.ndarray, goal: np.ndarray,
                      scales: tuple[float, float, float] = (1.0, 1.0, 1.0)):
    """`project_profile`, then `rederive_profile` of the projected positions: one matrix product.
    q, dq, ddq: (B, N, 7)."""
    q, dq, ddq = (np.asarray(x, dtype=float) for x in (q, dq, ddq))
    b_size, n, dof = q.shape
    _, maps = _rederivation(n, *(1.0 / s**2 for s in scales))
    return _profiles(_affine(_rows(b_size, n, dof, q, dq, ddq), maps, start, goal, b_size, dof), b_size, n, dof)


def project_profile(q: np.ndarray, dq: np.ndarray, ddq: np.ndarray, start: np.ndarray, goal: np.ndarray,
                    scales: tuple[float, float, float] = (1.0, 1.0, 1.0)):
    """q, dq, ddq: (B, N, 7) in normalized time; start, goal: (B, 7) or (7,). `scales` are the typical
    magnitudes of q, q', q'' (the weights are their inverse squares). Returns projected copies."""
    q, dq, ddq = (np.asarray(x, dtype=float) for x in (q, dq, ddq))
    squeeze = q.ndim == 2
    if squeeze:
        q, dq, ddq = q[None], dq[None], ddq[None]
    b_size, n, dof = q.shape
    a_mat, p_mat = _projector(n, *(1.0 / s**2 for s in scales))
    x = _rows(b_size, n, dof, q, dq, ddq)
    resid = (x @ a_mat.T).reshape(b_size, dof, -1)  # A x - b: b is zero but for the start and goal rows
    resid[:, :, 2 * (n - 1)] -= start
    resid[:, :, 2 * (n - 1) + 1] -= goal
    out = _profiles(x - resid.reshape(b_size * dof, -1) @ p_mat.T, b_size, n, dof)
    return tuple(o[0] for o in out) if squeeze else out
