"""Visual-hull check of a solved pose (``silmocap run --hull-check``).

The silhouettes of all cameras are carved into a voxel visual hull (the largest volume consistent
with every mask), and the solved skeleton is scored against it: the skeleton's axes (8 limb
segments and the torso lines) should lie inside the hull, and most of the hull should lie near
some axis. A frame whose two shares disagree with that is flagged for a person to look at; the
check is independent of the closed-form method (it uses the masks, not the centre lines), so it
catches limbs the labelling misplaced or missed.

Carving is vectorised numpy projection through :meth:`solver.camera.Camera.project` (lens
distortion included), coarse to fine: a coarse grid is carved conservatively (a voxel survives
when its bounding sphere touches the silhouette, via a distance transform), then each surviving
coarse voxel is split and its sub-voxels' centres carved exactly. Nearest-neighbour distances
use open3d's ``core.nns.NearestNeighborSearch``.
"""
from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from typing import Any, Sequence

import numpy as np

from solver.body import Body
from solver.camera import Camera, Rig
from solver.names import BONES, JOINT_INDEX

log = logging.getLogger(__name__)

_COARSE = 4
"""Coarse voxels are ``_COARSE`` fine voxels wide."""


# -- carving ----------------------------------------------------------------------------------------
def _focal(cam: Camera) -> float:
    return float(max(cam.matrix[0, 0], cam.matrix[1, 1]))


def _carve(centres: np.ndarray, masks: Sequence[np.ndarray | None], rig: Rig, *, radius_m: float,
           min_views: int, dist: Sequence[np.ndarray | None] | None = None) -> np.ndarray:
    """(N,) bool: the voxel survives in every camera that has a mask and sees it, seen by >= min_views.

    With ``radius_m > 0`` a voxel survives a camera when the silhouette comes within the projected
    radius of its centre (``dist``: per camera, distance in pixels to the nearest mask pixel), so a
    voxel that overlaps the hull is never carved away.
    """
    keep = np.ones(len(centres), bool)
    seen = np.zeros(len(centres), np.int32)
    for k, (cam, mask) in enumerate(zip(rig.cameras, masks)):
        if mask is None:
            continue
        H, W = mask.shape
        idx = np.flatnonzero(keep)
        if idx.size == 0:
            break
        px = cam.project(centres[idx])
        u = np.round(px[:, 0])
        v = np.round(px[:, 1])
        fin = np.isfinite(u) & np.isfinite(v)
        if radius_m > 0:
            depth = centres[idx] @ cam.R[2] + cam.translation[2]
            rpx = _focal(cam) * radius_m / np.maximum(depth, 1e-6) + 1.0
        inside = fin & (u >= 0) & (u <= W - 1) & (v >= 0) & (v <= H - 1)
        ui = np.where(inside, u, 0).astype(np.intp)
        vi = np.where(inside, v, 0).astype(np.intp)
        if radius_m > 0:
            ok = dist[k][vi, ui] <= rpx  # type: ignore[index]
        else:
            ok = mask[vi, ui]
        seen[idx] += inside
        keep[idx[inside & ~ok]] = False
    return keep & (seen >= min_views)


def _distance_to_mask(mask: np.ndarray) -> np.ndarray:
    """(H, W) float32: distance in pixels from each pixel to the nearest mask pixel (0 inside)."""
    import cv2

    if not mask.any():
        return np.full(mask.shape, np.inf, np.float32)
    return cv2.distanceTransform((~mask).astype(np.uint8), cv2.DIST_L2, 5)


