"""Pictures of a log for a person: trajectory plots (matplotlib, Agg) and per-camera overlays (OpenCV).

Both write PNG files atomically (:func:`pipeline.export.write_bytes_atomic`).
"""
from __future__ import annotations

import io
import logging
from pathlib import Path

import numpy as np

from solver.errors import InputError
from solver.names import BONES, JOINT_INDEX, JOINTS, POSTURES

from .export import write_bytes_atomic
from .logread import FrameViews, LogContents, read_frame_views

log = logging.getLogger(__name__)

PLOT_SIZE_PX: tuple[int, int] = (1400, 1100)
"""Width, height of :func:`plot_log`'s PNG, pixels."""

_STATUS_COLOURS = {"ok": (0.20, 0.65, 0.30), "partial": (0.95, 0.70, 0.15), "failed": (0.85, 0.20, 0.20)}
_POSTURE_COLOURS = {"twisted": (0.45, 0.30, 0.75), "lateral": (0.20, 0.55, 0.85), "upright": (0.30, 0.75, 0.70),
                    None: (0.75, 0.75, 0.75)}


def _joint_colours():
    import matplotlib

    cmap = matplotlib.colormaps["tab20"]
    return [cmap(i % 20) for i in range(len(JOINTS))]


def plot_log(contents: LogContents, path: Path, *, force: bool = False) -> None:
    """Write a PNG of :data:`PLOT_SIZE_PX`: joint z over time, x and y over time, a status /
    posture strip, and the residual series of ``/metrics`` (or hull-check shares when present).
    """
    import matplotlib

    matplotlib.use("Agg", force=True)
    from matplotlib.figure import Figure
    from matplotlib.patches import Patch

    p = contents.poses
    t = p.times_s
    dpi = 100
    fig = Figure(figsize=(PLOT_SIZE_PX[0] / dpi, PLOT_SIZE_PX[1] / dpi), dpi=dpi)
    gs = fig.add_gridspec(5, 1, height_ratios=[3, 3, 3, 0.8, 2.4], hspace=0.45)
    colours = _joint_colours()
    ax_z = fig.add_subplot(gs[0])
    ax_x = fig.add_subplot(gs[1], sharex=ax_z)
    ax_y = fig.add_subplot(gs[2], sharex=ax_z)
    for j, name in enumerate(JOINTS):
        # Dots as well as lines: a joint solved in a frame between nulls is a single point.
        ax_z.plot(t, p.joints_m[:, j, 2], color=colours[j], lw=1.2, marker=".", ms=3, label=name)
        ax_x.plot(t, p.joints_m[:, j, 0], color=colours[j], lw=1.0, marker=".", ms=3)
        ax_y.plot(t, p.joints_m[:, j, 1], color=colours[j], lw=1.0, marker=".", ms=3)
    ax_z.set_ylabel("z [m] (up)")
    ax_x.set_ylabel("x [m]")
    ax_y.set_ylabel("y [m]")
    ax_z.set_title(f"{contents.path.name}: {p.n_frames} frames" + ("  (truncated log)" if contents.truncated else ""))
    ax_z.legend(loc="upper left", bbox_to_anchor=(1.005, 1.0), fontsize=7, frameon=False)
    for ax in (ax_z, ax_x, ax_y):
        ax.grid(True, alpha=0.3)
    # Status and posture as two coloured rows; a frame's cell spans half-way to its neighbours.
    ax_s = fig.add_subplot(gs[3], sharex=ax_z)
    edges = _cell_edges(t)
    # One mesh of F x 2 cells (not F patches), so hour-long logs plot in a moment.
    rgb = np.array([[_POSTURE_COLOURS.get(v, (0.5, 0.5, 0.5)) for v in p.posture],
                    [_STATUS_COLOURS.get(v, (0.5, 0.5, 0.5)) for v in p.status]], float)
    ax_s.pcolormesh(edges, np.array([0.0, 0.5, 1.0]), rgb, shading="flat")
    ax_s.set_yticks([0.75, 0.25], ["status", "posture"])
    ax_s.set_ylim(0, 1)
    handles = [Patch(color=c, label=k) for k, c in _STATUS_COLOURS.items()]
    handles += [Patch(color=_POSTURE_COLOURS[k], label=k or "none") for k in (*POSTURES, None)]
    ax_s.legend(handles=handles, loc="upper left", bbox_to_anchor=(1.005, 1.3), fontsize=7, frameon=False)
    ax_r = fig.add_subplot(gs[4], sharex=ax_z)
    _plot_residuals(ax_r, contents)
    ax_r.set_xlabel("time [s]")
    fig.subplots_adjust(left=0.07, right=0.86, top=0.96, bottom=0.05)
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi)
    write_bytes_atomic(Path(path), buf.getvalue(), force=force)


