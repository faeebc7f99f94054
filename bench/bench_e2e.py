"""End to end: ``silmocap run`` on rendered sessions of every scenario, scored against their truth.

``python -m bench e2e [--frames=N] [--seed=S[,S...]] [--sessions=DIR,DIR] [--scenarios=a,b] [--run-args="--flag ..."] [--keep=DIR]``

This is the figure users see: videos (mp4, every render effect on: shadows, sensor noise, flicker,
lens distortion, compression) -> segmentation -> centre lines -> labelling -> solver, exactly as
``silmocap run SESSION`` runs it with its defaults, in a fresh process. Without ``--sessions`` it
renders (once, cached under ``$TMPDIR/silmocap_bench_e2e``) every scenario of
:data:`data_tools.scenarios.SCENARIOS` with 4, 6 or 8 cameras at 640x480, from a seed
(default 2027) that no other benchmark or test uses; ``--seed=4040,6161`` renders and pools several.
Which seeds were used to develop against and which were held out is recorded with the figures
(README, docs): a seed looked at while changing a stage stops being a held-out check.

Per session it prints the issues' end-to-end figures (centre-line issue, "end to end with the solver";
pipeline issue, "run meets the end-to-end bounds"): mean and 95th percentile joint error over the
determined joints of all frames (mm), the share of frames x joints determined (in brackets: the part of
it the temporal pass filled by interpolation, :mod:`solver.temporal`), and the share of frames
with a limb pair's left/right swapped (arms or legs: :func:`pipeline.commands.review.compare_with_truth`),
then the pooled row over all sessions and the targets. The mean is also split by joint group (arms:
wrists, elbows, shoulders; legs: ankles, knees, hips; trunk: neck, pelvis, navel), which tells which
stage to look at. ``--run-args`` passes options to ``silmocap run`` (e.g. to compare a switch's effect).
"""
from __future__ import annotations

import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from bench import option

REPO = Path(__file__).resolve().parents[1]
CAMERAS = {"twisted": 4, "lateral": 6, "upright": 8, "tpose": 4, "arms_raised": 6, "straight_arms": 8,
           "walk": 4, "mixed": 6}
TARGETS = {"mean_mm": 25.0, "p95_mm": 60.0, "determined": 0.90, "swaps": 0.01}



def _render(scenario: str, n_cameras: int, n_frames: int, seed: int, cache: Path) -> Path:
    out = cache / f"{scenario}_{n_cameras}cam_{n_frames}f_s{seed}"
    if (out / "truth" / "joints.json").exists():
        return out
    from data_tools.session_render import RenderOptions, render_session

    render_session(out, RenderOptions(scenario=scenario, n_cameras=n_cameras, n_frames=n_frames, seed=seed),
                   force=True)
    return out


GROUPS = {"arms": slice(0, 6), "legs": slice(6, 12), "trunk": slice(12, 15)}  # solver.names.JOINTS order


def _run(session: Path, out: Path, extra: list[str]) -> tuple[float, float]:
    """Run ``silmocap run`` as a user does; (wall s, CPU s of the run and its workers)."""
    before = os.times()
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-m", "pipeline.cli", "-q", "run", str(session), "-o", str(out), "--force",
                    *extra], check=True, cwd=REPO, stdout=subprocess.DEVNULL)
    after = os.times()
    cpu = (after.children_user - before.children_user) + (after.children_system - before.children_system)
    return time.perf_counter() - t0, cpu


def evaluate(session: Path, log: Path) -> dict[str, object]:
    """The end-to-end figures of one run's log against the session's truth."""
    from pipeline.commands.review import compare_with_truth, read_truth
    from pipeline.logread import read_log

    cmp = compare_with_truth(read_log(log).poses, *read_truth(session))
    err = cmp.error_m
    ok = np.isfinite(err)
    groups = {g: err[:, sl][ok[:, sl]] * 1000.0 for g, sl in GROUPS.items()}
    return {"frames": int(cmp.frames.size), "errors_mm": err[ok] * 1000.0, "determined": float(ok.mean()),
            "filled": float((ok & cmp.filled).mean()),
            "groups": groups,
            "swapped": cmp.swapped.any(axis=1), "arm_swaps": int(cmp.swaps[0]), "leg_swaps": int(cmp.swaps[2])}


