"""`navfuse serve SOURCE`: a log replayed in (scaled) real time, or a live MAVLink link, through the
Navigator, published live.

One asyncio process: the producer takes records from the source (a log paced
to ``speed`` times real time, 0: as fast as it goes; or a live link read by a
thread), steps the estimator and publishes every output (``pose``), every new
estimator event (``event``) and, with camera frames, each frame's visual fix
(``fix``) and overlay primitives (``frame``) to the :class:`~navfuse.feed.hub.Hub`;
optionally ODOMETRY over MAVLink and ST 0601 KLV per frame. Each WebSocket
client has its own writer task that drains its own bounded queue: the
producer never awaits a client.

The same port serves the browser overlay page (``/``, from ``web/``), the
drawing colours (``/colours.json``) and the frames' images
(``/frames/SEQ.jpg``); the feed itself is the WebSocket at ``/feed``.

Security (the checks themselves are in :mod:`navfuse.feed.access`): binds to
127.0.0.1 by default; another address needs a token of at least 16 characters,
which clients show in the URL (``?token=``), an ``Authorization: Bearer``
header or a first WebSocket message ``{"type": "auth", "token": ...}``; a
wrong or missing one closes the connection with code 4001, an HTTP request
without it gets 403. Every request's ``Host`` must name loopback when bound
there, and a browser page's ``Origin`` must be the feed's own or one given in
``allow_origins``: a page on another site cannot read a loopback feed. At most
``max_clients`` WebSockets at once (503 beyond). The feed is output-only: the
only message a client may send is ``subscribe`` (text, at most 4 KiB); anything
else is answered with an ``error`` message through the client's bounded queue
and counted, and a client that sends :data:`MAX_BAD_MESSAGES` of them is
closed (1008). Nothing a client sends reaches the vehicle's link.
"""
from __future__ import annotations

import asyncio
import json
import math
import time
from pathlib import Path
from typing import Optional
from urllib.parse import urlparse

import numpy as np
import websockets
from websockets.datastructures import Headers
from websockets.http11 import Response
from websockets.protocol import State

from navfuse.ar.scene import COLOURS
from navfuse.feed.access import (AUTH_WAIT_S, AccessError, check_token, host_allowed, is_loopback, origin_allowed,
                                 presented_token, token_matches, token_of_message)
from navfuse.io.addresses import numeric_url
from navfuse.feed.hub import SCHEMA_VERSION, Hub, SubscribeError, parse_client_message, pose_message
from navfuse.feed.mavlink_out import MavlinkOut
from navfuse.fusion.estimator import make_estimator
from navfuse.gnss.attacks import apply_attacks
from navfuse.register.faults import CameraFaults
from navfuse.io.frames import load_image
from navfuse.io.logs import LogReader
from navfuse.io.logs.live import LiveReader, is_live_url
from navfuse.pipeline.config import RunConfig
from navfuse.pipeline.run import Pipeline, Sink

WEB_DIR = Path(__file__).with_name("web")
SPIN_S = 0.0015  # a paced record is awaited by timer up to this much before it is due, then by yielding
STATIC = {"/": ("index.html", "text/html; charset=utf-8"), "/index.html": ("index.html", "text/html; charset=utf-8"),
          "/overlay.js": ("overlay.js", "text/javascript; charset=utf-8")}
MAX_CLIENT_MESSAGE_BYTES = 4096  # a subscribe message is under 200 bytes
MAX_BAD_MESSAGES = 100
LIVE_QUEUE_RECORDS = 20_000  # records read from a live link, waiting for the estimator (about 100 s of IMU)


class ServeError(ValueError):
    pass


def check_bind(bind: str, token: Optional[str]) -> None:
    if not is_loopback(bind) and not token:
        raise ServeError(f"binding to {bind} opens the feed to the network: give a token (--token-file FILE or "
                         f"NAVFUSE_TOKEN; clients then connect with ?token=...)")
    try:
        check_token(token)
    except AccessError as e:
        raise ServeError(str(e)) from None


