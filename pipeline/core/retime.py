"""Uniform time stretching: t -> r t, qd -> qd / r, qdd -> qdd / r^2 (positions unchanged).

The smallest r >= 1 that brings sampled velocities, accelerations and the accelerations implied by
the velocities inside a fraction of the limits; a stretch keeps SPEC 6.4 consistency (the trapezoid
residual is unchanged while its bound grows with r^2).
"""

from __future__ import annotations

import numpy as np

from pipeline.core.robot import QD_MAX, QDD_MAX


def stretch(t, qd, qdd, r: float):
    return np.asarray(t) * r, np.asarray(qd) / r, np.asarray(qdd) / r**2


def kinematic_stretch_factor(t, qd, qdd, limit_scale: float = 1.0) -> float:
    """Smallest r >= 1 with |qd|/r, |qdd|/r^2 and |diff(qd)/dt|/r^2 within limit_scale x limits."""
    t, qd, qdd = np.asarray(t), np.asarray(qd), np.asarray(qdd)
    a = np.diff(qd, axis=0) / np.diff(t)[:, None]
    r_v = np.max(np.abs(qd) / (limit_scale * QD_MAX))
    r_a = np.sqrt(np.max(np.abs(qdd) / (limit_scale * QDD_MAX)))
    r_i = np.sqrt(np.max(np.abs(a) / (limit_scale * QDD_MAX)))
    return float(max(1.0, r_v, r_a, r_i))
