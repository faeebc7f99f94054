"""Reading silmocap logs (MCAP) back: poses, metrics, metadata, attachments, one frame's views.

A finished log is read through its summary (``mcap.reader.make_reader``, seeking, topic-filtered).
A log whose writing was killed has no footer and may end inside a chunk: it is read with the
non-seeking stream reader, which stops cleanly at the truncation; what was read is returned and
``LogContents.warnings`` says so. Protobuf topics (Foxglove schemas) are decoded with
``mcap_protobuf.decoder.DecoderFactory``.

Errors a person must fix (missing file, not an MCAP, no ``/pose`` topic) raise
:class:`solver.errors.InputError`.
"""
from __future__ import annotations

import io
import json
import logging
import math
import struct
import zlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterator, Mapping

import numpy as np

from solver.errors import InputError
from solver.names import JOINT_INDEX, JOINTS

log = logging.getLogger(__name__)

POSE_TOPIC = "/pose"
METRICS_TOPIC = "/metrics"
HULL_TOPIC = "/hull"
HULL_SCORE_TOPIC = "/hull/score"

_MAGIC = b"\x89MCAP0\r\n"


def _read_errors() -> tuple[type[BaseException], ...]:
    """Exceptions that mean "the bytes end or are damaged here" while streaming a log."""
    from mcap.exceptions import McapError

    errs: list[type[BaseException]] = [McapError, struct.error, EOFError, ValueError, zlib.error]
    try:
        import zstandard

        errs.append(zstandard.ZstdError)
    except ImportError:  # pragma: no cover - zstandard ships with mcap
        pass
    try:
        import lz4.frame  # noqa: F401

        errs.append(RuntimeError)  # lz4 raises RuntimeError on truncated frames
    except ImportError:  # pragma: no cover
        pass
    return tuple(errs)


# -- records ----------------------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class PoseTrack:
    """The ``/pose`` messages of a log, as arrays (one row per logged frame, in log-time order).

    Attributes
    ----------
    frames : (F,) int64
        Frame indices.
    times_s : (F,) float64
        Frame time from the session start, seconds (the message's ``timestamp``).
    log_time_ns : (F,) int64
        The MCAP log time of each message, nanoseconds (used to find the frame's other topics).
    joints_m : (F, 15, 3) float64
        World coordinates, metres, :data:`solver.names.JOINTS` order; NaN where the log has null.
    status : (F,) object (str)
        ``ok``, ``partial`` or ``failed``.
    posture : (F,) object (str or None)
        ``twisted``, ``lateral``, ``upright`` or None.
    reasons : (F, 15) object (str)
        Reason of each null joint; ``""`` where the joint has coordinates.
    filled : (F, 15) bool
        The joint's coordinates were interpolated by the temporal pass (the message's optional
        ``filled`` list, :mod:`solver.temporal`), not solved in that frame; all False in logs
        without it.
    """

    frames: np.ndarray
    times_s: np.ndarray
    log_time_ns: np.ndarray
    joints_m: np.ndarray
    status: np.ndarray
    posture: np.ndarray
    reasons: np.ndarray
    filled: np.ndarray = None  # type: ignore[assignment]

    def __post_init__(self) -> None:
        if self.filled is None:
            filled = np.zeros(self.joints_m.shape[:2], bool)
            filled.setflags(write=False)
            object.__setattr__(self, "filled", filled)

    @property
    def n_frames(self) -> int:
        return int(self.frames.size)

    @property
    def determined(self) -> np.ndarray:
        """(F, 15) bool: the joint has coordinates."""
        return np.all(np.isfinite(self.joints_m), axis=-1)

    def index_of(self, frame: int) -> int:
        """Row of frame index ``frame``; KeyError if it was not logged."""
        hits = np.flatnonzero(self.frames == int(frame))
        if hits.size == 0:
            raise KeyError(frame)
        return int(hits[0])


@dataclass(frozen=True, eq=False)
class Metrics:
    """``/metrics`` messages flattened: numeric leaves of the JSON, keyed by their dotted path.

    Attributes
    ----------
    frames : (M,) int64
        Frame of each message (``frame`` key; -1 when absent).
    values : mapping of str to (M,) float64
        ``"timings_s.segmentation"`` -> per-message values; NaN where a message lacks the key.
    """

    frames: np.ndarray
    values: Mapping[str, np.ndarray] = field(default_factory=dict)
    texts: Mapping[str, np.ndarray] = field(default_factory=dict)
    """``"views.cam0.reason"`` -> (M,) object array of str: the text leaves (a list of strings joined
    by ``"; "``, e.g. ``labelling.reasons``); ``""`` where a message lacks the key."""

    def matching(self, *words: str) -> dict[str, np.ndarray]:
        """The series whose dotted name contains any of ``words`` (case-insensitive)."""
        return {k: v for k, v in self.values.items() if any(w in k.lower() for w in words)}


