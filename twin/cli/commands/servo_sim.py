"""``twin servo-sim``: emulate the three servo drives on Modbus TCP (loopback) or RTU (serial).

Prints ``servo-sim: ready ...`` (where it listens) on stdout once listening; on SIGINT/SIGTERM
it stops and prints ``servo-sim: N writes received`` on stderr. ``--status-file`` keeps a JSON
file with the counts and each axis's position in drive units (rewritten twice a second and at
exit); ``--trace`` writes the emulated arm's true joint angles at every request at exit. TCP
binds loopback only unless ``--allow-remote``. RTU is paced by the baud rate and the
character format unless ``--no-pace``; if its serial port dies (socat killed) it says so and
exits 5.
"""

from __future__ import annotations

import argparse
import ipaddress
import json
import math
import os
import signal
import sys
import threading
from pathlib import Path
from typing import TYPE_CHECKING, Any

from twin.errors import DriverFailure, InputError

if TYPE_CHECKING:
    from drivers.emulator import Emulator
    from drivers.profile import Binding

HELP = "emulate the three servo drives (Modbus TCP or RTU), with fault injection"
STATUS_PERIOD_S = 0.5
DEFAULT_START_DEG = "0,150,210"  # the paper's start, as in twin/scenarios/paper-free.toml


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--host", default="127.0.0.1", help="TCP address (default 127.0.0.1)")
    parser.add_argument(
        "--allow-remote",
        action="store_true",
        help="allow a --host that is not a loopback address (anyone on that network can "
        "then move the emulated drives)",
    )
    parser.add_argument("--port", type=int, default=5020, help="TCP port (default 5020; 0 = any)")
    parser.add_argument("--serial", metavar="DEVICE", help="serve Modbus RTU on this serial device")
    parser.add_argument("--baud", type=int, default=38400, help="RTU baud rate (default 38400)")
    parser.add_argument("--parity", choices=("N", "E", "O"), default="N", help="RTU parity")
    parser.add_argument("--stopbits", type=int, choices=(1, 2), default=1, help="RTU stop bits")
    parser.add_argument(
        "--no-pace",
        dest="pace",
        action="store_false",
        help="RTU: do not pace bytes by the baud rate (a pty has no byte times of its own)",
    )
    parser.add_argument(
        "--reply-delay-ms",
        type=float,
        help="the drive's shortest reply delay T0 at 38400 baud (default: the profile's 2.5)",
    )
    parser.add_argument("--profile", type=Path, help="drive profile TOML (default: built-in Fuji)")
    parser.add_argument(
        "--commissioning", type=Path, help="commissioning TOML (default: the emulator's)"
    )
    parser.add_argument(
        "--watchdog-s", type=float, default=0.0, help="PA2_95 time-over at start (0 = off)"
    )
    parser.add_argument(
        "--start-deg",
        metavar="Q1,Q2,Q3",
        default=DEFAULT_START_DEG,
        help="joint angles in degrees (commissioning scale) to start at; default "
        f"{DEFAULT_START_DEG}, where the built-in scenarios (paper-free, ...) start",
    )
    parser.add_argument("--status-file", type=Path, help="keep a JSON status file here")
    parser.add_argument(
        "--trace",
        type=Path,
        metavar="CSV",
        help="at exit, write the emulated arm's true joint angles (all axes at one instant, "
        "at every request) to this CSV: t_s,J1_deg,...",
    )
    parser.add_argument("--duration-s", type=float, help="stop by itself after this long")
    faults = parser.add_argument_group("fault injection")
    faults.add_argument("--fault-delay-ms", type=float, default=0.0, help="delay every reply")
    faults.add_argument(
        "--fault-drop-every", type=int, default=0, metavar="N", help="drop every Nth reply"
    )
    faults.add_argument(
        "--fault-exception",
        type=int,
        metavar="CODE",
        help="answer every request with this exception",
    )
    faults.add_argument(
        "--fault-after",
        type=int,
        default=0,
        metavar="N",
        help="delay/drop/exception start after N requests (default 0)",
    )
    faults.add_argument(
        "--fault-alarm-after-s",
        type=float,
        metavar="S",
        help="drive alarm S seconds after servo ON",
    )
    faults.add_argument(
        "--fault-following-error",
        type=int,
        metavar="STATION",
        help="this station's motor stalls (its following error grows)",
    )
    faults.add_argument(
        "--fault-station", type=int, default=1, help="station of --fault-alarm-after-s"
    )
    faults.add_argument(
        "--fault-disconnect-after", type=int, metavar="N", help="go dead after N requests"
    )


def _check_range(name: str, value: float | None, lo: float, hi: float) -> None:
    if value is not None and not lo <= value <= hi:
        raise InputError(f"--{name} {value} outside [{lo}, {hi}]")


