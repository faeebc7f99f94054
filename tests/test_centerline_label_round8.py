"""centerline.Labeller, round 8: the labeller's gross failures on small synthetic frames.

Each frame is built from 3D points projected into a random rig (no silhouettes): every view holds
the two arms' candidates of a chosen pose, and a test then plants the one mistake the rule is for
(the head taken for an arm tip, another part's ray among a side's tips, a wrist slid along the
line of sight, a start without any left / right cue). Each test fails on round 7's labeller.
"""
from __future__ import annotations

import dataclasses

import numpy as np

from centerline import CenterlineConfig, Labeller
from centerline.features import LimbCandidate, ViewFeatures
from data_tools.kinematics import forward
from data_tools.synthetic import DEFAULT_BODY, random_rig
from solver.names import JOINT_INDEX as J
from solver.names import POINTS, SEGMENTS

from test_centerline_extract import pose

BODY = DEFAULT_BODY
OLD = CenterlineConfig(withhold_weak_start=False, arm_reach_margin=None, tip_consensus=False, head_like_arms=False)


def _cand(cam, wrist, elbow, shoulder, *, tip_conf=1.0) -> LimbCandidate:
    """An arm candidate as extraction gives it, from 3D points: [distal, proximal] segments."""
    w, e, s = (cam.project(np.asarray(x, float)[None])[0] for x in (wrist, elbow, shoulder))
    path = np.linspace(w, e, 10)[:-1].tolist() + np.linspace(e, s, 10).tolist()
    return LimbCandidate("arm", np.array([[w, e], [e, s]]), np.array([0.9, 0.9]), w, tip_conf, e, s, False,
                         np.array(path))


def _frame(rig, joints, arms_of=None):
    """Per view the two arms' candidates (``arms_of(c, cam)`` may replace them) and the navel guess."""
    views = []
    for c, cam in enumerate(rig.cameras):
        arms = tuple(_cand(cam, *(joints[J[f"{side}_{n}"]] for n in ("wrist", "elbow", "shoulder")))
                     for side in ("left", "right"))
        if arms_of is not None:
            arms = arms_of(c, cam, arms)
        nav = cam.project(joints[J["navel"]][None])[0]
        up = cam.project((joints[J["navel"]] + [0, 0, 0.1])[None])[0] - nav
        views.append(ViewFeatures(cam.name, arms=arms, navel_px=nav, navel_confidence=0.8, torso_px=nav,
                                  up_px=up / np.linalg.norm(up), scale_px_per_m=float(np.linalg.norm(up)) * 10))
    return views


def _joints(**kw):
    return forward(BODY, pose(**kw))[0]


def _labeller(rig, joints, config=CenterlineConfig()):
    """A labeller whose anatomy vote is clear and right (these frames have no legs to give one),
    so that only the rule under test decides."""
    lab = Labeller(rig, BODY, config=config)

    def anatomy(kind, fits, cues):
        r = [f.tip if np.all(np.isfinite(f.tip)) else f.root for f in fits]
        lw, rw = joints[J["left_wrist"]], joints[J["right_wrist"]]
        if not all(np.all(np.isfinite(x)) for x in r):
            x = r[0] if np.all(np.isfinite(r[0])) else r[1]
            if not np.all(np.isfinite(x)):
                return 0.8, 0.0
            first = np.all(np.isfinite(r[0]))
            left = np.linalg.norm(x - lw) < np.linalg.norm(x - rw)
            return (0.8 if left == first else -0.8), 0.0
        keep = np.linalg.norm(r[0] - lw) + np.linalg.norm(r[1] - rw)
        swap = np.linalg.norm(r[0] - rw) + np.linalg.norm(r[1] - lw)
        return (0.8 if keep <= swap else -0.8), 0.0

    lab._anatomy_parts = anatomy
    return lab


def _wrist_points(fo, name):
    return fo.observations.points_px[0, :, POINTS.index(name)]


