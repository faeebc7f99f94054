"""silmocap export: a log's poses as CSV, JSON or TRC (OpenSim).

  csv   frame,time,status,posture,<joint>_x,<joint>_y,<joint>_z,... (anipose-like; empty = null)
  json  {"joints": [...], "fps": ..., "frames": [{"frame", "time", "status", "posture",
        "joints": {name: [x, y, z] | null}, "reasons": {name: why}}]}
  trc   OpenSim marker file, metres, Y up: X_osim = X, Y_osim = Z, Z_osim = -Y;
        missing markers are empty fields

Without -o the file is written beside the log (OUT.csv / OUT.json / OUT.trc). An existing file
is not overwritten unless --force is given; the file appears whole or not at all.
Coordinates are metres in the calibration's world frame (right-handed, +Z up) except in TRC.

Examples:
  silmocap export run.mcap                      # -> run.csv
  silmocap export run.mcap -o poses.trc         # OpenSim, format from the suffix
  silmocap export run.mcap -f json -o - | jq '.frames[0]'
"""
from __future__ import annotations

import argparse
from pathlib import Path


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from .run import add_output_flags

    parser.add_argument("log", type=Path, metavar="OUT.mcap", help="a log written by 'silmocap run' or 'solve'")
    parser.add_argument("--format", "-f", choices=("csv", "json", "trc"), default=None,
                        help="output format (default: from the -o suffix, else csv)")
    parser.add_argument("-o", "--output", type=Path, default=None, metavar="FILE",
                        help="output file; '-' = stdout (default: beside the log, its name with the format's suffix)")
    parser.add_argument("--force", action="store_true", help="overwrite an existing output file (default: refuse)")
    add_output_flags(parser)


def main(args: argparse.Namespace) -> int:
    import sys

    from pipeline.export import check_writable, render, write_text_atomic
    from pipeline.logread import read_log
    from solver.errors import InputError

    fmt = args.format
    out: Path | None = args.output
    if fmt is None:
        suffix = "" if out is None else out.suffix.lower().lstrip(".")
        fmt = suffix if suffix in ("csv", "json", "trc") else "csv"
    if out is not None and str(out) != "-" and out.suffix.lower().lstrip(".") not in ("", fmt):
        raise InputError(str(out), f"has suffix {out.suffix!r} but --format is {fmt}",
                         f"name the file .{fmt} or pick the matching --format")
    if out is None:
        out = args.log.with_suffix(f".{fmt}")
    if str(out) != "-":
        check_writable(out, force=args.force)  # fail before reading a long log
    contents = read_log(args.log)
    for w in contents.warnings:
        print(f"silmocap export: warning: {w}", file=sys.stderr)
    name = args.log.with_suffix(f".{fmt}").name if str(out) == "-" else Path(str(out)).name
    text = render(contents.poses, fmt, file_name=name, source=str(args.log))
    if str(out) == "-":
        from pipeline.process import print_lines

        print_lines(text)  # `export LOG -o - | head` is no error
        return 0
    write_text_atomic(out, text, force=args.force)
    if not getattr(args, "quiet", False):
        print(f"silmocap export: {contents.poses.n_frames} frames -> {out} ({fmt})")
    return 0
