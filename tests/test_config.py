"""The settings' schema: every key has a type and its allowed values, and a value outside them is refused
with the key's full path, whatever the key (hypothesis over the whole schema)."""
from __future__ import annotations

import math
import subprocess
import sys

import pytest
from conftest import REPO
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from navfuse.config import ConfigError, Items, OneOf, Range, from_dict, schema, to_dict
from navfuse.pipeline.config import RunConfig

ROWS = schema(RunConfig)
NUMERIC = [r for r in ROWS if r["type"].split()[0] in ("float", "int")]


def _nested(key: str, value) -> dict:
    """``{"a": {"b": value}}`` for the key ``a.b``."""
    out = value
    for part in reversed(key.split(".")):
        out = {part: out}
    return out


def test_every_number_and_word_has_its_allowed_values():
    assert len(ROWS) > 150
    for r in ROWS:
        if r["type"].split()[0] in ("float", "int", "str", "tuple") and r["key"] != "spoof":
            assert r["checks"], f"{r['key']}: no allowed values in the schema"


def test_the_defaults_are_allowed():
    for r in ROWS:
        for c in r["checks"]:
            if r["default"] is not None:
                value = tuple(r["default"]) if isinstance(r["default"], list) else r["default"]
                assert c.problem(value) is None, r["key"]


def _outside(check: Range, whole: bool):
    """Values just outside ``check``'s interval (where it has an end)."""
    out = []
    if check.lo != -math.inf:
        out.append(check.lo if check.lo_open else (check.lo - 1 if whole else check.lo - 1e-6 * max(1, abs(check.lo))))
    if check.hi != math.inf:
        out.append(check.hi if check.hi_open else (check.hi + 1 if whole else check.hi + 1e-6 * max(1, abs(check.hi))))
    return out


@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.sampled_from(NUMERIC), st.data())
def test_a_number_outside_its_range_is_refused_naming_its_key(row, data):
    ranges = [c for c in row["checks"] if isinstance(c, Range)]
    whole = row["type"].startswith("int")
    bad = [v for c in ranges for v in _outside(c, whole)]
    if not bad:
        return
    value = data.draw(st.sampled_from(bad))
    with pytest.raises(ConfigError) as e:
        from_dict(RunConfig, _nested(row["key"], value))
    assert str(e.value).startswith(f"{row['key']}: expected")


@settings(max_examples=200, deadline=None)
@given(st.sampled_from(NUMERIC), st.sampled_from(["x", True, [1], {"a": 1}, math.nan, math.inf]))
def test_a_value_of_the_wrong_kind_is_refused_naming_its_key(row, value):
    with pytest.raises(ConfigError) as e:
        from_dict(RunConfig, _nested(row["key"], value))
    assert str(e.value).startswith(row["key"] + ":")


def test_a_word_and_a_list_are_checked_entry_by_entry():
    with pytest.raises(ConfigError, match=r"^navigator\.smoother\.kind: expected one of isam2, batch, got 'lm'$"):
        from_dict(RunConfig, _nested("navigator.smoother.kind", "lm"))
    with pytest.raises(ConfigError, match=r"^navigator\.gnss\.lever_arm_m: expected 3 entries, got 2$"):
        from_dict(RunConfig, _nested("navigator.gnss.lever_arm_m", [0.1, 0.2]))
    with pytest.raises(ConfigError, match=r"^fixes\.render\.register\.max_iter: entry 1: expected a whole number"):
        from_dict(RunConfig, _nested("fixes.render.register.max_iter", [10, 2.5]))
    with pytest.raises(ConfigError, match=r"^navigator\.noise_fit\.horizons_s: expected increasing entries$"):
        from_dict(RunConfig, _nested("navigator.noise_fit.horizons_s", [5.0, 2.0]))
    assert Items(OneOf("a", "b"), min_n=1).problem(()) == "expected at least 1 entries, got 0"


@pytest.mark.parametrize("key, value, what", [
    ("navigator.smoother.keyframe_min_hz", 20.0, "expected at most keyframe_max_hz (10)"),
    ("navigator.monitor.lag_min_s", 6.0, "expected less than lag_max_s (5)"),
    ("navigator.gnss_error.min_fixes", 700, "expected at most window (600)"),
    ("navigator.gnss_error.accuracy_min_values", 500, "expected at most accuracy_window (400)"),
    ("spoof", ["step:start=1,dx=oops"], ""),
])
def test_rules_across_keys(key, value, what):
    with pytest.raises(ConfigError) as e:
        from_dict(RunConfig, _nested(key, value))
    assert str(e.value).startswith(key if key != "spoof" else "spoof[0]:") and what in str(e.value)


@settings(max_examples=100, deadline=None)
@given(st.sampled_from(NUMERIC), st.floats(0.0, 1.0))
def test_a_value_inside_its_range_is_kept(row, u):
    r = next((c for c in row["checks"] if isinstance(c, Range)), None)
    if r is None or row["key"].split(".")[-1] in ("keyframe_min_hz", "keyframe_max_hz", "lag_min_s", "lag_max_s",
                                                   "min_fixes", "window", "window_s", "max_window_s",
                                                   "accuracy_min_values", "accuracy_window"):
        return  # bounded by another key too (test_rules_across_keys)
    lo = r.lo if r.lo != -math.inf else -1e3
    hi = r.hi if r.hi != math.inf else lo + 1e3
    value = lo + u * (hi - lo)
    if row["type"].startswith("int"):
        value = int(round(value))
    if r.problem(value) is not None:
        return  # an open end
    cfg = from_dict(RunConfig, _nested(row["key"], value))
    got = to_dict(cfg)
    for part in row["key"].split("."):
        got = got[part]
    assert got == value


def test_the_config_reference_is_up_to_date():
    """docs/CONFIG.md is what tools/config_reference.py writes from the schema."""
    out = subprocess.run([sys.executable, str(REPO / "tools" / "config_reference.py"), "--check"],
                         capture_output=True, text=True)
    assert out.returncode == 0, out.stdout + out.stderr
