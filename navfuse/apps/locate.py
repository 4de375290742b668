"""``navfuse locate PHOTO... --world PATH``: each photo's camera pose from the map, with its covariance;
``navfuse locate --video FILE --world MAP.tif``: a video's frames tracked on the map.

The prior is ``--prior`` or the photo's own EXIF GPS (altitude and gimbal attitude from its DJI XMP when
present; otherwise nadir with the yaw unknown); the intrinsics ``--intrinsics`` or the EXIF focal length
(:mod:`navfuse.io.photo_meta`). The world is a directory with ``world.json``, or one orthophoto GeoTIFF over
flat ground at ``--ground-alt`` (or at the photo's XMP take-off altitude). The method:
:mod:`navfuse.register.locate`.

A video needs no camera model and no telemetry: its frames every ``--every`` seconds are similarities of an
orthophoto GeoTIFF in a projected CRS, the first searched over the whole map, each later one from the last
fix (:mod:`navfuse.register.video_track`). Each frame's line and JSON row give the frame centre's ground
point (map coordinates and WGS84), its heading, or why it was refused; the JSON adds the track's figures.
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from navfuse.console import UsageError, examples, number
from navfuse.io.camera_csv import Intrinsics
from navfuse.io.photo_meta import PhotoError, PhotoMeta, read_photo_meta
from navfuse.register.locate import PhotoLocator, PhotoPrior
from navfuse.register.video_track import TrackConfig, track_figures, track_video
from navfuse.terrain.dem import TerrainError
from navfuse.terrain.ortho import read_projected_map
from navfuse.terrain.world import load_world, world_from_geotiff

GEOTIFF_SUFFIXES = (".tif", ".tiff", ".gtiff")


def _floats(text: str, option: str, counts: tuple) -> list:
    parts = text.split(",")
    try:
        vals = [float(x) for x in parts]
    except ValueError:
        vals = []
    if len(parts) not in counts or len(vals) != len(parts) or not all(np.isfinite(vals)):
        want = " or ".join(str(c) for c in counts)
        raise UsageError(f"{option} {text!r}: expected {want} comma-separated numbers")
    return vals


def prior_of(meta: PhotoMeta, prior_arg, sigma_arg) -> PhotoPrior:
    """The photo's prior (module doc); UsageError naming the photo when it has none."""
    h, ang = _floats(sigma_arg, "--prior-sigma", (2,)) if sigma_arg else (30.0, 5.0)
    if h <= 0 or ang <= 0:
        raise UsageError(f"--prior-sigma {sigma_arg!r}: both sigmas must be positive")
    if prior_arg:
        v = _floats(prior_arg, "--prior", (3, 6))
        if abs(v[0]) > 90 or abs(v[1]) > 180:
            raise UsageError(f"--prior {prior_arg!r}: latitude within +-90 and longitude within +-180 expected")
        att = dict(yaw_deg=v[3], pitch_deg=v[4], roll_deg=v[5]) if len(v) == 6 else {}
        return PhotoPrior(v[0], v[1], v[2], sigma_h_m=h, sigma_ang_deg=ang, **att)
    x = meta.xmp
    alt = x.get("absolute_alt_m", meta.alt_m)
    if meta.lat_deg is None or alt is None:
        raise UsageError(f"{meta.path}: no GPS position (latitude, longitude, altitude) in its EXIF; give "
                         f"--prior LAT,LON,ALT_M[,YAW,PITCH,ROLL]")
    return PhotoPrior(meta.lat_deg, meta.lon_deg, alt, x.get("gimbal_yaw_deg"), x.get("gimbal_pitch_deg", -90.0),
                      x.get("gimbal_roll_deg", 0.0), h, ang)


