"""Procedural scene families: every family gives tasks whose endpoints are collision-free (exhaustive
reference check), within limits and hold the documented payload, with the goal TCP inside the
structure (rays cast from it hit the walls, boards or floor that enclose it)."""

import numpy as np
import pytest

from pipeline.core.dynamics import static_capacity
from pipeline.core.robot import Q_MAX, Q_MIN, load_panda
from pipeline.core.scene import CollisionScene
from pipeline.data.scenes import GENERATORS
from pipeline.task_sampler import (FAMILIES, MIN_HOLD_KG, _best_holding, _dynamics, parse_family_mix,
                                   sample_scene_task, sample_task)

PROCEDURAL = [f for f in FAMILIES if f != "tabletop"]
UP, DOWN = np.array([0.0, 0.0, 1.0]), np.array([0.0, 0.0, -1.0])


def ray_hit(origin, direction, boxes) -> float:
    """Distance along the ray to the nearest box it enters (slab test in each box's frame), inf if none."""
    best = np.inf
    for b in boxes:
        pose = b.placement()
        o = pose.rotation.T @ (origin - pose.translation)
        d = pose.rotation.T @ direction
        h = np.asarray(b.half_extents)
        with np.errstate(divide="ignore", invalid="ignore"):
            t1, t2 = (-h - o) / d, (h - o) / d
        near = np.where(d == 0, np.where(np.abs(o) <= h, -np.inf, np.inf), np.minimum(t1, t2)).max()
        far = np.where(d == 0, np.where(np.abs(o) <= h, np.inf, -np.inf), np.maximum(t1, t2)).min()
        if near <= far and far >= 0:
            best = min(best, max(near, 0.0))
    return best


def ray_hit_swept(origin, direction, shift, boxes, sweep=np.linspace(0.0, 1.0, 101)) -> float:
    """Nearest hit of the rays from origin + s * shift, s in `sweep`: a wall of bars or rails lets
    some rays through, the frame around them stops the others."""
    return min(ray_hit(origin + s * np.asarray(shift), direction, boxes) for s in sweep)


def horizontal_directions(n):
    angles = np.linspace(0.0, 2 * np.pi, n, endpoint=False)
    return np.column_stack([np.cos(angles), np.sin(angles), np.zeros(n)])


def horizontal(v):
    v = np.array([v[0], v[1], 0.0])
    return v / np.linalg.norm(v)


@pytest.fixture(scope="module")
def scene_tasks():
    return {f: sample_scene_task(f"{f}-0", np.random.default_rng([7, i]), family=f) for i, f in enumerate(PROCEDURAL)}


@pytest.mark.parametrize("family", PROCEDURAL)
def test_endpoints_are_free_within_limits_and_hold_the_payload(scene_tasks, family):
    st = scene_tasks[family]
    assert st is not None, family
    task, panda = st.task, load_panda()
    assert task.obstacles == st.scene.boxes and len(task.obstacles) <= 30
    reference = CollisionScene(list(task.obstacles))
    assert not reference.in_collision_batch_exhaustive(np.stack([task.start, task.goal])).any()
    for q in (task.start, task.goal):
        assert np.all(q >= Q_MIN) and np.all(q <= Q_MAX)
        assert static_capacity(q, _dynamics()) >= MIN_HOLD_KG
    assert np.allclose(panda.tcp_pose(task.goal).translation, st.goal_place.position, atol=1e-4)
    approach = panda.tcp_pose(task.goal).rotation[:, 2]
    assert approach @ st.goal_place.approach > 0.999
    if st.start_place is not None:
        assert np.allclose(panda.tcp_pose(task.start).translation, st.start_place.position, atol=1e-4)


@pytest.mark.parametrize("family", PROCEDURAL)
def test_goal_is_inside_the_structure(scene_tasks, family):
    st = scene_tasks[family]
    tcp = load_panda().tcp_pose(st.task.goal).translation
    boxes = st.scene.boxes[1:]  # the structure, without the robot's support
    region = st.goal_place.region
    local = region.placement().actInv(tcp)
    assert np.all(np.abs(local) <= np.asarray(region.half_extents) + 1e-6)
    a = st.goal_place.approach
    cage = family == "cage"  # walls of bars or rails: rays swept up (or sideways) until the frame stops them

    def hit(direction, reach, boxes=st.scene.boxes):
        direction = np.asarray(direction, dtype=float)
        if not cage:
            return ray_hit(tcp, direction, boxes) <= reach
        shift = UP if abs(direction[2]) < 0.5 else np.cross(UP, horizontal(a)) * 0.3
        return ray_hit_swept(tcp, direction, shift, boxes) <= reach

    assert ray_hit(tcp, DOWN, st.scene.boxes) <= 0.2  # a board, floor or table just below
    top_down = abs(a[2]) >= 0.9
    if family in ("shelf", "under") or (cage and not top_down):
        assert hit(UP, 0.6, boxes)  # a board or roof above
    if family in ("shelf", "cage") and not top_down:
        sideways = np.cross(UP, horizontal(a))
        assert hit(horizontal(a), 0.6, boxes)  # the back
        assert hit(sideways, 1.2, boxes) and hit(-sideways, 1.2, boxes)  # side walls on both hands
    if family in ("bin", "crate") or (cage and top_down):
        for d in ((1, 0, 0), (-1, 0, 0), (0, 1, 0), (0, -1, 0)):
            assert hit(d, 0.8, boxes)  # walls all round (a yawed bin's diagonal)
        assert ray_hit(tcp, UP, boxes) == np.inf  # open at the top
    if family == "crate":
        assert ray_hit(tcp, DOWN, boxes) <= 0.1 + 1e-9  # low in the crate
        walls = [ray_hit(tcp, d, boxes) for d in horizontal_directions(64)]
        assert min(walls) >= 0.03  # the hand's room
    if family == "clutter":
        objects = [b for b in boxes if max(b.half_extents[:2]) < 0.1]
        near = [b for b in objects if np.hypot(*(np.asarray(b.center[:2]) - tcp[:2])) < 0.35]
        assert len(near) >= 2  # between objects


