"""A campaign's specification (TOML) and its expansion into runs: inputs x scenarios x settings x repeats.

```toml
name = "quick"
seed = 0                        # the random draws' seed
repeats = 1                     # each combination this many times (seed, seed + 1, ...)

dr_bound = false                # each attacked run also dead-reckons its window (monitor off): the DR bound

[inputs]
logs = ["../logs/*.px4log"]     # globs, relative to this file
kitti = false                   # the KITTI drive of the gtsam wheel (its own profile; truth = the clean GPS)
quadrotor = "../imu/quadrotor_rtk"  # every *_IMU_N.csv beside a *_GT.csv: GNSS synthesised around the RTK truth

[[inputs.simulated]]            # flights simulated once per seed (cached in DIR/sims), replayed with frames
name = "nadir"
seeds = [1, 2]
config = { duration_s = 60, gimbal = "nadir", camera = { width = 320, height = 240 } }  # SimConfig

[scenarios]
spoof = ["clean", "step:start=20,dur=20,north=50", "ramp:start=20,dur=30,rate={rate}"]
grid = { rate = [0.5, 1, 2] }  # every {name} of a spec, each value in turn

[[scenarios.random]]            # seeded draws: n specs, each {name} uniform in [lo, hi]
n = 4
spoof = "ramp:start={start},dur=30,rate={rate}"
start = [10, 30]
rate = [0.2, 3]

[[settings]]                    # RunConfig overrides (the replay --config table), one run each
name = "monitor"
[[settings]]
name = "no-monitor"
config = { navigator = { integrity = false } }
```

A run is :class:`RunSpec`: one input, one scenario (``clean`` or one spoof
spec), one named settings table and a seed; its ``key`` is the SHA-256 of
all of it as canonical JSON (with the input file's size and modification
time, so an edited log is a new run; for KITTI the gtsam wheel's version),
which ``--resume`` matches against the results. Every spoof spec and settings table is checked (the grammar of
:mod:`navfuse.gnss.attacks`, the schema of :class:`~navfuse.pipeline.config.RunConfig`)
before any run starts: a mistake is one :class:`CampaignError` naming the
spec file and the key.
"""
from __future__ import annotations

import glob
import hashlib
import itertools
import json
import random
import re
from dataclasses import asdict, dataclass, field
from pathlib import Path

from navfuse.config import ConfigError, from_dict, read_file
from navfuse.gnss.attacks import SpecError, parse_spec
from navfuse.pipeline.config import RunConfig
from navfuse.sim.simulate import SimConfig

CLEAN = "clean"
KITTI = "kitti"  # the input name of the gtsam wheel's KITTI drive
QUADROTOR = "quadrotor:"  # the prefix of a quadrotor path's input (its IMU file's path follows)
_FIELD = re.compile(r"\{([a-z_][a-z0-9_]*)\}")
KNOWN_KEYS = {"name", "seed", "repeats", "inputs", "scenarios", "settings", "keep_runs", "dr_bound"}


class CampaignError(ValueError):
    """A campaign specification that cannot be run; the text names the file and the key."""


@dataclass(frozen=True)
class RunSpec:
    """One run of a campaign."""

    input: str  # a log's path, or KITTI
    scenario: str  # "clean" or a spoof spec
    settings: str  # the settings table's name
    config: dict = field(default_factory=dict)  # its RunConfig overrides
    seed: int = 0
    input_stamp: str = ""  # size and mtime of the input: an edited log is another run
    dr_bound: bool = False  # also dead-reckon the attack window with the monitor off
    sim: dict = field(default_factory=dict)  # a simulated input's SimConfig (its seed in), else empty

    @property
    def key(self) -> str:
        d = asdict(self)
        for name in ("dr_bound", "sim"):
            if not d[name]:
                del d[name]  # the keys of campaigns from before these options stay theirs
        return _sha(d)

    @property
    def input_name(self) -> str:
        """The input as the results name it: a log's file name, ``kitti``, ``quadrotor:STEM``, ``sim:NAME:seedN``."""
        if self.input.startswith(QUADROTOR):
            return QUADROTOR + Path(self.input[len(QUADROTOR):]).stem
        return self.input if self.input == KITTI or self.sim else Path(self.input).name

    @property
    def sim_key(self) -> str:
        """The simulated input's cache name: every run of the same flight shares it."""
        return _sha(self.sim)[:16]

    @property
    def family(self) -> str:
        """The scenario's kind (``clean``, ``ramp``, ...): the campaign report's grouping."""
        return self.scenario.split(":", 1)[0]

    def run_config(self) -> RunConfig:
        cfg = from_dict(RunConfig, self.config, "settings")
        cfg.spoof = () if self.scenario == CLEAN else (self.scenario,)
        return cfg