def _one_header(headers, name: str):
    """The header's value, None when absent; ValueError when it is given more than once."""
    values = headers.get_all(name)
    if len(values) > 1:
        raise ValueError(f"{name} given {len(values)} times")
    return values[0] if values else None


class FeedServer:
    def __init__(self, hub: Hub, token: Optional[str] = None, frames=None, bind: str = "127.0.0.1",
                 allow_origins=(), max_clients: int = 256):
        self.hub = hub
        self.token = token
        self.frames = frames  # FrameOutputs: the images of the frames published so far
        self.bind, self.allow_origins, self.max_clients = bind, tuple(allow_origins), max_clients
        self.http_requests = 0
        self.wakes: dict = {}
        self.refused = 0  # no or a wrong token
        self.refused_request = {"host": 0, "origin": 0, "full": 0}
        self.done = asyncio.Event()

    def _refusal(self, connection, request):
        """The response refusing a request for its Host or Origin; None when both are fine."""
        try:
            host, origin = _one_header(request.headers, "Host"), _one_header(request.headers, "Origin")
        except ValueError as e:
            self.refused_request["host"] += 1
            return connection.respond(400, f"{e}\n")
        if not host_allowed(host, self.bind):
            self.refused_request["host"] += 1
            return connection.respond(403, f"Host {host}: this feed answers to loopback names only\n")
        if not origin_allowed(origin, host, self.allow_origins):
            self.refused_request["origin"] += 1
            return connection.respond(403, f"Origin {origin}: not allowed (serve --allow-origin ORIGIN)\n")
        return None

    def wake_all(self) -> None:
        for w in self.wakes.values():
            w.set()

    async def http(self, connection, request):
        """Plain HTTP on the feed's port: the page, its colours, the frames' images; None lets a WebSocket in."""
        url = urlparse(request.path)
        refusal = self._refusal(connection, request)
        if refusal is not None:
            return refusal
        if request.headers.get("Upgrade", "").lower() == "websocket":
            if len(self.hub.clients) >= self.max_clients:
                self.refused_request["full"] += 1
                return connection.respond(503, f"{self.max_clients} clients already: try again later\n")
            return None  # the feed (the page asks for /feed; older clients for /); its token: handler
        self.http_requests += 1
        if self.token is not None and not token_matches(presented_token(request.path, request.headers), self.token):
            return connection.respond(403, "bad or missing token\n")
        body, ctype = None, None
        if url.path in STATIC:
            name, ctype = STATIC[url.path]
            body = (WEB_DIR / name).read_bytes()
        elif url.path == "/colours.json":
            body, ctype = json.dumps({k: list(v[::-1]) for k, v in COLOURS.items()}).encode(), "application/json"
        elif url.path.startswith("/frames/") and url.path.endswith(".jpg") and self.frames is not None:
            body, ctype = await asyncio.to_thread(self._frame_jpeg, url.path[len("/frames/"):-len(".jpg")]), \
                "image/jpeg"
        if body is None:
            return connection.respond(404, f"{url.path}: not here (the page is /, the feed /feed)\n")
        return Response(200, "OK", Headers([("Content-Type", ctype), ("Content-Length", str(len(body))),
                                            ("Cache-Control", "no-store")]), body)

    def _frame_jpeg(self, seq: str) -> Optional[bytes]:
        served = self.frames.served
        if not (seq.isascii() and seq.isdigit() and len(seq) <= 9) or int(seq) >= len(served):  # not "²", not 1e99
            return None
        frame = served[int(seq)]
        if frame.index is None and frame.path and frame.path.lower().endswith((".jpg", ".jpeg")):
            return Path(frame.path).read_bytes()
        import cv2

        img = load_image(frame)
        return None if img is None else cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, 90])[1].tobytes()

    async def _authorised(self, ws) -> bool:
        """The token shown in the URL or a header, or else in the first message (within AUTH_WAIT_S)."""
        presented = presented_token(ws.request.path, ws.request.headers)
        if presented is None:
            try:
                presented = token_of_message(await asyncio.wait_for(ws.recv(), AUTH_WAIT_S))
            except (asyncio.TimeoutError, websockets.ConnectionClosed):
                return False
        return token_matches(presented, self.token)

    async def handler(self, ws) -> None:
        if self.token is not None and not await self._authorised(ws):
            self.refused += 1
            await ws.close(code=4001, reason="bad or missing token")
            return
        c = self.hub.add()
        wake = self.wakes[c] = asyncio.Event()
        busy = [False]  # the writer task is inside a send
        closed = [False]  # the client closed, or we will close it: the writer stops once its queue is out
        close_as = [1000, ""]

        def direct(text: str) -> bool:
            # What websockets' broadcast() does for one connection, only when nothing of this client's waits
            # in its socket buffer or its writer (so the order holds and a slow reader gets the queue instead).
            transport = ws.transport
            if busy[0] or ws.protocol.state is not State.OPEN or transport is None or \
                    transport.get_write_buffer_size() > 0:
                return False
            try:
                ws.protocol.send_text(text.encode())
                ws.send_data()
            except Exception:  # the connection is going away: its handler cleans up
                pass
            return True

        c.direct = direct

        async def read() -> None:
            try:
                async for text in ws:
                    try:
                        if not isinstance(text, str):
                            raise SubscribeError("a binary frame: expected a subscribe message as text")
                        sub = parse_client_message(text)
                    except SubscribeError as e:
                        c.bad_messages += 1
                        c.enqueue({"type": "error", "v": SCHEMA_VERSION, "detail": str(e)})
                        wake.set()
                        if c.bad_messages >= MAX_BAD_MESSAGES:  # the replies go out first, then the close
                            close_as[:] = [1008, f"{MAX_BAD_MESSAGES} bad messages"]
                            return
                        continue
                    c.kinds = set(sub["kinds"])
                    c.rate_hz.update(sub["rate_hz"])
            finally:
                closed[0] = True
                wake.set()

        async def write() -> None:
            while True:
                while c.queue:
                    msg, t_in = c.queue.popleft()
                    busy[0] = True
                    try:
                        await ws.send(msg if isinstance(msg, str) else json.dumps(msg))
                    finally:
                        busy[0] = False
                    c.sent += 1
                    if t_in is not None:
                        c.latency_ms.append((time.perf_counter() - t_in) * 1e3)
                if self.done.is_set() or closed[0]:
                    return
                await wake.wait()
                wake.clear()

        reader = asyncio.create_task(read())
        try:
            await write()
        except Exception:  # the client went away mid-send: its queue goes with it
            pass
        finally:
            c.direct = None
            reader.cancel()
            self.hub.remove(c)
            self.wakes.pop(c, None)
        await ws.close(*close_as)


