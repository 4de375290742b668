"""Latency of the live feed: an IMU sample entering the Navigator to its pose leaving on the socket.

    python tools/bench_feed.py --json docs/bench_feed.json [--speed 5] [--clients 10] [--flight DIR]

The bundled real PX4 log served at ``--speed`` times real time on loopback to
``--clients`` WebSocket clients that each subscribe to poses at 50 Hz and read
everything (in a process of their own, as a renderer would be), first alone, then with one more client that connects, subscribes
at 1000 Hz and never reads (its socket buffers fill, then its queue drops the
oldest). Latency is taken by the server per message: from the wall time the
IMU record was due (its log time over the speed) to the return of that
client's send, so a record taken late counts its lateness.

``--flight DIR`` (a ``navfuse simulate`` output with frames): that flight
served in real time with its frames, registered in the worker and fused 0.5 s
later (``serve``'s default), then registered inline (as plain ``navfuse
replay`` does), and the same flight sent over UDP by pymavlink in
real time to ``serve udpin:`` (the live link; its 50 ms re-ordering window
comes before the latency taken here).
"""
import argparse
import asyncio
import json
from pathlib import Path

import websockets

from navfuse.feed.frames import FrameOutputs
from navfuse.feed.server import serve
from navfuse.pipeline.config import FixesConfig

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


async def _clients(port: int, clients: int, stalled: bool) -> list[int]:
    readers = [asyncio.create_task(reader(port, 50.0, True)) for _ in range(clients)]
    slow = asyncio.create_task(reader(port, 1000.0, False)) if stalled else None
    counts = await asyncio.gather(*readers)
    if slow is not None:
        slow.cancel()
    return list(counts)


def _clients_process(port: int, clients: int, stalled: bool, out) -> None:
    out.put(asyncio.run(_clients(port, clients, stalled)))


async def run(port: int, speed: float, clients: int, stalled: bool, source=str(LOG), frames=None,
              on_ready=None, clients_apart: bool = True) -> dict:
    """One serve run. ``clients_apart``: the clients in their own process (as a browser or a renderer
    would be), else in the server's event loop, where their reading competes with the producer."""
    import multiprocessing as mp

    ready = asyncio.Event()
    n_wait = clients + (1 if stalled else 0)
    task = asyncio.create_task(serve(source, port=port, speed=speed, wait_for_clients=n_wait, ready=ready,
                                     frames=frames, idle_timeout_s=2.0))
    await ready.wait()
    if on_ready is not None:
        on_ready()
    if clients_apart:
        ctx = mp.get_context("spawn")
        q = ctx.Queue()
        proc = ctx.Process(target=_clients_process, args=(port, clients, stalled, q), daemon=True)
        proc.start()
        stats = await task
        counts = await asyncio.get_running_loop().run_in_executor(None, q.get)
        proc.join(timeout=10)
    else:
        local = asyncio.create_task(_clients(port, clients, stalled))
        stats = await task
        counts = await local
    return {"clients": clients, "stalled_client": stalled, "clients_apart": clients_apart,
            "poses_received_per_client": counts, **stats}


def _send_tlog(log: Path, port: int, speed: float) -> None:
    """The tlog's messages over UDP in (scaled) real time, from a thread (a vehicle's link)."""
    import threading

    from navfuse.io.logs.live import play_tlog

    threading.Thread(target=play_tlog, args=(log, f"udpout:127.0.0.1:{port}", speed), daemon=True).start()


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--json")
    ap.add_argument("--speed", type=float, default=5.0)
    ap.add_argument("--clients", type=int, default=10)
    ap.add_argument("--port", type=int, default=8877)
    ap.add_argument("--flight", help="a simulated flight directory: also serve it with frames, and as a live link")
    ap.add_argument("--same-process-too", action="store_true",
                    help="also run the clients inside the server's event loop (the earlier harness), for the ratio")
    a = ap.parse_args()
    out = {"log": LOG.name, "speed": a.speed}
    out["readers_only"] = asyncio.run(run(a.port, a.speed, a.clients, False))
    out["with_a_stalled_client"] = asyncio.run(run(a.port + 1, a.speed, a.clients, True))
    kinds = ["readers_only", "with_a_stalled_client"]
    if a.same_process_too:  # the clients in the server's own event loop, as this tool did before 2026-12-15
        out["readers_only_same_process"] = asyncio.run(run(a.port + 5, a.speed, a.clients, False, clients_apart=False))
        out["with_a_stalled_client_same_process"] = asyncio.run(run(a.port + 6, a.speed, a.clients, True,
                                                                    clients_apart=False))
        kinds += ["readers_only_same_process", "with_a_stalled_client_same_process"]
    if a.flight:
        flight = Path(a.flight)
        out["flight"] = str(flight)
        log = str(flight / "flight.tlog")
        out["flight_with_frames_1x"] = asyncio.run(run(a.port + 2, 1.0, a.clients, False, log,
                                                       FrameOutputs.open(flight, log=log, fixes=FixesConfig(delay_s=0.5))))
        out["flight_with_frames_inline_1x"] = asyncio.run(run(a.port + 7, 1.0, a.clients, False, log,
                                                              FrameOutputs.open(flight, log=log)))
        udp = a.port + 3
        out["live_udp_1x"] = asyncio.run(run(a.port + 4, 1.0, a.clients, False, f"udpin:127.0.0.1:{udp}",
                                             on_ready=lambda: _send_tlog(flight / "flight.tlog", udp, 1.0)))
        kinds += ["flight_with_frames_1x", "flight_with_frames_inline_1x", "live_udp_1x"]
    for k in kinds:
        r = out[k]
        print(k, "latency", r["latency_ms"].get("p50"), r["latency_ms"].get("p95"), "dropped", r["dropped"],
              "per-client p95", r["latency_ms"].get("per_client_p95"))
    if a.json:
        Path(a.json).write_text(json.dumps(out, indent=2) + "\n")


if __name__ == "__main__":
    main()
