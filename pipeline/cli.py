"""The ``silmocap`` command line: one entry point, a subcommand per stage.

Each subcommand lives in ``pipeline/commands/<name>.py`` with ``add_arguments(parser)`` and
``main(args) -> int``; heavy imports stay inside ``main`` so ``--help`` is fast. Only this module
configures logging; a :class:`solver.errors.SilmocapError` becomes one line and exit status 2.
"""
from __future__ import annotations

import argparse
import importlib
import logging
import sys

COMMANDS: dict[str, str] = {
    "run": "the automatic pipeline on a session folder: videos in, an MCAP log out",
    "observe": "segmentation + centre lines only: a session folder in, observations.json out",
    "solve": "the closed-form solver alone on given centre lines (observations.json)",
    "review": "what a log holds, frame by frame: summary, one frame, plots, overlays, truth",
    "export": "a log's poses as CSV, JSON or TRC (OpenSim)",
    "render": "a rendered multi-view session with exact ground truth",
    "demo": "the whole pipeline on the sample session shipped with silmocap",
}


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="silmocap",
        description="Markerless multi-camera motion capture from silhouettes (closed-form, no training, no GPU).",
        epilog="Run 'silmocap COMMAND --help' for a command's options.",
    )
    parser.add_argument("-v", "--verbose", action="count", default=0, help="more log output (-vv for debug)")
    parser.add_argument("-q", "--quiet", action="store_true", help="no progress bars, warnings and errors only")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for name, summary in COMMANDS.items():
        module = importlib.import_module(f"pipeline.commands.{name}")
        p = sub.add_parser(name, help=summary, description=(module.__doc__ or summary).strip(),
                           formatter_class=argparse.RawDescriptionHelpFormatter)
        module.add_arguments(p)
        p.set_defaults(_module=module)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    level = logging.WARNING if args.quiet else (logging.INFO if args.verbose <= 1 else logging.DEBUG)
    logging.basicConfig(level=level, format="silmocap: %(levelname)s: %(message)s")
    from solver.errors import SilmocapError

    try:
        return int(args._module.main(args) or 0)
    except SilmocapError as exc:
        print(f"silmocap {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"silmocap {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
