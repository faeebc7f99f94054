"""A log's poses as CSV (anipose-like), JSON (frames with joints and reasons) or TRC (OpenSim).

Pure formatting (:func:`to_csv`, :func:`to_json`, :func:`to_trc` return text) plus one atomic
writer (:func:`write_text_atomic`). Units are metres and seconds throughout.

TRC axis mapping: silmocap's world is +Z up, OpenSim's is +Y up. The TRC file holds
``X_osim = X``, ``Y_osim = Z``, ``Z_osim = -Y`` (a rotation of -90 degrees about X, so the frame
stays right-handed and the subject's height is OpenSim's Y). :data:`TRC_AXES` is that matrix.
"""
from __future__ import annotations

import csv
import io
import json
import math
import os
import tempfile
from pathlib import Path

import numpy as np

from solver.names import JOINTS

from .log import check_output, write_error
from .logread import PoseTrack

FORMATS: tuple[str, ...] = ("csv", "json", "trc")

TRC_AXES: np.ndarray = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])
"""(3, 3) rotation world (Z up) -> OpenSim (Y up): ``p_osim = TRC_AXES @ p``."""
TRC_AXES.setflags(write=False)


def _num(v: float, digits: int = 6) -> str:
    return "" if not math.isfinite(v) else f"{v:.{digits}f}"


def frame_rate(track: PoseTrack) -> float:
    """Frames per second from the logged frame times and indices (NaN if fewer than 2 frames).

    The rate is the median of (frame step / time step), so skipped frames do not halve it.
    """
    if track.n_frames < 2:
        return math.nan
    dt = np.diff(track.times_s)
    df = np.diff(track.frames).astype(float)
    ok = (dt > 0) & (df > 0)
    if not np.any(ok):
        return math.nan
    # Log times are whole nanoseconds: round away the 1e-8 relative error they leave.
    return float(f"{np.median(df[ok] / dt[ok]):.6g}")


def to_csv(track: PoseTrack) -> str:
    """CSV text: ``frame,time,status,posture,<joint>_x,<joint>_y,<joint>_z,...``; empty cells for null."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["frame", "time", "status", "posture"] + [f"{j}_{a}" for j in JOINTS for a in "xyz"])
    for i in range(track.n_frames):
        row = [str(int(track.frames[i])), _num(float(track.times_s[i])), track.status[i], track.posture[i] or ""]
        row += [_num(float(v)) for v in track.joints_m[i].reshape(-1)]
        w.writerow(row)
    return buf.getvalue()


def to_json(track: PoseTrack, *, source: str = "") -> str:
    """JSON text in the layout of a rendered session's ``truth/joints.json``, plus status and reasons.

    ``{"joints": [15 names], "fps": 30.0, "units": "m", "source": ..., "frames": [{"frame", "time",
    "status", "posture", "joints": {name: [x, y, z] | null}, "reasons": {name: str}}]}``.
    """
    fps = frame_rate(track)
    frames = []
    for i in range(track.n_frames):
        joints = {}
        reasons = {}
        for j, name in enumerate(JOINTS):
            p = track.joints_m[i, j]
            if np.all(np.isfinite(p)):
                joints[name] = [round(float(v), 6) for v in p]  # micrometres
            else:
                joints[name] = None
                reasons[name] = str(track.reasons[i, j])
        frames.append({"frame": int(track.frames[i]), "time": float(track.times_s[i]), "status": str(track.status[i]),
                       "posture": track.posture[i], "joints": joints, "reasons": reasons})
    head = {"joints": list(JOINTS), "fps": None if math.isnan(fps) else fps, "units": "m",
            "frame": "world, right-handed, +Z up", "source": source}
    # One frame per line: diffable, greppable, and still one JSON document.
    text = json.dumps(head)[:-1] + ', "frames": [\n'
    text += ",\n".join(json.dumps(f) for f in frames)
    return text + "\n]}\n"


def to_trc(track: PoseTrack, *, file_name: str = "poses.trc") -> str:
    """TRC text for OpenSim: metres, Y up (see :data:`TRC_AXES`), empty fields for missing markers.

    ``Frame#`` counts the exported rows from 1; ``Time`` is the logged frame time, seconds.
    ``DataRate`` = ``CameraRate`` = :func:`frame_rate` (30 when it cannot be measured).
    """
    fps = frame_rate(track)
    if not math.isfinite(fps):
        fps = 30.0
    F, M = track.n_frames, len(JOINTS)
    pts = track.joints_m @ TRC_AXES.T  # (F, 15, 3) OpenSim axes
    lines = [
        f"PathFileType\t4\t(X/Y/Z)\t{file_name}",
        "DataRate\tCameraRate\tNumFrames\tNumMarkers\tUnits\tOrigDataRate\tOrigDataStartFrame\tOrigNumFrames",
        f"{fps:.6g}\t{fps:.6g}\t{F}\t{M}\tm\t{fps:.6g}\t{int(track.frames[0]) + 1 if F else 1}\t{F}",
        "Frame#\tTime\t" + "\t".join(f"{n}\t\t" for n in JOINTS).rstrip("\t"),
        "\t\t" + "\t".join(f"X{k}\tY{k}\tZ{k}" for k in range(1, M + 1)),
        "",
    ]
    for i in range(F):
        vals = "\t".join(_num(float(v)) for v in pts[i].reshape(-1))
        lines.append(f"{i + 1}\t{track.times_s[i]:.6f}\t{vals}")
    return "\n".join(lines) + "\n"


def render(track: PoseTrack, fmt: str, *, file_name: str = "", source: str = "") -> str:
    """Text of ``track`` in format ``fmt`` (one of :data:`FORMATS`)."""
    if fmt == "csv":
        return to_csv(track)
    if fmt == "json":
        return to_json(track, source=source)
    if fmt == "trc":
        return to_trc(track, file_name=file_name or "poses.trc")
    raise ValueError(f"unknown format {fmt!r}")


def check_writable(path: Path, *, force: bool) -> None:
    """InputError when ``path`` is a folder, exists without ``force``, or cannot be written there."""
    check_output(path, force=force, example=f"poses{path.suffix or '.csv'}")


def write_bytes_atomic(path: Path, data: bytes, *, force: bool = False) -> None:
    """Write ``data`` to a temporary file beside ``path`` and rename it over ``path``.

    A reader never sees a half-written file, and an interrupted export leaves no partial file.
    """
    path = Path(path)
    check_writable(path, force=force)
    try:
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    except OSError as exc:
        raise write_error(path, exc) from None
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException as exc:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        if isinstance(exc, OSError):
            raise write_error(path, exc) from None
        raise


def write_text_atomic(path: Path, text: str, *, force: bool = False) -> None:
    """:func:`write_bytes_atomic` of UTF-8 text."""
    write_bytes_atomic(path, text.encode("utf-8"), force=force)


__all__ = ["FORMATS", "TRC_AXES", "frame_rate", "to_csv", "to_json", "to_trc", "render", "check_writable",
           "write_bytes_atomic", "write_text_atomic"]