@dataclass
class Campaign:
    name: str
    path: Path
    runs: list
    keep_runs: int = 10  # run directories kept: the worst N by error, and every failure


def _fill(template: str, values: dict) -> str:
    return _FIELD.sub(lambda m: f"{values[m.group(1)]:g}" if isinstance(values[m.group(1)], float)
                      else str(values[m.group(1)]), template)


def expand_grid(spec: str, grid: dict) -> list[str]:
    """Every filling of ``spec``'s ``{name}`` fields from ``grid`` (name -> list of values); ``spec`` itself
    when it has none."""
    names = sorted(set(_FIELD.findall(spec)))
    missing = [n for n in names if n not in grid]
    if missing:
        raise CampaignError(f"scenario {spec!r}: no grid values for {', '.join(missing)}")
    return [_fill(spec, dict(zip(names, combo))) for combo in itertools.product(*(grid[n] for n in names))]


def random_draws(table: dict, rng: random.Random, where: str) -> list[str]:
    """``n`` specs from ``table["spoof"]``, each field uniform in its ``[lo, hi]`` (rounded to 0.01)."""
    try:
        n, template = int(table["n"]), str(table["spoof"])
    except (KeyError, TypeError, ValueError):
        raise CampaignError(f"{where}: expected n (a count) and spoof (a spec with {{fields}})") from None
    names = sorted(set(_FIELD.findall(template)))
    out = []
    for _ in range(n):
        values = {}
        for name in names:
            lohi = table.get(name)
            if not (isinstance(lohi, list) and len(lohi) == 2 and all(isinstance(x, (int, float)) for x in lohi)
                    and lohi[0] <= lohi[1]):
                raise CampaignError(f"{where}.{name}: expected [lo, hi]")
            values[name] = round(rng.uniform(float(lohi[0]), float(lohi[1])), 2)
        out.append(_fill(template, values))
    return out


def _sha(d: dict) -> str:
    return hashlib.sha256(json.dumps(d, sort_keys=True, separators=(",", ":")).encode()).hexdigest()


def _simulated(tables, base: Path, where: str) -> list[tuple[str, str, dict]]:
    """``(input, stamp, SimConfig dict)`` per table and seed; world, route and targets relative to the spec."""
    if not isinstance(tables, list):
        raise CampaignError(f"{where}: expected [[inputs.simulated]] tables")
    out = []
    for k, t in enumerate(tables):
        w = f"{where}[{k}]"
        if not isinstance(t, dict) or set(t) - {"name", "seeds", "config"}:
            raise CampaignError(f"{w}: expected a table of name, seeds and config")
        seeds, cfg = t.get("seeds", [1]), dict(t.get("config", {}))
        if not (isinstance(seeds, list) and seeds and all(isinstance(x, int) for x in seeds)):
            raise CampaignError(f"{w}.seeds: expected a list of integers")
        for name in ("world", "route", "targets"):
            if isinstance(cfg.get(name), str):
                cfg[name] = str((base / cfg[name]).resolve())
        try:
            sim = from_dict(SimConfig, {**cfg, "seed": seeds[0]}, f"{w}.config")
        except ConfigError as e:
            raise CampaignError(str(e)) from None
        if not sim.duration_s > 0:
            raise CampaignError(f"{w}.config.duration_s: expected a positive duration")
        label = str(t.get("name", f"sim{k}"))
        out += [(f"sim:{label}:seed{seed}", "", {**asdict(sim), "seed": seed}) for seed in seeds]
    return out


def _inputs(data: dict, base: Path, where: str) -> list[tuple[str, str, dict]]:
    """``(input, stamp, sim)`` of every input: the logs the globs match, KITTI when asked for, the simulated
    flights (``sim`` their SimConfig, empty for the others)."""
    logs, kitti = data.get("logs", []), data.get("kitti", False)
    if not isinstance(logs, list) or not all(isinstance(x, str) for x in logs):
        raise CampaignError(f"{where}.logs: expected a list of globs")
    if not isinstance(kitti, bool):
        raise CampaignError(f"{where}.kitti: expected true or false")
    unknown = set(data) - {"logs", "kitti", "quadrotor", "simulated"}
    if unknown:
        raise CampaignError(f"{where}: unknown keys {sorted(unknown)} (expected logs, kitti, quadrotor, simulated)")
    found: list[Path] = []
    for pattern in logs:
        hits = sorted(glob.glob(str(base / pattern)))
        if not hits:
            raise CampaignError(f"{where}.logs: {pattern!r} matches no file (relative to {base})")
        found += [Path(h) for h in hits if Path(h).is_file()]
    out = [(str(p.resolve()), _stamp(p), {}) for p in dict.fromkeys(found)]
    if kitti:
        out.append((KITTI, f"gtsam {_version('gtsam')}", {}))
    out += _quadrotor_paths(data.get("quadrotor"), base, f"{where}.quadrotor")
    out += _simulated(data.get("simulated", []), base, f"{where}.simulated")
    if not out:
        raise CampaignError(f"{where}: no input")
    return out


