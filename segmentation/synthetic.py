"""Synthetic frames with a known silhouette, for the segmentation tests and benchmark.

A textured colour background with a floor, a person-like blob (torso, head, thick limbs in two
garment colours, a patch on the shirt that shows the background's colours, i.e. a hole for the
differencing), a cast shadow on the floor (same texture and chromaticity, darker), sensor noise
and exposure flicker. Pure functions; randomness from an explicit ``rng``.
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np


@dataclass(frozen=True, eq=False)
class Scene:
    """A static scene: the empty plate and the person's colours.

    Attributes
    ----------
    plate : (H, W, 3) uint8
        The empty scene, noise-free, BGR.
    shirt, trousers : (3,) uint8
        Garment colours, BGR.
    garment_texture : (H, W, 3) int16
        Small fixed variation added to the garments (cloth is never perfectly uniform).
    """

    plate: np.ndarray
    shirt: np.ndarray
    trousers: np.ndarray
    garment_texture: np.ndarray


@dataclass(frozen=True, eq=False)
class Frame:
    """One synthetic frame and its truth.

    Attributes
    ----------
    image : (H, W, 3) uint8
        BGR, with shadow, noise and exposure gain.
    mask : (H, W) bool
        The true silhouette (the shirt patch that matches the background included).
    shadow : (H, W) bool
        Pixels darkened by the cast shadow (never part of ``mask``).
    hole : (H, W) bool
        The part of ``mask`` whose colour equals the background's.
    """

    image: np.ndarray
    mask: np.ndarray
    shadow: np.ndarray
    hole: np.ndarray


def make_scene(rng: np.random.Generator, size: tuple[int, int] = (640, 480)) -> Scene:
    """A random scene of ``size`` = (width, height) pixels."""
    w, h = size
    noise = rng.uniform(0, 255, (h, w, 3)).astype(np.float32)
    texture = cv2.GaussianBlur(noise, (0, 0), 2.0)
    texture = (texture - texture.mean()) / (texture.std() + 1e-6)
    base = rng.uniform(90, 170, 3).astype(np.float32)
    ramp = np.linspace(0.85, 1.15, w, dtype=np.float32)[None, :, None]
    plate = base * ramp + 18.0 * texture
    floor = int(0.62 * h)
    plate[floor:] = plate[floor:] * rng.uniform(0.75, 1.1, 3).astype(np.float32)
    plate = np.clip(plate, 5, 250).astype(np.uint8)
    # Garments: saturated colours far from the background's mean colour.
    while True:
        shirt, trousers = rng.integers(20, 235, (2, 3))
        mean = plate.reshape(-1, 3).mean(axis=0)
        if min(np.abs(shirt - mean).max(), np.abs(trousers - mean).max()) > 60 and np.abs(shirt - trousers).max() > 40:
            break
    garment = rng.normal(0, 4.0, (h, w, 3)).astype(np.int16)
    return Scene(plate, shirt.astype(np.uint8), trousers.astype(np.uint8), garment)


def _person(shape: tuple[int, int], t: float, travel: tuple[float, float]) -> tuple[np.ndarray, np.ndarray, np.ndarray, tuple[int, int, int]]:
    """Masks (upper body, lower body, shirt patch) at phase ``t`` in [0, 1], and the feet (x, y, half width)."""
    h, w = shape
    upper = np.zeros(shape, np.uint8)
    lower = np.zeros(shape, np.uint8)
    patch = np.zeros(shape, np.uint8)
    ph = 0.78 * h  # person height
    cx = int(w * (travel[0] + (travel[1] - travel[0]) * t))
    top = int(0.08 * h)
    head_r = int(0.06 * ph)
    neck_y = top + 2 * head_r
    hip_y = int(neck_y + 0.33 * ph)
    limb = max(3, int(0.055 * ph))
    cv2.circle(upper, (cx, top + head_r), head_r, 1, -1)
    cv2.ellipse(upper, (cx, (neck_y + hip_y) // 2), (int(0.11 * ph), (hip_y - neck_y) // 2 + 4), 0, 0, 360, 1, -1)
    swing = 0.6 * np.sin(2 * np.pi * t)
    for side, phase in ((-1, swing), (1, -swing)):
        sh = (cx + side * int(0.1 * ph), neck_y + limb)
        el = (int(sh[0] + side * 0.12 * ph * np.cos(0.9 + phase)), int(sh[1] + 0.16 * ph * np.sin(1.2 + 0.3 * phase)))
        wr = (int(el[0] + side * 0.13 * ph * np.cos(0.4 + phase)), int(el[1] + 0.1 * ph))
        cv2.line(upper, sh, el, 1, limb)
        cv2.line(upper, el, wr, 1, int(limb * 0.8))
        hip = (cx + side * int(0.05 * ph), hip_y)
        kn = (int(hip[0] + side * 0.05 * ph + 0.06 * ph * phase), int(hip_y + 0.24 * ph))
        an = (int(kn[0] + side * 0.02 * ph), int(hip_y + 0.47 * ph))
        cv2.line(lower, hip, kn, 1, int(limb * 1.3))
        cv2.line(lower, kn, an, 1, limb)
    cv2.circle(patch, (cx, (neck_y + hip_y) // 2), int(0.035 * ph), 1, -1)
    feet_y = int(hip_y + 0.47 * ph)
    return upper.astype(bool), (lower.astype(bool) & ~upper.astype(bool)), patch.astype(bool), (cx, feet_y, int(0.12 * ph))


def render_frame(scene: Scene, t: float, rng: np.random.Generator, *, noise_sigma: float = 3.0,
                 gain: float | np.ndarray = 1.0, shadow_ratio: float = 0.6, person: bool = True,
                 travel: tuple[float, float] = (0.3, 0.7)) -> Frame:
    """The scene at phase ``t`` in [0, 1] (the person walks left to right, arms and legs swing).

    Parameters
    ----------
    noise_sigma : float
        Gaussian sensor noise per channel, grey levels.
    gain : float or (3,) float
        Exposure (and white-balance) gain applied to the whole image.
    shadow_ratio : float
        Darkening of the cast shadow (1 = no shadow).
    person : bool
        False renders the empty scene (with its noise and gain).
    travel : (float, float)
        The person's centre moves from ``travel[0] * W`` (t = 0) to ``travel[1] * W`` (t = 1).
    """
    h, w = scene.plate.shape[:2]
    img = scene.plate.astype(np.float32)
    mask = np.zeros((h, w), bool)
    shadow = np.zeros((h, w), bool)
    hole = np.zeros((h, w), bool)
    if person:
        upper, lower, patch, (fx, fy, fw) = _person((h, w), t, travel)
        sh = np.zeros((h, w), np.uint8)
        # The shadow falls on the floor to the right of the feet.
        cv2.ellipse(sh, (fx + int(1.6 * fw), fy - fw // 4), (int(1.5 * fw), fw // 2), -8, 0, 360, 1, -1)
        mask = upper | lower
        shadow = sh.astype(bool) & ~mask
        img[shadow] *= shadow_ratio
        g = scene.garment_texture
        img[upper] = np.clip(scene.shirt.astype(np.int16) + g[upper], 0, 255)
        img[lower] = np.clip(scene.trousers.astype(np.int16) + g[lower], 0, 255)
        hole = patch & mask
        img[hole] = scene.plate[hole]
    img = img * np.asarray(gain, np.float32)
    if noise_sigma > 0:
        img += rng.normal(0, noise_sigma, img.shape).astype(np.float32)
    return Frame(np.clip(img + 0.5, 0, 255).astype(np.uint8), mask, shadow, hole)


def noisy_plate(scene: Scene, rng: np.random.Generator, noise_sigma: float = 3.0) -> np.ndarray:
    """The empty scene as a camera captures it once (with sensor noise): what ``background/<camera>.png`` holds."""
    return render_frame(scene, 0.0, rng, noise_sigma=noise_sigma, person=False).image


__all__ = ["Scene", "Frame", "make_scene", "render_frame", "noisy_plate"]
