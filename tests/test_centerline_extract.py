"""centerline.extract_view on small synthetic silhouettes (tests/centerline_synth.py)."""
from __future__ import annotations

import numpy as np
import pytest

from centerline import CenterlineConfig, extract_view
from centerline.extract import fit_segment_line
from data_tools.kinematics import PoseParams, forward, limb_axes, rot_z
from data_tools.synthetic import DEFAULT_BODY, exact_observations, make_camera
from solver.camera import Rig

from centerline_synth import render_mask

BODY = DEFAULT_BODY
DEG = np.pi / 180


def pose(arms=(0.0, 60.0, 90.0, 70.0), legs=(10.0, 12.0, 0.0, 30.0), yaw_deg=0.0):
    """One pose (PoseParams of 1 frame) with the given (flex, abd, rot, bend) degrees per arm / leg."""
    Rw = rot_z(np.array([yaw_deg * DEG]))
    ang = np.zeros((1, 4, 4))
    ang[0, :2] = np.array(arms) * DEG
    ang[0, 2:] = np.array(legs) * DEG
    axes = limb_axes(Rw, Rw, ang)
    pelvis = np.array([[0.0, 0.0, 0.95 * float(BODY.upper_leg.mean() + BODY.lower_leg.mean())]])
    return PoseParams(pelvis, Rw, Rw.copy(), axes)


def front_camera(distortion=None):
    # In front of the subject (the subject faces +y), at chest height, 4 m away.
    return make_camera("cam0", np.array([0.3, 4.0, 1.3]), np.array([0.0, 0.0, 1.0]), focal_px=520.0, distortion=distortion)


def side_camera():
    # On the subject's left (+x): legs bending backwards are seen bent.
    return make_camera("cam1", np.array([4.0, 0.3, 1.2]), np.array([0.0, 0.0, 1.0]), focal_px=520.0)


def angle_deg(seg, truth):
    a, b = seg[1] - seg[0], truth[1] - truth[0]
    return float(np.degrees(np.arccos(np.clip(abs(a @ b) / np.linalg.norm(a) / np.linalg.norm(b), 0, 1))))


def test_straight_capsule_line_is_exact():
    import cv2

    mask = np.zeros((200, 300), np.uint8)
    a, b = np.array([40.0, 150.0]), np.array([250.0, 60.0])
    cv2.line(mask, (40, 150), (250, 60), 255, thickness=15)
    start, end, conf, n, why = fit_segment_line(mask > 0, a + (b - a) * 0.1, a + (b - a) * 0.9, 7.5, CenterlineConfig())
    assert why == ""
    assert angle_deg(np.stack([start, end]), np.stack([a, b])) < 0.5
    assert (end - start) @ (b - a) > 0  # keeps the given orientation
    assert n > 100 and conf > 0.5


def _match(cands, truth_segments, s):
    """Truth segment index (of the two sides) nearest to candidate segment s of each candidate."""
    out = []
    for c in cands:
        seg = c.segments_px[s]
        if not np.all(np.isfinite(seg)):
            out.append(None)
            continue
        d = [np.linalg.norm(seg.mean(0) - truth_segments[k].mean(0)) for k in (s, s + 2)]
        out.append((int(np.argmin(d)), seg))
    return out