def hull_bounds(masks: Sequence[np.ndarray | None], rig: Rig, *, margin: float = 0.5) -> np.ndarray | None:
    """(2, 3) world box, metres, that holds the silhouettes' common view; None if < 2 masks see something.

    The silhouettes' centroids are triangulated (the body's centre, roughly), and the box's half
    size is the largest silhouette extent back-projected at that depth, plus ``margin`` of it.
    """
    cams, cents, ext = [], [], []
    for cam, mask in zip(rig.cameras, masks):
        if mask is None or not mask.any():
            continue
        vs, us = np.nonzero(mask)
        cams.append(cam.name)
        cents.append([us.mean(), vs.mean()])
        ext.append((cam, max(us.max() - us.min(), vs.max() - vs.min()) + 1.0))
    if len(cams) < 2:
        return None
    sub = rig.subset(cams)
    centre, _, _ = sub.triangulate(np.array(cents, float))
    if not np.all(np.isfinite(centre)):
        return None
    half = 0.0
    for cam, e in ext:
        depth = float(cam.world_to_camera(centre)[2])
        if depth > 0:
            half = max(half, e * depth / _focal(cam) / 2.0)
    half *= 1.0 + margin
    return np.stack([centre - half, centre + half])


def bounds_from_joints(joints_m: np.ndarray, *, margin_m: float = 0.4) -> np.ndarray | None:
    """(2, 3) box around the determined joints (15, 3) plus ``margin_m``; None if none is determined."""
    ok = np.all(np.isfinite(joints_m), axis=-1)
    if not ok.any():
        return None
    j = joints_m[ok]
    return np.stack([j.min(0) - margin_m, j.max(0) + margin_m])


def carve_visual_hull(masks: Sequence[np.ndarray | None], rig: Rig, *, voxel_m: float = 0.02,
                      bounds_m: np.ndarray | None = None, min_views: int = 2) -> np.ndarray:
    """Voxel visual hull of one frame's silhouettes.

    Parameters
    ----------
    masks : sequence of (H, W) bool or None, one per camera of ``rig`` (its order)
        Silhouettes; None = no mask for that camera (it does not constrain the hull).
    rig : Rig
    voxel_m : float
        Voxel edge, metres.
    bounds_m : (2, 3) float64 or None
        World box (min, max corners), metres; default :func:`hull_bounds` (the silhouettes' common
        view). :func:`bounds_from_joints` gives a box around a solved pose.
    min_views : int
        A voxel must project inside at least this many images that have a mask.

    Returns
    -------
    (N, 3) float64
        Centres of the surviving voxels, world, metres (empty (0, 3) when nothing survives).
    """
    masks = [None if m is None else np.asarray(m, bool) for m in masks]
    if len(masks) != len(rig):
        raise ValueError(f"{len(masks)} masks for {len(rig)} cameras")
    for cam, m in zip(rig.cameras, masks):
        if m is not None and m.shape != (cam.size[1], cam.size[0]):
            raise ValueError(f"mask of {cam.name} has shape {m.shape}, its camera is {cam.size[0]}x{cam.size[1]}")
    if bounds_m is None:
        bounds_m = hull_bounds(masks, rig)
        if bounds_m is None:
            return np.zeros((0, 3))
    lo, hi = np.asarray(bounds_m, float)
    coarse = voxel_m * _COARSE
    n = np.maximum(np.ceil((hi - lo) / coarse).astype(int), 1)
    axes = [lo[i] + coarse * (np.arange(n[i]) + 0.5) for i in range(3)]
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    dist = [None if m is None else _distance_to_mask(m) for m in masks]
    keep = _carve(grid, masks, rig, radius_m=coarse * math.sqrt(3) / 2, min_views=min_views, dist=dist)
    coarse_centres = grid[keep]
    if coarse_centres.size == 0:
        return np.zeros((0, 3))
    off = voxel_m * (np.arange(_COARSE) - (_COARSE - 1) / 2)
    sub = np.stack(np.meshgrid(off, off, off, indexing="ij"), axis=-1).reshape(-1, 3)
    fine = (coarse_centres[:, None, :] + sub[None]).reshape(-1, 3)
    keep = _carve(fine, masks, rig, radius_m=0.0, min_views=min_views)
    return fine[keep]


