"""The one loop and its seams: recordable settings, the fix-source registry, the estimator table, the layering."""
from __future__ import annotations

import ast
import csv
import dataclasses
import json
import re
from pathlib import Path

import numpy as np
import pytest
from fixsource_truth import TruthFix, TruthFixConfig

from navfuse.apps.replay import replay
from navfuse.cli import main
from navfuse.config import from_dict, to_dict
from navfuse.fusion.config import NavigatorConfig
from navfuse.fusion.estimator import ESTIMATORS, Estimator, make_estimator
from navfuse.gnss.attacks import parse_spec
from navfuse.io.frames import read_frames
from navfuse.pipeline.config import FixesConfig, RunConfig, load_run_config
from navfuse.register import registry
from navfuse.terrain.world import load_world

PACKAGE = Path(__file__).resolve().parents[1] / "navfuse"


def _away_from_default(obj):
    """Every number of a settings dataclass (nested ones too) moved off its default: floats by 1 %, zero to
    0.01, whole numbers by one; flags, names and tuples as they are."""
    for f in dataclasses.fields(obj):
        v = getattr(obj, f.name)
        if dataclasses.is_dataclass(v):
            _away_from_default(v)
        elif isinstance(v, bool) or not isinstance(v, (int, float)):
            continue
        elif isinstance(v, int):
            setattr(obj, f.name, v + 1)
        else:
            setattr(obj, f.name, v * 1.01 if v else 0.01)
    return obj


def _changed_config(tmp_path) -> tuple[Path, RunConfig]:
    """A settings file with every setting of both fix sources, their registrations and the integrity monitor
    away from its default, and navigator settings and a spoof besides."""
    cfg = RunConfig(spoof=("step:start=25,dur=8,north=40",))
    cfg.navigator.smoother.lag_s = 8.0
    _away_from_default(cfg.navigator.monitor)
    for name in ("ortho", "render"):
        _away_from_default(cfg.fixes.source_config(name))
    cfg.fixes.delay_s, cfg.fixes.overrule_window_s = 0.3, 2.5
    p = tmp_path / "changed.json"
    p.write_text(json.dumps(cfg.to_dict()))
    return p, cfg


def test_the_written_config_reruns_to_the_same_bytes(nadir_flight, tmp_path):
    """replay --config of a run's own config.json, every room's settings changed: the same trajectory."""
    log = str(nadir_flight / "flight.tlog")
    first, second = tmp_path / "first", tmp_path / "second"
    path, changed = _changed_config(tmp_path)
    assert main(["replay", log, "--frames", str(nadir_flight), "--config", str(path), "--out", str(first)]) == 0
    written = json.loads((first / "config.json").read_text())
    want = changed.to_dict()
    for key in ("spoof", "navigator", "fixes"):  # every setting recorded as it was given
        assert written[key] == want[key], key
    assert written["fixes"]["ortho"]["register"]["levels"] == 5 and written["navigator"]["monitor"]["confirm_n"] == 4
    assert main(["replay", log, "--frames", str(nadir_flight), "--config", str(first / "config.json"),
                 "--out", str(second)]) == 0
    for name in ("trajectory.csv", "smoothed.csv", "events.jsonl", "innovations.csv"):
        assert (first / name).read_bytes() == (second / name).read_bytes(), name

    def verdicts(d):  # the fixes less their timings
        return re.sub(r'""ms"": \{[^}]*\}', "", (d / "fixes.csv").read_text())

    assert verdicts(first) == verdicts(second)
    # The settings changed the run: the defaults give another trajectory.
    assert main(["replay", log, "--frames", str(nadir_flight), "--spoof", "step:start=25,dur=8,north=40",
                 "--out", str(tmp_path / "defaults")]) == 0
    assert (tmp_path / "defaults" / "trajectory.csv").read_bytes() != (first / "trajectory.csv").read_bytes()


def test_settings_round_trip_through_their_dict():
    cfg = load_run_config(None)
    cfg.navigator.monitor.alpha = 1e-3
    cfg.fixes.source_config("render").register.max_iter = (9, 8)
    cfg.fixes.sources = ("render",)
    back = from_dict(RunConfig, json.loads(json.dumps(to_dict(cfg))))
    assert back == cfg
    # The navigator-only form of older config files, and its nested gate.
    old = NavigatorConfig.from_dict({"integrity_alpha": 1e-3, "imu": "industrial", "lag_s": 7.0, "smoother": "batch",
                                     "gnss_h_sigma_floor_m": 0.2})
    assert old.monitor.alpha == 1e-3 and old.imu.accel_noise_mps2_rthz == 6.0e-4
    assert (old.smoother.lag_s, old.smoother.kind, old.gnss.h_sigma_floor_m) == (7.0, "batch", 0.2)
    assert NavigatorConfig.flat(lag_s=7.0, nonholonomic_sigma_mps=0.1).smoother.lag_s == 7.0


