"""Loading and validating a session folder (CONTRACT.md "A session folder").

:func:`load_session` parses ``calibration.toml`` and ``body.toml`` once, finds one video or image
sequence per calibrated camera and checks everything a run needs *before* any frame is processed,
so that a user's mistake costs one line and no half-written output:

- a missing or unparsable calibration / body (TOML syntax errors name the line);
- a calibrated camera without a video or image folder (named), a video without a calibration;
- a video or image whose size differs from the calibration's ``size``;
- an unreadable or truncated video (the last frame its header announces cannot be decoded);
- a numbered image sequence with a gap (the first missing number is named);
- videos of different lengths are *not* an error: the common part is processed and a warning
  names the files (:attr:`Session.warnings`).

Errors are :class:`solver.errors.InputError` (file, problem, fix).
"""
from __future__ import annotations

import logging
import os
import re
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping

from solver.body import Body
from solver.camera import Rig
from solver.errors import InputError

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

log = logging.getLogger(__name__)

VIDEO_EXTENSIONS: tuple[str, ...] = (".mp4", ".avi", ".mkv", ".mov")
IMAGE_EXTENSIONS: tuple[str, ...] = (".png", ".jpg", ".jpeg")
DEFAULT_FPS = 30.0
"""Frame rate of image sequences whose calibration ``[metadata]`` gives no ``fps``."""


@dataclass(frozen=True)
class CameraSource:
    """Where one camera's frames come from.

    Attributes
    ----------
    camera : str
        The camera's name in calibration.toml.
    kind : str
        ``"video"`` or ``"frames"``.
    path : Path
        The video file, or the image folder.
    files : tuple of Path
        The images of an image sequence, sorted by name; empty for a video.
    n_frames : int
        Frames available from this source.
    fps : float or None
        The video's frame rate (None for an image sequence).
    size : (2,) int
        Width, height in pixels, as decoded.
    """

    camera: str
    kind: str
    path: Path
    files: tuple[Path, ...]
    n_frames: int
    fps: float | None
    size: tuple[int, int]


@dataclass(frozen=True)
class Session:
    """A validated session folder.

    Attributes
    ----------
    root : Path
        The session folder.
    rig : Rig
        All calibrated cameras, in calibration order.
    body : Body
        The subject's dimensions.
    sources : tuple of CameraSource
        One per camera of ``rig``, same order.
    backgrounds : mapping of str to Path
        ``background/<camera>.png`` of the cameras that have one.
    n_frames : int
        Frames common to every camera (the shortest source).
    fps : float
        Frames per second (the videos', else calibration ``[metadata] fps``, else 30).
    calibration_path, body_path : Path
    calibration_text, body_text : str
        The two files' text, kept for the log's attachments.
    warnings : tuple of str
        Problems that do not stop a run (videos of different lengths, ...).
    """

    root: Path
    rig: Rig
    body: Body
    sources: tuple[CameraSource, ...]
    backgrounds: Mapping[str, Path]
    n_frames: int
    fps: float
    calibration_path: Path
    body_path: Path
    calibration_text: str = field(repr=False)
    body_text: str = field(repr=False)
    warnings: tuple[str, ...] = ()

    @property
    def cameras(self) -> tuple[str, ...]:
        return self.rig.names

    def source(self, camera: str) -> CameraSource:
        for s in self.sources:
            if s.camera == camera:
                return s
        raise KeyError(camera)

    def frame_time_ns(self, frame: int) -> int:
        """Log time of ``frame``: its time from the session's start, nanoseconds."""
        return frame_time_ns(frame, self.fps)


def frame_time_ns(frame: int, fps: float) -> int:
    """Time of frame ``frame`` at ``fps`` frames per second from the start, integer nanoseconds."""
    return int(round(frame * 1e9 / fps))


# -- TOML files ------------------------------------------------------------------------------------

