"""A small synthetic session folder for the pipeline tests: silhouettes drawn with OpenCV on a plain background."""
from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from centerline_synth import render_rig
from data_tools.kinematics import forward, sample_poses
from data_tools.synthetic import DEFAULT_BODY, random_rig
from pipeline_helpers import write_toml


def _background(rng: np.random.Generator, size: tuple[int, int]) -> np.ndarray:
    w, h = size
    base = np.empty((h, w, 3), np.uint8)
    base[:] = (90, 110, 120)
    # A gentle gradient so the plate is not one colour.
    base = (base.astype(float) + np.linspace(-15, 15, w)[None, :, None]).clip(0, 255).astype(np.uint8)
    return base


def make_session(root: Path, n_frames: int = 6, *, n_cameras: int = 3, size: tuple[int, int] = (320, 240),
                 video: bool = True, seed: int = 11, backgrounds: bool = True) -> tuple[Path, np.ndarray]:
    """A session folder with ``n_frames`` frames; returns (root, true joints (F, 15, 3))."""
    rng = np.random.default_rng(seed)
    rig = random_rig(rng, n_cameras, size=size, distortion=False)
    params, _ = sample_poses(DEFAULT_BODY, n_frames, rng)
    joints = forward(DEFAULT_BODY, params)
    root.mkdir(parents=True, exist_ok=True)
    write_toml(root / "calibration.toml", rig.to_dict())
    write_toml(root / "body.toml", DEFAULT_BODY.to_dict())
    plates = {c.name: _background(rng, size) for c in rig.cameras}
    if backgrounds:
        (root / "background").mkdir(exist_ok=True)
        for name, plate in plates.items():
            cv2.imwrite(str(root / "background" / f"{name}.png"), plate)
    writers = {}
    if video:
        (root / "videos").mkdir(exist_ok=True)
        for c in rig.cameras:
            writers[c.name] = cv2.VideoWriter(str(root / "videos" / f"{c.name}.avi"), cv2.VideoWriter_fourcc(*"MJPG"), 30.0, size)
    for f in range(n_frames):
        masks = render_rig(rig, joints[f], DEFAULT_BODY, chest_rot=params.chest_rot[f], waist_rot=params.waist_rot[f])
        for c, m in zip(rig.cameras, masks):
            img = plates[c.name].copy()
            img[m] = (200, 60, 40)
            if video:
                writers[c.name].write(img)
            else:
                d = root / "frames" / c.name
                d.mkdir(parents=True, exist_ok=True)
                cv2.imwrite(str(d / f"{f:06d}.png"), img)
    for w in writers.values():
        w.release()
    return root, joints
