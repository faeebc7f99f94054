"""Clean-up, colour distance and quality checks of segmentation, on small hand-made arrays."""
import math

import cv2
import numpy as np
import pytest

from segmentation import SegmentationConfig, clean, fill_holes, iou, mask_bbox
from segmentation.cleanup import kernel_sizes
from segmentation.difference import classify, distortions, estimate_gain_noise
from segmentation.silhouette import assess

CFG = SegmentationConfig()


def _body(h=240, w=200) -> np.ndarray:
    m = np.zeros((h, w), np.uint8)
    cv2.ellipse(m, (100, 110), (35, 70), 0, 0, 360, 1, -1)
    return m.astype(bool)


def test_kernels_are_odd_and_scale_with_the_person():
    closing = SegmentationConfig(close_frac=0.01)
    for height in (40, 123, 300, 480):
        ko, kc = kernel_sizes(height, closing)
        assert ko % 2 == 1 and kc % 2 == 1
    assert kernel_sizes(400, closing)[1] > kernel_sizes(100, closing)[1]
    assert kernel_sizes(400, CFG)[0] > kernel_sizes(100, CFG)[0]
    assert kernel_sizes(400, CFG)[1] == 1  # no closing by default (round 6)


def test_a_narrow_gap_between_arm_and_torso_stays_open():
    # A person 400 px tall: torso and an arm hanging 3 px from it, joined at the shoulder; the
    # armpit is a 3 px wide, 80 px long gap open at the bottom.
    m = np.zeros((440, 200), np.uint8)
    m[20:60, 85:115] = 1                 # head
    m[60:260, 70:130] = 1                # torso
    m[60:75, 130:148] = 1                # shoulder
    m[75:170, 133:148] = 1               # upper arm + forearm, 3 px from the torso
    m[260:420, 72:96] = 1                # legs, 8 px apart
    m[260:420, 104:128] = 1
    gap = np.zeros_like(m, bool)
    gap[90:160, 130:133] = True
    shadow = np.zeros_like(gap)
    mask, n, _ = clean(m.astype(bool), 400, CFG, shadow=shadow)
    assert n == 1
    assert not mask[gap].any()
    assert np.count_nonzero(mask ^ m.astype(bool)) < 0.002 * m.sum()  # the opening rounds corners
    # Round 1-5's closing (5 px kernel at this height) filled it: the arm merged with the torso.
    closed, _, _ = clean(m.astype(bool), 400, SegmentationConfig(close_frac=0.01), shadow=shadow)
    assert closed[gap].mean() > 0.9


def test_clean_keeps_shape_without_shifting_it():
    body = _body()
    mask, n, _ = clean(body, 160, CFG)
    assert n == 1 and mask_bbox(mask) == mask_bbox(body)
    assert np.count_nonzero(mask ^ body) <= 0.01 * body.sum()


def test_clean_removes_specks_and_far_blobs_keeps_a_near_hand():
    rng = np.random.default_rng(0)
    raw = _body()
    raw |= rng.random(raw.shape) < 0.002          # noise specks
    raw[5:20, 182:197] = True                     # a blob far from the body: not the person
    hand = np.zeros_like(raw)
    cv2.circle(hand.view(np.uint8), (150, 110), 8, 1, -1)  # 15 px from the body's edge
    raw |= hand
    mask, n, _ = clean(raw, 160, CFG)
    assert n == 2
    assert mask[hand].all() and not mask[5:20, 182:197].any()
    assert np.count_nonzero(mask & ~(_body() | hand)) < 20


def test_small_holes_are_filled_large_ones_kept():
    body = _body()
    small = np.zeros_like(body)
    cv2.circle(small.view(np.uint8), (100, 80), 5, 1, -1)
    large = np.zeros_like(body)
    cv2.ellipse(large.view(np.uint8), (100, 140), (18, 25), 0, 0, 360, 1, -1)
    raw = body & ~small & ~large
    # The small hole's pixels differ from the plate (they were taken for shadow): the person.
    mask, _, _ = clean(raw, 160, CFG, shadow=small | large)
    assert mask[small].all()
    assert not mask[large].any() or np.mean(mask[large]) < 0.2
    # The same hole showing the plate is a real gap (under a raised arm) and stays ...
    mask, _, _ = clean(raw, 160, CFG, shadow=np.zeros_like(body))
    assert not mask[small].any()
    # ... unless it is a speck the size of the opening.
    speck = np.zeros_like(body)
    speck[80:82, 99:101] = True
    mask, _, _ = clean(body & ~speck, 160, CFG, shadow=np.zeros_like(body))
    assert mask[speck].all()
    # Filling every small hole, as before.
    mask, _, _ = clean(raw, 160, SegmentationConfig(hole_changed_share=0.0))
    assert mask[small].all()
    # fill_holes alone: a hole touching the border is not a hole.
    m = np.ones((20, 20), bool)
    m[5:8, 5:8] = False
    m[0:4, 10:14] = False
    out = fill_holes(m, 0.5)
    assert out[5:8, 5:8].all() and not out[0:4, 10:14].any()


