"""Centre lines on rendered sessions: accuracy against the truth, end to end through the solver, speed.

``python -m bench observe [--frames=N] [--sessions=DIR,DIR] [--masks=truth/masks|segmented]``
``python -m bench observe --speed [--against=TREE] [--every=K]``

Without ``--sessions`` it renders (once, cached under ``$TMPDIR/silmocap_bench_observe``) every
scenario of :data:`data_tools.scenarios.SCENARIOS` with 4, 6 or 8 cameras at 640x480, and uses the
truth masks (``truth/masks``), so this stage is measured alone; ``--masks=segmented`` segments the
rendered frames with :mod:`segmentation` (plate model from ``background/``) first.

Per session it prints: the median angle error of the labelled 2D centre lines against the projected
truth axes; the share of (view, segment) found where the truth segment is visible (not too
foreshortened, clear of the torso's image and of the other limbs' images: see ``_visible``); left/right swaps in the observations (views whose
segment is nearer the other side's truth); and, through :func:`solver.solve`, the mean / 95th
percentile joint error, the share of frames x joints determined and frames with a left/right swap
in 3D; the median image distance of the navel guess from the projected truth navel; the median CPU time (``time.process_time``, so other jobs on the machine do not count) of
:func:`centerline.extract_view` per view, one thread, and of the segmentation when it runs.

``--speed`` times :func:`centerline.extract_view` alone on the truth masks of the sessions (every
K-th frame, all cameras; K = 3): CPU median / p90 per view, one thread, and the start-up cost of a
fresh worker process (``import centerline`` + its first view, CPU). ``--against=TREE`` loads the
``centerline`` package of another copy of the tree (e.g. a ``git archive`` of an older commit) under
another name and times it on the same masks, interleaved view by view (so the machine's load hits
both alike), and reports how far its segment lines are from this tree's.
"""
from __future__ import annotations

import json
import os
import sys
import tempfile
import time
import tomllib
from pathlib import Path

import cv2
import numpy as np

from centerline import CenterlineConfig, Labeller, extract_view
from solver.body import Body
from solver.camera import Rig
from solver.names import JOINT_INDEX, JOINTS, SEGMENT_JOINT_INDEX, SEGMENTS

J = JOINT_INDEX
CAMERAS = {"twisted": 4, "lateral": 6, "upright": 8, "tpose": 4, "arms_raised": 6, "straight_arms": 8,
           "walk": 4, "mixed": 6}


def _load(root: Path) -> tuple[Rig, Body, np.ndarray, list[int]]:
    rig = Rig.from_dict(tomllib.loads((root / "calibration.toml").read_text()))
    body = Body.from_dict(tomllib.loads((root / "body.toml").read_text()))
    doc = json.loads((root / "truth" / "joints.json").read_text())
    frames = [int(f["frame"]) for f in doc["frames"]]
    joints = np.array([[f["joints"][n] for n in JOINTS] for f in doc["frames"]], float)
    return rig, body, joints, frames


def _render(scenario: str, n_cameras: int, n_frames: int, cache: Path) -> Path:
    out = cache / f"{scenario}_{n_cameras}cam_{n_frames}f"
    if (out / "truth" / "joints.json").exists():
        return out
    from data_tools.session_render import RenderOptions, render_session

    render_session(out, RenderOptions(scenario=scenario, n_cameras=n_cameras, n_frames=n_frames, seed=11,
                                      frames_format="png"), force=True)
    return out


# Rough part radii (metres) for deciding, from the truth, whether a segment is separable in the
# image: the bench's criterion only (the method itself does not use them).
_R_ARM, _R_LEG, _R_TORSO = 0.05, 0.07, 0.12


