"""What the AR stage draws: the route and the targets in the world's ENU frame, and the route's progress.

Route: the waypoints of a route (a log's MISSION_ITEM_INT, a QGC ``.plan``, a
WPL or JSON file; :mod:`navfuse.io.route`) as ENU points at their flight
height (terrain-relative heights resolved on the reference DEM, relative ones
against home), and the legs between consecutive waypoints. States, as the seed
thesis's tool draws them: the current leg and the next waypoint ``current``
(green), the legs and waypoints already flown ``visited`` (grey), the rest
``upcoming`` (a third colour).

Targets: GeoJSON points with id, label, class and state. A target is drawn as a
beacon: a post of ``post_m`` from the ground point, a cube of ``cube_m`` on
top with the label above it, and a semi-transparent sphere of ``sphere_m``
at the ground point. Colours: reported to the ground station, red with a
yellow label; not reported, blue with a red label.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Optional

import numpy as np

# BGR, as OpenCV draws
COLOURS = {
    "current": (60, 200, 60), "visited": (150, 150, 150), "upcoming": (0, 190, 255),
    "reported": (40, 40, 220), "reported_label": (0, 230, 255),
    "unreported": (220, 90, 30), "unreported_label": (40, 40, 230),
}


@dataclass
class Beacon:
    id: str
    label: str
    cls: str
    reported: bool
    ground_enu: np.ndarray


@dataclass
class Scene:
    waypoints_enu: np.ndarray  # (M, 3)
    beacons: list = field(default_factory=list)
    post_m: float = 40.0
    cube_m: float = 12.0
    sphere_m: float = 25.0
    acceptance_m: float = 60.0  # a waypoint is reached within this horizontal distance

    @property
    def legs_enu(self) -> np.ndarray:
        """(M-1, 2, 3): each leg's start and end."""
        w = self.waypoints_enu
        return np.stack([w[:-1], w[1:]], axis=1) if len(w) > 1 else np.zeros((0, 2, 3))


def scene_from_files(world, route=None, targets=None) -> Scene:
    """The scene of ``world`` from a :class:`Route` and a list of :class:`Target` (either may be None)."""
    frame = world.frame
    wps = []
    if route is not None:
        base = route.home.alt_m if route.home is not None else 0.0
        for w in route.waypoints:
            p = frame.lla_to_enu(w.lat_deg, w.lon_deg, 0.0)
            if w.frame == "terrain":
                up = float(world.height_reference(p[0], p[1])) + w.alt_m
            else:
                up = frame.lla_to_enu(w.lat_deg, w.lon_deg, w.alt_m + (base if w.frame == "relative" else 0.0))[2]
            wps.append([p[0], p[1], up])
    beacons = []
    for t in targets or []:
        p = frame.lla_to_enu(t.lat_deg, t.lon_deg, 0.0)
        # The ground point is on the reference terrain: a target's own altitude is often the DEM's anyway.
        p[2] = float(world.height_reference(p[0], p[1]))
        beacons.append(Beacon(t.id, t.label or t.id, t.cls, t.reported, p))
    return Scene(np.array(wps, float).reshape(-1, 3), beacons)


class RouteProgress:
    """Which leg is being flown: the next waypoint advances when the vehicle comes within ``acceptance_m``.

    It also advances when the vehicle is past the next waypoint along the leg
    (a missed acceptance circle), so a loop is followed round after round.
    """

    def __init__(self, scene: Scene, start_leg: Optional[int] = None):
        self.scene = scene
        self.leg = start_leg  # index of the current leg (its end is the next waypoint)

    def update(self, p_enu: np.ndarray) -> int:
        legs = self.scene.legs_enu
        if len(legs) == 0:
            return -1
        if self.leg is None:
            self.leg = int(np.argmin([_distance_to_segment(p_enu[:2], a[:2], b[:2]) for a, b in legs]))
        for _ in range(len(legs)):
            a, b = legs[self.leg]
            ab = b[:2] - a[:2]
            along = float(np.dot(p_enu[:2] - a[:2], ab) / max(np.dot(ab, ab), 1e-9))
            if np.linalg.norm(p_enu[:2] - b[:2]) < self.scene.acceptance_m or along > 1.0:
                if self.leg + 1 >= len(legs):
                    break
                self.leg += 1
            else:
                break
        return self.leg

    def leg_states(self) -> list[str]:
        n = len(self.scene.legs_enu)
        cur = -1 if self.leg is None else self.leg
        return ["visited" if i < cur else "current" if i == cur else "upcoming" for i in range(n)]

    def waypoint_states(self) -> list[str]:
        n = len(self.scene.waypoints_enu)
        nxt = -1 if self.leg is None else self.leg + 1
        return ["visited" if i < nxt else "current" if i == nxt else "upcoming" for i in range(n)]


def _distance_to_segment(p, a, b) -> float:
    ab = b - a
    s = float(np.clip(np.dot(p - a, ab) / max(np.dot(ab, ab), 1e-9), 0.0, 1.0))
    return float(np.linalg.norm(p - (a + s * ab)))
