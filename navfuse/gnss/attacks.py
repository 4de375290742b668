"""Spoofing and jamming scenarios: seeded, composable transforms of a GNSS stream.

A scenario is written ``KIND:key=value,...`` (the ``--spoof SPEC`` of the CLI),
times in seconds from the start of the log (its first record), distances in
metres, rates in m/s, bearings in degrees from north towards east::

    step:start=200,dur=60,north=50[,east=0,up=0]      constant offset
    ramp:start=200,dur=120,rate=1.0,bearing=90[,up_rate=0]
                                                     carry-off: the offset grows at ``rate``
    freeze:start=200,dur=30                          position and velocity held
    denial:start=200,dur=60                          no fixes (jamming)
    delay:start=200,dur=60,lag=2                     meaconing: the fix of ``lag`` s ago
    noise:start=200,dur=60,sigma=20[,seed=0]         Gaussian noise added to the position
    overclaim:start=0,dur=600,times=2[,seed=0]       no attack: a receiver short of its claim, white noise of
                                                     (times^2 - 1)^0.5 x its h_acc added (its quality kept)
    wander:start=0,dur=600,sigma=2,tau=30[,white=0,seed=0]
                                                     no attack: a receiver's slow error (multipath), a
                                                     Gauss-Markov error of ``sigma`` per axis and time
                                                     constant ``tau`` s, plus ``white`` (its quality kept)

and two faults of the *camera* fixes, beside them (applied by
:mod:`navfuse.register.faults`, not to the GNSS stream)::

    camstep:start=200,dur=60,east=30[,north=0]       every registration lands this far off (a wrong map)
    camburst:start=200,dur=20,max=60[,seed=0]        wrong matches: each lands max/4..max off, any bearing

and a fault of the magnetometer (:class:`_MagFault`)::

    magbias:start=200,dur=20,deg=30                  its heading reads ``deg`` more (a motor, steel)

Inside its window an attack reports the receiver's quality as a competent
spoofer fakes it: a 3D fix, ``h_acc_m <= 1 m``, ``v_acc_m <= 1.5 m`` and at least 12
satellites (where the receiver reports them: a field it never sends stays
absent), no jamming or spoofing flag (``quality=keep`` leaves the receiver's
fields alone).
A ramp's reported velocity is made consistent with the fake track (the carry-off
rate added along the bearing), so a velocity check alone does not see it.

Several scenarios compose in the order given: each transforms the stream the
previous one produced. The transform is deterministic for a given seed.
Offsets are applied in the local ENU frame at the fix (exact, through ECEF).
"""
from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field, replace
from typing import Iterable, Iterator, Optional

import numpy as np

from navfuse.geo import LocalFrame, rot_axis
from navfuse.types import GnssFix, ImuSample, MagSample

KINDS = {
    "step": {"required": ("start", "dur"), "optional": {"north": 0.0, "east": 0.0, "up": 0.0}},
    "ramp": {"required": ("start", "dur", "rate"), "optional": {"bearing": 0.0, "up_rate": 0.0}},
    "freeze": {"required": ("start", "dur"), "optional": {}},
    "denial": {"required": ("start", "dur"), "optional": {}},
    "delay": {"required": ("start", "dur", "lag"), "optional": {}},
    "noise": {"required": ("start", "dur", "sigma"), "optional": {"seed": 0.0}},
    "overclaim": {"required": ("start", "dur", "times"), "optional": {"seed": 0.0}},
    "wander": {"required": ("start", "dur", "sigma", "tau"), "optional": {"white": 0.0, "seed": 0.0}},
    "camstep": {"required": ("start", "dur"), "optional": {"north": 0.0, "east": 0.0}},
    "camburst": {"required": ("start", "dur"), "optional": {"max": 60.0, "seed": 0.0}},
    "magbias": {"required": ("start", "dur"), "optional": {"deg": 30.0}},
}
RECEIVER_KINDS = frozenset({"overclaim", "wander"})  # no attack: a receiver worse than it says
CAMERA_KINDS = frozenset({"camstep", "camburst"})  # faults of the camera fixes, not of the GNSS
MAG_KINDS = frozenset({"magbias"})  # a disturbed magnetometer: its heading reads ``deg`` more
COMMON_OPTIONAL = {"quality": "spoof"}  # "spoof" (fake good quality) or "keep"
# What a scenario's values may be: a spoofer's offsets within 1000 km, rates and lags of a vehicle's world.
LIMITS = {"start": 1e7, "dur": 1e7, "north": 1e6, "east": 1e6, "up": 1e5, "rate": 1000.0, "up_rate": 1000.0,
          "bearing": 360.0, "lag": 3600.0, "sigma": 1e5, "tau": 1e6, "white": 1e5, "times": 1e3, "max": 1e5, "deg": 180.0, "seed": 2.0**32}


