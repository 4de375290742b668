"""One frame of the AR overlay: the scene projected with a camera pose, as primitives and as pixels.

``primitives(view, scene, progress, los, hud) -> dict`` computes what to draw
(JSON-ready: the browser renderer of the live feed draws the same dict);
``draw(image, prims)`` draws it with OpenCV.

Projection (OpenCV camera frame, x right, y down, z forward)::

    p_cam = R_enu_cam^T (p_enu - p_enu_cam),   (u, v) = (fx x / z + cx, fy y / z + cy)

A segment is clipped to the near plane ``z >= z_near_m`` *before* projection
(a point behind the camera would otherwise come back mirrored onto the image),
then to the image rectangle.

Occlusion: a point is hidden when the ray from the camera towards it meets the
terrain (the reference DEM's mesh, Open3D) more than ``tolerance_m`` before
it; targets are tested at ``target_height_m`` above their ground point (what
an observer would see of a person or a vehicle). Hidden parts of legs are
dashed; hidden targets are drawn anyway, dashed and marked.

Uncertainty: the camera position covariance ``S_p`` (and an attitude sigma
``s_att``) moves a target's pixel by ``S_uv = J R^T S_p R J^T + (f s_att)^2 I``
with ``J = [[fx / z, 0, -fx x / z^2], [0, fy / z, -fy y / z^2]]``; the ellipse is
its 95 % contour (``chi2_2 = 5.99``).

Off-screen targets (behind the camera or outside the image) get an arrow at
the image border in the direction ``atan2(y_cam, x_cam)``: the way to turn the
camera about its boresight to bring the target in.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Optional

import numpy as np

from navfuse.ar.scene import COLOURS, RouteProgress, Scene
from navfuse.stats import chi2_quantile

CHI2_2DOF_95 = chi2_quantile(2, 0.95)


@dataclass
class View:
    K: np.ndarray
    width: int
    height: int
    R_enu_cam: np.ndarray
    p_enu: np.ndarray
    cov_p_enu: Optional[np.ndarray] = None  # 3x3
    sigma_att_rad: float = 0.0
    z_near_m: float = 1.0

    def to_cam(self, p_enu: np.ndarray) -> np.ndarray:
        return (np.asarray(p_enu, float) - self.p_enu) @ self.R_enu_cam

    def project(self, p_cam: np.ndarray) -> np.ndarray:
        """Pixels of camera-frame points (only meaningful for z > 0)."""
        K = self.K
        z = p_cam[..., 2:3]
        return p_cam[..., :2] / z * [K[0, 0], K[1, 1]] + [K[0, 2], K[1, 2]]

    def inside(self, uv: np.ndarray, margin: float = 0.0) -> np.ndarray:
        return (uv[..., 0] >= -margin) & (uv[..., 0] <= self.width - 1 + margin) & \
            (uv[..., 1] >= -margin) & (uv[..., 1] <= self.height - 1 + margin)


def clip_near(a: np.ndarray, b: np.ndarray, z_near: float):
    """The part of segment ``a b`` (camera frame) with ``z >= z_near``, or None."""
    za, zb = a[2], b[2]
    if za < z_near and zb < z_near:
        return None
    if za >= z_near and zb >= z_near:
        return a, b
    s = (z_near - za) / (zb - za)
    c = a + s * (b - a)
    return (c, b) if za < z_near else (a, c)


def pixel_covariance(view: View, p_cam: np.ndarray) -> np.ndarray:
    """2x2 pixel covariance of a point from the camera's position covariance and attitude sigma."""
    x, y, z = p_cam
    fx, fy = view.K[0, 0], view.K[1, 1]
    J = np.array([[fx / z, 0.0, -fx * x / z ** 2], [0.0, fy / z, -fy * y / z ** 2]])
    S = np.zeros((2, 2))
    if view.cov_p_enu is not None:
        Rt = view.R_enu_cam.T
        S += J @ Rt @ view.cov_p_enu @ Rt.T @ J.T
    return S + np.eye(2) * (fx * view.sigma_att_rad) ** 2


def ellipse_of(S: np.ndarray, chi2: float = CHI2_2DOF_95) -> tuple[float, float, float]:
    """(semi-axis major, semi-axis minor, angle deg) of the ``chi2`` contour of a 2x2 covariance."""
    w, V = np.linalg.eigh(S)
    w = np.maximum(w, 0.0)
    return (math.sqrt(chi2 * w[1]), math.sqrt(chi2 * w[0]), math.degrees(math.atan2(V[1, 1], V[0, 1])))


class LineOfSight:
    """Visibility of points from a camera position against a terrain mesh (an Open3D ``RaycastingScene``)."""

    def __init__(self, o3d_scene, tolerance_m: float = 3.0):
        self.scene = o3d_scene
        self.tolerance_m = tolerance_m

    def visible(self, p_from: np.ndarray, pts: np.ndarray) -> np.ndarray:
        import open3d as o3d

        pts = np.asarray(pts, float).reshape(-1, 3)
        if len(pts) == 0:
            return np.zeros(0, bool)
        d = pts - p_from
        dist = np.linalg.norm(d, axis=1)
        rays = np.hstack([np.broadcast_to(p_from, pts.shape), d / np.maximum(dist, 1e-9)[:, None]]).astype(np.float32)
        t = self.scene.cast_rays(o3d.core.Tensor(rays))["t_hit"].numpy()
        return ~(t < dist - self.tolerance_m)


