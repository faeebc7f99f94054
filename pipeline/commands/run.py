"""silmocap run: the automatic pipeline on a session folder, videos in, an MCAP log out.

Loads and checks the session (calibration.toml, body.toml, videos/ or frames/, background/),
then for every frame: decodes every camera, segments the subject, extracts and labels the limb
centre lines, solves the 15 joints in closed form and writes the log: /pose (the contract's
message), /skeleton, /tf, calibrations, /<camera>/mask, /<camera>/annotations, /metrics (and
/<camera>/image with --images, /hull with --hull-check). Open the log in Foxglove, or read it
with 'silmocap review'.

Ctrl-C (or SIGTERM) stops the run and leaves a finished log of every frame done so far; a
killed run leaves a log readable up to about its last second.

Exit status: 0 done, 2 bad input (one line naming the file and the fix), 130 interrupted.

Examples:
  silmocap run data/sample -o sample.mcap
  silmocap run session --frames 100:400 --cameras cam0,cam2,cam3 --images --force
  silmocap run session --hull-check -o checked.mcap && silmocap review checked.mcap
"""
from __future__ import annotations

import argparse
import importlib.util
from pathlib import Path


def _has_hull() -> bool:
    try:
        return importlib.util.find_spec("pipeline.hull") is not None
    except (ImportError, ValueError):  # pragma: no cover
        return False


def add_output_flags(parser: argparse.ArgumentParser) -> None:
    """``-q`` / ``-v`` also after the command name (``silmocap run S -q``), as well as before it."""
    g = parser.add_argument_group("messages")
    g.add_argument("-q", "--quiet", action="store_true", default=argparse.SUPPRESS,
                   help="no progress bar and no closing summary; warnings and errors only")
    g.add_argument("-v", "--verbose", action="count", default=argparse.SUPPRESS,
                   help="more log output (-vv for debug)")


def add_session_arguments(parser: argparse.ArgumentParser, *, output_help: str) -> None:
    """Options shared by 'run' and 'observe'."""
    parser.add_argument("session", metavar="SESSION",
                        help="the session folder: calibration.toml, body.toml, videos/ or frames/, optional background/")
    g = parser.add_argument_group("output")
    g.add_argument("-o", "--output", metavar="FILE", help=output_help)
    g.add_argument("--force", action="store_true", help="replace the output if it exists (default: refuse)")
    g = parser.add_argument_group("what to process")
    g.add_argument("--frames", metavar="START:STOP",
                   help="frame indices to process, a Python slice: 100:400, 50:, :-10 (default: all)")
    g.add_argument("--cameras", metavar="A,B,...",
                   help="comma-separated camera names to use (default: every camera of calibration.toml)")
    g.add_argument("--background", choices=("plate", "median", "mog2", "knn"),
                   help="background model: plate = background/<camera>.png; median = temporal median of up to "
                        "31 frames; mog2, knn = OpenCV's adaptive models (default: plate when background/ has "
                        "every camera, else median)")
    g = parser.add_argument_group("speed")
    g.add_argument("--workers", type=int, default=2, metavar="N",
                   help="processes for decoding, segmentation and centre lines (default: 2, one per core; "
                        "1 = everything in this process, quicker for very short runs)")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_session_arguments(parser, output_help="the MCAP log to write (default: ./<session folder name>.mcap)")
    g = parser.add_argument_group("method and log content")
    g.add_argument("--torso", choices=("robust", "paper"), default="robust",
                   help="torso method: robust = tolerant of noisy centre lines, paper = the paper's exact "
                        "closed form (default: robust)")
    g.add_argument("--images", action="store_true",
                   help="also log every camera image as JPEG (~25-40 KiB per image at 640x480; default: masks only)")
    if _has_hull():
        g.add_argument("--hull-check", action="store_true",
                       help="carve a visual hull from the masks (open3d, ~0.3 s per frame) and score the "
                            "skeleton against it (topics /hull, /hull/score)")
    g.add_argument("--fps", type=float, default=None, metavar="F",
                   help="frames per second for the log times (default: the videos' rate; image sequences: "
                        "calibration.toml [metadata] fps, else 30)")
    g.add_argument("--no-temporal", action="store_true",
                   help="log the solver's per-frame joints as they are: no temporal pass (default: gross "
                        "outliers removed against the neighbouring frames and gaps of up to --max-gap filled, "
                        "listed under 'filled' in /pose; each frame is written ~0.4 s of frames later)")
    g.add_argument("--no-swap-repair", action="store_true",
                   help="keep the labeller's left / right of the arms as they are (default: an arm pair whose "
                        "joints each sit where the other side's just were, farther than they could have moved, "
                        "is exchanged back; listed in /metrics as left_right_exchanged)")
    g.add_argument("--max-gap", type=float, default=None, metavar="SECONDS",
                   help="longest run of undetermined frames the temporal pass fills by interpolation "
                        "(default: 0.2; 0 = remove outliers only, fill nothing)")
    g.add_argument("--no-silhouette-check", action="store_true",
                   help="log the solver's limbs without checking them against the silhouettes (default: a "
                        "limb whose axis projects outside some view's silhouette is re-solved without that "
                        "view's suspect observation, or logged as null with the reason; docs/silhouette.md)")
    g.add_argument("--no-silhouette-repair", action="store_true",
                   help="with the silhouette check: null the limbs that fail it without trying to repair them")
    g.add_argument("--batch", type=int, default=16, metavar="N",
                   help="frames solved together by the vectorised solver (default: 16). Batches are "
                        "counted from the first frame, never cut short by timing, so a run's result does "
                        "not depend on the machine's load; larger = more frames lost to a crash, slightly "
                        "faster")
    add_output_flags(parser)


