"""The ``llrr live`` server: FastAPI/Starlette + uvicorn, one page, one WebSocket, a UDP endpoint or a replay.

One asyncio loop does everything: UDP datagrams go straight into :meth:`Session.datagram`; each WebSocket
client gets a snapshot (latest values, counts, new trace points) at ``SEND_HZ``, never one message per sample;
the log is flushed every ``FLUSH_S``.
"""

import asyncio
import hmac
import ipaddress
import json
import math
import socket
import sys
import time
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

import numpy as np

from .session import Session

__all__ = ["LiveConfig", "LiveError", "parse_endpoint", "is_loopback", "create_app", "run_live", "SEND_HZ"]

SEND_HZ = 30.0
FLUSH_S = 0.5
COOKIE = "llrr_token"
JOINTS = {"hip": 0, "knee": 1, "ankle": 2}


class LiveError(ValueError):
    """A user error in the ``llrr live`` options (the CLI prints it and exits 2)."""


def parse_endpoint(text: str, what: str = "--udp") -> tuple[str, int]:
    """``HOST:PORT`` (``[::1]:PORT`` for IPv6) -> (host, port)."""
    host, sep, port = str(text).rpartition(":")
    if not sep or not host:
        raise LiveError(f"{what} {text!r}: expected HOST:PORT, for example 127.0.0.1:9870")
    host = host[1:-1] if host.startswith("[") and host.endswith("]") else host
    try:
        p = int(port)
    except ValueError:
        raise LiveError(f"{what} {text!r}: port {port!r} is not a number") from None
    if not 0 <= p <= 65535:
        raise LiveError(f"{what} {text!r}: port {p} outside 0-65535")
    return host, p


def is_loopback(host: str) -> bool:
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


@dataclass
class LiveConfig:
    """What ``llrr live`` was asked for (validated by :meth:`check`)."""

    replay: Path | None = None
    speed: float = 1.0
    udp: str | None = None
    calibration: Path | None = None
    method: str = "INDO"
    height: float | None = None
    mass: float | None = None
    host: str = "127.0.0.1"
    port: int = 8000
    token: str | None = None
    log: Path | None = None
    udp_source: str | None = None
    rep_joint: str = "knee"
    rep_threshold_deg: float = 20.0
    sample_period: float | None = None
    load_options: dict | None = None

    def check(self) -> None:
        if (self.replay is None) == (self.udp is None):
            raise LiveError("give exactly one input: --replay RECORDING or --udp HOST:PORT")
        if not (isinstance(self.speed, (int, float)) and math.isfinite(self.speed) and 0 < self.speed <= 100):
            raise LiveError(f"--speed {self.speed}: a number > 0 and <= 100")
        if not 0 <= int(self.port) <= 65535:
            raise LiveError(f"--port {self.port}: outside 0-65535")
        if self.token is not None and len(self.token) < 8:
            raise LiveError("--token: at least 8 characters")
        if not is_loopback(self.host) and not self.token:
            raise LiveError(f"--host {self.host}: a non-local address serves patient data to the network; "
                            "it needs --token SECRET (the page and the WebSocket check it)")
        if self.udp is not None:
            parse_endpoint(self.udp)
        if self.rep_joint not in JOINTS:
            raise LiveError(f"--rep-joint {self.rep_joint!r}: allowed {', '.join(JOINTS)}")
        if not (math.isfinite(self.rep_threshold_deg) and 1.0 <= self.rep_threshold_deg <= 180.0):
            raise LiveError(f"--rep-threshold-deg {self.rep_threshold_deg}: between 1 and 180 degrees")
        if self.udp_source is not None:
            try:
                ipaddress.ip_address(self.udp_source)
            except ValueError:
                raise LiveError(f"--udp-source {self.udp_source!r}: not an IP address") from None


def default_log_path() -> Path:
    return Path(time.strftime("llrr-live-%Y%m%d-%H%M%S.csv"))


def prepare(cfg: LiveConfig):
    """Validate everything before any socket or file is opened; returns (feed setup, recording or None, log path,
    sidecar). Raises user errors (ValueError subclasses) with a message naming the option, path or value."""
    from ..io import load_recording
    from ..parameters import Parameters
    from ..workflows import nominal_parameters
    from .feed import build_feed
    from .log import check_log_path

    cfg.check()
    log_path = check_log_path(cfg.log or default_log_path())
    rec = None
    nominal, subject, robot, dt = None, None, None, cfg.sample_period
    if cfg.replay is not None:
        rec = load_recording(cfg.replay, **(cfg.load_options or {}))
        nominal, subject = nominal_parameters(rec, cfg.height, cfg.mass)
        robot = rec.metadata.get("robot")
        dt = dt or rec.sample_period
    elif cfg.height is not None or cfg.mass is not None:
        if cfg.height is None or cfg.mass is None:
            raise LiveError("give both --height and --mass for the nominal model")
        nominal, subject = Parameters.from_subject(cfg.height, cfg.mass), {"height_m": cfg.height,
                                                                           "mass_kg": cfg.mass}
    setup = build_feed(cfg.method, calibration=cfg.calibration, nominal=nominal, subject=subject, robot=robot,
                       sample_period=dt)
    side = setup.sidecar()
    side["live"].update({"input": "replay" if rec is not None else "udp",
                         "source": str(cfg.replay) if rec is not None else cfg.udp,
                         "calibration": None if cfg.calibration is None else str(cfg.calibration)})
    return setup, rec, log_path, side


