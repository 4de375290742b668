"""Photos located against a map (navfuse.register.locate, navfuse locate): the search's maths, the geometry on
a photo made from the map at a known pose, and real DJI photos against a real orthophoto (skipped without
../shared/data)."""
from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from navfuse.cli import main
from navfuse.io.camera_csv import Intrinsics
from navfuse.io.photo_meta import read_photo_meta, xmp_fields
from navfuse.register.global_search import MaskedNCC, ground_to_image, highpass, masked_ncc
from navfuse.register.locate import PhotoLocator, PhotoPrior, R_enu_cam_of_angles, angles_of_R_enu_cam
from navfuse.terrain.world import DEFAULT_WORLD_DIR, world_from_manifest

REAL = Path(__file__).resolve().parents[2] / "shared" / "data" / "real" / "brighton_beach"
needs_real = pytest.mark.skipif(not REAL.is_dir(), reason="../shared/data/real/brighton_beach is not here")


def _texture(seed: int, shape=(90, 110)) -> np.ndarray:
    import cv2

    rng = np.random.default_rng(seed)
    return cv2.GaussianBlur(rng.normal(size=shape).astype(np.float32), (0, 0), 2.0)


@settings(max_examples=30, deadline=None)
@given(st.integers(0, 10_000), st.integers(0, 50), st.integers(0, 60), st.floats(0.2, 5.0), st.floats(-3.0, 3.0))
def test_masked_ncc_finds_a_cut_of_the_image_at_its_place_whatever_its_brightness(seed, r, c, gain, bias):
    """A template cut from the image (under a disk mask), its brightness changed by any gain and bias: the
    NCC peaks at the cut's offset with 1, and offsets too little of it overlaps score -1."""
    img = _texture(seed)
    T = img[r:r + 40, c:c + 50] * gain + bias
    yy, xx = np.mgrid[0:40, 0:50]
    M = ((yy - 20) ** 2 + (xx - 25) ** 2 <= 19 ** 2).astype(np.float32)
    valid = np.ones_like(img)
    S = masked_ncc(img, valid, T, M, min_cover=0.5)
    assert np.unravel_index(int(np.argmax(S)), S.shape) == (r, c)
    assert S[r, c] == pytest.approx(1.0, abs=1e-3)
    valid[:, :] = 0
    valid[:, :30] = 1  # only the left 30 columns are map
    S = masked_ncc(img, valid, T, M, min_cover=0.9)
    assert (S[:, 25:] == -1).all()  # the disk is at most a quarter on the map there


@settings(max_examples=20, deadline=None)
@given(st.integers(0, 10_000))
def test_one_scorer_for_many_templates_is_the_ncc_summed_out_at_every_offset(seed):
    """The image's spectra taken once and reused: each template's scores are the masked NCC written out as
    sums (at sampled offsets), whatever the templates scored before it."""
    rng = np.random.default_rng(seed)
    img = _texture(seed, (70, 83))
    valid = (rng.random(img.shape) > 0.15).astype(np.float32)
    scorer = MaskedNCC(img, valid)
    for k in range(3):
        T = _texture(seed + k + 1, (21 + 4 * k, 30 - 3 * k)) * rng.uniform(0.5, 3.0)
        M = (rng.random(T.shape) > 0.3).astype(np.float32)
        S = scorer.scores(T, M, min_cover=0.0)
        assert S.shape == (img.shape[0] - T.shape[0] + 1, img.shape[1] - T.shape[1] + 1)
        for r, c in rng.integers(0, S.shape, size=(6, 2)):
            W = (M * valid[r:r + T.shape[0], c:c + T.shape[1]]).astype(np.float64)
            a, b = T.astype(np.float64), img[r:r + T.shape[0], c:c + T.shape[1]].astype(np.float64)
            n = W.sum()
            da, db = a - (W * a).sum() / n, b - (W * b).sum() / n
            want = (W * da * db).sum() / math.sqrt((W * da * da).sum() * (W * db * db).sum())
            assert S[r, c] == pytest.approx(want, abs=1e-4)


