"""solver.temporal.repair_swaps on frames with only the arms determined (session 6, round 2)."""
from __future__ import annotations

import numpy as np

from solver.temporal import repair_swaps
from test_temporal import _swap, _walking_body


def test_a_swapped_frame_with_only_the_arms_determined_is_found():
    truth, t = _walking_body(noise_m=0.005, seed=7)
    raw = _swap(truth, slice(30, 32), 0)
    raw[30:32, 6:] = np.nan  # nothing but the arms solved in the swapped frames
    sw, _ = repair_swaps(raw, t)
    assert np.array_equal(np.nonzero(sw[:, 0])[0], np.arange(30, 32))


def test_arms_only_frames_that_do_not_continue_the_sequence_are_not_judged():
    truth, t = _walking_body(noise_m=0.005, seed=7)
    other, _ = _walking_body(noise_m=0.005, seed=8)
    raw = truth.copy()
    # Frames 30-31: another body's arms, a metre away, labelled the wrong way round; nothing
    # else determined. Neither assignment continues the sequence: left as they are.
    raw[30:32] = np.nan
    raw[30:32, :6] = _swap(other, slice(None), 0)[30:32, :6] + np.array([0.0, 1.0, 0.0])
    sw, _ = repair_swaps(raw, t)
    assert not sw.any()
