"""Latency of the live feed: an IMU sample entering the Navigator to its pose leaving on the socket.

    python tools/bench_feed.py --json docs/bench_feed.json [--speed 5] [--clients 10]

The bundled real PX4 log served at ``--speed`` times real time on loopback to
``--clients`` WebSocket clients that each subscribe to poses at 50 Hz and read
everything, first alone, then with one more client that connects, subscribes
at 1000 Hz and never reads (its socket buffers fill, then its queue drops the
oldest). Latency is taken by the server per message: from the wall time the
IMU record entered ``Navigator.step`` to the return of that client's send.
"""
import argparse
import asyncio
import json
from pathlib import Path

import websockets

from navfuse.feed.server import serve

LOG = Path(__file__).resolve().parents[1] / "logs" / "px4_octo_2015-06-11.px4log"


async def reader(port: int, rate: float, read: bool) -> int:
    n = 0
    async with websockets.connect(f"ws://127.0.0.1:{port}/", max_queue=None if read else 1) as ws:
        await ws.send(json.dumps({"type": "subscribe", "kinds": ["pose"], "rate_hz": {"pose": rate}}))
        if not read:
            await asyncio.Future()  # connected, subscribed, never reads: cancelled at the end
        async for _ in ws:
            n += 1
    return n


async def run(port: int, speed: float, clients: int, stalled: bool) -> dict:
    ready = asyncio.Event()
    n_wait = clients + (1 if stalled else 0)
    task = asyncio.create_task(serve(str(LOG), port=port, speed=speed, wait_for_clients=n_wait, ready=ready))
    await ready.wait()
    readers = [asyncio.create_task(reader(port, 50.0, True)) for _ in range(clients)]
    slow = asyncio.create_task(reader(port, 1000.0, False)) if stalled else None
    stats = await task
    counts = await asyncio.gather(*readers)
    if slow is not None:
        slow.cancel()
    return {"clients": clients, "stalled_client": stalled, "poses_received_per_client": counts, **stats}


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--json")
    ap.add_argument("--speed", type=float, default=5.0)
    ap.add_argument("--clients", type=int, default=10)
    ap.add_argument("--port", type=int, default=8877)
    a = ap.parse_args()
    out = {"log": LOG.name, "speed": a.speed}
    out["readers_only"] = asyncio.run(run(a.port, a.speed, a.clients, False))
    out["with_a_stalled_client"] = asyncio.run(run(a.port + 1, a.speed, a.clients, True))
    for k in ("readers_only", "with_a_stalled_client"):
        r = out[k]
        print(k, "latency", r["latency_ms"].get("p50"), r["latency_ms"].get("p95"), "dropped", r["dropped"],
              "per-client p95", r["latency_ms"].get("per_client_p95"))
    if a.json:
        Path(a.json).write_text(json.dumps(out, indent=2) + "\n")


if __name__ == "__main__":
    main()
