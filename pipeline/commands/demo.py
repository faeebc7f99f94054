"""silmocap demo: (being written)."""
from __future__ import annotations

import argparse


def add_arguments(parser: argparse.ArgumentParser) -> None:
    pass


def main(args: argparse.Namespace) -> int:
    from solver.errors import SilmocapError

    raise SilmocapError("'silmocap demo' is not available in this build yet")
