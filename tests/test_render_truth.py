"""The rendered sessions' truth follows the paper's body model exactly (no images rendered here)."""
from __future__ import annotations

import numpy as np
import pytest

from data_tools.scenarios import SCENARIOS
from data_tools.session_render import RenderOptions, plan_session
from solver.names import JOINT_INDEX as J
from solver.names import SEGMENT_JOINT_INDEX

FPS = 30.0


@pytest.fixture(scope="module", params=SCENARIOS)
def plan(request):
    return plan_session(RenderOptions(scenario=request.param, n_frames=75, n_cameras=5, size=(160, 120),
                                      seed=11, fps=FPS), with_room=False)


def test_limb_lengths_and_torso_geometry(plan):
    j, b, p = plan.joints_m, plan.body, plan.motion.params
    seg = np.linalg.norm(np.diff(j[:, np.array(SEGMENT_JOINT_INDEX)], axis=2)[:, :, 0], axis=-1)
    np.testing.assert_allclose(seg, np.broadcast_to(b.segment_lengths(), seg.shape), atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(j[:, J["neck"]] - j[:, J["navel"]], axis=-1), b.h1, atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(j[:, J["pelvis"]] - j[:, J["navel"]], axis=-1), b.h2, atol=1e-12)
    n1, n2 = p.chest_rot[:, :, 0], p.waist_rot[:, :, 0]
    np.testing.assert_allclose(j[:, J["left_shoulder"]], j[:, J["neck"]] + b.shoulder_half * n1, atol=1e-12)
    np.testing.assert_allclose(j[:, J["right_shoulder"]], j[:, J["neck"]] - b.shoulder_half * n1, atol=1e-12)
    np.testing.assert_allclose(j[:, J["left_hip"]], j[:, J["pelvis"]] + b.hip_half * n2, atol=1e-12)
    np.testing.assert_allclose(j[:, J["right_hip"]], j[:, J["pelvis"]] - b.hip_half * n2, atol=1e-12)
    # Limb axes point distal -> proximal (the solver's sign convention, §2.2.3).
    for s, (d, q) in enumerate(SEGMENT_JOINT_INDEX):
        np.testing.assert_allclose((j[:, q] - j[:, d]) / b.segment_lengths()[s], p.axes[:, s], atol=1e-12)


def test_posture_labels_follow_the_model(plan):
    p, labels = plan.motion.params, plan.motion.posture
    rel = np.einsum("fji,fjk->fik", p.waist_rot, p.chest_rot)  # chest in the waist's frame
    up = labels == "upright"
    lat = labels == "lateral"
    # upright: n1 = n2 (bowing is a rotation about the shared left axis)
    np.testing.assert_allclose(p.chest_rot[up, :, 0], p.waist_rot[up, :, 0], atol=1e-12)
    # lateral: a pure rotation about the waist's forward axis (no twist, no relative bow)
    np.testing.assert_allclose(rel[lat][:, :, 1], np.broadcast_to([0.0, 1.0, 0.0], (lat.sum(), 3)), atol=1e-12)
    assert np.all(np.abs(rel[lat][:, 0, 2]) > np.sin(np.radians(0.01)))
    tw = labels == "twisted"
    assert np.all(np.abs(p.chest_rot[tw, :, 0] - p.waist_rot[tw, :, 0]).max(-1) > 0)
    assert set(labels) <= {"upright", "lateral", "twisted"}


def test_feet_on_or_above_the_floor_and_someone_on_it(plan):
    low = plan.figure.lowest_z(plan.motion.params)
    assert np.all(low >= 0.0)
    np.testing.assert_allclose(low, low.min(), atol=1e-9)  # the lowest point touches (clearance) every frame
    assert np.all(plan.joints_m[..., 2] > 0.03)


def test_motion_is_smooth_and_human(plan):
    j = plan.joints_m
    speed = np.linalg.norm(np.diff(j, axis=0), axis=-1) * FPS
    assert speed.max() < 6.0, f"a joint moves at {speed.max():.1f} m/s"
    height = j[:, J["neck"], 2] - np.minimum(j[:, J["left_ankle"], 2], j[:, J["right_ankle"], 2])
    assert np.all(height > 0.6)


def test_observations_are_exact_projections_inside_the_images(plan):
    obs = plan.observations()
    px = plan.rig.project(plan.joints_m)  # (C, F, 15, 2)
    seg = np.array(SEGMENT_JOINT_INDEX)
    expect = np.moveaxis(px, 0, 1)[:, :, seg]
    seen = np.isfinite(obs.segments_px)
    np.testing.assert_array_equal(obs.segments_px[seen], expect[seen])
    # Rigs are fitted so that every camera sees the whole subject: nothing is dropped.
    assert seen.all()
    for cam in plan.rig.cameras:
        assert cam.matrix[0, 0] > 0


def test_rig_layout_and_lenses(plan):
    c = plan.rig.centers
    assert np.all((c[:, 2] >= 0.8) & (c[:, 2] <= 3.0))
    # Each pixel's ray reprojects onto the pixel: the undistortion converges over the whole image.
    from data_tools.raycast import pixel_rays

    cam = plan.rig.cameras[0]
    d = pixel_rays(cam)
    back = cam.project(cam.center + 3.0 * d)
    u, v = np.meshgrid(np.arange(cam.size[0]), np.arange(cam.size[1]))
    assert np.abs(back - np.stack([u, v], -1)).max() < 1e-6


def test_same_seed_same_session_and_scenarios_differ():
    a = plan_session(RenderOptions(scenario="walk", n_frames=20, seed=3), with_room=False)
    b = plan_session(RenderOptions(scenario="walk", n_frames=20, seed=3), with_room=False)
    c = plan_session(RenderOptions(scenario="walk", n_frames=20, seed=4), with_room=False)
    np.testing.assert_array_equal(a.joints_m, b.joints_m)
    assert not np.allclose(a.joints_m, c.joints_m)
    assert a.body.upper_arm[0] != c.body.upper_arm[0]


def test_walk_moves_along_a_path_and_turns():
    p = plan_session(RenderOptions(scenario="walk", n_frames=90, seed=5), with_room=False)
    pelvis = p.joints_m[:, J["pelvis"], :2]
    assert np.linalg.norm(pelvis[-1] - pelvis[0]) > 1.0
    fwd = p.motion.params.waist_rot[:, :2, 1]
    turn = np.degrees(np.arccos(np.clip(np.sum(fwd[0] * fwd[-1]), -1, 1)))
    assert turn > 45


def test_mixed_covers_the_three_postures():
    p = plan_session(RenderOptions(scenario="mixed", n_frames=60, seed=7), with_room=False)
    assert set(p.motion.posture) == {"upright", "lateral", "twisted"}