def _build(args: argparse.Namespace) -> Emulator:
    from drivers.base import ConfigurationError
    from drivers.emulator import Emulator, Faults
    from drivers.profile import emulator_commissioning_path, load_binding

    _check_range("port", args.port, 0, 65535)
    _check_range("watchdog-s", args.watchdog_s, 0.0, 9.99)
    _check_range("fault-delay-ms", args.fault_delay_ms, 0.0, 10_000.0)
    _check_range("fault-drop-every", args.fault_drop_every, 0, 1_000_000)
    _check_range("fault-exception", args.fault_exception, 1, 127)
    _check_range("fault-after", args.fault_after, 0, 10**9)
    _check_range("fault-alarm-after-s", args.fault_alarm_after_s, 0.0, 1e6)
    _check_range("fault-disconnect-after", args.fault_disconnect_after, 0, 10**9)
    _check_range("reply-delay-ms", args.reply_delay_ms, 0.0, 1000.0)
    if not args.serial:
        _check_host(args.host, args.allow_remote)
    try:
        binding = load_binding(args.profile, args.commissioning or emulator_commissioning_path())
    except ConfigurationError as exc:
        raise InputError(str(exc)) from None
    if args.serial and args.baud not in binding.profile.baudrates:
        allowed = ", ".join(map(str, binding.profile.baudrates))
        raise InputError(f"--baud {args.baud}: the drive supports {allowed}")
    stations = sorted(a.station for a in binding.commissioning.axes)
    for flag, station in (
        ("fault-following-error", args.fault_following_error),
        ("fault-station", args.fault_station),
    ):
        if station is not None and station not in stations:
            raise InputError(f"--{flag} {station}: not an emulated station {stations}")
    initial_units = _initial_units(args.start_deg, binding)
    faults = Faults(
        delay_s=args.fault_delay_ms / 1000.0,
        drop_every=args.fault_drop_every,
        exception_code=args.fault_exception,
        after_requests=args.fault_after,
        alarm_after_s=args.fault_alarm_after_s,
        stall_station=args.fault_following_error,
        fault_station=args.fault_station,
        disconnect_after=args.fault_disconnect_after,
    )
    t0_min_s = None if args.reply_delay_ms is None else args.reply_delay_ms / 1000.0
    return Emulator(
        binding,
        faults,
        watchdog_s=args.watchdog_s,
        initial_units=initial_units,
        t0_min_s=t0_min_s,
        trace=args.trace is not None,
    )


def _check_host(host: str, allow_remote: bool) -> None:
    """Refuse an address that is not loopback unless ``--allow-remote`` says so."""
    try:
        loopback = host == "localhost" or ipaddress.ip_address(host).is_loopback
    except ValueError:
        raise InputError(f"--host {host!r}: not an IP address (or localhost)") from None
    if not loopback and not allow_remote:
        raise InputError(
            f"--host {host}: not a loopback address; anyone who reaches it could move the "
            "emulated drives: add --allow-remote to mean it"
        )


def _initial_units(text: str, binding: Binding) -> dict[int, int]:
    axes = binding.commissioning.axes
    try:
        angles = [float(v) for v in text.split(",")]
    except ValueError:
        angles = []
    if len(angles) != len(axes) or not all(math.isfinite(a) for a in angles):
        raise InputError(
            f"--start-deg {text!r}: give {len(axes)} comma-separated angles in degrees"
        )
    try:
        return {axis.station: axis.to_units(a) for axis, a in zip(axes, angles, strict=True)}
    except ValueError as exc:
        raise InputError(f"--start-deg: {exc}") from None


def _write_status(path: Path, status: dict[str, Any]) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(status, indent=2))
    os.replace(tmp, path)


def run(args: argparse.Namespace) -> int:
    from drivers.emulator import RtuServer, TcpServer

    emulator = _build(args)
    stop = threading.Event()
    try:
        if args.serial:
            server: TcpServer | RtuServer = RtuServer(
                emulator,
                args.serial,
                args.baud,
                args.parity,
                args.stopbits,
                pace=args.pace,
                on_failure=lambda _: stop.set(),
            )
            paced = "paced" if args.pace else "not paced"
            where = f"rtu {args.serial} {args.baud} baud {args.parity}/{args.stopbits} ({paced})"
        else:
            server = TcpServer(emulator, args.host, args.port)
            where = f"tcp {server.host}:{server.port}"
    except OSError as exc:
        target = args.serial or f"{args.host}:{args.port}"
        raise InputError(f"cannot open {target}: {exc.strerror or exc}") from None
    except Exception as exc:  # pyserial's SerialException is not an OSError
        raise InputError(f"cannot open {args.serial}: {_serial_cause(exc)}") from None

    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    server.start()
    stations = ",".join(str(s) for s in emulator.stations)
    print(f"servo-sim: ready {where} stations {stations}", flush=True)
    try:
        waited = 0.0
        while not stop.wait(STATUS_PERIOD_S):
            waited += STATUS_PERIOD_S
            if args.status_file:
                _write_status(args.status_file, emulator.status())
            if args.duration_s is not None and waited >= args.duration_s:
                break
    finally:
        server.stop()
        status = emulator.status()
        if args.status_file:
            _write_status(args.status_file, status)
        if args.trace:
            _write_trace(args.trace, emulator)
        print(f"servo-sim: {status['writes']} writes received", file=sys.stderr, flush=True)
    if server.failure is not None:
        raise DriverFailure(f"{server.failure}; stopped")
    return 0


def _write_trace(path: Path, emulator: Emulator) -> None:
    axes = emulator.binding.commissioning.axes
    lines = ["t_s," + ",".join(f"{a.name}_deg" for a in axes)]
    for t, units in emulator.trace or []:
        angles = (a.to_deg(u) for a, u in zip(axes, units, strict=True))
        lines.append(f"{t:.6f}," + ",".join(f"{q:.6f}" for q in angles))
    path.write_text("\n".join(lines) + "\n")


def _serial_cause(exc: Exception) -> str:
    """pyserial's message, with the cause a pty gives for a refused setting."""
    text = str(exc)
    if "Invalid argument" in text or "22" in text.split(":")[0]:
        return f"{text} (the device refused the baud rate, parity or stop bits: a pty may)"
    return text
