"""One conformance suite for every driver: sim (PyBullet) and modbus (``twin servo-sim`` process).

The rules come from the driver interface (drivers/base.py): write before activate raises;
after configure, read gives finite positions inside the limits; a held command converges; a
command outside the limits raises DriverError and leaves the arm holding; cleanup twice is fine.
The modbus driver talks to a real emulator process on a free loopback port.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
from conftest_modbus import servo_sim

import drivers
from drivers.base import (
    CommandRejected,
    Driver,
    DriverError,
    JointCommand,
    Lifecycle,
    LifecycleError,
)
from drivers.profile import emulator_commissioning_path
from planner.kinematics import Palletizer
from twin.model.urdf import urdf_path
from twin.pipeline import joint_limits

ROBOT = Palletizer()
LIMITS = joint_limits(ROBOT)  # what twin run hands every driver
START_DEG = np.array([0.0, 150.0, 210.0])
START_ARG = "0,150,210"
PERIOD_S = 1.0 / 60.0


@dataclass
class Rig:
    """A driver under test and the time base it runs on (simulated or wall clock)."""

    make: Callable[..., Driver]
    now_s: Callable[[], float]
    wait: Callable[[], None]
    hold_tol_rad: float


@pytest.fixture(scope="module")
def modbus_server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[int]:
    """One ``twin servo-sim`` process for the module, its arm powered up at START_DEG."""
    directory = tmp_path_factory.mktemp("servo-sim")
    with servo_sim(directory, "--start-deg", START_ARG) as sim:
        yield sim.port
        sim.stop()


def sim_rig() -> Rig:
    clock = {"t": 0.0}

    def make(**extra: object) -> Driver:
        clock["t"] = 0.0
        params = {"urdf_path": urdf_path(), "initial_position_rad": np.radians(START_DEG)}
        params.update(extra)
        return drivers.make(
            "sim", joint_names=ROBOT.joint_names, limits=joint_limits(ROBOT), **params
        )

    def wait() -> None:
        clock["t"] += PERIOD_S

    return Rig(make, lambda: clock["t"], wait, np.radians(0.01))


def modbus_rig(port: int) -> Rig:
    t0 = time.monotonic()

    def make(**extra: object) -> Driver:
        params = {"commissioning": emulator_commissioning_path(), "host": "127.0.0.1", "port": port}
        params.update(extra)
        return drivers.make(
            "modbus",
            joint_names=ROBOT.joint_names,
            limits=joint_limits(ROBOT),
            armed=True,
            **params,
        )

    return Rig(make, lambda: time.monotonic() - t0, lambda: time.sleep(PERIOD_S), np.radians(0.01))


@pytest.fixture(params=["sim", "modbus"])
def rig(request: pytest.FixtureRequest) -> Rig:
    if request.param == "sim":
        return sim_rig()
    return modbus_rig(request.getfixturevalue("modbus_server"))


def hold(rig: Rig, driver: Driver, target_rad: np.ndarray, seconds: float) -> np.ndarray:
    """Stream one command for a while; returns the last measured position."""
    end = rig.now_s() + seconds
    q = driver.read(rig.now_s(), PERIOD_S).position_rad
    while rig.now_s() < end:
        t = rig.now_s()
        q = driver.read(t, PERIOD_S).position_rad
        driver.write(JointCommand(target_rad, np.zeros(3)), t, PERIOD_S)
        rig.wait()
    return np.asarray(q)


def test_write_before_activate_raises(rig: Rig) -> None:
    driver = rig.make()
    command = JointCommand(np.radians(START_DEG))
    with pytest.raises(LifecycleError):
        driver.write(command, 0.0, PERIOD_S)
    try:
        driver.configure()
        with pytest.raises(LifecycleError):
            driver.write(command, rig.now_s(), PERIOD_S)
    finally:
        driver.cleanup()


def test_read_after_configure_is_finite_and_within_limits(rig: Rig) -> None:
    driver = rig.make()
    with pytest.raises(LifecycleError):
        driver.read(0.0, PERIOD_S)
    with drivers.session(driver, activate=False):
        state = driver.read(rig.now_s(), PERIOD_S)
        q = np.asarray(state.position_rad)
        assert q.shape == (3,) and np.all(np.isfinite(q))
        assert np.all(q >= ROBOT.lower_rad - 1e-6) and np.all(q <= ROBOT.upper_rad + 1e-6)
        np.testing.assert_allclose(np.degrees(q), START_DEG, atol=0.01)


def test_held_command_converges(rig: Rig) -> None:
    driver = rig.make()
    target = np.radians(START_DEG + np.array([2.0, -2.0, 2.0]))
    with drivers.session(driver):
        start = driver.read(rig.now_s(), PERIOD_S).position_rad
        path = [start + s * (target - start) for s in np.linspace(0.0, 1.0, 20)[1:]]
        for q_cmd in path:  # a ramp, within every speed limit, then hold
            t = rig.now_s()
            driver.read(t, PERIOD_S)
            driver.write(JointCommand(q_cmd), t, PERIOD_S)
            rig.wait()
        q = hold(rig, driver, target, 1.0)
    assert np.max(np.abs(q - target)) < rig.hold_tol_rad
    assert driver.state is Lifecycle.UNCONFIGURED


def test_command_outside_limits_raises_and_the_arm_holds(rig: Rig) -> None:
    driver = rig.make()
    with drivers.session(driver):
        here = driver.read(rig.now_s(), PERIOD_S).position_rad
        bad = np.asarray(here).copy()
        bad[1] = ROBOT.upper_rad[1] + np.radians(5.0)
        with pytest.raises(DriverError) as info:
            driver.write(JointCommand(bad), rig.now_s(), PERIOD_S)
        assert isinstance(info.value, CommandRejected)
        for _ in range(10):
            rig.wait()
        after = driver.read(rig.now_s(), PERIOD_S).position_rad
        assert np.max(np.abs(np.asarray(after) - here)) < np.radians(0.05)
        driver.deactivate()
        assert driver.state is Lifecycle.INACTIVE


def test_cleanup_twice_is_fine(rig: Rig) -> None:
    driver = rig.make()
    driver.cleanup()
    driver.configure()
    driver.activate()
    driver.cleanup()
    driver.cleanup()
    assert driver.state is Lifecycle.UNCONFIGURED
    with pytest.raises(LifecycleError):
        driver.read(0.0, PERIOD_S)


def test_bad_configuration_raises_driver_error(rig: Rig, tmp_path: Path) -> None:
    extra = (
        {"urdf_path": tmp_path / "missing.urdf"}
        if rig.make().kind == "sim"
        else {"port": 1}  # nothing listens there
    )
    driver = rig.make(**extra)
    with pytest.raises(DriverError):
        driver.configure()
    assert driver.state is Lifecycle.UNCONFIGURED
    driver.cleanup()
