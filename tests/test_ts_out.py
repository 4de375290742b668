"""STANAG 4609 MPEG-TS out (navfuse.ar.ts_out): judged by stanag4609-verify's structural profile, read back
by stanag4609's demultiplexer and by FFmpeg (PyAV), on a file and over UDP."""
from __future__ import annotations

import json
import shutil
import socket
import subprocess
import sys
import threading
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from navfuse.ar.klv_out import encode_packet
from navfuse.ar.ts_out import PTS_HZ, START_PTS, TS_PACKET, Stanag4609Writer, TsOutError, grid_tick, \
    insert_before_first_slice
from navfuse.io.klv import decode_packet

T0_S = 1_700_000_000.0  # frame times on a UNIX-like clock


def verify(path: Path) -> dict:
    """stanag4609-verify --profile structural --format json: (exit code, report)."""
    exe = shutil.which("stanag4609-verify", path=str(Path(sys.executable).parent)) or shutil.which("stanag4609-verify")
    assert exe, "stanag4609 installs stanag4609-verify"
    r = subprocess.run([exe, "--profile", "structural", "--format", "json", str(path)], capture_output=True, text=True,
                       timeout=120)
    report = json.loads(r.stdout)
    return {"code": r.returncode, "report": report,
            "errors": [f for f in report["findings"] if f["status"] == "error"]}


