"""Closed pockets of free states: the start's or the goal's component, found in a growing box.

Every certified grid move (and every move a dense check passes) joins two free states that are
26-neighbours, so when the 26-connected free states holding the start (or the goal) all lie in
a box, touch its sides only where the grid ends, and hold no goal (start), there is no path
under any move check: the exact search's states proof, made on one component instead of on the
whole grid's map. The box starts at ``FIRST_SIDE`` states per joint around the end and doubles
along each side its component touches inside the grid; the collision map's values are asked
only for the box's states (``planner.lazymap``, a few large requests: one per growth), and a
side gives up once its box holds more than a budget of states. The start's and the goal's boxes
grow in turns, so the work is about twice the smaller pocket's box.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from scipy import ndimage

FIRST_SIDE = 16  # states per joint of the first box
OPEN_SIDES = 2  # a component that leaves its box on more sides is taken for open space


@dataclass
class Pocket:
    """A closed component of free states: which end it holds ("start" or "goal"), its states
    (grid indices, (S, 3)) and the colliding states around it (B, 3)."""

    end: str
    states: np.ndarray
    border: np.ndarray


class _Box:
    """The growing box around one end."""

    def __init__(self, shape: np.ndarray, seed: np.ndarray) -> None:
        self.shape, self.seed = shape, seed
        self.lo = np.clip(seed - FIRST_SIDE // 2, 0, np.maximum(shape - FIRST_SIDE, 0))
        self.hi = np.minimum(self.lo + FIRST_SIDE, shape)
        self.free = np.zeros((0, 0, 0), dtype=bool)
        self.sides = 0  # how many sides of the box the component touched inside the grid

    @property
    def states(self) -> int:
        return int(np.prod(self.hi - self.lo))

    def grow(self, free_in: Callable[[np.ndarray, np.ndarray], np.ndarray]) -> np.ndarray | None:
        """The seed's component in the box (bool, over the box) if it is closed, else None
        after doubling the box on the sides the component touches."""
        self.free = free_in(self.lo, self.hi)
        labels = ndimage.label(self.free, structure=np.ones((3, 3, 3)))[0]
        mine = labels == labels[tuple(self.seed - self.lo)]
        touch_lo = np.array([mine.take(0, axis=j).any() for j in range(3)]) & (self.lo > 0)
        touch_hi = np.array([mine.take(-1, axis=j).any() for j in range(3)])
        touch_hi &= self.hi < self.shape
        if not (touch_lo.any() or touch_hi.any()):
            return mine
        self.sides = int(touch_lo.sum() + touch_hi.sum())
        side = self.hi - self.lo
        self.lo = np.where(touch_lo, np.maximum(self.lo - side, 0), self.lo)
        self.hi = np.where(touch_hi, np.minimum(self.hi + side, self.shape), self.hi)
        return None


def closed_pocket(
    free_in: Callable[[np.ndarray, np.ndarray], np.ndarray],
    shape: tuple[int, int, int],
    start: np.ndarray,
    goal: np.ndarray,
    max_states: int,
) -> Pocket | None:
    """The closed free component of the start or of the goal that does not hold the other
    end, found in a box of at most ``max_states`` states; None if neither closes by then or
    the one that closes holds both (``free_in(lo, hi)``: whether each state of the box
    lo ≤ s < hi is free, as a bool array over the box)."""
    if not (free_in(start, start + 1).all() and free_in(goal, goal + 1).all()):
        return None  # a colliding end is answered before any search
    grid = np.array(shape)
    boxes = {"start": _Box(grid, np.asarray(start)), "goal": _Box(grid, np.asarray(goal))}
    others = {"start": np.asarray(goal), "goal": np.asarray(start)}
    while boxes:
        for end, box in list(boxes.items()):
            lo, hi = box.lo, box.hi
            mine = box.grow(free_in)
            if mine is None:
                if box.states > max_states or box.sides > OPEN_SIDES:
                    del boxes[end]
                continue
            other = others[end] - lo
            if np.all((other >= 0) & (other < hi - lo)) and mine[tuple(other)]:
                return None  # one closed component holds both ends
            around = ndimage.binary_dilation(mine, structure=np.ones((3, 3, 3))) & ~box.free
            return Pocket(end, np.argwhere(mine) + lo, np.argwhere(around) + lo)
    return None
