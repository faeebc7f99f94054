"""centerline.Labeller, session 6: the legs' left / right from the recent frames' forward
(``facing_decay``) and from the ankles' order (``leg_sep_from_ankles``)."""
from __future__ import annotations

import numpy as np

from centerline import CenterlineConfig, Labeller
from centerline.label import _Limb3D
from data_tools.synthetic import DEFAULT_BODY, random_rig

BODY = DEFAULT_BODY
Z3 = np.zeros(3)
UP = np.array([0.0, 0.0, 1.0])
# The body faces +y; its left is then forward x up = +x (Labeller._anatomy_parts' convention).
FORWARD = np.array([0.0, 1.0, 0.0])


def _leg(ankle_x, hip_x, bend, foot, cost=-2.0):
    """A leg fit: ankle at (ankle_x, 0, 0.08), hip at (hip_x, 0, 0.9), the given knee bend and foot."""
    tip = np.array([ankle_x, 0.0, 0.08])
    root = np.array([hip_x, 0.0, 0.9])
    axes = np.stack([UP, UP])
    return _Limb3D(tip, axes, root, np.asarray(bend, float), cost, np.asarray(foot, float))


def _labeller(config):
    return Labeller(random_rig(np.random.default_rng(7), 4), BODY, config=config)


def _vote(lab, frame, fits, continuous=True):
    """The legs' anatomy vote (own + hips) at *frame*, with the labeller's forward bookkeeping
    done as :meth:`Labeller.label` does it before the decision."""
    lab._frame = frame
    cues = {}
    if lab.config.facing_decay is not None:
        cues["facing"] = lab._update_facing(fits, continuous)
    return sum(lab._anatomy_parts("leg", fits, cues))


def _walk(n_good, backwards):
    """Frames of a walk, left leg (+x) as fit 0: feet and knee bends point forward (+y) in
    *n_good* frames, then one frame where both read backwards (a stance leg nearly straight,
    its slight bend taken the wrong way; the feet merged with the other leg), as in
    walk_4cam_40f_s9111 frames 8-9."""
    good = [_leg(0.12, 0.1, 0.3 * FORWARD, 0.2 * FORWARD), _leg(-0.12, -0.1, 0.1 * FORWARD, Z3)]
    bad = [_leg(0.12, 0.1, -0.5 * FORWARD, -0.2 * FORWARD), _leg(-0.12, -0.1, -0.4 * FORWARD, Z3)]
    return [good] * n_good + ([bad] if backwards else [])


def test_one_frame_read_backwards_does_not_turn_the_legs_vote():
    """The body's forward is continuous in time and needs no labels (both legs' feet and bends
    add up): the decayed sum of the recent frames' cues outvotes one frame whose cues all point
    backwards. With this frame's cues only (facing_decay=None, before session 6), that frame
    votes clearly for the wrong labels; in walk_4cam_40f_s9111 two such frames re-decided the
    legs the wrong way for 33 of 40 frames."""
    for cfg, expect_right in ((CenterlineConfig(), True), (CenterlineConfig(facing_decay=None), False)):
        lab = _labeller(cfg)
        votes = [_vote(lab, f, fits) for f, fits in enumerate(_walk(6, backwards=True))]
        assert all(v > 0.3 for v in votes[:6])                       # the good frames: fit 0 is the left leg
        if expect_right:
            assert votes[6] > 0.3
        else:
            assert votes[6] < -0.3


def test_the_forward_sum_restarts_without_a_recent_frame():
    """Without continuity (a cut, the start) the earlier frames' forward is not carried: the
    backwards frame then votes by itself, as it must (nothing says the body did not turn)."""
    lab = _labeller(CenterlineConfig())
    frames = _walk(6, backwards=True)
    for f, fits in enumerate(frames[:6]):
        _vote(lab, f, fits)
    assert _vote(lab, 6, frames[6], continuous=False) < -0.3
    lab2 = _labeller(CenterlineConfig())
    for f, fits in enumerate(frames[:6]):
        _vote(lab2, f, fits)
    assert _vote(lab2, 20, frames[6]) < -0.3                          # 14 frames later: no recent sum


def test_the_ankles_order_outvotes_hips_extrapolated_across():
    """Hips extrapolated from the ankles along slightly wrong axes can cross (a few degrees of
    axis error over a 0.85 m leg move a hip by more than its 0.1 m offset); the ankles' own
    order is the better cue (97 % vs 88 % right with the true forward on the swap-prone dev
    sessions). Fit 0 (ankle at +x, the left) with hips crossed: the old rule votes it right."""
    fits = [_leg(0.13, -0.05, 0.3 * FORWARD, 0.2 * FORWARD), _leg(-0.13, 0.05, 0.3 * FORWARD, Z3)]
    new = _labeller(CenterlineConfig())
    old = _labeller(CenterlineConfig(leg_sep_from_ankles=False, facing_decay=None))
    assert _vote(new, 0, fits) > 0.3
    assert _vote(old, 0, fits) < -0.3
    # One ankle missing: the hips (or one hip against the navel) still vote, as before.
    one = [_leg(np.nan, 0.1, 0.3 * FORWARD, Z3), _leg(-0.13, -0.1, 0.3 * FORWARD, Z3)]
    one[0] = _Limb3D(np.full(3, np.nan), one[0].axes, one[0].root, one[0].bend, -2.0, Z3)
    assert _vote(_labeller(CenterlineConfig()), 0, one) > 0.3


def test_a_frame_without_its_own_forward_cues_adds_no_vote():
    """The carried forward gives a frame's vote its direction, not its weight: a frame whose legs
    show no foot and no bend votes nothing, as before. Otherwise the same old cue would vote again
    in every following frame, and such a run of correlated weak votes re-decided straight legs in
    tpose_4cam_40f_s9222 (frames 3-8: 0 -> 6 swapped frames in a first version)."""
    lab = _labeller(CenterlineConfig())
    for f, fits in enumerate(_walk(6, backwards=False)):
        assert _vote(lab, f, fits) > 0.3
    bare = [_leg(0.12, 0.1, Z3, Z3), _leg(-0.12, -0.1, Z3, Z3)]
    assert _vote(lab, 6, bare) == 0.0
    assert lab._facing is not None and lab._facing[1][1] > 1.0      # the forward is still carried
    weak = [_leg(0.12, 0.1, 0.15 * FORWARD, Z3), _leg(-0.12, -0.1, Z3, Z3)]
    assert 0.0 < _vote(lab, 7, weak) <= 0.15 + 1e-9                  # a faint cue: a faint vote
