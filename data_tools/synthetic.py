"""Synthetic rigs and exact observations, for tests and benchmarks (no images).

Exact observations are the projections of the true joints: each segment's two 2D points are its
distal and proximal joints' pixels, so the back-projected planes contain the true axes exactly
(lens distortion included, as the solver undistorts the points).
"""
from __future__ import annotations

import numpy as np

from solver.body import Body
from solver.camera import Camera, Rig, rodrigues_vector
from solver.names import JOINT_INDEX, POINTS, SEGMENT_JOINT_INDEX
from solver.observations import Observations

DEFAULT_BODY = Body(upper_arm=0.30, lower_arm=0.25, upper_leg=0.44, lower_leg=0.42, chest_height=0.33,
                    waist_height=0.20, shoulder_width=0.37, hip_width=0.19, hand=0.09)


def look_at(center_m: np.ndarray, target_m: np.ndarray, up: np.ndarray = np.array([0.0, 0.0, 1.0])) -> np.ndarray:
    """World -> camera rotation (3, 3) of a camera at ``center_m`` looking at ``target_m`` (OpenCV axes)."""
    z = np.asarray(target_m, float) - np.asarray(center_m, float)
    z /= np.linalg.norm(z)
    x = np.cross(z, up)
    if np.linalg.norm(x) < 1e-9:
        x = np.cross(z, np.array([0.0, 1.0, 0.0]))
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    return np.stack([x, y, z])


def make_camera(name: str, center_m: np.ndarray, target_m: np.ndarray, *, size: tuple[int, int] = (640, 480),
                focal_px: float = 600.0, distortion: np.ndarray | None = None) -> Camera:
    """A camera at ``center_m`` looking at ``target_m``, principal point at the image centre."""
    R = look_at(center_m, target_m)
    w, h = size
    K = np.array([[focal_px, 0.0, w / 2.0], [0.0, focal_px, h / 2.0], [0.0, 0.0, 1.0]])
    dist = np.zeros(5) if distortion is None else np.asarray(distortion, float)
    return Camera(name, (w, h), K, dist, rodrigues_vector(R), -R @ np.asarray(center_m, float))


def random_rig(rng: np.random.Generator, n_cameras: int = 5, *, radius_m: tuple[float, float] = (3.0, 5.0),
               height_m: tuple[float, float] = (0.8, 3.0), size: tuple[int, int] = (640, 480),
               distortion: bool = True, target_m: np.ndarray = np.array([0.0, 0.0, 1.0])) -> Rig:
    """A ring of cameras around ``target_m`` with jittered azimuths, heights, focal lengths and lenses.

    Focal lengths are chosen so a 2 m subject at the ring's distance fills 50-80 % of the image height.
    """
    az0 = rng.uniform(0, 2 * np.pi)
    cams = []
    for i in range(n_cameras):
        az = az0 + 2 * np.pi * i / n_cameras + rng.uniform(-0.3, 0.3) * np.pi / n_cameras
        r = rng.uniform(*radius_m)
        c = np.array([target_m[0] + r * np.cos(az), target_m[1] + r * np.sin(az), rng.uniform(*height_m)])
        dist_to = np.linalg.norm(c - target_m)
        fill = rng.uniform(0.5, 0.8)
        f = fill * size[1] * dist_to / 2.2
        d = None
        if distortion:
            d = np.array([rng.uniform(-0.25, 0.05), rng.uniform(-0.02, 0.08), rng.uniform(-1e-3, 1e-3),
                          rng.uniform(-1e-3, 1e-3), 0.0])
        target = target_m + rng.normal(0, 0.05, 3)
        cams.append(make_camera(f"cam{i}", c, target, size=size, focal_px=f, distortion=d))
    return Rig(tuple(cams))


def exact_observations(rig: Rig, joints_m: np.ndarray, frames: np.ndarray | None = None, *,
                       clip_to_image: bool = False) -> Observations:
    """Exact observations (F, C, ...) of joints (F, 15, 3) in every camera of ``rig``.

    With ``clip_to_image`` a point outside its image (or behind the camera) is missing, and so
    is a segment with either end outside.
    """
    joints_m = np.asarray(joints_m, float)
    F = joints_m.shape[0]
    px = np.moveaxis(rig.project(joints_m), 0, 1)  # (F, C, 15, 2)
    if clip_to_image:
        size = np.array([c.size for c in rig.cameras], float)[None, :, None, :]
        inside = np.all((px >= 0) & (px <= size - 1), axis=-1)
        px = np.where(inside[..., None], px, np.nan)
    seg_idx = np.array(SEGMENT_JOINT_INDEX)
    segments = px[:, :, seg_idx]  # (F, C, 8, 2, 2)
    points = px[:, :, [JOINT_INDEX[p] for p in POINTS]]
    if frames is None:
        frames = np.arange(F)
    return Observations(rig.names, frames, segments, points)


def add_noise(obs: Observations, rng: np.random.Generator, sigma_px: float, *, navel_sigma_px: float = 10.0) -> Observations:
    """Gaussian pixel noise on every segment end and point; ``navel_sigma_px`` on the navel guess."""
    seg = obs.segments_px + rng.normal(0.0, sigma_px, obs.segments_px.shape)
    sig = np.full(len(POINTS), sigma_px)
    sig[POINTS.index("navel")] = navel_sigma_px
    pts = obs.points_px + rng.normal(0.0, 1.0, obs.points_px.shape) * sig[:, None]
    return Observations(obs.cameras, obs.frames, seg, pts, obs.segment_confidence, obs.point_confidence)


__all__ = ["DEFAULT_BODY", "look_at", "make_camera", "random_rig", "exact_observations", "add_noise"]
