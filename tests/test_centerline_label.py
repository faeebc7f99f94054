"""centerline.Labeller: left/right across views on synthetic multi-view frames."""
from __future__ import annotations

import dataclasses

import numpy as np

from centerline import Labeller, extract_view
from data_tools.kinematics import forward, sample_poses
from data_tools.synthetic import DEFAULT_BODY, exact_observations, random_rig
from solver.names import POINTS, SEGMENTS

from centerline_synth import render_rig
from test_centerline_extract import pose

BODY = DEFAULT_BODY


def _line_dist(seg, truth):
    d = truth[1] - truth[0]
    n = np.array([-d[1], d[0]]) / np.linalg.norm(d)
    return float(np.mean(np.abs((seg - truth[0]) @ n)))


def _views(rig, p, f=0):
    joints = forward(BODY, p)[f]
    masks = render_rig(rig, joints, BODY, chest_rot=p.chest_rot[f], waist_rot=p.waist_rot[f])
    return joints, [extract_view(m, cam, BODY) for m, cam in zip(masks, rig.cameras)]


def _swapped_views(views, rng):
    """The same features with each view's candidate order shuffled (as a view cannot tell)."""
    out = []
    for v in views:
        arms, legs = list(v.arms), list(v.legs)
        if rng.random() < 0.5:
            arms = arms[::-1]
        if rng.random() < 0.5:
            legs = legs[::-1]
        out.append(dataclasses.replace(v, arms=tuple(arms), legs=tuple(legs)))
    return out


def _check_sides(fo, rig, joints):
    truth = exact_observations(rig, joints[None])
    n_ok = n_bad = 0
    for c in range(len(rig)):
        for s in range(8):
            seg = fo.observations.segments_px[0, c, s]
            if not np.all(np.isfinite(seg)):
                continue
            own, other = truth.segments_px[0, c, s], truth.segments_px[0, c, s ^ 2]
            if _line_dist(seg, other) + 2.0 < _line_dist(seg, own):
                n_bad += 1
            else:
                n_ok += 1
    return n_ok, n_bad


def test_swaps_are_resolved_across_views():
    rng = np.random.default_rng(5)
    rig = random_rig(rng, 5, distortion=True)
    p = pose(arms=(20.0, 50.0, 60.0, 70.0), legs=(25.0, 12.0, 0.0, 45.0), yaw_deg=30.0)
    joints, views = _views(rig, p)
    fo = Labeller(rig, BODY).label(0, _swapped_views(views, rng))
    n_ok, n_bad = _check_sides(fo, rig, joints)
    assert n_bad == 0 and n_ok >= 12
    # Triangulated wrists / ankles near the truth.
    from solver.names import JOINT_INDEX

    # Wrists within 6 cm, ankles within 15 cm (a foot seen end-on hides the ankle's height).
    for name, tol in (("left_wrist", 0.06), ("right_wrist", 0.06), ("left_ankle", 0.15), ("right_ankle", 0.15)):
        i = POINTS.index(name)
        assert np.linalg.norm(fo.points_m[i] - joints[JOINT_INDEX[name]]) < tol, name


def test_observations_layout_and_reasons():
    rng = np.random.default_rng(2)
    rig = random_rig(rng, 4)
    p = pose()
    _, views = _views(rig, p)
    views[1] = None  # a camera without a silhouette
    fo = Labeller(rig, BODY).label(7, views)
    obs = fo.observations
    assert obs.cameras == rig.names and list(obs.frames) == [7]
    assert obs.segments_px.shape == (1, 4, len(SEGMENTS), 2, 2)
    assert np.all(np.isnan(obs.segments_px[0, 1]))
    for c, lab in enumerate(fo.labels):
        assert len(lab.segment_reasons) == len(SEGMENTS)
        for s in range(8):
            seen = np.all(np.isfinite(obs.segments_px[0, c, s]))
            assert seen == (lab.segment_reasons[s] == "")
            assert (obs.segment_confidence[0, c, s] > 0) == seen


def test_random_frames_rarely_swap():
    """Random human poses (independent frames, no continuity): left/right mostly right.

    A single frame's global left/right rests on anatomy alone (knee / elbow bends, feet, the hips'
    line); measured here: about 80 % of labelled segments right (see docs/centerline.md).
    """
    rng = np.random.default_rng(11)
    rig = random_rig(rng, 6)
    params, _ = sample_poses(BODY, 6, rng)
    ok = bad = 0
    for f in range(6):
        joints, views = _views(rig, params, f)
        lab = Labeller(rig, BODY)
        fo = lab.label(f, _swapped_views(views, rng))
        a, b = _check_sides(fo, rig, joints)
        ok, bad = ok + a, bad + b
    assert bad <= 0.25 * (ok + bad), (ok, bad)


