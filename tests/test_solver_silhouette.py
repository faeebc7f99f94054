"""Silhouette consistency check and repair of solved limbs (solver/silhouette.py), on exact synthetic data.

Masks are drawn as thick projected capsules of the true bones (cv2.line) and a filled torso, so the
true axis lies inside every view's silhouette by construction.
"""
import cv2
import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from data_tools.kinematics import forward, sample_poses
from data_tools.synthetic import DEFAULT_BODY, exact_observations, random_rig
from pipeline.stages import outside_map
from solver import GatingOptions, LimbOptions, Observations, SolverOptions, solve
from solver.names import BONES, JOINT_INDEX, LIMB_JOINTS, LIMBS, POINT_INDEX, SEGMENT_INDEX
from solver.silhouette import OutsideMap, SilhouetteOptions, check_and_repair, limb_outside_px

J = JOINT_INDEX
BLOCK = 2
RADIUS_M = 0.045  # limb radius drawn into the masks


def _masks(rig, truth):
    """(F, C) masks (H, W) bool of the true body: capsules along the bones and the torso polygon."""
    out = []
    for X in truth:
        row = []
        for cam in rig.cameras:
            W, H = cam.size
            m = np.zeros((H, W), np.uint8)
            uv = cam.project(X)
            depth = cam.world_to_camera(X)[:, 2]
            for a, b in BONES:
                r = cam.matrix[0, 0] * RADIUS_M / max(min(depth[J[a]], depth[J[b]]), 0.1)
                p, q = uv[J[a]], uv[J[b]]
                if np.all(np.isfinite(p)) and np.all(np.isfinite(q)):
                    cv2.line(m, tuple(np.round(p).astype(int)), tuple(np.round(q).astype(int)), 1, max(2, int(2 * r)))
            torso = uv[[J["left_shoulder"], J["right_shoulder"], J["right_hip"], J["left_hip"]]]
            if np.all(np.isfinite(torso)):
                cv2.fillConvexPoly(m, np.round(torso).astype(np.int32), 1)
            row.append(m.astype(bool))
        out.append(row)
    return out


def _maps(masks):
    return [[outside_map(m, BLOCK) for m in row] for row in masks]


def _setup(seed=3, n=6, cams=4, posture="mixed"):
    rng = np.random.default_rng(seed)
    rig = random_rig(rng, cams)
    params, _ = sample_poses(DEFAULT_BODY, n, rng, posture)
    truth = forward(DEFAULT_BODY, params)
    return rig, truth, exact_observations(rig, truth), _maps(_masks(rig, truth))


# The solver without its own outlier tests (leave-one-view-out, residual and reach gates), which on
# exact data catch a single wrong view by themselves: here the silhouette check has the work to do.
NAIVE = SolverOptions(limbs=LimbOptions(reject_outliers=False), gating=GatingOptions(enabled=False))


def _solve_fn(rig, options=SolverOptions()):
    def fn(o, independent=False):
        return solve(o, rig, DEFAULT_BODY, options=options)
    return fn


def _err(poses, truth):
    return np.linalg.norm(poses.joints_m - truth, axis=-1)


