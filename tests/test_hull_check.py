"""Visual-hull carving and skeleton scoring on silhouettes of a known capsule body in random rigs."""
from __future__ import annotations

import numpy as np
import pytest

from data_tools.kinematics import forward, sample_poses
from data_tools.synthetic import DEFAULT_BODY, random_rig
from pipeline.hull import (bounds_from_joints, carve_visual_hull, hull_point_cloud_message, point_cloud_points,
                           score_skeleton)
from solver.names import BONES, JOINT_INDEX, JOINTS

RADIUS_M = {"arm": 0.045, "leg": 0.065, "torso": 0.11}


def _capsule_points(joints: np.ndarray, rng: np.random.Generator, n: int = 60_000) -> np.ndarray:
    """Points filling capsules around every bone (limbs thin, torso lines thick)."""
    out = []
    for a, b in BONES:
        p, q = joints[JOINT_INDEX[a]], joints[JOINT_INDEX[b]]
        kind = "arm" if ("wrist" in a + b or "elbow" in a + b) else ("leg" if ("ankle" in a + b or "knee" in a + b) else "torso")
        r = RADIUS_M[kind]
        m = n // len(BONES)
        s = rng.uniform(0, 1, (m, 1))
        d = rng.normal(size=(m, 3))
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        out.append(p + s * (q - p) + d * r * rng.uniform(0, 1, (m, 1)) ** (1 / 3))
    return np.concatenate(out)


def _masks(rig, points: np.ndarray) -> list[np.ndarray]:
    import cv2

    masks = []
    for cam in rig.cameras:
        W, H = cam.size
        px = np.round(cam.project(points)).astype(np.int64)
        ok = (px[:, 0] >= 0) & (px[:, 0] < W) & (px[:, 1] >= 0) & (px[:, 1] < H)
        m = np.zeros((H, W), np.uint8)
        m[px[ok, 1], px[ok, 0]] = 1
        m = cv2.morphologyEx(m, cv2.MORPH_CLOSE, np.ones((5, 5), np.uint8))
        masks.append(m > 0)
    return masks


@pytest.fixture(scope="module", params=[11, 12])
def scene(request):
    rng = np.random.default_rng(request.param)
    params, _ = sample_poses(DEFAULT_BODY, 1, rng)
    joints = forward(DEFAULT_BODY, params)[0]
    rig = random_rig(rng, 5)
    shape = _capsule_points(joints, rng)
    return joints, rig, shape, _masks(rig, shape), rng


def test_hull_contains_the_shape_and_is_tight(scene):
    joints, rig, shape, masks, rng = scene
    hull = carve_visual_hull(masks, rig, voxel_m=0.02)
    assert hull.shape[1] == 3 and len(hull) > 1000
    from pipeline.hull import nearest_distance

    probe = _capsule_points(joints, rng, 5000)
    d = nearest_distance(hull, probe)
    assert np.mean(d <= 0.02) > 0.98
    # A visual hull is larger than the shape, but not by far: the hull's points lie near the shape.
    far = nearest_distance(shape, hull)
    assert np.median(far) < 0.03
    # The same hull from a box given around the pose.
    hull2 = carve_visual_hull(masks, rig, voxel_m=0.02, bounds_m=bounds_from_joints(joints))
    assert abs(len(hull2) - len(hull)) / len(hull) < 0.15


def test_score_true_skeleton_high_displaced_low(scene):
    joints, rig, shape, masks, rng = scene
    hull = carve_visual_hull(masks, rig, voxel_m=0.02)
    good = score_skeleton(hull, joints, DEFAULT_BODY)
    assert good.axis_inside > 0.95 and good.hull_near > 0.9
    assert not good.flagged and good.reason == ""
    shifted = score_skeleton(hull, joints + np.array([0.35, 0.0, 0.0]), DEFAULT_BODY)
    assert shifted.flagged and shifted.axis_inside < 0.5
    # One forearm swung to where the body is not: of 26 directions from the elbow, the one whose
    # wrist lands farthest from the shape.
    from pipeline.hull import nearest_distance

    moved = joints.copy()
    w, e = JOINT_INDEX["left_wrist"], JOINT_INDEX["left_elbow"]
    dirs = np.array([(i, j, k) for i in (-1, 0, 1) for j in (-1, 0, 1) for k in (-1, 0, 1) if (i, j, k) != (0, 0, 0)], float)
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    ends = moved[e] + dirs * np.linalg.norm(moved[w] - moved[e])
    moved[w] = ends[np.argmax(nearest_distance(shape, ends))]
    bad = score_skeleton(hull, moved, DEFAULT_BODY)
    b = BONES.index(("left_wrist", "left_elbow"))
    assert bad.bone_inside[b] < 0.6 < good.bone_inside[b]
    assert bad.axis_inside < good.axis_inside
    assert bad.flagged and "left_wrist-left_elbow outside the hull" in bad.reason


def test_missing_masks_and_joints(scene):
    joints, rig, shape, masks, rng = scene
    partial = list(masks)
    partial[0] = None
    hull_all = carve_visual_hull(masks, rig)
    hull_part = carve_visual_hull(partial, rig)
    # One camera fewer carves less away.
    assert len(hull_part) >= len(hull_all)
    nan = np.full((len(JOINTS), 3), np.nan)
    s = score_skeleton(hull_all, nan, DEFAULT_BODY)
    assert s.flagged and "no determined bone" in s.reason
    empty = score_skeleton(np.zeros((0, 3)), joints, DEFAULT_BODY)
    assert empty.flagged and "empty hull" in empty.reason
    assert carve_visual_hull([None] * len(rig), rig).shape == (0, 3)
    d = empty.to_dict()
    assert d["hull_near"] is None and d["flagged"] is True


def test_point_cloud_message_round_trip():
    from foxglove_schemas_protobuf.PointCloud_pb2 import PointCloud

    pts = np.random.default_rng(0).normal(size=(50, 3))
    msg = hull_point_cloud_message(pts, timestamp_ns=1_500_000_000)
    back = PointCloud.FromString(msg.SerializeToString())
    assert back.frame_id == "world" and back.point_stride == 12
    assert back.timestamp.seconds == 1 and back.timestamp.nanos == 500_000_000
    assert [f.name for f in back.fields] == ["x", "y", "z"]
    np.testing.assert_allclose(point_cloud_points(back), pts, atol=1e-6)