def open_session(cfg: LiveConfig, setup, log_path, sidecar) -> Session:
    from .log import SessionLog

    log = SessionLog(log_path, sidecar)
    return Session(setup, log, rep_joint=JOINTS[cfg.rep_joint], rep_threshold=math.radians(cfg.rep_threshold_deg),
                   source=cfg.udp_source)


# -- the web application ------------------------------------------------------------------------------------------
def _static(name: str) -> bytes:
    return resources.files("llrr.live").joinpath("static", name).read_bytes()


def create_app(session: Session, token: str | None = None, send_hz: float = SEND_HZ):
    """The FastAPI application: ``/`` (the page), ``/static/*``, ``/ws``, ``/session.csv``, ``/summary.json``."""
    from fastapi import FastAPI, Request, WebSocket, WebSocketDisconnect
    from fastapi.responses import FileResponse, HTMLResponse, JSONResponse, Response

    app = FastAPI(title="llrr live", docs_url=None, redoc_url=None, openapi_url=None)
    types = {".js": "text/javascript", ".css": "text/css", ".html": "text/html", ".png": "image/png"}
    assets = {n: _static(n) for n in ("app.js", "style.css")}
    page = _static("index.html")

    def allowed(given) -> bool:
        return token is None or (given is not None and hmac.compare_digest(str(given).encode(), token.encode()))

    def given_token(conn):
        return conn.query_params.get("token") or conn.cookies.get(COOKIE)

    def refuse():
        session.refused_clients += 1
        return Response("403: wrong or missing token (open the address llrr live printed, with ?token=...)\n",
                        status_code=403, media_type="text/plain")

    @app.get("/")
    async def index(request: Request):
        if not allowed(given_token(request)):
            return refuse()
        r = HTMLResponse(page, headers={"Cache-Control": "no-store"})
        if token is not None:
            r.set_cookie(COOKIE, token, httponly=True, samesite="strict")
        return r

    @app.get("/static/{name}")
    async def static(name: str):
        if name not in assets:
            return Response("not found\n", status_code=404, media_type="text/plain")
        return Response(assets[name], media_type=types[Path(name).suffix])

    @app.get("/favicon.ico")
    async def favicon():
        return Response(status_code=204)

    @app.get("/session.csv")
    async def download(request: Request):
        if not allowed(given_token(request)):
            return refuse()
        if session.log is None:
            return Response("no log\n", status_code=404, media_type="text/plain")
        session.log.flush(sync=False)
        return FileResponse(session.log.path, media_type="text/csv", filename=session.log.path.name)

    @app.get("/summary.json")
    async def summary(request: Request):
        if not allowed(given_token(request)):
            return refuse()
        return JSONResponse(session.summary or {"type": "summary", "pending": True})

    @app.websocket("/ws")
    async def ws(websocket: WebSocket):
        await websocket.accept()
        if not allowed(given_token(websocket)):
            session.refused_clients += 1
            await websocket.close(code=1008, reason="wrong or missing token")
            return

        async def sender():
            cursor = 0
            period = 1.0 / send_hz
            sent_summary = False
            while True:
                msg = session.snapshot()
                msg["trace"], cursor = session.trace_since(cursor)
                await websocket.send_text(json.dumps(msg, allow_nan=False))
                if session.summary is not None and not sent_summary:
                    await websocket.send_text(json.dumps(session.summary, allow_nan=False))
                    sent_summary = True
                await asyncio.sleep(period)

        async def receiver():
            while True:
                raw = await websocket.receive_text()
                try:
                    m = json.loads(raw)
                    if m.get("type") == "band":
                        session.set_band(int(m["joint"]), m.get("target"), m.get("tolerance", 0.1))
                    elif m.get("type") == "end":
                        session.end("ended on the page")
                except (ValueError, KeyError, TypeError, AttributeError) as exc:
                    await websocket.send_text(json.dumps({"type": "error", "message": str(exc)}))

        tasks = [asyncio.ensure_future(sender()), asyncio.ensure_future(receiver())]
        try:
            await asyncio.wait(tasks, return_when=asyncio.FIRST_COMPLETED)
        except WebSocketDisconnect:
            pass
        finally:
            for t in tasks:
                t.cancel()
            for t in tasks:
                try:
                    await t
                except (asyncio.CancelledError, WebSocketDisconnect, RuntimeError, OSError):
                    pass
                except Exception:  # a client gone mid-send (the ASGI server's own exception types)
                    pass

    return app


class _UDP(asyncio.DatagramProtocol):
    def __init__(self, session: Session):
        self.datagram_received = session.datagram  # the hot path: no extra Python frame per packet

    def error_received(self, exc):  # ICMP errors and the like: nothing to do, never a crash
        pass