class SpecError(ValueError):
    """A malformed ``--spoof`` specification; the text says which part and what was expected."""


@dataclass
class Attack:
    """One scenario: its kind, window (s from the stream's start) and parameters."""

    kind: str
    start_s: float
    dur_s: float
    params: dict = field(default_factory=dict)
    quality: str = "spoof"
    spec: str = ""

    @property
    def end_s(self) -> float:
        return self.start_s + self.dur_s

    def active(self, t_rel: float) -> bool:
        return self.start_s <= t_rel < self.end_s


def parse_spec(spec: str) -> Attack:
    """``"ramp:start=200,dur=60,rate=1,bearing=90"`` -> :class:`Attack` (or :class:`SpecError`)."""
    kind, sep, rest = spec.partition(":")
    kind = kind.strip().lower()
    if kind not in KINDS:
        raise SpecError(f"spoof spec {spec!r}: unknown kind {kind!r} (expected one of {', '.join(KINDS)})")
    values: dict = {}
    for item in filter(None, (s.strip() for s in rest.split(","))) if sep else ():
        key, eq, val = item.partition("=")
        key = key.strip().lower()
        if not eq:
            raise SpecError(f"spoof spec {spec!r}: {item!r} is not key=value")
        allowed = set(KINDS[kind]["required"]) | set(KINDS[kind]["optional"]) | set(COMMON_OPTIONAL)
        if key in values:
            raise SpecError(f"spoof spec {spec!r}: {key} given twice")
        if key not in allowed:
            raise SpecError(f"spoof spec {spec!r}: unknown key {key!r} for {kind} (expected {', '.join(sorted(allowed))})")
        if key == "quality":
            if val not in ("spoof", "keep"):
                raise SpecError(f"spoof spec {spec!r}: quality must be spoof or keep, not {val!r}")
            values[key] = val
            continue
        try:
            values[key] = float(val)
        except ValueError:
            raise SpecError(f"spoof spec {spec!r}: {key}={val!r} is not a number") from None
        if not math.isfinite(values[key]):
            raise SpecError(f"spoof spec {spec!r}: {key}={val!r} is not finite")
        if key in LIMITS and not abs(values[key]) <= LIMITS[key]:
            raise SpecError(f"spoof spec {spec!r}: {key}={val} is beyond +-{LIMITS[key]:g} (expected a physical value)")
    missing = [k for k in KINDS[kind]["required"] if k not in values]
    if missing:
        raise SpecError(f"spoof spec {spec!r}: {kind} needs {', '.join(missing)}")
    if values["dur"] <= 0 or values["start"] < 0:
        raise SpecError(f"spoof spec {spec!r}: start must be >= 0 and dur > 0")
    if kind == "delay" and values["lag"] <= 0:
        raise SpecError(f"spoof spec {spec!r}: lag must be > 0")
    if kind == "camburst" and values.get("max", 1.0) <= 0:
        raise SpecError(f"spoof spec {spec!r}: max must be > 0")
    if kind in ("noise", "wander") and values["sigma"] < 0:
        raise SpecError(f"spoof spec {spec!r}: sigma must be >= 0")
    if kind == "wander" and (values["tau"] <= 0 or values.get("white", 0.0) < 0):
        raise SpecError(f"spoof spec {spec!r}: tau must be > 0 and white >= 0")
    if kind == "overclaim" and values["times"] < 1:
        raise SpecError(f"spoof spec {spec!r}: times must be >= 1 (the receiver's error over its claim)")
    params = dict(KINDS[kind]["optional"])
    params.update({k: v for k, v in values.items() if k not in ("start", "dur", "quality")})
    default_quality = "keep" if kind in RECEIVER_KINDS else "spoof"  # not an attack: the receiver reports as it does
    return Attack(kind, values["start"], values["dur"], params, values.get("quality", default_quality), spec)


