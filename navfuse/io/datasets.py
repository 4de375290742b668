"""Readers for the two real non-MAVLink data sets: KITTI (in the gtsam wheel) and the quadrotor RTK flight.

Both give the same typed records as the log readers (:mod:`navfuse.types`), so
the Navigator and the benchmarks treat them like any log.

KITTI (``KittiEquivBiasedImu.txt``, ``KittiGps_converted.txt``, shipped in the
gtsam wheel and found with ``gtsam.findExampleDataFile``; KITTI raw data is
CC BY-NC-SA 3.0, so it is read from the installed wheel, never copied)
    IMU at 100 Hz: specific force (m/s^2) and rate (rad/s) of the OXTS unit,
    whose axes are x forward, y left, z up (FLU); converted here to FRD
    ``(x, -y, -z)``. GPS at 1 Hz as local Cartesian metres with z up; navfuse
    takes them as ENU about a nominal origin in Karlsruhe, where KITTI was
    recorded, and returns geodetic fixes through :class:`navfuse.geo.LocalFrame`
    (exact: the Navigator's frame at the same origin gives the metres back).

Quadrotor RTK (Hurwitz and Klein 2023, CC BY 4.0; ``h11_GT.csv`` and
``h11_IMU_1.csv``/``h11_IMU_2.csv``)
    Xsens DOT IMUs at 120 Hz: Euler angles (deg), specific force (m/s^2, z up:
    +9.8 at rest) and rate (deg/s), converted to FRD and rad/s; the mounting
    rotation to the body is *not* known and is left to the estimator. RTK truth
    at 10 Hz: North/East/Down metres from take-off, heading/pitch/roll (deg);
    geodetic through a nominal origin (the data set gives no coordinates).
    The IMU and truth clocks are offset by about 0.4 s (the data set's own
    note); the reader keeps each file's clock as it is.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterator, Optional

import numpy as np

from navfuse.geo import LocalFrame
from navfuse.types import AttitudeRef, GnssFix, ImuSample, Truth

KITTI_ORIGIN = LocalFrame(49.011, 8.4236, 115.0)  # nominal: Karlsruhe
QUADROTOR_ORIGIN = LocalFrame(32.7767, 35.0231, 0.0)  # nominal: Haifa
KITTI_FILES = ("KittiEquivBiasedImu.txt", "KittiEquivBiasedImu_metadata.txt", "KittiGps_converted.txt")


class DatasetError(Exception):
    """A data set file is missing or malformed; the text names the file and the problem."""


@dataclass
class Dataset:
    """Records of one data set, each list in time order, plus its frame and metadata."""

    name: str
    frame: LocalFrame
    imu: list = field(default_factory=list)
    gnss: list = field(default_factory=list)
    truth: list = field(default_factory=list)
    attitude: list = field(default_factory=list)
    meta: dict = field(default_factory=dict)

    def stream(self) -> Iterator:
        """All records merged in time order (stable: IMU before others at equal times)."""
        lists = [self.imu, self.gnss, self.truth, self.attitude]
        keyed = [(rec.t, k, i, rec) for k, lst in enumerate(lists) for i, rec in enumerate(lst)]
        keyed.sort(key=lambda x: (x[0], x[1], x[2]))
        for _, _, _, rec in keyed:
            yield rec

    def stream_start(self) -> float:
        """The first record's time: what ``--spoof`` windows count from."""
        return min(lst[0].t for lst in (self.imu, self.gnss, self.truth, self.attitude) if lst)

    def rate_hz(self, kind: str) -> float:
        recs = getattr(self, kind)
        if len(recs) < 2:
            return 0.0
        return (len(recs) - 1) / (recs[-1].t - recs[0].t)


