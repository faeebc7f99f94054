"""Writing a run's MCAP log: ``/pose`` per CONTRACT.md plus Foxglove topics for review.

Topics (see docs/pipeline.md for the table):

``/pose``                  JSON (jsonschema ``silmocap.Pose``), the contract's message, one per frame
``/metrics``               JSON (jsonschema ``silmocap.Metrics``): solver residuals, per-stage timings
``/skeleton``              ``foxglove.SceneUpdate``: limb lines, joint spheres, chest / waist triangles
``/tf``                    ``foxglove.FrameTransforms``: ``world`` -> each camera
``/<camera>/calibration``  ``foxglove.CameraCalibration`` (``plumb_bob``), frame_id = camera
``/<camera>/mask``         ``foxglove.CompressedImage`` (png, 0 / 255)
``/<camera>/image``        ``foxglove.CompressedImage`` (jpeg; only when asked)
``/<camera>/annotations``  ``foxglove.ImageAnnotations``: centre lines, end points, labels, reprojection
``/hull``                  ``foxglove.PointCloud`` (only with a hull check)
``/hull/score``            JSON: the hull check's scores

Every message of a frame carries that frame's log time (its time from the session's start, ns).
A metadata record ``silmocap`` holds the version and options; calibration.toml and body.toml are
attachments.

Durability. The log is written in chunks, and the chunk in progress is closed and flushed to the
OS about once a second (wall time) and after the first frame, so a process killed outright
(SIGKILL, power cut of the process) leaves a file whose every closed chunk is readable: all but
about the last second of frames (read it with :mod:`pipeline.logread`, which streams a file that
has no footer, or turn it into a finished file with :func:`recover`). Ctrl-C and exceptions
finish the file properly (summary, footer) with every frame written so far.

Replacing an existing output (``force``). The new log is first written under a hidden temporary
name in the output's folder (``.NAME.<pid>.partial``) and renamed over the output (``os.replace``,
atomic on POSIX) as soon as its first frame is on disk; the writer keeps writing into the same,
now renamed, file. So an existing output is never destroyed by a run that fails before
producing a frame (bad input, a crash while starting), and from the first frame on the output
path holds the new, growing log, readable at any moment. A run killed before its first frame
leaves the old output untouched and a stray ``.partial`` file.
"""
from __future__ import annotations

import contextlib
import errno
import functools
import itertools
import json
import logging
import math
import os
import struct
import time
import zlib
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterator, Mapping, Sequence

import numpy as np

from solver.camera import Rig
from solver.errors import InputError
from solver.names import BONES, JOINT_INDEX, JOINTS, POSTURES

log = logging.getLogger(__name__)

POSE_TOPIC = "/pose"
METRICS_TOPIC = "/metrics"
SKELETON_TOPIC = "/skeleton"
TF_TOPIC = "/tf"
HULL_TOPIC = "/hull"
HULL_SCORE_TOPIC = "/hull/score"
WORLD_FRAME = "world"


def calibration_topic(camera: str) -> str:
    return f"/{camera}/calibration"


def mask_topic(camera: str) -> str:
    return f"/{camera}/mask"


def image_topic(camera: str) -> str:
    return f"/{camera}/image"


def annotations_topic(camera: str) -> str:
    return f"/{camera}/annotations"


_POINT = {"type": "object", "required": ["x", "y", "z"], "additionalProperties": False,
          "properties": {"x": {"type": "number"}, "y": {"type": "number"}, "z": {"type": "number"}},
          "description": "world coordinates, metres (+Z up)"}
_TIME = {"type": "object", "required": ["sec", "nsec"], "additionalProperties": False,
         "properties": {"sec": {"type": "integer", "minimum": 0},
                        "nsec": {"type": "integer", "minimum": 0, "maximum": 999999999}},
         "description": "the frame's time from the start of the session"}

POSE_SCHEMA: dict[str, Any] = {
    "$schema": "https://json-schema.org/draft/2020-12/schema",
    "$id": "silmocap.Pose.strict",
    "title": "silmocap.Pose",
    "description": ("One frame's 15 joints (CONTRACT.md, 'The log'): the strict schema, for validating "
                    "messages (the log stores POSE_LOG_SCHEMA, the same shape in Foxglove's subset)."),
    "type": "object",
    "required": ["frame", "timestamp", "status", "posture", "joints", "reasons"],
    "additionalProperties": False,
    "properties": {
        "frame": {"type": "integer", "minimum": 0, "description": "frame index, synchronised across cameras"},
        "timestamp": _TIME,
        "status": {"enum": ["ok", "partial", "failed"],
                   "description": "ok: all 15 joints; partial: some null; failed: none"},
        "posture": {"enum": [*POSTURES, None], "description": "the torso case (paper section 2.3); null when the torso was not solved"},
        "joints": {"type": "object", "required": list(JOINTS), "additionalProperties": False,
                   "properties": {j: {"oneOf": [_POINT, {"type": "null"}]} for j in JOINTS}},
        "reasons": {"type": "object", "additionalProperties": False,
                    "properties": {j: {"type": "string", "minLength": 1} for j in JOINTS},
                    "description": "why each null joint is null"},
        "filled": {"type": "array", "uniqueItems": True, "items": {"enum": list(JOINTS)},
                   "description": ("optional: joints the temporal pass interpolated from the frames before "
                                   "and after (solver.temporal); absent when none was")},
    },
}

def _foxglove_point(description: str) -> dict[str, Any]:
    return {"type": "object", "description": description,
            "properties": {"x": {"type": "number"}, "y": {"type": "number"}, "z": {"type": "number"}}}


