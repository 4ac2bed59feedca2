"""llrr live for any robot (issue 19): the version-2 packet carries its joint count; n joints through
OnlineEstimator, the feed, the session, the log, the server's JSON; a packet of another robot is dropped and named.

The n-joint path runs on a TEST DOUBLE (``live_helpers.DoubleEstimator``: 4 joints, its "estimate" a known function
of its inputs), so every number downstream is checked exactly; the n-joint KF/GMO plug in later.  The browser's
4 cards are in tests/test_live_browser.py."""

import asyncio
import json
import math
import struct

import numpy as np
import pandas as pd
import pytest

from llrr.estimators.output import BiofeedbackFilter, sos_step
from llrr.live import packet
from llrr.live.feed import build_feed
from llrr.live.log import SessionLog, read_session, sample_columns
from llrr.live.server import create_app
from llrr.live.session import Session
from llrr.online import DisplayFilter, OnlineEstimator, sos_step_n
from llrr.parameters import Parameters

from live_helpers import (DoubleEstimator, DoubleModel, asgi_call, double_estimate, double_setup,
                          double_stream)

NAMES4 = ("hip_abduction", "hip", "knee", "ankle")


# -- the packet ------------------------------------------------------------------------------------------------------
def test_v2_packet_round_trip_for_1_4_and_60_joints():
    for n in (1, 4, packet.MAX_JOINTS):
        q, dq, tau = np.arange(n) * 0.01, np.arange(n) * -0.1, np.arange(n) + 0.5
        data = packet.encode_n(5, 1.25, q, tau, dq)
        assert len(data) == packet.packet_size(n) == 32 + 24 * n
        assert data[:4] == b"LLRR" and struct.unpack_from("<HHH", data, 4) == (2, 1, n)
        seq, has_dq, v = packet.decode(data)
        assert (seq, has_dq, len(v)) == (5, True, 1 + 3 * n)
        assert v[0] == 1.25 and v[1:n + 1] == list(q) and v[n + 1:2 * n + 1] == list(dq) and v[2 * n + 1:] == list(tau)
        seq, has_dq, v = packet.decode(packet.encode_n(6, 1.0, q, tau))
        assert has_dq is False and v[n + 1:2 * n + 1] == [0.0] * n
    assert packet.packet_size(packet.MAX_JOINTS) == 1472  # one datagram in a 1500-byte Ethernet frame


def test_v2_with_three_joints_decodes_as_the_v1_packet():
    q, dq, tau = [0.1, -0.2, 0.3], [4.0, 5.0, 6.0], [1.0, 2.0, 3.0]
    assert packet.decode(packet.encode_n(7, 0.5, q, tau, dq)) == packet.decode(packet.encode(7, 0.5, q, tau, dq))
    assert len(packet.encode(7, 0.5, q, tau, dq)) == 96  # version 1 is untouched


def test_v2_refusals_name_their_reason():
    good = packet.encode_n(9, 0.5, [0.1] * 4, [1.0] * 4, [0.2] * 4)
    bad_n = bytearray(good)
    struct.pack_into("<H", bad_n, 8, 5)  # says 5 joints, carries 4
    cases = {
        "size": [good[:-8], good + b"\0" * 24 * 0 + b"\0", bytes(bad_n)],
        "wrong joint count": [packet.HEADER_N.pack(b"LLRR", 2, 0, 0, bytes(6), 1, 0.0) + bytes(24),
                              packet.HEADER_N.pack(b"LLRR", 2, 0, 61, bytes(6), 1, 0.0) + bytes(24 * 61)],
        "reserved": [good[:12] + b"\x01" + good[13:]],
        "flags": [good[:6] + struct.pack("<H", 2) + good[8:]],
        "magic": [b"XXXX" + good[4:]],
        "version": [good[:4] + struct.pack("<H", 3) + good[6:]],
        "non-finite": [packet.encode_n(9, 0.5, [0.1, 0.1, 0.1, math.nan], [1.0] * 4),
                       packet.encode_n(9, 0.5, [0.1] * 4, [1.0, 1.0, 1.0, math.inf]),
                       packet.encode_n(9, 0.5, [0.1] * 4, [1.0] * 4, [0.0, 0.0, 0.0, math.nan]),
                       packet.encode_n(9, math.nan, [0.1] * 4, [1.0] * 4)],
    }
    for reason, datagrams in cases.items():
        for k, bad in enumerate(datagrams):
            with pytest.raises(packet.PacketError) as e:
                packet.decode(bad)
            assert e.value.reason == reason, (reason, k, str(e.value))
    # dq is ignored (not measured): a NaN there is no refusal, as in version 1
    raw = bytearray(packet.encode_n(9, 0.5, [0.1] * 4, [1.0] * 4))
    struct.pack_into("<d", raw, 32 + 8 * 4 + 8 * 3, math.nan)
    assert packet.decode(bytes(raw))[1] is False
    with pytest.raises(ValueError, match="4 joints, tau_a 3"):
        packet.encode_n(1, 0.0, [0.0] * 4, [0.0] * 3)


