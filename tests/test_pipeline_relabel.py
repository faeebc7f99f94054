"""pipeline.runner: frames the labeller re-decides afterwards (``FrameObservation.relabelled``)
are exchanged while the writer still holds them (pending: observations; solved: joints)."""
from __future__ import annotations

import dataclasses
import types

import numpy as np

from solver.names import POINTS, SEGMENTS
from solver.observations import Observations
from solver.temporal import TemporalOptions, swap_permutation, temporal_pass

FPS = 30.0


def test_exchange_observation_sides_moves_one_pair_only():
    from pipeline.runner import exchange_observation_sides

    rng = np.random.default_rng(0)
    obs = Observations(("a", "b"), np.array([0]), rng.random((1, 2, 8, 2, 2)), rng.random((1, 2, 5, 2)),
                       rng.random((1, 2, 8)), rng.random((1, 2, 5)))
    legs = exchange_observation_sides(obs, 1)
    for s, name in enumerate(SEGMENTS):
        other = SEGMENTS.index(name.replace("left", "\0").replace("right", "left").replace("\0", "right")) \
            if "leg" in name else s
        assert np.array_equal(legs.segments_px[:, :, s], obs.segments_px[:, :, other])
        assert np.array_equal(legs.segment_confidence[:, :, s], obs.segment_confidence[:, :, other])
    assert np.array_equal(legs.points_px, obs.points_px[:, :, [POINTS.index(n) for n in
                                                              ("left_wrist", "right_wrist", "right_ankle", "left_ankle", "navel")]])
    back = exchange_observation_sides(exchange_observation_sides(obs, 0), 0)
    assert np.array_equal(back.segments_px, obs.segments_px) and np.array_equal(back.points_px, obs.points_px)


@dataclasses.dataclass(frozen=True)
class _Fo:
    observations: Observations
    relabelled: tuple = ()


def _run_marked(swaps=None):
    """A 40-frame walking body through a FrameWriter (temporal pass on, batches of 3) whose frames
    10-19 carry exchanged arm labels (the labeller's mistake, marked in the left wrist's point: -1)
    and frame 20 re-decides with 10 as the first wrong frame. (writer, its output, the temporal
    pass of the right joints)."""
    from data_tools.synthetic import DEFAULT_BODY, random_rig
    from pipeline.runner import FrameWriter
    from solver.pose import Poses
    from test_temporal import _FakeOut, _walking_body

    x, t = _walking_body(40, seed=3)
    rig = random_rig(np.random.default_rng(1), 3)
    session = types.SimpleNamespace(rig=rig, body=DEFAULT_BODY)
    arms = swap_permutation(np.array([[True, False]]))[0]

    def solve(obs, rig, body, *, options, prior):
        f = np.asarray(obs.frames)
        joints = x[f].copy()
        wrong = obs.points_px[:, 0, 0, 0] < 0          # the marker: labels exchanged
        joints[wrong] = joints[wrong][:, arms]
        return Poses(frames=f, joints_m=joints, reasons=np.full(joints.shape[:2], "", object),
                     posture=np.full(f.size, "upright", object))

    out = _FakeOut()
    w = FrameWriter(out, session, FPS, solve=solve, options=None, temporal=TemporalOptions(), swaps=swaps)
    for f in range(len(t)):
        obs = Observations.empty(rig.names, np.array([f]))
        pts = obs.points_px.copy()
        pts[0, 0, 0], pts[0, 0, 1] = (-1.0, 1.0) if 10 <= f < 20 else (1.0, -1.0)
        obs = dataclasses.replace(obs, points_px=pts)
        w.add(f, [], _Fo(obs, (("arm", 10),) if f == 20 else ()), label_s=0.0)
        if len(w.pending) >= 3:
            w.flush()
    w.finish()
    return w, out, temporal_pass(x, t)


def _assert_log_equals(out, full):
    for f, d in enumerate(out.poses):
        got = np.array([[np.nan] * 3 if v is None else [v["x"], v["y"], v["z"]] for v in d["joints"].values()])
        assert np.allclose(got, full.joints_m[f], equal_nan=True, atol=1e-9), f


def test_relabelled_frames_still_held_are_exchanged():
    """Frames 10-19 carry exchanged arm labels; frame 20 re-decides and reports 10 as the first
    wrong frame. With the temporal lag (13 frames) and batches of 3, every one of them is still
    pending or held: the log equals the temporal pass of the right joints, and /metrics names the
    frames redone."""
    w, out, full = _run_marked()
    assert [d["frame"] for d in out.poses] == list(range(40))
    _assert_log_equals(out, full)
    assert [f for f, m in enumerate(out.metrics) if m["labelling"]["relabelled"]] == list(range(10, 20))
    assert w.relabel_counts == {"arms": 10, "legs": 0}


def test_frames_already_written_are_left_as_they_are():
    """Without the temporal pass nothing is held after a flush: a late re-decision reaches the
    pending frames only (the look-back is the writer's latency, no more)."""
    from data_tools.synthetic import DEFAULT_BODY, random_rig
    from pipeline.runner import FrameWriter
    from solver.pose import Poses
    from test_temporal import _FakeOut, _walking_body

    x, t = _walking_body(12, seed=4)
    rig = random_rig(np.random.default_rng(2), 3)
    session = types.SimpleNamespace(rig=rig, body=DEFAULT_BODY)

    def solve(obs, rig, body, *, options, prior):
        f = np.asarray(obs.frames)
        return Poses(frames=f, joints_m=x[f], reasons=np.full((f.size, 15), "", object),
                     posture=np.full(f.size, "upright", object))

    out = _FakeOut()
    w = FrameWriter(out, session, FPS, solve=solve, options=None, temporal=None)
    for f in range(12):
        w.add(f, [], _Fo(Observations.empty(rig.names, np.array([f])), (("leg", 0),) if f == 9 else ()), label_s=0.0)
        if len(w.pending) >= 4:
            w.flush()
    w.finish()
    assert w.relabel_counts == {"arms": 0, "legs": 1}        # frame 8 only: 0-7 were written
    assert [f for f, m in enumerate(out.metrics) if m["labelling"]["relabelled"]] == [8]


def test_frames_the_swap_repair_already_exchanged_are_not_exchanged_again():
    """Session 6: frames 10-19 carry exchanged arm labels; the swap repair (solver.temporal.
    repair_swaps, run on each solved batch) finds them against frame 9 and exchanges them back;
    then frame 20 re-decides and reports 10 as the first wrong frame. The held frames the repair
    already exchanged are right: exchanging them again put the arms the wrong way round in the
    log (upright_8cam_40f_s9909 frames 26-31). The log equals the temporal pass of the right joints."""
    from solver.temporal import SwapOptions

    w, out, full = _run_marked(SwapOptions())
    repaired = [f for f, m in enumerate(out.metrics) if m.get("left_right_exchanged")]
    assert repaired and min(repaired) == 10               # the repair found the mistake
    _assert_log_equals(out, full)
