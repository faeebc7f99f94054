"""The temporal pass (solver.temporal) on synthetic trajectories, and its fixed-lag use in the runner."""
from __future__ import annotations

import types

import jsonschema
import numpy as np
import pytest

from pipeline.log import POSE_SCHEMA, pose_message
from solver.names import JOINTS
from solver.temporal import (FILLED, MISSING, ORIGINAL, REMOVED, REPLACED, TemporalOptions, fill_gaps,
                             temporal_pass)

FPS = 30.0


def _trajectory(n: int = 60, *, speed: float = 1.0, seed: int = 3, noise_m: float = 0.005) -> tuple[np.ndarray, np.ndarray]:
    """(F, 15, 3) smooth joints (each on its own circle-plus-drift, ``speed`` m/s), a little noise; (F,) s."""
    rng = np.random.default_rng(seed)
    t = np.arange(n) / FPS
    J = len(JOINTS)
    radius = rng.uniform(0.2, 0.4, J)
    omega = speed / radius  # rad/s: the joint moves at ``speed`` along its circle
    phase = rng.uniform(0, 2 * np.pi, J)
    centre = rng.uniform(-1, 1, (J, 3)) + [0, 0, 1]
    ang = omega[None] * t[:, None] + phase[None]
    x = centre[None] + np.stack([radius * np.cos(ang), radius * np.sin(ang), 0.1 * np.sin(2 * ang)], axis=-1)
    return x + rng.normal(0, noise_m, x.shape), t


def test_an_outlier_is_removed_and_a_gap_filled_with_the_right_flags():
    x, t = _trajectory()
    truth = x.copy()
    raw = x.copy()
    raw[20, 0] += (0.3, -0.2, 0.1)  # a gross single-frame failure, 0.37 m off
    raw[40:44, 4] = np.nan  # 4 frames (0.13 s) undetermined
    r = temporal_pass(raw, t, options=TemporalOptions(smooth=0.0))
    assert r.flags[20, 0] == REPLACED  # removed, then the one-frame hole filled
    assert np.linalg.norm(r.joints_m[20, 0] - truth[20, 0]) < 0.03
    assert "temporal outlier" not in r.reason(20, 0)  # filled: no longer null, so no reason
    assert np.all(r.flags[40:44, 4] == FILLED)
    # Bound: the chord's sagitta over 5 frames at 1 m/s on a >= 0.2 m circle (<= 18 mm) plus the
    # 5 mm noise of the two bracketing frames and of the truth itself (3 sigma: ~20 mm).
    assert np.linalg.norm(r.joints_m[40:44, 4] - truth[40:44, 4], axis=-1).max() < 0.04
    # Nothing else touched: every other joint and frame is the solver's own value.
    other = np.ones(r.flags.shape, bool)
    other[20, 0] = other[40:44, 4] = False
    assert np.all(r.flags[other] == ORIGINAL)
    assert np.array_equal(r.joints_m[other], raw[other])


def test_smoothing_lowers_the_noise_and_keeps_the_flags():
    rng = np.random.default_rng(8)
    clean, t = _trajectory(noise_m=0.0)
    raw = clean + rng.normal(0, 0.02, clean.shape)
    raw[30:33, 2] = np.nan
    smooth = temporal_pass(raw, t)
    plain = temporal_pass(raw, t, options=TemporalOptions(smooth=0.0))
    assert np.array_equal(smooth.flags, plain.flags)
    err = lambda r: np.nanmean(np.linalg.norm(r.joints_m - clean, axis=-1))  # noqa: E731
    assert err(smooth) < 0.8 * err(plain)
    # Filled joints are the interpolation itself, not smoothed.
    assert np.array_equal(smooth.joints_m[30:33, 2], plain.joints_m[30:33, 2])


def test_without_filling_the_outlier_is_null_with_its_reason():
    x, t = _trajectory()
    raw = x.copy()
    raw[20, 0] += (0.3, -0.2, 0.1)
    r = temporal_pass(raw, t, options=TemporalOptions(max_gap_s=0.0))
    assert r.flags[20, 0] == REMOVED and np.all(np.isnan(r.joints_m[20, 0]))
    assert r.reason(20, 0).startswith("temporal outlier: 0.3") and "m from its neighbours' fit" in r.reason(20, 0)
    assert np.sum(r.flags == REMOVED) == 1


def test_consecutive_outliers_at_the_start_are_removed():
    # Two first frames gross failures (the case of tpose_4cam_40f_s5151): judged with a window shifted inwards.
    x, t = _trajectory()
    raw = x.copy()
    raw[0:2, 3] += (0.9, 0.5, -0.3)
    r = temporal_pass(raw, t)
    assert np.all(r.flags[0:2, 3] == REMOVED)  # not filled: nothing before them to interpolate from
    assert np.all(np.isnan(r.joints_m[0:2, 3]))