POSE_LOG_SCHEMA: dict[str, Any] = {
    "$schema": "https://json-schema.org/draft/2020-12/schema",
    "$id": "silmocap.Pose",
    "title": "silmocap.Pose",
    "description": ("One frame's 15 joints (CONTRACT.md, 'The log'). Every joint is present: an object "
                    "{x, y, z} in metres (world, +Z up), or null with its reason under 'reasons'; 'posture' is "
                    "null when the torso was not solved. Nullability is stated in the descriptions because "
                    "Foxglove's JSON-schema reader accepts one 'type' per field; the strict schema is "
                    "pipeline.log.POSE_SCHEMA (docs/pipeline.md)."),
    "type": "object",
    "properties": {
        "frame": {"type": "integer", "description": "frame index, synchronised across cameras"},
        "timestamp": {"type": "object", "description": "the frame's time from the start of the session",
                      "properties": {"sec": {"type": "integer"}, "nsec": {"type": "integer"}}},
        "status": {"type": "string", "description": "ok: all 15 joints; partial: some null; failed: none"},
        "posture": {"type": "string", "description": "twisted, lateral or upright (paper section 2.3); null when the torso was not solved"},
        "joints": {"type": "object", "properties": {j: _foxglove_point(f"{j}, metres; null when undetermined") for j in JOINTS}},
        "reasons": {"type": "object", "description": "why each null joint is null (only null joints appear)",
                    "properties": {j: {"type": "string"} for j in JOINTS}},
        "filled": {"type": "array", "items": {"type": "string"},
                   "description": ("optional: names of the joints the temporal pass interpolated from the frames "
                                   "before and after (their coordinates are not the solver's own); absent when none was")},
    },
}
"""The schema stored in the log for ``/pose``: the same message, in the subset of JSON Schema that
Foxglove reads (one ``type`` per field, every object with ``properties``)."""


def infer_schema(doc: Any, title: str, description: str = "") -> dict[str, Any]:
    """A Foxglove-readable JSON Schema of a JSON document's shape (objects, numbers, strings, arrays).

    ``null`` values are taken for numbers (NaN is written as null); lists take the type of their
    first non-null item (numbers when empty or all null).
    """
    def of(v: Any) -> dict[str, Any]:
        if isinstance(v, dict):
            return {"type": "object", "properties": {str(k): of(x) for k, x in v.items()}}
        if isinstance(v, bool):
            return {"type": "boolean"}
        if isinstance(v, int):
            return {"type": "integer"}
        if isinstance(v, str):
            return {"type": "string"}
        if isinstance(v, list):
            first = next((x for x in v if x is not None), None)
            item = of(first) if first is not None else {"type": "number"}
            if item["type"] == "array":  # Foxglove has no arrays of arrays
                item = {"type": "number"}
            return {"type": "array", "items": item}
        return {"type": "number"}

    schema = of(doc)
    return {"$schema": "https://json-schema.org/draft/2020-12/schema", "$id": title, "title": title,
            "description": description, **schema}


METRICS_DESCRIPTION = ("Per-frame figures: solver diagnostics ('solver', named by segment / point / limb / joint; "
                       "see docs/solver.md), per-stage timings in seconds ('timings_s'), per-view silhouette "
                       "figures ('views'), the labeller's cost and notes ('labelling'), the silhouette check's counts "
                       "('silhouette'), the temporal pass's ('temporal'), the limb pairs whose left / right was "
                       "exchanged back ('left_right_exchanged'). null = not available.")

HULL_SCORE_SCHEMA: dict[str, Any] = {
    "$schema": "https://json-schema.org/draft/2020-12/schema",
    "$id": "silmocap.HullScore",
    "title": "silmocap.HullScore",
    "description": "The visual-hull check of one frame (pipeline/hull.py); null = not available.",
    "type": "object",
    "properties": {"frame": {"type": "integer"}, "axis_inside": {"type": "number"},
                   "hull_near": {"type": "number"}, "flagged": {"type": "boolean"},
                   "reason": {"type": "string"}, "n_points": {"type": "integer"}},
}


# -- the contract's message -------------------------------------------------------------------------

