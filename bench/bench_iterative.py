"""The paper's claim measured: the closed form against an iterative model-fitting baseline.

Same frames, same observations, same body model for both methods:
random poses (``sample_poses(..., "mixed")``), a new 5-camera ``random_rig`` (640 x 480, lens
distortion) every ``--block`` frames, exact projections plus Gaussian noise of 0 or 1 px on every
segment end and point, and 10 px on the rough navel guess (both noise levels).

Closed form: ``solver.solve(obs, rig, body)`` timed per frame (one call per 1-frame
``Observations``) and batched (one call per rig block). Iterative: :mod:`bench.baseline_fit`
(``scipy.optimize.least_squares`` "trf", finite-difference Jacobian) from a neutral standing pose
at the triangulated navel guess, heading 0 (every frame), and with 4 headings 0/90/180/270 degrees
(the lowest cost wins), with scipy's own ``jac="2-point"`` and with the ``limb_axes`` angle
parametrisation on evenly spread subsets.

A frame "ends in a wrong minimum" when its worst joint is more than 100 mm from the truth.
Times are medians of CPU time (``time.process_time``: robust to other processes sharing the
cores) and of wall-clock time (``time.perf_counter``), per frame.

Run: ``python -m bench iterative [--frames=1000] [--restart-frames=200] [--variant-frames=50]``.
"""
from __future__ import annotations

import argparse
import importlib
import platform
import sys
import time
from dataclasses import dataclass, field

import numpy as np

from bench.baseline_fit import FitOptions, fit
from data_tools.kinematics import forward, sample_poses
from data_tools.synthetic import DEFAULT_BODY, add_noise, exact_observations, random_rig
from solver.names import POSTURES

WRONG_M = 0.100
HEADINGS4 = tuple(np.radians([0.0, 90.0, 180.0, 270.0]))


@dataclass
class Tally:
    """Per-frame results of one method at one noise level."""

    name: str
    times_s: list = field(default_factory=list)      # CPU time (process_time) per frame
    wall_s: list = field(default_factory=list)
    errors_m: list = field(default_factory=list)      # (15,) per frame, NaN = not determined
    postures: list = field(default_factory=list)
    batched_s: float = float("nan")
    batched8_s: float = float("nan")

    def add(self, err: np.ndarray, posture: np.ndarray, times: "list[tuple[float, float]]") -> None:
        self.errors_m.extend(err)
        self.postures.extend(posture)
        self.times_s.extend(t[0] for t in times)
        self.wall_s.extend(t[1] for t in times)

    def row(self) -> dict:
        e = np.array(self.errors_m)
        solved = np.all(np.isfinite(e), axis=1)
        worst = np.where(solved, np.nanmax(np.where(np.isfinite(e), e, -1.0), axis=1), np.nan)
        return {
            "frames": len(e),
            "median_ms": 1e3 * float(np.median(self.times_s)),
            "median_wall_ms": 1e3 * float(np.median(self.wall_s)),
            "batched_ms": 1e3 * self.batched_s / len(e) if np.isfinite(self.batched_s) else float("nan"),
            "batched8_ms": 1e3 * self.batched8_s / len(e) if np.isfinite(self.batched8_s) else float("nan"),
            "mean_mm": 1e3 * float(np.nanmean(e)),
            "median_worst_mm": 1e3 * float(np.nanmedian(worst)),
            "worst_mm": 1e3 * float(np.nanmax(worst)),
            "wrong": float(np.mean(worst[solved] > WRONG_M)) if solved.any() else float("nan"),
            "unsolved": float(np.mean(~solved)),
            "wrong_by_posture": {p: float(np.mean(worst[solved & (np.array(self.postures) == p)] > WRONG_M))
                                 for p in POSTURES},
        }


def _closed_form():
    """``(solve, SolverOptions, sequence_prior)`` of ``solver`` if it exists yet (written in parallel), else None."""
    try:
        mod = importlib.import_module("solver.solve")
        prior_fn = getattr(importlib.import_module("solver"), "sequence_prior", None)
        return mod.solve, mod.SolverOptions, prior_fn
    except (ImportError, AttributeError):
        return None


