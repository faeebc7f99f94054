"""Rendered session folders: layout, truth files, images against plates and masks, the command."""
from __future__ import annotations

import json
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

from data_tools.raycast import Effects, Renderer
from data_tools.session_render import RenderOptions, plan_session, render_session
from pipeline.cli import main as cli
from solver.body import Body
from solver.camera import Rig
from solver.names import JOINTS
from solver.observations import observations_from_json

SIZE = (160, 120)
N = 6


@pytest.fixture(scope="module")
def clean(tmp_path_factory) -> Path:
    """No noise, flicker or shadows, lossless frames: the image equals the plate off the body."""
    out = tmp_path_factory.mktemp("render") / "clean"
    eff = Effects(shadows=False, noise=False, flicker=False)
    return render_session(out, RenderOptions(scenario="mixed", n_cameras=3, n_frames=N, size=SIZE, seed=2,
                                             frames_format="png", effects=eff))


@pytest.fixture(scope="module")
def video(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("render") / "video"
    return render_session(out, RenderOptions(scenario="walk", n_cameras=2, n_frames=N, size=SIZE, seed=3))


def _load(path: Path) -> object:
    with open(path) as fh:
        return json.load(fh)


def _rig(session: Path) -> Rig:
    with open(session / "calibration.toml", "rb") as fh:
        return Rig.from_dict(tomllib.load(fh), source=str(session / "calibration.toml"))


def test_layout_and_calibration(clean):
    rig = _rig(clean)
    assert len(rig) == 3 and all(c.size == SIZE for c in rig.cameras)
    with open(clean / "body.toml", "rb") as fh:
        Body.from_dict(tomllib.load(fh))
    for cam in rig.names:
        assert len(sorted((clean / "frames" / cam).glob("*.png"))) == N
        assert len(sorted((clean / "truth" / "masks" / cam).glob("*.png"))) == N
        assert (clean / "background" / f"{cam}.png").is_file()
    assert not list(clean.parent.glob(".*"))  # no temporary folder left behind


def test_truth_files_agree_with_the_calibration(clean):
    rig = _rig(clean)
    doc = _load(clean / "truth" / "joints.json")
    assert doc["joints"] == list(JOINTS) and doc["fps"] == 30.0 and len(doc["frames"]) == N
    joints = np.array([[f["joints"][n] for n in JOINTS] for f in doc["frames"]])
    assert all(f["posture"] in ("twisted", "lateral", "upright") for f in doc["frames"])
    obs = observations_from_json(_load(clean / "truth" / "observations.json"), cameras=rig.names)
    px = np.moveaxis(rig.project(joints), 0, 1)  # (F, C, 15, 2)
    np.testing.assert_allclose(obs.points_px[:, :, 0], px[:, :, JOINTS.index("left_wrist")], atol=1e-9)
    np.testing.assert_allclose(obs.segments_px[:, :, 5, 1], px[:, :, JOINTS.index("left_hip")], atol=1e-9)
    # The truth is the plan's: re-planning from the same options gives the same joints.
    plan = plan_session(RenderOptions(scenario="mixed", n_cameras=3, n_frames=N, size=SIZE, seed=2), with_room=False)
    np.testing.assert_allclose(joints, plan.joints_m, atol=1e-12)


def test_masks_are_the_body_region_and_the_rest_is_the_plate(clean):
    for cam in _rig(clean).names:
        plate = cv2.imread(str(clean / "background" / f"{cam}.png"))
        for f in range(N):
            img = cv2.imread(str(clean / "frames" / cam / f"{f:06d}.png"))
            mask = cv2.imread(str(clean / "truth" / "masks" / cam / f"{f:06d}.png"), cv2.IMREAD_GRAYSCALE)
            assert set(np.unique(mask)) <= {0, 255} and mask.any()
            body = mask > 0
            changed = np.any(img != plate, axis=-1)
            assert not np.any(changed & ~body)
            assert changed[body].mean() > 0.97  # the body's colour differs from the room behind it


def test_videos_decode_to_the_stated_frames_and_match_the_plate_off_the_body(video):
    for cam in _rig(video).names:
        plate = cv2.imread(str(video / "background" / f"{cam}.png")).astype(int)
        cap = cv2.VideoCapture(str(video / "videos" / f"{cam}.mp4"))
        frames = []
        while True:
            ok, img = cap.read()
            if not ok:
                break
            frames.append(img)
        assert len(frames) == N and frames[0].shape == (SIZE[1], SIZE[0], 3)
        for f, img in enumerate(frames):
            mask = cv2.imread(str(video / "truth" / "masks" / cam / f"{f:06d}.png"), cv2.IMREAD_GRAYSCALE)
            near = cv2.dilate(mask, np.ones((7, 7), np.uint8)) > 0
            diff = np.abs(img.astype(int) - plate).max(-1)
            # Off the body (and its shadow, which only darkens): the plate within noise + compression.
            lighter = img.astype(int).sum(-1) >= plate.sum(-1) - 30
            assert np.median(diff[~near & lighter]) <= 6
            assert np.median(diff[near & (mask > 0)]) > 10


def test_noise_and_shadow_model_off_the_body():
    plan = plan_session(RenderOptions(scenario="upright", n_cameras=2, n_frames=2, size=SIZE, seed=5))
    eff = Effects(flicker=False, noise_sigma=2.0)
    ren = Renderer(plan.rig, plan.room, eff, np.random.default_rng(0))
    fig = plan.figure
    v, n = fig.vertices(plan.driver_rot[0], plan.driver_origin[0])
    views = ren.render(v, n, fig.triangles, fig.palette()[fig.colour_index])
    assert any(rv.shadow.any() for rv in views)
    for view, rv in zip(ren.views, views):
        diff = rv.image.astype(int) - view.plate
        rest = ~(rv.mask | rv.shadow)
        assert np.abs(diff[rest]).max() <= 12  # 6 sigma
        assert 0.8 < np.abs(diff[rest]).mean() < 2.5
        assert not np.any(rv.mask & rv.shadow)
        if rv.shadow.any():
            assert diff[rv.shadow].mean() < -5  # shadows darken the floor


def test_command_refuses_a_non_empty_folder_and_replaces_it_with_force(tmp_path, capsys):
    out = tmp_path / "s"
    out.mkdir()
    (out / "keep.txt").write_text("x")
    assert cli(["-q", "render", "tpose", "-o", str(out), "--cameras", "2", "--frames", "2", "--size", "64x48"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--force" in err[0]
    assert (out / "keep.txt").exists()
    assert cli(["-q", "render", "tpose", "-o", str(out), "--cameras", "2", "--frames", "2", "--size", "64x48",
                "--force", "--no-noise", "--frames-format", "png"]) == 0
    assert not (out / "keep.txt").exists() and (out / "truth" / "joints.json").is_file()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["s"]
    assert cli(["-q", "render", "tpose", "-o", str(tmp_path / "t"), "--cameras", "1"]) == 2


def test_masks_are_the_whole_body_not_just_where_rays_were_cast():
    """Casting rays only inside the convex pieces' hulls gives the same images as casting everywhere."""
    plan = plan_session(RenderOptions(scenario="twisted", n_cameras=2, n_frames=3, size=(200, 150), seed=8))
    eff = Effects(noise=False, flicker=False)
    fig = plan.figure
    colours = fig.palette()[fig.colour_index]
    fast = Renderer(plan.rig, plan.room, eff, np.random.default_rng(0))
    full = Renderer(plan.rig, plan.room, eff, np.random.default_rng(0))
    for f in range(3):
        v, n = fig.vertices(plan.driver_rot[f], plan.driver_origin[f])
        a = fast.render(v, n, fig.triangles, colours, fig.part_starts)
        # One piece = every vertex: the hull of the whole mesh (no ray missed inside it).
        b = full.render(v, n, fig.triangles, colours, np.array([0, len(v)]))
        for ra, rb in zip(a, b):
            np.testing.assert_array_equal(ra.mask, rb.mask)
            np.testing.assert_array_equal(ra.shadow, rb.shadow)
            np.testing.assert_array_equal(ra.image, rb.image)
            assert ra.mask.sum() > 100


def test_command_lists_every_scenario():
    from data_tools.scenarios import SCENARIOS
    from pipeline.commands import render

    assert render._SCENARIOS == SCENARIOS


def test_a_failed_render_leaves_nothing_behind(tmp_path, monkeypatch):
    from data_tools import raycast

    calls = {"n": 0}
    real = raycast.Renderer.render

    def failing(self, *args, **kwargs):
        calls["n"] += 1
        if calls["n"] == 2:
            raise RuntimeError("disk on fire")
        return real(self, *args, **kwargs)

    monkeypatch.setattr(raycast.Renderer, "render", failing)
    out = tmp_path / "s"
    with pytest.raises(RuntimeError, match="disk on fire"):
        render_session(out, RenderOptions(scenario="tpose", n_cameras=2, n_frames=4, size=(64, 48)))
    assert list(tmp_path.iterdir()) == []
