"""IMU noise that fits the log: densities from the samples, a scale from dead-reckoning probes against the GNSS.

A data sheet's densities describe the sensor on a bench. What the
preintegration must cover is what the log delivers: vibration, a telemetry
stream sampled at 10 Hz from a 1 kHz sensor (the motion between samples is not
in the data), quantisation, timestamps. Two estimates, both from the log at hand:

* **From the samples** (:func:`sample_densities`): consecutive differences
  ``d_k = a_{k+1} - a_k`` of a white sequence of variance ``s^2`` have variance
  ``2 s^2``; the density is ``s sqrt(dt)``. A robust spread (1.4826 MAD) per axis,
  the median over the axes: a manoeuvre is a few large differences, not the
  spread. This is a floor: a sampled stream that repeats values (quantised
  telemetry) shows none of its real error here.
* **From dead-reckoning probes** (:class:`DeadReckoningProbes`): while the GNSS
  is trusted, a probe starts every ``every_s`` at a fused keyframe (its state,
  bias and 9x9 covariance ``P0``) and preintegrates the IMU open-loop. At the
  fused fixes ``h`` seconds later (``horizons_s``) its horizontal innovation
  ``nu = p_gnss - p_probe`` has covariance ``S(k) = A + k B + R``: ``A`` the
  propagated ``P0`` (``F P0 F^T``), ``B`` the preintegration's own noise (``T Q T^T``,
  linear in the noise variances, so scaling every density by ``sqrt(k)``
  scales it by ``k``), ``R`` the fix's. The variance scale ``k`` puts the 90 %
  quantile of the NEES at chi-square's (2 dof: 4.61) per horizon (NEES
  matching on a quantile, :func:`fit_variance_scale`); the largest over
  the horizons with at least ``min_samples`` wins (the covariance must cover
  every horizon), bounded to ``[1, k_max]``: never below the data sheet.

No probe starts while the vehicle is at rest (the newest samples still,
:func:`navfuse.fusion.imu.static_window`): standing on the ground the dead
reckoning is exact whatever the noise, and those probes would hold the scale
at 1 into the flight (measured on the SITL tlog once the magnetometer starts
the estimator on the ground: x6 at 78 s against x145 started in flight, and a
denial's 3-sigma coverage 0.53).

The probe ignores the keyframe's bias uncertainty, so its ``S`` is smaller than
the smoother's for the same noise and the fitted ``k`` errs large: honest
rather than tight.
"""
from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field, replace
from typing import Optional

import gtsam
import numpy as np

from navfuse.fusion.imu import ImuNoise, imu_rate_hz, preint_params, static_window
from navfuse.fusion.propagation import snapshot_of, split_covariance
from navfuse.stats import fit_variance_scale

MAD_TO_SIGMA = 1.4826


def sample_densities(t_s: np.ndarray, accel_mps2: np.ndarray, gyro_radps: np.ndarray) -> tuple[float, float]:
    """``(accel m/s^2/rtHz, gyro rad/s/rtHz)`` white-noise densities from consecutive differences (module doc);
    ``(0, 0)`` with fewer than 20 samples."""
    t, a, w = np.asarray(t_s, float), np.asarray(accel_mps2, float), np.asarray(gyro_radps, float)
    if len(t) < 20:
        return 0.0, 0.0
    dt = float(np.median(np.diff(t)))
    if not dt > 0:
        return 0.0, 0.0

    def density(x: np.ndarray) -> float:
        d = np.diff(x, axis=0)
        s = MAD_TO_SIGMA * np.median(np.abs(d - np.median(d, axis=0)), axis=0) / math.sqrt(2.0)
        return float(np.median(s) * math.sqrt(dt))

    return density(a), density(w)


def scaled(noise: ImuNoise, k: float) -> ImuNoise:
    """``noise`` with every density times ``sqrt(k)`` (every variance times ``k``)."""
    r = math.sqrt(k)
    return replace(noise, accel_noise_mps2_rthz=noise.accel_noise_mps2_rthz * r,
                   gyro_noise_radps_rthz=noise.gyro_noise_radps_rthz * r,
                   accel_bias_rw_mps3_rthz=noise.accel_bias_rw_mps3_rthz * r,
                   gyro_bias_rw_radps2_rthz=noise.gyro_bias_rw_radps2_rthz * r)


def with_floors(noise: ImuNoise, accel_density: float, gyro_density: float) -> ImuNoise:
    """``noise`` with its white densities raised to the sample estimates where these are larger."""
    return replace(noise, accel_noise_mps2_rthz=max(noise.accel_noise_mps2_rthz, accel_density),
                   gyro_noise_radps_rthz=max(noise.gyro_noise_radps_rthz, gyro_density))