def intrinsics_of(meta: PhotoMeta, arg) -> Intrinsics:
    if arg:
        fx, fy, cx, cy = _floats(arg, "--intrinsics", (4,))
        if fx <= 0 or fy <= 0:
            raise UsageError(f"--intrinsics {arg!r}: the focal lengths must be positive")
        return Intrinsics(np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]]), meta.width, meta.height)
    K = meta.K()
    if K is None:
        raise UsageError(f"{meta.path}: no focal length in its EXIF; give --intrinsics FX,FY,CX,CY (pixels)")
    return Intrinsics(K, meta.width, meta.height)


def world_of(path: str, ground_alt, meta: PhotoMeta):
    p = Path(path)
    if p.suffix.lower() in GEOTIFF_SUFFIXES:
        x = meta.xmp
        if ground_alt is None and "absolute_alt_m" in x and "relative_alt_m" in x:
            ground_alt = x["absolute_alt_m"] - x["relative_alt_m"]  # the take-off point's altitude
        if ground_alt is None:
            raise UsageError(f"{p}: a GeoTIFF has no terrain; give --ground-alt M (the ground's altitude, in the "
                             f"photo's GPS altitude reference)")
        return world_from_geotiff(p, ground_alt)
    return load_world(p)


def row_of(name: str, r) -> dict:
    """The JSON row of one photo (the issue's keys, then what the gates saw)."""
    def rnd(v, n):
        return None if v is None else round(float(v), n)

    return {"file": name, "accepted": r.accepted, "reason": r.reason, "lat": rnd(r.lat_deg, 8),
            "lon": rnd(r.lon_deg, 8), "alt_m": rnd(r.alt_m, 2), "yaw_deg": rnd(r.yaw_deg, 2),
            "pitch_deg": rnd(r.pitch_deg, 2), "roll_deg": rnd(r.roll_deg, 2), "sigma_h_m": rnd(r.sigma_h_m, 3),
            "ms": r.ms, "quality": r.quality}


def command(args) -> int:
    if bool(args.photos) == bool(args.video):
        raise UsageError("give PHOTO... or --video FILE (one of them)")
    return video_command(args) if args.video else photos_command(args)


def video_command(args) -> int:
    """``--video``: every sampled frame's line, then the JSON (module doc)."""
    from rasterio.warp import transform

    photo_only = [o for o, v in (("--prior", args.prior), ("--prior-sigma", args.prior_sigma),
                                 ("--intrinsics", args.intrinsics), ("--ground-alt", args.ground_alt)) if v is not None]
    if photo_only:
        raise UsageError(f"{', '.join(photo_only)}: for photos; a video is tracked without a prior or a camera model")
    if Path(args.world).suffix.lower() not in GEOTIFF_SUFFIXES:
        raise UsageError(f"--world {args.world}: --video needs an orthophoto GeoTIFF in a projected CRS (UTM)")
    if not Path(args.video).is_file():
        raise UsageError(f"--video {args.video}: no such file")
    try:
        m = read_projected_map(args.world)
    except TerrainError as exc:
        raise UsageError(str(exc)) from None

    def show(row):
        lon, lat = transform(m.crs, "EPSG:4326", [row["x_m"]], [row["y_m"]])
        row["lat"], row["lon"] = round(lat[0], 8), round(lon[0], 8)
        where = (f"lat {row['lat']:.7f} lon {row['lon']:.7f} (x {row['x_m']:.1f} y {row['y_m']:.1f} m), "
                 f"heading {row['heading_deg']:.0f} deg")
        print(f"frame {row['frame']} at {row['t_s']:.1f} s: " + (where if row["fixed"] else f"refused: {row['reason']}")
              + f" ({row['ms']:.0f} ms)")

    try:
        rows = track_video(args.video, m, TrackConfig(every_s=args.every, max_turn_dps=args.max_turn), show)
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    if not rows:
        raise UsageError(f"--video {args.video}: no frame could be decoded")
    if args.json:
        Path(args.json).write_text(json.dumps({"map_crs": m.crs, "frames": rows, "track": track_figures(rows)},
                                              indent=1) + "\n")
    return 0


