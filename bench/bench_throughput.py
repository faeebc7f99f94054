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

Run: ``python -m bench throughput [--session=DIR] [--workers=2] [--profile-frames=90]``.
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


def run_pipeline(session: Path, out: Path, *, workers: int, timeout_s: float, extra: list[str] = ()) -> tuple[float, str]:
    """Wall seconds and stdout of ``silmocap run`` in a child process (killed after ``timeout_s``)."""
    cmd = [_python(), "-m", "pipeline.cli", "run", str(session), "-o", str(out), "--force", "--workers", str(workers), *extra]
    env = dict(os.environ, TQDM_DISABLE="1")
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout_s, env=env)
    wall = time.perf_counter() - t0
    if proc.returncode != 0:
        raise SystemExit(f"silmocap run failed ({proc.returncode}): {proc.stderr.strip().splitlines()[-1:]}")
    return wall, proc.stdout


def stage_times(log: Path) -> tuple[int, dict[str, tuple[float, float]]]:
    """Frames in the log and ``stage -> (median, mean)`` seconds per frame from ``/metrics``."""
    from pipeline.logread import read_log

    contents = read_log(log)
    found = contents.metrics.matching("timings_s")
    out = {}
    for key, values in found.items():
        name = key.split(".", 1)[1]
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
    args = p.parse_args(argv)
    ensure_session(args.session)
    vids = videos_of(args.session)
    n_dec, t_dec = decode_alone(vids)
    with tempfile.TemporaryDirectory() as tmp:
        log = Path(tmp) / "bench.mcap"
        wall, stdout = run_pipeline(args.session, log, workers=args.workers, timeout_s=args.timeout)
        n, stages = stage_times(log)
        prof = ""
        fps = n / wall
        if fps < 30 and args.profile_frames > 0:
            prof = profile_run(args.session, Path(tmp) / "profile.mcap", min(args.profile_frames, n), 18, args.timeout)
    dec_fps = n_dec / t_dec
    print(f"| what | frames | wall (s) | frames / s ({len(vids)} cameras) |")
    print("| --- | --- | --- | --- |")
    print(f"| decode alone (cv2.VideoCapture read loop, cameras in turn) | {n_dec} | {t_dec:.1f} | {dec_fps:.1f} |")
    print(f"| `silmocap run --workers {args.workers}` (child process, start to exit) | {n} | {wall:.1f} | {fps:.2f} |")
    print(f"| ratio run / decode alone | | | {fps / dec_fps:.3f} ({dec_fps / fps:.0f}x slower) |")
    print()
    print("| stage (from /metrics `timings_s`) | median ms / frame | mean ms / frame | share of the summed means |")
    print("| --- | --- | --- | --- |")
    total = sum(m for _, m in stages.values())
    for name in list(STAGES) + sorted(set(stages) - set(STAGES)):
        if name in stages:
            med, mean = stages[name]
            print(f"| {name} | {1e3 * med:.1f} | {1e3 * mean:.1f} | {100 * mean / total:.0f} % |")
    print(f"| sum (CPU across {args.workers} worker processes + the main one) | | {1e3 * total:.1f} | 100 % |")
    print()
    print("Stage times are summed over cameras; decode, segmentation, centerline and encode run in the worker processes "
          "(decode in threads ahead of use, so `decode` is only the wait for a decoded frame); label, solve and log in the "
          "main process. The run's own line: " + " ".join(stdout.strip().splitlines()[:1]))
    if prof:
        print(f"\nProfile of `silmocap run --workers 1 --frames 0:{min(args.profile_frames, n)}` (cProfile, top functions by own time):\n")
        print("```\n" + prof + "\n```")
    cmd = "python -m bench throughput" + (" " + " ".join(argv) if argv else "")
    print(f"\nCommand: `{cmd}`")
    print(f"Session {args.session} ({len(vids)} cameras); {os.cpu_count()} cores shared with other work; "
          f"Python {platform.python_version()}.")


if __name__ == "__main__":
    main(sys.argv[1:])