# -- the display filter and OnlineEstimator on n joints ----------------------------------------------------------------
def test_sos_step_n_gives_the_same_numbers_as_sos_step_for_three_joints():
    rng = np.random.default_rng(3)
    f3 = BiofeedbackFilter(1e-3)
    x = rng.normal(size=(400, 3)) * 10
    ok = rng.random(400) > 0.05
    zi_a, st_a, out_a = np.zeros((f3.sos.shape[0], 3, 2)), np.zeros(1), np.zeros(3)
    zi_b, st_b, out_b = zi_a.copy(), st_a.copy(), out_a.copy()
    for k in range(400):
        sos_step(f3.sos, zi_a, st_a, x[k], ok[k], out_a)
        sos_step_n(f3.sos, zi_b, st_b, x[k], ok[k], out_b)
        assert np.array_equal(out_a, out_b, equal_nan=True), k
    # and each of n channels is the 3-channel filter's on that channel
    f4 = DisplayFilter(4, 1e-3)
    x4 = rng.normal(size=(200, 4))
    y4 = np.array([f4.step(x4[k]).copy() for k in range(200)])
    f3.reset()
    y3 = np.array([f3.step(x4[k, 1:]).copy() for k in range(200)])
    assert np.array_equal(y4[:, 1:], y3)


def test_online_estimator_on_a_four_joint_double():
    est = OnlineEstimator.from_estimator(DoubleEstimator(), "NDO", sample_period=1e-3)
    assert est.joint_names == NAMES4 and est.n_joints == 4 and est.estimate.shape == (4,)
    t, q, dq, tau = double_stream(400)
    valid = []
    for k in range(400):
        e, v = est.step(q[k], dq[k], tau[k], t[k])
        np.testing.assert_array_equal(e, double_estimate(q[k], dq[k], tau[k]))
        valid.append(v)
    assert not any(valid[:250]) and all(valid[251:])  # the warm-up of 0.25 s, then valid
    assert est.display.shape == (4,) and np.all(np.isfinite(est.display))
    # every per-sample rule applies to the 4th joint as to the first three
    k = 400
    tk = t[-1] + 1e-3
    e, v = est.step(q[-1], np.array([0, 0, 0, 40.0]), tau[-1], tk)
    assert not v and est.reason.startswith("rejected sample: velocity beyond 30"), est.reason
    e, v = est.step(q[-1], np.array([0, 0, 0, math.nan]), tau[-1], tk)
    assert not v and est.reason == "rejected sample"
    e, v = est.step(q[-1], dq[-1] + np.array([0, 0, 0, 3.0]), tau[-1], tk)  # a jump of 3 rad/s in 1 ms: a glitch
    assert not v and "velocity jump" in est.reason, est.reason
    e, v = est.step(q[-1], dq[-1], tau[-1] + np.array([0, 0, 0, 100.0]), tk)  # estimate beyond 1.5 x 40 N m
    assert not v and est.reason == "beyond the physical bound" and np.all(np.isnan(est.display)), (k, est.reason)
    with pytest.raises(ValueError, match="3, 3, 3 values for a model of 4 joints"):
        est.step(np.zeros(3), np.zeros(3), np.zeros(3), tk + 1e-3)


def test_joint_names_come_from_the_model():
    from llrr.online import joint_names
    from llrr.model import RobotModel

    assert joint_names(RobotModel.from_parameters(Parameters.table2())) == ("hip", "knee", "ankle")
    assert joint_names(DoubleModel(("a", "b"), (1.0, 1.0))) == ("a", "b")
    with pytest.raises(ValueError, match="distinct"):
        joint_names(DoubleModel(("a", "a"), (1.0, 1.0)))
    assert build_feed("NDO", nominal=Parameters.table2()).joint_names == ("hip", "knee", "ankle")