async def log_records(log: str, attacks, speed: float):
    """``(record, t_in)`` of the log (spoof scenarios applied) paced to ``speed`` times real time (0: as fast
    as it goes). ``t_in`` (``time.perf_counter``) is when the record was due: a record the producer takes late
    (after a frame's registration, say) counts its lateness in the latency."""

    t0_log = None
    wall0 = time.perf_counter()
    last_yield = wall0
    for rec in apply_attacks(LogReader(log), list(attacks)):
        if t0_log is None:
            t0_log = rec.t
        if speed > 0:
            due = wall0 + (rec.t - t0_log) / speed
            delay = due - time.perf_counter()
            if delay > SPIN_S:
                await asyncio.sleep(delay - SPIN_S)
            while time.perf_counter() < due:  # the loop's timers wake up to 1 ms late: yield until due
                await asyncio.sleep(0)
            yield rec, due
            continue
        if time.perf_counter() - last_yield > 0.005:
            await asyncio.sleep(0)  # as fast as it goes: let the writers run now and then
            last_yield = time.perf_counter()
        yield rec, time.perf_counter()


async def live_records(reader, attacks):
    """``(record, t_in)`` of a :class:`~navfuse.io.logs.live.LiveReader`, read by a thread (its reads block), as they
    come out of its re-ordering window (``t_in``: then; the window's own delay comes before it)."""

    loop = asyncio.get_running_loop()
    # Bounded: an estimator that falls behind holds the reading thread back (and the link's own buffer then
    # drops, which the reader counts), rather than growing without end.
    q: asyncio.Queue = asyncio.Queue(maxsize=LIVE_QUEUE_RECORDS)
    end = object()
    stopping = [False]

    def put(item) -> bool:
        fut = asyncio.run_coroutine_threadsafe(q.put(item), loop)
        while not stopping[0]:
            try:
                fut.result(timeout=0.25)
                return True
            except TimeoutError:
                continue
        fut.cancel()
        return False

    def pump() -> None:
        try:
            for rec in apply_attacks(reader, list(attacks)):
                if not put((rec, time.perf_counter())):
                    return
        finally:
            if not stopping[0]:
                put(end)

    reader.open()
    thread = asyncio.get_running_loop().run_in_executor(None, pump)
    try:
        while (item := await q.get()) is not end:
            yield item
    finally:
        stopping[0] = True
        reader.stop()
        await thread


