"""End-to-end throughput of ``silmocap run``: frames per second, split by stage, against decoding alone.

On one rendered session (default ``/work/renders/bench4``: ``silmocap render mixed --cameras 4
--frames 300``, 640 x 480 mp4; rendered first if missing), in one run:

1. **decode alone**: a ``cv2.VideoCapture`` read loop over every camera's video, one after the other
   (the floor any pipeline on these files pays);
2. **``silmocap run``** in a child process (default options: 2 worker processes, robust torso,
   batches of 8), wall time from outside (process start to exit) and the run's own figure;
3. the **stages** of that run from its log's ``/metrics`` topic (``timings_s``: decode, segmentation,
   centre lines, encoding of masks / overlays, labelling, solver, log writing; ms per frame, summed
   over cameras, across processes; medians and means over frames);
4. if the run is below 30 frames/s, a **profile** (cProfile, the top functions by own time) of
   ``silmocap run --workers 1`` on the first ``--profile-frames`` frames, so every stage is in one
   process (imports and the centre-line code's JIT warm-up done before the profiler starts).

Wall times on shared cores include waiting for a core, so CPU times are reported beside them: the
whole run's (user + system of the run and its workers, from ``getrusage``), hence the frame rate the
run would reach if the machine's cores were all its own, and each stage's (``/metrics`` ``cpu_s``).
``--baseline DIR`` runs another checkout alternately with this one (before / after in one run).

Run: ``python -m bench throughput [--session=DIR] [--workers=2] [--profile-frames=90] [--baseline=DIR] [--repeat=N]``.
"""
from __future__ import annotations

import argparse
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

DEFAULT_SESSION = Path("/work/renders/bench4")
STAGES = ("decode", "segmentation", "centerline", "encode", "label", "solve", "log")
_VIDEO_EXT = (".mp4", ".avi", ".mkv", ".mov")


def _python() -> str:
    return sys.executable


def ensure_session(path: Path, *, cameras: int = 4, frames: int = 300, size: str = "640x480") -> None:
    """Render the benchmark session if it is not there (``silmocap render mixed``)."""
    if (path / "calibration.toml").exists():
        return
    print(f"(rendering {path}: mixed, {cameras} cameras, {frames} frames, {size})", file=sys.stderr, flush=True)
    subprocess.run([_python(), "-m", "pipeline.cli", "-q", "render", "mixed", "-o", str(path), "--cameras", str(cameras),
                    "--frames", str(frames), "--size", size], check=True)


def videos_of(session: Path) -> list[Path]:
    vids = sorted(p for p in (session / "videos").iterdir() if p.suffix.lower() in _VIDEO_EXT)
    if not vids:
        raise SystemExit(f"{session}/videos holds no video (this benchmark reads mp4 sessions)")
    return vids


def decode_alone(videos: list[Path]) -> tuple[int, float]:
    """Frames per camera and wall seconds of reading every video in turn with ``cv2.VideoCapture``."""
    import cv2

    counts = []
    t0 = time.perf_counter()
    for v in videos:
        cap = cv2.VideoCapture(str(v))
        n = 0
        while True:
            ok, _ = cap.read()
            if not ok:
                break
            n += 1
        cap.release()
        counts.append(n)
    return min(counts), time.perf_counter() - t0


def run_pipeline(session: Path, out: Path, *, workers: int, timeout_s: float, extra: "list[str]" = (),
                 tree: "Path | None" = None) -> tuple[float, float, str]:
    """Wall seconds, CPU seconds (user + system of the run and its worker processes) and stdout of
    ``silmocap run`` in a child process (killed after ``timeout_s``).

    ``tree``: another checkout to run instead of this one (its ``pipeline`` package is imported:
    the child's working directory comes first on ``sys.path``, and spawned workers inherit it).
    """
    import resource

    cmd = [_python(), "-m", "pipeline.cli", "run", str(session), "-o", str(out), "--force", "--workers", str(workers), *extra]
    env = dict(os.environ, TQDM_DISABLE="1")
    if tree is not None:
        env["PYTHONPATH"] = str(tree)
    r0 = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout_s, env=env, cwd=str(tree) if tree else None)
    wall = time.perf_counter() - t0
    r1 = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (r1.ru_utime - r0.ru_utime) + (r1.ru_stime - r0.ru_stime)
    if proc.returncode != 0:
        raise SystemExit(f"silmocap run failed ({proc.returncode}): {proc.stderr.strip().splitlines()[-1:]}")
    return wall, cpu, proc.stdout