@dataclass(frozen=True, eq=False)
class HullChecks:
    """Visual-hull check results per frame (from ``/hull/score`` or a ``hull`` key in ``/metrics``).

    Attributes
    ----------
    frames : (H,) int64
    axis_inside : (H,) float64
        Share of skeleton axis samples inside the hull, in [0, 1].
    hull_near : (H,) float64
        Share of hull points near some skeleton axis, in [0, 1].
    flagged : (H,) bool
    reasons : (H,) object (str)
    """

    frames: np.ndarray
    axis_inside: np.ndarray
    hull_near: np.ndarray
    flagged: np.ndarray
    reasons: np.ndarray


@dataclass(frozen=True, eq=False)
class LogContents:
    """Everything a review needs from one log, except images (see :func:`read_frame_views`).

    Attributes
    ----------
    path : Path
    poses : PoseTrack
    metrics : Metrics
    hull : HullChecks or None
        None when the log has no hull check.
    metadata : mapping of str to mapping of str to str
        MCAP metadata records by name (e.g. ``"silmocap"``).
    attachments : mapping of str to bytes
        Attachments by name (e.g. ``"calibration.toml"``, ``"body.toml"``).
    topics : mapping of str to int
        Message count per topic.
    truncated : bool
        The file ended before its footer (a killed run); what was read is here.
    warnings : tuple of str
        What the reader had to work around, for a person.
    """

    path: Path
    poses: PoseTrack
    metrics: Metrics
    hull: HullChecks | None
    metadata: Mapping[str, Mapping[str, str]]
    attachments: Mapping[str, bytes]
    topics: Mapping[str, int]
    truncated: bool = False
    warnings: tuple[str, ...] = ()

    def attachment_text(self, name: str) -> str | None:
        data = self.attachments.get(name)
        return None if data is None else data.decode("utf-8")

    def rig(self):  # -> solver.camera.Rig | None
        """The rig of the ``calibration.toml`` attachment, or None if the log has none."""
        text = self.attachment_text("calibration.toml")
        if text is None:
            return None
        from solver.camera import Rig

        return Rig.from_dict(_toml_loads(text, f"{self.path}:calibration.toml"), source=f"{self.path}:calibration.toml")

    def body(self):  # -> solver.body.Body | None
        """The body of the ``body.toml`` attachment, or None."""
        text = self.attachment_text("body.toml")
        if text is None:
            return None
        from solver.body import Body

        return Body.from_dict(_toml_loads(text, f"{self.path}:body.toml"), source=f"{self.path}:body.toml")


def _toml_loads(text: str, source: str) -> dict[str, Any]:
    try:
        import tomllib
    except ImportError:  # pragma: no cover - Python 3.10
        import tomli as tomllib  # type: ignore[no-redef]
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise InputError(source, f"attachment is not valid TOML ({exc})", "re-run the pipeline to rewrite the log") from None


# -- low-level record iteration ---------------------------------------------------------------------
def _check_file(path: Path) -> None:
    if not path.exists():
        raise InputError(str(path), "no such file", "give the path of a log written by 'silmocap run' or 'silmocap solve'")
    if path.is_dir():
        raise InputError(str(path), "is a folder, not a log file", "give the .mcap file written by 'silmocap run'")
    with open(path, "rb") as f:
        head = f.read(len(_MAGIC))
    if not head:
        raise InputError(str(path), "is empty (0 bytes): its writing never began or the disk was full",
                         "run 'silmocap run' or 'silmocap solve' again")
    if head != _MAGIC:
        raise InputError(str(path), "is not an MCAP file (bad magic bytes)",
                         "give the .mcap log written by 'silmocap run' or 'silmocap solve'")


def _has_footer(f: io.BufferedReader) -> bool:
    """True when the file ends with the MCAP magic (its writer finished)."""
    f.seek(0, io.SEEK_END)
    size = f.tell()
    if size < 2 * len(_MAGIC) + 8:
        return False
    f.seek(-len(_MAGIC), io.SEEK_END)
    ok = f.read(len(_MAGIC)) == _MAGIC
    f.seek(0)
    return ok


