"""The live feed: fan-out rules, and `serve` end to end over real sockets (WebSocket and MAVLink on loopback)."""
from __future__ import annotations

import asyncio
import csv
import json
import socket
import threading
import time

import numpy as np
import pytest

from conftest import BUNDLED_PX4LOG
from navfuse.feed.hub import ClientState, SubscribeError, parse_client_message
from navfuse.feed.server import ServeError, check_bind, serve


def _free_port(kind=socket.SOCK_STREAM) -> int:
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_decimation_and_drop_oldest():
    c = ClientState(max_queue=3, rate_hz={"pose": 10.0})
    queued = [c.offer({"type": "pose", "t": 0.01 * k}) for k in range(100)]  # 1 s at 100 Hz
    assert sum(queued) == 10  # one per 0.1 s of message time
    assert len(c.queue) == 3 and c.dropped == 7  # nobody read: the oldest went, counted
    assert [m["t"] for m, _ in c.queue] == pytest.approx([0.7, 0.8, 0.9])  # offered unserialised: dicts
    c.kinds = {"event"}
    assert not c.offer({"type": "pose", "t": 5.0})


def test_client_messages_are_checked():
    assert parse_client_message('{"type": "subscribe", "kinds": ["pose"], "rate_hz": {"pose": 5}}') == \
        {"kinds": ["pose"], "rate_hz": {"pose": 5.0}}
    for bad in ("not json", '{"type": "arm"}', '{"type": "subscribe", "kinds": ["motors"]}',
                '{"type": "subscribe", "rate_hz": {"pose": -1}}', "[1, 2]"):
        with pytest.raises(SubscribeError):
            parse_client_message(bad)


def test_a_network_bind_needs_a_token():
    with pytest.raises(ServeError, match="--token"):
        check_bind("0.0.0.0", None)
    check_bind("0.0.0.0", "s3cret")
    check_bind("127.0.0.1", None)


def _offline_rows(tmp_path):
    from navfuse.replay import replay

    replay(str(BUNDLED_PX4LOG), str(tmp_path / "offline"))
    with open(tmp_path / "offline" / "trajectory.csv", newline="") as f:
        return list(csv.DictReader(f))


def test_serve_end_to_end_matches_the_offline_replay(tmp_path):
    """The bundled real log served as fast as it goes: every pose as the offline replay wrote it; ODOMETRY out."""
    import websockets
    from pymavlink import mavutil

    ws_port, mav_port = _free_port(), _free_port(socket.SOCK_DGRAM)
    from pymavlink.dialects.v20 import common as mavlink2

    listener = mavutil.mavlink_connection(f"udpin:127.0.0.1:{mav_port}")
    listener.mav = mavlink2.MAVLink(listener)  # a MAVLink 2 parser
    received, errors, refused = [], [], []
    odo, stop = [], threading.Event()

    def collect():  # a ground station reading as the messages come (a UDP buffer holds only so many)
        while not stop.is_set():
            msg = listener.recv_match(type="ODOMETRY", blocking=True, timeout=0.2)
            if msg is not None:
                odo.append(msg)

    reader = threading.Thread(target=collect)
    reader.start()

    async def client():
        async with websockets.connect(f"ws://127.0.0.1:{ws_port}/") as ws:
            await ws.send(json.dumps({"type": "subscribe", "kinds": ["pose", "event"], "rate_hz": {"pose": 1000}}))
            await ws.send("hello?")  # malformed: answered, counted, nothing else happens
            async for text in ws:
                m = json.loads(text)
                (errors if m["type"] == "error" else received).append(m)

    async def intruder():
        try:
            async with websockets.connect(f"ws://127.0.0.1:{ws_port}/?token=wrong") as ws:
                await ws.recv()
        except websockets.ConnectionClosed as e:
            refused.append(e.rcvd.code if e.rcvd else None)

    async def main():
        ready = asyncio.Event()
        task = asyncio.create_task(serve(str(BUNDLED_PX4LOG), port=ws_port, speed=0.0, token=None,
                                         mavlink_out=f"udpout:127.0.0.1:{mav_port}", max_queue=100_000,
                                         wait_for_clients=1, ready=ready))
        await ready.wait()
        await client()
        return await task

    stats = asyncio.run(main())
    time.sleep(0.5)
    stop.set()
    reader.join()
    rows = _offline_rows(tmp_path)
    poses = [m for m in received if m["type"] == "pose"]
    assert stats["dropped"] == 0 and len(poses) == len(rows) == stats["poses"]
    for m, r in zip(poses[::50], rows[::50]):
        assert m["t"] == pytest.approx(float(r["t"]), abs=1e-6)
        assert m["lat"] == pytest.approx(float(r["lat"]), abs=1e-9) and m["lon"] == pytest.approx(float(r["lon"]),
                                                                                                  abs=1e-9)
        assert np.allclose(m["enu"], [float(r[c]) for c in "enu"], atol=1e-4)  # the CSV's 4 decimals
        assert m["gnss_state"] == r["gnss_state"]
    assert any(m["type"] == "event" and m["kind"] == "initialised" for m in received)
    from jsonschema import Draft202012Validator

    from navfuse.feed.hub import SCHEMA_DIR

    schemas = {k: Draft202012Validator(json.loads((SCHEMA_DIR / f"{k}.v1.json").read_text()))
               for k in ("pose", "event", "error", "subscribe")}
    for m in received[::10] + [m for m in received if m["type"] == "event"] + errors:
        schemas[m["type"]].validate(m)
    schemas["subscribe"].validate({"type": "subscribe", "kinds": ["pose", "event"], "rate_hz": {"pose": 1000}})
    assert len(errors) == 1 and "not JSON" in errors[0]["detail"] and stats["bad_messages"] == 1
    # ODOMETRY: parsed by pymavlink, >= 4 Hz of log time, the feed's position in NED
    assert len(odo) == stats["odometry_sent"] > 0
    span = (odo[-1].time_usec - odo[0].time_usec) * 1e-6
    assert (len(odo) - 1) / span >= 4.0
    by_t = {round(m["t"], 6): m for m in poses}
    o = odo[len(odo) // 2]
    p = by_t[round(o.time_usec * 1e-6, 6)]
    assert [o.x, o.y, o.z] == pytest.approx([p["enu"][1], p["enu"][0], -p["enu"][2]], abs=1e-3)
    assert o.get_srcSystem() == 42

    # a wrong token is refused
    async def with_token():
        ready = asyncio.Event()
        task = asyncio.create_task(serve(str(BUNDLED_PX4LOG), port=ws_port, speed=0.0, token="s3cret",
                                         wait_for_clients=0, ready=ready))
        await ready.wait()
        await intruder()
        return await task

    stats2 = asyncio.run(with_token())
    assert refused == [4001] and stats2["refused"] == 1
