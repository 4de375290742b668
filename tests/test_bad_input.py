"""Every command with each kind of bad input, as a user would type it: exit 2, one line naming the file or
option and what was expected, no traceback, within 20 s, and nothing half-written.

The first case of each command runs as a subprocess (``python -m navfuse.cli``: the interpreter's start, the
module's entry, whatever a library prints to the terminal at import); the others call the same entry point
(``navfuse.cli.main``) in this process, their output read at the file descriptors, with a 20 s alarm. The
interpreter's start is a second or more a case: 85 subprocesses took 113 s of the suite.

``{D}`` is a folder of bad inputs (and one good run directory), ``{O}`` an empty folder the command's outputs
would go in: it must still be empty afterwards.
"""
from __future__ import annotations

import io
import os
import signal
import subprocess
import sys
import threading

import pytest
from conftest import BUNDLED_PX4LOG

from navfuse.cli import main

LOG = str(BUNDLED_PX4LOG)
CASES = [
 (["inspect", "/nonexistent.tlog"], "no such file"),
 (["inspect", "{D}/empty.tlog"], "empty.tlog"),
 (["inspect", "{D}/random.tlog"], "random.tlog"),
 (["inspect", "{D}/adir"], "adir"),
 (["inspect", LOG, "--sysid", "abc"], "--sysid"),
 (["inspect", LOG, "--sysid", "300"], "--sysid"),
 (["replay", "/nonexistent.tlog", "--out", "{O}/r"], "no such file"),
 (["replay", "{D}/empty.tlog", "--out", "{O}/r"], "empty.tlog"),
 (["replay", LOG, "--out", "{O}/r", "--config", "/nonexistent.json"], "no such file"),
 (["replay", LOG, "--out", "{O}/r", "--config", "{D}/broken.json"], "not valid JSON"),
 (["replay", LOG, "--out", "{O}/r", "--config", "{D}/range.json"], "navigator.smoother.lag_s"),
 (["replay", LOG, "--out", "{O}/r", "--spoof", "ramp:start=5,rate=abc"], "rate"),
 (["replay", LOG, "--out", "{O}/r", "--spoof", "warp:start=1"], "warp"),
 (["replay", LOG, "--out", "{O}/r", "--estimator", "kalman"], "--estimator"),
 (["replay", LOG, "--out", "{O}/r", "--fix-delay", "9"], "--fix-delay"),
 (["replay", LOG, "--out", "{O}/r", "--frames", "/nonexistent"], "/nonexistent"),
 (["replay", LOG, "--out", "{O}/r", "--video", "{D}/notavideo.txt"], "--video"),
 (["replay", LOG, "--out", "{O}/r", "--world", "/nonexistent"], "--world"),
 (["replay", LOG, "--out", "{D}/afile"], "afile"),
 (["replay", LOG], "--out"),
 (["replay", LOG, "--out", "{D}/run"], "already holds a run"),
 (["report", "/nonexistent", "--out", "{O}/rep"], "/nonexistent"),
 (["report", "{D}/notrun", "--out", "{O}/rep"], "notrun"),
 (["report", "{D}/run", "--out", "{O}/rep", "--truth", "/nonexistent.csv"], "/nonexistent.csv"),
 (["report", "{D}/run", "--out", "{O}/rep", "--vs", "/nonexistent"], "/nonexistent"),
 (["report", "{D}/run", "--out", "{D}/afile"], "afile"),
 (["overlay", "/nonexistent", "--out", "{O}/ov"], "/nonexistent"),
 (["overlay", "{D}/run", "--out", "{O}/ov", "--stills", "-1"], "--stills"),
 (["overlay", "{D}/run", "--out", "{O}/ov", "--frames", "/nonexistent"], "/nonexistent"),
 (["overlay", "{D}/run", "--out", "{O}/ov", "--route", "/nonexistent.plan"], "no frames"),
 (["serve", "/nonexistent.tlog"], "no such file"),
 (["serve", LOG, "--bind", "0.0.0.0"], "token"),
 (["serve", LOG, "--port", "99999"], "--port"),
 (["serve", LOG, "--token", "short"], "16"),
 (["serve", LOG, "--token-file", "/nonexistent"], "--token-file"),
 (["serve", LOG, "--token-file", "{D}/tok.txt"], "16"),
 (["serve", LOG, "--max-clients", "0"], "--max-clients"),
 (["serve", LOG, "--reorder-window", "-1"], "--reorder-window"),
 (["serve", LOG, "--speed", "-1"], "--speed"),
 (["serve", LOG, "--idle-timeout", "-5"], "--idle-timeout"),
 (["serve", LOG, "--mavlink-out", "udpout:nosuch.invalid:14550"], "nosuch.invalid"),
 (["serve", LOG, "--klv-out", "udp://127.0.0.1"], "--klv-out"),
 (["serve", LOG, "--ts-out", "udp://127.0.0.1:5600"], "--ts-out needs --frames"),
 (["locate", "--world", "/nonexistent.tif"], "PHOTO... or --video"),
 (["locate", "{D}/notavideo.txt", "--video", "{D}/notavideo.txt", "--world", "/x.tif"], "one of them"),
 (["locate", "--video", "/nonexistent.mp4", "--world", "/x.tif"], "/nonexistent.mp4"),
 (["locate", "--video", "{D}/notavideo.txt", "--world", "{D}/adir"], "GeoTIFF"),
 (["locate", "--video", "{D}/notavideo.txt", "--world", "/nonexistent.tif"], "/nonexistent.tif"),
 (["locate", "--video", "{D}/notavideo.txt", "--world", "/x.tif", "--prior", "1,2,3"], "--prior"),
 (["locate", "--video", "{D}/notavideo.txt", "--world", "/x.tif", "--every", "0"], "--every"),
 (["serve", LOG, "--gps-input"], "--gps-input needs --mavlink-out"),
 (["serve", LOG, "--config", "{D}/range.json"], "navigator.smoother.lag_s"),
 (["bench", "kitti", "--gps-every", "0"], "--gps-every"),
 (["bench", "kitti", "--spoof", "step:start=x"], "step"),
 (["bench", "quadrotor", "--gt", "/nonexistent.csv", "--imu", "/nonexistent2.csv"], "nonexistent"),
 (["bench", "integrity", "--logs", "/nonexistent"], "/nonexistent"),
 (["bench", "integrity", "--seeds", "abc"], "--seeds"),
 (["bench", "integrity", "--frame-step", "0"], "--frame-step"),
 (["bench", "integrity", "--no-kitti", "--logs", "{D}/adir", "--quadrotor", "{D}/adir"], "nothing to benchmark: logs"),
 (["bench", "real", "--turn", "5,1"], "--turn 5,1"),
 (["bench", "real", "--prior-sigma", "50"], "--prior-sigma"),
 (["bench", "real", "--data", "{D}/adir", "--no-sim"], "neither brighton_beach/ nor aerial_template_matching/"),
 (["bench", "register", "--trials", "0"], "--trials"),
 (["bench", "render", "--trials", "-1"], "--trials"),
 (["bench", "render", "--world", "/nonexistent"], "/nonexistent"),
 (["bench", "ar", "--klv", "/nonexistent.klv"], "/nonexistent.klv"),
 (["bench", "nosuch"], "nosuch"),
 (["simulate", "--size", "0x0", "--out", "{O}/s"], "--size"),
 (["simulate", "--size", "big", "--out", "{O}/s"], "--size"),
 (["simulate", "--duration", "-5", "--out", "{O}/s"], "--duration"),
 (["simulate", "--fps", "0", "--out", "{O}/s"], "--fps"),
 (["simulate", "--hfov", "0", "--out", "{O}/s"], "--hfov"),
 (["simulate", "--world", "/nonexistent", "--out", "{O}/s"], "/nonexistent"),
 (["simulate", "--route", "/nonexistent.plan", "--out", "{O}/s"], "nonexistent"),
 (["simulate", "--imu-grade", "bogus", "--out", "{O}/s"], "bogus"),
 (["simulate", "--world", "{D}/badworld", "--out", "{O}/s"], "world.json:1:"),
 (["simulate", "--route", "{D}/bad.plan", "--out", "{O}/s"], "bad.plan: line 1"),
 (["simulate", "--route", "{D}/bad.waypoints", "--out", "{O}/s"], "bad.waypoints: not a QGC .plan, a QGC WPL file or a JSON waypoint list"),
 (["replay", LOG, "--out", "{O}/r", "--frames", "{D}/adir"], "no frames.csv"),
 (["replay", LOG, "--out", "{O}/r", "--config", "{D}/bad.toml"], "not valid TOML"),
 (["simulate", "--gimbal", "sideways", "--out", "{O}/s"], "sideways"),
 (["simulate", "--out", "{D}/afile"], "afile"),
 (["demo", "--duration", "-1", "--out", "{O}/d"], "--duration"),
 (["demo", "--out", "{D}/afile"], "afile"),
 (["nosuchcommand"], "nosuchcommand"),
]


