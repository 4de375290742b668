"""Faults of the camera fixes (``camstep``, ``camburst`` of :mod:`navfuse.gnss.attacks`), made inside the front end.

A fault moves where a registration *landed*, before the gate against the prior
judges it: a wrong map or a wrong match is a registration that found the wrong
place, and the front end's own Mahalanobis gate (:func:`navfuse.register.base.gated`)
then sees it as it would see a real one.

- ``camstep``: every registration in the window lands ``(east, north)`` metres off;
- ``camburst``: each lands ``d`` off at bearing ``b``, ``d ~ U(max/4, max)``,
  ``b ~ U(0, 360)`` deg, drawn from ``seed`` (deterministic per run).

A faulty fix carries ``quality["fault_enu"]``, so the run can count how many of
them were fused.
"""
from __future__ import annotations

from dataclasses import replace
from typing import Optional

import numpy as np

from navfuse.gnss.attacks import CAMERA_KINDS, Attack
from navfuse.register.base import FixResult, GateConfig, rejudged


class CameraFaults:
    """The camera faults of a run; ``t0`` (the stream's first record) is set when the stream starts."""

    def __init__(self, attacks: list[Attack]):
        self.attacks = [a for a in attacks if a.kind in CAMERA_KINDS]
        self.t0: Optional[float] = None
        self._rngs = [np.random.default_rng(int(a.params.get("seed", 0)) * 1000 + i) for i, a in
                      enumerate(self.attacks)]

    def __bool__(self) -> bool:
        return bool(self.attacks)

    def offset_enu(self, t: float) -> Optional[np.ndarray]:
        """The horizontal offset (world ENU, m) of a registration at ``t``; None outside every window."""
        if self.t0 is None:
            return None
        total, any_active = np.zeros(3), False
        for a, rng in zip(self.attacks, self._rngs):
            if not a.active(t - self.t0):
                continue
            any_active = True
            if a.kind == "camstep":
                total += [a.params["east"], a.params["north"], 0.0]
            else:
                d = rng.uniform(0.25, 1.0) * a.params["max"]
                b = rng.uniform(0.0, 2 * np.pi)
                total += [d * np.sin(b), d * np.cos(b), 0.0]
        return total if any_active else None

    def apply(self, res: FixResult, prior_p: np.ndarray, prior_P: np.ndarray, gate: bool,
              cfg: GateConfig) -> FixResult:
        """``res`` with its registration moved by the fault at its time, judged again against the prior."""
        found = res.fix if res.fix is not None else res.candidate
        d = self.offset_enu(res.t) if found is not None else None
        if d is None:
            return res
        q = dict(res.quality, fault_enu=[round(float(x), 3) for x in d])
        moved = replace(found, T_enu_body=np.asarray(found.T_enu_body, float) + d, quality=q)
        return rejudged(res, moved, prior_p, prior_P, gate, cfg)