def _timed(fn, *args, **kwargs):
    """``(result, (cpu_s, wall_s))`` of one call: CPU time of this process and wall-clock time."""
    c0, w0 = time.process_time(), time.perf_counter()
    out = fn(*args, **kwargs)
    return out, (time.process_time() - c0, time.perf_counter() - w0)


def _errors(joints: np.ndarray, truth: np.ndarray) -> np.ndarray:
    return np.linalg.norm(joints - truth, axis=-1)  # (F, 15), NaN stays NaN


def run(args: argparse.Namespace) -> tuple[dict, float]:
    body = DEFAULT_BODY
    cf = _closed_form()
    variants = {} if cf is None else {"closed": cf[1](), "paper": cf[1](torso="paper")}
    n_blocks = -(-args.frames // args.block)
    stride_r = max(1, args.frames // max(1, args.restart_frames)) if args.restart_frames else 0
    stride_a = max(1, args.frames // max(1, args.variant_frames)) if args.variant_frames else 0
    fits = (("iter1", FitOptions(), 1), ("iter4", FitOptions(headings_rad=HEADINGS4), stride_r),
            ("scipyjac", FitOptions(jacobian="2-point"), stride_a),
            ("angles", FitOptions(parametrisation="angles"), stride_a))
    results: dict = {}
    t_start = time.perf_counter()
    for sigma in args.noise:
        rng = np.random.default_rng(args.seed)  # the same poses and rigs at every noise level
        noise_rng = np.random.default_rng(args.seed + 1000 + int(10 * sigma))
        tallies = {k: Tally(k) for k in NAMES}
        index = 0
        for b in range(n_blocks):
            n = min(args.block, args.frames - b * args.block)
            rig = random_rig(rng, 5, size=(640, 480))
            params, labels = sample_poses(body, n, rng, "mixed")
            truth = forward(body, params)
            obs = add_noise(exact_observations(rig, truth), noise_rng, sigma, navel_sigma_px=10.0)
            ones = [obs.select_frames(slice(f, f + 1)) for f in range(n)]
            for key, options in variants.items():
                poses, (cpu, _) = _timed(cf[0], obs, rig, body, options=options)
                tallies[key].batched_s = np.nan_to_num(tallies[key].batched_s) + cpu
                # Batches of 8 with the sequence prior carried on: how `silmocap run` calls it (--batch 8).
                prior, cpu8 = None, 0.0
                for s in range(0, n, 8):
                    kw = {"prior": prior} if cf[2] is not None else {}
                    part, (c8, _) = _timed(cf[0], obs.select_frames(slice(s, s + 8)), rig, body, options=options, **kw)
                    cpu8 += c8
                    if cf[2] is not None:
                        prior = cf[2](part, prior)
                tallies[key].batched8_s = np.nan_to_num(tallies[key].batched8_s) + cpu8
                times = [_timed(cf[0], one, rig, body, options=options)[1] for one in ones]
                tallies[key].add(_errors(poses.joints_m, truth), labels, times)
            for key, opts, stride in fits:
                if not stride:
                    continue
                for f in range(n):
                    if (index + f) % stride:
                        continue
                    res, t = _timed(fit, ones[f], rig, body, options=opts)
                    tallies[key].add(_errors(res.joints_m, truth[f:f + 1]), labels[f:f + 1], [t])
            index += n
        results[sigma] = {k: t.row() for k, t in tallies.items() if t.errors_m}
    return results, time.perf_counter() - t_start


NAMES = {
    "closed": "closed form (`solver.solve`, robust torso)",
    "paper": "closed form (`solver.solve`, `torso=\"paper\"`)",
    "iter1": "iterative, 1 start (heading 0)",
    "iter4": "iterative, 4 starts (0/90/180/270°)",
    "scipyjac": "iterative, 1 start, scipy's `jac=\"2-point\"`",
    "angles": "iterative, 1 start, `limb_axes` angles",
}


def _fmt(v: float, spec: str) -> str:
    return "–" if not np.isfinite(v) else format(v, spec)


def table(results: dict) -> str:
    lines = ["| noise (px) | method | frames | median CPU time / frame (ms) | median wall time / frame (ms) "
             "| batched CPU time / frame (ms) | batches of 8: CPU time / frame (ms) | mean joint error (mm) "
             "| median worst joint (mm) | worst joint (mm) | wrong minima (worst > 100 mm) | unsolved frames |",
             "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    for sigma, rows in results.items():
        for k, r in rows.items():
            lines.append(f"| {sigma:g} | {NAMES[k]} | {r['frames']} | {_fmt(r['median_ms'], '.3f')} | {_fmt(r['median_wall_ms'], '.3f')} "
                         f"| {_fmt(r['batched_ms'], '.4f')} | {_fmt(r['batched8_ms'], '.4f')} "
                         f"| {_fmt(r['mean_mm'], '.2f')} | {_fmt(r['median_worst_mm'], '.3g')} | {_fmt(r['worst_mm'], '.1f')} "
                         f"| {100 * r['wrong']:.1f} % | {100 * r['unsolved']:.1f} % |")
    lines += ["", "| noise (px) | speed-up (median CPU time: iterative / closed form) | per frame (1-frame calls) "
              "| batched (100-frame calls) | batches of 8 |",
              "| --- | --- | --- | --- | --- |"]
    for sigma, rows in results.items():
        for ck in ("closed", "paper"):
            if ck not in rows:
                continue
            c = rows[ck]
            for ik in ("iter1", "iter4"):
                if ik in rows:
                    i = rows[ik]
                    lines.append(f"| {sigma:g} | {NAMES[ck]} vs {NAMES[ik]} | {i['median_ms'] / c['median_ms']:.0f}x "
                                 f"| {i['median_ms'] / c['batched_ms']:.0f}x | {i['median_ms'] / c['batched8_ms']:.0f}x |")
    lines += ["", "| noise (px) | method | wrong minima: twisted | lateral | upright |", "| --- | --- | --- | --- | --- |"]
    for sigma, rows in results.items():
        for k, r in rows.items():
            w = r["wrong_by_posture"]
            lines.append(f"| {sigma:g} | {NAMES[k]} | " + " | ".join(f"{100 * w[p]:.1f} %" for p in POSTURES) + " |")
    return "\n".join(lines)


def main(argv: list[str]) -> None:
    p = argparse.ArgumentParser(prog="python -m bench iterative", description=__doc__.splitlines()[0])
    p.add_argument("--frames", type=int, default=1000, help="frames per noise level (closed form and 1-start fit)")
    p.add_argument("--block", type=int, default=100, help="frames per random rig")
    p.add_argument("--restart-frames", type=int, default=200, help="frames (evenly spread) for the 4-start fit; 0 = skip")
    p.add_argument("--variant-frames", type=int, default=50, help="frames for the scipy-Jacobian and angle-parametrised fits; 0 = skip")
    p.add_argument("--noise", type=float, nargs="+", default=[0.0, 1.0], help="pixel noise levels")
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args(argv)
    if _closed_form() is None:
        print("(solver.solve is not available yet: closed-form rows are missing)", file=sys.stderr)
    results, wall = run(args)
    print(table(results))
    print(f"\nCommand: `python -m bench iterative {' '.join(argv)}`".rstrip("` ") + "`")
    print(f"{args.frames} frames per noise level, a new 5-camera random rig (640x480) every {args.block} frames, "
          f"navel guess noise 10 px; seed {args.seed}; wall {wall:.0f} s on {platform.processor() or platform.machine()}, "
          f"Python {platform.python_version()}, numpy {np.__version__}.")


if __name__ == "__main__":
    main(sys.argv[1:])
