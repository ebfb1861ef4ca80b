"""Drivers for the palletizer's joints: one interface, a simulated and a Modbus implementation.

This package imports nothing from ``twin`` or ``planner``; pybullet and pymodbus are imported
only by the implementation that needs them, chosen with ``drivers.make(kind, ...)``.
"""

from drivers.base import (
    CommandRejected,
    ConfigurationError,
    DriveAlarm,
    Driver,
    DriverError,
    FollowingErrorExceeded,
    JointCommand,
    JointLimits,
    JointState,
    Lifecycle,
    LifecycleError,
    LinkLost,
    NotArmed,
    make,
    session,
)

__all__ = [
    "CommandRejected",
    "ConfigurationError",
    "DriveAlarm",
    "Driver",
    "DriverError",
    "FollowingErrorExceeded",
    "JointCommand",
    "JointLimits",
    "JointState",
    "Lifecycle",
    "LifecycleError",
    "LinkLost",
    "NotArmed",
    "make",
    "session",
]
