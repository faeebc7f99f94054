"""silmocap observe: segmentation + centre lines only, a session folder in, observations JSON out.

Runs the automatic stages of 'silmocap run' up to the labelled 2D centre lines, without the
solver, and writes them in the contract's format ("Given centre lines"), which
'silmocap solve' reads and a person can correct by hand. The file is written atomically
(a temporary file renamed over the output): a failed or interrupted run never leaves half a
JSON document. Ctrl-C writes the frames done so far.

Examples:
  silmocap observe session -o observations.json
  silmocap observe session --frames 0:100 --cameras cam0,cam1,cam2 -o first100.json
  silmocap solve --calibration session/calibration.toml --body session/body.toml observations.json
"""
from __future__ import annotations

import argparse
from pathlib import Path


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from .run import add_output_flags, add_session_arguments

    add_session_arguments(parser, output_help="the observations JSON to write (default: ./<session folder name>.observations.json)")
    add_output_flags(parser)


def main(args: argparse.Namespace) -> int:
    import contextlib
    import logging
    import time

    from solver.errors import InputError, SilmocapError
    from solver.observations import Observations, observations_to_json

    from ..log import check_output
    from ..process import progress, sigterm_as_interrupt, write_json_atomic
    from ..stages import ViewSettings, iter_views
    from .run import centerline_api, label_frame, prepare

    logger = logging.getLogger("silmocap.observe")
    session, frames, background = prepare(args)
    out_path = Path(args.output) if args.output else Path.cwd() / f"{Path(args.session).resolve().name}.observations.json"
    if out_path.is_dir():
        raise InputError(str(out_path), "is a folder", "give a file name, e.g. -o observations.json")
    check_output(out_path, force=args.force)  # exists without --force, missing or read-only folder
    CenterlineConfig, Labeller = centerline_api()
    cl_config = CenterlineConfig()
    labeller = Labeller(session.rig, session.body, config=cl_config)
    settings = ViewSettings(background=background, centerline_config=cl_config)
    parts: list[Observations] = []
    t_start = time.perf_counter()

    def write() -> None:
        if not parts:
            return
        doc = observations_to_json(Observations.concatenate(parts))
        doc["fps"] = session.fps
        write_json_atomic(out_path, doc)

    with sigterm_as_interrupt(), progress(len(frames), quiet=args.quiet, desc="observe (starting workers)") as bar:
        try:
            with contextlib.closing(iter_views(session, frames, settings, workers=args.workers)) as frames_views:
                for frame, views in frames_views:
                    if not parts:
                        bar.set_description("observe", refresh=False)  # the workers' start-up is over
                    parts.append(label_frame(labeller, session, frame, views, logger).observations)
                    bar.update(1)
        except KeyboardInterrupt:
            write()
            logger.warning("interrupted: %s holds the %d frames done so far", out_path, len(parts))
            raise
        except SilmocapError as exc:
            # A frame that cannot be decoded mid-way: keep the frames before it, as 'run' does.
            if not parts:
                raise
            write()
            kept = f"{out_path} holds the {len(parts)} frames done so far"
            if isinstance(exc, InputError):
                raise InputError(exc.source, exc.problem, f"{exc.fix}; {kept}" if exc.fix else kept) from None
            raise SilmocapError(f"{exc}; {kept}") from None
    write()
    if not args.quiet:
        elapsed = time.perf_counter() - t_start
        print(f"silmocap observe: {len(parts)} frames -> {out_path} ({elapsed:.1f} s, "
              f"{len(parts) / max(elapsed, 1e-9):.1f} frames/s)")
    return 0
