"""Temporal fills checked by their own frame (solver.fills): exact evidence gives the exact joint,
noisy evidence a bounded one, and a fill the frame contradicts or cannot pin down is dropped."""
from __future__ import annotations

import types

import numpy as np
import pytest

from data_tools.kinematics import forward, sample_poses
from data_tools.synthetic import DEFAULT_BODY, add_noise, exact_observations, random_rig
from solver.fills import FillOptions, fill_prior_sigma, refine_fills
from solver.names import JOINT_INDEX, JOINTS, POINTS, SEGMENTS
from solver.observations import Observations
from solver.silhouette import OutsideMap
from solver.temporal import FILLED, MISSING, REPLACED, TemporalOptions, temporal_pass

FPS = 30.0
ANKLE, KNEE, WRIST = JOINT_INDEX["left_ankle"], JOINT_INDEX["left_knee"], JOINT_INDEX["right_wrist"]


def _case(n: int = 6, seed: int = 4, cameras: int = 4):
    rng = np.random.default_rng(seed)
    params, _ = sample_poses(DEFAULT_BODY, n, rng, "upright", straight_limbs=0.0)
    truth = forward(DEFAULT_BODY, params)  # (n, 15, 3)
    rig = random_rig(np.random.default_rng(seed + 1), cameras)
    return truth, rig, exact_observations(rig, truth), rng


def _only_views(obs: Observations, keep: list[int]) -> Observations:
    on = np.isin(np.arange(obs.n_cameras), keep)
    return Observations(obs.cameras, obs.frames, np.where(on[None, :, None, None, None], obs.segments_px, np.nan),
                        np.where(on[None, :, None, None], obs.points_px, np.nan))


def _wrong(truth: np.ndarray, joints: list[int], rng: np.random.Generator, by_m: float = 0.1):
    """The truth with ``joints`` moved ``by_m`` in random directions (an interpolation that missed)."""
    x = truth.copy()
    d = rng.normal(size=(truth.shape[0], len(joints), 3))
    x[:, joints] += by_m * d / np.linalg.norm(d, axis=-1, keepdims=True)
    filled = np.zeros(truth.shape[:2], bool)
    filled[:, joints] = True
    return x, filled


def test_exact_evidence_in_two_views_gives_the_exact_joints():
    truth, rig, obs, rng = _case()
    x, filled = _wrong(truth, [ANKLE, KNEE, WRIST], rng)
    # A vague prior (1 m): the evidence decides; its tug on the solution is ~(1 cm / 1 m)^2 of its miss.
    r = refine_fills(x, filled, np.where(filled, 1.0, np.nan), _only_views(obs, [0, 1]), rig, DEFAULT_BODY,
                     options=FillOptions(max_sigma_m=1.0))
    err = np.linalg.norm(r.joints_m - truth, axis=-1)
    assert r.kept[filled].all() and not r.dropped.any()
    assert err[filled].max() < 1e-4, err[filled].max()
    # With a 10 cm prior the tug stays far below the interpolation's 10 cm miss.
    r10 = refine_fills(x, filled, np.where(filled, 0.1, np.nan), _only_views(obs, [0, 1]), rig, DEFAULT_BODY)
    assert np.linalg.norm(r10.joints_m - truth, axis=-1)[filled].max() < 0.01
    assert np.array_equal(r.joints_m[~filled], x[~filled])  # determined joints are not touched


def test_one_view_and_the_shin_length_from_a_known_knee_place_the_ankle():
    truth, rig, obs, rng = _case(seed=7)
    x, filled = _wrong(truth, [ANKLE], rng, by_m=0.15)
    prior = np.where(filled, 1.0, np.nan)  # vague: the frame decides (the prior only picks a side)
    r = refine_fills(x, filled, prior, _only_views(obs, [2]), rig, DEFAULT_BODY, options=FillOptions(max_sigma_m=1.0))
    got = r.joints_m[:, ANKLE]
    before = np.linalg.norm(x[:, ANKLE] - truth[:, ANKLE], axis=-1)
    after = np.linalg.norm(got - truth[:, ANKLE], axis=-1)
    # Exact data: the ankle ends on the view's ray and at the shin's length from the knee (a ray
    # meets that sphere twice; the prior picks one, so the error itself is not always small).
    cam = rig.cameras[2]
    ray = cam.rays(obs.points_px[:, 2, POINTS.index("left_ankle")])
    off = got - cam.center
    perp = np.linalg.norm(off - np.sum(off * ray, -1, keepdims=True) * ray, axis=-1)
    shin = np.linalg.norm(got - truth[:, KNEE], axis=-1)
    assert perp.max() < 0.002 and np.abs(shin - DEFAULT_BODY.lower_leg[0]).max() < 0.003, (perp, shin)
    assert np.median(after) < 0.5 * np.median(before)


