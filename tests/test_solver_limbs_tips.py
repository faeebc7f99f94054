"""Wrist points seen a hand length up the forearm (a silhouette that lost the hand): ``LimbOptions.tip_bias``."""
import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from data_tools.kinematics import forward, sample_poses
from data_tools.synthetic import DEFAULT_BODY, add_noise, exact_observations, random_rig
from solver import SolverOptions, solve
from solver.limbs import LimbOptions
from solver.names import JOINT_INDEX, POINTS
from solver.observations import Observations

ARM_JOINTS = [JOINT_INDEX[j] for j in ("left_wrist", "right_wrist", "left_elbow", "right_elbow")]
OFF = SolverOptions(limbs=LimbOptions(tip_bias="off"))


def _lost_hands(seed: int, n_cameras: int, n_lost: int, n: int = 20, straight: float = 0.0):
    """Exact observations of bent arms where, per frame and arm, ``n_lost`` random views place the wrist
    one hand length towards the elbow (projected exactly: the point stays on the forearm's image)."""
    rng = np.random.default_rng(seed)
    rig = random_rig(rng, n_cameras)
    params, _ = sample_poses(DEFAULT_BODY, n, rng, "mixed", straight_limbs=straight)
    truth = forward(DEFAULT_BODY, params)
    obs = exact_observations(rig, truth)
    pts = obs.points_px.copy()
    for side, hand in zip(("left", "right"), DEFAULT_BODY.hand):
        w, e = truth[:, JOINT_INDEX[f"{side}_wrist"]], truth[:, JOINT_INDEX[f"{side}_elbow"]]
        up_arm = w + hand * (e - w) / np.linalg.norm(e - w, axis=-1, keepdims=True)
        for f in range(n):
            for c in rng.choice(n_cameras, n_lost, replace=False):
                pts[f, c, POINTS.index(f"{side}_wrist")] = rig.cameras[c].project(up_arm[f:f + 1])[0]
    return rig, Observations(obs.cameras, obs.frames, obs.segments_px, pts), truth


def _arm_errors(rig, obs, truth, options=SolverOptions()):
    poses = solve(obs, rig, DEFAULT_BODY, options=options)
    return np.linalg.norm(poses.joints_m - truth, axis=-1)[:, ARM_JOINTS], poses


@settings(max_examples=12, deadline=None)
@given(seed=st.integers(0, 2**31), n_lost=st.integers(1, 2))
def test_one_or_two_of_five_views_lost_the_hand(seed, n_lost):
    # Bound: wrists and elbows (20 frames, bent arms) p95 < 15 mm, mean < 3 mm, >= 85 % determined.
    # Before tip_bias (the value "off"), 2 lost hands of 5 views left wrists a hand (~89 mm) off in
    # 3 seeds of 4 (the rays' outlier test drops one ray per round and may pick a good one), p95 up
    # to 70 mm, and 5-30 % of wrists and elbows gated to NaN (40 seeds: with tip_bias p95 <= 12 mm,
    # mean <= 2.1 mm, >= 87.5 % determined; the worst single joint 57 mm).
    rig, obs, truth = _lost_hands(seed, 5, n_lost)
    err, poses = _arm_errors(rig, obs, truth)
    ok = np.isfinite(err)
    assert ok.mean() >= 0.85, ok.mean()
    assert np.percentile(err[ok], 95) < 0.015, np.percentile(err[ok], 95)
    assert err[ok].mean() < 0.003, err[ok].mean()
    assert np.all((poses.reasons[:, ARM_JOINTS] != "") == ~ok)


def test_lost_hands_fail_without_tip_bias():
    """The same data with ``tip_bias="off"`` (the earlier solver): the test above would fail."""
    rig, obs, truth = _lost_hands(3, 5, 2)
    err_off, _ = _arm_errors(rig, obs, truth, OFF)
    err_on, _ = _arm_errors(rig, obs, truth)
    ok_off, ok_on = np.isfinite(err_off), np.isfinite(err_on)
    assert err_off[ok_off].max() > 0.08 and ok_off.mean() < 0.85  # a hand off, and many NaN
    assert err_on[ok_on].max() < 0.01 and ok_on.mean() >= 0.9
    assert np.nanmean(err_on) < 0.5 * np.nanmean(err_off)


