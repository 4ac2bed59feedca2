"""Send samples to ``llrr live --udp HOST:PORT``: the packet a robot controller sends, one per sample.

Copy ``PACKET`` and ``send_sample`` into the controller (standard library only; docs/live.md has the format).
As a script it plays a recording (CSV with the columns of docs/recordings.md) at its own rate:

    python examples/udp_client.py 127.0.0.1:9870 --recording squat.csv [--seconds 10]
"""

import argparse
import csv
import socket
import struct
import time

# little-endian: magic, version, flags (bit 0: dq measured), sequence number, time [s], q[3] [rad],
# dq[3] [rad/s], tau_a[3] [N m]; 96 bytes
PACKET = struct.Struct("<4sHHQd9d")
MAGIC, VERSION, FLAG_DQ = b"LLRR", 1, 1


def send_sample(sock, address, seq, t, q, tau_a, dq=None):
    """One sample. ``seq`` +1 per sample, ``t`` strictly increasing (the controller's clock); dq=None if the
    robot does not measure velocities (llrr then differentiates q)."""
    flags = FLAG_DQ if dq is not None else 0
    d = dq if dq is not None else (0.0, 0.0, 0.0)
    sock.sendto(PACKET.pack(MAGIC, VERSION, flags, seq, t, q[0], q[1], q[2], d[0], d[1], d[2],
                            tau_a[0], tau_a[1], tau_a[2]), address)


# version 2, any robot of n joints (1-60): magic, version 2, flags (bit 0: dq measured, bit 1: the last n fields are
# motor currents [A]), n, 6 reserved zero bytes, sequence number, time [s], then q[n] [rad], dq[n] [rad/s], tau_a[n]
# [N m] or currents[n] [A]; 32 + 24 n bytes
HEADER_N = struct.Struct("<4sHHH6sQd")
FLAG_CURRENT = 2


def send_sample_n(sock, address, seq, t, q, tau_a, dq=None, current=False):
    """One sample of a robot of ``n = len(q)`` joints (in the model's joint order), as a version-2 packet.
    ``current=True``: ``tau_a`` holds the motor currents [A] of a current-driven robot (its description's
    ``actuation = "current"``; llrr live converts them by its drive gains and drops torque packets for it)."""
    n = len(q)
    d = list(dq) if dq is not None else [0.0] * n
    flags = (FLAG_DQ if dq is not None else 0) | (FLAG_CURRENT if current else 0)
    sock.sendto(HEADER_N.pack(MAGIC, 2, flags, n, bytes(6), seq, t)
                + struct.pack(f"<{3 * n}d", *q, *d, *tau_a), address)


def read_csv(path):
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    has_dq = "dq1" in rows[0]
    for r in rows:
        yield (float(r["time"]), [float(r[f"q{i}"]) for i in (1, 2, 3)], [float(r[f"tau_a{i}"]) for i in (1, 2, 3)],
               [float(r[f"dq{i}"]) for i in (1, 2, 3)] if has_dq else None)


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("address", help="HOST:PORT of llrr live --udp")
    ap.add_argument("--recording", required=True, help="CSV recording to send")
    ap.add_argument("--seconds", type=float, default=None, help="stop after this much of the recording")
    a = ap.parse_args()
    host, _, port = a.address.rpartition(":")
    address = (host, int(port))
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    start = time.monotonic()
    t0 = None
    n = 0
    for seq, (t, q, tau, dq) in enumerate(read_csv(a.recording)):
        t0 = t if t0 is None else t0
        if a.seconds is not None and t - t0 > a.seconds:
            break
        wait = start + (t - t0) - time.monotonic()  # at the recording's rate, on this machine's clock
        if wait > 0:
            time.sleep(wait)
        send_sample(sock, address, seq, t, q, tau, dq)
        n += 1
    print(f"sent {n} samples to {a.address} in {time.monotonic() - start:.1f} s")


if __name__ == "__main__":
    main()