def test_never_extrapolates_and_long_gaps_stay_open():
    x, t = _trajectory()
    raw = x.copy()
    raw[:3, 1] = np.nan  # open at the start
    raw[-2:, 2] = np.nan  # open at the end
    raw[10:20, 5] = np.nan  # 10 frames = 0.33 s > max_gap_s 0.2
    r = temporal_pass(raw, t)
    for sl, j in ((slice(0, 3), 1), (slice(-2, None), 2), (slice(10, 20), 5)):
        assert np.all(r.flags[sl, j] == MISSING) and np.all(np.isnan(r.joints_m[sl, j]))
    # The same gap is filled when allowed (0.4 s), and only between its two determined frames.
    r = temporal_pass(raw, t, options=TemporalOptions(max_gap_s=0.4))
    assert np.all(r.flags[10:20, 5] == FILLED) and np.all(r.flags[:3, 1] == MISSING)


def test_fast_smooth_motion_is_not_an_outlier():
    # 3 m/s on 0.2-0.4 m circles (a swung arm; centripetal 22-45 m/s^2, around the pass's
    # max_accel_m_s2 of 40): no gross failure, nothing (but at most one end frame) removed.
    x, t = _trajectory(speed=3.0, noise_m=0.01)
    r = temporal_pass(x, t)
    assert np.sum(r.flags == REMOVED) <= 1  # at most one false alarm in 900 joint-frames
    assert np.all(np.isin(r.flags, (ORIGINAL, REMOVED, REPLACED)))
    assert np.all(np.isfinite(r.joints_m).all(-1) | (r.flags == REMOVED))


def test_gap_fill_is_linear_between_the_bracketing_frames():
    x = np.zeros((6, 1, 3))
    x[:, 0, 0] = np.arange(6) * 0.1
    x[2:4] = np.nan
    out, was = fill_gaps(x, np.arange(6) / FPS, max_gap=2)
    assert was[:, 0].tolist() == [False, False, True, True, False, False]
    assert np.allclose(out[:, 0, 0], np.arange(6) * 0.1)
    out, was = fill_gaps(x, np.arange(6) / FPS, max_gap=1)
    assert not was.any() and np.isnan(out[2:4]).all()
    # Ends 0.3 m apart over 0.1 s (3 m/s): filled at a plausible 4 m/s, left open at 2 m/s.
    assert fill_gaps(x, np.arange(6) / FPS, max_gap=2, max_speed_m_s=4.0)[1].sum() == 2
    assert not fill_gaps(x, np.arange(6) / FPS, max_gap=2, max_speed_m_s=2.0)[1].any()


def _messy(n: int = 120, seed: int = 5) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    x, t = _trajectory(n, seed=seed, noise_m=0.01)
    F, J = x.shape[:2]
    x[rng.random((F, J)) < 0.04] += rng.normal(0, 0.4, 3)
    holes = rng.random((F, J)) < 0.05
    for f, j in zip(*np.nonzero(holes)):
        x[f:f + rng.integers(1, 9), j] = np.nan
    return x, t


@pytest.mark.parametrize("cut", [False, True])
def test_a_sliding_buffer_with_the_lag_gives_the_offline_result(cut):
    # cut: the runner's way, smoothing only the frames it writes (with W frames of context).
    x, t = _messy()
    o = TemporalOptions()
    lag, keep = o.lag_frames(1 / FPS), o.history_frames(1 / FPS)
    full = temporal_pass(x, t, options=o)
    F = len(t)
    out = np.full_like(x, np.nan)
    flags = np.full(x.shape[:2], -1)
    written = start = 0
    for end in [*range(7, F, 7), F]:
        n = end - written if end == F else end - written - lag
        if n <= 0:
            continue
        a = written - start
        r = temporal_pass(x[start:end], t[start:end], options=o, smooth_frames=(a, a + n) if cut else None)
        out[written:written + n] = r.joints_m[written - start:written - start + n]
        flags[written:written + n] = r.flags[written - start:written - start + n]
        written += n
        start = max(start, written - keep)
    assert written == F
    assert np.array_equal(flags, full.flags)
    assert np.allclose(out, full.joints_m, equal_nan=True, rtol=0, atol=1e-12)


def test_frame_times_set_the_windows_not_the_frame_count():
    # The same motion sampled at 60 fps: the same seconds, twice the frames.
    o = TemporalOptions()
    assert o.lag_frames(1 / 60) > o.lag_frames(1 / 30)
    assert abs(o.lag_frames(1 / 60) / 60 - o.lag_frames(1 / 30) / 30) < 0.1


