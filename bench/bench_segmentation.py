"""Segmentation: speed per 640x480 view and IoU, on synthetic frames and on rendered sessions.

``python -m bench segmentation [--sessions DIR,DIR] [--frames N] [--kinds plate,median,mog2,knn] [--no-held-out]``

1. Synthetic frames (:mod:`segmentation.synthetic`: textured background, a person-like blob, a cast
   shadow, sensor noise 3 grey levels, a single noisy plate), once with steady exposure and once
   with +-8 % exposure flicker: IoU against the known mask, shadow pixels wrongly kept, and the
   median time of ``segment`` per view on one core (wall clock and CPU time; the CPU time is the
   one to read when other work shares the machine).
2. Rendered sessions (``silmocap render``: a room, a ray-cast subject with cast and self shadows,
   exposure flicker, sensor noise, lens distortion, MPEG-4 video): mean IoU against
   ``truth/masks`` per model kind, read the way the pipeline reads a session (``cv2.VideoCapture``
   on ``videos/<camera>.mp4``, plates from ``background/<camera>.png``), and for the plate model
   how the gaps between limbs survive (:func:`gap_scores`) and the share of frames whose silhouette
   has another number of pieces or holes (of 20 px or more) than the truth (:func:`topology`: a
   torso hole, a leg cut off, feet joined by their shadow, a speck). Without ``--sessions`` two sets are
   rendered once and cached under ``$TMPDIR/silmocap_bench_segmentation``: the development set
   (``RENDERED``, used to choose settings in round 2) and the held-out set (``HELD_OUT``).
"""
from __future__ import annotations

import argparse
import logging
import os
import tempfile
import time
import tomllib
from pathlib import Path

import cv2
import numpy as np

from segmentation import KINDS, SegmentationConfig, iou, make_background_model, mask_bbox
from segmentation.synthetic import make_scene, noisy_plate, render_frame

# (scenario, cameras, frames, seed, rig): different rooms, subjects, garments and lights. These
# seeds were not used while developing the method (that used mixed/7, walk/3, twisted/5).
RENDERED = (("upright", 4, 40, 11, "ring"), ("arms_raised", 4, 40, 12, "scattered"), ("walk", 4, 40, 13, "ring"))
# Held out in the second round (never looked at while choosing settings): other scenarios and seeds.
HELD_OUT = (("tpose", 4, 30, 21, "scattered"), ("straight_arms", 4, 30, 22, "ring"), ("lateral", 4, 30, 23, "scattered"),
            ("twisted", 4, 30, 24, "ring"), ("mixed", 4, 30, 25, "scattered"))


