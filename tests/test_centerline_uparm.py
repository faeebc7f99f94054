"""Round 8, upper arms: a short straight arm path entering the torso at the shoulder is the whole arm.

Synthetic silhouettes (tests/centerline_synth.py). Before round 8 every straight arm path shorter
than ``straight_min_fraction`` of the arm had its upper arm "hidden"; now it is kept (split by the
length ratio) when the path enters the torso where a shoulder is, and still dropped where it
enters lower down (a forearm sticking out of the trunk's outline).
"""
from __future__ import annotations

import numpy as np
import pytest

from centerline import CenterlineConfig, extract_view
from centerline.extract import _root_at_shoulder
from data_tools.kinematics import forward
from data_tools.synthetic import exact_observations
from solver.camera import Rig

from centerline_synth import render_mask
from test_centerline_extract import BODY, angle_deg, front_camera, pose, side_camera

OFF = CenterlineConfig(shoulder_root_fraction=0.0)  # the round 7 rule


def _view(cam, arms):
    p = pose(arms=arms)
    joints = forward(BODY, p)[0]
    mask = render_mask(cam, joints, BODY, chest_rot=p.chest_rot[0], waist_rot=p.waist_rot[0])
    truth = exact_observations(Rig((cam,)), joints[None]).segments_px[0, 0]
    return mask, truth


@pytest.mark.parametrize("arms", [(45.0, 60.0, 0.0, 60.0), (60.0, 80.0, 0.0, 90.0)])
def test_arm_bent_towards_the_camera_gives_its_upper_arm(arms):
    # Upper arms raised forwards and sideways, forearms bent towards the camera: each arm's path is
    # straight and short (the forearm foreshortened), and it enters the torso at the shoulder.
    cam = front_camera()
    mask, truth = _view(cam, arms)
    old = extract_view(mask, cam, BODY, config=OFF)
    assert sum(np.all(np.isfinite(c.segments_px[1])) for c in old.arms) == 0, [c.reasons for c in old.arms]
    vf = extract_view(mask, cam, BODY)
    found = [c for c in vf.arms if np.all(np.isfinite(c.segments_px[1]))]
    assert len(found) == 2, [c.reasons for c in vf.arms]
    for c in found:
        assert any("enters the torso at the shoulder" in r for r in c.reasons)
        # The upper arm's 2D axis within 3 degrees of the truth's (left's or right's).
        assert min(angle_deg(c.segments_px[1], truth[k]) for k in (1, 3)) < 3.0
        # An honest, lower confidence than the line fit's (the elbow is a length-ratio guess).
        assert 0.0 < c.segment_confidence[1] < c.segment_confidence[0]


@pytest.mark.parametrize("arms", [(0.0, 5.0, 0.0, 90.0), (20.0, 0.0, 0.0, 110.0)])
def test_forearm_out_of_the_trunk_keeps_its_upper_arm_hidden(arms):
    # Seen from the side, the upper arm hangs inside the trunk's outline and the forearm sticks out
    # forwards at the waist: the path enters the torso at the elbow, far below the shoulder.
    cam = side_camera()
    mask, _ = _view(cam, arms)
    vf = extract_view(mask, cam, BODY)
    assert vf.arms, vf.reasons
    for c in vf.arms:
        assert not np.all(np.isfinite(c.segments_px[1]))
        assert any("hidden" in r for r in c.reasons)


def test_root_at_shoulder_geometry():
    cfg = CenterlineConfig()
    scale = 200.0  # px / m
    neck, axis = np.array([300.0, 100.0]), np.array([0.0, -1.0])  # image up
    side = np.array([1.0, 0.0])
    half = 0.5 * float(BODY.shoulder_width) * scale
    up_arm = float(BODY.upper_arm.mean()) * scale
    assert _root_at_shoulder(neck + side * half, neck, axis, BODY, scale, cfg)
    assert _root_at_shoulder(neck - side * half - axis * 0.4 * up_arm, neck, axis, BODY, scale, cfg)
    # An elbow's height below the shoulder: not the shoulder.
    assert not _root_at_shoulder(neck + side * half - axis * up_arm, neck, axis, BODY, scale, cfg)
    # Far beside it (a hand's path entering a wide torso far out) or without a neck: no.
    assert not _root_at_shoulder(neck + side * (half + up_arm), neck, axis, BODY, scale, cfg)
    assert not _root_at_shoulder(neck + side * half, np.array([np.nan, np.nan]), axis, BODY, scale, cfg)
    assert not _root_at_shoulder(neck + side * half, neck, axis, BODY, scale, OFF)
