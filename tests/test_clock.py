"""The clock: wrap-around, restarts, gaps, and the bounded re-ordering."""
import random

from hypothesis import given, settings
from hypothesis import strategies as st

from navfuse.io.clock import BootClock, ClockStats, ReorderBuffer


def test_unwrap_ms_wraps_once_and_handles_a_late_message():
    c = BootClock()
    near = 2**32 - 10
    assert c.unwrap_ms("k", near) == near * 1e-3
    assert c.unwrap_ms("k", 5) == (2**32 + 5) * 1e-3
    assert c.unwrap_ms("k", near + 2) == (near + 2) * 1e-3  # late, from before the wrap
    assert c.unwrap_ms("k", 20) == (2**32 + 20) * 1e-3
    assert c.stats.wraps == 1


def test_restart_confirmed_by_two_stamps_and_gap_counted():
    c = BootClock(jump_tolerance_s=2.0, gap_s=5.0)
    assert c.boot(100.0) == 100.0
    assert c.boot(1.0) is None  # alone, it could be a late message
    t = c.boot(1.1)
    assert t is not None and t > 100.0 and c.stats.jumps_back == 1
    assert c.boot(20.0) is None  # a leap forward, held until the next stamp follows it
    assert c.boot(20.1) > t and c.stats.gaps == 1  # 18.9 s with no stamp


def test_a_lone_stamp_far_ahead_shifts_nothing():
    """One damaged stamp 100 000 s ahead (a DataFlash TimeUS), and one uint32 ms counter at 4294967295 among
    stamps near 100 s: both dropped, the stamps after them unshifted, no wrap and no restart counted."""
    c = BootClock()
    assert c.boot(100.0) == 100.0 and c.boot(100.01) == 100.01
    assert c.boot(100_100.0) is None
    assert c.boot(100.02) == 100.02 and c.stats.gaps == 0 and c.stats.jumps_back == 0
    m = BootClock()
    out = [m.boot(m.unwrap_ms("t", ms)) for ms in (100_000, 100_010, 2**32 - 1, 100_020, 100_030)]
    assert out[2] is None and out[3] == 100.02 and out[4] == 100.03
    assert m.stats.wraps == 0 and m.stats.jumps_back == 0


def test_lone_late_stamp_does_not_restart():
    c = BootClock()
    c.boot(100.0)
    assert c.boot(50.0) is None
    assert c.boot(100.1) == 100.1
    assert c.stats.jumps_back == 0 and c.stats.out_of_order_dropped == 1


@settings(max_examples=100, deadline=None)
@given(st.integers(0, 10_000), st.integers(5, 300))
def test_reorder_sorts_anything_within_the_window(seed, n):
    rng = random.Random(seed)
    times = [i * 0.01 + rng.uniform(-0.04, 0.04) for i in range(n)]  # jitter < window / 2
    stats = ClockStats()
    buf = ReorderBuffer(stats, window_s=0.1)
    out = []
    for t in times:
        out.extend(buf.push(t, t))
    out.extend(buf.flush())
    assert out == sorted(times) and stats.out_of_order_dropped == 0


def test_reorder_drops_what_it_can_no_longer_place():
    stats = ClockStats()
    buf = ReorderBuffer(stats, window_s=0.1)
    out = []
    for t in [0.0, 0.05, 0.2, 0.3, 0.01, 0.4]:
        out.extend(buf.push(t, t))
    out.extend(buf.flush())
    assert out == [0.0, 0.05, 0.2, 0.3, 0.4] and stats.out_of_order_dropped == 1
