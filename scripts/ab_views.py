"""Per-view worker CPU of two trees, interleaved frame by frame in one process: segmentation,
centre lines, encode (mask PNG + outside map); and whether both give the same views.

Both trees' ``segmentation`` and ``centerline`` packages are loaded side by side under other names
(the rest, e.g. ``solver`` and ``pipeline``, is this tree's), each with its own background models;
every frame of each session goes through both, alternating which goes first, so the machine's
load hits both alike (on shared cores a run's CPU time moves with the load by more than most
speed-ups). The mask PNG of the ``--before`` side is OpenCV's bilevel PNG (what
``pipeline.log.encode_mask`` wrote before session 5), the ``--after`` side's is this tree's
``encode_mask``. Prints one markdown row per session.

Usage::

    python scripts/ab_views.py --before /tmp/base_s5 [--after .] /work/renders/bench4:60 SESSION:FRAMES ...
"""
from __future__ import annotations

import argparse
import dataclasses
import importlib
import importlib.util
import sys
import time
from pathlib import Path

import cv2
import numpy as np


def load_package(root: Path, name: str, alias: str):
    spec = importlib.util.spec_from_file_location(alias, root / name / "__init__.py",
                                                  submodule_search_locations=[str(root / name)])
    mod = importlib.util.module_from_spec(spec)
    sys.modules[alias] = mod
    spec.loader.exec_module(mod)
    return mod


def opencv_png(mask: np.ndarray) -> bytes:
    m = np.ascontiguousarray(mask, dtype=bool).view(np.uint8) * np.uint8(255)
    ok, buf = cv2.imencode(".png", m, [cv2.IMWRITE_PNG_BILEVEL, 1, cv2.IMWRITE_PNG_COMPRESSION, 1])
    return buf.tobytes()


def same(x, y) -> bool:
    """Equal field by field, arrays byte for byte (the two trees' classes have different modules)."""
    if dataclasses.is_dataclass(x):
        return dataclasses.is_dataclass(y) and all(same(getattr(x, f.name), getattr(y, f.name)) for f in dataclasses.fields(x))
    if isinstance(x, np.ndarray):
        return isinstance(y, np.ndarray) and x.dtype == y.dtype and x.shape == y.shape and x.tobytes() == y.tobytes()
    if isinstance(x, (list, tuple)):
        return isinstance(y, (list, tuple)) and len(x) == len(y) and all(same(a, b) for a, b in zip(x, y))
    if isinstance(x, float):
        return isinstance(y, float) and (x == y or (x != x and y != y))
    return x == y


def main(argv: list[str]) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--before", type=Path, required=True)
    p.add_argument("--after", type=Path, default=Path(__file__).resolve().parents[1])
    p.add_argument("sessions", nargs="+", help="SESSION:FRAMES (plate background, first FRAMES frames)")
    args = p.parse_args(argv)
    sys.path.insert(0, str(args.after.resolve()))
    cv2.setNumThreads(1)
    from pipeline.log import encode_mask
    from pipeline.session import load_session
    from pipeline.stages import outside_map
    from pipeline.video import read_in_step

    sides = {}
    for tag, root, png in (("before", args.before.resolve(), opencv_png), ("after", args.after.resolve(), encode_mask)):
        seg = load_package(root, "segmentation", f"seg_{tag}")
        load_package(root, "centerline", f"cl_{tag}")
        sides[tag] = (seg, importlib.import_module(f"cl_{tag}.extract"), png)
    print("| session | segmentation ms / view: before -> after | centre lines | encode (mask PNG + outside map) "
          "| per view in all | views identical (mask, features, PNG bytes) |")
    print("| --- | --- | --- | --- | --- | --- |")
    for spec in args.sessions:
        folder, n = spec.rsplit(":", 1) if ":" in spec else (spec, "30")
        n = int(n)
        s = load_session(Path(folder))
        frames = read_in_step(s, range(0, min(n, s.n_frames)), list(s.cameras), threads=False)
        plates = [cv2.imread(str(s.backgrounds[c]), cv2.IMREAD_COLOR) for c in s.cameras]
        models = {tag: [seg.make_background_model("plate", plate=pl) for pl in plates] for tag, (seg, _, _) in sides.items()}
        cpu = {tag: {"segmentation": 0.0, "centerline": 0.0, "encode": 0.0} for tag in sides}
        n_same = n_views = n_frames = 0
        for k, (_, images) in enumerate(frames):
            n_frames += 1
            out = {}
            for tag in (("before", "after") if k % 2 == 0 else ("after", "before")):
                _, extract, png = sides[tag]
                rows = []
                for cam, model, image in zip(s.cameras, models[tag], images):
                    c0 = time.thread_time()
                    sil = model.segment(image)
                    c1 = time.thread_time()
                    features = extract.extract_view(sil.mask, s.rig[cam], s.body) if not sil.empty else None
                    c2 = time.thread_time()
                    data = png(sil.mask)
                    if not sil.empty:
                        outside_map(sil.mask, 2)
                    c3 = time.thread_time()
                    cpu[tag]["segmentation"] += c1 - c0
                    cpu[tag]["centerline"] += c2 - c1
                    cpu[tag]["encode"] += c3 - c2
                    rows.append((sil.mask, features, data))
                out[tag] = rows
            for a, b in zip(out["before"], out["after"]):
                n_views += 1
                n_same += bool(np.array_equal(a[0], b[0]) and a[2] == b[2] and same(a[1], b[1]))
        per = {tag: {k: 1000.0 * v / max(n_views, 1) for k, v in c.items()} for tag, c in cpu.items()}
        A, B = per["before"], per["after"]
        ta, tb = sum(A.values()), sum(B.values())
        print(f"| {Path(folder).name} ({n_frames} frames, {len(plates)} cameras) | "
              + " | ".join(f"{A[k]:.2f} -> {B[k]:.2f}" for k in A)
              + f" | {ta:.2f} -> {tb:.2f} ({100.0 * (tb / ta - 1.0):+.1f} %) | {n_same} / {n_views} |", flush=True)
    print(f"\nCommand: python scripts/ab_views.py {' '.join(argv)}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
