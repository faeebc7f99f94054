"""Session 6, upper arms from the outer edge (``centerline.extract._outer_upper_arm``).

Synthetic silhouettes (tests/centerline_synth.py, radii as the renders': the upper arm 0.040 m at the
elbow to 0.055 m at the shoulder, the forearm 0.027 at the wrist to 0.040). An arm hanging beside
the trunk seen from the front: the upper arm's inner edge is lost in the torso, its centre line is
the outer edge moved inwards. Before session 6 the edge was moved by the forearm's median radius
(thinner than the upper arm), which put the line outwards of the axis; now by the arm's outer half
width measured at the elbow end of the forearm's line.
"""
from __future__ import annotations

import numpy as np
import pytest

from centerline import CenterlineConfig, extract_view
from data_tools.kinematics import forward
from data_tools.synthetic import exact_observations
from solver.camera import Rig

from centerline_synth import render_mask
from test_centerline_extract import BODY, angle_deg, front_camera, pose

# Only the radius rule differs.
NEW = CenterlineConfig()
OLD = CenterlineConfig(upper_arm_edge_radius="forearm")


def _scene(arms):
    """The front camera, the rendered mask of a pose with these arm angles, its exact segments (px)."""
    cam = front_camera()
    p = pose(arms=arms, legs=(0.0, 3.0, 0.0, 5.0))
    joints = forward(BODY, p)[0]
    mask = render_mask(cam, joints, BODY, chest_rot=p.chest_rot[0], waist_rot=p.waist_rot[0])
    return cam, mask, exact_observations(Rig((cam,)), joints[None]).segments_px[0, 0]


def _midpoint_offsets(arms, config):
    """Signed distance (px) of the true upper arm's midpoint from each edge-derived line, + = outwards."""
    cam, mask, truth = _scene(arms)
    centre = 0.5 * (truth[1, 1] + truth[3, 1])  # between the shoulders
    out = []
    for c in extract_view(mask, cam, BODY, config=config).arms:
        if not any("outer edge" in r for r in c.reasons):
            continue
        seg = c.segments_px[1]
        k = min((1, 3), key=lambda k: float(np.linalg.norm(seg.mean(0) - truth[k].mean(0))))
        d = (seg[1] - seg[0]) / np.linalg.norm(seg[1] - seg[0])
        n = np.array([-d[1], d[0]])
        if (seg.mean(0) - centre) @ n < 0:
            n = -n  # n points away from the body's centre line
        out.append(float((seg.mean(0) - truth[k].mean(0)) @ n))
    return np.array(out)


@pytest.mark.parametrize("arms", [(0.0, 5.0, 0.0, 30.0), (-10.0, 6.0, 0.0, 20.0), (10.0, 8.0, 0.0, 40.0)])
def test_outer_edge_line_is_not_outwards_of_the_axis(arms):
    old, new = _midpoint_offsets(arms, OLD), _midpoint_offsets(arms, NEW)
    assert len(new) >= 1 and len(old) == len(new)
    # The old rule: outwards by up to the difference of the radii (1-2 px at this distance); the
    # new one nearer the axis (what is left is the upper arm's own taper above the elbow).
    assert old.mean() > 0.7, old
    assert new.mean() < old.mean() - 0.25 and np.abs(new).max() < 1.3, (old, new)
    assert np.all(np.abs(new) <= np.abs(old) + 1e-9), (old, new)


def _arm_lines(arms, config):
    cam, mask, truth = _scene(arms)
    out = []
    for c in extract_view(mask, cam, BODY, config=config).arms:
        lo = c.segments_px[0]
        if not np.all(np.isfinite(lo)):
            continue
        k = min((0, 2), key=lambda k: float(np.linalg.norm(lo.mean(0) - truth[k].mean(0))))
        t = truth[k]
        d = t[1] - t[0]
        reach = float((lo[1] - t[0]) @ d / (d @ d))  # 0 at the wrist, 1 at the elbow
        up = c.segments_px[1]
        up_angle = angle_deg(up, truth[k + 1]) if np.all(np.isfinite(up)) else np.nan
        out.append((reach, up_angle, c.reasons))
    return out


@pytest.mark.parametrize("arms", [(0.0, 8.0, 0.0, 20.0), (0.0, 10.0, 0.0, 10.0), (-10.0, 6.0, 0.0, 20.0)])
def test_hidden_upper_arm_keeps_the_forearm_line_below_the_elbow(arms):
    # The arms hang beside the trunk: the skeleton path is straight and short (the upper arm is
    # hidden in the torso's outline), but the visible path runs on up the upper arm to where it
    # leaves the torso. Before session 6 the forearm's line took the whole path, so it ended on
    # the upper arm and the outer edge's upper arm started there.
    old = _arm_lines(arms, CenterlineConfig(hidden_distal_cap=False))
    new = _arm_lines(arms, CenterlineConfig())
    assert len(new) == 2 and len(old) == 2
    assert max(r for r, _, _ in old) > 1.1, old
    for reach, up_angle, reasons in new:
        assert reach <= 1.0, (reach, reasons)
        # The upper arm, from the outer edge that now starts at the elbow, within 2 degrees.
        assert up_angle < 2.0, (up_angle, reasons)
