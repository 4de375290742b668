"""The live feed's fan-out: messages from the estimator to every client, never waiting on any of them.

A :class:`Hub` holds one :class:`ClientState` per connected client: the kinds it
subscribed to, the rate it wants of each (``pose`` decimated by message time:
a pose goes out when at least ``1 / rate`` seconds of *log* time passed since
the last one sent to that client), and a bounded queue. ``publish`` is plain
synchronous code called by the producer. A message a client wants is written
to its socket at once when nothing of that client's is waiting (its ``direct``
writer, given by the server, says whether it could); otherwise it joins the
client's queue, which the client's own writer task drains. When a queue is
full the oldest message is dropped and counted, so a client that stops
reading costs the others nothing. A client that joins late is first sent the
latest :data:`RECENT_EVENTS` events and the latest pose: a spoof confirmed
before the page was opened is on it at once.

Messages (JSON objects, ``"v": SCHEMA_VERSION``; the schemas are in
``navfuse/feed/schema/``): ``pose``, ``event``, ``fix``, ``frame`` from the
server; ``subscribe`` from clients (``{"type": "subscribe", "kinds": [...],
"rate_hz": {"pose": 10}}``); ``error`` back for a malformed one.
"""
from __future__ import annotations

import json
import math
import time
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Optional

import numpy as np

from navfuse.geo import euler_from_R_enu_frd

SCHEMA_VERSION = 1
KINDS = ("pose", "event", "fix", "frame")
DEFAULT_RATE_HZ = {"pose": 50.0}
SCHEMA_DIR = Path(__file__).with_name("schema")


def pose_message(sol, lla: Optional[tuple] = None) -> dict:
    """The ``pose`` message of a :class:`navfuse.types.NavSolution` (angles in degrees, as trajectory.csv)."""

    roll, pitch, yaw = euler_from_R_enu_frd(sol.R_enu_body)
    lat, lon, alt = sol.lla if lla is None else lla
    return {"type": "pose", "v": SCHEMA_VERSION, "t": float(sol.t), "lat": float(lat), "lon": float(lon),
            "alt": float(alt), "enu": [float(x) for x in sol.p_enu], "vel_enu": [float(x) for x in sol.v_enu],
            "rpy_deg": [math.degrees(roll), math.degrees(pitch), math.degrees(yaw)],
            "sigma_enu": [float(x) for x in sol.sigma_enu_m], "gnss_state": sol.gnss_state}


class LatencyRing:
    """A client's latest ``capacity`` message latencies (ms) in a float32 ring: 400 kB at the default, however
    long the feed runs (a deque of Python floats costs 32 bytes each: 3 MB a client, which a 30-minute soak
    showed as RSS growing 12 %). ``total``: how many were ever appended."""

    def __init__(self, capacity: int = 100_000):
        self._a = np.empty(capacity, np.float32)
        self.total = 0

    def append(self, latency_ms: float) -> None:
        self._a[self.total % len(self._a)] = latency_ms
        self.total += 1

    def __len__(self) -> int:
        return min(self.total, len(self._a))

    def values(self) -> np.ndarray:
        """The latencies held, oldest first."""
        n, cap = len(self), len(self._a)
        return self._a[:n].copy() if self.total <= cap else np.roll(self._a, -(self.total % cap))

    def since(self, total_before: int) -> np.ndarray:
        """The latencies appended after the ``total_before``-th (those still held)."""
        new = min(self.total - total_before, len(self))
        return self.values()[len(self) - new:] if new > 0 else np.empty(0, np.float32)


