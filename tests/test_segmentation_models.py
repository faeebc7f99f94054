"""Background models on synthetic frames with a known silhouette (segmentation.synthetic)."""
import math

import numpy as np
import pytest

from segmentation import SegmentationConfig, Silhouette, iou, make_background_model, mask_bbox
from segmentation.synthetic import make_scene, noisy_plate, render_frame


def _iou(sil: Silhouette, truth: np.ndarray) -> float:
    return iou(sil.mask, truth, sil.bbox, mask_bbox(truth))


@pytest.fixture(scope="module")
def scene():
    rng = np.random.default_rng(11)
    sc = make_scene(rng)
    plate = noisy_plate(sc, rng)
    # Exposure flicker of +-8 % per frame, per-channel white-balance wobble, sensor noise 3 grey levels.
    frames = [render_frame(sc, t, rng, gain=rng.uniform(0.92, 1.08) * rng.uniform(0.98, 1.02, 3),
                           travel=(0.15, 0.85)) for t in np.linspace(0.0, 1.0, 25)]
    return sc, plate, frames


@pytest.mark.parametrize("kind", ["plate", "median"])
def test_plate_and_median_recover_the_silhouette(scene, kind):
    _, plate, frames = scene
    model = make_background_model(kind, plate=plate, frames=[f.image for f in frames])
    for i, f in enumerate(frames[::3]):
        sil = model.segment(f.image)
        assert sil.mask.shape == f.mask.shape and sil.mask.dtype == bool
        assert _iou(sil, f.mask) >= 0.97, (kind, i)
        # The cast shadow is background. The shirt patch that shows exactly the plate cannot be
        # told from a real gap (under a raised arm): it stays a hole (hole_changed_share).
        assert np.count_nonzero(sil.mask & f.shadow) <= 0.05 * np.count_nonzero(f.shadow)
        assert sil.shadow_px >= 0.5 * np.count_nonzero(f.shadow)
        assert np.mean(sil.mask[f.hole]) < 0.5
        assert sil.area_px == np.count_nonzero(sil.mask)
        assert sil.mask[sil.bbox[1]:sil.bbox[3], sil.bbox[0]:sil.bbox[2]].sum() == sil.area_px
        assert 0.0 <= sil.quality <= 1.0
        if i == 0:
            assert math.isnan(sil.iou_previous)
        else:
            assert 0.0 <= sil.iou_previous <= 1.0


def test_noise_level_is_measured_on_the_image(scene):
    sc, plate, frames = scene
    model = make_background_model("plate", plate=plate)
    sil = model.segment(frames[0].image)
    # Frame and plate each carry sigma = 3: the difference has sqrt(2) * 3.
    assert sil.noise_sigma == pytest.approx(3.0 * math.sqrt(2.0), rel=0.15)
    assert 0.9 < sil.gain < 1.1


def test_shadow_counts_as_foreground_when_shadow_test_is_off(scene):
    _, plate, frames = scene
    model = make_background_model("plate", plate=plate, config=SegmentationConfig(shadow=False))
    f = frames[12]
    sil = model.segment(f.image)
    assert np.count_nonzero(sil.mask & f.shadow) > 0.5 * np.count_nonzero(f.shadow)
    assert sil.shadow_px == 0


def test_dark_uniform_garment_on_texture_is_not_a_shadow():
    """A grey garment darker than a grey textured floor has a shadow's colour, not its texture."""
    rng = np.random.default_rng(5)
    texture = rng.normal(0, 25, (240, 320, 1)).astype(np.float32)
    import cv2

    texture = cv2.GaussianBlur(texture, (0, 0), 1.5)[..., None] * 2.0
    plate = np.clip(150 + texture + np.array([0, 5, 10], np.float32), 0, 255).astype(np.uint8)
    img = plate.astype(np.float32)
    truth = np.zeros((240, 320), bool)
    truth[60:200, 130:190] = True
    img[truth] = 0.6 * np.array([150, 155, 160], np.float32)  # same hue, darker, uniform
    img = np.clip(img + rng.normal(0, 2, img.shape), 0, 255).astype(np.uint8)
    sil = make_background_model("plate", plate=plate).segment(img)
    assert _iou(sil, truth) >= 0.95


