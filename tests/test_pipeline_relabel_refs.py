"""The swap repair's references after a labeller re-decision (pipeline.runner.FrameWriter.relabel)."""
from __future__ import annotations

import dataclasses

import numpy as np

from solver.names import JOINT_INDEX
from solver.temporal import SwapState

LW, RW = JOINT_INDEX["left_wrist"], JOINT_INDEX["right_wrist"]


@dataclasses.dataclass(frozen=True)
class _Poses:
    joints_m: np.ndarray
    reasons: np.ndarray


def _writer(held_frames, repaired, state):
    from pipeline.runner import FrameWriter

    w = FrameWriter.__new__(FrameWriter)
    w.pending, w._raw_frames, w._raw_joints = [], [], []
    w.held = [(f, [], None, _Poses(np.zeros((1, 15, 3)), np.full((1, 15), "", object)), 0, {}, {}) for f in held_frames]
    w._frame_swaps = {f: ["arms"] for f in repaired}
    w._frame_relabelled, w.relabel_counts = {}, {"arms": 0, "legs": 0}
    w._swap_state, w._dt, w._sil_previous = state, 1.0 / 30.0, None
    return w


def test_a_reference_from_a_repaired_frame_is_not_given_to_the_partner():
    # Frame 29 (held, not repaired) last saw the right wrist; frame 31 (repaired) the left one.
    # The labeller re-decides the arms from frame 29: frame 29's right wrist becomes the left
    # wrist's latest value... but frame 31's (later, left as it is) is the left wrist's. The right
    # wrist has no value in the new labels: frame 29's went to the left, and the repaired left
    # value of frame 31 is not the right wrist's (the old rule gave it to it, and the repair then
    # saw every later frame as swapped).
    ref = np.zeros((15, 3))
    ref_t = np.full(15, 10 / 30.0)
    ref[LW], ref_t[LW] = (1.06, 0.0, 0.96), 31 / 30.0
    ref[RW], ref_t[RW] = (1.59, -0.29, 1.06), 29 / 30.0
    w = _writer([29, 30, 31], [31], SwapState(ref.copy(), ref_t.copy()))
    w.relabel("arm", 29)
    st = w._swap_state
    np.testing.assert_allclose(st.ref_m[LW], ref[LW])
    assert st.ref_t[LW] == ref_t[LW]
    assert not np.isfinite(st.ref_m[RW]).any() and st.ref_t[RW] == -np.inf
    # Joints whose references are older than the re-decision keep them.
    np.testing.assert_allclose(st.ref_m[JOINT_INDEX["left_ankle"]], ref[JOINT_INDEX["left_ankle"]])


def test_references_of_exchanged_frames_trade_sides():
    ref = np.zeros((15, 3))
    ref_t = np.full(15, 10 / 30.0)
    ref[LW], ref_t[LW] = (1.0, 0.0, 1.0), 30 / 30.0
    ref[RW], ref_t[RW] = (2.0, 0.0, 1.0), 29 / 30.0
    w = _writer([29, 30], [], SwapState(ref.copy(), ref_t.copy()))
    w.relabel("arm", 29)
    st = w._swap_state
    np.testing.assert_allclose(st.ref_m[LW], ref[RW])
    np.testing.assert_allclose(st.ref_m[RW], ref[LW])
    assert st.ref_t[LW] == ref_t[RW] and st.ref_t[RW] == ref_t[LW]