def prepare(args: argparse.Namespace):
    """Session, frame range and background kind of 'run' / 'observe' options (all checked)."""
    import logging

    from solver.errors import InputError

    from ..session import load_session, parse_frame_range

    cameras = None
    if args.cameras:
        cameras = tuple(c.strip() for c in args.cameras.split(",") if c.strip())
        if len(set(cameras)) != len(cameras):
            raise InputError("--cameras", f"{args.cameras!r} names a camera twice", "name each camera once")
    session = load_session(args.session, cameras=cameras)
    if len(session.cameras) < 2:
        # One view cannot place anything in 3D (every joint would be null); observe's 2D centre
        # lines of one camera can still be useful to mark by hand.
        what = f"--cameras {args.cameras}" if args.cameras else str(session.calibration_path)
        if getattr(args, "command", "run") == "observe":
            logging.getLogger("silmocap").warning("%s: only camera %s; 'silmocap solve' needs at least 2 views per joint",
                                                  what, session.cameras[0])
        else:
            raise InputError(what, f"selects only camera {session.cameras[0]!r}; every joint needs at least 2 views",
                             "give 2 or more cameras (calibrated, with videos or frames)")
    frames = parse_frame_range(args.frames, session.n_frames)
    background = args.background
    missing = [c for c in session.cameras if c not in session.backgrounds]
    if background is None:
        background = "median" if missing else "plate"
    elif background == "plate" and missing:
        raise InputError(str(Path(args.session) / "background"), f"no background image of camera {missing[0]!r}",
                         f"add background/{missing[0]}.png (the empty scene), or choose --background median")
    if args.workers < 1:
        raise InputError("--workers", f"{args.workers} workers", "give 1 or more")
    max_gap = getattr(args, "max_gap", None)
    if max_gap is not None and not (max_gap >= 0 and max_gap < 60):
        raise InputError("--max-gap", f"{max_gap} seconds", "give the longest gap to fill in seconds, e.g. --max-gap 0.2 (0 = none)")
    if getattr(args, "fps", None) is not None and not args.fps > 0:
        raise InputError("--fps", f"{args.fps} is not a positive frame rate", "give frames per second, e.g. --fps 30")
    return session, frames, background


def centerline_api():
    """``(CenterlineConfig, Labeller)``, or a one-line error if this build lacks the labeller."""
    from solver.errors import SilmocapError

    try:
        from centerline import CenterlineConfig, Labeller  # type: ignore[attr-defined]
    except ImportError:
        try:
            from centerline import CenterlineConfig
            from centerline.label import Labeller  # type: ignore[no-redef]
        except ImportError:
            raise SilmocapError("the centre-line labeller (centerline.Labeller) is not available in this build") from None
    return CenterlineConfig, Labeller


SILHOUETTE_BLOCK = 2
"""Pixels per block side of the views' outside-distance maps (:func:`pipeline.stages.outside_map`):
~0.5 ms per 640x480 view in the workers; the check's tolerance grows by ``block * sqrt(2)`` px."""


def swap_options(args: argparse.Namespace):
    """The left / right repair's options of 'run' (None = off)."""
    if getattr(args, "no_swap_repair", False):
        return None
    from solver.temporal import SwapOptions

    return SwapOptions()


def silhouette_options(args: argparse.Namespace):
    """The silhouette check's options of 'run' (None = off)."""
    if getattr(args, "no_silhouette_check", False):
        return None
    from solver.silhouette import SilhouetteOptions

    return SilhouetteOptions(variants=()) if getattr(args, "no_silhouette_repair", False) else SilhouetteOptions()


def label_frame(labeller, session, frame: int, views, logger):
    """The labeller's FrameObservation of one frame; a labeller failure drops the frame's views (with a warning)."""
    try:
        return labeller.label(frame, [v.features for v in views])
    except Exception as exc:  # noqa: BLE001 - one odd frame must not stop a long run
        import types

        import numpy as np

        from solver.observations import Observations

        logger.warning("frame %d: labelling failed (%s: %s); frame left unobserved", frame, type(exc).__name__, exc)
        logger.debug("labelling traceback", exc_info=True)
        return types.SimpleNamespace(observations=Observations.empty(session.rig.names, np.array([frame])), views=(),
                                     labels=(), cost=float("nan"), reasons=(f"labelling failed: {type(exc).__name__}: {exc}",))


