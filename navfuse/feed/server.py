"""`navfuse serve LOG`: a log replayed in (scaled) real time through the Navigator, published live.

One asyncio process: the producer reads the log, paces it to ``speed`` times
real time (0: as fast as it goes), steps the estimator and publishes every
output (``pose``) and every new estimator event (``event``) to the
:class:`~navfuse.feed.hub.Hub`, and optionally ODOMETRY over MAVLink. Each
WebSocket client has its own writer task that drains its own bounded queue:
the producer never awaits a client.

Security: binds to 127.0.0.1 by default; another address needs a token, and
clients present it as ``?token=...`` in the URL (a wrong or missing one closes
the connection with code 4001). The feed is output-only: the only message a
client may send is ``subscribe``; anything else is answered with an ``error``
message and counted.
"""
from __future__ import annotations

import asyncio
import json
import time
from typing import Optional
from urllib.parse import parse_qs, urlparse

import numpy as np

from navfuse.feed.hub import SCHEMA_VERSION, Hub, SubscribeError, parse_client_message, pose_message

LOOPBACK = ("127.0.0.1", "localhost", "::1")


class ServeError(ValueError):
    pass


def check_bind(bind: str, token: Optional[str]) -> None:
    if bind not in LOOPBACK and not token:
        raise ServeError(f"binding to {bind} opens the feed to the network: give --token (clients then connect "
                         f"with ?token=...)")


class FeedServer:
    def __init__(self, hub: Hub, token: Optional[str] = None):
        self.hub = hub
        self.token = token
        self.wakes: dict = {}
        self.refused = 0
        self.done = asyncio.Event()

    def wake_all(self) -> None:
        for w in self.wakes.values():
            w.set()

    async def handler(self, ws) -> None:
        query = parse_qs(urlparse(ws.request.path).query)
        if self.token is not None and query.get("token", [None])[0] != self.token:
            self.refused += 1
            await ws.close(code=4001, reason="bad or missing token")
            return
        c = self.hub.add()
        wake = self.wakes[c] = asyncio.Event()

        async def read() -> None:
            async for text in ws:
                try:
                    sub = parse_client_message(text)
                except SubscribeError as e:
                    c.bad_messages += 1
                    c.queue.append(({"type": "error", "v": SCHEMA_VERSION, "detail": str(e)}, None))
                    wake.set()
                    continue
                c.kinds = set(sub["kinds"])
                c.rate_hz.update(sub["rate_hz"])

        async def write() -> None:
            while True:
                while c.queue:
                    msg, t_in = c.queue.popleft()
                    await ws.send(msg if isinstance(msg, str) else json.dumps(msg))
                    c.sent += 1
                    if t_in is not None:
                        c.latency_ms.append((time.perf_counter() - t_in) * 1e3)
                if self.done.is_set():
                    return
                await wake.wait()
                wake.clear()

        reader = asyncio.create_task(read())
        try:
            await write()
        except Exception:  # the client went away mid-send: its queue goes with it
            pass
        finally:
            reader.cancel()
            self.hub.remove(c)
            self.wakes.pop(c, None)
        await ws.close()


async def produce(log: str, hub: Hub, server: FeedServer, speed: float, config=None, attacks=(),
                  odometry=None) -> dict:
    """Replay ``log`` through the Navigator into ``hub``; returns counts."""
    from navfuse.fusion.config import NavigatorConfig
    from navfuse.gnss.attacks import apply_attacks
    from navfuse.io.mavlink import LogReader
    from navfuse.replay import make_estimator
    from navfuse.types import StreamEvent

    est = make_estimator("navfuse", config or NavigatorConfig())
    loop = asyncio.get_running_loop()
    t0_log = None
    wall0 = loop.time()
    n_events = 0
    poses = 0
    last_yield = time.perf_counter()
    for rec in apply_attacks(LogReader(log), list(attacks)):
        if t0_log is None:
            t0_log = rec.t
        if speed > 0:
            delay = (rec.t - t0_log) / speed - (loop.time() - wall0)
            if delay > 0:
                await asyncio.sleep(delay)
        elif time.perf_counter() - last_yield > 0.005:
            await asyncio.sleep(0)  # as fast as it goes: let the writers run now and then
            last_yield = time.perf_counter()
        if isinstance(rec, StreamEvent):
            continue
        t_in = time.perf_counter()
        produced = False
        for sol in est.step(rec):
            hub.publish(pose_message(sol), t_in)
            poses += 1
            produced = True
            if odometry is not None:
                odometry.offer(sol)
        while n_events < len(est.events):
            e = est.events[n_events]
            hub.publish({"type": "event", "v": SCHEMA_VERSION, **e}, t_in)
            n_events += 1
        server.wake_all()
        if produced and speed > 0:
            await asyncio.sleep(0)  # in real time the writers send each pose before the next record
    est.finish()
    server.wake_all()
    return {"poses": poses, "events": n_events}


async def serve(log: str, bind: str = "127.0.0.1", port: int = 8765, speed: float = 1.0,
                token: Optional[str] = None, config=None, attacks=(), mavlink_out: Optional[str] = None,
                max_queue: int = 256, wait_for_clients: int = 0, exit_at_end: bool = True,
                ready: Optional[asyncio.Event] = None) -> dict:
    """Serve until the log ends (``exit_at_end``) or forever; ``wait_for_clients``: start when that many joined."""
    import websockets

    check_bind(bind, token)
    hub = Hub(max_queue)
    server = FeedServer(hub, token)
    odometry = None
    if mavlink_out:
        from navfuse.feed.mavlink_out import OdometrySender

        odometry = OdometrySender(mavlink_out)
    async with websockets.serve(server.handler, bind, port) as ws_server:
        if ready is not None:
            ready.set()
        while len(hub.clients) < wait_for_clients:
            await asyncio.sleep(0.01)
        try:
            counts = await produce(log, hub, server, speed, config, attacks, odometry)
        finally:
            server.done.set()  # the writers finish their queues and close, also when the producer failed
            server.wake_all()
        if not exit_at_end:
            await asyncio.Future()
        while any(c.queue for c in hub.clients):  # let the writers flush
            await asyncio.sleep(0.01)
        ws_server.close()
    lat = [x for per in hub.latencies_ms for x in per]
    latency = {"p50": float(np.percentile(lat, 50)), "p95": float(np.percentile(lat, 95)),
               "per_client_p95": [float(np.percentile(per, 95)) if per else None for per in hub.latencies_ms]} \
        if lat else {}
    return {**counts, **hub.stats(), "latency_ms": latency, "refused": server.refused,
            "odometry_sent": odometry.sent if odometry is not None else 0}
