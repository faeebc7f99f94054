"""Rendering speed: frames of a 4-camera 640x480 sequence per second, split by stage.

Stages: ray casting (primary, shadow and self-shadow rays, open3d), shading (normals, colours,
Lambert, the shadow's darkening), compose (flicker and noise), encoding (mp4v video + 1-bit mask
PNGs). Set-up (subject, motion, rig fit, room textures, background plates) is reported apart.
Median of a few runs.
"""
from __future__ import annotations

import tempfile
import time
from pathlib import Path

import cv2
import numpy as np


def _run(n_frames: int, seed: int, size: tuple[int, int], n_cameras: int) -> dict[str, float]:
    from data_tools.raycast import Effects, Renderer
    from data_tools.session_render import RenderOptions, plan_session

    t0 = time.perf_counter()
    plan = plan_session(RenderOptions(scenario="mixed", n_cameras=n_cameras, n_frames=n_frames, size=size, seed=seed))
    t1 = time.perf_counter()
    ren = Renderer(plan.rig, plan.room, Effects(), plan.noise_rng)
    t2 = time.perf_counter()
    fig = plan.figure
    colours = fig.palette()[fig.colour_index]
    encode = 0.0
    with tempfile.TemporaryDirectory() as tmp:
        writers = [cv2.VideoWriter(str(Path(tmp) / f"{c.name}.mp4"), cv2.VideoWriter_fourcc(*"mp4v"), 30.0, c.size)
                   for c in plan.rig.cameras]
        loop0, cpu0 = time.perf_counter(), time.process_time()
        for f in range(n_frames):
            v, n = fig.vertices(plan.driver_rot[f], plan.driver_origin[f])
            views = ren.render(v, n, fig.triangles, colours, fig.part_starts)
            e0 = time.perf_counter()
            for c, (wr, rv) in enumerate(zip(writers, views)):
                wr.write(rv.image)
                cv2.imwrite(str(Path(tmp) / f"m{c}_{f:06d}.png"), rv.mask.astype(np.uint8) * 255,
                            [cv2.IMWRITE_PNG_BILEVEL, 1, cv2.IMWRITE_PNG_COMPRESSION, 9])
            encode += time.perf_counter() - e0
        for wr in writers:
            wr.release()
        loop, cpu = time.perf_counter() - loop0, time.process_time() - cpu0
    t = ren.times
    return {"plan_s": t1 - t0, "plates_s": t2 - t1, "fps": n_frames / loop, "raycast_ms": 1e3 * t.raycast / n_frames,
            "shading_ms": 1e3 * t.shading / n_frames, "compose_ms": 1e3 * t.compose / n_frames,
            "encode_ms": 1e3 * encode / n_frames, "total_ms": 1e3 * loop / n_frames,
            "cpu_ms": 1e3 * cpu / n_frames}


def main(argv: list[str]) -> None:
    runs = 3
    n_frames = 30 if "--quick" not in argv else 10
    rows = {}
    for cams, size in ((4, (640, 480)), (8, (640, 480)), (4, (1280, 960))):
        res = [_run(n_frames, seed, size, cams) for seed in range(runs)]
        rows[(cams, size)] = {k: float(np.median([r[k] for r in res])) for k in res[0]}
    print(f"Median of {runs} runs (seeds 0-{runs - 1}), `mixed`, {n_frames} frames, all effects on, mp4v.\n")
    print("| cameras | size | sequence frames/s | per frame: ray casting | shading | noise+flicker | encoding | total (wall) | CPU time | set-up: plan | plates |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |")
    for (cams, size), r in rows.items():
        print(f"| {cams} | {size[0]}x{size[1]} | {r['fps']:.1f} | {r['raycast_ms']:.0f} ms | {r['shading_ms']:.0f} ms | "
              f"{r['compose_ms']:.0f} ms | {r['encode_ms']:.0f} ms | {r['total_ms']:.0f} ms | {r['cpu_ms']:.0f} ms | "
              f"{r['plan_s']:.1f} s | {r['plates_s']:.1f} s |")
    print("\nStage times are wall-clock (ray casting uses both cores); CPU time sums both cores' work per frame,"
          "\nso on an otherwise idle machine the rate is at least 1000 / CPU-ms frames/s: "
          + ", ".join(f"{c} x {s[0]}x{s[1]}: >= {1e3 / r['cpu_ms']:.1f}" for (c, s), r in rows.items()) + "."
          "\nThe machine is shared while this runs: `uptime` load at the start was "
          f"{__import__('os').getloadavg()[0]:.1f} on {__import__('os').cpu_count()} cores.")
    print("\ncommand: python -m bench render")
