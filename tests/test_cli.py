"""The command line: inspect's JSON contract, and one clear line (exit 2) for every bad input."""
import json
import subprocess
import sys

import numpy as np
import pytest
from conftest import BUNDLED_PX4LOG
from logfactory import T0_UNIX, write_vehicle_tlog

from navfuse.cli import main
from navfuse.io.tlog_writer import TlogWriter


def test_inspect_json_contract(capsys):
    assert main(["inspect", str(BUNDLED_PX4LOG), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    for key in ("file", "format", "duration_s", "messages", "sensors", "warnings", "skipped_bytes"):
        assert key in out
    for key in ("imu", "gnss", "baro", "truth", "onboard_estimate", "camera"):
        assert key in out["sensors"]
    assert out["messages"]["IMU"]["count"] == 5742
    assert 75 <= out["sensors"]["imu"]["rate_hz"] <= 90


def test_inspect_text(capsys):
    assert main(["inspect", str(BUNDLED_PX4LOG)]) == 0
    out = capsys.readouterr().out
    assert "DF:IMU" in out and "dataflash" in out


def _no_imu_tlog(path):
    with TlogWriter(path) as w:
        for i in range(20):
            w.write(w.mav.gps_raw_int_encode(1000 * i, 3, 1, 2, 3, 100, 100, 0, 0, 9), T0_UNIX + 0.2 * i)


def _cases(tmp_path):
    good = tmp_path / "good.tlog"
    write_vehicle_tlog(good, duration_s=1.0)
    data = good.read_bytes()
    rng = np.random.default_rng(7)
    files = {
        "missing": (tmp_path / "nope.tlog", None, "no such file"),
        "empty": (tmp_path / "empty.tlog", b"", "empty file"),
        "random": (tmp_path / "random.bin", rng.integers(0, 256, 20000, dtype=np.uint8).tobytes(), "not a MAVLink"),
        "truncated": (tmp_path / "trunc.tlog", data[:30], "truncated inside its first message"),
        "no_imu": (tmp_path / "noimu.tlog", None, "no IMU"),
        "directory": (tmp_path, None, "is a directory"),
    }
    for path, content, _ in files.values():
        if content is not None:
            path.write_bytes(content)
    _no_imu_tlog(files["no_imu"][0])
    return files


@pytest.mark.parametrize("case", ["missing", "empty", "random", "truncated", "no_imu", "directory"])
def test_bad_input_one_line_exit_2(tmp_path, capsys, case):
    path, _, problem = _cases(tmp_path)[case]
    assert main(["inspect", str(path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    assert problem in err[0] and str(path) in err[0] and "Traceback" not in err[0]


def test_cut_mid_message_is_usable_with_a_warning(tmp_path, capsys):
    good = tmp_path / "good.tlog"
    write_vehicle_tlog(good, duration_s=1.0)
    cut = tmp_path / "cut.tlog"
    cut.write_bytes(good.read_bytes()[:-9])
    assert main(["inspect", str(cut), "--json"]) == 0
    captured = capsys.readouterr()
    out = json.loads(captured.out)
    assert out["skipped_bytes"] > 0 and any("ends inside a message" in w for w in out["warnings"])
    err = captured.err.strip().splitlines()  # usable, so exit 0, but one line says what was lost
    assert len(err) == 1 and str(cut) in err[0] and "ends inside a message" in err[0]


def test_console_script_no_traceback(tmp_path):
    """The real process: exit 2 and one line, for a user mistake."""
    r = subprocess.run([sys.executable, "-m", "navfuse.cli", "inspect", str(tmp_path / "missing.tlog")],
                       capture_output=True, text=True)
    assert r.returncode == 2
    assert r.stderr.strip().count("\n") == 0 and "no such file" in r.stderr and "Traceback" not in r.stderr


def test_demo_writes_the_report_and_navfuse_resists_the_spoof(tmp_path, capsys):
    d = tmp_path / "demo"
    assert main(["demo", "--out", str(d), "--duration", "120"]) == 0
    s = json.loads((d / "inspect.json").read_text())
    assert s["sensors"]["imu"]["count"] == 5742
    real = json.loads((d / "real_run" / "summary.json").read_text())
    assert real["vs_onboard_estimate"]["horizontal_rmse_m"] < 2.0
    assert (d / "report.html").is_file() and json.loads((d / "report.json").read_text())
    ramp = {k: json.loads((d / k / "summary.json").read_text())["attacks"][0] for k in ("navfuse", "gnss_only")}
    # The GNSS alone follows the 2 m/s ramp for 60 s; navfuse, with the camera, does not.
    assert ramp["gnss_only"]["max_error_in_window_m"] > 100.0
    assert ramp["navfuse"]["rmse_in_window_m"] < 10.0
    # Both camera front ends had frames (the gimbal programme has nadir and oblique views).
    fixes = (d / "navfuse" / "fixes.csv").read_text()
    assert ",ortho," in fixes and ",render," in fixes
    # The overlay video is real MP4 frames, and its stills are in the report.
    import cv2

    cap = cv2.VideoCapture(str(d / "overlay.mp4"))
    ok, img = cap.read()
    assert ok and img.shape == (480, 640, 3)
    assert int(cap.get(cv2.CAP_PROP_FRAME_COUNT)) > 100
    assert (d / "report.html").read_text().count("<figcaption>AR overlay with navfuse") == 4
    # One ST 0601 packet per overlay frame; recomputed through the ST 0601 chain, its frame centre is its own.
    from navfuse.bench.ar import run_ar_klv

    klv = run_ar_klv(str(d / "overlay.klv"))
    assert klv["klv_packets"] == int(cap.get(cv2.CAP_PROP_FRAME_COUNT)) and klv["bad_checksums"] == 0
    assert klv["frame_centre_error_by_method_m"]["slant"]["max"] < 0.5
    assert "headline" in capsys.readouterr().out


def test_bench_kitti_spoof_bad_spec_is_one_line_exit_2(capsys):
    assert main(["bench", "kitti", "--spoof", "ramp:start=200,rate=x"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "ramp:start=200,rate=x" in err[0] and "Traceback" not in err[0]
    assert main(["bench", "kitti", "--spoof", "step:start=1,dur=2,north=3", "--gps-every", "10"]) == 2
    assert "--gps-every" in capsys.readouterr().err


def test_bench_integrity_flights_bad_options_are_one_line_exit_2(tmp_path, capsys):
    assert main(["bench", "integrity", "--no-kitti", "--flights", str(tmp_path), "--seeds", "0"]) == 2
    assert "--seeds" in capsys.readouterr().err
    assert main(["bench", "integrity", "--no-kitti", "--flights", str(tmp_path), "--turku", str(tmp_path / "x")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--turku" in err[0] and "not a directory" in err[0]


@pytest.mark.parametrize("case", ["no_imu"])
def test_replay_of_a_log_that_cannot_be_navigated_exits_2_and_leaves_nothing(tmp_path, capsys, case):
    path, _, problem = _cases(tmp_path)[case]
    out = tmp_path / "run"
    assert main(["replay", str(path), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and problem in err[0] and str(path) in err[0], err
    assert not out.exists()


def test_version(capsys):
    import importlib.metadata

    assert main(["--version"]) == 0
    assert capsys.readouterr().out.strip() == f"navfuse {importlib.metadata.version('navfuse')}"


def _subparsers(parser, name="navfuse"):
    """(name, parser) of every command and benchmark."""
    import argparse

    for a in parser._actions:
        if isinstance(a, argparse._SubParsersAction):
            for n, sp in a.choices.items():
                yield f"{name} {n}", sp
                yield from _subparsers(sp, f"{name} {n}")


def test_every_help_gives_its_defaults_and_examples_that_parse():
    import argparse
    import shlex

    from navfuse.cli import build_parser

    commands = list(_subparsers(build_parser()))
    assert len(commands) >= 14
    for name, sp in commands:
        assert sp.epilog and sp.epilog.startswith("examples:"), name
        for a in sp._actions:
            if a.option_strings and a.default not in (None, False, argparse.SUPPRESS):
                assert "default" in (a.help or ""), (name, a.option_strings)
        for line in sp.epilog.splitlines()[1:]:
            argv = shlex.split(line, comments=True)
            assert argv[0] == "navfuse" and " ".join(argv[1:]).startswith(name.split(" ", 1)[1]), line
            if "NAME" not in argv:
                build_parser().parse_args(argv[1:])  # argparse exits on a wrong option or value


def test_every_typed_option_refuses_a_bad_value_in_one_line(capsys):
    """Walks every option that converts its value (numbers, choices): "abc", "nan" and "-1e309" where a
    number is expected, a word outside the choices: exit 2, one line naming the option, no traceback."""
    from navfuse.cli import build_parser

    checked = 0
    for name, sp in _subparsers(build_parser()):
        prefix = name.split(" ")[1:]
        for a in sp._actions:
            if not a.option_strings or a.nargs == 0:
                continue
            bad = ["not-a-choice"] if a.choices else (["abc", "nan", "-1e309"] if a.type not in (None, str) else [])
            for value in bad:
                capsys.readouterr()
                rc = main(prefix + [a.option_strings[-1], value])
                err = capsys.readouterr().err
                assert rc == 2 and err.count("\n") == 1 and a.option_strings[-1] in err, (name, a.option_strings,
                                                                                           value, err)
                assert "Traceback" not in err
                checked += 1
    assert checked >= 60, checked
