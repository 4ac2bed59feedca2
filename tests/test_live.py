"""llrr live without a browser: packets, the estimator adapter, counts, tokens, the log after a crash, CLI errors.

The browser tests are in tests/test_live_browser.py."""

import json
import math
import socket
import struct
import time
import urllib.error
import urllib.request

import numpy as np
import pandas as pd
import pytest
from typer.testing import CliRunner

from llrr.cli import app
from llrr.live import packet
from llrr.live.feed import Feed, build_feed, method_names
from llrr.live.log import read_session
from llrr.live.session import RepCounter, Session, band_status
from llrr.parameters import Parameters
from llrr.simulation import load_scenario, simulate
from llrr.workflows import estimate_recording

from live_helpers import LiveServer, ws_messages

runner = CliRunner()


@pytest.fixture(scope="module")
def squat(tmp_path_factory):
    d = tmp_path_factory.mktemp("live")
    rec = simulate(load_scenario("squat").model_copy(update={"duration_s": 6.0}))
    rec.save(d / "squat.csv")
    return d, rec


def test_packet_round_trip_and_refusals():
    data = packet.encode(7, 0.5, [0.1, -0.2, 0.3], [1.0, 2.0, 3.0], dq=[4.0, 5.0, 6.0])
    assert len(data) == packet.PACKET_SIZE == 96
    seq, has_dq, v = packet.decode(data)
    assert (seq, has_dq) == (7, True) and tuple(v) == (0.5, 0.1, -0.2, 0.3, 4.0, 5.0, 6.0, 1.0, 2.0, 3.0)
    assert packet.decode(packet.encode(8, 0.6, [0, 0, 0], [0, 0, 0]))[1] is False
    cases = {"size": data[:-1], "magic": b"XXXX" + data[4:], "version": data[:4] + struct.pack("<H", 3) + data[6:],
             "flags": data[:6] + struct.pack("<H", 6) + data[8:],
             "non-finite": packet.encode(9, math.nan, [0, 0, 0], [0, 0, 0])}
    for reason, bad in cases.items():
        with pytest.raises(packet.PacketError) as e:
            packet.decode(bad)
        assert e.value.reason == reason


def test_feed_steps_the_online_estimator_with_its_reasons():
    setup = build_feed("NDO", nominal=Parameters.table2())
    f = setup.feed
    z = np.zeros(3)
    assert f.step(z, z, z, 0.0)[3] == "warm-up"
    assert f.step(z, z, z, 0.0)[3] == "rejected sample"  # not newer
    out = [(e.copy(), d.copy(), v, r) for e, d, v, r in (f.step(z, z, z, k * 1e-3) for k in range(1, 300))]
    assert out[-1][2] and out[-1][3] == "" and out[100][3] == "warm-up"
    assert np.isnan(out[100][1]).all() and np.isfinite(out[-1][1]).all()  # the display: NaN while invalid
    assert f.step(z, z, z, 0.5)[3] == "warm-up"  # a gap restarts the observer
    assert "INDO" in method_names() and "KF" in method_names() and setup.method == "NDO"


def test_band_colours_and_repetitions():
    assert [band_status(v, 9.8, 0.1) for v in (9.8, 10.7, 11.5, 12.0, 7.0, math.nan)] == \
        ["in", "in", "near", "out", "out", "invalid"]
    r = RepCounter(np.radians(20))
    x = np.concatenate([-np.radians(45) * (1 - np.cos(2 * np.pi * np.arange(0, 3, 1e-3))), [0.0] * 10])
    for v in x + 0.01 * np.sin(np.arange(x.size)):  # noise below the threshold never counts
        r.update(v)
    assert r.count == 3


