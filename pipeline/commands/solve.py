"""silmocap solve: the closed-form solver alone, on given centre lines.

Reads centre lines in the contract's JSON ("Given centre lines": marked by hand, or written by
'silmocap observe'), solves every frame and writes an MCAP log: /pose (the contract's message),
/skeleton, /tf, the cameras' calibrations and /metrics.

Every input is checked before anything is written: a camera the calibration lacks, a bad
body.toml, malformed JSON, a segment whose two ends coincide are one line and exit status 2,
and no output file.

Examples:
  silmocap solve --calibration session/calibration.toml --body session/body.toml \\
      session/truth/observations.json -o poses.mcap
  silmocap observe session -o obs.json     # then correct obs.json by hand, and:
  silmocap solve --calibration session/calibration.toml --body session/body.toml obs.json --force
"""
from __future__ import annotations

import argparse
from pathlib import Path


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from .run import add_output_flags

    parser.add_argument("observations", metavar="OBSERVATIONS.json",
                        help="centre lines per frame and camera (the contract's JSON; pixels of the raw image)")
    g = parser.add_argument_group("inputs (required)")
    g.add_argument("--calibration", required=True, metavar="C.toml",
                   help="camera calibration, anipose layout ([cam_0], [cam_1], ...; metres, pixels)")
    g.add_argument("--body", required=True, metavar="B.toml", help="the subject's dimensions ([body], metres)")
    g = parser.add_argument_group("output")
    g.add_argument("-o", "--output", metavar="OUT.mcap",
                   help="the MCAP log to write (default: ./<OBSERVATIONS name>.mcap, in the current folder)")
    g.add_argument("--force", action="store_true", help="replace OUT.mcap if it exists (default: refuse)")
    g = parser.add_argument_group("method")
    g.add_argument("--torso", choices=("robust", "paper"), default="robust",
                   help="torso method: robust = tolerant of noisy centre lines, paper = the paper's exact "
                        "closed form (default: robust)")
    g.add_argument("--fps", type=float, default=None, metavar="F",
                   help="frames per second for the log times (default: the JSON's \"fps\", else "
                        "calibration.toml [metadata] fps, else 30)")
    parser.add_argument("--batch", type=int, default=256, help=argparse.SUPPRESS)
    add_output_flags(parser)