@pytest.fixture(scope="module")
def bad_inputs(tmp_path_factory):
    from navfuse.apps.replay import replay

    d = tmp_path_factory.mktemp("bad")
    (d / "empty.tlog").write_bytes(b"")
    (d / "random.tlog").write_bytes(bytes((i * 7919 + 13) % 256 for i in range(5000)))
    (d / "adir").mkdir()
    (d / "notrun").mkdir()
    (d / "broken.json").write_text('{"lag_s": ')
    (d / "range.json").write_text('{"navigator": {"smoother": {"lag_s": -1}}}')
    (d / "afile").write_text("hi\n")
    (d / "tok.txt").write_text("short\n")
    (d / "notavideo.txt").write_text("x\n")
    (d / "badworld").mkdir()
    (d / "badworld" / "world.json").write_text("{not json")
    (d / "bad.plan").write_text("{mission: 1}")
    (d / "bad.waypoints").write_text("hello\n")
    (d / "bad.toml").write_text("[navigator\nlag_s = 1\n")
    replay(LOG, str(d / "run"))
    return d


SUBPROCESS = {i for i, (argv, _) in enumerate(CASES) if argv[0] not in {a[0] for a, _ in CASES[:i]}}


def _as_subprocess(args: list) -> tuple:
    env = {**os.environ, "CI": "1"}
    env.pop("NAVFUSE_TOKEN", None)
    p = subprocess.run([sys.executable, "-m", "navfuse.cli", *args], capture_output=True, text=True, timeout=20,
                       stdin=subprocess.DEVNULL, env=env)
    return p.returncode, p.stdout, p.stderr