def read_toml(path: Path, what: str) -> tuple[dict[str, Any], str]:
    """Parsed TOML and its text; :class:`InputError` for a missing file or a syntax error (with line)."""
    path = Path(path)
    if not path.is_file():
        raise InputError(str(path), f"{what} not found", f"create {path.name} (see the README's session layout)")
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(str(path), f"cannot read {what}: {exc}", "check the file's permissions and encoding (UTF-8)") from None
    try:
        return tomllib.loads(text), text
    except tomllib.TOMLDecodeError as exc:
        # tomllib's message ends with "(at line L, column C)".
        raise InputError(str(path), f"TOML syntax error: {exc}", "fix the line named (TOML: key = value, [table])") from None


def load_rig(path: Path) -> tuple[Rig, str]:
    """The rig of a calibration.toml and its text."""
    doc, text = read_toml(path, "calibration")
    return Rig.from_dict(doc, source=str(path)), text


def load_body(path: Path) -> tuple[Body, str]:
    """The body of a body.toml and its text."""
    doc, text = read_toml(path, "body dimensions")
    return Body.from_dict(doc, source=str(path)), text


def calibration_fps(path: Path) -> float | None:
    """``[metadata] fps`` of a calibration.toml, if it is a positive number."""
    try:
        doc = tomllib.loads(Path(path).read_text(encoding="utf-8"))
    except (OSError, tomllib.TOMLDecodeError):
        return None
    fps = doc.get("metadata", {}).get("fps") if isinstance(doc.get("metadata"), dict) else None
    if isinstance(fps, (int, float)) and not isinstance(fps, bool) and fps > 0:
        return float(fps)
    return None


# -- videos and image sequences --------------------------------------------------------------------

_NUMBER = re.compile(r"(\d+)(?!.*\d)")  # the last run of digits in a name


def _image_files(folder: Path) -> tuple[Path, ...]:
    files = sorted((p for p in folder.iterdir() if p.suffix.lower() in IMAGE_EXTENSIONS and p.is_file()),
                   key=lambda p: p.name)
    return tuple(files)


def check_sequence_gaps(files: tuple[Path, ...], folder: Path) -> None:
    """:class:`InputError` if the numbered names of an image sequence skip a number."""
    numbers = []
    for f in files:
        m = _NUMBER.search(f.stem)
        if m is None:
            return  # not a numbered sequence: name order is all there is
        numbers.append(int(m.group(1)))
    for a, b, fa, fb in zip(numbers, numbers[1:], files, files[1:]):
        if b != a + 1:
            missing = a + 1
            raise InputError(str(folder), f"image sequence has a gap: {fa.name} is followed by {fb.name} (frame {missing} is missing)",
                             "frames are synchronised by index; restore the missing images or renumber the sequence")


def probe_video(path: Path) -> tuple[int, float, tuple[int, int]]:
    """Frame count, fps and (width, height) of a video; :class:`InputError` if unreadable or truncated."""
    from .video import open_capture

    import cv2

    cap = open_capture(path)
    try:
        if not cap.isOpened():
            raise InputError(str(path), "cannot open the video (unknown format or damaged file)",
                             "re-export it as mp4 (H.264), avi or mkv")
        ok, image = cap.read()
        if not ok or image is None:
            raise InputError(str(path), "the video has no readable frame", "re-export the video")
        n = int(round(cap.get(cv2.CAP_PROP_FRAME_COUNT)))
        fps = float(cap.get(cv2.CAP_PROP_FPS))
        size = (int(image.shape[1]), int(image.shape[0]))
        if n <= 0:
            raise InputError(str(path), "the video does not say how many frames it has",
                             "re-export it (e.g. ffmpeg -i IN -c:v libx264 OUT.mp4)")
        if n > 1:
            n = _decodable_frames(cap, n, path)
    finally:
        cap.release()
    return n, (fps if fps > 0 else DEFAULT_FPS), size


