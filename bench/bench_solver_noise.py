"""Solver accuracy under pixel noise, robust vs paper torso, and solve speed.

Random bodies' poses (mixed postures, data_tools.kinematics.sample_poses) seen by 5 cameras 3-5 m away
at 640x480 with lens distortion (data_tools.synthetic.random_rig defaults), several rigs; Gaussian
noise on every segment end and point, 10 px on the navel guess.

Also: a smooth upright sequence (navel mirror ambiguity; the temporal choice, with and without the
cross-batch ``prior``), the plausibility gate on the automatic observations of a session (``--session
data/sample --observations /tmp/obs_sample.json``, from ``silmocap observe``), and per-call speed.

Command: ``python -m bench solver_noise [--frames=N] [--rigs=R] [--seed=S] [--session=DIR --observations=FILE]``.
"""
from __future__ import annotations

import argparse
import time

import numpy as np

from data_tools.kinematics import forward, sample_poses
from data_tools.synthetic import DEFAULT_BODY, add_noise, exact_observations, random_rig
from data_tools.kinematics import PoseParams, above_floor, limb_axes, rot_x, rot_y, rot_z
from solver import GatingOptions, LimbOptions, SolverOptions, TorsoOptions, sequence_prior, solve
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


def smooth_upright_sequence(rng: np.random.Generator, n: int, fps: float = 30.0) -> PoseParams:
    """``n`` frames of one smooth motion, upright posture (no twist, no lean: the navel's mirror case).

    The bow swings between -10 and 45 deg over 4 s, the body turns and walks slowly; limb angles
    are linearly interpolated between random keyframes every 15 frames (ranges of ``sample_poses``).
    """
    t = np.arange(n) / fps
    deg = np.pi / 180
    ph = rng.uniform(0, 2 * np.pi, 4)
    yaw = rng.uniform(0, 2 * np.pi) + 0.4 * np.sin(2 * np.pi * t / 7 + ph[0])
    Rw = rot_z(yaw) @ rot_x(4 * deg * np.sin(2 * np.pi * t / 5 + ph[1])) @ rot_y(3 * deg * np.sin(2 * np.pi * t / 6 + ph[2]))
    bow = (17.5 + 27.5 * np.sin(2 * np.pi * t / 4 + ph[3])) * deg
    Rc = Rw @ rot_x(-bow)
    lo = np.array([[-40, 5, -60, 10]] * 2 + [[-20, 0, -20, 5]] * 2) * deg
    hi = np.array([[120, 100, 60, 130]] * 2 + [[70, 30, 20, 100]] * 2) * deg
    keys = rng.uniform(lo, hi, (n // 15 + 2, 4, 4))
    kt = np.arange(len(keys)) * 15.0
    frames = np.arange(n, dtype=float)
    angles = np.stack([np.stack([np.interp(frames, kt, keys[:, k, a]) for a in range(4)], -1) for k in range(4)], 1)
    pelvis = np.stack([0.3 * np.sin(t / 3), 0.3 * np.cos(t / 4), np.full(n, 0.82)], -1)
    return above_floor(DEFAULT_BODY, PoseParams(pelvis, Rw, Rc, limb_axes(Rc, Rw, angles)))  # feet on or above z = 0


def _sequence_table(seed: int, n: int = 2400, seeds: int = 3) -> None:
    print(f"\nSmooth upright sequence ({seeds} x {n} frames at 30 fps, 5-camera random rigs), 1 px noise, "
          "10 px on the navel guess; navel error in mm:\n")
    print("| solved as | temporal choice | navel mean | p99 | worst | frames > 50 mm |")
    print("| --- | --- | --- | --- | --- | --- |")
    cases = (("batches of 8", 8, False, False), ("batches of 8", 8, True, False),
             ("batches of 8, prior passed on", 8, True, True), ("one call", n, True, False))
    data = []
    for k in range(seeds):
        rng = np.random.default_rng([seed, 7, k])
        rig = random_rig(rng, 5)
        truth = forward(DEFAULT_BODY, smooth_upright_sequence(rng, n))
        data.append((rig, add_noise(exact_observations(rig, truth), np.random.default_rng([seed, 8, k]), 1.0), truth))
    navel = JOINT_INDEX["navel"]
    for label, batch, temporal, use_prior in cases:
        opts = SolverOptions(torso_options=TorsoOptions(temporal=temporal))
        errs = []
        for rig, obs, truth in data:
            prior = None
            for i in range(0, n, batch):
                poses = solve(obs.select_frames(slice(i, i + batch)), rig, DEFAULT_BODY, options=opts,
                              prior=prior if use_prior else None)
                prior = sequence_prior(poses, prior)
                errs.append(np.linalg.norm(poses.joints_m[:, navel] - truth[i:i + batch, navel], axis=-1))
        e = np.concatenate(errs) * 1000.0
        print(f"| {label} | {'on' if temporal else 'off'} | {np.nanmean(e):.1f} | {np.nanpercentile(e, 99):.0f} | "
              f"{np.nanmax(e):.0f} | {int((e > 50).sum())} of {e.size} |")


def _session_table(session: str, observations: str) -> None:
    import json
    import tomllib
    from pathlib import Path

    from solver import Body, Rig
    from solver.names import JOINTS
    from solver.observations import observations_from_json
    root = Path(session)
    rig = Rig.from_dict(tomllib.loads((root / "calibration.toml").read_text()))
    body = Body.from_dict(tomllib.loads((root / "body.toml").read_text()))
    truth_doc = json.loads((root / "truth" / "joints.json").read_text())
    by_frame = {f["frame"]: [f["joints"][n] for n in JOINTS] for f in truth_doc["frames"]}
    obs = observations_from_json(json.loads(Path(observations).read_text()), source=observations)
    truth = np.array([by_frame[int(f)] for f in obs.frames])
    mirror = [JOINTS.index(n.replace("left", "@").replace("right", "left").replace("@", "right")) for n in JOINTS]
    print(f"\nAutomatic observations {observations} of {session} ({obs.n_frames} frames, solved in batches of 8), "
          "errors in mm over the determined joints:\n")
    print("| gate | determined | mean | p95 | max | joints > 300 mm | of which left/right mirror | NaN with reason |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- |")
    for label, opts in (("off", SolverOptions(gating=GatingOptions(enabled=False))), ("on (default)", SolverOptions())):
        parts = [solve(obs.select_frames(slice(i, i + 8)), rig, body, options=opts) for i in range(0, obs.n_frames, 8)]
        joints = np.concatenate([p.joints_m for p in parts])
        reasons = np.concatenate([p.reasons for p in parts])
        e = np.linalg.norm(joints - truth, axis=-1) * 1000.0
        em = np.linalg.norm(joints - truth[:, mirror], axis=-1) * 1000.0
        fin = e[np.isfinite(e)]
        big = np.nan_to_num(e) > 300
        nan = np.isnan(e)
        print(f"| {label} | {100 * (~nan).mean():.1f} % | {fin.mean():.0f} | {np.percentile(fin, 95):.0f} | {fin.max():.0f} | "
              f"{int(big.sum())} | {int((big & (em < 150)).sum())} | {100 * (reasons[nan] != '').mean():.0f} % |")


def main(argv: list[str]) -> None:
    ap = argparse.ArgumentParser(prog="python -m bench solver_noise")
    ap.add_argument("--frames", type=int, default=4000)
    ap.add_argument("--rigs", type=int, default=4)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--speed-frames", type=int, default=10_000)
    ap.add_argument("--session", default=None, help="session folder with truth/ (e.g. data/sample)")
    ap.add_argument("--observations", default=None, help="observations JSON of that session (silmocap observe)")
    args = ap.parse_args(argv)
    rng = np.random.default_rng(args.seed)
    data = _dataset(rng, args.frames, args.rigs)
    navel = JOINT_INDEX["navel"]
    print(f"{args.frames} frames (mixed postures), {args.rigs} random 5-camera rigs, 640x480, 3-5 m, distorted lenses; "
          "navel guess noise 10 px. Errors in mm over all 15 joints; label = posture label correct.\n")
    print("| noise (px) | torso (limbs: covariance fusion unless said) | mean | p99 | worst | worst of the 14 others | navel mean | navel worst | label ok | NaN joints | gated |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |")
    for sigma in NOISE_PX:
        noisy = [(rig, add_noise(obs, np.random.default_rng([args.seed, int(sigma * 10), k]), sigma), truth, labels)
                 for k, (rig, obs, truth, labels) in enumerate(data)]
        for torso, opts in CONFIGS.items():
            errs, labels_ok, gated = [], [], []
            for rig, obs, truth, labels in noisy:
                poses = solve(obs, rig, DEFAULT_BODY, options=opts)
                errs.append(np.linalg.norm(poses.joints_m - truth, axis=-1))
                labels_ok.append(poses.posture == labels)
                gated.append(poses.diagnostics["joint_gated"])
            e = np.concatenate(errs) * 1000.0
            ok = np.concatenate(labels_ok)
            fin = e[np.isfinite(e)]
            print(f"| {sigma:g} | {torso} | {fin.mean():.2f} | {np.percentile(fin, 99):.1f} | {fin.max():.1f} | "
                  f"{np.nanmax(np.delete(e, navel, axis=1)):.1f} | {np.nanmean(e[:, navel]):.1f} | {np.nanmax(e[:, navel]):.1f} | {100 * ok.mean():.1f} % | "
                  f"{100 * np.isnan(e).mean():.2f} % | {100 * np.concatenate(gated).mean():.2f} % |")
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
    _sequence_table(args.seed)
    if args.session and args.observations:
        _session_table(args.session, args.observations)
    # Per-call cost (CPU time, median of repeats): the pipeline solves batches of ~8 frames.
    print("\nPer-call cost, CPU time (process_time), median of repeats, robust torso:\n")
    print("| frames per call | gate on (default) | gate off |")
    print("| --- | --- | --- |")
    rig0, obs0, _, _ = data[0]
    small = add_noise(obs0, np.random.default_rng(5), 1.0)
    for n, reps in ((1, 200), (8, 100)):
        o = small.select_frames(slice(0, n))
        row = []
        for opts in (SolverOptions(), SolverOptions(gating=GatingOptions(enabled=False))):
            ts = []
            for _ in range(reps):
                t0 = time.process_time()
                solve(o, rig0, DEFAULT_BODY, options=opts)
                ts.append(time.process_time() - t0)
            row.append(f"{1000 * np.median(ts):.1f} ms")
        print(f"| {n} | {row[0]} | {row[1]} |")
    # Speed: one Observations of --speed-frames frames, median of 3 repeats.
    rig, obs, _, _ = data[0]
    reps = -(-args.speed_frames // obs.n_frames)
    big = Observations.concatenate([add_noise(obs, np.random.default_rng(k), 1.0) for k in range(reps)])
    big = big.select_frames(slice(0, args.speed_frames))
    # CPU time (process_time), not wall: on a shared machine the wall time is mostly the others' load.
    print(f"\nSolve speed, {big.n_frames} frames x 5 cameras in one call (CPU time, median of 3):\n")
    print("| torso | CPU seconds | frames per CPU second |")
    print("| --- | --- | --- |")
    for torso, opts in CONFIGS.items():
        times = []
        for _ in range(3):
            t0 = time.process_time()
            solve(big, rig, DEFAULT_BODY, options=opts)
            times.append(time.process_time() - t0)
        t = float(np.median(times))
        print(f"| {torso} | {t:.2f} | {big.n_frames / t:,.0f} |")
    extra = f" --session={args.session} --observations={args.observations}" if args.session and args.observations else ""
    print(f"\ncommand: python -m bench solver_noise --frames {args.frames} --rigs {args.rigs} --seed {args.seed}{extra}")