def main(args: argparse.Namespace) -> int:
    import contextlib
    import logging
    import time

    from solver.errors import InputError, SilmocapError

    from ..log import LogWriter, check_output, write_errors
    from ..process import progress, sigterm_as_interrupt, solver_api
    from ..stages import ViewSettings, iter_views
    from ..runner import FrameWriter

    logger = logging.getLogger("silmocap.run")
    session, frames, background = prepare(args)
    out_path = Path(args.output) if args.output else Path.cwd() / f"{Path(args.session).resolve().name}.mcap"
    check_output(out_path, force=args.force)
    hull_check = bool(getattr(args, "hull_check", False))
    solve, SolverOptions = solver_api()
    CenterlineConfig, Labeller = centerline_api()
    fps = args.fps or session.fps
    temporal = None
    if not getattr(args, "no_temporal", False):
        from solver.temporal import TemporalOptions

        temporal = TemporalOptions() if args.max_gap is None else TemporalOptions(max_gap_s=args.max_gap)
    silhouette = silhouette_options(args)
    swaps = swap_options(args)
    cl_config = CenterlineConfig()
    labeller = Labeller(session.rig, session.body, config=cl_config)
    settings = ViewSettings(background=background, images=args.images, masks=hull_check, centerline_config=cl_config,
                            outside_block=SILHOUETTE_BLOCK if silhouette is not None else 0)
    meta = {"command": "run", "session": str(Path(args.session).resolve()), "frames": f"{frames.start}:{frames.stop}",
            "cameras": ",".join(session.cameras), "background": background, "torso": args.torso, "fps": f"{fps:g}",
            "images": str(bool(args.images)).lower(), "hull_check": str(hull_check).lower(), "workers": str(args.workers),
            "temporal": "off" if temporal is None else f"max_gap_s={temporal.max_gap_s:g}",
            "silhouette_check": "off" if silhouette is None else ("check" if not silhouette.variants else "repair"),
            "swap_repair": "off" if swaps is None else ",".join(swaps.pairs)}
    for i, w in enumerate(session.warnings):
        meta[f"warning_{i}"] = w
    t_start = time.perf_counter()
    with write_errors(out_path):  # the disk full mid-way: one line, not a traceback
        with sigterm_as_interrupt(), \
                LogWriter(out_path, rig=session.rig, force=args.force, metadata=meta,
                          attachments={"calibration.toml": session.calibration_text, "body.toml": session.body_text}) as out, \
                progress(len(frames), quiet=args.quiet, desc="run (starting workers)") as bar:
            writer = FrameWriter(out, session, fps, solve=solve, options=SolverOptions(torso=args.torso),
                                 hull_check=hull_check, progress=bar, temporal=temporal, silhouette=silhouette,
                                 swaps=swaps, fills=_fill_options(temporal))
            try:
                # closing(): the worker processes stop as soon as the loop ends, also on an exception.
                with contextlib.closing(iter_views(session, frames, settings, workers=args.workers)) as frames_views:
                    for frame, views in frames_views:
                        if frame == frames.start:
                            bar.set_description("run", refresh=False)  # the workers' start-up is over
                            writer.mark()
                        t0 = time.perf_counter()
                        fo = label_frame(labeller, session, frame, views, logger)
                        writer.add(frame, views, fo, label_s=time.perf_counter() - t0)
                        if len(writer.pending) >= max(1, args.batch):
                            writer.flush()
                writer.finish()
            except KeyboardInterrupt:
                writer.finish()  # the frames already labelled are solved and kept
                logger.warning("interrupted: %s holds the %d frames done so far", out_path, out.frames_written)
                raise
            except SilmocapError as exc:
                writer.finish()
                if not out.frames_written:
                    raise
                kept = f"{out_path} holds the {out.frames_written} frames done so far"
                if isinstance(exc, InputError):
                    raise InputError(exc.source, exc.problem, f"{exc.fix}; {kept}" if exc.fix else kept) from None
                raise SilmocapError(f"{exc}; {kept}") from None
    elapsed = time.perf_counter() - t_start
    if not args.quiet:
        import resource

        n = out.frames_written
        own, children = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
        print(f"silmocap run: {n} frames -> {out_path} ({elapsed:.1f} s, {n / max(elapsed, 1e-9):.1f} frames/s)")
        print("  " + writer.summary())
        # On shared cores the wall time includes waiting for a core; the CPU time does not.
        print(f"  CPU s (user + system, start-up included): main process {own.ru_utime + own.ru_stime:.1f}, "
              f"worker processes {children.ru_utime + children.ru_stime:.1f}")
    return 0


def _fill_options(temporal: "object | None") -> "object | None":
    """The fill check (:mod:`solver.fills`) that goes with the temporal pass (None without it)."""
    if temporal is None:
        return None
    from solver.fills import FillOptions

    return FillOptions()
