"""Glue shared by the commands that write logs: solving in batches, per-frame log records, progress.

Nothing here knows about files except through :class:`pipeline.log.LogWriter`.
"""
from __future__ import annotations

import contextlib
import json
import os
import signal
import sys
import time
from pathlib import Path
from typing import Any, Iterator, Mapping

import numpy as np

from solver.errors import InputError, SilmocapError
from solver.names import JOINTS, LIMBS, POINTS, SEGMENTS

FRAME_DELAY_ENV = "SILMOCAP_TEST_FRAME_DELAY_S"
"""Test hook: seconds to sleep after each logged frame, and a ``wrote frame N`` line on stderr."""


def solver_api():
    """``(solve, SolverOptions)`` of the solver package, or a one-line error if this build lacks it."""
    try:
        from solver import SolverOptions, solve  # type: ignore[attr-defined]
    except ImportError:
        try:
            from solver.solve import SolverOptions, solve  # type: ignore[no-redef]
        except ImportError:
            raise SilmocapError("the solver (solver/solve.py) is not available in this build") from None
    return solve, SolverOptions


def read_json(path: "str | os.PathLike[str]", what: str = "observations") -> Any:
    """A JSON file; :class:`InputError` naming the line and column of a syntax error."""
    path = Path(path)
    if not path.is_file():
        raise InputError(str(path), f"{what} file not found", "check the path")
    try:
        with open(path, "r", encoding="utf-8") as f:
            return json.load(f)
    except json.JSONDecodeError as exc:
        raise InputError(str(path), f"not valid JSON: {exc.msg} at line {exc.lineno}, column {exc.colno}",
                         "fix the JSON there (a missing comma or bracket, usually)") from None
    except UnicodeDecodeError:
        raise InputError(str(path), "is not UTF-8 text", f"give the {what} as a JSON text file") from None


def write_json_atomic(path: Path, doc: Any) -> None:
    """Write JSON to ``path`` through a temporary file in the same folder and ``os.replace``."""
    tmp = path.with_name(f".{path.name}.{os.getpid()}.partial")
    try:
        with open(tmp, "w", encoding="utf-8") as f:
            json.dump(doc, f, separators=(",", ":"))
            f.write("\n")
        os.replace(tmp, path)
    except OSError as exc:
        raise InputError(str(path), f"cannot be written: {exc.strerror or exc}",
                         "free some disk space or choose another folder with -o") from None
    finally:
        tmp.unlink(missing_ok=True)


def print_lines(text: str) -> None:
    """Print ``text`` to stdout; a reader that stopped early (``silmocap review LOG | head``) is no error.

    Python raises BrokenPipeError when the pipe's reader has gone; the rest of the output is
    dropped silently (stdout is pointed at /dev/null so the interpreter's final flush does not
    complain either), as ``cat`` or ``grep`` do.
    """
    try:
        sys.stdout.write(text if text.endswith("\n") else text + "\n")
        sys.stdout.flush()
    except BrokenPipeError:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        os.close(devnull)


@contextlib.contextmanager
def sigterm_as_interrupt() -> Iterator[None]:
    """Treat SIGTERM like Ctrl-C inside the block, so ``kill PID`` also leaves a finished log."""
    def handler(signum, frame):  # noqa: ARG001
        raise KeyboardInterrupt

    try:
        previous = signal.signal(signal.SIGTERM, handler)
    except ValueError:  # not the main thread
        yield
        return
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


def progress(total: int, *, quiet: bool, desc: str, unit: str = "frame"):
    """A tqdm bar on stderr (frames done, frames/s, time left); disabled when quiet or not a TTY."""
    from tqdm import tqdm

    class _Bar(tqdm):
        # No monitor thread (tqdm starts one per process, even for a disabled bar): 'run' forks
        # its workers after the bar exists, and a process should fork with no other thread alive.
        monitor_interval = 0

    disable = quiet or not sys.stderr.isatty()
    return _Bar(total=total, desc=desc, unit=unit, disable=disable, dynamic_ncols=True, leave=False)


_AXIS_NAMES = (("segment_", SEGMENTS), ("point_", POINTS), ("limb_", LIMBS), ("joint_", JOINTS))


def _named(key: str, value: Any, depth: int = 0) -> Any:
    """An array as nested objects named after what its axes index, where the key says so.

    ``segment_*`` (8, ...) -> by segment name, ``point_*`` (5, ...) -> by point, ``limb_*`` (4, ...)
    -> by limb (a second axis of 3 -> the limb's end / middle / root joint), ``joint_*`` (15, ...)
    -> by joint, a last axis of 3 of a ``*_m`` key -> x, y, z; other axes stay lists. Named
    fields plot in Foxglove (``/metrics.solver.segment_views.left_lower_arm``) and flatten to
    dotted names in :mod:`pipeline.logread`.
    """
    if not isinstance(value, list):
        return value
    n = len(value)
    names: "tuple[str, ...] | None" = None
    if depth == 0:
        names = next((nm for prefix, nm in _AXIS_NAMES if key.startswith(prefix) and len(nm) == n), None)
    elif depth == 1 and key.startswith("limb_") and n == 3:
        names = ("end", "middle", "root")
    if names is None and n == 3 and key.endswith("_m") and all(not isinstance(v, list) for v in value):
        names = ("x", "y", "z")
    if names is None:
        return [_named(key, v, depth + 1) for v in value] if any(isinstance(v, list) for v in value) else value
    return {nm: _named(key, v, depth + 1) for nm, v in zip(names, value)}


def frame_diagnostics(diagnostics: Mapping[str, np.ndarray], i: int) -> dict[str, Any]:
    """Frame ``i``'s slice of a :class:`solver.pose.Poses` diagnostics mapping, axes named (see :func:`_named`)."""
    out: dict[str, Any] = {}
    for k, v in diagnostics.items():
        try:
            value = np.asarray(v)[i]
        except (IndexError, TypeError, ValueError):
            continue
        if isinstance(value, np.ndarray):
            value = value.tolist()
        elif hasattr(value, "item"):
            value = value.item()
        out[k] = _named(k, value)
    return out


def frame_delay_hook(frame: int) -> None:
    """The :data:`FRAME_DELAY_ENV` test hook (no-op unless the variable is set)."""
    delay = os.environ.get(FRAME_DELAY_ENV)
    if delay:
        print(f"wrote frame {frame}", file=sys.stderr, flush=True)
        time.sleep(float(delay))


class Timer:
    """Accumulates wall-time per stage name, seconds."""

    def __init__(self) -> None:
        self.totals: dict[str, float] = {}

    @contextlib.contextmanager
    def __call__(self, stage: str) -> Iterator[None]:
        t0 = time.perf_counter()
        try:
            yield
        finally:
            self.totals[stage] = self.totals.get(stage, 0.0) + time.perf_counter() - t0


__all__ = ["solver_api", "read_json", "write_json_atomic", "print_lines", "sigterm_as_interrupt", "progress",
           "frame_diagnostics", "frame_delay_hook", "Timer", "FRAME_DELAY_ENV"]
