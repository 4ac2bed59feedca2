"""Benchmark of ``llrr live --udp``: N minutes of a simulated squat sent at 1 kHz over UDP (loopback) to a
running server with one WebSocket client (the page) attached.

Reports the valid packets that were not logged (dropped anywhere: socket, server), the server's CPU use in
% of one core while it is fed, and the largest difference between the logged estimates and the offline
``llrr estimate`` path (``llrr.workflows.estimate_recording``) of the logged samples.

    python benchmarks/live_udp.py [--minutes 10] [--method NDO] [--packet-version 1|2] [--json]

``--packet-version 2`` sends the same samples as version-2 packets (the header carries the joint count, 3 here;
docs/live.md): the server's path of any robot.
"""

import argparse
import asyncio
import json
import signal
import socket
import sys
import tempfile
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "src"))
sys.path.insert(0, str(ROOT / "tests"))

import numpy as np  # noqa: E402


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--minutes", type=float, default=10.0)
    ap.add_argument("--method", default="NDO")
    ap.add_argument("--packet-version", type=int, choices=(1, 2), default=1,
                    help="1: the 96-byte packet of the paper's robot; 2: the packet that carries its joint count")
    ap.add_argument("--json", action="store_true", help="print one JSON object only")
    a = ap.parse_args()

    import psutil

    from live_helpers import LiveServer
    from llrr.live import packet
    from llrr.live.log import read_session
    from llrr.simulation import load_scenario, simulate
    from llrr.workflows import estimate_recording

    def say(*x):
        if not a.json:
            print(*x, flush=True)

    n = int(round(a.minutes * 60 * 1000))
    rec = simulate(load_scenario("squat").model_copy(update={"duration_s": n / 1000.0}))
    n = rec.n_samples
    say(f"simulated {n} samples ({n / 1000:.0f} s)")
    enc = packet.encode if a.packet_version == 1 else packet.encode_n
    packets = [enc(k, rec.time[k], rec.q[k], rec.tau_a[k], rec.dq[k]) for k in range(n)]
    work = Path(tempfile.mkdtemp(prefix="llrr-live-bench-"))
    log = work / "bench.csv"
    srv = LiveServer(["--udp", "127.0.0.1:0", "--method", a.method, "--height", "1.75", "--mass", "70",
                      "--log", log], cwd=work)
    proc = psutil.Process(srv.proc.pid)
    ws_url = srv.base.replace("http://", "ws://") + "/ws"
    stop = threading.Event()
    got = {"messages": 0, "last": None}

    def page():  # one client, as the page would be
        import websockets

        async def run():
            async with websockets.connect(ws_url, max_size=None) as ws:
                while not stop.is_set():
                    try:
                        m = await asyncio.wait_for(ws.recv(), timeout=1.0)
                    except asyncio.TimeoutError:
                        continue
                    got["messages"] += 1
                    got["last"] = json.loads(m)

        asyncio.run(run())

    th = threading.Thread(target=page, daemon=True)
    th.start()
    time.sleep(1.0)
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    addr = srv.udp_addr
    c0 = proc.cpu_times()
    w0 = time.monotonic()
    start = time.monotonic()
    late = 0.0
    for k in range(n):
        wait = start + 1e-3 * k - time.monotonic()
        if wait > 0:
            time.sleep(wait)
        else:
            late = max(late, -wait)
        sock.sendto(packets[k], addr)
        if k % 60000 == 0 and k:
            say(f"  {k / 1000:.0f} s sent")
    wall = time.monotonic() - w0
    c1 = proc.cpu_times()
    cpu = 100.0 * ((c1.user - c0.user) + (c1.system - c0.system)) / wall
    time.sleep(1.5)
    last = got["last"]
    stop.set()
    th.join(timeout=5)
    srv.stop(sig=signal.SIGINT, timeout=60)
    df = read_session(log)
    off = estimate_recording(log, method=a.method).to_pandas()
    diff = max(float(np.nanmax(np.abs(df[f"tau_int_hat{j}"].to_numpy() - off[f"tau_int_hat{j}"].to_numpy())))
               for j in (1, 2, 3))
    valid_same = bool((df["valid"].to_numpy() == off["valid"].to_numpy()).all())
    out = {"minutes": a.minutes, "method": a.method, "packet_version": a.packet_version,
           "packet_bytes": len(packets[0]), "sent": n, "send_rate_hz": (n - 1) / wall,
           "max_send_lateness_ms": 1e3 * late, "logged": int(len(df)),
           "dropped_valid_packets": int(n - len(df)), "lost_seen_by_server": last["counts"]["lost"] if last else None,
           "dropped_by_reason": last["counts"]["dropped"] if last else None,
           "server_cpu_percent_of_one_core": cpu, "websocket_messages": got["messages"],
           "websocket_hz": got["messages"] / (wall + 2.5), "max_abs_diff_vs_offline_nm": diff,
           "valid_flags_equal": valid_same, "log": str(log)}
    if a.json:
        print(json.dumps(out))
    else:
        for k, v in out.items():
            print(f"{k}: {v:.4g}" if isinstance(v, float) else f"{k}: {v}")


if __name__ == "__main__":
    main()
