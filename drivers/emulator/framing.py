"""Modbus framing for the emulator, as on the drive's wire: RTU (CRC-16, silence-delimited
frames, character times) and MBAP (Modbus TCP's header, the emulator's convenience).

An RTU frame ends with 3.5 character times of silence; nothing else delimits it, so two frames
sent back to back without that gap arrive as one bad frame (its CRC fails) and get no reply.
A character is 1 start bit, 8 data bits, an optional parity bit and 1 or 2 stop bits: 11 bits
for 8E1 or 8N2, 10 for 8N1.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass

MAX_RTU_FRAME_BYTES = 200  # the drive's longest message (fact sheet §1, [A7])
MBAP_PROTOCOL_ID = 0
MAX_MBAP_LENGTH = 260  # unit id + PDU: 1 + 253 bytes would do; more is refused
MBAP_HEADER = struct.Struct(">HHHB")
GAP_CHARACTERS = 3.5


def crc16(data: bytes) -> int:
    """CRC-16/Modbus (polynomial A001h reflected, initial FFFFh); sent low byte first."""
    crc = 0xFFFF
    for byte in data:
        crc ^= byte
        for _ in range(8):
            crc = (crc >> 1) ^ 0xA001 if crc & 1 else crc >> 1
    return crc


def rtu_frame(station: int, pdu: bytes) -> bytes:
    """Station + PDU + CRC (low byte first)."""
    body = bytes([station]) + pdu
    return body + struct.pack("<H", crc16(body))


def bits_per_char(parity: str = "N", stopbits: int = 1) -> int:
    """Start + 8 data + parity (E/O) + stop bits."""
    return 1 + 8 + (parity != "N") + stopbits


def char_time_s(baud: int, bits: int = 11) -> float:
    return bits / baud


def gap_s(baud: int, bits: int = 11) -> float:
    """The silence that ends an RTU frame: 3.5 character times."""
    return GAP_CHARACTERS * char_time_s(baud, bits)


def request_length(buf: bytes) -> int | None:
    """Length of the RTU request frame at the start of ``buf``, or None if not yet known.

    The emulator delimits frames by silence, not by this; it is for clients and tests that
    read one frame of a known function code."""
    if len(buf) < 2:
        return None
    fc = buf[1]
    if fc in (0x01, 0x02, 0x03, 0x04, 0x05, 0x06, 0x08):
        return 8
    if fc in (0x0F, 0x10):
        return 9 + buf[6] if len(buf) >= 7 else None
    if fc == 0x17:
        return 13 + buf[10] if len(buf) >= 11 else None
    return None


@dataclass(frozen=True)
class RtuRequest:
    """A received RTU frame that passed the checks: the station and the PDU."""

    station: int
    pdu: bytes


def parse_rtu(frame: bytes) -> RtuRequest | str:
    """A silence-delimited frame to its station and PDU, or the reason it is dropped."""
    if len(frame) > MAX_RTU_FRAME_BYTES:
        return "too_long"
    if not _valid(frame):
        return "crc_errors"
    return RtuRequest(frame[0], frame[1:-2])


def _valid(frame: bytes) -> bool:
    return len(frame) >= 4 and crc16(frame[:-2]) == struct.unpack("<H", frame[-2:])[0]


def split_coalesced(buf: bytes, unseen: bool = False) -> list[bytes]:
    """``[buf]`` (one frame, good or bad), unless ``buf`` fails its CRC and is an exact run of
    valid frames that a pty may have joined: after a broadcast (the master waits only T3
    before its next frame), or, with ``unseen``, bytes that queued while the emulator could
    not watch the line (it was busy with a slow reply). Then those frames."""
    if _valid(buf) or not buf or not (unseen or buf[0] == 0):
        return [buf]
    frames, rest = [], buf
    while rest:
        n = request_length(rest)
        if n is None or n > len(rest) or not _valid(rest[:n]):
            return [buf]
        frames.append(rest[:n])
        rest = rest[n:]
    return frames


@dataclass(frozen=True)
class MbapHeader:
    transaction_id: int
    protocol_id: int
    length: int
    unit: int

    def problem(self) -> str | None:
        """Why the frame is refused (the connection is then closed), or None."""
        if self.protocol_id != MBAP_PROTOCOL_ID:
            return f"protocol id {self.protocol_id} is not 0 (Modbus)"
        if not 2 <= self.length <= MAX_MBAP_LENGTH:
            return f"length {self.length} outside [2, {MAX_MBAP_LENGTH}]"
        return None


def parse_mbap(header: bytes) -> MbapHeader:
    return MbapHeader(*MBAP_HEADER.unpack(header))


def mbap_frame(transaction_id: int, unit: int, pdu: bytes) -> bytes:
    return MBAP_HEADER.pack(transaction_id, MBAP_PROTOCOL_ID, len(pdu) + 1, unit) + pdu