def _in_process(args: list, monkeypatch, capfd) -> tuple:
    monkeypatch.setenv("CI", "1")
    monkeypatch.delenv("NAVFUSE_TOKEN", raising=False)
    monkeypatch.setattr(sys, "stdin", io.StringIO(""))
    timed = threading.current_thread() is threading.main_thread()

    def over(*_):
        raise TimeoutError(f"navfuse {' '.join(args)}: still running after 20 s")

    previous = signal.signal(signal.SIGALRM, over) if timed else None
    if timed:
        signal.alarm(20)
    try:
        code = main(args)
    finally:
        if timed:
            signal.alarm(0)
            signal.signal(signal.SIGALRM, previous)
    out, err = capfd.readouterr()
    return code, out, err


@pytest.mark.parametrize("i", range(len(CASES)), ids=[" ".join(a[:3]) + f" #{i}" for i, (a, _) in enumerate(CASES)])
def test_bad_input_is_one_line_exit_2_and_leaves_nothing(bad_inputs, tmp_path, monkeypatch, capfd, i):
    argv, expected = CASES[i]
    out = tmp_path / "out"
    out.mkdir()
    args = [a.replace("{D}", str(bad_inputs)).replace("{O}", str(out)) for a in argv]
    code, stdout, stderr = _as_subprocess(args) if i in SUBPROCESS else _in_process(args, monkeypatch, capfd)
    lines = stderr.strip().splitlines()
    assert code == 2, (code, stderr[-2000:])
    assert len(lines) == 1 and lines[0].startswith("navfuse: error: "), lines
    assert expected in lines[0] and "Traceback" not in stderr + stdout
    assert list(out.iterdir()) == [], "left behind: " + ", ".join(x.name for x in out.iterdir())
    assert (bad_inputs / "afile").read_text() == "hi\n"
