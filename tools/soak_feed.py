"""The live feed for half an hour on a bad link: memory and latency must stay flat.

    python tools/soak_feed.py --minutes 30 --json docs/bench_soak_feed.json [--flight DIR] [--seed 1]

A simulated fixed-wing flight (``navfuse simulate --no-frames``, made once and
cached in ``--flight``) is sent as a live MAVLink link over UDP to
``serve udpin:``, in real time, by a sender in its own process that damages
the link (seeded): it drops 1 % of the messages, sends 1 % twice, swaps 1 %
with the next, and every 2 minutes stalls for 5 s and then sends what piled up
in a burst. In another process the clients: ``--clients`` readers of poses
(50 Hz) and events; one client that subscribes at 1000 Hz and never reads;
one that leaves and comes back every 20 s.

Every 10 s the server's own process samples its RSS and the latencies of the
messages its readers were sent since the last sample (a pose's IMU record
entering the estimator to the return of its send), added to its window's
histogram (0.01 ms bins: what the tool itself holds stays constant; keeping
every latency as a Python float made RSS grow 0.5 MB a minute, all of it the
tool's). The verdict compares each 5-minute window with the first: RSS within
10 % and p95 latency within 20 % (issue 25), and counts what the readers lost.
"""
from __future__ import annotations

import argparse
import asyncio
import json
import multiprocessing as mp
import random
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import psutil

from navfuse.feed.hub import Hub
from navfuse.feed.server import serve
from navfuse.io.logs.live import paced_messages

WINDOW_S = 300.0
SAMPLE_S = 10.0
BIN_MS = 0.01
N_BINS = 20_000  # 0-200 ms; a latency beyond lands in the last bin


def _free_port(kind) -> int:
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def flight(path: Path, minutes: float) -> Path:
    """A no-frames simulated flight lasting past the soak (made once)."""
    tlog = path / "flight.tlog"
    if not tlog.exists():
        subprocess.run([sys.executable, "-m", "navfuse.cli", "simulate", "--no-frames", "--duration",
                        str(int(minutes * 60 + 120)), "--out", str(path)], check=True)
    return tlog