def pictures(n: int, w: int = 160, h: int = 120) -> list[np.ndarray]:
    """Smooth frames with a square that moves: every one different, easy on the encoder."""
    yy, xx = np.mgrid[0:h, 0:w]
    out = []
    for i in range(n):
        img = np.stack([(xx * 255 // w), (yy * 255 // h), np.full_like(xx, 40 + 10 * i)], -1).astype(np.uint8)
        x0 = 10 + 12 * i
        img[40:70, x0:x0 + 30] = (250, 250, 250)
        out.append(img)
    return out


def klv_of(t_s: float, lat: float) -> bytes:
    return encode_packet({"precision_time_stamp_us": int(round(t_s * 1e6)), "uas_ls_version": 17,
                          "sensor_latitude_deg": lat, "sensor_longitude_deg": 22.0, "sensor_true_altitude_m": 120.0})


def write_stream(target: str, fps: float, n: int) -> tuple[dict, list]:
    imgs = pictures(n)
    w = Stanag4609Writer(target, rate_hz=fps)
    for i, img in enumerate(imgs):
        w.write(img, T0_S + i / fps, klv_of(T0_S + i / fps, 60.0 + 1e-4 * i))
    return w.close(), imgs


def read_metadata(path: Path) -> list[tuple[int, bytes]]:
    """(PTS, KLV bytes) of every synchronous metadata access unit, by stanag4609's own demultiplexer."""
    from stanag4609.transport.transformer import LiveTransportTransformer

    tr, out = LiveTransportTransformer(), []
    data = path.read_bytes()
    for k in range(0, len(data), 64 * TS_PACKET):
        out += [(m.pts, bytes(m.packet)) for m in tr.feed(data[k:k + 64 * TS_PACKET]).metadata]
    out += [(m.pts, bytes(m.packet)) for m in tr.finish().metadata]
    return out


def read_video(path: Path) -> list[tuple[int, np.ndarray]]:
    import av

    with av.open(str(path)) as c:
        return [(f.pts, f.to_ndarray(format="bgr24")) for f in c.decode(video=0)]


@given(st.lists(st.floats(-1e3, 1e3, allow_nan=False), min_size=1, max_size=40), st.sampled_from([10.0, 12.5, 30.0]))
def test_grid_ticks_always_increase_and_round_a_steady_clock(times, rate):
    ticks, last = [], None
    for t in times:
        last = grid_tick(t, times[0], rate, last)
        ticks.append(last)
    assert all(b > a for a, b in zip(ticks, ticks[1:]))
    steady = [grid_tick(times[0] + k / rate * 2, times[0], rate, None) for k in range(10)]
    assert steady == [2 * k for k in range(10)]


def test_the_time_stamp_sei_goes_before_the_first_slice():
    sps, pps = b"\x00\x00\x00\x01\x67\x64\x00", b"\x00\x00\x01\x68\xee"
    idr = b"\x00\x00\x00\x01\x65\x88\x84"
    sei = b"\x00\x00\x01\x06\x05\x01\x80"
    au = sps + pps + idr
    assert insert_before_first_slice(au, sei) == sps + pps + sei + idr  # the IDR keeps its 4-byte start code
    p_slice = b"\x00\x00\x01\x41\x9a"
    assert insert_before_first_slice(p_slice + p_slice, sei) == sei + p_slice + p_slice
    with pytest.raises(TsOutError):
        insert_before_first_slice(sps + pps, sei)


@pytest.mark.parametrize("fps", [2.0, 25.0])
def test_a_stream_that_passes_the_structural_verifier_and_reads_back(tmp_path, fps):
    """A 2 Hz camera (the simulator's) and a 25 Hz one: no error from stanag4609-verify; one KLV per frame at
    that frame's PTS, with its own time stamp; every picture decodes, the camera frame at its PTS."""
    n = 8 if fps < 10 else 30
    path = tmp_path / "out.ts"
    stats, imgs = write_stream(str(path), fps, n)
    v = verify(path)
    assert v["code"] == 0 and v["errors"] == [], v["errors"]
    rep = v["report"]
    assert rep["result"] == "pass" and rep["metadata"]["st0601_packets"] == stats["klv_packets"]
    stamps = next(s for s in rep["streams"] if s["kind"] == "video")["video_timestamps"]
    assert stamps["timestamped_access_units"] == stamps["access_units"] == stats["access_units"]
    assert stamps["timestamp_order_violations"] == 0
    video = read_video(path)
    assert len(video) == stats["access_units"] == (n - 1) * round(stats["rate_hz"] / fps) + 1
    assert stats["rate_hz"] >= 10.0

    meta = read_metadata(path)
    assert len(meta) == stats["klv_packets"]
    firsts = {}
    for pts, packet in meta:
        t_us = decode_packet(packet)[0].values["precision_time_stamp_us"]
        firsts.setdefault(t_us, pts)  # a packet sent again (0.5 s without one) keeps its first PTS here
    assert sorted(firsts) == [int(round((T0_S + i / fps) * 1e6)) for i in range(n)]
    by_pts = dict(video)
    for i, t_us in enumerate(sorted(firsts)):
        pts = firsts[t_us]
        assert pts == START_PTS + round(i / fps * PTS_HZ)
        decoded = by_pts[pts].astype(float)  # the picture shown at the KLV's PTS is that frame's
        err = np.abs(decoded - imgs[i]).mean()
        others = [np.abs(decoded - imgs[j]).mean() for j in range(n) if j != i]
        assert err < 4.0 and err < 0.5 * min(others)


def test_udp_datagrams_are_whole_ts_packets_and_make_the_same_valid_stream(tmp_path):
    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rx.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 8 << 20)
    rx.bind(("127.0.0.1", 0))
    rx.settimeout(1.0)
    got: list[bytes] = []

    def listen():
        try:
            while True:
                got.append(rx.recv(65536))
        except socket.timeout:
            return

    th = threading.Thread(target=listen)
    th.start()
    stats, _ = write_stream(f"udp://127.0.0.1:{rx.getsockname()[1]}", 2.0, 6)
    th.join()
    rx.close()
    assert got and all(len(d) % TS_PACKET == 0 and len(d) <= 7 * TS_PACKET for d in got)
    stream = b"".join(got)
    assert len(stream) == stats["bytes"] and all(stream[k] == 0x47 for k in range(0, len(stream), TS_PACKET))
    (tmp_path / "rx.ts").write_bytes(stream)
    v = verify(tmp_path / "rx.ts")
    assert v["code"] == 0 and v["errors"] == [] and v["report"]["metadata"]["st0601_packets"] == stats["klv_packets"]


def test_bad_targets_and_frames_are_refused(tmp_path):
    for bad in ("udp://no-port", "udp://host.invalid:5000"):
        with pytest.raises(TsOutError, match="--ts-out"):
            Stanag4609Writer(bad)
    w = Stanag4609Writer(str(tmp_path / "x.ts"))
    w.write(pictures(1)[0], 0.0)
    with pytest.raises(TsOutError, match="frame size changed"):
        w.write(np.zeros((60, 80, 3), np.uint8), 0.5)
    with pytest.raises(TsOutError, match="frame time"):
        w.write(pictures(1)[0], float("nan"))
    w.abort()
    assert not (tmp_path / "x.ts").exists()