# -- the session: packet -> feed -> estimate -> log, snapshot, summary -------------------------------------------------
def _v2(k, t, q, dq, tau):
    return packet.encode_n(k, t, q, tau, dq)


def test_four_joint_session_from_packets_to_the_log(tmp_path):
    setup = double_setup()
    said = []
    log = SessionLog(tmp_path / "s4.csv", setup.sidecar())
    s = Session(setup, log, rep_joint=2, warn=said.append)
    assert s.joint_names == NAMES4
    t, q, dq, tau = double_stream(600)
    for k in range(300):
        s.datagram(_v2(k, t[k], q[k], dq[k], tau[k]))
    # another robot's packets: the paper's 3-joint v1 and v2, a 5-joint v2: dropped, counted, named once
    s.datagram(packet.encode(300, t[300], q[300, :3], tau[300, :3], dq[300, :3]))
    s.datagram(packet.encode_n(300, t[300], q[300, :3], tau[300, :3], dq[300, :3]))
    s.datagram(packet.encode_n(300, t[300], np.r_[q[300], 0.0], np.r_[tau[300], 0.0], np.r_[dq[300], 0.0]))
    # the range rules of the 4th joint (its own limits)
    qa = q[300].copy()
    qa[3] = 1.0  # beyond [-0.6, 0.9] rad
    s.datagram(_v2(300, t[300], qa, dq[300], tau[300]))
    ta = tau[300].copy()
    ta[3] = 43.0  # beyond 40 N m + 5 %
    s.datagram(_v2(300, t[300], q[300], dq[300], ta))
    da = dq[300].copy()
    da[3] = -31.0  # beyond 30 rad/s
    s.datagram(_v2(300, t[300], q[300], da, tau[300]))
    for k in range(300, 600):
        s.datagram(_v2(k, t[k], q[k], dq[k], tau[k]))
    s.datagram(_v2(599, t[599], q[599], dq[599], tau[599]))  # duplicate
    c = s.counts()
    assert c["dropped"] == {"wrong joint count": 3, "out of range": 3, "duplicate": 1}, c
    assert (c["accepted"], c["received"], c["lost"]) == (600, 607, 0)
    notes = [m for m in said if "wrong joint count" in m]
    assert len(notes) == 1 and "3 joints (version 1)" in notes[0] and "session of 4 joints" in notes[0] \
        and "double4" in notes[0] and all(n in notes[0] for n in NAMES4), said
    snap = s.snapshot()
    e599 = double_estimate(q[599], dq[599], tau[599])
    assert snap["estimate"] == e599.tolist() and len(snap["value"]) == 4 and snap["valid"]
    assert len(snap["bands"]) == len(snap["in_band"]) == 4
    s.set_band(3, 5.0, 0.2)
    with pytest.raises(ValueError, match=r"3 \(ankle\)"):
        s.set_band(4, 5.0, 0.2)
    trace, _ = s.trace_since(0)
    assert all(len(p) == 5 for p in trace)
    summary = s.end("test")
    assert [j["joint"] for j in summary["joints"]] == list(NAMES4)
    assert summary["counts"]["dropped"]["wrong joint count"] == 3
    # the log: columns numbered 1..4, each value what was sent and what the estimator returned
    df = read_session(tmp_path / "s4.csv")
    assert list(df.columns) == sample_columns(True, 4)
    assert [c for c in df.columns if c.startswith("tau_int_hat")] == [f"tau_int_hat{j}" for j in (1, 2, 3, 4)]
    assert len(df) == 600 and list(df["seq"]) == list(range(600))
    for j in range(4):
        assert (df[f"q{j + 1}"].to_numpy() == q[:, j]).all() and (df[f"tau_a{j + 1}"].to_numpy() == tau[:, j]).all()
    np.testing.assert_array_equal(df[[f"tau_int_hat{j}" for j in (1, 2, 3, 4)]].to_numpy(),
                                  double_estimate(q, dq, tau))
    # the display columns: the 4-channel low-pass of the valid estimates
    f = DisplayFilter(4, 1e-3)
    disp = np.array([f.step(e, v).copy() for e, v in zip(double_estimate(q, dq, tau), df["valid"])])
    np.testing.assert_array_equal(df[[f"display{j}" for j in (1, 2, 3, 4)]].to_numpy(), disp)
    side = json.loads((tmp_path / "s4.csv.json").read_text())
    assert side["joint_names"] == list(NAMES4) and side["robot"] == "double4"
    dropped = pd.read_csv(tmp_path / "s4.dropped.csv")
    assert (dropped["reason"] == "wrong joint count").sum() == 3


