"""Rendering speed: frames of a 4-camera 640x480 sequence per second, split by stage.

Stages: ray casting (primary, shadow, self-shadow and edge rays, open3d), shading (coverage,
normals, colours, Lambert, shadow rays' set-up), compose (assembly, antialiasing, flicker, noise),
encoding (mp4v video + 1-bit mask PNGs, on the session writer's background thread, overlapping the
rendering). Set-up (subject, motion, rig fit, room textures, background plates) is reported apart.
Median of a few runs.
"""
from __future__ import annotations

import tempfile
import time
from pathlib import Path

import numpy as np


def _run(n_frames: int, seed: int, size: tuple[int, int], n_cameras: int) -> dict[str, float]:
    from data_tools.raycast import Effects, Renderer
    from data_tools.session_render import FrameWriter, RenderOptions, plan_session

    t0 = time.perf_counter()
    plan = plan_session(RenderOptions(scenario="mixed", n_cameras=n_cameras, n_frames=n_frames, size=size, seed=seed))
    t1 = time.perf_counter()
    ren = Renderer(plan.rig, plan.room, Effects(), plan.noise_rng)
    t2 = time.perf_counter()
    fig = plan.figure
    colours = fig.palette()[fig.colour_index]
    with tempfile.TemporaryDirectory() as tmp:
        loop0, cpu0 = time.perf_counter(), time.process_time()
        # The session writer: video + 1-bit mask PNGs on a background thread, as `silmocap render`.
        with FrameWriter(Path(tmp), plan.rig, 30.0, "mp4") as writer:
            for f in range(n_frames):
                v, n = fig.vertices(plan.driver_rot[f], plan.driver_origin[f])
                writer.put(f, ren.render(v, n, fig.triangles, colours, fig.part_starts))
        loop, cpu = time.perf_counter() - loop0, time.process_time() - cpu0
        encode = writer.busy_s
    t = ren.times
    return {"plan_s": t1 - t0, "plates_s": t2 - t1, "fps": n_frames / loop, "raycast_ms": 1e3 * t.raycast / n_frames,
            "shading_ms": 1e3 * t.shading / n_frames, "compose_ms": 1e3 * t.compose / n_frames,
            "encode_ms": 1e3 * encode / n_frames, "total_ms": 1e3 * loop / n_frames,
            "cpu_ms": 1e3 * cpu / n_frames}


OPTIONS = ("quick",)  # what main() reads; python -m bench refuses others


def main(argv: list[str]) -> None:
    import os

    load_start = os.getloadavg()[0]
    quick = "--quick" in argv  # one short run of the first configuration (a smoke test)
    runs = 1 if quick else 3
    n_frames = 10 if quick else 30
    configs = ((4, (640, 480)), (8, (640, 480)), (4, (1280, 960)))
    rows = {}
    for cams, size in configs[:1] if quick else configs:
        res = [_run(n_frames, seed, size, cams) for seed in range(runs)]
        rows[(cams, size)] = {k: float(np.median([r[k] for r in res])) for k in res[0]}
    print(f"Median of {runs} run(s) (seeds 0-{runs - 1}), `mixed`, {n_frames} frames, all effects on, mp4v.\n")
    print("| cameras | size | sequence frames/s | per frame: ray casting | shading | compose | encoding (thread) | total (wall) | CPU time | set-up: plan | plates |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |")
    for (cams, size), r in rows.items():
        print(f"| {cams} | {size[0]}x{size[1]} | {r['fps']:.1f} | {r['raycast_ms']:.0f} ms | {r['shading_ms']:.0f} ms | "
              f"{r['compose_ms']:.0f} ms | {r['encode_ms']:.0f} ms | {r['total_ms']:.0f} ms | {r['cpu_ms']:.0f} ms | "
              f"{r['plan_s']:.1f} s | {r['plates_s']:.1f} s |")
    print("\nStage times are wall-clock (ray casting uses both cores); CPU time sums both cores' work per frame,"
          "\nso on an otherwise idle machine the rate is at least 1000 / CPU-ms frames/s: "
          + ", ".join(f"{c} x {s[0]}x{s[1]}: >= {1e3 / r['cpu_ms']:.1f}" for (c, s), r in rows.items()) + "."
          "\nThe machine may be shared while this runs: load average "
          f"{load_start:.1f} at the start, {os.getloadavg()[0]:.1f} at the end, on {os.cpu_count()} cores.")
    print("\ncommand: python -m bench render")