def _udp_socket(host: str, port: int) -> socket.socket:
    fam = socket.AF_INET6 if ":" in host else socket.AF_INET
    s = socket.socket(fam, socket.SOCK_DGRAM)
    try:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4 << 20)
    except OSError:
        pass
    s.bind((host, port))
    s.setblocking(False)
    return s


def _tcp_socket(host: str, port: int) -> socket.socket:
    fam = socket.AF_INET6 if ":" in host else socket.AF_INET
    s = socket.socket(fam, socket.SOCK_STREAM)
    s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    s.bind((host, port))
    s.listen(64)
    s.setblocking(False)
    return s


async def _replay(session: Session, rec, speed: float) -> None:
    """Play a recording in real time (``speed`` x): each sample is pushed when its time comes."""
    t, q, tau = rec.time, rec.q, rec.tau_a
    dq = rec.dq
    n = t.shape[0]
    start = time.monotonic()
    k = 0
    while k < n and not session.ended:
        now = (time.monotonic() - start) * speed + t[0]
        while k < n and t[k] <= now:
            session.sample(k, float(t[k]), q[k].tolist(), None if dq is None else dq[k].tolist(), tau[k].tolist())
            k += 1
        await asyncio.sleep(0.001)
    session.end("replay finished" if k >= n else session.end_reason or "ended")


async def _flusher(session: Session) -> None:
    loop = asyncio.get_running_loop()
    while session.log is not None and not session.log.closed:
        await asyncio.sleep(FLUSH_S)
        if session.log.closed:
            break
        session.log.flush(sync=False)
        await loop.run_in_executor(None, session.log.sync)


def _say(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


def open_sockets(cfg: LiveConfig):
    """The page's TCP socket and the UDP socket (or None), bound; user errors name the option."""
    try:
        tcp = _tcp_socket(cfg.host, int(cfg.port))
    except (OSError, OverflowError) as exc:
        raise LiveError(f"--host {cfg.host} --port {cfg.port}: cannot listen there "
                        f"({getattr(exc, 'strerror', None) or exc})") from None
    us = None
    if cfg.udp is not None:
        uh, up = parse_endpoint(cfg.udp)
        try:
            us = _udp_socket(uh, up)
        except (OSError, OverflowError) as exc:
            tcp.close()
            raise LiveError(f"--udp {cfg.udp}: cannot listen there ({getattr(exc, 'strerror', None) or exc})") \
                from None
    return tcp, us


async def serve(cfg: LiveConfig, session: Session, tcp, us=None, rec=None) -> None:
    import uvicorn

    loop = asyncio.get_running_loop()
    transport = None
    if us is not None:
        transport, _ = await loop.create_datagram_endpoint(lambda: _UDP(session), sock=us)
        udp_where = "%s:%d" % us.getsockname()[:2]
    app = create_app(session, cfg.token)
    server = uvicorn.Server(uvicorn.Config(app, log_level="warning", access_log=False, lifespan="off",
                                           ws="websockets-sansio" if _has_sansio() else "websockets"))
    port = tcp.getsockname()[1]
    shown = f"[{cfg.host}]" if ":" in cfg.host else cfg.host
    url = f"http://{shown}:{port}/" + (f"?token={cfg.token}" if cfg.token else "")
    _say(f"llrr live: page {url}")
    _say(f"llrr live: input {'UDP ' + udp_where if us is not None else 'replay of ' + str(cfg.replay)}; "
         f"log {session.log.path if session.log else '-'}; method {session.setup.method}")
    tasks = [asyncio.ensure_future(_flusher(session))]
    if rec is not None:
        tasks.append(asyncio.ensure_future(_replay(session, rec, cfg.speed)))
    try:
        await server.serve(sockets=[tcp])
    finally:
        for t in tasks:
            t.cancel()
        if transport is not None:
            transport.close()
        session.end(session.end_reason or "server stopped")
        tcp.close()
        s = session.summary
        _say(f"llrr live: {s['samples']} samples ({s['valid_samples']} valid), {s['repetitions']} repetitions, "
             f"dropped {sum(s['counts']['dropped'].values())}; wrote {session.log.path if session.log else '-'}")


def _has_sansio() -> bool:
    try:
        import uvicorn.protocols.websockets.websockets_sansio_impl  # noqa: F401
        return True
    except ImportError:
        return False


def run_live(cfg: LiveConfig, warn=_say) -> dict:
    """Validate, then serve until Ctrl-C / SIGTERM; returns the session summary."""
    try:
        import fastapi  # noqa: F401
        import uvicorn  # noqa: F401
    except ImportError as exc:
        raise LiveError(f"llrr live needs the 'live' extra: pip install \"llrr[live]\" ({exc.name} is missing)") \
            from None
    setup, rec, log_path, sidecar = prepare(cfg)
    for w in setup.warnings:
        warn(f"warning: {w}")
    tcp, us = open_sockets(cfg)
    session = open_session(cfg, setup, log_path, sidecar)
    try:
        asyncio.run(serve(cfg, session, tcp, us, rec))
    except KeyboardInterrupt:
        session.end("interrupted")
    finally:
        session.end(session.end_reason or "server stopped")
    return session.summary