def _decodable_frames(cap, n: int, path: Path) -> int:
    """The number of frames of a video announcing ``n``: ``n``, or slightly fewer (warning).

    A truncated file keeps its header's count but cannot decode its end: an error. Headers also
    overstate by a frame or two (B-frames, variable frame rate): an end within the last
    ``max(2, 1 %)`` frames is accepted, with a warning.
    """
    import math

    import cv2

    cap.set(cv2.CAP_PROP_POS_FRAMES, n - 1)
    ok, _ = cap.read()
    if ok:
        return n
    tolerance = max(2, math.ceil(0.01 * n))
    start = max(0, n - tolerance - 1)
    cap.set(cv2.CAP_PROP_POS_FRAMES, start)
    count = start
    while count < n:
        ok, _ = cap.read()
        if not ok:
            break
        count += 1
    if count > start and count >= n - tolerance:
        log.warning("%s: the header announces %d frames, %d can be decoded; using %d", path, n, count, count)
        return count
    raise InputError(str(path), f"the video is truncated: its header announces {n} frames but frame {n - 1} cannot be decoded",
                     "copy the complete file again, or re-export it")


def _image_size(path: Path) -> tuple[int, int]:
    import cv2

    image = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if image is None:
        raise InputError(str(path), "cannot read the image", "replace it with a readable PNG or JPEG")
    return int(image.shape[1]), int(image.shape[0])


def find_source(root: Path, camera: str) -> CameraSource:
    """The video or image sequence of ``camera`` in session folder ``root``."""
    videos = [root / "videos" / f"{camera}{ext}" for ext in VIDEO_EXTENSIONS]
    videos += [p for p in (root / "videos").glob(f"{camera}.*") if p.suffix.lower() in VIDEO_EXTENSIONS and p not in videos] \
        if (root / "videos").is_dir() else []
    found = [p for p in videos if p.is_file()]
    folder = root / "frames" / camera
    if found and folder.is_dir():
        raise InputError(str(root), f"camera {camera!r} has both {found[0].relative_to(root)} and frames/{camera}/",
                         "keep one of the two")
    if len(found) > 1:
        raise InputError(str(root), f"camera {camera!r} has several videos: {', '.join(str(p.relative_to(root)) for p in found)}",
                         "keep one video per camera")
    if found:
        n, fps, size = probe_video(found[0])
        return CameraSource(camera, "video", found[0], (), n, fps, size)
    if folder.is_dir():
        files = _image_files(folder)
        if not files:
            raise InputError(str(folder), "the image folder holds no .png or .jpg", "put the camera's frames there, or remove the folder")
        check_sequence_gaps(files, folder)
        return CameraSource(camera, "frames", folder, files, len(files), None, _image_size(files[0]))
    raise InputError(str(root), f"camera {camera!r} of calibration.toml has no video or images",
                     f"add videos/{camera}.mp4 (or .avi/.mkv/.mov) or frames/{camera}/*.png, or remove the camera from calibration.toml")