def test_the_tip_shift_is_reported():
    rig, obs, truth = _lost_hands(1, 5, 2)
    poses = solve(obs, rig, DEFAULT_BODY)
    shift = poses.diagnostics["limb_tip_shift_m"]
    assert shift.shape == (obs.n_frames, 4)
    hand = DEFAULT_BODY.hand[0]
    arms = shift[:, :2][np.isfinite(shift[:, :2])]
    assert np.all(arms <= 1e-12) and np.all(arms >= -hand - 1e-9)  # towards the hand, at most a hand
    # Moved back where the rays' outlier rounds left lost hands in (they catch many by themselves).
    assert np.mean(arms < -0.5 * hand) > 0.1
    assert np.all(np.abs(shift[:, 2:][np.isfinite(shift[:, 2:])]) < 1e-9)  # legs untouched


@pytest.mark.parametrize("tip_bias", ["proximal", "both", "off"])
def test_exact_data_stay_exact(tip_bias):
    rng = np.random.default_rng(21)
    rig = random_rig(rng, 5)
    params, _ = sample_poses(DEFAULT_BODY, 60, rng, "mixed", straight_limbs=0.3)
    truth = forward(DEFAULT_BODY, params)
    poses = solve(exact_observations(rig, truth), rig, DEFAULT_BODY,
                  options=SolverOptions(limbs=LimbOptions(tip_bias=tip_bias)))
    assert np.linalg.norm(poses.joints_m - truth, axis=-1).max() < 1e-6
    assert np.all(np.abs(poses.diagnostics["limb_tip_shift_m"]) < 1e-9)


def test_pixel_noise_costs_nothing():
    """Gaussian pixel noise, no lost hands: the tests of tip_bias rarely fire (mean within 1 %)."""
    rng = np.random.default_rng(5)
    rig = random_rig(rng, 5)
    params, _ = sample_poses(DEFAULT_BODY, 300, rng, "mixed")
    truth = forward(DEFAULT_BODY, params)
    obs = add_noise(exact_observations(rig, truth), np.random.default_rng(6), 1.0)
    on = np.linalg.norm(solve(obs, rig, DEFAULT_BODY).joints_m - truth, axis=-1)[:, :12]
    off = np.linalg.norm(solve(obs, rig, DEFAULT_BODY, options=OFF).joints_m - truth, axis=-1)[:, :12]
    assert np.nanmean(on) < 1.01 * np.nanmean(off)
    assert np.isfinite(on).mean() >= np.isfinite(off).mean() - 0.002


def test_straight_arms_need_the_consensus_option():
    """Straight arms: the planes do not fix the elbow, so only the views' consensus along the axis can
    tell; off by default (tips on segmented masks scatter too much for it), on it halves the error."""
    rig, obs, truth = _lost_hands(4, 8, 3, straight=1.0)
    off, _ = _arm_errors(rig, obs, truth, OFF)
    default, _ = _arm_errors(rig, obs, truth)
    cons, _ = _arm_errors(rig, obs, truth, SolverOptions(limbs=LimbOptions(tip_consensus=True, tip_sigma=0.03)))
    assert np.nanmean(default) == pytest.approx(np.nanmean(off), rel=1e-6)
    assert np.nanmean(cons) < 0.5 * np.nanmean(off)
    assert np.nanmax(cons) < 0.03 < np.nanmax(off)


def test_bad_option_is_refused():
    rig, obs, _ = _lost_hands(0, 4, 0, n=2)
    with pytest.raises(ValueError, match="tip_bias"):
        solve(obs, rig, DEFAULT_BODY, options=SolverOptions(limbs=LimbOptions(tip_bias="distal")))