@settings(max_examples=30, deadline=None)
@given(st.integers(0, 10_000), st.floats(-5.0, 5.0))
def test_highpass_ignores_a_brightness_offset_and_is_zero_off_the_mask(seed, offset):
    a = _texture(seed)
    m = np.zeros_like(a)
    m[10:70, 5:90] = 1
    h = highpass(a, m, 4.0)
    assert np.allclose(highpass(a + offset, m, 4.0), h, atol=1e-4)
    assert (h[m == 0] == 0).all()


@settings(max_examples=100, deadline=None)
@given(st.floats(-179.0, 179.0), st.floats(-89.0, 0.0), st.floats(-80.0, 80.0))
def test_gimbal_angles_round_trip(yaw, pitch, roll):
    R = R_enu_cam_of_angles(yaw, pitch, roll)
    assert np.allclose(R @ R.T, np.eye(3), atol=1e-12)
    back = angles_of_R_enu_cam(R)
    assert np.allclose(R_enu_cam_of_angles(*back), R, atol=1e-9)
    assert abs(back[2]) <= 90.0 + 1e-9  # the representation that keeps |roll| <= 90
    if abs(pitch) < 88.0:
        assert back == pytest.approx((yaw, pitch, roll), abs=1e-6)


def test_nadir_looks_down_with_the_image_top_towards_the_yaw():
    R = R_enu_cam_of_angles(30.0, -90.0, 0.0)
    assert np.allclose(R[:, 2], [0, 0, -1], atol=1e-12)  # boresight down
    up = -R[:, 1]  # the image's top edge, on the ground
    assert math.degrees(math.atan2(up[0], up[1])) == pytest.approx(30.0)


@pytest.fixture(scope="module")
def flat_swellendam():
    return world_from_manifest({"orthophotos": ["ortho_south_3420B.tif"], "flat_height_m": 0.0}, DEFAULT_WORLD_DIR)


def _photo_of_map(world, loc, C, yaw_deg, K, size=(640, 480), ground_m=0.0):
    """The map as a nadir camera at ``C`` with ``yaw_deg`` sees it over flat ground at ``ground_m`` (through the
    plane homography of navfuse.register.global_search)."""
    import cv2

    fe = loc._front_end(2.0)
    A = np.vstack([loc._px_to_en(C), [0, 0, 1]])
    H = ground_to_image(K, R_enu_cam_of_angles(yaw_deg, -90.0, 0.0), C, ground_m) @ A
    return np.clip(cv2.warpPerspective(fe.map_gray, H, size, flags=cv2.INTER_LINEAR) * 255, 0, 255).astype(np.uint8)


def test_a_photo_made_from_the_map_is_found_from_a_prior_40_m_and_5_deg_off(flat_swellendam):
    """Nadir, 400 m above flat ground, yaw 30 deg: from a prior 40 m and 5 deg off the position comes back
    within one map pixel (2.3-2.8 m), the attitude within 1 deg, the truth inside the 3-sigma; from a prior whose
    footprint is off the map, and for a blank photo, a refusal that says why."""
    w = flat_swellendam
    loc = PhotoLocator(w)
    K = np.array([[500.0, 0, 319.5], [0, 500.0, 239.5], [0, 0, 1]])
    C = w.frame.lla_to_enu(-34.035, 20.512, 400.0)
    img = _photo_of_map(w, loc, C, 30.0, K)
    intr = Intrinsics(K, 640, 480)
    lat, lon, alt = w.frame.enu_to_lla(C + np.array([32.0, -24.0, 0.0]))
    r = loc.locate(img, intr, PhotoPrior(float(lat), float(lon), float(alt), 35.0, sigma_h_m=30.0, sigma_ang_deg=2.0))
    assert r.accepted, r.reason
    e = (r.p_enu - C)[:2]
    assert np.hypot(*e) < 2.5, e
    # Near nadir yaw and roll trade (gimbal lock): the rotation is what must come back.
    dR = R_enu_cam_of_angles(r.yaw_deg, r.pitch_deg, r.roll_deg).T @ R_enu_cam_of_angles(30.0, -90.0, 0.0)
    assert math.degrees(math.acos(np.clip((np.trace(dR) - 1) / 2, -1, 1))) < 1.0
    assert e @ np.linalg.solve(r.cov_enu[:2, :2], e) < 11.83  # chi2(2) at 3 sigma
    far = w.frame.enu_to_lla(C + np.array([0.0, -8000.0, 0.0]))
    off = loc.locate(img, intr, PhotoPrior(float(far[0]), float(far[1]), 400.0, 30.0, sigma_h_m=20.0))
    assert not off.accepted and "footprint" in off.reason
    blank = loc.locate(np.full_like(img, 128), intr, PhotoPrior(float(lat), float(lon), float(alt), 35.0))
    assert not blank.accepted and blank.reason


