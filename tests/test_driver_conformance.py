"""Every registered driver kind passes ``drivers.conformance.check_driver``, and the kit fails
drivers that break a rule (so a passing check means something).

The sim driver runs PyBullet on simulated time, the modbus driver talks to a real
``twin servo-sim`` process on a free loopback port, the mock driver copies commands to state.
A new kind in ``drivers.base.DRIVER_KINDS`` without a factory here fails the suite.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterator
from pathlib import Path

import numpy as np
import pytest

import drivers
from drivers.base import DRIVER_KINDS, Driver, DriverError, JointCommand, Lifecycle
from drivers.conformance import NonConformant, check_driver
from drivers.mock import MockDriver
from drivers.profile import emulator_commissioning_path
from planner.kinematics import Palletizer
from twin.bench.bus import servo_sim
from twin.model.urdf import urdf_path
from twin.pipeline import joint_limits

ROBOT = Palletizer()
LIMITS = joint_limits(ROBOT)  # what twin run hands every driver
START_DEG = np.array([0.0, 150.0, 210.0])


@pytest.fixture(scope="module")
def modbus_port(tmp_path_factory: pytest.TempPathFactory) -> Iterator[int]:
    """One ``twin servo-sim`` process for the module, started without ``--start-deg``: it
    starts where the built-in scenarios do (START_DEG, checked below)."""
    with servo_sim(tmp_path_factory.mktemp("servo-sim")) as sim:
        yield sim.port
        sim.stop()


def factory(kind: str, request: pytest.FixtureRequest, **extra: object) -> Callable[[], Driver]:
    """A factory of fresh drivers of one kind, as ``twin run`` would build them."""
    common: dict[str, object] = {"joint_names": ROBOT.joint_names, "limits": LIMITS}
    if kind == "sim":
        common.update(urdf_path=urdf_path(), initial_position_rad=np.radians(START_DEG))
    elif kind == "mock":
        common.update(initial_position_rad=np.radians(START_DEG))
    elif kind == "modbus":
        port = request.getfixturevalue("modbus_port")
        common.update(
            commissioning=emulator_commissioning_path(), host="127.0.0.1", port=port, armed=True
        )
    else:
        pytest.fail(f"driver kind {kind!r} is registered but has no conformance factory here")
    common.update(extra)
    return lambda: drivers.make(kind, **common)


REALTIME = {"modbus"}  # drives behind a bus run on the wall clock


@pytest.mark.parametrize("kind", sorted(DRIVER_KINDS))
def test_the_first_read_is_where_the_arm_was_started(
    kind: str, request: pytest.FixtureRequest
) -> None:
    """Runs before the conformance walk moves the shared servo-sim's arm."""
    driver = factory(kind, request)()
    with drivers.session(driver, activate=False):
        q = driver.read(0.0, 1.0 / 60.0).position_rad
    np.testing.assert_allclose(np.degrees(q), START_DEG, atol=0.01)


@pytest.mark.parametrize("kind", sorted(DRIVER_KINDS))
def test_every_registered_driver_conforms(kind: str, request: pytest.FixtureRequest) -> None:
    checked = check_driver(
        factory(kind, request), realtime=kind in REALTIME, hold_tol_rad=math.radians(0.01)
    )
    assert checked == [
        "unconfigured",
        "inactive",
        "refusals",
        "convergence",
        "deactivated",
        "cleanup",
        "reconfigure",
    ]


@pytest.mark.parametrize("kind", ["sim", "modbus"])
def test_bad_configuration_raises_driver_error(
    kind: str, request: pytest.FixtureRequest, tmp_path: Path
) -> None:
    extra = {"urdf_path": tmp_path / "missing.urdf"} if kind == "sim" else {"port": 1}
    driver = factory(kind, request, **extra)()
    with pytest.raises(DriverError):
        driver.configure()
    assert driver.state is Lifecycle.UNCONFIGURED
    driver.cleanup()


class _AcceptsAnything(MockDriver):
    """Breaks the rule: writes a command outside the limits."""

    def check_command(self, command: JointCommand) -> None:
        return None


class _Sluggish(MockDriver):
    """Breaks the rule: never moves."""

    def _on_write(self, command: JointCommand, time_s: float, period_s: float) -> None:
        return None


class _StaysActive(MockDriver):
    """Breaks the rule: deactivate leaves the state ACTIVE."""

    def deactivate(self) -> None:
        return None


@pytest.mark.parametrize(
    ("cls", "rule"),
    [
        (_AcceptsAnything, "above a joint's upper limit is refused"),
        (_Sluggish, "a held command converges"),
        (_StaysActive, "after deactivate the state is inactive"),
    ],
)
def test_the_kit_names_the_rule_a_broken_driver_breaks(cls: type, rule: str) -> None:
    def make() -> Driver:
        return cls(joint_names=ROBOT.joint_names, limits=LIMITS)

    with pytest.raises(NonConformant, match=rule):
        check_driver(make)


def test_mock_driver_copies_commands_to_state() -> None:
    driver = drivers.make("mock", joint_names=ROBOT.joint_names, limits=LIMITS)
    target = np.radians([10.0, 100.0, 250.0])
    with drivers.session(driver):
        driver.write(JointCommand(target), 0.0, 0.01)
        state = driver.read(0.01, 0.01)
    np.testing.assert_array_equal(state.position_rad, target)
    assert state.following_error_rad is not None and not np.any(state.following_error_rad)
