"""Start ``llrr live`` in a subprocess on free ports (127.0.0.1 only) and talk to it, always with timeouts."""

import os
import queue
import re
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
SRC = ROOT / "src"


class LiveServer:
    def __init__(self, args, cwd, timeout=90.0, preexec_fn=None):
        env = dict(os.environ)
        env["PYTHONPATH"] = str(SRC) + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
        env.setdefault("OPENBLAS_NUM_THREADS", "1")
        self.proc = subprocess.Popen([sys.executable, "-c", "from llrr.cli import main; main()", "live",
                                      "--port", "0", *map(str, args)], cwd=cwd, env=env, stdout=subprocess.PIPE,
                                     stderr=subprocess.PIPE, text=True, preexec_fn=preexec_fn)
        self.lines = []
        self._q = queue.Queue()
        threading.Thread(target=self._read, daemon=True).start()
        self.url = self.udp = None
        deadline = time.monotonic() + timeout
        while self.udp is None or self.url is None:
            left = deadline - time.monotonic()
            if left <= 0 or self.proc.poll() is not None:
                self.stop()
                raise RuntimeError("llrr live did not start:\n" + "".join(self.lines))
            try:
                line = self._q.get(timeout=min(left, 0.5))
            except queue.Empty:
                continue
            m = re.search(r"page (http://\S+)", line)
            if m:
                self.url = m.group(1)
            m = re.search(r"input (?:UDP (\S+);|replay)", line)
            if m:
                self.udp = m.group(1) or ""
        m = re.match(r"http://([^/]+)/", self.url)
        self.base = f"http://{m.group(1)}"
        if self.udp:
            h, _, p = self.udp.rpartition(":")
            self.udp_addr = (h, int(p))

    def _read(self):
        for line in self.proc.stderr:
            self.lines.append(line)
            self._q.put(line)

    def stop(self, sig=signal.SIGINT, timeout=20.0):
        if self.proc.poll() is None:
            self.proc.send_signal(sig)
            try:
                self.proc.wait(timeout=timeout)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(timeout=10)
        return self.proc.returncode

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.stop()


def ws_messages(url, n=1, timeout=10.0, until=None):
    """Read WebSocket messages (JSON) from ``url`` until ``until(msg)`` or ``n`` messages; bounded in time."""
    import asyncio
    import json

    import websockets

    async def main():
        out = []
        async with websockets.connect(url, open_timeout=timeout, close_timeout=2) as ws:
            end = time.monotonic() + timeout
            while time.monotonic() < end:
                m = json.loads(await asyncio.wait_for(ws.recv(), timeout=max(0.01, end - time.monotonic())))
                out.append(m)
                if (until is not None and until(m)) or (until is None and len(out) >= n):
                    return out
        raise TimeoutError(f"no matching message in {timeout} s: last {out[-1] if out else None}")

    return asyncio.run(main())


async def asgi_call(app, scope, timeout=5.0):
    """Drive an ASGI app once without a server: an HTTP request, or a WebSocket handshake (then one message and a
    disconnect).  Returns (status or "accept"/"close", headers dict, body bytes or first text message)."""
    import asyncio

    base = {"http_version": "1.1", "scheme": "http", "root_path": "", "query_string": b"", "client": ("127.0.0.1", 5),
            "server": ("127.0.0.1", 8000)}
    scope = {**base, **scope}
    scope["headers"] = [(k.lower().encode(), v.encode()) for k, v in scope.get("headers", {}).items()]
    scope.setdefault("raw_path", scope["path"].encode())
    inbox = asyncio.Queue()
    sent = []
    done = asyncio.Event()
    if scope["type"] == "http":
        await inbox.put({"type": "http.request", "body": b"", "more_body": False})
    else:
        await inbox.put({"type": "websocket.connect"})

    async def receive():
        return await inbox.get()

    async def send(msg):
        sent.append(msg)
        t = msg["type"]
        if t in ("websocket.close", "websocket.send", "websocket.http.response.start") or (
                t == "http.response.body" and not msg.get("more_body")):
            done.set()

    task = asyncio.ensure_future(app(scope, receive, send))
    waiter = asyncio.ensure_future(done.wait())
    await asyncio.wait([task, waiter], timeout=timeout, return_when=asyncio.FIRST_COMPLETED)
    if scope["type"] == "websocket":
        await inbox.put({"type": "websocket.disconnect", "code": 1000})
    try:
        await asyncio.wait_for(task, timeout=timeout)
    except Exception:  # the app's own error (a 500 was sent first), or a WebSocket loop cancelled
        task.cancel()
    waiter.cancel()
    headers, body, status = {}, b"", None
    for m in sent:
        if m["type"] == "http.response.start":
            status = m["status"]
            headers = {k.decode().lower(): v.decode() for k, v in m.get("headers", [])}
        elif m["type"] == "http.response.body":
            body += m.get("body", b"")
        elif m["type"] == "websocket.accept" and status is None:
            status = "accept"
        elif m["type"] == "websocket.send" and not body:
            body = m.get("text") or m.get("bytes")
        elif m["type"] == "websocket.close" and status is None:
            status = "close"
        elif m["type"] == "websocket.http.response.start" and status is None:
            status = m["status"]
    if status is None and not task.cancelled() and task.done() and task.exception() is not None:
        status = 500
    return status, headers, body


