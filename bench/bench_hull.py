"""Visual-hull check on rendered sessions: carving time and scores of the true and of perturbed skeletons.

For each frame of freshly rendered sessions (exact masks from truth/masks), the hull is carved and
scored against (a) the true joints, (b) the true joints with one forearm swung away from the body,
(c) the left and right legs swapped, (d) the whole skeleton shifted 0.25 m sideways. Reports the
median shares and the flag rate per case: a useful check flags (b)-(d) and not (a).
"""
from __future__ import annotations

import json
import tempfile
import time
from pathlib import Path

import numpy as np

from solver.names import JOINT_INDEX, JOINTS


def _render(out: Path, scenario: str, seed: int, cameras: int, frames: int) -> None:
    from pipeline.cli import main

    code = main(["-q", "render", scenario, "-o", str(out), "--cameras", str(cameras), "--frames", str(frames),
                 "--seed", str(seed)])
    if code != 0:
        raise RuntimeError(f"render failed ({code})")


def _perturbed(joints: np.ndarray) -> dict[str, np.ndarray]:
    J = JOINT_INDEX
    arm = joints.copy()
    e, w = J["left_elbow"], J["left_wrist"]
    out = joints[e] - joints[J["navel"]]
    out[2] = 0.0
    arm[w] = joints[e] + out / max(np.linalg.norm(out), 1e-9) * np.linalg.norm(joints[w] - joints[e])
    legs = joints.copy()
    for a, b in (("left_ankle", "right_ankle"), ("left_knee", "right_knee")):
        legs[J[a]], legs[J[b]] = joints[J[b]].copy(), joints[J[a]].copy()
    shift = joints + np.array([0.25, 0.0, 0.0])
    return {"true": joints, "forearm swung out": arm, "legs crossed": legs, "shift 0.25 m": shift}


OPTIONS = ("quick",)  # what main() reads; python -m bench refuses others


def main(argv: list[str]) -> None:
    import cv2

    from pipeline.hull import carve_visual_hull, score_skeleton
    from pipeline.session import load_body, load_rig

    quick = "--quick" in argv
    runs = [("mixed", 7, 4), ("walk", 11, 3)] if not quick else [("mixed", 7, 4)]
    n_frames = 6 if quick else 12
    rows: dict[str, list] = {}
    carve_s = []
    n_points = []
    with tempfile.TemporaryDirectory() as tmp:
        for scenario, seed, cams in runs:
            sess = Path(tmp) / f"{scenario}_{seed}"
            _render(sess, scenario, seed, cams, n_frames)
            rig, _ = load_rig(sess / "calibration.toml")
            body, _ = load_body(sess / "body.toml")
            truth = json.loads((sess / "truth" / "joints.json").read_text())
            for f in truth["frames"]:
                fr = int(f["frame"])
                masks = [cv2.imread(str(sess / "truth" / "masks" / c / f"{fr:06d}.png"), cv2.IMREAD_GRAYSCALE) > 0
                         for c in rig.names]
                joints = np.array([f["joints"][n] for n in JOINTS], float)
                t0 = time.perf_counter()
                hull = carve_visual_hull(masks, rig, voxel_m=0.02)
                carve_s.append(time.perf_counter() - t0)
                n_points.append(len(hull))
                for name, j in _perturbed(joints).items():
                    s = score_skeleton(hull, j, body)
                    rows.setdefault(name, []).append((s.axis_inside, s.hull_near, s.flagged))
    print(f"{len(carve_s)} frames ({', '.join(f'{s} seed {d}, {c} cameras' for s, d, c in runs)}), 640x480, voxel 0.02 m")
    print(f"carve: median {1000 * np.median(carve_s):.0f} ms/frame, median {int(np.median(n_points))} hull points\n")
    print("| skeleton | axis inside (median) | hull near axis (median) | flagged |")
    print("| --- | ---: | ---: | ---: |")
    for name, r in rows.items():
        a = np.array(r, float)
        print(f"| {name} | {100 * np.nanmedian(a[:, 0]):.1f}% | {100 * np.nanmedian(a[:, 1]):.1f}% | "
              f"{int(a[:, 2].sum())}/{len(a)} |")
