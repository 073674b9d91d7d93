"""Procedural scene families of the training tasks: shelves, cages, bins, deep crates, cluttered tables
and reaches under a board, each a generator `(rng) -> Scene`.

A scene is a list of boxes (SPEC section 4: center, half extents, quaternion xyzw, robot base frame;
the surface the robot stands on first) and the places of the scene: end-effector poses where an
object would be picked or set down, each with the interior region it was drawn from. Generators build
a structure in its own frame (x away from the robot, z up, axis-aligned boxes) and turn it about z and
move it into place in one vectorized step (`_Parts.world`). The robot's base is at the origin with its
first joint about z; the arm reaches about 0.85 m from the shoulder, so structures are put where
their places are within that reach, all around the robot (the first joint turns +-166 degrees).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from pipeline.core.scene import Box

SHOULDER = np.array([0.0, 0.0, 0.333])  # the second joint's axis, centre of the arm's reach
DOWN = np.array([0.0, 0.0, -1.0])


@dataclass(frozen=True)
class Place:
    """An end-effector pose where an object is picked or set down: TCP at `position`, its z axis along
    `approach` (the direction the gripper moves in), turned by `roll` about it (`ik.approach_pose`).
    `region` is the interior the place was drawn from (an oriented box in the base frame: inside a
    compartment, between a bin's walls, under a board)."""

    position: np.ndarray
    approach: np.ndarray
    roll: float
    region: Box
    label: str


@dataclass(frozen=True)
class Scene:
    family: str
    boxes: list[Box]  # the robot's support surface first
    places: list[Place] = field(default_factory=list)


@dataclass(frozen=True)
class ShelfConfig:
    """Bookcase or shelf unit facing the robot: side walls, back, bottom, top and 1-3 boards."""

    front_distance_m: tuple[float, float] = (0.35, 0.7)  # base axis to the front face (places 0.4-0.9 m)
    azimuth_rad: tuple[float, float] = (-2.4, 2.4)  # direction of the shelf around the base
    facing_jitter_rad: float = 0.35  # yaw away from facing the robot squarely
    width_m: tuple[float, float] = (0.5, 1.1)
    depth_m: tuple[float, float] = (0.25, 0.45)
    compartment_height_m: tuple[float, float] = (0.22, 0.4)
    boards: tuple[int, int] = (1, 3)  # boards between bottom and top
    plinth_m: tuple[float, float] = (0.0, 0.35)  # height of the bottom board above the support
    thickness_m: tuple[float, float] = (0.012, 0.03)
    divider_probability: float = 0.4  # a vertical divider splitting the compartments in two
    objects_per_board: tuple[int, int] = (0, 2)  # objects standing at the back of a compartment


@dataclass(frozen=True)
class CageConfig:
    """A frame of posts, rails and walls (thin panels or bars) around a work area, open at the front
    (facing the robot, with a roof) or at the top."""

    center_distance_m: tuple[float, float] = (0.45, 0.7)
    azimuth_rad: tuple[float, float] = (-2.0, 2.0)
    facing_jitter_rad: float = 0.3
    size_x_m: tuple[float, float] = (0.3, 0.55)  # depth, away from the robot
    size_y_m: tuple[float, float] = (0.4, 0.8)
    front_open_height_m: tuple[float, float] = (0.3, 0.55)
    top_open_height_m: tuple[float, float] = (0.12, 0.35)
    raised_m: tuple[float, float] = (0.0, 0.25)  # the cage's floor above the support
    bar_m: tuple[float, float] = (0.008, 0.02)  # half side of posts, rails and bars
    front_open_probability: float = 0.5


@dataclass(frozen=True)
class BinConfig:
    """One or two open boxes (floor and four thin walls) on the support or on a stand."""

    distance_m: tuple[float, float] = (0.35, 0.7)  # base axis to the bin centre
    azimuth_rad: tuple[float, float] = (-2.4, 2.4)
    inner_x_m: tuple[float, float] = (0.25, 0.5)
    inner_y_m: tuple[float, float] = (0.2, 0.4)
    wall_height_m: tuple[float, float] = (0.06, 0.22)
    wall_m: tuple[float, float] = (0.004, 0.02)  # wall thickness
    stand_height_m: tuple[float, float] = (0.05, 0.35)
    stand_probability: float = 0.5
    second_bin_probability: float = 0.5
    min_azimuth_gap_rad: float = 0.7  # between two bins


@dataclass(frozen=True)
class CrateConfig:
    """One or two deep open crates (floor and four walls, taller than a bin's; optionally a divider
    making two compartments) on the support or on a stand; places low inside, against a wall or in
    the open floor, approached from above or tilted towards the near wall."""

    distance_m: tuple[float, float] = (0.35, 0.7)  # base axis to the crate centre
    azimuth_rad: tuple[float, float] = (-2.4, 2.4)
    inner_x_m: tuple[float, float] = (0.28, 0.55)
    inner_y_m: tuple[float, float] = (0.25, 0.5)
    wall_height_m: tuple[float, float] = (0.15, 0.32)
    wall_m: tuple[float, float] = (0.005, 0.025)  # wall thickness
    stand_height_m: tuple[float, float] = (0.05, 0.4)
    stand_probability: float = 0.5
    divider_probability: float = 0.4  # a wall across the crate's long side, splitting it in two
    second_crate_probability: float = 0.4
    min_azimuth_gap_rad: float = 0.8  # between two crates
    wall_gap_m: tuple[float, float] = (0.05, 0.1)  # TCP to the inner face of the near wall
    floor_gap_m: tuple[float, float] = (0.02, 0.1)  # TCP above the crate's floor
    tilt_rad: tuple[float, float] = (0.0, 0.45)  # approach from straight down towards the near wall


@dataclass(frozen=True)
class ClutterConfig:
    """A table with 3-10 objects (boxes, tall narrow boxes standing in for cylinders)."""

    objects: tuple[int, int] = (3, 10)
    near_edge_m: tuple[float, float] = (0.2, 0.35)  # base axis to the table's near edge
    azimuth_rad: tuple[float, float] = (-1.6, 1.6)
    facing_jitter_rad: float = 0.3
    table_depth_m: tuple[float, float] = (0.5, 0.8)
    table_width_m: tuple[float, float] = (0.7, 1.4)
    table_height_m: tuple[float, float] = (-0.15, 0.2)  # relative to the robot's support
    separate_table_probability: float = 0.6  # otherwise the objects stand on the support itself
    object_side_m: tuple[float, float] = (0.03, 0.15)
    object_height_m: tuple[float, float] = (0.03, 0.3)
    tall_probability: float = 0.3
    tall_side_m: tuple[float, float] = (0.035, 0.08)
    tall_height_m: tuple[float, float] = (0.15, 0.32)
    place_clearance_m: float = 0.06  # TCP to the nearest object footprint
    place_neighbour_m: float = 0.25  # a place is between objects: two within this distance


@dataclass(frozen=True)
class UnderConfig:
    """A raised board on four legs (a table top or a shelf board) with places below it."""

    near_edge_m: tuple[float, float] = (0.3, 0.55)
    azimuth_rad: tuple[float, float] = (-2.2, 2.2)
    facing_jitter_rad: float = 0.3
    depth_m: tuple[float, float] = (0.4, 0.8)
    width_m: tuple[float, float] = (0.6, 1.2)
    height_m: tuple[float, float] = (0.3, 0.6)  # top of the board above the support
    thickness_m: tuple[float, float] = (0.02, 0.05)
    leg_m: tuple[float, float] = (0.015, 0.03)  # half side
    objects_on_top: tuple[int, int] = (0, 3)
    lower_board_probability: float = 0.3  # a second board near the floor (places between the two)


SUPPORT_HALF_THICKNESS = 0.025
SUPPORT_HALF_SIDE = 1.2


def support_box() -> Box:
    """The surface the robot stands on (top at z = 0), large enough for every structure."""
    return Box((0.0, 0.0, -SUPPORT_HALF_THICKNESS), (SUPPORT_HALF_SIDE, SUPPORT_HALF_SIDE, SUPPORT_HALF_THICKNESS))


def _u(rng: np.random.Generator, lo_hi) -> float:
    return float(rng.uniform(*lo_hi))


def _yaw_quat(yaw: np.ndarray) -> np.ndarray:
    yaw = np.asarray(yaw, dtype=float)
    return np.stack([np.zeros_like(yaw), np.zeros_like(yaw), np.sin(yaw / 2), np.cos(yaw / 2)], axis=-1)


def _rot_z(yaw: float) -> np.ndarray:
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


class _Parts:
    """Boxes and places of one structure in its own frame (axis-aligned, or yawed by `yaw`), placed
    in the base frame at once by `world`."""

    def __init__(self):
        self.centers, self.halves, self.yaws = [], [], []
        self.places = []  # (position, approach, roll, region center, region half, label) in the local frame

    def box(self, lo, hi, yaw: float = 0.0) -> None:
        """The axis-aligned box between corners lo and hi (local frame), turned by `yaw` about its centre."""
        lo, hi = np.asarray(lo, dtype=float), np.asarray(hi, dtype=float)
        self.centers.append((lo + hi) / 2)
        self.halves.append(np.abs(hi - lo) / 2)
        self.yaws.append(yaw)

    def centered(self, center, half, yaw: float = 0.0) -> None:
        self.centers.append(np.asarray(center, dtype=float))
        self.halves.append(np.asarray(half, dtype=float))
        self.yaws.append(yaw)

    def place(self, position, approach, roll, region_lo, region_hi, label: str) -> None:
        lo, hi = np.asarray(region_lo, dtype=float), np.asarray(region_hi, dtype=float)
        self.places.append((np.asarray(position, dtype=float), np.asarray(approach, dtype=float), float(roll),
                            (lo + hi) / 2, (hi - lo) / 2, label))

    def world(self, origin, yaw: float) -> tuple[list[Box], list[Place]]:
        rot, origin = _rot_z(yaw), np.asarray(origin, dtype=float)
        boxes = []
        if self.centers:
            centers = np.asarray(self.centers) @ rot.T + origin
            quats = _yaw_quat(yaw + np.asarray(self.yaws))
            halves = np.asarray(self.halves)
            boxes = [Box(tuple(map(float, c)), tuple(map(float, h)), tuple(map(float, q)))
                     for c, h, q in zip(centers, halves, quats)]
        quat = tuple(map(float, _yaw_quat(yaw)))
        places = [Place(rot @ p + origin, rot @ a / np.linalg.norm(a), r,
                        Box(tuple(map(float, rot @ rc + origin)), tuple(map(float, rh)), quat), label)
                  for p, a, r, rc, rh, label in self.places]
        return boxes, places


def _facing(rng, azimuth_range, jitter: float) -> tuple[float, float]:
    """(azimuth of a structure around the base, its yaw): local x points away from the robot, give or
    take `jitter`."""
    azimuth = _u(rng, azimuth_range)
    return azimuth, azimuth + _u(rng, (-jitter, jitter))


def _inward(pitch_down: float) -> np.ndarray:
    """Approach along local +x (into the structure), tilted down by `pitch_down` rad."""
    return np.array([np.cos(pitch_down), 0.0, -np.sin(pitch_down)])


def _sample_in(rng, lo, hi) -> np.ndarray:
    return rng.uniform(np.asarray(lo, dtype=float), np.asarray(hi, dtype=float))


def shelf_scene(rng: np.random.Generator, cfg: ShelfConfig = ShelfConfig()) -> Scene:
    """A shelf unit facing the robot; places inside its compartments, approached horizontally (or a
    little from above), in front of the objects standing at the back."""
    parts = _Parts()
    width, depth = _u(rng, cfg.width_m), _u(rng, cfg.depth_m)
    t = _u(rng, cfg.thickness_m)
    n_boards = int(rng.integers(cfg.boards[0], cfg.boards[1] + 1))
    heights = rng.uniform(*cfg.compartment_height_m, size=n_boards + 1)
    bottom = _u(rng, cfg.plinth_m)
    levels = bottom + np.concatenate([[0.0], np.cumsum(heights + t)])  # bottom face of each board, top last
    top = levels[-1] + t
    hw = width / 2
    parts.box((0.0, -hw, 0.0), (depth, -hw + t, top))  # side walls from the support up
    parts.box((0.0, hw - t, 0.0), (depth, hw, top))
    parts.box((depth - t, -hw, bottom), (depth, hw, top))  # back
    for z in levels:  # bottom board, boards, top
        parts.box((0.0, -hw, z), (depth - t, hw, z + t))
    if bottom > 0.05:  # a plinth front panel under the bottom board
        parts.box((0.0, -hw, 0.0), (t, hw, bottom))
    columns = [(-hw + t, hw - t)]
    if rng.random() < cfg.divider_probability and width > 0.7:
        y = _u(rng, (-0.2, 0.2)) * width
        parts.box((0.0, y - t / 2, bottom + t), (depth - t, y + t / 2, levels[-1]))
        columns = [(-hw + t, y - t / 2), (y + t / 2, hw - t)]
    for j in range(n_boards + 1):
        floor, ceiling = levels[j] + t, levels[j + 1]
        for c, (y0, y1) in enumerate(columns):
            back = depth - t
            for _ in range(int(rng.integers(cfg.objects_per_board[0], cfg.objects_per_board[1] + 1))):
                sx, sy = rng.uniform(0.03, 0.08, size=2)
                h = min(_u(rng, (0.05, 0.25)), ceiling - floor - 0.02)
                if y1 - y0 < 2 * sy + 0.02 or h < 0.03:
                    continue
                cx = back - sx - _u(rng, (0.0, 0.04))
                cy = _u(rng, (y0 + sy, y1 - sy))
                parts.centered((cx, cy, floor + h / 2), (sx, sy, h / 2), yaw=_u(rng, (-0.3, 0.3)))
            front_of_objects = max(0.08, depth - t - 0.17)
            lo = (0.03, y0 + 0.09, floor + 0.03)
            hi = (front_of_objects, y1 - 0.09, floor + min(0.12, (ceiling - floor) / 2))
            if hi[1] <= lo[1] or hi[0] <= lo[0]:
                continue
            pos = _sample_in(rng, lo, hi)
            tall = ceiling - floor > 0.26
            roll = float(rng.choice([0.0, np.pi]) + (rng.choice([0.0, np.pi / 2]) if tall else 0.0)
                         + rng.normal(0.0, 0.1))
            pitch = _u(rng, (0.0, 0.35)) if ceiling - floor > 0.3 else _u(rng, (-0.05, 0.12))
            parts.place(pos, _inward(pitch), roll, lo, hi, f"compartment {j}.{c}")
    azimuth, yaw = _facing(rng, cfg.azimuth_rad, cfg.facing_jitter_rad)
    origin = _u(rng, cfg.front_distance_m) * np.array([np.cos(azimuth), np.sin(azimuth), 0.0])
    origin -= _rot_z(yaw) @ np.array([0.0, _u(rng, (-0.25, 0.25)) * width, 0.0])  # not always centred
    boxes, places = parts.world(origin, yaw)
    return Scene("shelf", [support_box()] + boxes, places)


def _wall(parts: _Parts, rng, lo, hi, along: int, bar: float, kind: str) -> None:
    """A wall between corners lo and hi (one thin axis): a panel, horizontal rails or vertical bars
    spread along axis `along`."""
    lo, hi = np.asarray(lo, dtype=float), np.asarray(hi, dtype=float)
    if kind == "panel":
        parts.box(lo, hi)
        return
    if kind == "rails":
        for z in np.linspace(lo[2], hi[2], int(rng.integers(2, 5)) + 1)[1:-1]:
            a, b = lo.copy(), hi.copy()
            a[2], b[2] = z - bar, z + bar
            parts.box(a, b)
        return
    n = int(rng.integers(3, 6))
    for s in np.linspace(lo[along], hi[along], n + 2)[1:-1]:
        a, b = lo.copy(), hi.copy()
        a[along], b[along] = s - bar, s + bar
        parts.box(a, b)


def cage_scene(rng: np.random.Generator, cfg: CageConfig = CageConfig()) -> Scene:
    """A cage around a work area: posts, top rails, walls of panels, rails or bars; open at the front
    (a roof above, reached into horizontally or from a little above) or at the top (reached top-down)."""
    parts = _Parts()
    sx, sy = _u(rng, cfg.size_x_m), _u(rng, cfg.size_y_m)
    front_open = rng.random() < cfg.front_open_probability
    height = _u(rng, cfg.front_open_height_m if front_open else cfg.top_open_height_m)
    z0 = _u(rng, cfg.raised_m)
    bar = _u(rng, cfg.bar_m)
    hy = sy / 2
    floor_t = 0.015
    if z0 > 0.02:
        parts.box((0.0, -hy, 0.0), (sx, hy, z0))  # a stand under the cage
    parts.box((0.0, -hy, z0), (sx, hy, z0 + floor_t))
    base, top = z0 + floor_t, z0 + floor_t + height
    for x in (bar, sx - bar):  # corner posts
        for y in (-hy + bar, hy - bar):
            parts.box((x - bar, y - bar, base), (x + bar, y + bar, top))
    parts.box((0.0, -hy, top - 2 * bar), (2 * bar, hy, top))  # top rails round the frame
    parts.box((sx - 2 * bar, -hy, top - 2 * bar), (sx, hy, top))
    parts.box((0.0, -hy, top - 2 * bar), (sx, -hy + 2 * bar, top))
    parts.box((0.0, hy - 2 * bar, top - 2 * bar), (sx, hy, top))
    kinds = ("panel", "rails", "bars")
    walls = [((sx - 2 * bar, -hy, base), (sx, hy, top), 1),  # back
             ((0.0, -hy, base), (sx, -hy + 2 * bar, top), 0),  # sides
             ((0.0, hy - 2 * bar, base), (sx, hy, top), 0)]
    if not front_open:
        walls.append(((0.0, -hy, base), (2 * bar, hy, top), 1))
    for lo, hi, along in walls:
        _wall(parts, rng, lo, hi, along, bar, str(rng.choice(kinds, p=(0.4, 0.35, 0.25))))
    margin = 0.09
    if front_open:
        roof = str(rng.choice(("panel", "bars")))
        _wall(parts, rng, (0.0, -hy, top - 2 * bar), (sx, hy, top), 1, bar, roof)
        lo = (0.04, -hy + margin, base + 0.03)
        hi = (sx - 0.12, hy - margin, base + min(0.14, height / 2))
        for k in range(3):
            parts.place(_sample_in(rng, lo, hi), _inward(_u(rng, (0.0, 0.6))),
                        float(rng.choice([0.0, np.pi]) + rng.normal(0.0, 0.15)), lo, hi, f"inside {k}")
    else:
        lo = (margin, -hy + margin, base + 0.03)
        hi = (sx - margin, hy - margin, base + 0.1)
        for k in range(3):
            approach = DOWN + np.array([_u(rng, (-0.2, 0.2)), _u(rng, (-0.2, 0.2)), 0.0])
            parts.place(_sample_in(rng, lo, hi), approach, _u(rng, (-np.pi, np.pi)), lo, hi, f"inside {k}")
    azimuth, yaw = _facing(rng, cfg.azimuth_rad, cfg.facing_jitter_rad)
    origin = (_u(rng, cfg.center_distance_m) - sx / 2) * np.array([np.cos(azimuth), np.sin(azimuth), 0.0])
    boxes, places = parts.world(origin, yaw)
    return Scene("cage", [support_box()] + boxes, places)


def _hand_along(long_axis_yaw: float, rng) -> float:
    """Roll of a top-down TCP pose (`ik.approach_pose` with approach straight down) that lines the
    fingers' opening direction (TCP y) up with the horizontal direction `long_axis_yaw`, either way
    round, give or take 0.15 rad. At roll 0 that pose's TCP y is world -y; a roll r turns it to
    (-sin r, -cos r), the direction of yaw -r - pi/2."""
    return float(-long_axis_yaw - np.pi / 2 + rng.choice([0.0, np.pi]) + rng.normal(0.0, 0.15))


def _open_box(parts: _Parts, rng, cfg: BinConfig | CrateConfig) -> tuple[float, float, float, float, float]:
    """A floor and four walls around an interior drawn from cfg (its inner size, wall thickness and
    height), on the support or on a stand (cfg.stand_probability), centred at the local origin:
    (interior x, interior y, wall thickness, wall height, height of the floor's top)."""
    ix, iy = _u(rng, cfg.inner_x_m), _u(rng, cfg.inner_y_m)
    wall, h = _u(rng, cfg.wall_m), _u(rng, cfg.wall_height_m)
    z0 = _u(rng, cfg.stand_height_m) if rng.random() < cfg.stand_probability else 0.0
    ox, oy = ix / 2 + wall, iy / 2 + wall
    if z0 > 0:
        parts.box((-ox, -oy, 0.0), (ox, oy, z0))
    floor, top = z0 + wall, z0 + wall + h
    parts.box((-ox, -oy, z0), (ox, oy, floor))
    parts.box((-ox, -oy, floor), (-ix / 2, oy, top))
    parts.box((ix / 2, -oy, floor), (ox, oy, top))
    parts.box((-ix / 2, -oy, floor), (ix / 2, -iy / 2, top))
    parts.box((-ix / 2, iy / 2, floor), (ix / 2, oy, top))
    return ix, iy, wall, h, floor


def _one_or_two(rng, cfg: BinConfig | CrateConfig, build, second_probability: float, family: str) -> Scene:
    """A scene of one structure `build(rng, cfg, azimuth, label)` around the robot, or of two
    (probability `second_probability`) at least cfg.min_azimuth_gap_rad apart."""
    azimuths = [_u(rng, cfg.azimuth_rad)]
    if rng.random() < second_probability:
        other = _u(rng, (cfg.min_azimuth_gap_rad, 2 * cfg.azimuth_rad[1] - cfg.min_azimuth_gap_rad))
        azimuths.append((azimuths[0] + other + np.pi) % (2 * np.pi) - np.pi)
    boxes, places = [support_box()], []
    for k, azimuth in enumerate(azimuths):
        b, p = build(rng, cfg, azimuth, f"{family} {k}")
        boxes += b
        places += p
    return Scene(family, boxes, places)


def _bin(rng, cfg: BinConfig, azimuth: float, label: str) -> tuple[list[Box], list[Place]]:
    parts = _Parts()
    ix, iy, _, _, floor = _open_box(parts, rng, cfg)
    lo = (-ix / 2 + 0.05, -iy / 2 + 0.05, floor + 0.02)
    hi = (ix / 2 - 0.05, iy / 2 - 0.05, floor + 0.07)
    yaw = _u(rng, (-np.pi, np.pi))
    long_axis = yaw if ix >= iy else yaw + np.pi / 2
    for k in range(2):
        tilt = np.array([_u(rng, (-0.15, 0.15)), _u(rng, (-0.15, 0.15)), 0.0])
        parts.place(_sample_in(rng, lo, hi), _rot_z(-yaw) @ (DOWN + tilt), _hand_along(long_axis, rng),
                    lo, hi, f"{label} {k}")
    origin = _u(rng, cfg.distance_m) * np.array([np.cos(azimuth), np.sin(azimuth), 0.0])
    return parts.world(origin, yaw)


def bin_scene(rng: np.random.Generator, cfg: BinConfig = BinConfig()) -> Scene:
    """One or two open bins on the support or on stands; places inside, approached from above."""
    return _one_or_two(rng, cfg, _bin, cfg.second_bin_probability, "bin")


def _crate(rng, cfg: CrateConfig, azimuth: float, label: str) -> tuple[list[Box], list[Place]]:
    """One crate in its own frame (centre of its footprint at the origin): boxes and two places, the
    first against one of the walls (a divider counts as one), the second anywhere on the floor."""
    parts = _Parts()
    ix, iy, wall, h, floor = _open_box(parts, rng, cfg)
    # the compartment the places are in: the whole interior, or one side of a divider across local x
    x_lo, x_hi = -ix / 2, ix / 2
    if ix > 0.32 and rng.random() < cfg.divider_probability:
        at = _u(rng, (-ix / 2 + 0.16, ix / 2 - 0.16))
        parts.box((at - wall / 2, -iy / 2, floor), (at + wall / 2, iy / 2, floor + _u(rng, (0.5, 1.0)) * h))
        x_lo, x_hi = (x_lo, at - wall / 2) if rng.random() < 0.5 else (at + wall / 2, x_hi)
    lo = np.array([x_lo, -iy / 2, floor])
    hi = np.array([x_hi, iy / 2, floor + cfg.floor_gap_m[1]])
    yaw = _u(rng, (-np.pi, np.pi))
    # against a wall: the TCP wall_gap_m from it, the fingers' opening along it, the approach tilted
    # towards it (the wrist leans over the open floor)
    side = int(rng.integers(4))  # -x, +x, -y, +y
    axis, sign = side // 2, (-1.0, 1.0)[side % 2]
    position = np.append(_sample_in(rng, lo[:2] + 0.05, hi[:2] - 0.05), floor + _u(rng, cfg.floor_gap_m))
    position[axis] = (hi[axis] if sign > 0 else lo[axis]) - sign * _u(rng, cfg.wall_gap_m)
    normal = np.zeros(3)
    normal[axis] = sign
    approach = DOWN + np.tan(_u(rng, cfg.tilt_rad)) * normal
    along = yaw + (np.pi / 2 if axis == 0 else 0.0)  # the wall's direction, in the base frame's yaw
    parts.place(position, approach, _hand_along(along, rng), lo, hi, f"{label} wall")
    position = np.append(_sample_in(rng, lo[:2] + 0.07, hi[:2] - 0.07), floor + _u(rng, cfg.floor_gap_m))
    tilt = np.array([_u(rng, (-0.2, 0.2)), _u(rng, (-0.2, 0.2)), 0.0])
    long_axis = yaw if x_hi - x_lo >= iy else yaw + np.pi / 2
    parts.place(position, DOWN + tilt, _hand_along(long_axis, rng), lo, hi, f"{label} floor")
    origin = _u(rng, cfg.distance_m) * np.array([np.cos(azimuth), np.sin(azimuth), 0.0])
    return parts.world(origin, yaw)


def crate_scene(rng: np.random.Generator, cfg: CrateConfig = CrateConfig()) -> Scene:
    """One or two deep crates on the support or on stands; places low inside, near the walls."""
    return _one_or_two(rng, cfg, _crate, cfg.second_crate_probability, "crate")


def _footprint_distance(xy: np.ndarray, centers: np.ndarray, halves: np.ndarray, yaws: np.ndarray) -> np.ndarray:
    """Distance from points xy (P, 2) to each object's footprint rectangle (O objects): (P, O)."""
    d = xy[:, None, :] - centers[None, :, :2]
    c, s = np.cos(yaws), np.sin(yaws)
    local = np.stack([c * d[..., 0] + s * d[..., 1], -s * d[..., 0] + c * d[..., 1]], axis=-1)
    outside = np.maximum(np.abs(local) - halves[None, :, :2], 0.0)
    return np.linalg.norm(outside, axis=-1)


def clutter_scene(rng: np.random.Generator, cfg: ClutterConfig = ClutterConfig()) -> Scene:
    """A table with 3-10 objects; places on the table between objects, approached from above or at
    an angle."""
    parts = _Parts()
    depth, width = _u(rng, cfg.table_depth_m), _u(rng, cfg.table_width_m)
    near = _u(rng, cfg.near_edge_m)
    if rng.random() < cfg.separate_table_probability:
        height = _u(rng, cfg.table_height_m)
        top_t = 0.03
        parts.box((0.0, -width / 2, height - top_t), (depth, width / 2, height))
        if height - top_t > 0.02:  # legs
            for x in (0.03, depth - 0.03):
                for y in (-width / 2 + 0.03, width / 2 - 0.03):
                    parts.box((x - 0.02, y - 0.02, 0.0), (x + 0.02, y + 0.02, height - top_t))
    else:
        height = 0.0
    n = int(rng.integers(cfg.objects[0], cfg.objects[1] + 1))
    tall = rng.random(n) < cfg.tall_probability
    side = np.where(tall[:, None], rng.uniform(*cfg.tall_side_m, size=(n, 1)).repeat(2, 1),
                    rng.uniform(*cfg.object_side_m, size=(n, 2)))
    h = np.where(tall, rng.uniform(*cfg.tall_height_m, size=n), rng.uniform(*cfg.object_height_m, size=n))
    centers = np.column_stack([rng.uniform(0.05, min(depth, 0.55), n),
                               rng.uniform(-width / 2 + 0.05, width / 2 - 0.05, n), height + h / 2])
    halves = np.column_stack([side / 2, h / 2])
    yaws = rng.uniform(-np.pi, np.pi, n)
    for c, hh, y in zip(centers, halves, yaws):
        parts.centered(c, hh, float(y))
    cand = np.column_stack([rng.uniform(0.05, min(depth, 0.55) - 0.02, 64),
                            rng.uniform(-width / 2 + 0.08, width / 2 - 0.08, 64)])
    dist = _footprint_distance(cand, centers, halves, yaws)
    ok = (dist.min(axis=1) >= cfg.place_clearance_m) & ((dist < cfg.place_neighbour_m).sum(axis=1) >= 2)
    lo_z, hi_z = height + 0.02, height + 0.08
    lo = (0.05, -width / 2 + 0.08, lo_z)
    hi = (min(depth, 0.55) - 0.02, width / 2 - 0.08, hi_z)
    for k, xy in enumerate(cand[ok][:4]):
        if rng.random() < 0.7:
            approach = DOWN + np.array([_u(rng, (-0.15, 0.15)), _u(rng, (-0.15, 0.15)), 0.0])
        else:  # an angled grasp, reaching over the near objects
            approach = np.array([np.sin(a := _u(rng, (0.3, 0.7))), 0.0, -np.cos(a)])
        parts.place((xy[0], xy[1], _u(rng, (lo_z, hi_z))), approach, _u(rng, (-np.pi, np.pi)), lo, hi,
                    f"between objects {k}")
    azimuth, yaw = _facing(rng, cfg.azimuth_rad, cfg.facing_jitter_rad)
    origin = near * np.array([np.cos(azimuth), np.sin(azimuth), 0.0])
    origin -= _rot_z(yaw) @ np.array([0.0, _u(rng, (-0.2, 0.2)) * width, 0.0])
    boxes, places = parts.world(origin, yaw)
    return Scene("clutter", [support_box()] + boxes, places)


def under_scene(rng: np.random.Generator, cfg: UnderConfig = UnderConfig()) -> Scene:
    """A raised board on legs (optionally a lower board too, objects on top); places below it,
    approached horizontally or a little from above."""
    parts = _Parts()
    depth, width = _u(rng, cfg.depth_m), _u(rng, cfg.width_m)
    height, t, leg = _u(rng, cfg.height_m), _u(rng, cfg.thickness_m), _u(rng, cfg.leg_m)
    hw = width / 2
    parts.box((0.0, -hw, height - t), (depth, hw, height))
    for x in (leg, depth - leg):
        for y in (-hw + leg, hw - leg):
            parts.box((x - leg, y - leg, 0.0), (x + leg, y + leg, height - t))
    floor = 0.0
    if rng.random() < cfg.lower_board_probability and height > 0.4:
        floor = _u(rng, (0.05, 0.12))
        parts.box((0.0, -hw, floor - 0.02), (depth, hw, floor))
    for _ in range(int(rng.integers(cfg.objects_on_top[0], cfg.objects_on_top[1] + 1))):
        s = rng.uniform(0.03, 0.1, size=2)
        oh = _u(rng, (0.05, 0.3))
        parts.centered((_u(rng, (s[0], depth - s[0])), _u(rng, (-hw + s[1], hw - s[1])), height + oh / 2),
                       (s[0], s[1], oh / 2), _u(rng, (-np.pi, np.pi)))
    ceiling = height - t
    lo = (0.04, -hw + 2 * leg + 0.09, floor + 0.03)
    hi = (min(0.35, depth - 0.1), hw - 2 * leg - 0.09, max(floor + 0.04, min(floor + 0.15, ceiling - 0.1)))
    for k in range(3):
        pitch = _u(rng, (0.0, 0.4)) if ceiling - floor > 0.35 else _u(rng, (-0.05, 0.15))
        parts.place(_sample_in(rng, lo, hi), _inward(pitch), float(rng.choice([0.0, np.pi]) + rng.normal(0.0, 0.1)),
                    lo, hi, f"under {k}")
    azimuth, yaw = _facing(rng, cfg.azimuth_rad, cfg.facing_jitter_rad)
    origin = _u(rng, cfg.near_edge_m) * np.array([np.cos(azimuth), np.sin(azimuth), 0.0])
    origin -= _rot_z(yaw) @ np.array([0.0, _u(rng, (-0.2, 0.2)) * width, 0.0])
    boxes, places = parts.world(origin, yaw)
    return Scene("under", [support_box()] + boxes, places)


GENERATORS = {"shelf": shelf_scene, "cage": cage_scene, "bin": bin_scene, "clutter": clutter_scene,
              "under": under_scene, "crate": crate_scene}
