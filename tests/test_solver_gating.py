"""Plausibility gate (solver.gating): injected outliers never yield a joint far outside the body."""
import numpy as np
import pytest

from data_tools.kinematics import forward, sample_poses
from data_tools.synthetic import DEFAULT_BODY, add_noise, exact_observations, random_rig
from solver import GatingOptions, LimbOptions, Observations, SolverOptions, solve
from solver.names import JOINTS, POINT_INDEX, SEGMENT_INDEX, SEGMENTS

ARMS = (("left_lower_arm", "right_lower_arm"), ("left_upper_arm", "right_upper_arm"))
LEGS = (("left_lower_leg", "right_lower_leg"), ("left_upper_leg", "right_upper_leg"))


def _exact_case(seed: int, n: int):
    """A 5-camera rig, ``n`` sampled poses and their exact observations: (rng, rig, obs, truth)."""
    rng = np.random.default_rng(seed)
    rig = random_rig(rng, 5)
    params, _ = sample_poses(DEFAULT_BODY, n, rng, "mixed")
    truth = forward(DEFAULT_BODY, params)
    return rng, rig, exact_observations(rig, truth), truth


def _case(seed: int, n: int = 200):
    rng, rig, obs, truth = _exact_case(seed, n)
    return rng, rig, add_noise(obs, np.random.default_rng(seed + 1), 1.0), truth


def _swap(seg, pts, views, pairs, points):
    for a, b in pairs:
        ia, ib = SEGMENT_INDEX[a], SEGMENT_INDEX[b]
        seg[:, views, ia], seg[:, views, ib] = seg[:, views, ib].copy(), seg[:, views, ia].copy()
    ia, ib = POINT_INDEX[points[0]], POINT_INDEX[points[1]]
    pts[:, views, ia], pts[:, views, ib] = pts[:, views, ib].copy(), pts[:, views, ia].copy()


def _corrupt(kind: str, rng, obs: Observations) -> Observations:
    seg, pts = obs.segments_px.copy(), obs.points_px.copy()
    F, C = seg.shape[:2]
    view = rng.integers(0, C, F)
    f = np.arange(F)
    if kind == "wrong wrist point":  # one view's wrist 100-250 px off
        off = rng.normal(size=(F, 2))
        off *= rng.uniform(100, 250, F)[:, None] / np.linalg.norm(off, axis=1, keepdims=True)
        pts[f, view, POINT_INDEX["left_wrist"]] += off
    elif kind == "segment of another limb":  # one view's forearm line is the other shin's
        seg[f, view, SEGMENT_INDEX["left_lower_arm"]] = seg[f, view, SEGMENT_INDEX["right_lower_leg"]]
    elif kind == "swapped view":  # one camera swaps the arms' labels
        _swap(seg, pts, [2], ARMS, ("left_wrist", "right_wrist"))
    elif kind == "arms swapped in every view":
        _swap(seg, pts, list(range(C)), ARMS, ("left_wrist", "right_wrist"))
    elif kind == "legs swapped in every view":
        _swap(seg, pts, list(range(C)), LEGS, ("left_ankle", "right_ankle"))
    return Observations(obs.cameras, obs.frames, seg, pts)


@pytest.mark.parametrize("kind", ["wrong wrist point", "segment of another limb", "swapped view",
                                  "arms swapped in every view", "legs swapped in every view"])
def test_injected_outliers_never_leave_the_body(kind):
    rng, rig, obs, truth = _case(5)
    bad = _corrupt(kind, rng, obs)
    poses = solve(bad, rig, DEFAULT_BODY)
    err = np.linalg.norm(poses.joints_m - truth, axis=-1)
    nan = np.isnan(err)
    assert np.all(poses.reasons[nan] != "")
    assert np.all(poses.reasons[~nan] == "")
    if kind == "swapped view":
        # Known limit (docs/solver.md): when both arms pose alike, the swapped view fits either arm
        # and a few joints of such frames stay 0.3-0.4 m off, inside the body's reach.
        assert np.mean(np.nan_to_num(err) > 0.3) < 0.005 and np.nanmax(err) < 0.5
    else:
        assert np.nanmax(err) < 0.3, f"{kind}: {JOINTS[np.nanargmax(err) % 15]} {np.nanmax(err):.2f} m off"
    assert nan.mean() < 0.2  # the gate removes joints, not whole frames


def test_ungated_solver_does_leave_the_body():
    """The injected outliers are real: without the gate some joints land far off."""
    rng, rig, obs, truth = _case(5)
    bad = _corrupt("arms swapped in every view", rng, obs)
    poses = solve(bad, rig, DEFAULT_BODY, options=SolverOptions(gating=GatingOptions(enabled=False)))
    assert np.nanmax(np.linalg.norm(poses.joints_m - truth, axis=-1)) > 0.3


def test_gate_leaves_clean_noisy_data_alone():
    _, rig, obs, truth = _case(6)
    on = solve(obs, rig, DEFAULT_BODY)
    off = solve(obs, rig, DEFAULT_BODY, options=SolverOptions(gating=GatingOptions(enabled=False)))
    assert not on.diagnostics["joint_gated"].any()
    assert np.array_equal(on.joints_m, off.joints_m, equal_nan=True)


def _rotate_line(seg: np.ndarray, deg: float) -> np.ndarray:
    """Segments (..., 2, 2) turned by ``deg`` about their distal end."""
    c, s = np.cos(np.deg2rad(deg)), np.sin(np.deg2rad(deg))
    d = seg[..., 1, :] - seg[..., 0, :]
    out = seg.copy()
    out[..., 1, 0] = seg[..., 0, 0] + c * d[..., 0] - s * d[..., 1]
    out[..., 1, 1] = seg[..., 0, 1] + s * d[..., 0] + c * d[..., 1]
    return out