def test_clean_of_nothing_is_empty():
    mask, n, _ = clean(np.zeros((50, 60), bool), 50, CFG)
    assert n == 0 and not mask.any()


def test_distortions_split_the_difference_orthogonally():
    rng = np.random.default_rng(1)
    img = rng.uniform(0, 255, (30, 40, 3)).astype(np.float32)
    plate = rng.uniform(20, 255, (30, 40, 3)).astype(np.float32)
    alpha, cd2, bd2, _ = distortions(img, plate)
    total = np.sum((img - plate) ** 2, axis=2)
    assert np.allclose(cd2 + bd2, total, rtol=1e-3, atol=1e-1)
    # A pure darkening has no chromatic distortion and alpha equal to the factor.
    alpha, cd2, _, _ = distortions(0.6 * plate, plate)
    assert np.allclose(alpha, 0.6, atol=1e-5) and np.all(cd2 < 1e-1)


def test_gain_and_noise_are_recovered_from_samples():
    rng = np.random.default_rng(2)
    plate = rng.uniform(40, 200, (5000, 3)).astype(np.float32)
    gain = np.array([1.1, 0.95, 1.02])
    img = (plate * gain + rng.normal(0, 3.0, plate.shape)).astype(np.float32)
    img[:1000] = rng.uniform(0, 255, (1000, 3))   # 20 % foreground: the estimates are robust to it
    g, sigma = estimate_gain_noise(img, plate, np.ones(len(img), bool), CFG)
    assert np.allclose(g, gain, atol=0.02) and sigma == pytest.approx(3.0, rel=0.2)


def test_shadow_is_classified_by_ratio_and_chromaticity():
    rng = np.random.default_rng(3)
    plate = cv2.GaussianBlur(rng.uniform(60, 200, (60, 80, 3)).astype(np.float32), (0, 0), 1.0)
    img = plate.copy()
    img[:, :40] *= 0.6                          # shadow: darker, same colour, same texture
    img[:, 40:] = np.array([30, 160, 200])       # a garment
    img += rng.normal(0, 2, img.shape).astype(np.float32)
    fg, shadow = classify(img, plate, 2.0 * math.sqrt(2), CFG)
    assert shadow[:, 3:37].mean() > 0.98 and fg[:, 3:37].mean() < 0.02
    assert fg[:, 43:].mean() > 0.98


def test_assess_flags_suspicious_silhouettes():
    h, w = 100, 100
    full = np.ones((h, w), bool)
    q, r = assess(full, h * w, (0, 0, w, h), math.nan, None, CFG)
    assert q < 0.2 and "covers" in r
    m = np.zeros((h, w), bool)
    m[20:60, 30:50] = True
    q, r = assess(m, 800, (30, 20, 50, 60), 0.9, 800, CFG)
    assert q == 1.0 and r == ""
    q, r = assess(m, 800, (30, 20, 50, 60), 0.3, 300, CFG)
    assert q < 0.5 and "jumped" in r and "IoU" in r
    assert math.isnan(iou(m, m & False, (0, 0, 0, 0), (0, 0, 0, 0)))


def test_boundary_refinement_keeps_pixels_that_are_mostly_person():
    """A blurred edge makes the threshold mask too fat, an eroded one too thin: both come back."""
    from segmentation import refine_boundary

    rng = np.random.default_rng(4)
    truth = np.zeros((120, 160), np.uint8)
    cv2.ellipse(truth, (80, 60), (35, 45), 0, 0, 360, 1, -1)
    truth = truth.astype(bool)
    plate = np.full((120, 160, 3), (60, 140, 90), np.float32)
    img = np.where(truth[..., None], np.float32([200, 80, 40]), plate)
    img = cv2.GaussianBlur(img, (0, 0), 0.8) + rng.normal(0, 2, img.shape).astype(np.float32)
    fat = np.sqrt(np.sum((img - plate) ** 2, axis=2)) > 4 * 2.0
    thin = cv2.erode(truth.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)
    for start in (fat, thin):
        before = np.count_nonzero(start ^ truth)
        after = np.count_nonzero(refine_boundary(start, img, plate, 2.0, CFG) ^ truth)
        assert after <= 0.3 * before, (before, after)


def test_clean_drops_a_separate_piece_bordered_by_shadow_but_keeps_a_hand():
    raw = _body().astype(np.uint8)
    cv2.circle(raw, (100, 215), 6, 1, -1)          # a piece below the body, 10 px away
    piece = np.zeros_like(raw)
    cv2.circle(piece, (100, 215), 6, 1, -1)
    around = cv2.dilate(piece, np.ones((9, 9), np.uint8)).astype(bool) & ~piece.astype(bool)
    # In a shadow: a piece of the shadow the colour tests got wrong.
    mask, n, _ = clean(raw.astype(bool), 140, CFG, shadow=around)
    assert n == 1 and not mask[215, 100]
    # On plain background: a hand separated by a thin gap stays.
    mask, n, _ = clean(raw.astype(bool), 140, CFG, shadow=np.zeros_like(around))
    assert n == 2 and mask[215, 100]