def test_crate_places_are_low_and_one_is_against_a_wall():
    """Every crate has a place on its open floor and one whose TCP is 5-10 cm from a wall (a divider
    counts), the approach tilted towards that wall, so the wrist leans over the floor."""
    rng = np.random.default_rng(3)
    for _ in range(20):
        scene = GENERATORS["crate"](rng)
        boxes = scene.boxes[1:]
        assert {p.label.split()[-1] for p in scene.places} == {"wall", "floor"}
        for place in scene.places:
            tcp, a = place.position, place.approach
            assert 0.02 - 1e-9 <= ray_hit(tcp, DOWN, boxes) <= 0.1 + 1e-9
            assert ray_hit(tcp, UP, boxes) == np.inf
            walls = np.array([ray_hit(tcp, d, boxes) for d in horizontal_directions(180)])
            assert walls.max() < np.inf  # walls all round
            if place.label.endswith("wall"):
                assert walls.min() >= 0.05 - 1e-6
                assert abs(a[2]) > 0.999 or 0.05 - 1e-6 <= ray_hit(tcp, horizontal(a), boxes) <= 0.1 + 1e-6
            else:
                assert walls.min() >= 0.07 - 1e-6


def test_scenes_are_randomized_across_seeds():
    for family in PROCEDURAL:
        a, b = (sample_task("t", np.random.default_rng([11, s]), family=family) for s in (0, 1))
        assert a is not None and b is not None
        assert [x.center for x in a.obstacles[1:]] != [x.center for x in b.obstacles[1:]], family
        assert not np.allclose(a.goal, b.goal), family


def test_capacity_selection_and_rejects():
    panda = load_panda()
    scenes = (CollisionScene([], margin=0.01), CollisionScene([]))
    stretched = panda.default_q.copy()
    stretched[[1, 3]] = 1.2, -0.3  # arm reaching far out: lower capacity than the default pose
    qs = np.stack([stretched, panda.default_q])
    caps = [static_capacity(q, _dynamics()) for q in qs]
    assert caps[1] > caps[0] >= MIN_HOLD_KG
    assert np.array_equal(_best_holding(qs, scenes, MIN_HOLD_KG, None), panda.default_q)
    rejects = {}
    assert _best_holding(qs, scenes, caps[1] + 1.0, rejects) is None and rejects == {"capacity": 1}


def test_family_mix_and_unknown_family():
    mix = parse_family_mix("tabletop:0.2,shelf:0.2,cage:0.15,bin:0.1,crate:0.15,clutter:0.1,under:0.1")
    assert set(mix) == set(FAMILIES) and abs(sum(mix.values()) - 1.0) < 1e-12
    with pytest.raises(ValueError, match="drawer"):
        sample_task("t", np.random.default_rng(0), family="drawer")


def test_task_files_of_a_scene_family_are_reproducible(tmp_path):
    """`supernominal tasks --family shelf` writes the same shelf tasks for the same seed (each with the
    shelf's boxes beside the table, its ends collision-free), other tasks for another seed, and
    refuses an unknown family with a message and no file."""
    from pipeline.cli import main
    from pipeline.core.tasks import load_tasks
    from pipeline.core.validity import first_collision

    out = [tmp_path / f"{name}.json" for name in ("a", "b", "c")]
    for path, seed in zip(out, (5, 5, 6)):
        assert main(["tasks", "--n", "3", "--family", "shelf", "--seed", str(seed), "--out", str(path)]) == 0
    a, b, c = (load_tasks(p) for p in out)
    assert out[0].read_bytes() == out[1].read_bytes()
    assert len(c) == 3 and not np.allclose(a[0].start, c[0].start)
    for task in a:
        assert len(task.obstacles) > 3
        assert first_collision(task, task.start[None]) < 0 and first_collision(task, task.goal[None]) < 0
    assert main(["tasks", "--n", "3", "--family", "drawer", "--out", str(tmp_path / "d.json")]) != 0
    assert not (tmp_path / "d.json").exists()
