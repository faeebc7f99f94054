"""Missing views and unsolvable frames give NaN joints with reasons, never exceptions."""
import numpy as np
import pytest

from data_tools.kinematics import forward, sample_poses
from data_tools.synthetic import DEFAULT_BODY, exact_observations, random_rig
from solver import GatingOptions, InputError, Observations, SolverOptions, solve
from solver.names import JOINT_INDEX, JOINTS, POINT_INDEX, SEGMENT_INDEX

J = JOINT_INDEX


def _obs(seed=2, n=6, cams=5, posture="mixed"):
    rng = np.random.default_rng(seed)
    rig = random_rig(rng, cams)
    params, labels = sample_poses(DEFAULT_BODY, n, rng, posture)
    truth = forward(DEFAULT_BODY, params)
    return rig, exact_observations(rig, truth), truth


def _with(obs, seg=None, pts=None):
    return Observations(obs.cameras, obs.frames, obs.segments_px if seg is None else seg,
                        obs.points_px if pts is None else pts)


@pytest.mark.parametrize("torso", ["robust", "paper"])
def test_missing_lower_arm_and_wrist(torso):
    rig, obs, truth = _obs()
    seg, pts = obs.segments_px.copy(), obs.points_px.copy()
    seg[:, :, SEGMENT_INDEX["left_lower_arm"]] = np.nan
    pts[:, 1:, POINT_INDEX["left_wrist"]] = np.nan
    poses = solve(_with(obs, seg, pts), rig, DEFAULT_BODY, options=SolverOptions(torso=torso))
    r = poses.reasons
    assert np.isnan(poses.joints_m[:, J["left_wrist"]]).all()
    assert all("left_wrist seen in fewer than 2 views" in x for x in r[:, J["left_wrist"]])
    assert all("left_elbow undetermined" in x and "left_wrist seen in fewer than 2 views" in x
               for x in r[:, J["left_elbow"]])
    assert all(x == "left_elbow unknown" for x in r[:, J["left_shoulder"]])
    assert all(x == "left_shoulder unknown" for x in r[:, J["neck"]])
    assert all(x == "torso not solved: left_shoulder unknown" for x in r[:, J["navel"]])
    assert all(p is None for p in poses.posture)
    assert set(poses.status) == {"partial"}
    # Everything not depending on the left arm is still exact.
    ok = [J[n] for n in JOINTS if n not in ("left_wrist", "left_elbow", "left_shoulder", "neck", "navel")]
    assert np.linalg.norm(poses.joints_m[:, ok] - truth[:, ok], axis=-1).max() < 1e-6


def test_one_view_of_a_segment_still_fixes_the_elbow():
    """Planes of both segments together: 4 upper-arm planes + 1 lower-arm plane fix the elbow."""
    rig, obs, truth = _obs(posture="twisted")
    seg = obs.segments_px.copy()
    seg[:, 1:, SEGMENT_INDEX["right_lower_arm"]] = np.nan
    poses = solve(_with(obs, seg), rig, DEFAULT_BODY)
    err = np.linalg.norm(poses.joints_m - truth, axis=-1)
    assert np.nanmax(err) < 1e-6
    assert np.all(poses.diagnostics["segment_views"][:, SEGMENT_INDEX["right_lower_arm"]] == 1)
    solved = np.isfinite(err[:, J["right_elbow"]])
    assert solved.sum() >= 4  # the rest: (nearly) straight arms, where one lower plane cannot help
    assert all("share one line" in r for r in poses.reasons[~solved, J["right_elbow"]])


def test_upper_segment_missing_gives_shoulder_reason():
    rig, obs, truth = _obs()
    seg = obs.segments_px.copy()
    seg[:, :-1, SEGMENT_INDEX["right_upper_leg"]] = np.nan
    poses = solve(_with(obs, seg), rig, DEFAULT_BODY)
    assert all(x == "right_upper_leg seen in fewer than 2 views" for x in poses.reasons[:, J["right_hip"]])
    assert all("right_hip" in x for x in poses.reasons[:, J["navel"]])
    assert np.isfinite(poses.joints_m[:, J["right_knee"]]).all()


def test_coincident_segment_ends_are_missing():
    rig, obs, truth = _obs()
    seg = obs.segments_px.copy()
    seg[:, :, SEGMENT_INDEX["left_upper_arm"], 1] = seg[:, :, SEGMENT_INDEX["left_upper_arm"], 0]
    poses = solve(_with(obs, seg), rig, DEFAULT_BODY)
    assert np.all(poses.diagnostics["segment_views"][:, SEGMENT_INDEX["left_upper_arm"]] == 0)
    assert np.isnan(poses.joints_m[:, J["left_shoulder"]]).all()
    assert all(x for x in poses.reasons[:, J["left_shoulder"]])