def stalls(period_s: float = 120.0, hold_s: float = 5.0):
    """``due(t_log)`` of a link that stalls ``hold_s`` every ``period_s`` of log time, then bursts: what it
    held goes out at the stall's end."""
    def due(t_log: float) -> float:
        k = int(t_log // period_s)
        start = k * period_s
        return start + hold_s if k >= 1 and t_log < start + hold_s else t_log
    return due


def send_damaged(tlog: str, port: int, seed: int, seconds: float) -> None:
    """The tlog to udp 127.0.0.1:port in real time, dropped, doubled, swapped and stalled (see the module)."""
    rng = random.Random(seed)
    out = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    held = None
    for t_log, buf in paced_messages(tlog, due=stalls()):
        if t_log > seconds:
            break
        u = rng.random()
        if u < 0.01:
            continue  # dropped
        if u < 0.02:
            out.sendto(buf, ("127.0.0.1", port))  # and once more below
        if u < 0.03 and held is None:
            held = buf  # swapped with the next
            continue
        out.sendto(buf, ("127.0.0.1", port))
        if held is not None:
            out.sendto(held, ("127.0.0.1", port))
            held = None
    out.close()


async def _reader(port: int, stop_at: float, counts: dict, key: str) -> None:
    import websockets

    async with websockets.connect(f"ws://127.0.0.1:{port}/feed", max_size=None) as ws:
        await ws.send(json.dumps({"type": "subscribe", "kinds": ["pose", "event"], "rate_hz": {"pose": 50}}))
        async for _ in ws:
            counts[key] = counts.get(key, 0) + 1
            if time.time() > stop_at:
                return


async def _stalled(port: int, stop_at: float) -> None:
    import websockets

    async with websockets.connect(f"ws://127.0.0.1:{port}/feed", max_queue=1) as ws:
        await ws.send(json.dumps({"type": "subscribe", "kinds": ["pose"], "rate_hz": {"pose": 1000}}))
        await asyncio.sleep(max(0.0, stop_at - time.time()))


async def _churn(port: int, stop_at: float, counts: dict) -> None:
    while time.time() < stop_at:
        try:
            await asyncio.wait_for(_reader(port, stop_at, counts, "churn"), 20.0)
        except (asyncio.TimeoutError, OSError):
            pass
        counts["churn_visits"] = counts.get("churn_visits", 0) + 1


async def _clients(port: int, n: int, seconds: float) -> dict:
    stop_at = time.time() + seconds
    counts: dict = {}
    tasks = [asyncio.create_task(_reader(port, stop_at, counts, f"reader{i}")) for i in range(n)]
    tasks += [asyncio.create_task(_stalled(port, stop_at)), asyncio.create_task(_churn(port, stop_at, counts))]
    await asyncio.gather(*tasks, return_exceptions=True)
    return counts


def clients_process(port: int, n: int, seconds: float, q) -> None:
    q.put(asyncio.run(_clients(port, n, seconds)))


def percentile_of(hist: np.ndarray, q: float) -> float:
    """The ``q``-th percentile (ms) of a latency histogram (bin centres)."""
    c = np.cumsum(hist)
    return float((np.searchsorted(c, q / 100.0 * c[-1]) + 0.5) * BIN_MS)


async def watch(hub: Hub, samples: list, windows: dict, n_readers: int, window_s: float) -> None:
    """Every SAMPLE_S: the RSS and the new latencies of the first ``n_readers`` clients (the steady readers),
    those into their window's histogram."""
    proc = psutil.Process()
    seen: dict = {}
    t0 = time.monotonic()
    while True:
        await asyncio.sleep(SAMPLE_S)
        t = time.monotonic() - t0
        lat = []
        readers = [c for c in hub.clients if c.rate_hz.get("pose") == 50.0][:n_readers]
        for c in readers:
            lat.append(c.latency_ms.since(seen.get(id(c), 0)))
            seen[id(c)] = c.latency_ms.total
        lat = np.concatenate(lat) if lat else np.empty(0)
        k = int((t - 1e-9) // window_s)
        hist = windows.setdefault(k, np.zeros(N_BINS, np.int64))
        np.add.at(hist, np.minimum((lat / BIN_MS).astype(np.int64), N_BINS - 1), 1)
        samples.append({"t_s": t, "rss_mb": proc.memory_info().rss / 2**20, "messages": int(len(lat)),
                        "p95_ms": float(np.percentile(lat, 95)) if len(lat) else None, "clients": len(hub.clients),
                        "reader_drops": sum(c.dropped for c in readers)})


async def soak(tlog: Path, minutes: float, n_readers: int, seed: int, window_s: float) -> dict:
    seconds = minutes * 60.0
    ws_port, udp_port = _free_port(socket.SOCK_STREAM), _free_port(socket.SOCK_DGRAM)
    hub = Hub()
    ready = asyncio.Event()
    task = asyncio.create_task(serve(f"udpin:127.0.0.1:{udp_port}", port=ws_port, ready=ready, hub=hub,
                                     idle_timeout_s=30.0, wait_for_clients=n_readers + 1))
    await ready.wait()
    ctx = mp.get_context("spawn")
    q = ctx.Queue()
    clients = ctx.Process(target=clients_process, args=(ws_port, n_readers, seconds + 5.0, q), daemon=True)
    clients.start()
    while len(hub.clients) < n_readers + 1:
        await asyncio.sleep(0.05)
    sender = ctx.Process(target=send_damaged, args=(str(tlog), udp_port, seed, seconds), daemon=True)
    sender.start()
    samples, windows = [], {}
    watcher = asyncio.create_task(watch(hub, samples, windows, n_readers, window_s))
    stats = await task  # ends 30 s after the sender stops
    watcher.cancel()
    counts = await asyncio.get_running_loop().run_in_executor(None, q.get)
    sender.join(timeout=10)
    clients.join(timeout=10)
    return {"stats": stats, "client_counts": counts, "samples": samples, "histograms": windows}


def verdict(samples: list, histograms: dict, sender_s: float, window_s: float = WINDOW_S) -> dict:
    """Per window (5 minutes) of the sender's time: RSS (max) and p95 latency, each against the first window."""
    windows = []
    for k in range(int(sender_s // window_s)):
        inside = [s for s in samples if k * window_s < s["t_s"] <= (k + 1) * window_s]
        hist = histograms.get(k)
        if not inside or hist is None or hist.sum() == 0:
            continue
        windows.append({"window": k, "rss_mb": max(s["rss_mb"] for s in inside),
                        "p50_ms": percentile_of(hist, 50), "p95_ms": percentile_of(hist, 95),
                        "messages": int(hist.sum()), "clients_min": min(s["clients"] for s in inside)})
    first = windows[0]
    for w in windows:
        w["rss_ratio"] = w["rss_mb"] / first["rss_mb"]
        w["p95_ratio"] = w["p95_ms"] / first["p95_ms"]
    return {"windows": windows, "rss_within_10pct": all(w["rss_ratio"] <= 1.10 for w in windows),
            "p95_within_20pct": all(w["p95_ratio"] <= 1.20 for w in windows)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--minutes", type=float, default=30.0)
    ap.add_argument("--clients", type=int, default=5, help="steady readers (default 5)")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--flight", default="/tmp/navfuse-soak-flight", help="where the simulated flight is cached")
    ap.add_argument("--window-s", type=float, default=WINDOW_S, help="the verdict's window (default 300 s)")
    ap.add_argument("--json")
    a = ap.parse_args()
    tlog = flight(Path(a.flight), a.minutes)
    out = asyncio.run(soak(tlog, a.minutes, a.clients, a.seed, a.window_s))
    out["verdict"] = verdict(out["samples"], out.pop("histograms"), a.minutes * 60.0, a.window_s)
    out.update({"minutes": a.minutes, "clients": a.clients, "seed": a.seed})
    for w in out["verdict"]["windows"]:
        print(f"window {w['window']}: RSS {w['rss_mb']:.0f} MB ({w['rss_ratio']:.3f}), p50 {w['p50_ms']:.2f} ms, "
              f"p95 {w['p95_ms']:.2f} ms ({w['p95_ratio']:.3f}), {w['messages']} messages")
    st = out["stats"]
    print(f"RSS within 10 %: {out['verdict']['rss_within_10pct']}, p95 within 20 %: "
          f"{out['verdict']['p95_within_20pct']}; poses {st['poses']}, dropped {st['dropped']}, "
          f"live {st['live']}, clients {out['client_counts']}")
    if a.json:
        Path(a.json).write_text(json.dumps(out, indent=1) + "\n")


if __name__ == "__main__":
    main()