OPTIONS = ("frames", "seed", "sessions", "scenarios", "run-args", "keep")  # what main() reads; python -m bench refuses others


def main(argv: list[str]) -> None:
    n_frames = int(option(argv, "frames", "40"))
    seeds = [int(x) for x in option(argv, "seed", "2027").split(",") if x]  # several: all pooled in one row
    given = [Path(p) for p in option(argv, "sessions", "").split(",") if p]
    if not given:
        from data_tools.scenarios import SCENARIOS

        chosen = [s for s in option(argv, "scenarios", ",".join(SCENARIOS)).split(",") if s]
        cache = Path(os.environ.get("TMPDIR", tempfile.gettempdir())) / "silmocap_bench_e2e"
        given = [_render(s, CAMERAS.get(s, 4), n_frames, seed, cache) for seed in seeds for s in chosen]
    print(f"command: python -m bench e2e {' '.join(argv)}".rstrip())
    print("each session: `silmocap run SESSION` (default options), its log scored with `silmocap review --truth`'s rule\n")
    extra = option(argv, "run-args", "").split()
    print("| session | frames | joint mean (mm) | arms / legs / trunk mean (mm) | joint p95 (mm) | determined (filled) | "
          "swapped frames (arms / legs) | run wall (s) | run CPU ms / frame |")
    print("|---|---|---|---|---|---|---|---|---|")
    pooled_err, pooled_det, pooled_swap, pooled_fill, pooled_groups = [], [], [], [], {g: [] for g in GROUPS}

    def by_group(groups: dict) -> str:
        return " / ".join(f"{np.mean(v):.0f}" if len(v) else "-" for v in groups.values())

    keep = option(argv, "keep", "")  # a folder to keep the runs' logs in (for `silmocap review`), else a temporary one
    if keep:
        Path(keep).mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory() as tmp:
        for session in given:
            log = Path(keep or tmp) / f"{session.name}.mcap"
            wall, cpu = _run(session, log, extra)
            r = evaluate(session, log)
            e = r["errors_mm"]
            for g, v in r["groups"].items():
                pooled_groups[g].append(v)
            pooled_err.append(e)
            pooled_det.append((r["determined"], r["frames"]))
            pooled_fill.append(r["filled"] * r["frames"])
            pooled_swap.append(r["swapped"])
            print(f"| {session.name} | {r['frames']} | {np.mean(e):.1f} | {by_group(r['groups'])} | {np.percentile(e, 95):.1f} | "
                  f"{100 * r['determined']:.1f} % ({100 * r['filled']:.1f} %) | {100 * r['swapped'].mean():.1f} % ({r['arm_swaps']} / {r['leg_swaps']}) | "
                  f"{wall:.1f} | {1000 * cpu / max(r['frames'], 1):.0f} |", flush=True)
    e = np.concatenate(pooled_err)
    det = sum(d * f for d, f in pooled_det) / sum(f for _, f in pooled_det)
    sw = np.concatenate(pooled_swap).mean()
    groups = {g: np.concatenate(v) for g, v in pooled_groups.items()}
    print(f"| **all {len(given)} sessions** | {sum(f for _, f in pooled_det)} | {np.mean(e):.1f} | {by_group(groups)} | "
          f"{np.percentile(e, 95):.1f} | {100 * det:.1f} % ({100 * sum(pooled_fill) / sum(f for _, f in pooled_det):.1f} %) | "
          f"{100 * sw:.1f} % | | |")
    print(f"| target | | <= {TARGETS['mean_mm']:.0f} | | <= {TARGETS['p95_mm']:.0f} | >= {100 * TARGETS['determined']:.0f} % | "
          f"<= {100 * TARGETS['swaps']:.0f} % | | |")


if __name__ == "__main__":
    main(sys.argv[1:])
