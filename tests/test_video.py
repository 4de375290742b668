"""Frames from a video file (`--video FILE` with its sidecar FILE.csv): real encoding and decoding by OpenCV's FFmpeg."""
import csv

import cv2
import numpy as np
import pytest

from navfuse.io.frames import FramesError, load_image, read_frames, read_frames_csv
from navfuse.io.video import SIDECAR_REQUIRED, read_video_frames, sidecar_path


def _video_of(frames_dir, out, fourcc="FFV1", drop_every=0):
    """frames.csv's images as one video (FFV1: lossless), and its sidecar. ``drop_every``: leave out
    every n-th camera row (a frame with no camera record is not used)."""
    frames, _ = read_frames_csv(frames_dir)
    with open(frames_dir / "frames.csv", newline="") as f:
        rows = sorted(csv.DictReader(f), key=lambda r: float(r["t"]))
    h, w = cv2.imread(frames[0].path).shape[:2]
    vw = cv2.VideoWriter(str(out), cv2.VideoWriter_fourcc(*fourcc), 2.0, (w, h))
    assert vw.isOpened()
    for fr in frames:
        vw.write(cv2.imread(fr.path, cv2.IMREAD_COLOR))
    vw.release()
    with open(sidecar_path(out), "w", newline="") as f:
        wr = csv.DictWriter(f, fieldnames=list(SIDECAR_REQUIRED))
        wr.writeheader()
        for i, r in enumerate(rows):
            if drop_every and i % drop_every == drop_every - 1:
                continue
            wr.writerow({"frame": i, **{k: r[k] for k in SIDECAR_REQUIRED if k != "frame"}})
    return frames


def test_a_lossless_video_gives_the_frames_pixels_and_camera(nadir_flight, tmp_path):
    video = tmp_path / "flight.mkv"
    frames = _video_of(nadir_flight, video, drop_every=7)
    vframes, warnings = read_frames(video)
    assert not warnings
    assert len(vframes) == len(frames) - len(frames) // 7
    by_t = {fr.t: fr for fr in frames}
    for vf in vframes[::5] + vframes[:1]:  # forward, then a step back (reopened)
        f0 = by_t[vf.t]
        np.testing.assert_array_equal(load_image(vf), cv2.imread(f0.path, cv2.IMREAD_COLOR))
        np.testing.assert_array_equal(vf.gimbal, f0.gimbal)
        np.testing.assert_array_equal(vf.intrinsics.K, f0.intrinsics.K)


def test_replay_of_a_video_is_the_replay_of_its_frames(nadir_flight, tmp_path):
    from navfuse.cli import main

    video = tmp_path / "flight.mkv"
    _video_of(nadir_flight, video)
    log = str(nadir_flight / "flight.tlog")
    assert main(["replay", log, "--frames", str(nadir_flight), "--out", str(tmp_path / "a")]) == 0
    assert main(["replay", log, "--video", str(video), "--world", str(nadir_flight), "--out", str(tmp_path / "b")]) == 0
    for name in ("fixes.csv", "trajectory.csv"):
        a, b = (tmp_path / "a" / name).read_text(), (tmp_path / "b" / name).read_text()
        assert a == b, name
    assert sum(1 for r in csv.DictReader(open(tmp_path / "b" / "fixes.csv")) if r["accepted"] == "1") >= 20
    # The overlay of the video run decodes the same video (config.json's frames_source): the same drawing.
    for run in ("a", "b"):
        assert main(["overlay", str(tmp_path / run), "--out", str(tmp_path / f"ov_{run}.mp4"), "--stills", "1"]) == 0
    assert (tmp_path / "ov_a.jsonl").read_text() == (tmp_path / "ov_b.jsonl").read_text()
    # H.264 (what browsers play), every drawn frame in it
    import av

    with av.open(str(tmp_path / "ov_a.mp4")) as c:
        assert c.streams.video[0].codec_context.name == "h264"
        n = sum(1 for _ in c.decode(video=0))
    assert n == sum(1 for _ in open(tmp_path / "ov_a.jsonl"))
    still_a, still_b = (cv2.imread(str(p)) for p in sorted(tmp_path.glob("ov_[ab]_still_*.png")))
    np.testing.assert_array_equal(still_a, still_b)


def test_sidecar_rows_that_do_not_fit_the_video_are_named_and_skipped(nadir_flight, tmp_path):
    video = tmp_path / "flight.mkv"
    frames = _video_of(nadir_flight, video)
    side = sidecar_path(video)
    lines = side.read_text().splitlines()
    cols = lines[0].split(",")
    bad_frame = lines[3].split(",")
    bad_frame[cols.index("frame")] = "9999"
    bad_size = lines[4].split(",")
    bad_size[cols.index("width")] = "640"
    side.write_text("\n".join(lines[:3] + [",".join(bad_frame), ",".join(bad_size)] + lines[5:]) + "\n")
    vframes, warnings = read_video_frames(video)
    assert len(vframes) == len(frames) - 2
    assert any(f"{side}:4: frame 9999 is not in the video" in w for w in warnings)
    assert any(f"{side}:5: 640x240 is not the video's 320x240" in w for w in warnings)


@pytest.mark.parametrize("case, expected", [
    ("no_sidecar", "no camera sidecar"),
    ("not_a_video", "expected a video file"),
    ("missing_column", "missing columns frame"),
])
def test_video_mistakes_are_named_and_exit_2(nadir_flight, tmp_path, case, expected, capsys):
    from navfuse.cli import main

    video = tmp_path / "flight.mkv"
    if case == "not_a_video":
        video = tmp_path / "flight.txt"
        video.write_text("not a video\n")
    else:
        _video_of(nadir_flight, video)
        if case == "no_sidecar":
            sidecar_path(video).unlink()
        else:
            side = sidecar_path(video)
            side.write_text(side.read_text().replace("frame,", "index,", 1))
    argv = ["replay", str(nadir_flight / "flight.tlog"), "--video", str(video), "--world", str(nadir_flight),
            "--out", str(tmp_path / "run")]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and expected in err[0] and "Traceback" not in err[0]


def test_a_video_opencv_cannot_decode_is_refused(tmp_path):
    bad = tmp_path / "broken.mp4"
    bad.write_bytes(b"\x00" * 4096)
    with pytest.raises(FramesError, match="not a video"):
        read_video_frames(bad)


def test_the_page_gets_the_video_frame_as_jpeg(nadir_flight, tmp_path):
    """`serve --video`: the page's /frames/N.jpg is frame N's pixels, decoded from the video."""
    from navfuse.feed.frames import FrameOutputs
    from navfuse.feed.hub import Hub
    from navfuse.feed.server import FeedServer

    video = tmp_path / "flight.mkv"
    frames = _video_of(nadir_flight, video)
    fo = FrameOutputs.open(video, nadir_flight, route_file=str(nadir_flight / "ground_route.json"))
    server = FeedServer(Hub(16), None, fo)
    fo.served.extend([fo.frames[30], fo.frames[2]])  # as on_frame records them, by sequence number
    for seq, k in ((0, 30), (1, 2)):
        jpeg = cv2.imdecode(np.frombuffer(server._frame_jpeg(str(seq)), np.uint8), cv2.IMREAD_COLOR)
        png = cv2.imread(frames[k].path, cv2.IMREAD_COLOR)
        assert jpeg.shape == png.shape and np.abs(jpeg.astype(int) - png).mean() < 3.0  # JPEG quality 90
    assert server._frame_jpeg("2") is None