class _Records:
    """All schemas, channels, messages, metadata and attachments of a log, read once, in file order.

    Finished logs use the seeking reader (messages filtered by topic through the chunk indexes);
    others stream from the start and stop at the first damaged byte.
    """

    def __init__(self, path: Path) -> None:
        self.path = path
        self.truncated = False
        self.warnings: list[str] = []

    def messages(self, topics: set[str] | None, *, start_ns: int | None = None,
                 end_ns: int | None = None) -> Iterator[tuple[Any, Any, Any]]:
        """(schema, channel, message) of the given topics (all when None), in log-time order."""
        from mcap.reader import make_reader

        with open(self.path, "rb") as f:
            if _has_footer(f):
                try:
                    reader = make_reader(f)
                    summary = reader.get_summary()
                except _read_errors() as exc:
                    log.debug("summary unreadable (%s); streaming", exc)
                    summary = None
                if summary is not None:
                    kw: dict[str, Any] = {}
                    if start_ns is not None:
                        kw["starting_at"] = start_ns
                    if end_ns is not None:
                        kw["ending_at"] = end_ns
                    yield from reader.iter_messages(topics=None if topics is None else sorted(topics), **kw)
                    return
                f.seek(0)
            yield from self._stream(f, topics, start_ns, end_ns)

    def _stream(self, f, topics, start_ns, end_ns) -> Iterator[tuple[Any, Any, Any]]:
        from mcap.records import Channel, Message, Schema
        from mcap.stream_reader import StreamReader

        schemas: dict[int, Any] = {}
        channels: dict[int, Any] = {}
        out: list[tuple[Any, Any, Any]] = []
        for record in self._safe_records(StreamReader(f)):
            if isinstance(record, Schema):
                schemas[record.id] = record
            elif isinstance(record, Channel):
                channels[record.id] = record
            elif isinstance(record, Message):
                ch = channels.get(record.channel_id)
                if ch is None or (topics is not None and ch.topic not in topics):
                    continue
                if (start_ns is not None and record.log_time < start_ns) or (end_ns is not None and record.log_time > end_ns):
                    continue
                out.append((schemas.get(ch.schema_id), ch, record))
        out.sort(key=lambda t: t[2].log_time)  # stable: file order within one log time
        yield from out

    def _safe_records(self, reader) -> Iterator[Any]:
        from mcap.records import Footer

        it = reader.records
        while True:
            try:
                record = next(it)
            except StopIteration:
                return
            except _read_errors() as exc:
                self.truncated = True
                msg = (f"{self.path}: the log ends early (its writing was interrupted: {type(exc).__name__}); "
                       "showing what was written before")
                if msg not in self.warnings:
                    self.warnings.append(msg)
                return
            if isinstance(record, Footer):
                return
            yield record

    def metadata_and_attachments(self) -> tuple[dict[str, dict[str, str]], dict[str, bytes]]:
        from mcap.reader import make_reader
        from mcap.records import Attachment, Metadata
        from mcap.stream_reader import StreamReader

        meta: dict[str, dict[str, str]] = {}
        atts: dict[str, bytes] = {}
        with open(self.path, "rb") as f:
            if _has_footer(f):
                try:
                    reader = make_reader(f)
                    if reader.get_summary() is not None:
                        for m in reader.iter_metadata():
                            meta[m.name] = dict(m.metadata)
                        for a in reader.iter_attachments():
                            atts[a.name] = bytes(a.data)
                        return meta, atts
                except _read_errors() as exc:
                    log.debug("summary unreadable (%s); streaming", exc)
                f.seek(0)
            for record in self._safe_records(StreamReader(f)):
                if isinstance(record, Metadata):
                    meta[record.name] = dict(record.metadata)
                elif isinstance(record, Attachment):
                    atts[record.name] = bytes(record.data)
        return meta, atts


def _decode(schema, channel, message, factory) -> Any:
    """A message's content: JSON as Python values, protobuf as a message object."""
    enc = channel.message_encoding
    if enc == "json":
        return json.loads(message.data)
    if enc == "protobuf":
        dec = factory.decoder_for(enc, schema)
        if dec is not None:
            return dec(message.data)
    return None