def test_a_new_fix_source_is_one_class_and_a_registry_entry(nadir_flight, tmp_path, monkeypatch):
    """A truth-echo source registered and named in the settings: the pipeline asks it for every frame, fuses
    its fixes, and they hold the estimate to the truth through a GNSS denial."""
    monkeypatch.setitem(registry.FIX_SOURCES, TruthFix.name, (TruthFix, TruthFixConfig))
    frames, _ = read_frames(nadir_flight)
    world = load_world(nadir_flight)
    fixes = FixesConfig(sources=("truth",))
    fixes.settings["truth"] = TruthFixConfig(truth_csv=str(nadir_flight / "truth.csv"))
    denial = [parse_spec("denial:start=15,dur=30")]
    s = replay(str(nadir_flight / "flight.tlog"), str(tmp_path / "truth"), RunConfig(fixes=fixes), attacks=denial,
               frames=frames, world=world)
    with open(tmp_path / "truth" / "fixes.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    used = [r for r in rows if r["source"] != "-"]
    assert used and all(r["source"] == "truth" for r in used)
    assert s["visual_fixes"]["fixes"] == len(used) == sum(int(r["accepted"]) for r in used)
    blind = replay(str(nadir_flight / "flight.tlog"), str(tmp_path / "blind"), attacks=denial)
    # 2 m fixes at 2 Hz bound the denial's error; dead reckoning without them drifts further.
    assert s["attacks"][0]["max_error_in_window_m"] < 3.0 < blind["attacks"][0]["max_error_in_window_m"]
    assert json.loads((tmp_path / "truth" / "config.json").read_text())["fixes"]["sources"] == ["truth"]


@pytest.mark.parametrize("kind", sorted(ESTIMATORS))
def test_every_estimator_implements_the_seam(kind):
    est = make_estimator(kind, NavigatorConfig())
    assert isinstance(est, Estimator)
    assert isinstance(est.capabilities, frozenset)
    assert est.drain_smoothed() == [] and est.drain_innovations() == []
    with pytest.raises(ValueError, match="unknown estimator"):
        make_estimator("kalman", NavigatorConfig())


def _package_imports() -> dict:
    """``{package: {package it imports}}`` over navfuse, counting imports inside functions too."""
    edges: dict = {}
    for f in PACKAGE.rglob("*.py"):
        rel = f.relative_to(PACKAGE.parent).with_suffix("").parts
        src = rel[1] if len(rel) > 1 else rel[0]
        for node in ast.walk(ast.parse(f.read_text())):
            names = [node.module] if isinstance(node, ast.ImportFrom) and node.module else \
                [a.name for a in node.names] if isinstance(node, ast.Import) else []
            for name in names:
                parts = name.split(".")
                if parts[0] == "navfuse" and len(parts) > 1 and parts[1] != src:
                    edges.setdefault(src, set()).add(parts[1])
    return edges


def test_no_import_cycle_between_navfuse_packages():
    edges = _package_imports()

    def reaches(a, b) -> bool:
        seen, todo = set(), [a]
        while todo:
            for y in edges.get(todo.pop(), ()):
                if y == b:
                    return True
                if y not in seen:
                    seen.add(y)
                    todo.append(y)
        return False

    cycles = sorted((a, b) for a in edges for b in edges[a] if reaches(b, a))
    assert not cycles, f"packages importing each other: {cycles}"
    # The bottom layer imports nothing above it.
    for low in ("types", "geo", "config", "stats", "rundir", "io"):
        assert edges.get(low, set()) <= {"types", "geo", "config", "stats", "io"}, (low, edges.get(low))
    assert "report" not in edges.get("fusion", set()) and "feed" not in edges.get("fusion", set())


def test_navfuse_imports_inside_functions_are_only_optional_dependencies():
    """An import inside a function hides a dependency; only an optional heavy one may, with a comment saying so."""
    hidden = []
    for f in PACKAGE.rglob("*.py"):
        lines = f.read_text().splitlines()
        for i, line in enumerate(lines):
            if re.match(r"^\s+(from navfuse|import navfuse)", line):
                said = " ".join(lines[max(0, i - 3):i + 1]).lower()
                if "optional" not in said:
                    hidden.append(f"{f.relative_to(PACKAGE.parent)}:{i + 1}")
    assert not hidden, hidden


def test_no_class_over_400_lines_no_function_over_80():
    """Kept small enough to read: a class of at most 400 lines, a function of at most 80."""
    big = []
    for f in PACKAGE.rglob("*.py"):
        for node in ast.walk(ast.parse(f.read_text())):
            n = getattr(node, "end_lineno", 0) - getattr(node, "lineno", 0) + 1
            if isinstance(node, ast.ClassDef) and n > 400 or \
                    isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)) and n > 80:
                big.append(f"{f.relative_to(PACKAGE.parent)} {node.name}")
    assert not big, big


def test_every_package_has_its_init():
    missing = [str(d.relative_to(PACKAGE.parent)) for d in PACKAGE.rglob("*") if d.is_dir()
               and any(d.glob("*.py")) and not (d / "__init__.py").exists()]
    assert not missing


def test_the_nis_helper_matches_a_hand_computation():
    from navfuse.stats import chi2_threshold, nis

    S = np.array([[4.0, 1.0], [1.0, 2.0]])
    d = np.array([1.0, -2.0])
    assert nis(d, S) == pytest.approx(float(d @ np.linalg.inv(S) @ d))
    assert nis(d, np.zeros((2, 2))) == float("inf")
    assert chi2_threshold(2, 1e-4) == pytest.approx(-2 * np.log(1e-4))  # chi-square(2) is exponential