@dataclass
class _Probe:
    t0: float
    state: gtsam.NavState
    bias: object
    P0: np.ndarray
    pim: object
    horizons: list  # still to be scored, ascending
    tainted: bool = False  # it spans fixes not fused with full trust: never scored, still a rollback


@dataclass
class DeadReckoningProbes:
    """Open-loop predictions from trusted keyframes, scored against later trusted fixes (module doc)."""

    horizons_s: tuple = (2.0, 5.0, 10.0, 20.0)
    every_s: float = 2.0
    min_samples: int = 4
    k_max: float = 1e4
    keep: int = 100  # the newest samples per horizon: the fit follows the flight, at bounded cost
    samples: dict = field(default_factory=dict)  # horizon -> deque of (nu, A, B, R)
    _probes: list = field(default_factory=list)
    _t_started: float = -math.inf

    def start(self, t: float, state: gtsam.NavState, bias, P0: np.ndarray, params) -> None:
        """A probe from a fused keyframe at ``t`` (at most one per ``every_s``)."""
        if t < self._t_started + self.every_s:
            return
        self._t_started = t
        self._probes.append(_Probe(t, state, bias, np.asarray(P0, float).copy(),
                                   gtsam.PreintegratedCombinedMeasurements(params, bias), list(self.horizons_s)))

    def integrate(self, dt: float, accel_mps2: np.ndarray, gyro_radps: np.ndarray) -> None:
        for p in self._probes:
            p.pim.integrateMeasurement(accel_mps2, gyro_radps, dt)
        if self._probes and self._probes[0].pim.deltaTij() > self.horizons_s[-1] + 5.0:
            self._probes.pop(0)  # a tainted probe past every horizon: nothing left to score or roll back to

    def score(self, t: float, p_enu: np.ndarray, sigma_h_m: float) -> bool:
        """A trusted fix at ``t``: a sample for each probe that reached a horizon. True if any was added."""
        added = False
        for p in self._probes:
            if not p.tainted and p.horizons and t - p.t0 >= p.horizons[0] - 1e-6:
                h = p.horizons.pop(0)
                self.samples.setdefault(h, deque(maxlen=self.keep)).append(self._sample(p, p_enu, sigma_h_m))
                added = True
        self._probes = [p for p in self._probes if p.horizons and not p.tainted]
        return added

    @staticmethod
    def _sample(p: _Probe, p_enu: np.ndarray, sigma_h_m: float) -> tuple:
        pred = p.pim.predict(p.state, p.bias)
        A, B = split_covariance(p.state.attitude().matrix(), p.P0, snapshot_of(p.pim))
        nu = (np.asarray(p_enu, float) - np.asarray(pred.position()))[:2]
        return nu, A[3:5, 3:5], B[3:5, 3:5], np.eye(2) * sigma_h_m**2

    @property
    def running(self) -> bool:
        return bool(self._probes)

    def abandon(self) -> None:
        """The estimate restarted: the running probes end."""
        self._probes = []

    def taint(self) -> None:
        """The GNSS is not fully trusted: the running probes will not be scored (they would measure the attack)."""
        for p in self._probes:
            p.tainted = True

    def rollback(self, t_before: float, k: float) -> Optional[tuple]:
        """``(NavState, P9, t0)`` now of the newest probe started at or before ``t_before``: dead reckoning from a
        keyframe no later fix has touched, its covariance ``A + k B`` (module doc); None if there is none."""
        older = [p for p in self._probes if p.t0 <= t_before]
        if not older:
            return None
        p = older[-1]
        A, B = split_covariance(p.state.attitude().matrix(), p.P0, snapshot_of(p.pim))
        return p.pim.predict(p.state, p.bias), A + k * B, p.t0

    def variance_scale(self) -> Optional[float]:
        """The fitted ``k`` (module doc); None before any horizon has ``min_samples``."""
        ks = [fit_variance_scale(list(s), 2, self.k_max) for s in self.samples.values() if len(s) >= self.min_samples]
        return max(ks) if ks else None

    def n_samples(self) -> int:
        return sum(len(s) for s in self.samples.values())