def _bad_stream(rec):
    """Datagrams: 100 valid samples with a duplicate, a reordered pair and malformed packets among them."""
    def good(k, t=None):
        return packet.encode(k, rec.time[k] if t is None else t, rec.q[k], rec.tau_a[k], rec.dq[k])

    out = [good(k) for k in range(50)]
    out += [good(49), good(51), good(50)]  # duplicate; 51 before 50: 50 arrives late (reordered), counts as lost
    out += [good(k) for k in range(52, 100)]
    q_deg = np.degrees(rec.q[60])
    out += [b"\x00" * 10, good(100)[:95], good(100) + b"\x00", b"XXXX" + good(100)[4:],
            good(100)[:4] + struct.pack("<H", 9) + good(100)[6:],
            packet.encode(100, rec.time[100], [math.nan, 0, 0], rec.tau_a[100], rec.dq[100]),
            packet.encode(100, rec.time[100], q_deg, rec.tau_a[100], rec.dq[100]),  # degrees: out of range
            good(100, t=rec.time[99]),  # newer sequence number, same time
            packet.encode(100, rec.time[100], rec.q[100], rec.tau_a[100])]  # dq missing now
    expected = {"duplicate": 1, "reordered": 1, "size": 3, "magic": 1, "version": 1, "non-finite": 1,
                "out of range": 1, "time not increasing": 1, "dq presence changed": 1}
    return out, expected


def test_session_counts_every_refusal(squat):
    _, rec = squat
    s = Session(build_feed("NDO", nominal=Parameters.table2()))
    stream, expected = _bad_stream(rec)
    for d in stream:
        s.datagram(d)
    c = s.counts()
    assert c["dropped"] == expected
    assert (c["received"], c["accepted"], c["lost"]) == (len(stream), 99, 1)
    # the server's own stale state: no sample for 200 ms
    assert not s.stale(now=s.last_arrival + 0.19) and s.stale(now=s.last_arrival + 0.21)
    assert s.snapshot(now=s.last_arrival + 0.21)["stale"] is True


@pytest.mark.slow  # a real server process: in the full suite (CI), not in the quick subset
def test_udp_malformed_reordered_duplicated_packets_are_counted(squat, tmp_path):
    d, rec = squat
    with LiveServer(["--udp", "127.0.0.1:0", "--method", "NDO", "--height", "1.75", "--mass", "70", "--log", tmp_path / "s.csv"], cwd=tmp_path) as srv:
        stream, expected = _bad_stream(rec)
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        for dgram in stream:
            sock.sendto(dgram, srv.udp_addr)
            time.sleep(2e-4)  # in order on the loopback
        ws = srv.url.replace("http://", "ws://").split("?")[0] + "ws"
        m = ws_messages(ws, timeout=10, until=lambda m: m["counts"]["received"] >= len(stream))[-1]
        assert m["counts"]["dropped"] == expected, m["counts"]
        assert (m["counts"]["accepted"], m["counts"]["lost"]) == (99, 1)
        assert m["seq"] == 99 and m["valid"] is False and m["reason"] == "warm-up"  # 0.1 s < 250 ms warm-up
        assert srv.stop() in (0, 130, -2)
    log = read_session(tmp_path / "s.csv")
    assert list(log["seq"]) == [k for k in range(100) if k != 50]
    dropped = pd.read_csv(tmp_path / "s.dropped.csv")
    assert dropped["reason"].value_counts().to_dict() == expected
    summary = json.loads((tmp_path / "s.summary.json").read_text())
    assert summary["samples"] == 99 and summary["counts"]["dropped"] == expected


def _get(url):
    try:
        with urllib.request.urlopen(url, timeout=10) as r:
            return r.status, r.read()
    except urllib.error.HTTPError as e:
        return e.code, e.read()


