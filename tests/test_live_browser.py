"""llrr live in a real headless browser (Debian's chromium through playwright): the page, the band colours,
the repetitions, the summary, the latency from the UDP port to the page at 1 kHz, and the grey-out of a silent
robot. Writes docs/img/live.png (the README's screenshot)."""

import os
import socket
import statistics
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from llrr.live import packet
from llrr.live.feed import build_feed
from llrr.live.session import RepCounter
from llrr.simulation import load_scenario, simulate
from llrr.workflows import calibrate_recording, nominal_parameters

from live_helpers import ROOT, LiveServer

CHROMIUM = "/usr/bin/chromium"
ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
        "--disable-background-networking", "--disable-component-update", "--disable-sync"]
SCREENSHOT = ROOT / "docs" / "img" / "live.png"

pytestmark = pytest.mark.skipif(not os.path.exists(CHROMIUM), reason="Debian's chromium is not installed")


@pytest.fixture(scope="module")
def squat(tmp_path_factory):
    """A 24 s squat and the calibration of the same (simulated) patient, as a clinic would have them."""
    d = tmp_path_factory.mktemp("livebrowser")
    rec = simulate(load_scenario("squat").model_copy(update={"duration_s": 24.0}))
    rec.save(d / "squat.csv")
    calibrate_recording(simulate(load_scenario("calibration"))).save(d / "cal.json")
    return d, rec


@pytest.fixture
def page(tmp_path):
    from playwright.sync_api import sync_playwright

    with sync_playwright() as pw:
        ctx = pw.chromium.launch_persistent_context(str(tmp_path / "profile"), executable_path=CHROMIUM, args=ARGS,
                                                    headless=True, viewport={"width": 1500, "height": 900},
                                                    timeout=60_000)
        try:
            pg = ctx.new_page()
            pg.set_default_timeout(20_000)
            pg.llrr_errors = []
            pg.on("console", lambda m: pg.llrr_errors.append(m.text) if m.type == "error" else None)
            pg.on("pageerror", lambda e: pg.llrr_errors.append(str(e)))
            pg.on("requestfailed", lambda r: pg.llrr_errors.append(f"request failed: {r.url}"))
            yield pg
        finally:
            ctx.close()


def _values(pg):
    return pg.evaluate("""() => [...document.querySelectorAll('.joint')].map(j => ({
        text: j.querySelector('.num').textContent, seq: j.querySelector('.num').dataset.seq,
        status: j.dataset.status, border: getComputedStyle(j).borderTopColor}))""")