def test_pose_message_lists_filled_joints_and_validates():
    j = np.zeros((15, 3))
    j[3] = np.nan
    reasons = [""] * 15
    reasons[3] = "temporal outlier: 0.41 m from its neighbours' fit (threshold 0.12 m)"
    doc = pose_message(7, 233_333_333, j, reasons, "upright", filled=["left_elbow", "right_wrist"])
    jsonschema.validate(doc, POSE_SCHEMA)
    assert doc["filled"] == ["left_elbow"]  # a null joint is never listed as filled
    assert doc["reasons"] == {"right_wrist": reasons[3]}
    assert "filled" not in pose_message(7, 0, j, reasons, None)


class _FakeOut:
    def __init__(self) -> None:
        self.poses: list[dict] = []
        self.metrics: list[dict] = []

    def write_pose(self, frame, t_ns, joints_m, reasons, posture, *, filled=()):
        doc = pose_message(frame, t_ns, joints_m, reasons, posture, filled=filled)
        self.poses.append(doc)
        return doc

    def write_metrics(self, frame, t_ns, figures):
        self.metrics.append(dict(figures))

    def end_frame(self) -> None:
        pass


@pytest.mark.parametrize("batch", [3, 16])
def test_the_runner_holds_the_lag_and_writes_the_offline_result(batch):
    from data_tools.synthetic import DEFAULT_BODY, random_rig
    from pipeline.runner import FrameWriter
    from solver.observations import Observations
    from solver.pose import Poses

    x, t = _messy(70, seed=9)
    rig = random_rig(np.random.default_rng(1), 3)
    session = types.SimpleNamespace(rig=rig, body=DEFAULT_BODY)

    def solve(obs, rig, body, *, options, prior):
        f = np.asarray(obs.frames)
        reasons = np.where(np.isnan(x[f]).any(-1), "seen in fewer than 2 views", "").astype(object)
        return Poses(frames=f, joints_m=x[f], reasons=reasons, posture=np.full(f.size, "upright", object))

    out = _FakeOut()
    w = FrameWriter(out, session, FPS, solve=solve, options=None, temporal=TemporalOptions())
    w.prior = None
    import solver

    solver_prior = solver.sequence_prior
    for f in range(len(t)):
        fo = types.SimpleNamespace(observations=Observations.empty(rig.names, np.array([f])))
        w.add(f, [], fo, label_s=0.0)
        if len(w.pending) >= batch:
            w.flush()
            # A frame is written only once the lag's frames after it are solved.
            assert len(out.poses) == max(0, f + 1 - w.lag)
    w.finish()
    assert solver_prior is solver.sequence_prior
    full = temporal_pass(x, t)
    assert [d["frame"] for d in out.poses] == list(range(len(t)))
    for f, d in enumerate(out.poses):
        got = np.array([[np.nan] * 3 if v is None else [v["x"], v["y"], v["z"]] for v in d["joints"].values()])
        assert np.allclose(got, full.joints_m[f], equal_nan=True, atol=1e-12)
        assert set(d.get("filled", ())) == {JOINTS[j] for j in np.flatnonzero(np.isin(full.flags[f], (FILLED, REPLACED)))}
        for j in np.flatnonzero(full.flags[f] == REMOVED):
            assert d["reasons"][JOINTS[j]].startswith("temporal outlier")
        assert out.metrics[f]["temporal"]["filled"] == len(d.get("filled", ()))
    assert w.temporal_counts["filled"] == int(np.isin(full.flags, (FILLED, REPLACED)).sum())


def test_filled_joints_read_back_from_a_log(tmp_path):
    from data_tools.synthetic import random_rig
    from pipeline.log import LogWriter
    from pipeline.logread import read_log

    rig = random_rig(np.random.default_rng(2), 2)
    j = np.zeros((15, 3))
    with LogWriter(tmp_path / "f.mcap", rig=rig) as out:
        out.write_pose(0, 0, j, [""] * 15, "upright", filled=["left_elbow", "navel"])
        out.end_frame()
        out.write_pose(1, 33_333_333, j, [""] * 15, "upright")
        out.end_frame()
    poses = read_log(tmp_path / "f.mcap").poses
    assert poses.filled.shape == (2, 15)
    assert [JOINTS[k] for k in np.flatnonzero(poses.filled[0])] == ["left_elbow", "navel"]
    assert not poses.filled[1].any()


