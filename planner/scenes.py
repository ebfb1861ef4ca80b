"""Seeded hard scenes for benchmarks and property tests: cluttered cells and walls with a gap.

Both keep the paper's start (0°, 150°, 210°) and target (120°, 30°, 330°), a 50 mm margin and
the whole-arm model, and resample any obstacle that would put the start or the goal in
collision, so every scene is a fair planning problem (feasible or not: the exact search says).

- ``random_cell(seed)``: 1–6 spheres, boxes and cylinders (sizes 150–600 mm) centred within
  about 400 mm of point A's free optimal path (the free grid optimum at ``PATH_RESOLUTION_DEG``).
- ``wall_scene(seed)``: a fence the arm must pass on its way from θ1 = 0° to 120°: a wall in
  the plane x = x0 (|x0| ≤ 200 mm), 150 mm thick, from y = y_in (1200–1800 mm: the upper arm
  passes inside it) out to 4500 mm and from the floor to 3000 mm, with one rectangular door of
  700–1200 mm: built of the four boxes around the door.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cache

import numpy as np

from planner.collision import CollisionChecker
from planner.grid import JointGrid
from planner.kinematics import Palletizer
from planner.obstacles import Box, Cylinder, Obstacle, Sphere
from planner.problem import PlanningProblem

START_DEG = (0.0, 150.0, 210.0)
GOAL_DEG = (120.0, 30.0, 330.0)
MARGIN_MM = 50.0
PATH_RESOLUTION_DEG = 4.0
NEAR_PATH_MM = 400.0
WALL_Y_OUT_MM = 4500.0
WALL_Z_MM = (-1800.0, 3000.0)
WALL_THICKNESS_MM = 150.0
TRIES = 50


@dataclass(frozen=True)
class Scene:
    """A generated scene: its class ("random" or "wall"), seed and obstacles."""

    kind: str
    seed: int
    obstacles: tuple[Obstacle, ...]

    @property
    def name(self) -> str:
        return f"{self.kind}-{self.seed}"

    def problem(self, resolution_deg: float = 1.0, **settings: object) -> PlanningProblem:
        """The planning problem of this scene (whole-arm model) on a grid."""
        return PlanningProblem(
            Palletizer(),
            self.obstacles,
            MARGIN_MM,
            START_DEG,
            GOAL_DEG,
            resolution_deg=resolution_deg,
            **settings,  # type: ignore[arg-type]
        )


@cache
def free_path_mm() -> np.ndarray:
    """Point A along the free grid optimum (mm), the path the random obstacles crowd."""
    from planner.search import exact_search

    problem = Scene("free", 0, ()).problem(PATH_RESOLUTION_DEG)
    grid = JointGrid.for_robot(problem.robot, PATH_RESOLUTION_DEG)
    found = exact_search(problem, grid.nearest(START_DEG), grid.nearest(GOAL_DEG))
    assert found.path is not None  # the free cell always has one
    return problem.robot.forward_deg(grid.to_deg(found.path))


def random_cell(seed: int) -> Scene:
    """1–6 random obstacles near the free optimal path (module docstring)."""
    rng = np.random.default_rng([14, 1, seed])
    path = free_path_mm()
    count = int(rng.integers(1, 7))
    obstacles: list[Obstacle] = []
    while len(obstacles) < count:
        centre = path[int(rng.integers(len(path)))] + rng.uniform(-1, 1, 3) * NEAR_PATH_MM
        c = tuple(float(v) for v in centre.round(1))
        kind = int(rng.integers(3))
        name = f"{('sphere', 'box', 'cylinder')[kind]}{len(obstacles)}"
        if kind == 0:
            obs: Obstacle = Sphere(name, c, float(rng.uniform(150, 450)))
        elif kind == 1:
            obs = Box(name, c, tuple(float(v) for v in rng.uniform(200, 600, 3).round(1)))
        else:
            obs = Cylinder(name, c, float(rng.uniform(150, 400)), float(rng.uniform(300, 1200)))
        if _ends_clear((*obstacles, obs)):
            obstacles.append(obs)
    return Scene("random", seed, tuple(obstacles))


def wall_scene(seed: int) -> Scene:
    """A wall of four boxes around one door, across θ1's sweep (module docstring)."""
    rng = np.random.default_rng([14, 2, seed])
    for _ in range(TRIES):
        x0 = float(rng.uniform(-200, 200))
        y_in = float(rng.uniform(1200, 1800))
        width, height = rng.uniform(700, 1200, 2)
        y_door = float(rng.uniform(y_in, WALL_Y_OUT_MM - width))
        z_door = float(rng.uniform(-1200, 2000))
        boxes = _wall_boxes(
            x0, (y_in, WALL_Y_OUT_MM), (y_door, y_door + width), (z_door, z_door + height)
        )
        if _ends_clear(boxes):
            return Scene("wall", seed, boxes)
    raise RuntimeError(f"no wall with clear start and goal in {TRIES} tries (seed {seed})")


def _wall_boxes(
    x0: float,
    wall_y: tuple[float, float],
    door_y: tuple[float, float],
    door_z: tuple[float, float],
) -> tuple[Box, ...]:
    """The boxes of the wall x = x0 around the door (y and z ranges in mm)."""
    (y0, y1), (z0, z1) = wall_y, WALL_Z_MM
    (dy0, dy1), (dz0, dz1) = door_y, (max(door_z[0], z0), min(door_z[1], z1))
    spans = [
        ("wall_inner", (y0, dy0), (z0, z1)),
        ("wall_outer", (dy1, y1), (z0, z1)),
        ("wall_below", (dy0, dy1), (z0, dz0)),
        ("wall_above", (dy0, dy1), (dz1, z1)),
    ]
    out = []
    for name, (a, b), (c, d) in spans:
        if b - a > 1.0 and d - c > 1.0:
            centre = (x0, (a + b) / 2, (c + d) / 2)
            size = (WALL_THICKNESS_MM, b - a, d - c)
            out.append(
                Box(name, tuple(round(v, 1) for v in centre), tuple(round(v, 1) for v in size))
            )
    return tuple(out)


def _ends_clear(obstacles: tuple[Obstacle, ...]) -> bool:
    checker = CollisionChecker(Palletizer(), tuple(obstacles), MARGIN_MM)
    return bool(np.all(checker.clearance(np.array([START_DEG, GOAL_DEG])) >= 0))