class NoiseFit:
    """The Navigator's use of the two estimates: floors at the start, the probes' scale while the GNSS is trusted.

    ``cfg`` a :class:`~navfuse.fusion.config.NoiseFitConfig`; ``noise`` the configured densities. The
    densities in use are ``scaled(with_floors(noise, sample densities), k)``; :attr:`figures` says what they are.
    """

    def __init__(self, cfg, noise: ImuNoise, max_samples: int = 4000):
        self.cfg, self.configured = cfg, noise
        self.base = noise
        self.k = 1.0
        self._buf: list = []
        self._max = max_samples
        self._probes = DeadReckoningProbes(tuple(cfg.horizons_s), cfg.every_s, cfg.min_samples,
                                           cfg.k_max)
        self._probe_params = None
        self._recent: deque = deque(maxlen=50)  # the newest IMU samples (accel, gyro)
        self._started = False
        self.figures: dict = {"variance_scale": 1.0}

    def add_sample(self, t: float, accel_mps2: np.ndarray, gyro_radps: np.ndarray) -> None:
        """A raw sample before the start (the newest ``max_samples`` are kept)."""
        if self.cfg.from_samples:
            self._buf.append((t, accel_mps2, gyro_radps))
            if len(self._buf) > 2 * self._max:
                del self._buf[:-self._max]

    def start(self, prop) -> Optional[str]:
        """The floors from the samples seen, into ``prop`` (a Propagator); the event's text if they raised any."""
        buf, self._buf = self._buf[-self._max:], []
        if not buf or self._started:  # a re-initialisation keeps what the log's IMU showed the first time
            self._apply(prop)
            return None
        self._started = True
        t = np.array([s[0] for s in buf])
        a_d, g_d = sample_densities(t, np.array([s[1] for s in buf]), np.array([s[2] for s in buf]))
        self.figures["imu_rate_hz"] = round(imu_rate_hz(t), 2)
        self.base = with_floors(self.configured, a_d, g_d)
        self.figures.update({"sample_accel_density_mps2_rthz": round(a_d, 6),
                             "sample_gyro_density_radps_rthz": round(g_d, 7)})
        self._apply(prop)
        if self.base == self.configured:
            return None
        return (f"IMU white noise from {len(buf)} samples: accel {a_d:.3g} m/s^2/rtHz, gyro {g_d:.3g} rad/s/rtHz "
                f"(configured {self.configured.accel_noise_mps2_rthz:.3g}, {self.configured.gyro_noise_radps_rthz:.3g})")

    def integrate(self, dt: float, accel_mps2: np.ndarray, gyro_radps: np.ndarray) -> None:
        self._recent.append((accel_mps2, gyro_radps))
        if dt > 0 and self._probes.running:
            self._probes.integrate(dt, accel_mps2, gyro_radps)

    @property
    def still(self) -> bool:
        """The newest samples are a vehicle at rest (:func:`navfuse.fusion.imu.static_window`)."""
        return len(self._recent) >= 5 and static_window(np.array([r[0] for r in self._recent]),
                                                        np.array([r[1] for r in self._recent]))

    def abandon(self) -> None:
        self._probes.abandon()

    def rollback(self, t_before: float) -> Optional[tuple]:
        """The dead reckoning from the newest probe started by ``t_before`` (:meth:`DeadReckoningProbes.rollback`)."""
        return self._probes.rollback(t_before, self.k)

    def after_fusion(self, t: float, p_enu: np.ndarray, sigma_h_m: float, trusted: bool, kf, prop) -> Optional[str]:
        """A GNSS fix fused at ``t``, keyframe ``kf`` now at it. With full ``trusted`` (weight 1, the monitor quiet):
        score the probes, start one, maybe apply a new scale (the event's text when one was applied); otherwise the
        running probes end unscored (they would measure the attack)."""
        if not trusted:
            self._probes.taint()
            return None
        if not self.cfg.probes:
            return None
        added = self._probes.score(t, p_enu, sigma_h_m)
        if self._probe_params is None:
            self._probe_params = preint_params(self.base, lat_deg=prop.lat_deg)
        if not self.still:  # at rest the dead reckoning is exact whatever the noise: no probe of flight
            self._probes.start(t, kf.state, kf.bias, kf.P, self._probe_params)
        k = self._probes.variance_scale() if added else None
        if k is None or max(k / self.k, self.k / k) < self.cfg.apply_ratio:
            return None
        self.k = k
        self._apply(prop)
        n = {f"{h:g}s": len(s) for h, s in sorted(self._probes.samples.items())}
        self.figures.update({"variance_scale": round(k, 3), "probe_samples": n, "at_t": round(t, 3)})
        pn = prop.noise
        return (f"IMU noise variance x{k:.3g} from dead-reckoning probes against the trusted GNSS ({n}): accel "
                f"{pn.accel_noise_mps2_rthz:.3g} m/s^2/rtHz, gyro {pn.gyro_noise_radps_rthz:.3g} rad/s/rtHz")

    def _apply(self, prop) -> None:
        prop.set_noise(scaled(self.base, self.k))
        n = prop.noise
        self.figures.update({"accel_noise_mps2_rthz": n.accel_noise_mps2_rthz, "gyro_noise_radps_rthz":
                             n.gyro_noise_radps_rthz, "accel_bias_rw_mps3_rthz": n.accel_bias_rw_mps3_rthz,
                             "gyro_bias_rw_radps2_rthz": n.gyro_bias_rw_radps2_rthz})
