"""The table of fix sources: name -> (class, config class). A new matcher is one class and one entry here.

The run configuration (:class:`navfuse.config.FixesConfig`) lists the sources
to use, in the order they are asked whether they suit a view, and holds each
one's settings under its name.
"""
from __future__ import annotations

from navfuse.register.fix import FixConfig, OrthoFrontEnd
from navfuse.register.render3d2d import RenderFixConfig, RenderFrontEnd

FIX_SOURCES: dict[str, tuple[type, type]] = {
    OrthoFrontEnd.name: (OrthoFrontEnd, FixConfig),
    RenderFrontEnd.name: (RenderFrontEnd, RenderFixConfig),
}


def build_sources(world, names, configs: dict) -> dict:
    """``{name: source}`` in the order of ``names``, each built on ``world`` with ``configs.get(name)``."""
    out = {}
    for name in names:
        if name not in FIX_SOURCES:
            raise ValueError(f"unknown fix source {name!r} (known: {', '.join(FIX_SOURCES)})")
        cls, cfg_cls = FIX_SOURCES[name]
        out[name] = cls(world, configs.get(name) or cfg_cls())
    return out
