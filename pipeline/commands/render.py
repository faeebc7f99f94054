"""silmocap render: a rendered multi-view session with exact ground truth.

Draws a subject (random human proportions), a motion of the named scenario, a camera rig and a
room from one seed; ray casts every frame in every camera and writes a session folder
(calibration.toml, body.toml, videos/ or frames/, background/) plus truth/ (joints.json,
observations.json, masks/). Scenarios: twisted, lateral, upright, tpose, arms_raised,
straight_arms, walk, mixed.

Example:  silmocap render mixed -o data/sample --cameras 4 --frames 60 --seed 7
"""
from __future__ import annotations

import argparse

_SCENARIOS = ("twisted", "lateral", "upright", "tpose", "arms_raised", "straight_arms", "walk", "mixed")


def _size(text: str) -> tuple[int, int]:
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not WIDTHxHEIGHT, e.g. 640x480") from None
    return w, h


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("scenario", choices=_SCENARIOS, help="the motion to render")
    parser.add_argument("-o", "--output", required=True, metavar="SESSION", help="session folder to write")
    parser.add_argument("--cameras", type=int, default=4, help="number of cameras, 2-16 (default 4)")
    parser.add_argument("--frames", type=int, default=90, help="number of frames (default 90)")
    parser.add_argument("--size", type=_size, default=(640, 480), metavar="WxH", help="image size (default 640x480)")
    parser.add_argument("--fps", type=float, default=30.0, help="frame rate (default 30)")
    parser.add_argument("--seed", type=int, default=0, help="random seed: subject, motion, rig, room, noise (default 0)")
    parser.add_argument("--rig", choices=("ring", "scattered"), default="ring", help="camera layout (default ring)")
    parser.add_argument("--frames-format", choices=("mp4", "png"), default="mp4",
                        help="videos/<camera>.mp4 (default) or frames/<camera>/*.png")
    parser.add_argument("--no-shadows", action="store_true", help="no shadows (floor and self)")
    parser.add_argument("--no-noise", action="store_true", help="no sensor noise")
    parser.add_argument("--no-flicker", action="store_true", help="no exposure flicker")
    parser.add_argument("--no-distortion", action="store_true", help="ideal pinhole lenses")
    parser.add_argument("--no-texture", action="store_true", help="flat-coloured room, no textures")
    parser.add_argument("--no-antialias", action="store_true", help="hard subject edges (no sub-pixel coverage)")
    parser.add_argument("--no-camera-response", action="store_true", help="same gain and white balance in every camera")
    parser.add_argument("--no-compression", action="store_true", help="lossless PNG frames (same as --frames-format png)")
    parser.add_argument("--noise-sigma", type=float, default=2.0, help="sensor noise, grey levels (default 2)")
    parser.add_argument("--force", action="store_true", help="replace an existing non-empty output folder")


def main(args: argparse.Namespace) -> int:
    import logging
    import time
    from pathlib import Path

    from tqdm import tqdm

    from data_tools.raycast import Effects
    from data_tools.session_render import RenderOptions, check_target, render_session

    out = Path(args.output)
    check_target(out, args.force)
    effects = Effects(shadows=not args.no_shadows, noise=not args.no_noise, flicker=not args.no_flicker,
                      texture=not args.no_texture, antialias=not args.no_antialias,
                      camera_response=not args.no_camera_response, noise_sigma=args.noise_sigma)
    options = RenderOptions(scenario=args.scenario, n_cameras=args.cameras, n_frames=args.frames, size=args.size,
                            fps=args.fps, seed=args.seed, rig=args.rig, distortion=not args.no_distortion,
                            frames_format="png" if args.no_compression else args.frames_format, effects=effects)
    options.check()
    quiet = bool(getattr(args, "quiet", False))
    t0 = time.perf_counter()
    with tqdm(total=options.n_frames, unit="frame", desc=f"render {args.scenario}", disable=quiet) as bar:
        render_session(out, options, force=args.force, progress=bar.update)
    logging.getLogger(__name__).info("rendered %d frames x %d cameras in %.1f s", options.n_frames,
                                     options.n_cameras, time.perf_counter() - t0)
    if not quiet:
        print(f"wrote {out}")
    return 0
