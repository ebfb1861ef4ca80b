"""``twin bench control``: the simulated arm's real-time factor and the run loop's cycle rate.

Three measurements, each of the real thing:

- **sim**: the PyBullet driver alone (read → write at 60 Hz, 240 Hz physics), and the whole
  run loop on it (twin mirror, clearance query, guard with collision check), as real-time
  factors (simulated seconds per wall second) in DIRECT mode.
- **modbus over TCP**: ``twin.execution.loop.execute`` with the Modbus driver against
  ``twin servo-sim``
  started as a separate process on loopback, paced as fast as it goes; cycles per second,
  cycle-time percentiles, and the emulator's request and write counts per cycle.
- **modbus over RTU**: the same through a ``socat`` pty pair at 38400 and 115200 baud, paced by
  ``twin servo-sim`` at 8N2 (11 bits a byte, as 8E1), beside the computed bus time of the
  driver's frames (``twin.bench.bus.bus_limit``: 11-bit characters, the drive's reply delay
  T1, the gap T2). The raw bus itself is ``twin bench bus``.
"""

from __future__ import annotations

import argparse
import json
import shutil
import statistics
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from planner.kinematics import Palletizer
from planner.obstacles import Sphere
from planner.trajectory import Trajectory, retime

HELP = "sim real-time factor and run-loop cycle rate with the modbus driver (TCP and RTU)"

START_DEG = np.array([0.0, 150.0, 210.0])
GOAL_DEG = np.array([120.0, 30.0, 330.0])
OBSTACLE = Sphere("sphere", (901.0, 631.0, 750.0), 200.0)
SIM_PERIOD_S = 1.0 / 60.0
FAST_PERIOD_S = 1e-4  # "as fast as it goes" for the wall-clock loop
BAUDS = (38400, 115200)


@dataclass
class CycleTimes:
    """A RunSink that keeps only each cycle's time stamp."""

    t_s: list[float] = field(default_factory=list)

    def plan(self, *args: object) -> None:
        return None

    def cycle(self, t_s: float, *args: object, **metrics: object) -> None:
        self.t_s.append(t_s)

    def event(self, *args: object, **fields: object) -> None:
        return None

    def close(self) -> None:
        return None


def trajectory(robot: Palletizer, goal_deg: np.ndarray = GOAL_DEG) -> Trajectory:
    path = np.vstack((START_DEG, goal_deg))
    return retime(
        path, np.radians(robot.max_velocity_deg_s), np.radians(robot.max_acceleration_deg_s2)
    )


def measure_sim(seconds: float) -> dict[str, Any]:
    """Real-time factors of the sim driver alone and of the whole loop on it (DIRECT)."""
    import drivers
    from twin.execution.loop import SimClock, execute
    from twin.execution.safety import ClearanceCheck, CommandGuard
    from twin.model.urdf import urdf_path
    from twin.model.world import World
    from twin.pipeline import joint_limits

    robot = Palletizer()

    def driver() -> drivers.Driver:
        return drivers.make(
            "sim",
            joint_names=robot.joint_names,
            limits=joint_limits(robot),
            urdf_path=urdf_path(),
            initial_position_rad=np.radians(START_DEG),
        )

    traj = trajectory(robot)
    d = driver()
    cycles = int(seconds / SIM_PERIOD_S)
    with drivers.session(d):
        wall0 = time.perf_counter()
        for k in range(cycles):
            t = k * SIM_PERIOD_S
            d.read(t, SIM_PERIOD_S)
            d.write(drivers.JointCommand(traj.sample(t + SIM_PERIOD_S)), t, SIM_PERIOD_S)
        driver_wall = time.perf_counter() - wall0
    with World(robot, [OBSTACLE], 50.0) as mirror, World(robot, [OBSTACLE], 50.0) as checker:
        guard = CommandGuard.for_robot(robot, ClearanceCheck(checker).violation, armed=True)
        result = execute(
            driver(), traj, mirror, guard, SimClock(SIM_PERIOD_S), robot.forward_deg(GOAL_DEG)
        )
    return {
        "physics_step_s": 1.0 / 240.0,
        "control_period_s": SIM_PERIOD_S,
        "driver_only_rtf": cycles * SIM_PERIOD_S / driver_wall,
        "driver_only_cycles": cycles,
        "run_loop_rtf": result.duration_s / result.wall_time_s,
        "run_loop_cycles": result.cycles,
        "run_loop_final_error_mm": result.final_error_mm,
    }