def test_grey_shirt_on_a_flat_wall_is_kept_and_the_floor_shadow_removed():
    """On a flat grey background a grey shirt looks like a shadow; bordered by head, arms and
    trousers it is part of the person, while the cast shadow on the floor (bordered by floor) is not."""
    import cv2

    rng = np.random.default_rng(9)
    plate = np.full((240, 320, 3), 170, np.float32)
    img = plate.copy()
    truth = np.zeros((240, 320), np.uint8)
    shirt = np.zeros_like(truth)
    cv2.rectangle(shirt, (135, 60), (185, 130), 1, -1)
    skin = np.zeros_like(truth)
    cv2.circle(skin, (160, 42), 16, 1, -1)
    cv2.rectangle(skin, (120, 62), (132, 125), 1, -1)   # arms
    cv2.rectangle(skin, (188, 62), (200, 125), 1, -1)
    cv2.rectangle(skin, (133, 62), (134, 110), 1, -1)   # join arms to the shirt
    cv2.rectangle(skin, (186, 62), (187, 110), 1, -1)
    legs = np.zeros_like(truth)
    cv2.rectangle(legs, (138, 131), (182, 215), 1, -1)
    shadow = np.zeros_like(truth)
    cv2.ellipse(shadow, (225, 212), (40, 8), 0, 0, 360, 1, -1)
    shadow &= ~legs
    img[shadow > 0] *= 0.5
    img[shirt > 0] = 0.6 * 170                                 # grey: a shadow's colour
    img[skin > 0] = (90, 130, 200)
    img[legs > 0] = (150, 60, 30)
    truth = (shirt | skin | legs) > 0
    img = np.clip(img + rng.normal(0, 2, img.shape), 0, 255).astype(np.uint8)
    plate = np.clip(plate + rng.normal(0, 2, plate.shape), 0, 255).astype(np.uint8)
    sil = make_background_model("plate", plate=plate).segment(img)
    assert _iou(sil, truth) >= 0.95
    assert np.count_nonzero(sil.mask & (shadow > 0)) <= 0.05 * np.count_nonzero(shadow)


def test_empty_frame_gives_an_empty_mask_and_a_reason(scene):
    sc, plate, _ = scene
    model = make_background_model("plate", plate=plate)
    rng = np.random.default_rng(2)
    sil = model.segment(render_frame(sc, 0.0, rng, person=False, gain=1.05).image)
    assert sil.empty and sil.area_px == 0 and not sil.mask.any()
    assert sil.quality == 0.0 and "empty" in sil.reason
    assert sil.bbox == (0, 0, 0, 0) and sil.n_components == 0


def test_lights_off_is_distrusted(scene):
    """A frame where everything changed (a big lighting change) is flagged, not silently trusted."""
    sc, plate, frames = scene
    model = make_background_model("plate", plate=plate)
    model.segment(frames[0].image)
    rng = np.random.default_rng(3)
    inverted = (255 - frames[1].image).astype(np.uint8)
    sil = model.segment(inverted)
    assert sil.quality < 0.5 and sil.reason


@pytest.mark.parametrize("kind", ["mog2", "knn"])
def test_opencv_models_over_a_sequence(scene, kind):
    sc, plate, _ = scene
    rng = np.random.default_rng(4)
    # Steady exposure: these adaptive models do not compensate flicker.
    frames = [render_frame(sc, t, rng, travel=(0.15, 0.85)) for t in np.linspace(0.0, 1.0, 12)]
    model = make_background_model(kind, plate=plate)
    ious = [_iou(model.segment(f.image), f.mask) for f in frames]
    assert np.median(ious) >= 0.95 and min(ious) >= 0.9


def test_mog2_primed_from_frames_without_a_plate(scene):
    sc, _, frames = scene
    rng = np.random.default_rng(6)
    model = make_background_model("mog2", frames=[f.image for f in frames])
    f = render_frame(sc, 0.5, rng, travel=(0.15, 0.85))
    assert _iou(model.segment(f.image), f.mask) >= 0.9


def test_mog2_without_any_initialisation_learns_the_size(scene):
    _, plate, frames = scene
    model = make_background_model("mog2")
    sil = model.segment(frames[0].image)
    assert sil.mask.shape == frames[0].mask.shape


def test_median_plate_is_the_empty_scene(scene):
    sc, _, frames = scene
    model = make_background_model("median", frames=[f.image for f in frames])
    err = np.abs(model.plate.astype(int) - sc.plate.astype(int)).max(axis=2)
    assert np.mean(err > 25) < 0.002
    assert model.plate_support is not None and model.plate_support.shape == sc.plate.shape[:2]


