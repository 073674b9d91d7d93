"""The one definition of a valid trajectory: SPEC section 6, conditions 1-7 in order.

`Validator.check` returns the first failed condition with a human-readable reason. Nothing else in
the project decides success.

Verdicts are remembered per process (the last `MEMO_SIZE`), keyed on the exact bytes of the task, the
payload and the four arrays and on the robot model object: a planner that validated the trajectory it
returns and the runner that checks it again compute the verdict once. Condition 7 depends on the
positions alone and is remembered by their bytes too (`first_collision`), which lets a planner reject
a colliding path before timing it.
"""

from __future__ import annotations

import functools
from collections import OrderedDict
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from pipeline.core.dynamics import (RELATIVE_SLACK, PayloadDynamics, max_supported_payload, sample_and_midpoint_states,
                                    states_max_payload)
from pipeline.core.robot import NDOF, Q_MAX, Q_MIN, QD_MAX, QDD_MAX, TAU_MAX
from pipeline.core.scene import CollisionScene, cached_scene, densify
from pipeline.core.tasks import Task

ENDPOINT_POSITION_TOL = 1e-3  # rad
ENDPOINT_VELOCITY_TOL = 1e-2  # rad/s
ENDPOINT_ACCELERATION_TOL = 0.1  # rad/s^2
INTEGRATION_ABS_TOL = 1e-6  # rad
MEMO_SIZE = 64
_MEMO: OrderedDict = OrderedDict()
_COLLISION_MEMO: OrderedDict = OrderedDict()


@dataclass(frozen=True)
class Verdict:
    valid: bool
    condition: int  # 0 when valid, else the SPEC 6 item that failed first
    reason: str
    label: float | None | Callable[[], float] = field(default=None, repr=False, compare=False)

    def __bool__(self) -> bool:
        return self.valid

    @functools.cached_property
    def max_payload_kg(self) -> float | None:
        """The trajectory's exact maximum supported payload (SPEC section 2) when its states are finite,
        else None. A check at a given payload defers it (`label` is then the function that computes
        it, on first read): the verdict itself needs only the torque at that payload."""
        return float(self.label()) if callable(self.label) else self.label


def _fail(condition: int, reason: str, label: float | None | Callable[[], float] = None) -> Verdict:
    return Verdict(False, condition, reason, label)


def _worst(ratio: np.ndarray) -> tuple[int, float]:
    j = int(np.argmax(np.max(ratio, axis=0)))
    return j + 1, float(np.max(ratio))