def stage_times(log: Path, key: str = "timings_s") -> tuple[int, dict[str, tuple[float, float]]]:
    """Frames in the log and ``stage -> (median, mean)`` seconds per frame from ``/metrics`` ``key``
    (``timings_s``: wall; ``cpu_s``: CPU)."""
    from pipeline.logread import read_log

    contents = read_log(log)
    found = contents.metrics.matching(key)
    out = {}
    for name_key, values in found.items():
        if not name_key.startswith(key + "."):
            continue
        name = name_key.split(".", 1)[1]
        v = np.asarray(values, float)
        v = v[np.isfinite(v)]
        if v.size:
            out[name] = (float(np.median(v)), float(np.mean(v)))
    return contents.poses.n_frames, out


def profile_run(session: Path, out: Path, frames: int, top: int, timeout_s: float) -> str:
    """cProfile's top ``top`` functions (own time) of ``silmocap run --workers 1`` on ``frames`` frames."""
    code = (
        "import cProfile, pstats, io, sys\n"
        "from pipeline.cli import main\n"
        "import pipeline.commands.run, pipeline.log, pipeline.runner, segmentation, centerline, solver.solve\n"
        "from pipeline.session import load_session\n"
        "from pipeline.stages import warm_up\n"
        # The skeleton code's numba JIT compiles on first use (seconds): done before profiling.
        f"warm_up(load_session({str(session)!r}))\n"
        "pr = cProfile.Profile()\n"
        f"pr.enable(); main(['-q', 'run', {str(session)!r}, '-o', {str(out)!r}, '--force', '--workers', '1', "
        f"'--frames', '0:{frames}']); pr.disable()\n"
        "s = io.StringIO(); st = pstats.Stats(pr, stream=s); st.sort_stats('tottime').print_stats(" + str(top) + ")\n"
        "print(s.getvalue())\n"
    )
    proc = subprocess.run([_python(), "-c", code], capture_output=True, text=True, timeout=timeout_s,
                          env=dict(os.environ, TQDM_DISABLE="1"))
    if proc.returncode != 0:
        return f"(profile failed: {proc.stderr.strip().splitlines()[-1:]})"
    lines = proc.stdout.splitlines()
    start = next((i for i, l in enumerate(lines) if l.strip().startswith("ncalls")), 0)
    total = next((l.strip() for l in lines if "function calls" in l), "")
    return "\n".join([total, ""] + lines[start:start + top + 1])


