"""The magnetometer in the Navigator: the Earth's field at the flight, heading factors, and the gates.

Once the first fix gives the place (and a receiver time the date), the
declination is the World Magnetic Model's (:mod:`navfuse.fusion.magnetic`;
a log without a date takes the newest model at its epoch and says so). Each
sample, at most one every ``every_s``, becomes a heading: levelled with the
estimate's roll and pitch, turned by the declination, and fused as a
Huber-robust factor on the yaw (:func:`~navfuse.fusion.magnetic.yaw_factor`)
with ``sigma_deg``, after two gates:

* **the field's size**: the Earth's field does not change in flight; a
  motor's current or steel nearby changes what the sensor reads. A sample whose
  norm is off the median of the first ``reference_n`` by more than
  ``field_tolerance`` (relative) is disturbed and left out;
* **the innovation**: ``nu = wrap(yaw_mag - yaw_pred)``,
  ``S = P_yaw + sigma^2``, left out above chi-square(1) at ``alpha``. A bias
  that comes on slowly enough to pass both is held by the Huber kernel.

A heading that *steps* out of the gate from one sample to the next while the
last was fused is a disturbance switched on (a payload, a motor's current):
the estimator's yaw cannot jump. The step is measured, none fused, over the
next ``step_n`` headings as the innovations' change,
``mean(nu after) - mean(nu of the last step_n fused before)``: what the
magnetometer and the estimate already disagreed by is the estimate's error
and the sensor's own slow wander (several degrees over seconds on a real
multirotor), not the disturbance, and one sample on either side would add
its noise to every heading fused after. A measured step inside the gate was
a transient; otherwise it is held as an offset and the headings go on being
fused less it (their changes still hold the yaw, which in a hover nothing
else does). It is over when a heading fits better without the offset than
with it and passes the gate without it (``mag_offset`` events).

The hard-iron offset is fitted from the samples themselves, as the vehicle
turns (:mod:`navfuse.fusion.hard_iron`): once a fit sees all three axes and
finds a significant offset, every later sample is read less it, and the
field's undisturbed size becomes the fit's radius (``mag_hard_iron`` events:
the first verdict, and the offset when one is found). The headings fused
before were read with the offset, and so was the yaw they held: the caller
restarts the estimate from the attitude with the corrected heading
(``refit_yaw``, ``refit_attitude``), or the gate, sure of a wrong yaw, would
refuse the right headings.

Each judged sample's NIS goes to innovations.csv (source ``mag``); a run of
refusals is one event (``mag_rejected``) with its reason.
"""
from __future__ import annotations

import math
from collections import deque
from typing import Callable, Optional

import numpy as np

from navfuse.fusion.config import MagConfig
from navfuse.fusion.hard_iron import sphere_fit
from navfuse.fusion.magnetic import (DEFAULT_YEAR, decimal_year, earth_field, heading_rad, plausible_unix, yaw_factor,
                                     yaw_of, yaw_variance)
from navfuse.fusion.smoother import X
from navfuse.geo import R_enu_frd_from_euler, euler_from_R_enu_frd, wrap_pi
from navfuse.stats import chi2_threshold
from navfuse.types import GnssFix, MagSample, NavSolution