def test_width_check_drops_the_hip_of_a_wrong_two_view_thigh():
    """Left thigh seen in 2 views, one of its lines turned by 6 deg: nothing in its own planes shows it
    (two planes always meet), but the hips' distance does. The weaker root (the left hip, 2 views
    against 5) is dropped with a reason where the width is off; the right hip is never dropped."""
    _, rig, obs, truth = _exact_case(3, 200)
    seg = obs.segments_px.copy()
    s = SEGMENT_INDEX["left_upper_leg"]
    seg[:, 2:, s] = np.nan
    seg[:, 0, s] = _rotate_line(seg[:, 0, s], 6.0)
    bad = Observations(obs.cameras, obs.frames, seg, obs.points_px)
    lh, rh = JOINTS.index("left_hip"), JOINTS.index("right_hip")
    off = solve(bad, rig, DEFAULT_BODY, options=SolverOptions(gating=GatingOptions(widths=False)))
    on = solve(bad, rig, DEFAULT_BODY)
    limbs_off = off.joints_m  # the torso moves the roots afterwards: judge the final joints
    e_off = np.linalg.norm(limbs_off[:, lh] - truth[:, lh], axis=-1)
    e_on = np.linalg.norm(on.joints_m[:, lh] - truth[:, lh], axis=-1)
    dropped = np.isnan(e_on) & np.isfinite(e_off)
    assert dropped.sum() >= 5
    assert all("left_hip dropped" in r for r in on.reasons[dropped, lh])
    assert not any("right_hip dropped" in r for r in on.reasons[:, rh])
    # Dropped exactly where the limb stage's hips are off the model's width beyond rel_tol (exact
    # data: no noise term), and what stays is no worse on average.
    from solver.limbs import solve_limbs
    lim = solve_limbs(bad.segments_px, bad.points_px, rig, DEFAULT_BODY)
    width = np.linalg.norm(lim.joints_m[:, lh] - lim.joints_m[:, rh], axis=-1)
    off_width = np.abs(width - DEFAULT_BODY.hip_width) > GatingOptions().width_rel_tol * DEFAULT_BODY.hip_width
    assert np.all(off_width[dropped])
    assert np.nanmean(e_on) <= np.nanmean(e_off) + 1e-9


def test_confidence_weights_a_doubtful_line_down():
    """One of five views' upper-arm lines turned by 5 deg: with its confidence low (0.2 against 0.9)
    the shoulder moves less than without confidences; all confidences 1 = the unweighted solution.
    (Outlier rejection off: on exact data it drops that view by itself.)"""
    _, rig, obs, truth = _exact_case(8, 100)
    seg = obs.segments_px.copy()
    s = SEGMENT_INDEX["right_upper_arm"]
    seg[:, 1, s] = _rotate_line(seg[:, 1, s], 5.0)
    conf = np.where(np.isfinite(seg).all(axis=(-1, -2)), 0.9, 0.0)
    conf[:, 1, s] = 0.2
    sh = JOINTS.index("right_shoulder")
    opt = SolverOptions(limbs=LimbOptions(reject_outliers=False))
    flat = solve(Observations(obs.cameras, obs.frames, seg, obs.points_px), rig, DEFAULT_BODY, options=opt)
    weighted = solve(Observations(obs.cameras, obs.frames, seg, obs.points_px, segment_confidence=conf), rig,
                     DEFAULT_BODY, options=opt)
    e_flat = np.linalg.norm(flat.joints_m[:, sh] - truth[:, sh], axis=-1)
    e_w = np.linalg.norm(weighted.joints_m[:, sh] - truth[:, sh], axis=-1)
    assert np.nanmedian(e_w) < 0.6 * np.nanmedian(e_flat)
    ones = solve(Observations(obs.cameras, obs.frames, seg, obs.points_px,
                              segment_confidence=np.where(conf > 0, 1.0, 0.0)), rig, DEFAULT_BODY, options=opt)
    assert np.allclose(ones.joints_m, flat.joints_m, equal_nan=True, atol=1e-12)


def test_arms_swapped_back_carry_reasons_that_name_their_own_side():
    """The gate swaps a pair back with its reasons; the reasons' side words follow, so that a
    null right wrist does not say "left_wrist ..." (the same rule as the runner's left / right repair)."""
    from solver.gating import fix_swapped_pairs
    from solver.temporal import swap_permutation

    rng = np.random.default_rng(7)
    params, _ = sample_poses(DEFAULT_BODY, 40, rng, "mixed")
    truth = forward(DEFAULT_BODY, params)
    labelled = np.take_along_axis(truth, swap_permutation(np.tile([True, False], (40, 1)))[..., None], axis=1)
    reasons = np.full((40, 15), None, dtype=object)
    iw = JOINTS.index("left_wrist")
    labelled[:, iw] = np.nan  # the joint labelled left (truly the right wrist) is not seen
    reasons[:, iw] = "left_wrist seen in fewer than 2 views"
    joints, out_reasons, swapped = fix_swapped_pairs(labelled, reasons, np.zeros((40, 15)), DEFAULT_BODY,
                                                     GatingOptions())
    back = swapped[:, 0] == 1
    assert back.sum() >= 10 and not np.any(swapped[:, 1] == 1)
    ir = JOINTS.index("right_wrist")
    assert np.all(out_reasons[back, ir] == "right_wrist seen in fewer than 2 views")
    assert np.all(out_reasons[back, iw] == None)  # noqa: E711 - object array
    keep = [j for j in range(15) if j != ir]
    np.testing.assert_allclose(joints[back][:, keep], truth[back][:, keep])
