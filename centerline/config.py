"""The centre-line stage's options, with their defaults in this one place.

Lengths are given relative to the subject's body dimensions (body.toml) or to the image scale
(pixels per metre at the subject, from the camera), never as pixel constants fitted to a sequence.
"""
from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class CenterlineConfig:
    """Options of :func:`centerline.extract_view` and :class:`centerline.Labeller`.

    Attributes
    ----------
    subject_height_m : float or None
        Height of the plane the mask centroid is back-projected to, to find the subject's rough
        3D position (image up direction and scale). None: the body's leg length + waist height.
    hole_fraction : float
        Holes in the silhouette smaller than a square of this fraction of the shoulder width
        are filled (segmentation specks); larger ones (an arm touching the body) are kept.
    skeleton_max_px : int
        The skeleton is computed on the cropped mask downscaled so that its longer side is at
        most this many pixels (speed); lines are refined on the full-resolution mask.
    spur_fraction : float
        Skeleton branches ending in a tip and shorter than this fraction of the lower arm's image
        length are spurs and are pruned.
    sliver_fraction : float
        Parts of the silhouette no wider than about twice this fraction of the shoulder width (in
        the image, at the subject's scale) are opened away before the skeleton (round 6): thin
        streaks of a cast shadow or of segmentation noise along an edge, far thinner than any
        limb (a wrist is ~ 0.12 shoulder widths across, a hand seen edge-on ~ 0.07), would otherwise become skeleton tips
        (a second "leg" at the foot). 0: off, as before round 6.
    torso_core : float
        Skeleton pixels whose distance to the silhouette's edge exceeds this fraction of the
        largest one belong to the torso core (limbs are thinner).
    head_radius_fraction : float
        A tip branch is the head only if its thickest radius near the tip exceeds this fraction
        of the shoulder width (heads are ~0.2, hands and wrists ~0.12 or less).
    straight_fraction : float
        A limb path whose largest deviation from its chord is below this fraction of the chord
        is straight: it is split by the body's length ratio instead of at its bend.
    knee_reach_tolerance : float
        A leg's knee is searched only where both leg segments can reach: the path from the tip
        to the knee at least the tip-root distance minus the upper leg's length (body.toml,
        at the image scale) times this tolerance, and likewise from the knee to the root with
        the lower leg's (round 4; 0: anywhere in the path's middle 15-90 %, as before).
    straight_min_fraction : float
        A straight path counts as a whole straight limb only if its chord is at least this
        fraction of the limb's full length in the image; a shorter one shows the distal segment only.
    trim_radii : float
        Ends of a segment's centre line nearer than this many local radii to a joint are not
        used in its line fit (joints bulge).
    width_tolerance : float
        Cross-sections whose width differs from the segment's median width by more than this
        fraction are rejected (another body part touches or crosses the segment there).
    taper_tolerance : float
        Cross-sections whose width departs from the linear taper fitted to the segment's central
        sections by more than this fraction (plus a pixel) are rejected.
    min_coverage : float
        A segment line needs clean cross-sections over at least this fraction of its length.
    loop_fraction : float
        A segment whose skeleton pixels lie on a cycle of the skeleton (limbs touching) for more
        than this fraction is dropped: its path may have gone round the wrong way.
    min_sections : int
        A segment line needs at least this many accepted cross-sections.
    min_segment_fraction : float
        A segment whose image length is below this fraction of its body length times the image
        scale is too foreshortened for a reliable direction and is dropped.
    upper_arm_from_edge : bool
        Recover an upper arm lying against the torso from the silhouette's outer edge.
    upper_arm_taper : float
        The upper arm's radius growth per unit length (elbow -> shoulder), a human-anatomy
        prior (about 0.05) used to turn the outer edge into the centre line's direction.
    upper_arm_edge_radius : str
        How far the outer edge is moved inwards to the upper arm's centre line: ``"elbow"``
        (default, session 6) the arm's outer half width measured at the elbow end of the forearm's
        line (at least the forearm's median radius, at most 1.5 times it); ``"forearm"`` the
        forearm's median radius (earlier sessions: 2.5 px outwards on walk renders).
    upper_arm_edge_rms_px : float
        Pixels: the outer edge's span (0.7, 0.55, 0.4 of the upper arm) is used only if a line fits
        it to this rms, else the next shorter span is tried. 0.5 (session 6; 1.0 before): a straight
        edge digitised on the pixel grid scatters about 0.3 px; the spans between 0.5 and 1.0 px
        were edges bending into the shoulder's outline (upper arm lines 3.5 deg median, 12 deg p90
        off their axis on walk truth masks; 0.7 / 4.6 deg after).
    hidden_distal_cap : bool
        Where an arm's upper part is hidden (a straight, short path), end the forearm's line a joint
        trim before the farthest the elbow can be from the tip (the forearm and hand at full image
        length); ``False``: the whole visible path (before session 6). Legs are not capped (their
        path's tip is the sole or toe, a foot's height and length beyond the ankle).
    foot_fraction : float
        A bend of a leg's path within this fraction of the lower leg's image length from the tip
        is the ankle (the foot at a right angle to the shank), if sharper than ``foot_bend_deg``.
    foot_bend_deg : float
    foot_widening : float
        Without a foot bend, and without ``ankle_from_sole``, the ankle is where the silhouette
        becomes this much wider than the shank (the foot seen end-on).
    ankle_fraction : float
        The ankle joint lies this fraction of the lower leg above the sole (with
        ``ankle_from_sole``; before round 8 only without a visible foot bend, in from the tip).
        Anthropometry (Drillis & Contini 1966, Winter 2009): ankle height 0.039 H over a lower
        leg of 0.246 H, i.e. 0.16 barefoot; a shoe's sole (1-3 cm) adds 0.03-0.08. 0.18 (the
        value since round 1, not changed in round 8) lies between barefoot and a thin sole.
    ankle_from_sole : bool
        The ankle point of every leg is ``ankle_fraction`` of the lower leg above the sole, the
        point where the shank's axis, continued distally, leaves the silhouette (round 8). With
        a foot seen bent at the ankle, that is the heel's underside below the bend. False (off):
        round 7's rule, the ankle at the bend of the foot's and shank's skeleton (the foot's
        mid-height, below the joint), else at ``foot_widening``, else as above.
    leg_merge_fraction : float
        The two legs' paths meeting within this fraction of the upper leg's length below the
        torso core means the legs are apart up to the hips (a straight leg is then whole, not
        partly hidden).
    leg_drop_fraction : float
        Leg tips must lie at least this fraction of the leg length below the torso centre.
    tip_tolerance : float
        Expected error of a wrist / ankle point in 3D, as a fraction of the lower segment's
        length (the scale of the ray residuals in the labelling cost).
    track_tolerance : float
        How far (fraction of the lower segment's length) a tip may move between frames before
        its ray stops supporting the previous frame's grouping.
    max_views_exhaustive : int
        The labeller tries every per-view swap up to this many views with two candidates;
        beyond, it searches greedily.
    plane_outlier_deg : float
        After labelling, a view's segment whose back-projected plane misses the 3D axis fitted to
        the other views by more than this angle is dropped from the observations.
    point_outlier_fraction : float
        A wrist / ankle whose ray misses the triangulated point by more than this fraction of the
        lower segment's length is dropped.
    evidence_decay : float
        Per-frame decay of the accumulated anatomical evidence against the labels that
        continuity keeps.
    evidence_flip : float
        Accumulated contrary evidence (in units of one clear frame) that flips the labels.
    forward_by_consistency : bool
        The legs' forward cue passed on to the arms counts each leg's foot and knee bend by that
        leg's 3D fit consistency (1 / (1 + cost)), as its left / right vote does (round 4; False:
        round 3's unweighted sum).
    foot_needs_shank : bool
        A foot (ankle -> toe in 3D) is a forward cue only if the shank's axis is known and the
        angle between foot and shank lies between 37 and 143 degrees (|cos| < 0.8); round 4.
    continuity_2d_weight : float
        The continuity vote also compares, per view, the candidates' tip and bend pixels with
        that view's labelled ones of the last 3 frames; weight of that image vote against the
        3D vote's 1 (0 disables; round 4).
    flip_t : float
        Besides ``evidence_flip``, the labels flip when the recent anatomy votes' mean is this
        many standard errors against them (a sequential t test over the decayed votes, at least
        3 of them; 0 disables; round 4).
    weak_anatomy_weight : float or None
        Where continuity is unclear (|vote| <= 0.2), left / right follows the sign of
        ``continuity + weak_anatomy_weight * tanh(anatomy / 0.3)``: the anatomy vote overrides
        a continuity vote weaker than this (in log-odds: a continuity vote of 0.2 ~ 95 % right,
        a saturated anatomy vote ~ 75 %, as measured on the dev sessions; round 5). None:
        round 4's rule (anatomy decides when its vote exceeds 0.3).
    provisional_clear : float or None
        Labels at the start of a sequence (the first frame, or after continuity has nothing to
        compare) are provisional: the anatomy votes of all frames since, each mapped through
        the continuity links to the current labels, are summed (no decay), and whenever that
        sum exceeds this bound the labels follow its sign; they are established (and only the
        continuity / flip rules decide) once it reaches ``evidence_flip`` (round 7). The
        default is the bound a single frame's vote needs to count as clear (0.3); None
        disables (round 6's rule).
    withhold_weak_start : bool
        Round 8: where a limb pair's left / right rests on nothing (a chain's start, see
        ``provisional_clear``, with an anatomy vote no larger than that bound) the frame's
        observations of that pair are withheld (NaN + reason) instead of a coin's toss; the
        tracks go on. False: round 7 (labelled anyway).
    arm_reach_margin : float or None
        Round 8: a triangulated wrist farther from the navel guess than hypot(h1, shoulder half)
        + the arm's length + this many chest heights is out of reach (its points dropped).
        None: the looser bound of rounds 1-7 (1.25 (h1 + shoulder half + arm + hand) + 0.1 m).
    tip_consensus : bool
        Round 8 (arms): with three or more tip rays on a side, the tip is triangulated from the
        largest set of rays that meet in one point (hypotheses from pairs of confident tips; at
        least three rays and most of the side's tip confidence), and a candidate whose ray
        misses it by more than the whole arm's length is dropped entirely (another body part).
    head_like_arms : bool
        Round 8: arm candidates of two views whose tips meet in a head-like fit (tip above the
        shoulders on the trunk's axis, its "shoulder" hanging down to the navel:
        ``Labeller._head_like``) are the head: left out before the arms are assigned.
    shoulder_root_fraction : float
        Round 8 (upper arms): a straight arm path shorter than ``straight_min_fraction`` of the
        arm is still the whole arm (split by the length ratio, both segments fitted) when it
        enters the torso where a shoulder is: within this fraction of the upper arm's image
        length of the neck's height and of half the shoulder width beside it. Otherwise its upper
        arm is taken as hidden. 0: off (always hidden, as in round 7).
    short_straight_one_line : bool
        Round 8: where such an upper arm's part of the path is too short for its own (trimmed)
        line fit, one line through the whole straight path is cut at the length-ratio split
        (False: the upper arm is then dropped as too foreshortened).
    short_straight_confidence : float
        Round 8: the confidence of such an upper arm's segment is its line fit's times this (the
        line is the whole arm's, the elbow a length-ratio guess). 1: off (the fit's confidence).
    arm_hips_weight : float
        Session 5: the weight of the arms' anatomy vote from the hips' left direction (the legs'
        labels) against their own (forward from both kinds' bends and feet, which needs no
        labels), whose size is at most 1. On the 24 dev sessions of seeds 9505 / 9404 / 9222 the
        hips part's sign was right in 88 %, the own part's in 91 % of the frames: they count
        alike (1). Until session 5 it was 2, so a legs' mistake turned the arms with it.
    weak_link : float or None
        Session 5: a continuity vote this weak (|vote| <= 0.2; right in 63-91 % of such frames)
        makes the labels provisional again, as at a chain's start, carrying what the frames
        before said up to ``provisional_clear`` (one clear vote): contrary frames after it then
        re-decide within a frame or two. None: round 7's rule (chains start only where there is
        no link at all).
    single_root_navel : bool
        Session 5: with one side's root only (the other limb hidden: no fit), the anatomy vote
        compares that root with the triangulated navel guess along the body's left, instead of
        giving none (a root's side of the navel was right in 88-93 % of the dev fits).
    relabel_link : float
        Session 5: a provisional re-decision reports the frames since the chain's start as
        mislabelled too (:attr:`FrameObservation.relabelled`), but not past a link weaker than
        this (|vote| <= 0.4: arms right in 91 % at 0.2-0.4, 99 % above): such a link may itself
        have been the mistake.
    relabel_map : {"redecided", "off"}
        Session 5 (H5): which earlier frames a re-decision (provisional or established) redoes:
        "redecided", those from the most likely start of the mistake over the last
        ``relabel_window`` frames (each frame's anatomy and continuity link as log-odds; see
        ``Labeller._relabel_map``); "off": session 5 H2's rule (provisional re-decisions only,
        back to the chain's start or the last link under ``relabel_link``).
    relabel_window : int
        Frames looked back (H5): the runner holds the solver's batch plus the temporal lag
        (13 frames at 30 fps); frames it no longer holds are not redone anyway.
    relabel_logodds : (float, float)
        H5: the log-odds that a frame's labels are right given its anatomy vote *a*,
        ``w_a tanh(|a| / 0.3)``, and its continuity link *c*, ``min(w_c |c|, 6)`` (w_a, w_c). Fitted
        to the reliabilities measured on the 24 dev sessions (seeds 9505 / 9404 / 9222): anatomy
        |a| < 0.05 / 0.05-0.1 / 0.1-0.2 / 0.2-0.3 / 0.3-0.5 / > 0.5 right in 63-71 / 70-81 / 85-87 /
        93-96 / 92-93 / 97-98 % (log-odds 0.5-0.9, 0.8-1.5, 1.7-1.8, 2.5-3.0, 2.4, 3.6-4.0); arms'
        continuity 0.05-0.2 / 0.2-0.3 / 0.3-0.4 / 0.4-0.6 / > 0.6 in 80-86 / 88 / 94 / 97 / 100 %
        (1.2-1.5, 1.9, 2.4, 3.4, 5.7), the legs' a little more.
    facing_decay : float or None
        Session 6: the legs' anatomy vote takes the body's forward direction from the legs'
        feet and knee bends of the recent frames, summed with this per-frame decay (a body turns
        a few degrees per frame; the feet and bends of one frame point the wrong way in ~12 % of
        the frames of 4-camera walks, a decayed sum in ~3 %). The cue needs no labels (both
        legs' cues are added), so a labelling mistake does not feed back into it. The sum gives
        the vote its direction only; its size still comes from this frame's own feet and bends
        (a frame without them votes nothing: the carried cue would otherwise vote again in every
        following frame, a run of correlated votes). None: this frame's cues only (before session 6).
    leg_sep_from_ankles : bool
        Session 6: the legs' left / right is read from the two triangulated ankles' order along
        the body's left (the left foot stands left of the right one) instead of the hips
        extrapolated from them along the fitted axes (a few degrees of axis error move a hip
        by centimetres of its ~0.1 m offset): with the true forward, the ankles' order was right
        in 97 % of the frames of the 12 swap-prone dev sessions, the hips' in 88 %. The hips
        (or one hip against the navel) still vote where an ankle is missing.
    """

    subject_height_m: float | None = None
    hole_fraction: float = 0.1
    skeleton_max_px: int = 220
    spur_fraction: float = 0.35
    torso_core: float = 0.55
    head_radius_fraction: float = 0.15
    straight_fraction: float = 0.035
    knee_reach_tolerance: float = 1.15
    straight_min_fraction: float = 0.75
    trim_radii: float = 1.6
    width_tolerance: float = 0.35
    taper_tolerance: float = 0.12
    min_coverage: float = 0.5
    loop_fraction: float = 0.3
    min_sections: int = 4
    min_segment_fraction: float = 0.3
    upper_arm_from_edge: bool = True
    upper_arm_taper: float = 0.05
    upper_arm_edge_radius: str = "elbow"
    upper_arm_edge_rms_px: float = 0.5
    hidden_distal_cap: bool = True
    foot_fraction: float = 0.6
    foot_bend_deg: float = 40.0
    foot_widening: float = 1.3
    ankle_fraction: float = 0.18
    ankle_from_sole: bool = True
    leg_merge_fraction: float = 0.35
    leg_drop_fraction: float = 0.4
    tip_tolerance: float = 0.25
    track_tolerance: float = 0.4
    max_views_exhaustive: int = 8
    plane_outlier_deg: float = 6.0
    point_outlier_fraction: float = 0.25
    evidence_decay: float = 0.85
    evidence_flip: float = 2.0
    forward_by_consistency: bool = True
    foot_needs_shank: bool = True
    continuity_2d_weight: float = 3.0
    flip_t: float = 3.0
    weak_anatomy_weight: float | None = 1.0 / 15.0
    sliver_fraction: float = 0.03
    provisional_clear: float | None = 0.3
    withhold_weak_start: bool = True
    arm_reach_margin: float | None = 1.0
    tip_consensus: bool = True
    head_like_arms: bool = True
    shoulder_root_fraction: float = 0.5
    short_straight_confidence: float = 0.6
    short_straight_one_line: bool = True
    arm_hips_weight: float = 1.0
    weak_link: float | None = 0.2
    single_root_navel: bool = True
    relabel_link: float = 0.4
    relabel_map: str = "redecided"
    relabel_window: int = 15
    relabel_logodds: tuple[float, float] = (4.0, 8.0)
    facing_decay: float | None = 0.85
    leg_sep_from_ankles: bool = True


__all__ = ["CenterlineConfig"]
