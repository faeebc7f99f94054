"""Peak memory of ``silmocap run``: a long session against a short one (memory must not grow with length).

Both runs read the *same* rendered session (default ``/work/renders/mem3000``: ``silmocap render
mixed --cameras 4 --frames 3000 --size 320x240``, rendered first if missing; 320 x 240 because
rendering and running 3,000 frames at 640 x 480 takes too long on 2 shared cores): the short run
processes its first ``--short`` frames (``--frames 0:300``), the long one all of them. Each run is
a child process; two figures per run:

- ``ru_maxrss``: ``resource.getrusage(RUSAGE_CHILDREN).ru_maxrss`` read by a fresh wrapper process
  after the run: the peak resident set of the *largest single* process of the run (main or a worker);
- tree peak: the largest sum of ``VmRSS`` over the run's process tree (main + workers), sampled
  from ``/proc`` every 0.2 s (Linux only; may miss short spikes). Forked workers share the main
  process's pages until either writes them, and VmRSS counts a shared page in every process, so
  the tree's **PSS** (``/proc/PID/smaps_rollup``: each shared page divided among its sharers) is
  sampled beside it: the memory the run really occupies.

Run: ``python -m bench memory [--session=DIR] [--short=300] [--workers=2]``.
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

DEFAULT_SESSION = Path("/work/renders/mem3000")

# A wrapper run as its own process, so RUSAGE_CHILDREN covers this one run only.
_WRAPPER = """
import json, resource, subprocess, sys, time
t0 = time.perf_counter()
proc = subprocess.run(sys.argv[1:], capture_output=True, text=True)
wall = time.perf_counter() - t0
ru = resource.getrusage(resource.RUSAGE_CHILDREN)
print(json.dumps({"rc": proc.returncode, "maxrss_kib": ru.ru_maxrss, "wall_s": wall,
                  "stderr": proc.stderr[-400:], "stdout": proc.stdout[-400:]}))