@pytest.mark.slow
def test_page_follows_a_replayed_squat(squat, page, tmp_path):
    d, rec = squat
    speed = 4.0
    # what the page must show: the same feed, offline, over the same samples
    p, subject = nominal_parameters(rec)
    # the KF on the patient's calibration (docs/estimators.md): the number the page shows follows the truth
    feed = build_feed("KF", calibration=d / "cal.json", nominal=p, subject=subject, sample_period=rec.sample_period).feed
    ref = np.empty((rec.n_samples, 3))
    ok = np.zeros(rec.n_samples, bool)
    for k in range(rec.n_samples):
        _, disp, ok[k], _ = feed.step(rec.q[k], rec.dq[k], rec.tau_a[k], rec.time[k])
        ref[k] = disp
    reps = RepCounter(np.radians(20.0))
    for x in rec.q[:, 1]:
        reps.update(x)
    assert reps.count >= 1
    with LiveServer(["--replay", d / "squat.csv", "--speed", speed, "--method", "KF", "--calibration", d / "cal.json",
                     "--log", tmp_path / "s.csv"],
                    cwd=tmp_path) as srv:
        page.goto(srv.url)
        page.wait_for_function("() => window.llrr && window.llrr.state && window.llrr.state.valid", timeout=20_000)
        seen = []
        for _ in range(12):
            page.wait_for_timeout(150)
            v = _values(page)
            assert len({x["seq"] for x in v}) == 1  # one sample shown for the three joints
            seq = int(v[0]["seq"])
            if not ok[seq]:
                continue
            shown = [float(x["text"]) for x in v]
            np.testing.assert_allclose(shown, ref[seq], atol=0.051, err_msg=f"sample {seq}")
            if rec.time[seq] > 6.0:  # after the 5 s step: within 1 N m of the patient's true torque
                np.testing.assert_allclose(shown[:2], rec.tau_int[seq, :2], atol=1.0)
            seen.append((seq, shown))
        assert len(seen) >= 8 and [s for s, _ in seen] == sorted(s for s, _ in seen)
        assert len({tuple(x) for _, x in seen}) >= 6  # the values move with the squat
        # the physiotherapist sets the hip's band below its torque: red
        hip = page.locator("#joint-hip")
        hip.locator(".target").fill("2")
        hip.locator(".tol").fill("10")
        hip.locator("button[type=submit]").click()
        page.wait_for_function("() => document.querySelector('#joint-hip').dataset.status === 'out'", timeout=5_000)
        assert _values(page)[0]["border"] == "rgb(214, 40, 40)"
        assert float(_values(page)[0]["text"]) > 2.4
        page.wait_for_timeout(400)
        SCREENSHOT.parent.mkdir(parents=True, exist_ok=True)
        page.screenshot(path=str(SCREENSHOT))
        # the end of the replay: summary, repetitions, download
        page.wait_for_function("() => window.llrr.summary !== null", timeout=(24.0 / speed + 15) * 1000)
        assert page.locator("#summary").is_visible()
        assert int(page.locator("#reps").text_content()) == reps.count
        assert page.locator("#summary").text_content().count(f"{reps.count} repetitions") == 1
        href = page.locator("#download").get_attribute("href")
        r = page.request.get(srv.base + href)
        assert r.status == 200 and r.text().count("\n") == rec.n_samples + 1
        summary = page.evaluate("() => window.llrr.summary")
        assert summary["samples"] == rec.n_samples and summary["repetitions"] == reps.count
        assert summary["joints"][0]["in_band_share"] == 0.0  # the hip was never within 2 N m +- 10 %
    assert page.llrr_errors == []
    assert SCREENSHOT.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


@pytest.mark.slow
def test_latency_at_1khz_and_grey_when_the_robot_stops(squat, page, tmp_path):
    d, rec = squat
    seconds = 5.0
    n = int(seconds * 1000)
    with LiveServer(["--udp", "127.0.0.1:0", "--method", "NDO", "--height", "1.75", "--mass", "70",
                     "--log", tmp_path / "s.csv"], cwd=tmp_path) as srv:
        page.goto(srv.url)
        page.wait_for_function("() => window.llrr && window.llrr.messages > 2")
        assert page.evaluate("() => window.llrr.stale")  # nothing received yet: grey
        sent = np.zeros(n)

        def sender():
            sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            start = time.monotonic()
            for k in range(n):
                wait = start + 1e-3 * k - time.monotonic()
                if wait > 0:
                    time.sleep(wait)
                sent[k] = time.time() * 1e3  # the page stamps with Date.now(): the same clock
                sock.sendto(packet.encode(k, rec.time[k], rec.q[k], rec.tau_a[k], rec.dq[k]), srv.udp_addr)

        th = threading.Thread(target=sender, daemon=True)
        th.start()
        th.join(timeout=seconds + 10)
        assert not th.is_alive()
        last_send = sent[-1]
        rate = (n - 1) / ((sent[-1] - sent[0]) / 1e3)
        page.wait_for_timeout(600)
        rec_pg = page.evaluate("() => window.llrr.latency")
        grey = page.evaluate("() => window.llrr.greyAt")
        ungrey = page.evaluate("() => window.llrr.ungreyAt")
        state = page.evaluate("() => window.llrr.state")
        assert state["counts"]["accepted"] == n and not state["counts"]["dropped"]
    assert 950 <= rate <= 1050, rate
    seqs = np.array([s for s, _ in rec_pg])
    shown = np.array([t for _, t in rec_pg])
    # each sample's latency: from its sendto to the first frame that shows it or a newer one
    k = np.arange(1000, n)  # after the first second (the page settles)
    first = np.searchsorted(seqs, k, side="left")
    assert first.max() < len(seqs)
    lat = shown[first] - sent[k]
    med = float(np.median(lat))
    print(f"latency UDP -> page at {rate:.0f} Hz: median {med:.1f} ms, 95th percentile "
          f"{np.percentile(lat, 95):.1f} ms, max {lat.max():.1f} ms over {lat.size} samples")
    assert med <= 100.0, med
    # grey while silent, and only then: at the start, and after the last sample within 200 ms
    assert len(ungrey) == 1 and len(grey) == 1, (grey, ungrey)
    assert ungrey[0] < sent[300]
    assert 0 < grey[0] - last_send <= 200.0, grey[0] - last_send
    assert page.llrr_errors == []