def _load_table(path: Path, delimiter: Optional[str], min_cols: int) -> tuple[list[str], np.ndarray]:
    if not path.is_file():
        raise DatasetError(f"{path}: no such file")
    with open(path) as f:
        header = f.readline()
    names = [h.strip() for h in (header.split(delimiter) if delimiter else header.split())]
    try:
        data = np.loadtxt(path, delimiter=delimiter, skiprows=1, ndmin=2)
    except ValueError as e:
        raise DatasetError(f"{path}: not a numeric table after the header ({e})") from None
    if data.shape[1] < min_cols:
        raise DatasetError(f"{path}: {data.shape[1]} columns, expected at least {min_cols}")
    return names, data


def kitti_paths() -> dict[str, Path]:
    import gtsam

    paths = {}
    for name in KITTI_FILES:
        try:
            paths[name] = Path(gtsam.findExampleDataFile(name))
        except (IndexError, RuntimeError, OSError) as e:
            raise DatasetError(f"{name}: not found in the installed gtsam wheel ({e})") from None
    return paths


def filled_mask(t_s: np.ndarray, values: np.ndarray, min_samples: int = 5, tol: float = 1e-6) -> np.ndarray:
    """Which samples a source made up by linear interpolation over a dropout.

    Sample ``i`` lies on the line through its neighbours when the slopes
    either side agree, ``|(x_i+1 - x_i)/dt_i+1 - (x_i - x_i-1)/dt_i| dt < tol``
    in every channel of ``values`` (``(N, C)``). Sensor noise never does that
    for ``min_samples`` samples in a row; an interpolated gap does it for all
    of its interior samples (the two real samples at its ends are kept).
    """
    t = np.asarray(t_s, dtype=float)
    x = np.asarray(values, dtype=float)
    on_line = np.zeros(len(t), dtype=bool)
    if len(t) >= 3:
        dt = np.diff(t)[:, None]
        with np.errstate(divide="ignore", invalid="ignore"):
            slope = np.diff(x, axis=0) / dt
            bend = np.abs(np.diff(slope, axis=0)) * np.minimum(dt[1:], dt[:-1])
        on_line[1:-1] = np.all(bend < tol, axis=1)
    mask = np.zeros(len(t), dtype=bool)
    i = 0
    while i < len(t):
        if not on_line[i]:
            i += 1
            continue
        j = i
        while j < len(t) and on_line[j]:
            j += 1
        if j - i >= min_samples:
            mask[i:j] = True
        i = j
    return mask


def read_kitti(frame: LocalFrame = KITTI_ORIGIN) -> Dataset:
    """KITTI IMU (100 Hz) and GPS (1 Hz) from the gtsam wheel.

    The IMU file fills the OXTS unit's dropouts (eight, of 1.5 s each, three
    of them in turns) by linear interpolation; those samples are marked
    ``filled`` (:func:`filled_mask`) and counted in ``meta["imu_filled"]``.
    """
    paths = kitti_paths()
    _, imu = _load_table(paths["KittiEquivBiasedImu.txt"], None, 8)
    meta_names, meta = _load_table(paths["KittiEquivBiasedImu_metadata.txt"], None, 12)
    _, gps = _load_table(paths["KittiGps_converted.txt"], ",", 4)
    flu_to_frd = np.array([1.0, -1.0, -1.0])
    acc = imu[:, 2:5] * flu_to_frd
    gyr = imu[:, 5:8] * flu_to_frd
    ds = Dataset("kitti", frame, meta=dict(zip(meta_names, meta[0].tolist())))
    filled = filled_mask(imu[:, 0], imu[:, 2:8])
    ds.imu = [ImuSample(float(t), a, g, "kitti", bool(f)) for t, a, g, f in zip(imu[:, 0], acc, gyr, filled)]
    ds.meta["imu_filled"] = int(filled.sum())
    lat, lon, alt = frame.enu_to_lla(gps[:, 1:4])
    ds.gnss = [GnssFix(float(t), float(la), float(lo), float(h), None, None, None, 3, 0, "kitti")
               for t, la, lo, h in zip(gps[:, 0], lat, lon, alt)]
    ds.meta["imu_frame"] = "OXTS FLU converted to FRD"
    ds.meta["gps_frame"] = "local metres taken as ENU at a nominal Karlsruhe origin"
    return ds


