"""Ankle points found too low (a foot pointing at a camera above it, a shadow joined at the sole):
``LimbOptions(leg_tip_rule="reference", leg_tip_resolve=True, floor_ankle_fraction=...)``."""
import numpy as np
import pytest

from data_tools.kinematics import FLOOR_ANKLE_FRACTION, PoseParams, forward, sample_poses
from data_tools.synthetic import DEFAULT_BODY, add_noise, exact_observations, random_rig
from solver import SolverOptions, solve
from solver.limbs import LimbOptions
from solver.names import JOINT_INDEX, POINTS
from solver.observations import Observations

LEGS = ("left", "right")
LEG_JOINTS = [JOINT_INDEX[f"{s}_{j}"] for s in LEGS for j in ("ankle", "knee", "hip")]
ANKLES = [JOINT_INDEX[f"{s}_ankle"] for s in LEGS]
OFF = SolverOptions(limbs=LimbOptions(leg_tip_consensus=False, floor_ankle_fraction=0.0))
NOISE_PX = 0.3  # random_rig: 1 px is about 8 mm at the subject
NO_FLOOR = SolverOptions(limbs=LimbOptions(floor_ankle_fraction=0.0))


def _low_ankles(truth: np.ndarray, rig, views: "list[int] | int", drop: float, rng,
                jitter: float = 0.0) -> Observations:
    """Exact observations where, per frame and leg, some views see the ankle ``drop`` lower legs
    too far down the shank's axis (projected exactly: the point stays on the shank's image line, as
    a sole found too low does). ``views``: how many random views per frame and leg, or the list of
    views for every frame. ``jitter``: every view's ankle also moves along the axis by a normal
    deviate of that many lower legs (the tips' own scatter: 0.03 on truth masks)."""
    obs = exact_observations(rig, truth)
    pts = obs.points_px.copy()
    C = len(rig.cameras)
    for side, L in zip(LEGS, DEFAULT_BODY.lower_leg):
        a, k = truth[:, JOINT_INDEX[f"{side}_ankle"]], truth[:, JOINT_INDEX[f"{side}_knee"]]
        up = (k - a) / np.linalg.norm(k - a, axis=-1, keepdims=True) * L
        for f in range(len(truth)):
            cams = rng.choice(C, views, replace=False) if isinstance(views, int) else views
            shift = jitter * rng.standard_normal(C)
            shift[cams] -= drop
            for c in range(C):
                pts[f, c, POINTS.index(f"{side}_ankle")] = rig.cameras[c].project(a[f:f + 1] + shift[c] * up[f])[0]
    return Observations(obs.cameras, obs.frames, obs.segments_px, pts)


def _case(seed: int, n_cameras: int = 5, n: int = 30, straight: float = 0.05):
    rng = np.random.default_rng(seed)
    rig = random_rig(rng, n_cameras)
    params, _ = sample_poses(DEFAULT_BODY, n, rng, "mixed", straight_limbs=straight)
    return rng, rig, forward(DEFAULT_BODY, params)


def test_sampled_poses_stand_on_the_floor():
    _, _, truth = _case(3, n=500)
    assert truth[:, ANKLES, 2].min() >= FLOOR_ANKLE_FRACTION * DEFAULT_BODY.lower_leg.min() - 1e-12
    # Only frames whose feet were below the floor were raised: the rest keep the pelvis height.
    assert np.mean(np.isclose(truth[:, JOINT_INDEX["pelvis"], 2], truth[:, JOINT_INDEX["pelvis"], 2].min())) > 0.3


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_exact_legs_stay_exact(seed):
    _, rig, truth = _case(seed)
    poses = solve(exact_observations(rig, truth), rig, DEFAULT_BODY)
    assert np.linalg.norm(poses.joints_m - truth, axis=-1).max() < 1e-6
    assert np.all(poses.diagnostics["limb_tip_views_aside"] == 0)