@pytest.mark.slow  # a real server process: in the full suite (CI), not in the quick subset
def test_wrong_token_is_refused_and_counted(tmp_path):
    import websockets

    token = "s3cret-token"
    with LiveServer(["--udp", "127.0.0.1:0", "--height", "1.75", "--mass", "70", "--method", "NDO",
                     "--token", token, "--log", tmp_path / "s.csv"], cwd=tmp_path) as srv:
        assert srv.url.endswith(f"?token={token}")
        assert _get(srv.base + "/")[0] == 403
        assert _get(srv.base + "/?token=wrong-token")[0] == 403
        assert _get(srv.base + "/session.csv?token=nope")[0] == 403
        status, body = _get(srv.url)
        assert status == 200 and b"llrr live" in body
        assert _get(srv.base + "/static/app.js")[0] == 200  # code, no patient data
        ws = srv.base.replace("http://", "ws://") + "/ws"
        with pytest.raises(websockets.exceptions.ConnectionClosed) as e:
            ws_messages(ws + "?token=wrong-token", timeout=10)
        assert e.value.rcvd.code == 1008
        m = ws_messages(ws + f"?token={token}", timeout=10)[-1]
        assert m["type"] == "state" and m["counts"]["refused_clients"] == 4


@pytest.mark.slow  # a real server process: in the full suite (CI), not in the quick subset
def test_log_is_readable_after_a_crash_and_equals_the_offline_estimate(squat, tmp_path):
    """kill -9 mid-session: the log holds every sample up to the last flush (<= 0.5 s before), and the offline
    `llrr estimate` path of those samples gives the logged estimates to 1e-9."""
    import signal

    d, rec = squat
    cal = None
    log = tmp_path / "crash.csv"
    with LiveServer(["--udp", "127.0.0.1:0", "--method", "NDO", "--height", "1.75", "--mass", "70", "--log", log], cwd=tmp_path) as srv:
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        n = 1500
        start = time.monotonic()
        for k in range(n):
            wait = start + 1e-3 * k - time.monotonic()
            if wait > 0:
                time.sleep(wait)
            sock.sendto(packet.encode(k, rec.time[k], rec.q[k], rec.tau_a[k], rec.dq[k]), srv.udp_addr)
        time.sleep(1.2)  # more than a flush period after the last sample
        srv.stop(sig=signal.SIGKILL)
    assert not (tmp_path / "crash.summary.json").exists()  # no clean shutdown happened
    df = read_session(log)
    assert len(df) == n and list(df["seq"]) == list(range(n))
    off = estimate_recording(log, method="NDO").to_pandas()
    for j in (1, 2, 3):
        np.testing.assert_allclose(df[f"tau_int_hat{j}"], off[f"tau_int_hat{j}"], rtol=0, atol=1e-9)
    assert (df["valid"].to_numpy() == off["valid"].to_numpy()).all()
    assert df["valid"].iloc[-1] and not df["valid"].iloc[0] and cal is None


def test_cli_user_errors_exit_2_with_one_message(squat, tmp_path):
    d, _ = squat
    cases = [
        (["--udp", "127.0.0.1:9", "--height", "1.7", "--mass", "70", "--host", "0.0.0.0"], "--host 0.0.0.0"),
        (["--height", "1.7", "--mass", "70"], "exactly one input"),
        (["--udp", "nowhere", "--height", "1.7", "--mass", "70"], "--udp 'nowhere'"),
        (["--udp", "127.0.0.1:9"], "--calibration"),
        (["--replay", str(d / "missing.csv")], "missing.csv"),
        (["--replay", str(d / "squat.csv"), "--speed", "0"], "--speed 0"),
        (["--replay", str(d / "squat.csv"), "--log", str(d / "squat.csv")], "squat.csv: exists"),
        (["--replay", str(d / "squat.csv"), "--log", str(tmp_path / "x.parquet")], ".csv"),
        (["--replay", str(d / "squat.csv"), "--calibration", str(tmp_path / "nope.json")], "nope.json"),
    ]
    for args, needle in cases:
        r = runner.invoke(app, ["live", *args])
        assert r.exit_code == 2, (args, r.output)
        assert needle in r.output and "Traceback" not in r.output, (args, r.output)
    assert not list(tmp_path.glob("*.csv"))