ATTACK_PAGE = """<!doctype html><html><body><script>
const out = window.out = {messages: 0, closed: null, opened: false, fetched: null};
const ws = new WebSocket("ws://127.0.0.1:%(port)d/ws");
ws.onopen = () => { out.opened = true;
  ws.send(JSON.stringify({type: "band", joint: 0, target: 5, tolerance: 0.1}));
  ws.send(JSON.stringify({type: "end"})); };
ws.onmessage = () => { out.messages += 1; };
ws.onclose = (e) => { out.closed = e.code; };
fetch("http://127.0.0.1:%(port)d/summary.json").then((r) => r.text()).then((t) => { out.fetched = t; })
  .catch(() => { out.fetched = "refused"; });
</script></body></html>"""


@pytest.mark.slow
def test_a_page_of_another_origin_can_neither_read_nor_control_the_session(page, tmp_path):
    """Issue 18, case 11, in a real browser: a page of another origin (another port of 127.0.0.1) opens the
    session's WebSocket, sets the hip's band, ends the session and fetches /summary.json: it reads nothing and
    changes nothing (no token, loopback: the default)."""
    import json
    from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer

    from live_helpers import ws_messages

    with LiveServer(["--udp", "127.0.0.1:0", "--method", "NDO", "--height", "1.75", "--mass", "70",
                     "--log", tmp_path / "s.csv"], cwd=tmp_path) as srv:
        port = int(srv.base.rsplit(":", 1)[1])
        html = (ATTACK_PAGE % {"port": port}).encode()

        class Attack(BaseHTTPRequestHandler):
            def do_GET(self):
                self.send_response(200)
                self.send_header("Content-Type", "text/html")
                self.end_headers()
                self.wfile.write(html)

            def log_message(self, *a):
                pass

        evil = ThreadingHTTPServer(("127.0.0.1", 0), Attack)
        threading.Thread(target=evil.serve_forever, daemon=True).start()
        try:
            page.goto(f"http://127.0.0.1:{evil.server_address[1]}/")
            page.wait_for_function("() => (window.out.closed !== null || window.out.messages > 0) && "
                                   "window.out.fetched !== null", timeout=15_000)
            page.wait_for_timeout(300)
            out = page.evaluate("() => window.out")
        finally:
            evil.shutdown()
        assert out["messages"] == 0 and not out["opened"] and out["fetched"] == "refused", out
        got = []  # playwright's sync API holds this thread's event loop: read the state from another thread
        th = threading.Thread(target=lambda: got.append(ws_messages(srv.base.replace("http://", "ws://") + "/ws",
                                                                    timeout=10)[-1]))
        th.start()
        th.join(timeout=20)
        m = got[0]
        assert m["bands"] == [None, None, None] and not m["ended"], json.dumps(m)[:300]
        assert m["counts"]["refused_clients"] >= 2


# -- any robot: one card per joint (issue 19) ------------------------------------------------------------------------
def _cards(pg):
    return pg.evaluate("""() => [...document.querySelectorAll('#joints .joint')].map(j => ({
        id: j.id, name: j.querySelector('.jname').textContent, seq: j.querySelector('.num').dataset.seq,
        value: j.querySelector('.num').dataset.value, text: j.querySelector('.num').textContent,
        status: j.dataset.status, top: Math.round(j.getBoundingClientRect().top)}))""")


