"""Round 8: the ankle point of a leg with a foot (centerline.extract._limb, ``ankle_from_sole``).

The silhouettes are the tests' capsule bodies (tests/centerline_synth.py) without their feet, with
an explicit foot drawn here so that the true ankle height above the sole is stated, not the
rule's: 0.039 H with H = lower leg / 0.246 (Drillis & Contini), i.e. 0.159 lower legs, against the
rule's ``ankle_fraction`` = 0.18. The rule's own error on these feet is therefore about
(0.18 - 0.159) x 0.42 m = 9 mm too high, plus the sole's edge to about a pixel (5 mm here) and the
subject's rough image scale used at both feet of a stride (one foot ~0.2 m nearer): the bound is
18 mm. Round 7's rule (the skeleton's bend) is 20-27 mm too low on the same silhouettes.
"""
from __future__ import annotations

import numpy as np
import pytest

from centerline import CenterlineConfig, extract_view
from data_tools.kinematics import PoseParams, forward
from data_tools.synthetic import DEFAULT_BODY, exact_observations, make_camera
from solver.camera import Camera, Rig
from solver.names import JOINT_INDEX as J

from centerline_synth import _hull, render_mask
from test_centerline_extract import pose

BODY = DEFAULT_BODY
LOWER_LEG = float(BODY.lower_leg.mean())
ANKLE_HEIGHT = 0.039 / 0.246 * LOWER_LEG   # sole -> ankle joint, m (Drillis & Contini)
HEEL_R, TOE_R = 0.035, 0.022               # the foot's half-thickness at the heel and at the toes, m
FOOT = 0.26                                # heel to toe, m; the ankle at a quarter of it from the heel
BOUND_M = 0.018


def _mask_with_feet(cam: Camera, joints: np.ndarray, forward_dir: np.ndarray) -> np.ndarray:
    """The body's silhouette in ``cam`` with L-shaped feet: a capsule from heel to toe whose
    underside (the sole) lies ANKLE_HEIGHT below the ankle, along the shank, toes forward."""
    img = render_mask(cam, joints, BODY, feet=False).astype(np.uint8) * 255
    for side in ("left", "right"):
        ankle, knee = joints[J[f"{side}_ankle"]], joints[J[f"{side}_knee"]]
        z = (knee - ankle) / np.linalg.norm(knee - ankle)
        f = forward_dir - (forward_dir @ z) * z
        f /= np.linalg.norm(f)
        sole = ankle - ANKLE_HEIGHT * z
        heel = sole + HEEL_R * z - 0.25 * FOOT * f + HEEL_R * f
        toe = sole + TOE_R * z + 0.75 * FOOT * f - TOE_R * f
        _hull(img, cam, [heel, toe], [HEEL_R, TOE_R])
        # The ankle itself: the shank's end, round (a joint sphere), as in the body renderer.
        _hull(img, cam, [ankle], [0.034])
    return img > 0


def _px_per_m(cam: Camera, X: np.ndarray) -> float:
    """The image scale at the world point X (3,): pixels per metre of a short segment there seen
    side-on (perpendicular to the ray)."""
    r = X - cam.center
    r /= np.linalg.norm(r)
    e = np.array([0.0, 0.0, 1.0]) - r[2] * r
    e /= np.linalg.norm(e)
    a, b = cam.project(np.stack([X, X + 0.01 * e]))
    return float(np.linalg.norm(b - a)) / 0.01


def _ankle_errors_m(cam: Camera, config: CenterlineConfig) -> tuple[list[float], list[bool]]:
    """Along-the-shank error (m at the true ankle's image scale, + = too high) of each leg's ankle point,
    and whether the foot was seen bent at the ankle (toe_px known)."""
    # A stride: the left leg forward, its knee slightly bent; the right leg back (apart in the side view).
    p = pose(arms=(0.0, 70.0, 90.0, 20.0), legs=(20.0, 3.0, 0.0, 12.0))
    back = pose(legs=(-15.0, 3.0, 0.0, 6.0))
    axes = p.axes.copy()
    axes[0, 6:8] = back.axes[0, 6:8]
    p = PoseParams(p.pelvis_m, p.waist_rot, p.chest_rot, axes)
    joints = forward(BODY, p)[0]
    # Standing on the floor (z = 0): the lower ankle ANKLE_HEIGHT above it.
    joints[:, 2] += ANKLE_HEIGHT - min(joints[J["left_ankle"], 2], joints[J["right_ankle"], 2])
    mask = _mask_with_feet(cam, joints, p.waist_rot[0][:, 1])
    vf = extract_view(mask, cam, BODY, config=config)
    pts = exact_observations(Rig((cam,)), joints[None]).points_px[0, 0]
    assert len(vf.legs) == 2, vf.reasons
    errs, bent = [], []
    for c in vf.legs:
        assert np.all(np.isfinite(c.tip_px)) and np.all(np.isfinite(c.segments_px[0])), c.reasons
        i = min((2, 3), key=lambda k: np.linalg.norm(c.tip_px - pts[k]))
        d = c.segments_px[0, 1] - c.segments_px[0, 0]
        d /= np.linalg.norm(d)
        errs.append(float((c.tip_px - pts[i]) @ d) / _px_per_m(cam, joints[J["left_ankle" if i == 2 else "right_ankle"]]))
        bent.append(bool(np.all(np.isfinite(c.toe_px))))
    return errs, bent


def _side_camera() -> Camera:
    # On the subject's left, 3.5 m away: the feet are seen from the side, bent.
    return make_camera("side", np.array([3.5, 0.2, 1.1]), np.array([0.0, 0.0, 0.9]), size=(640, 720), focal_px=700.0)


def test_foot_seen_bent_ankle_within_bound_of_the_joint():
    errs, bent = _ankle_errors_m(_side_camera(), CenterlineConfig())
    assert all(bent)  # the bend path: the foot was cut off at the ankle
    assert max(abs(e) for e in errs) < BOUND_M, errs


def test_foot_seen_bent_old_rule_is_too_low():
    # Round 7's rule (the bend of the foot's and shank's skeleton) on the same silhouette: the
    # bend sits near the foot's mid-height, well below the joint.
    errs, bent = _ankle_errors_m(_side_camera(), CenterlineConfig(ankle_from_sole=False))
    assert all(bent)
    assert all(e < -BOUND_M for e in errs), errs


@pytest.mark.parametrize("height", [0.6, 1.8])
def test_foot_seen_from_behind_ankle_within_bound(height):
    # Behind the subject (heels towards the camera): no bend; the sole is the silhouette's end.
    cam = make_camera("back", np.array([0.3, -3.5, height]), np.array([0.0, 0.0, 0.9]), size=(640, 720),
                      focal_px=700.0)
    errs, bent = _ankle_errors_m(cam, CenterlineConfig())
    assert not any(bent)
    assert max(abs(e) for e in errs) < BOUND_M, errs