def test_the_search_finds_the_ground_the_terrain_model_misses(flat_swellendam):
    """The ground is 40 m above the terrain model's (0 m) under a camera 400 m up: the photo's scale is that of
    360 m above the ground. The search over heights finds the factor 0.9, correlates better than at the
    model's ground alone, and puts the place within two coarse pixels (4 map pixels) of the truth."""
    from navfuse.register.locate import LocateConfig, agl_factors, yaw_hypotheses

    w = flat_swellendam
    K = np.array([[500.0, 0, 319.5], [0, 500.0, 239.5], [0, 0, 1]])
    C = w.frame.lla_to_enu(-34.035, 20.512, 400.0)
    prior = PhotoPrior(-34.035, 20.512, 400.0, 35.0, sigma_h_m=20.0, sigma_ang_deg=2.0)
    p_prior = C + np.array([25.0, -15.0, 0.0])
    found = {}
    for s in (0.1, 0.0):
        loc = PhotoLocator(w, LocateConfig(agl_search=s))
        img = _photo_of_map(w, loc, C, 30.0, K, ground_m=40.0).astype(np.float32) / 255.0
        fe = loc._front_end(prior.sigma_ang_deg)
        found[s] = loc._search(img, K, p_prior, prior, yaw_hypotheses(prior, loc.cfg), 0.0, fe)
    assert list(agl_factors(LocateConfig(agl_search=0.1))) == pytest.approx([0.9, 1.0, 1.1])
    assert found[0.1].agl_factor == pytest.approx(0.9) and found[0.0].agl_factor == 1.0
    assert found[0.1].ncc > found[0.0].ncc + 0.05, (found[0.1].ncc, found[0.0].ncc)
    assert np.hypot(*(found[0.1].p_enu - C)[:2]) < 4 * loc._front_end(2.0).gsd_m
    assert abs(found[0.1].yaw_deg - 30.0) <= 2.0


def test_xmp_fields_are_read_from_attributes_and_elements():
    raw = (b'<x drone-dji:GimbalYawDegree="-140.0" drone-dji:RelativeAltitude="+39.90">'
           b'<drone-dji:GimbalPitchDegree>-89.9</drone-dji:GimbalPitchDegree>')
    assert xmp_fields(raw) == {"gimbal_yaw_deg": -140.0, "relative_alt_m": 39.9, "gimbal_pitch_deg": -89.9}