@pytest.mark.parametrize("distortion", [None, np.array([-0.2, 0.05, 0.0, 0.0, 0.0])])
def test_bent_arms_and_legs_are_found_and_oriented(distortion):
    cam = front_camera(distortion)
    p = pose()
    joints = forward(BODY, p)[0]
    mask = render_mask(cam, joints, BODY, chest_rot=p.chest_rot[0], waist_rot=p.waist_rot[0])
    truth = exact_observations(Rig((cam,)), joints[None]).segments_px[0, 0]
    vf = extract_view(mask, cam, BODY)
    assert len(vf.arms) == 2 and len(vf.legs) == 2, vf.reasons
    for cands, base in ((vf.arms, 0), (vf.legs, 4)):
        for s in range(2):
            if base == 4 and s == 1:
                continue  # knees bend backwards: a straight-looking leg from the front, split by ratio
            matched = _match(cands, truth[base:base + 4], s)
            assert all(m is not None for m in matched), [c.reasons for c in cands]
            assert sorted(m[0] for m in matched) == [0, 1]  # one candidate per side
            for side, seg in matched:
                tr = truth[base + s + 2 * side]
                assert angle_deg(seg, tr) < 2.0
                # distal -> proximal, like the truth
                assert (seg[1] - seg[0]) @ (tr[1] - tr[0]) > 0
    # Tips near the projected wrists / ankles; the navel guess on the torso.
    pts = exact_observations(Rig((cam,)), joints[None]).points_px[0, 0]
    # Wrists within 2 cm; ankles within 10 cm (a foot seen end-on hides the ankle's height).
    for cands, idx, tol_m in ((vf.arms, (0, 1), 0.02), (vf.legs, (2, 3), 0.10)):
        for c in cands:
            d = min(np.linalg.norm(c.tip_px - pts[i]) for i in idx)
            assert d < tol_m * vf.scale_px_per_m
    assert np.linalg.norm(vf.navel_px - pts[4]) < 0.15 * vf.scale_px_per_m


def test_bent_legs_seen_from_the_side():
    cam = side_camera()
    p = pose(legs=(40.0, 5.0, 0.0, 80.0))
    p2 = pose(legs=(-10.0, 5.0, 0.0, 20.0))
    # left leg stepping forward with a bent knee, right leg back: apart in the side view
    axes = p.axes.copy()
    axes[0, 6:8] = p2.axes[0, 6:8]
    p = PoseParams(p.pelvis_m, p.waist_rot, p.chest_rot, axes)
    joints = forward(BODY, p)[0]
    mask = render_mask(cam, joints, BODY, chest_rot=p.chest_rot[0], waist_rot=p.waist_rot[0])
    truth = exact_observations(Rig((cam,)), joints[None]).segments_px[0, 0]
    vf = extract_view(mask, cam, BODY)
    assert len(vf.legs) == 2, vf.reasons
    for s in range(2):
        for m in _match(vf.legs, truth[4:8], s):
            assert m is not None
            side, seg = m
            tr = truth[4 + s + 2 * side]
            assert angle_deg(seg, tr) < 2.0
            assert (seg[1] - seg[0]) @ (tr[1] - tr[0]) > 0


def test_straight_limb_split_by_length_ratio():
    cam = front_camera()
    p = pose(arms=(0.0, 80.0, 0.0, 0.0))  # arms straight out sideways
    joints = forward(BODY, p)[0]
    mask = render_mask(cam, joints, BODY, chest_rot=p.chest_rot[0], waist_rot=p.waist_rot[0])
    vf = extract_view(mask, cam, BODY)
    assert len(vf.arms) == 2
    truth = exact_observations(Rig((cam,)), joints[None]).segments_px[0, 0]
    for c in vf.arms:
        assert c.straight
        ok = [s for s in range(2) if np.all(np.isfinite(c.segments_px[s]))]
        assert ok == [0, 1]
        for s in ok:
            m = min(angle_deg(c.segments_px[s], truth[k]) for k in (s, s + 2))
            assert m < 2.0


def test_merged_legs_give_a_reason():
    cam = side_camera()
    p = pose(legs=(0.0, 0.0, 0.0, 20.0))  # seen from the side the two legs are one
    joints = forward(BODY, p)[0]
    mask = render_mask(cam, joints, BODY, chest_rot=p.chest_rot[0], waist_rot=p.waist_rot[0])
    vf = extract_view(mask, cam, BODY)
    assert len(vf.legs) == 0
    assert any("leg" in r for r in vf.reasons)


def test_empty_mask_is_a_value_not_an_error():
    cam = front_camera()
    vf = extract_view(np.zeros((480, 640), bool), cam, BODY)
    assert vf.arms == () and vf.legs == () and vf.reasons


def test_view_features_pickle():
    import pickle

    cam = front_camera()
    p = pose()
    joints = forward(BODY, p)[0]
    vf = extract_view(render_mask(cam, joints, BODY, chest_rot=p.chest_rot[0]), cam, BODY)
    back = pickle.loads(pickle.dumps(vf))
    assert len(back.arms) == len(vf.arms)
    np.testing.assert_array_equal(back.arms[0].segments_px, vf.arms[0].segments_px)