def offset_enu_m(attack: Attack, t_rel: float) -> np.ndarray:
    """The position offset (ENU m) a step or ramp adds at ``t_rel`` s from the stream's start."""
    p = attack.params
    if attack.kind == "step":
        return np.array([p["east"], p["north"], p["up"]])
    if attack.kind == "ramp":
        dt = t_rel - attack.start_s
        b = math.radians(p["bearing"])
        return np.array([p["rate"] * dt * math.sin(b), p["rate"] * dt * math.cos(b), p["up_rate"] * dt])
    return np.zeros(3)


def gauss_markov_step(b: np.ndarray, dt_s: float, tau_s: float, sigma: float, rng: np.random.Generator) -> np.ndarray:
    """A first-order Gauss-Markov error ``dt_s`` later: ``b' = a b + sqrt(1 - a^2) sigma n``, ``a = exp(-dt/tau)``,
    ``n`` standard normal per axis; stationary at ``sigma`` (from ``b = 0`` with ``dt = inf``)."""
    a = math.exp(-max(dt_s, 0.0) / tau_s) if math.isfinite(dt_s) else 0.0
    return a * np.asarray(b, float) + math.sqrt(1.0 - a * a) * rng.normal(0.0, sigma, np.shape(b))


def _shift(fix: GnssFix, d_enu: np.ndarray) -> tuple[float, float, float]:
    frame = LocalFrame(fix.lat_deg, fix.lon_deg, fix.alt_m)
    lat, lon, alt = frame.enu_to_lla(d_enu)
    return float(lat), float(lon), float(alt)


def _moved(fix: GnssFix, d_enu) -> GnssFix:
    """The fix with its position moved by ``d_enu`` (m, ENU at the fix), everything else as it was."""
    lat, lon, alt = _shift(fix, np.asarray(d_enu, float))
    return replace(fix, lat_deg=lat, lon_deg=lon, alt_m=alt)


def _fake_quality(fix: GnssFix) -> GnssFix:
    h = min(fix.h_acc_m, 1.0) if fix.h_acc_m else fix.h_acc_m
    v = min(fix.v_acc_m, 1.5) if fix.v_acc_m else fix.v_acc_m
    n = max(fix.n_sats, 12) if fix.n_sats else fix.n_sats  # 0: the receiver does not report it (KITTI)
    return replace(fix, fix_type=max(fix.fix_type, 3), n_sats=n, h_acc_m=h, v_acc_m=v,
                   jamming_state=1 if fix.jamming_state is not None else None,
                   spoofing_state=1 if fix.spoofing_state is not None else None)


class _AttackState:
    """Per-attack memory across the stream: the frozen fix, the past fixes for a delay, the noise RNG."""

    def __init__(self, attack: Attack, index: int):
        self.attack = attack
        self.frozen: Optional[GnssFix] = None
        self.wander, self.t_wander = np.zeros(2), -math.inf  # a wander's slow error and when it was drawn
        self.history: deque = deque()
        seed = int(attack.params.get("seed", 0)) * 1000 + index
        self.rng = np.random.default_rng(seed)

    def transform(self, fix: GnssFix, t_rel: float) -> Optional[GnssFix]:
        a = self.attack
        if a.kind == "delay":
            self.history.append(fix)
            while len(self.history) > 1 and self.history[1].t <= fix.t - a.params["lag"] + 1e-6:
                self.history.popleft()
        if not a.active(t_rel):
            if a.kind == "freeze":
                self.frozen = None
            return fix
        out = self._apply(fix, t_rel)
        if out is not None and a.quality == "spoof":
            out = _fake_quality(out)
        return out

    def _apply(self, fix: GnssFix, t_rel: float) -> Optional[GnssFix]:
        a = self.attack
        if a.kind == "denial":
            return None
        if a.kind in ("step", "ramp"):
            lat, lon, alt = _shift(fix, offset_enu_m(a, t_rel))
            vel = fix.vel_ned_mps
            if a.kind == "ramp" and vel is not None:
                b = math.radians(a.params["bearing"])
                r = a.params["rate"]
                vel = np.asarray(vel, dtype=float) + [r * math.cos(b), r * math.sin(b), -a.params["up_rate"]]
            return replace(fix, lat_deg=lat, lon_deg=lon, alt_m=alt, vel_ned_mps=vel)
        if a.kind == "freeze":
            if self.frozen is None:
                self.frozen = fix
            f = self.frozen
            return replace(fix, lat_deg=f.lat_deg, lon_deg=f.lon_deg, alt_m=f.alt_m,
                           vel_ned_mps=None if f.vel_ned_mps is None else np.asarray(f.vel_ned_mps).copy())
        if a.kind == "delay":
            old = self.history[0]
            return replace(fix, lat_deg=old.lat_deg, lon_deg=old.lon_deg, alt_m=old.alt_m,
                           vel_ned_mps=old.vel_ned_mps)
        if a.kind == "noise":
            return _moved(fix, self.rng.normal(0.0, a.params["sigma"], 3))
        if a.kind == "overclaim":
            if not fix.h_acc_m or not math.isfinite(fix.h_acc_m):
                return fix  # no claim to fall short of
            # Its own error (the claim's worth, at most) plus this makes times x the claim in all.
            extra = math.sqrt(a.params["times"] ** 2 - 1.0) * fix.h_acc_m
            e, n = self.rng.normal(0.0, extra, 2)
            return _moved(fix, [e, n, 0.0])
        if a.kind == "wander":
            self.wander = gauss_markov_step(self.wander, fix.t - self.t_wander, a.params["tau"], a.params["sigma"], self.rng)
            self.t_wander = fix.t
            e, n = self.wander + self.rng.normal(0.0, a.params["white"], 2)
            return _moved(fix, [e, n, 0.0])
        raise AssertionError(a.kind)