def main(args: argparse.Namespace) -> int:
    import logging
    import sys
    import time

    from solver.errors import InputError
    from solver.observations import observations_from_json

    from ..log import LogWriter, check_output, write_errors
    from ..process import (Timer, frame_delay_hook, frame_diagnostics, progress, read_json, sigterm_as_interrupt,
                           solver_api)
    from ..session import DEFAULT_FPS, calibration_fps, frame_time_ns, load_body, load_rig

    logger = logging.getLogger("silmocap.solve")
    obs_path = Path(args.observations)
    out_path = Path(args.output) if args.output else Path.cwd() / (obs_path.stem + ".mcap")
    check_output(out_path, force=args.force)
    # Every input is read and checked before the log is opened.
    rig, cal_text = load_rig(Path(args.calibration))
    body, body_text = load_body(Path(args.body))
    size_mb = obs_path.stat().st_size / 1e6 if obs_path.is_file() else 0.0
    if size_mb > 5 and not args.quiet and sys.stderr.isatty():
        # Reading and checking a long file takes seconds before the progress bar can start.
        print(f"silmocap solve: reading {obs_path} ({size_mb:.0f} MB) ...", file=sys.stderr, flush=True)
    doc = read_json(obs_path)
    obs = observations_from_json(doc, source=str(obs_path), cameras=rig.names)
    if obs.n_frames == 0:
        raise InputError(str(obs_path), "holds no frames", "write at least one {\"frame\": N, \"views\": {...}}")
    _warn_outside_images(obs, rig, obs_path, logger)
    doc_fps = doc.get("fps") if isinstance(doc, dict) else None
    doc_fps = float(doc_fps) if isinstance(doc_fps, (int, float)) and not isinstance(doc_fps, bool) and doc_fps > 0 else None
    fps = args.fps if args.fps is not None else (doc_fps or calibration_fps(Path(args.calibration)) or DEFAULT_FPS)
    if not fps > 0:
        raise InputError("--fps", f"{fps} is not a positive frame rate", "give frames per second, e.g. --fps 30")
    solve, SolverOptions = solver_api()
    options = SolverOptions(torso=args.torso)
    meta = {"command": "solve", "observations": str(obs_path), "calibration": str(args.calibration),
            "body": str(args.body), "torso": args.torso, "fps": f"{fps:g}", "cameras": ",".join(obs.cameras),
            "frames": str(obs.n_frames)}
    timer = Timer()
    t_start = time.perf_counter()
    with write_errors(out_path):  # the disk full mid-way: one line, not a traceback
        with sigterm_as_interrupt(), LogWriter(out_path, rig=rig, force=args.force, metadata=meta,
                                               attachments={"calibration.toml": cal_text, "body.toml": body_text}) as out, \
                progress(obs.n_frames, quiet=args.quiet, desc="solve") as bar:
            # The robust torso chooses the navel's mirror candidate over consecutive frames; the
            # prior carries that choice from one batch to the next (solver.sequence_prior).
            from solver import sequence_prior

            prior = None
            try:
                for start in range(0, obs.n_frames, max(1, args.batch)):
                    part = obs.select_frames(slice(start, start + max(1, args.batch)))
                    t0 = time.perf_counter()
                    poses = solve(part, rig, body, options=options, prior=prior)
                    prior = sequence_prior(poses, prior)
                    per_frame = (time.perf_counter() - t0) / max(1, part.n_frames)
                    timer.totals["solve"] = timer.totals.get("solve", 0.0) + per_frame * part.n_frames
                    for i in range(poses.n_frames):
                        frame = int(poses.frames[i])
                        t_ns = frame_time_ns(frame, fps)
                        with timer("log"):
                            out.write_pose(frame, t_ns, poses.joints_m[i], poses.reasons[i], poses.posture[i])
                            out.write_metrics(frame, t_ns, {"timings_s": {"solve": per_frame},
                                                            "solver": frame_diagnostics(poses.diagnostics, i)})
                            out.end_frame()
                        bar.update(1)
                        frame_delay_hook(frame)
            except KeyboardInterrupt:
                logger.warning("interrupted: %s holds the %d frames solved so far", out_path, out.frames_written)
                raise
    elapsed = time.perf_counter() - t_start
    if not args.quiet:
        print(f"silmocap solve: {out.frames_written} frames -> {out_path} "
              f"({elapsed:.2f} s; solve {timer.totals.get('solve', 0.0):.2f} s, log {timer.totals.get('log', 0.0):.2f} s)")
    return 0


def _warn_outside_images(obs, rig, source: Path, logger) -> None:
    """Warn when many given points lie outside their camera's image.

    Centre lines marked at another resolution (a 1920x1080 export of 640x480 videos) or for the
    wrong camera are still solved, with confident nonsense; a few points just off the border are
    normal (a limb leaving the picture).
    """
    import numpy as np

    bad = []
    for c, name in enumerate(obs.cameras):
        w, h = rig[name].size
        pts = np.concatenate([obs.segments_px[:, c].reshape(-1, 2), obs.points_px[:, c].reshape(-1, 2)])
        pts = pts[np.all(np.isfinite(pts), axis=1)]
        if pts.shape[0] < 10:
            continue
        margin = 0.1 * max(w, h)
        outside = (pts[:, 0] < -margin) | (pts[:, 0] > w + margin) | (pts[:, 1] < -margin) | (pts[:, 1] > h + margin)
        if outside.mean() > 0.2:
            bad.append(f"{name} {100 * outside.mean():.0f}% (up to {pts[:, 0].max():.0f}, {pts[:, 1].max():.0f} px "
                       f"in a {w}x{h} image)")
    if bad:
        logger.warning("%s: many points lie outside their camera's image: %s; were they marked at another "
                       "resolution, or for another camera?", source, "; ".join(bad))