class FeedSink(Sink):
    """Every output as a ``pose`` message, every estimator event as an ``event`` message, ODOMETRY out."""

    def __init__(self, hub: Hub, estimator: str, odometry=None):
        self.hub, self.estimator, self.odometry = hub, estimator, odometry
        self.t_in: Optional[float] = None  # when the record being pushed was due (its latency's start)
        self.poses = self.events = 0

    def publish(self, msg: dict) -> None:
        self.hub.publish(msg, self.t_in)

    def on_solution(self, sol) -> None:
        self.hub.publish(pose_message(sol), self.t_in)
        self.poses += 1
        if self.odometry is not None:
            self.odometry.offer(sol)

    def on_events(self, events: list) -> None:
        own = [e for e in events if e.origin == self.estimator]  # the reader's events are not the feed's
        if self.odometry is not None:
            self.odometry.on_events(own)
        for e in own:
            self.hub.publish({"type": "event", "v": SCHEMA_VERSION, "t": e.t, "kind": e.kind,
                              "detail": e.detail, **dict(e.extra)}, self.t_in)
        self.events += len(own)


async def produce(records, hub: Hub, server: FeedServer, config=None, odometry=None,
                  frames=None, paced: bool = True, faults=None) -> dict:
    """Push ``records`` (async ``(record, t_in)``) through the pipeline and publish what it gives; returns counts.

    ``config``: a RunConfig (or a NavigatorConfig: its navigator part).
    ``frames``: a :class:`~navfuse.feed.frames.FrameOutputs` (the frames, the
    world, their fix settings and the sink of their messages). ``paced``: yield to the writers
    after each pose (a real-time source leaves the time for it). ``faults``: the camera faults to make
    (:class:`~navfuse.register.faults.CameraFaults`).
    """
    config = RunConfig.of(config)
    est = make_estimator(config.estimator, config.navigator)
    sink = FeedSink(hub, config.estimator, odometry)
    sinks = [sink]
    if frames is not None:
        frames.publish = sink.publish
        sinks.append(frames)
    pipe = Pipeline(est, config.estimator, sinks, frames.frames if frames is not None else None,
                    frames.world if frames is not None else None, frames.fixes if frames is not None else config.fixes,
                    frames.registrar() if frames is not None else None, faults=faults)
    async for rec, t_in in records:
        await pipe.ready(rec.t)
        sink.t_in = t_in
        produced = pipe.push(rec)
        server.wake_all()
        if produced and paced:
            await asyncio.sleep(0)  # in real time the writers send each pose before the next record
    await pipe.ready(math.inf)
    sink.t_in = None
    pipe.close()
    server.wake_all()
    return {"poses": sink.poses, "events": sink.events, "frames": 0 if frames is None else frames.n_frames,
            "fixes": 0 if pipe.feed is None else pipe.feed.counts["fixes"]}


