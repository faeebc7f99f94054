"""Do two checkouts give the same ``silmocap run`` results? /pose compared message by message.

Runs ``silmocap run`` (default options, 2 workers) from each tree on each session (optionally a
frame range), in child processes with the tree as working directory, and compares the logs:

- ``/pose``: the JSON messages byte for byte; where they differ, the joints' largest coordinate
  difference (m), whether the null patterns, reasons, postures and statuses are the same;
- the other per-frame topics (masks, annotations, skeleton; not /metrics, whose timings differ
  every run) as a count of messages that are not byte-identical, for information.

Usage (from anywhere; the trees are given explicitly)::

    python scripts/compare_runs.py --before /tmp/base_s5 --after /tmp/s5h4 \\
        data/sample /work/renders/bench4:0:60 /tmp/silmocap_bench_e2e/walk_4cam_40f_s5151

A session may carry ``:START:STOP`` (passed as ``--frames START:STOP``). Prints one markdown
row per session; exit status 1 when any /pose differs beyond ``--tol`` metres or in its nulls.

Since 6c5c885 the solver's batches are ``--batch`` frames counted from the first frame whatever
the timing, so two runs of one tree give the same /pose with worker processes too (before, the
main process cut batches short when the workers were slow, and the batch-carried choices then
depended on the machine's load; ``--workers 1`` was needed for an exact comparison).
"""
from __future__ import annotations

import argparse
import json
import math
import subprocess
import sys
import tempfile
import time
from pathlib import Path


def run(tree: Path, session: str, frames: str | None, out: Path, python: str, workers: int) -> float:
    cmd = [python, "-m", "pipeline.cli", "-q", "run", session, "-o", str(out), "--force", "--workers", str(workers)]
    if frames:
        cmd += ["--frames", frames]
    t0 = time.perf_counter()
    subprocess.run(cmd, cwd=tree, check=True, stdout=subprocess.DEVNULL)
    return time.perf_counter() - t0


def messages(path: Path) -> dict[str, list[tuple[int, bytes]]]:
    """Topic -> [(log time, data)] of an MCAP file, in file order."""
    from mcap.reader import make_reader

    out: dict[str, list[tuple[int, bytes]]] = {}
    with open(path, "rb") as f:
        for _, channel, message in make_reader(f).iter_messages(log_time_order=False):
            out.setdefault(channel.topic, []).append((message.log_time, bytes(message.data)))
    return out


def compare_pose(a: list[tuple[int, bytes]], b: list[tuple[int, bytes]]) -> dict:
    """Figures of two /pose message lists: identical count, max joint difference, other differences."""
    res = {"frames": (len(a), len(b)), "identical": 0, "max_diff_m": 0.0, "nulls_differ": 0, "other_differ": 0}
    if len(a) != len(b):
        res["other_differ"] = abs(len(a) - len(b))
    for (_, da), (_, db) in zip(a, b):
        if da == db:
            res["identical"] += 1
            continue
        ja, jb = json.loads(da), json.loads(db)
        for name, pa in ja["joints"].items():
            pb = jb["joints"].get(name)
            if (pa is None) != (pb is None):
                res["nulls_differ"] += 1
            elif pa is not None:
                d = max(abs(pa[k] - pb[k]) for k in "xyz")
                res["max_diff_m"] = max(res["max_diff_m"], d)
        rest_a = {k: v for k, v in ja.items() if k != "joints"}
        rest_b = {k: v for k, v in jb.items() if k != "joints"}
        if rest_a != rest_b:
            res["other_differ"] += 1
    return res


def main(argv: list[str]) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--before", type=Path, required=True)
    p.add_argument("--after", type=Path, required=True)
    p.add_argument("--python", default=sys.executable)
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--tol", type=float, default=1e-9, help="metres allowed between joints (default 1e-9)")
    p.add_argument("sessions", nargs="+", help="session folders, optionally SESSION:START:STOP")
    args = p.parse_args(argv)
    print("| session | frames | /pose identical (bytes) | max joint difference (m) | null patterns differ | reasons / posture / status differ | other topics not identical (mask, annotations, skeleton) | run s before / after |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- |")
    bad = False
    with tempfile.TemporaryDirectory() as tmp:
        for k, spec in enumerate(args.sessions):
            parts = spec.split(":")
            session, frames = parts[0], (f"{parts[1]}:{parts[2]}" if len(parts) == 3 else None)
            session = str(Path(session).resolve())
            la, lb = Path(tmp) / f"a{k}.mcap", Path(tmp) / f"b{k}.mcap"
            ta = run(args.before, session, frames, la, args.python, args.workers)
            tb = run(args.after, session, frames, lb, args.python, args.workers)
            ma, mb = messages(la), messages(lb)
            pose = compare_pose(ma.get("/pose", []), mb.get("/pose", []))
            others = 0
            for topic in sorted(set(ma) | set(mb)):
                if topic in ("/pose", "/metrics"):
                    continue
                xa, xb = ma.get(topic, []), mb.get(topic, [])
                others += sum(x != y for x, y in zip(xa, xb)) + abs(len(xa) - len(xb))
            ok = pose["nulls_differ"] == 0 and pose["other_differ"] == 0 and pose["max_diff_m"] <= args.tol \
                and pose["frames"][0] == pose["frames"][1]
            bad |= not ok
            n = pose["frames"][0]
            print(f"| {Path(session).name}{'' if frames is None else f' ({frames})'} | {n} | {pose['identical']} / {n} | "
                  f"{pose['max_diff_m']:.3g} | {pose['nulls_differ']} | {pose['other_differ']} | {others} | "
                  f"{ta:.1f} / {tb:.1f} |", flush=True)
    print(f"\nCommand: python scripts/compare_runs.py {' '.join(argv)}")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