# -- /pose ------------------------------------------------------------------------------------------
def _pose_arrays(rows: list[tuple[int, dict[str, Any]]], source: str) -> PoseTrack:
    F = len(rows)
    frames = np.zeros(F, np.int64)
    times = np.full(F, np.nan)
    log_ns = np.zeros(F, np.int64)
    joints = np.full((F, len(JOINTS), 3), np.nan)
    status = np.empty(F, object)
    posture = np.empty(F, object)
    reasons = np.full((F, len(JOINTS)), "", dtype=object)
    filled = np.zeros((F, len(JOINTS)), bool)
    for i, (t_ns, doc) in enumerate(rows):
        if not isinstance(doc, dict) or "frame" not in doc or "joints" not in doc:
            raise InputError(source, f"/pose message {i} lacks 'frame' or 'joints'",
                             "the log was not written by silmocap; re-run 'silmocap run'")
        frames[i] = int(doc["frame"])
        log_ns[i] = t_ns
        ts = doc.get("timestamp") or {}
        try:
            times[i] = float(ts.get("sec", 0)) + float(ts.get("nsec", 0)) * 1e-9 if ts else t_ns * 1e-9
        except (TypeError, ValueError, AttributeError):
            times[i] = t_ns * 1e-9
        posture[i] = doc.get("posture")
        for name, value in (doc.get("joints") or {}).items():
            j = JOINT_INDEX.get(name)
            if j is None or value is None:
                continue
            try:
                joints[i, j] = (float(value["x"]), float(value["y"]), float(value["z"]))
            except (KeyError, TypeError, ValueError):
                joints[i, j] = np.nan
        for name, why in (doc.get("reasons") or {}).items():
            j = JOINT_INDEX.get(name)
            if j is not None and not np.all(np.isfinite(joints[i, j])):
                reasons[i, j] = str(why)
        seen = np.all(np.isfinite(joints[i]), axis=-1)
        reasons[i, ~seen & (reasons[i] == "")] = "null in the log, no reason given"
        names = doc.get("filled")
        if isinstance(names, list):
            for name in names:
                j = JOINT_INDEX.get(name) if isinstance(name, str) else None
                if j is not None and seen[j]:
                    filled[i, j] = True
        st = doc.get("status")
        status[i] = st if st in ("ok", "partial", "failed") else (
            "ok" if seen.all() else ("failed" if not seen.any() else "partial"))
    for a in (frames, times, log_ns, joints, status, posture, reasons, filled):
        a.setflags(write=False)
    return PoseTrack(frames, times, log_ns, joints, status, posture, reasons, filled)


# -- /metrics ---------------------------------------------------------------------------------------
def _flatten(doc: Any, prefix: str, out: dict[str, float], texts: "dict[str, str] | None" = None) -> None:
    if isinstance(doc, dict):
        for k, v in doc.items():
            _flatten(v, f"{prefix}.{k}" if prefix else str(k), out, texts)
    elif texts is not None and prefix and (isinstance(doc, str) or (
            isinstance(doc, list) and doc and all(isinstance(x, str) for x in doc))):
        texts[prefix] = doc if isinstance(doc, str) else "; ".join(doc)
    elif isinstance(doc, bool):
        out[prefix] = float(doc)
    elif isinstance(doc, (int, float)):
        out[prefix] = float(doc)
    elif doc is None and prefix:
        out[prefix] = math.nan


def _metrics_arrays(docs: list[dict[str, Any]]) -> Metrics:
    flat = []
    flat_texts: list[dict[str, str]] = []
    frames = np.full(len(docs), -1, np.int64)
    for i, d in enumerate(docs):
        f: dict[str, float] = {}
        t: dict[str, str] = {}
        _flatten(d, "", f, t)
        flat_texts.append(t)
        if "frame" in f and math.isfinite(f["frame"]):
            frames[i] = int(f.pop("frame"))
        for k in [k for k in f if k.startswith("timestamp.")]:
            del f[k]  # the frame's time, not a figure
        flat.append(f)
    keys = sorted({k for f in flat for k in f})
    values = {k: np.array([f.get(k, np.nan) for f in flat], float) for k in keys}
    texts = {}
    for k in sorted({k for t in flat_texts for k in t}):
        a = np.empty(len(docs), object)
        a[:] = [t.get(k, "") for t in flat_texts]
        texts[k] = a
    return Metrics(frames, values, texts)