def _sample_legs(legs: np.ndarray, step_m: float, max_per_leg: int = 40):
    """Points along each leg: a list of (n_i, 3) arrays, ends included."""
    out = []
    for a, b in legs:
        n = int(np.clip(math.ceil(np.linalg.norm(b - a) / step_m), 1, max_per_leg))
        s = np.linspace(0.0, 1.0, n + 1)[:, None]
        out.append(a + s * (b - a))
    return out


def _r(x) -> list:
    return np.round(np.asarray(x, float), 1).tolist()


def primitives(view: View, scene: Scene, progress: Optional[RouteProgress], los: Optional[LineOfSight],
               hud: Optional[dict] = None, t: Optional[float] = None, leg_step_m: float = 50.0,
               target_height_m: float = 2.0, border_px: float = 28.0) -> dict:
    """What one frame shows, in pixels: legs, waypoints, targets (beacons), arrows, HUD."""
    import cv2

    W, H = view.width, view.height
    leg_states = progress.leg_states() if progress is not None else ["upcoming"] * len(scene.legs_enu)
    wp_states = progress.waypoint_states() if progress is not None else ["upcoming"] * len(scene.waypoints_enu)
    samples = _sample_legs(scene.legs_enu, leg_step_m)
    tgt_pts = np.array([b.ground_enu + [0.0, 0.0, target_height_m] for b in scene.beacons]).reshape(-1, 3)
    all_pts = np.concatenate(samples + [tgt_pts]) if samples else tgt_pts
    vis_all = los.visible(view.p_enu, all_pts) if los is not None else np.ones(len(all_pts), bool)
    out = {"t": t, "width": W, "height": H, "legs": [], "waypoints": [], "targets": [], "arrows": [],
           "hud": hud or {}}
    k = 0
    rect = (0, 0, W, H)
    for i, pts in enumerate(samples):
        vis = vis_all[k:k + len(pts)]
        k += len(pts)
        pc = view.to_cam(pts)
        segs = []
        for j in range(len(pts) - 1):
            c = clip_near(pc[j], pc[j + 1], view.z_near_m)
            if c is None:
                continue
            uv = view.project(np.stack(c))
            if not np.all(np.isfinite(uv)) or np.abs(uv).max() > 1e6:
                continue
            ok, p0, p1 = cv2.clipLine(rect, tuple(int(round(x)) for x in uv[0]), tuple(int(round(x)) for x in uv[1]))
            if ok and p0 != p1:  # a segment that only touches the border is not drawn
                segs.append({"a": list(p0), "b": list(p1), "hidden": bool(not (vis[j] and vis[j + 1]))})
        if segs:
            out["legs"].append({"index": i, "state": leg_states[i], "segments": segs})
    for i, w in enumerate(scene.waypoints_enu):
        pc = view.to_cam(w[None])[0]
        if pc[2] > view.z_near_m:
            uv = view.project(pc)
            if view.inside(uv):
                out["waypoints"].append({"index": i, "state": wp_states[i], "uv": _r(uv)})
    vis_t = vis_all[k:]
    f = view.K[0, 0]
    for b, visible in zip(scene.beacons, vis_t):
        g = b.ground_enu
        pc = view.to_cam(g[None])[0]
        if pc[2] > view.z_near_m and view.inside(view.project(pc)):
            top = g + [0.0, 0.0, scene.post_m]
            h = scene.cube_m / 2.0
            corners = np.array([[dx, dy, dz] for dz in (0.0, scene.cube_m) for dy in (-h, h) for dx in (-h, h)]) + top
            cc = view.to_cam(corners)
            tc = view.to_cam(top[None])[0]
            item = {"id": b.id, "label": b.label, "class": b.cls, "reported": b.reported, "hidden": not bool(visible),
                    "ground": _r(view.project(pc)), "depth_m": round(float(pc[2]), 1),
                    "sphere_px": round(float(f * scene.sphere_m / pc[2]), 1)}
            if tc[2] > view.z_near_m and np.all(cc[:, 2] > view.z_near_m):
                item["top"] = _r(view.project(tc))
                item["cube"] = _r(view.project(cc))
            a_, b_, ang = ellipse_of(pixel_covariance(view, pc))
            item["ellipse"] = {"axes": [round(a_, 1), round(b_, 1)], "angle_deg": round(ang, 1)}
            out["targets"].append(item)
        else:
            theta = math.atan2(pc[1], pc[0])  # image y down: the way to turn about the boresight
            cx, cy = view.K[0, 2], view.K[1, 2]
            dx, dy = math.cos(theta), math.sin(theta)
            # where the ray from the principal point leaves the image, inset by border_px
            s = min((W - 1 - border_px - cx) / dx if dx > 1e-9 else math.inf,
                    (border_px - cx) / dx if dx < -1e-9 else math.inf,
                    (H - 1 - border_px - cy) / dy if dy > 1e-9 else math.inf,
                    (border_px - cy) / dy if dy < -1e-9 else math.inf)
            tip = (cx + s * dx, cy + s * dy)
            out["arrows"].append({"id": b.id, "label": b.label, "reported": b.reported, "tip": _r(tip),
                                  "angle_deg": round(math.degrees(theta), 2), "behind": bool(pc[2] <= 0)})
    return out