@pytest.mark.parametrize("p", [pose(), pose(arms=(20.0, 50.0, 60.0, 70.0), legs=(25.0, 12.0, 0.0, 45.0), yaw_deg=30.0),
                               pose(yaw_deg=-40.0)])
def test_navel_guess_from_the_legs_junction(p):
    """The navel guess within 7 cm (at the image scale) when both legs part at the torso: the
    pelvis sits a thigh's radius above the legs' junction (not the torso's radius, which put
    the guess 8-9 cm high)."""
    cam = front_camera()
    joints = forward(BODY, p)[0]
    vf = extract_view(render_mask(cam, joints, BODY), cam, BODY)
    truth = exact_observations(Rig((cam,)), joints[None]).points_px[0, 0, 4]
    assert len(vf.legs) == 2
    assert np.linalg.norm(vf.navel_px - truth) < 0.07 * vf.scale_px_per_m


def _random_skeletons(n: int, seed: int = 0) -> list[np.ndarray]:
    """Skeletons of random blobby masks (junction clusters, loops, spurs, isolated pixels)."""
    import cv2
    from skimage.morphology import skeletonize

    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        im = rng.random((48, 40)) < rng.uniform(0.35, 0.6)
        im = cv2.morphologyEx(im.view(np.uint8), cv2.MORPH_OPEN, np.ones((2, 2), np.uint8)) > 0
        out.append(skeletonize(im))
    return out


def test_pixel_graph_and_branches_equal_skans():
    """centerline.graph builds skan's graph (skeleton_to_csgraph) and paths (Skeleton), cheaper."""
    import cv2
    from skan import Skeleton

    from centerline.graph import branches, pixel_graph

    def canon(p):
        t = tuple(int(i) for i in p)
        return min(t, t[::-1])

    pruned = 0
    for skel in _random_skeletons(60):
        if skel.sum() < 3:
            continue
        sk = Skeleton(skel)
        g, coords, deg = pixel_graph(skel)
        np.testing.assert_array_equal(coords, sk.coordinates)
        np.testing.assert_array_equal(deg, sk.degrees)
        np.testing.assert_array_equal(g.indptr, sk.graph.indptr)
        np.testing.assert_array_equal(g.indices, sk.graph.indices)
        np.testing.assert_allclose(g.data, sk.graph.data)
        assert sorted(canon(p) for p in branches(g, deg)) == sorted(canon(sk.path(i)) for i in range(sk.n_paths))
        # All 8-neighbour pairs, before the junction clusters' spanning trees.
        nb = cv2.filter2D(skel.view(np.uint8), cv2.CV_16S, np.ones((3, 3), np.float32), borderType=cv2.BORDER_CONSTANT)
        pruned += int((nb[skel] - 1).sum()) > g.nnz
    assert pruned > 5  # the masks do have junction clusters, where the spanning tree matters


def _fill_small_holes_by_components(crop: np.ndarray, max_area_px: float) -> np.ndarray:
    """The reference: background components (4-connected) not touching the border and smaller
    than ``max_area_px``, filled (what extraction did before it worked from the contours)."""
    import cv2

    inv = np.ascontiguousarray(~crop).view(np.uint8)
    n, lab, stats, _ = cv2.connectedComponentsWithStats(inv, connectivity=4)
    if n <= 2:
        return crop
    H, W = crop.shape
    x, y, w, h, area = stats[:, 0], stats[:, 1], stats[:, 2], stats[:, 3], stats[:, 4]
    inner = (x > 0) & (y > 0) & (x + w < W) & (y + h < H) & (area < max_area_px)
    inner[0] = False
    return crop | inner[lab] if inner.any() else crop


