"""The temporal pass's own effect: the same solved joints scored without and with it.

``python -m bench temporal [--seed=S] [--sessions=DIR,DIR] [--max-gap=SECONDS]``

Per session (the rendered end-to-end sessions of ``python -m bench e2e``, cached under
``$TMPDIR/silmocap_bench_e2e``; rendered if missing) it runs ``silmocap run --no-temporal`` once,
then applies :func:`solver.temporal.temporal_pass` to that log's joints with the options
``silmocap run`` uses by default (the runner's fixed-lag result equals this offline one: tests/
test_temporal.py), so both columns score the very same solver output with the rule of
``silmocap review --truth``. Besides mean / p95 / determined / swapped frames it prints how many
joints were removed (and how many of them were really more than 150 mm off), the share of frames x
joints that filling made determined, the error of the filled joints alone, and the pass's CPU per
frame when run as the runner runs it (a sliding buffer, batches of 16).
"""
from __future__ import annotations

import dataclasses
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from bench import option

REPO = Path(__file__).resolve().parents[1]



def _sliding_cpu_ms(joints: np.ndarray, times: np.ndarray, options, batch: int = 16) -> float:
    """CPU ms per frame of the pass run as :class:`pipeline.runner.FrameWriter` runs it."""
    from solver.temporal import temporal_pass

    dt = float(np.median(np.diff(times)))
    lag, keep = options.lag_frames(dt), options.history_frames(dt)
    F = len(times)
    c0 = time.process_time()
    written = start = 0
    for end in [*range(batch, F, batch), F]:
        n = end - written if end == F else end - written - lag
        if n <= 0:
            continue
        temporal_pass(joints[start:end], times[start:end], options=options)
        written += n
        start = max(start, written - keep)
    return 1000.0 * (time.process_time() - c0) / max(F, 1)


OPTIONS = ("seed", "sessions", "max-gap")  # what main() reads; python -m bench refuses others


def main(argv: list[str]) -> None:
    from bench.bench_e2e import CAMERAS, _render
    from pipeline.commands.review import compare_with_truth, read_truth
    from pipeline.logread import read_log
    from solver.temporal import FILLED, REMOVED, REPLACED, TemporalOptions, temporal_pass

    seed = int(option(argv, "seed", "2027"))
    gap = option(argv, "max-gap", "")
    options = TemporalOptions() if not gap else TemporalOptions(max_gap_s=float(gap))
    given = [Path(p) for p in option(argv, "sessions", "").split(",") if p]
    if not given:
        from data_tools.scenarios import SCENARIOS

        cache = Path(os.environ.get("TMPDIR", tempfile.gettempdir())) / "silmocap_bench_e2e"
        given = [_render(s, CAMERAS.get(s, 4), 40, seed, cache) for s in SCENARIOS]
    print(f"command: python -m bench temporal {' '.join(argv)}".rstrip())
    print(f"each session: `silmocap run SESSION --no-temporal`, scored as is (off) and after the temporal pass "
          f"(on: {options})\n")
    print("| session | mean mm off -> on | p95 mm off -> on | determined off -> on | swapped off -> on | "
          "removed (> 150 mm off) | filled (share of all) | filled: mean / p95 mm | pass CPU ms / frame |")
    print("|---|---|---|---|---|---|---|---|---|")
    pool: dict[str, list] = {k: [] for k in ("e0", "e1", "d0", "d1", "s0", "s1", "ef", "cpu")}
    counts = {"removed": 0, "bad": 0, "filled": 0, "cells": 0}
    with tempfile.TemporaryDirectory() as tmp:
        for session in given:
            log = Path(tmp) / f"{session.name}.mcap"
            subprocess.run([sys.executable, "-m", "pipeline.cli", "-q", "run", str(session), "-o", str(log),
                            "--force", "--no-temporal"], check=True, cwd=REPO, stdout=subprocess.DEVNULL)
            poses = read_log(log).poses
            truth = read_truth(session)
            r = temporal_pass(poses.joints_m, poses.times_s, options=options)
            c0 = compare_with_truth(poses, *truth)
            c1 = compare_with_truth(dataclasses.replace(poses, joints_m=np.asarray(r.joints_m)), *truth)
            e0, e1 = c0.error_m * 1000.0, c1.error_m * 1000.0
            filled = np.isin(r.flags, (FILLED, REPLACED))
            removed = np.isin(r.flags, (REMOVED, REPLACED))
            bad = int(np.sum(e0[removed] > 150.0))
            ef = e1[filled]
            cpu = _sliding_cpu_ms(poses.joints_m, poses.times_s, options)
            for k, v in (("e0", e0[np.isfinite(e0)]), ("e1", e1[np.isfinite(e1)]), ("ef", ef[np.isfinite(ef)]),
                         ("d0", np.isfinite(e0).ravel()), ("d1", np.isfinite(e1).ravel()),
                         ("s0", c0.swapped.any(axis=1)), ("s1", c1.swapped.any(axis=1)), ("cpu", [cpu])):
                pool[k].append(np.asarray(v, float))
            counts["removed"] += int(removed.sum())
            counts["bad"] += bad
            counts["filled"] += int(filled.sum())
            counts["cells"] += filled.size
            fe = f"{np.nanmean(ef):.0f} / {np.nanpercentile(ef, 95):.0f}" if filled.any() else "-"
            print(f"| {session.name} | {np.nanmean(e0):.1f} -> {np.nanmean(e1):.1f} | "
                  f"{np.nanpercentile(e0, 95):.1f} -> {np.nanpercentile(e1, 95):.1f} | "
                  f"{100 * np.isfinite(e0).mean():.1f} -> {100 * np.isfinite(e1).mean():.1f} % | "
                  f"{100 * c0.swapped.any(axis=1).mean():.1f} -> {100 * c1.swapped.any(axis=1).mean():.1f} % | "
                  f"{int(removed.sum())} ({bad}) | {int(filled.sum())} ({100 * filled.mean():.1f} %) | {fe} | {cpu:.2f} |",
                  flush=True)
    P = {k: np.concatenate(v) for k, v in pool.items()}
    ef = P["ef"]
    print(f"| **all {len(given)} sessions** | {P['e0'].mean():.1f} -> {P['e1'].mean():.1f} | "
          f"{np.percentile(P['e0'], 95):.1f} -> {np.percentile(P['e1'], 95):.1f} | "
          f"{100 * P['d0'].mean():.1f} -> {100 * P['d1'].mean():.1f} % | "
          f"{100 * P['s0'].mean():.1f} -> {100 * P['s1'].mean():.1f} % | {counts['removed']} ({counts['bad']}) | "
          f"{counts['filled']} ({100 * counts['filled'] / max(counts['cells'], 1):.1f} %) | "
          f"{(f'{ef.mean():.0f} / {np.percentile(ef, 95):.0f}') if ef.size else '-'} | {np.median(P['cpu']):.2f} (median) |")


if __name__ == "__main__":
    main(sys.argv[1:])
