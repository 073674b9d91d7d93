"""Task sampler of the scene families: the SPEC section 3 tabletop family (obstacles, top-down pick
and place poses, IK) and the procedural families of `pipeline.data.scenes` (shelf, cage, bin,
clutter, under), whose endpoints are payload-aware IK solutions at the scene's places."""

from __future__ import annotations

import functools
from dataclasses import dataclass
from itertools import islice

import numpy as np

from pipeline.core.dynamics import PayloadDynamics, static_capacity
from pipeline.core.ik import approach_pose, ik_solutions, solve_ik, top_down_pose
from pipeline.core.robot import NOMINAL_PAYLOAD_KG, Q_MAX, Q_MIN, load_panda
from pipeline.core.scene import Box, CollisionScene
from pipeline.core.tasks import Task
from pipeline.data.scenes import GENERATORS, SHOULDER, Place, Scene

TABLE = Box(center=(0.35, 0.0, -0.025), half_extents=(0.65, 0.8, 0.025))
OBSTACLE_X, OBSTACLE_Y = (0.25, 0.8), (-0.5, 0.5)
OBSTACLE_SIDE, OBSTACLE_MAX_HEIGHT = (0.05, 0.2), 0.35
POSE_X, POSE_Y, POSE_Z = (0.3, 0.7), (-0.45, 0.45), (0.05, 0.25)
MIN_PICK_PLACE_XY = 0.2
MAX_YAW = np.pi / 2


def sample_obstacles(rng: np.random.Generator, max_obstacles: int = 3) -> list[Box]:
    boxes = [TABLE]
    for _ in range(int(rng.integers(0, max_obstacles + 1))):
        sx, sy = rng.uniform(*OBSTACLE_SIDE, size=2)
        h = rng.uniform(OBSTACLE_SIDE[0], OBSTACLE_MAX_HEIGHT)
        yaw = rng.uniform(-np.pi, np.pi)
        center = (rng.uniform(*OBSTACLE_X), rng.uniform(*OBSTACLE_Y), h / 2)
        quat = (0.0, 0.0, float(np.sin(yaw / 2)), float(np.cos(yaw / 2)))
        boxes.append(Box(tuple(float(c) for c in center), (float(sx / 2), float(sy / 2), float(h / 2)), quat))
    return boxes


def sample_pose_xyz(rng: np.random.Generator) -> np.ndarray:
    return np.array([rng.uniform(*POSE_X), rng.uniform(*POSE_Y), rng.uniform(*POSE_Z)])


FAMILIES = ("tabletop",) + tuple(GENERATORS)  # scene families `sample_task` can draw from

# Endpoints of the procedural families. Every endpoint must hold MIN_HOLD_KG at rest (the nominal
# payload, SPEC section 2; a task's own payload when larger): among the IK solutions of a place the one
# with the highest static capacity is kept, and a place none of whose solutions holds that is dropped.
MIN_HOLD_KG = NOMINAL_PAYLOAD_KG
ENDPOINT_CLEARANCE_M = 0.01  # endpoints are free of the scene inflated by this (and of the exact scene)
IK_RESTARTS = 6  # IK attempts per place ...
IK_SOLUTIONS = 3  # ... stopping after this many solutions, the candidates compared by capacity
MAX_REACH_M = 0.84  # places farther from the shoulder are not tried (the Panda reaches about 0.855 m)
MIN_RADIUS_M = 0.2  # nor places this close to the base axis
NEUTRAL_START_PROBABILITY = 0.4  # start from a ready pose rather than another place of the scene
READY_NOISE_RAD = 0.3  # a neutral start: the SRDF default pose plus this much uniform noise per joint,
READY_BASE_NOISE_RAD = 0.8  # more about the first joint
MIN_ENDPOINT_TCP_DISTANCE_M = 0.12  # start and goal TCPs at least this far apart


@dataclass(frozen=True)
class SceneTask:
    """A task of a procedural family with the scene it came from: `goal_place` the place the goal
    reaches, `start_place` the start's (None for a neutral start)."""

    task: Task
    scene: Scene
    start_place: Place | None
    goal_place: Place


@functools.lru_cache(maxsize=1)
def _dynamics() -> PayloadDynamics:
    return PayloadDynamics(load_panda())


def _count(rejects: dict | None, reason: str) -> None:
    if rejects is not None:
        rejects[reason] = rejects.get(reason, 0) + 1


