"""Session 5: bare limbs of the floor's colour, perforated by shadow-like pixels, stay in the silhouette."""
import cv2
import numpy as np

from segmentation import SegmentationConfig, clean
from segmentation.cleanup import _shadow_cracks_closed
from segmentation.difference import classify_region

OFF = SegmentationConfig(shadow_crack_px=0)
ON = SegmentationConfig(shadow_crack_px=5)


def _person() -> tuple[np.ndarray, np.ndarray]:
    """A 400 px tall person (torso + one leg) and the leg's shin (rows 250-390), bool (440, 200)."""
    m = np.zeros((440, 200), np.uint8)
    cv2.ellipse(m, (100, 130), (40, 110), 0, 0, 360, 1, -1)
    m[230:250, 85:115] = 1      # thigh
    shin = np.zeros_like(m)
    shin[250:390, 88:108] = 1   # a shin 20 px wide, 140 px long
    return (m | shin).astype(bool), shin.astype(bool)


def _perforated(shin: np.ndarray, rng: np.random.Generator, share: float) -> np.ndarray:
    """A random share of the shin's pixels, in isolated pixels and 2-pixel cracks (bool)."""
    holes = shin & (rng.random(shin.shape) < share / 2)
    holes |= np.roll(holes, 1, axis=1) & shin
    return holes


def test_a_shin_perforated_by_shadow_pixels_is_kept():
    rng = np.random.default_rng(5)
    person, shin = _person()
    holes = _perforated(shin, rng, 0.3)
    raw = person & ~holes
    # The perforations passed the shadow's colour test one by one (isolated shadow pixels).
    before, _, _ = clean(raw, 400, OFF, shadow=holes)
    after, n, _ = clean(raw, 400, ON, shadow=holes)
    assert before[shin].mean() < 0.6  # the opening (5 px here) shatters it
    assert after[shin].mean() > 0.97 and n == 1
    assert not (after & ~person).any()


def test_perforations_that_show_the_plate_are_not_closed():
    # The same holes, unchanged from the plate: a real gap is no crack; only shadow pixels join.
    rng = np.random.default_rng(6)
    person, shin = _person()
    holes = _perforated(shin, rng, 0.2)
    m = (person & ~holes).view(np.uint8)
    out = _shadow_cracks_closed(m.copy(), np.zeros_like(holes), 5)
    assert np.array_equal(out, m)
    out = _shadow_cracks_closed(m.copy(), holes, 5)
    assert out.view(bool)[holes].mean() > 0.95


def test_nothing_is_closed_next_to_a_cast_shadow():
    # A foot standing in its cast shadow, whose edge is speckled with foreground pixels and
    # isolated shadow pixels (mixed pixels, texture-test failures): none of it joins the foot.
    rng = np.random.default_rng(7)
    person, shin = _person()
    shadow = np.zeros(person.shape, np.uint8)
    cv2.ellipse(shadow, (60, 395), (60, 25), 0, 0, 360, 1, -1)
    shadow = shadow.astype(bool) & ~person
    specks = shadow & (rng.random(shadow.shape) < 0.08)
    raw = person | specks
    sh = shadow & ~specks
    out = _shadow_cracks_closed(raw.view(np.uint8).copy(), sh, 5).view(bool)
    assert not (out & sh).any()
    mask, _, _ = clean(raw, 400, ON, shadow=sh)
    base, _, _ = clean(raw, 400, OFF, shadow=sh)
    assert np.count_nonzero(mask & shadow) <= np.count_nonzero(base & shadow)




def _floor_scene(rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """A textured tan floor (plate, float32), a frame (uint8) with a cast shadow (0.45 of the
    plate) and a uniform bare shin of the floor's colour at the shadow's brightness, tinted by
    6 grey levels (about the noise allowance: some of its pixels pass the shadow's colour test
    one by one); the masks of the shadow and the shin."""
    H, W = 240, 240
    base = np.array([90, 140, 190], np.float32)
    tex = cv2.GaussianBlur(rng.normal(0, 1, (H, W)).astype(np.float32), (0, 0), 1.5)
    plate = np.clip(base[None, None] * (1 + 0.12 * tex / tex.std())[..., None], 0, 255).astype(np.float32)
    img = plate.copy()
    shadow = np.zeros((H, W), np.uint8)
    cv2.ellipse(shadow, (150, 190), (70, 30), 0, 0, 360, 1, -1)
    shadow = shadow.astype(bool)
    img[shadow] *= 0.45
    shin = np.zeros((H, W), bool)
    shin[40:200, 100:124] = True
    img[shin] = 0.45 * base + np.array([6.0, 0.0, -6.0 * 90 / 190], np.float32)
    img = np.clip(img + rng.normal(0, 2, img.shape), 0, 255).astype(np.uint8)
    return plate, img, shadow & ~shin, shin


def test_isolated_candidates_take_their_windows_texture_verdict():
    plate, img, shadow, shin = _floor_scene(np.random.default_rng(3))
    before = classify_region(img, plate, 2.0, SegmentationConfig(speckle_texture=False))
    after = classify_region(img, plate, 2.0, SegmentationConfig(speckle_texture=True))
    # Rounds 1-8: the shin's isolated candidates stayed shadow whatever the texture said.
    assert before[1][shin].mean() > 0.3
    assert after[1][shin].mean() < 0.15 and after[0][shin].mean() > 0.85
    # The cast shadow shows the floor's texture: it stays shadow.
    assert after[1][shadow].mean() > 0.99 and before[1][shadow].mean() > 0.99


def test_both_rules_are_on_by_default():
    cfg = SegmentationConfig()
    assert cfg.speckle_texture and cfg.shadow_crack_px >= 2