def photos_command(args) -> int:
    import cv2

    try:
        metas = [read_photo_meta(p) for p in args.photos]
        jobs = [(m, prior_of(m, args.prior, args.prior_sigma), intrinsics_of(m, args.intrinsics)) for m in metas]
        worlds: dict = {}
        rows = []
        for meta, prior, intr in jobs:
            key = (args.world, args.ground_alt if args.ground_alt is not None else meta.xmp.get("absolute_alt_m"))
            if key not in worlds:
                worlds[key] = PhotoLocator(world_of(args.world, args.ground_alt, meta))
            img = cv2.imread(meta.path, cv2.IMREAD_GRAYSCALE)
            if img is None:
                raise UsageError(f"{meta.path}: OpenCV cannot decode this image")
            r = worlds[key].locate(img, intr, prior)
            rows.append(row_of(Path(meta.path).name, r))
            print(_line(rows[-1]))
    except (PhotoError, TerrainError) as exc:
        raise UsageError(str(exc)) from None
    if args.json:
        Path(args.json).write_text(json.dumps({"photos": rows}, indent=1) + "\n")
    return 0


def _line(row: dict) -> str:
    if not row["accepted"]:
        return f"{row['file']}: refused: {row['reason']} ({row['ms']:.0f} ms)"
    return (f"{row['file']}: lat {row['lat']:.7f} lon {row['lon']:.7f} alt {row['alt_m']:.1f} m, "
            f"yaw {row['yaw_deg']:.1f} pitch {row['pitch_deg']:.1f} roll {row['roll_deg']:.1f} deg, "
            f"sigma_h {row['sigma_h_m']:.2f} m ({row['ms']:.0f} ms)")


def add_parser(sub) -> None:
    sp = sub.add_parser("locate", help="camera poses of photos from a map (global search, then the direct method)",
                        **examples("navfuse locate DJI_0026.JPG --world orthophoto.tif --ground-alt 158.5",
                                   "navfuse locate photos/*.JPG --world worlds/site --json located.json",
                                   "navfuse locate a.jpg --world site --prior 46.84,-91.99,198,45,-90,0 "
                                   "--prior-sigma 20,5 --intrinsics 556,556,499.5,280.5",
                                   "navfuse locate --video flight.mp4 --world orthomosaic.tif --json track.json"))
    sp.add_argument("photos", nargs="*", metavar="PHOTO", help="JPEG/PNG/TIFF photos (or --video)")
    sp.add_argument("--world", required=True, help="a world directory (world.json) or an orthophoto GeoTIFF "
                                                   "(with --video: a GeoTIFF in a projected CRS)")
    sp.add_argument("--video", default=None, metavar="FILE", help="track a video's frames on the map instead "
                                                                  "(no camera model, no telemetry)")
    sp.add_argument("--every", type=number(float, lo=0.0, lo_open=True), default=0.5, metavar="S",
                    help="--video: a frame every S seconds (default 0.5)")
    sp.add_argument("--max-turn", type=number(float, lo=0.0, lo_open=True), default=30.0, metavar="DPS",
                    help="--video: the fastest turn searched between fixes, deg/s (default 30)")
    sp.add_argument("--ground-alt", type=number(float), default=None,
                    help="ground altitude (m) under a GeoTIFF world (default: the photo's XMP take-off altitude)")
    sp.add_argument("--prior", default=None, help="LAT,LON,ALT_M[,YAW,PITCH,ROLL] (deg, MAVLink gimbal angles; "
                                                  "default: the photo's EXIF/XMP, nadir and yaw unknown without XMP; "
                                                  "write --prior=-34.0,... when it starts with a minus)")
    sp.add_argument("--prior-sigma", default=None, help="H_M,ANG_DEG: the prior's sigmas (default 30,5)")
    sp.add_argument("--intrinsics", default=None, help="FX,FY,CX,CY in pixels (default: from the EXIF focal length)")
    sp.add_argument("--json", default=None, help="write {\"photos\": [...]} (with --video: {\"frames\": [...], "
                                                 "\"track\": {...}}) here")
    sp.set_defaults(func=command)