def test_inconsistent_fit_does_not_decide_left_right():
    """An inconsistent fit (its views' planes / rays disagree: a wrong grouping) has guessed
    roots: its anatomy vote shrinks, and so does its weight in continuity."""
    from centerline.label import _Limb3D

    rng = np.random.default_rng(3)
    lab = Labeller(random_rig(rng, 4), BODY)
    z = np.zeros(3)
    up = np.array([0.0, 0.0, 1.0])

    def limb(x, cost):
        # Tip in front, root at x; the bend says the body faces +y (elbows bend backwards).
        return _Limb3D(np.array([x, 0.3, 1.0]), np.stack([up, up]), np.array([x, 0.0, 1.4]),
                       np.array([0.0, -1.0, 0.0]), cost, z)

    left_first = [limb(0.2, -2.0), limb(-0.2, -2.0)]   # facing +y, so +x (fit 0) is the left
    assert lab._anatomy("arm", left_first, {}) > 0
    clear = lab._anatomy("arm", left_first, {})
    assert abs(clear) > 0.5
    doubtful = lab._anatomy("arm", [limb(0.2, -2.0), limb(-0.2, 9.0)], {})
    assert abs(doubtful) < 0.2 * abs(clear) and np.sign(doubtful) == np.sign(clear)
    # Continuity: fit 1 (inconsistent) is nearer the other track, fit 0 (consistent) its own.
    lab._prev["arm"] = np.array([[0.2, 0.3, 1.0], [-0.2, 0.3, 1.0]])
    lab._prev["arm_root"] = np.full((2, 3), np.nan)
    fits = [_Limb3D(np.array([0.22, 0.3, 1.0]), np.full((2, 3), np.nan), np.full(3, np.nan), z, -2.0, z),
            _Limb3D(np.array([0.18, 0.35, 1.0]), np.full((2, 3), np.nan), np.full(3, np.nan), z, 9.0, z)]
    assert lab._continuity("arm", fits) > 0.2


def test_arms_follow_when_the_legs_are_re_decided():
    """Arm votes that came from the hips' left direction are only as right as the legs' labels:
    when the legs are re-decided, the arms' evidence from the hips turns sign with them, so the
    arms are re-decided on the next frame instead of staying swapped for many frames."""
    from centerline.label import _Limb3D

    rng = np.random.default_rng(5)
    z = np.zeros(3)
    up = np.array([0.0, 0.0, 1.0])

    def arm(x):
        # Straight arm hanging down at x: no bend, so no cue of its own.
        return _Limb3D(np.array([x, 0.0, 0.9]), np.stack([up, up]), np.array([x, 0.0, 1.45]), z, -2.0, z)

    fits = [arm(0.2), arm(-0.2)]                 # fit 0 on +x
    wrong_hips = {"left": np.array([-1.0, 0.0, 0.0])}   # legs mislabelled: "left" points to -x

    def run(redecide: bool) -> list[bool]:
        lab = Labeller(random_rig(rng, 4), BODY)
        lab._prev["arm"] = np.stack([fits[1].tip, fits[0].tip])   # tracks follow the wrong labels
        lab._prev["arm_root"] = np.stack([fits[1].root, fits[0].root])
        lab._seen_frame["arm"] = np.zeros(2)
        out = []
        for f in range(1, 6):
            lab._frame = f
            out.append(lab._global_swap("arm", fits, wrong_hips, True)[0])
        assert all(out)                          # wrong hips + continuity: fit 1 called left
        if redecide:
            lab._legs_redecided()
        lab._frame = 6
        # The legs are right now: "left" points to +x, and says fit 0 is the left arm.
        right_hips = {"left": np.array([1.0, 0.0, 0.0])}
        return out + [lab._global_swap("arm", fits, right_hips, True)[0]]

    assert run(True)[-1] is False                # re-decided at once
    assert run(False)[-1] is True                # without the legs' news: still the old labels