def _reachable(place: Place) -> bool:
    p = place.position
    return bool(np.linalg.norm(p - SHOULDER) <= MAX_REACH_M and np.hypot(p[0], p[1]) >= MIN_RADIUS_M)


def _best_holding(qs: np.ndarray, scenes: tuple[CollisionScene, CollisionScene], need_kg: float,
                  rejects: dict | None) -> np.ndarray | None:
    """Of candidate configurations qs (K, 7), the collision-free one (clearance scene, then the exact
    scene) with the highest static capacity, if that capacity is at least `need_kg`."""
    clear, exact = scenes
    qs = qs[~clear.in_collision_batch(qs)]
    qs = np.array([q for q in qs if not exact.in_collision(q)]).reshape(-1, 7)
    if not len(qs):
        _count(rejects, "collision")
        return None
    capacity = np.array([static_capacity(q, _dynamics()) for q in qs])
    best = int(np.argmax(capacity))
    if capacity[best] < need_kg:
        _count(rejects, "capacity")
        return None
    return qs[best]


def place_configuration(place: Place, scenes: tuple[CollisionScene, CollisionScene], rng: np.random.Generator,
                        need_kg: float = MIN_HOLD_KG, rejects: dict | None = None) -> np.ndarray | None:
    """Joint configuration with the TCP at `place` (IK from the default pose turned towards the place,
    IK_RESTARTS attempts, up to IK_SOLUTIONS solutions), collision-free and holding `need_kg`, or None
    (the reason counted in `rejects`)."""
    panda = load_panda()
    seed = panda.default_q.copy()
    seed[0] = np.clip(np.arctan2(place.position[1], place.position[0]), Q_MIN[0], Q_MAX[0])
    target = approach_pose(place.position, place.approach, place.roll)
    solutions = list(islice(ik_solutions(target, rng, panda, seed_q=seed, restarts=IK_RESTARTS), IK_SOLUTIONS))
    if not solutions:
        _count(rejects, "ik")
        return None
    return _best_holding(np.array(solutions), scenes, need_kg, rejects)


def neutral_configuration(rng: np.random.Generator, scenes: tuple[CollisionScene, CollisionScene],
                          need_kg: float = MIN_HOLD_KG, rejects: dict | None = None) -> np.ndarray | None:
    """A ready pose: the SRDF default plus uniform noise (READY_NOISE_RAD, READY_BASE_NOISE_RAD on the
    first joint), within limits, collision-free and holding `need_kg`; None if the draw is not."""
    noise = np.full(7, READY_NOISE_RAD)
    noise[0] = READY_BASE_NOISE_RAD
    q = np.clip(load_panda().default_q + rng.uniform(-noise, noise), Q_MIN, Q_MAX)
    return _best_holding(q[None], scenes, need_kg, rejects)


def sample_scene_task(task_id: str, rng: np.random.Generator, payload_kg: float = 0.0, max_tries: int = 50,
                      family: str = "shelf", rejects: dict | None = None) -> SceneTask | None:
    """A task of a procedural family (`pipeline.data.scenes.GENERATORS`): a fresh scene each try, the
    goal at one of its reachable places, the start at another place or a neutral pose
    (NEUTRAL_START_PROBABILITY), both collision-free within limits and holding max(MIN_HOLD_KG,
    payload_kg) at rest. None after `max_tries`; `rejects` counts why tries failed."""
    if family not in GENERATORS:
        raise ValueError(f"unknown scene family {family!r}; known: {list(FAMILIES)}")
    need = max(MIN_HOLD_KG, float(payload_kg))
    panda = load_panda()
    for _ in range(max_tries):
        scene = GENERATORS[family](rng)
        places = [p for p in scene.places if _reachable(p)]
        if not places:
            _count(rejects, "unreachable")
            continue
        scenes = (CollisionScene(scene.boxes, margin=ENDPOINT_CLEARANCE_M), CollisionScene(scene.boxes))
        order = rng.permutation(len(places))
        goal_place = places[order[0]]
        goal = place_configuration(goal_place, scenes, rng, need, rejects)
        if goal is None:
            continue
        start_place = None
        if len(places) < 2 or rng.random() < NEUTRAL_START_PROBABILITY:
            start = neutral_configuration(rng, scenes, need, rejects)
        else:
            start_place = places[order[1]]
            start = place_configuration(start_place, scenes, rng, need, rejects)
        if start is None:
            continue
        gap = np.linalg.norm(panda.tcp_pose(start).translation - panda.tcp_pose(goal).translation)
        if gap < MIN_ENDPOINT_TCP_DISTANCE_M:
            _count(rejects, "too close")
            continue
        task = Task(task_id, start, goal, float(payload_kg), list(scene.boxes))
        return SceneTask(task, scene, start_place, goal_place)
    return None


