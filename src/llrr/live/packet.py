"""The UDP packet a robot controller sends to ``llrr live --udp``: one sample a packet (docs/live.md).

Two versions, little-endian.  **Version 1**, 96 bytes, the paper's three-joint robot::

    offset size type      field
    0      4    bytes     magic b"LLRR"
    4      2    uint16    version (1)
    6      2    uint16    flags: bit 0 = dq is measured (else the dq fields are ignored and llrr differentiates q)
    8      8    uint64    sequence number, +1 per sample
    16     8    float64   time [s] (the controller's clock, strictly increasing)
    24     24   float64x3 q: hip, knee, ankle [rad]
    48     24   float64x3 dq [rad/s]
    72     24   float64x3 tau_a: actuator torques [N m]

**Version 2**, ``32 + 24 n`` bytes, any robot of ``n`` joints (1 <= n <= :data:`MAX_JOINTS`), in the model's joint
order::

    offset      size  type       field
    0           4     bytes      magic b"LLRR"
    4           2     uint16     version (2)
    6           2     uint16     flags (as version 1)
    8           2     uint16     n: the number of joints
    10          6     bytes      reserved, zero
    16          8     uint64     sequence number
    24          8     float64    time [s]
    32          8n    float64xn  q [rad]
    32 + 8n     8n    float64xn  dq [rad/s]
    32 + 16n    8n    float64xn  tau_a [N m], or motor currents [A] when flags bit 1 is set

Version 2's flags: bit 0 = dq is measured (as version 1), bit 1 (:data:`FLAG_CURRENT`) = the last n fields are
motor currents [A], not joint torques: what a current-driven robot (its description's ``actuation = "current"``)
sends; the session converts them once through the robot's drive gains [N m/A].  A packet whose kind is not the
robot's (currents to a torque-driven robot, torques to a current-driven one) is dropped (``actuation``).  Version 1
has no bit 1 (the paper's robot is torque-driven): a version-1 packet with it is refused (``flags``).  Without bit 1
a version-2 packet is byte for byte what it was before the flag existed.

This module only encodes and decodes; :class:`llrr.live.session.Session` validates the joint count (the session's
model's), order and ranges.
"""

from __future__ import annotations

import math
import struct

__all__ = ["MAGIC", "VERSION", "VERSION_N", "FLAG_DQ", "FLAG_CURRENT", "PACKET", "PACKET_SIZE", "HEADER_N",
           "MAX_JOINTS", "V1_JOINTS", "encode", "encode_n", "packet_size", "decode", "decode_packet", "PacketError"]

MAGIC = b"LLRR"
VERSION = 1
#: the version that carries its joint count
VERSION_N = 2
FLAG_DQ = 1
#: version 2 only: the torque fields hold motor currents [A] (a current-driven robot's packet)
FLAG_CURRENT = 2
#: the joints of a version-1 packet (the format defines them: hip, knee, ankle)
V1_JOINTS = 3
PACKET = struct.Struct("<4sHHQd9d")
PACKET_SIZE = PACKET.size  # 96
_HEADER = struct.Struct("<4sHH")
#: version 2's header: magic, version, flags, n, reserved (6 bytes), sequence, time
HEADER_N = struct.Struct("<4sHHH6sQd")  # 32 bytes
#: the most joints of a version-2 packet: 32 + 24 * 60 = 1472 bytes, one datagram in a 1500-byte Ethernet frame
MAX_JOINTS = 60
_RESERVED = bytes(6)
_BODY = {}  # n -> struct of the 3n doubles


class PacketError(ValueError):
    """A datagram that is not a valid sample; ``reason`` is the counter it is counted under."""

    def __init__(self, reason: str, detail: str = ""):
        super().__init__(f"{reason}: {detail}" if detail else reason)
        self.reason = reason


def packet_size(n: int) -> int:
    """Bytes of a version-2 packet of ``n`` joints."""
    return HEADER_N.size + 24 * int(n)


def _body(n: int) -> struct.Struct:
    s = _BODY.get(n)
    if s is None:
        s = _BODY[n] = struct.Struct(f"<{3 * n}d")
    return s


def encode(seq: int, t: float, q, tau_a, dq=None) -> bytes:
    """One sample of the three-joint robot as a version-1 packet (what a controller sends;
    ``examples/udp_client.py``)."""
    flags = 0 if dq is None else FLAG_DQ
    d = (0.0, 0.0, 0.0) if dq is None else dq
    return PACKET.pack(MAGIC, VERSION, flags, int(seq), float(t), float(q[0]), float(q[1]), float(q[2]),
                       float(d[0]), float(d[1]), float(d[2]), float(tau_a[0]), float(tau_a[1]), float(tau_a[2]))