def main(argv: list[str]) -> None:
    p = argparse.ArgumentParser(prog="python -m bench throughput", description=__doc__.splitlines()[0])
    p.add_argument("--session", type=Path, default=DEFAULT_SESSION)
    p.add_argument("--workers", type=int, default=2, help="worker processes of the run (its default: 2)")
    p.add_argument("--profile-frames", type=int, default=90, help="frames profiled with --workers 1 (0 = no profile)")
    p.add_argument("--timeout", type=float, default=900.0, help="seconds before a run is killed")
    p.add_argument("--baseline", type=Path, default=None,
                   help="another checkout (e.g. an older commit's tree) run alternately with this one, for before/after")
    p.add_argument("--repeat", type=int, default=1, help="runs of each variant, alternated (medians reported)")
    args = p.parse_args(argv)
    ensure_session(args.session)
    vids = videos_of(args.session)
    n_dec, t_dec = decode_alone(vids)
    variants: list[tuple[str, "Path | None"]] = []
    if args.baseline is not None:
        variants.append((f"baseline `{args.baseline}`", args.baseline.resolve()))
    variants.append(("this tree", None))
    results: dict[str, dict] = {name: {"wall": [], "cpu": [], "n": 0, "wall_st": {}, "cpu_st": {}, "line": ""} for name, _ in variants}
    with tempfile.TemporaryDirectory() as tmp:
        for r in range(max(1, args.repeat)):
            for name, tree in variants:
                log = Path(tmp) / f"bench{r}_{len(results[name]['wall'])}.mcap"
                wall, cpu, stdout = run_pipeline(args.session, log, workers=args.workers, timeout_s=args.timeout, tree=tree)
                n, wall_st = stage_times(log, "timings_s")
                _, cpu_st = stage_times(log, "cpu_s")
                res = results[name]
                res["wall"].append(wall)
                res["cpu"].append(cpu)
                res["n"] = n
                for k, v in wall_st.items():
                    res["wall_st"].setdefault(k, []).append(v[0])
                for k, v in cpu_st.items():
                    res["cpu_st"].setdefault(k, []).append(v[0])
                res["line"] = " ".join(stdout.strip().splitlines()[:1])
        mine = results["this tree"]
        fps = mine["n"] / float(np.median(mine["wall"]))
        prof = ""
        if fps < 30 and args.profile_frames > 0:
            prof = profile_run(args.session, Path(tmp) / "profile.mcap", min(args.profile_frames, mine["n"]), 18, args.timeout)
    cores = os.cpu_count() or 1
    dec_fps = n_dec / t_dec
    print(f"| what | frames | wall (s, median) | frames / s ({len(vids)} cameras) | CPU s / frame (all processes) | "
          f"frames / s if the {cores} cores were free (CPU-bound) |")
    print("| --- | --- | --- | --- | --- | --- |")
    print(f"| decode alone (cv2.VideoCapture read loop, cameras in turn) | {n_dec} | {t_dec:.1f} | {dec_fps:.1f} | | |")
    for name, _ in variants:
        res = results[name]
        w, c, n = float(np.median(res["wall"])), float(np.median(res["cpu"])), res["n"]
        print(f"| `silmocap run --workers {args.workers}`, {name} ({len(res['wall'])} run(s)) | {n} | {w:.1f} | {n / w:.2f} | "
              f"{1e3 * c / n:.0f} ms | {cores * n / c:.1f} |")
    print(f"| ratio run (this tree) / decode alone | | | {fps / dec_fps:.3f} ({dec_fps / fps:.0f}x slower) | | |")
    print()
    head = "| stage |" + "".join(f" {name}: wall ms | {name}: CPU ms |" for name, _ in variants)
    print(head)
    print("| --- |" + " --- | --- |" * len(variants))
    names = list(STAGES) + sorted(set().union(*(set(r["wall_st"]) | set(r["cpu_st"]) for r in results.values())) - set(STAGES))
    for stage in names:
        row = f"| {stage} |"
        for name, _ in variants:
            res = results[name]
            w = res["wall_st"].get(stage)
            c = res["cpu_st"].get(stage)
            row += f" {1e3 * float(np.median(w)):.1f} |" if w else " |"
            row += f" {1e3 * float(np.median(c)):.1f} |" if c else " n/a |"
        print(row)
    print()
    print("Per-frame medians over the log's `/metrics` (`timings_s` wall, `cpu_s` CPU of the thread doing the work), "
          "summed over cameras; decode, segmentation, centerline and encode run in the worker processes (decode in "
          "threads ahead of use, so `decode` is only the wait for a decoded frame; its CPU is in the whole-run figure); "
          "label (with the receiving of the views), solve and log in the main process. The runs' own lines: "
          + "; ".join(f"{name}: {results[name]['line']}" for name, _ in variants))
    if prof:
        print(f"\nProfile of `silmocap run --workers 1 --frames 0:{min(args.profile_frames, mine['n'])}` (cProfile, top functions by own time):\n")
        print("```\n" + prof + "\n```")
    cmd = "python -m bench throughput" + (" " + " ".join(argv) if argv else "")
    print(f"\nCommand: `{cmd}`")
    print(f"Session {args.session} ({len(vids)} cameras); {cores} cores shared with other work (load average at the end "
          f"{os.getloadavg()[0]:.1f}); Python {platform.python_version()}.")


if __name__ == "__main__":
    main(sys.argv[1:])