def _reference_fit(cands, lengths, tip_tolerance):
    """Round 3's one-grouping-at-a-time fit (the scalar code the batched fit replaced)."""
    from centerline.label import _score, _triangulate

    tau2 = (0.05 * float(lengths[0])) ** 2
    tau2_ray = (tip_tolerance * float(lengths[0])) ** 2
    tip, cost = _triangulate([c.ray for c in cands], tau2_ray)
    axes = np.full((2, 3), np.nan)
    for s in range(2):
        use = [c for c in cands if np.all(np.isfinite(c.planes[s]))]
        if len(use) >= 2:
            pl = np.array([c.planes[s] for c in use])
            M = pl[:, :3]
            a = np.linalg.eigh(M.T @ M)[1][:, 0]
            if float((np.array([c.orient[s] for c in use]) @ a).sum()) < 0:
                a = -a
            axes[s] = a
            cost += _score((M @ a) ** 2 * float(lengths[s]) ** 2, tau2, dof=len(M) - 2)
            if s == 0 and np.all(np.isfinite(tip)):
                cost += _score((M @ tip - pl[:, 3]) ** 2, tau2_ray, dof=len(M) - 1)
    return cost, tip, axes


def test_batched_fits_equal_the_one_at_a_time_fits():
    """fit_subsets (all groupings of a frame in one batched call) gives round 3's per-grouping
    fits: same costs, tips and axes, for random candidates with missing parts and outliers."""
    from centerline.fit3d import CandidateArrays, fit_subsets
    from centerline.label import _Cand

    rng = np.random.default_rng(7)
    rig = random_rig(rng, 6, distortion=True)
    lengths = BODY.limb_lengths()[0]
    p = pose()
    joints = forward(BODY, p)[0]
    truth = exact_observations(rig, joints[None])
    lab = Labeller(rig, BODY)
    cands = []
    for c in range(len(rig)):
        for limb in (0, 1):                       # left and right arm: both sides mixed
            segs = truth.segments_px[0, c, 2 * limb:2 * limb + 2] + rng.normal(0, 1.5, (2, 2, 2))
            tip = truth.points_px[0, c, limb] + rng.normal(0, 2.0, 2)
            if rng.random() < 0.2:
                segs[1] = np.nan
            if rng.random() < 0.2:
                tip = np.full(2, np.nan)
            from centerline.features import LimbCandidate

            cd = LimbCandidate("arm", segs, np.ones(2), tip, 1.0, tip, tip, False, np.zeros((0, 2)))
            view = dataclasses.replace(_views_stub(rig.names[c]), arms=(cd,))
            prepared, _ = lab._prepare_views([view if k == c else None for k in range(len(rig))])
            cands.append(prepared["arm"][0][0][0])
    from centerline.label import _arrays

    data = _arrays(cands)
    S = rng.random((40, len(cands))) < 0.5
    cost, tip, axes = fit_subsets(S, data, lengths, lab.config.tip_tolerance)
    for q in range(len(S)):
        ref = _reference_fit([cd for cd, m in zip(cands, S[q]) if m], lengths, lab.config.tip_tolerance)
        assert abs(cost[q] - ref[0]) < 1e-6 * max(1.0, abs(ref[0]))
        np.testing.assert_allclose(tip[q], ref[1], atol=1e-9)
        np.testing.assert_allclose(axes[q], ref[2], atol=1e-9)


def _views_stub(name):
    from centerline.features import ViewFeatures

    return ViewFeatures(name)


def test_a_foot_needs_a_seen_shank_at_a_right_angle():
    """Toe points that leave the shank along it, or with no shank seen, are no forward cue
    (with the legs merged in the silhouettes the 'toes' are other parts)."""
    from centerline.label import _Cand

    rng = np.random.default_rng(1)
    rig = random_rig(rng, 4)
    lab = Labeller(rig, BODY)
    lengths = BODY.limb_lengths()[2]
    ankle = np.array([0.1, 0.0, 0.08])

    def cands_seeing(toe):
        out = []
        for cam in rig.cameras[:3]:
            d = toe - cam.center
            out.append(_Cand(0, 0, np.full((2, 4), np.nan), np.full((2, 3), np.nan), np.full(6, np.nan),
                             np.r_[cam.center, d / np.linalg.norm(d)], np.ones(3)))
        return out

    up = np.array([0.0, 0.0, 1.0])
    axes = np.stack([up, up])
    forward_toe = ankle + np.array([0.0, 0.15, -0.05])
    along_toe = ankle + np.array([0.0, 0.02, 0.2])
    assert np.linalg.norm(lab._limb(cands_seeing(forward_toe), ankle, axes, -1.0, lengths, with_foot=True).foot) > 0.1
    assert not np.any(lab._limb(cands_seeing(along_toe), ankle, axes, -1.0, lengths, with_foot=True).foot)
    no_shank = np.full((2, 3), np.nan)
    assert not np.any(lab._limb(cands_seeing(forward_toe), ankle, no_shank, -1.0, lengths, with_foot=True).foot)
    old = Labeller(rig, BODY, config=dataclasses.replace(lab.config, foot_needs_shank=False))
    assert np.linalg.norm(old._limb(cands_seeing(along_toe), ankle, axes, -1.0, lengths, with_foot=True).foot) > 0.1