def _live_cards(page, session, datagrams, log_path, n_cards):
    """Serve ``session`` in-process (127.0.0.1), stream ``datagrams`` at 1 kHz while the page is open; returns the
    cards seen live (name, seq and value of each, several times) and the session log."""
    from live_helpers import InProcessLive
    from llrr.live.log import read_session

    seen = []
    with InProcessLive(session) as srv:
        th = threading.Thread(target=srv.send, args=(datagrams,), daemon=True)
        th.start()
        page.goto(srv.base + "/")
        page.wait_for_function(f"() => document.querySelectorAll('#joints .joint').length === {n_cards} && "
                               "window.llrr.state && window.llrr.state.valid", timeout=15_000)
        for _ in range(8):  # bounded: 8 looks while the robot sends
            cards = _cards(page)
            if th.is_alive() and cards[0]["seq"]:
                seen.append(cards)
            page.wait_for_timeout(100)
        th.join(timeout=30)
        assert not th.is_alive()
        session.end("test")
        page.wait_for_function("() => window.llrr.summary !== null", timeout=10_000)
        summary = page.evaluate("() => window.llrr.summary")
        r = page.request.get(srv.base + "/session.csv")
        assert r.status == 200
    df = read_session(log_path)
    assert r.text() == log_path.read_text()
    return seen, summary, df


def _check_shown(seen, df, n):
    """Each card shows, for the sample it names, the display value the log holds (to full precision), all cards
    one sample."""
    assert len(seen) >= 4
    by_seq = df.set_index("seq")
    n_valid = 0
    for cards in seen:
        seqs = {c["seq"] for c in cards}
        assert len(seqs) == 1 and len(cards) == n, cards
        seq = int(seqs.pop())
        row = by_seq.loc[seq]
        n_valid += bool(row["valid"])
        for j, c in enumerate(cards):
            x = row[f"display{j + 1}"]
            if row["valid"]:
                assert float(c["value"]) == x and c["text"] == f"{x:.1f}", (seq, j, c)
            else:  # visibly absent
                assert c["text"] == "–" and c["value"] == "", (seq, j, c)
    assert n_valid >= 4
    assert len({tuple(c["value"] for c in cards) for cards in seen}) >= 3  # the values move


def test_one_card_per_joint_for_a_four_joint_robot(page, tmp_path):
    from live_helpers import double_setup, double_stream
    from llrr.live.log import SessionLog
    from llrr.live.session import Session

    setup = double_setup()
    log = tmp_path / "four.csv"
    session = Session(setup, SessionLog(log, setup.sidecar()), rep_joint=2)
    t, q, dq, tau = double_stream(2500)
    datagrams = [packet.encode_n(k, t[k], q[k], tau[k], dq[k]) for k in range(2500)]
    seen, summary, df = _live_cards(page, session, datagrams, log, 4)
    names = ["hip_abduction", "hip", "knee", "ankle"]
    assert [c["name"] for c in seen[0]] == names and [c["id"] for c in seen[0]] == [f"joint-{x}" for x in names]
    assert len({c["top"] for c in seen[0]}) == 1  # the four in one row
    _check_shown(seen, df, 4)
    assert [f"display{j}" for j in (1, 2, 3, 4)] == [c for c in df.columns if c.startswith("display")]
    assert [j["joint"] for j in summary["joints"]] == names
    assert page.locator("#summary th", has_text="hip_abduction").count() == 1
    assert page.llrr_errors == []


def test_the_three_joint_page_is_unchanged(page, tmp_path):
    from live_helpers import double_stream
    from llrr.live.log import SessionLog
    from llrr.live.session import Session
    from llrr.parameters import Parameters

    setup = build_feed("NDO", nominal=Parameters.table2())
    log = tmp_path / "three.csv"
    session = Session(setup, SessionLog(log, setup.sidecar()))
    t, q, dq, tau = double_stream(2500, n=3)
    q = q + [0.0, -0.5, 0.5]  # within the paper robot's ranges
    datagrams = [packet.encode(k, t[k], q[k], tau[k], dq[k]) for k in range(2500)]  # version 1, as today
    seen, summary, df = _live_cards(page, session, datagrams, log, 3)
    assert [(c["id"], c["name"]) for c in seen[0]] == [("joint-hip", "hip"), ("joint-knee", "knee"),
                                                        ("joint-ankle", "ankle")]
    assert len({c["top"] for c in seen[0]}) == 1  # three columns, as before
    _check_shown(seen, df, 3)
    assert list(df.columns[:10]) == ["time", "q1", "q2", "q3", "dq1", "dq2", "dq3", "tau_a1", "tau_a2", "tau_a3"]
    assert [j["joint"] for j in summary["joints"]] == ["hip", "knee", "ankle"]
    assert page.llrr_errors == []
