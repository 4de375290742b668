"""The attitude's own sources in the Navigator: the autopilot's attitude and the magnetometer (a mixin).

Both are fused on the keyframe at their time, between the newest keyframe and
the newest IMU sample only (no extrapolation): the autopilot's attitude where
the IMU is too slow (:mod:`navfuse.fusion.attitude_aid`), else the magnetometer's
heading (:mod:`navfuse.fusion.mag_aid`: the autopilot's yaw has its magnetometer
in it already, and the two disagree where the autopilot corrected its compass
for the motors' current), and before the start the
magnetometer gives the alignment its yaw (:class:`navfuse.fusion.align.AlignmentWindow`).
"""
from __future__ import annotations

from navfuse.types import AttitudeRef, GnssFix, MagSample


class AttitudeSources:
    """The Navigator's attitude references (uses its graph, its prediction and its events)."""

    def _between_keyframe_and_imu(self, t: float) -> bool:
        return self.mode == "running" and self._last_imu is not None and self._graph.kf.t <= t <= self._last_imu[0]

    def _on_attitude(self, m: AttitudeRef) -> None:
        if self._between_keyframe_and_imu(m.t):
            make = self._aid.take(m)
            if make is not None:
                self._measurement_at(m.t, make)

    def _on_mag(self, m: MagSample) -> None:
        if self.mode != "running":
            self._aligner.add_mag(m.t, self._mag.corrected(m.field_frd))
            self._mag.observe_norm(m)
            return
        if not self._between_keyframe_and_imu(m.t) or self._aid.on:
            return  # aided by the autopilot's attitude, whose yaw has the magnetometer in it already
        make, innovation, event = self._mag.take(m, self._estimate(m.t))
        for e in (self._mag.event, event):
            if e:
                self._event(m.t, *e)
        if self._mag.refit_yaw and self._mag.refit_attitude is not None:
            self._mag.refit_yaw = False
            self._graph.restart(m.t, "the magnetometer's hard-iron offset found: the yaw its headings held is in "
                                     "doubt; restarting at the corrected heading", keep_attitude_bias=True,
                                attitude=self._mag.refit_attitude)
            return  # the heading is the restart's yaw: not fused twice
        if innovation is not None:
            self.innovations.append(innovation)
        if make is not None:
            self._measurement_at(m.t, make)

    def _place_mag(self, g: GnssFix) -> None:
        """The Earth's field at the first fix: the declination for the headings and the alignment."""
        text = self._mag.place(g)
        if text:
            self._event(g.t, "magnetic_field", text)
        self._aligner.declination_rad = self._mag.declination_rad