def test_roi_and_full_frame_agree(scene):
    _, plate, frames = scene
    a = make_background_model("plate", plate=plate)
    b = make_background_model("plate", plate=plate, config=SegmentationConfig(use_roi=False))
    for f in frames[:6]:
        sa, sb = a.segment(f.image), b.segment(f.image)
        assert np.count_nonzero(sa.mask ^ sb.mask) <= 0.002 * sa.area_px


def test_plate_adaptation_follows_a_local_drift(scene):
    """A patch of wall brightens steadily by 30 % (a lamp warming up), which no global gain explains."""
    sc, plate, _ = scene
    rng = np.random.default_rng(8)
    results = {}
    for rate in (0.0, 0.1):
        model = make_background_model("plate", plate=plate,
                                      config=SegmentationConfig(adaptation_rate=rate, adaptation_every=1))
        for i, t in enumerate(np.linspace(0.0, 0.2, 60)):
            light = np.ones(plate.shape, np.float32)
            light[20:200, 440:620] = 1.0 + 0.3 * i / 59
            f = render_frame(sc, t, rng, travel=(0.15, 0.85), gain=light)
            sil = model.segment(f.image)
        patch = model.plate[40:180, 460:600].astype(float).mean() / plate[40:180, 460:600].astype(float).mean()
        results[rate] = (_iou(sil, f.mask), sil.reason, patch)
    # Both keep the person (the patch is as big, but the person is tracked from frame to frame);
    # without adaptation the patch stays a big change, with it the plate has learnt the new light.
    assert results[0.0][0] >= 0.97 and "big changes" in results[0.0][1]
    assert results[0.1][0] >= 0.97 and "big changes" not in results[0.1][1]
    assert results[0.1][2] > 1.2 and results[0.0][2] == pytest.approx(1.0, abs=0.01)


def test_model_rejects_bad_input(scene):
    _, plate, _ = scene
    with pytest.raises(ValueError, match="unknown background model"):
        make_background_model("magic", plate=plate)
    with pytest.raises(ValueError, match="needs plate"):
        make_background_model("plate")
    with pytest.raises(ValueError, match="needs frames"):
        make_background_model("median", frames=[])
    model = make_background_model("plate", plate=plate)
    with pytest.raises(ValueError, match="pixels"):
        model.segment(plate[:100])
    with pytest.raises(ValueError, match="uint8"):
        model.segment(plate.astype(np.float32))


def test_config_is_validated():
    with pytest.raises(ValueError):
        SegmentationConfig(shadow_ratio=(0.9, 0.5))
    with pytest.raises(ValueError):
        SegmentationConfig(noise_k=-1.0)


def test_refined_median_plate_removes_a_subject_who_dwells():
    """The subject stands in one place for 9 of 21 frames: the plain median is pulled toward them
    (and their shadow); re-estimating without the segmented person and shadow recovers the wall."""
    from segmentation.models import refined_median_plate

    rng = np.random.default_rng(3)
    sc = make_scene(rng, size=(320, 240))  # half size: a fast test
    frames = [render_frame(sc, t, rng, travel=(0.2, 0.8)) for t in [0.0] * 9 + list(np.linspace(0.5, 1.0, 12))]
    dwell = frames[0].mask | frames[0].shadow
    errors = []
    for passes in (0, 2):
        plate = refined_median_plate([f.image for f in frames], SegmentationConfig(), passes=passes)
        errors.append(float(np.abs(plate.astype(int) - sc.plate.astype(int)).max(axis=2)[dwell].mean()))
    assert errors[1] < 0.5 * errors[0]
    assert errors[1] < 3.0  # grey levels: about the sensor noise left by a median of ~12 frames


def test_filling_every_small_hole_fills_a_patch_of_the_background_colour(scene):
    _, plate, frames = scene
    model = make_background_model("plate", plate=plate, config=SegmentationConfig(hole_changed_share=0.0))
    for f in frames[::6]:
        sil = model.segment(f.image)
        assert np.all(sil.mask[f.hole]) and _iou(sil, f.mask) >= 0.98


