"""centerline.Labeller, session 5: weak links, the arms' hips cue, one root against the navel,
and the frames a provisional re-decision reports back (``FrameObservation.relabelled``)."""
from __future__ import annotations

import numpy as np

from centerline import CenterlineConfig, Labeller
from centerline.label import _Limb3D
from data_tools.synthetic import DEFAULT_BODY, random_rig

BODY = DEFAULT_BODY
Z3, NAN3 = np.zeros(3), np.full(3, np.nan)


def _blank_fits():
    return [_Limb3D(NAN3, np.full((2, 3), np.nan), NAN3, Z3, -1.0, Z3) for _ in range(2)]


def _play(config, plan):
    """Run *plan* [(continuity or None, anatomy)] through a labeller's left / right decision
    (blank fits); returns the labeller and, per frame, (swapped, why, the frames reported)."""
    lab = Labeller(random_rig(np.random.default_rng(5), 4), BODY, config=config)
    fits = _blank_fits()
    out = []
    for f, (cont, anat) in enumerate(plan):
        lab._frame = f
        lab._relabel.clear()
        lab._continuity = lambda kind, fits, c=cont: c
        lab._anatomy_parts = lambda kind, fits, cues, a=anat: (a, 0.0)
        swapped, why = lab._global_swap("leg", fits, {}, cont is not None)
        out.append((swapped, why, dict(lab._relabel)))
    return lab, out


def _weak_link_run(config):
    """Established labels (three frames of +0.8 with clear continuity), then a weak link (-0.05,
    no anatomy) that exchanges them by mistake, then clear continuity (+0.9) with every frame's
    anatomy (-0.4) saying so. Returns (frame of the re-decision or None, the frames it reported)."""
    plan = [(None, 0.8), (0.9, 0.8), (0.9, 0.8), (-0.05, 0.0)] + [(0.9, -0.4)] * 12
    _, out = _play(config, plan)
    assert out[3][0] is True                          # the weak link's mistake
    f = next((f for f, (swapped, _, _) in enumerate(out) if f > 3 and swapped), None)
    if f is None:
        return None, None
    assert out[f][1].startswith("left/right re-decided")
    return f, out[f][2]


def test_a_weak_link_makes_established_labels_provisional_again():
    """After a weak link (continuity right in only 63-91 % of such frames) the labels are
    provisional again, carrying at most one clear vote from before: two contrary frames re-decide
    them. Without the rule the established labels wait for the decayed evidence / t test (four
    frames); the frames since the link are reported for the caller to exchange too."""
    new, redone = _weak_link_run(CenterlineConfig(weak_link=0.2))
    old, _ = _weak_link_run(CenterlineConfig(weak_link=None))
    assert new == 5
    assert old is not None and old >= 7
    assert redone == {"leg": 3}                       # frames 3 and 4 carried the mistake


def test_a_link_under_relabel_link_bounds_the_frames_redone():
    """Frames are redone back to the chain's start only across links clearer than
    ``relabel_link`` (right in 99-100 % of the dev frames); a link of 0.3 inside the chain may be
    the mistake itself, so the frames before it are left alone."""
    _, out = _play(CenterlineConfig(weak_link=0.2, relabel_map="off"),
                   [(None, 0.1), (0.9, 0.0), (0.3, 0.0), (0.9, -0.5)])
    swapped, why, redone = out[-1]
    assert swapped is True and why.startswith("left/right re-decided")
    assert redone == {"leg": 2}                 # not 0: the 0.3 link at frame 2 is the bound


def test_a_redecision_redoes_back_to_the_likeliest_mistake():
    """H5: the frames a re-decision redoes start where the evidence says the mistake began. Here
    a 0.05 link at frame 2 (right in ~65 % of such frames) is followed by a 0.3 link at frame 3
    (right in 91-100 %); the anatomy of frames 2-5 contradicts the labels. H2's rule stops at the
    0.3 link (under ``relabel_link``); the likeliest start is the weaker link before it."""
    plan = [(None, 0.5), (0.9, 0.5), (0.05, -0.2), (0.3, -0.2), (0.9, -0.2), (0.9, -0.2), (0.9, -0.3),
            (0.9, -0.3)]
    _, old = _play(CenterlineConfig(relabel_map="off"), plan)
    _, new = _play(CenterlineConfig(), plan)
    f_old = next(f for f, (_, why, _) in enumerate(old) if why.startswith("left/right re-decided"))
    f_new = next(f for f, (_, why, _) in enumerate(new) if why.startswith("left/right re-decided"))
    assert f_old == f_new
    assert old[f_old][2] == {"leg": 3}
    assert new[f_new][2] == {"leg": 2}