def parse_family_mix(spec: str) -> dict[str, float]:
    """'tabletop' or 'tabletop:0.4,shelf:0.6' -> {family: weight}, weights normalized to sum 1.
    ValueError naming the bad entry otherwise."""
    if not isinstance(spec, str) or not spec.strip():
        raise ValueError(f"need 'family' or 'family:weight,...' with families from {list(FAMILIES)}, got {spec!r}")
    mix: dict[str, float] = {}
    for part in spec.split(","):
        name, sep, weight = part.strip().partition(":")
        if name not in FAMILIES:
            raise ValueError(f"unknown scene family {name!r}; known: {list(FAMILIES)}")
        try:
            w = float(weight) if sep else 1.0
        except ValueError:
            raise ValueError(f"weight of {name!r} must be a number, got {weight!r}") from None
        if not np.isfinite(w) or w <= 0:
            raise ValueError(f"weight of {name!r} must be a positive number, got {weight!r}")
        mix[name] = mix.get(name, 0.0) + w
    total = sum(mix.values())
    return {k: v / total for k, v in mix.items()}


def choose_family(mix: dict[str, float], rng: np.random.Generator) -> str:
    """One family of the mix, drawn with its weight (no draw when the mix has a single family)."""
    names = list(mix)
    if len(names) == 1:
        return names[0]
    return names[int(rng.choice(len(names), p=np.array([mix[n] for n in names])))]


def sample_task(task_id: str, rng: np.random.Generator, payload_kg: float = 0.0,
                max_tries: int = 50, family: str = "tabletop") -> Task | None:
    """One task of `family` (FAMILIES), or None if no collision-free IK pair was found in `max_tries`.
    The tabletop family is SPEC section 3's sampler; the others go through `sample_scene_task`."""
    if family != "tabletop":
        scene_task = sample_scene_task(task_id, rng, payload_kg, max_tries, family)
        return None if scene_task is None else scene_task.task
    panda = load_panda()
    for _ in range(max_tries):
        obstacles = sample_obstacles(rng)
        scene = CollisionScene(obstacles)
        pick = sample_pose_xyz(rng)
        place = sample_pose_xyz(rng)
        if np.linalg.norm(pick[:2] - place[:2]) < MIN_PICK_PLACE_XY:
            continue
        configs = []
        for xyz in (pick, place):
            q = solve_ik(top_down_pose(xyz, rng.uniform(-MAX_YAW, MAX_YAW), panda), rng, panda, restarts=8)
            if q is None or scene.in_collision(q):
                break
            configs.append(q)
        if len(configs) == 2:
            return Task(task_id, configs[0], configs[1], float(payload_kg), obstacles)
    return None


FAMILY_RETRIES = 8  # generators tried per task of a scene family (some scenes leave no collision-free IK pair)


def sample_tasks(n: int, seed: int, payload_kg: float = 0.0, prefix: str = "t", progress: bool = False,
                 family: str = "tabletop") -> list[Task]:
    """n tasks of `family`, reproducible for a seed: task k uses its own generator seeded by (seed, k)
    (a scene family, where that scene gives no task, the next of (seed, k, 1), (seed, k, 2), ...)."""
    from tqdm import tqdm

    if family not in FAMILIES:
        raise ValueError(f"unknown scene family {family!r}; one of {list(FAMILIES)}")
    tries = 1 if family == "tabletop" else FAMILY_RETRIES
    tasks = []
    for k in tqdm(range(n), desc="sampling tasks", disable=not progress, unit="task"):
        for j in range(tries):
            rng = np.random.default_rng([seed, k] if j == 0 else [seed, k, j])
            task = sample_task(f"{prefix}{seed}-{k:05d}", rng, payload_kg, family=family)
            if task is not None:
                break
        if task is None:
            raise RuntimeError(f"could not sample task {k} of family {family!r} for seed {seed}")
        tasks.append(task)
    return tasks