class MagAid:
    def __init__(self, cfg: MagConfig):
        self.cfg = cfg
        self.declination_rad: Optional[float] = None
        self._norms: list = []
        self.reference_norm: Optional[float] = None
        self._t_last = -math.inf
        self._gate = chi2_threshold(1, cfg.alpha)
        self._sigma = math.radians(cfg.sigma_deg)
        self.refusing: Optional[str] = None  # the reason of the run of refusals going on
        self.offset_rad: Optional[float] = None  # a disturbance's step, held while it lasts
        self._last_fused = False
        self._before: deque = deque(maxlen=cfg.step_n)  # the last fused innovations, with no offset held
        self._after: Optional[list] = None  # the innovations since a step, while it is measured
        self._t_step = math.nan
        self.counts = {"mag_fused": 0, "mag_disturbed": 0, "mag_rejected": 0}
        self.hard_iron_frd: Optional[np.ndarray] = None  # the offset found, subtracted from every later sample
        self.hard_iron_cov: Optional[np.ndarray] = None  # its covariance
        self._cal: deque = deque(maxlen=cfg.hard_iron_window)  # raw fields, one per every_s, for the fit
        self._cal_verdict = False  # the first verdict was said
        self._cal_n = 0  # samples collected in all
        self.event: Optional[tuple] = None  # the hard-iron fit's event of the last sample taken
        self.refit_yaw = False  # an offset was found after headings were fused without it (the caller clears it)
        self.refit_attitude: Optional[tuple] = None  # then, at the sample: (R_enu_frd with its heading, yaw sigma)

    def corrected(self, field_frd) -> np.ndarray:
        """A raw reading less the hard-iron offset found (as it is, before one is)."""
        f = np.asarray(field_frd, float)
        return f if self.hard_iron_frd is None else f - self.hard_iron_frd

    def calibrate(self, t: float, raw_frd: np.ndarray, pred: NavSolution) -> Optional[tuple]:
        """Keep a raw reading for the hard-iron fit (module doc), and fit when due; the event, if any.

        The reading's heading was just judged (fused or not: an offset puts some headings out of the gate)
        with no disturbance held or being measured (a step is not a turn; the field's size was in bounds).
        An offset found after headings were fused sets :attr:`refit_yaw` and :attr:`refit_attitude`
        (``pred``'s roll and pitch, the corrected heading)."""
        if not self.cfg.hard_iron or self.hard_iron_frd is not None:
            return None
        self._cal.append(np.asarray(raw_frd, float))
        self._cal_n += 1
        n = len(self._cal)
        if n < self.cfg.hard_iron_min_n or (self._cal_n - self.cfg.hard_iron_min_n) % self.cfg.hard_iron_every:
            return None
        fit = sphere_fit(np.array(self._cal), self.cfg.hard_iron_max_sigma, self.cfg.alpha)
        if fit is not None and fit.significant:
            self.hard_iron_frd, self.hard_iron_cov, self.reference_norm = fit.offset_frd, fit.cov, fit.radius
            # What was measured against the offset's headings (a step held, the innovations before) goes.
            self.offset_rad, self._after, self._before = None, None, deque(maxlen=self.cfg.step_n)
            self.refit_yaw = self.counts["mag_fused"] > 0
            roll, pitch, _ = euler_from_R_enu_frd(pred.R_enu_body)
            yaw_m = heading_rad(self.corrected(raw_frd), roll, pitch, self.declination_rad)
            self.refit_attitude = (R_enu_frd_from_euler(roll, pitch, yaw_m), self._sigma)
            sig = np.sqrt(np.diag(fit.cov))
            return ("mag_hard_iron", f"magnetometer hard-iron offset {np.round(fit.offset_frd, 4).tolist()} "
                                     f"(sigma {np.round(sig, 4).tolist()}, field {fit.radius:.4g}, residual "
                                     f"{fit.rms:.2g} against the norms' {fit.raw_spread:.2g}) from {fit.n} "
                                     f"samples: read less it from {t:.1f} s")
        if self._cal_verdict:
            return None
        self._cal_verdict = True
        why = "the fit failed" if fit is None else \
            (f"the turns so far show {fit.observable} of 3 axes" if fit.observable < 3 else
             f"none explains the field's size (residual {fit.rms:.2g} against the norms' {fit.raw_spread:.2g}: "
             f"the field's own calibration holds)")
        return ("mag_hard_iron", f"no magnetometer hard-iron offset from {n} samples: {why}; tried again every "
                                 f"{self.cfg.hard_iron_every} samples")

    def place(self, g: GnssFix) -> Optional[str]:
        """The declination at the first fix (its date from the receiver's time, or the log's own Unix stamps);
        the event's text."""
        if not self.cfg.enabled or self.declination_rad is not None:
            return None
        unix = g.gps_time_s if plausible_unix(g.gps_time_s) else (g.t if plausible_unix(g.t) else None)
        year = decimal_year(unix) if unix is not None else DEFAULT_YEAR
        d, i, f, model = earth_field(g.lat_deg, g.lon_deg, g.alt_m, year)
        self.declination_rad = d
        when = f"{year:.2f}" if unix is not None else f"{year:.2f} (the log gives no date)"
        return (f"magnetic declination {math.degrees(d):+.2f} deg, inclination {math.degrees(i):.1f} deg, "
                f"{f:.0f} nT ({model} at {g.lat_deg:.4f}, {g.lon_deg:.4f}, {when})")

    def observe_norm(self, m: MagSample) -> None:
        """The field's size: the median of the first ``reference_n`` samples is the undisturbed one."""
        if self.reference_norm is None:
            self._norms.append(float(np.linalg.norm(m.field_frd)))
            if len(self._norms) >= self.cfg.reference_n:
                self.reference_norm = float(np.median(self._norms))

    def disturbed(self, m: MagSample) -> bool:
        if self.reference_norm is None or not self.reference_norm > 0:
            return False
        return abs(float(np.linalg.norm(m.field_frd)) / self.reference_norm - 1.0) > self.cfg.field_tolerance

    def take(self, m: MagSample, pred: Optional[NavSolution]) -> tuple[Optional[Callable[[int], list]],
                                                                        Optional[tuple], Optional[tuple]]:
        """``(make_factors or None, innovation (t, source, NIS, dof, used) or None, (event kind, text) or
        None)``; the hard-iron fit's event, if it made one, is left in :attr:`event`."""
        self.event, self.refit_attitude = None, None
        if (pred is None or self.declination_rad is None or not self.cfg.enabled
                or m.t < self._t_last + self.cfg.every_s or not np.all(np.isfinite(m.field_frd))):
            self.observe_norm(m)
            return None, None, None
        self._t_last = m.t
        raw = np.asarray(m.field_frd, float)
        m = MagSample(m.t, self.corrected(raw), m.source)
        self.observe_norm(m)
        make, innovation, event = self.take_sample(m, pred)
        if innovation is not None and self.offset_rad is None and self._after is None:
            self.event = self.calibrate(m.t, raw, pred)
        return make, innovation, event

    def take_sample(self, m: MagSample, pred: NavSolution) -> tuple:
        """:meth:`take` of a sample due, its field corrected."""
        if self.disturbed(m):
            self.counts["mag_disturbed"] += 1
            self._last_fused = False
            return None, None, self._refuse(m.t, f"the field's size is off its undisturbed "
                                                 f"{self.reference_norm:.3g} by more than "
                                                 f"{self.cfg.field_tolerance:.0%}")
        roll, pitch, _ = euler_from_R_enu_frd(pred.R_enu_body)
        yaw_m = heading_rad(m.field_frd, roll, pitch, self.declination_rad)
        nu_raw = float(wrap_pi(yaw_m - yaw_of(pred.R_enu_body)))
        S = yaw_variance(pred.R_enu_body, pred.covariance[0:3, 0:3]) + self._sigma ** 2
        if self._after is not None:
            return None, (m.t, "mag", nu_raw * nu_raw / S, 1, False), self._measure_step(m.t, nu_raw, S)
        event = None
        if self.offset_rad is not None:
            nis_0, nis_off = nu_raw * nu_raw / S, float(wrap_pi(nu_raw - self.offset_rad)) ** 2 / S
            if nis_0 < nis_off and nis_0 <= self._gate:
                event = ("mag_offset", f"magnetometer heading back at {m.t:.1f} s (NIS {nis_0:.1f} without the "
                                       f"offset, {nis_off:.0f} with it): its {math.degrees(self.offset_rad):+.0f} "
                                       f"deg offset dropped")
                self.offset_rad = None
        nu = nu_raw if self.offset_rad is None else float(wrap_pi(nu_raw - self.offset_rad))
        nis = nu * nu / S
        used = nis <= self._gate
        innovation = (m.t, "mag", nis, 1, used)
        if not used:
            self.counts["mag_rejected"] += 1
            if self._last_fused and self.offset_rad is None and self._before:
                self._after, self._t_step, self._last_fused = [nu_raw], m.t, False
                return None, innovation, None
            self._last_fused = False
            return None, innovation, self._refuse(m.t, f"the heading is {math.degrees(nu):+.0f} deg off the "
                                                       f"estimate's (NIS {nis:.0f})")
        self.refusing, self._last_fused = None, True
        self.counts["mag_fused"] += 1
        if self.offset_rad is None:
            self._before.append(nu)
        yaw_fused = yaw_m if self.offset_rad is None else float(wrap_pi(yaw_m - self.offset_rad))
        return (lambda k: [yaw_factor(X(k), yaw_fused, self._sigma, self.cfg.huber_k)]), innovation, event

    def _measure_step(self, t: float, nu_raw: float, S: float) -> Optional[tuple]:
        """One more heading after a step, none fused; after ``step_n`` of them the step is
        ``mean(after) - mean(before)`` and held as the offset, or, back within the gate, it was a transient."""
        self.counts["mag_rejected"] += 1
        self._after.append(nu_raw)
        if len(self._after) < self.cfg.step_n:
            return None
        step = float(wrap_pi(_mean_angle(self._after) - _mean_angle(self._before)))
        nis = step * step / S
        self._after, self._before = None, deque(maxlen=self.cfg.step_n)
        if nis <= self._gate:
            return ("mag_offset", f"magnetometer heading off the estimate's from {self._t_step:.1f} s for "
                                  f"{self.cfg.step_n} headings but not stepped ({math.degrees(step):+.1f} deg): "
                                  f"a transient, fused again")
        self.offset_rad = step
        return ("mag_offset", f"magnetometer heading stepped {math.degrees(step):+.0f} deg at {self._t_step:.1f} s "
                              f"(measured over {self.cfg.step_n} headings, NIS {nis:.0f}): a disturbance, held as "
                              f"an offset while it lasts")

    def _refuse(self, t: float, why: str) -> Optional[tuple]:
        """The event of the first refusal of a run."""
        first = self.refusing is None
        self.refusing = why
        return ("mag_rejected", f"magnetometer left out from {t:.1f} s: {why}") if first else None


def _mean_angle(angles_rad) -> float:
    """The circular mean ``arg(mean(exp(i a)))``."""
    return float(np.angle(np.mean(np.exp(1j * np.asarray(angles_rad, float)))))
