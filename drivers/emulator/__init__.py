"""A servo-drive emulator: three Fuji ALPHA5 Smart drives behind one Modbus RTU or TCP endpoint.

Split as pymodbus splits its layers: ``drive`` (the drive model and its faults: register map,
stations, watchdog, move data), ``areas`` (the immediate-value and positioning-data areas),
``framing`` (RTU: CRC, silence-delimited frames, character times; MBAP), and ``servers``
(TCP and RTU transports).
"""

from drivers.emulator.drive import STATUS_COUNTS, Emulator, Faults, Station
from drivers.emulator.framing import (
    bits_per_char,
    char_time_s,
    crc16,
    gap_s,
    mbap_frame,
    request_length,
    rtu_frame,
)
from drivers.emulator.servers import RtuServer, TcpServer

__all__ = [
    "STATUS_COUNTS",
    "Emulator",
    "Faults",
    "RtuServer",
    "Station",
    "TcpServer",
    "bits_per_char",
    "char_time_s",
    "crc16",
    "gap_s",
    "mbap_frame",
    "request_length",
    "rtu_frame",
]