_MAX_RESIDUALS = 10
"""Residual-like series drawn in :func:`plot_log`'s last panel at most."""


def _cell_edges(t: np.ndarray) -> np.ndarray:
    if t.size == 1:
        return np.array([t[0] - 0.5, t[0] + 0.5])
    mid = (t[1:] + t[:-1]) / 2
    return np.concatenate([[t[0] - (mid[0] - t[0])], mid, [t[-1] + (t[-1] - mid[-1])]])


def _plot_residuals(ax, contents: LogContents) -> None:
    m = contents.metrics
    # Residual-like solver figures: residuals, per-joint sigmas, torso corrections (metres or unitless).
    series = {k: v for k, v in m.matching("resid", "sigma", "correction").items() if not k.startswith("timings")}
    tmap = dict(zip(contents.poses.frames.tolist(), contents.poses.times_s.tolist()))
    tm = np.array([tmap.get(int(f), np.nan) for f in m.frames])
    series = {k: v for k, v in series.items() if np.any(np.isfinite(v))}
    # At most _MAX_RESIDUALS lines, those present in the most frames: a legend of 20 long names
    # would cover the axes (review's summary lists them all).
    names = sorted(series, key=lambda k: (-int(np.isfinite(series[k]).sum()), k))[:_MAX_RESIDUALS]
    drawn = bool(names)
    for name in sorted(names):
        # Dots too: a figure present in isolated frames has no line segment to show it.
        ax.plot(tm, series[name], lw=1.0, marker=".", ms=3, label=name.removeprefix("solver."))
    finite = np.concatenate([series[k][np.isfinite(series[k])] for k in names]) if names else np.array([])
    if finite.size and finite.min() > 0 and finite.max() > 100 * finite.min():
        ax.set_yscale("log")  # one outlier (an ill-conditioned frame) must not flatten the rest
        # Below a micrometre (or a millionth) is numerically zero: not worth 30 decades of axis.
        ax.set_ylim(bottom=max(float(finite.min()), 1e-6) / 2)
    h = contents.hull
    if h is not None:
        th = np.array([tmap.get(int(f), np.nan) for f in h.frames])
        ax2 = ax.twinx()
        ax2.plot(th, h.axis_inside, "k--", lw=0.8, label="hull: axis inside")
        ax2.plot(th, h.hull_near, "k:", lw=0.8, label="hull: near axis")
        ax2.set_ylim(0, 1.05)
        ax2.set_ylabel("hull share")
        ax2.legend(loc="lower right", fontsize=7, frameon=False)
    if drawn:
        ax.set_ylabel("residual / sigma")
        more = len(series) - len(names)
        ax.legend(loc="upper left", bbox_to_anchor=(1.06 if h is not None else 1.005, 1.0), fontsize=6,
                  frameon=False, title=f"+{more} more (silmocap review)" if more > 0 else None, title_fontsize=6)
    else:
        ax.text(0.5, 0.9, "no residuals in /metrics", ha="center", va="center", transform=ax.transAxes, color="0.4")
    ax.grid(True, alpha=0.3)


# -- overlays ---------------------------------------------------------------------------------------
def session_image(session: Path, camera: str, frame: int) -> np.ndarray | None:
    """Frame ``frame`` (index) of ``camera`` from a session folder's video or image sequence (BGR)."""
    import cv2

    session = Path(session)
    frames_dir = session / "frames" / camera
    if frames_dir.is_dir():
        files = sorted(p for p in frames_dir.iterdir() if p.suffix.lower() in (".png", ".jpg", ".jpeg"))
        if 0 <= frame < len(files):
            return cv2.imread(str(files[frame]), cv2.IMREAD_COLOR)
        return None
    videos = sorted((session / "videos").glob(f"{camera}.*")) if (session / "videos").is_dir() else []
    if not videos:
        return None
    cap = cv2.VideoCapture(str(videos[0]))
    try:
        # Read sequentially: seeking by frame number is inexact for some codecs.
        for _ in range(frame):
            if not cap.grab():
                return None
        ok, img = cap.read()
        return img if ok else None
    finally:
        cap.release()


def _colour_bgr(rgba: np.ndarray) -> tuple[int, int, int]:
    r, g, b = (int(round(255 * float(np.clip(c, 0, 1)))) for c in rgba[:3])
    return (b, g, r)


