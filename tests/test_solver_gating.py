"""Plausibility gate (solver.gating): injected outliers never yield a joint far outside the body."""
import numpy as np
import pytest

from data_tools.kinematics import forward, sample_poses
from data_tools.synthetic import DEFAULT_BODY, add_noise, exact_observations, random_rig
from solver import GatingOptions, Observations, SolverOptions, solve
from solver.names import JOINTS, POINT_INDEX, SEGMENT_INDEX, SEGMENTS

ARMS = (("left_lower_arm", "right_lower_arm"), ("left_upper_arm", "right_upper_arm"))
LEGS = (("left_lower_leg", "right_lower_leg"), ("left_upper_leg", "right_upper_leg"))


def _case(seed: int, n: int = 200):
    rng = np.random.default_rng(seed)
    rig = random_rig(rng, 5)
    params, _ = sample_poses(DEFAULT_BODY, n, rng, "mixed")
    truth = forward(DEFAULT_BODY, params)
    obs = add_noise(exact_observations(rig, truth), np.random.default_rng(seed + 1), 1.0)
    return rng, rig, obs, truth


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
