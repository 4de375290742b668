"""The Estimator seam: what the pipeline asks of a navigation filter, and the table of estimators.

An estimator consumes one time-ordered stream of typed measurements
(:mod:`navfuse.types`) and produces :class:`~navfuse.types.NavSolution` records:

- ``step(m) -> list[NavSolution]``: one measurement in; the outputs it caused
  (IMU samples cause them; a GNSS fix, a barometer sample or a pose fix only
  changes the state). Records it has no use for are ignored.
- ``predict(t) -> NavSolution | None``: the state propagated to ``t`` from the
  newest one, with its covariance (``None`` before the first output). The
  camera front ends take their prior from it.
- ``frame``: the local ENU frame (:class:`~navfuse.geo.LocalFrame`) the outputs
  live in, fixed at the first trusted fix (``None`` before it).
- ``events``: dicts ``{"t", "kind", "detail", ...}`` appended in time order
  (alignment, resets, the integrity monitor's verdicts), never rewritten.
- ``counters``, ``update_ms``: what happened, and the update latencies (ms).
- ``drain_smoothed()``: keyframes that left the fixed-lag window,
  ``(t, p_enu, v_enu, R_enu_body, P 9x9)``; ``drain_innovations()``:
  ``(t, source, NIS, dof, used)`` per absolute measurement. Both hand over
  what they hold and keep nothing (memory stays bounded on long runs).
- ``finish()``: the stream ended; flush.
- ``gnss_state``: the integrity monitor's verdict on the GNSS
  (:class:`~navfuse.types.GnssState`).

Optional capabilities are *declared* in ``capabilities`` (a frozenset of the
names below), never probed:

- ``"late_fixes"``: ``anchor(t) -> handle`` keeps a keyframe at a frame's time
  and ``fuse_late(fix, handle, prior)`` fuses that frame's fix later into it;
- ``"soften"``: ``soften(t, why)`` loosens the state's covariance when two
  independent absolute fixes agree with each other and not with it;
- ``"observe_fix"``: ``observe_fix(fix)`` gives a registration refused for
  disagreeing with the prior to the integrity monitor as evidence (not fused);
- ``"pose_fixes"``: ``step`` fuses :class:`~navfuse.types.PoseFix` records.
"""
from __future__ import annotations

from typing import Callable, Optional, Protocol, runtime_checkable

from navfuse.fusion.config import NavigatorConfig
from navfuse.fusion.ekf import Ekf
from navfuse.fusion.gnss_only import GnssOnly
from navfuse.fusion.navigator import Navigator
from navfuse.geo import LocalFrame
from navfuse.types import NavSolution

LATE_FIXES, SOFTEN, OBSERVE_FIX, POSE_FIXES = "late_fixes", "soften", "observe_fix", "pose_fixes"


@runtime_checkable
class Estimator(Protocol):
    """A navigation filter as the pipeline drives it (the module docstring states the contract)."""

    capabilities: frozenset
    frame: Optional[LocalFrame]
    noise_fit: Optional[dict]  # the IMU noise in use and where it came from (None: the configured one)
    events: list
    counters: dict

    def step(self, m) -> list[NavSolution]: ...

    def predict(self, t: float) -> Optional[NavSolution]: ...

    def drain_smoothed(self) -> list: ...

    def drain_innovations(self) -> list: ...

    def finish(self) -> None: ...


ESTIMATORS: dict[str, Callable[[NavigatorConfig], Estimator]] = {
    "navfuse": Navigator,
    "ekf": Ekf,
    "gnss": GnssOnly,
}


def make_estimator(kind: str, config: NavigatorConfig) -> Estimator:
    """The estimator named ``kind`` (a key of :data:`ESTIMATORS`) with ``config``."""
    try:
        cls = ESTIMATORS[kind]
    except KeyError:
        raise ValueError(f"unknown estimator {kind!r} ({', '.join(ESTIMATORS)})") from None
    return cls(config)


def has(est: Estimator, capability: str) -> bool:
    """Whether ``est`` declares ``capability``."""
    return capability in est.capabilities