def draw_overlay(base_bgr: np.ndarray, views: FrameViews, joints_px: np.ndarray | None,
                 *, mask: np.ndarray | None = None) -> np.ndarray:
    """A copy of ``base_bgr`` (H, W, 3) uint8 with the mask outline, the logged annotations (centre
    lines, points, labels) and the solved skeleton projected into the camera.

    Parameters
    ----------
    joints_px : (15, 2) float64 or None
        The frame's joints projected into this camera, pixels; NaN = null joint.
    mask : (H, W) bool or None
        Drawn as a thin cyan outline.
    """
    import cv2

    img = np.ascontiguousarray(base_bgr.copy())
    H, W = img.shape[:2]
    scale = max(1.0, max(H, W) / 640.0)
    th = max(1, int(round(2 * scale)))
    if mask is not None and mask.shape == (H, W):
        contours, _ = cv2.findContours(mask.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
        cv2.drawContours(img, contours, -1, (255, 255, 0), max(1, th // 2))
    ann = views.annotations
    if ann is not None:
        for pts, kind, col in zip(ann.polylines, ann.kinds, ann.colors):
            c = _colour_bgr(col)
            ok = np.all(np.isfinite(pts), axis=-1)
            q = np.round(pts[ok]).astype(np.int32)
            if kind == "points" or len(q) < 2:
                for u, v in q:
                    cv2.circle(img, (int(u), int(v)), th + 2, c, -1, cv2.LINE_AA)
            elif kind == "line_list":
                for a, b in zip(q[0::2], q[1::2]):
                    cv2.line(img, tuple(map(int, a)), tuple(map(int, b)), c, th, cv2.LINE_AA)
            else:
                cv2.polylines(img, [q.reshape(-1, 1, 2)], kind == "line_loop", c, th, cv2.LINE_AA)
        for u, v, d in ann.circles:
            if np.isfinite(u) and np.isfinite(v):
                cv2.circle(img, (int(round(u)), int(round(v))), max(2, int(round(d / 2))), (0, 200, 255), th, cv2.LINE_AA)
        for text, (u, v) in ann.texts:
            if np.isfinite(u) and np.isfinite(v):
                x0, y0 = int(round(u)) + 4, int(round(v)) - 4
                # A long line (the status line: camera, frame, area, reason) wrapped to the image's
                # width; in the lower half it grows upwards so its last line stays where it was.
                lines = _wrap(text, max(40, W - x0 - 4), scale)
                lh = _line_height(scale)
                top = y0 - (len(lines) - 1) * lh if y0 > H / 2 else y0
                for k, line in enumerate(lines):
                    _label(img, line, (x0, top + k * lh), (255, 255, 255), scale)
    if joints_px is not None:
        from .log import LEFT_RGBA, RIGHT_RGBA

        # The log's side colours (left orange, right blue, as /skeleton and the annotations), so a
        # limb has one colour in Foxglove and here.
        left, right, torso = _colour_bgr(LEFT_RGBA), _colour_bgr(RIGHT_RGBA), (80, 255, 80)
        ok = np.all(np.isfinite(joints_px), axis=-1)
        for a, b in BONES:
            ia, ib = JOINT_INDEX[a], JOINT_INDEX[b]
            if ok[ia] and ok[ib]:
                side = a.split("_")[0]
                c = right if side == "right" else (left if side == "left" else torso)
                cv2.line(img, _pt(joints_px[ia]), _pt(joints_px[ib]), c, th, cv2.LINE_AA)
        y = int(round(16 * scale))
        x = 8
        grey = (230, 230, 230)
        for text, c in (("solved:", grey), ("left", left), ("right", right), ("torso", torso), ("|", grey),
                        ("grey:", grey), ("silhouette", grey), ("skeleton,", grey), ("cyan:", grey),
                        ("mask", grey), ("outline", grey)):
            w = _text_width(text + " ", scale)
            if x + w > W - 4 and x > 8:  # the key wraps on a narrow image
                x, y = 8, y + _line_height(scale)
            _label(img, text, (x, y), c, scale)
            x += w
        for j, name in enumerate(JOINTS):
            if ok[j]:
                cv2.circle(img, _pt(joints_px[j]), th + 2, (255, 255, 255), -1, cv2.LINE_AA)
                if ann is None or not ann.texts:
                    _label(img, _short(name), (_pt(joints_px[j])[0] + 5, _pt(joints_px[j])[1] + 4), (230, 230, 230), scale)
    return img


def _pt(p: np.ndarray) -> tuple[int, int]:
    return int(round(float(p[0]))), int(round(float(p[1])))


def _short(name: str) -> str:
    parts = name.split("_")
    return (parts[0][0].upper() + "." + parts[1]) if len(parts) == 2 else name


def _text_width(text: str, scale: float) -> int:
    import cv2

    return int(cv2.getTextSize(text, cv2.FONT_HERSHEY_SIMPLEX, 0.4 * scale, max(1, int(round(scale))))[0][0])


def _line_height(scale: float) -> int:
    return int(round(14 * scale))


def _wrap(text: str, max_width: int, scale: float) -> list[str]:
    """``text`` in lines of at most ``max_width`` pixels (:func:`_label`'s font), split at spaces."""
    lines: list[str] = []
    current = ""
    for word in text.split(" "):
        trial = f"{current} {word}" if current else word
        if current and _text_width(trial, scale) > max_width:
            lines.append(current)
            current = word
        else:
            current = trial
    lines.append(current)
    return lines


def _label(img: np.ndarray, text: str, org: tuple[int, int], colour, scale: float) -> None:
    import cv2

    fs = 0.4 * scale
    th = max(1, int(round(scale)))
    # A dark outline from copies shifted by a pixel, at the text's own thickness: OpenCV's glyph
    # advance grows with the thickness, so an outline drawn thicker runs ahead of the text and the
    # line reads doubled.
    x, y = org
    for dx, dy in ((-1, -1), (-1, 1), (1, -1), (1, 1), (0, -1), (0, 1), (-1, 0), (1, 0)):
        cv2.putText(img, text, (x + dx, y + dy), cv2.FONT_HERSHEY_SIMPLEX, fs, (0, 0, 0), th, cv2.LINE_AA)
    cv2.putText(img, text, org, cv2.FONT_HERSHEY_SIMPLEX, fs, colour, th, cv2.LINE_AA)


def overlay_frame(contents: LogContents, camera: str, frame: int, path: Path, *,
                  session: Path | None = None, force: bool = False) -> str:
    """Draw frame ``frame`` of ``camera`` (see :func:`draw_overlay`) into PNG ``path``.

    The picture under the drawing is, in order of preference: the logged ``/<camera>/image``,
    the session's video / frame (with ``session``), the logged mask (grey), or a black image of
    the camera's size. Returns which one was used.

    Raises
    ------
    InputError
        Unknown camera or frame.
    """
    import cv2

    rig = contents.rig()
    if rig is None and session is not None and (Path(session) / "calibration.toml").is_file():
        from solver.camera import Rig
        from .logread import _toml_loads

        src = Path(session) / "calibration.toml"
        rig = Rig.from_dict(_toml_loads(src.read_text(), str(src)), source=str(src))
    cam = None
    if rig is not None:
        if camera not in rig.names:
            raise InputError(str(contents.path), f"no camera {camera!r} in the log's calibration",
                             "cameras: " + ", ".join(rig.names))
        cam = rig[camera]
    try:
        views = read_frame_views(contents, camera, frame)
    except InputError:
        if cam is None and session is None:
            raise
        try:
            contents.poses.index_of(frame)
        except KeyError:
            raise
        views = FrameViews(camera, int(frame), None, None, None)
    base, source = views.image_bgr, "logged image"
    if base is None and session is not None:
        base, source = session_image(Path(session), camera, frame), f"session {session}"
        if base is None:
            log.warning("no frame %d of %s in session %s", frame, camera, session)
    if base is None and views.mask is not None:
        base, source = np.repeat((views.mask.astype(np.uint8) * 110)[..., None], 3, axis=-1), "logged mask"
    if base is None:
        if cam is None:
            raise InputError(str(contents.path), f"frame {frame} of {camera} has no image, mask or calibration",
                             "give --session SESSION to draw over its video")
        base, source = np.zeros((cam.size[1], cam.size[0], 3), np.uint8), "blank (no image in the log)"
    joints_px = None
    if cam is not None:
        joints_px = cam.project(contents.poses.joints_m[contents.poses.index_of(frame)])
    img = draw_overlay(base, views, joints_px, mask=views.mask)
    ok, png = cv2.imencode(".png", img)
    if not ok:  # pragma: no cover - OpenCV always encodes uint8 BGR
        raise RuntimeError("PNG encoding failed")
    write_bytes_atomic(Path(path), png.tobytes(), force=force)
    return source


__all__ = ["PLOT_SIZE_PX", "plot_log", "draw_overlay", "overlay_frame", "session_image"]