async def serve(source: str, bind: str = "127.0.0.1", port: int = 8765, speed: float = 1.0,
                token: Optional[str] = None, config=None, attacks=(), mavlink_out: Optional[str] = None,
                max_queue: int = 256, wait_for_clients: int = 0, exit_at_end: bool = True,
                ready: Optional[asyncio.Event] = None, frames=None, idle_timeout_s: Optional[float] = None,
                reorder_window_s: float = 0.05, allow_origins=(), max_clients: int = 256,
                hub: Optional[Hub] = None, gps_input: bool = False) -> dict:
    """Serve until the source ends (``exit_at_end``) or forever; ``wait_for_clients``: start when that many joined.

    ``source``: a log file, or a live link URL (``udpin:HOST:PORT``; it ends
    after ``idle_timeout_s`` of silence, None: never; its records are put in
    time order over ``reorder_window_s``, which every record waits). ``frames``: a
    :class:`~navfuse.feed.frames.FrameOutputs` (frames, world, AR stage, KLV). ``allow_origins``: browser
    origins besides the feed's own that may connect (``*``: any). ``hub``: the Hub to publish to (a caller
    that watches it), else a new one of ``max_queue``. ``gps_input``: GPS_INPUT to ``mavlink_out`` too
    (:mod:`navfuse.feed.mavlink_out`).
    """
    check_bind(bind, token)
    hub = Hub(max_queue) if hub is None else hub
    server = FeedServer(hub, token, frames, bind, allow_origins, max_clients)
    odometry = None
    if mavlink_out:
        try:  # the name looked up once, in a thread: never again per datagram on the loop
            mavlink_out = await asyncio.get_running_loop().run_in_executor(None, numeric_url, mavlink_out)
        except ValueError as e:
            raise ServeError(f"--mavlink-out {e}") from None
        odometry = MavlinkOut(mavlink_out, gps_input=gps_input)
    live = LiveReader(source, idle_timeout_s=idle_timeout_s, reorder_window_s=reorder_window_s) \
        if is_live_url(source) else None
    if frames is not None:  # warm (and the registration worker's world loaded) before anyone is told we are ready
        await asyncio.get_running_loop().run_in_executor(None, frames.warm_up)
    async with websockets.serve(server.handler, bind, port, process_request=server.http,
                                max_size=MAX_CLIENT_MESSAGE_BYTES) as ws_server:
        if live is not None:
            live.open()  # bound before anyone is told we are ready
        if ready is not None:
            ready.set()
        while len(hub.clients) < wait_for_clients:
            await asyncio.sleep(0.01)
        records = live_records(live, attacks) if live is not None else log_records(source, attacks, speed)
        try:
            counts = await produce(records, hub, server, config, odometry, frames, paced=live is not None or speed > 0,
                                   faults=CameraFaults(list(attacks)))
        finally:
            server.done.set()  # the writers finish their queues and close, also when the producer failed
            server.wake_all()
            if frames is not None:
                frames.stop_worker()
                frames.close_outputs()
        if not exit_at_end:
            await asyncio.Future()
        while any(c.queue for c in hub.clients):  # let the writers flush
            await asyncio.sleep(0.01)
        ws_server.close()
    per_client = list(hub.latencies_ms)
    lat = np.concatenate(per_client) if per_client else np.empty(0)
    latency = {"p50": float(np.percentile(lat, 50)), "p95": float(np.percentile(lat, 95)),
               "per_client_p95": [float(np.percentile(per, 95)) if len(per) else None for per in per_client]} \
        if len(lat) else {}
    return {**counts, **hub.stats(), "latency_ms": latency, "refused": server.refused,
            "refused_requests": dict(server.refused_request),
            "http_requests": server.http_requests, "odometry_sent": odometry.sent["ODOMETRY"] if odometry is not None else 0,
            "mavlink_sent": dict(odometry.sent) if odometry is not None else {},
            "klv_sent": frames.klv.sent if frames is not None and frames.klv is not None else 0,
            "ts": frames.ts_stats if frames is not None else None,
            "frame_worker_failures": frames.worker_failures if frames is not None else 0,
            "live": None if live is None else {"decode_errors": live.stats.decode_errors, "lost": live.lost,
                                               "imu_source": live.stats.imu_source,
                                               "gnss_source": live.stats.gnss_source,
                                               "receive_buffer_bytes": live.receive_buffer_bytes}}