def test_four_joint_packets_get_every_order_rule_and_the_restart(tmp_path):
    """Sequence, time and restart rules are the packet's, whatever its joint count: a reordered, a time jump of
    +1e6 s, a sequence number of 2^64 - 1 each lose one datagram; a controller restart (10 datagrams that continue
    one another) is followed; the estimator rejects a velocity spike on the 4th joint and recovers."""
    s = Session(double_setup())
    t, q, dq, tau = double_stream(1000)
    for k in range(300):
        s.datagram(_v2(k, t[k], q[k], dq[k], tau[k]))
    s.datagram(_v2(299 - 5, t[294], q[294], dq[294], tau[294]))  # reordered
    s.datagram(_v2(300, t[300] + 1e6, q[300], dq[300], tau[300]))  # time jump
    s.datagram(_v2(2 ** 64 - 1, t[300], q[300], dq[300], tau[300]))  # sequence jump
    spike = dq[300].copy()
    spike[3] += 5.0  # 5 rad/s in 1 ms at the 4th joint: a glitch, rejected by the estimator
    s.datagram(_v2(300, t[300], q[300], spike, tau[300]))
    assert not s.latest["valid"] and "velocity jump" in s.latest["reason"] and s.snapshot()["value"] == [None] * 4
    for k in range(301, 400):
        s.datagram(_v2(k, t[k], q[k], dq[k], tau[k]))
    assert s.latest["valid"] and s.estimator_rejected == 1
    for k in range(400, 410):  # the controller restarted: sequence from 0 and time from 100 s
        s.datagram(_v2(k - 400, 100.0 + t[k - 400], q[k], dq[k], tau[k]))
    c = s.counts()
    assert c["restarts"] == 1 and c["dropped"] == {"reordered": 10, "time jump": 1, "sequence jump": 1}, c
    assert s.latest["reason"] == "warm-up" and len(s.latest["estimate"]) == 4


def test_three_joint_log_has_todays_columns_and_rows(tmp_path):
    """The paper's robot: the header and rows of the 3-joint log are today's (repr of each float, in today's
    column order), from v1 and v2 packets alike."""
    setup = build_feed("NDO", nominal=Parameters.table2())
    wall = iter([1000.0 + 1e-3 * k for k in range(100)]).__next__  # the arrival times (Python floats, as time.time)
    s = Session(setup, SessionLog(tmp_path / "s3.csv", setup.sidecar()), wall=wall)
    t, q, dq, tau = double_stream(40, n=3)
    q = q + [0.0, -0.5, 0.5]  # within the paper robot's ranges (knee <= 15 deg, ankle >= -15 deg)
    rows = []
    for k in range(40):
        enc = packet.encode if k % 2 else packet.encode_n  # v1 and v2 (3 joints) interleaved
        s.datagram(enc(k, t[k], q[k], tau[k], dq[k]))
        e, d, lt = s.latest["estimate"], s.latest["value"], s.latest
        rows.append((t[k], *q[k], *dq[k], *tau[k], k, s.last_arrival, *e, *d, lt["valid"], lt["reason"]))
    s.end("test")
    header = ("time,q1,q2,q3,dq1,dq2,dq3,tau_a1,tau_a2,tau_a3,seq,arrival_unix_s,tau_int_hat1,tau_int_hat2,"
              "tau_int_hat3,display1,display2,display3,valid,reason\n")
    body = "".join(",".join(repr(float(x)) if isinstance(x, (float, np.floating)) else repr(x) for x in r[:-1])
                   + "," + (r[-1] or "ok") + "\n" for r in rows)
    assert (tmp_path / "s3.csv").read_text() == header + body
    assert "joint_names" not in json.loads((tmp_path / "s3.csv.json").read_text())  # today's sidecar


