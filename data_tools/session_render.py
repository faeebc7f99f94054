"""Write a rendered session (CONTRACT.md "A rendered session") with its exact ground truth.

``render_session`` draws a subject, a motion, a rig and a room from one seed, renders every frame
in every camera and writes, into a temporary folder next to the target that is renamed at the
end (so an interrupted run leaves nothing half-written)::

    calibration.toml  body.toml  videos/<camera>.mp4 | frames/<camera>/<frame:06d>.png
    background/<camera>.png
    truth/joints.json  truth/observations.json  truth/masks/<camera>/<frame:06d>.png
    truth/render.json  (how it was made: scenario, seed, effects, light, subject's look)

Independent random streams are spawned from the seed for the subject, the motion, the rig, the
room and the noise, so e.g. a longer sequence of the same seed has the same subject and room.
"""
from __future__ import annotations

import json
import os
import shutil
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Callable

import cv2
import numpy as np
import tomli_w

from solver.body import Body
from solver.camera import Rig
from solver.errors import InputError, SilmocapError
from solver.names import JOINTS
from solver.observations import Observations, observations_to_json

from .bodies import random_body, random_look
from .figure import Figure, build_figure
from .kinematics import forward
from .raycast import Effects, Renderer
from .rigs import RIG_KINDS, make_rig
from .room import Room, make_room
from .scenarios import SCENARIOS, Motion, make_motion
from .synthetic import exact_observations

FRAME_FORMATS: tuple[str, ...] = ("mp4", "png")
FOURCC = "mp4v"  # what OpenCV's pip wheel encodes (its FFmpeg has no H.264 encoder)


@dataclass(frozen=True)
class RenderOptions:
    """What to render. Sizes in pixels (width, height), frame rate in frames per second."""

    scenario: str = "mixed"
    n_cameras: int = 4
    n_frames: int = 90
    size: tuple[int, int] = (640, 480)
    fps: float = 30.0
    seed: int = 0
    rig: str = "ring"
    distortion: bool = True
    frames_format: str = "mp4"
    effects: Effects = field(default_factory=Effects)

    def check(self) -> None:
        """Raise :class:`InputError` for an option out of range."""
        src = "silmocap render"
        if self.scenario not in SCENARIOS:
            raise InputError(src, f"unknown scenario {self.scenario!r}", f"choose one of {', '.join(SCENARIOS)}")
        if not 2 <= self.n_cameras <= 16:
            raise InputError(src, f"--cameras {self.n_cameras}", "use 2 to 16 cameras")
        if self.n_frames < 1:
            raise InputError(src, f"--frames {self.n_frames}", "render at least 1 frame")
        if self.size[0] < 32 or self.size[1] < 32:
            raise InputError(src, f"--size {self.size[0]}x{self.size[1]}", "use at least 32x32 pixels")
        if not self.fps > 0:
            raise InputError(src, f"--fps {self.fps}", "the frame rate must be positive")
        if self.rig not in RIG_KINDS:
            raise InputError(src, f"unknown rig {self.rig!r}", f"choose one of {', '.join(RIG_KINDS)}")
        if self.frames_format not in FRAME_FORMATS:
            raise InputError(src, f"unknown frames format {self.frames_format!r}", f"choose one of {', '.join(FRAME_FORMATS)}")


def check_target(out: Path, force: bool) -> None:
    """Refuse a target that exists and is not an empty folder, unless ``force``."""
    if out.exists():
        if not out.is_dir():
            raise InputError(str(out), "exists and is not a folder", "choose another output path")
        if any(out.iterdir()) and not force:
            raise InputError(str(out), "exists and is not empty", "choose another folder or pass --force to replace it")


def _json(path: Path, doc: object) -> None:
    with open(path, "w") as fh:
        json.dump(doc, fh, separators=(",", ":"))


def _imwrite(path: Path, img: np.ndarray, *, mask: bool = False) -> None:
    # Masks as 1-bit PNGs (they decode to 0 / 255 in 8 bits): a tenth of the size.
    params = [cv2.IMWRITE_PNG_BILEVEL, 1, cv2.IMWRITE_PNG_COMPRESSION, 9] if mask else [cv2.IMWRITE_PNG_COMPRESSION, 6]
    if not cv2.imwrite(str(path), img, params):
        raise SilmocapError(f"{path}: could not write the image")