# -- scoring ----------------------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class HullScore:
    """How well a solved skeleton fits the visual hull of its frame.

    Attributes
    ----------
    axis_inside : float
        Share of sample points along the skeleton's axes (:data:`solver.names.BONES`: 8 limb
        segments and the 6 torso lines) that lie inside the hull, in [0, 1]; NaN if no axis.
    hull_near : float
        Share of hull points within ``near_m`` of some axis, in [0, 1]; NaN for an empty hull.
    bone_inside : (14,) float64
        ``axis_inside`` per bone (:data:`solver.names.BONES` order); NaN for an undetermined bone.
    flagged : bool
        The pose and the silhouettes disagree (an axis leaves the hull, or much of the hull is far
        from every axis), or the check could not be made.
    reason : str
        Why it is flagged; "" when not.
    n_points : int
        Hull points.
    """

    axis_inside: float
    hull_near: float
    bone_inside: np.ndarray
    flagged: bool
    reason: str
    n_points: int

    def to_dict(self) -> dict[str, Any]:
        """The ``/hull/score`` message's figures (``frame`` is added by the writer); NaN -> None."""
        def num(v: float) -> float | None:
            return None if not math.isfinite(v) else round(float(v), 4)

        return {"axis_inside": num(self.axis_inside), "hull_near": num(self.hull_near), "flagged": bool(self.flagged),
                "reason": self.reason, "n_points": int(self.n_points)}


def _bone_samples(joints_m: np.ndarray, spacing_m: float) -> tuple[np.ndarray, np.ndarray]:
    """Points (S, 3) every ``spacing_m`` along each determined bone, and their bone index (S,)."""
    pts, ids = [], []
    for b, (a, c) in enumerate(BONES):
        p, q = joints_m[JOINT_INDEX[a]], joints_m[JOINT_INDEX[c]]
        if not (np.all(np.isfinite(p)) and np.all(np.isfinite(q))):
            continue
        n = max(2, int(math.ceil(np.linalg.norm(q - p) / spacing_m)) + 1)
        s = np.linspace(0.0, 1.0, n)[:, None]
        pts.append(p + s * (q - p))
        ids.append(np.full(n, b))
    if not pts:
        return np.zeros((0, 3)), np.zeros(0, int)
    return np.concatenate(pts), np.concatenate(ids)


def nearest_distance(points: np.ndarray, queries: np.ndarray) -> np.ndarray:
    """(Q,) distance, metres, from each query (Q, 3) to its nearest point of ``points`` (N, 3) (open3d)."""
    import open3d as o3d

    if len(points) == 0:
        return np.full(len(queries), np.inf)
    if len(queries) == 0:
        return np.zeros(0)
    nns = o3d.core.nns.NearestNeighborSearch(o3d.core.Tensor(np.ascontiguousarray(points, np.float64)))
    nns.knn_index()
    _, d2 = nns.knn_search(o3d.core.Tensor(np.ascontiguousarray(queries, np.float64)), 1)
    return np.sqrt(d2.numpy().reshape(-1))