def load_session(root: "str | os.PathLike[str]", *, cameras: "tuple[str, ...] | None" = None) -> Session:
    """Load and validate session folder ``root``.

    Parameters
    ----------
    root : path
        The session folder.
    cameras : tuple of str, optional
        Only these cameras (others need no video). Unknown names are an error.

    Returns
    -------
    Session
        With :attr:`Session.rig` restricted to ``cameras`` when given.
    """
    root = Path(root)
    if not root.is_dir():
        raise InputError(str(root), "is a file, not a session folder" if root.exists() else "no such session folder",
                         "give the folder holding calibration.toml, body.toml and videos/"
                         + (f" (here: {root.parent})" if root.exists() and (root.parent / "calibration.toml").is_file() else ""))
    cal_path, body_path = root / "calibration.toml", root / "body.toml"
    rig, cal_text = load_rig(cal_path)
    body, body_text = load_body(body_path)
    _check_extra_sources(root, rig)
    if cameras is not None:
        unknown = [c for c in cameras if c not in rig.names]
        if unknown:
            raise InputError(str(cal_path), f"no camera named {unknown[0]!r}", f"choose among {', '.join(rig.names)}")
        rig = rig.subset(list(cameras))
    sources = []
    for cam in rig.cameras:
        src = find_source(root, cam.name)
        if tuple(src.size) != tuple(cam.size):
            raise InputError(str(src.path), f"frames are {src.size[0]}x{src.size[1]} but calibration.toml says camera {cam.name!r} is {cam.size[0]}x{cam.size[1]}",
                             "use the calibration made for these videos (size = [width, height])")
        sources.append(src)
    warnings = []
    lengths = {s.n_frames for s in sources}
    n_frames = min(lengths)
    if len(lengths) > 1:
        detail = ", ".join(f"{s.path.relative_to(root)}: {s.n_frames}" for s in sources)
        msg = f"{root}: cameras have different numbers of frames ({detail}); processing the first {n_frames}"
        warnings.append(msg)
        log.warning(msg)
    backgrounds = {}
    for cam in rig.names:
        p = root / "background" / f"{cam}.png"
        if p.is_file():
            size = _image_size(p)
            if size != tuple(rig[cam].size):
                raise InputError(str(p), f"background is {size[0]}x{size[1]} but camera {cam!r} is {rig[cam].size[0]}x{rig[cam].size[1]}",
                                 "photograph the empty scene with the same camera settings")
            backgrounds[cam] = p
    video_fps = [s.fps for s in sources if s.fps]
    fps = video_fps[0] if video_fps else (calibration_fps(cal_path) or DEFAULT_FPS)
    if video_fps and max(video_fps) - min(video_fps) > 1e-3 * max(video_fps):
        msg = f"{root}: videos have different frame rates ({', '.join(f'{f:g}' for f in video_fps)}); frames are matched by index, times use {fps:g} fps"
        warnings.append(msg)
        log.warning(msg)
    return Session(root=root, rig=rig, body=body, sources=tuple(sources), backgrounds=backgrounds, n_frames=n_frames,
                   fps=fps, calibration_path=cal_path, body_path=body_path, calibration_text=cal_text,
                   body_text=body_text, warnings=tuple(warnings))


def _check_extra_sources(root: Path, rig: Rig) -> None:
    """Videos / image folders naming no calibrated camera are probably a naming mistake: say so (warning)."""
    names = set(rig.names)
    extra = []
    if (root / "videos").is_dir():
        extra += [p.name for p in (root / "videos").iterdir() if p.suffix.lower() in VIDEO_EXTENSIONS and p.stem not in names]
    if (root / "frames").is_dir():
        extra += [f"frames/{p.name}/" for p in (root / "frames").iterdir() if p.is_dir() and p.name not in names]
    if (root / "background").is_dir():
        images = [p for p in (root / "background").iterdir() if p.suffix.lower() in (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff")]
        extra += [f"background/{p.name}" for p in images if p.stem not in names]
        other = sorted(f"background/{p.name}" for p in images if p.stem in names and p.suffix != ".png")
        if other:
            log.warning("%s: %s ignored: a background is read from background/<camera>.png; convert it to PNG",
                        root, ", ".join(other))
    if extra:
        log.warning("%s: %s: no camera of calibration.toml has that name (ignored; a naming mistake?)", root, ", ".join(sorted(extra)))


def parse_frame_range(text: "str | None", n_frames: int, *, source: str = "--frames") -> range:
    """``START:STOP`` (Python slice, either end optional, negative from the end) -> frame range."""
    if text is None:
        return range(n_frames)
    m = re.fullmatch(r"\s*(-?\d*)\s*:\s*(-?\d*)\s*", text)
    if not m:
        raise InputError(source, f"{text!r} is not START:STOP", "write e.g. --frames 0:100 or --frames 50:")
    start = int(m.group(1)) if m.group(1) else None
    stop = int(m.group(2)) if m.group(2) else None
    r = range(n_frames)[slice(start, stop)]
    if len(r) == 0:
        raise InputError(source, f"{text!r} selects no frame of the {n_frames}", f"choose a range within 0:{n_frames}")
    return r


__all__ = ["CameraSource", "Session", "load_session", "load_rig", "load_body", "read_toml", "frame_time_ns",
           "parse_frame_range", "check_sequence_gaps", "probe_video", "DEFAULT_FPS"]