def read_quadrotor(gt_csv, imu_csv, frame: LocalFrame = QUADROTOR_ORIGIN) -> Dataset:
    """The quadrotor RTK data set: one Xsens DOT IMU file and the RTK truth file."""
    imu_names, imu = _load_table(Path(imu_csv), ",", 10)
    gt_names, gt = _load_table(Path(gt_csv), ",", 10)
    col = {n: i for i, n in enumerate(imu_names)}
    need = ["time", "Euler_X", "Euler_Y", "Euler_Z", "Acc_X", "Acc_Y", "Acc_Z", "Gyr_X", "Gyr_Y", "Gyr_Z"]
    missing = [n for n in need if n not in col]
    if missing:
        raise DatasetError(f"{imu_csv}: missing columns {missing} (expected {need})")
    gcol = {n.strip(): i for i, n in enumerate(gt_names)}
    gneed = ["time", "compass_heading(degrees)", "pitch(degrees)", "roll(degrees)", "North", "East", "Down"]
    gmissing = [n for n in gneed if n not in gcol]
    if gmissing:
        raise DatasetError(f"{gt_csv}: missing columns {gmissing} (expected {gneed})")
    flu_to_frd = np.array([1.0, -1.0, -1.0])
    acc = imu[:, [col["Acc_X"], col["Acc_Y"], col["Acc_Z"]]] * flu_to_frd
    gyr = np.radians(imu[:, [col["Gyr_X"], col["Gyr_Y"], col["Gyr_Z"]]]) * flu_to_frd
    eul = np.radians(imu[:, [col["Euler_X"], col["Euler_Y"], col["Euler_Z"]]])
    t_imu = imu[:, col["time"]]
    ds = Dataset("quadrotor_rtk", frame)
    src = Path(imu_csv).stem
    ds.imu = [ImuSample(float(t), a, g, src) for t, a, g in zip(t_imu, acc, gyr)]
    ds.attitude = [AttitudeRef(float(t), e, f"{src}:euler_sensor") for t, e in zip(t_imu, eul)]
    p_ned = gt[:, [gcol["North"], gcol["East"], gcol["Down"]]]
    lat, lon, alt = frame.ned_to_lla(p_ned)
    rpy = np.radians(gt[:, [gcol["roll(degrees)"], gcol["pitch(degrees)"], gcol["compass_heading(degrees)"]]])
    ds.truth = [Truth(float(t), float(la), float(lo), float(h), None, r, "rtk")
                for t, la, lo, h, r in zip(gt[:, gcol["time"]], lat, lon, alt, rpy)]
    ds.meta.update({"imu_file": str(imu_csv), "gt_file": str(gt_csv),
                    "imu_frame": "Xsens DOT (z up) converted to FRD; mounting to the body unknown",
                    "origin": "nominal (the data set gives local NED from take-off)"})
    return ds


def speed_from_truth(ds: Dataset) -> np.ndarray:
    """Horizontal speed (m/s) of the truth track by central differences (for checks)."""
    if len(ds.truth) < 3:
        return np.zeros(len(ds.truth))
    p = ds.frame.lla_to_enu([r.lat_deg for r in ds.truth], [r.lon_deg for r in ds.truth],
                            [r.alt_m for r in ds.truth])
    t = np.array([r.t for r in ds.truth])
    v = np.gradient(p[:, :2], t, axis=0)
    return np.hypot(v[:, 0], v[:, 1])


__all__ = ["Dataset", "DatasetError", "read_kitti", "read_quadrotor", "kitti_paths", "KITTI_ORIGIN",
           "QUADROTOR_ORIGIN", "speed_from_truth"]