# -- a robot of n joints, before the n-joint estimators exist (tests only) --------------------------------------------
class DoubleModel:
    """TEST DOUBLE of an n-joint model (``n``, ``joint_names``, ``saturation``): what ``llrr live`` reads of one."""

    def __init__(self, joint_names=("hip_abduction", "hip", "knee", "ankle"), saturation=(120.0, 150.0, 90.0, 40.0)):
        self.joint_names = tuple(joint_names)
        self.n = len(self.joint_names)
        self.saturation = np.array(saturation, dtype=float)


class DoubleEstimator:
    """TEST DOUBLE of a streaming estimator on :class:`DoubleModel`: ``step(q, dq, tau_a)`` returns the known
    function :func:`double_estimate` of its inputs, so that every number downstream (page, JSON, log) can be
    checked exactly.  Not an estimator of anything."""

    def __init__(self, model=None):
        self.model = model or DoubleModel()
        self.out = np.zeros(self.model.n)
        self.steps = 0

    def reset(self):
        self.out[:] = 0.0
        self.steps = 0

    def step(self, q, dq, tau_a):
        self.steps += 1
        self.out[:] = double_estimate(np.asarray(q), np.asarray(dq), np.asarray(tau_a))
        return self.out


def double_estimate(q, dq, tau_a):
    """The double's "estimate": ``tau_a - 2 q + 0.5 dq + j`` for joint j = 0..n-1 (a distinct value per joint)."""
    return tau_a - 2.0 * q + 0.5 * dq + np.arange(q.shape[-1], dtype=float)


def double_stream(n_samples, dt=1e-3, n=4, t0=0.0):
    """A smooth motion of n joints: (t, q, dq, tau_a), each joint its own amplitude and phase."""
    t = t0 + dt * np.arange(n_samples)
    j = np.arange(n)
    w = 2 * np.pi * 0.5
    q = 0.3 * (1 + j / n)[None, :] * np.sin(w * t[:, None] + j[None, :])
    dq = 0.3 * (1 + j / n)[None, :] * w * np.cos(w * t[:, None] + j[None, :])
    tau = (5.0 + 3.0 * j)[None, :] * np.cos(w * t[:, None] + 0.5 * j[None, :])
    return t, q, dq, tau


def double_setup(**kw):
    """A session's setup around :class:`DoubleEstimator` (an NDO's validity rules), robot "double4"."""
    from llrr.live.feed import feed_setup
    from llrr.online import OnlineEstimator

    est = OnlineEstimator.from_estimator(DoubleEstimator(), "NDO", sample_period=1e-3)
    q_range = np.array([[-0.8, 0.8], [-1.2, 1.2], [-1.5, 0.6], [-0.6, 0.9]])  # [rad]
    return feed_setup(est, robot="double4", q_range=kw.pop("q_range", q_range), **kw)


class InProcessLive:
    """The live server (``create_app`` + the UDP endpoint) of a :class:`llrr.live.session.Session` in a thread of its
    own, on 127.0.0.1 and free ports; ``stop()`` ends it (bounded)."""

    def __init__(self, session, timeout=20.0):
        import asyncio

        import uvicorn

        from llrr.live.server import _UDP, _tcp_socket, _udp_socket, create_app

        self.session = session
        self.tcp = _tcp_socket("127.0.0.1", 0)
        self.us = _udp_socket("127.0.0.1", 0)
        self.port = self.tcp.getsockname()[1]
        self.udp_addr = self.us.getsockname()[:2]
        self.base = f"http://127.0.0.1:{self.port}"
        app = create_app(session, host="127.0.0.1", port=self.port)
        self.server = uvicorn.Server(uvicorn.Config(app, log_level="warning", access_log=False, lifespan="off"))
        self.error = None

        async def main():
            loop = asyncio.get_running_loop()
            transport, _ = await loop.create_datagram_endpoint(lambda: _UDP(session), sock=self.us)
            try:
                await self.server.serve(sockets=[self.tcp])
            finally:
                transport.close()

        def run():
            try:
                asyncio.run(main())
            except BaseException as exc:  # noqa: BLE001 - reported by stop()
                self.error = exc

        self.thread = threading.Thread(target=run, daemon=True)
        self.thread.start()
        deadline = time.monotonic() + timeout
        while not self.server.started:
            if time.monotonic() > deadline or not self.thread.is_alive():
                raise RuntimeError(f"the in-process live server did not start: {self.error!r}")
            time.sleep(0.02)

    def send(self, datagrams, rate_hz=1000.0):
        """Send datagrams to the UDP endpoint at about ``rate_hz`` (bounded by their count)."""
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            start = time.monotonic()
            for k, d in enumerate(datagrams):
                wait = start + k / rate_hz - time.monotonic()
                if wait > 0:
                    time.sleep(wait)
                sock.sendto(d, self.udp_addr)
        finally:
            sock.close()

    def stop(self, timeout=20.0):
        self.server.should_exit = True
        self.thread.join(timeout)
        self.tcp.close()
        if self.thread.is_alive():
            raise RuntimeError("the in-process live server did not stop in time")

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.stop()