def score_skeleton(hull_points: np.ndarray, joints_m: np.ndarray, body: Body, *, voxel_m: float = 0.02,
                   near_m: float | None = None, min_axis_inside: float = 0.85,
                   min_bone_inside: float = 0.6, min_hull_near: float = 0.6) -> HullScore:
    """Score one frame's skeleton against its visual hull.

    Parameters
    ----------
    hull_points : (N, 3) float64
        :func:`carve_visual_hull`'s voxel centres, metres.
    joints_m : (15, 3) float64
        The solved joints, NaN = undetermined.
    body : Body
        Sets the default ``near_m``: half the shoulder width (0.185 m for a typical adult), the
        farthest a torso surface point lies from the torso lines, with limbs much closer.
    voxel_m : float
        The hull's voxel edge; an axis point is inside when a voxel centre is within 0.9 voxel of it.
    min_axis_inside, min_bone_inside, min_hull_near : float
        The frame is flagged when the share of all axes inside, of any one bone's axis inside, or of
        the hull near the axes is below these.
    """
    near = float(body.shoulder_half if near_m is None else near_m)
    hull_points = np.asarray(hull_points, float).reshape(-1, 3)
    samples, ids = _bone_samples(np.asarray(joints_m, float), spacing_m=voxel_m)
    bone_inside = np.full(len(BONES), np.nan)
    if len(samples) == 0:
        return HullScore(math.nan, math.nan, bone_inside, True, "no determined bone to check", len(hull_points))
    if len(hull_points) == 0:
        return HullScore(0.0, math.nan, bone_inside, True, "empty hull: the silhouettes have no common volume",
                         0)
    inside = nearest_distance(hull_points, samples) <= 0.9 * voxel_m
    for b in np.unique(ids):
        bone_inside[b] = inside[ids == b].mean()
    axis_inside = float(inside.mean())
    # Distance of hull points to the axes, through dense axis samples (error <= spacing / 2).
    dense, _ = _bone_samples(np.asarray(joints_m, float), spacing_m=min(voxel_m, 0.01))
    hull_near = float((nearest_distance(dense, hull_points) <= near).mean())
    reasons = []
    if axis_inside < min_axis_inside:
        b = int(np.nanargmin(bone_inside))
        reasons.append(f"{100 * axis_inside:.0f}% of the skeleton's axes inside the hull "
                       f"(worst {BONES[b][0]}-{BONES[b][1]}: {100 * bone_inside[b]:.0f}%)")
    else:
        low = [b for b in range(len(BONES)) if bone_inside[b] < min_bone_inside]
        if low:
            reasons.append(", ".join(f"{BONES[b][0]}-{BONES[b][1]}" for b in low) + " outside the hull ("
                           + ", ".join(f"{100 * bone_inside[b]:.0f}%" for b in low) + " of the axis inside)")
    if hull_near < min_hull_near:
        missing = int(np.isnan(bone_inside).sum())
        why = f"{missing} of {len(BONES)} bones undetermined" if missing else "a limb missed or misplaced?"
        reasons.append(f"only {100 * hull_near:.0f}% of the hull within {near:.2f} m of the skeleton ({why})")
    return HullScore(axis_inside, hull_near, bone_inside, bool(reasons), "; ".join(reasons), len(hull_points))


def hull_point_cloud_message(points: np.ndarray, frame_id: str = "world", timestamp_ns: int = 0):
    """A ``foxglove.PointCloud`` of world points (N, 3), metres: packed float32 ``x, y, z``, stride 12."""
    from foxglove_schemas_protobuf.PackedElementField_pb2 import PackedElementField
    from foxglove_schemas_protobuf.PointCloud_pb2 import PointCloud

    pts = np.ascontiguousarray(np.asarray(points, np.float32).reshape(-1, 3))
    msg = PointCloud(frame_id=frame_id, point_stride=12, data=pts.tobytes(),
                     fields=[PackedElementField(name=n, offset=4 * i, type=PackedElementField.FLOAT32)
                             for i, n in enumerate("xyz")])
    sec, nsec = divmod(int(timestamp_ns), 1_000_000_000)
    msg.timestamp.seconds, msg.timestamp.nanos = sec, nsec
    msg.pose.orientation.w = 1.0
    return msg


def point_cloud_points(msg: Any) -> np.ndarray:
    """(N, 3) float64 points of a ``foxglove.PointCloud`` with float32 ``x, y, z`` fields."""
    offs = {f.name: f.offset for f in msg.fields}
    stride = int(msg.point_stride)
    raw = np.frombuffer(bytes(msg.data), np.uint8)
    n = raw.size // stride if stride else 0
    rows = raw[: n * stride].reshape(n, stride)
    cols = [rows[:, offs[a]:offs[a] + 4].copy().view(np.float32).reshape(-1) for a in "xyz"]
    return np.stack(cols, axis=-1).astype(float)


__all__ = ["carve_visual_hull", "hull_bounds", "bounds_from_joints", "HullScore", "score_skeleton",
           "nearest_distance", "hull_point_cloud_message", "point_cloud_points"]