def _walking_body(n: int = 60, *, seed: int = 5, speed: float = 1.0, noise_m: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """(F, 15, 3) a random body pose carried along x at ``speed`` m/s (arms and legs apart), (F,) s."""
    from data_tools.kinematics import forward, sample_poses
    from data_tools.synthetic import DEFAULT_BODY

    rng = np.random.default_rng(seed)
    params, _ = sample_poses(DEFAULT_BODY, 1, rng, "upright")
    pose = forward(DEFAULT_BODY, params)[0]
    t = np.arange(n) / FPS
    x = pose[None] + (speed * t)[:, None, None] * np.array([1.0, 0.0, 0.0])
    return x + rng.normal(0, noise_m, x.shape), t


def _swap(x: np.ndarray, frames: slice, pair: int) -> np.ndarray:
    from solver.temporal import swap_permutation

    sw = np.zeros((x.shape[0], 2), bool)
    sw[frames, pair] = True
    perm = swap_permutation(sw)
    return np.take_along_axis(x, perm[..., None], axis=1)


def test_swapped_arms_after_a_gap_are_found_and_put_back():
    from solver.temporal import repair_swaps, swap_permutation

    truth, t = _walking_body(noise_m=0.01)
    raw = _swap(truth, slice(20, 27), 0)
    raw[15:20, :6] = np.nan  # the arms hidden for 5 frames, then labelled the wrong way round
    raw[20:27, 4] = np.nan  # and not all of them seen meanwhile
    sw, _ = repair_swaps(raw, t)
    assert np.array_equal(np.nonzero(sw[:, 0])[0], np.arange(20, 27))
    assert not sw[:, 1].any()
    fixed = np.take_along_axis(raw, swap_permutation(sw)[..., None], axis=1)
    ok = np.isfinite(fixed).all(-1)
    assert np.allclose(fixed[ok], truth[ok])


def test_swapped_legs_without_a_gap_are_found_and_a_sequence_in_pieces_gives_the_same():
    from solver.temporal import SwapOptions, repair_swaps

    truth, t = _walking_body(noise_m=0.01, seed=6)
    raw = _swap(truth, slice(10, None), 1)
    assert not repair_swaps(raw, t)[0].any()  # legs are not judged by default (SwapOptions.pairs)
    options = SwapOptions(pairs=("arms", "legs"))
    whole, _ = repair_swaps(raw, t, options=options)
    assert np.array_equal(np.nonzero(whole[:, 1])[0], np.arange(10, 60)) and not whole[:, 0].any()
    # Pieces of 7 frames, the state passed on: the runner's way.
    parts, state = [], None
    for a in range(0, 60, 7):
        sw, state = repair_swaps(raw[a:a + 7], t[a:a + 7], state, options=options)
        parts.append(sw)
    assert np.array_equal(np.concatenate(parts), whole)


def test_hands_that_cross_and_noisy_unswapped_sequences_are_left_alone():
    from solver.temporal import repair_swaps

    x, t = _walking_body(noise_m=0.0, speed=0.0)
    # The wrists pass each other at 1.5 m/s each (a clap that goes on, arms crossing) and
    # the elbows follow a little: their true labels never change.
    lw, rw = x[0, 0].copy(), x[0, 3].copy()
    s = np.clip((t - 0.3) * 1.5 / max(np.linalg.norm(rw - lw), 1e-9), 0.0, 1.0)[:, None]
    x[:, 0] = lw + s * (rw - lw) * 1.6
    x[:, 3] = rw + s * (lw - rw) * 1.6
    x[:, 1] += 0.3 * (x[:, 0] - lw)
    x[:, 4] += 0.3 * (x[:, 3] - rw)
    assert not repair_swaps(x, t)[0].any()
    rng = np.random.default_rng(1)
    for seed in range(5):
        y, t = _walking_body(noise_m=0.03, seed=10 + seed, speed=1.5)
        y[rng.random(y.shape[:2]) < 0.3] = np.nan  # 30 % of joints undetermined, anywhere
        assert not repair_swaps(y, t)[0].any(), seed


def test_exchange_sides_moves_joints_and_their_reasons():
    import types

    from pipeline.runner import exchange_sides

    joints = np.arange(2 * 15 * 3, dtype=float).reshape(2, 15, 3)
    joints[0, 3] = np.nan
    reasons = np.full((2, 15), "", dtype=object)
    reasons[0, 3] = "right_wrist seen in fewer than 2 views"
    poses = types.SimpleNamespace(joints_m=joints, reasons=reasons)
    import dataclasses

    @dataclasses.dataclass(frozen=True)
    class P:
        joints_m: np.ndarray
        reasons: np.ndarray

    out = exchange_sides(P(joints, reasons), np.array([[True, False], [False, False]]))
    assert np.isnan(out.joints_m[0, 0]).all() and np.array_equal(out.joints_m[0, 3], joints[0, 0])
    assert out.reasons[0, 0] == "left_wrist seen in fewer than 2 views" and out.reasons[0, 3] == ""
    assert np.array_equal(out.joints_m[0, 6:], joints[0, 6:]) and np.array_equal(out.joints_m[1], joints[1])