class Validator:
    """Checks trajectories against SPEC section 6. Holds the dynamics model; scenes are per task."""

    def __init__(self, dynamics: PayloadDynamics | None = None):
        self.dynamics = dynamics or PayloadDynamics()

    def check(self, task: Task, t, q, qd, qdd, payload_kg: float | str | None = None,
              scene: CollisionScene | None = None) -> Verdict:
        """Verdict at `payload_kg` (default: the task's payload; "label": the trajectory's own exact
        maximum supported payload, which fails condition 6 when even 0 kg does)."""
        key = None if scene is not None else _memo_key(self.dynamics.panda, task, payload_kg, (t, q, qd, qdd))
        hit = _MEMO.get(key) if key is not None else None
        if hit is not None and hit[0] is self.dynamics.panda:
            _MEMO.move_to_end(key)
            return hit[1]
        verdict = self._check(task, t, q, qd, qdd, payload_kg, scene)
        if key is not None:
            _MEMO[key] = (self.dynamics.panda, verdict)
            if len(_MEMO) > MEMO_SIZE:
                _MEMO.popitem(last=False)
        return verdict

    def _check(self, task: Task, t, q, qd, qdd, payload_kg, scene) -> Verdict:
        at_label = isinstance(payload_kg, str) and payload_kg == "label"
        m = task.payload_kg if payload_kg is None else (0.0 if at_label else float(payload_kg))
        try:
            t = np.asarray(t, dtype=float)
            q, qd, qdd = (np.asarray(x, dtype=float) for x in (q, qd, qdd))
        except (TypeError, ValueError):
            return _fail(1, "trajectory arrays are ragged or not numeric")
        # 1. shapes, finiteness, time
        n = len(t) if t.ndim == 1 else -1
        if n < 2 or any(x.shape != (n, NDOF) for x in (q, qd, qdd)):
            return _fail(1, f"shapes: t {t.shape}, q {q.shape}, qd {qd.shape}, qdd {qdd.shape}; need N x 7, N >= 2")
        if not all(np.all(np.isfinite(x)) for x in (t, q, qd, qdd)):
            return _fail(1, "non-finite values")
        with np.errstate(divide="ignore", invalid="ignore"):
            states = sample_and_midpoint_states(t, q, qd, qdd)
        finite = np.all(np.isfinite(states[2]))
        affine = self.dynamics.affine_torque(*states) if finite and at_label else None  # (tau0, b)
        label = (None if not finite else max_supported_payload(*affine) if at_label
                 else functools.partial(states_max_payload, self.dynamics, states))
        if not np.all(np.diff(t) > 0):
            return _fail(1, "time not increasing", label)
        if at_label:
            m = max(label, 0.0) if label is not None else 0.0

        # 2. endpoints, rest to rest
        if (np.max(np.abs(q[0] - task.start)) > ENDPOINT_POSITION_TOL
                or np.max(np.abs(q[-1] - task.goal)) > ENDPOINT_POSITION_TOL):
            return _fail(2, "endpoint position", label)
        for k in (0, -1):
            if np.max(np.abs(qd[k])) > ENDPOINT_VELOCITY_TOL or np.max(np.abs(qdd[k])) > ENDPOINT_ACCELERATION_TOL:
                return _fail(2, "endpoint not at rest", label)

        # 3. limits at every sample
        if np.any(q < Q_MIN) or np.any(q > Q_MAX):
            return _fail(3, "position limit", label)
        lim = 1.0 + RELATIVE_SLACK
        if np.any(np.abs(qd) > QD_MAX * lim):
            j, r = _worst(np.abs(qd) / QD_MAX)
            return _fail(3, f"velocity limit joint {j} ({r:.3f}x)", label)
        if np.any(np.abs(qdd) > QDD_MAX * lim):
            j, r = _worst(np.abs(qdd) / QDD_MAX)
            return _fail(3, f"acceleration limit joint {j} ({r:.3f}x)", label)

        # 4. positions integrate velocities (trapezoid rule, tight bound)
        dt = np.diff(t)[:, None]
        residual = np.abs(np.diff(q, axis=0) - dt * 0.5 * (qd[1:] + qd[:-1]))
        bound = QDD_MAX * dt**2 / 4.0 * lim + INTEGRATION_ABS_TOL
        if np.any(residual > bound):
            return _fail(4, f"positions do not integrate velocities ({np.max(residual / bound):.2f}x the bound)", label)

        # 5. accelerations implied by the velocities
        a = np.diff(qd, axis=0) / dt
        if np.any(np.abs(a) > QDD_MAX * lim):
            j, r = _worst(np.abs(a) / QDD_MAX)
            return _fail(5, f"acceleration limit (between samples) joint {j} ({r:.3f}x)", label)

        # 6. torque at samples, then at interval midpoints
        # tau0 + m b at the label; at a given payload, the RNEA of the arm with it appended plus friction
        tau = np.abs(affine[0] + m * affine[1] if at_label else self.dynamics.torque(*states, m))
        for name, part in (("samples", slice(0, n)), ("midpoints", slice(n, None))):
            if np.any(tau[part] > TAU_MAX * lim):
                j, r = _worst(tau[part] / TAU_MAX)
                return _fail(6, f"torque limit joint {j} at {name} ({r:.3f}x)", label)

        # 7. collisions at samples and interpolations <= 0.05 rad apart
        hit = first_collision(task, q) if scene is None else scene.first_collision(densify(q))
        if hit >= 0:
            scene = scene or cached_scene(tuple(task.obstacles))
            pair = scene.colliding_pair(densify(q)[hit])
            return _fail(7, f"collision {pair}", label)
        return Verdict(True, 0, "", label)


def first_collision(task: Task, q: np.ndarray) -> int:
    """SPEC 6.7 for the positions q (N, 7) alone: the index in `densify(q)` of the first configuration
    in collision with the task's scene or itself, -1 when there is none. Remembered per process (the
    last MEMO_SIZE) by the obstacles and the exact bytes of q: a uniform time scaling leaves positions
    unchanged, so a planner can screen a candidate's path before timing it, and the validator's own
    check of the same positions is then a lookup."""
    q = np.ascontiguousarray(q, dtype=float)
    obstacles = tuple(task.obstacles)
    key = (obstacles, q.shape, q.tobytes())
    hit = _COLLISION_MEMO.get(key)
    if hit is None:
        hit = cached_scene(obstacles).first_collision(densify(q))
        _COLLISION_MEMO[key] = hit
        if len(_COLLISION_MEMO) > MEMO_SIZE:
            _COLLISION_MEMO.popitem(last=False)
    else:
        _COLLISION_MEMO.move_to_end(key)
    return hit


def _memo_key(panda, task: Task, payload_kg, arrays) -> tuple | None:
    """Identity of one check: the robot model object, the task's fields, the payload argument and the
    arrays' dtype, shape and bytes themselves (None for inputs that are not plain numeric arrays). The
    bytes, not a digest of them: a dict lookup compares them exactly, and hashing them with Python's own
    hash takes a seventh of the time blake2b took (6 against 39 us a key, two keys a plan)."""
    parts = []
    for x in arrays:
        if not isinstance(x, np.ndarray) or x.dtype.kind not in "fiu":
            return None
        parts.append((x.dtype.str, x.shape, x.tobytes()))
    start, goal = np.asarray(task.start, dtype=float), np.asarray(task.goal, dtype=float)
    return (id(panda), task.id, start.tobytes(), goal.tobytes(), float(task.payload_kg), tuple(task.obstacles),
            repr(payload_kg), tuple(parts))