@dataclass(eq=False)  # identity: one per connection, a dict key of the server's
class ClientState:
    kinds: set = field(default_factory=lambda: set(KINDS))
    rate_hz: dict = field(default_factory=lambda: dict(DEFAULT_RATE_HZ))
    max_queue: int = 256
    queue: deque = field(default_factory=deque)
    last_t: dict = field(default_factory=dict)  # kind -> log time of the last message queued
    dropped: int = 0
    sent: int = 0
    bad_messages: int = 0
    latency_ms: LatencyRing = field(default_factory=LatencyRing)  # entered -> left, per message
    direct: Optional[Callable[[str], bool]] = None  # write now if nothing waits; False: it could not

    def wants(self, msg: dict) -> bool:
        """Subscribed to ``msg``'s kind and due at that kind's rate (then it counts as the last one sent)."""
        kind = msg["type"]
        if kind not in self.kinds:
            return False
        rate = self.rate_hz.get(kind)
        t = msg.get("t")
        if rate and t is not None:
            last = self.last_t.get(kind)
            if last is not None and t - last < 1.0 / rate - 1e-9:
                return False
            self.last_t[kind] = t
        return True

    def offer(self, msg: dict, t_in: Optional[float] = None, text: Optional[str] = None) -> bool:
        """Send or queue ``msg`` if subscribed and due; drop the oldest when full. True if taken.

        ``t_in``: the wall time (``time.perf_counter``) its input entered the
        estimator; it becomes a latency once the message is sent.
        ``text``: ``msg`` already serialised (once for every client).
        """
        if not self.wants(msg):
            return False
        if not self.queue and self.direct is not None and text is not None and self.direct(text):
            self.sent += 1
            if t_in is not None:
                self.latency_ms.append((time.perf_counter() - t_in) * 1e3)
            return True
        self.enqueue(msg if text is None else text, t_in)
        return True

    def enqueue(self, msg, t_in: Optional[float] = None) -> None:
        """Queue ``msg`` (a dict or its text) for this client's writer; when full the oldest goes, counted.
        Every message to a client passes here or ``direct``, replies to its own mistakes too: none is
        unbounded."""
        if len(self.queue) >= self.max_queue:
            self.queue.popleft()
            self.dropped += 1
        self.queue.append((msg, t_in))


class SubscribeError(ValueError):
    pass


def parse_client_message(text) -> dict:
    """A client's message as a dict, or :class:`SubscribeError` saying what is wrong with it."""
    try:
        m = json.loads(text)
    except (TypeError, ValueError) as e:
        raise SubscribeError(f"not JSON ({e})") from None
    except RecursionError:  # "[[[[..." nested past the parser's depth
        raise SubscribeError("not JSON (nested too deep)") from None
    if not isinstance(m, dict) or m.get("type") != "subscribe":
        raise SubscribeError('expected {"type": "subscribe", "kinds": [...], "rate_hz": {...}}')
    kinds = m.get("kinds", list(KINDS))
    if not isinstance(kinds, list) or any(k not in KINDS for k in kinds):
        raise SubscribeError(f"kinds must be a list of {', '.join(KINDS)}")
    rates = m.get("rate_hz", {})
    if not isinstance(rates, dict) or any(k not in KINDS or not isinstance(v, (int, float)) or not 0 < v <= 1000
                                          for k, v in rates.items()):
        raise SubscribeError("rate_hz must map kinds to rates in (0, 1000] Hz")
    return {"kinds": kinds, "rate_hz": {k: float(v) for k, v in rates.items()}}


DEPARTED_KEPT = 64
DEPARTED_SAMPLES = 10_000  # latencies kept of each client that left (evenly spread over its last ones)
RECENT_EVENTS = 50


class Hub:
    def __init__(self, max_queue: int = 256):
        self.max_queue = max_queue
        self.clients: list[ClientState] = []
        self.published = 0
        self._gone = {"dropped": 0, "bad_messages": 0, "sent": 0}  # counts of clients that left
        # Per client that left, its message latencies: the latest DEPARTED_KEPT of them (a feed that runs for
        # days, browsers coming and going, must not keep every one).
        self.latencies_ms: deque = deque(maxlen=DEPARTED_KEPT)
        self.recent_events: deque = deque(maxlen=RECENT_EVENTS)  # their texts, for late joiners
        self.last_pose: Optional[str] = None

    def add(self) -> ClientState:
        """A new client, its queue holding the recent events and the latest pose (the state it joins)."""
        c = ClientState(max_queue=self.max_queue)
        for text in self.recent_events:
            c.enqueue(text)
        if self.last_pose is not None:
            c.enqueue(self.last_pose)
        self.clients.append(c)
        return c

    def remove(self, c: ClientState) -> None:
        if c in self.clients:
            self.clients.remove(c)
            for k in self._gone:
                self._gone[k] += getattr(c, k)
            lat = c.latency_ms.values()
            self.latencies_ms.append(lat[::-(-len(lat) // DEPARTED_SAMPLES)] if len(lat) > DEPARTED_SAMPLES else lat)

    def publish(self, msg: dict, t_in: Optional[float] = None) -> int:
        """Offer ``msg`` to every client; returns how many queued it."""
        self.published += 1
        text = json.dumps(msg)
        if msg["type"] == "event":
            self.recent_events.append(text)
        elif msg["type"] == "pose":
            self.last_pose = text
        return sum(c.offer(msg, t_in, text) for c in self.clients)

    def stats(self) -> dict:
        return {"clients": len(self.clients), "published": self.published,
                **{k: v + sum(getattr(c, k) for c in self.clients) for k, v in self._gone.items()}}
