"""``RunConfig``: every setting of one run, nested by room, written in full to ``config.json``.

::

    RunConfig
      estimator   "navfuse" | "ekf" | "gnss"          (navfuse.fusion.estimator.ESTIMATORS)
      spoof       ["ramp:start=60,dur=120,rate=2", ...] (navfuse.gnss.attacks)
      navigator   NavigatorConfig                      (with imu: ImuNoise and monitor: IntegrityConfig)
      fixes       FixesConfig
        sources   ["ortho", "render"]   asked in this order whether they suit a view
        delay_s   each fix fused this long (log time) after its frame (0: at the frame)
        ortho     FixConfig             (with register: RegisterConfig)
        render    RenderFixConfig       (with register, refine_register: RegisterConfig)
        <name>    the settings of every other registered source

``--config FILE`` reads a JSON or TOML file of this shape (partial: what it does
not name keeps its default); a file that holds only navigator settings (the
older form, e.g. ``{"imu": "industrial", "lag_s": 20}``) is read as
``navigator``. The inputs a ``config.json`` also records (the log, the frames,
the world, what the reader chose) describe the run and are not settings: they
are skipped on reading, the command line names the inputs.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Annotated, Optional

from navfuse.config import (ConfigError, Items, NonNegative, OneOf, Range, field_values, from_dict,
                             read_file, schema, to_dict)
from navfuse.fusion.config import NavigatorConfig
from navfuse.fusion.estimator import ESTIMATORS
from navfuse.gnss.attacks import SpecError, parse_spec
from navfuse.register.registry import FIX_SOURCES, build_sources

# What config.json records about the run's inputs besides its settings (see the module docstring).
RUN_DESCRIPTION_KEYS = ("log", "config_file", "world", "frames", "frames_source", "reader")


@dataclass
class FixesConfig:
    sources: Annotated[tuple, Items(OneOf(*FIX_SOURCES), min_n=1)] = ("ortho", "render")
    # The anchored keyframe must still be in the smoothing window when the fix is fused.
    delay_s: Annotated[float, Range(0.0, 5.0)] = 0.0
    # Two good registrations within this long that agree with each other and not with the prior overrule it.
    overrule_window_s: NonNegative = 3.0
    settings: dict = field(default_factory=dict)  # name -> that source's config (defaults where absent)

    def __post_init__(self):
        for name, (_, cfg_cls) in FIX_SOURCES.items():
            self.settings.setdefault(name, cfg_cls())

    def source_config(self, name: str):
        """The settings of source ``name`` (its defaults when not set)."""
        if name not in self.settings:
            self.settings[name] = FIX_SOURCES[name][1]()
        return self.settings[name]

    def build(self, world) -> dict:
        """``{name: source}`` of the listed sources on ``world``, in their order, each with its settings."""
        return build_sources(world, self.sources, {n: self.source_config(n) for n in self.sources})

    def config_dict(self) -> dict:
        out = {"sources": list(self.sources), "delay_s": self.delay_s, "overrule_window_s": self.overrule_window_s}
        for name in FIX_SOURCES:
            out[name] = self.source_config(name)
        return out

    @classmethod
    def from_table(cls, data: dict, where: str = "fixes") -> "FixesConfig":
        values = field_values(cls, {k: v for k, v in data.items() if k != "settings"}, where, extra=tuple(FIX_SOURCES))
        cfg = cls(**values)
        for name, (_, cfg_cls) in FIX_SOURCES.items():
            if name in data:
                cfg.settings[name] = from_dict(cfg_cls, data[name], f"{where}.{name}")
        return cfg

    @classmethod
    def schema_rows(cls, where: str = "fixes") -> list:
        """This table's keys for :func:`navfuse.config.schema`: its own, then each source's by name."""
        own = [r for r in schema(cls, where) if r["key"] != f"{where}.settings"]
        return own + [r for name, (_, cfg_cls) in FIX_SOURCES.items() for r in schema(cfg_cls, f"{where}.{name}")]


@dataclass
class RunConfig:
    estimator: Annotated[str, OneOf(*ESTIMATORS)] = "navfuse"
    spoof: tuple = ()  # spoof specs, as --spoof takes them
    navigator: NavigatorConfig = field(default_factory=NavigatorConfig)
    fixes: FixesConfig = field(default_factory=FixesConfig)

    def to_dict(self) -> dict:
        return to_dict(self)

    @classmethod
    def of(cls, config) -> "RunConfig":
        """``config`` as a RunConfig: None gives the defaults, a bare NavigatorConfig is the navigator's part."""
        if config is None:
            return cls()
        if isinstance(config, NavigatorConfig):
            return cls(navigator=config)
        return config

    @classmethod
    def from_table(cls, data: dict, where: str = "") -> "RunConfig":
        own = {k: v for k, v in data.items() if k not in RUN_DESCRIPTION_KEYS and k != "fix_delay_s"}
        values = field_values(cls, {k: v for k, v in own.items() if k not in ("navigator", "fixes")}, where,
                              extra=("navigator", "fixes"))
        if "navigator" in own:
            values["navigator"] = NavigatorConfig.from_dict(own["navigator"], "navigator")
        if "fixes" in own:
            values["fixes"] = FixesConfig.from_table(_dict(own["fixes"], "fixes"))
        cfg = cls(**values)
        if "fix_delay_s" in data and "fixes" not in data:  # config.json before the settings were nested
            cfg.fixes.delay_s = field_values(FixesConfig, {"delay_s": data["fix_delay_s"]}, "fixes")["delay_s"]
        return cfg

    def config_problems(self) -> list:
        problems = []
        for i, spec in enumerate(self.spoof):
            try:
                parse_spec(spec)
            except (SpecError, TypeError) as e:
                problems.append((f"spoof[{i}]", str(e)))
        return problems


def load_run_config(path: Optional[str]) -> RunConfig:
    """The settings in ``path`` (module docstring), defaults for ``None``; a ConfigError naming file and key."""
    if path is None:
        return RunConfig()
    data = read_file(path)
    try:
        if set(data) & (set(RunConfig.__dataclass_fields__) | set(RUN_DESCRIPTION_KEYS)):
            return from_dict(RunConfig, data)
        return RunConfig(navigator=NavigatorConfig.from_dict(data, "navigator"))
    except ConfigError as e:
        raise ConfigError(f"{path}: {e}") from None


def _dict(v, where: str) -> dict:
    if not isinstance(v, dict):
        raise ConfigError(f"{where}: expected a table of settings")
    return v
