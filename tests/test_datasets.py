"""The KITTI and quadrotor readers: counts, rates and frames as the data sets state them."""
import numpy as np
import pytest

from navfuse.io.datasets import DatasetError, read_kitti, read_quadrotor, speed_from_truth


def test_kitti_counts_and_rates():
    ds = read_kitti()
    assert len(ds.imu) == 46968 and len(ds.gnss) == 470
    assert ds.rate_hz("imu") == pytest.approx(100.0, rel=0.01)
    assert ds.rate_hz("gnss") == pytest.approx(1.0, rel=0.01)
    assert 465 <= ds.imu[-1].t - ds.imu[0].t <= 475
    # FRD after conversion: gravity's reaction on -z, about 1 g.
    acc = np.array([r.accel_mps2 for r in ds.imu[:2000]])
    assert -10.2 < acc[:, 2].mean() < -9.4
    assert ds.meta["GyroscopeSigma"] == pytest.approx(0.000175)


def test_kitti_gps_round_trips_to_local_metres():
    import gtsam

    ds = read_kitti()
    raw = np.loadtxt(gtsam.findExampleDataFile("KittiGps_converted.txt"), delimiter=",", skiprows=1)
    back = ds.frame.lla_to_enu([g.lat_deg for g in ds.gnss], [g.lon_deg for g in ds.gnss],
                               [g.alt_m for g in ds.gnss])
    np.testing.assert_allclose(back, raw[:, 1:4], atol=1e-6)


def test_quadrotor_counts_and_rates(quad_dir):
    ds = read_quadrotor(quad_dir / "h11_GT.csv", quad_dir / "h11_IMU_1.csv")
    assert len(ds.imu) == 6613 and len(ds.truth) == 552
    assert ds.rate_hz("imu") == pytest.approx(120.0, rel=0.01)
    assert ds.rate_hz("truth") == pytest.approx(10.0, rel=0.01)
    assert 54 <= ds.truth[-1].t - ds.truth[0].t <= 57
    acc = np.array([r.accel_mps2 for r in ds.imu])
    assert -11.5 < acc[:, 2].mean() < -9.0
    assert speed_from_truth(ds).max() < 15.0  # a Phantom's speeds, not garbage


def test_quadrotor_missing_column_is_named(tmp_path, quad_dir):
    bad = tmp_path / "imu.csv"
    bad.write_text("time,Acc_X\n0,1\n0.1,2\n")
    with pytest.raises(DatasetError, match="imu.csv"):
        read_quadrotor(quad_dir / "h11_GT.csv", bad)