def test_parallel_planes_reason():
    rig, obs, truth = _obs(cams=3)
    seg = obs.segments_px.copy()
    # The same 2D segment in two views that are the same camera: identical planes.
    from solver import Rig
    twin = Rig((rig.cameras[0], type(rig.cameras[0])("twin", rig.cameras[0].size, rig.cameras[0].matrix,
                                                        rig.cameras[0].distortion, rig.cameras[0].rotation,
                                                        rig.cameras[0].translation)))
    obs2 = Observations(("cam0", "twin"), obs.frames, seg[:, [0, 0]], obs.points_px[:, [0, 0]])
    poses = solve(obs2, twin, DEFAULT_BODY)
    assert np.all(poses.diagnostics["segment_plane_ratio"] < 1e-12)
    assert all("rays of left_wrist are parallel" in x for x in poses.reasons[:, J["left_wrist"]])
    assert all("share one line" in x and "rays of left_wrist are parallel" in x
               for x in poses.reasons[:, J["left_elbow"]])
    assert poses.status.tolist() == ["failed"] * obs.n_frames


@pytest.mark.parametrize("torso", ["robust", "paper"])
def test_nothing_seen_is_a_failed_frame_not_an_error(torso):
    rig, obs, _ = _obs(n=3)
    empty = Observations.empty(obs.cameras, obs.frames)
    poses = solve(empty, rig, DEFAULT_BODY, options=SolverOptions(torso=torso))
    assert list(poses.status) == ["failed"] * 3
    assert np.all(poses.reasons != "")
    assert all(p is None for p in poses.posture)


def test_zero_frames():
    rig, obs, _ = _obs(n=3)
    poses = solve(obs.select_frames(slice(0, 0)), rig, DEFAULT_BODY)
    assert poses.joints_m.shape == (0, 15, 3)
    assert all(v.shape[0] == 0 for v in poses.diagnostics.values())


def test_missing_navel_guess():
    """Robust: solved anyway (mid-planes and anatomy); paper: only twisted frames are."""
    rig, obs, truth = _obs(n=30, posture="mixed")
    pts = obs.points_px.copy()
    pts[:, :, POINT_INDEX["navel"]] = np.nan
    robust = solve(_with(obs, pts=pts), rig, DEFAULT_BODY)
    assert np.isfinite(robust.joints_m).all()
    paper = solve(_with(obs, pts=pts), rig, DEFAULT_BODY, options=SolverOptions(torso="paper"))
    navel_ok = np.isfinite(paper.joints_m[:, J["navel"]]).all(-1)
    reasons = paper.reasons[:, J["navel"]]
    assert all(("navel guess unknown" in r) != ok for r, ok in zip(reasons, navel_ok))
    twisted = paper.diagnostics["torso_sin_theta"] >= 0.05
    assert navel_ok[twisted & (np.abs(paper.diagnostics["torso_cos_phi"]) >= 0.05)].all()


def test_unknown_camera_is_an_input_error():
    rig, obs, _ = _obs(cams=3)
    small = rig.subset(["cam0", "cam1"])
    with pytest.raises(InputError, match="cam2"):
        solve(obs, small, DEFAULT_BODY)


def test_bad_option():
    with pytest.raises(ValueError, match="robust"):
        SolverOptions(torso="best")


def test_parallel_planes_of_one_segment():
    """Upper arm seen only by a camera and its twin: its axis is 'parallel', the elbow still solved."""
    from solver import Rig
    rig, obs, truth = _obs(cams=3, posture="twisted")
    c0 = rig.cameras[0]
    twin = type(c0)("twin", c0.size, c0.matrix, c0.distortion, c0.rotation, c0.translation)
    rig3 = Rig((c0, twin, rig.cameras[1]))
    seg = obs.segments_px[:, [0, 0, 1]].copy()
    seg[:, 2, SEGMENT_INDEX["left_upper_arm"]] = np.nan
    obs3 = Observations(rig3.names, obs.frames, seg, obs.points_px[:, [0, 0, 1]])
    poses = solve(obs3, rig3, DEFAULT_BODY)
    assert all(x == "planes of left_upper_arm are parallel" for x in poses.reasons[:, J["left_shoulder"]])
    elbow_ok = np.isfinite(poses.joints_m[:, J["left_elbow"]]).all(-1)
    assert elbow_ok.sum() >= 4
    assert np.linalg.norm(poses.joints_m[elbow_ok, J["left_elbow"]] - truth[elbow_ok, J["left_elbow"]], axis=-1).max() < 1e-6


