"""Round 4 of segmentation: the region pass in few OpenCV calls, dark garments on dark floors,
the boundary ring next to shadows, small pieces."""
import cv2
import numpy as np

from segmentation import SegmentationConfig, iou, make_background_model, mask_bbox
from segmentation.cleanup import drop_small_pieces
from segmentation.difference import classify, classify_region
from segmentation.synthetic import make_scene, noisy_plate, render_frame

CFG = SegmentationConfig()


def _floor(rng: np.random.Generator, h: int = 240, w: int = 320, base=(46.0, 72.0, 92.0)) -> np.ndarray:
    """A dark, low-contrast textured floor (wood-like streaks), float32 BGR."""
    streaks = cv2.GaussianBlur(rng.normal(0, 1, (h, w)).astype(np.float32), (0, 0), sigmaX=6, sigmaY=1.5)
    streaks *= 4.0 / max(float(streaks.std()), 1e-6)
    return np.clip(np.asarray(base, np.float32) * (1.0 + streaks[..., None] / 80.0), 0, 255)


def test_region_classification_matches_the_reference_colour_test():
    rng = np.random.default_rng(3)
    sc = make_scene(rng)
    plate = noisy_plate(sc, rng).astype(np.float32) * np.float32(1.04)   # a gain-compensated plate
    f = render_frame(sc, 0.4, rng, travel=(0.15, 0.85))
    image = np.ascontiguousarray(f.image[60:420, 100:400])
    pl = np.ascontiguousarray(plate[60:420, 100:400])
    per_pixel = SegmentationConfig(shadow_chroma_local=False)
    fg_a, sh_a = classify_region(image, pl, 3.0, per_pixel, texture=False)
    fg_b, cand = classify(image.astype(np.float32), pl, 3.0, per_pixel, texture=False)
    assert np.array_equal(fg_a, fg_b) and np.array_equal(sh_a, cand)
    # The texture test runs on 2 x 2 averages made in uint8: nearly the same decisions.
    fg_a, sh_a = classify_region(image, pl, 3.0, per_pixel)
    fg_b, sh_b = classify(image.astype(np.float32), pl, 3.0, per_pixel)
    assert np.count_nonzero(sh_a ^ sh_b) <= 0.02 * max(np.count_nonzero(sh_b), 1)
    # The local chromaticity test only takes candidates away (this scene's shadow keeps its hue).
    fg_c, sh_c = classify_region(image, pl, 3.0, CFG, texture=False)
    assert not np.any(sh_c & ~cand) and np.count_nonzero(sh_c) >= 0.9 * np.count_nonzero(cand)


def _leg_scene(seed: int):
    """Dark grey trousers (a shadow's brightness, a slightly different hue) standing in their own
    cast shadow on a dark wooden floor, plus a torso above so that the leg is not the whole person."""
    rng = np.random.default_rng(seed)
    plate = _floor(rng)
    img = plate.copy()
    torso = np.zeros((240, 320), np.uint8)
    cv2.rectangle(torso, (130, 20), (190, 110), 1, -1)
    leg = np.zeros_like(torso)
    cv2.rectangle(leg, (145, 111), (170, 225), 1, -1)
    shadow = np.zeros_like(torso)
    cv2.ellipse(shadow, (200, 222), (60, 12), 0, 0, 360, 1, -1)
    shadow[leg > 0] = 0
    img[shadow > 0] *= 0.4                                    # a shadow: same hue, 60 % darker
    img[torso > 0] = (40, 40, 170)                            # a red shirt
    img[leg > 0] = (21, 25, 30)                               # dark grey trousers
    noise = lambda a: np.clip(a + rng.normal(0, 1.5, a.shape), 0, 255).astype(np.uint8)  # noqa: E731
    return noise(plate), noise(img), (torso | leg) > 0, leg > 0, shadow > 0


def test_dark_trousers_on_a_dark_floor_are_kept_and_their_shadow_removed():
    plate, img, truth, leg, shadow = _leg_scene(1)
    sil = make_background_model("plate", plate=plate).segment(img)
    assert np.mean(sil.mask[leg]) > 0.9
    assert iou(sil.mask, truth, sil.bbox, mask_bbox(truth)) > 0.93
    assert np.count_nonzero(sil.mask & shadow) <= 0.1 * np.count_nonzero(shadow)
    # Without the local chromaticity test the trousers pass for shadow (what round 3 did; round
    # 8's speckle rule, off here, would rescue three quarters of them on its own).
    old = make_background_model("plate", plate=plate, config=SegmentationConfig(shadow_chroma_local=False,
                                                                                speckle_fg_share=1.0,
                                                                                speckle_texture=False,
                                                                                shadow_crack_px=0))
    assert np.mean(old.segment(img).mask[leg]) < 0.6
    # Session 5's rules (texture verdict of isolated candidates, shadow cracks) rescue them without it too.
    s5 = make_background_model("plate", plate=plate, config=SegmentationConfig(shadow_chroma_local=False,
                                                                               speckle_fg_share=1.0))
    assert np.mean(s5.segment(img).mask[leg]) > 0.9


def test_the_boundary_ring_does_not_grow_into_the_cast_shadow():
    """Next to a dark shoe a shadow pixel is "mostly person" by colour; it is not added."""
    rng = np.random.default_rng(4)
    plate = np.clip(_floor(rng, base=(120.0, 150.0, 170.0)) * 1.0, 0, 255)
    img = plate.copy()
    person = np.zeros((240, 320), np.uint8)
    cv2.rectangle(person, (140, 40), (175, 200), 1, -1)
    shadow = np.zeros_like(person)
    cv2.rectangle(shadow, (176, 150), (260, 200), 1, -1)     # the cast shadow, touching the person
    img[shadow > 0] *= 0.3
    img[person > 0] = (25, 25, 28)                          # dark trousers / shoes
    img = cv2.GaussianBlur(img, (0, 0), 0.8)                # lens blur: mixed pixels at the edges
    add = lambda a: np.clip(a + rng.normal(0, 1.5, a.shape), 0, 255).astype(np.uint8)  # noqa: E731
    plate8, img8 = add(plate), add(img)
    band = shadow.astype(bool) & ~cv2.dilate(person, np.ones((3, 3), np.uint8)).astype(bool)
    kept = {}
    for grow_shadow in (False, True):
        model = make_background_model("plate", plate=plate8,
                                      config=SegmentationConfig(boundary_grow_shadow=grow_shadow))
        kept[grow_shadow] = np.count_nonzero(model.segment(img8).mask & band)
    assert kept[False] <= 0.5 * kept[True]
    assert kept[False] <= 60


def test_small_pieces_are_dropped_a_hand_is_kept():
    mask = np.zeros((200, 200), bool)
    mask[40:160, 80:120] = True                              # body, 4800 px
    mask[60:70, 130:140] = True                              # a hand, 100 px (2 %)
    mask[170:173, 60:63] = True                              # a speck, 9 px
    out, n = drop_small_pieces(mask, 0.01)
    assert n == 2 and out[65, 135] and not out[171, 61]
    assert np.count_nonzero(out) == 4800 + 100
