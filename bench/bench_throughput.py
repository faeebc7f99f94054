"""End-to-end throughput of ``silmocap run``: frames per second, CPU per frame, stages, against decoding alone.

On one rendered session (default ``/work/renders/bench4``: ``silmocap render mixed --cameras 4
--frames 300``, 640 x 480 mp4; rendered first if missing), in one run:

1. **decode alone**: a ``cv2.VideoCapture`` read loop over every camera's video, one after the other
   (the floor any pipeline on these files pays), its wall and CPU time;
2. **``silmocap run``** in a child process (default options: 2 worker processes, robust torso), wall
   time from outside (process start to exit), and the CPU of the whole run (user + system of the
   run and its workers: ``getrusage(RUSAGE_CHILDREN)``); also a **1-frame run**, whose CPU is the
   start-up (imports, workers, JIT warm-up), so that the steady state per frame is
   ``(CPU(N frames) - CPU(1 frame)) / (N - 1)``;
3. from the CPU, the frame rate **if the run had the machine's cores to itself** ("CPU-bound"):
   ``cores x frames / CPU`` for the whole run, ``cores / steady CPU per frame`` for a long one, and
   the bound set by the busiest process (the main process's or a worker's CPU per frame: one
   process cannot use more than one core) from the run's closing line;
4. the **stages** of that run from its log's ``/metrics`` (``cpu_s``: CPU of the thread doing the
   work, means over frames; ``timings_s``: wall, medians), ms per frame summed over cameras;
5. a **CPU profile** (cProfile timed with ``time.thread_time``, so waiting for a core is not
   counted) of ``silmocap run --workers 1`` on the first ``--profile-frames`` frames (every stage in
   one thread; imports and the JIT warm-up done before the profiler starts), as the top functions
   by own time and as own time summed by area (a library call's time goes to the project code that
   called it).

The machine's cores are shared with other work, so wall times include waiting for a core: the
CPU-bound figures are the ones to compare between runs. ``--baseline DIR`` (repeatable) runs other
checkouts alternately with this one (before / after in one run, the same load on both).

Run: ``python -m bench throughput [--session=DIR] [--workers=2] [--profile-frames=60] [--baseline=DIR ...] [--repeat=N]``.
"""
from __future__ import annotations

import argparse
import os
import platform
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

DEFAULT_SESSION = Path("/work/renders/bench4")
STAGES = ("decode", "segmentation", "centerline", "encode", "label", "solve", "log")
_VIDEO_EXT = (".mp4", ".avi", ".mkv", ".mov")
_CPU_LINE = re.compile(r"main process ([0-9.]+), worker processes ([0-9.]+)")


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


def decode_alone(videos: list[Path]) -> tuple[int, float, float]:
    """Frames per camera, wall seconds and CPU seconds (this process, all threads) of reading every
    video in turn with ``cv2.VideoCapture``."""
    import resource

    import cv2

    counts = []
    r0 = resource.getrusage(resource.RUSAGE_SELF)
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
    wall = time.perf_counter() - t0
    r1 = resource.getrusage(resource.RUSAGE_SELF)
    return min(counts), wall, (r1.ru_utime - r0.ru_utime) + (r1.ru_stime - r0.ru_stime)


