"""Round 7: a hand of the floor's colour, darker than it, is not a cast shadow.

On the seed-5151 renders the brown hands over the brown wooden floor passed the shadow tests:
the colour test (darker, same chromaticity) and the texture test, because the hand's round
shading, darkening downwards, happens to follow a plank's edge of the plate (the image-on-plate
slope then reaches the shadow's). The synthetic scene below reproduces exactly that: a textured
plank floor, a white sleeve ending in a small disc of the floor's chromaticity whose shading
falls across a plank's edge, and a real cast shadow (the plate darkened to 55 %) crossed by a
leg. The hand must be kept, the shadow (both pieces) dropped.
"""
from __future__ import annotations

import cv2
import numpy as np
import pytest

from segmentation import SegmentationConfig, make_background_model


def _scene(seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(plate, frame) uint8 BGR and (person, hand, shadow) bool masks of a 240 x 260 scene."""
    rng = np.random.default_rng(seed)
    H, W = 240, 260
    wood = np.array([60.0, 100.0, 150.0])                       # BGR brown floor
    yy, xx = np.mgrid[:H, :W]
    plank = np.where((yy // 12) % 2 == 0, 1.0, 0.86)            # planks: brightness steps every 12 rows
    grain = 1.0 + 0.04 * np.sin(xx * 0.9 + 3.0 * np.sin(yy * 0.37)) + 0.02 * rng.standard_normal((H, W))
    plate = np.clip(plank[..., None] * grain[..., None] * wood, 0, 255)
    frame = plate.copy()
    person = np.zeros((H, W), bool)
    person[30:130, 30:70] = True                                 # torso (white shirt)
    person[54:66, 70:150] = True                                 # arm, ends at x = 150
    frame[person] = (215.0, 215.0, 220.0)
    leg = np.zeros((H, W), bool)
    leg[130:236, 56:68] = True                                   # a dark trouser leg across the shadow
    frame[leg] = (70.0, 60.0, 35.0)
    person |= leg
    # The hand: a disc at the sleeve's end, of the floor's chromaticity, darker, its shading
    # darkening downwards across the plank edge at row 60.
    cy, cx, r = 60, 157, 8
    hand = (yy - cy) ** 2 + (xx - cx) ** 2 <= r * r
    shade = 0.62 - 0.045 * (yy - cy)
    frame[hand] = (shade[..., None] * wood)[hand]
    person |= hand
    shadow = np.zeros((H, W), np.uint8)
    cv2.fillPoly(shadow, [np.array([[40, 160], [230, 150], [250, 230], [38, 235]], np.int32)], 1)
    shadow = shadow.astype(bool) & ~person
    frame[shadow] *= 0.55

    def noisy(a: np.ndarray) -> np.ndarray:
        return np.clip(a + rng.normal(0.0, 2.0, a.shape), 0, 255).round().astype(np.uint8)

    return noisy(plate), noisy(frame), person, hand, shadow


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_hand_of_floor_colour_kept_shadow_dropped(seed: int) -> None:
    plate, frame, person, hand, shadow = _scene(seed)
    sil = make_background_model("plate", plate=plate).segment(frame)
    # Rounds 1-6 lost the whole hand (0 % of its pixels) on every seed.
    assert sil.mask[hand].mean() >= 0.6
    assert sil.mask[shadow].mean() <= 0.02
    assert (sil.mask & person).sum() / (sil.mask | person).sum() >= 0.97


def test_isolated_rule_is_what_keeps_the_hand() -> None:
    plate, frame, _, hand, shadow = _scene(0)
    off = SegmentationConfig(shadow_isolated_windows=0.0)
    sil = make_background_model("plate", plate=plate, config=off).segment(frame)
    assert sil.mask[hand].mean() <= 0.2
    assert sil.mask[shadow].mean() <= 0.02