def test_holes_filled_from_contours_as_by_components():
    """Small holes filled from the contours (cheap) exactly as from 4-connected background components."""
    import cv2

    from centerline.extract import _fill_small_holes_from

    rng = np.random.default_rng(3)
    n_filled = 0
    for _ in range(40):
        crop = np.zeros((60, 50), bool)
        crop[5:55, 5:45] = True
        crop &= rng.random(crop.shape) > rng.uniform(0.02, 0.2)  # specks and bigger holes
        crop[20:30, 10:30] = False                                 # one large hole
        crop = np.ascontiguousarray(crop)
        cs, hier = cv2.findContours(crop.view(np.uint8), cv2.RETR_CCOMP, cv2.CHAIN_APPROX_NONE)
        holes = [c for c, h in zip(cs, hier[0]) if h[3] >= 0]
        want = _fill_small_holes_by_components(crop, 12.0)
        np.testing.assert_array_equal(_fill_small_holes_from(crop, holes, 12.0), want)
        n_filled += int(want.sum() - crop.sum())
    assert n_filled > 100


def test_merged_legs_seen_from_the_side_give_no_wrong_line():
    """Legs one behind the other (side view): a leg line is either right or not given. The knee
    is searched only where both leg segments reach (``knee_reach_tolerance``): before, the
    sharpest "bend" was the feet's, and the rest of the leg came out as an upper leg ~87 deg off."""
    import dataclasses

    cam = front_camera()
    p = pose(legs=(5.0, 8.0, 0.0, 5.0), yaw_deg=90.0)
    joints = forward(BODY, p)[0]
    mask = render_mask(cam, joints, BODY, chest_rot=p.chest_rot[0], waist_rot=p.waist_rot[0])
    truth = exact_observations(Rig((cam,)), joints[None]).segments_px[0, 0]

    def worst(config):
        vf = extract_view(mask, cam, BODY, config=config)
        return max([min(angle_deg(c.segments_px[s], truth[4 + s + 2 * q]) for q in (0, 1))
                    for c in vf.legs for s in (0, 1) if np.all(np.isfinite(c.segments_px[s]))], default=0.0)

    assert worst(CenterlineConfig()) < 5.0
    assert worst(dataclasses.replace(CenterlineConfig(), knee_reach_tolerance=0.0)) > 45.0  # what it fixes


def test_thin_shadow_streak_at_a_shin_does_not_cut_the_leg():
    """A streak 2 px wide and several spur lengths long, sticking out of a shin (the edge of a cast
    shadow the segmentation kept: walk_4cam_40f_s2027, cam2, frame 0), grew a skeleton tip lower
    than the other foot: the two "legs" were the foot and the streak, both too short. Opened
    away (``sliver_fraction``), both legs are found whole again."""
    import cv2

    cam = front_camera()
    p = pose()
    joints = forward(BODY, p)[0]
    mask = render_mask(cam, joints, BODY, chest_rot=p.chest_rot[0], waist_rot=p.waist_rot[0])
    truth = exact_observations(Rig((cam,)), joints[None]).segments_px[0, 0]
    clean = extract_view(mask, cam, BODY)
    scale = clean.scale_px_per_m
    # From 10 % up the left shin, outwards and slightly down to 2 cm below the feet (a tip lower
    # than the other foot, as in that frame), 2 px wide (that one was 3-4 px at a 1.4 x larger scale).
    shin = truth[4]
    start = shin[0] + 0.1 * (shin[1] - shin[0])
    out = np.sign(start[0] - clean.torso_px[0]) or 1.0
    foot_v = float(np.max(np.nonzero(mask.any(1))[0]))
    end = np.array([start[0] + out * 0.25 * scale, foot_v + 0.02 * scale])
    streaked = mask.astype(np.uint8)
    cv2.line(streaked, tuple(int(v) for v in np.rint(start)), tuple(int(v) for v in np.rint(end)), 1, thickness=2)
    streaked = streaked.astype(bool)

    def lower_legs(vf):
        return sum(bool(np.all(np.isfinite(c.segments_px[0]))) and
                   min(angle_deg(c.segments_px[0], truth[k]) for k in (4, 6)) < 3.0 for c in vf.legs)

    assert lower_legs(clean) == 2
    assert lower_legs(extract_view(streaked, cam, BODY, config=CenterlineConfig(sliver_fraction=0.0))) < 2
    assert lower_legs(extract_view(streaked, cam, BODY)) == 2
    assert lower_legs(extract_view(mask, cam, BODY, config=CenterlineConfig(sliver_fraction=0.0))) == 2