def timestamp(t_ns: int) -> dict[str, int]:
    return {"sec": int(t_ns // 1_000_000_000), "nsec": int(t_ns % 1_000_000_000)}


def pose_message(frame: int, t_ns: int, joints_m: np.ndarray, reasons: Sequence[str], posture: "str | None",
                 *, filled: Sequence[str] = ()) -> dict[str, Any]:
    """The contract's ``/pose`` message of one frame.

    Parameters
    ----------
    frame : int
    t_ns : int
        The frame's time from the session's start, nanoseconds.
    joints_m : (15, 3) float64
        World coordinates, metres, :data:`solver.names.JOINTS` order; NaN = undetermined.
    reasons : (15,) str
        Why each undetermined joint is; a NaN joint with an empty reason gets a generic one.
    posture : str or None
    filled : sequence of str
        Joint names the temporal pass interpolated (``solver.temporal``); written as the optional
        ``filled`` list when not empty.
    """
    joints: dict[str, Any] = {}
    why: dict[str, str] = {}
    n_ok = 0
    for j, name in enumerate(JOINTS):
        p = joints_m[j]
        if np.all(np.isfinite(p)):
            joints[name] = {"x": float(p[0]), "y": float(p[1]), "z": float(p[2])}
            n_ok += 1
        else:
            joints[name] = None
            why[name] = str(reasons[j]) or "not determined"
    status = "ok" if n_ok == len(JOINTS) else ("failed" if n_ok == 0 else "partial")
    posture = posture if posture in POSTURES else None
    doc = {"frame": int(frame), "timestamp": timestamp(t_ns), "status": status, "posture": posture,
           "joints": joints, "reasons": why}
    names = [n for n in JOINTS if n in set(filled) and joints[n] is not None]
    if names:
        doc["filled"] = names
    return doc


def _json_safe(value: Any) -> Any:
    """Numbers, lists and dicts for JSON: NaN / inf -> null, numpy -> Python."""
    # The exact built-in types first (a /metrics message has ~200 leaves per frame); everything
    # else (numpy scalars and arrays, subclasses) takes the general path below, with the same results.
    kind = type(value)
    if kind is float:
        return value if math.isfinite(value) else None
    if kind is str or value is None or kind is int or kind is bool:
        return value
    if kind is dict:
        return {k if type(k) is str else str(k): _json_safe(v) for k, v in value.items()}
    if kind is list:
        return [_json_safe(v) for v in value]
    if isinstance(value, dict):
        return {str(k): _json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_json_safe(v) for v in value]
    if isinstance(value, np.ndarray):
        return _json_safe(value.tolist())
    if isinstance(value, (np.bool_, bool)):
        return bool(value)
    if isinstance(value, (np.integer, int)):
        return int(value)
    if isinstance(value, (np.floating, float)):
        v = float(value)
        return v if math.isfinite(v) else None
    if value is None or isinstance(value, str):
        return value
    return str(value)


# -- output path handling ---------------------------------------------------------------------------

def check_output(path: "str | os.PathLike[str]", *, force: bool, example: str = "out.mcap") -> Path:
    """The output path, after checking it may be written: InputError if it exists without ``force``.

    ``example`` is the file name the message suggests when ``path`` is a folder.
    """
    path = Path(path)
    if path.is_dir():
        raise InputError(str(path), "is a folder", f"give a file name, e.g. -o {example}")
    if path.exists() and not force:
        raise InputError(str(path), "already exists", "pass --force to replace it, or choose another name with -o")
    if not path.parent.is_dir():
        raise InputError(str(path), f"folder {path.parent} does not exist", "create it first, or choose another -o")
    probe_writable(path)
    return path


def probe_writable(path: "str | os.PathLike[str]") -> None:
    """InputError when no file can be created in ``path``'s folder (permissions, read-only disk).

    Checked by creating and removing an empty hidden file there, before any long work, so a
    run does not process a whole session to fail at its first write.
    """
    import tempfile

    path = Path(path)
    try:
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".probe", dir=path.parent)
    except OSError as exc:
        raise InputError(str(path), f"cannot write in {path.parent}: {exc.strerror or exc}",
                         "choose a folder you may write to with -o") from None
    os.close(fd)
    os.unlink(tmp)


WRITE_ERRNOS = frozenset({errno.ENOSPC, errno.EDQUOT, errno.EFBIG, errno.EROFS, errno.EIO, errno.EACCES, errno.EPERM})
"""``OSError.errno`` values that mean the output could not be written (not a bad input)."""


def write_error(path: "str | os.PathLike[str]", exc: OSError, frames_kept: int = 0) -> InputError:
    """The one-line error for an output that could not be written (disk full, permissions).

    ``frames_kept``: frames of a log that are readable all the same (the chunks flushed before).
    """
    fix = "free some disk space or choose another folder with -o"
    if frames_kept:
        fix += f"; {path} keeps the frames flushed before it filled (at most {frames_kept}; 'silmocap review' reads them)"
    return InputError(str(path), f"cannot be written: {exc.strerror or exc}", fix)


@contextlib.contextmanager
def write_errors(path: "str | os.PathLike[str]") -> Iterator[None]:
    """Turn an OSError of a write to ``path`` (disk full mid-way, read-only, no permission: one of
    :data:`WRITE_ERRNOS`) into :func:`write_error`'s one-line error; other errors pass unchanged."""
    try:
        yield
    except OSError as exc:
        if exc.errno in WRITE_ERRNOS:
            raise write_error(path, exc) from None
        raise


def _temp_name(path: Path) -> Path:
    return path.with_name(f".{path.name}.{os.getpid()}.partial")


# -- Foxglove messages -------------------------------------------------------------------------------

def _quaternion(R: np.ndarray) -> tuple[float, float, float, float]:
    """(x, y, z, w) of a rotation matrix (3, 3) (Shepperd's method: stable for every angle)."""
    R = np.asarray(R, float)
    tr = np.trace(R)
    if tr > 0:
        s = 2.0 * np.sqrt(tr + 1.0)
        q = (R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s, 0.25 * s
    elif R[0, 0] > R[1, 1] and R[0, 0] > R[2, 2]:
        s = 2.0 * np.sqrt(1.0 + R[0, 0] - R[1, 1] - R[2, 2])
        q = 0.25 * s, (R[0, 1] + R[1, 0]) / s, (R[0, 2] + R[2, 0]) / s, (R[2, 1] - R[1, 2]) / s
    elif R[1, 1] > R[2, 2]:
        s = 2.0 * np.sqrt(1.0 + R[1, 1] - R[0, 0] - R[2, 2])
        q = (R[0, 1] + R[1, 0]) / s, 0.25 * s, (R[1, 2] + R[2, 1]) / s, (R[0, 2] - R[2, 0]) / s
    else:
        s = 2.0 * np.sqrt(1.0 + R[2, 2] - R[0, 0] - R[1, 1])
        q = (R[0, 2] + R[2, 0]) / s, (R[1, 2] + R[2, 1]) / s, 0.25 * s, (R[1, 0] - R[0, 1]) / s
    v = np.array(q, float)
    v /= np.linalg.norm(v)
    return float(v[0]), float(v[1]), float(v[2]), float(v[3])


def _ts(t_ns: int):
    from google.protobuf.timestamp_pb2 import Timestamp

    return Timestamp(seconds=int(t_ns // 1_000_000_000), nanos=int(t_ns % 1_000_000_000))


def _color(rgba: Sequence[float]):
    return _color_of(tuple(float(v) for v in rgba))


@functools.lru_cache(maxsize=256)
def _color_of(rgba: tuple) -> Any:
    # Cached: a few colours, thousands of uses per second; protobuf copies a message that is
    # assigned to a field, so sharing one is safe.
    from foxglove_schemas_protobuf.Color_pb2 import Color

    return Color(r=float(rgba[0]), g=float(rgba[1]), b=float(rgba[2]), a=float(rgba[3]) if len(rgba) > 3 else 1.0)


LEFT_RGBA = (1.0, 0.45, 0.1, 1.0)
RIGHT_RGBA = (0.15, 0.55, 1.0, 1.0)
TORSO_RGBA = (0.85, 0.85, 0.85, 1.0)
REPROJECTION_RGBA = (0.2, 1.0, 0.3, 0.9)


def side_color(name: str) -> tuple[float, float, float, float]:
    """Colour of a joint / segment name: left orange, right blue, torso grey."""
    return LEFT_RGBA if name.startswith("left") else RIGHT_RGBA if name.startswith("right") else TORSO_RGBA


def tf_message(rig: Rig, t_ns: int):
    """``foxglove.FrameTransforms``: each camera's pose in ``world`` (OpenCV camera axes)."""
    from foxglove_schemas_protobuf.FrameTransform_pb2 import FrameTransform
    from foxglove_schemas_protobuf.FrameTransforms_pb2 import FrameTransforms
    from foxglove_schemas_protobuf.Quaternion_pb2 import Quaternion
    from foxglove_schemas_protobuf.Vector3_pb2 import Vector3

    out = FrameTransforms()
    for cam in rig.cameras:
        x, y, z, w = _quaternion(cam.R.T)  # camera -> world rotation
        c = cam.center
        out.transforms.append(FrameTransform(timestamp=_ts(t_ns), parent_frame_id=WORLD_FRAME, child_frame_id=cam.name,
                                             translation=Vector3(x=float(c[0]), y=float(c[1]), z=float(c[2])),
                                             rotation=Quaternion(x=x, y=y, z=z, w=w)))
    return out


def calibration_message(camera, t_ns: int):
    """``foxglove.CameraCalibration`` of one camera (raw image, ``plumb_bob`` = OpenCV's 5 coefficients)."""
    from foxglove_schemas_protobuf.CameraCalibration_pb2 import CameraCalibration

    K = camera.matrix
    P = np.hstack([K, np.zeros((3, 1))])
    return CameraCalibration(timestamp=_ts(t_ns), frame_id=camera.name, width=int(camera.size[0]), height=int(camera.size[1]),
                             distortion_model="plumb_bob", D=[float(v) for v in camera.distortion],
                             K=[float(v) for v in K.ravel()], R=[1.0, 0, 0, 0, 1.0, 0, 0, 0, 1.0],
                             P=[float(v) for v in P.ravel()])


def skeleton_message(joints_m: np.ndarray, t_ns: int, *, sphere_m: float = 0.04):
    """``foxglove.SceneUpdate``: one entity ``skeleton`` replacing the previous frame's.

    Limb and torso bones as a line list (left orange, right blue), a sphere per determined
    joint, and the chest (shoulders, navel) and waist (hips, navel) as triangles: the two rigid
    torso parts of the paper's model (§2.1.1).
    """
    from foxglove_schemas_protobuf.LinePrimitive_pb2 import LinePrimitive
    from foxglove_schemas_protobuf.Point3_pb2 import Point3
    from foxglove_schemas_protobuf.Pose_pb2 import Pose
    from foxglove_schemas_protobuf.Quaternion_pb2 import Quaternion
    from foxglove_schemas_protobuf.SceneEntity_pb2 import SceneEntity
    from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate
    from foxglove_schemas_protobuf.SpherePrimitive_pb2 import SpherePrimitive
    from foxglove_schemas_protobuf.TriangleListPrimitive_pb2 import TriangleListPrimitive
    from foxglove_schemas_protobuf.Vector3_pb2 import Vector3

    ok = np.all(np.isfinite(joints_m), axis=-1)
    identity = Pose(position=Vector3(x=0, y=0, z=0), orientation=Quaternion(x=0, y=0, z=0, w=1))

    def pt(j: int) -> Point3:
        p = joints_m[j]
        return Point3(x=float(p[0]), y=float(p[1]), z=float(p[2]))

    entity = SceneEntity(timestamp=_ts(t_ns), frame_id=WORLD_FRAME, id="skeleton")
    line = LinePrimitive(type=LinePrimitive.Type.LINE_LIST, pose=identity, thickness=4.0, scale_invariant=True)
    for a, b in BONES:
        ia, ib = JOINT_INDEX[a], JOINT_INDEX[b]
        if ok[ia] and ok[ib]:
            line.points.extend([pt(ia), pt(ib)])
            rgba = side_color(a if a not in ("neck", "pelvis", "navel") else b)
            line.colors.extend([_color(rgba), _color(rgba)])
    if line.points:
        entity.lines.append(line)
    for j, name in enumerate(JOINTS):
        if ok[j]:
            p = joints_m[j]
            entity.spheres.append(SpherePrimitive(
                pose=Pose(position=Vector3(x=float(p[0]), y=float(p[1]), z=float(p[2])), orientation=Quaternion(w=1.0)),
                size=Vector3(x=sphere_m, y=sphere_m, z=sphere_m), color=_color(side_color(name))))
    J = JOINT_INDEX
    for tri, rgba in (((J["left_shoulder"], J["right_shoulder"], J["navel"]), (0.9, 0.9, 0.6, 0.45)),
                      ((J["left_hip"], J["right_hip"], J["navel"]), (0.6, 0.9, 0.9, 0.45))):
        if all(ok[i] for i in tri):
            entity.triangles.append(TriangleListPrimitive(pose=identity, points=[pt(i) for i in tri], color=_color(rgba)))
    return SceneUpdate(entities=[entity])


def compressed_image(frame_id: str, t_ns: int, data: bytes, fmt: str):
    from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage

    return CompressedImage(timestamp=_ts(t_ns), frame_id=frame_id, data=data, format=fmt)


def _png_chunk(kind: bytes, data: bytes) -> bytes:
    return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(data, zlib.crc32(kind)))


_PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
_PNG_IEND = _png_chunk(b"IEND", b"")
_PNG_IDAT_MAX = 8192
"""Bytes of compressed data per IDAT chunk: libpng's (``PNG_ZBUF_SIZE``), so that the file is byte
for byte what ``cv2.imencode(".png", m, [IMWRITE_PNG_BILEVEL, 1, IMWRITE_PNG_COMPRESSION, 1])`` writes."""


def encode_mask(mask: np.ndarray) -> bytes:
    """PNG bytes (1-bit grayscale, decoded as 0 / 255) of a mask (H, W) bool.

    A bilevel (1 bit per pixel) PNG: PNG decoders (browsers, Foxglove, cv2.imdecode) expand it to
    8-bit 0 / 255. Written here with numpy's ``packbits`` and zlib (level 1, no row filter):
    the same bytes as OpenCV's bilevel PNG at compression level 1 (libpng: filter "none" for
    bit depths below 8, its zlib window shrunk for small images, IDAT chunks of 8 KiB; checked
    in tests/test_pipeline_encode.py), in a quarter of the CPU (0.08 against 0.33 ms for 640 x 480):
    libpng spends its time packing the bytes to bits one pixel at a time.
    """
    m = np.ascontiguousarray(mask, dtype=bool)
    if m.ndim != 2 or m.size == 0:
        raise ValueError(f"a mask must be a non-empty (H, W) bool array, got shape {m.shape}")
    H, W = m.shape
    row = (W + 7) // 8 + 1
    raw = np.zeros((H, row), np.uint8)  # each row: filter type 0 (none), then the packed bits
    raw[:, 1:] = np.packbits(m, axis=1)
    # libpng's png_deflate_claim: for at most 16 KiB of image data the window is the smallest
    # power of two that holds the data and zlib's look-ahead (262 bytes), at least 2^9 (zlib's least).
    size, wbits = H * row, 15
    if size <= 16384:
        while wbits > 9 and size + 262 <= 1 << (wbits - 1):
            wbits -= 1
    z = zlib.compressobj(1, zlib.DEFLATED, wbits)
    data = z.compress(raw.data) + z.flush()
    if size <= 16384:
        # libpng's optimize_cmf: the zlib header then states the smallest window that holds the
        # data (possibly below zlib's 2^9), its check bits recomputed.
        cmf, cinfo = data[0], data[0] >> 4
        half = 1 << (cinfo + 7)
        if cmf & 0x0F == 8 and cinfo <= 7 and size <= half:
            while True:
                half >>= 1
                cinfo -= 1
                if not (cinfo > 0 and size <= half):
                    break
            cmf = (cmf & 0x0F) | (cinfo << 4)
            flg = data[1] & 0xE0
            flg += 0x1F - ((cmf << 8) + flg) % 0x1F
            data = bytes((cmf, flg)) + data[2:]
    ihdr = _png_chunk(b"IHDR", struct.pack(">IIBBBBB", W, H, 1, 0, 0, 0, 0))
    idat = b"".join(_png_chunk(b"IDAT", data[i:i + _PNG_IDAT_MAX]) for i in range(0, len(data), _PNG_IDAT_MAX))
    return _PNG_SIGNATURE + ihdr + idat + _PNG_IEND


def encode_jpeg(image_bgr: np.ndarray, quality: int = 80) -> bytes:
    """JPEG bytes of a BGR image (H, W, 3) uint8."""
    import cv2

    ok, buf = cv2.imencode(".jpg", image_bgr, [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
    if not ok:  # pragma: no cover
        raise RuntimeError("JPEG encoding failed")
    return buf.tobytes()


@dataclass(frozen=True, eq=False)
class Overlay:
    """What to draw over one camera's image for one frame (pixels of the raw image).

    Attributes
    ----------
    lines : sequence of ((N, 2) float64, rgba)
        Polylines (line strips), e.g. skeleton branches.
    line_lists : sequence of ((2K, 2) float64, rgba)
        Separate segments, consecutive point pairs (e.g. fitted centre lines, a reprojection).
    points : sequence of ((N, 2) float64, rgba)
        Point sets, e.g. wrists, ankles, navel.
    texts : sequence of ((2,) float64, str, rgba)
        Labels at a pixel.
    """

    lines: Sequence[tuple[np.ndarray, Sequence[float]]] = ()
    line_lists: Sequence[tuple[np.ndarray, Sequence[float]]] = ()
    points: Sequence[tuple[np.ndarray, Sequence[float]]] = ()
    texts: Sequence[tuple[np.ndarray, str, Sequence[float]]] = ()


def _varint(n: int) -> bytes:
    if n < 0x80:
        return _SMALL_VARINTS[n]
    out = bytearray()
    while True:
        b = n & 0x7F
        n >>= 7
        if n:
            out.append(b | 0x80)
        else:
            out.append(b)
            return bytes(out)


_SMALL_VARINTS = tuple(bytes((i,)) for i in range(0x80))


def _field_bytes(number: int, payload: bytes) -> bytes:
    """A length-delimited protobuf field (wire type 2): tag, length, payload."""
    return _varint((number << 3) | 2) + _varint(len(payload)) + payload


_POINT2_WIRE = np.dtype([("tag", "u1"), ("len", "u1"), ("tx", "u1"), ("x", "<f8"), ("ty", "u1"), ("y", "<f8")])


def _points_field(number: int, pts: np.ndarray) -> bytes:
    """The repeated ``foxglove.Point2`` field ``number`` of points (N, 2), in protobuf's wire format.

    Each point is an embedded message of its two doubles (x = field 1, y = field 2, fixed64):
    built with one numpy pass instead of N message objects (which cost ~4 us each, most of the
    main process's log writing when skeleton branches have hundreds of points per view).
    Parsing gives the same messages as ``[Point2(x=.., y=..) ...]`` (zeros are written
    explicitly, which proto3 parsers read as the default).
    """
    rec = np.empty(len(pts), _POINT2_WIRE)
    rec["tag"] = (number << 3) | 2
    rec["len"] = 18
    rec["tx"] = (1 << 3) | 1
    rec["ty"] = (2 << 3) | 1
    rec["x"] = pts[:, 0]
    rec["y"] = pts[:, 1]
    return rec.tobytes()


def annotations_bytes(overlay: Overlay, t_ns: int) -> bytes:
    """``foxglove.ImageAnnotations`` of an :class:`Overlay` (NaN points dropped), serialised.

    The point lists and the texts are written straight in protobuf's wire format
    (:func:`_points_field`; the texts as the library writes them), the rest (timestamps, colours,
    the annotations' headers) by the protobuf library; concatenated serialised fields form a
    valid message (protobuf appends repeated fields in order).
    """
    from foxglove_schemas_protobuf.ImageAnnotations_pb2 import ImageAnnotations
    from foxglove_schemas_protobuf.PointsAnnotation_pb2 import PointsAnnotation

    points_no = ImageAnnotations.DESCRIPTOR.fields_by_name["points"].number
    point_list_no = PointsAnnotation.DESCRIPTOR.fields_by_name["points"].number
    ts = _ts(t_ns)
    ts_field = _field_bytes(1, ts.SerializeToString())
    parts: list[bytes] = []
    heads: dict[tuple, bytes] = {}
    for kind, items, thickness in ((PointsAnnotation.Type.LINE_STRIP, overlay.lines, 1.5),
                                   (PointsAnnotation.Type.LINE_LIST, overlay.line_lists, 3.0),
                                   (PointsAnnotation.Type.POINTS, overlay.points, 8.0)):
        if not items:
            continue
        arrays = [np.asarray(pts, float).reshape(-1, 2) for pts, _ in items]
        if kind == PointsAnnotation.Type.LINE_LIST:
            # A pair with a NaN end is dropped whole (every array has whole pairs, so the pairs
            # of the concatenation are the arrays' pairs).
            arrays = [a[: len(a) // 2 * 2] for a in arrays]
            flat = np.concatenate(arrays)
            ok = np.repeat(np.isfinite(flat.reshape(-1, 4)).all(axis=1), 2)
        else:
            flat = np.concatenate(arrays)
            ok = np.isfinite(flat).all(axis=1)
        # All the kind's points in wire format at once, each item a slice of it.
        wire = np.frombuffer(_points_field(point_list_no, flat[ok]), np.uint8).reshape(-1, _POINT2_WIRE.itemsize)
        kept = np.zeros(len(ok) + 1, np.int64)
        np.cumsum(ok, out=kept[1:])
        bounds = np.fromiter(itertools.accumulate((len(a) for a in arrays), initial=0), np.int64, len(arrays) + 1)
        ends = kept[bounds[1:]]
        counts = ends - kept[bounds[:-1]]
        for (_, rgba), n, end in zip(items, counts.tolist(), ends.tolist()):
            if n == 0 or (kind != PointsAnnotation.Type.POINTS and n < 2):
                continue
            key = (kind, tuple(rgba))
            head = heads.get(key)
            if head is None:  # every skeleton branch of a view has the same header
                # = PointsAnnotation(timestamp=ts, type=kind, thickness=thickness,
                # outline_color=rgba).SerializeToString(): the timestamp (field 1) first, then the
                # rest, which is the same in every frame.
                head = heads[key] = ts_field + _points_header(int(kind), float(thickness), tuple(float(v) for v in rgba))
            parts.append(_field_bytes(points_no, head + wire[end - n:end].tobytes()))
    if overlay.texts:
        # The texts in wire format too: the bytes protobuf writes for the same TextAnnotation
        # messages (fields in number order, a proto3 double omitted when +0.0, an empty text
        # omitted; tests/test_pipeline_encode.py checks them against the library's), ~10 us per
        # text less, ~60 texts per 4-camera frame.
        texts_tag = _varint((ImageAnnotations.DESCRIPTOR.fields_by_name["texts"].number << 3) | 2)
        head = ts_field
        tail = _TEXT_FONT
        background = _field_bytes(6, _color_bytes((0, 0, 0, 0.5)))
        for pos, text, rgba in overlay.texts:
            x, y = (float(v) for v in np.asarray(pos, float).reshape(2))
            if not (math.isfinite(x) and math.isfinite(y)):
                continue
            point = _double_field(1, x) + _double_field(2, y)
            raw = str(text).encode("utf-8") if text else b""
            body = b"".join((head, b"\x12", _varint(len(point)), point,
                             (b"\x1a" + _varint(len(raw)) + raw) if raw else b"", tail, _color_field(rgba), background))
            parts.append(texts_tag + _varint(len(body)) + body)
    return b"".join(parts)


_TEXT_FONT = bytes([(4 << 3) | 1]) + struct.pack("<d", 12.0)
# TextAnnotation.font_size (field 4, a double) = 12.0, in wire format.


def _double_field(number: int, value: float) -> bytes:
    """A proto3 double field (wire type 1) as protobuf writes it: nothing for +0.0 (the default)."""
    raw = struct.pack("<d", value)
    return b"" if raw == bytes(8) else bytes([(number << 3) | 1]) + raw


@functools.lru_cache(maxsize=256)
def _points_header(kind: int, thickness: float, rgba: tuple) -> bytes:
    """A PointsAnnotation's type, outline colour and thickness, serialised (no timestamp, no points)."""
    from foxglove_schemas_protobuf.PointsAnnotation_pb2 import PointsAnnotation

    return PointsAnnotation(type=kind, thickness=thickness, outline_color=_color(rgba)).SerializeToString()


def _color_field(rgba: Sequence[float]) -> bytes:
    """TextAnnotation.text_color (field 5) of a colour, in wire format."""
    return _color_field_of(tuple(float(v) for v in rgba))


@functools.lru_cache(maxsize=256)
def _color_field_of(rgba: tuple) -> bytes:
    return _field_bytes(5, _color_bytes_of(rgba))


def _color_bytes(rgba: Sequence[float]) -> bytes:
    return _color_bytes_of(tuple(float(v) for v in rgba))


@functools.lru_cache(maxsize=256)
def _color_bytes_of(rgba: tuple) -> bytes:
    return _color_of(rgba).SerializeToString()


def annotations_message(overlay: Overlay, t_ns: int):
    """``foxglove.ImageAnnotations`` of an :class:`Overlay` (NaN points dropped): :func:`annotations_bytes` parsed."""
    from foxglove_schemas_protobuf.ImageAnnotations_pb2 import ImageAnnotations

    return ImageAnnotations.FromString(annotations_bytes(overlay, t_ns))


def point_cloud_message(points_m: np.ndarray, t_ns: int):
    """``foxglove.PointCloud`` of world points (N, 3), float32 x, y, z."""
    from foxglove_schemas_protobuf.PackedElementField_pb2 import PackedElementField
    from foxglove_schemas_protobuf.PointCloud_pb2 import PointCloud
    from foxglove_schemas_protobuf.Pose_pb2 import Pose
    from foxglove_schemas_protobuf.Quaternion_pb2 import Quaternion
    from foxglove_schemas_protobuf.Vector3_pb2 import Vector3

    pts = np.ascontiguousarray(np.asarray(points_m, np.float32).reshape(-1, 3))
    f32 = PackedElementField.NumericType.FLOAT32
    return PointCloud(timestamp=_ts(t_ns), frame_id=WORLD_FRAME,
                      pose=Pose(position=Vector3(x=0, y=0, z=0), orientation=Quaternion(w=1.0)), point_stride=12,
                      fields=[PackedElementField(name=n, offset=4 * i, type=f32) for i, n in enumerate("xyz")],
                      data=pts.tobytes())


def silmocap_version() -> str:
    """The installed silmocap version (pyproject's), or "unknown"."""
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("silmocap")
    except PackageNotFoundError:  # pragma: no cover - running from a bare checkout
        return "unknown"


# -- the writer --------------------------------------------------------------------------------------

class LogWriter:
    """A run's MCAP log, as a context manager.

    Parameters
    ----------
    path : path
        The output file (checked with :func:`check_output`).
    rig : Rig
        Cameras, for ``/tf`` and the calibrations (repeated once per second of log time so a
        viewer that seeks finds them).
    force : bool
        Replace an existing output (see the module docstring for how it is kept safe).
    metadata : mapping of str to str
        The ``silmocap`` metadata record (version, options, ...).
    attachments : mapping of str to str or bytes
        Files stored in the log (calibration.toml, body.toml).
    flush_interval_s : float
        Wall-time between chunk flushes, seconds.

    Usage::

        with LogWriter("out.mcap", rig=rig, force=True) as out:
            out.write_pose(frame, t_ns, joints_m, reasons, posture)
            out.end_frame(t_ns)
    """

    def __init__(self, path: "str | os.PathLike[str]", *, rig: Rig, force: bool = False,
                 metadata: "Mapping[str, str] | None" = None,
                 attachments: "Mapping[str, str | bytes] | None" = None,
                 flush_interval_s: float = 1.0, chunk_size: int = 4 * 1024 * 1024) -> None:
        self.path = check_output(path, force=force)
        self.rig = rig
        self.metadata = {str(k): str(v) for k, v in (metadata or {}).items()}
        self.attachments = dict(attachments or {})
        self.flush_interval_s = float(flush_interval_s)
        self.chunk_size = int(chunk_size)
        self.frames_written = 0
        self._tmp = _temp_name(self.path)
        self._file = None
        self._writer = None
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        self._renamed = False
        self._last_flush = 0.0
        self._last_static_ns: int | None = None
        self._closed = False
        self._metrics_schema: dict[str, Any] = {}

    # -- lifecycle ---------------------------------------------------------------------------------
    def __enter__(self) -> "LogWriter":
        self.open()
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        self.close(failed=exc_type is not None)

    def open(self) -> None:
        from mcap.writer import CompressionType, Writer

        __version__ = silmocap_version()
        try:
            self._file = open(self._tmp, "wb")
        except OSError as exc:
            raise write_error(self.path, exc) from None
        self._writer = Writer(self._file, chunk_size=self.chunk_size, compression=CompressionType.ZSTD)
        self._writer.start(profile="", library=f"silmocap/{__version__}")
        meta = {"version": __version__, **self.metadata}
        self._writer.add_metadata("silmocap", meta)
        for name, data in self.attachments.items():
            raw = data.encode("utf-8") if isinstance(data, str) else bytes(data)
            media = "application/toml" if name.endswith(".toml") else "application/octet-stream"
            self._writer.add_attachment(create_time=time.time_ns(), log_time=0, name=name, media_type=media, data=raw)
        self._last_flush = time.monotonic()

    def close(self, *, failed: bool = False) -> None:
        """Finish the file (summary, footer); keep it if it has frames or the run succeeded.

        A run that failed before its first frame removes its temporary file, leaving any
        previous output as it was.
        """
        if self._closed or self._writer is None:
            return
        self._closed = True
        error: OSError | None = None
        try:
            self._writer.finish()
        except OSError as exc:  # the disk full: the chunks already flushed stay readable
            error = exc
        finally:
            try:
                self._file.close()  # type: ignore[union-attr]
            except OSError as exc:
                error = error or exc
        if not self._renamed:
            if (failed or error is not None) and self.frames_written == 0:
                self._tmp.unlink(missing_ok=True)
            else:
                os.replace(self._tmp, self.path)
                self._renamed = True
        if error is not None:
            raise write_error(self.path, error, self.frames_written if self._renamed else 0)

    def abort(self) -> None:
        """Close and delete the temporary file (nothing of this run is kept, unless already renamed)."""
        self.close(failed=True)

    # -- channels ----------------------------------------------------------------------------------
    def _json_channel(self, topic: str, schema: Mapping[str, Any]) -> int:
        ch = self._channels.get(topic)
        if ch is None:
            name = schema["title"]
            sid = self._schemas.get(name)
            if sid is None:
                sid = self._writer.register_schema(name=name, encoding="jsonschema",
                                                   data=json.dumps(schema).encode("utf-8"))
                self._schemas[name] = sid
            ch = self._writer.register_channel(topic=topic, message_encoding="json", schema_id=sid)
            self._channels[topic] = ch
        return ch

    def _proto_channel(self, topic: str, message: Any) -> int:
        ch = self._channels.get(topic)
        if ch is None:
            from mcap_protobuf.schema import build_file_descriptor_set

            name = type(message).DESCRIPTOR.full_name
            sid = self._schemas.get(name)
            if sid is None:
                fds = build_file_descriptor_set(type(message))
                sid = self._writer.register_schema(name=name, encoding="protobuf", data=fds.SerializeToString())
                self._schemas[name] = sid
            ch = self._writer.register_channel(topic=topic, message_encoding="protobuf", schema_id=sid)
            self._channels[topic] = ch
        return ch

    def write_json(self, topic: str, schema: Mapping[str, Any], doc: Any, t_ns: int) -> None:
        ch = self._json_channel(topic, schema)
        data = json.dumps(doc, separators=(",", ":"), allow_nan=False).encode("utf-8")
        self._writer.add_message(channel_id=ch, log_time=int(t_ns), publish_time=int(t_ns), data=data)

    def write_proto(self, topic: str, message: Any, t_ns: int) -> None:
        ch = self._proto_channel(topic, message)
        self._writer.add_message(channel_id=ch, log_time=int(t_ns), publish_time=int(t_ns),
                                 data=message.SerializeToString())

    def write_proto_bytes(self, topic: str, message_type: type, data: bytes, t_ns: int) -> None:
        """A message of ``message_type`` already serialised (``data``)."""
        ch = self._channels.get(topic)
        if ch is None:
            ch = self._proto_channel(topic, message_type())
        self._writer.add_message(channel_id=ch, log_time=int(t_ns), publish_time=int(t_ns), data=data)

    # -- topics ------------------------------------------------------------------------------------
    def write_static(self, t_ns: int) -> None:
        """``/tf`` and every camera's calibration at ``t_ns``."""
        self.write_proto(TF_TOPIC, tf_message(self.rig, t_ns), t_ns)
        for cam in self.rig.cameras:
            self.write_proto(calibration_topic(cam.name), calibration_message(cam, t_ns), t_ns)
        self._last_static_ns = int(t_ns)

    def write_pose(self, frame: int, t_ns: int, joints_m: np.ndarray, reasons: Sequence[str], posture: "str | None",
                   *, skeleton: bool = True, filled: Sequence[str] = ()) -> dict[str, Any]:
        """``/pose`` (contract) and ``/skeleton`` of one frame; returns the ``/pose`` message.

        ``filled``: joint names the temporal pass interpolated (the message's optional ``filled``).
        """
        if self._last_static_ns is None or t_ns - self._last_static_ns >= 1_000_000_000 or t_ns < self._last_static_ns:
            self.write_static(t_ns)
        doc = pose_message(frame, t_ns, joints_m, reasons, posture, filled=filled)
        self.write_json(POSE_TOPIC, POSE_LOG_SCHEMA, doc, t_ns)
        if skeleton:
            self.write_proto(SKELETON_TOPIC, skeleton_message(joints_m, t_ns), t_ns)
        return doc

    def write_metrics(self, frame: int, t_ns: int, figures: Mapping[str, Any]) -> None:
        """``/metrics``: ``{"frame", "timestamp", **figures}`` (NaN written as null)."""
        doc = {"frame": int(frame), "timestamp": timestamp(t_ns), **_json_safe(dict(figures))}
        if METRICS_TOPIC not in self._channels:
            # The figures' names are known once the first frame is solved: the schema is inferred from it.
            self._metrics_schema = infer_schema(doc, "silmocap.Metrics", METRICS_DESCRIPTION)
        self.write_json(METRICS_TOPIC, self._metrics_schema, doc, t_ns)

    def write_mask(self, camera: str, t_ns: int, mask: "np.ndarray | bytes") -> None:
        data = mask if isinstance(mask, (bytes, bytearray)) else encode_mask(mask)
        self.write_proto(mask_topic(camera), compressed_image(camera, t_ns, bytes(data), "png"), t_ns)

    def write_image(self, camera: str, t_ns: int, image: "np.ndarray | bytes") -> None:
        data = image if isinstance(image, (bytes, bytearray)) else encode_jpeg(image)
        self.write_proto(image_topic(camera), compressed_image(camera, t_ns, bytes(data), "jpeg"), t_ns)

    def write_annotations(self, camera: str, t_ns: int, overlay: Overlay) -> None:
        from foxglove_schemas_protobuf.ImageAnnotations_pb2 import ImageAnnotations

        self.write_proto_bytes(annotations_topic(camera), ImageAnnotations, annotations_bytes(overlay, t_ns), t_ns)

    def write_hull(self, frame: int, t_ns: int, points_m: np.ndarray, score: "Mapping[str, Any] | None" = None) -> None:
        self.write_proto(HULL_TOPIC, point_cloud_message(points_m, t_ns), t_ns)
        if score is not None:
            self.write_json(HULL_SCORE_TOPIC, HULL_SCORE_SCHEMA, {"frame": int(frame), **_json_safe(dict(score))}, t_ns)

    def end_frame(self) -> None:
        """Mark a frame complete: flush the chunk after the first frame and then about once a second."""
        self.frames_written += 1
        now = time.monotonic()
        if self.frames_written == 1 or now - self._last_flush >= self.flush_interval_s:
            self.flush()

    def flush(self) -> None:
        """Close the chunk in progress and hand it to the OS; the first time, rename over the output."""
        self._writer.flush()
        self._last_flush = time.monotonic()
        if not self._renamed and self.frames_written > 0:
            os.replace(self._tmp, self.path)
            self._renamed = True


# -- reading back a killed log ------------------------------------------------------------------------

def recover(src: "str | os.PathLike[str]", dst: "str | os.PathLike[str]") -> int:
    """Rewrite a log whose writing was killed (no footer) as a finished MCAP file; returns messages copied.

    Every record up to the first incomplete one is copied (schemas, channels, messages,
    metadata, attachments). A finished log is copied too. For reading only,
    :func:`pipeline.logread.read_log` reads killed logs directly.
    """
    import struct
    import zlib

    from mcap.exceptions import McapError
    from mcap.records import Attachment, Channel, Message, Metadata, Schema
    from mcap.stream_reader import StreamReader
    from mcap.writer import CompressionType, Writer

    errors: tuple[type[BaseException], ...] = (McapError, struct.error, EOFError, ValueError, zlib.error)
    try:
        import zstandard

        errors += (zstandard.ZstdError,)
    except ImportError:  # pragma: no cover
        pass
    n = 0
    with open(src, "rb") as fin, open(dst, "wb") as fout:
        w = Writer(fout, compression=CompressionType.ZSTD)
        w.start(library="silmocap recover")
        schema_ids: dict[int, int] = {}
        channel_ids: dict[int, int] = {}
        records = StreamReader(fin).records
        while True:
            try:
                r = next(records)
            except StopIteration:
                break
            except errors:
                break
            if isinstance(r, Schema):
                schema_ids[r.id] = w.register_schema(r.name, r.encoding, r.data)
            elif isinstance(r, Channel):
                channel_ids[r.id] = w.register_channel(r.topic, r.message_encoding, schema_ids.get(r.schema_id, 0), dict(r.metadata))
            elif isinstance(r, Message) and r.channel_id in channel_ids:
                w.add_message(channel_ids[r.channel_id], r.log_time, r.data, r.publish_time, r.sequence)
                n += 1
            elif isinstance(r, Metadata):
                w.add_metadata(r.name, dict(r.metadata))
            elif isinstance(r, Attachment):
                w.add_attachment(r.create_time, r.log_time, r.name, r.media_type, r.data)
        w.finish()
    return n


__all__ = ["LogWriter", "Overlay", "POSE_SCHEMA", "POSE_LOG_SCHEMA", "infer_schema", "pose_message", "check_output", "probe_writable", "write_error", "write_errors", "WRITE_ERRNOS", "recover",
           "POSE_TOPIC", "METRICS_TOPIC", "SKELETON_TOPIC", "TF_TOPIC", "HULL_TOPIC", "HULL_SCORE_TOPIC",
           "calibration_topic", "mask_topic", "image_topic", "annotations_topic", "encode_mask", "encode_jpeg",
           "annotations_message", "annotations_bytes",
           "side_color", "timestamp"]
