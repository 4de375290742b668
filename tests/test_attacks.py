"""Spoof/jam scenarios: each does exactly what its spec says, composes, and rejects bad specs clearly."""
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scenario import circle_records

from navfuse.geo import LocalFrame
from navfuse.gnss.attacks import SpecError, apply_attacks, attack_windows, parse_spec
from navfuse.types import GnssFix, ImuSample


def _fixes(recs):
    return [r for r in recs if isinstance(r, GnssFix)]


def _enu(fix, ref):
    return LocalFrame(ref.lat_deg, ref.lon_deg, ref.alt_m).lla_to_enu(fix.lat_deg, fix.lon_deg, fix.alt_m)


RECS, _ = circle_records(duration_s=40.0, imu_hz=50, gnss_hz=5)
CLEAN = _fixes(RECS)


def _attacked(*specs):
    return list(apply_attacks(RECS, [parse_spec(s) for s in specs]))


def test_step_offsets_exactly_inside_the_window():
    out = _fixes(_attacked("step:start=10,dur=5,north=50,east=-20,up=3"))
    assert len(out) == len(CLEAN)
    for a, b in zip(CLEAN, out):
        d = _enu(b, a)
        if 10 <= a.t < 15:
            np.testing.assert_allclose(d, [-20, 50, 3], atol=1e-6)
            assert b.h_acc_m <= 1.0 and b.n_sats >= 12 and b.fix_type >= 3  # a spoofer's good quality
        else:
            np.testing.assert_allclose(d, 0, atol=1e-9)
            assert b.h_acc_m == a.h_acc_m


def test_a_spoofer_does_not_make_up_quality_fields_the_receiver_never_reported():
    """KITTI's fixes carry no h_acc/v_acc (the estimator takes its 5 cm default): an attacked fix carries none
    either. It used to claim 0.8 m, which made every attack on KITTI 16 times less precise than the clean
    fixes and so that much harder to see."""
    from dataclasses import replace

    bare = [replace(r, h_acc_m=None, v_acc_m=None) if isinstance(r, GnssFix) else r for r in RECS]
    out = [r for r in apply_attacks(bare, [parse_spec("ramp:start=10,dur=5,rate=1")]) if isinstance(r, GnssFix)]
    assert all(r.h_acc_m is None and r.v_acc_m is None for r in out)
    assert any(r.n_sats >= 12 for r in out if 10 <= r.t < 15)
    unknown = [replace(r, n_sats=0) if isinstance(r, GnssFix) else r for r in RECS]  # KITTI reports no count
    out = [r for r in apply_attacks(unknown, [parse_spec("step:start=10,dur=5,north=5")]) if isinstance(r, GnssFix)]
    assert all(r.n_sats == 0 for r in out)


@settings(max_examples=20, deadline=None)
@given(st.floats(0.1, 5.0), st.floats(-180, 180))
def test_ramp_grows_at_its_rate_and_its_velocity_agrees(rate, bearing):
    att = parse_spec(f"ramp:start=5,dur=20,rate={rate},bearing={bearing}")
    out = _fixes(apply_attacks(RECS, [att]))
    b = math.radians(bearing)
    for a, f in zip(CLEAN, out):
        if 5 <= a.t < 25:
            d = _enu(f, a)
            np.testing.assert_allclose(d[:2], rate * (a.t - 5) * np.array([math.sin(b), math.cos(b)]), atol=1e-6)
            dv = np.asarray(f.vel_ned_mps) - np.asarray(a.vel_ned_mps)
            np.testing.assert_allclose(dv[:2], rate * np.array([math.cos(b), math.sin(b)]), atol=1e-9)


def test_freeze_holds_and_denial_removes():
    out = _fixes(_attacked("freeze:start=10,dur=5"))
    frozen = [f for a, f in zip(CLEAN, out) if 10 <= a.t < 15]
    assert len({(f.lat_deg, f.lon_deg) for f in frozen}) == 1
    out = _fixes(_attacked("denial:start=10,dur=5"))
    assert [f.t for f in out] == [f.t for f in CLEAN if not 10 <= f.t < 15]
    assert sum(isinstance(r, ImuSample) for r in _attacked("denial:start=10,dur=5")) == \
        sum(isinstance(r, ImuSample) for r in RECS)


def test_delay_reports_the_fix_of_lag_seconds_ago():
    out = _fixes(_attacked("delay:start=10,dur=10,lag=2"))
    by_t = {round(f.t, 6): f for f in CLEAN}
    for a, f in zip(CLEAN, out):
        if 12 <= a.t < 20:
            old = by_t[round(a.t - 2.0, 6)]
            assert (f.lat_deg, f.lon_deg, f.alt_m) == (old.lat_deg, old.lon_deg, old.alt_m)


def test_noise_has_its_sigma_and_is_seeded():
    specs = ("noise:start=0,dur=40,sigma=20,seed=3",)
    out1, out2 = _fixes(_attacked(*specs)), _fixes(_attacked(*specs))
    d = np.array([_enu(f, a) for a, f in zip(CLEAN, out1)])
    assert 17 < d.std() < 23
    assert [f.lat_deg for f in out1] == [f.lat_deg for f in out2]  # deterministic


def test_composition_in_order():
    out = _fixes(_attacked("step:start=0,dur=40,north=10", "step:start=20,dur=10,east=5"))
    for a, f in zip(CLEAN, out):
        exp = [5, 10, 0] if 20 <= a.t < 30 else [0, 10, 0]
        np.testing.assert_allclose(_enu(f, a), exp, atol=1e-6)


def test_windows_for_the_report():
    w = attack_windows([parse_spec("ramp:start=200,dur=60,rate=1")], t0=1000.0)
    assert w == [{"spec": "ramp:start=200,dur=60,rate=1", "kind": "ramp", "start_t": 1200.0, "end_t": 1260.0}]


@pytest.mark.parametrize("spec, words", [
    ("wobble:start=1,dur=2", "unknown kind"),
    ("step:start=1", "needs dur"),
    ("ramp:start=1,dur=2", "needs rate"),
    ("step:start=a,dur=2", "is not a number"),
    ("step:start=1,dur=2,colour=3", "unknown key"),
    ("step:start=1,dur=-2", "dur > 0"),
    ("delay:start=1,dur=2,lag=0", "lag must be > 0"),
    ("step:start=1,dur", "not key=value"),
    ("step:start=1,dur=2,north=5,north=6", "north given twice"),
    ("ramp:start=1,dur=2,rate=1e6", "rate=1e6 is beyond +-1000"),
    ("magbias:start=1,dur=2,deg=400", "deg=400 is beyond +-180"),
])
def test_bad_specs_are_named(spec, words):
    with pytest.raises(SpecError) as e:
        parse_spec(spec)
    assert words in str(e.value) and spec in str(e.value)