class FrameWriter:
    """Writes each frame's images (video or PNGs) and masks on a background thread.

    OpenCV's encoders release the GIL, so encoding overlaps the next frame's rendering. A context
    manager: leaving it (normally or by an exception) finishes the queue, closes the videos and
    re-raises the first writing error.
    """

    def __init__(self, root: Path, rig: Rig, fps: float, frames_format: str, *, depth: int = 4) -> None:
        import queue
        import threading

        self._root, self._names, self._format = root, rig.names, frames_format
        self._videos: list = []
        for cam in rig.cameras:
            (root / "truth" / "masks" / cam.name).mkdir(parents=True, exist_ok=True)
            if frames_format == "mp4":
                (root / "videos").mkdir(exist_ok=True)
                wr = cv2.VideoWriter(str(root / "videos" / f"{cam.name}.mp4"), cv2.VideoWriter_fourcc(*FOURCC), fps, cam.size)
                if not wr.isOpened():
                    self._release()
                    raise SilmocapError(f"OpenCV cannot encode {FOURCC!r} video here; use --frames-format png")
                self._videos.append(wr)
            else:
                (root / "frames" / cam.name).mkdir(parents=True, exist_ok=True)
        self.busy_s = 0.0  # seconds spent writing, on the writer thread
        self._queue: "queue.Queue" = queue.Queue(maxsize=depth)
        self._error: BaseException | None = None
        self._thread = threading.Thread(target=self._run, name="silmocap-render-writer", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while True:
            item = self._queue.get()
            if item is None:
                return
            if self._error is not None:
                continue
            f, views = item
            t0 = time.perf_counter()
            try:
                for c, (name, rv) in enumerate(zip(self._names, views)):
                    if self._format == "mp4":
                        self._videos[c].write(rv.image)
                    else:
                        _imwrite(self._root / "frames" / name / f"{f:06d}.png", rv.image)
                    _imwrite(self._root / "truth" / "masks" / name / f"{f:06d}.png", rv.mask.astype(np.uint8) * 255, mask=True)
            except BaseException as exc:  # handed to the rendering thread in put() / __exit__
                self._error = exc
            self.busy_s += time.perf_counter() - t0

    def put(self, frame: int, views: list) -> None:
        """Queue one frame's :class:`data_tools.raycast.RenderedView` of every camera (rig order)."""
        if self._error is not None:
            raise self._error
        self._queue.put((frame, views))

    def _release(self) -> None:
        for wr in self._videos:
            wr.release()

    def __enter__(self) -> "FrameWriter":
        return self

    def __exit__(self, *exc: object) -> None:
        self._queue.put(None)
        self._thread.join()
        self._release()
        if self._error is not None and exc[0] is None:
            raise self._error


def render_session(out: Path | str, options: RenderOptions, *, force: bool = False,
                   progress: Callable[[int], None] | None = None) -> Path:
    """Render ``options`` into the session folder ``out``; returns its path.

    ``progress(n)`` is called after each rendered frame with ``n = 1``.
    """
    options.check()
    out = Path(out)
    check_target(out, force)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.parent / f".{out.name}.rendering-{os.getpid()}"
    if tmp.exists():
        shutil.rmtree(tmp)
    tmp.mkdir()
    try:
        _render_into(tmp, options, progress)
        if out.exists():
            old = out.parent / f".{out.name}.old-{os.getpid()}"
            out.rename(old)
            tmp.rename(out)
            shutil.rmtree(old)
        else:
            tmp.rename(out)
    finally:
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)
    return out


@dataclass(frozen=True, eq=False)
class Plan:
    """Everything a session is drawn from (no images): subject, motion, truth, rig, room."""

    options: RenderOptions
    body: Body
    figure: Figure
    motion: Motion
    joints_m: np.ndarray          # (F, 15, 3) metres
    rig: Rig
    room: Room | None
    driver_rot: np.ndarray        # (F, 12, 3, 3) mesh driver frames
    driver_origin: np.ndarray     # (F, 12, 3)
    noise_rng: np.random.Generator

    def observations(self) -> Observations:
        """The exact projections of the truth joints; points outside an image are missing."""
        return exact_observations(self.rig, self.joints_m, clip_to_image=True)