def gap_scores(pred: np.ndarray, truth: np.ndarray) -> tuple[float, int]:
    """How well the gaps between limbs survive: (gap IoU, background components predicted - true).

    gap IoU: IoU of the background inside the truth silhouette's convex hull (between arm and
    torso, between the legs) predicted vs true; NaN if the hull holds no background. The
    component count is that of the 4-connected background pieces of at least 20 px inside the
    truth's bounding box: negative when gaps were bridged (or small true gaps lost).
    """
    contours, _ = cv2.findContours(truth.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
    hull = np.zeros(truth.shape, np.uint8)
    cv2.fillPoly(hull, [cv2.convexHull(np.vstack(contours))], 1)
    gt, pr = (hull > 0) & ~truth, (hull > 0) & ~pred
    union = int(np.count_nonzero(gt | pr))
    g = float(np.count_nonzero(gt & pr)) / union if union else float("nan")
    x0, y0, x1, y1 = mask_bbox(truth)

    def pieces(m: np.ndarray) -> int:
        _, _, st, _ = cv2.connectedComponentsWithStats((~m[y0:y1, x0:x1]).astype(np.uint8), connectivity=4)
        return int(np.sum(st[1:, cv2.CC_STAT_AREA] >= 20))

    return g, pieces(pred) - pieces(truth)


def topology(mask: np.ndarray, min_px: int = 20) -> tuple[int, int]:
    """(connected pieces, holes) of a (H, W) bool mask, each of at least ``min_px`` pixels
    (pieces 8-connected, holes 4-connected background not reaching the image border)."""
    m8 = mask.astype(np.uint8)
    _, _, st, _ = cv2.connectedComponentsWithStats(m8, connectivity=8)
    pieces = int(np.sum(st[1:, cv2.CC_STAT_AREA] >= min_px))
    inv = cv2.copyMakeBorder(1 - m8, 1, 1, 1, 1, cv2.BORDER_CONSTANT, value=1)
    n, lab, st, _ = cv2.connectedComponentsWithStats(inv, connectivity=4)
    outside = lab[0, 0]
    holes = int(sum(1 for j in range(1, n) if j != outside and st[j, cv2.CC_STAT_AREA] >= min_px))
    return pieces, holes


# "plate_c2f": the plate model with the coarse-to-fine pass (half resolution, full resolution
# only near the boundary), to compare with the default in one run.
# "plate_r1" / "median_r1": the first round's method (every small hole filled, separate pieces
# kept whatever surrounds them, the plain temporal median), to compare in one run.
# "plate_r2": round 2's region of interest (grown by the grid's shadow candidates), round 3's speed-ups otherwise.
# "plate_r3": round 3's decisions (separate pieces from 0.2 %, the boundary ring growing into shadow, no local
# chromaticity test, round 3's region margins and full-frame fallback) with round 4's faster code.
BENCH_KINDS = ("plate", "plate_r3", "plate_r1", "plate_r2", "plate_c2f", "median", "median_r1", "mog2", "knn")
ROUND1 = dict(component_max_shadow_border=1.0, component_edge_noise=False, hole_changed_share=0.0)
ROUND3 = dict(component_min_frac=0.002, boundary_grow_shadow=True, shadow_chroma_local=False, roi_margin_frac=0.05,
              roi_fallback_full=True)


def _model(kind: str, plate: np.ndarray, frames: list[np.ndarray]):
    if kind == "plate_c2f":
        return make_background_model("plate", plate=plate, config=SegmentationConfig(coarse_to_fine=True))
    if kind == "plate_r3":
        return make_background_model("plate", plate=plate, config=SegmentationConfig(**ROUND3))
    if kind == "plate_r2":
        return make_background_model("plate", plate=plate, config=SegmentationConfig(roi_shadow=True))
    if kind == "plate_r1":
        return make_background_model("plate", plate=plate, config=SegmentationConfig(**ROUND1))
    if kind == "median_r1":
        return make_background_model("median", frames=frames, config=SegmentationConfig(median_passes=0, **ROUND1))
    return make_background_model(kind, plate=None if kind == "median" else plate,
                                 frames=frames if kind == "median" else None)


def _time(model, images: list[np.ndarray]) -> tuple[list, float, float]:
    sils, wall, cpu = [], [], []
    for img in images:
        t0, c0 = time.perf_counter(), time.process_time()
        sils.append(model.segment(img))
        cpu.append(time.process_time() - c0)
        wall.append(time.perf_counter() - t0)
    return sils, 1e3 * float(np.median(wall)), 1e3 * float(np.median(cpu))


def _synthetic(kinds: list[str], n_frames: int) -> None:
    print("### Synthetic frames (640x480)\n")
    print("| model | flicker | IoU mean | IoU min | shadow kept | plate-coloured patch filled | ms / view (wall) | ms / view (CPU) |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- |")
    for flicker in (0.0, 0.08):
        rng = np.random.default_rng(1)
        scene = make_scene(rng)
        plate = noisy_plate(scene, rng)
        frames = [render_frame(scene, t, rng, travel=(0.12, 0.88),
                               gain=rng.uniform(1 - flicker, 1 + flicker) * rng.uniform(1 - flicker / 4, 1 + flicker / 4, 3))
                  for t in np.linspace(0.0, 1.0, n_frames)]
        for kind in kinds:
            model = _model(kind, plate, [f.image for f in frames])
            sils, wall, cpu = _time(model, [f.image for f in frames])
            ious = [iou(s.mask, f.mask, s.bbox, mask_bbox(f.mask)) for s, f in zip(sils, frames)]
            kept = sum(int(np.count_nonzero(s.mask & f.shadow)) for s, f in zip(sils, frames))
            shadow = sum(int(np.count_nonzero(f.shadow)) for f in frames)
            holes = np.mean([np.mean(s.mask[f.hole]) for s, f in zip(sils, frames)])
            print(f"| {kind} | +-{100 * flicker:.0f} % | {np.mean(ious):.4f} | {np.min(ious):.4f} | "
                  f"{100 * kept / shadow:.1f} % | {100 * holes:.0f} % | {wall:.2f} | {cpu:.2f} |")
    print()


def _render(cache: Path, specs=RENDERED) -> list[Path]:
    from data_tools.session_render import RenderOptions, render_session

    out = []
    for scenario, cams, frames, seed, rig in specs:
        path = cache / f"{scenario}_{cams}cams_{frames}f_seed{seed}_{rig}"
        if not (path / "truth" / "masks").is_dir():
            print(f"(rendering {path.name} ...)", flush=True)
            render_session(path, RenderOptions(scenario=scenario, n_cameras=cams, n_frames=frames, seed=seed, rig=rig),
                           force=True)
        out.append(path)
    return out


def _read_video(path: Path, limit: int) -> list[np.ndarray]:
    cap = cv2.VideoCapture(str(path))
    frames = []
    while len(frames) < limit:
        ok, img = cap.read()
        if not ok:
            break
        frames.append(img)
    cap.release()
    return frames


def _rendered(sessions: list[Path], kinds: list[str], limit: int, title: str = "") -> None:
    print(f"### Rendered sessions{title}: mean IoU against truth/masks\n")
    gap_kinds = [k for k in kinds if k in ("plate", "plate_r1", "plate_r3")]
    cpu_kinds = [k for k in kinds if k.startswith("plate")]
    cols = ([f"{k} IoU" for k in kinds] + [f"{k} gap IoU" for k in gap_kinds] + [f"{k} gaps lost" for k in gap_kinds]
            + [f"{k} topology differs" for k in gap_kinds]
            + [f"{k} ms / view (CPU)" for k in cpu_kinds] + ["median plate: px with support < 0.6"])
    print("| session | camera | frames | silhouette px | " + " | ".join(cols) + " |")
    print("| --- | --- | --- | --- | " + " | ".join("---" for _ in cols) + " |")
    per_kind: dict[str, list[float]] = {k: [] for k in kinds}
    gaps: dict[str, list[float]] = {k: [] for k in gap_kinds}
    lost: dict[str, list[float]] = {k: [] for k in gap_kinds}
    topo: dict[str, list[float]] = {k: [] for k in gap_kinds}
    cpus: dict[str, list[float]] = {k: [] for k in cpu_kinds}
    for root in sessions:
        calib = tomllib.loads((root / "calibration.toml").read_text())
        cams = [v["name"] for k, v in calib.items() if isinstance(v, dict) and "name" in v]
        for cam in cams:
            frames = _read_video(root / "videos" / f"{cam}.mp4", limit)
            plate = cv2.imread(str(root / "background" / f"{cam}.png"))
            truth = [cv2.imread(str(root / "truth" / "masks" / cam / f"{i:06d}.png"), cv2.IMREAD_GRAYSCALE) > 127
                     for i in range(len(frames))]
            row, weak = [], float("nan")
            for kind in kinds:
                model = _model(kind, plate, frames)
                sils, _, cpu = _time(model, frames)
                if kind in cpus:
                    cpus[kind].append(cpu)
                if kind in gaps:
                    scores = [gap_scores(s.mask, t) for s, t in zip(sils, truth) if t.any()]
                    gaps[kind].append(float(np.nanmean([g for g, _ in scores])))
                    lost[kind].append(float(np.mean([-d for _, d in scores])))
                    topo[kind].append(float(np.mean([topology(s.mask) != topology(t) for s, t in zip(sils, truth)])))
                if kind == "median":
                    weak = float(np.mean(model.plate_support < 0.6))
                v = float(np.nanmean([iou(s.mask, t, s.bbox, mask_bbox(t)) for s, t in zip(sils, truth)]))
                per_kind[kind].append(v)
                row.append(f"{v:.3f}")
            row += [f"{gaps[k][-1]:.3f}" for k in gap_kinds] + [f"{lost[k][-1]:+.2f}" for k in gap_kinds]
            row += [f"{100 * topo[k][-1]:.0f} %" for k in gap_kinds]
            row += [f"{cpus[k][-1]:.2f}" for k in cpu_kinds]
            row.append(f"{100 * weak:.1f} %" if np.isfinite(weak) else "-")
            area = int(np.mean([t.sum() for t in truth]))
            print(f"| {root.name} | {cam} | {len(frames)} | {area} | " + " | ".join(row) + " |")
    cells = ([f"**{np.mean(per_kind[k]):.3f}**" for k in kinds] + [f"**{np.mean(gaps[k]):.3f}**" for k in gap_kinds]
             + [f"**{np.mean(lost[k]):+.2f}**" for k in gap_kinds] + [f"**{100 * np.mean(topo[k]):.0f} %**" for k in gap_kinds]
             + [f"**{np.median(cpus[k]):.2f}** (median)" for k in cpu_kinds]
             + [""])
    print("| **mean over views** | | | | " + " | ".join(cells) + " |")
    print()


def main(argv: list[str]) -> None:
    ap = argparse.ArgumentParser(prog="python -m bench segmentation")
    ap.add_argument("--sessions", default="", help="comma-separated rendered session folders (default: render 3)")
    ap.add_argument("--frames", type=int, default=40, help="frames per view (default 40)")
    ap.add_argument("--kinds", default=",".join(BENCH_KINDS), help="model kinds (default all; plate_c2f = plate "
                    "with the coarse-to-fine pass)")
    ap.add_argument("--no-rendered", action="store_true", help="synthetic frames only")
    ap.add_argument("--no-held-out", action="store_true", help="skip the held-out rendered sessions")
    args = ap.parse_args(argv)
    kinds = [k for k in args.kinds.split(",") if k]
    cv2.setNumThreads(1)  # one core, as the budget says
    # The median model warns when its plate is a close vote; the table has a column for it.
    logging.getLogger("segmentation").setLevel(logging.ERROR)
    print(f"One core (cv2.setNumThreads(1)); os.cpu_count() = {os.cpu_count()}, load average "
          f"{os.getloadavg()[0]:.1f} at start (timings grow with the load; CPU time less so).\n")
    _synthetic(kinds, args.frames)
    if args.no_rendered:
        return
    if args.sessions:
        _rendered([Path(s) for s in args.sessions.split(",") if s], kinds, args.frames)
        return
    cache = Path(tempfile.gettempdir()) / "silmocap_bench_segmentation"
    _rendered(_render(cache), kinds, args.frames, " (development, round 2)")
    if not args.no_held_out:
        _rendered(_render(cache, HELD_OUT), kinds, args.frames, " (held out)")