"""


def _pss_kib(pid: int) -> int:
    """Proportional set size (KiB) of one process (0 if unreadable)."""
    try:
        with open(f"/proc/{pid}/smaps_rollup") as f:
            for line in f:
                if line.startswith("Pss:"):
                    return int(line.split()[1])
    except (OSError, ValueError):
        pass
    return 0


def _tree_rss_kib(root: int) -> "tuple[int, int]":
    """Summed VmRSS and PSS (KiB) of ``root`` and all its descendants, from /proc."""
    children: dict[int, list[int]] = {}
    rss: dict[int, int] = {}
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        try:
            with open(f"/proc/{entry}/status") as f:
                ppid, kib = None, 0
                for line in f:
                    if line.startswith("PPid:"):
                        ppid = int(line.split()[1])
                    elif line.startswith("VmRSS:"):
                        kib = int(line.split()[1])
        except (OSError, ValueError):
            continue
        pid = int(entry)
        rss[pid] = kib
        if ppid is not None:
            children.setdefault(ppid, []).append(pid)
    total, pss, stack = 0, 0, [root]
    while stack:
        pid = stack.pop()
        total += rss.get(pid, 0)
        pss += _pss_kib(pid)
        stack.extend(children.get(pid, []))
    return total, pss


def measure(cmd: list[str], timeout_s: float) -> dict:
    """Run ``cmd`` under the wrapper; its ru_maxrss (KiB), wall time and the sampled tree peak (KiB)."""
    wrapper = subprocess.Popen([sys.executable, "-c", _WRAPPER, *cmd], stdout=subprocess.PIPE, text=True,
                               env=dict(os.environ, TQDM_DISABLE="1"))
    peak = [0, 0]
    done = threading.Event()

    def sample() -> None:
        while not done.is_set():
            try:
                rss, pss = _tree_rss_kib(wrapper.pid)
                peak[0], peak[1] = max(peak[0], rss), max(peak[1], pss)
            except OSError:
                pass
            done.wait(0.2)

    sampler = threading.Thread(target=sample, daemon=True)
    sampler.start()
    try:
        out, _ = wrapper.communicate(timeout=timeout_s)
    finally:
        done.set()
        sampler.join()
        if wrapper.poll() is None:
            wrapper.kill()
    result = json.loads(out.strip().splitlines()[-1])
    result["tree_peak_kib"] = peak[0]
    result["tree_pss_peak_kib"] = peak[1]
    return result


def ensure_session(path: Path, frames: int, size: str, cameras: int) -> None:
    if (path / "calibration.toml").exists():
        return
    print(f"(rendering {path}: mixed, {cameras} cameras, {frames} frames, {size})", file=sys.stderr, flush=True)
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-m", "pipeline.cli", "-q", "render", "mixed", "-o", str(path), "--cameras",
                    str(cameras), "--frames", str(frames), "--size", size], check=True)
    print(f"(rendered in {time.perf_counter() - t0:.0f} s)", file=sys.stderr, flush=True)


def main(argv: list[str]) -> None:
    p = argparse.ArgumentParser(prog="python -m bench memory", description=__doc__.splitlines()[0])
    p.add_argument("--session", type=Path, default=DEFAULT_SESSION)
    p.add_argument("--render-frames", type=int, default=3000, help="frames when the session must be rendered")
    p.add_argument("--render-size", default="320x240", help="image size when the session must be rendered")
    p.add_argument("--cameras", type=int, default=4, help="cameras when the session must be rendered")
    p.add_argument("--short", type=int, default=300, help="frames of the short run")
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--timeout", type=float, default=1800.0)
    args = p.parse_args(argv)
    ensure_session(args.session, args.render_frames, args.render_size, args.cameras)
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for label, frames in (("short", f"0:{args.short}"), ("long", None)):
            log = Path(tmp) / f"{label}.mcap"
            cmd = [sys.executable, "-m", "pipeline.cli", "-q", "run", str(args.session), "-o", str(log), "--force",
                   "--workers", str(args.workers)] + (["--frames", frames] if frames else [])
            r = measure(cmd, args.timeout)
            if r["rc"] != 0:
                raise SystemExit(f"silmocap run ({label}) failed with {r['rc']}: {r['stderr'].strip()[-200:]}")
            from pipeline.logread import read_log

            n = read_log(log).poses.n_frames
            rows.append((label, n, r, log.stat().st_size))
    print("| run | frames | wall (s) | frames / s | ru_maxrss, largest process (MiB) | tree peak VmRSS, all processes (MiB) "
          "| tree peak PSS, all processes (MiB) | log size (MiB) |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- |")
    for label, n, r, size in rows:
        print(f"| {label} | {n} | {r['wall_s']:.0f} | {n / r['wall_s']:.1f} | {r['maxrss_kib'] / 1024:.0f} "
              f"| {r['tree_peak_kib'] / 1024:.0f} | {r['tree_pss_peak_kib'] / 1024:.0f} | {size / 2**20:.1f} |")
    (_, n0, r0, _), (_, n1, r1, _) = rows
    print(f"\nGrowth from {n0} to {n1} frames: ru_maxrss {(r1['maxrss_kib'] - r0['maxrss_kib']) / 1024:+.0f} MiB, "
          f"tree peak VmRSS {(r1['tree_peak_kib'] - r0['tree_peak_kib']) / 1024:+.0f} MiB, "
          f"tree peak PSS {(r1['tree_pss_peak_kib'] - r0['tree_pss_peak_kib']) / 1024:+.0f} MiB.")
    cmd = "python -m bench memory" + (" " + " ".join(argv) if argv else "")
    print(f"\nCommand: `{cmd}`")
    print(f"Session {args.session}; {args.workers} workers; {os.cpu_count()} cores shared; Python {platform.python_version()}.")


if __name__ == "__main__":
    main(sys.argv[1:])