def test_legs_forward_passed_to_the_arms_counts_by_consistency():
    """The legs' forward cue given to the arms is scaled by each leg's fit consistency; the
    legs' own vote is not weighted twice."""
    from centerline.label import _Limb3D

    lab = Labeller(random_rig(np.random.default_rng(2), 4), BODY)
    z = np.zeros(3)
    foot = np.array([0.0, 0.2, 0.0])

    def leg(cost):
        return _Limb3D(np.zeros(3), np.full((2, 3), np.nan), np.full(3, np.nan), z, cost, foot)

    clean = lab._forward("leg", [leg(-2.0), leg(-2.0)], weighted=True)
    doubtful = lab._forward("leg", [leg(9.0), leg(9.0)], weighted=True)
    assert np.linalg.norm(doubtful) < 0.15 * np.linalg.norm(clean)
    np.testing.assert_allclose(lab._forward("leg", [leg(9.0), leg(9.0)]), clean)


def test_image_continuity_speaks_where_3d_has_nothing():
    """With no triangulated tip or root (each limb seen in one view), the image vote still
    keeps each view's limbs on their previous labels."""
    from centerline.label import _Limb3D

    lab = Labeller(random_rig(np.random.default_rng(4), 4), BODY)
    nan3, z = np.full(3, np.nan), np.zeros(3)
    fits = [_Limb3D(nan3, np.full((2, 3), np.nan), nan3, z, -1.0, z) for _ in range(2)]
    lab._frame = 10
    lab._prev["arm"] = np.full((2, 3), np.nan)
    # View 2 saw the left arm at x = 100 px, the right one at x = 300 px in frame 9.
    lab._prev2d["arm"] = {2: [(9, (np.array([100.0, 200.0]), np.array([110.0, 150.0]))),
                              (9, (np.array([300.0, 200.0]), np.array([290.0, 150.0])))]}
    near_left = (np.array([104.0, 202.0]), np.array([113.0, 151.0]))
    near_right = (np.array([297.0, 199.0]), np.array([288.0, 152.0]))
    lab._cur_sides["arm"] = [[(2, near_left)], [(2, near_right)]]
    assert lab._continuity("arm", fits) > 0.9
    lab._cur_sides["arm"] = [[(2, near_right)], [(2, near_left)]]
    assert lab._continuity("arm", fits) < -0.9
    off = Labeller(lab.rig, BODY, config=dataclasses.replace(lab.config, continuity_2d_weight=0.0))
    off._prev, off._prev2d, off._cur_sides, off._frame = lab._prev, lab._prev2d, lab._cur_sides, 10
    assert off._continuity("arm", fits) == 0.0


def test_many_small_contrary_votes_flip_the_labels():
    """Weak but consistent anatomy against the labels continuity keeps (legs whose fits are
    only roughly consistent vote ~0.15 each) flips them by the sequential test; the fixed
    threshold alone (decayed sum < -2) never would (its steady state is 0.15 / 0.15 = 1)."""
    from centerline.label import _Limb3D

    def run(flip_t):
        from centerline import CenterlineConfig

        lab = Labeller(random_rig(np.random.default_rng(6), 4), BODY, config=CenterlineConfig(flip_t=flip_t))
        z = np.zeros(3)
        up = np.array([0.0, 0.0, 1.0])

        def leg(x):
            return _Limb3D(np.array([x, 0.0, 0.1]), np.stack([up, up]), np.array([x, 0.0, 0.9]), z, -2.0, z)

        fits = [leg(0.1), leg(-0.1)]
        lab._prev["leg"] = np.stack([f.tip for f in fits])
        lab._prev["leg_root"] = np.stack([f.root for f in fits])
        lab._seen_frame["leg"] = np.zeros(2)
        lab._anatomy_parts = lambda kind, fits, cues: (-0.15, 0.0)   # weak, always contrary
        out = []
        for f in range(1, 30):
            lab._frame = f
            swapped, why = lab._global_swap("leg", fits, {}, True)
            out.append(swapped)
            if swapped:
                # Once re-decided, the tracks follow the new labels.
                lab._prev["leg"] = lab._prev["leg"][::-1]
                lab._prev["leg_root"] = lab._prev["leg_root"][::-1]
                break
        return out

    assert run(0.0) == [False] * 29
    flipped = run(3.0)
    assert flipped[-1] is True and len(flipped) <= 6