def test_a_four_joint_stream_to_the_paper_robot_is_refused_and_named():
    said = []
    s = Session(build_feed("NDO", nominal=Parameters.table2()), warn=said.append)
    t, q, dq, tau = double_stream(20)
    for k in range(20):
        s.datagram(_v2(k, t[k], q[k], dq[k], tau[k]))
    assert s.counts()["dropped"] == {"wrong joint count": 20} and s.accepted == 0
    assert s.snapshot()["value"] == [None, None, None]  # nothing shown
    assert any("a packet of 4 joints (version 2) for a session of 3 joints (hip, knee, ankle" in m for m in said), said
    assert "wrong joint count" in " ".join(s.snapshot()["notices"])


# -- the server: the joints in the page and in the first WebSocket message ---------------------------------------------
def test_the_page_and_the_first_websocket_message_carry_the_joints():
    s = Session(double_setup())
    t, q, dq, tau = double_stream(5)
    for k in range(5):
        s.datagram(_v2(k, t[k], q[k], dq[k], tau[k]))
    app = create_app(s, host="127.0.0.1", port=8000)
    hdr = {"host": "127.0.0.1:8000"}
    status, _, body = asyncio.run(asgi_call(app, {"type": "http", "method": "GET", "path": "/", "headers": hdr}))
    assert status == 200
    assert ('data-joints="[&quot;hip_abduction&quot;, &quot;hip&quot;, &quot;knee&quot;, &quot;ankle&quot;]"'
            in body.decode())
    status, _, msg = asyncio.run(asgi_call(app, {"type": "websocket", "path": "/ws", "headers": hdr}))
    m = json.loads(msg)
    assert status == "accept" and m["type"] == "state" and m["joints"] == list(NAMES4) and len(m["value"]) == 4


def test_a_joint_name_is_escaped_in_the_page():
    from llrr.live.server import session_page

    page = session_page(b'<html><body class="stale"><p></p></body></html>', ['a"><script>x</script>', "b"])
    assert b"<script>" not in page and b'data-joints="[&quot;a\\&quot;&gt;&lt;script&gt;' in page


def test_the_example_clients_version_2_packet_is_encode_n():
    import importlib.util

    from live_helpers import ROOT

    spec = importlib.util.spec_from_file_location("udp_client", ROOT / "examples" / "udp_client.py")
    client = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(client)

    class Sock:
        def sendto(self, data, address):
            self.data = data

    for dq in ([5.0, 6.0, 7.0, 8.0], None):
        s = Sock()
        client.send_sample_n(s, None, 3, 0.5, [0.1, 0.2, 0.3, 0.4], [1.0, 2.0, 3.0, 4.0], dq)
        assert s.data == packet.encode_n(3, 0.5, [0.1, 0.2, 0.3, 0.4], [1.0, 2.0, 3.0, 4.0], dq)


def test_a_replay_of_another_robot_and_a_rep_joint_it_lacks_exit_2_naming_both(tmp_path, monkeypatch):
    """`llrr live` with a session of the 4-joint double (the n-joint estimators are not registered yet: the feed is
    swapped in): the paper robot's 3-joint recording is refused before anything opens, and so is --rep-joint of a
    joint the robot does not have."""
    from typer.testing import CliRunner

    import llrr.live.feed as feed
    from llrr.cli import app
    from llrr.simulation import load_scenario, simulate

    simulate(load_scenario("squat").model_copy(update={"duration_s": 1.0})).save(tmp_path / "squat3.csv")
    monkeypatch.setattr(feed, "build_feed", lambda *a, **k: double_setup())
    runner = CliRunner()
    log = tmp_path / "s.csv"
    r = runner.invoke(app, ["live", "--replay", str(tmp_path / "squat3.csv"), "--log", str(log)])
    assert r.exit_code == 2, r.output
    assert "squat3.csv: 3 joints, the session's robot double4 has 4 (hip_abduction, hip, knee, ankle)" in r.output
    r = runner.invoke(app, ["live", "--replay", str(tmp_path / "squat3.csv"), "--log", str(log),
                            "--rep-joint", "elbow"])
    assert r.exit_code == 2 and "--rep-joint 'elbow': allowed hip_abduction, hip, knee, ankle" in r.output, r.output
    assert "Traceback" not in r.output and not log.exists()