def _quadrotor_paths(folder, base: Path, where: str) -> list[tuple[str, str, dict]]:
    """Every ``*_IMU_N.csv`` of ``folder`` (relative to the spec) whose ``*_GT.csv`` is beside it."""
    if folder is None:
        return []
    d = base / str(folder)
    if not isinstance(folder, str) or not d.is_dir():
        raise CampaignError(f"{where}: expected a directory of *_GT.csv and *_IMU_N.csv (relative to {base})")
    imus = [p for gt in sorted(d.glob("*_GT.csv")) for p in sorted(d.glob(gt.name.replace("_GT.csv", "_IMU_*.csv")))]
    if not imus:
        raise CampaignError(f"{where}: {d} has no *_IMU_N.csv beside a *_GT.csv")
    return [(QUADROTOR + str(p.resolve()), _stamp(p), {}) for p in imus]


def _version(dist: str) -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version(dist)
    except PackageNotFoundError:
        return "missing"


def _scenarios(data: dict, rng: random.Random, where: str) -> list[str]:
    specs = data.get("spoof", [CLEAN])
    if not isinstance(specs, list) or not all(isinstance(x, str) for x in specs):
        raise CampaignError(f"{where}.spoof: expected a list of spoof specs (or \"clean\")")
    grid = data.get("grid", {})
    if not isinstance(grid, dict) or not all(isinstance(v, list) and v for v in grid.values()):
        raise CampaignError(f"{where}.grid: expected name = [values]")
    out = [s for spec in specs for s in expand_grid(spec, grid)]
    for k, table in enumerate(data.get("random", [])):
        out += random_draws(table, rng, f"{where}.random[{k}]")
    for s in out:
        if s != CLEAN:
            try:
                parse_spec(s)
            except SpecError as e:
                raise CampaignError(f"{where}: {e}") from None
    return list(dict.fromkeys(out))


def _settings(data, where: str) -> list[tuple[str, dict]]:
    tables = data if data is not None else [{"name": "default"}]
    if not isinstance(tables, list) or not tables:
        raise CampaignError(f"{where}: expected [[settings]] tables")
    out = []
    for k, t in enumerate(tables):
        if not isinstance(t, dict) or not isinstance(t.get("name"), str):
            raise CampaignError(f"{where}[{k}]: expected a table with a name")
        cfg = t.get("config", {})
        try:
            from_dict(RunConfig, cfg, f"{where}[{k}].config")
        except ConfigError as e:
            raise CampaignError(str(e)) from None
        out.append((t["name"], cfg))
    names = [n for n, _ in out]
    if len(set(names)) != len(names):
        raise CampaignError(f"{where}: two settings tables share a name")
    return out


def _stamp(p: Path) -> str:
    st = p.stat()
    return f"{st.st_size}:{int(st.st_mtime)}"


def load_campaign(path) -> Campaign:
    """The campaign in the TOML file ``path``, expanded into its runs; CampaignError naming file and key."""
    p = Path(path)
    try:
        data = read_file(p)
    except ConfigError as e:
        raise CampaignError(str(e)) from None
    unknown = set(data) - KNOWN_KEYS
    if unknown:
        raise CampaignError(f"{p}: unknown keys {sorted(unknown)} (expected {', '.join(sorted(KNOWN_KEYS))})")
    try:
        seed, repeats = int(data.get("seed", 0)), int(data.get("repeats", 1))
        keep = int(data.get("keep_runs", 10))
    except (TypeError, ValueError):
        raise CampaignError(f"{p}: seed, repeats and keep_runs are integers") from None
    if repeats < 1 or keep < 0:
        raise CampaignError(f"{p}: repeats >= 1 and keep_runs >= 0")
    dr_bound = data.get("dr_bound", False)
    if not isinstance(dr_bound, bool):
        raise CampaignError(f"{p}: dr_bound: expected true or false")
    rng = random.Random(seed)
    inputs = _inputs(data.get("inputs", {}), p.parent, f"{p}: inputs")
    scenarios = _scenarios(data.get("scenarios", {}), rng, f"{p}: scenarios")
    settings = _settings(data.get("settings"), f"{p}: settings")
    runs = [RunSpec(i, sc, name, cfg, seed + r, stamp, dr_bound and sc != CLEAN, sim)
            for i, stamp, sim in inputs for sc in scenarios for name, cfg in settings for r in range(repeats)]
    return Campaign(str(data.get("name", p.stem)), p, runs, keep)
