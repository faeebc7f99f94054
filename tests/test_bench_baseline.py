"""The iterative baseline (bench/baseline_fit.py) is a fair one: same model, exact from a good start."""
import numpy as np
import pytest

from bench.baseline_fit import (FitOptions, fit, fit_frame, frame_targets, initial_guess, model_joints,
                                residuals, start_at)
from data_tools.kinematics import forward, sample_poses
from data_tools.synthetic import DEFAULT_BODY, add_noise, exact_observations, random_rig
from solver.observations import Observations

BODY = DEFAULT_BODY


def _frames(seed: int, n: int):
    rng = np.random.default_rng(seed)
    params, labels = sample_poses(BODY, n, rng, "mixed")
    truth = forward(BODY, params)
    rig = random_rig(rng, 5)
    return rng, params, truth, rig, exact_observations(rig, truth)


def test_model_is_kinematics_forward_and_residuals_vanish_at_the_truth():
    _, params, truth, rig, obs = _frames(1, 4)
    for f in range(4):
        x, chart = start_at(params, f)
        assert np.allclose(model_joints(BODY, x[None], chart)[0], truth[f], atol=1e-12)
        t = frame_targets(obs, rig, f)
        assert t.n_residuals == 2 * 8 * 5 + 3 * 4 * 5
        assert np.abs(residuals(BODY, t, x[None], chart)).max() < 1e-9
        moved = x.copy()
        moved[0] += 0.01  # 1 cm off: the residuals see it
        assert np.abs(residuals(BODY, t, moved[None], chart)).max() > 1e-3


@pytest.mark.parametrize("seed", [2, 3])
def test_recovers_an_exact_pose_from_a_good_initial_guess(seed):
    rng, params, truth, rig, obs = _frames(seed, 3)
    for f in range(3):
        x0, chart = start_at(params, f)
        x0[0:3] += rng.normal(0, 0.03, 3)     # 3 cm off
        x0[3:9] += rng.normal(0, 0.08, 6)     # ~5 degrees of torso rotation
        x0[9:25] += rng.normal(0, 0.1, 16)    # ~6 degrees per segment axis
        start_err = np.linalg.norm(model_joints(BODY, x0[None], chart)[0] - truth[f], axis=-1).max()
        assert start_err > 0.02
        # Default options: the first run's weak navel term settles the upright case's two-fold navel
        # ambiguity (a forward or backward bow fit the limbs equally well), as the closed form does.
        joints, cost, evals = fit_frame(BODY, frame_targets(obs, rig, f), x0, chart)
        assert np.linalg.norm(joints - truth[f], axis=-1).max() < 1e-6
        assert cost < 1e-12 and evals > 0


def test_neutral_start_facing_the_subject_fits_a_noisy_frame():
    rng, params, truth, rig, obs = _frames(4, 40)
    # A frame whose waist heading is within 30 degrees of the neutral start's (+Y forward).
    forward_dir = params.waist_rot[:, :, 1]
    f = int(np.argmax(forward_dir[:, 1]))
    assert forward_dir[f, 1] > np.cos(np.radians(30))
    noisy = add_noise(obs.select_frames(slice(f, f + 1)), rng, 0.5, navel_sigma_px=10.0)
    result = fit(noisy, rig, BODY)
    err = np.linalg.norm(result.joints_m[0] - truth[f], axis=-1)
    assert err.max() < 0.1 and np.median(err) < 0.02


def test_too_few_views_leaves_the_frame_unfitted():
    _, params, truth, rig, obs = _frames(5, 1)
    seg = np.array(obs.segments_px)
    pts = np.array(obs.points_px)
    seg[:, 1:] = np.nan   # only one camera sees anything: 8 planes x 2 + 4 rays x 3 = 28 residuals
    pts[:, 1:] = np.nan
    seg[:, 0, 4:] = np.nan  # ... and no legs: 8 + 12 = 20 < 25 parameters
    one = Observations(obs.cameras, obs.frames, seg, pts)
    result = fit(one, rig, BODY)
    assert np.all(np.isnan(result.joints_m)) and np.isnan(result.cost[0])


def test_initial_guess_puts_the_neutral_navel_at_the_triangulated_guess():
    _, params, truth, rig, obs = _frames(6, 1)
    t = frame_targets(obs, rig, 0)
    x0, chart = initial_guess(BODY, t, heading_rad=np.pi / 2)
    joints = model_joints(BODY, x0[None], chart)[0]
    assert np.allclose(joints[14], truth[0, 14], atol=1e-9)  # navel
    # Yaw +90 degrees: the subject's left (left hip - right hip) turns from +X to +Y.
    left = joints[8] - joints[11]
    assert left[1] > 0.99 * np.linalg.norm(left)


def test_bench_iterative_runs_both_methods_on_the_same_frames():
    import argparse

    from bench.bench_iterative import run, table

    args = argparse.Namespace(frames=6, block=3, restart_frames=0, variant_frames=0, noise=[0.0], seed=3)
    results, _ = run(args)
    rows = results[0.0]
    assert rows["iter1"]["frames"] == 6
    assert rows["closed"]["frames"] == 6 and rows["paper"]["frames"] == 6
    assert rows["closed"]["median_ms"] > 0 and rows["closed"]["batched_ms"] > 0
    text = table(results)
    assert text.count("\n| 0 | closed form") >= 2 and "speed-up" in text
