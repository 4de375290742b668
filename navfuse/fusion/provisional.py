"""The output before the smoother starts: the alignment's fit, published while it waits (flagged "aligning").

:class:`~navfuse.fusion.align.AlignmentWindow` leaves its best state so far
as ``provisional`` (from ``align.provisional_after_s`` of fixes on, once its
yaw is known to ``align.provisional_max_yaw_sigma_deg``). Its covariance is
the fit's attitude covariance about the ENU axes, ``P_enu``, plus the start
priors' roll, pitch and yaw sigmas for what the fit does not model (the IMU
biases), turned into the body frame the outputs use,
``P_body = R^T P_enu R``; position and velocity take the start priors'.
"""
from __future__ import annotations

import math

import numpy as np

from navfuse.fusion.align import InitialState
from navfuse.fusion.config import NavigatorConfig
from navfuse.geo import LocalFrame
from navfuse.types import NavSolution

START_ATT_SIGMA_RAD = np.array([0.02, 0.02, 0.01])  # roll, pitch, yaw floors of the start priors


def provisional_solution(st: InitialState, pos_sigma_m: float, c: NavigatorConfig, frame: LocalFrame,
                         gnss_state) -> NavSolution:
    """The NavSolution of a provisional state (module doc); ``pos_sigma_m``: the start priors' position sigma."""
    R = st.R_enu_body
    P_att_enu = st.alignment.att_cov_enu + np.diag(START_ATT_SIGMA_RAD ** 2)
    cov = np.zeros((9, 9))
    cov[:3, :3] = R.T @ P_att_enu @ R
    cov[3:6, 3:6] = np.eye(3) * pos_sigma_m ** 2
    cov[6:9, 6:9] = np.eye(3) * c.align.init_vel_sigma_mps ** 2
    return NavSolution(st.t, st.p_enu, st.v_enu, R, gnss_state, ("aligning",), frame.enu_to_lla(st.p_enu), cov)


class ProvisionalOutput:
    """The Navigator's provisional outputs (a mixin: it reads the Navigator's aligner, config and frame)."""

    def _provisional(self) -> list:
        """The aligner's provisional state as an output, if it left one; an event at the first of a window."""
        st = self._aligner.take_provisional() if self.mode == "aligning" else None
        if st is None:
            return []
        if not self._provisional_said:
            self._provisional_said = True
            self._event(st.t, "aligning", f"provisional output from the alignment's fit ({st.alignment.method}, "
                                          f"yaw sigma {math.degrees(st.alignment.yaw_sigma_rad):.1f} deg) until "
                                          f"the smoother starts")
        pos_sigma = max(st.alignment.residual_rms_m, self.cfg.align.init_pos_sigma_floor_m)
        return [provisional_solution(st, pos_sigma, self.cfg, self.frame, self.gnss_state)]