def test_the_head_taken_for_an_arm_in_two_views_is_left_out():
    """The demo's frames 48-59: hair lost against a dark wall, the thin face is an arm tip in two
    views (and consistent there: one 3D point). Its fit is the head's (tip above the shoulders on
    the trunk's axis, hanging down to the navel): left out, and the real arms of those views are
    assigned to their own sides again."""
    rig = random_rig(np.random.default_rng(21), 4, distortion=False)
    joints = _joints(arms=(20.0, 25.0, 0.0, 30.0), yaw_deg=15.0)
    neck, navel = joints[J["neck"]], joints[J["navel"]]
    head_top, chest = neck + [0, 0, 0.25], 0.5 * (neck + navel)

    def plant(c, cam, arms):
        if c in (0, 2):       # the right arm hidden behind the body, the head in its place
            return (arms[0], _cand(cam, head_top, neck, chest))
        return arms

    for config, expect_ok in ((CenterlineConfig(), True), (OLD, False)):
        fo = _labeller(rig, joints, config).label(0, _frame(rig, joints, plant))
        seg = fo.observations.segments_px[0]
        rl = SEGMENTS.index("right_lower_arm")
        head_in_right = any(np.all(np.isfinite(seg[c, rl])) for c in (0, 2))
        tip = fo.points_m[POINTS.index("right_wrist")]
        near = bool(np.all(np.isfinite(tip)) and np.linalg.norm(tip - joints[J["right_wrist"]]) < 0.03)
        assert (not head_in_right and near) == expect_ok, (config, head_in_right, tip)
    assert fo.labels[0].arm_labels[1] != "dropped"          # (the old labeller took the head)
    fo = _labeller(rig, joints).label(0, _frame(rig, joints, plant))
    assert fo.labels[0].arm_labels[1] == "dropped" and fo.labels[2].arm_labels[1] == "dropped"
    assert any("head" in r for r in fo.reasons)


def test_a_raised_arm_or_a_hand_on_the_head_is_not_the_head():
    """The head rule rests on the root: a real arm hangs from a shoulder ~h1 above the navel,
    wherever its hand is (raised straight up, or on top of the head)."""
    from centerline.label import _Limb3D

    lab = Labeller(random_rig(np.random.default_rng(1), 4), BODY)
    navel = np.array([0.0, 0.0, 1.0])
    z, down = np.zeros(3), np.array([[0, 0, -1.0], [0, 0, -1.0]])
    L = float(BODY.lower_arm.mean() + BODY.upper_arm.mean())

    def fit(tip, root, axes=down):
        return _Limb3D(np.asarray(tip, float), axes, np.asarray(root, float), z, -1.0, z)

    head_top = navel + [0.05, 0.0, BODY.h1 + 0.25]
    assert lab._head_like(fit(head_top, head_top - [0, 0, L]), navel)
    shoulder = navel + [BODY.shoulder_half, 0.0, BODY.h1]
    assert not lab._head_like(fit(shoulder + [0, 0, L], shoulder), navel)            # raised straight up
    assert not lab._head_like(fit(navel + [0.05, 0, BODY.h1 + 0.2], shoulder), navel)  # hand on the head
    assert not lab._head_like(fit(shoulder - [0, 0, L], shoulder), navel)            # hanging down


def test_another_parts_ray_among_a_sides_tips_is_outvoted():
    """tpose_4cam_40f_s5151 frames 15-16: a view's two candidates both lie on the left arm (the
    wrist, and the elbow seen as a second tip); whichever goes to the right side pulls the right
    wrist's least-squares point off. The tip agreed by most rays is kept, and the stray candidate
    (its ray misses that tip by more than the arm's length) is dropped whole."""
    rig = random_rig(np.random.default_rng(4), 6, distortion=False)
    joints = _joints(arms=(10.0, 80.0, 0.0, 10.0), yaw_deg=30.0)
    le, ls = joints[J["left_elbow"]], joints[J["left_shoulder"]]

    def plant(c, cam, arms):
        if c == 3:
            return (arms[0], _cand(cam, le, 0.5 * (le + ls), ls, tip_conf=0.8))
        return arms

    errs = {}
    for name, config in (("new", CenterlineConfig()), ("old", OLD)):
        fo = _labeller(rig, joints, config).label(0, _frame(rig, joints, plant))
        errs[name] = float(np.linalg.norm(fo.points_m[POINTS.index("right_wrist")] - joints[J["right_wrist"]]))
        if name == "new":
            lab3 = fo.labels[3].arm_labels
            stray = fo.observations.points_px[0, 3, POINTS.index("right_wrist")]
            assert not np.all(np.isfinite(stray)), lab3
    assert errs["new"] < 0.01 < errs["old"], errs