def test_coarse_to_fine_agrees_with_the_full_resolution_pass(scene):
    _, plate, frames = scene
    a = make_background_model("plate", plate=plate, config=SegmentationConfig(coarse_to_fine=True))
    b = make_background_model("plate", plate=plate)
    for f in frames[:8]:
        sa, sb = a.segment(f.image), b.segment(f.image)
        assert _iou(sa, f.mask) >= 0.97
        assert np.count_nonzero(sa.mask ^ sb.mask) <= 0.01 * sb.area_px
        # Thin parts (the forearms, a few pixels wide) survive the half-resolution pass.
        assert np.count_nonzero(f.mask & ~f.hole & ~sa.mask) <= 0.01 * np.count_nonzero(f.mask)


def test_separate_pieces_explained_by_edge_noise_are_dropped_a_hand_is_kept():
    from segmentation.models import PlateModel

    rng = np.random.default_rng(5)
    plate = np.full((120, 160, 3), 120, np.uint8)
    plate[:, ::4] = 200                              # strong vertical edges (a bookshelf)
    model = PlateModel(plate)
    grad = model._grad
    image = plate.copy()
    sub = np.zeros((120, 160), bool)
    sub[40:110, 70:100] = True                       # the person
    image[40:110, 70:100] = (30, 60, 200)
    sub[5:15, 10:30] = True                          # a speck at the edges: the codec's smear
    smear = np.clip(plate[5:15, 10:30].astype(float) + 0.3 * grad[5:15, 10:30, None] * rng.choice([-1, 1], (10, 20, 1)),
                    0, 255)
    image[5:15, 10:30] = smear.astype(np.uint8)
    sub[20:30, 110:125] = True                       # a hand, far from any explanation
    image[20:30, 110:125] = (40, 90, 220)
    out, n = model._drop_edge_noise(sub, 3, image, (0, 0, 160, 120), np.ones(3), 1.0, 0.5)
    assert n == 2 and not out[5:15, 10:30].any() and out[20:30, 110:125].all() and out[40:110, 70:100].all()
    # Without edge noise (beta 0) nothing is judged.
    out, n = model._drop_edge_noise(sub, 3, image, (0, 0, 160, 120), np.ones(3), 1.0, 0.0)
    assert n == 3 and out[5:15, 10:30].all()


def test_median_plate_resolves_a_subject_who_stayed_most_of_the_time():
    """The subject stands in one place for 14 of 21 frames: the median there is the subject (a
    ghost once they leave); the value the other frames show is continuous with the scene around."""
    from segmentation.models import refined_median_plate

    rng = np.random.default_rng(4)
    sc = make_scene(rng, size=(320, 240))  # half size: a fast test
    frames = [render_frame(sc, t, rng, travel=(0.2, 0.8)) for t in [0.0] * 14 + list(np.linspace(0.5, 1.0, 7))]
    dwell = frames[0].mask & ~frames[0].hole
    errors = []
    for ghosts in (False, True):
        plate = refined_median_plate([f.image for f in frames], SegmentationConfig(median_ghosts=ghosts))
        err = np.abs(plate.astype(int) - sc.plate.astype(int)).max(axis=2)
        errors.append((float(np.mean(err[dwell] > 25)), float(np.mean(err[~dwell] > 25))))
    assert errors[0][0] > 0.5                       # without: the subject is in the plate
    assert errors[1][0] < 0.1 and errors[1][1] < 0.002


def test_region_of_interest_leaves_the_cast_shadow_out_once_tracking(scene):
    # Round 3: once a silhouette is tracked the region is the person's changed samples and the
    # previous box, not the shadow too; the silhouette must not change for it.
    _, plate, frames = scene
    models = {flag: make_background_model("plate", plate=plate, config=SegmentationConfig(roi_shadow=flag))
              for flag in (False, True)}
    regions: dict[bool, list[int]] = {False: [], True: []}
    for flag, model in models.items():
        inner = model._segment_region

        def record(image, roi, *rest, _inner=inner, _flag=flag):
            regions[_flag].append((roi[2] - roi[0]) * (roi[3] - roi[1]))
            return _inner(image, roi, *rest)

        model._segment_region = record
    for f in frames[:8]:
        a, b = models[False].segment(f.image), models[True].segment(f.image)
        assert np.count_nonzero(a.mask ^ b.mask) <= 0.005 * b.area_px
    # (The synthetic shadow is short: the region shrinks by a few per cent here, by half on the
    # rendered sessions, see docs/segmentation.md.)
    assert sum(regions[False][1:]) < 0.99 * sum(regions[True][1:])
