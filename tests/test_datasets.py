"""The KITTI and quadrotor readers: counts, rates and frames as the data sets state them."""
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from navfuse.io.datasets import DatasetError, filled_mask, read_kitti, read_quadrotor, speed_from_truth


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


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 10_000), start=st.integers(1, 150), length=st.integers(6, 200))
def test_filled_mask_marks_exactly_an_interpolated_dropout(seed, start, length):
    rng = np.random.default_rng(seed)
    n = start + length + 20
    t = np.cumsum(rng.uniform(0.008, 0.012, n))  # a jittery 100 Hz clock
    x = rng.normal(0.0, 0.05, (n, 6)) + np.array([0.0, 0.0, -9.81, 0.0, 0.0, 0.1])
    assert not filled_mask(t, x).any()  # sensor noise is never on a line
    a, b = start, start + length  # real samples at both ends, the interior made up
    w = ((t[a + 1:b] - t[a]) / (t[b] - t[a]))[:, None]
    x[a + 1:b] = (1 - w) * x[a] + w * x[b]
    mask = filled_mask(t, x)
    assert mask[a + 1:b].all() and mask.sum() == length - 1


def test_kitti_marks_its_interpolated_dropouts():
    ds = read_kitti()
    f = np.array([m.filled for m in ds.imu])
    t = np.array([m.t for m in ds.imu])
    edges = np.flatnonzero(np.diff(f.astype(int)))
    starts, ends = t[edges[0::2] + 1], t[edges[1::2]]
    # The file's eight dropouts of about 1.5 s (a second-difference scan of all six channels finds the same).
    assert len(starts) == len(ends) == 8
    assert np.all((ends - starts > 1.4) & (ends - starts < 1.7))
    assert ds.meta["imu_filled"] == int(f.sum())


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