def run_pipeline(session: Path, out: Path, *, workers: int, timeout_s: float, extra: "list[str]" = (),
                 tree: "Path | None" = None) -> tuple[float, float, str]:
    """Wall seconds, CPU seconds (user + system of the run and its worker processes) and stdout of
    ``silmocap run`` in a child process (killed after ``timeout_s``).

    ``tree``: another checkout to run instead of this one (its ``pipeline`` package is imported:
    the child's working directory comes first on ``sys.path``, and its workers inherit it).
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


# -- the CPU profile ------------------------------------------------------------------------------------
_PROFILE_CODE = """
import cProfile, marshal, sys, time
from pipeline.cli import main
import pipeline.commands.run, pipeline.log, pipeline.runner, segmentation, centerline, solver
from pipeline.session import load_session
from pipeline.stages import warm_up
session, out, frames, dump = sys.argv[1:5]
warm_up(load_session(session))  # the JIT compilation (if any) is start-up, not per frame
pr = cProfile.Profile(time.thread_time)
pr.enable()
main(['-q', 'run', session, '-o', out, '--force', '--workers', '1', '--frames', '0:' + frames])
pr.disable()
pr.dump_stats(dump)
"""

_AREAS = (  # (substring of the file name, area); the first match wins
    ("/segmentation/", "segmentation (`segmentation/`)"),
    ("/centerline/label", "labeller (`centerline/label.py`)"),
    ("/centerline/", "centre lines (`centerline/` but the labeller)"),
    ("/solver/camera", "camera model (`solver/camera.py`: undistortion, projection; called by the labeller, centre lines, solver, log)"),
    ("/solver/", "solver (`solver/`)"),
    ("/pipeline/log", "log writing (`pipeline/log.py`)"),
    ("/pipeline/", "pipeline glue (`pipeline/`)"),
)


def _area(filename: str) -> "str | None":
    """The project area of a function's file; None for libraries, the standard library and built-ins
    (their time goes to the project code that called them)."""
    if "site-packages" in filename or filename.startswith(("~", "<")):
        return None
    for key, name in _AREAS:
        if key in filename:
            return name
    return None


def profile_by_area(stats) -> dict[str, float]:
    """Own time (s) summed by project area; a library function hands its own time to its callers in
    proportion to the time spent in it from each (up to 8 levels): skan's time is the centre lines',
    OpenCV's the segmentation's or the centre lines', numpy's whoever called it."""
    table = stats.stats  # (file, line, name) -> (cc, nc, tt, ct, callers)
    out: dict[str, float] = {}

    def give(func, seconds: float, depth: int) -> None:
        area = _area(func[0])
        callers = table.get(func, (0, 0, 0.0, 0.0, {}))[4]
        if area is None and callers and depth < 8:
            weights = {c: max(v[3], 0.0) for c, v in callers.items()}  # cumulative time from that caller
            total = sum(weights.values())
            if total > 0:
                for c, w in weights.items():
                    give(c, seconds * w / total, depth + 1)
                return
        name = area or "other (libraries called from outside the project, imports)"
        out[name] = out.get(name, 0.0) + seconds

    for func, (_cc, _nc, tt, _ct, _callers) in table.items():
        if tt > 0:
            give(func, tt, 0)
    return out


def profile_run(session: Path, tmp: Path, frames: int, top: int, timeout_s: float, tree: "Path | None" = None) -> str:
    """A markdown section: the CPU profile of ``silmocap run --workers 1`` on ``frames`` frames."""
    import io
    import pstats

    dump = tmp / "profile.pstats"
    env = dict(os.environ, TQDM_DISABLE="1")
    if tree is not None:
        env["PYTHONPATH"] = str(tree)
    proc = subprocess.run([_python(), "-c", _PROFILE_CODE, str(session), str(tmp / "profile.mcap"), str(frames), str(dump)],
                          capture_output=True, text=True, timeout=timeout_s, env=env, cwd=str(tree) if tree else None)
    if proc.returncode != 0 or not dump.exists():
        return f"(profile failed: {proc.stderr.strip().splitlines()[-1:]})"
    s = io.StringIO()
    st = pstats.Stats(str(dump), stream=s)
    total = sum(v[2] for v in st.stats.values())
    areas = profile_by_area(st)
    lines = [f"CPU profile of `silmocap run --workers 1 --frames 0:{frames}` (cProfile timed by `time.thread_time`: "
             f"the CPU of the thread doing every stage; {total:.2f} s = {1e3 * total / frames:.1f} ms per frame with "
             "the profiler's overhead; decoding runs in other threads and is not in it):", "",
             "| area | CPU ms / frame | share |", "| --- | --- | --- |"]
    for name, sec in sorted(areas.items(), key=lambda kv: -kv[1]):
        lines.append(f"| {name} | {1e3 * sec / frames:.1f} | {100 * sec / total:.0f} % |")
    st.sort_stats("tottime").print_stats(top)
    text = s.getvalue().splitlines()
    start = next((i for i, line in enumerate(text) if line.strip().startswith("ncalls")), 0)
    head = next((line.strip() for line in text if "function calls" in line), "")
    lines += ["", "Top functions by own CPU time:", "", "```", head, ""]
    lines += [re.sub(r"/\S*/site-packages/", "", line) for line in text[start:start + top + 1]]
    lines.append("```")
    return "\n".join(lines)


def _median(values: list) -> float:
    return float(np.median(values)) if values else float("nan")


def main(argv: list[str]) -> None:
    p = argparse.ArgumentParser(prog="python -m bench throughput", description=__doc__.splitlines()[0])
    p.add_argument("--session", type=Path, default=DEFAULT_SESSION)
    p.add_argument("--workers", type=int, default=2, help="worker processes of the run (its default: 2)")
    p.add_argument("--profile-frames", type=int, default=60, help="frames profiled with --workers 1 (0 = no profile)")
    p.add_argument("--timeout", type=float, default=900.0, help="seconds before a run is killed")
    p.add_argument("--baseline", type=Path, action="append", default=[],
                   help="another checkout (e.g. an older commit's tree) run alternately with this one; repeatable")
    p.add_argument("--repeat", type=int, default=1, help="runs of each variant, alternated (medians reported)")
    args = p.parse_args(argv)
    ensure_session(args.session)
    vids = videos_of(args.session)
    cores = os.cpu_count() or 1
    load_start = os.getloadavg()[0]
    decodes = [decode_alone(vids)]
    variants: list[tuple[str, "Path | None"]] = [(f"baseline `{b}`", b.resolve()) for b in args.baseline]
    variants.append(("this tree", None))
    results: dict[str, dict] = {name: {"wall": [], "cpu": [], "wall1": [], "cpu1": [], "main": [], "workers": [],
                                       "main1": [], "workers1": [], "n": 0, "ratio": [],
                                       "wall_st": {}, "cpu_st": {}, "line": ""} for name, _ in variants}
    t_bench = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        for r in range(max(1, args.repeat)):
            for name, tree in variants:
                res = results[name]
                log = Path(tmp) / f"bench{r}.mcap"
                # Decoding alone again before every run: CPU time per unit of work grows with the
                # machine's load (shared caches and cores), so each run is also given relative to a
                # decode measured next to it.
                decodes.append(decode_alone(vids))
                dec_ms_here = 1e3 * decodes[-1][2] / decodes[-1][0]
                wall1, cpu1, stdout1 = run_pipeline(args.session, log, workers=args.workers, timeout_s=args.timeout, tree=tree,
                                                    extra=["--frames", "0:1"])
                wall, cpu, stdout = run_pipeline(args.session, log, workers=args.workers, timeout_s=args.timeout, tree=tree)
                n, wall_st = stage_times(log, "timings_s")
                _, cpu_st = stage_times(log, "cpu_s")
                res["wall"].append(wall)
                res["cpu"].append(cpu)
                res["wall1"].append(wall1)
                res["cpu1"].append(cpu1)
                res["n"] = n
                res["ratio"].append(1e3 * cpu / n / dec_ms_here)
                m, m1 = _CPU_LINE.search(stdout), _CPU_LINE.search(stdout1)
                if m and m1:
                    res["main"].append(float(m.group(1)))
                    res["workers"].append(float(m.group(2)))
                    res["main1"].append(float(m1.group(1)))
                    res["workers1"].append(float(m1.group(2)))
                for k, v in wall_st.items():
                    res["wall_st"].setdefault(k, []).append(v[0])
                for k, v in cpu_st.items():
                    # Means, not medians: their sum is comparable with the whole run's CPU per frame.
                    res["cpu_st"].setdefault(k, []).append(v[1])
                res["line"] = " ".join(stdout.strip().splitlines()[:1])
        prof = ""
        if args.profile_frames > 0:
            prof = profile_run(args.session, Path(tmp), min(args.profile_frames, results["this tree"]["n"]), 18, args.timeout)
    wall_bench = time.perf_counter() - t_bench

    n_dec = decodes[0][0]
    t_dec = _median([d[1] for d in decodes])
    c_dec = _median([d[2] for d in decodes])
    dec_fps = n_dec / t_dec
    dec_ms = 1e3 * c_dec / n_dec
    print(f"| what | frames | wall (s, median) | frames / s ({len(vids)} cameras, wall) | CPU s, whole run (all processes) | "
          f"CPU ms / frame | start-up CPU s (1-frame run) | steady CPU ms / frame | frames / s CPU-bound on {cores} free cores "
          "(whole run / steady) |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- | --- |")
    print(f"| decode alone (cv2.VideoCapture read loop, cameras in turn; {len(decodes)} runs) | {n_dec} | {t_dec:.1f} | {dec_fps:.0f} | {c_dec:.1f} | "
          f"{dec_ms:.1f} | | | {1e3 * cores / dec_ms:.0f} |")
    bounds = {}
    for name, _ in variants:
        res = results[name]
        n = res["n"]
        w, c, c1, w1 = _median(res["wall"]), _median(res["cpu"]), _median(res["cpu1"]), _median(res["wall1"])
        steady_ms = 1e3 * (c - c1) / max(n - 1, 1)
        bounds[name] = (cores * n / c, 1e3 * cores / steady_ms, steady_ms, c, c1, w, w1)
        print(f"| `silmocap run --workers {args.workers}`, {name} ({len(res['wall'])} run(s)) | {n} | {w:.1f} | {n / w:.2f} | "
              f"{c:.1f} | {1e3 * c / n:.0f} | {c1:.1f} ({w1:.1f} s wall) | {steady_ms:.0f} | "
              f"{bounds[name][0]:.1f} / {bounds[name][1]:.1f} |")
    mine = results["this tree"]
    fps = mine["n"] / _median(mine["wall"])
    print()
    print(f"Ratio to decoding alone (this tree): wall frame rate {fps / dec_fps:.3f} of decoding's ({dec_fps / fps:.0f}x slower); "
          f"CPU per frame {1e3 * _median(mine['cpu']) / mine['n'] / dec_ms:.0f}x decoding's ({dec_ms:.1f} ms, median of the decode runs). "
          "CPU per frame of the whole run over that of the decode run just before it (the load's inflation of CPU "
          "times mostly cancels): " + "; ".join(f"{name} {_median(results[name]['ratio']):.0f}x" for name, _ in variants) + ".")
    print()
    k = max(1, min(args.workers, len(vids)))
    print("| variant | start-up CPU s: main / workers (1-frame run) | steady CPU ms / frame: main process | "
          f"steady CPU ms / frame: {k} worker processes (sum) | busiest process (ms / frame) | steady frames / s bound: "
          f"min({cores} cores / steady CPU, 1 / busiest process) |")
    print("| --- | --- | --- | --- | --- | --- |")
    for name, _ in variants:
        res = results[name]
        n = res["n"]
        if not res["main"]:
            print(f"| {name} | n/a (its run does not print its processes' CPU) | | | | |")
            continue
        main_ms = 1e3 * (_median(res["main"]) - _median(res["main1"])) / max(n - 1, 1)
        work_ms = 1e3 * (_median(res["workers"]) - _median(res["workers1"])) / max(n - 1, 1)
        busiest = max(main_ms, work_ms / k)
        bound = min(bounds[name][1], 1e3 / busiest)
        print(f"| {name} | {_median(res['main1']):.1f} / {_median(res['workers1']):.1f} | {main_ms:.1f} | {work_ms:.1f} | "
              f"{busiest:.1f} ({'main' if main_ms >= work_ms / k else 'a worker'}) | {bound:.1f} |")
    print()
    head = "| stage |" + "".join(f" {name}: CPU ms | {name}: wall ms |" for name, _ in variants)
    print(head)
    print("| --- |" + " --- | --- |" * len(variants))
    names = list(STAGES) + sorted(set().union(*(set(r["wall_st"]) | set(r["cpu_st"]) for r in results.values())) - set(STAGES))
    for stage in names:
        row = f"| {stage} |"
        for name, _ in variants:
            res = results[name]
            c = res["cpu_st"].get(stage)
            w = res["wall_st"].get(stage)
            row += f" {1e3 * _median(c):.1f} |" if c else " n/a |"
            row += f" {1e3 * _median(w):.1f} |" if w else " |"
        print(row)
    row = "| sum of the stages |"
    for name, _ in variants:
        res = results[name]
        row += f" {sum(1e3 * _median(v) for v in res['cpu_st'].values()):.1f} | {sum(1e3 * _median(v) for v in res['wall_st'].values()):.1f} |"
    print(row)
    print()
    print(f"How the figures are derived. CPU = user + system time of the run's processes (`getrusage(RUSAGE_CHILDREN)` "
          f"around the child process, which waits for its workers), so waiting for a core on this shared machine is not "
          f"in it. *CPU-bound frames / s* = {cores} cores x frames / CPU: the rate if the run had the cores to itself and "
          f"kept them all busy (whole run: start-up included; steady: `(CPU(N frames) - CPU(1 frame)) / (N - 1)` per frame). "
          f"One process cannot use more than one core, hence the second table's bound by the busiest process (main: "
          f"labeller, solver, log; each of the {args.workers} workers: decoding, segmentation, centre lines of its cameras), "
          f"from the run's closing line. Stages: per-frame means of the log's `/metrics` `cpu_s` (CPU of the thread doing "
          f"the work; means, so that they add up to the whole run's CPU per frame) and medians of `timings_s` (wall), "
          f"summed over cameras; `label` includes receiving the views from the workers; "
          f"`decode` wall is only the wait for a decoded frame (its CPU is in the whole-run figure, ~{dec_ms:.1f} ms per frame "
          f"from the decode-alone row). The runs' own lines: "
          + "; ".join(f"{name}: {results[name]['line']}" for name, _ in variants))
    if prof:
        print()
        print(prof)
    cmd = "python -m bench throughput" + (" " + " ".join(argv) if argv else "")
    print(f"\nCommand: `{cmd}`")
    print(f"Session {args.session} ({len(vids)} cameras); {cores} cores shared with other work (load average "
          f"{load_start:.1f} at the start, {os.getloadavg()[0]:.1f} at the end, {wall_bench:.0f} s); Python {platform.python_version()}.")


if __name__ == "__main__":
    main(sys.argv[1:])
