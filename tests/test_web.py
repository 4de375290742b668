"""The browser overlay page in a real browser: Debian's chromium, headless, driven by selenium and chromedriver.

`navfuse serve` replays a simulated nadir flight with its frames; the page
loads from the server, takes the feed, draws each frame with its primitives.
The screenshot of the canvas must show every visible route leg in its state's
colour at the pixels the primitives give (where the frame itself does not
have that colour), and the HUD in its place.
"""
from __future__ import annotations

import asyncio
import json
import shutil
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from conftest import BUNDLED_PX4LOG, free_port

CHROMIUM = shutil.which("chromium") or "/usr/bin/chromium"
CHROMEDRIVER = shutil.which("chromedriver") or "/usr/bin/chromedriver"


def _browser(network_log: bool = False):
    """Headless Chromium under selenium; with ``network_log`` its DevTools performance log (every request)."""
    try:
        from selenium import webdriver
        from selenium.webdriver.chrome.options import Options
        from selenium.webdriver.chrome.service import Service
    except ImportError:
        pytest.skip("selenium is not installed (make test installs it with the dev extras)")
    if not (Path(CHROMIUM).exists() and Path(CHROMEDRIVER).exists()):
        pytest.skip("chromium and chromedriver are not installed (tools/setup.sh installs them when run as root "
                    "on Debian: apt-get install chromium chromium-driver)")
    o = Options()
    o.binary_location = CHROMIUM
    for a in ("--headless=new", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
              "--disable-background-networking", "--disable-component-update", "--disable-sync",
              "--window-size=1200,800", "--force-device-scale-factor=1"):
        o.add_argument(a)
    if network_log:
        o.set_capability("goog:loggingPrefs", {"performance": "ALL"})
    return webdriver.Chrome(service=Service(CHROMEDRIVER), options=o)


class _ServeThread(threading.Thread):
    """`serve` in its own event loop, with a Python client beside the browser that records every frame message."""

    def __init__(self, log, frames, port, token=None):
        super().__init__(daemon=True)
        self.log, self.frames, self.port, self.token = log, frames, port, token
        self.ready = threading.Event()
        self.frame_msgs: list = []
        self.client_done = threading.Event()
        self.loop = None
        self.task = None

    def run(self):
        from navfuse.feed.server import serve

        async def client():
            import websockets

            q = f"?token={self.token}" if self.token else ""
            try:
                async with websockets.connect(f"ws://127.0.0.1:{self.port}/feed{q}", max_size=None) as ws:
                    await ws.send(json.dumps({"type": "subscribe", "kinds": ["frame"]}))
                    async for text in ws:  # the server closes the feed when the log ends
                        self.frame_msgs.append(json.loads(text))
            finally:
                self.client_done.set()

        async def main():
            self.loop = asyncio.get_running_loop()
            ready = asyncio.Event()
            self.task = asyncio.create_task(serve(str(self.log), port=self.port, speed=0.0, token=self.token,
                                                  frames=self.frames, wait_for_clients=2, exit_at_end=False,
                                                  ready=ready))
            await ready.wait()
            self.ready.set()
            asyncio.create_task(client())
            try:
                await self.task
            except asyncio.CancelledError:
                pass

        asyncio.run(main())

    def stop(self):
        if self.loop is not None and self.task is not None:
            self.loop.call_soon_threadsafe(self.task.cancel)
        self.join(timeout=10)


def _frame_outputs(flight):
    from navfuse.feed.frames import FrameOutputs

    return FrameOutputs.open(flight, route_file=str(flight / "ground_route.json"))


def _near(img: np.ndarray, uv, bgr, radius: int = 2, tol: int = 40) -> bool:
    u, v = int(round(uv[0])), int(round(uv[1]))
    patch = img[max(v - radius, 0):v + radius + 1, max(u - radius, 0):u + radius + 1].astype(int)
    return bool(patch.size) and bool(np.any(np.abs(patch - np.array(bgr)).max(axis=2) <= tol))


def test_the_page_draws_the_route_in_its_state_colours(nadir_flight, tmp_path):
    import cv2

    from navfuse.ar.scene import COLOURS

    driver = _browser()
    port = free_port()
    server = _ServeThread(nadir_flight / "flight.tlog", _frame_outputs(nadir_flight), port)
    server.start()
    try:
        assert server.ready.wait(60)
        driver.get(f"http://127.0.0.1:{port}/")
        assert server.client_done.wait(240), "the feed did not end"
        last = server.frame_msgs[-1]
        deadline = time.time() + 60
        state = None
        while time.time() < deadline:
            state = driver.execute_script("return window.navfuse")
            if state and state["lastFrame"] and state["lastFrame"]["seq"] == last["seq"]:
                break
            time.sleep(0.2)
        assert state["lastFrame"]["seq"] == last["seq"], state
        assert state["lastFrame"]["t"] == last["t"] and not state["errors"]
        assert state["poses"] > 0 and state["fixes"] > 0
        png = driver.find_element("id", "overlay").screenshot_as_png
        driver.save_screenshot(str(tmp_path / "page.png"))  # for a person looking into a failure
        shot = cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_COLOR)
        raw = cv2.imread(str(nadir_flight / "frames" / Path(server.frames.served[last["seq"]].path).name))
    finally:
        driver.quit()
        server.stop()
    prims = last["prims"]
    assert shot.shape[:2] == (prims["height"], prims["width"]) == raw.shape[:2]
    hud_box = (0, 0, 260, 12 + 18 * len(prims["hud"]))
    checked, drawn, in_raw, states = 0, 0, 0, set()
    for leg in prims["legs"]:
        for s in leg["segments"]:
            a, b = np.array(s["a"], float), np.array(s["b"], float)
            mid = (a + b) / 2
            if s["hidden"] or np.linalg.norm(b - a) < 12 or (mid[0] < hud_box[2] and mid[1] < hud_box[3]):
                continue
            checked += 1
            drawn += _near(shot, mid, COLOURS[leg["state"]])
            in_raw += _near(raw, mid, COLOURS[leg["state"]])
            states.add(leg["state"])
    assert checked >= 3 and "current" in states, (checked, states)
    assert drawn >= 0.9 * checked, f"{drawn} of {checked} leg midpoints in their state colour"
    assert in_raw <= 0.2 * checked  # the colours are the page's drawing, not the terrain's
    # the HUD: a black box with white text in the top-left corner
    box = shot[6:8 + 18 * len(prims["hud"]), 6:240]
    assert (box.max(axis=2) < 30).mean() > 0.6 and (box.min(axis=2) > 200).sum() > 50