def loop_rate(commissioning: Path, move_deg: float, **link: Any) -> dict[str, Any]:
    """Run the full loop on the modbus driver as fast as it goes; figures from its cycles."""
    import drivers
    from twin.execution.loop import WallClock, execute
    from twin.execution.safety import ClearanceCheck, CommandGuard
    from twin.model.world import World
    from twin.pipeline import joint_limits

    robot = Palletizer()
    traj = trajectory(robot, START_DEG + np.array([move_deg, -move_deg, move_deg]))
    driver = drivers.make(
        "modbus",
        joint_names=robot.joint_names,
        limits=joint_limits(robot),
        commissioning=commissioning,
        armed=True,
        **link,
    )
    sink = CycleTimes()
    with World(robot, [OBSTACLE], 50.0) as mirror, World(robot, [OBSTACLE], 50.0) as checker:
        guard = CommandGuard.for_robot(robot, ClearanceCheck(checker).violation, armed=True)
        result = execute(
            driver,
            traj,
            mirror,
            guard,
            WallClock(FAST_PERIOD_S),
            robot.forward(traj.goal_rad),
            sink=sink,
        )
    dt_ms = np.diff(sink.t_s) * 1000.0
    return {
        "cycles": len(sink.t_s),
        "rate_hz": (len(sink.t_s) - 1) / (sink.t_s[-1] - sink.t_s[0]),
        "cycle_ms_median": statistics.median(dt_ms),
        "cycle_ms_p99": float(np.percentile(dt_ms, 99)),
        "final_error_mm": result.final_error_mm,
        "stopped": result.stopped,
    }


def with_counts(figures: dict[str, Any], status: dict[str, Any]) -> dict[str, Any]:
    """Add the stopped emulator's requests and writes per cycle (set-up included)."""
    cycles = max(figures["cycles"], 1)
    figures["requests_per_cycle"] = status["requests"] / cycles
    figures["writes_per_cycle"] = status["writes"] / cycles
    return figures


def measure_modbus(move_deg: float, rtu: bool) -> dict[str, Any]:
    from drivers.profile import emulator_commissioning_path, load_binding
    from twin.bench.bus import bus_limit, servo_sim, socat_pair

    commissioning = emulator_commissioning_path()
    binding = load_binding(None, commissioning)
    axes = len(binding.commissioning.axes)
    start = ",".join(f"{d:g}" for d in START_DEG)
    with tempfile.TemporaryDirectory(prefix="bench-control-") as tmp:
        folder = Path(tmp)
        out: dict[str, Any] = {}
        with servo_sim(folder, "--start-deg", start) as sim:
            tcp = loop_rate(commissioning, move_deg, host="127.0.0.1", port=sim.port)
            out["tcp"] = with_counts(tcp, sim.stop())
        if not rtu:
            return out
        if shutil.which("socat") is None:
            out["rtu"] = "skipped: socat not installed"
            return out
        out["rtu"] = {}
        for baud in BAUDS:
            with socat_pair(folder) as (server_dev, client_dev):
                args = ["--serial", server_dev, "--baud", str(baud), "--parity", "N"]
                with servo_sim(folder, *args, "--stopbits", "2", "--start-deg", start) as sim:
                    figures = loop_rate(
                        commissioning,
                        move_deg,
                        serial=client_dev,
                        baud=baud,
                        parity="N",
                        stopbits=2,
                    )
                    with_counts(figures, sim.stop())
            figures["bus_limit"] = bus_limit(binding.profile, baud, axes)
            out["rtu"][str(baud)] = figures
        return out


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--sim-seconds", type=float, default=20.0, help="simulated seconds")
    parser.add_argument("--move-deg", type=float, default=40.0, help="joint move per modbus run")
    parser.add_argument("--no-rtu", action="store_true", help="skip the RTU measurements")
    parser.add_argument("--json", type=Path, metavar="FILE", help="also write the figures here")


def run(args: argparse.Namespace) -> int:
    from twin.errors import InputError
    from twin.jsonable import to_jsonable

    if not 1.0 <= args.sim_seconds <= 600.0:
        raise InputError(f"--sim-seconds {args.sim_seconds} outside [1, 600]")
    if not 1.0 <= args.move_deg <= 120.0:
        raise InputError(f"--move-deg {args.move_deg} outside [1, 120]")
    figures = {
        "sim": measure_sim(args.sim_seconds),
        "modbus": measure_modbus(args.move_deg, rtu=not args.no_rtu),
    }
    text = json.dumps(to_jsonable(figures), indent=2)
    print(text)
    if args.json:
        args.json.write_text(text + "\n")
    return 0
