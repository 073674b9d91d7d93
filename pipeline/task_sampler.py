"""Sampler of the SPEC section 3 tabletop family: obstacles, top-down pick and place poses, IK."""

from __future__ import annotations

import numpy as np

from pipeline.core.ik import solve_ik, top_down_pose
from pipeline.core.robot import load_panda
from pipeline.core.scene import Box, CollisionScene
from pipeline.core.tasks import Task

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


FAMILIES = ("tabletop",)  # scene families `sample_task` can draw from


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
    """One task of `family` (FAMILIES), or None if no collision-free IK pair was found in `max_tries`."""
    if family != "tabletop":
        raise ValueError(f"unknown scene family {family!r}; known: {list(FAMILIES)}")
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


def sample_tasks(n: int, seed: int, payload_kg: float = 0.0, prefix: str = "t", progress: bool = False) -> list[Task]:
    """n tasks, reproducible for a seed: task k uses its own generator seeded by (seed, k)."""
    from tqdm import tqdm

    tasks = []
    for k in tqdm(range(n), desc="sampling tasks", disable=not progress, unit="task"):
        rng = np.random.default_rng([seed, k])
        task = sample_task(f"{prefix}{seed}-{k:05d}", rng, payload_kg)
        if task is None:
            raise RuntimeError(f"could not sample task {k} for seed {seed}")
        tasks.append(task)
    return tasks
