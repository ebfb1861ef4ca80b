"""A conformance check for drivers, after Gymnasium's environment checker.

``check_driver(factory)`` builds fresh drivers with ``factory()`` and walks each through the
interface's rules (drivers/base.py), raising ``NonConformant`` naming the first rule broken:

- lifecycle: UNCONFIGURED → configure → INACTIVE → activate → ACTIVE → deactivate → INACTIVE
  → cleanup → UNCONFIGURED, and again after cleanup; a call in the wrong state raises
  ``LifecycleError`` (read before configure; write before activate or after deactivate;
  configure or activate twice); cleanup twice is fine;
- reading: ``read`` returns a ``JointState`` whose positions are finite, of shape
  (joints,), inside the limits (``limit_tol_rad``);
- writing: a command outside the limits, of the wrong shape or not finite raises
  ``CommandRejected`` and the arm holds; a ramp of small steps ending in a hold converges to
  within ``hold_tol_rad``.

Time: ``realtime=False`` hands the driver simulated time (k · period_s, no waiting);
``realtime=True`` uses the monotonic clock and sleeps one period per cycle (real drives,
emulators). Returns the names of the rules checked.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from drivers.base import (
    CommandRejected,
    Driver,
    JointCommand,
    JointState,
    Lifecycle,
    LifecycleError,
)


class NonConformant(AssertionError):
    """A driver broke a rule of the interface; the message names the rule and what happened."""


@dataclass
class _Clock:
    period_s: float
    realtime: bool
    _t_s: float = 0.0
    _t0: float = field(default_factory=time.monotonic)

    def now_s(self) -> float:
        return time.monotonic() - self._t0 if self.realtime else self._t_s

    def tick(self) -> None:
        if self.realtime:
            time.sleep(self.period_s)
        else:
            self._t_s += self.period_s


def _expect(ok: bool, rule: str, detail: str = "") -> None:
    if not ok:
        raise NonConformant(f"{rule}{': ' + detail if detail else ''}")


def _raises(call: Callable[[], object], error: type[Exception], rule: str, driver: Driver) -> None:
    try:
        call()
    except error:
        return
    except Exception as exc:  # the wrong kind of error is the finding
        raise NonConformant(f"{rule}: raised {type(exc).__name__}: {exc}") from exc
    raise NonConformant(f"{rule}: nothing raised (driver {driver.state.value})")


def _state(driver: Driver, expected: Lifecycle, after: str) -> None:
    _expect(
        driver.state is expected,
        f"after {after} the state is {expected.value}",
        f"it is {driver.state.value}",
    )


def _position(driver: Driver, clock: _Clock, tol_rad: float) -> np.ndarray:
    state = driver.read(clock.now_s(), clock.period_s)
    _expect(isinstance(state, JointState), "read returns a JointState", repr(state))
    q = np.asarray(state.position_rad, dtype=float)
    n = len(driver.joint_names)
    _expect(q.shape == (n,), f"read gives {n} positions", f"shape {q.shape}")
    _expect(bool(np.all(np.isfinite(q))), "read gives finite positions", repr(q))
    lo, hi = driver.limits.lower_rad - tol_rad, driver.limits.upper_rad + tol_rad
    inside = bool(np.all((q >= lo) & (q <= hi)))
    _expect(inside, "read gives positions inside the limits", f"{np.degrees(q).round(3)}°")
    return q


def check_driver(
    factory: Callable[[], Driver],
    *,
    realtime: bool = False,
    period_s: float = 1.0 / 60.0,
    step_rad: float = math.radians(2.0),
    hold_s: float = 1.0,
    hold_tol_rad: float = math.radians(0.05),
    limit_tol_rad: float = math.radians(0.1),
) -> list[str]:
    """Check the lifecycle and read/write rules on drivers from ``factory`` (module docstring).

    ``step_rad`` is how far the convergence test moves each joint (towards the middle of its
    range, within the speed limits).
    """
    checked: list[str] = []
    clock = _Clock(period_s, realtime)
    driver = factory()
    try:
        _state(driver, Lifecycle.UNCONFIGURED, "construction")
        _raises(lambda: driver.read(0.0, period_s), LifecycleError, "read before configure", driver)
        _raises(driver.activate, LifecycleError, "activate before configure", driver)
        checked.append("unconfigured")

        driver.configure()
        _state(driver, Lifecycle.INACTIVE, "configure")
        here = _position(driver, clock, limit_tol_rad)
        hold = JointCommand(np.clip(here, driver.limits.lower_rad, driver.limits.upper_rad))
        _raises(driver.configure, LifecycleError, "configure twice", driver)
        _raises(
            lambda: driver.write(hold, clock.now_s(), period_s),
            LifecycleError,
            "write before activate",
            driver,
        )
        checked.append("inactive")

        driver.activate()
        _state(driver, Lifecycle.ACTIVE, "activate")
        _raises(driver.activate, LifecycleError, "activate twice", driver)
        _check_refusals(driver, clock, hold.position_rad, limit_tol_rad)
        checked.append("refusals")
        _check_convergence(driver, clock, step_rad, hold_s, hold_tol_rad, limit_tol_rad)
        checked.append("convergence")

        driver.deactivate()
        _state(driver, Lifecycle.INACTIVE, "deactivate")
        _position(driver, clock, limit_tol_rad)
        _raises(
            lambda: driver.write(hold, clock.now_s(), period_s),
            LifecycleError,
            "write after deactivate",
            driver,
        )
        checked.append("deactivated")

        driver.cleanup()
        _state(driver, Lifecycle.UNCONFIGURED, "cleanup")
        driver.cleanup()
        _state(driver, Lifecycle.UNCONFIGURED, "a second cleanup")
        _raises(lambda: driver.read(0.0, period_s), LifecycleError, "read after cleanup", driver)
        checked.append("cleanup")

        driver.configure()  # a cleaned-up driver can be configured again
        _state(driver, Lifecycle.INACTIVE, "configure after cleanup")
        _position(driver, clock, limit_tol_rad)
        checked.append("reconfigure")
    finally:
        driver.cleanup()
    return checked


def _check_refusals(driver: Driver, clock: _Clock, here: np.ndarray, tol: float) -> None:
    """Out of limits, wrong shape, NaN: CommandRejected, and the arm stays where it was."""
    beyond = here.copy()
    beyond[-1] = driver.limits.upper_rad[-1] + math.radians(5.0)
    below = here.copy()
    below[0] = driver.limits.lower_rad[0] - math.radians(5.0)
    for label, q in (
        ("a command above a joint's upper limit", beyond),
        ("a command below a joint's lower limit", below),
        ("a command of the wrong shape", here[:-1]),
        ("a command with NaN", np.full_like(here, np.nan)),
    ):
        command = JointCommand(q)
        _raises(
            lambda c=command: driver.write(c, clock.now_s(), clock.period_s),
            CommandRejected,
            f"{label} is refused",
            driver,
        )
    for _ in range(10):
        clock.tick()
    after = _position(driver, clock, tol)
    moved = float(np.max(np.abs(after - here)))
    _expect(
        moved < math.radians(0.1),
        "a refused command leaves the arm holding",
        f"moved {math.degrees(moved):.3f}°",
    )


def _check_convergence(
    driver: Driver, clock: _Clock, step_rad: float, hold_s: float, hold_tol: float, tol: float
) -> None:
    """A ramp to a point step_rad away (towards mid-range), then a hold, reaches it."""
    lo, hi = driver.limits.lower_rad, driver.limits.upper_rad
    start = _position(driver, clock, tol)
    target = start + np.where(start <= 0.5 * (lo + hi), step_rad, -step_rad)
    target = np.clip(target, lo, hi)
    speed = np.maximum(driver.limits.max_velocity_rad_s, 1e-6)
    cycles = max(20, math.ceil(float(np.max(np.abs(target - start) / speed)) * 2 / clock.period_s))
    for s in np.linspace(0.0, 1.0, cycles)[1:]:
        driver.read(clock.now_s(), clock.period_s)
        driver.write(JointCommand(start + s * (target - start)), clock.now_s(), clock.period_s)
        clock.tick()
    end = clock.now_s() + hold_s
    q = start
    while clock.now_s() < end:
        q = _position(driver, clock, tol)
        driver.write(JointCommand(target, np.zeros_like(target)), clock.now_s(), clock.period_s)
        clock.tick()
    q = _position(driver, clock, tol)
    error = float(np.max(np.abs(q - target)))
    _expect(
        error <= hold_tol,
        f"a held command converges within {math.degrees(hold_tol):g}°",
        f"{math.degrees(error):.4f}° off after {hold_s:g} s",
    )
