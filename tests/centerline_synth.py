"""Synthetic silhouettes for the centre-line tests: a body of tapered capsules drawn with OpenCV.

Not part of the library (tests and the benchmark's fallback only). Each limb segment is the convex
hull of two circles whose pixel radii come from the depth of its joints; the torso is the hull of
circles at the shoulders, navel and hips; a neck capsule and a round head sit on top; hands extend
the lower arms by ``body.hand``; optional feet point forward from the ankles.
"""
from __future__ import annotations

import cv2
import numpy as np

from solver.body import Body
from solver.camera import Camera, Rig
from solver.names import JOINT_INDEX as J

# Radii (metres) at the (distal, proximal) ends of each segment, in SEGMENTS order.
RADII = {  # close to data_tools.bodies' reference look (girth 1)
    "lower_arm": (0.027, 0.040), "upper_arm": (0.040, 0.055),
    "lower_leg": (0.034, 0.053), "upper_leg": (0.055, 0.090),
}


def _circle_pts(c: np.ndarray, r: float, n: int = 24) -> np.ndarray:
    t = np.linspace(0, 2 * np.pi, n, endpoint=False)
    return c + r * np.stack([np.cos(t), np.sin(t)], -1)


def _hull(img: np.ndarray, cam: Camera, centres_m: list[np.ndarray], radii_m: list[float]) -> None:
    pts = []
    for c, r in zip(centres_m, radii_m):
        px = cam.project(c)
        depth = float(cam.world_to_camera(c)[2])
        if not np.all(np.isfinite(px)) or depth <= 0:
            return
        pts.append(_circle_pts(px, r * cam.matrix[0, 0] / depth))
    hull = cv2.convexHull(np.round(np.concatenate(pts) * 16).astype(np.int32))
    cv2.fillConvexPoly(img, hull, 255, lineType=cv2.LINE_8, shift=4)


def render_mask(cam: Camera, joints_m: np.ndarray, body: Body, *, chest_rot: np.ndarray | None = None,
                waist_rot: np.ndarray | None = None, feet: bool = True, girth: float = 1.0) -> np.ndarray:
    """The (H, W) bool silhouette of one pose ``joints_m`` (15, 3) in camera ``cam``.

    ``chest_rot`` (3, 3) gives the chest frame (for the head direction and the feet's forward);
    without it the head sits straight above the neck.
    """
    w, h = cam.size
    img = np.zeros((h, w), np.uint8)
    j = joints_m
    for side in ("left", "right"):
        for kind, (a, b) in (("lower_arm", ("wrist", "elbow")), ("upper_arm", ("elbow", "shoulder")),
                             ("lower_leg", ("ankle", "knee")), ("upper_leg", ("knee", "hip"))):
            r0, r1 = (girth * r for r in RADII[kind])
            _hull(img, cam, [j[J[f"{side}_{a}"]], j[J[f"{side}_{b}"]]], [r0, r1])
        wrist, elbow = j[J[f"{side}_wrist"]], j[J[f"{side}_elbow"]]
        d = wrist - elbow
        d /= np.linalg.norm(d)
        _hull(img, cam, [wrist, wrist + d * float(body.hand[0]) * 0.8], [0.035, 0.03])
        if feet:
            # A foot at a right angle to the shank, toes forward (as data_tools.figure).
            ankle, knee = j[J[f"{side}_ankle"]], j[J[f"{side}_knee"]]
            z = (knee - ankle) / np.linalg.norm(knee - ankle)
            fwd = (waist_rot[:, 1] if waist_rot is not None else np.array([0.0, 1.0, 0.0])).copy()
            fwd = fwd - (fwd @ z) * z
            fwd /= np.linalg.norm(fwd)
            fl = 0.255
            base = ankle - 0.035 * z
            _hull(img, cam, [base - 0.23 * fl * fwd, base + 0.77 * fl * fwd], [0.045, 0.035])
    up = chest_rot[:, 2] if chest_rot is not None else np.array([0.0, 0.0, 1.0])
    neck, navel, pelvis = j[J["neck"]], j[J["navel"]], j[J["pelvis"]]
    _hull(img, cam, [j[J["left_shoulder"]], j[J["right_shoulder"]], navel, neck - 0.04 * up],
          [0.07 * girth, 0.07 * girth, 0.12 * girth, 0.08 * girth])
    _hull(img, cam, [j[J["left_hip"]], j[J["right_hip"]], navel, pelvis], [0.09 * girth, 0.09 * girth, 0.12 * girth, 0.1 * girth])
    head = neck + 0.20 * up
    _hull(img, cam, [neck, head], [0.05, 0.05])
    _hull(img, cam, [head], [0.09])
    return img > 0


def render_rig(rig: Rig, joints_m: np.ndarray, body: Body, **kw: object) -> list[np.ndarray]:
    """One silhouette per camera of ``rig`` (keywords of :func:`render_mask`)."""
    return [render_mask(c, joints_m, body, **kw) for c in rig.cameras]  # type: ignore[arg-type]


__all__ = ["render_mask", "render_rig", "RADII"]
