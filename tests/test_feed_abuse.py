"""The live feed under abuse: who may connect (token, Host, Origin), and what hostile clients cannot do.

Real sockets on loopback: the WebSocket and HTTP side of ``serve``, the ODOMETRY link to a listening
"vehicle". The rules themselves (:mod:`navfuse.feed.access`) are checked as pure functions first.
"""
from __future__ import annotations

import asyncio
import json
import socket
import threading

import pytest
from conftest import BUNDLED_PX4LOG, free_port
from hypothesis import given, settings
from hypothesis import strategies as st

from navfuse.feed import access, server
from navfuse.feed.access import host_allowed, origin_allowed, presented_token, token_matches
from navfuse.feed.hub import Hub, SubscribeError, parse_client_message
from navfuse.feed.server import ServeError, check_bind, serve

TOKEN = "feed-token-for-tests-0123"


# ----------------------------------------------------------------------------------------------- the rules

def test_origin_rules():
    assert origin_allowed(None, "127.0.0.1:8765")  # not a browser
    assert origin_allowed("http://127.0.0.1:8765", "127.0.0.1:8765")  # our own page
    assert origin_allowed("http://LOCALHOST:8765", "localhost:8765")
    assert not origin_allowed("https://evil.example", "127.0.0.1:8765")
    assert not origin_allowed("http://127.0.0.1:9999", "127.0.0.1:8765")  # another local server's page
    assert not origin_allowed("null", "127.0.0.1:8765")  # a file:// page
    assert not origin_allowed("http://127.0.0.1:8765", None)
    assert origin_allowed("http://localhost:3000/", "127.0.0.1:8765", ["http://localhost:3000"])
    assert origin_allowed("https://evil.example", "127.0.0.1:8765", ["*"])


def test_host_rules():
    for host in ("127.0.0.1:8765", "localhost:8765", "[::1]:8765", "127.0.0.2", None):
        assert host_allowed(host, "127.0.0.1")
    for host in ("evil.example:8765", "192.168.1.4:8765", "[2001:db8::1]:8765", "localhost.evil.example"):
        assert not host_allowed(host, "127.0.0.1")
    assert host_allowed("ground-station.local:8765", "0.0.0.0")  # a network bind: the token guards it


@given(st.text(max_size=40), st.text(min_size=1, max_size=40))
def test_token_comparison_is_equality(presented, token):
    assert token_matches(presented, token) == (presented == token)


def test_the_token_is_found_in_a_header_or_the_url_and_must_be_long():
    assert presented_token("/feed?token=abc", {}) == "abc"
    assert presented_token("/feed?token=abc", {"Authorization": "Bearer xyz"}) == "xyz"
    assert presented_token("/feed", {"Authorization": "Basic xyz"}) is None
    assert access.token_of_message('{"type": "auth", "token": "t"}') == "t"
    assert access.token_of_message(b'{"type": "auth", "token": "t"}') is None
    assert access.token_of_message('{"type": "subscribe"}') is None
    with pytest.raises(ServeError, match="at least 16"):
        check_bind("0.0.0.0", "short")
    with pytest.raises(ServeError, match="printable"):
        check_bind("127.0.0.1", "a token with spaces in it")


@settings(max_examples=300, deadline=None)
@given(st.one_of(st.text(max_size=300), st.binary(max_size=300),
                 st.recursive(st.none() | st.booleans() | st.floats() | st.text(max_size=5),
                              lambda c: st.lists(c, max_size=4) | st.dictionaries(st.text(max_size=6), c, max_size=4))
                 .map(json.dumps)))
def test_any_client_message_is_a_subscription_or_a_subscribe_error(text):
    try:
        sub = parse_client_message(text)
    except SubscribeError:
        return
    assert set(sub) == {"kinds", "rate_hz"} and all(0 < r <= 1000 for r in sub["rate_hz"].values())


def test_a_deeply_nested_message_is_a_subscribe_error():
    with pytest.raises(SubscribeError, match="deep"):
        parse_client_message("[" * 4000)