def test_noisy_evidence_gives_a_bounded_fill():
    truth, rig, obs, rng = _case(n=20, seed=11)
    noisy = add_noise(obs, rng, 1.0)
    x, filled = _wrong(truth, [ANKLE, KNEE, WRIST], rng)
    r = refine_fills(x, filled, np.where(filled, 0.1, np.nan), _only_views(noisy, [0, 1, 3]), rig, DEFAULT_BODY)
    err = np.linalg.norm(r.joints_m - truth, axis=-1)[filled]
    assert r.kept[filled].all()
    assert np.median(err) < 0.015 and err.max() < 0.04, (np.median(err), err.max())


def test_a_fill_without_evidence_keeps_its_prior_or_is_dropped_as_uncertain():
    truth, rig, obs, rng = _case(n=4)
    x, filled = _wrong(truth, [WRIST], rng, by_m=0.02)
    none = _only_views(obs, [])
    small = refine_fills(x, filled, np.where(filled, 0.02, np.nan), none, rig, DEFAULT_BODY)
    assert small.kept[:, WRIST].all()
    assert np.all(np.linalg.norm(small.joints_m[:, WRIST] - x[:, WRIST], axis=-1) < 0.02)
    wide = refine_fills(x, filled, np.where(filled, 0.2, np.nan), none, rig, DEFAULT_BODY)
    assert wide.dropped[:, WRIST].all() and np.isnan(wide.joints_m[:, WRIST]).all()
    assert all("uncertain" in s for s in wide.reasons[:, WRIST])


def test_a_fill_the_silhouette_contradicts_is_dropped_with_its_reason():
    truth, rig, obs, rng = _case(n=3)
    x, filled = _wrong(truth, [ANKLE], rng, by_m=0.02)
    inside = OutsideMap(np.zeros((48, 64), np.uint8), 10)
    outside = OutsideMap(np.full((48, 64), 200, np.uint8), 10)
    maps = [[inside] * len(rig.cameras) for _ in range(3)]
    maps[1] = [inside, outside] + [inside] * (len(rig.cameras) - 2)
    r = refine_fills(x, filled, np.where(filled, 0.05, np.nan), obs, rig, DEFAULT_BODY, maps,
                     options=FillOptions(check_silhouette=True))
    assert not refine_fills(x, filled, np.where(filled, 0.05, np.nan), obs, rig, DEFAULT_BODY, maps).dropped.any()
    assert r.kept[[0, 2], ANKLE].all()
    assert r.dropped[1, ANKLE] and np.isnan(r.joints_m[1, ANKLE]).all()
    assert "silhouette" in r.reasons[1, ANKLE] and rig.cameras[1].name in r.reasons[1, ANKLE]
    assert np.isfinite(r.joints_m[1, KNEE]).all()  # a determined joint of the limb stays


def test_a_fill_the_frame_puts_far_from_its_interpolation_is_dropped():
    truth, rig, obs, rng = _case(n=4, seed=9)
    x, filled = _wrong(truth, [WRIST], rng, by_m=0.1)
    # The interpolation claims 3 cm; two views put the wrist 10 cm away: one of them is wrong.
    r = refine_fills(x, filled, np.where(filled, 0.03, np.nan), _only_views(obs, [0, 1]), rig, DEFAULT_BODY)
    assert r.dropped[:, WRIST].all() and np.isnan(r.joints_m[:, WRIST]).all()
    assert all("one of them is wrong" in s for s in r.reasons[:, WRIST])
    kept = refine_fills(x, filled, np.where(filled, 0.03, np.nan), _only_views(obs, [0, 1]), rig, DEFAULT_BODY,
                        options=FillOptions(max_move=float("inf"), max_sigma_m=1.0))
    assert kept.kept[:, WRIST].all()
    assert np.all(kept.moved_m[:, WRIST] > 2 * 0.03)  # the evidence won (mostly): it was right here


