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


def test_shared_slots_follow_the_scene_in_use():
    """Scenes share one geometry per box count (sizes and placements written in): used in turn, in
    both orders, with and without a margin, every check gives the verdict of the scene's own geometry
    built from scratch; the colliding pair names an obstacle only when one is hit."""
    tasks = sample_tasks(8, seed=5)
    rng = np.random.default_rng(1)
    scenes = [CollisionScene(list(t.obstacles)) for t in tasks]
    scenes += [CollisionScene(list(t.obstacles), margin=0.03) for t in tasks[:3]]
    probes = [np.clip(np.vstack([densify(np.vstack([t.start, t.goal]), 0.03), t.goal + rng.normal(0, 0.2, (60, 7))]),
                      Q_MIN, Q_MAX) for t in tasks]
    probes += probes[:3]
    assert len({len(t.obstacles) for t in tasks}) > 1  # several box counts, so several slot sets
    flagged = disagree = 0
    for scene, qs in list(zip(scenes, probes)) + list(zip(scenes, probes))[::-1]:
        truth = scene.in_collision_batch_exhaustive(qs)
        disagree += int(np.sum(scene.in_collision_batch(qs) != truth))
        picks = rng.choice(len(qs), 12, replace=False)
        disagree += sum(scene.in_collision(qs[i]) != truth[i] for i in picks)
        disagree += sum(scene.in_collision_broadphase(qs[i]) != truth[i] for i in picks)
        for i in picks:
            assert (scene.colliding_pair(qs[i]) is None) == (not truth[i])
        flagged += int(truth.sum())
    assert disagree == 0
    assert flagged > 200


def test_margin_inflates_the_boxes():
    task = sample_tasks(1, seed=2)[0]
    exact, padded = CollisionScene(list(task.obstacles)), CollisionScene(list(task.obstacles), margin=0.05)
    qs = np.clip(task.goal + np.random.default_rng(3).normal(0, 0.3, (300, 7)), Q_MIN, Q_MAX)
    hit_exact, hit_padded = exact.in_collision_batch(qs), padded.in_collision_batch(qs)
    assert np.all(hit_padded[hit_exact])  # inflating never frees a configuration
    assert hit_padded.sum() > hit_exact.sum()
    assert np.array_equal(hit_exact, exact.in_collision_batch_exhaustive(qs))
