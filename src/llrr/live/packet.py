"""The UDP packet a robot controller sends to ``llrr live --udp``: one sample a packet (docs/live.md).

Little-endian, 96 bytes::

    offset size type      field
    0      4    bytes     magic b"LLRR"
    4      2    uint16    version (1)
    6      2    uint16    flags: bit 0 = dq is measured (else the dq fields are ignored and llrr differentiates q)
    8      8    uint64    sequence number, +1 per sample
    16     8    float64   time [s] (the controller's clock, strictly increasing)
    24     24   float64x3 q: hip, knee, ankle [rad]
    48     24   float64x3 dq [rad/s]
    72     24   float64x3 tau_a: actuator torques [N m]

This module only encodes and decodes; :class:`llrr.live.session.Session` validates order and ranges.
"""

from __future__ import annotations

import math
import struct

__all__ = ["MAGIC", "VERSION", "FLAG_DQ", "PACKET", "PACKET_SIZE", "encode", "decode", "PacketError"]

MAGIC = b"LLRR"
VERSION = 1
FLAG_DQ = 1
PACKET = struct.Struct("<4sHHQd9d")
PACKET_SIZE = PACKET.size  # 96
_HEADER = struct.Struct("<4sHHQ")


class PacketError(ValueError):
    """A datagram that is not a valid sample; ``reason`` is the counter it is counted under."""

    def __init__(self, reason: str, detail: str = ""):
        super().__init__(f"{reason}: {detail}" if detail else reason)
        self.reason = reason


def encode(seq: int, t: float, q, tau_a, dq=None) -> bytes:
    """One sample as a packet (what a controller sends; ``examples/udp_client.py``)."""
    flags = 0 if dq is None else FLAG_DQ
    d = (0.0, 0.0, 0.0) if dq is None else dq
    return PACKET.pack(MAGIC, VERSION, flags, int(seq), float(t), float(q[0]), float(q[1]), float(q[2]),
                       float(d[0]), float(d[1]), float(d[2]), float(tau_a[0]), float(tau_a[1]), float(tau_a[2]))


def decode(data: bytes):
    """``(seq, has_dq, values)``: ``values`` = (t, q1..3, dq1..3, tau_a1..3) as floats.

    Raises :class:`PacketError` with reason ``size``, ``magic``, ``version``, ``flags`` or ``non-finite``.
    """
    if len(data) != PACKET_SIZE:
        raise PacketError("size", f"{len(data)} bytes, expected {PACKET_SIZE}")
    magic, version, flags, seq, *values = PACKET.unpack(data)
    if magic != MAGIC:
        raise PacketError("magic", repr(magic))
    if version != VERSION:
        raise PacketError("version", str(version))
    if flags & ~FLAG_DQ:
        raise PacketError("flags", hex(flags))
    has_dq = bool(flags & FLAG_DQ)
    fin = math.isfinite
    if not (fin(values[0]) and fin(values[1]) and fin(values[2]) and fin(values[3]) and fin(values[7])
            and fin(values[8]) and fin(values[9])):
        raise PacketError("non-finite", "NaN or inf in time, q or tau_a")
    if has_dq and not (fin(values[4]) and fin(values[5]) and fin(values[6])):
        raise PacketError("non-finite", "NaN or inf in dq")
    return seq, has_dq, values
