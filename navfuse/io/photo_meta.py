"""What a photo says about itself: its size, the camera's position (EXIF GPS), its focal length, and the
DJI-style XMP fields (gimbal attitude, altitude above the take-off point) when they are there.

``read_photo_meta(path) -> PhotoMeta``; :class:`PhotoError` names the file and what is missing.

Intrinsics from EXIF: ``fx = fy = f35 / 36 mm * width`` from ``FocalLengthIn35mmFilm`` (the 35 mm
equivalent is the focal length that gives the same horizontal angle on a 36 mm wide frame), else
``FocalLength * FocalPlaneXResolution`` (pixels per unit of the focal plane, scaled from the EXIF image
width to the file's), principal point at the centre, no distortion. On the Brighton DJI FC300S photos the
first gives 555.6 px at 1000 px wide, against 558.3 from structure from motion.
"""
from __future__ import annotations

import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Optional

import numpy as np

EXIF_IFD, GPS_IFD = 0x8769, 0x8825
TAG_FOCAL, TAG_F35, TAG_FPX_RES, TAG_FP_UNIT, TAG_EXIF_W = 0x920A, 0xA405, 0xA20E, 0xA210, 0xA002
XMP_FIELDS = {"GimbalYawDegree": "gimbal_yaw_deg", "GimbalPitchDegree": "gimbal_pitch_deg",
              "GimbalRollDegree": "gimbal_roll_deg", "RelativeAltitude": "relative_alt_m",
              "AbsoluteAltitude": "absolute_alt_m"}
MM_PER_UNIT = {2: 25.4, 3: 10.0, 4: 1.0}  # EXIF FocalPlaneResolutionUnit: inch, cm, mm


class PhotoError(ValueError):
    """A photo that cannot be used, with the file and the reason."""


@dataclass
class PhotoMeta:
    path: str
    width: int
    height: int
    lat_deg: Optional[float] = None
    lon_deg: Optional[float] = None
    alt_m: Optional[float] = None
    fx_px: Optional[float] = None  # from EXIF (module doc); None when the photo does not say
    xmp: dict = field(default_factory=dict)  # gimbal_yaw_deg, gimbal_pitch_deg, ... (XMP_FIELDS) when present

    def K(self) -> Optional[np.ndarray]:
        """The camera matrix from EXIF, or None."""
        if self.fx_px is None:
            return None
        return np.array([[self.fx_px, 0.0, 0.5 * (self.width - 1)], [0.0, self.fx_px, 0.5 * (self.height - 1)],
                         [0.0, 0.0, 1.0]])


def _dms(v, ref) -> Optional[float]:
    try:
        d = float(v[0]) + float(v[1]) / 60.0 + float(v[2]) / 3600.0
    except (TypeError, ValueError, IndexError, ZeroDivisionError):
        return None
    return -d if str(ref).strip().upper() in ("S", "W") else d


def _gps(exif) -> tuple:
    g = exif.get_ifd(GPS_IFD)
    lat, lon = _dms(g.get(2), g.get(1, "N")), _dms(g.get(4), g.get(3, "E"))
    alt = g.get(6)
    try:
        alt = None if alt is None else float(alt) * (-1.0 if g.get(5) in (1, b"\x01") else 1.0)
    except (TypeError, ValueError, ZeroDivisionError):
        alt = None
    ok = lat is not None and lon is not None and abs(lat) <= 90.0 and abs(lon) <= 180.0
    return (lat, lon, alt) if ok else (None, None, None)


def _focal_px(exif, width: int) -> Optional[float]:
    e = exif.get_ifd(EXIF_IFD)
    try:
        f35 = float(e.get(TAG_F35) or 0.0)
        if f35 > 0:
            return f35 / 36.0 * width
        f_mm, res = float(e.get(TAG_FOCAL) or 0.0), float(e.get(TAG_FPX_RES) or 0.0)
        unit = MM_PER_UNIT.get(int(e.get(TAG_FP_UNIT) or 2))
        exif_w = float(e.get(TAG_EXIF_W) or width)
        if f_mm > 0 and res > 0 and unit and exif_w > 0:
            return f_mm * res / unit * width / exif_w
    except (TypeError, ValueError, ZeroDivisionError):
        pass
    return None


def xmp_fields(raw: bytes) -> dict:
    """The DJI XMP fields (``drone-dji:Name="value"`` or ``<drone-dji:Name>value<``) found in ``raw``."""
    out = {}
    for name, key in XMP_FIELDS.items():
        m = re.search(rb"drone-dji:" + name.encode() + rb'(?:="|>)\s*([-+0-9.eE]+)', raw)
        if m:
            try:
                out[key] = float(m.group(1))
            except ValueError:
                pass
    return out


def read_photo_meta(path) -> PhotoMeta:
    """The photo's size, EXIF GPS and focal length, and its DJI XMP fields (module doc)."""
    from PIL import Image, UnidentifiedImageError

    p = Path(path)
    if not p.is_file():
        raise PhotoError(f"{p}: no such file")
    try:
        with Image.open(p) as im:
            width, height = im.size
            exif = im.getexif()
            lat, lon, alt = _gps(exif)
            fx = _focal_px(exif, width)
    except (UnidentifiedImageError, OSError, SyntaxError) as exc:
        raise PhotoError(f"{p}: not an image this reader knows ({exc})") from None
    with open(p, "rb") as f:
        head = f.read(1 << 20)  # XMP packets sit in the first segments
    return PhotoMeta(str(p), width, height, lat, lon, alt, fx, xmp_fields(head))