def _hull_checks(rows: list[tuple[int, dict[str, Any]]]) -> HullChecks | None:
    if not rows:
        return None
    n = len(rows)
    frames = np.array([int(r[0]) for r in rows], np.int64)
    # The writer stores NaN (an undetermined score) as JSON null.
    inside = np.array([np.nan if r[1].get("axis_inside") is None else float(r[1]["axis_inside"]) for r in rows])
    near = np.array([np.nan if r[1].get("hull_near") is None else float(r[1]["hull_near"]) for r in rows])
    flagged = np.array([bool(r[1].get("flagged", False)) for r in rows])
    reasons = np.array([str(r[1].get("reason", "")) for r in rows] or [""], object)[:n]
    return HullChecks(frames, inside, near, flagged, reasons)


# -- public API -------------------------------------------------------------------------------------
def read_log(path: "str | Path") -> LogContents:
    """Read a log's poses, metrics, hull checks, metadata and attachments.

    Parameters
    ----------
    path : str or Path
        An MCAP log written by ``silmocap run`` / ``solve``; may be truncated (killed run).

    Returns
    -------
    LogContents
        ``truncated`` and ``warnings`` say whether the file ended early.

    Raises
    ------
    InputError
        Missing file, not an MCAP file, or no ``/pose`` messages.
    """
    path = Path(path)
    _check_file(path)
    rec = _Records(path)
    topics: dict[str, int] = {}
    pose_rows: list[tuple[int, dict[str, Any]]] = []
    metric_docs: list[dict[str, Any]] = []
    hull_rows: list[tuple[int, dict[str, Any]]] = []
    hull_in_metrics: list[tuple[int, dict[str, Any]]] = []
    from mcap_protobuf.decoder import DecoderFactory

    factory = DecoderFactory()
    # Every topic is counted, but only the small JSON ones are decoded here.
    for schema, channel, message in rec.messages(None):
        topics[channel.topic] = topics.get(channel.topic, 0) + 1
        if channel.topic not in (POSE_TOPIC, METRICS_TOPIC, HULL_SCORE_TOPIC) or channel.message_encoding != "json":
            continue
        try:
            doc = _decode(schema, channel, message, factory)
        except (json.JSONDecodeError, UnicodeDecodeError):
            rec.warnings.append(f"{path}: a {channel.topic} message at {message.log_time} ns is not valid JSON; skipped")
            continue
        if channel.topic == POSE_TOPIC:
            pose_rows.append((message.log_time, doc))
        elif channel.topic == METRICS_TOPIC and isinstance(doc, dict):
            metric_docs.append(doc)
            if isinstance(doc.get("hull"), dict):
                hull_in_metrics.append((int(doc.get("frame", -1)), doc["hull"]))
        elif channel.topic == HULL_SCORE_TOPIC and isinstance(doc, dict):
            hull_rows.append((int(doc.get("frame", -1)), doc))
    if not pose_rows:
        what = "is empty or was cut before its first frame" if rec.truncated else "has no /pose messages"
        raise InputError(str(path), what, "give a log written by 'silmocap run' or 'silmocap solve' "
                                          "(topics found: " + (", ".join(sorted(topics)) or "none") + ")")
    # The run writes its scores to /hull/score and may repeat them in /metrics: one source only.
    hull_rows = hull_rows or hull_in_metrics
    meta, atts = rec.metadata_and_attachments()
    poses = _pose_arrays(pose_rows, str(path))
    for w in rec.warnings:
        log.debug("%s", w)  # the command line prints LogContents.warnings itself
    return LogContents(path, poses, _metrics_arrays(metric_docs), _hull_checks(hull_rows), meta, atts, topics,
                       rec.truncated, tuple(dict.fromkeys(rec.warnings)))


