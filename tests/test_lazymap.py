"""The lazy collision map extended as a scene grows: the same decisions as a map built afresh."""

from __future__ import annotations

import numpy as np
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from planner.collision import CollisionChecker
from planner.grid import JointGrid
from planner.hmdp import Hierarchy
from planner.kinematics import Palletizer
from planner.lazymap import GrowingMaps, LazyMap
from planner.scenes import random_cell

ROBOT = Palletizer()
GRID = JointGrid.for_robot(ROBOT, 2.0)


def _blocks(rng: np.random.Generator, lazy: LazyMap, level: int, n: int) -> np.ndarray:
    return rng.integers(0, -(-lazy.shape // (1 << level)), (n, 3))


@settings(max_examples=8, deadline=None, derandomize=True)
@given(st.integers(0, 200), st.integers(1, 5))
def test_a_map_extended_obstacle_by_obstacle_decides_as_one_built_on_them_all(seed, first) -> None:
    """Decisions made on fewer obstacles, then extended one obstacle at a time (each step
    asked about states and blocks, as a job's picks ask), equal a fresh map's on the grown
    scene: blocked and free blocks at every level, and values that decide states and moves as
    the exact clearance does."""
    scene = random_cell(seed)
    assume(len(scene.obstacles) > first)
    pb = scene.problem(2.0)
    fresh_checker = CollisionChecker(ROBOT, pb.obstacles, pb.margin_mm)
    h = Hierarchy(pb, GRID, fresh_checker)
    rng = np.random.default_rng(seed)
    grown = LazyMap(GRID, CollisionChecker(ROBOT, pb.obstacles[:first], pb.margin_mm), *_geo(h))
    for k in range(first, len(pb.obstacles) + 1):
        grown.extend(CollisionChecker(ROBOT, pb.obstacles[:k], pb.margin_mm))
        grown.values(rng.integers(0, GRID.shape, (400, 3)))
        for level in range(1, h.top + 1):
            grown.classify(level, _blocks(rng, grown, level, 200))
    fresh = LazyMap(GRID, fresh_checker, *_geo(h))
    for level in range(1, h.top + 1):
        blocks = _blocks(rng, fresh, level, 400)
        for a, b in zip(grown.classify(level, blocks), fresh.classify(level, blocks), strict=True):
            assert np.array_equal(a, b)
    states = rng.integers(0, GRID.shape, (1500, 3))
    v, c, mb = grown.values(states), fresh_checker.clearance(GRID.to_deg(states)), h.move_bound_mm
    assert np.array_equal(v < 0, c < 0)
    near = (c >= 0) & (c < mb)
    np.testing.assert_allclose(v[near], c[near], rtol=0, atol=1e-9)
    assert np.all(v[c >= mb] >= mb)


def _geo(h: Hierarchy) -> tuple[float, int]:
    return h.move_bound_mm, h.top


def test_growing_maps_extend_while_the_scene_grows_and_start_afresh_when_it_shrinks() -> None:
    pb = random_cell(1).problem(2.0)  # six obstacles
    maps = GrowingMaps()
    h = Hierarchy(pb, GRID, CollisionChecker(ROBOT, pb.obstacles, pb.margin_mm))
    small = CollisionChecker(ROBOT, pb.obstacles[:1], pb.margin_mm)
    whole = CollisionChecker(ROBOT, pb.obstacles, pb.margin_mm)
    first = maps.map_for(GRID, small, *_geo(h))
    assert maps.map_for(GRID, whole, *_geo(h)) is first and first.checker is whole
    assert (maps.built, maps.extended) == (1, 1)
    again = maps.map_for(GRID, small, *_geo(h))  # an obstacle dropped: decided pairs would lie
    assert again is not first and (maps.built, maps.extended) == (2, 1)
    assert not again.covers(CollisionChecker(ROBOT, pb.obstacles, 80.0))  # another margin


def test_an_empty_scene_leaves_every_block_free_and_none_blocked() -> None:
    """With no obstacle there is no pair to decide, and every block of every level is free:
    a block's bounds start at +inf when it is first seen, whatever its memory held."""
    pb = random_cell(1).problem(2.0)
    h = Hierarchy(pb, GRID, CollisionChecker(ROBOT, pb.obstacles, pb.margin_mm))
    empty = LazyMap(GRID, CollisionChecker(ROBOT, (), pb.margin_mm), *_geo(h))
    rng = np.random.default_rng(0)
    for level in range(1, h.top + 1):
        blocked, free = empty.classify(level, _blocks(rng, empty, level, 300))
        assert not blocked.any() and free.all()
    assert np.all(empty.values(rng.integers(0, GRID.shape, (300, 3))) == np.inf)