def test_outside_map_is_conservative_and_off_image_is_no_evidence():
    rng = np.random.default_rng(0)
    mask = np.zeros((97, 131), bool)
    for _ in range(5):
        cv2.circle(mask.view(np.uint8), (int(rng.integers(0, 131)), int(rng.integers(0, 97))), int(rng.integers(2, 12)), 1, -1)
    exact = cv2.distanceTransform((~mask).view(np.uint8), cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
    for block in (1, 2, 4):
        om = outside_map(mask, block)
        v, u = np.mgrid[0:97, 0:131]
        got = om.lookup(np.stack([u, v], -1).astype(float))
        assert np.all(got[mask] == 0)  # inside the silhouette reads 0
        # Within the quantisation bound either way (+1 for the rounding down and the 5x5 mask).
        assert np.all(got <= exact + block * np.sqrt(2) + 1e-6)
        assert np.all(exact <= got + block * np.sqrt(2) + 1 + 0.03 * exact)
    om = outside_map(mask, 2)
    assert np.isnan(om.lookup(np.array([[-3.0, 5.0], [5.0, 200.0], [np.nan, 1.0]]))).all()
    assert outside_map(np.zeros((10, 10), bool), 2) is None
    with pytest.raises(ValueError):
        OutsideMap(np.zeros((3, 3), np.uint8), 0)


def test_deferred_maps_give_the_eager_maps_results_and_skip_unneeded_distances():
    import pickle

    from pipeline.stages import pooled_distance
    from solver.silhouette import _outside

    rig, truth, obs, maps = _setup(seed=5, n=5)
    calls = []

    def eager(m):
        return OutsideMap(pooled_distance(m.inside, m.block), m.block)

    def counted(inside, block):
        calls.append(1)
        return pooled_distance(inside, block)

    deferred = [[OutsideMap.deferred(m.inside, m.block, counted) for m in row] for row in maps]
    eager_maps = [[eager(m) for m in row] for row in maps]
    wrong = truth.copy()
    wrong[1, J["left_wrist"]] += (0.0, 0.0, 0.6)  # one frame's wrist far outside every silhouette
    for joints in (truth, wrong):
        pts = np.concatenate([joints, 0.5 * (joints[:, :-1] + joints[:, 1:])], axis=1)
        a = _outside(pts, rig, eager_maps)
        b = _outside(pts, rig, [[pickle.loads(pickle.dumps(m)) for m in row] for row in maps])  # as sent by a worker
        assert np.array_equal(np.isnan(a), np.isnan(_outside(pts, rig, deferred)))
        assert np.array_equal(np.isnan(a), np.isnan(b)) and np.array_equal(a[~np.isnan(a)], b[~np.isnan(b)])
    # The true joints project inside every silhouette: no distance transform was needed for them.
    calls.clear()
    deferred = [[OutsideMap.deferred(m.inside, m.block, counted) for m in row] for row in maps]
    _outside(truth, rig, deferred)
    assert not calls
    _outside(wrong, rig, deferred)
    assert 0 < len(calls) <= len(rig.cameras)
    m = deferred[0][0]
    assert m.shape == m.distance_px.shape and np.array_equal(m.distance_px, eager(maps[0][0]).distance_px)


def test_clean_frames_pass_unchanged():
    rig, truth, obs, maps = _setup()
    poses = solve(obs, rig, DEFAULT_BODY)
    out = limb_outside_px(poses.joints_m, rig, maps)
    assert out.shape == (6, 4, 4)
    assert np.nanmax(out) <= SilhouetteOptions().tolerance_px(BLOCK)
    res = check_and_repair(obs, poses, rig, maps, solve_fn=_solve_fn(rig))
    assert np.array_equal(res.poses.joints_m, poses.joints_m, equal_nan=True)
    assert res.nulled.sum() == 0 and res.torso_nulled.sum() == 0
    assert res.repaired.sum() == 0
    assert res.checked.sum() == np.isfinite(poses.joints_m[:, [J[LIMB_JOINTS[l][0]] for l in LIMBS], 0]).sum() > 0
    assert res.frame_counts(0)["checked"] == res.checked[0]


def test_no_map_is_no_evidence():
    rig, truth, obs, maps = _setup(n=2)
    poses = solve(obs, rig, DEFAULT_BODY)
    none = [[None] * 4 for _ in range(2)]
    assert np.isnan(limb_outside_px(poses.joints_m, rig, none)).all()
    res = check_and_repair(obs, poses, rig, none, solve_fn=_solve_fn(rig))
    assert res.checked.sum() == 0 and res.nulled.sum() == 0


def _wrong_forearm(obs, cam, limb="left_arm", seed=1):
    """A copy of obs whose lower segment and tip of ``limb`` in view ``cam`` lie elsewhere in the image."""
    seg, pts = obs.segments_px.copy(), obs.points_px.copy()
    s = SEGMENT_INDEX[limb.replace("arm", "lower_arm").replace("leg", "lower_leg")]
    p = POINT_INDEX[LIMB_JOINTS[limb][0]]
    elbow = seg[:, cam, s, 1].copy()
    # The wrong line: from the true elbow, 80 px off perpendicular to the true forearm.
    d = seg[:, cam, s, 0] - elbow
    n = np.stack([-d[:, 1], d[:, 0]], -1) / np.linalg.norm(d, axis=-1, keepdims=True)
    seg[:, cam, s, 0] = elbow + 0.3 * d + 80.0 * n
    pts[:, cam, p] = seg[:, cam, s, 0]
    return Observations(obs.cameras, obs.frames, seg, pts)


@pytest.mark.parametrize("seed,posture,cam", [(7, "twisted", 0), (11, "lateral", 2), (3, "upright", 1)])
def test_a_wrong_forearm_is_repaired_or_nulled_never_worse(seed, posture, cam):
    rig, truth, obs, maps = _setup(seed=seed, n=8, posture=posture)
    fn = _solve_fn(rig, NAIVE)
    bad = _wrong_forearm(obs, cam)
    before = fn(bad)
    res = check_and_repair(bad, before, rig, maps, solve_fn=fn)
    arm = [J[n] for n in LIMB_JOINTS["left_arm"]]
    e0, e1 = _err(before, truth)[:, arm].max(-1), _err(res.poses, truth)[:, arm].max(-1)
    tau = SilhouetteOptions().tolerance_px(BLOCK)
    failed = np.fmax.reduce(limb_outside_px(before.joints_m, rig, maps)[:, 0], axis=-1) > tau
    assert failed.sum() >= 3  # the wrong line moved the solved arm out of some silhouette
    # Where the arm is left it is no worse than before (a little slack for the re-solved frame);
    # frames that passed are untouched.
    kept = np.isfinite(e1)
    assert np.all(e1[kept] <= e0[kept] + 0.005)
    assert np.array_equal(res.poses.joints_m[~failed], before.joints_m[~failed], equal_nan=True)
    # Every failing frame is repaired (and then consistent with all silhouettes) or nulled with a reason.
    assert np.all((res.repaired.sum(axis=1) + res.nulled)[failed] >= 1)
    out1 = np.fmax.reduce(limb_outside_px(res.poses.joints_m, rig, maps)[:, 0], axis=-1)
    assert not np.any(out1 > tau)
    for f in np.flatnonzero(failed & ~kept):
        for j in arm:
            assert "left_arm projects" in res.poses.reasons[f, j] and "silhouette" in res.poses.reasons[f, j]
    # On the failing frames the arm's worst joint error at least halves (NaN counts as removed).
    assert np.nanmean(np.where(kept, e1, 0.0)[failed]) < 0.5 * np.mean(e0[failed])
    # Repairs show in the returned observations: the changed view lost the wrong tip or line.
    f = int(np.flatnonzero(res.repaired.sum(axis=1))[0])
    assert np.isnan(res.observations.points_px[f, cam, POINT_INDEX["left_wrist"]]).all()


def test_a_swapped_pair_in_one_view_is_repaired_or_nulled():
    rig, truth, obs, maps = _setup(seed=11, n=8, posture="lateral")
    fn = _solve_fn(rig, NAIVE)
    seg, pts = obs.segments_px.copy(), obs.points_px.copy()
    c = 1
    for a, b in (("left_lower_arm", "right_lower_arm"), ("left_upper_arm", "right_upper_arm")):
        seg[:, c, SEGMENT_INDEX[a]], seg[:, c, SEGMENT_INDEX[b]] = obs.segments_px[:, c, SEGMENT_INDEX[b]], obs.segments_px[:, c, SEGMENT_INDEX[a]]
    pts[:, c, POINT_INDEX["left_wrist"]], pts[:, c, POINT_INDEX["right_wrist"]] = obs.points_px[:, c, POINT_INDEX["right_wrist"]], obs.points_px[:, c, POINT_INDEX["left_wrist"]]
    bad = Observations(obs.cameras, obs.frames, seg, pts)
    before = fn(bad)
    opts = SilhouetteOptions(variants=("tip", "swap", "drop"))
    res = check_and_repair(bad, before, rig, maps, solve_fn=fn, options=opts)
    arms = [J[n] for limb in ("left_arm", "right_arm") for n in LIMB_JOINTS[limb]]
    e0, e1 = _err(before, truth)[:, arms], _err(res.poses, truth)[:, arms]
    tau = opts.tolerance_px(BLOCK)
    out0 = limb_outside_px(before.joints_m, rig, maps)[:, :2]
    failed = np.fmax.reduce(out0.reshape(len(truth), -1), axis=-1) > tau
    assert failed.sum() >= 3
    # After: every arm joint left is consistent with all silhouettes, and none got worse.
    out1 = limb_outside_px(res.poses.joints_m, rig, maps)[:, :2]
    assert not np.any(out1 > tau)
    kept = np.isfinite(e1)
    assert np.all(e1[kept] <= e0[kept] + 0.005)
    assert res.repaired_by("swap").sum() >= 1
    # Where the swap was taken back, both arms are the truth again.
    sw = res.repaired_by("swap") > 0
    assert np.fmax.reduce(e1[sw], axis=None) < 1e-6
    assert np.all((res.repaired.sum(axis=1) + res.nulled)[failed] >= 1)
    nan = ~np.isfinite(res.poses.joints_m[..., 0])
    assert all(r for r in res.poses.reasons[nan])


def test_beyond_keeps_the_root_of_a_wrong_tip():
    rig, truth, obs, maps = _setup(seed=7, n=8, posture="twisted")
    fn = _solve_fn(rig, NAIVE)
    bad = _wrong_forearm(obs, 0)
    before = fn(bad)
    limb = check_and_repair(bad, before, rig, maps, solve_fn=fn, options=SilhouetteOptions(variants=()))
    beyond = check_and_repair(bad, before, rig, maps, solve_fn=fn, options=SilhouetteOptions(variants=(), null="beyond"))
    assert limb.nulled.sum() == beyond.nulled.sum() > 0
    arm = [J[n] for n in LIMB_JOINTS["left_arm"]]
    n_limb = (~np.isfinite(limb.poses.joints_m[:, arm, 0])).sum()
    n_beyond = (~np.isfinite(beyond.poses.joints_m[:, arm, 0])).sum()
    assert n_beyond <= n_limb
    with pytest.raises(ValueError):
        SilhouetteOptions(null="some")
    with pytest.raises(ValueError):
        SilhouetteOptions(variants=("flip",))


@settings(max_examples=12, deadline=None)
@given(seed=st.integers(0, 10_000), cams=st.integers(3, 6), posture=st.sampled_from(["twisted", "lateral", "upright"]))
def test_the_true_axis_never_fails(seed, cams, posture):
    """Property: the true joints pass the check on any rig and pose (the tolerance's premise)."""
    rng = np.random.default_rng(seed)
    rig = random_rig(rng, cams)
    params, _ = sample_poses(DEFAULT_BODY, 2, rng, posture)
    truth = forward(DEFAULT_BODY, params)
    maps = _maps(_masks(rig, truth))
    out = limb_outside_px(truth, rig, maps)
    assert not np.any(out > SilhouetteOptions().tolerance_px(BLOCK))


# The rules below (lone vetoes, steady limbs) are tested on five-camera rigs where one view's mask
# lost a part and the four others pass the limb: there the default ``outvoted_views`` keeps it by
# itself, so these tests switch it off to see each rule alone (it has its own tests below).
ALONE = SilhouetteOptions(outvoted_views=0)


def test_a_view_that_lost_the_part_vetoes_unless_lone_vetoes_are_set_aside():
    """cam0's mask lost the left shank (and its labeller saw nothing of the left leg): the true leg
    leaves that one silhouette. By default the leg is nulled; with ``lone_veto_views=3`` the four other
    views that saw both its lines keep it."""
    rng = np.random.default_rng(5)
    rig = random_rig(rng, 5)
    params, _ = sample_poses(DEFAULT_BODY, 4, rng, "upright")
    truth = forward(DEFAULT_BODY, params)
    masks = _masks(rig, truth)
    for f in range(4):  # erase the left shank from cam0's mask: its pixels not covered by other parts
        cam = rig.cameras[0]
        uv = cam.project(truth[f])
        shank = np.zeros_like(masks[f][0], np.uint8)
        a, b = uv[J["left_ankle"]], uv[J["left_knee"]]
        b = a + 0.8 * (b - a)
        cv2.line(shank, tuple(np.round(a).astype(int)), tuple(np.round(b).astype(int)), 1, 40)
        masks[f][0] &= ~shank.astype(bool)
    maps = _maps(masks)
    obs = exact_observations(rig, truth)
    seg, pts = obs.segments_px.copy(), obs.points_px.copy()
    seg[:, 0, SEGMENT_INDEX["left_lower_leg"]] = np.nan
    seg[:, 0, SEGMENT_INDEX["left_upper_leg"]] = np.nan
    pts[:, 0, POINT_INDEX["left_ankle"]] = np.nan
    obs = Observations(obs.cameras, obs.frames, seg, pts)
    poses = solve(obs, rig, DEFAULT_BODY)
    leg = [J[n] for n in LIMB_JOINTS["left_leg"]]
    assert np.nanmax(_err(poses, truth)[:, leg]) < 1e-6
    out = limb_outside_px(poses.joints_m, rig, maps)[:, 2]
    tau = SilhouetteOptions().tolerance_px(BLOCK)
    assert np.all(out[:, 0] > tau) and not np.any(out[:, 1:] > tau)  # only cam0 objects
    strict = check_and_repair(obs, poses, rig, maps, solve_fn=_solve_fn(rig), options=ALONE)
    assert np.isnan(strict.poses.joints_m[:, leg]).all()
    assert all("left_leg projects" in r and "cam0" in r for r in strict.poses.reasons[:, leg].ravel())
    lenient = check_and_repair(obs, poses, rig, maps, solve_fn=_solve_fn(rig), options=SilhouetteOptions(outvoted_views=0, lone_veto_views=3))
    assert lenient.nulled.sum() <= strict.nulled.sum() - 4
    assert np.array_equal(lenient.poses.joints_m[:, leg], poses.joints_m[:, leg])


def _walking_lost_shank(n=5, step_m=0.01, seed=5, sides=("left",), cams=5, lost=(0,)):
    """One upright pose translated by ``step_m`` per frame (a steady limb), cam0's mask without the
    shanks of ``sides`` in every frame (dark trousers taken for shadow); exact observations."""
    rng = np.random.default_rng(seed)
    rig = random_rig(rng, cams)
    params, _ = sample_poses(DEFAULT_BODY, 1, rng, "upright")
    truth = forward(DEFAULT_BODY, params)[0][None] + np.arange(n)[:, None, None] * np.array([step_m, 0.0, 0.0])
    masks = _masks(rig, truth)
    for c in lost:
        cam = rig.cameras[c]
        for f in range(n):
            uv = cam.project(truth[f])
            shank = np.zeros_like(masks[f][c], np.uint8)
            for side in sides:
                a, b = uv[J[f"{side}_ankle"]], uv[J[f"{side}_knee"]]
                b = a + 0.8 * (b - a)
                cv2.line(shank, tuple(np.round(a).astype(int)), tuple(np.round(b).astype(int)), 1, 40)
            masks[f][c] &= ~shank.astype(bool)
    obs = exact_observations(rig, truth)
    return rig, truth, obs, _maps(masks)


def test_a_steady_limb_that_one_view_alone_vetoes_is_kept():
    """The leg moves 10 mm per frame (0.3 m/s at 30 fps) and only cam0's silhouette (which lost the
    shank) objects: with the default ``steady_speed_m_s`` it is kept from the second frame on (the
    first has no previous frame), in the first too when the previous batch's last frame is given;
    with the rule off, or with the frames not consecutive, it is nulled as before."""
    rig, truth, obs, maps = _walking_lost_shank()
    poses = solve(obs, rig, DEFAULT_BODY)
    leg = [J[n] for n in LIMB_JOINTS["left_leg"]]
    assert np.nanmax(_err(poses, truth)[:, leg]) < 1e-6
    tau = SilhouetteOptions().tolerance_px(BLOCK)
    out = limb_outside_px(poses.joints_m, rig, maps)[:, LIMBS.index("left_leg")]
    assert np.all(out[:, 0] > tau) and not np.any(out[:, 1:] > tau)  # cam0 alone objects, every frame

    off = check_and_repair(obs, poses, rig, maps, solve_fn=_solve_fn(rig), options=SilhouetteOptions(outvoted_views=0, steady_speed_m_s=0.0))
    assert np.isnan(off.poses.joints_m[:, leg]).all()
    on = check_and_repair(obs, poses, rig, maps, solve_fn=_solve_fn(rig), options=ALONE)
    assert np.isnan(on.poses.joints_m[0, leg]).all()  # no previous frame: no evidence of steadiness
    assert np.array_equal(on.poses.joints_m[1:, leg], poses.joints_m[1:, leg])
    assert on.nulled.tolist() == [1, 0, 0, 0, 0]
    before = (int(obs.frames[0]) - 1, truth[0] - np.array([0.01, 0.0, 0.0]))
    carried = check_and_repair(obs, poses, rig, maps, solve_fn=_solve_fn(rig), previous=before, options=ALONE)
    assert np.array_equal(carried.poses.joints_m[:, leg], poses.joints_m[:, leg])
    stale = check_and_repair(obs, poses, rig, maps, solve_fn=_solve_fn(rig), previous=(int(obs.frames[0]) - 2, before[1]), options=ALONE)
    assert np.isnan(stale.poses.joints_m[0, leg]).all()  # a frame missing in between: not the previous frame

    apart = Observations(obs.cameras, obs.frames * 2, obs.segments_px, obs.points_px)  # every other frame
    gaps = check_and_repair(apart, poses, rig, maps, solve_fn=_solve_fn(rig), options=ALONE)
    assert np.isnan(gaps.poses.joints_m[:, leg]).all()


def test_a_fast_or_twice_vetoed_limb_is_not_excused_as_steady():
    """The same leg moving 80 mm per frame (2.4 m/s at 30 fps) is nulled; at 10 mm per frame but with
    cam1's silhouette losing the shank too (two views object) it is nulled as well."""
    rig, truth, obs, maps = _walking_lost_shank(step_m=0.08)
    poses = solve(obs, rig, DEFAULT_BODY)
    leg = [J[n] for n in LIMB_JOINTS["left_leg"]]
    fast = check_and_repair(obs, poses, rig, maps, solve_fn=_solve_fn(rig), options=ALONE)
    assert np.isnan(fast.poses.joints_m[:, leg]).all()
    rig, truth, obs, maps = _walking_lost_shank()
    cam = rig.cameras[1]
    for f, row in enumerate(maps):
        uv = cam.project(truth[f])
        m = np.zeros(cam.size[::-1], np.uint8)
        a, b = uv[J["left_ankle"]], uv[J["left_knee"]]
        cv2.line(m, tuple(np.round(a).astype(int)), tuple(np.round(a + 0.8 * (b - a)).astype(int)), 1, 40)
        mask = _masks(rig, truth[f:f + 1])[0][1] & ~m.astype(bool)
        row[1] = outside_map(mask, BLOCK)
    poses = solve(obs, rig, DEFAULT_BODY)
    out = limb_outside_px(poses.joints_m, rig, maps)[:, LIMBS.index("left_leg")]
    tau = SilhouetteOptions().tolerance_px(BLOCK)
    assert np.all((out[:, :2] > tau).sum(axis=1) == 2)
    twice = check_and_repair(obs, poses, rig, maps, solve_fn=_solve_fn(rig), options=ALONE)
    assert np.isnan(twice.poses.joints_m[1:, leg]).all()


def test_steady_legs_are_not_excused_while_the_other_leg_fails_too():
    """cam0 lost both shanks: each leg alone fails in cam0 only, but both legs failing is also the
    signature of their left / right mixed up, so by default (``steady_partner_pairs=("legs",)``)
    neither is excused; with ``()`` both are kept from the second frame on."""
    rig, truth, obs, maps = _walking_lost_shank(sides=("left", "right"))
    poses = solve(obs, rig, DEFAULT_BODY)
    legs = [J[n] for n in LIMB_JOINTS["left_leg"] + LIMB_JOINTS["right_leg"]]
    assert np.nanmax(_err(poses, truth)[:, legs]) < 1e-6
    default = check_and_repair(obs, poses, rig, maps, solve_fn=_solve_fn(rig), options=ALONE)
    assert np.isnan(default.poses.joints_m[:, legs]).all()
    free = check_and_repair(obs, poses, rig, maps, solve_fn=_solve_fn(rig), options=SilhouetteOptions(outvoted_views=0, steady_partner_pairs=()))
    assert np.array_equal(free.poses.joints_m[1:, legs], poses.joints_m[1:, legs])
    with pytest.raises(ValueError, match="steady_partner_pairs"):
        SilhouetteOptions(steady_partner_pairs=("hands",))


def test_a_lone_veto_outvoted_by_four_views_is_kept():
    """cam0 lost the left shank; the leg moves 80 mm per frame (not steady). The four other views pass
    it and saw both its lines: by default (``outvoted_views=4``, ``outvoted_lines=3``) it is kept in
    every frame, with the rule off it is nulled in every frame (the session-5 behaviour)."""
    rig, truth, obs, maps = _walking_lost_shank(step_m=0.08)
    poses = solve(obs, rig, DEFAULT_BODY)
    leg = [J[n] for n in LIMB_JOINTS["left_leg"]]
    assert np.nanmax(_err(poses, truth)[:, leg]) < 1e-6
    tau = SilhouetteOptions().tolerance_px(BLOCK)
    out = limb_outside_px(poses.joints_m, rig, maps)[:, LIMBS.index("left_leg")]
    assert np.all(out[:, 0] > tau) and not np.any(out[:, 1:] > tau)
    kept = check_and_repair(obs, poses, rig, maps, solve_fn=_solve_fn(rig))
    assert np.array_equal(kept.poses.joints_m[:, leg], poses.joints_m[:, leg])
    assert kept.nulled.sum() == 0
    off = check_and_repair(obs, poses, rig, maps, solve_fn=_solve_fn(rig), options=ALONE)
    assert np.isnan(off.poses.joints_m[:, leg]).all() and off.nulled.tolist() == [1] * 5
    with pytest.raises(ValueError, match="outvoted"):
        SilhouetteOptions(outvoted_views=-1)
    with pytest.raises(ValueError, match="outvoted_share"):
        SilhouetteOptions(outvoted_share=1.5)


def test_a_lone_veto_stands_with_too_few_passing_views_or_lines():
    """The same lost shank on a four-camera rig (three passing views < 4) is nulled by default; on
    the five-camera rig with cam1 and cam2 holding no line of the leg (two other views with both
    lines < 3, though four views pass) too."""
    leg = [J[n] for n in LIMB_JOINTS["left_leg"]]
    rig, truth, obs, maps = _walking_lost_shank(step_m=0.08, cams=4)
    poses = solve(obs, rig, DEFAULT_BODY)
    out = limb_outside_px(poses.joints_m, rig, maps)[:, LIMBS.index("left_leg")]
    tau = SilhouetteOptions().tolerance_px(BLOCK)
    assert np.all(out[:, 0] > tau) and not np.any(out[:, 1:] > tau)
    four = check_and_repair(obs, poses, rig, maps, solve_fn=_solve_fn(rig))
    assert np.isnan(four.poses.joints_m[:, leg]).all()

    rig, truth, obs, maps = _walking_lost_shank(step_m=0.08)
    seg = obs.segments_px.copy()
    for c in (1, 2):
        seg[:, c, SEGMENT_INDEX["left_lower_leg"]] = np.nan
        seg[:, c, SEGMENT_INDEX["left_upper_leg"]] = np.nan
    obs = Observations(obs.cameras, obs.frames, seg, obs.points_px)
    poses = solve(obs, rig, DEFAULT_BODY)
    assert np.nanmax(_err(poses, truth)[:, leg]) < 1e-6
    few_lines = check_and_repair(obs, poses, rig, maps, solve_fn=_solve_fn(rig))
    assert np.isnan(few_lines.poses.joints_m[:, leg]).all()
    assert check_and_repair(obs, poses, rig, maps, solve_fn=_solve_fn(rig),
                            options=SilhouetteOptions(outvoted_lines=2)).nulled.sum() == 0


def test_two_objecting_views_of_eight_are_outvoted_two_of_five_are_not():
    """cam0 and cam1 lost the shank. On an eight-camera rig (2 of 8 views object: <= ``outvoted_share``
    0.25, six pass) the leg is kept; on a five-camera rig (2 of 5) it is nulled."""
    leg = [J[n] for n in LIMB_JOINTS["left_leg"]]
    tau = SilhouetteOptions().tolerance_px(BLOCK)
    for cams, kept in ((8, True), (5, False)):
        rig, truth, obs, maps = _walking_lost_shank(n=3, step_m=0.08, cams=cams, lost=(0, 1))
        poses = solve(obs, rig, DEFAULT_BODY)
        assert np.nanmax(_err(poses, truth)[:, leg]) < 1e-6
        out = limb_outside_px(poses.joints_m, rig, maps)[:, LIMBS.index("left_leg")]
        assert np.all((out > tau).sum(axis=1) == 2)
        res = check_and_repair(obs, poses, rig, maps, solve_fn=_solve_fn(rig))
        if kept:
            assert np.array_equal(res.poses.joints_m[:, leg], poses.joints_m[:, leg])
            assert np.isnan(check_and_repair(obs, poses, rig, maps, solve_fn=_solve_fn(rig),
                                             options=SilhouetteOptions(outvoted_share=0.2)).poses.joints_m[:, leg]).all()
        else:
            assert np.isnan(res.poses.joints_m[:, leg]).all()
