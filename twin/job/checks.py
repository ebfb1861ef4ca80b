"""The collision checks of a motion: the arm against everything, the carried box against all
but what it rests on (the conveyor while it is lifted, the layer below while it is set down)."""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from planner.collision import CollisionChecker
from planner.kinematics import Palletizer
from planner.obstacles import Obstacle
from twin.job.spec import Job


@dataclass
class Checkers:
    """The two collision checks of a motion: the arm, and the carried box (if any)."""

    arm: CollisionChecker
    carried: CollisionChecker | None

    @classmethod
    def build(
        cls, job: Job, obstacles: tuple[Obstacle, ...], carrying: bool, rest_on: tuple[str, ...]
    ) -> Checkers:
        arm = CollisionChecker(job.robot, obstacles, job.margin_mm)
        if not carrying:
            return cls(arm, None)
        others = tuple(o for o in obstacles if o.name not in rest_on)
        return cls(arm, CollisionChecker(carrier(job), others, job.margin_mm))

    @property
    def obstacles(self) -> frozenset[Obstacle]:
        return frozenset(self.arm.obstacles)

    def beyond(self, seen: frozenset[Obstacle]) -> Checkers:
        """The same checks against only the obstacles not in ``seen`` (a motion already found
        clear of those is clear of all if it is clear of the rest: clearance is per pair)."""
        arm = replace(self.arm, obstacles=tuple(o for o in self.arm.obstacles if o not in seen))
        if self.carried is None:
            return Checkers(arm, None)
        rest = tuple(o for o in self.carried.obstacles if o not in seen)
        return Checkers(arm, replace(self.carried, obstacles=rest))

    def clearance(self, q_deg: np.ndarray) -> np.ndarray:
        c = self.arm.clearance(q_deg)
        return c if self.carried is None else np.minimum(c, self.carried.clearance(q_deg))

    def moves_clear(self, path_deg: np.ndarray) -> bool:
        a, b = path_deg[:-1], path_deg[1:]
        ok = self.arm.move_is_clear(a, b)
        if self.carried is not None:
            ok &= self.carried.move_is_clear(a, b)
        return bool(np.all(ok)) and bool(np.all(self.clearance(path_deg) >= 0))

    def blocker(self, path_deg: np.ndarray) -> tuple[str, str] | None:
        bad = path_deg[self.clearance(path_deg) < 0]
        for checker in (self.arm, self.carried):
            if checker is not None and len(bad) and np.any(checker.clearance(bad) < 0):
                return checker.blocker(bad[checker.clearance(bad) < 0])
        return None


def carrier(job: Job) -> Palletizer:
    """The robot description while it carries the job's box."""
    return replace(job.robot, payload=job.payload)
