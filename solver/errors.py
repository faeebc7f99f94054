"""The project's one exception root, for mistakes in a user's input.

A frame the method cannot solve is *not* an error: it is a value with a reason (see
:class:`solver.pose.Poses`). Exceptions here are for input a person must fix; each message
names the file (when known), what was expected, what was found and what to do.
"""
from __future__ import annotations


class SilmocapError(Exception):
    """Root of every error the command line reports as one line and a non-zero exit."""


class InputError(SilmocapError):
    """A user's input is wrong: ``source`` names the file, ``problem`` what is wrong, ``fix`` what to do."""

    def __init__(self, source: str, problem: str, fix: str = "") -> None:
        self.source = str(source)
        self.problem = problem
        self.fix = fix
        msg = f"{self.source}: {problem}"
        if fix:
            msg += f"; {fix}"
        super().__init__(msg)


__all__ = ["SilmocapError", "InputError"]