# ----------------------------------------------------------------------------------------------- over sockets

def _http(port: int, raw: bytes, timeout: float = 5.0) -> bytes:
    """What the server answers to ``raw`` bytes on a fresh TCP connection (b"" when it just closes)."""
    with socket.create_connection(("127.0.0.1", port), timeout=timeout) as s:
        s.sendall(raw)
        got = b""
        try:
            while chunk := s.recv(65536):
                got += chunk
                if b"\r\n\r\n" in got and len(got) > 4096:
                    break
        except (ConnectionResetError, socket.timeout):
            pass
    return got


def _status(reply: bytes):
    line = reply.split(b"\r\n", 1)[0].split()
    return int(line[1]) if len(line) >= 2 and line[1].isdigit() else None


def _get(port: int, path: str, headers: str = "") -> bytes:
    return _http(port, f"GET {path} HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\n{headers}Connection: close\r\n\r\n".encode())


async def _open_server(port: int, **kw):
    """A feed on ``port`` whose source is a live link that stays silent: it serves until cancelled."""
    ready = asyncio.Event()
    task = asyncio.create_task(serve(f"udpin:127.0.0.1:{free_port(socket.SOCK_DGRAM)}", port=port, ready=ready,
                                     **kw))
    await ready.wait()
    return task


async def _answered(ws) -> str:
    """The type of the server's answer to a malformed message: "error" from a feed that let us in."""
    await ws.send("hello?")
    return json.loads(await asyncio.wait_for(ws.recv(), 10))["type"]


async def _close_code(ws) -> int:
    import websockets

    try:
        async for _ in ws:
            pass
    except websockets.ConnectionClosed:
        pass
    return ws.close_code


def test_who_may_connect(monkeypatch):
    """Token (URL, header, first message; wrong or silent: 4001), Host (DNS rebinding: 403), Origin
    (another site's page: 403; our own page: in), the client limit (503), paths outside the web folder."""
    import websockets

    monkeypatch.setattr(server, "AUTH_WAIT_S", 0.5)
    port = free_port()
    url = f"ws://127.0.0.1:{port}/feed"
    out = {}

    async def first_message_auth():
        async with websockets.connect(url) as ws:
            await ws.send(json.dumps({"type": "auth", "token": TOKEN}))
            return await _answered(ws)

    async def refused_handshake(**kw):
        try:
            async with websockets.connect(url + f"?token={TOKEN}", **kw):
                return None
        except websockets.InvalidStatus as e:
            return e.response.status_code

    async def main():
        task = await _open_server(port, token=TOKEN, max_clients=3)
        try:
            async with websockets.connect(url, additional_headers={"Authorization": f"Bearer {TOKEN}"}) as ws:
                out["header"] = await _answered(ws)
            async with websockets.connect(url + f"?token={TOKEN}", origin=f"http://127.0.0.1:{port}") as ws:
                out["own page"] = await _answered(ws)
            out["first message"] = await first_message_auth()
            async with websockets.connect(url + "?token=" + TOKEN[:-1] + "X") as ws:
                out["wrong"] = await _close_code(ws)
            async with websockets.connect(url) as ws:  # says nothing
                out["silent"] = await _close_code(ws)
            out["cross origin"] = await refused_handshake(origin="https://evil.example")
            async with websockets.connect(url + f"?token={TOKEN}") as a, \
                    websockets.connect(url + f"?token={TOKEN}") as b, websockets.connect(url + f"?token={TOKEN}"):
                await _answered(a), await _answered(b)
                out["over the limit"] = await refused_handshake()
            out["http"] = {p: await asyncio.to_thread(_get, port, p) for p in (
                f"/?token={TOKEN}", "/", f"/../../../etc/passwd?token={TOKEN}",
                f"/%2e%2e/%2e%2e/etc/passwd?token={TOKEN}", f"/frames/../../etc/passwd.jpg?token={TOKEN}",
                f"/frames/99999999999999999999999.jpg?token={TOKEN}", f"/web/index.html?token={TOKEN}")}
            out["rebinding"] = await asyncio.to_thread(
                _http, port, f"GET /?token={TOKEN} HTTP/1.1\r\nHost: evil.example:{port}\r\n\r\n".encode())
            out["two hosts"] = await asyncio.to_thread(
                _http, port, f"GET /?token={TOKEN} HTTP/1.1\r\nHost: 127.0.0.1\r\nHost: evil.example\r\n\r\n".encode())
            out["cross origin http"] = await asyncio.to_thread(
                _get, port, f"/colours.json?token={TOKEN}", "Origin: https://evil.example\r\n")
        finally:
            task.cancel()

    asyncio.run(asyncio.wait_for(main(), 60))
    assert out["header"] == out["own page"] == out["first message"] == "error"
    assert out["wrong"] == out["silent"] == 4001
    assert out["cross origin"] == 403 and out["over the limit"] == 503
    http = out["http"]
    assert _status(http[f"/?token={TOKEN}"]) == 200 and _status(http["/"]) == 403
    for path, reply in http.items():
        assert b"root:" not in reply, path
        if "etc/passwd" in path or "99999" in path or "/web/" in path:
            assert _status(reply) == 404, (path, reply[:80])
    assert _status(out["rebinding"]) == 403 and _status(out["two hosts"]) == 400
    assert _status(out["cross origin http"]) == 403


