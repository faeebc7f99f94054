"""Round 8: a dark hand perforated by pixels that pass the shadow's colour test one by one.

On the seed-5151 renders (after round 7) a brown hand over the brown wooden floor was mostly
foreground, but about a fifth of its pixels, scattered, passed the colour test of a shadow
(darker than the floor, its chromaticity within the tint allowance). Too scattered for the
texture test (it judges only the shadow's bulk, what survives a 3 x 3 opening), they stayed
shadow; the opening then cut the hand off at the wrist and the piece, under 1 % of the
person, was dropped: the wrist came out 6-8 px up the forearm. The scene below reproduces
that: a white sleeve ending in a small hand of the floor's colour at 55 % brightness, a quarter
of whose pixels have exactly the floor's chromaticity (the rest a skin tint), a seam of
shadow-like mixed pixels at the wrist, and a real cast shadow (the plate darkened to 55 %) whose
pixels near the feet are tinted like the hand's (a contact shadow). The hand must be kept, the
shadow dropped. The rule uses no texture evidence, so a flat floor behaves the same (its
shadows are no more person than without the rule; the scattered hand is kept there too).
The rule is off by default (``speckle_fg_share`` = 1; end to end it cost the walk sessions, see
docs/segmentation.md round 8): these tests switch it on.
"""
from __future__ import annotations

import cv2
import numpy as np
import pytest

from segmentation import SegmentationConfig, make_background_model

WOOD = np.array([60.0, 100.0, 150.0])                           # BGR brown floor
ON = SegmentationConfig(speckle_fg_share=0.75)                   # the rule (off by default, see the docs)


def _scene(seed: int, *, textured: bool = True
           ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(plate, frame) uint8 BGR and (person, hand, shadow) bool masks of a 240 x 260 scene."""
    rng = np.random.default_rng(seed)
    H, W = 240, 260
    yy, xx = np.mgrid[:H, :W]
    if textured:
        plank = np.where((yy // 12) % 2 == 0, 1.0, 0.86)
        grain = 1.0 + 0.04 * np.sin(xx * 0.9 + 3.0 * np.sin(yy * 0.37)) + 0.02 * rng.standard_normal((H, W))
        plate = np.clip((plank * grain)[..., None] * WOOD, 0, 255)
    else:
        plate = np.broadcast_to(WOOD, (H, W, 3)).copy()
    frame = plate.copy()
    person = np.zeros((H, W), bool)
    person[20:140, 30:80] = True                                 # torso (white shirt)
    person[54:64, 80:150] = True                                 # arm, ends at x = 150
    frame[person] = (215.0, 215.0, 220.0)
    leg = np.zeros((H, W), bool)
    leg[140:236, 50:64] = True                                   # a dark trouser leg down to the shadow
    frame[leg] = (70.0, 60.0, 35.0)
    person |= leg
    # The hand: 12 x 11 px beyond a one-pixel seam at x = 150. Three quarters of its pixels have
    # a skin tint (red up, blue down by 20 %: well beyond the shadow's 5 % and the noise), the
    # others exactly the floor's chromaticity; all at 55 % of the floor's brightness.
    hand = np.zeros((H, W), bool)
    hand[53:65, 150:161] = True
    # (Scattered: on one colour of a checkerboard, so that no 3 x 3 block of them forms a bulk.)
    tinted = ~(((yy + xx) % 2 == 0) & (rng.random((H, W)) < 0.5))
    skin = 0.55 * WOOD * np.array([0.8, 1.0, 1.2])
    frame[hand & tinted] = skin
    frame[hand & ~tinted] = 0.55 * WOOD
    seam = hand & (xx == 150)
    frame[seam] = 0.75 * WOOD                                    # sleeve-hand mixes: a shadow's colour
    person |= hand
    shadow = np.zeros((H, W), np.uint8)
    cv2.fillPoly(shadow, [np.array([[40, 170], [230, 160], [250, 235], [38, 238]], np.int32)], 1)
    shadow = shadow.astype(bool) & ~person
    frame[shadow] *= 0.55
    # A contact shadow along the foot: tinted like the hand (coloured ambient light), interleaved.
    contact = shadow & (yy >= 222) & (xx >= 40) & (xx < 90) & (rng.random((H, W)) < 0.75)
    frame[contact] *= np.array([0.88, 1.0, 1.12])

    def noisy(a: np.ndarray) -> np.ndarray:
        return np.clip(a + rng.normal(0.0, 2.0, a.shape), 0, 255).round().astype(np.uint8)

    return noisy(plate), noisy(frame), person, hand, shadow


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_perforated_hand_kept_shadow_dropped(seed: int) -> None:
    plate, frame, person, hand, shadow = _scene(seed)
    sil = make_background_model("plate", plate=plate, config=ON).segment(frame)
    assert sil.mask[hand].mean() >= 0.8
    assert sil.mask[shadow].mean() <= 0.02
    assert (sil.mask & person).sum() / (sil.mask | person).sum() >= 0.97


def test_without_the_speckle_rule_the_hand_is_lost() -> None:
    plate, frame, _, hand, shadow = _scene(0)
    off = SegmentationConfig(speckle_fg_share=1.0, speckle_texture=False, shadow_crack_px=0)
    sil = make_background_model("plate", plate=plate, config=off).segment(frame)
    assert sil.mask[hand].mean() <= 0.3
    assert sil.mask[shadow].mean() <= 0.02
    # Session 5's defaults (texture verdict of isolated candidates, shadow cracks closed before
    # the opening) keep it without the speckle rule, and add none of the cast shadow.
    s5 = make_background_model("plate", plate=plate, config=SegmentationConfig(speckle_fg_share=1.0)).segment(frame)
    assert s5.mask[hand].mean() >= 0.9
    assert s5.mask[shadow].mean() <= 0.02


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_flat_floor_rule_turns_no_shadow_into_person(seed: int) -> None:
    plate, frame, _, _, shadow = _scene(seed, textured=False)
    on = make_background_model("plate", plate=plate, config=ON).segment(frame)
    off = make_background_model("plate", plate=plate, config=SegmentationConfig(speckle_fg_share=1.0)).segment(frame)
    # (Both keep 2-7 % of the tinted contact shadow on a flat floor: that is the flat floor's
    # limit, not this rule's; the rule adds at most a few edge pixels.)
    assert on.mask[shadow].mean() <= off.mask[shadow].mean() + 0.005


def test_speckles_next_to_the_cast_shadow_stay_shadow() -> None:
    # Without the distance to the extended shadow, the contact shadow's interleaved pixels would
    # turn the strip along the foot into person.
    plate, frame, person, _, shadow = _scene(0)
    near = SegmentationConfig(speckle_fg_share=0.75, speckle_link_px=0)
    sil = make_background_model("plate", plate=plate, config=near).segment(frame)
    base = make_background_model("plate", plate=plate, config=ON).segment(frame)
    assert base.mask[shadow].sum() < sil.mask[shadow].sum()