def plan_session(o: RenderOptions, *, with_room: bool = True) -> Plan:
    """Draw the subject, motion, rig and room of ``o`` (deterministic in ``o.seed``).

    ``with_room=False`` skips the room's textures (``room`` is then None): for truth-only uses.
    """
    o.check()
    streams = [np.random.default_rng(s) for s in np.random.SeedSequence(o.seed).spawn(5)]
    rng_body, rng_motion, rng_rig, rng_room, rng_noise = streams
    body = random_body(rng_body)
    look = random_look(body, rng_body)
    figure = build_figure(body, look)
    motion = make_motion(o.scenario, figure, o.n_frames, o.fps, rng_motion)
    joints = forward(body, motion.params)
    R, org = figure.frames(motion.params, joints)
    # Every camera must see the whole subject in every frame: fit the rig to the mesh's vertices.
    # Every vertex of (up to) 120 evenly spaced frames, the last one included.
    step = max(1, o.n_frames // 120)
    pts = np.concatenate([figure.vertices(R[f], org[f])[0] for f in range(0, o.n_frames, step)]
                         + [figure.vertices(R[-1], org[-1])[0]])
    rig = make_rig(rng_rig, o.n_cameras, pts, kind=o.rig, size=o.size, distortion=o.distortion)
    centre = (pts.min(0)[:2] + pts.max(0)[:2]) / 2.0
    reach = np.max(np.abs(np.concatenate([rig.centers[:, :2], pts[:, :2]]) - centre), axis=0)
    room = make_room(rng_room, centre, reach + 0.8, min_height_m=float(rig.centers[:, 2].max()) + 0.4) if with_room else None
    return Plan(o, body, figure, motion, joints, rig, room, R, org, rng_noise)


def _render_into(root: Path, o: RenderOptions, progress: Callable[[int], None] | None) -> None:
    plan = plan_session(o)
    body, figure, motion, joints, rig, room = plan.body, plan.figure, plan.motion, plan.joints_m, plan.rig, plan.room
    look, R, org, rng_noise = figure.look, plan.driver_rot, plan.driver_origin, plan.noise_rng
    renderer = Renderer(rig, room, o.effects, rng_noise, fps=o.fps)

    for sub in ("background", "truth/masks"):
        (root / sub).mkdir(parents=True)
    for cam, view in zip(rig.cameras, renderer.views):
        cv2.imwrite(str(root / "background" / f"{cam.name}.png"), view.plate, [cv2.IMWRITE_PNG_COMPRESSION, 9])
    colours = figure.palette()[figure.colour_index]
    with FrameWriter(root, rig, o.fps, o.frames_format) as writer:
        for f in range(o.n_frames):
            v, n = figure.vertices(R[f], org[f])
            writer.put(f, renderer.render(v, n, figure.triangles, colours, figure.part_starts))
            if progress is not None:
                progress(1)

    cal = rig.to_dict()
    cal["metadata"] = {"generator": "silmocap render", "scenario": o.scenario, "seed": int(o.seed), "fps": float(o.fps)}
    with open(root / "calibration.toml", "wb") as fh:
        tomli_w.dump(cal, fh)
    with open(root / "body.toml", "wb") as fh:
        tomli_w.dump(body.to_dict(), fh)
    frames = []
    for f in range(o.n_frames):
        frames.append({"frame": f, "joints": {name: joints[f, j].tolist() for j, name in enumerate(JOINTS)},
                       "posture": str(motion.posture[f]), "phase": str(motion.phase[f]),
                       "transition": bool(motion.transition[f]),
                       "torso_deg": dict(zip(("twist", "lean", "bow"), motion.torso_deg[f].round(6).tolist()))})
    _json(root / "truth" / "joints.json", {"joints": list(JOINTS), "fps": float(o.fps), "scenario": o.scenario, "frames": frames})
    obs = plan.observations()
    _json(root / "truth" / "observations.json", observations_to_json(obs))
    meta = {"scenario": o.scenario, "seed": int(o.seed), "n_frames": o.n_frames, "fps": float(o.fps),
            "size": list(o.size), "rig": o.rig, "distortion": o.distortion, "frames_format": o.frames_format,
            "video_fourcc": FOURCC if o.frames_format == "mp4" else None, "effects": asdict(o.effects),
            "light": {"position": room.light.position.tolist(), "ambient": room.light.ambient,
                      "diffuse": room.light.diffuse, "falloff_m": room.light.falloff_m},
            "room": {"centre": room.centre.tolist(), "half_extent": room.half.tolist(), "height": room.height},
            "look": {"girth": look.girth, "limb_radii": look.limb_radii.tolist(), "foot_length": look.foot_length,
                     "ankle_height": look.ankle_height}}
    _json(root / "truth" / "render.json", meta)


__all__ = ["RenderOptions", "Plan", "FrameWriter", "FRAME_FORMATS", "plan_session", "render_session", "check_target"]