def test_an_established_redecision_redoes_frames_too():
    """H5: re-decisions of established labels (the decayed evidence / t test) report frames too;
    H2's rule reported only provisional ones."""
    plan = [(None, 0.9)] + [(0.9, 0.9)] * 3 + [(0.1, 0.0)] + [(0.9, -0.6)] * 8
    cfg = dict(weak_link=None)
    _, old = _play(CenterlineConfig(relabel_map="off", **cfg), plan)
    _, new = _play(CenterlineConfig(**cfg), plan)
    f = next(f for f, (_, why, _) in enumerate(new) if why.startswith("left/right re-decided"))
    assert new[f][1] == old[f][1] == "left/right re-decided: anatomy contradicted continuity"
    assert old[f][2] == {}
    assert new[f][2] == {"leg": 4}                    # the 0.1 link at frame 4 was the mistake


def _arm_fits(x0, x1, bend):
    up = np.array([0.0, 0.0, 1.0])
    axes = np.stack([up, up])

    def arm(x):
        if x is None:
            return _Limb3D(NAN3, np.full((2, 3), np.nan), NAN3, Z3, 0.0, Z3)
        return _Limb3D(np.array([x, 0.0, 0.9]), axes, np.array([x, 0.0, 1.45]), bend, -2.0, Z3)

    return [arm(x0), arm(x1)]


def test_the_arms_own_cue_is_not_outvoted_by_mislabelled_hips():
    """The arms' cues from the hips (only as right as the legs' labels: 88 % of the dev frames)
    and from their own forward (91 %) count alike: with clear elbows saying fit 0 is the left arm
    and the (mislabelled) hips saying the opposite, round 3's double weight for the hips
    decided for them (a legs' mistake turned the arms, mixed_6cam_40f_s9222 frames 9-21); now
    neither decides and continuity does."""
    # Elbows bent towards -y: the body faces +y, its left is +x, fit 0 (at +x) is the left arm.
    fits = _arm_fits(0.2, -0.2, np.array([0.0, -1.2, 0.0]))
    wrong_hips = {"left": np.array([-1.0, 0.0, 0.0])}
    old = Labeller(random_rig(np.random.default_rng(5), 4), BODY, config=CenterlineConfig(arm_hips_weight=2.0))
    new = Labeller(random_rig(np.random.default_rng(5), 4), BODY)
    own_old, hips_old = old._anatomy_parts("arm", fits, wrong_hips)
    own_new, hips_new = new._anatomy_parts("arm", fits, wrong_hips)
    assert own_old > 0 and own_new > 0
    assert own_old + hips_old < -0.3                  # the hips decided, wrongly
    assert abs(own_new + hips_new) < 0.05             # a tie: anatomy has no say
    right_hips = {"left": np.array([1.0, 0.0, 0.0])}
    assert sum(new._anatomy_parts("arm", fits, right_hips)) > 0.9   # agreeing cues still add up


def test_one_seen_arm_votes_by_its_root_against_the_navel():
    """With one arm seen (the other against the trunk: no fit), its shoulder's side of the navel
    along the body's left says which arm it is; before, one root gave no vote at all."""
    fits = _arm_fits(0.2, None, np.array([0.0, -1.2, 0.0]))           # faces +y, left = +x
    navel = {"navel": np.array([0.0, 0.0, 1.0])}
    lab = Labeller(random_rig(np.random.default_rng(6), 4), BODY)
    assert sum(lab._anatomy_parts("arm", fits, navel)) > 0.5          # fit 0 is the left arm
    assert sum(lab._anatomy_parts("arm", fits[::-1], navel)) < -0.5   # the same arm as fit 1
    mirrored = {"navel": np.array([0.4, 0.0, 1.0])}                   # the arm right of the navel
    assert sum(lab._anatomy_parts("arm", fits, mirrored)) < -0.5
    off = Labeller(random_rig(np.random.default_rng(6), 4), BODY, config=CenterlineConfig(single_root_navel=False))
    assert off._anatomy_parts("arm", fits, navel) == (0.0, 0.0)
    assert lab._anatomy_parts("arm", fits, {}) == (0.0, 0.0)          # no navel guess: no vote