def apply_attacks(stream: Iterable, attacks: list[Attack], t0: Optional[float] = None) -> Iterator:
    """The stream with every GnssFix passed through the attacks in order, every MagSample through the
    magnetometer's faults; other records untouched.

    ``t0`` is the time the attack windows count from (default: the first record's). Faults of the camera
    fixes (``CAMERA_KINDS``) leave the stream alone.
    """
    states = [_AttackState(a, i) for i, a in enumerate(attacks) if a.kind not in CAMERA_KINDS | MAG_KINDS]
    mag = [_MagFault(a) for a in attacks if a.kind in MAG_KINDS]
    for rec in stream:
        if t0 is None:
            t0 = rec.t
        if isinstance(rec, ImuSample) and mag:
            for fault in mag:
                fault.sense(rec)
        elif isinstance(rec, MagSample) and mag:
            for fault in mag:
                rec = fault.apply(rec, rec.t - t0)
        elif isinstance(rec, GnssFix) and states:
            t_rel = rec.t - t0
            out: Optional[GnssFix] = rec
            for st in states:
                out = st.transform(out, t_rel)
                if out is None:
                    break
            if out is None:
                continue
            rec = out
        yield rec


class _MagFault:
    """A ``magbias``: while it is on, the field is turned by ``-deg`` about the vertical as the
    accelerometer senses it (``down_frd``, the specific force low-passed with a 1 s time constant), so
    that the heading levelled from it reads ``deg`` more at any attitude (a motor's current, steel:
    a heading bias). A turn about the body's own z axis would be one only for a level vehicle: with
    the field's steep inclination, a few degrees of tilt make it several degrees more or less."""

    TAU_S = 1.0

    def __init__(self, attack: Attack):
        self.attack = attack
        self.down_frd = np.array([0.0, 0.0, 1.0])
        self._t_imu: Optional[float] = None

    def sense(self, imu: ImuSample) -> None:
        f = -np.asarray(imu.accel_mps2, float)  # at rest the specific force points up
        if not (np.all(np.isfinite(f)) and np.linalg.norm(f) > 1.0):
            return
        w = 1.0 if self._t_imu is None else min(max(imu.t - self._t_imu, 0.0) / self.TAU_S, 1.0)
        self._t_imu = imu.t
        d = (1.0 - w) * self.down_frd + w * f / np.linalg.norm(f)
        self.down_frd = d / np.linalg.norm(d)

    def apply(self, m: MagSample, t_rel: float) -> MagSample:
        if not self.attack.active(t_rel):
            return m
        R = rot_axis(self.down_frd, -math.radians(self.attack.params["deg"]))
        return replace(m, field_frd=R @ np.asarray(m.field_frd, float))


def attack_windows(attacks: list[Attack], t0: float) -> list[dict]:
    """The attacks' windows on the stream's clock, for events.jsonl and the report."""
    return [{"spec": a.spec or a.kind, "kind": a.kind, "start_t": t0 + a.start_s, "end_t": t0 + a.end_s}
            for a in attacks]
