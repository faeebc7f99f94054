"""Solver accuracy under pixel noise, robust vs paper torso, and solve speed.

Random bodies' poses (mixed postures, data_tools.kinematics.sample_poses) seen by 5 cameras 3-5 m away
at 640x480 with lens distortion (data_tools.synthetic.random_rig defaults), several rigs; Gaussian
noise on every segment end and point, 10 px on the navel guess.

Command: ``python -m bench solver_noise [--frames N] [--rigs R] [--seed S]``.
"""
from __future__ import annotations

import argparse
import time

import numpy as np

from data_tools.kinematics import forward, sample_poses
from data_tools.synthetic import DEFAULT_BODY, add_noise, exact_observations, random_rig
from solver import LimbOptions, SolverOptions, solve
from solver.names import JOINT_INDEX, POINTS, SEGMENTS
from solver.observations import Observations

NOISE_PX = (0.0, 0.5, 1.0, 2.0)
CONFIGS = {
    "robust": SolverOptions(torso="robust"),
    "paper": SolverOptions(torso="paper"),
    "paper, paper limbs": SolverOptions(torso="paper", limbs=LimbOptions(fusion="paper", reject_outliers=False)),
}


def _dataset(rng: np.random.Generator, frames: int, rigs: int):
    parts = []
    for _ in range(rigs):
        rig = random_rig(rng, 5)
        params, labels = sample_poses(DEFAULT_BODY, frames // rigs, rng, "mixed")
        truth = forward(DEFAULT_BODY, params)
        parts.append((rig, exact_observations(rig, truth), truth, labels))
    return parts


def main(argv: list[str]) -> None:
    ap = argparse.ArgumentParser(prog="python -m bench solver_noise")
    ap.add_argument("--frames", type=int, default=4000)
    ap.add_argument("--rigs", type=int, default=4)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--speed-frames", type=int, default=10_000)
    args = ap.parse_args(argv)
    rng = np.random.default_rng(args.seed)
    data = _dataset(rng, args.frames, args.rigs)
    navel = JOINT_INDEX["navel"]
    print(f"{args.frames} frames (mixed postures), {args.rigs} random 5-camera rigs, 640x480, 3-5 m, distorted lenses; "
          "navel guess noise 10 px. Errors in mm over all 15 joints; label = posture label correct.\n")
    print("| noise (px) | torso (limbs: covariance fusion unless said) | mean | p99 | worst | worst of the 14 others | navel mean | navel worst | label ok | NaN joints |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |")
    for sigma in NOISE_PX:
        noisy = [(rig, add_noise(obs, np.random.default_rng([args.seed, int(sigma * 10), k]), sigma), truth, labels)
                 for k, (rig, obs, truth, labels) in enumerate(data)]
        for torso, opts in CONFIGS.items():
            errs, labels_ok = [], []
            for rig, obs, truth, labels in noisy:
                poses = solve(obs, rig, DEFAULT_BODY, options=opts)
                errs.append(np.linalg.norm(poses.joints_m - truth, axis=-1))
                labels_ok.append(poses.posture == labels)
            e = np.concatenate(errs) * 1000.0
            ok = np.concatenate(labels_ok)
            fin = e[np.isfinite(e)]
            print(f"| {sigma:g} | {torso} | {fin.mean():.2f} | {np.percentile(fin, 99):.1f} | {fin.max():.1f} | "
                  f"{np.nanmax(np.delete(e, navel, axis=1)):.1f} | {np.nanmean(e[:, navel]):.1f} | {np.nanmax(e[:, navel]):.1f} | {100 * ok.mean():.1f} % | "
                  f"{int(np.isnan(e).sum())} |")
    # Robustness: at 1 px, one camera of five swaps the left and right arm labels in every frame.
    print("\nOne camera (of 5) swaps left/right arm labels (segments and wrists) in every frame, 1 px noise:\n")
    print("| limbs | mean | p99 | worst | arm joints mean | views rejected per frame |")
    print("| --- | --- | --- | --- | --- | --- |")
    arms = [JOINT_INDEX[n] for n in ("left_wrist", "left_elbow", "left_shoulder", "right_wrist", "right_elbow", "right_shoulder")]
    swaps = (("left_lower_arm", "right_lower_arm"), ("left_upper_arm", "right_upper_arm"))
    for name, opts in (("outlier rejection (default)", SolverOptions()),
                       ("no rejection", SolverOptions(limbs=LimbOptions(reject_outliers=False)))):
        errs, rej = [], []
        for k, (rig, obs, truth, labels) in enumerate(data):
            o = add_noise(obs, np.random.default_rng([args.seed, 99, k]), 1.0)
            seg, pts = o.segments_px.copy(), o.points_px.copy()
            for a, b in swaps:
                ia, ib = SEGMENTS.index(a), SEGMENTS.index(b)
                seg[:, 2, [ia, ib]] = seg[:, 2, [ib, ia]]
            iw, jw = POINTS.index("left_wrist"), POINTS.index("right_wrist")
            pts[:, 2, [iw, jw]] = pts[:, 2, [jw, iw]]
            poses = solve(Observations(o.cameras, o.frames, seg, pts), rig, DEFAULT_BODY, options=opts)
            errs.append(np.linalg.norm(poses.joints_m - truth, axis=-1))
            rej.append(poses.diagnostics["segment_views_rejected"].sum(1) + poses.diagnostics["point_views_rejected"].sum(1))
        e = np.concatenate(errs) * 1000.0
        print(f"| {name} | {np.nanmean(e):.1f} | {np.nanpercentile(e, 99):.0f} | {np.nanmax(e):.0f} | "
              f"{np.nanmean(e[:, arms]):.1f} | {np.concatenate(rej).mean():.2f} |")
    # Speed: one Observations of --speed-frames frames, median of 3 repeats.
    rig, obs, _, _ = data[0]
    reps = -(-args.speed_frames // obs.n_frames)
    big = Observations.concatenate([add_noise(obs, np.random.default_rng(k), 1.0) for k in range(reps)])
    big = big.select_frames(slice(0, args.speed_frames))
    print(f"\nSolve speed, {big.n_frames} frames x 5 cameras in one call (median of 3):\n")
    print("| torso | seconds | frames/s |")
    print("| --- | --- | --- |")
    for torso, opts in CONFIGS.items():
        times = []
        for _ in range(3):
            t0 = time.perf_counter()
            solve(big, rig, DEFAULT_BODY, options=opts)
            times.append(time.perf_counter() - t0)
        t = float(np.median(times))
        print(f"| {torso} | {t:.2f} | {big.n_frames / t:,.0f} |")
    print(f"\ncommand: python -m bench solver_noise --frames {args.frames} --rigs {args.rigs} --seed {args.seed}")
