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
from conftest import BUNDLED_PX4LOG, free_port

from navfuse.feed.hub import ClientState, SubscribeError, parse_client_message
from navfuse.feed.server import ServeError, check_bind, serve
from navfuse.gnss.attacks import parse_spec
from navfuse.pipeline.config import FixesConfig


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
    check_bind("0.0.0.0", "s3cret-feed-token-0123")
    check_bind("127.0.0.1", None)


def _offline_rows(tmp_path):
    from navfuse.apps.replay import replay

    replay(str(BUNDLED_PX4LOG), str(tmp_path / "offline"))
    with open(tmp_path / "offline" / "trajectory.csv", newline="") as f:
        return list(csv.DictReader(f))


def test_serve_end_to_end_matches_the_offline_replay(tmp_path):
    """The bundled real log served as fast as it goes: every pose as the offline replay wrote it; ODOMETRY out."""
    import websockets
    from pymavlink import mavutil

    ws_port, mav_port = free_port(), free_port(socket.SOCK_DGRAM)
    from pymavlink.dialects.v20 import common as mavlink2

    listener = mavutil.mavlink_connection(f"udpin:127.0.0.1:{mav_port}")
    listener.mav = mavlink2.MAVLink(listener)  # a MAVLink 2 parser
    received, errors, refused = [], [], []
    odo, stop = [], threading.Event()

    def collect():  # a ground station reading as the messages come (a UDP buffer holds only so many)
        while not stop.is_set():
            msg = listener.recv_match(type=["ODOMETRY", "GPS_INPUT", "HEARTBEAT", "GLOBAL_POSITION_INT"],
                                      blocking=True, timeout=0.2)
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
                                         gps_input=True,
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
    by_type = {k: [m for m in odo if m.get_type() == k] for k in ("ODOMETRY", "GPS_INPUT", "HEARTBEAT")}
    assert {k: len(v) for k, v in by_type.items()} == {k: stats["mavlink_sent"][k] for k in by_type}
    gps_in, beats, odo = by_type["GPS_INPUT"], by_type["HEARTBEAT"], by_type["ODOMETRY"]
    assert len(odo) == stats["odometry_sent"] > 0 and len(gps_in) == len(odo)
    assert len(beats) >= 0.9 * (odo[-1].time_usec - odo[0].time_usec) * 1e-6  # 1 Hz of log time
    assert all(b.type == 18 and b.autopilot == 8 and b.get_srcComponent() == 197 for b in beats)
    # GPS_INPUT is the pose a receiver would give: where the feed's pose is, as sure as its covariance says
    by_lat = {round(m["t"], 6): m for m in received if m["type"] == "pose"}
    g = gps_in[len(gps_in) // 2]
    p = by_lat[round(odo[len(odo) // 2].time_usec * 1e-6, 6)]
    assert g.lat * 1e-7 == pytest.approx(p["lat"], abs=2e-7) and g.lon * 1e-7 == pytest.approx(p["lon"], abs=2e-7)
    assert g.horiz_accuracy == pytest.approx(np.hypot(*p["sigma_enu"][:2]) / np.sqrt(2), rel=1e-3)
    assert g.fix_type == 3 and g.satellites_visible == 255 and g.time_week > 2000
    assert all(1 <= o.quality <= 100 for o in odo) and odo[-1].reset_counter >= 1  # "initialised" counted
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
        task = asyncio.create_task(serve(str(BUNDLED_PX4LOG), port=ws_port, speed=0.0, token="s3cret-feed-token-0123",
                                         wait_for_clients=0, ready=ready))
        await ready.wait()
        await intruder()
        return await task

    stats2 = asyncio.run(with_token())
    assert refused == [4001] and stats2["refused"] == 1


def test_a_flight_with_frames_served_at_10x_matches_replay_and_overlay(nadir_flight, tmp_path):
    """Poses as `navfuse replay --frames` wrote them; frames keyed to the replay's frame times with the
    primitives `navfuse overlay` drew; fixes with their verdicts; one KLV datagram per frame, decoded by our
    decoder and the stanag4609 oracle, at the served pose."""
    import websockets
    from test_web import _frame_outputs

    from test_ts_out import read_metadata, verify

    from navfuse.apps.replay import replay
    from navfuse.ar.run_overlay import overlay_run
    from navfuse.ar.ts_out import Stanag4609Writer
    from navfuse.io.klv import decode_packet

    st = pytest.importorskip("stanag4609", reason="stanag4609 (dev extra) is the KLV oracle")
    log, route = nadir_flight / "flight.tlog", str(nadir_flight / "ground_route.json")
    fo = _frame_outputs(nadir_flight)
    from navfuse.io.addresses import ByteSink

    klv_rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    klv_rx.bind(("127.0.0.1", 0))
    klv_rx.settimeout(0.2)
    fo.klv = ByteSink(f"udp://127.0.0.1:{klv_rx.getsockname()[1]}")
    fo.ts = Stanag4609Writer(str(tmp_path / "served.ts"))  # serve --ts-out
    port = free_port()
    msgs = []

    async def main():
        ready = asyncio.Event()
        task = asyncio.create_task(serve(str(log), port=port, speed=10.0, frames=fo, max_queue=100_000,
                                         wait_for_clients=1, ready=ready))
        await ready.wait()
        async with websockets.connect(f"ws://127.0.0.1:{port}/feed", max_size=None) as ws:
            await ws.send(json.dumps({"type": "subscribe", "kinds": ["pose", "fix", "frame"],
                                      "rate_hz": {"pose": 1000}}))
            async for text in ws:
                msgs.append(json.loads(text))
        return await task

    stats = asyncio.run(main())
    datagrams = []
    while True:
        try:
            datagrams.append(klv_rx.recv(65536))
        except socket.timeout:
            break
    klv_rx.close()

    frames, world = fo.frames, fo.world
    replay(str(log), str(tmp_path / "run"), frames=frames, world=world, frames_source=str(nadir_flight))
    ov = overlay_run(tmp_path / "run", tmp_path / "ov.mp4", n_stills=0, progress=False, route_file=route,
                     ts_out=str(tmp_path / "ov.ts"))
    with open(tmp_path / "run" / "trajectory.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    with open(tmp_path / "run" / "fixes.csv", newline="") as f:
        fix_rows = list(csv.DictReader(f))
    offline_prims = [json.loads(x) for x in open(ov["primitives"])]

    poses = [m for m in msgs if m["type"] == "pose"]
    assert stats["dropped"] == 0 and len(poses) == len(rows) == stats["poses"]
    half_ulp = 0.5e-4 + 1e-9  # the CSV keeps 4 decimals of metres, 9 of degrees
    for m, r in zip(poses, rows):
        assert abs(m["t"] - float(r["t"])) <= 0.5e-6 + 1e-9
        assert abs(m["lat"] - float(r["lat"])) <= 0.5e-9 + 1e-12 and abs(m["lon"] - float(r["lon"])) <= 0.5e-9 + 1e-12
        assert np.all(np.abs(np.array(m["enu"]) - [float(r[c]) for c in "enu"]) <= half_ulp)
        assert m["gnss_state"] == r["gnss_state"]
    fixes = [m for m in msgs if m["type"] == "fix"]
    assert [round(m["t"], 4) for m in fixes] == [float(r["t"]) for r in fix_rows]
    assert [int(m["accepted"]) for m in fixes] == [int(r["accepted"]) for r in fix_rows]
    assert sum(m["accepted"] for m in fixes) >= 20  # the poses compared above had visual fixes fused
    served = [m for m in msgs if m["type"] == "frame"]
    assert [m["t"] for m in served] == [p["t"] for p in offline_prims] and len(served) >= 40  # from the first output
    for m, p in zip(served, offline_prims):
        q = m["prims"]
        assert [(leg["index"], leg["state"]) for leg in q["legs"]] == [(leg["index"], leg["state"]) for leg in p["legs"]]
        for la, lb in zip(q["legs"], p["legs"]):
            # a segment a pixel long at the image border may be in one and not the other (sub-mm apart)
            long_a, long_b = ([s for s in leg["segments"] if np.hypot(*np.subtract(s["a"], s["b"])) > 2.0]
                              for leg in (la, lb))
            assert len(long_a) == len(long_b)
            for sa, sb in zip(long_a, long_b):
                assert np.allclose(sa["a"] + sa["b"], sb["a"] + sb["b"], atol=1.0) and sa["hidden"] == sb["hidden"]
        assert [(t["id"], t["hidden"]) for t in q["targets"]] == [(t["id"], t["hidden"]) for t in p["targets"]]
        for ta, tb in zip(q["targets"], p["targets"]):
            assert np.allclose(ta["ground"], tb["ground"], atol=0.11)
        assert {k: q["hud"][k] for k in ("GNSS", "fix")} == {k: p["hud"][k] for k in ("GNSS", "fix")}
        err = [float(h["est. error"].split()[0]) for h in (q["hud"], p["hud"])]
        assert abs(err[0] - err[1]) <= 0.1 + 1e-9  # one rounding step: the CSV keeps 4 decimals of sigma
    assert any(leg["segments"] for m in served for leg in m["prims"]["legs"])
    from jsonschema import Draft202012Validator

    from navfuse.feed.hub import SCHEMA_DIR

    for kind, items in (("frame", served), ("fix", fixes)):
        v = Draft202012Validator(json.loads((SCHEMA_DIR / f"{kind}.v1.json").read_text()))
        for m in items:
            v.validate(m)
    # KLV: one datagram per frame, checksummed, at the frame's time and the served pose
    assert len(datagrams) == len(served) == stats["klv_sent"]
    by_t = {m["t"]: m for m in poses}
    for d, fr in zip(datagrams, served):
        pkt, end = decode_packet(d)
        assert end == len(d) and pkt.checksum_ok
        oracle = {f.definition.tag: f.value for f in st.decode_uas_local_set(d).fields}
        assert pkt.values["precision_time_stamp_us"] == round(fr["t"] * 1e6)
        pose = by_t[fr["pose_t"]]
        assert oracle[13] == pytest.approx(pose["lat"], abs=1e-6) and oracle[14] == pytest.approx(pose["lon"], abs=1e-6)
        assert pkt.values["sensor_latitude_deg"] == pytest.approx(oracle[13], abs=1e-12)
    # STANAG 4609 TS, served and offline: valid, and carrying those same packets, one per frame at least
    assert stats["ts"]["frames"] == len(served) and ov["ts"]["frames"] == ov["frames"]
    for path, sent in ((tmp_path / "served.ts", datagrams), (tmp_path / "ov.ts", None)):
        v = verify(path)
        assert v["code"] == 0 and v["errors"] == [], (path.name, v["errors"])
        firsts = list(dict.fromkeys(packet for _, packet in read_metadata(path)))
        assert len(firsts) == len(served)
        if sent is not None:
            assert firsts == sent


def _served_poses_and_fixes(log, fo, on_ready=None, **serve_kw):
    """``serve`` of ``log`` with frames ``fo`` as fast as it goes, one client taking every pose and fix."""
    import websockets

    port = free_port()
    msgs = []

    async def main():
        ready = asyncio.Event()
        task = asyncio.create_task(serve(str(log), port=port, speed=0, frames=fo, max_queue=100_000,
                                         wait_for_clients=1, ready=ready, **serve_kw))
        await ready.wait()
        if on_ready is not None:
            on_ready()
        async with websockets.connect(f"ws://127.0.0.1:{port}/feed", max_size=None) as ws:
            await ws.send(json.dumps({"type": "subscribe", "kinds": ["pose", "fix"], "rate_hz": {"pose": 1000}}))
            async for text in ws:
                msgs.append(json.loads(text))
        return await task

    return asyncio.run(main()), msgs


def test_frames_registered_in_a_worker_give_replay_fix_delay_poses(nadir_flight, tmp_path):
    """`serve --fix-delay 0.5` (the registration in a worker process, each fix fused 0.5 s of log time after its
    frame), GNSS denied for the last 20 s: the poses and fix verdicts of `navfuse replay --fix-delay 0.5`,
    whatever the worker's speed; and the late fixes hold the track as well as inline ones."""
    from navfuse.apps.replay import replay
    from navfuse.feed.frames import FrameOutputs

    log = nadir_flight / "flight.tlog"
    denial = [parse_spec("denial:start=20,dur=20")]
    fo = FrameOutputs.open(nadir_flight, route_file=str(nadir_flight / "ground_route.json"),
                           fixes=FixesConfig(delay_s=0.5))
    stats, msgs = _served_poses_and_fixes(log, fo, attacks=denial)
    frames, world = fo.frames, fo.world
    late = replay(str(log), str(tmp_path / "late"), frames=frames, world=world, attacks=denial, fix_delay_s=0.5)
    inline = replay(str(log), str(tmp_path / "inline"), frames=frames, world=world, attacks=denial)
    alone = replay(str(log), str(tmp_path / "alone"), attacks=denial)
    rows = list(csv.DictReader(open(tmp_path / "late" / "trajectory.csv")))
    fix_rows = list(csv.DictReader(open(tmp_path / "late" / "fixes.csv")))
    poses = [m for m in msgs if m["type"] == "pose"]
    assert stats["dropped"] == 0 and len(poses) == len(rows)
    for m, r in zip(poses, rows):
        assert abs(m["lat"] - float(r["lat"])) <= 0.5e-9 + 1e-12 and abs(m["lon"] - float(r["lon"])) <= 0.5e-9 + 1e-12
    fixes = [m for m in msgs if m["type"] == "fix"]
    assert [int(m["accepted"]) for m in fixes] == [int(r["accepted"]) for r in fix_rows]
    assert sum(m["accepted"] for m in fixes) >= 20
    # Without GNSS, fixes fused 0.5 s late hold the track within 10 % of inline ones (measured 1.81 and 1.75 m);
    # dead reckoning alone: 10.8 m.
    e_late, e_inline, e_alone = (s["attacks"][0]["rmse_in_window_m"] for s in (late, inline, alone))
    assert e_late <= 1.1 * e_inline and e_late < 0.3 * e_alone, (e_late, e_inline, e_alone)
    assert late["estimator_counters"]["pose_fix_late_dropped"] == 0


def test_a_registration_worker_that_dies_costs_fixes_not_the_feed(nadir_flight):
    """The worker process killed once it is ready: every pose is still served, the frames say why they have no fix."""
    import os
    import signal

    from navfuse.feed.frames import FrameOutputs

    fo = FrameOutputs.open(nadir_flight, route_file=str(nadir_flight / "ground_route.json"),
                           fixes=FixesConfig(delay_s=0.5))

    def kill_the_worker():
        for pid in list(fo.registrar()._pool._processes):
            os.kill(pid, signal.SIGKILL)

    stats, msgs = _served_poses_and_fixes(nadir_flight / "flight.tlog", fo, on_ready=kill_the_worker)
    fixes = [m for m in msgs if m["type"] == "fix"]
    assert stats["poses"] > 5000 and len([m for m in msgs if m["type"] == "pose"]) == stats["poses"]
    failed = [m for m in fixes if m["reason"].startswith("registration failed in the worker")]
    assert fo.worker_failures == len(failed) >= 40 and not any(m["accepted"] for m in failed)


def test_a_link_that_comes_up_after_the_warm_up_is_still_navigated(nadir_flight):
    """A vehicle whose first message arrives after the reader's warm-up time (powered after navfuse started,
    or a sender slow to start): the IMU and GNSS are chosen from its first messages, not from the silence
    before them (the choice was made on nothing and no record ever came: the 30-minute soak saw 0 poses)."""
    from navfuse.io.logs.live import LiveReader, paced_messages
    from navfuse.types import GnssFix, ImuSample

    port = free_port(socket.SOCK_DGRAM)
    reader = LiveReader(f"udpin:127.0.0.1:{port}", idle_timeout_s=1.5, warmup_s=0.3)
    reader.open()

    def vehicle():
        time.sleep(1.0)  # three warm-ups of silence
        out = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        for t_log, buf in paced_messages(nadir_flight / "flight.tlog", speed=20.0):
            out.sendto(buf, ("127.0.0.1", port))
            if t_log > 3.0:
                break
        out.close()

    threading.Thread(target=vehicle, daemon=True).start()
    kinds = {type(r) for r in reader}
    assert {ImuSample, GnssFix} <= kinds, kinds
    assert reader.stats.imu_source == "HIGHRES_IMU" and reader.stats.gnss_source == "GPS_RAW_INT"


def test_a_live_udp_link_is_navigated_like_its_log(nadir_flight, tmp_path):
    """`serve udpin:...`: the flight's tlog sent message by message over UDP at 10x by pymavlink from another
    process (as a vehicle's telemetry arrives); every pose equals the offline replay of the tlog, and no message
    was lost. (The link ends after 5 s of silence: a loaded CI can stall the sender that long.)"""
    import subprocess
    import sys

    import websockets

    from navfuse.apps.replay import replay

    log = nadir_flight / "flight.tlog"
    mav_port, ws_port = free_port(socket.SOCK_DGRAM), free_port()
    sent = []

    def vehicle():
        out = subprocess.run([sys.executable, "-c", "import sys; from navfuse.io.logs.live import play_tlog; "
                              f"print(play_tlog(sys.argv[1], 'udpout:127.0.0.1:{mav_port}', speed=10.0))", str(log)],
                             capture_output=True, text=True, check=True)
        sent.append(int(out.stdout))

    poses = []

    async def main():
        ready = asyncio.Event()
        task = asyncio.create_task(serve(f"udpin:127.0.0.1:{mav_port}", port=ws_port, idle_timeout_s=5.0,
                                         max_queue=100_000, wait_for_clients=1, ready=ready))
        await ready.wait()
        async with websockets.connect(f"ws://127.0.0.1:{ws_port}/feed") as ws:
            await ws.send(json.dumps({"type": "subscribe", "kinds": ["pose"], "rate_hz": {"pose": 1000}}))
            threading.Thread(target=vehicle, daemon=True).start()
            async for text in ws:
                poses.append(json.loads(text))
        return await task

    stats = asyncio.run(main())
    replay(str(log), str(tmp_path / "offline"))
    with open(tmp_path / "offline" / "trajectory.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    live = stats["live"]
    assert live.pop("receive_buffer_bytes") >= 200_000
    assert live == {"decode_errors": 0, "lost": 0, "imu_source": "HIGHRES_IMU", "gnss_source": "GPS_RAW_INT"}
    assert sent[0] > 10_000 and len(poses) == len(rows) == stats["poses"]
    for m, r in zip(poses, rows):
        assert abs(m["t"] - float(r["t"])) <= 0.5e-6 + 1e-9
        assert abs(m["lat"] - float(r["lat"])) <= 0.5e-9 + 1e-12 and abs(m["lon"] - float(r["lon"])) <= 0.5e-9 + 1e-12
        assert m["gnss_state"] == r["gnss_state"]


@pytest.mark.parametrize("argv, expected", [
    (["serve", "/nonexistent/flight.tlog"], "no such file"),
    (["serve", str(BUNDLED_PX4LOG), "--bind", "0.0.0.0"], "--token"),
    (["serve", str(BUNDLED_PX4LOG), "--klv-out", "udp://127.0.0.1:5000"], "--klv-out needs --frames"),
    (["serve", str(BUNDLED_PX4LOG), "--spoof", "step:start=oops"], "step"),
    (["serve", "udpin:127.0.0.1:14599", "--reorder-window", "-1"], "argument --reorder-window: expected from 0 to 5"),
])
def test_serve_names_the_mistake_and_exits_2(argv, expected, capsys):
    from navfuse.cli import main

    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and expected in err[0] and "Traceback" not in err[0]


def test_a_bad_klv_destination_is_named(nadir_flight, capsys):
    from navfuse.cli import main

    assert main(["serve", str(nadir_flight / "flight.tlog"), "--frames", str(nadir_flight),
                 "--klv-out", "udp://127.0.0.1"]) == 2
    assert "expected udp://HOST:PORT" in capsys.readouterr().err


def test_http_side_of_the_feed_port(nadir_flight):
    """The page, the colours and the frames over plain HTTP; a token guards them as it guards the feed."""
    import urllib.error
    import urllib.request

    from test_web import _frame_outputs

    port = free_port()
    got = {}

    async def main():
        ready = asyncio.Event()
        task = asyncio.create_task(serve(str(nadir_flight / "flight.tlog"), port=port, speed=0.0, token="s3cret-feed-token-0123",
                                         frames=_frame_outputs(nadir_flight), ready=ready, wait_for_clients=1))
        await ready.wait()

        def fetch(path):
            try:
                with urllib.request.urlopen(f"http://127.0.0.1:{port}{path}", timeout=10) as r:
                    return r.status, r.headers["Content-Type"], r.read()
            except urllib.error.HTTPError as e:
                return e.code, None, b""

        for path in ("/?token=s3cret-feed-token-0123", "/overlay.js?token=s3cret-feed-token-0123", "/colours.json?token=s3cret-feed-token-0123", "/",
                     "/nothing?token=s3cret-feed-token-0123"):
            got[path] = await asyncio.to_thread(fetch, path)
        import websockets

        async with websockets.connect(f"ws://127.0.0.1:{port}/feed?token=s3cret-feed-token-0123", max_size=None) as ws:
            await ws.send(json.dumps({"type": "subscribe", "kinds": ["frame"]}))
            first = {"type": None}
            while first["type"] != "frame":  # what went out before the subscription took effect
                first = json.loads(await ws.recv())
            got["frame"] = await asyncio.to_thread(fetch, first["image"] + "?token=s3cret-feed-token-0123")
            got["frame_no_token"] = await asyncio.to_thread(fetch, first["image"])
            async for _ in ws:
                pass
        return await task

    asyncio.run(main())
    assert got["/?token=s3cret-feed-token-0123"][0] == 200 and b"<canvas" in got["/?token=s3cret-feed-token-0123"][2]
    assert got["/overlay.js?token=s3cret-feed-token-0123"][1].startswith("text/javascript")
    from navfuse.ar.scene import COLOURS

    assert json.loads(got["/colours.json?token=s3cret-feed-token-0123"][2])["current"] == list(COLOURS["current"][::-1])  # RGB
    assert got["/"][0] == 403 and got["/nothing?token=s3cret-feed-token-0123"][0] == 404
    status, ctype, jpeg = got["frame"]
    assert status == 200 and ctype == "image/jpeg" and jpeg[:2] == b"\xff\xd8"
    assert got["frame_no_token"][0] == 403


def test_the_hub_keeps_a_bounded_memory_of_clients_that_left():
    """A feed that runs for days, browsers coming and going: the latencies of the latest 64 clients that left are
    kept for the statistics, not every one (issue 25: it kept them all)."""
    from navfuse.feed.hub import DEPARTED_KEPT, Hub

    hub = Hub()
    for i in range(3 * DEPARTED_KEPT):
        c = hub.add()
        c.latency_ms.append(float(i))
        hub.remove(c)
    assert len(hub.latencies_ms) == DEPARTED_KEPT and list(hub.latencies_ms[-1]) == [3.0 * DEPARTED_KEPT - 1]
    assert not hub.clients


def test_gps_time_quality_and_fix_type_of_the_mavlink_out():
    from hypothesis import given
    from hypothesis import strategies as st

    from navfuse.feed.mavlink_out import fix_type_of, gps_week_ms, quality_percent

    # 2017-01-01T00:00:00Z began GPS week 1930, 18 leap seconds after its start (IS-GPS-200 / IERS bulletin C)
    assert gps_week_ms(1483228800.0) == (1930, 18_000)
    assert gps_week_ms(315964800.0 - 18.0) == (0, 0)  # the GPS epoch, 1980-01-06, in today's UTC
    assert [quality_percent(s) for s in (0.2, 1.0, 2.0, 10.0, 100.0, 1e6, float("nan"))] == [100, 100, 50, 10, 1, 1, -1]
    assert [fix_type_of(s) for s in (0.5, 10.0, 10.1, 50.0, 51.0, float("inf"))] == [3, 3, 2, 2, 1, 1]

    @given(st.floats(0.0, 1e6), st.floats(0.0, 1e6))
    def monotone(a, b):
        lo, hi = sorted((a, b))
        assert quality_percent(lo) >= quality_percent(hi) and fix_type_of(lo) >= fix_type_of(hi)

    monotone()


def test_a_late_joiner_gets_the_recent_events_and_the_latest_pose():
    """A page opened after the log was served still learns what happened: the events so far (the spoof's
    confirmation among them) and where the vehicle is, before anything new."""
    import websockets

    port = free_port()

    async def read_all(url):
        got = []
        async with websockets.connect(url) as ws:
            try:
                async for text in ws:
                    got.append(json.loads(text))
            except websockets.ConnectionClosed:
                pass
        return got

    async def main():
        ready = asyncio.Event()
        task = asyncio.create_task(serve(str(BUNDLED_PX4LOG), port=port, speed=0.0, ready=ready, exit_at_end=False,
                                         wait_for_clients=1, attacks=[parse_spec("step:start=20,dur=30,north=80")]))
        await ready.wait()
        first = await read_all(f"ws://127.0.0.1:{port}/feed")  # there from the start, to the end of the log
        late = await read_all(f"ws://127.0.0.1:{port}/feed")
        task.cancel()
        return first, late

    first, late = asyncio.run(asyncio.wait_for(main(), 120))
    events = [m for m in first if m["type"] == "event"]
    assert any(e["kind"] == "spoof_confirmed" for e in events)
    assert [m for m in late if m["type"] == "event"] == events[-50:]
    assert late[-1]["type"] == "pose" and late[-1] == [m for m in first if m["type"] == "pose"][-1]


def test_the_latency_ring_keeps_the_latest_in_order():
    from hypothesis import given
    from hypothesis import strategies as st

    from navfuse.feed.hub import LatencyRing

    @given(st.integers(1, 50), st.lists(st.floats(0, 1e4, width=32), max_size=200), st.integers(0, 250))
    def check(capacity, xs, before):
        ring = LatencyRing(capacity)
        for x in xs:
            ring.append(x)
        assert list(ring.values()) == xs[-capacity:] and len(ring) == min(len(xs), capacity)
        before = min(before, len(xs))
        assert list(ring.since(before)) == xs[before:][-capacity:]

    check()


def test_a_busy_link_reader_keeps_what_its_receive_buffer_holds():
    """3 000 MAVLink-sized datagrams sent while the reader is busy: all of them wait in the buffer the kernel
    granted when it holds them (SO_RCVBUFFORCE where permitted; CAP_NET_ADMIN here), and the kernel's default
    (about 200 KB) would not have: the 8 MB asked for is what keeps a stalled estimator from losing the link."""
    from navfuse.io.logs.live import enlarge_receive_buffer

    def received_after_a_stall(grow: bool) -> tuple[int, int]:
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as rx, socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as tx:
            granted = enlarge_receive_buffer(rx) if grow else rx.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF)
            rx.bind(("127.0.0.1", 0))
            for _ in range(3000):  # the reader is "busy": nothing is read while they arrive
                tx.sendto(b"\xfd" + bytes(59), rx.getsockname())
            rx.setblocking(False)
            n = 0
            try:
                while rx.recv(300):
                    n += 1
            except BlockingIOError:
                pass
            return n, granted

    n_default, default = received_after_a_stall(False)
    n, granted = received_after_a_stall(True)
    assert granted >= default and n_default < 3000
    if granted >= 4 << 20:
        assert n == 3000
    else:  # no CAP_NET_ADMIN and a low rmem_max: the reader says so (LiveReader's warning), and keeps what fits
        assert n >= n_default