def _dashed(img, p0, p1, colour, thickness: int = 2, dash: int = 8) -> None:
    import cv2

    p0, p1 = np.asarray(p0, float), np.asarray(p1, float)
    n = max(int(np.linalg.norm(p1 - p0) / dash), 1)
    for i in range(0, n, 2):
        a = p0 + (p1 - p0) * (i / n)
        b = p0 + (p1 - p0) * (min(i + 1, n) / n)
        cv2.line(img, tuple(int(x) for x in a), tuple(int(x) for x in b), colour, thickness, cv2.LINE_AA)


CUBE_EDGES = [(0, 1), (1, 3), (3, 2), (2, 0), (4, 5), (5, 7), (7, 6), (6, 4), (0, 4), (1, 5), (2, 6), (3, 7)]


def draw(img: np.ndarray, prims: dict, alpha: float = 0.35) -> np.ndarray:
    """The frame (BGR uint8) with the primitives drawn on it (a new array)."""
    import cv2

    out = img.copy()
    layer = img.copy()
    for leg in prims["legs"]:
        col = COLOURS[leg["state"]]
        for s in leg["segments"]:
            (_dashed if s["hidden"] else _line)(out, s["a"], s["b"], col)
    for w in prims["waypoints"]:
        cv2.circle(out, tuple(int(x) for x in w["uv"]), 6, COLOURS[w["state"]], 2, cv2.LINE_AA)
    for t in prims["targets"]:
        col = COLOURS["reported" if t["reported"] else "unreported"]
        lab = COLOURS["reported_label" if t["reported"] else "unreported_label"]
        g = tuple(int(x) for x in t["ground"])
        r = int(max(3, min(t["sphere_px"], 400)))
        cv2.circle(layer, g, r, col, -1, cv2.LINE_AA)
        if "top" in t:
            (_dashed if t["hidden"] else _line)(out, t["ground"], t["top"], col)
            c = t["cube"]
            for i, j in CUBE_EDGES:
                (_dashed if t["hidden"] else _line)(out, c[i], c[j], col, 1)
            at = (int(t["top"][0]) - 4 * len(t["label"]), int(min(p[1] for p in c)) - 8)
        else:
            at = (g[0] + 8, g[1] - 8)
        text = t["label"] + (" (hidden)" if t["hidden"] else "")
        cv2.putText(out, text, at, cv2.FONT_HERSHEY_SIMPLEX, 0.5, (0, 0, 0), 3, cv2.LINE_AA)
        cv2.putText(out, text, at, cv2.FONT_HERSHEY_SIMPLEX, 0.5, lab, 1, cv2.LINE_AA)
        e = t["ellipse"]
        if e["axes"][0] >= 1.0:
            cv2.ellipse(out, g, (int(e["axes"][0]), int(max(e["axes"][1], 1))), e["angle_deg"], 0, 360,
                        (255, 255, 255), 1, cv2.LINE_AA)
    out = cv2.addWeighted(layer, alpha, out, 1.0 - alpha, 0.0) if prims["targets"] else out
    for a in prims["arrows"]:
        col = COLOURS["reported" if a["reported"] else "unreported"]
        th = math.radians(a["angle_deg"])
        tip = np.array(a["tip"])
        tail = tip - 22 * np.array([math.cos(th), math.sin(th)])
        cv2.arrowedLine(out, tuple(int(x) for x in tail), tuple(int(x) for x in tip), col, 3, cv2.LINE_AA,
                        tipLength=0.45)
        cv2.putText(out, a["label"], (int(tail[0]) - 10, int(tail[1]) - 6), cv2.FONT_HERSHEY_SIMPLEX, 0.4,
                    (255, 255, 255), 1, cv2.LINE_AA)
    hud = prims.get("hud") or {}
    lines = [f"{k}: {v}" for k, v in hud.items()]
    if lines:
        cv2.rectangle(out, (4, 4), (250, 10 + 18 * len(lines)), (0, 0, 0), -1)
        for i, s in enumerate(lines):
            cv2.putText(out, s, (10, 20 + 18 * i), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (255, 255, 255), 1, cv2.LINE_AA)
    return out


def _line(img, p0, p1, colour, thickness: int = 2) -> None:
    import cv2

    cv2.line(img, tuple(int(x) for x in p0), tuple(int(x) for x in p1), colour, thickness, cv2.LINE_AA)
