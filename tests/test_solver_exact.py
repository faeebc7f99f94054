"""The solver on exact (noise-free) projections of bodies that follow the paper's model."""
import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from data_tools.kinematics import forward, sample_poses
from data_tools.synthetic import DEFAULT_BODY, exact_observations, random_rig
from solver import Body, SolverOptions, solve
from solver.limbs import LimbOptions
from solver.names import JOINT_INDEX, JOINTS

TORSOS = ("robust", "paper")


def _case(seed: int, n_cameras: int, posture: str, body: Body = DEFAULT_BODY, n: int = 20, **kw):
    rng = np.random.default_rng(seed)
    rig = random_rig(rng, n_cameras)
    params, labels = sample_poses(body, n, rng, posture, **kw)
    truth = forward(body, params)
    return rig, exact_observations(rig, truth), truth, labels


@pytest.mark.parametrize("torso", TORSOS)
@pytest.mark.parametrize("posture", ["twisted", "lateral", "upright"])
def test_exact_every_joint_and_label(posture, torso):
    rig, obs, truth, labels = _case(11, 5, posture, n=200)
    poses = solve(obs, rig, DEFAULT_BODY, options=SolverOptions(torso=torso))
    err = np.linalg.norm(poses.joints_m - truth, axis=-1)
    assert np.all(np.isfinite(err))
    assert err.max() < 1e-6, (JOINTS[int(err.max(0).argmax())], err.max())
    assert list(poses.posture) == list(labels)
    assert np.all(poses.status == "ok") and np.all(poses.reasons == "")
    assert np.all(np.abs(poses.diagnostics["torso_chest_residual_m"]) < 1e-6)
    assert np.all(np.abs(poses.diagnostics["torso_waist_residual_m"]) < 1e-6)
    assert np.all(poses.diagnostics["torso_correction_m"] < 1e-6)


bodies = st.builds(
    lambda ua, la, ul, ll, h1, h2, sw, hw, d: Body(
        upper_arm=[ua, ua + d[0]], lower_arm=[la, la + d[1]], upper_leg=[ul, ul + d[2]], lower_leg=[ll, ll + d[3]],
        chest_height=h1, waist_height=h2, shoulder_width=sw, hip_width=hw),
    st.floats(0.24, 0.36), st.floats(0.20, 0.30), st.floats(0.36, 0.50), st.floats(0.34, 0.48),
    st.floats(0.26, 0.40), st.floats(0.14, 0.26), st.floats(0.30, 0.44), st.floats(0.15, 0.26),
    st.lists(st.floats(-0.02, 0.02), min_size=4, max_size=4))


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**31), n_cameras=st.integers(4, 8), body=bodies,
       posture=st.sampled_from(["twisted", "lateral", "upright", "mixed"]), torso=st.sampled_from(TORSOS),
       fusion=st.sampled_from(["covariance", "paper"]))
def test_exact_property(seed, n_cameras, body, posture, torso, fusion):
    rig, obs, truth, labels = _case(seed, n_cameras, posture, body=body, n=10, straight_limbs=0.2)
    poses = solve(obs, rig, body, options=SolverOptions(torso=torso, limbs=LimbOptions(fusion=fusion)))
    err = np.linalg.norm(poses.joints_m - truth, axis=-1)
    assert err.max() < 1e-6
    assert list(poses.posture) == list(labels)


@pytest.mark.parametrize("fusion", ["covariance", "paper"])
def test_straight_limbs_use_the_length_fallback(fusion):
    rig, obs, truth, _ = _case(3, 5, "mixed", n=30, straight_limbs=1.0)
    poses = solve(obs, rig, DEFAULT_BODY, options=SolverOptions(limbs=LimbOptions(fusion=fusion)))
    assert np.linalg.norm(poses.joints_m - truth, axis=-1).max() < 1e-6
    assert poses.diagnostics["limb_straight"].all()


def test_rig_may_hold_more_cameras_and_any_order():
    rig, obs, truth, _ = _case(5, 6, "mixed")
    sub = obs.select_cameras(["cam4", "cam1", "cam2", "cam0"])
    poses = solve(sub, rig, DEFAULT_BODY)
    assert np.linalg.norm(poses.joints_m - truth, axis=-1).max() < 1e-6
    assert np.all(poses.diagnostics["segment_views"] == 4)


def test_vectorised_equals_frame_by_frame():
    rig, obs, truth, _ = _case(8, 5, "mixed", n=12)
    rng = np.random.default_rng(0)
    from data_tools.synthetic import add_noise
    noisy = add_noise(obs, rng, 1.0)
    whole = solve(noisy, rig, DEFAULT_BODY)
    for f in range(obs.n_frames):
        one = solve(noisy.select_frames(slice(f, f + 1)), rig, DEFAULT_BODY)
        assert np.allclose(one.joints_m[0], whole.joints_m[f], atol=1e-12, equal_nan=True)
        assert one.posture[0] == whole.posture[f]


@pytest.mark.parametrize("torso", TORSOS)
def test_noisy_navel_stays_in_the_body(torso):
    """With 2 px noise the robust navel stays on the model's spheres; the paper's may not, and is then
    removed by the plausibility gate (NaN with a reason), never emitted far outside the body."""
    from data_tools.synthetic import add_noise
    rig, obs, truth, _ = _case(21, 5, "mixed", n=300)
    noisy = add_noise(obs, np.random.default_rng(1), 2.0)
    poses = solve(noisy, rig, DEFAULT_BODY, options=SolverOptions(torso=torso))
    J = JOINT_INDEX
    navel = poses.joints_m[:, J["navel"]]
    d_neck = np.linalg.norm(navel - poses.joints_m[:, J["neck"]], axis=-1)
    d_pelvis = np.linalg.norm(navel - poses.joints_m[:, J["pelvis"]], axis=-1)
    ok = np.all(np.isfinite(navel), axis=-1)
    assert np.all(poses.reasons[~ok, J["navel"]] != "")
    b = DEFAULT_BODY
    assert not np.any(d_neck[ok] > 1.2 * b.h1 + 0.2) and not np.any(d_pelvis[ok] > 1.2 * b.h2 + 0.2)
    if torso == "robust":
        assert np.all(ok)
        b = DEFAULT_BODY
        assert np.all(d_neck < b.h1 + 0.03) and np.all(d_pelvis < b.h2 + 0.03)
        assert np.mean(np.linalg.norm(navel - truth[:, J["navel"]], axis=-1)) < 0.05