def test_hostile_clients_cost_the_others_nothing_and_never_reach_the_vehicle():
    """While 200 connections idle and others send floods, binary and oversized frames, deep JSON, absurd rates
    and garbage HTTP, a well-behaved client gets exactly the poses it gets alone, and the vehicle's link
    carries only navfuse's own messages (HEARTBEAT, ODOMETRY, GLOBAL_POSITION_INT)."""
    import websockets
    from pymavlink.dialects.v20 import common as mavlink2

    def run(hostile: bool):
        port, mav_port = free_port(), free_port(socket.SOCK_DGRAM)
        vehicle = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        vehicle.bind(("127.0.0.1", mav_port))
        vehicle.settimeout(0.2)
        datagrams, stop = [], threading.Event()

        def listen():
            while not stop.is_set():
                try:
                    datagrams.append(vehicle.recv(65536))
                except socket.timeout:
                    pass

        listener = threading.Thread(target=listen)
        listener.start()
        url = f"ws://127.0.0.1:{port}/feed"
        hub = Hub()
        seen = {}
        n_idle = 200 if hostile else 0

        async def good():
            poses = []
            async with websockets.connect(url) as ws:
                await ws.send(json.dumps({"type": "subscribe", "kinds": ["pose"], "rate_hz": {"pose": 20}}))
                async for text in ws:
                    poses.append(json.loads(text)["t"])
            return poses

        async def idle(i):
            async with websockets.connect(url) as ws:
                await ws.send(json.dumps({"type": "subscribe", "kinds": ["event"], "rate_hz": {"pose": 1}}))
                return await _close_code(ws)

        async def flood():  # 2000 subscriptions, alternating, never reading
            async with websockets.connect(url, max_queue=1) as ws:
                for i in range(2000):
                    await ws.send(json.dumps({"type": "subscribe", "kinds": ["pose", "fix"][: 1 + i % 2],
                                              "rate_hz": {"pose": 1 + i % 1000}}))
                await asyncio.sleep(1.0)
            return "ok"

        async def bad_messages():  # garbage past the limit: closed with 1008
            async with websockets.connect(url) as ws:
                await ws.send(b"\x00\x01binary MAVLink? \xfd\x09")
                await ws.send("[" * 3000)
                await ws.send(json.dumps({"type": "subscribe", "rate_hz": {"pose": 1e12}}))
                for i in range(200):
                    await ws.send(f"garbage {i}")
                errors = []
                try:
                    async for text in ws:
                        m = json.loads(text)
                        if m["type"] == "error":
                            errors.append(m["detail"])
                except websockets.ConnectionClosed:
                    pass
                return ws.close_code, errors[:3]

        async def oversized():
            async with websockets.connect(url, max_size=None) as ws:
                await ws.send("x" * 100_000)
                return await _close_code(ws)

        async def command_to_vehicle():  # a MAVLink COMMAND_LONG (disarm) sent as text and as binary
            mav = mavlink2.MAVLink(None, srcSystem=255, srcComponent=190)
            packet = mav.command_long_encode(1, 1, 400, 0, 0, 21196, 0, 0, 0, 0, 0).pack(mav)
            async with websockets.connect(url) as ws:
                await ws.send(packet)
                await ws.send(packet.decode("latin-1"))
                await ws.send(json.dumps({"type": "subscribe", "kinds": ["pose"], "mavlink": list(packet)}))
                await asyncio.sleep(0.5)
            return "sent"

        async def garbage_http():
            replies = []
            for raw in (b"\x00\xff\xfe garbage\r\n\r\n", b"GET / HTTP/1.1\r\nX: " + b"a" * 200_000 + b"\r\n\r\n",
                        b"GET / HTTP/1.1\r\n", b"POST /feed HTTP/1.1\r\nHost: 127.0.0.1\r\nContent-Length: 5\r\n\r\nhello"):
                replies.append(_status(await asyncio.to_thread(_http, port, raw)))
            return replies

        async def main():
            ready = asyncio.Event()
            task = asyncio.create_task(serve(str(BUNDLED_PX4LOG), port=port, speed=0.0, ready=ready, hub=hub,
                                             wait_for_clients=1 + n_idle,
                                             mavlink_out=f"udpout:localhost:{mav_port}"))
            await ready.wait()
            good_task = asyncio.create_task(good())
            while not hub.clients:
                await asyncio.sleep(0.01)
            seen["good_state"] = hub.clients[0]
            others = [asyncio.create_task(idle(i)) for i in range(n_idle)]
            if hostile:
                others += [asyncio.create_task(c()) for c in (flood, bad_messages, oversized, command_to_vehicle,
                                                              garbage_http)]
                others.append(asyncio.create_task(flood()))
            stats = await task
            seen["others"] = await asyncio.gather(*others)
            seen["poses"] = await good_task
            return stats

        try:
            stats = asyncio.run(asyncio.wait_for(main(), 180))
        finally:
            stop.set()
        listener.join()
        vehicle.close()
        return stats, seen, datagrams

    clean_stats, clean, _ = run(False)
    stats, seen, datagrams = run(True)
    assert seen["poses"] == clean["poses"] and len(seen["poses"]) > 500
    assert seen["good_state"].dropped == 0
    idle_codes = seen["others"][:200]
    assert idle_codes == [1000] * 200  # each closed normally at the end of the feed
    flood1, (bad_code, errors), oversized_code, _, http_codes, flood2 = seen["others"][200:]
    assert flood1 == flood2 == "ok"
    assert bad_code == 1008 and "binary" in errors[0] and "deep" in errors[1] and "rate_hz" in errors[2]
    assert oversized_code == 1009
    assert all(c in (None, 400, 403, 405, 431, 413) for c in http_codes), http_codes
    # the vehicle hears navfuse's own messages and nothing else
    parser = mavlink2.MAVLink(None)
    msgs = [m for d in datagrams for m in (parser.parse_buffer(d) or [])]
    assert len(msgs) == sum(stats["mavlink_sent"].values()) and stats["mavlink_sent"] == clean_stats["mavlink_sent"]
    assert {(m.get_type(), m.get_srcSystem(), m.get_srcComponent()) for m in msgs} == \
        {(k, 42, 197) for k in ("ODOMETRY", "HEARTBEAT", "GLOBAL_POSITION_INT")}
    assert stats["bad_messages"] >= 100 and stats["clients"] == 0
