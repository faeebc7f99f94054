"""Temporal choice of the navel's mirror candidate on sequences (TorsoOptions.temporal, sequence_prior)."""
import dataclasses

import numpy as np

from bench.bench_solver_noise import smooth_upright_sequence
from data_tools.kinematics import forward, sample_poses
from data_tools.synthetic import DEFAULT_BODY, add_noise, exact_observations, random_rig
from solver import SolverOptions, TorsoOptions, sequence_prior, solve
from solver.names import JOINT_INDEX

NAVEL = JOINT_INDEX["navel"]
OFF = SolverOptions(torso_options=TorsoOptions(temporal=False))


def _sequence(seed: int, n: int):
    rng = np.random.default_rng(seed)
    rig = random_rig(rng, 5)
    truth = forward(DEFAULT_BODY, smooth_upright_sequence(rng, n))
    return rig, add_noise(exact_observations(rig, truth), np.random.default_rng(seed + 1), 1.0), truth


def _navel_err(rig, obs, truth, batch, options=SolverOptions(), use_prior=False):
    errs, prior = [], None
    for i in range(0, obs.n_frames, batch):
        poses = solve(obs.select_frames(slice(i, i + batch)), rig, DEFAULT_BODY, options=options,
                      prior=prior if use_prior else None)
        prior = sequence_prior(poses, prior)
        errs.append(np.linalg.norm(poses.joints_m[:, NAVEL] - truth[i:i + batch, NAVEL], axis=-1))
    return np.concatenate(errs)


def test_temporal_choice_cuts_mirror_errors_on_a_smooth_sequence():
    rig, obs, truth = _sequence(3, 600)
    off = _navel_err(rig, obs, truth, 8, OFF)
    on = _navel_err(rig, obs, truth, 8)
    with_prior = _navel_err(rig, obs, truth, 8, use_prior=True)
    assert (off > 0.05).sum() >= 10  # the ambiguity is real
    assert (on > 0.05).sum() < (off > 0.05).sum()
    # The prior carries evidence across batch boundaries; it may still flip one ambiguous frame
    # either way (seeds 3-9 measured: with the prior at most one frame more than without it,
    # 72 against 78 frames in total), hence the one-frame slack.
    assert (with_prior > 0.05).sum() <= min((on > 0.05).sum() + 1, 0.8 * (off > 0.05).sum())


def test_random_frames_are_not_linked():
    """Unrelated poses in one call: the temporal choice changes nothing."""
    rng = np.random.default_rng(4)
    rig = random_rig(rng, 5)
    params, _ = sample_poses(DEFAULT_BODY, 200, rng, "upright")
    obs = add_noise(exact_observations(rig, forward(DEFAULT_BODY, params)), rng, 1.0)
    a = solve(obs, rig, DEFAULT_BODY)
    b = solve(obs, rig, DEFAULT_BODY, options=OFF)
    assert np.array_equal(a.joints_m, b.joints_m, equal_nan=True)


def test_prior_is_optional_and_a_far_prior_is_ignored():
    rig, obs, truth = _sequence(5, 16)
    first = solve(obs.select_frames(slice(0, 8)), rig, DEFAULT_BODY)
    prior = sequence_prior(first)
    assert prior is not None and prior.frame == int(obs.frames[7])
    rest = obs.select_frames(slice(8, 16))
    plain = solve(rest, rig, DEFAULT_BODY)
    far = dataclasses.replace(prior, frame=prior.frame - 1000)
    assert np.array_equal(solve(rest, rig, DEFAULT_BODY, prior=far).joints_m, plain.joints_m, equal_nan=True)
    assert np.all(np.isfinite(solve(rest, rig, DEFAULT_BODY, prior=prior).joints_m))