def test_prior_sigma_grows_with_the_distance_to_the_gap_ends():
    filled = np.zeros((8, 2), bool)
    filled[2:5, 0] = True  # a gap of 3 frames between frames 1 and 5
    t = np.arange(8) / FPS
    s = fill_prior_sigma(filled, t, end_sigma_m=0.02, accel_m_s2=10.0)
    t1, t2 = np.array([1, 2, 3]) / FPS, np.array([3, 2, 1]) / FPS
    assert np.allclose(s[2:5, 0], np.sqrt(0.02 ** 2 + (5.0 * t1 * t2) ** 2))
    assert np.isnan(s[~filled]).all()


def test_the_runner_refines_fills_with_the_frame_and_matches_the_offline_result():
    from pipeline.runner import FrameWriter
    from solver.pose import Poses

    F = 30
    rng = np.random.default_rng(5)
    t = np.arange(F) / FPS
    params, _ = sample_poses(DEFAULT_BODY, 1, rng, "upright", straight_limbs=0.0)
    base = forward(DEFAULT_BODY, params)[0]
    # A body walking at 1 m/s with its left foot swinging up and down: the interpolation misses it.
    truth = np.repeat(base[None], F, axis=0) + np.array([1.0, 0, 0]) * t[:, None, None]
    truth[:, ANKLE] += np.array([0.0, 0.0, 0.25]) * np.sin(2 * np.pi * 1.5 * t)[:, None]
    truth[:, ANKLE] = truth[:, KNEE] + DEFAULT_BODY.lower_leg[0] * (
        (truth[:, ANKLE] - truth[:, KNEE]) / np.linalg.norm(truth[:, ANKLE] - truth[:, KNEE], axis=-1, keepdims=True))
    rig = random_rig(np.random.default_rng(6), 3)
    obs_all = exact_observations(rig, truth)
    solved = truth.copy()
    gap = slice(3, 7)  # around the swing's top (frame 5): the chord misses it most
    solved[gap, ANKLE] = np.nan  # the solver lost the foot for 4 frames; one view still shows it
    seg, pts = obs_all.segments_px.copy(), obs_all.points_px.copy()
    seg[gap, 1:, SEGMENTS.index("left_lower_leg")] = np.nan
    pts[gap, 1:, POINTS.index("left_ankle")] = np.nan
    obs_all = Observations(obs_all.cameras, obs_all.frames, seg, pts)
    session = types.SimpleNamespace(rig=rig, body=DEFAULT_BODY)

    def solve(obs, rig, body, *, options, prior):
        f = np.asarray(obs.frames)
        reasons = np.where(np.isnan(solved[f]).any(-1), "seen in fewer than 2 views", "").astype(object)
        return Poses(frames=f, joints_m=solved[f], reasons=reasons, posture=np.full(f.size, "upright", object))

    class Out:
        def __init__(self):
            self.poses = []

        def write_pose(self, frame, t_ns, joints, reasons, posture, *, filled=()):
            self.poses.append((frame, np.array(joints), list(reasons), list(filled)))
            return {"status": "ok"}

        def __getattr__(self, name):
            return lambda *a, **k: None

    out = Out()
    opts = TemporalOptions(smooth=0.0)
    w = FrameWriter(out, session, FPS, solve=solve, options=None, temporal=opts, fills=FillOptions())
    for f in range(F):
        w.add(f, [], types.SimpleNamespace(observations=obs_all.select_frames([f])), label_s=0.0)
        if len(w.pending) >= 4:
            w.flush()
    w.finish()
    offline = temporal_pass(solved, t, options=opts)
    fl = np.isin(offline.flags, (FILLED, REPLACED))
    ref = refine_fills(offline.joints_m, fl, fill_prior_sigma(fl, t), obs_all, rig, DEFAULT_BODY)
    got = np.stack([p[1] for p in out.poses])
    assert np.allclose(got, ref.joints_m, equal_nan=True, atol=1e-9)
    interp = np.linalg.norm(offline.joints_m[gap, ANKLE] - truth[gap, ANKLE], axis=-1)
    refined = np.linalg.norm(got[gap, ANKLE] - truth[gap, ANKLE], axis=-1)
    assert interp.max() > 0.03 and refined.max() < 0.5 * interp.max(), (interp, refined)
    assert all("left_ankle" in out.poses[f][3] for f in range(3, 7))


def test_options_are_checked():
    with pytest.raises(ValueError):
        FillOptions(line_sigma_px=0.0)
    with pytest.raises(ValueError):
        FillOptions(max_sigma_m=float("nan"))
    assert MISSING != FILLED and JOINTS[ANKLE] == "left_ankle"