def test_a_photo_without_exif_needs_a_prior_and_a_bad_option_is_one_line(tmp_path, capsys):
    import cv2

    photo = tmp_path / "plain.png"
    cv2.imwrite(str(photo), np.zeros((48, 64), np.uint8))
    world = str(DEFAULT_WORLD_DIR)
    assert main(["locate", str(photo), "--world", world]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and str(photo) in err[0] and "--prior" in err[0] and "Traceback" not in err[0]
    assert main(["locate", str(photo), "--world", world, "--prior", "1,2"]) == 2
    assert "--prior" in capsys.readouterr().err
    assert main(["locate", str(photo), "--world", world, "--prior=-34.03,20.51,400", "--intrinsics", "0,1,2,3"]) == 2
    assert "--intrinsics" in capsys.readouterr().err


def test_a_geotiff_tagged_degrees_with_a_transform_in_metres_is_refused(tmp_path, capsys):
    import rasterio
    from rasterio.transform import Affine

    bad = tmp_path / "mislabelled.tif"
    with rasterio.open(bad, "w", driver="GTiff", width=20, height=20, count=3, dtype="uint8", crs="EPSG:4326",
                       transform=Affine(0.5, 0.0, 576667.0, 0.0, -0.5, 5188223.0)) as ds:
        ds.write(np.full((3, 20, 20), 100, np.uint8))
    photo = tmp_path / "p.png"
    import cv2

    cv2.imwrite(str(photo), np.zeros((48, 64), np.uint8))
    assert main(["locate", str(photo), "--world", str(bad), "--ground-alt", "0",
                 "--prior", "46.8,-91.99,200", "--intrinsics", "50,50,32,24"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and str(bad) in err[0] and "degrees" in err[0], err


@needs_real
def test_the_exif_of_a_real_dji_photo():
    m = read_photo_meta(REAL / "images" / "DJI_0026.JPG")
    assert (m.width, m.height) == (1000, 562)
    assert m.fx_px == pytest.approx(20.0 / 36.0 * 1000.0)  # FocalLengthIn35mmFilm 20 mm; SfM says 558.3
    import csv

    row = next(r for r in csv.DictReader(open(REAL / "photos.csv")) if r["name"] == "DJI_0026.JPG")
    assert m.lat_deg == pytest.approx(float(row["lat"]), abs=2e-6) and m.lon_deg == pytest.approx(float(row["lon"]), abs=2e-6)


@needs_real
def test_locate_a_real_photo_from_its_exif_within_2_m_of_structure_from_motion(tmp_path, capsys):
    """DJI_0026 (inside the map), its EXIF position and focal length only (no attitude: nadir, yaw unknown):
    within 2 m of its structure-from-motion position, inside its 3-sigma, in the JSON with the issue's keys.
    DJI_0018, whose footprint hangs over the map's edge, is refused with a reason."""
    out = tmp_path / "loc.json"
    assert main(["locate", str(REAL / "images" / "DJI_0026.JPG"), str(REAL / "images" / "DJI_0018.JPG"),
                 "--world", str(REAL / "orthophoto_0p5m.tif"), "--ground-alt", "158.5", "--json", str(out)]) == 0
    rows = json.loads(out.read_text())["photos"]
    assert {"file", "accepted", "reason", "lat", "lon", "alt_m", "yaw_deg", "pitch_deg", "roll_deg", "sigma_h_m",
            "ms"} <= set(rows[0])
    shots = {f["properties"]["filename"]: f["geometry"]["coordinates"]
             for f in json.loads((REAL / "shots.geojson").read_text())["features"]}
    lon, lat, _ = shots["DJI_0026.JPG"]
    r = rows[0]
    assert r["accepted"], r["reason"]
    d_n = (r["lat"] - lat) * 111_132.0
    d_e = (r["lon"] - lon) * 111_320.0 * math.cos(math.radians(lat))
    err = math.hypot(d_e, d_n)
    assert err < 2.0 and err < 3.0 * r["sigma_h_m"], (err, r)
    assert not rows[1]["accepted"] and rows[1]["reason"]
    assert "DJI_0026.JPG: lat" in capsys.readouterr().out


def test_a_palette_geotiff_in_metres_reads_with_its_colours_and_its_black_fill_masked(tmp_path):
    import rasterio
    from rasterio.transform import Affine

    from navfuse.terrain.ortho import read_projected_map

    p = tmp_path / "pal.tif"
    idx = np.full((30, 40), 255, np.uint8)
    idx[5:25, 8:32] = np.arange(20 * 24).reshape(20, 24) % 200 + 1
    with rasterio.open(p, "w", driver="GTiff", width=40, height=30, count=1, dtype="uint8", crs="EPSG:32643",
                       transform=Affine(0.5, 0.0, 313101.0, 0.0, -0.5, 3724912.0)) as ds:
        ds.write(idx, 1)
        ds.write_colormap(1, {i: (i, i, i, 255) for i in range(255)} | {255: (0, 0, 0, 255)})
    m = read_projected_map(p)
    assert m.gsd_m == pytest.approx(0.5) and m.crs == "EPSG:32643"
    assert m.valid[5:25, 8:32].all() and not m.valid[0].any()  # the corners' pure black is the fill
    assert m.gray[6, 9] == pytest.approx(idx[6, 9] / 255.0, abs=1e-3)
    assert np.allclose(m.xy(0, 0), [313101.25, 3724911.75])


def test_the_track_figures_see_a_jump():
    from navfuse.register.video_track import track_figures

    rows = [{"t_s": 0.5 * i, "fixed": True, "x_m": 5.0 * i, "y_m": 0.0, "ms": 1.0} for i in range(30)]
    clean = track_figures(rows)
    assert clean["fixed_fraction"] == 1.0 and clean["p95_track_deviation_m"] < 0.5
    assert clean["max_speed_ratio"] == pytest.approx(1.0, abs=0.05) and clean["track_speed_median_mps"] == pytest.approx(10.0)
    rows[15] = dict(rows[15], y_m=40.0)  # one fix 40 m off the line
    rows[20] = dict(rows[20], fixed=False)
    bad = track_figures(rows)
    assert bad["fixed_fraction"] == pytest.approx(29 / 30, abs=1e-3) and bad["max_speed_ratio"] > 3.0


@pytest.mark.parametrize("turn_deg, found", [(15.0, True), (6.0, False)])
def test_a_frame_turned_12_deg_since_the_last_fix_is_tracked_when_the_window_covers_the_turn(turn_deg, found):
    """A video frame cut from the map at a heading 12 deg on from the previous fix's (what the real video's
    drone turns between two 2 Hz samples): searched within 15 deg it is found at its place and heading;
    within 6 deg the best is at the window's edge, the heading at least 6 deg off."""
    import cv2

    from navfuse.register.global_search import downsampled, similarity_of
    from navfuse.register.video_track import TrackConfig, track_step

    fine = _texture(5, (420, 420))
    fine = (fine - fine.min()) / (fine.max() - fine.min())
    ok = np.ones(fine.shape, bool)
    A = np.array([[0.5, 0.0, 0.0], [0.0, -0.5, 0.0]])  # 0.5 m pixels
    levels = {f: (*downsampled(fine, ok, A, f)[:2], 0.5 * f) for f in (2, 8)}
    shape = (60, 106)
    S_true = similarity_of((212.0, 205.0), 1.6, 52.0, shape)  # frame px -> fine map px
    frame = cv2.warpPerspective(fine, S_true, shape[::-1], flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP)
    S_prev = similarity_of((208.0, 209.0), 1.6, 40.0, shape)
    S, res = track_step(frame, S_prev, levels, TrackConfig(highpass_m=0.0), turn_deg)
    heading = math.degrees(math.atan2(S[1, 0], S[0, 0]))
    centre = S @ np.array([(shape[1] - 1) / 2.0, (shape[0] - 1) / 2.0, 1.0])
    if found:
        assert abs(heading - 52.0) <= 1.5 + 1e-9 and np.hypot(centre[0] - 212.0, centre[1] - 205.0) <= 2.5
    else:
        assert abs(heading - 52.0) >= 6.0 - 1e-9


def test_a_first_frame_between_the_search_grids_cells_is_found_at_its_heading_and_scale():
    """A first frame (no fix yet) cut from the map where the all-round search's grid is worst: its heading
    half a step between two of the grid's, its footprint midway (geometric) between two searched scales. The
    tracking pass over that grid cell finds its heading within 1.5 deg, its scale within 3 % and its centre
    within 2.5 px (before: it searched only +-3 deg and +-5 % around the grid's best, and on a grid of 12 deg
    and 8 scales 39 % apart a frame there did not correlate at all: found 144 deg off)."""
    import cv2

    from navfuse.register.global_search import downsampled, similarity_of
    from navfuse.register.video_track import (FIRST_FOOTPRINTS_M, FIRST_HEADING_STEP_DEG, FIRST_SCALES, TrackConfig,
                                              track_step)

    rng = np.random.default_rng(7)  # structure at every scale the two levels see (3-30 m)
    fine = sum(cv2.GaussianBlur(rng.normal(size=(800, 800)).astype(np.float32), (0, 0), s) * s for s in (6.0, 20.0, 60.0))
    fine = (fine - fine.min()) / (fine.max() - fine.min())
    ok = np.ones(fine.shape, bool)
    A = np.array([[0.5, 0.0, 0.0], [0.0, -0.5, 0.0]])  # 0.5 m pixels
    levels = {f: (*downsampled(fine, ok, A, f)[:2], 0.5 * f) for f in (2, 8)}
    shape = (60, 106)
    grid_m = np.geomspace(*FIRST_FOOTPRINTS_M, FIRST_SCALES)
    footprint_m = math.sqrt(grid_m[2] * grid_m[3])  # about 135 m
    heading = 4 * FIRST_HEADING_STEP_DEG + FIRST_HEADING_STEP_DEG / 2
    scale = footprint_m / 0.5 / shape[1]  # fine px per frame px
    S_true = similarity_of((410.0, 385.0), scale, heading, shape)
    frame = cv2.warpPerspective(fine, S_true, shape[::-1], flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP)
    S, res = track_step(frame, None, levels, TrackConfig(highpass_m=0.0), 0.0)
    found_deg = math.degrees(math.atan2(S[1, 0], S[0, 0]))
    centre = S @ np.array([(shape[1] - 1) / 2.0, (shape[0] - 1) / 2.0, 1.0])
    assert abs(found_deg - heading) <= 1.5 + 1e-9, found_deg
    assert math.sqrt(abs(np.linalg.det(S[:2, :2]))) == pytest.approx(scale, rel=0.03)
    assert np.hypot(centre[0] - 410.0, centre[1] - 385.0) <= 2.5, centre


def test_locate_video_tracks_frames_cut_from_a_map_along_a_turning_path(tmp_path, capsys):
    """``navfuse locate --video``: an MP4 of frames cut from a projected GeoTIFF along a path that flies 12 m/s
    and turns 20 deg/s (10 deg between two samples): every sampled frame fixed, its centre within 1.5 m and
    its heading within 3 deg of where it was cut; the JSON's rows carry WGS84 and the track's figures."""
    import cv2
    import rasterio
    from rasterio.transform import Affine

    from navfuse.register.global_search import similarity_of

    rng = np.random.default_rng(11)
    n = 700
    tex = sum(cv2.GaussianBlur(rng.normal(size=(n, n)).astype(np.float32), (0, 0), s) * s for s in (2.0, 6.0, 18.0))
    gray = np.clip(128 + 60 * tex / tex.std(), 0, 255).astype(np.uint8)
    x0, y0 = 500000.0, 4000000.0
    tif = tmp_path / "map.tif"
    with rasterio.open(tif, "w", driver="GTiff", width=n, height=n, count=3, dtype="uint8", crs="EPSG:32633",
                       transform=Affine(0.5, 0.0, x0, 0.0, -0.5, y0)) as ds:
        ds.write(np.stack([gray] * 3))
    fps, every, shape = 10, 0.5, (108, 192)
    vid = tmp_path / "flight.mp4"
    out = cv2.VideoWriter(str(vid), cv2.VideoWriter_fourcc(*"mp4v"), fps, shape[::-1])
    truth = {}
    for k in range(int(9 * fps)):
        t = k / fps
        heading = 30.0 + 20.0 * max(t - 2.0, 0.0)  # straight for 2 s, then turning at 20 deg/s
        # The centre flies 12 m/s along its heading (the frame's top edge), from the map's middle.
        if k == 0:
            c = np.array([n / 2.0, n / 2.0 + 60.0])
        else:
            a = math.radians(heading)
            c = c + 24.0 / fps * np.array([math.sin(a), -math.cos(a)])  # 12 m/s = 24 map px/s; rows grow south
        S = similarity_of(c, 0.7, heading, shape)
        img = cv2.warpPerspective(gray, S, shape[::-1], flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP)
        out.write(cv2.cvtColor(img, cv2.COLOR_GRAY2BGR))
        truth[k] = (x0 + 0.5 * (c[0] + 0.5), y0 - 0.5 * (c[1] + 0.5), heading)
    out.release()
    js = tmp_path / "track.json"
    assert main(["locate", "--video", str(vid), "--world", str(tif), "--every", str(every), "--json", str(js)]) == 0
    d = json.loads(js.read_text())
    rows = d["frames"]
    assert len(rows) == 18 and d["track"]["fixed_fraction"] == 1.0 and d["map_crs"] == "EPSG:32633"
    for r in rows:
        x, y, h = truth[r["frame"]]
        assert math.hypot(r["x_m"] - x, r["y_m"] - y) <= 1.5, r
        assert abs((r["heading_deg"] - h + 180.0) % 360.0 - 180.0) <= 3.0, r
        assert 36.0 < r["lat"] < 36.2 and 14.9 < r["lon"] < 15.1  # UTM 33N, 500 km E, 4000 km N
    assert capsys.readouterr().out.count("heading") == 18
