"""All of segmentation's settings, with their defaults, in one frozen dataclass.

Every threshold is either in units of the noise level measured on the image itself (``*_k``), or a
fraction of the image or of the person's size (``*_frac``), or a physical ratio (shadow darkening):
none is a grey-level constant tuned to one sequence. The only absolute grey-level figure is the
noise floor ``min_noise_sigma`` (quantisation and codec noise that even a perfect sensor has).
"""
from __future__ import annotations

from dataclasses import dataclass, fields


@dataclass(frozen=True)
class SegmentationConfig:
    """Settings of the background models, the shadow test, the clean-up and the quality checks.

    Attributes
    ----------
    noise_k : float
        A pixel differs from the background when its chromatic or its brightness distortion
        exceeds ``noise_k`` times the noise level (sigma, grey levels per channel), sigma being
        estimated on every frame as the median absolute deviation of the image - plate difference
        over background pixels.
    min_noise_sigma : float
        Floor of the estimated sigma, grey levels: 8-bit quantisation and video codecs leave at
        least this much even on a noise-free (rendered) image.
    edge_noise : bool
        Model the extra difference near the plate's edges (codec, lens blur, sub-pixel camera
        motion) as noise growing with the plate's gradient, fitted on the frames' background
        (every 10 frames), for the sparse grid: without it, every door frame and tile joint of a
        compressed video lights up and the region of interest grows to the whole image.
    edge_noise_dense : bool
        Use that noise model in the dense pass as well. Off by default: on the rendered sessions
        it cost as many pixels at low-contrast silhouette edges as it saved at textured
        background edges (which the opening and the region tests mostly remove anyway).
    grid_samples : int
        About this many pixels, on a regular sparse grid over the whole image, estimate the
        exposure gain and the noise and locate the person (region of interest) on each frame.
    gain_compensation : bool
        Estimate a global per-channel gain (exposure / white-balance flicker) on confident
        background pixels of each frame and apply it to the plate before differencing.
    gain_limits : (float, float)
        The gain is clamped to this range; a gain at a limit lowers the frame's quality.
    shadow : bool
        Classify darkened background of unchanged chromaticity (and unchanged texture) as
        background (plate and median models); for mog2 / knn, OpenCV's ``detectShadows``.
    shadow_ratio : (float, float)
        Brightness ratio (image / plate along the plate colour) a shadow may have: down to
        ambient / (ambient + direct) light, about 0.25-0.5 indoors under one strong lamp.
    shadow_chroma_tol : float
        Chromaticity change a shadow may have, relative to its brightness (coloured ambient
        light makes shadows slightly bluer), on top of the noise allowance.
    shadow_chroma_local : bool
        Also test the chromaticity on the local mean over the candidates of a 5 x 5 window
        (round 4): a dark garment's colour change is within the per-pixel noise but the same on
        every pixel, so it shows in the mean (see :func:`segmentation.difference._local_chroma`).
    shadow_texture_slope : float
        Through a shadow the plate's texture stays visible: over a window, the regression slope
        of the image on the plate must reach this fraction of the brightness ratio (see
        :func:`segmentation.difference.classify`); a uniform garment of a shadow's colour shows
        no slope.
    shadow_texture_min_rho : float
        Where the plate's texture allows an image-plate correlation below this (a flat wall),
        the texture cannot tell a shadow from a garment and the colour test decides alone.
    shadow_texture_regions : bool
        Decide the texture test once per connected region of shadow candidates, pooling its
        pixels' evidence (else per pixel).
    shadow_max_enclosure : float
        A region of shadow candidates on untextured background (where the texture test cannot
        tell) whose border is foreground for at least this share is part of the object, not a
        shadow (a cast shadow lies on the background); 1 disables.
    shadow_isolated_windows : float
        Round 7: a region of shadow candidates that the texture test could judge but whose
        slope is within a factor ``1 / shadow_texture_slope`` of alpha on less than 70 % of its
        informative pixels, that is not an anchor (``shadow_anchor_windows``) and is not linked
        to one by a chain of regions with gaps below this many texture windows, is not shadow
        (a hand or a face of the floor's colour, darker than it, whose shading follows a plank's
        edge: see :func:`segmentation.difference._isolated_regions`); 0 disables.
    shadow_anchor_windows : float
        Area, in texture windows (window side squared), from which a region of shadow
        candidates is an extended cast shadow that its nearby pieces belong to (the largest
        region always is one).
    speckle_fg_share : float
        Round 8: isolated shadow pixels (8-connected pieces outside the 3 x 3-opened bulk of
        the shadow, which the texture test does not judge) whose neighbours are foreground for
        at least this share are foreground (a dark hand of the floor's chromaticity, perforated
        by pixels that pass the shadow's colour test one by one: see
        :func:`segmentation.difference._fill_speckles`); 1 disables (the default: with 0.75
        the masks are better, but end to end the walk sessions got worse through the
        labeller, see docs/segmentation.md round 8) ...
    speckle_link_px : int
        ... unless they are linked to an extended shadow region (an anchor, see
        ``shadow_anchor_windows``) by a chain of shadow pixels with gaps of at most twice this
        many pixels (the interleaved contact shadow along a foot); 0: not checked.
    speckle_shadow_windows : float
        ... or lie within this many texture windows of an anchor's bulk; 0 (default): not
        checked (on the renders it changed nothing that the link test had not, and cost
        0.3-1 ms per view).
    speckle_no_loops : bool
        ... or would close a loop of the foreground (add a hole of 9 px or more: the gap
        between a hand and a thigh, see :func:`segmentation.difference._without_new_loops`).
        Off by default: it changed no pixel on the renders and cost about 1.5 ms per view.
    speckle_texture : bool
        Session 5: shadow candidates outside the 3 x 3-opened bulk of the candidates (isolated
        pixels and lines, which the texture test used to leave shadow whatever it said) take the
        texture verdict of their own window where it can judge (informative plate texture and at
        least a window side's worth of candidate pixels in the window; see
        :func:`segmentation.difference._texture_votes`). A bare shin of the floor's colour is
        perforated by such pixels and shows none of the floor's texture; the clean-up's opening
        then shattered it and dropped the foot below it. Measured in docs/segmentation.md
        "Session 5". False: as in rounds 1-8.
    texture_window_frac : float
        Side of the texture window, fraction of the image diagonal (odd, at least 5 pixels).
    open_frac, close_frac : float
        Morphological opening (removes noise specks) and closing (bridges one-pixel cracks)
        kernel diameters, fractions of the person's height in pixels (bounding box of the
        first, coarse detection of the frame); a fraction of 0 closes nothing. Closing is off
        by default (round 6; rounds 1-5: 0.01, 3-5 px on the renders): it also filled every
        gap between body parts narrower than its kernel (the armpit of an arm hanging close to
        the torso, the gap between the legs), so the arm merged with the torso and the legs
        closed a loop in the skeleton. Cracks where the person matches the plate are left to
        the hole rule (``hole_changed_share``) and the boundary pass.
    shadow_crack_px : int
        Session 5: before the opening, the isolated shadow pixels (outside the shadow's bulk and
        farther than this from it) that a closing of this side (pixels) of the raw foreground
        would add join it: pin holes and cracks through a bare limb of the floor's colour (see
        :func:`segmentation.cleanup._shadow_cracks_closed`). 5: a pin hole or crack is a pixel or
        two wide whatever the person's size (a matter of per-pixel colour noise, like
        ``boundary_ring_px``). 0 or 1: off. Without the distance to the shadow's bulk the
        development seeds' feet grew into their shadows (docs/segmentation.md "Session 5").
    component_min_frac : float
        Besides the largest component, keep components of at least this fraction of its area
        (round 4: 0.01, about half of a hand's area; round 1-3's 0.002 kept specks of ~50 px,
        shadow and codec pieces, in 40 % of the rendered frames); pieces this small that the
        boundary pass splits off are dropped too ...
    component_gap_frac : float
        ... whose bounding box lies within this fraction of the largest one's height from it
        (a hand or forearm separated from the body by a thin gap).
    component_max_shadow_border : float
        ... unless this share (or more) of the ring around it is shadow: then it is a piece of
        the shadow that the colour and texture tests got wrong; 1 disables.
    component_shadow_bulk : bool
        Round 7: that ring share counts the bulk of the shadow only (opened by 3 x 3), not the
        lines of mixed pixels, one or two pixels wide, that the shadow test finds along the
        edges of a bare leg or arm of the floor's colour.
    component_edge_noise : bool
        ... nor if the edge-noise model (``edge_noise``) explains most of its pixels (a codec's
        smear at a bookshelf's edges).
    hole_max_frac : float
        Fill holes up to this fraction of the silhouette's area; larger holes are real (an arm
        akimbo encloses background) and are kept.
    hole_changed_share : float
        ... and only if at least this share of the hole's pixels differ from the plate (taken
        for shadow, or removed by the opening), or if it is a speck the size of the opening: a
        hole that shows the plate is a real gap (under a raised arm); 0 fills every small hole.
    boundary_ring_px : int
        Width of the boundary ring whose pixels must be at least half person to stay (see
        :func:`segmentation.cleanup.refine_boundary`); 0 disables. In pixels, not a fraction:
        it is the reach of the optics' and the codec's blur, which does not scale with the person.
    boundary_contrast_k : float
        The half-person test only applies where person and background differ by more than this
        many noise sigmas.
    boundary_window_px : int
        Window (pixels) over which the person's local colour is averaged for that test.
    boundary_share : float
        Share of person a boundary pixel needs to stay (or, with ``boundary_grow``, to join).
    boundary_opposite_share : float
        Round 7: a ring pixel is dropped only if it is a mix of the local person colour ``F``
        and the plate ``B``, which lies between them; a pixel whose difference from the plate
        points away from ``F``, by more than this share of ``|F - B|`` (beyond a codec's ringing)
        and by more than ``noise_k`` sigma, stays (a dark hand's rim next to a white sleeve,
        whose colour the window's mean mostly sees). 0 disables (rounds 1-6).
    boundary_near_block : bool
        Round 7: a ring pixel also stays if it is at least half person by the mean of the
        interior pixels of its own 4 x 4 block (the window's mean next to a small part, a hand
        at a white sleeve's end, is mostly the other part's colour).
    boundary_grow : bool
        Also judge the ring just outside the boundary, adding its pixels that are mostly person.
    boundary_grow_shadow : bool
        ... including pixels in the bulk of a shadow region (round 1-3). Off (round 4): next to
        dark shoes a cast shadow's pixels are "mostly person" by colour, and the ring added a
        2-pixel band of shadow along the feet (two thirds of the false pixels there), closing
        the gap between the feet.
    use_roi : bool
        Process only a region around the person (coarse grid detection, previous box), falling
        back to the full frame when the silhouette reaches the region's edge.
    coarse_to_fine : bool
        Classify the region at half resolution (2 x 2 averages, their own measured noise), and at
        full resolution only within 2 pixels of the half-resolution boundary. Off by default: on
        the rendered sessions it saved about 10 % of the time and cost 0.004 of IoU (shadow and
        texture decisions at half resolution).
    roi_margin_frac : float
        Margin of the region of interest, fraction of the person's box size ...
    roi_margin_steps : int
        ... plus this many steps of the sparse grid (round 3: 0.05 and 2; round 4: 0.03 and 2,
        a region about 10 % smaller; what the grid misses, the fallback finds). Much tighter,
        and a cast shadow cut by the region's edge splits into pieces that the texture test
        pools apart: the silhouette would then differ from the whole frame's.
    roi_fallback_full : bool
        When the silhouette reaches an inner edge of the region, redo the whole frame at once
        (round 3); else (round 4) first a region grown by a quarter of the person's height.
    roi_shadow : bool
        Let the grid's shadow candidates enlarge the region of interest once a silhouette is
        tracked (round 1-2 behaviour). Off (round 3): the region is the person's changed samples
        and the previous box plus the margin, several times smaller when a long shadow lies on
        the floor, with the same full-frame fallback.
    adaptation_rate : float
        Per-frame rate at which the plate follows slow lighting drift on confident background
        (far from the silhouette and its shadow); 0 disables.
    adaptation_every : int
        The plate update runs every this many frames (at ``adaptation_rate * adaptation_every``).
    median_max_frames : int
        The median model uses at most this many of the frames it is given (evenly spaced).
    median_passes : int
        Passes of the median model's plate refinement (:func:`segmentation.models.refined_median_plate`):
        segment the sample frames, re-estimate each pixel from the frames where the person and
        their shadow do not cover it; 0 = the plain temporal median.
    median_ghosts : bool
        Before the refinement, where the median is a subject who stayed (other frames disagree
        with it), keep whichever of the two values the pixel showed is continuous with the
        static scene around it (see :func:`segmentation.models._resolve_ghosts`).
    median_exclusion_frac : float
        Margin around the person and their shadow left out of that re-estimate, fraction of the
        person's height (the silhouette's edge and the penumbra are the least certain parts).
    opencv_history : int
        History length (frames) of OpenCV's MOG2 / KNN subtractors.
    mog2_var_threshold : float
        MOG2's squared Mahalanobis threshold (OpenCV default 16).
    knn_dist2_threshold : float
        KNN's squared distance threshold (OpenCV default 400).
    opencv_learning_rate : float
        Learning rate of ``apply`` on the segmented frames; negative = ``1 / opencv_history``.
        (OpenCV's own automatic rate, 1 / frames seen, starts near 1 and would learn a subject
        who stays in place for a few frames into the background.)
    opencv_init_repeats : int
        A plate given to mog2 / knn is fed this many times before the first frame.
    min_area_frac : float
        A silhouette smaller than this fraction of the image is an empty frame.
    max_area_frac : float
        A silhouette larger than this fraction of the image is distrusted (lighting change,
        camera moved, subject too close).
    area_jump : float
        A relative area change from the previous frame beyond this is distrusted.
    min_iou_previous : float
        An IoU with the previous silhouette below this is distrusted.
    """

    noise_k: float = 4.0
    min_noise_sigma: float = 1.0
    edge_noise: bool = True
    edge_noise_dense: bool = False
    grid_samples: int = 4000
    gain_compensation: bool = True
    gain_limits: tuple[float, float] = (0.5, 2.0)
    shadow: bool = True
    shadow_ratio: tuple[float, float] = (0.25, 0.95)
    shadow_chroma_tol: float = 0.05
    shadow_chroma_local: bool = True
    shadow_texture_slope: float = 0.5
    shadow_texture_min_rho: float = 0.3
    shadow_texture_regions: bool = True
    shadow_max_enclosure: float = 0.5
    shadow_isolated_windows: float = 5.0
    shadow_anchor_windows: float = 8.0
    speckle_fg_share: float = 1.0
    speckle_link_px: int = 3
    speckle_shadow_windows: float = 0.0
    speckle_no_loops: bool = False
    texture_window_frac: float = 0.015
    open_frac: float = 0.01
    close_frac: float = 0.0
    shadow_crack_px: int = 5
    speckle_texture: bool = True
    component_min_frac: float = 0.01
    component_gap_frac: float = 0.25
    component_max_shadow_border: float = 0.5
    component_shadow_bulk: bool = True
    component_edge_noise: bool = True
    hole_max_frac: float = 0.03
    hole_changed_share: float = 0.5
    boundary_ring_px: int = 2
    boundary_contrast_k: float = 4.0
    boundary_window_px: int = 13
    boundary_share: float = 0.5
    boundary_opposite_share: float = 0.25
    boundary_near_block: bool = True
    boundary_grow: bool = True
    boundary_grow_shadow: bool = False
    use_roi: bool = True
    coarse_to_fine: bool = False
    roi_margin_frac: float = 0.03
    roi_margin_steps: int = 2
    roi_fallback_full: bool = False
    roi_shadow: bool = False
    adaptation_rate: float = 0.002
    adaptation_every: int = 10
    median_max_frames: int = 31
    median_passes: int = 2
    median_ghosts: bool = True
    median_exclusion_frac: float = 0.05
    opencv_history: int = 300
    mog2_var_threshold: float = 16.0
    knn_dist2_threshold: float = 400.0
    opencv_learning_rate: float = -1.0
    opencv_init_repeats: int = 20
    min_area_frac: float = 0.0005
    max_area_frac: float = 0.5
    area_jump: float = 0.5
    min_iou_previous: float = 0.5

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            if isinstance(v, (int, float)) and not isinstance(v, bool) and v < 0 and f.name != "opencv_learning_rate":
                raise ValueError(f"SegmentationConfig.{f.name} = {v} must not be negative")
        lo, hi = self.shadow_ratio
        if not 0.0 < lo < hi <= 1.0:
            raise ValueError(f"SegmentationConfig.shadow_ratio = {self.shadow_ratio}: need 0 < low < high <= 1")
        glo, ghi = self.gain_limits
        if not 0.0 < glo <= 1.0 <= ghi:
            raise ValueError(f"SegmentationConfig.gain_limits = {self.gain_limits}: need 0 < low <= 1 <= high")
        if self.adaptation_rate * max(self.adaptation_every, 1) >= 1.0:
            raise ValueError("SegmentationConfig.adaptation_rate * adaptation_every must be below 1")
        if self.grid_samples < 100:
            raise ValueError(f"SegmentationConfig.grid_samples = {self.grid_samples} is too small (>= 100)")


__all__ = ["SegmentationConfig"]
