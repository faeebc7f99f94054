"""Camera rigs for rendered sessions: a ring or a scatter of 2-16 cameras that all see the subject.

Each camera's focal length is the largest (times a random 0.8-1.0) at which every given point of
the subject over the whole sequence projects inside the image with a margin, through its lens
distortion; so every camera sees the whole subject in every frame, and focal lengths vary with
the camera's distance. Lens distortion (k1, k2, small p1, p2) is kept monotonic over the image, so
each pixel has one ray (:meth:`solver.camera.Camera.undistort` converges everywhere).
"""
from __future__ import annotations

import numpy as np

from solver.camera import Camera, Rig, rodrigues_vector

from .synthetic import look_at

RIG_KINDS: tuple[str, ...] = ("ring", "scattered")


def _monotonic(dist: np.ndarray, rd_max: float) -> bool:
    """True if the radial distortion r -> r (1 + k1 r^2 + k2 r^4 + k3 r^6) is increasing (slope >= 0.3)
    until it reaches ``rd_max`` (the image corner's distorted normalised radius)."""
    k1, k2, _, _, k3 = dist
    r = np.linspace(0.0, 4.0 * rd_max + 0.1, 4000)
    r2 = r * r
    rd = r * (1 + k1 * r2 + k2 * r2 * r2 + k3 * r2 ** 3)
    slope = 1 + 3 * k1 * r2 + 5 * k2 * r2 * r2 + 7 * k3 * r2 ** 3
    reach = np.nonzero(rd >= rd_max)[0]
    return reach.size > 0 and bool(np.all(slope[: reach[0] + 1] >= 0.3))


def _fit_camera(name: str, center: np.ndarray, target: np.ndarray, points_m: np.ndarray, size: tuple[int, int],
                dist: np.ndarray, rng: np.random.Generator, margin: float) -> Camera:
    w, h = size
    R = look_at(center, target)
    pc = (points_m - center) @ R.T
    if np.any(pc[:, 2] < 0.3):
        raise ValueError(f"{name}: part of the subject is behind or too close to the camera")
    xy = pc[:, :2] / pc[:, 2:3]
    cx = w / 2.0 + rng.uniform(-0.015, 0.015) * w
    cy = h / 2.0 + rng.uniform(-0.015, 0.015) * h
    for _ in range(20):
        probe = Camera(name, (w, h), np.eye(3), dist, np.zeros(3), np.zeros(3))
        xd = probe.distort(xy)
        lim = []
        for k, (c, span) in enumerate(((cx, w), (cy, h))):
            pos, neg = xd[:, k] > 1e-9, xd[:, k] < -1e-9
            if np.any(pos):
                lim.append(np.min((span * (1 - margin) - c) / xd[pos, k]))
            if np.any(neg):
                lim.append(np.min((c - span * margin) / -xd[neg, k]))
        f = float(min(lim)) * rng.uniform(0.8, 1.0)
        rd_corner = np.hypot(max(cx, w - cx), max(cy, h - cy)) / f
        if _monotonic(dist, rd_corner):
            break
        dist = dist * 0.5  # too strong a lens for this field of view: halve it and refit
    K = np.array([[f, 0.0, cx], [0.0, f, cy], [0.0, 0.0, 1.0]])
    return Camera(name, (w, h), K, dist, rodrigues_vector(R), -R @ center)


def make_rig(rng: np.random.Generator, n_cameras: int, points_m: np.ndarray, *, kind: str = "ring",
             size: tuple[int, int] = (640, 480), distortion: bool = True, margin: float = 0.04) -> Rig:
    """A rig of ``n_cameras`` that all see ``points_m`` (N, 3) (the subject over the sequence).

    ``kind``: ``ring`` (evenly spaced azimuths, jittered, 2.5-4.5 m beyond the subject's path) or
    ``scattered`` (random azimuths at least 20 degrees apart where possible, 2-5 m beyond).
    Heights 0.8-3.0 m; each camera looks at the subject's middle with some jitter.
    """
    if kind not in RIG_KINDS:
        raise ValueError(f"unknown rig kind {kind!r}")
    points_m = np.asarray(points_m, float)
    lo, hi = points_m.min(axis=0), points_m.max(axis=0)
    centre = (lo + hi) / 2.0
    spread = float(np.max(np.linalg.norm(points_m[:, :2] - centre[:2], axis=1)))
    az0 = rng.uniform(0, 2 * np.pi)
    if kind == "ring":
        az = az0 + 2 * np.pi * np.arange(n_cameras) / n_cameras + rng.uniform(-0.3, 0.3, n_cameras) * np.pi / n_cameras
        dist_m = spread + rng.uniform(2.5, 4.5, n_cameras)
    else:
        az = np.array([az0])
        for _ in range(2000):
            if len(az) == n_cameras:
                break
            a = rng.uniform(0, 2 * np.pi)
            gap = np.abs((az - a + np.pi) % (2 * np.pi) - np.pi)
            if np.all(gap > np.radians(20)) or len(az) * 20 > 300:
                az = np.append(az, a)
        while len(az) < n_cameras:
            az = np.append(az, rng.uniform(0, 2 * np.pi))
        dist_m = spread + rng.uniform(2.0, 5.0, n_cameras)
    cams = []
    for i in range(n_cameras):
        c = np.array([centre[0] + dist_m[i] * np.cos(az[i]), centre[1] + dist_m[i] * np.sin(az[i]), rng.uniform(0.8, 3.0)])
        jitter = 0.1 if kind == "ring" else 0.25
        target = np.array([centre[0], centre[1], rng.uniform(0.8, 1.1)]) + np.append(rng.normal(0, jitter, 2), 0.0)
        d = np.zeros(5)
        if distortion:
            d = np.array([rng.uniform(-0.18, 0.05), rng.uniform(-0.02, 0.06), rng.uniform(-1e-3, 1e-3),
                          rng.uniform(-1e-3, 1e-3), 0.0])
        cams.append(_fit_camera(f"cam{i}", c, target, points_m, size, d, rng, margin))
    return Rig(tuple(cams))


__all__ = ["RIG_KINDS", "make_rig"]
