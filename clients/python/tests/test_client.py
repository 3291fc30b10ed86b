"""The subscriber and the echo command against a real Zenoh router on loopback (a Python zenoh session in
router mode; ci.sh runs them against a real navstack run). The payloads are the Rust golden vectors."""

import json
import os
import socket
import subprocess
import sys
import threading
import time

import pytest
import zenoh

from navstack_client import Estimate, Origin, dumps, open_session, subscribe
from navstack_client.client import key_expr, zenoh_config

import wire_writer as w
from test_golden import GOLDEN_ESTIMATE, GOLDEN_GRANT, GOLDEN_ORIGIN, GOLDEN_STATUS

MISSION = "pyclient-test"


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="module")
def router():
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    config = zenoh.Config()
    config.insert_json5("mode", '"router"')
    config.insert_json5("listen/endpoints", json.dumps([endpoint]))
    config.insert_json5("scouting/multicast/enabled", "false")
    session = zenoh.open(config)
    yield endpoint
    session.close()


def publish_until(endpoint, stop: threading.Event, samples, period=0.02, limit=10.0):
    """Publishes `samples` ((key, payload, attachment)) again and again, with origins numbered on, until
    `stop` (a subscriber may come up after the first ones)."""
    pub = open_session(endpoint)
    t0 = time.monotonic()
    seq = 0
    try:
        while not stop.is_set() and time.monotonic() - t0 < limit:
            for key, payload, make_attachment in samples:
                pub.put(key, payload, attachment=make_attachment(seq))
            seq += 1
            time.sleep(period)
    finally:
        pub.close()


def test_the_config_is_a_client_without_multicast_scouting():
    config = zenoh_config(["tcp/127.0.0.1:7447"])
    text = str(config)
    assert "tcp/127.0.0.1:7447" in text
    with pytest.raises(ValueError, match="needs a router"):
        zenoh_config([])


def test_key_expressions_are_under_the_mission_unless_absolute():
    assert key_expr(None, "m") == "navstack/m/**"
    assert key_expr("auv/*/estimate", "m") == "navstack/m/auv/*/estimate"
    assert key_expr("/auv/*/estimate", "m") == "navstack/m/auv/*/estimate"
    assert key_expr("navstack/other/truth/*", "m") == "navstack/other/truth/*"
    with pytest.raises(ValueError, match="navstack/m/auv//estimate"):
        key_expr("auv//estimate", "m")


def test_subscribe_yields_decoded_messages_with_their_origins(router):
    key = f"navstack/{MISSION}/auv/auv1/estimate"
    bad_key = f"navstack/{MISSION}/status/world-sim"
    samples = [
        (key, bytes.fromhex(GOLDEN_ESTIMATE), lambda seq: w.origin("localizer-auv1", 9, seq)),
        (bad_key, bytes([w.VERSION, 1]), lambda seq: w.origin("world-sim", 9, seq)),
    ]
    stop = threading.Event()
    session = open_session(router)
    got = []
    try:
        with subscribe(session, MISSION) as sub:
            publisher = threading.Thread(target=publish_until, args=(router, stop, samples))
            publisher.start()
            for received in sub:
                got.append(received)
                if len(got) >= 6:
                    break
            stop.set()
            publisher.join()
    finally:
        session.close()
    estimates = [r for r in got if r.key == key]
    bad = [r for r in got if r.key == bad_key]
    assert estimates and bad
    e = estimates[0]
    assert e.type_name == "Estimate" and isinstance(e.message, Estimate)
    assert e.message.ranges_accepted == 700
    assert e.origin == Origin("localizer-auv1", 9, e.origin.seq)
    assert e.line["msg"]["position_m"] == [10.0, 20.0]
    assert e.line["origin"]["sender"] == "localizer-auv1"
    b = bad[0]
    assert b.message is None and b.type_name == "NodeStatus"
    assert b.error.startswith("NodeStatus: malformed body")
    assert b.line["payload_hex"] == bytes([w.VERSION, 1]).hex()
    # The tally: what a stream's origin numbers skip is missed_before (0 for the first of a stream).
    assert estimates[0].missed_before == 0
    for before, after in zip(estimates, estimates[1:]):
        assert after.missed_before == after.origin.seq - before.origin.seq - 1


def test_a_callback_subscription_gets_them_on_its_thread(router):
    key = f"navstack/{MISSION}/sim/@grant/evaluator"
    stop = threading.Event()
    got = []
    done = threading.Event()

    def on(received):
        got.append(received)
        if len(got) >= 3:
            done.set()

    session = open_session(router)
    try:
        # A verbatim chunk: named, not matched by `**`.
        sub = subscribe(session, MISSION, "sim/@grant/evaluator", on)
        publisher = threading.Thread(
            target=publish_until,
            args=(router, stop, [(key, bytes.fromhex(GOLDEN_GRANT), lambda seq: w.origin("world-sim", 1, seq))]),
        )
        publisher.start()
        assert done.wait(10), "no grants within 10 s"
        stop.set()
        publisher.join()
        sub.close()
    finally:
        session.close()
    assert got[0].type_name == "Grant"
    assert got[0].line["t_ns"] == 30_000_000_000 and got[0].line["seq"] is None
    assert got[0].message.expect == (("acoustic/tx/beacon", 3),)


def test_the_echo_command_prints_lines_and_a_summary(router):
    key = f"navstack/{MISSION}/status/beacon-planner"
    stop = threading.Event()
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    echo = subprocess.Popen(
        [sys.executable, "-m", "navstack_client", "echo", "status/*", "--connect", router,
         "--mission", MISSION, "--count", "3"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
    )
    # The status golden vector, with the origin golden vector as its attachment (seq 300), then origins
    # numbered from 0.
    first = [True]

    def attachment(seq):
        if first[0]:
            first[0] = False
            return bytes.fromhex(GOLDEN_ORIGIN)
        return w.origin("beacon-planner", 5, seq)

    publisher = threading.Thread(
        target=publish_until, args=(router, stop, [(key, bytes.fromhex(GOLDEN_STATUS), attachment)])
    )
    publisher.start()
    try:
        out, err = echo.communicate(timeout=30)
    finally:
        stop.set()
        publisher.join()
        if echo.poll() is None:
            echo.kill()
    assert echo.returncode == 0, err
    lines = [json.loads(l) for l in out.splitlines()]
    assert len(lines) == 3
    for text, line in zip(out.splitlines(), lines):
        assert list(line) == ["key", "type", "t_ns", "seq", "origin", "msg", "error", "payload_hex",
                              "missed_before", "duplicate"]
        assert line["type"] == "NodeStatus" and line["t_ns"] == 7_200_000_000_000 and line["seq"] == 719
        assert line["msg"]["rejected"] == [["k", 3]]
        assert dumps(line) == text
    assert "message(s) on `navstack/pyclient-test/status/*`" in err


def test_the_echo_command_refuses_a_bad_key_expression():
    p = subprocess.run(
        [sys.executable, "-m", "navstack_client", "echo", "auv//x", "--connect", "tcp/127.0.0.1:1"],
        capture_output=True, text=True, timeout=30,
    )
    assert p.returncode == 2 and "is not a Zenoh key expression" in p.stderr