def test_weak_continuity_outweighs_weak_anatomy_only_down_to_its_calibrated_size():
    """Where continuity is unclear (|vote| <= 0.2), a vote of 0.12 (right in ~95 % of the dev
    frames) keeps the labels against a contrary anatomy vote (right in ~75-95 %); a vote of 0.03
    (hardly better than chance) does not. Round 4's rule let any anatomy vote over 0.3 decide."""
    from centerline import CenterlineConfig
    from centerline.label import _Limb3D

    z, nan3 = np.zeros(3), np.full(3, np.nan)
    fits = [_Limb3D(nan3, np.full((2, 3), np.nan), nan3, z, -1.0, z) for _ in range(2)]

    def decide(weight, cont, anat):
        lab = Labeller(random_rig(np.random.default_rng(8), 4), BODY,
                       config=CenterlineConfig(weak_anatomy_weight=weight))
        lab._continuity = lambda kind, fits: cont
        lab._anatomy_parts = lambda kind, fits, cues: (anat, 0.0)
        return lab._global_swap("leg", fits, {}, True)[0]

    w = CenterlineConfig().weak_anatomy_weight
    assert w is not None and 0.0 < w < 0.1
    assert decide(w, 0.12, -0.5) is False          # continuity keeps the labels
    assert decide(None, 0.12, -0.5) is True        # round 4: anatomy over 0.3 decided
    assert decide(w, 0.03, -0.5) is True           # too weak a continuity vote: anatomy decides
    assert decide(w, -0.12, 0.5) is True           # and the same with the order of the fits exchanged
    assert decide(w, -0.03, 0.5) is False


def test_weak_first_labels_follow_the_anatomy_summed_since_the_start():
    """Round 7: a weakly decided first frame (anatomy +0.2, no continuity yet) followed by frames
    whose clear continuity keeps those labels while their anatomy says -0.15 each: the votes
    summed since the start (+0.2 - 0.15 k) pass -0.3 at the fourth frame, and the labels flip
    there; the decayed evidence and the t test alone hold them longer. Labels whose summed
    support has reached ``evidence_flip`` (three frames of +0.8) are established: the same
    contrary frames leave them to the old flip rules."""
    from centerline import CenterlineConfig
    from centerline.label import _Limb3D

    z, nan3 = np.zeros(3), np.full(3, np.nan)
    fits = [_Limb3D(nan3, np.full((2, 3), np.nan), nan3, z, -1.0, z) for _ in range(2)]

    def first_flip(clear, firsts):
        lab = Labeller(random_rig(np.random.default_rng(9), 4), BODY,
                       config=CenterlineConfig(provisional_clear=clear))
        lab._continuity = lambda kind, fits: 0.9      # used only when continuous
        for k, a in enumerate(firsts):
            lab._anatomy_parts = lambda kind, fits, cues, a=a: (a, 0.0)
            swapped, why = lab._global_swap("arm", fits, {}, k > 0)
            assert swapped is False
        lab._anatomy_parts = lambda kind, fits, cues: (-0.15, 0.0)
        for f in range(1, 30):
            swapped, why = lab._global_swap("arm", fits, {}, True)
            if swapped:
                assert why.startswith("left/right re-decided")
                return f
        return None

    assert first_flip(0.3, [0.2]) == 4
    old = first_flip(None, [0.2])
    assert old is None or old > 4
    established = first_flip(0.3, [0.8, 0.8, 0.8])
    assert established == first_flip(None, [0.8, 0.8, 0.8])
    assert established is None or established > 4 + 2 * 0.8 / 0.15