def _video_verdict(driver, url: str) -> dict:
    """What Chromium makes of the video at ``url``: its error code, size, duration, and whether it plays."""
    driver.get(url.rsplit("/", 1)[0] + "/")
    return driver.execute_async_script("""
        const done = arguments[arguments.length - 1];
        const v = document.createElement('video');
        v.muted = true;
        v.onerror = () => done({error: v.error ? v.error.code : -1});
        v.oncanplay = () => { v.play().then(() => setTimeout(() => done({error: null, w: v.videoWidth,
            h: v.videoHeight, duration: v.duration, t: v.currentTime}), 500), e => done({error: String(e)})); };
        v.src = arguments[0];
        document.body.appendChild(v);
    """, url)


def test_the_overlay_video_plays_in_chromium(tmp_path):
    """H264Writer's MP4 loads and plays in headless Chromium (its size and length as written); OpenCV's mp4v,
    what the overlay wrote before, is refused by the same browser (so this test can fail)."""
    import functools
    import http.server

    import cv2

    from navfuse.ar.video_out import H264Writer

    frames = []
    for k in range(60):
        img = np.full((241, 321, 3), 40, np.uint8)  # odd sizes: the writer makes them even
        cv2.rectangle(img, (5 + 4 * k, 100), (45 + 4 * k, 140), (0, 200, 255), -1)
        frames.append(img)
    w = H264Writer(tmp_path / "h264.mp4", fps=20.0)
    for img in frames:
        w.write(img)
    w.close()
    old = cv2.VideoWriter(str(tmp_path / "mp4v.mp4"), cv2.VideoWriter_fourcc(*"mp4v"), 20.0, (321, 241))
    for img in frames:
        old.write(img)
    old.release()
    (tmp_path / "index.html").write_text("<!doctype html><body></body>")
    port = free_port()
    handler = functools.partial(http.server.SimpleHTTPRequestHandler, directory=str(tmp_path))
    httpd = http.server.ThreadingHTTPServer(("127.0.0.1", port), handler)
    threading.Thread(target=httpd.serve_forever, daemon=True).start()
    driver = _browser()
    try:
        driver.set_script_timeout(30)
        good = _video_verdict(driver, f"http://127.0.0.1:{port}/h264.mp4")
        bad = _video_verdict(driver, f"http://127.0.0.1:{port}/mp4v.mp4")
    finally:
        driver.quit()
        httpd.shutdown()
    assert good["error"] is None and (good["w"], good["h"]) == (320, 240), good
    assert good["duration"] == pytest.approx(3.0, abs=0.1) and good["t"] > 0.0
    assert bad["error"] is not None, bad


def test_without_frames_the_page_draws_the_track_on_a_metric_grid():
    """A log served without camera frames: the canvas shows the track from above (in the GNSS state's colour),
    the newest position as a white dot, grid lines; not a black canvas."""
    import cv2

    driver = _browser()
    port = free_port()
    server = _ServeThread(BUNDLED_PX4LOG, None, port)
    server.start()
    try:
        assert server.ready.wait(60)
        driver.get(f"http://127.0.0.1:{port}/")
        assert server.client_done.wait(240), "the feed did not end"
        deadline, view, n = time.time() + 30, None, -1
        while time.time() < deadline:  # until the last pose is drawn
            st = driver.execute_script("return window.navfuse")
            if st["mapView"] and st["mapDrawn"] == n:
                view = st["mapView"]
                break
            n = st["mapDrawn"]
            time.sleep(0.5)
        assert view is not None and st["framesReceived"] == 0 and st["poses"] > 100 and not st["errors"], st
        shot = cv2.imdecode(np.frombuffer(driver.find_element("id", "overlay").screenshot_as_png, np.uint8),
                            cv2.IMREAD_COLOR)
    finally:
        driver.quit()
        server.stop()

    def px(e, n):
        return view["x0"] + (e - view["e0"]) * view["scale"], view["y0"] - (n - view["n0"]) * view["scale"]

    assert _near(shot, px(*view["pose"]), (255, 255, 255), radius=1, tol=30)  # the newest position
    trusted_bgr = (0x66, 0xCC, 0x66)
    pts = [q for q in view["track"][1:-1:10] if q[2] == "trusted"]
    on_track = sum(_near(shot, px(q[0], q[1]), trusted_bgr, radius=2, tol=40) for q in pts)
    assert len(pts) >= 10 and on_track >= 0.8 * len(pts), (on_track, len(pts))
    grid = (np.abs(shot.astype(int) - (0x3A, 0x4A, 0x2A)).max(axis=2) <= 12).mean()
    assert grid > 0.003, grid  # grid lines, over a dark background: not a black canvas
    assert (shot.max(axis=2) < 5).mean() < 0.05