def test_a_wrist_slid_along_the_line_of_sight_is_out_of_reach():
    """tpose_4cam_40f_s5151 frame 1: only two views see the arms, one of them with the hand lost
    (its tip at the elbow); the two rays meet far out along the arm. A wrist farther from the
    navel than the shoulder's distance plus the arm (plus a chest height for the navel guess) is
    dropped; round 7's bound (1.25 x h1 + shoulder half + arm + hand, + 0.1 m) let it pass."""
    rig = random_rig(np.random.default_rng(8), 2, distortion=False)
    joints = _joints(arms=(0.0, 90.0, 0.0, 0.0))
    nav = joints[J["navel"]]
    w, e = joints[J["left_wrist"]], joints[J["left_elbow"]]
    d = (w - e) / np.linalg.norm(w - e)
    # The wrist pushed out along the arm to 1.3 m from the navel (the body's arm reaches ~0.9 m).
    far = w + d * (1.3 - np.linalg.norm(w - nav))
    moved = joints.copy()
    moved[J["left_wrist"]] = far
    b = BODY
    reach_new = np.hypot(b.h1, b.shoulder_half) + float(b.lower_arm[0] + b.upper_arm[0]) + b.h1
    reach_old = 1.25 * (b.h1 + b.shoulder_half + float(b.lower_arm[0] + b.upper_arm[0]) + float(b.hand.max())) + 0.1
    assert reach_new < np.linalg.norm(far - nav) < reach_old
    for config, dropped in ((CenterlineConfig(), True), (OLD, False)):
        fo = _labeller(rig, moved, config).label(0, _frame(rig, moved))
        pts = _wrist_points(fo, "left_wrist")
        assert (not np.any(np.isfinite(pts))) == dropped
        assert any("out of reach" in r for r in fo.reasons) == dropped
    # The other, plausible wrist stays.
    assert np.all(np.isfinite(_wrist_points(fo, "right_wrist")))


def test_a_start_without_any_left_right_cue_is_withheld():
    """tpose_4cam_40f_s5151 frame 0: straight arms, no leg cue: left / right rests on nothing and
    came out swapped. Such a frame's arms are withheld (NaN + reason); the next frame, linked by
    continuity and given a cue, is labelled."""
    rig = random_rig(np.random.default_rng(3), 4, distortion=False)
    joints = _joints(arms=(0.0, 90.0, 0.0, 0.0))
    for config, withheld in ((CenterlineConfig(), True), (OLD, False)):
        lab = Labeller(rig, BODY, config=config)
        lab._anatomy_parts = lambda kind, fits, cues: (0.0, 0.0)
        fo = lab.label(0, _frame(rig, joints))
        arms = fo.observations.segments_px[0, :, :4]
        assert (not np.any(np.isfinite(arms))) == withheld
        assert (not np.any(np.isfinite(fo.observations.points_px[0, :, :2]))) == withheld
        if withheld:
            assert any("undetermined" in r for r in fo.reasons)
            assert all(r.startswith("left/right undetermined") for r in fo.labels[0].segment_reasons[:4])
        lab._anatomy_parts = lambda kind, fits, cues: (0.8, 0.0)
        fo = lab.label(1, _frame(rig, joints))
        assert np.all(np.isfinite(fo.observations.segments_px[0, :, :4]))
    # A clear first vote is no coin's toss: labelled at once.
    lab = Labeller(rig, BODY)
    lab._anatomy_parts = lambda kind, fits, cues: (0.8, 0.0)
    assert np.all(np.isfinite(lab.label(0, _frame(rig, joints)).observations.segments_px[0, :, :4]))
