"""The collision scene: the broadphase checks the validator uses give the verdict of the exhaustive
pair loop (SPEC 6.7) on random and near-contact configurations, colliding ones included."""

from __future__ import annotations

import numpy as np

from pipeline.core.robot import Q_MAX, Q_MIN
from pipeline.core.scene import CollisionScene, densify
from pipeline.task_sampler import sample_tasks


def test_broadphase_agrees_with_every_pair():
    tasks = sample_tasks(6, seed=11)
    rng = np.random.default_rng(0)
    flagged = 0
    for task in tasks:
        scene = CollisionScene(list(task.obstacles))
        uniform = rng.uniform(Q_MIN, Q_MAX, size=(150, 7))
        line = densify(np.vstack([task.start, task.goal]), 0.02)  # from one pick/place pose to the other
        near = task.start + rng.normal(0.0, 0.15, size=(100, 7))  # around a pose close to the table
        qs = np.clip(np.vstack([uniform, line, near]), Q_MIN, Q_MAX)
        exhaustive = scene.in_collision_batch_exhaustive(qs)
        single = np.array([scene.in_collision(q) for q in qs])
        broad = scene.in_collision_batch(qs)
        assert np.array_equal(exhaustive, single)
        assert np.array_equal(broad, exhaustive), np.flatnonzero(broad != exhaustive)
        first = scene.first_collision(qs)
        assert first == (int(np.argmax(exhaustive)) if exhaustive.any() else -1)
        flagged += int(exhaustive.sum())
        assert not exhaustive.all()
    assert flagged > 100  # the comparison covered many colliding configurations, not only free ones