@pytest.mark.parametrize("seed,n_low,n_cameras", [(2, 2, 5), (3, 2, 6), (6, 2, 6), (1, 1, 5)])
def test_low_ankle_views_are_set_aside(seed, n_low, n_cameras):
    """Straight legs (the planes cannot fix the knee along the shank: an ankle error along it moves
    the whole leg), every view's ankle scattered along the shank by 0.03 lower legs (the tips' own
    scatter on truth masks), and ``n_low`` views per frame and leg 0.08 lower legs (34 mm) too low
    (the median of the low views facing the toes, seed 5151): the rays' outlier test hardly sees
    them among the scatter; the leg tip rule sets them aside.

    Measured, legs mean (ankle, knee, hip) without the low views / rule on / rule off: seed 2
    6.7 / 10.3 / 14.3 mm, seed 3 5.6 / 8.3 / 10.8, seed 1 (one low view of 5) 4.6 / 8.1 / 8.2.
    With ``leg_tip_high_k`` (the guard against feet lost high) seed 1 measured 8.3 against 8.2 mm:
    one low view of five among the scatter gains nothing. Bounds: on <= 0.85 x off with two low
    views, on <= 1.05 x off with one; as determined as off."""
    rng, rig, truth = _case(seed, n_cameras, straight=1.0)
    obs = add_noise(_low_ankles(truth, rig, n_low, 0.08, rng, 0.03), np.random.default_rng(seed + 10), NOISE_PX)
    on = np.linalg.norm(solve(obs, rig, DEFAULT_BODY, options=NO_FLOOR).joints_m - truth, axis=-1)[:, LEG_JOINTS]
    off = np.linalg.norm(solve(obs, rig, DEFAULT_BODY, options=OFF).joints_m - truth, axis=-1)[:, LEG_JOINTS]
    assert np.isfinite(on).mean() >= np.isfinite(off).mean()
    assert np.nanmean(on) <= (0.85 if n_low >= 2 else 1.05) * np.nanmean(off), (np.nanmean(on), np.nanmean(off))


def test_floor_lifts_a_standing_ankle_seen_low_everywhere():
    # Every view low (a shadow joined at the sole in all of them): no consensus can tell, the
    # floor can: standing ankles end at least floor_ankle_fraction of the lower leg above z = 0.
    rng, rig, truth = _case(4)
    obs = _low_ankles(truth, rig, list(range(len(rig.cameras))), 0.15, rng)
    on = solve(obs, rig, DEFAULT_BODY).joints_m
    off = solve(obs, rig, DEFAULT_BODY, options=NO_FLOOR).joints_m
    h = LimbOptions().floor_ankle_fraction * DEFAULT_BODY.lower_leg.min()
    shank = truth[:, [JOINT_INDEX[f"{s}_knee"] for s in LEGS]] - truth[:, ANKLES]
    upright = shank[..., 2] / np.linalg.norm(shank, axis=-1) > 0.6
    assert np.nanmin(on[:, ANKLES, 2][upright]) >= h - 1e-6
    assert np.nanmin(off[:, ANKLES, 2][upright]) < h - 0.01
    e_on = np.linalg.norm(on[:, ANKLES] - truth[:, ANKLES], axis=-1)
    e_off = np.linalg.norm(off[:, ANKLES] - truth[:, ANKLES], axis=-1)
    assert np.nanmean(e_on) < np.nanmean(e_off) - 0.005
    # A lifted foot (ankle well above the floor) is untouched: the rule cannot know it is low.
    lifted = truth[:, ANKLES, 2] - 0.15 * DEFAULT_BODY.lower_leg.min() > h + 0.02
    assert lifted.any()
    assert np.allclose(on[:, ANKLES][lifted], off[:, ANKLES][lifted], atol=1e-9)


def test_legs_lying_on_the_floor_are_untouched():
    """Sitting with straight legs forward: ankles 5 cm above the floor (below the floor rule's
    height), shanks nearly horizontal: exact data stay exact."""
    rng = np.random.default_rng(8)
    rig = random_rig(rng, 5, target_m=np.array([0.0, 0.0, 0.5]))
    params, _ = sample_poses(DEFAULT_BODY, 6, rng, "upright")
    fwd = params.waist_rot[:, :, 1] * np.array([1.0, 1.0, 0.0])
    fwd /= np.linalg.norm(fwd, axis=-1, keepdims=True)
    a = -fwd + np.array([0.0, 0.0, 0.06])
    a /= np.linalg.norm(a, axis=-1, keepdims=True)  # distal -> proximal: the hip a little higher
    axes = params.axes.copy()
    axes[:, 4:8] = a[:, None]
    pelvis = params.pelvis_m.copy()
    pelvis[:, 2] = 0.1
    truth = forward(DEFAULT_BODY, PoseParams(pelvis, params.waist_rot, params.waist_rot, axes))
    h = LimbOptions().floor_ankle_fraction * DEFAULT_BODY.lower_leg.min()
    assert np.all(truth[:, ANKLES, 2] < h)
    poses = solve(exact_observations(rig, truth), rig, DEFAULT_BODY)
    assert np.linalg.norm(poses.joints_m[:, LEG_JOINTS] - truth[:, LEG_JOINTS], axis=-1).max() < 1e-6


def test_bad_leg_tip_rule_is_refused():
    _, rig, truth = _case(0, n=2)
    with pytest.raises(ValueError, match="leg_tip_rule"):
        solve(exact_observations(rig, truth), rig, DEFAULT_BODY, options=SolverOptions(limbs=LimbOptions(leg_tip_rule="mean")))