def _seg_dist(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    d = b - a
    t = np.clip(((p - a) @ d) / max(float(d @ d), 1e-9), 0.0, 1.0)
    return np.linalg.norm(p - (a + t[:, None] * d), axis=1)


def _visible(cam, joints: np.ndarray, body: Body, scale: float) -> np.ndarray:
    """(8,) bool: the truth segment is visible and separable in this view.

    Its middle 60 % lies inside the image, its image length is at least half its 3D length,
    and it is clear of the torso's image (joint polygon grown by a torso radius) and of every
    other limb segment's image (not the adjoining one) by the sum of their radii.
    """
    out = np.zeros(8, bool)
    px = cam.project(joints)
    if not np.all(np.isfinite(px)):
        return out
    torso = px[[J["left_shoulder"], J["right_shoulder"], J["right_hip"], J["left_hip"]]]
    hull = cv2.convexHull(torso.astype(np.float32))
    lengths = body.segment_lengths()
    w, h = cam.size
    for s, (a, b) in enumerate(SEGMENT_JOINT_INDEX):
        pa, pb = px[a], px[b]
        if np.linalg.norm(pb - pa) < 0.5 * lengths[s] * scale:
            continue
        t = np.linspace(0.2, 0.8, 7)
        pts = pa + t[:, None] * (pb - pa)
        if np.any((pts < 0) | (pts >= [w, h])):
            continue
        r_s = _R_ARM if s < 4 else _R_LEG
        d = np.array([cv2.pointPolygonTest(hull, (float(p[0]), float(p[1])), True) for p in pts])
        if np.any(d > -(_R_TORSO + r_s) * scale):
            continue
        clear = True
        for s2, (a2, b2) in enumerate(SEGMENT_JOINT_INDEX):
            if s2 == s or s2 // 2 == s // 2:
                continue
            r2 = _R_ARM if s2 < 4 else _R_LEG
            if np.any(_seg_dist(pts, px[a2], px[b2]) < (r_s + r2) * scale):
                clear = False
                break
        out[s] = clear
    return out


def _angle(seg: np.ndarray, truth: np.ndarray) -> float:
    da, db = seg[1] - seg[0], truth[1] - truth[0]
    c = float(da @ db / (np.linalg.norm(da) * np.linalg.norm(db)))
    return float(np.degrees(np.arccos(np.clip(abs(c), 0, 1)))) if c >= 0 else 180.0 - float(np.degrees(np.arccos(np.clip(abs(c), 0, 1))))


def _line_dist(seg: np.ndarray, truth: np.ndarray) -> float:
    """Mean distance (px) of the segment's two points to the truth line."""
    d = truth[1] - truth[0]
    n = np.array([-d[1], d[0]]) / np.linalg.norm(d)
    return float(np.mean(np.abs((seg - truth[0]) @ n)))


def evaluate(root: Path, n_frames: int | None, mask_dir: str = "truth/masks",
             config: CenterlineConfig = CenterlineConfig()) -> dict[str, float]:
    from data_tools.synthetic import exact_observations
    from solver import solve

    rig, body, joints, frames = _load(root)
    if n_frames is not None:
        frames, joints = frames[:n_frames], joints[:n_frames]
    truth = exact_observations(rig, joints, np.array(frames))
    labeller = Labeller(rig, body, config=config)
    times, seg_times, angles, found, visible, view_swaps, view_total = [], [], [], 0, 0, 0, 0
    fos = []
    navel_err: list[float] = []
    models = {}
    if mask_dir == "segmented":
        from segmentation import make_background_model

        for cam in rig.cameras:
            plate = cv2.imread(str(root / "background" / f"{cam.name}.png"), cv2.IMREAD_COLOR)
            models[cam.name] = make_background_model("plate", plate=plate)
    for fi, f in enumerate(frames):
        feats = []
        for c, cam in enumerate(rig.cameras):
            if models:
                image = cv2.imread(str(root / "frames" / cam.name / f"{f:06d}.png"), cv2.IMREAD_COLOR)
                if image is None:
                    feats.append(None)
                    continue
                t0 = time.process_time()
                mask = models[cam.name].segment(image).mask
                seg_times.append(time.process_time() - t0)
            else:
                img = cv2.imread(str(root / mask_dir / cam.name / f"{f:06d}.png"), cv2.IMREAD_GRAYSCALE)
                if img is None:
                    feats.append(None)
                    continue
                mask = img > 127
            t0 = time.process_time()
            feats.append(extract_view(mask, cam, body, config=config))
            times.append(time.process_time() - t0)
        fo = labeller.label(f, feats)
        fos.append(fo.observations)
        for c, cam in enumerate(rig.cameras):
            if feats[c] is None:
                continue
            nav = feats[c].navel_px - truth.points_px[fi, c, 4]
            if np.all(np.isfinite(nav)):
                navel_err.append(float(np.linalg.norm(nav)))
            vis = _visible(cam, joints[fi], body, float(cam.matrix[0, 0] / cam.world_to_camera(joints[fi, J["pelvis"]])[2]))
            for s in range(8):
                seg = fo.observations.segments_px[0, c, s]
                tr = truth.segments_px[fi, c, s]
                other = truth.segments_px[fi, c, s ^ 2]  # same segment, other side
                have = bool(np.all(np.isfinite(seg)))
                if vis[s]:
                    visible += 1
                    found += have
                if have and np.all(np.isfinite(tr)):
                    view_total += 1
                    swapped = _line_dist(seg, other) + 2.0 < _line_dist(seg, tr)
                    view_swaps += swapped
                    if not swapped:
                        angles.append(_angle(seg, tr))
    from solver.observations import Observations

    obs = Observations.concatenate(fos)
    poses = solve(obs, rig, body)
    err = np.linalg.norm(poses.joints_m - joints, axis=-1)
    det = np.isfinite(err)
    # A 3D swap: a limb's joints nearer the other side's truth than its own.
    swaps = np.zeros(len(frames), bool)
    for a, b in (("left_wrist", "right_wrist"), ("left_elbow", "right_elbow"), ("left_ankle", "right_ankle"),
                 ("left_knee", "right_knee")):
        ea = np.linalg.norm(poses.joints_m[:, J[a]] - joints[:, J[a]], axis=-1)
        ex = np.linalg.norm(poses.joints_m[:, J[a]] - joints[:, J[b]], axis=-1)
        eb = np.linalg.norm(poses.joints_m[:, J[b]] - joints[:, J[b]], axis=-1)
        ey = np.linalg.norm(poses.joints_m[:, J[b]] - joints[:, J[a]], axis=-1)
        swaps |= (ex + ey < 0.5 * (ea + eb)) & np.isfinite(ea + eb + ex + ey)
    a = np.array(angles) if angles else np.array([np.nan])
    return {
        "frames": len(frames), "cameras": len(rig),
        "angle_med": float(np.median(a)), "angle_p90": float(np.percentile(a, 90)),
        "found": found / max(visible, 1), "view_swaps": view_swaps / max(view_total, 1),
        "mean_mm": float(np.nanmean(err) * 1000), "p95_mm": float(np.nanpercentile(err, 95) * 1000),
        "determined": float(det.mean()), "swap_frames": float(swaps.mean()),
        "navel_px": float(np.median(navel_err)) if navel_err else float("nan"),
        "ms_view": float(np.median(times) * 1000),
        "ms_seg": float(np.median(seg_times) * 1000) if seg_times else float("nan"),
    }


def _load_tree_package(tree: Path, name: str):
    """The ``centerline`` package of another tree, imported as ``name`` (its ``solver`` imports
    resolve to this tree's solver)."""
    import importlib.util

    spec = importlib.util.spec_from_file_location(name, tree / "centerline" / "__init__.py",
                                                  submodule_search_locations=[str(tree / "centerline")])
    mod = importlib.util.module_from_spec(spec)
    sys.modules[name] = mod
    spec.loader.exec_module(mod)
    return mod


def _startup_cpu(tree: Path, root: Path) -> float:
    """CPU seconds of a fresh process importing ``tree``'s centerline and extracting one view
    (what every spawned worker pays once; numpy / OpenCV imports excluded)."""
    import subprocess

    code = (
        "import time, tomllib, cv2, numpy as np\n"
        "from pathlib import Path\n"
        "from solver.body import Body\nfrom solver.camera import Rig\n"
        f"root = Path({str(root)!r})\n"
        "rig = Rig.from_dict(tomllib.loads((root / 'calibration.toml').read_text()))\n"
        "body = Body.from_dict(tomllib.loads((root / 'body.toml').read_text()))\n"
        "cam = rig.cameras[0]\n"
        "m = cv2.imread(str(root / 'truth/masks' / cam.name / '000000.png'), cv2.IMREAD_GRAYSCALE) > 127\n"
        "t0 = time.process_time()\n"
        "import centerline\n"
        "centerline.extract_view(m, cam, body)\n"
        "print(time.process_time() - t0)\n")
    out = subprocess.run([sys.executable, "-c", code], cwd=tree, capture_output=True, text=True, check=True,
                         env={**os.environ, "PYTHONPATH": str(tree)})
    return float(out.stdout.strip().splitlines()[-1])


def speed(sessions: list[Path], against: Path | None, every: int = 3, n_frames: int = 30) -> None:
    """Print the ``--speed`` table (see the module docstring)."""
    import centerline

    views = []
    for root in sessions:
        rig, body, _, frames = _load(root)
        for f in frames[:n_frames:every]:
            for cam in rig.cameras:
                img = cv2.imread(str(root / "truth" / "masks" / cam.name / f"{f:06d}.png"), cv2.IMREAD_GRAYSCALE)
                if img is not None:
                    views.append((cam, body, img > 127))
    impls = [("this tree", centerline)]
    if against is not None:
        impls.append((f"{against}", _load_tree_package(against, "centerline_against")))
    times: dict[str, list[float]] = {name: [] for name, _ in impls}
    outs: dict[str, list] = {name: [] for name, _ in impls}
    for name, mod in impls:  # warm up (imports, first-call costs)
        mod.extract_view(views[0][2], views[0][0], views[0][1])
    for cam, body, mask in views:
        for name, mod in impls:
            t0 = time.process_time()
            vf = mod.extract_view(mask, cam, body)
            times[name].append(time.process_time() - t0)
            outs[name].append(vf)
    print(f"extract_view on {len(views)} truth-mask views (frames 0, {every}, {2 * every}, ... of {len(sessions)} sessions), "
          "CPU per view, one thread\n")
    print("| tree | CPU median (ms) | CPU p90 (ms) | start-up of a fresh process (s CPU) | segments found |")
    print("|---|---|---|---|---|")
    for name, _ in impls:
        t = np.array(times[name]) * 1000
        tree = Path(__file__).resolve().parents[1] if name == "this tree" else against
        n_seg = sum(int(np.isfinite(c.segments_px[:, 0, 0]).sum()) for vf in outs[name] for c in vf.arms + vf.legs)
        print(f"| {name} | {np.median(t):.2f} | {np.percentile(t, 90):.2f} | {_startup_cpu(tree, sessions[0]):.2f} | {n_seg} |")
    if against is not None:
        diffs = []
        for a, b in zip(outs["this tree"], outs[f"{against}"]):
            ca, cb = a.arms + a.legs, b.arms + b.legs
            if len(ca) != len(cb):
                diffs.append(np.inf)
                continue
            for x, y in zip(ca, cb):
                e = np.abs(x.segments_px - y.segments_px).max(axis=(1, 2))
                diffs.extend(e[np.isfinite(e)])
                diffs.extend([np.inf] * int(np.sum(np.isfinite(x.segments_px[:, 0, 0]) != np.isfinite(y.segments_px[:, 0, 0]))))
        d = np.array(diffs)
        print(f"\nsegment end points, this tree vs {against}: median {np.median(d):.3f} px, max {np.max(d):.2f} px "
              f"({int(np.sum(~np.isfinite(d)))} segments or candidates only on one side)")


OPTIONS = ("frames", "sessions", "masks", "speed", "against", "every")  # what main() reads; python -m bench refuses others


def main(argv: list[str]) -> None:
    n_frames = 30
    sessions: list[Path] = []
    mask_dir = "truth/masks"
    speed_mode, against, every = False, None, 3
    for arg in argv:
        if arg == "--speed":
            speed_mode = True
        elif arg.startswith("--against="):
            against = Path(arg.split("=", 1)[1])
        elif arg.startswith("--every="):
            every = int(arg.split("=", 1)[1])
        if arg.startswith("--frames="):
            n_frames = int(arg.split("=", 1)[1])
        elif arg.startswith("--sessions="):
            sessions = [Path(p) for p in arg.split("=", 1)[1].split(",") if p]
        elif arg.startswith("--masks="):
            mask_dir = arg.split("=", 1)[1]
    if not sessions:
        from data_tools.scenarios import SCENARIOS

        cache = Path(os.environ.get("TMPDIR", tempfile.gettempdir())) / "silmocap_bench_observe"
        sessions = [_render(s, CAMERAS.get(s, 4), n_frames, cache) for s in SCENARIOS]
    cv2.setNumThreads(1)  # one core: the budget is per view on one core
    if speed_mode:
        print(f"command: python -m bench observe {' '.join(argv)}".rstrip() + "\n")
        speed(sessions, against, every, n_frames)
        return
    print(f"command: python -m bench observe {' '.join(argv)}".rstrip())
    print(f"masks: {mask_dir}; frames per session: {n_frames}\n")
    print("| session | cams | frames | line angle med / p90 (deg) | found (visible) | view swaps | "
          "joint mean / p95 (mm) | determined | swap frames | navel guess med (px) | CPU ms / view (+ segmentation) |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for root in sessions:
        r = evaluate(root, n_frames, mask_dir)
        print(f"| {root.name} | {r['cameras']} | {r['frames']} | {r['angle_med']:.2f} / {r['angle_p90']:.1f} | "
              f"{100 * r['found']:.0f} % | {100 * r['view_swaps']:.1f} % | {r['mean_mm']:.0f} / {r['p95_mm']:.0f} | "
              f"{100 * r['determined']:.0f} % | {100 * r['swap_frames']:.1f} % | {r['navel_px']:.1f} | {r['ms_view']:.1f}"
              + (f" (+ {r['ms_seg']:.1f})" if np.isfinite(r["ms_seg"]) else "") + " |", flush=True)


if __name__ == "__main__":
    main(sys.argv[1:])