@dataclass(frozen=True, eq=False)
class Annotations:
    """A decoded ``foxglove.ImageAnnotations`` message, pixels of the raw image.

    Attributes
    ----------
    polylines : tuple of (N, 2) float64
        Points of each points annotation (line strips / loops / lists / points).
    kinds : tuple of str
        ``"points"``, ``"line_loop"``, ``"line_strip"``, ``"line_list"`` per polyline.
    colors : tuple of (4,) float64
        RGBA in [0, 1] per polyline.
    circles : (K, 3) float64
        ``u, v, diameter`` of circle annotations.
    texts : tuple of (str, (2,) float64)
        Label and its position.
    """

    polylines: tuple[np.ndarray, ...] = ()
    kinds: tuple[str, ...] = ()
    colors: tuple[np.ndarray, ...] = ()
    circles: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    texts: tuple[tuple[str, np.ndarray], ...] = ()

    @classmethod
    def from_proto(cls, msg: Any) -> "Annotations":
        kinds = {1: "points", 2: "line_loop", 3: "line_strip", 4: "line_list"}
        polys, ks, cols = [], [], []
        for p in msg.points:
            polys.append(np.array([[q.x, q.y] for q in p.points], float).reshape(-1, 2))
            ks.append(kinds.get(int(p.type), "points"))
            c = p.outline_color
            cols.append(np.array([c.r, c.g, c.b, c.a if c.a > 0 else 1.0], float))
        circles = np.array([[c.position.x, c.position.y, c.diameter] for c in msg.circles], float).reshape(-1, 3)
        texts = tuple((t.text, np.array([t.position.x, t.position.y], float)) for t in msg.texts)
        return cls(tuple(polys), tuple(ks), tuple(cols), circles, texts)


@dataclass(frozen=True, eq=False)
class FrameViews:
    """What a log holds of one frame in one camera.

    Attributes
    ----------
    camera : str
    frame : int
    image_bgr : (H, W, 3) uint8 or None
        The decoded ``/<camera>/image``.
    mask : (H, W) bool or None
        The decoded ``/<camera>/mask``.
    annotations : Annotations or None
        The decoded ``/<camera>/annotations``.
    """

    camera: str
    frame: int
    image_bgr: np.ndarray | None
    mask: np.ndarray | None
    annotations: Annotations | None


def _decode_image(msg: Any) -> np.ndarray | None:
    import cv2

    buf = np.frombuffer(bytes(msg.data), np.uint8)
    if buf.size == 0:
        return None
    img = cv2.imdecode(buf, cv2.IMREAD_UNCHANGED)
    return img


def read_frame_views(log_or_path: "LogContents | str | Path", camera: str, frame: int) -> FrameViews:
    """The logged image, mask and annotations of ``frame`` in ``camera`` (each None when absent).

    Messages are matched by log time: a frame's topics carry the log time of its ``/pose``
    message.

    Raises
    ------
    InputError
        The frame is not in the log, or the camera has no topic in the log.
    """
    contents = log_or_path if isinstance(log_or_path, LogContents) else read_log(log_or_path)
    try:
        row = contents.poses.index_of(frame)
    except KeyError:
        f = contents.poses.frames
        raise InputError(str(contents.path), f"frame {frame} is not in the log",
                         f"choose a frame between {int(f.min())} and {int(f.max())}") from None
    wanted = {f"/{camera}/image", f"/{camera}/mask", f"/{camera}/annotations"}
    if not wanted & set(contents.topics):
        cams = sorted({t.split("/")[1] for t in contents.topics if t.count("/") == 2
                       and t.rsplit("/", 1)[1] in ("image", "mask", "annotations")})
        raise InputError(str(contents.path), f"the log has no image, mask or annotations of camera {camera!r}",
                         "cameras in the log: " + (", ".join(cams) or "none (run with images/masks logged)"))
    t_ns = int(contents.poses.log_time_ns[row])
    from mcap_protobuf.decoder import DecoderFactory

    factory = DecoderFactory()
    rec = _Records(contents.path)
    found: dict[str, Any] = {}
    for schema, channel, message in rec.messages(wanted, start_ns=t_ns, end_ns=t_ns):
        if channel.topic in found:
            continue
        found[channel.topic] = _decode(schema, channel, message, factory)
    image = mask = None
    if found.get(f"/{camera}/image") is not None:
        image = _decode_image(found[f"/{camera}/image"])
        if image is not None and image.ndim == 2:
            image = np.repeat(image[..., None], 3, axis=-1)
        elif image is not None and image.shape[-1] == 4:
            image = image[..., :3]
    if found.get(f"/{camera}/mask") is not None:
        m = _decode_image(found[f"/{camera}/mask"])
        if m is not None:
            mask = (m if m.ndim == 2 else m[..., 0]) > 0
    ann = found.get(f"/{camera}/annotations")
    return FrameViews(camera, int(frame), image, mask, None if ann is None else Annotations.from_proto(ann))


__all__ = ["PoseTrack", "Metrics", "HullChecks", "LogContents", "Annotations", "FrameViews",
           "read_log", "read_frame_views", "POSE_TOPIC", "METRICS_TOPIC", "HULL_TOPIC", "HULL_SCORE_TOPIC"]
