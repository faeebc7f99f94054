"""silmocap demo: the whole pipeline on the sample session shipped with silmocap.

Runs 'silmocap run' on data/sample (a short rendered session with ground truth), writes
./out/demo.mcap (replaced on every run) and prints the review of the log, compared with the
sample's ground truth. Open out/demo.mcap in Foxglove to see the cameras, masks, centre lines and
the 3D skeleton.

Examples:
  silmocap demo
  silmocap demo --session /tmp/sess -o /tmp/demo.mcap    # after: silmocap render mixed -o /tmp/sess
"""
from __future__ import annotations

import argparse
from pathlib import Path


def sample_session() -> Path:
    """The shipped sample session: ``data/sample`` of the source tree (or $SILMOCAP_SAMPLE)."""
    import os

    env = os.environ.get("SILMOCAP_SAMPLE")
    if env:
        return Path(env)
    return Path(__file__).resolve().parents[2] / "data" / "sample"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from .run import add_output_flags

    parser.add_argument("-o", "--output", default="out/demo.mcap", metavar="OUT.mcap",
                        help="the log to write, replaced on every run (default: out/demo.mcap)")
    parser.add_argument("--session", default=None, metavar="SESSION",
                        help="another session folder instead of the sample (default: data/sample, or $SILMOCAP_SAMPLE)")
    parser.add_argument("--workers", type=int, default=None, help=argparse.SUPPRESS)
    add_output_flags(parser)


def main(args: argparse.Namespace) -> int:
    from solver.errors import InputError

    from ..cli import build_parser

    session = Path(args.session) if args.session else sample_session()
    if not (session / "calibration.toml").is_file():
        raise InputError(str(session), "the sample session is missing", "run 'make sample' to render it (or pass --session)")
    out = Path(args.output)
    out.parent.mkdir(parents=True, exist_ok=True)
    parser = build_parser()
    flags = ["-q"] if args.quiet else []
    run_argv = [*flags, "run", str(session), "-o", str(out), "--force"]
    if args.workers:
        run_argv += ["--workers", str(args.workers)]
    run_args = parser.parse_args(run_argv)
    rc = int(run_args._module.main(run_args) or 0)
    if rc:
        return rc
    review_argv = ["review", str(out)]
    if (session / "truth" / "joints.json").is_file():
        review_argv += ["--truth", str(session)]
    review_args = parser.parse_args(review_argv)
    print()
    rc = int(review_args._module.main(review_args) or 0)
    if not rc and not args.quiet:
        import tomllib

        with open(session / "calibration.toml", "rb") as f:
            cam = next((str(v["name"]) for v in tomllib.load(f).values() if isinstance(v, dict) and "name" in v), "cam0")
        print(f"\nnext: 'silmocap review {out}' (summary), 'silmocap review {out} --frame 10 --overlay {cam} "
              f"-o overlay.png', or open {out} in Foxglove")
    return rc