def test_frames_without_any_point_do_not_warn():
    """Segments seen but no wrist / ankle / navel point anywhere (pytest turns warnings into errors)."""
    rig, obs, truth = _obs(n=4)
    pts = np.full_like(obs.points_px, np.nan)
    poses = solve(_with(obs, pts=pts), rig, DEFAULT_BODY)
    assert np.all((poses.reasons != "") == ~poses.determined)


from hypothesis import given, settings, strategies as st  # noqa: E402


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 2**31), p_seg=st.floats(0.0, 0.9), p_pt=st.floats(0.0, 0.9),
       torso=st.sampled_from(["robust", "paper"]), noise=st.sampled_from([0.0, 1.0, 5.0]))
def test_random_holes_never_raise_and_every_nan_has_a_reason(seed, p_seg, p_pt, torso, noise):
    from data_tools.synthetic import add_noise
    rng = np.random.default_rng(seed)
    rig, obs, truth = _obs(seed=seed % 1000, n=8, cams=int(rng.integers(2, 7)))
    if noise:
        obs = add_noise(obs, rng, noise)
    seg, pts = obs.segments_px.copy(), obs.points_px.copy()
    seg[rng.random(seg.shape[:3]) < p_seg] = np.nan
    pts[rng.random(pts.shape[:3]) < p_pt] = np.nan
    poses = solve(_with(obs, seg, pts), rig, DEFAULT_BODY, options=SolverOptions(torso=torso))
    assert np.all((poses.reasons != "") == ~poses.determined)
    navel_ok = poses.determined[:, J["navel"]]
    assert all((p is None) == (not ok) for p, ok in zip(poses.posture, navel_ok))
    for key, value in poses.diagnostics.items():
        assert len(value) == obs.n_frames, key


def test_a_view_with_swapped_arm_labels_is_rejected():
    """One camera of five labels the left arm right and vice versa: the solver drops those views."""
    from data_tools.synthetic import add_noise
    from solver import LimbOptions
    rig, obs, truth = _obs(seed=4, n=60, cams=5, posture="twisted")
    noisy = add_noise(obs, np.random.default_rng(2), 0.5)
    seg, pts = noisy.segments_px.copy(), noisy.points_px.copy()
    for a, b in (("left_lower_arm", "right_lower_arm"), ("left_upper_arm", "right_upper_arm")):
        seg[:, 2, [SEGMENT_INDEX[a], SEGMENT_INDEX[b]]] = seg[:, 2, [SEGMENT_INDEX[b], SEGMENT_INDEX[a]]]
    pts[:, 2, [POINT_INDEX["left_wrist"], POINT_INDEX["right_wrist"]]] = \
        pts[:, 2, [POINT_INDEX["right_wrist"], POINT_INDEX["left_wrist"]]]
    bad = _with(noisy, seg, pts)
    arms = [J[n] for n in ("left_wrist", "left_elbow", "left_shoulder", "right_wrist", "right_elbow", "right_shoulder")]
    kept = solve(bad, rig, DEFAULT_BODY, options=SolverOptions(limbs=LimbOptions(reject_outliers=False),
                                                              gating=GatingOptions(enabled=False)))
    robust = solve(bad, rig, DEFAULT_BODY)
    err_kept = np.linalg.norm(kept.joints_m[:, arms] - truth[:, arms], axis=-1)
    err_rob = np.linalg.norm(robust.joints_m[:, arms] - truth[:, arms], axis=-1)
    assert np.nanmedian(err_rob) < 0.3 * np.median(err_kept)
    assert robust.diagnostics["point_views_rejected"][:, POINT_INDEX["left_wrist"]].mean() > 0.8
    # Clean exact data: nothing is rejected.
    clean = solve(obs, rig, DEFAULT_BODY)
    assert clean.diagnostics["segment_views_rejected"].sum() == 0
    assert clean.diagnostics["point_views_rejected"].sum() == 0


@pytest.mark.parametrize("torso", ["robust", "paper"])
def test_degenerate_torso_has_a_reason(torso):
    """Shoulders and hips sharing their midpoint (nonsense input): NaN navel with a reason, no exception."""
    from solver.torso import solve_torso_paper, solve_torso_robust
    joints = np.full((1, 15, 3), np.nan)
    for name, x in (("left_shoulder", [0.2, 0, 1]), ("right_shoulder", [-0.2, 0, 1]),
                    ("left_hip", [0.1, 0, 1]), ("right_hip", [-0.1, 0, 1])):
        joints[0, J[name]] = x
    reasons = np.full((1, 15), "", dtype=object)
    fn = solve_torso_robust if torso == "robust" else solve_torso_paper
    sol = fn(joints, reasons, np.array([[0.0, 0.0, 1.0]]), DEFAULT_BODY)
    assert np.isnan(sol.joints_m[0, J["navel"]]).all()
    assert sol.reasons[0, J["navel"]] != ""
    assert sol.posture[0] is None