def encode_n(seq: int, t: float, q, tau_a, dq=None, current: bool = False) -> bytes:
    """One sample of ``n = len(q)`` joints as a version-2 packet (``dq`` None: not measured, sent as zeros);
    ``current``: ``tau_a`` holds motor currents [A] (flags bit 1, a current-driven robot's packet)."""
    n = len(q)
    if not 1 <= n <= MAX_JOINTS:
        raise ValueError(f"q has {n} joints: a version-2 packet carries 1 to {MAX_JOINTS}")
    if len(tau_a) != n or (dq is not None and len(dq) != n):
        raise ValueError(f"q has {n} joints, tau_a {len(tau_a)}" + ("" if dq is None else f", dq {len(dq)}")
                         + ": one value per joint")
    flags = (0 if dq is None else FLAG_DQ) | (FLAG_CURRENT if current else 0)
    d = [0.0] * n if dq is None else dq
    return (HEADER_N.pack(MAGIC, VERSION_N, flags, n, _RESERVED, int(seq), float(t))
            + _body(n).pack(*map(float, q), *map(float, d), *map(float, tau_a)))


def decode(data: bytes):
    """``(seq, has_dq, values)`` of a torque packet (:func:`decode_packet`; a packet of motor currents is refused
    with reason ``flags``: its values are not torques)."""
    seq, has_dq, current, values = decode_packet(data)
    if current:
        raise PacketError("flags", "bit 1: motor currents, not torques (decode_packet)")
    return seq, has_dq, values


def decode_packet(data: bytes):
    """``(seq, has_dq, current, values)``: ``values`` = (t, q1..n, dq1..n, tau_a1..n) as floats, ``n = (len(values)
    - 1) // 3`` (3 for version 1, the packet's joint count for version 2); ``current``: the last n values are motor
    currents [A] (version 2's flags bit 1), else torques [N m].

    Raises :class:`PacketError` with reason ``size``, ``magic``, ``version``, ``flags``, ``reserved``, ``wrong joint
    count`` (a version-2 count outside 1..MAX_JOINTS) or ``non-finite``.
    """
    size = len(data)
    if size != PACKET_SIZE and (size < packet_size(1) or (size - HEADER_N.size) % 24):  # the size of neither version
        raise PacketError("size", f"{size} bytes, expected {PACKET_SIZE} (version 1) or 32 + 24 n (version 2, n "
                                  "joints)")
    magic, version, flags = _HEADER.unpack_from(data)
    if magic != MAGIC:
        raise PacketError("magic", repr(magic))
    if version == VERSION:
        if size != PACKET_SIZE:
            raise PacketError("size", f"{size} bytes, expected {PACKET_SIZE} (version 1)")
        magic, version, flags, seq, *values = PACKET.unpack(data)
        n = V1_JOINTS
    elif version == VERSION_N:
        if size < HEADER_N.size:
            raise PacketError("size", f"{size} bytes, shorter than a version-2 packet ({packet_size(1)})")
        magic, version, flags, n, reserved, seq, t = HEADER_N.unpack_from(data)
        if not 1 <= n <= MAX_JOINTS:
            raise PacketError("wrong joint count", f"n = {n} in the version-2 header, expected 1 to {MAX_JOINTS}")
        if size != packet_size(n):
            raise PacketError("size", f"{size} bytes, expected {packet_size(n)} (version 2, n = {n} joints)")
        if reserved != _RESERVED:
            raise PacketError("reserved", f"bytes 10-15 = {reserved.hex()}, expected zero")
        values = [t, *_body(n).unpack_from(data, HEADER_N.size)]
    else:
        raise PacketError("version", str(version))
    if flags & ~(FLAG_DQ | (FLAG_CURRENT if version == VERSION_N else 0)):
        raise PacketError("flags", hex(flags))
    has_dq = bool(flags & FLAG_DQ)
    current = bool(flags & FLAG_CURRENT)
    fin = math.isfinite
    if n == V1_JOINTS:  # the common case, unrolled
        if not (fin(values[0]) and fin(values[1]) and fin(values[2]) and fin(values[3]) and fin(values[7])
                and fin(values[8]) and fin(values[9])):
            raise PacketError("non-finite", "NaN or inf in time, q or tau_a")
        if has_dq and not (fin(values[4]) and fin(values[5]) and fin(values[6])):
            raise PacketError("non-finite", "NaN or inf in dq")
        return seq, has_dq, current, values
    if not (fin(values[0]) and all(map(fin, values[1:1 + n])) and all(map(fin, values[1 + 2 * n:]))):
        raise PacketError("non-finite", "NaN or inf in time, q or tau_a")
    if has_dq and not all(map(fin, values[1 + n:1 + 2 * n])):
        raise PacketError("non-finite", "NaN or inf in dq")
    return seq, has_dq, current, values
